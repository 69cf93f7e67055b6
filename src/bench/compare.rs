//! `obscurance bench compare OLD.json NEW.json`: the rows two `bench.json` files share, side by
//! side as ratios, and which got worse beyond a threshold. Reads the files as plain JSON, so a
//! report from an older or newer build (fields added) still compares.
//!
//! Rows are matched on their identifying fields; what is compared per section:
//!
//! | section | key | measure | better |
//! | --- | --- | --- | --- |
//! | kernels | scene, backend, preset, robust, query, api, width, threads | `mrays_per_s` | higher |
//! | builds | scene, backend, preset, threads | `build_seconds` | lower |
//! | pipeline | scene, backend, threads | `bake_mrays_per_s` | higher |
//! | convergence | scene, backend, sampler, samples (or `error_target`) | `rmse` | lower |
//! | relight | scene, patches, samples | `relight_seconds` | lower |
//! | update | scene, object, patches, samples | `update_seconds` | lower |
//!
//! The first three, relight and update are throughput rows ("slower"), convergence error rows
//! ("worse"). A kernel row from a file older than the `api` field gets the api its call had
//! then (width 1 `single`, Embree `packet`, the BVH's batches `batch`), so it still matches.

use crate::error::{Error, Result};
use serde_json::Value;
use std::path::Path;

/// One section's matching and measure.
struct Section {
    name: &'static str,
    key: &'static [&'static str],
    measure: &'static str,
    higher_is_better: bool,
    /// `true`: a throughput or time row; `false`: an error row.
    speed: bool,
}

const SECTIONS: [Section; 6] = [
    Section {
        name: "kernels",
        key: &[
            "scene", "backend", "preset", "robust", "query", "api", "width", "threads",
        ],
        measure: "mrays_per_s",
        higher_is_better: true,
        speed: true,
    },
    Section {
        name: "builds",
        key: &["scene", "backend", "preset", "threads"],
        measure: "build_seconds",
        higher_is_better: false,
        speed: true,
    },
    Section {
        name: "pipeline",
        key: &["scene", "backend", "threads"],
        measure: "bake_mrays_per_s",
        higher_is_better: true,
        speed: true,
    },
    Section {
        name: "convergence",
        key: &["scene", "backend", "sampler", "error_target", "samples"],
        measure: "rmse",
        higher_is_better: false,
        speed: false,
    },
    Section {
        name: "relight",
        key: &["scene", "patches", "samples"],
        measure: "relight_seconds",
        higher_is_better: false,
        speed: true,
    },
    Section {
        name: "update",
        key: &["scene", "object", "patches", "samples"],
        measure: "update_seconds",
        higher_is_better: false,
        speed: true,
    },
];

/// A row present in both files.
#[derive(Clone, Debug)]
pub struct Pair {
    pub section: &'static str,
    /// The identifying fields, `k=v` joined by spaces.
    pub key: String,
    pub measure: &'static str,
    pub old: f64,
    pub new: f64,
    /// new / old.
    pub ratio: f64,
    /// Got slower (throughput rows) or worse (error rows) by more than the threshold.
    pub regressed: bool,
    /// A throughput or time row (else an error row).
    pub speed: bool,
}

/// What [`compare`] found.
#[derive(Clone, Debug, Default)]
pub struct Comparison {
    pub pairs: Vec<Pair>,
    /// Rows only in the old file: section and key.
    pub only_old: Vec<(String, String)>,
    /// Rows only in the new file.
    pub only_new: Vec<(String, String)>,
}

impl Comparison {
    /// Whether any shared row regressed.
    pub fn regressed(&self) -> bool {
        self.pairs.iter().any(|p| p.regressed)
    }
}

/// Read a bench.json; a file that is not one is an error naming it.
pub fn read(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let v: Value = serde_json::from_slice(&bytes)
        .map_err(|e| Error::parse(path, Some(e.line()), format!("not JSON: {e}")))?;
    if !v.get("kernels").is_some_and(Value::is_array) {
        return Err(Error::parse(
            path,
            None,
            "not a bench.json (no `kernels` list)",
        ));
    }
    Ok(v)
}

