//! Helpers shared by the integration tests: an f64 mesh builder that writes real OBJ files, f64
//! transforms, the known-answer cases with their references (closed forms and quadrature,
//! computed here independently of the library), the list of backends, and runners for the
//! library and for the real CLI binary.

#![allow(dead_code)]

use glam::{DMat3, DVec3};
use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, BakeParams, Control};
use obscurance::model::{Estimate, Rho};
use obscurance::patch::Patch;
use obscurance::sampling::Sampler;
use obscurance::scene::Mesh;
use rayon::prelude::*;
use std::ffi::OsString;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Every backend this build has.
pub fn backends() -> Vec<BackendKind> {
    obscurance::backend::available()
}

/// The `--backend` value of a backend kind.
pub fn backend_name(kind: BackendKind) -> &'static str {
    kind.name()
}

/// Path of the real `obscurance` binary built for these tests.
pub fn bin() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_obscurance"))
}

/// Samples per point for the known-answer checks: the error bound 0.01 is then far above the
/// noise (stderr ≲ 0.003 for every case here).
pub const KNOWN_SAMPLES: u32 = 16384;

/// The tolerance of every known-answer check.
pub const TOL: f64 = 0.01;

// ---------------------------------------------------------------------------------------------
// Geometry
// ---------------------------------------------------------------------------------------------

/// An indexed triangle mesh built in f64 (shared vertices, so grids are watertight).
#[derive(Clone, Debug, Default)]
pub struct MeshBuilder {
    pub verts: Vec<DVec3>,
    pub tris: Vec<[u32; 3]>,
}

/// An axis-aligned rectangle: the plane `coord[axis] = at`, spanning `lo..hi` along the other
/// two axes `u = (axis+1)%3`, `v = (axis+2)%3`. The same value builds the mesh and the
/// quadrature reference, so both describe exactly the same geometry.
#[derive(Clone, Copy, Debug)]
pub struct Rect {
    pub axis: usize,
    pub at: f64,
    pub lo: [f64; 2],
    pub hi: [f64; 2],
}

impl Rect {
    pub fn new(axis: usize, at: f64, lo: [f64; 2], hi: [f64; 2]) -> Rect {
        Rect { axis, at, lo, hi }
    }

    fn axes(&self) -> (usize, usize) {
        ((self.axis + 1) % 3, (self.axis + 2) % 3)
    }

    fn point(&self, u: f64, v: f64) -> DVec3 {
        let (ua, va) = self.axes();
        let mut p = [0.0; 3];
        p[self.axis] = self.at;
        p[ua] = u;
        p[va] = v;
        DVec3::from_array(p)
    }

    /// Distance along `d` (unit) from `p` to this rectangle, if hit at t > 0.
    pub fn hit(&self, p: DVec3, d: DVec3) -> Option<f64> {
        let (ua, va) = self.axes();
        let dk = d[self.axis];
        if dk == 0.0 {
            return None;
        }
        let t = (self.at - p[self.axis]) / dk;
        if !(t > 1e-12) {
            return None;
        }
        let q = p + d * t;
        let inside = |x: f64, lo: f64, hi: f64| x >= lo && x <= hi;
        (inside(q[ua], self.lo[0], self.hi[0]) && inside(q[va], self.lo[1], self.hi[1]))
            .then_some(t)
    }
}

