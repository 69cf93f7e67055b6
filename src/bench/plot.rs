//! The error-versus-time plot: RMS error of w against trace seconds, log-log, one panel per
//! scene and one curve per backend × sampler, as SVG and PNG (plotters; the PNG is drawn into
//! memory and encoded with `png`).
//!
//! Text uses DejaVu Sans read at run time ([`FONT`], Debian's fonts-dejavu-core): no system
//! font library is linked. Without the font the plots are drawn without any text.

use super::ConvergenceRow;
use crate::error::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// The font file the labels are drawn with.
pub const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

const PANEL_W: u32 = 520;
const HEIGHT: u32 = 460;

/// Register [`FONT`] with plotters once, as `sans-serif`; whether text can be drawn. plotters
/// is built with `ab_glyph`, so any plotters text in the process (criterion's plots too) needs
/// a registered font.
pub fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        let Ok(bytes) = std::fs::read(FONT) else {
            return false;
        };
        // plotters keeps fonts for the life of the process: leaking this one buffer is that.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
    })
}

/// Write `convergence.svg` and `convergence.png` into `dir`. Returns remarks.
pub fn write_convergence(rows: &[ConvergenceRow], dir: &Path) -> Result<Vec<String>> {
    let mut notes = Vec::new();
    let text = font_ready();
    if !text {
        notes.push(format!(
            "font {FONT} not found or unreadable (fonts-dejavu-core): plots drawn without text"
        ));
    }
    let scenes = scenes_of(rows);
    let width = PANEL_W * scenes.len().max(1) as u32;
    let svg_path = dir.join("convergence.svg");
    let svg = convergence_svg(rows).map_err(|e| plot_error(&svg_path, e))?;
    crate::output::write_atomic(&svg_path, svg.as_bytes())?;

    let png_path = dir.join("convergence.png");
    let mut rgb = vec![0u8; (width * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, HEIGHT)).into_drawing_area();
        draw(&root, rows, &scenes, text).map_err(|e| plot_error(&png_path, e))?;
        root.present()
            .map_err(|e| plot_error(&png_path, e.to_string()))?;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width, HEIGHT);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| plot_error(&png_path, e.to_string()))?;
        w.write_image_data(&rgb)
            .map_err(|e| plot_error(&png_path, e.to_string()))?;
    }
    crate::output::write_atomic(&png_path, &bytes)?;
    Ok(notes)
}

/// The scenes of `rows`, in order of first appearance.
fn scenes_of(rows: &[ConvergenceRow]) -> Vec<&str> {
    let mut scenes: Vec<&str> = Vec::new();
    for r in rows {
        if !scenes.contains(&r.scene.as_str()) {
            scenes.push(&r.scene);
        }
    }
    scenes
}

/// The error-versus-time plot as an SVG document (what `convergence.svg` holds, and what
/// `report.html` inlines).
pub fn convergence_svg(rows: &[ConvergenceRow]) -> std::result::Result<String, String> {
    let text = font_ready();
    let scenes = scenes_of(rows);
    let width = PANEL_W * scenes.len().max(1) as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, HEIGHT)).into_drawing_area();
        draw(&root, rows, &scenes, text)?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

fn plot_error(path: &Path, msg: String) -> Error {
    Error::io(
        path,
        std::io::Error::other(format!("drawing the plot: {msg}")),
    )
}

/// One curve: its label and (seconds, rmse) points in order of samples per patch.
fn curves(rows: &[ConvergenceRow], scene: &str) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut out: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in rows
        .iter()
        .filter(|r| r.scene == scene && r.seconds > 0.0 && r.rmse > 0.0)
    {
        let label = format!("{} {}", r.backend, r.sampler);
        match out.iter_mut().find(|(l, _)| *l == label) {
            Some((_, pts)) => pts.push((r.seconds, r.rmse)),
            None => out.push((label, vec![(r.seconds, r.rmse)])),
        }
    }
    for (_, pts) in &mut out {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    out
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[ConvergenceRow],
    scenes: &[&str],
    text: bool,
) -> std::result::Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((1, scenes.len().max(1)));
    // The same colour for a backend × sampler in every panel.
    let mut labels: Vec<String> = Vec::new();
    for scene in scenes {
        for (l, _) in curves(rows, scene) {
            if !labels.contains(&l) {
                labels.push(l);
            }
        }
    }
    for (panel, scene) in panels.iter().zip(scenes) {
        let cs = curves(rows, scene);
        let pts = cs.iter().flat_map(|(_, p)| p.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, 0.0f64, f64::INFINITY, 0.0f64);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !(x0.is_finite() && y0.is_finite()) {
            continue;
        }
        let (x0, x1, y0, y1) = (x0 / 1.5, x1 * 1.5, y0 / 1.5, y1 * 1.5);
        let mut b = ChartBuilder::on(panel);
        b.margin(12);
        if text {
            b.caption(
                format!("{scene}: RMS error of w vs trace time"),
                ("sans-serif", 16),
            )
            .x_label_area_size(36)
            .y_label_area_size(56);
        }
        let mut chart = b
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(err)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("trace seconds")
                .y_desc("RMS error of w")
                .x_label_formatter(&|v| format!("{v:.2e}"))
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(err)?;
        } else {
            chart.plotting_area().fill(&WHITE).map_err(err)?;
        }
        for (label, p) in &cs {
            let i = labels.iter().position(|l| l == label).unwrap_or(0);
            let color = Palette99::pick(i).to_rgba();
            let s = chart
                .draw_series(LineSeries::new(p.iter().copied(), color.stroke_width(2)))
                .map_err(err)?;
            if text {
                s.label(label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
            chart
                .draw_series(
                    p.iter()
                        .map(|&(x, y)| Circle::new((x, y), 3, color.filled())),
                )
                .map_err(err)?;
        }
        if text {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(err)?;
        }
    }
    Ok(())
}
