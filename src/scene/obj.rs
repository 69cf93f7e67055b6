//! Wavefront OBJ: our own one-pass reader (f64 positions, fan-triangulated, every object and
//! group merged; object names and `.mtl` materials kept in the [`super::document`] for the GLB
//! output).
//!
//! It reads the format as `tobj` 4 does (its unit tests compare the two on real and generated
//! files): one vertex per distinct `v/vt/vn` corner of an object, in order of first use; a new
//! object at `o`, `g` and at a `usemtl` that changes the material once faces were read; `v`
//! with a weight `w` divided through; one- and two-corner faces add nothing. Two differences,
//! both on purpose: every error names its line, and `l` (polyline) statements add no
//! triangles, where `tobj` turned a polyline of three or more points into a surface that
//! occluded. We parse once instead of `tobj`'s pass after our checking pre-scan: the samurai
//! monastery's 10 MB loaded in about a quarter of a second that way, most of a one-thread
//! load.
//!
//! A counting pass comes first, so that the declared size (the `v` and `f` statements) is
//! checked against the budget before anything is allocated.

use super::RawMesh;
use crate::error::{Error, Result};
use glam::DVec3;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::path::Path;

/// Parse OBJ `bytes`; the declared size is checked against `budget` before anything is
/// allocated. `.mtl` libraries and their `map_Kd` images are read through `res`.
pub(super) fn load(
    path: &Path,
    bytes: &[u8],
    budget: Option<u64>,
    res: &super::confine::Resources,
) -> Result<RawMesh> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::parse(path, None, format!("not a text OBJ file ({e})")))?;
    let counts = count(text);
    super::check_budget(path, counts.v, counts.triangles, budget)?;
    let mut r = Reader::new(path, counts);
    let mut toks = Vec::with_capacity(16);
    for (i, line) in lines(text).enumerate() {
        tokens(line, &mut toks);
        r.statement(i + 1, line, &toks, res)?;
    }
    r.finish(res)
}

/// What the counting pass found: statements of each kind, and the triangles the faces make.
#[derive(Clone, Copy, Debug, Default)]
struct Counts {
    v: u64,
    vt: u64,
    vn: u64,
    triangles: u64,
}

fn count(text: &str) -> Counts {
    let mut c = Counts::default();
    let mut toks = Vec::with_capacity(16);
    for line in lines(text) {
        match first_token(line).map(str::as_bytes) {
            Some(b"v") => c.v += 1,
            Some(b"vt") => c.vt += 1,
            Some(b"vn") => c.vn += 1,
            Some(b"f") => {
                tokens(line, &mut toks);
                c.triangles += (toks.len() as u64).saturating_sub(3);
            }
            _ => {}
        }
    }
    c
}

/// The file's lines as `str::lines` gives them (split at `\n`, a `\r` before it dropped),
/// found with `memchr`'s vector search.
fn lines(text: &str) -> impl Iterator<Item = &str> {
    let mut start = 0;
    let mut ends = memchr::memchr_iter(b'\n', text.as_bytes());
    std::iter::from_fn(move || {
        let end = match ends.next() {
            Some(e) => e,
            None if start < text.len() => text.len(),
            None => return None,
        };
        // '\n' and '\r' are ASCII: these are char boundaries.
        let line = &text[start..end];
        start = end + 1;
        Some(line.strip_suffix('\r').unwrap_or(line))
    })
}

/// ASCII whitespace as Unicode's `White_Space` has it (`str::split_whitespace`, which `tobj`
/// splits with): unlike `u8::is_ascii_whitespace` it includes the vertical tab.
fn is_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | 0x0b | 0x0c | b'\r')
}

/// The line's whitespace-separated tokens into `out`: bytewise for ASCII lines, through
/// `split_whitespace` (Unicode spaces too) for the rare others.
fn tokens<'a>(line: &'a str, out: &mut Vec<&'a str>) {
    out.clear();
    if !line.is_ascii() {
        out.extend(line.split_whitespace());
        return;
    }
    let b = line.as_bytes();
    let mut i = 0;
    while i < b.len() {
        while i < b.len() && is_space(b[i]) {
            i += 1;
        }
        let start = i;
        while i < b.len() && !is_space(b[i]) {
            i += 1;
        }
        if i > start {
            // ASCII bytes: every index is a char boundary.
            out.push(&line[start..i]);
        }
    }
}

