//! The one legend of a figure, beside its panels: every entry drawn as the
//! plot draws it (a band under its mean line, a dashed reference line, a
//! path's line, a point's marker), top-aligned with the first plot.

use super::{PixelRect, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::error::Error;

/// How an entry is drawn in the plot, and so in the legend.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Swatch {
    /// A mean line over its shaded +-2 sd band (a curve).
    Band,
    /// A dashed grey line (a reference level).
    Dashed,
    /// A thin line (a path).
    Line,
    /// A filled circle of this radius (points).
    Dot(u32),
}

/// One legend entry.
#[derive(Clone, Debug)]
pub(super) struct Entry {
    pub label: String,
    pub colour: RGBColor,
    pub swatch: Swatch,
}

/// Grey of reference lines.
pub(super) const REFERENCE_GREY: RGBColor = RGBColor(110, 110, 110);
/// The reference line's dash and gap, in pixels (plot and legend alike).
pub(super) const DASH: (u32, u32) = (7, 5);
const LEGEND_FONT: u32 = 14;

/// Width of the legend column for these labels.
pub(super) fn width(entries: &[Entry]) -> u32 {
    let chars = entries.iter().map(|e| e.label.chars().count()).max();
    (70 + 9 * chars.unwrap_or(0) as u32).clamp(160, 420)
}

/// `area` split into the panels' part and the legend's column on the right.
pub(super) fn split<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[Entry],
) -> (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>) {
    let w = area.dim_in_pixel().0;
    area.split_horizontally(w.saturating_sub(width(entries)))
}

/// A dashed horizontal line from `x0` to `x1` at `y`, in pixels, dashes as the plot's.
fn dashes(x0: i32, x1: i32, y: i32) -> Vec<PathElement<(i32, i32)>> {
    let (d, g) = (DASH.0 as i32, DASH.1 as i32);
    (x0..x1)
        .step_by((d + g) as usize)
        .map(|a| {
            PathElement::new(
                vec![(a, y), ((a + d).min(x1), y)],
                REFERENCE_GREY.stroke_width(2),
            )
        })
        .collect()
}

/// Draws the legend in `area`, top-aligned with `top` (pixels; the first
/// plot's top), and says where it went.
pub(super) fn draw<DB: DrawingBackend>(
    entries: &[Entry],
    area: &DrawingArea<DB, Shift>,
    top: Option<i32>,
) -> Result<PixelRect, Box<dyn Error>>
where
    DB::ErrorType: 'static,
{
    let (ax, ay) = area.get_base_pixel();
    let (w, _) = area.dim_in_pixel();
    let line_h = 24;
    let (x0, y0) = (8, top.map_or(40, |t| (t - ay).max(0)));
    let (x1, y1) = (w as i32 - 8, y0 + 12 + line_h * entries.len() as i32);
    area.draw(&Rectangle::new(
        [(x0, y0), (x1, y1)],
        BLACK.mix(0.5).stroke_width(1),
    ))?;
    let style =
        TextStyle::from((FONT, LEGEND_FONT).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    for (k, e) in entries.iter().enumerate() {
        let y = y0 + 6 + line_h / 2 + line_h * k as i32;
        let (s0, s1) = (x0 + 10, x0 + 42);
        match e.swatch {
            Swatch::Dashed => {
                for d in dashes(s0, s1, y) {
                    area.draw(&d)?;
                }
            }
            Swatch::Band => {
                area.draw(&Rectangle::new(
                    [(s0, y - 6), (s1, y + 6)],
                    e.colour.mix(0.18).filled(),
                ))?;
                area.draw(&PathElement::new(
                    vec![(s0, y), (s1, y)],
                    e.colour.stroke_width(2),
                ))?;
            }
            Swatch::Line => area.draw(&PathElement::new(
                vec![(s0, y), (s1, y)],
                e.colour.stroke_width(2),
            ))?,
            Swatch::Dot(r) => area.draw(&Circle::new(
                ((s0 + s1) / 2, y),
                r.min(7),
                e.colour.filled(),
            ))?,
        }
        area.draw_text(&e.label, &style, (s1 + 8, y))?;
    }
    Ok((ax + x0, ay + y0, ax + x1, ay + y1))
}