impl MeshBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn vertex(&mut self, p: DVec3) -> u32 {
        self.verts.push(p);
        (self.verts.len() - 1) as u32
    }

    pub fn tri(&mut self, a: u32, b: u32, c: u32) -> &mut Self {
        self.tris.push([a, b, c]);
        self
    }

    /// A rectangle as a grid of `cells[0] × cells[1]` cells, each cut along its diagonal from
    /// (i, j) to (i+1, j+1) into two triangles, with shared vertices.
    pub fn rect(&mut self, r: Rect, cells: [usize; 2]) -> &mut Self {
        let [nu, nv] = cells;
        let base = self.verts.len() as u32;
        for j in 0..=nv {
            for i in 0..=nu {
                // Exact end points: lo + (hi − lo)·i/n would round at i = n.
                let u = if i == nu {
                    r.hi[0]
                } else {
                    r.lo[0] + (r.hi[0] - r.lo[0]) * i as f64 / nu as f64
                };
                let v = if j == nv {
                    r.hi[1]
                } else {
                    r.lo[1] + (r.hi[1] - r.lo[1]) * j as f64 / nv as f64
                };
                self.verts.push(r.point(u, v));
            }
        }
        let id = |i: usize, j: usize| base + (j * (nu + 1) + i) as u32;
        for j in 0..nv {
            for i in 0..nu {
                self.tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                self.tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        self
    }

    /// The upper hemisphere of radius `r` about `c` (a dome standing on the plane z = c.z):
    /// `n_az` segments around, `n_el` bands from the rim to the apex, shared vertices. Every
    /// vertex lies on the sphere, so every facet lies between `r·cos(facet half-angle)` and `r`.
    pub fn dome(&mut self, c: DVec3, r: f64, n_az: usize, n_el: usize) -> &mut Self {
        let base = self.verts.len() as u32;
        for k in 0..n_el {
            let el = std::f64::consts::FRAC_PI_2 * k as f64 / n_el as f64;
            for j in 0..n_az {
                let az = std::f64::consts::TAU * j as f64 / n_az as f64;
                let z = if k == 0 { 0.0 } else { el.sin() };
                self.verts
                    .push(c + r * DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), z));
            }
        }
        let apex = self.vertex(c + DVec3::new(0.0, 0.0, r));
        let id = |k: usize, j: usize| base + (k * n_az + j % n_az) as u32;
        for k in 0..n_el - 1 {
            for j in 0..n_az {
                self.tris.push([id(k, j), id(k, j + 1), id(k + 1, j + 1)]);
                self.tris.push([id(k, j), id(k + 1, j + 1), id(k + 1, j)]);
            }
        }
        for j in 0..n_az {
            self.tris.push([id(n_el - 1, j), id(n_el - 1, j + 1), apex]);
        }
        self
    }

    pub fn append(&mut self, other: &MeshBuilder) -> &mut Self {
        let base = self.verts.len() as u32;
        self.verts.extend_from_slice(&other.verts);
        self.tris
            .extend(other.tris.iter().map(|t| t.map(|i| i + base)));
        self
    }

    /// A copy with every vertex mapped through `xf` (in f64).
    pub fn transformed(&self, xf: &Xf) -> MeshBuilder {
        MeshBuilder {
            verts: self.verts.iter().map(|&p| xf.point(p)).collect(),
            tris: self.tris.clone(),
        }
    }

    /// The library mesh, built in memory.
    pub fn mesh(&self) -> Mesh {
        Mesh::from_triangles(self.verts.clone(), self.tris.clone())
            .unwrap_or_else(|e| panic!("test mesh rejected by Mesh::from_triangles: {e}"))
    }

    /// OBJ text: `v` lines with full f64 precision (`{:?}` round-trips exactly), 1-based `f`.
    pub fn obj_text(&self) -> String {
        let mut s = String::with_capacity(40 * (self.verts.len() + self.tris.len()));
        s.push_str("# written by the obscurance integration tests\no test\n");
        for v in &self.verts {
            let _ = writeln!(s, "v {:?} {:?} {:?}", v.x, v.y, v.z);
        }
        for t in &self.tris {
            let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        s
    }

    pub fn write_obj(&self, path: &Path) {
        std::fs::write(path, self.obj_text())
            .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    }
}

// ---------------------------------------------------------------------------------------------
// Transforms
// ---------------------------------------------------------------------------------------------

/// A similarity transform in f64: `p ↦ rot·(scale·p) + shift`.
#[derive(Clone, Copy, Debug)]
pub struct Xf {
    pub name: &'static str,
    pub rot: DMat3,
    pub scale: f64,
    pub shift: DVec3,
}

impl Xf {
    pub fn identity() -> Xf {
        Xf {
            name: "identity",
            rot: DMat3::IDENTITY,
            scale: 1.0,
            shift: DVec3::ZERO,
        }
    }

    pub fn point(&self, p: DVec3) -> DVec3 {
        self.rot * (p * self.scale) + self.shift
    }

    pub fn normal(&self, n: DVec3) -> DVec3 {
        (self.rot * n).normalize()
    }

    pub fn length(&self, l: f64) -> f64 {
        l * self.scale
    }
}

/// An arbitrary rotation (no axis-aligned plane stays axis-aligned).
pub fn arbitrary_rotation() -> DMat3 {
    DMat3::from_axis_angle(DVec3::new(0.3, -0.7, 0.5).normalize(), 1.234)
}

/// The transforms under which every known answer must hold: far translation, tiny and huge
/// scale, an arbitrary rotation, and all of them at once.
pub fn transforms() -> Vec<Xf> {
    let id = Xf::identity();
    vec![
        Xf {
            name: "translated",
            shift: DVec3::new(1e6, -2e6, 5e5),
            ..id
        },
        Xf {
            name: "scaled-1e-3",
            scale: 1e-3,
            ..id
        },
        Xf {
            name: "scaled-1e3",
            scale: 1e3,
            ..id
        },
        Xf {
            name: "rotated",
            rot: arbitrary_rotation(),
            ..id
        },
        Xf {
            name: "all",
            rot: arbitrary_rotation(),
            scale: 1e3,
            shift: DVec3::new(1e6, -2e6, 5e5),
        },
    ]
}

