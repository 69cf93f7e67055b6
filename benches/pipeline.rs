//! The pipeline end to end: a full bake of the bundled table-and-chair scene (per-vertex
//! patches, a small sample count so one iteration takes well under a second) and the
//! acceleration-structure builds (BVH, and Embree when this build has it).
//!
//! Compiles and runs without Embree too (`--no-default-features`): then the Embree cases are
//! skipped with a note.
//!
//! `cargo bench --bench pipeline -- --warm-up-time 1 --measurement-time 5`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use obscurance::backend::{self, BackendKind, bvh::Bvh};
use obscurance::bake::{self, BakeParams, Control};
use obscurance::patch::{vertex_normals, vertex_patches};
use obscurance::scene::Mesh;
use std::hint::black_box;

fn scene() -> Mesh {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/table-and-chair.obj");
    Mesh::load(path.as_ref()).unwrap_or_else(|e| panic!("the pipeline bench needs {path}: {e}"))
}

fn bake(c: &mut Criterion) {
    let mesh = scene();
    let patches = vertex_patches(&mesh, &vertex_normals(&mesh));
    let params = BakeParams {
        samples: 16,
        ..BakeParams::production()
    };
    let mut g = c.benchmark_group("bake-table-and-chair-16spp");
    g.sample_size(10);
    g.throughput(Throughput::Elements(patches.len() as u64));
    let kinds = backend::available();
    if !kinds.contains(&BackendKind::Embree) {
        eprintln!("pipeline: this build has no Embree; baking with the BVH only");
    }
    for kind in kinds {
        let tracer =
            backend::build(kind, &mesh).unwrap_or_else(|e| panic!("building {kind:?}: {e}"));
        g.bench_function(tracer.name(), |b| {
            b.iter(|| {
                let out = bake::trace_patches(
                    tracer.as_ref(),
                    &mesh,
                    &patches,
                    &params,
                    &Control::default(),
                )
                .unwrap_or_else(|e| panic!("bake: {e}"));
                black_box(out.stats.rays_traced)
            })
        });
    }
    g.finish();
}

fn build(c: &mut Criterion) {
    let mesh = scene();
    let mut g = c.benchmark_group("build-table-and-chair");
    g.sample_size(10);
    g.throughput(Throughput::Elements(mesh.triangle_count() as u64));
    g.bench_function("bvh", |b| b.iter(|| black_box(Bvh::build(&mesh))));
    if backend::available().contains(&BackendKind::Embree) {
        g.bench_function("embree", |b| {
            b.iter(|| {
                black_box(
                    backend::build(BackendKind::Embree, &mesh)
                        .unwrap_or_else(|e| panic!("embree build: {e}")),
                )
            })
        });
    }
    g.finish();
}

/// plotters is built with `ab_glyph` (for `obscurance bench`), so criterion's plots need the
/// font registered; without it they are skipped rather than panicking.
#[cfg(embree)]
fn config() -> Criterion {
    if obscurance::bench::plot::font_ready() {
        Criterion::default()
    } else {
        eprintln!(
            "pipeline: {} missing: criterion plots off",
            obscurance::bench::plot::FONT
        );
        Criterion::default().without_plots()
    }
}

/// Without Embree this build has no `bench` module (for now), so no plot font either.
#[cfg(not(embree))]
fn config() -> Criterion {
    Criterion::default().without_plots()
}

criterion_group! {
    name = benches;
    config = config();
    targets = bake, build
}
criterion_main!(benches);
