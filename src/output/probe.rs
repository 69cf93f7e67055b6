//! The probe CSV (`obscurance probe`'s stdout): one row per point, in input order, with
//! header `index,w,w_stderr,samples`, then `r,g,b` when lights were given, `bx,by,bz` (the
//! bent normal, scene coordinates) with `--bent-normals`, and `wr,wg,wb` (the colour-bleeding
//! obscurance) with `--albedo`. A contract: columns are only ever added, in that order.
//!
//! May use: `model` (estimates).

use crate::model::Estimate;
use crate::model::extras::Extra;

/// The whole CSV, built before anything is printed so an error never leaves partial output.
pub fn csv(estimates: &[Estimate], rgb: Option<&[[f32; 3]]>) -> String {
    csv_with(estimates, rgb, None, None)
}

/// [`csv`] with the bent-normal columns (`bent`) and the W_c columns (`albedo`), each from
/// the patches' [`Extra`]s when given.
pub fn csv_with(
    estimates: &[Estimate],
    rgb: Option<&[[f32; 3]]>,
    bent: Option<&[Extra]>,
    albedo: Option<&[Extra]>,
) -> String {
    let mut csv = String::with_capacity(96 * estimates.len() + 64);
    csv.push_str("index,w,w_stderr,samples");
    for (on, cols) in [
        (rgb.is_some(), ",r,g,b"),
        (bent.is_some(), ",bx,by,bz"),
        (albedo.is_some(), ",wr,wg,wb"),
    ] {
        if on {
            csv.push_str(cols);
        }
    }
    csv.push('\n');
    let triple =
        |csv: &mut String, c: [f32; 3]| csv.push_str(&format!(",{},{},{}", c[0], c[1], c[2]));
    for (i, e) in estimates.iter().enumerate() {
        csv.push_str(&format!("{i},{},{},{}", e.w, e.stderr, e.samples));
        if let Some(c) = rgb {
            triple(&mut csv, c[i]);
        }
        if let Some(x) = bent {
            triple(&mut csv, x[i].bent);
        }
        if let Some(x) = albedo {
            triple(&mut csv, x[i].albedo);
        }
        csv.push('\n');
    }
    csv
}