fn first_token(line: &str) -> Option<&str> {
    if !line.is_ascii() {
        return line.split_whitespace().next();
    }
    let b = line.as_bytes();
    let start = b.iter().position(|&c| !is_space(c))?;
    let end = b[start..]
        .iter()
        .position(|&c| is_space(c))
        .map_or(b.len(), |e| start + e);
    Some(&line[start..end])
}

/// A corner without a texture coordinate or normal index.
const MISSING: u32 = u32::MAX;

/// A corner's texture coordinate or normal: none when the file has none so far or the corner
/// names none (as `tobj` reads it), `Err` when its index is past what was read.
fn attribute<T: Copy>(all: &[T], idx: u32) -> std::result::Result<Option<T>, ()> {
    if all.is_empty() || idx == MISSING {
        return Ok(None);
    }
    all.get(idx as usize).copied().map(Some).ok_or(())
}

/// A face corner's (v, vt, vn), 0-based, packed for the per-object map.
type CornerKey = u128;

fn corner_key(c: [u32; 3]) -> CornerKey {
    (u128::from(c[0]) << 64) | (u128::from(c[1]) << 32) | u128::from(c[2])
}

/// A multiply-and-fold hash for the corner map: the keys are small integers, not chosen by an
/// attacker who gains anything from collisions but time, which the file's size bounds anyway.
#[derive(Default)]
struct CornerHasher(u64);

impl Hasher for CornerHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    }
    fn write_u128(&mut self, k: u128) {
        let m = |x: u64| (x ^ (x >> 29)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        self.0 = m(m(k as u64) ^ ((k >> 64) as u64).wrapping_mul(0x94d0_49bb_1331_11eb));
    }
}

/// The object being read: its corners (three per triangle, fan order) until it ends.
struct Object {
    name: String,
    material: Option<usize>,
    corners: Vec<[u32; 3]>,
    /// Per triangle, the line of its `f` statement (for an error at the object's end).
    lines: Vec<u32>,
    /// Whether any `f` or `l` statement was read since the object began: `tobj` ends an
    /// object on `o`, `g` or a material change only then, so point, edge and polyline
    /// statements count.
    has_faces: bool,
}

struct Reader<'p> {
    path: &'p Path,
    counts: Counts,
    positions: Vec<DVec3>,
    /// Per `v` statement, its line.
    position_lines: Vec<u32>,
    texcoords: Vec<[f64; 2]>,
    normals: Vec<DVec3>,
    materials: Vec<tobj::Material>,
    material_index: HashMap<String, usize>,
    object: Object,
    raw: RawMesh,
    vertex_lines: Vec<usize>,
    /// The flattened per-vertex normals and UVs; `None` once an object lacks them.
    out_normals: Option<Vec<DVec3>>,
    out_uvs: Option<Vec<[f32; 2]>>,
    objects: Vec<(String, Option<usize>)>,
    ranges: Vec<(u32, u32)>,
}

impl<'p> Reader<'p> {
    fn new(path: &'p Path, counts: Counts) -> Self {
        // The counts passed the budget: reserve for them (a quarter more vertices than `v`
        // statements is typical of corners split by their UVs).
        let nv = counts.v as usize;
        Reader {
            path,
            counts,
            positions: Vec::with_capacity(nv),
            position_lines: Vec::with_capacity(nv),
            texcoords: Vec::with_capacity(counts.vt as usize),
            normals: Vec::with_capacity(counts.vn as usize),
            materials: Vec::new(),
            material_index: HashMap::new(),
            object: Object {
                name: "unnamed_object".into(),
                material: None,
                corners: Vec::new(),
                lines: Vec::new(),
                has_faces: false,
            },
            raw: RawMesh {
                triangles: Vec::with_capacity(counts.triangles as usize),
                tri_source: Vec::with_capacity(counts.triangles as usize),
                positions: Vec::with_capacity(nv + nv / 4),
                ..RawMesh::default()
            },
            vertex_lines: Vec::with_capacity(nv + nv / 4),
            out_normals: Some(Vec::new()),
            out_uvs: Some(Vec::new()),
            objects: Vec::new(),
            ranges: Vec::new(),
        }
    }

