//! The probe CSV (`obscurance probe`'s stdout): one row per point, in input order, with
//! header `index,w,w_stderr,samples` and, when lights were given, `r,g,b`. A contract: columns
//! are only ever added.
//!
//! May use: `model` (estimates).

use crate::model::Estimate;

/// The whole CSV, built before anything is printed so an error never leaves partial output.
pub fn csv(estimates: &[Estimate], rgb: Option<&[[f32; 3]]>) -> String {
    let mut csv = String::with_capacity(48 * estimates.len() + 32);
    csv.push_str(if rgb.is_some() {
        "index,w,w_stderr,samples,r,g,b\n"
    } else {
        "index,w,w_stderr,samples\n"
    });
    for (i, e) in estimates.iter().enumerate() {
        csv.push_str(&format!("{i},{},{},{}", e.w, e.stderr, e.samples));
        if let Some(c) = rgb {
            csv.push_str(&format!(",{},{},{}", c[i][0], c[i][1], c[i][2]));
        }
        csv.push('\n');
    }
    csv
}
