//! An edit re-baked incrementally (`bake --update`) against a full bake of the edited scene:
//! one object of an OBJ moved, rays and seconds of both, and whether the update's files came
//! out byte-identical. The bundled room measures the case (the small chair moved 40 cm
//! with L_max = 50 cm); a user's OBJ with several objects moves its smallest object by 2 % of
//! the scene's diagonal at the run's L_max.

use super::*;
use crate::job::{BakeOptions, measure_update};
use crate::patch::Target;
use std::fmt::Write as _;

/// A full bake of an edited scene against an update of the bake before the edit.
#[derive(Clone, Debug, serde::Serialize)]
pub struct UpdateRow {
    pub scene: String,
    /// The scene file measured (see `RelightRow::scene_path`).
    pub scene_path: Option<String>,
    /// The OBJ object moved, and by how much along x (scene units).
    pub object: String,
    pub moved_by: f64,
    pub lmax: f64,
    pub patches: u64,
    pub samples: u32,
    pub full_rays: u64,
    pub update_rays: u64,
    pub patches_retraced: u64,
    pub triangles_changed: u64,
    pub full_seconds: f64,
    pub update_seconds: f64,
    /// full_seconds / update_seconds.
    pub speedup: f64,
    /// Every output of the update but report.json equals the full bake's, byte for byte.
    pub identical: bool,
}

/// `text` (an OBJ) with the `v` statements that follow `o object` (up to the next `o`) moved by
/// `dx` along x; `None` when no such object has a vertex. OBJ indices are global, so only the
/// positions change, never the faces.
pub fn move_object(text: &str, object: &str, dx: f64) -> Option<String> {
    let mut out = String::with_capacity(text.len());
    let mut current = "";
    let mut moved = 0usize;
    for line in text.lines() {
        if let Some(n) = line.strip_prefix("o ") {
            current = n.trim();
        }
        let coords = line
            .strip_prefix("v ")
            .filter(|_| current == object)
            .map(|rest| {
                rest.split_whitespace()
                    .map(str::parse::<f64>)
                    .collect::<std::result::Result<Vec<_>, _>>()
            });
        match coords {
            Some(Ok(c)) if c.len() >= 3 => {
                moved += 1;
                let _ = write!(out, "v {:.6} {:.6} {:.6}", c[0] + dx, c[1], c[2]);
                for w in &c[3..] {
                    let _ = write!(out, " {w:.6}");
                }
                out.push('\n');
            }
            _ => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    (moved > 0).then_some(out)
}

/// The object of an OBJ with the fewest `v` statements, when it has at least two objects.
fn smallest_object(text: &str) -> Option<String> {
    let mut counts: Vec<(String, usize)> = Vec::new();
    for line in text.lines() {
        if let Some(n) = line.strip_prefix("o ") {
            counts.push((n.trim().to_string(), 0));
        } else if line.starts_with("v ")
            && let Some(last) = counts.last_mut()
        {
            last.1 += 1;
        }
    }
    counts.retain(|(_, n)| *n > 0);
    if counts.len() < 2 {
        return None;
    }
    counts
        .into_iter()
        .min_by(|a, b| a.1.cmp(&b.1).then_with(|| a.0.cmp(&b.0)))
        .map(|(name, _)| name)
}

/// Measure one scene's update row, or say in `notes` why it has none. `work` holds the edited
/// copy and the three bakes (removed afterwards).
pub(super) fn update(
    s: &BenchScene,
    quick: bool,
    work: &Path,
    notes: &mut Vec<String>,
) -> Result<Option<UpdateRow>> {
    let Some(path) = s.path.as_deref().map(Path::new) else {
        return Ok(None);
    };
    let is_obj = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    let text = match is_obj.then(|| std::fs::read_to_string(path)) {
        Some(Ok(t)) => t,
        Some(Err(e)) => return Err(Error::io(path, e)),
        None => {
            notes.push(format!(
                "update: {} skipped (the edit moves an OBJ object; not an OBJ)",
                s.name
            ));
            return Ok(None);
        }
    };
    let diagonal = f64::from((s.mesh.bounds_max - s.mesh.bounds_min).length());
    let (object, dx, lmax) = if s.name == "table-and-chair" {
        ("chair".to_string(), 40.0, 50.0)
    } else {
        match smallest_object(&text) {
            Some(o) => (o, 0.02 * diagonal, s.params.lmax_for(&s.mesh)),
            None => {
                notes.push(format!(
                    "update: {} skipped (needs an OBJ with at least two objects)",
                    s.name
                ));
                return Ok(None);
            }
        }
    };
    let Some(edited) = move_object(&text, &object, dx) else {
        return Ok(None);
    };
    std::fs::create_dir_all(work).map_err(|e| Error::io(work, e))?;
    // The edited copy sits beside the original's name in `work`; an OBJ's mtllib, if any, is
    // not copied (the bake reads geometry only).
    let after = work.join(format!("{}-edited.obj", s.name));
    crate::output::write_atomic(&after, edited.as_bytes())?;
    let mut opts = BakeOptions::preview();
    opts.params = s.params.clone();
    opts.params.lmax = Some(lmax);
    opts.params.samples = if quick { 16 } else { 64 };
    opts.preview = false;
    opts.target = Target::Vertex;
    let m = measure_update(path, &after, work, &opts);
    let _ = std::fs::remove_dir_all(work);
    let m = m?;
    Ok(Some(UpdateRow {
        scene: s.name.clone(),
        scene_path: s.path.clone(),
        object,
        moved_by: dx,
        lmax,
        patches: m.patches,
        samples: opts.params.samples,
        full_rays: m.full_rays,
        update_rays: m.update_rays,
        patches_retraced: m.patches_retraced,
        triangles_changed: m.triangles_changed,
        full_seconds: m.full_seconds,
        update_seconds: m.update_seconds,
        speedup: m.full_seconds / m.update_seconds.max(1e-12),
        identical: m.identical,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_an_object_changes_only_its_vertices() {
        let obj = "o a\nv 0 0 0\nv 1 0 0\nf 1 2 1\no b\nv 2 0 0\nv 3 1 2\nf 3 4 3\n";
        let moved = move_object(obj, "b", 0.5).expect("object b has vertices");
        assert_eq!(
            moved,
            "o a\nv 0 0 0\nv 1 0 0\nf 1 2 1\no b\nv 2.500000 0.000000 0.000000\nv 3.500000 1.000000 2.000000\nf 3 4 3\n"
        );
        assert!(move_object(obj, "c", 1.0).is_none());
        assert_eq!(smallest_object(obj).as_deref(), Some("a"));
        assert_eq!(smallest_object("o a\nv 0 0 0\n"), None);
    }
}