    fn err(&self, line: usize, msg: impl Into<String>) -> Error {
        Error::parse(self.path, Some(line), msg)
    }

    fn number(&self, line: usize, tok: &str) -> Result<f64> {
        tok.parse::<f64>()
            .map_err(|_| self.err(line, format!("'{tok}' is not a number")))
    }

    /// One statement: `line` as read, `toks` its tokens.
    fn statement(
        &mut self,
        line: usize,
        text: &str,
        toks: &[&str],
        res: &super::confine::Resources,
    ) -> Result<()> {
        let Some(&head) = toks.first() else {
            return Ok(());
        };
        // Byte patterns: a length test and byte compares, not a memcmp call per arm.
        match head.as_bytes() {
            b"v" => self.vertex(line, &toks[1..]),
            b"vt" => {
                let uv = self.floats::<2>(line, &toks[1..], "texture coordinate")?;
                self.texcoords.push(uv);
                Ok(())
            }
            b"vn" => {
                let n = self.floats::<3>(line, &toks[1..], "normal")?;
                self.normals.push(DVec3::from_array(n));
                Ok(())
            }
            b"f" => self.face(line, &toks[1..]),
            b"l" => {
                // A polyline: no surface. It still ends nothing and starts nothing, but counts
                // as a face for where objects end (see `Object::has_faces`).
                self.object.has_faces = true;
                Ok(())
            }
            b"o" | b"g" => {
                if self.object.has_faces {
                    self.end_object()?;
                }
                // The name is the rest of the line after its first character, trimmed, as
                // `tobj` takes it.
                let first = text.chars().next().map_or(0, char::len_utf8);
                let name = text[first..].trim();
                self.object.name = if name.is_empty() {
                    "unnamed_object".into()
                } else {
                    name.into()
                };
                Ok(())
            }
            b"mtllib" => {
                // A file name may hold spaces: the rest of the line after the first space.
                let lib = text.split_once(' ').unwrap_or_default().1.trim();
                let mats = super::document::load_mtl(res, Path::new(lib))?;
                let offset = self.materials.len();
                for (i, m) in mats.iter().enumerate() {
                    self.material_index.insert(m.name.clone(), offset + i);
                }
                self.materials.extend(mats);
                Ok(())
            }
            b"usemtl" => {
                let name = text.split_once(' ').unwrap_or_default().1.trim();
                if name.is_empty() {
                    return Err(self.err(line, "usemtl needs a material name"));
                }
                // A material unknown to the libraries read so far is no material.
                let m = self.material_index.get(name).copied();
                if self.object.material != m && self.object.has_faces {
                    self.end_object()?;
                }
                self.object.material = m;
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// N numbers, the first N of `args` (more are allowed and ignored, as `tobj` does).
    fn floats<const N: usize>(&self, line: usize, args: &[&str], what: &str) -> Result<[f64; N]> {
        if args.len() < N {
            return Err(self.err(line, format!("{what} needs {N} numbers")));
        }
        let mut out = [0.0; N];
        for (o, t) in out.iter_mut().zip(args) {
            *o = self.number(line, t)?;
        }
        Ok(out)
    }

    /// `v x y z`, `v x y z w` (divided through) or `v x y z r g b` (the colour is not used).
    fn vertex(&mut self, line: usize, args: &[&str]) -> Result<()> {
        if args.len() < 3 {
            return Err(self.err(line, "vertex needs 3 coordinates"));
        }
        let mut p = [0.0; 3];
        for (o, c) in p.iter_mut().zip(args) {
            *o = self.number(line, c)?;
            if !o.is_finite() {
                return Err(self.err(line, format!("non-finite vertex coordinate '{c}'")));
            }
        }
        match args.len() {
            3 | 6 => {}
            4 => {
                let w = self.number(line, args[3])?;
                if w == 0.0 {
                    return Err(self.err(line, "vertex weight w is 0"));
                }
                for x in &mut p {
                    *x /= w;
                }
            }
            n => {
                return Err(self.err(
                    line,
                    format!("vertex has {n} values (x y z, x y z w or x y z r g b)"),
                ));
            }
        }
        self.positions.push(DVec3::from_array(p));
        self.position_lines.push(line as u32);
        Ok(())
    }

    /// `f` with its corners `v`, `v/vt`, `v//vn` or `v/vt/vn` (1-based, or negative: relative
    /// to the statements read so far), fan-triangulated.
    fn face(&mut self, line: usize, args: &[&str]) -> Result<()> {
        if args.is_empty() {
            return Err(self.err(line, "face needs at least 3 vertices"));
        }
        self.object.has_faces = true;
        let mut first = [MISSING; 3];
        let mut prev = [MISSING; 3];
        for (k, c) in args.iter().enumerate() {
            // A one- or two-vertex `f` is a point or an edge some exporters write as a face
            // (pybullet's samurai_monastry.obj has 201): no surface, so it adds no triangle,
            // but its indices are still checked.
            let corner = self.corner(line, c)?;
            match k {
                0 => first = corner,
                1 => {}
                _ => {
                    self.object.corners.extend([first, prev, corner]);
                    self.object.lines.push(line as u32);
                }
            }
            prev = corner;
        }
        Ok(())
    }

    fn corner(&self, line: usize, c: &str) -> Result<[u32; 3]> {
        let mut out = [MISSING; 3];
        for (k, part) in c.split('/').enumerate() {
            if part.is_empty() {
                continue;
            }
            let (count, seen, what, plural) = match k {
                0 => (self.counts.v, self.positions.len(), "vertex", "vertices"),
                1 => (
                    self.counts.vt,
                    self.texcoords.len(),
                    "texture coordinate",
                    "texture coordinates",
                ),
                2 => (self.counts.vn, self.normals.len(), "normal", "normals"),
                _ => {
                    return Err(self.err(
                        line,
                        format!("face corner '{c}' has more than three indices"),
                    ));
                }
            };
            let idx: i64 = part
                .parse()
                .map_err(|_| self.err(line, format!("face index '{part}' is not an integer")))?;
            // Negative indices are relative to the statements read so far.
            let count = count as i64;
            let abs = if idx < 0 { seen as i64 + idx + 1 } else { idx };
            if idx == 0 || abs < 1 || abs > count {
                return Err(self.err(
                    line,
                    format!(
                        "face {what} index {idx} is out of range (the file has {count} {plural})"
                    ),
                ));
            }
            // abs ≤ count ≤ the file's statements, well below u32::MAX (the budget allowed
            // their arrays).
            out[k] = (abs - 1) as u32;
        }
        if out[0] == MISSING {
            return Err(self.err(line, format!("face corner '{c}' has no vertex index")));
        }
        Ok(out)
    }

    /// The object read so far becomes a source: one vertex per distinct corner, in order of
    /// first use, from the statements read so far.
    fn end_object(&mut self) -> Result<()> {
        let src = self.objects.len() as u32;
        let base = self.raw.positions.len();
        let mut map: HashMap<CornerKey, u32, BuildHasherDefault<CornerHasher>> =
            HashMap::with_capacity_and_hasher(self.object.corners.len() / 2, Default::default());
        let (mut with_normal, mut with_uv) = (0usize, 0usize);
        let mut normals = std::mem::take(&mut self.out_normals);
        let mut uvs = std::mem::take(&mut self.out_uvs);
        for (t, tri) in self.object.corners.chunks_exact(3).enumerate() {
            let mut out = [0u32; 3];
            for (o, &c) in out.iter_mut().zip(tri) {
                let next = (self.raw.positions.len() - base) as u32;
                *o = base as u32 + *map.entry(corner_key(c)).or_insert_with(|| next);
                if *o - base as u32 != next {
                    continue;
                }
                // A new vertex. The indices were checked against the file's counts; one
                // beyond what was read by the object's end is a forward reference.
                let line = self.object.lines[t] as usize;
                let forward = |what: &str| {
                    Error::parse(
                        self.path,
                        Some(line),
                        format!("face refers to a {what} defined only after its object ends"),
                    )
                };
                let p = *self
                    .positions
                    .get(c[0] as usize)
                    .ok_or_else(|| forward("vertex"))?;
                self.raw.positions.push(p);
                self.vertex_lines
                    .push(self.position_lines[c[0] as usize] as usize);
                if let Some(n) = attribute(&self.normals, c[2]).map_err(|()| forward("normal"))? {
                    with_normal += 1;
                    if let Some(v) = &mut normals {
                        v.push(n);
                    }
                }
                let uv = attribute(&self.texcoords, c[1]);
                if let Some(t) = uv.map_err(|()| forward("texture coordinate"))? {
                    with_uv += 1;
                    if let Some(v) = &mut uvs {
                        // OBJ's v runs up from the image's bottom; ours (glTF's) runs down
                        // from the top.
                        v.push([t[0] as f32, 1.0 - t[1] as f32]);
                    }
                }
            }
            self.raw.triangles.push(out);
            self.raw.tri_source.push(src);
        }
        let nv = self.raw.positions.len() - base;
        // Normals and UVs are kept only if every vertex of every object has them.
        self.out_normals = normals.filter(|_| with_normal == nv);
        self.out_uvs = uvs.filter(|_| with_uv == nv);
        let name = std::mem::take(&mut self.object.name);
        self.objects.push((name.clone(), self.object.material));
        self.ranges.push((base as u32, nv as u32));
        self.raw.sources.push(name.clone());
        self.object.name = name;
        self.object.corners.clear();
        self.object.lines.clear();
        self.object.has_faces = false;
        Ok(())
    }

    fn finish(mut self, res: &super::confine::Resources) -> Result<RawMesh> {
        // The last object ends with the file, faces or not.
        self.end_object()?;
        let mut raw = self.raw;
        raw.normals = self.out_normals.filter(|n| !n.is_empty());
        if let Some(uvs) = self.out_uvs.filter(|u| !u.is_empty()) {
            raw.uv_sets.push(uvs);
        }
        raw.vertex_lines = Some(self.vertex_lines);
        let mut doc = super::document::ObjDocument::from_materials(res, &self.materials)?;
        doc.objects = self.objects;
        doc.ranges = self.ranges;
        raw.document = Some(super::document::Document::Obj(doc));
        Ok(raw)
    }
}

#[cfg(test)]
mod tests {
    //! The reader against `tobj` 4 (the reader it replaced, still built for `.mtl` files),
    //! converted the way the old loader converted it, on real files and on generated ones.
    use super::*;
    use crate::scene::confine::Resources;

    /// What the old loader made of `text`: `tobj` with the options it used, then its
    /// conversion. `l` statements are first turned into one-point ones (which `tobj` drops
    /// but counts as faces), since polylines are where the two readers differ on purpose.
    fn reference(text: &str, dir: &Path) -> RawMesh {
        let text: String = text
            .split('\n')
            .map(|l| {
                if first_token(l) == Some("l") {
                    "l 1"
                } else {
                    l
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let opts = tobj::LoadOptions {
            single_index: true,
            triangulate: true,
            ignore_points: true,
            ignore_lines: true,
        };
        let (models, _) =
            tobj::load_obj_buf(&mut text.as_bytes(), &opts, |p| {
                match std::fs::read(dir.join(p)) {
                    Ok(b) => tobj::load_mtl_buf(&mut b.as_slice()),
                    Err(_) => Ok(Default::default()),
                }
            })
            .expect("tobj reads it");
        let mut raw = RawMesh::default();
        let complete = |f: &dyn Fn(&tobj::Mesh) -> usize| {
            models
                .iter()
                .all(|m| f(&m.mesh) == m.mesh.positions.len() / 3)
        };
        let all_normals = complete(&|m| m.normals.len() / 3);
        let all_uvs = complete(&|m| m.texcoords.len() / 2);
        let (mut normals, mut uvs) = (Vec::new(), Vec::new());
        for (src, model) in models.iter().enumerate() {
            let m = &model.mesh;
            let base = raw.positions.len() as u32;
            let p = m.positions.chunks_exact(3);
            raw.positions
                .extend(p.map(|p| DVec3::new(p[0], p[1], p[2])));
            if all_normals {
                let n = m.normals.chunks_exact(3);
                normals.extend(n.map(|n| DVec3::new(n[0], n[1], n[2])));
            }
            if all_uvs {
                let t = m.texcoords.chunks_exact(2);
                uvs.extend(t.map(|t| [t[0] as f32, 1.0 - t[1] as f32]));
            }
            for t in m.indices.chunks_exact(3) {
                raw.triangles.push([base + t[0], base + t[1], base + t[2]]);
                raw.tri_source.push(src as u32);
            }
            raw.sources.push(model.name.clone());
        }
        raw.normals = Some(normals).filter(|n| !n.is_empty());
        raw.uv_sets = vec![uvs].into_iter().filter(|u| !u.is_empty()).collect();
        raw
    }

    fn assert_same(ours: &RawMesh, theirs: &RawMesh, what: &str) {
        assert_eq!(ours.positions, theirs.positions, "{what}: positions");
        assert_eq!(ours.normals, theirs.normals, "{what}: normals");
        assert_eq!(ours.uv_sets, theirs.uv_sets, "{what}: uvs");
        assert_eq!(ours.triangles, theirs.triangles, "{what}: triangles");
        assert_eq!(
            ours.tri_source, theirs.tri_source,
            "{what}: sources of triangles"
        );
        assert_eq!(ours.sources, theirs.sources, "{what}: source names");
    }

    fn ours(path: &Path, text: &str) -> Result<RawMesh> {
        load(path, text.as_bytes(), None, &Resources::new(path, &[]))
    }

    #[test]
    fn real_obj_files_read_as_tobj_reads_them() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut files: Vec<std::path::PathBuf> = vec![
            root.join("scenes/cornell-box.obj"),
            root.join("scenes/table-and-chair.obj"),
        ];
        // Debian's assimp-testmodels and the shared scenes, where installed.
        for dir in [
            Path::new("/usr/share/assimp/models/OBJ"),
            &root.join("../shared/scenes/teapot"),
            &root.join("../shared/scenes/table-and-chair/oakChair"),
        ] {
            if let Ok(rd) = std::fs::read_dir(dir) {
                files.extend(
                    rd.flatten()
                        .map(|e| e.path())
                        .filter(|p| p.extension().is_some_and(|e| e == "obj")),
                );
            }
        }
        let mut compared = 0;
        for f in &files {
            let Ok(text) = std::fs::read_to_string(f) else {
                continue; // not UTF-8: refused by both (the loader's first check)
            };
            match ours(f, &text) {
                Ok(m) => {
                    assert_same(
                        &m,
                        &reference(&text, f.parent().unwrap()),
                        &f.display().to_string(),
                    );
                    compared += 1;
                }
                // Files the old pre-scan refused too (bad numbers, empty faces, empty
                // usemtl): each error names the file and its line.
                Err(e) => assert!(
                    matches!(&e, Error::Parse { line: Some(_), .. }),
                    "{}: {e}",
                    f.display()
                ),
            }
        }
        assert!(compared >= 2, "compared {compared} files");
    }

    /// A small generator of valid OBJ text: every statement kind the reader knows, corners in
    /// all four forms with positive and negative indices, polygons, objects, groups,
    /// weights, colours, comments, CRLF, tabs and odd spacing.
    fn generated(seed: u64) -> String {
        let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        let mut rnd = move |n: u64| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s % n
        };
        let (mut v, mut vt, mut vn) = (0u64, 0u64, 0u64);
        let mut out = String::new();
        let uv_mode = rnd(3); // 0: no vt, 1: every corner, 2: mixed
        let n_mode = rnd(3);
        // Colours on every vertex or none: tobj refuses a face on a vertex without one
        // after others had one, where we ignore colours.
        let colours = rnd(3) == 0;
        for _ in 0..(20 + rnd(200)) {
            let sp = [" ", "  ", "\t", " \t "][rnd(4) as usize];
            let eol = if rnd(5) == 0 { "\r\n" } else { "\n" };
            match rnd(14) {
                0..=3 => {
                    let w = match rnd(6) {
                        _ if colours => " 0.1 0.2 0.3".into(),
                        0 => format!("{sp}2.5"),
                        _ => String::new(),
                    };
                    let c = |r: u64| (r as f64 - 50.0) / 7.0;
                    out += &format!(
                        "v{sp}{}{sp}{} {}{w}{eol}",
                        c(rnd(100)),
                        c(rnd(100)),
                        c(rnd(100))
                    );
                    v += 1;
                }
                4 => {
                    out += &format!(
                        "vt {} {}{eol}",
                        rnd(100) as f64 / 99.0,
                        rnd(100) as f64 / 99.0
                    );
                    vt += 1;
                }
                5 => {
                    out += &format!("vn 0 {} 1{eol}", rnd(10));
                    vn += 1;
                }
                6 => out += &format!("{}{sp}part{}{eol}", ["o", "g"][rnd(2) as usize], rnd(3)),
                7 => out += &format!("# a comment{eol}"),
                8 => out += &format!("l 1 2 3{eol}"),
                9 => out += eol,
                _ if v >= 3 => {
                    let idx = |r: &mut dyn FnMut(u64) -> u64, n: u64| -> String {
                        let i = 1 + r(n);
                        if r(4) == 0 {
                            format!("-{}", n - i + 1)
                        } else {
                            i.to_string()
                        }
                    };
                    out += "f";
                    for _ in 0..(1 + rnd(6)) {
                        // Small index ranges, so corners repeat and are shared.
                        let a = idx(&mut rnd, v.min(8));
                        let t = (uv_mode == 1 || (uv_mode == 2 && rnd(2) == 0)) && vt > 0;
                        let n = (n_mode == 1 || (n_mode == 2 && rnd(2) == 0)) && vn > 0;
                        out += sp;
                        out += &match (t, n) {
                            (false, false) => a,
                            (true, false) => format!("{a}/{}", idx(&mut rnd, vt)),
                            (false, true) => format!("{a}//{}", idx(&mut rnd, vn)),
                            (true, true) => {
                                format!("{a}/{}/{}", idx(&mut rnd, vt), idx(&mut rnd, vn))
                            }
                        };
                    }
                    out += eol;
                }
                _ => {}
            }
        }
        out
    }

    #[test]
    fn generated_obj_files_read_as_tobj_reads_them() {
        let path = Path::new("generated.obj");
        let mut with_triangles = 0;
        for seed in 0..400 {
            let text = generated(seed);
            // Negative indices resolve against the statements so far, so a generated one
            // may point before the first: both readers refuse those (tobj by a panic-free
            // error, ours naming the line); compare only what both read.
            let theirs = std::panic::catch_unwind(|| reference(&text, Path::new(".")));
            match (ours(path, &text), theirs) {
                (Ok(m), Ok(r)) => {
                    with_triangles += usize::from(!m.triangles.is_empty());
                    assert_same(&m, &r, &format!("seed {seed}:\n{text}"));
                }
                (Err(e), _) => assert!(
                    matches!(&e, Error::Parse { line: Some(_), .. }),
                    "seed {seed}: {e}"
                ),
                (Ok(_), Err(_)) => panic!("seed {seed}: tobj refused what we read:\n{text}"),
            }
        }
        assert!(
            with_triangles > 200,
            "{with_triangles} generated files had triangles"
        );
    }

    #[test]
    fn polylines_add_no_surface_and_errors_name_their_line() {
        let p = Path::new("lines.obj");
        let cube = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n";
        let m = ours(p, &format!("{cube}l 1 2 3 4 1\nf 1 2 3\n")).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        for (text, line, msg) in [
            (format!("{cube}v 1 2\n"), 5, "vertex needs 3 coordinates"),
            (format!("{cube}v 1 2 3 4 5\n"), 5, "5 values"),
            (format!("{cube}v 1 2 3 0\n"), 5, "w is 0"),
            (
                format!("{cube}vt 0.5\n"),
                5,
                "texture coordinate needs 2 numbers",
            ),
            (format!("\n{cube}vn 0 x 1\n"), 6, "'x' is not a number"),
            (format!("{cube}f 1 2 3///1\n"), 5, "more than three indices"),
            (format!("{cube}vt 0 0\nf 1 /1 3\n"), 6, "no vertex index"),
            (format!("{cube}f 1 2 -5\n"), 5, "index -5 is out of range"),
            (
                format!("{cube}usemtl\nf 1 2 3\n"),
                5,
                "usemtl needs a material name",
            ),
        ] {
            match ours(p, &text) {
                Err(Error::Parse {
                    line: l, message, ..
                }) => {
                    assert_eq!(l, Some(line), "{message}");
                    assert!(message.contains(msg), "{message}");
                }
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }
}