// ---------------------------------------------------------------------------------------------
// ρ and the references
// ---------------------------------------------------------------------------------------------

/// The ρ mappings every known answer is checked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RhoKind {
    Step,
    Linear,
    Sqrt,
    Exp,
}

pub const RHOS: [RhoKind; 4] = [RhoKind::Step, RhoKind::Linear, RhoKind::Sqrt, RhoKind::Exp];

/// τ of the exp mapping as a fraction of L_max, so it scales with the scene.
pub const TAU_FRACTION: f64 = 0.25;

impl RhoKind {
    pub fn name(self) -> &'static str {
        match self {
            RhoKind::Step => "step",
            RhoKind::Linear => "linear",
            RhoKind::Sqrt => "sqrt",
            RhoKind::Exp => "exp",
        }
    }

    pub fn index(self) -> usize {
        RHOS.iter().position(|&r| r == self).unwrap_or(0)
    }

    /// The library's ρ for a scene with this L_max.
    pub fn rho(self, lmax: f64) -> Rho {
        match self {
            RhoKind::Step => Rho::Step,
            RhoKind::Linear => Rho::Linear,
            RhoKind::Sqrt => Rho::Sqrt,
            RhoKind::Exp => Rho::Exp {
                tau: TAU_FRACTION * lmax,
            },
        }
    }

    /// The CLI options selecting this ρ.
    pub fn cli_args(self, lmax: f64) -> Vec<String> {
        let mut v = vec!["--rho".to_string(), self.name().to_string()];
        if self == RhoKind::Exp {
            v.push("--tau".into());
            v.push(format!("{:?}", TAU_FRACTION * lmax));
        }
        v
    }

    /// ρ at `x = L / L_max`, written out here independently of the library.
    pub fn reference(self, x: f64) -> f64 {
        if !(x < 1.0) {
            return 1.0;
        }
        match self {
            RhoKind::Step => 0.0,
            RhoKind::Linear => x,
            RhoKind::Sqrt => x.sqrt(),
            RhoKind::Exp => (1.0 - (-x / TAU_FRACTION).exp()) / (1.0 - (-1.0 / TAU_FRACTION).exp()),
        }
    }
}

/// `(1/π) ∫ f(dir) cos θ dω` over the hemisphere about `n`, by the midpoint rule on an
/// `nt × np` grid in (θ, φ); the weights are normalised so a constant integrates exactly.
pub fn hemisphere_quadrature(
    n: DVec3,
    nt: usize,
    np: usize,
    mut f: impl FnMut(DVec3) -> [f64; 4],
) -> [f64; 4] {
    let n = n.normalize();
    let (t, b) = n.any_orthonormal_pair();
    let dt = std::f64::consts::FRAC_PI_2 / nt as f64;
    let dp = std::f64::consts::TAU / np as f64;
    let phis: Vec<(f64, f64)> = (0..np).map(|j| ((j as f64 + 0.5) * dp).sin_cos()).collect();
    let mut acc = [0.0; 4];
    let mut wsum = 0.0;
    for i in 0..nt {
        let th = (i as f64 + 0.5) * dt;
        let (st, ct) = th.sin_cos();
        let w = st * ct;
        for &(sp, cp) in &phis {
            let d = t * (st * cp) + b * (st * sp) + n * ct;
            let v = f(d);
            for k in 0..4 {
                acc[k] += w * v[k];
            }
            wsum += w;
        }
    }
    acc.map(|a| a / wsum)
}

/// w for every ρ at `p` (normal `n`), with L the distance to the first of `rects`, by the
/// 2-D quadrature (800 × 1600 midpoints: a step in ρ along a line of constant θ, the worst
/// case for midpoints, then costs at most ~1e-3).
pub fn rects_reference(p: DVec3, n: DVec3, rects: &[Rect], lmax: f64) -> [f64; 4] {
    rects_quadrature(p, n, rects, lmax, 800, 1600)
}

/// [`rects_reference`] on an `nt × np` grid.
pub fn rects_quadrature(
    p: DVec3,
    n: DVec3,
    rects: &[Rect],
    lmax: f64,
    nt: usize,
    np: usize,
) -> [f64; 4] {
    hemisphere_quadrature(n, nt, np, |d| {
        let l = rects
            .iter()
            .filter_map(|r| r.hit(p, d))
            .fold(f64::INFINITY, f64::min);
        RHOS.map(|k| k.reference(l / lmax))
    })
}