fn key_of(row: &Value, fields: &[&str]) -> String {
    fields
        .iter()
        .filter_map(|f| {
            let v = row.get(*f)?;
            (!v.is_null()).then(|| match v {
                Value::String(s) => format!("{f}={s}"),
                other => format!("{f}={other}"),
            })
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// A kernel row of a file older than the `api` field, with the api its call had then.
fn with_api(row: &Value) -> Value {
    let mut r = row.clone();
    let api = match (
        row.get("width").and_then(Value::as_u64),
        row.get("backend").and_then(Value::as_str),
    ) {
        (Some(1), _) => "single",
        (_, Some("embree")) => "packet",
        _ => "batch",
    };
    if let Value::Object(m) = &mut r {
        m.insert("api".into(), Value::String(api.into()));
    }
    r
}

fn rows<'a>(v: &'a Value, section: &str) -> &'a [Value] {
    v.get(section)
        .and_then(Value::as_array)
        .map_or(&[], Vec::as_slice)
}

/// Match the rows of `old` and `new`; a shared row regressed when its measure moved the wrong
/// way by more than `threshold` (0.1 = 10 %).
pub fn compare(old: &Value, new: &Value, threshold: f64) -> Comparison {
    let mut c = Comparison::default();
    for s in &SECTIONS {
        // Adaptive convergence rows are keyed by their target: their sample count is measured.
        let key = |r: &Value| {
            if s.name == "convergence" && r.get("error_target").is_some_and(|e| !e.is_null()) {
                key_of(r, &s.key[..4])
            } else if s.name == "kernels" && r.get("api").is_none() {
                key_of(&with_api(r), s.key)
            } else {
                key_of(r, s.key)
            }
        };
        let (o, n) = (rows(old, s.name), rows(new, s.name));
        let new_keys: Vec<String> = n.iter().map(key).collect();
        let old_keys: Vec<String> = o.iter().map(key).collect();
        for (ro, ko) in o.iter().zip(&old_keys) {
            let Some(i) = new_keys.iter().position(|k| k == ko) else {
                c.only_old.push((s.name.into(), ko.clone()));
                continue;
            };
            let (Some(a), Some(b)) = (
                ro.get(s.measure).and_then(Value::as_f64),
                n[i].get(s.measure).and_then(Value::as_f64),
            ) else {
                continue;
            };
            let ratio = if a == 0.0 {
                if b == 0.0 { 1.0 } else { f64::INFINITY }
            } else {
                b / a
            };
            let regressed = if s.higher_is_better {
                ratio < 1.0 - threshold
            } else {
                ratio > 1.0 + threshold
            };
            c.pairs.push(Pair {
                section: s.name,
                key: ko.clone(),
                measure: s.measure,
                old: a,
                new: b,
                ratio,
                regressed,
                speed: s.speed,
            });
        }
        for kn in &new_keys {
            if !old_keys.contains(kn) {
                c.only_new.push((s.name.into(), kn.clone()));
            }
        }
    }
    c
}

/// The comparison as text: one line per shared row, then the one-sided rows and a verdict.
pub fn text(c: &Comparison, threshold: f64) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    for p in &c.pairs {
        let flag = match (p.regressed, p.speed) {
            (true, true) => "  SLOWER",
            (true, false) => "  WORSE",
            _ => "",
        };
        let _ = writeln!(
            s,
            "{:<12} {:<15} {:>12.4e} -> {:>12.4e}  x{:<7.3} {}{flag}",
            p.section, p.measure, p.old, p.new, p.ratio, p.key
        );
    }
    for (sec, k) in &c.only_old {
        let _ = writeln!(s, "only in old: {sec}: {k}");
    }
    for (sec, k) in &c.only_new {
        let _ = writeln!(s, "only in new: {sec}: {k}");
    }
    let worse = c.pairs.iter().filter(|p| p.regressed).count();
    let _ = writeln!(
        s,
        "{} shared rows, {worse} beyond the threshold of {:.0} %; {} only in old, {} only in new",
        c.pairs.len(),
        100.0 * threshold,
        c.only_old.len(),
        c.only_new.len()
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// A file from before the `api` field still compares: its rows get the api their call
    /// had then, so they match the new rows of the same call and not the new stream rows.
    #[test]
    fn kernel_rows_without_api_match_the_call_they_timed() {
        let row = |backend: &str, width: u64, api: Option<&str>, m: f64| {
            let mut r = json!({
                "scene": "s", "backend": backend, "preset": null, "robust": true,
                "query": "occluded", "width": width, "threads": 1, "mrays_per_s": m,
            });
            if let Some(a) = api {
                r["api"] = json!(a);
            }
            r
        };
        let old = json!({ "kernels": [
            row("embree", 16, None, 10.0),
            row("embree", 1, None, 5.0),
            row("bvh", 64, None, 12.0),
        ]});
        let new = json!({ "kernels": [
            row("embree", 16, Some("packet"), 10.0),
            row("embree", 1, Some("single"), 5.0),
            row("bvh", 64, Some("batch"), 12.0),
            row("embree", 64, Some("stream"), 14.0),
        ]});
        let c = compare(&old, &new, 0.1);
        assert_eq!(c.pairs.len(), 3, "{:?}", c.pairs);
        assert!(c.pairs.iter().all(|p| p.ratio == 1.0));
        assert!(c.only_old.is_empty());
        assert_eq!(c.only_new.len(), 1);
        assert!(c.only_new[0].1.contains("api=stream"), "{:?}", c.only_new);
    }
}
