//! Bake one scene file into a folder: load → prepare → trace → light → write, with timings.

use super::{BakeOptions, Known, Opened, check_output_dir, light, open_scene, write_outputs_keyed};
use crate::bake::{Control, trace_patch_ids};
use crate::baked::{Baked, Counters};
use crate::error::Result;
use crate::model::Estimate;
use crate::model::extras::Extra;
use crate::output::report::{Report, Timings, UpdateReport};
use crate::patch::{Prepared, patch_keys};
use std::path::Path;
use std::time::Instant;

/// Bake one scene file into `out_dir`: the whole pipeline, with timings, returning the report
/// that was also written as `report.json`.
pub fn bake_scene(
    scene: &Path,
    out_dir: &Path,
    opts: &BakeOptions,
    control: &Control,
) -> Result<Report> {
    let t0 = Instant::now();
    opts.params.validate()?;
    check_output_dir(out_dir)?;
    let Opened {
        mesh,
        tracer,
        prepared,
        seconds: [t_load, t_build, t_patches],
    } = open_scene(scene, opts, control)?;

    // The sample keys once, for the trace and for the writers (the cache records them, the
    // report counts their collisions), not once in each: about 30 ms apiece on a million texels.
    let keys = patch_keys(&mesh, &prepared.patches);
    // The inside-out check (geometry only) beside the trace: a bake on fewer threads than
    // cores leaves it a core; on all of them it is a job among the trace's.
    let (traced, inside_out) = rayon::join(
        || {
            trace_patch_ids(
                tracer.as_ref(),
                &mesh,
                &prepared.patches,
                Some(&keys.keys),
                &opts.params,
                control,
            )
        },
        || crate::patch::inside_out_parts(&mesh),
    );
    let traced = traced?;
    finish(
        &mesh,
        tracer.as_ref(),
        prepared,
        (traced.estimates, traced.stats, traced.extras),
        opts,
        out_dir,
        control,
        (t0, [t_load, t_build, t_patches]),
        None,
        Known {
            keys,
            inside_out: Some(inside_out),
        },
    )
}

/// The end of a bake (and of an update): the [`Baked`] value of `prepared` and its estimates,
/// light if asked, write every output, then report.json with the timings (`t0` and the load,
/// build and patch seconds) and `update`. `keys`: the patches' sample keys, which the caller
/// traced with.
#[allow(clippy::too_many_arguments)]
pub(super) fn finish(
    mesh: &crate::scene::Mesh,
    tracer: &dyn crate::backend::Backend,
    prepared: Prepared,
    (estimates, stats, extras): (Vec<Estimate>, Counters, Option<Vec<Extra>>),
    opts: &BakeOptions,
    out_dir: &Path,
    control: &Control,
    (t0, [t_load, t_build, t_patches]): (Instant, [f64; 3]),
    mut update: Option<UpdateReport>,
    known: Known,
) -> Result<Report> {
    // The writers describe the split mesh when the lightmap's UVs were generated (same
    // triangles in the same order, so the tracer and the lighting keep the loaded `mesh`).
    let atlas = prepared.atlas.clone();
    let out_mesh = atlas.as_ref().map_or(mesh, |g| &g.mesh);
    let baked = &Baked::new(prepared, estimates, &opts.params, stats).with_extras(extras);
    let t = Instant::now();
    let lit = match &opts.lights {
        Some(lights) => {
            if let Some(u) = update.as_mut() {
                u.relit_all = true;
            }
            Some(light(tracer, mesh, baked, lights, &opts.params, control)?)
        }
        None => None,
    };
    let t_light = t.elapsed().as_secs_f64();

    let t = Instant::now();
    control.set_phase(crate::bake::Phase::Writing);
    // Previews show the receivers alone (their hits index `mesh`); the report names the
    // whole tracer.
    let preview = tracer.mesh_only().unwrap_or(tracer);
    // Keys are of file coordinates (`Mesh::to_file`), and the split mesh keeps the loaded
    // one's shift (`split_vertices`): the keys hold for it.
    debug_assert_eq!(out_mesh.shift, mesh.shift);
    let mut report =
        write_outputs_keyed(out_mesh, preview, baked, lit.as_ref(), opts, out_dir, known)?;
    report.backend.description = tracer.describe();
    report.timings = Timings {
        load: t_load,
        build: t_build,
        patches: t_patches,
        trace: baked.stats.trace_seconds,
        light: t_light,
        write: t.elapsed().as_secs_f64(),
        total: t0.elapsed().as_secs_f64(),
    };
    report.update = update;
    report.write(&out_dir.join("report.json"))?;
    Ok(report)
}