/// Closed forms under an infinite ceiling at height `a·L_max` (step, linear, sqrt); exp by a
/// 1-D midpoint quadrature of `∫ ρ(h / cos θ) 2 sin θ cos θ dθ`.
pub fn ceiling_reference(kind: RhoKind, a: f64) -> f64 {
    match kind {
        RhoKind::Step => a * a,
        RhoKind::Linear => 2.0 * a - a * a,
        RhoKind::Sqrt => 4.0 / 3.0 * a.sqrt() - a * a / 3.0,
        RhoKind::Exp => ceiling_1d(kind, a),
    }
}

/// `∫_0^{π/2} ρ(a / cos θ) 2 sin θ cos θ dθ` by 200 000 midpoints.
pub fn ceiling_1d(kind: RhoKind, a: f64) -> f64 {
    let n = 200_000;
    let dt = std::f64::consts::FRAC_PI_2 / n as f64;
    (0..n)
        .map(|i| {
            let th = (i as f64 + 0.5) * dt;
            kind.reference(a / th.cos()) * 2.0 * th.sin() * th.cos() * dt
        })
        .sum()
}

// ---------------------------------------------------------------------------------------------
// Known-answer cases
// ---------------------------------------------------------------------------------------------

/// A surface point to evaluate, with its known w for each of [`RHOS`].
#[derive(Clone, Debug)]
pub struct Probe {
    pub label: &'static str,
    pub p: DVec3,
    pub n: DVec3,
    pub expected: [f64; 4],
}

/// A scene with points whose w is known.
#[derive(Clone, Debug)]
pub struct Case {
    pub name: String,
    pub mesh: MeshBuilder,
    pub lmax: f64,
    pub probes: Vec<Probe>,
    /// The rectangles the quadrature reference was computed over (empty for closed forms).
    pub rects: Vec<Rect>,
}

impl Case {
    /// The file stem used when the case is written to disk.
    pub fn stem(&self, xf: &Xf) -> String {
        let clean: String = self
            .name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        format!("{clean}-{}", xf.name)
    }
}

/// The floor all floor cases stand on: [-2, 2]² at z = 0, 4 × 4 cells, so (0, 0) is a vertex
/// shared by six triangles.
pub fn floor_rect() -> Rect {
    Rect::new(2, 0.0, [-2.0, -2.0], [2.0, 2.0])
}

/// Points on the floor: on a vertex, on a shared grid edge, on a shared diagonal edge, and
/// inside a triangle.
pub const FLOOR_POINTS: [(&str, f64, f64); 4] = [
    ("vertex", 0.0, 0.0),
    ("grid edge", 0.37, 0.0),
    ("diagonal edge", 0.25, 0.25),
    ("interior", -0.6, 0.3),
];

fn floor_probes(expected: impl Fn(DVec3) -> [f64; 4]) -> Vec<Probe> {
    FLOOR_POINTS
        .iter()
        .map(|&(label, x, y)| {
            let p = DVec3::new(x, y, 0.0);
            Probe {
                label,
                p,
                n: DVec3::Z,
                expected: expected(p),
            }
        })
        .collect()
}

