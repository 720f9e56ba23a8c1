//! Figures of the experiments, drawn with plotters: learning curves with shaded
//! +-2 sd bands, trajectory / end-point plots and heat maps. Every figure is
//! written twice, as `<stem>.png` and `<stem>.svg`.
//!
//! Text is drawn with the bundled DejaVu Sans (`assets/fonts`), so no system
//! font library is needed.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod axes;
mod csv;
mod curve;
mod heat;
mod legend;
mod plane;
#[cfg(test)]
mod tests;

pub use axes::{nice_ticks, overlaps, tick_label, PixelRect};
pub use csv::{curves_from_csv, CsvPanel};
pub use curve::{Curve, CurveFigure, CurveLayout, CurvePanel};
pub use heat::{HeatFigure, HeatLayout, HeatMap, HeatRow, Scale};
pub use plane::{PlaneFigure, PlaneLayout, PlanePanel, Points};

type Res = Result<(), Box<dyn Error>>;

const FONT: &str = "sans-serif";

/// Registers the bundled font once (plotters' ab_glyph text needs it).
fn font() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../../../assets/fonts/DejaVuSans.ttf"),
        )
        .map_err(|_| "the bundled font DejaVuSans.ttf does not load".to_string())
    })
    .clone()
}

/// A line colour by curve label: the same agent has the same colour in every figure.
pub fn colour(label: &str, index: usize) -> RGBColor {
    let known = [
        ("sac", RGBColor(60, 60, 60)),
        ("sfgpi", RGBColor(31, 119, 180)),
        ("msf", RGBColor(44, 160, 44)),
        ("sfcpi", RGBColor(148, 103, 189)),
        ("dacgpi", RGBColor(214, 39, 40)),
        ("dac", RGBColor(255, 127, 14)),
        ("regular", RGBColor(31, 119, 180)),
        ("augment", RGBColor(214, 39, 40)),
        ("x-primitive", RGBColor(31, 119, 180)),
        ("position-primitive", RGBColor(31, 119, 180)),
        ("y-primitive", RGBColor(44, 160, 44)),
        ("angle-primitive", RGBColor(44, 160, 44)),
        ("composite", RGBColor(214, 39, 40)),
        ("end", RGBColor(255, 127, 14)),
        ("start", RGBColor(90, 90, 90)),
        ("goal", RGBColor(0, 0, 0)),
    ];
    let first = label.split_whitespace().next().unwrap_or("");
    known.iter().find(|(k, _)| *k == first).map_or_else(
        || {
            let c = Palette99::pick(index).to_rgba();
            RGBColor(c.0, c.1, c.2)
        },
        |(_, c)| *c,
    )
}

/// Something drawable on any plotters backend.
pub trait Figure {
    /// Size in pixels (PNG) or user units (SVG).
    fn size(&self) -> (u32, u32);
    /// Draws the figure on `root`.
    ///
    /// # Errors
    /// Whatever the backend reports.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static;
}

/// Writes `fig` as `<stem>.png` and `<stem>.svg`; returns both paths. Each
/// is drawn in memory and then written as a temporary renamed over the path
/// (`write_atomic`), so a full disk or a stop never leaves a truncated figure
/// nor clobbers the one before.
///
/// # Errors
/// A font, drawing, encoding or file error, with the file's name.
pub fn save<F: Figure>(fig: &F, stem: &Path) -> Result<Vec<PathBuf>, Box<dyn Error>> {
    font()?;
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let named = |p: &Path, e: Box<dyn Error>| -> Box<dyn Error> {
        format!("drawing {}: {e}", p.display()).into()
    };
    let (w, h) = fig.size();
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(|e| named(&png, e))?;
        root.present().map_err(|e| named(&png, e.into()))?;
    }
    let encoded = encode_png(&rgb, w, h).map_err(|e| named(&png, e.into()))?;
    crate::running::checkpoint::write_atomic(&png, &encoded).map_err(|e| named(&png, e.into()))?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(|e| named(&svg, e))?;
        root.present().map_err(|e| named(&svg, e.into()))?;
    }
    crate::running::checkpoint::write_atomic(&svg, text.as_bytes())
        .map_err(|e| named(&svg, e.into()))?;
    Ok(vec![png, svg])
}

/// An 8-bit RGB image as a PNG file's bytes.
fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(rgb)?;
    Ok(out)
}
