//! The light description (`--lights FILE`, TOML). This format is a contract other tools
//! write; keys are only ever added:
//!
//! ```toml
//! ambient = [0.2, 0.2, 0.2]      # I_A, RGB (default [0, 0, 0])
//! beta = 0.3                     # β in [0,1]; default 0: invisible lights contribute nothing
//! [[light]]                      # one table per light
//! position = [0.0, 0.0, 2.5]     # scene coordinates, like the mesh
//! intensity = [4.0, 4.0, 3.5]    # I_j, RGB
//! ```
//!
//! Extension: a light with `type = "directional"` and `direction = [x, y, z]` (the direction the
//! light travels, in scene coordinates) instead of `position` is a light at infinity: its term is
//! `I_j cos α_j` with no 1/r² falloff, and its shadow rays are unbounded. `type = "point"` is the
//! default.

use crate::error::{Error, Result};
pub use crate::model::light::{Light, LightKind, Lights};
use glam::DVec3;
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileLights {
    ambient: Option<[f64; 3]>,
    beta: Option<f64>,
    #[serde(default)]
    light: Vec<FileLight>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileLight {
    #[serde(rename = "type")]
    kind: Option<String>,
    position: Option<[f64; 3]>,
    direction: Option<[f64; 3]>,
    intensity: Option<[f64; 3]>,
}

impl Lights {
    /// Read and validate a lights file. Every error names the file and the key.
    pub fn load(path: &Path) -> Result<Lights> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Lights::parse(path, &text)
    }

    /// Parse lights from TOML text (`path` is for messages).
    pub fn parse(path: &Path, text: &str) -> Result<Lights> {
        let f: FileLights = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            Error::parse(path, line, e.message().trim().to_string())
        })?;
        let bad = |key: String, msg: &str| Error::parse(path, None, format!("{key}: {msg}"));
        let finite3 = |key: String, v: [f64; 3]| -> Result<[f64; 3]> {
            if v.iter().all(|x| x.is_finite()) {
                Ok(v)
            } else {
                Err(bad(key, "must be finite numbers"))
            }
        };
        let ambient = finite3("ambient".into(), f.ambient.unwrap_or([0.0; 3]))?;
        if ambient.iter().any(|&x| x < 0.0) {
            return Err(bad("ambient".into(), "must not be negative"));
        }
        let beta = f.beta.unwrap_or(0.0);
        if !(0.0..=1.0).contains(&beta) {
            return Err(bad(
                "beta".into(),
                &format!("must be in [0, 1], got {beta}"),
            ));
        }
        let mut lights = Vec::with_capacity(f.light.len());
        for (i, l) in f.light.into_iter().enumerate() {
            let key = |k: &str| format!("light[{i}].{k}");
            let intensity = finite3(
                key("intensity"),
                l.intensity
                    .ok_or_else(|| bad(key("intensity"), "missing"))?,
            )?;
            if intensity.iter().any(|&x| x < 0.0) {
                return Err(bad(key("intensity"), "must not be negative"));
            }
            let kind = match l.kind.as_deref().unwrap_or("point") {
                "point" => {
                    if l.direction.is_some() {
                        return Err(bad(
                            key("direction"),
                            "only directional lights have a direction",
                        ));
                    }
                    LightKind::Point(DVec3::from(finite3(
                        key("position"),
                        l.position.ok_or_else(|| bad(key("position"), "missing"))?,
                    )?))
                }
                "directional" => {
                    if l.position.is_some() {
                        return Err(bad(
                            key("position"),
                            "a directional light has a direction, not a position",
                        ));
                    }
                    let d = DVec3::from(finite3(
                        key("direction"),
                        l.direction
                            .ok_or_else(|| bad(key("direction"), "missing"))?,
                    )?);
                    if d.length_squared() == 0.0 {
                        return Err(bad(key("direction"), "must not be zero"));
                    }
                    LightKind::Directional(d.normalize())
                }
                other => {
                    return Err(bad(
                        key("type"),
                        &format!("unknown light type '{other}' (expected point or directional)"),
                    ));
                }
            };
            lights.push(Light { kind, intensity });
        }
        Ok(Lights {
            ambient,
            beta,
            lights,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Lights> {
        Lights::parse(Path::new("l.toml"), s)
    }

    #[test]
    fn contract_example_parses() {
        let l = parse(
            "ambient = [0.2, 0.2, 0.2]\nbeta = 0.3\n[[light]]\nposition = [0.0, 0.0, 2.5]\nintensity = [4.0, 4.0, 3.5]\n",
        )
        .unwrap();
        assert_eq!(l.beta, 0.3);
        assert_eq!(
            l.lights[0].kind,
            LightKind::Point(DVec3::new(0.0, 0.0, 2.5))
        );
    }

    #[test]
    fn errors_name_file_and_key() {
        for (src, key) in [
            (
                "[[light]]\nintensity = [1.0, 1.0, 1.0]\n",
                "light[0].position",
            ),
            (
                "[[light]]\nposition = [0.0, 0.0, 1.0]\nintensity = [1.0, -1.0, 1.0]\n",
                "light[0].intensity",
            ),
            ("beta = 1.5\n", "beta"),
            ("beta = nan\n", "beta"),
            ("ambient = [0.1, 0.1]\n", "l.toml"),
            ("colour = 1\n", "colour"),
        ] {
            let e = parse(src).unwrap_err().to_string();
            assert!(e.contains("l.toml") && e.contains(key), "{src:?}: {e}");
        }
    }
}