fn rect_case(
    name: &str,
    rects: &[(Rect, [usize; 2])],
    points: &[(&'static str, f64, f64)],
) -> Case {
    let lmax = 1.0;
    let mut mesh = MeshBuilder::new();
    for &(r, cells) in rects {
        mesh.rect(r, cells);
    }
    let all: Vec<Rect> = rects.iter().map(|(r, _)| *r).collect();
    // The quadratures are the slow part of setting up: one probe per core.
    let probes = points
        .par_iter()
        .map(|&(label, x, y)| {
            let p = DVec3::new(x, y, 0.0);
            Probe {
                label,
                p,
                n: DVec3::Z,
                expected: rects_reference(p, DVec3::Z, &all, lmax),
            }
        })
        .collect();
    Case {
        name: name.to_string(),
        mesh,
        lmax,
        probes,
        rects: all,
    }
}

/// A ceiling at height `a·L_max` over the floor (half-width 3 L_max, so from every probe it
/// reaches past L_max: what lies farther does not count), with the closed-form answers.
pub fn ceiling_case(a: f64) -> Case {
    let lmax = 1.0;
    let mut mesh = MeshBuilder::new();
    mesh.rect(floor_rect(), [4, 4]);
    mesh.rect(Rect::new(2, a * lmax, [-3.0, -3.0], [3.0, 3.0]), [3, 3]);
    Case {
        name: format!("ceiling a={a}"),
        mesh,
        lmax,
        probes: floor_probes(|_| RHOS.map(|k| ceiling_reference(k, a))),
        rects: Vec::new(),
    }
}

/// A dome of radius `r` (< L_max) centred on a floor point: w = ρ(r).
pub fn dome_case(r: f64, centre: (&'static str, f64, f64)) -> Case {
    let lmax = 1.0;
    let c = DVec3::new(centre.1, centre.2, 0.0);
    let mut mesh = MeshBuilder::new();
    mesh.rect(floor_rect(), [4, 4]);
    mesh.dome(c, r, 96, 48);
    Case {
        name: format!("dome r={r}"),
        mesh,
        lmax,
        probes: vec![Probe {
            label: centre.0,
            p: c,
            n: DVec3::Z,
            expected: RHOS.map(|k| k.reference(r / lmax)),
        }],
        rects: Vec::new(),
    }
}

/// Every known-answer case (computed once per test binary: the quadratures take a moment).
pub fn known_cases() -> &'static [Case] {
    static CASES: OnceLock<Vec<Case>> = OnceLock::new();
    CASES.get_or_init(|| {
        let floor = (floor_rect(), [4, 4]);
        let mut cases = vec![ceiling_case(0.3), ceiling_case(0.5), ceiling_case(0.8)];
        cases.push(dome_case(0.5, FLOOR_POINTS[0]));
        cases.push(dome_case(0.8, FLOOR_POINTS[1]));
        // An open plane: nothing above, w = 1 for every ρ.
        let mut open = rect_case("open plane", &[floor], &FLOOR_POINTS);
        for p in &mut open.probes {
            assert_eq!(
                p.expected, [1.0; 4],
                "the quadrature of an open point must be 1"
            );
        }
        cases.push(open);
        // A closed box (diagonal 0.94 < L_max): step gives w = 0.
        let (bx, bz) = (0.3, 0.4);
        cases.push(rect_case(
            "closed box",
            &[
                (Rect::new(2, 0.0, [-bx, -bx], [bx, bx]), [2, 2]),
                (Rect::new(2, bz, [-bx, -bx], [bx, bx]), [2, 2]),
                (Rect::new(0, -bx, [-bx, 0.0], [bx, bz]), [2, 2]),
                (Rect::new(0, bx, [-bx, 0.0], [bx, bz]), [2, 2]),
                (Rect::new(1, -bx, [0.0, -bx], [bz, bx]), [2, 2]),
                (Rect::new(1, bx, [0.0, -bx], [bz, bx]), [2, 2]),
            ],
            &[
                ("vertex", 0.0, 0.0),
                ("grid edge", 0.1, 0.0),
                ("diagonal edge", 0.12, 0.12),
                ("interior", -0.2, 0.1),
            ],
        ));
        // A wall x = 0.5, 6 wide and 3 tall.
        cases.push(rect_case(
            "wall",
            &[floor, (Rect::new(0, 0.5, [-3.0, 0.0], [3.0, 3.0]), [3, 3])],
            &FLOOR_POINTS,
        ));
        // A corner of two walls, x = 0.5 and y = 0.4.
        cases.push(rect_case(
            "corner",
            &[
                floor,
                (Rect::new(0, 0.5, [-3.0, 0.0], [0.4, 3.0]), [3, 3]),
                (Rect::new(1, 0.4, [0.0, -3.0], [3.0, 0.5]), [3, 3]),
            ],
            &FLOOR_POINTS,
        ));
        for c in &cases {
            for p in &c.probes {
                for v in p.expected {
                    assert!(
                        (0.0..=1.0).contains(&v),
                        "{} {}: reference {v} out of [0, 1]",
                        c.name,
                        p.label
                    );
                }
            }
        }
        cases
    })
}

// ---------------------------------------------------------------------------------------------
// Running the library and the CLI
// ---------------------------------------------------------------------------------------------

/// Bake parameters for a known-answer run.
pub fn params(kind: RhoKind, lmax: f64, samples: u32, seed: u64) -> BakeParams {
    BakeParams {
        lmax: Some(lmax),
        rho: kind.rho(lmax),
        samples,
        seed,
        sampler: Sampler::Sobol,
        threads: 0,
        ..BakeParams::production()
    }
}

/// Patches for points given in file coordinates (mapped like `read_points_csv` does).
pub fn patches(mesh: &Mesh, points: &[(DVec3, DVec3)]) -> Vec<Patch> {
    points
        .iter()
        .map(|&(p, n)| Patch {
            position: mesh.to_local(p),
            normal: n.normalize().as_vec3(),
            tri: None,
        })
        .collect()
}

/// Trace through the library; panics (with the backend's name) on any error.
pub fn trace(
    kind: BackendKind,
    mesh: &Mesh,
    patches: &[Patch],
    params: &BakeParams,
) -> Vec<Estimate> {
    let tracer =
        backend::build(kind, mesh).unwrap_or_else(|e| panic!("building backend {kind:?}: {e}"));
    bake::trace_patches(tracer.as_ref(), mesh, patches, params, &Control::default())
        .unwrap_or_else(|e| panic!("trace_patches on {kind:?}: {e}"))
        .estimates
}

/// Write a probe CSV (`x,y,z,nx,ny,nz`, full f64 precision).
pub fn write_points(path: &Path, points: &[(DVec3, DVec3)]) {
    let mut s = String::from("x,y,z,nx,ny,nz\n");
    for (p, n) in points {
        let _ = writeln!(
            s,
            "{:?},{:?},{:?},{:?},{:?},{:?}",
            p.x, p.y, p.z, n.x, n.y, n.z
        );
    }
    std::fs::write(path, s).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
}

/// Run the real binary with `args`.
pub fn run_cli<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: Into<OsString>,
{
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    Command::new(bin())
        .args(&args)
        .output()
        .unwrap_or_else(|e| panic!("running {} {args:?}: {e}", bin().display()))
}

/// `obscurance probe SCENE --points POINTS --backend B <extra>`.
pub fn probe_cli(scene: &Path, points: &Path, kind: BackendKind, extra: &[String]) -> Output {
    let mut args: Vec<OsString> = vec![
        "probe".into(),
        scene.into(),
        "--points".into(),
        points.into(),
    ];
    args.push("--backend".into());
    args.push(backend_name(kind).into());
    args.extend(extra.iter().map(OsString::from));
    run_cli(args)
}

/// The probe's stdout, parsed by column name.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbeCsv {
    pub w: Vec<f64>,
    pub stderr: Vec<f64>,
    /// The lit result I(P), when the probe ran with `--lights` (columns r,g,b).
    pub rgb: Option<Vec<[f64; 3]>>,
}

pub fn parse_probe_csv(stdout: &[u8]) -> Result<ProbeCsv, String> {
    let text = std::str::from_utf8(stdout).map_err(|e| format!("stdout is not UTF-8: {e}"))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or("empty stdout")?
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| format!("no column '{name}' in header {header:?}"))
    };
    let (cw, cs) = (col("w")?, col("w_stderr")?);
    let crgb = match (col("r"), col("g"), col("b")) {
        (Ok(r), Ok(g), Ok(b)) => Some([r, g, b]),
        _ => None,
    };
    let mut out = ProbeCsv {
        w: Vec::new(),
        stderr: Vec::new(),
        rgb: crgb.map(|_| Vec::new()),
    };
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != header.len() {
            return Err(format!(
                "row {} has {} fields, header {}: {line:?}",
                i + 1,
                f.len(),
                header.len()
            ));
        }
        let num = |c: usize| {
            f[c].parse::<f64>()
                .map_err(|e| format!("row {}: '{}': {e}", i + 1, f[c]))
        };
        out.w.push(num(cw)?);
        out.stderr.push(num(cs)?);
        if let (Some(cols), Some(rgb)) = (crgb, out.rgb.as_mut()) {
            rgb.push([num(cols[0])?, num(cols[1])?, num(cols[2])?]);
        }
    }
    Ok(out)
}

/// Run the probe and parse its output; panics with the CLI's stderr if it fails.
pub fn probe_cli_ok(
    scene: &Path,
    points: &Path,
    kind: BackendKind,
    extra: &[String],
) -> (ProbeCsv, Output) {
    let out = probe_cli(scene, points, kind, extra);
    assert!(
        out.status.success(),
        "probe {} {extra:?} on {kind:?} failed ({}):\n{}",
        scene.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = parse_probe_csv(&out.stdout)
        .unwrap_or_else(|e| panic!("probe output of {}: {e}", scene.display()));
    (csv, out)
}

/// Where a case is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Via {
    /// `Mesh::from_triangles` + `trace_patches`.
    Lib,
    /// The real binary on an OBJ file and a points CSV written to disk.
    Cli,
}

/// One evaluated point: (w, stderr) for each of [`RHOS`].
pub type Got = [(f64, f64); 4];

/// Evaluate every probe of `case`, transformed by `xf`, for every ρ.
pub fn run_case(
    case: &Case,
    xf: &Xf,
    kind: BackendKind,
    via: Via,
    samples: u32,
    seed: u64,
    dir: &Path,
) -> Vec<Got> {
    let mesh_b = case.mesh.transformed(xf);
    let lmax = xf.length(case.lmax);
    let points: Vec<(DVec3, DVec3)> = case
        .probes
        .iter()
        .map(|p| (xf.point(p.p), xf.normal(p.n)))
        .collect();
    let mut got = vec![[(f64::NAN, f64::NAN); 4]; points.len()];
    match via {
        Via::Lib => {
            let mesh = mesh_b.mesh();
            let pts = patches(&mesh, &points);
            for k in RHOS {
                let est = trace(kind, &mesh, &pts, &params(k, lmax, samples, seed));
                assert_eq!(est.len(), pts.len());
                for (g, e) in got.iter_mut().zip(&est) {
                    g[k.index()] = (e.w, e.stderr);
                }
            }
        }
        Via::Cli => {
            let stem = format!("{}-{}", case.stem(xf), backend_name(kind));
            let scene = dir.join(format!("{stem}.obj"));
            let csv = dir.join(format!("{stem}.csv"));
            mesh_b.write_obj(&scene);
            write_points(&csv, &points);
            for k in RHOS {
                let mut extra = vec![
                    "--lmax".to_string(),
                    format!("{lmax:?}"),
                    "--samples".into(),
                    samples.to_string(),
                    "--seed".into(),
                    seed.to_string(),
                ];
                extra.extend(k.cli_args(lmax));
                let (out, _) = probe_cli_ok(&scene, &csv, kind, &extra);
                assert_eq!(out.w.len(), points.len(), "{stem}: one row per point");
                for (i, g) in got.iter_mut().enumerate() {
                    g[k.index()] = (out.w[i], out.stderr[i]);
                }
            }
        }
    }
    got
}

/// Collects failed checks so a test reports all of them at once.
#[derive(Default)]
pub struct Checks {
    pub failures: Vec<String>,
    pub count: usize,
    /// The largest |got − expected| of the `close` checks, and what it was.
    pub worst: (f64, String),
}

impl Checks {
    pub fn close(&mut self, what: impl FnOnce() -> String, expected: f64, got: f64, tol: f64) {
        self.count += 1;
        let diff = (got - expected).abs();
        if !(diff <= tol) {
            self.failures.push(format!(
                "{}: expected {expected:.5}, got {got:.5} (|diff| {diff:.5} > {tol})",
                what()
            ));
        } else if diff >= self.worst.0 {
            self.worst = (diff, what());
        }
    }

    pub fn truth(&mut self, what: impl FnOnce() -> String, ok: bool) {
        self.count += 1;
        if !ok {
            self.failures.push(what());
        }
    }

    pub fn finish(self, test: &str) {
        // Shown with `--nocapture`: the figures a reviewer asks for.
        if self.worst.1.is_empty() {
            eprintln!("{test}: {} checks", self.count);
        } else {
            eprintln!(
                "{test}: {} checks, worst passing |diff| {:.2e} ({})",
                self.count, self.worst.0, self.worst.1
            );
        }
        assert!(
            self.failures.is_empty(),
            "{test}: {} of {} checks failed:\n  {}",
            self.failures.len(),
            self.count,
            self.failures.join("\n  ")
        );
        assert!(self.count > 0, "{test}: no checks ran");
    }
}

/// Check every probe of `case` against its known answer.
pub fn check_known(checks: &mut Checks, case: &Case, got: &[Got], ctx: &str) {
    for (probe, g) in case.probes.iter().zip(got) {
        for k in RHOS {
            let (w, se) = g[k.index()];
            let what = || {
                format!(
                    "{ctx} {} [{}] rho {} (stderr {se:.4})",
                    case.name,
                    probe.label,
                    k.name()
                )
            };
            checks.close(what, probe.expected[k.index()], w, TOL);
            checks.truth(
                || {
                    format!(
                        "{ctx} {} [{}] rho {}: stderr {se} not in [0, 0.01)",
                        case.name,
                        probe.label,
                        k.name()
                    )
                },
                se.is_finite() && (0.0..TOL).contains(&se),
            );
        }
    }
}

/// A fresh temporary directory.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap_or_else(|e| panic!("creating a temp dir: {e}"))
}

/// Path helper: `dir/name`.
pub fn file(dir: &Path, name: &str) -> PathBuf {
    dir.join(name)
}

/// A deterministic number in [0, 1) from two keys (SplitMix64), for scattering test points.
pub fn unit_hash(a: u64, b: u64) -> f64 {
    let mut z = a.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ b.wrapping_add(0x632b_e59b_d9b4_e019);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

// ---------------------------------------------------------------------------------------------
// glTF
// ---------------------------------------------------------------------------------------------

/// The unit square [0, 1]² at z = 0, as glTF positions.
pub const UNIT_SQUARE: [[f32; 3]; 4] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [1.0, 1.0, 0.0],
    [0.0, 1.0, 0.0],
];

/// A .gltf document with one mesh (`positions`, u32 `indices`, triangles) in a base64 data-URI
/// buffer, the given `nodes` (which refer to mesh 0) and scene roots.
pub fn gltf_json(
    positions: &[[f32; 3]],
    indices: &[u32],
    nodes: serde_json::Value,
    roots: &[usize],
) -> String {
    use base64::Engine as _;
    let mut bytes = Vec::new();
    for c in positions.iter().flatten() {
        bytes.extend_from_slice(&c.to_le_bytes());
    }
    let pos_len = bytes.len();
    for i in indices {
        bytes.extend_from_slice(&i.to_le_bytes());
    }
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&bytes)
    );
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": roots}],
        "nodes": nodes,
        "meshes": [{"name": "square", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "mode": 4}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": positions.len(), "type": "VEC3",
             "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0]},
            {"bufferView": 1, "componentType": 5125, "count": indices.len(), "type": "SCALAR"}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos_len, "target": 34962},
            {"buffer": 0, "byteOffset": pos_len, "byteLength": bytes.len() - pos_len, "target": 34963}
        ],
        "buffers": [{"byteLength": bytes.len(), "uri": uri}]
    });
    serde_json::to_string_pretty(&doc).unwrap_or_else(|e| panic!("serialising glTF JSON: {e}"))
}

// ---------------------------------------------------------------------------------------------
// The Khronos glTF validator
// ---------------------------------------------------------------------------------------------

/// Run scripts/validate-gltf.mjs on `path`: `Some((exit success, report JSON))`, or `None`
/// after printing "skipped" when the validator is not installed (a failure instead under
/// OBSCURANCE_REQUIRE_GLTF_VALIDATOR=1, as CI sets it).
pub fn run_validator(path: &Path) -> Option<(bool, serde_json::Value)> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::var_os("OBSCURANCE_GLTF_VALIDATOR_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("target/gltf-validator"));
    let dir = if dir.is_absolute() {
        dir
    } else {
        repo.join(dir)
    };
    let has_pkg = dir
        .join("node_modules/gltf-validator/package.json")
        .exists();
    let has_node = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !(has_pkg && has_node) {
        let why = if has_node {
            format!("no {}", dir.join("node_modules/gltf-validator").display())
        } else {
            "node not found".to_string()
        };
        if std::env::var("OBSCURANCE_REQUIRE_GLTF_VALIDATOR").as_deref() == Ok("1") {
            panic!(
                "glTF validator required (OBSCURANCE_REQUIRE_GLTF_VALIDATOR=1) but not installed: {why}"
            );
        }
        eprintln!(
            "skipped: validator not installed ({why}); \
             npm install --prefix target/gltf-validator gltf-validator@2.0.0-dev.3.10"
        );
        return None;
    }
    let out = Command::new("node")
        .arg(repo.join("scripts/validate-gltf.mjs"))
        .arg(path)
        .env("OBSCURANCE_GLTF_VALIDATOR_DIR", &dir)
        .output()
        .expect("run node");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let report: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("no report JSON from the validator ({e}):\n{stdout}\n{stderr}"));
    Some((out.status.success(), report))
}

/// The Khronos validator reports no errors on `path` (warnings and infos are printed).
pub fn khronos_validate(path: &Path) {
    let Some((ok, report)) = run_validator(path) else {
        return;
    };
    assert!(ok, "validator failed on {}:\n{report:#}", path.display());
    assert_eq!(report["issues"]["numErrors"], 0, "{report:#}");
    for m in report["issues"]["messages"]
        .as_array()
        .into_iter()
        .flatten()
    {
        eprintln!(
            "validator {} (severity {}): {} at {}",
            m["code"], m["severity"], m["message"], m["pointer"]
        );
    }
}

/// A CRC-32 (IEEE) for patching PNG chunks, written out here.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A file under the shared scenes folder. CI checks `shared/` out beside the repository; on the
/// development machine it is `/work/shared`.
pub fn scene_path(rel: &str) -> std::path::PathBuf {
    let beside = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/scenes"))
        .join(rel);
    if beside.exists() {
        return beside;
    }
    let fixed = std::path::PathBuf::from("/work/shared/scenes").join(rel);
    assert!(
        fixed.exists(),
        "scene {rel} not found in {} nor in /work/shared/scenes",
        beside.display()
    );
    fixed
}
