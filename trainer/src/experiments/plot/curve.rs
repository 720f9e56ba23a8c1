//! Learning-curve figures: panels of mean curves with +-2 sd bands, one
//! legend outside the data, reference lines dashed as in the legend.

use super::axes::{grid, padded, rect_of, ticked};
use super::legend::{self, Entry, Swatch, DASH, REFERENCE_GREY};
use super::{colour, nice_ticks, Figure, PixelRect, Res, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::error::Error;

/// One curve: the mean over seeds and its band (mean -+ 2 sd).
#[derive(Clone, Debug)]
pub struct Curve {
    /// Legend label (its first word picks the colour: an agent or feature-set name).
    pub label: String,
    /// Seeds averaged.
    pub seeds: usize,
    /// x of every point.
    pub x: Vec<f64>,
    /// Mean over seeds.
    pub mean: Vec<f64>,
    /// Mean - 2 sd.
    pub lower: Vec<f64>,
    /// Mean + 2 sd.
    pub upper: Vec<f64>,
}

/// One chart of curves.
#[derive(Clone, Debug)]
pub struct CurvePanel {
    /// Caption.
    pub title: String,
    /// x axis label, with unit.
    pub x_label: String,
    /// y axis label, with unit.
    pub y_label: String,
    /// The curves.
    pub curves: Vec<Curve>,
    /// A horizontal reference line (e.g. the random policy), with its label.
    pub reference: Option<(String, f64)>,
}

/// A figure of curve panels side by side.
#[derive(Clone, Debug)]
pub struct CurveFigure {
    /// Title over all panels.
    pub title: String,
    /// The panels, left to right, in rows of `columns`.
    pub panels: Vec<CurvePanel>,
    /// Panels per row.
    pub columns: usize,
}

/// Where a curve figure put its parts: every panel's plotting area (inside
/// the axes) and the figure's one legend.
#[derive(Clone, Debug)]
pub struct CurveLayout {
    /// Plotting areas, one per panel.
    pub plots: Vec<PixelRect>,
    /// The legends drawn (one per figure, beside the panels).
    pub legends: Vec<PixelRect>,
    /// Legend entries, in order: label and whether its line is dashed.
    pub entries: Vec<(String, bool)>,
}

impl CurveFigure {
    /// The figure's legend: every curve label once (same label, same colour in
    /// every panel), then the reference line.
    fn entries(&self) -> Vec<Entry> {
        let mut out: Vec<Entry> = Vec::new();
        let mut seeds: Vec<(usize, usize)> = Vec::new();
        for c in self.panels.iter().flat_map(|p| &p.curves) {
            match out.iter().position(|e| e.label == c.label) {
                Some(k) => {
                    seeds[k] = (seeds[k].0.min(c.seeds), seeds[k].1.max(c.seeds));
                }
                None => {
                    let k = out.len();
                    out.push(Entry {
                        label: c.label.clone(),
                        colour: colour(&c.label, k),
                        swatch: Swatch::Band,
                    });
                    seeds.push((c.seeds, c.seeds));
                }
            }
        }
        for (e, (lo, hi)) in out.iter_mut().zip(seeds) {
            e.label = if lo == hi {
                format!("{} (n={lo})", e.label)
            } else {
                format!("{} (n={lo}-{hi})", e.label)
            };
        }
        let mut refs: Vec<&str> = Vec::new();
        for (label, _) in self.panels.iter().filter_map(|p| p.reference.as_ref()) {
            if !refs.contains(&label.as_str()) {
                refs.push(label);
                out.push(Entry {
                    label: label.clone(),
                    colour: REFERENCE_GREY,
                    swatch: Swatch::Dashed,
                });
            }
        }
        out
    }

    /// Draws the figure and says where its parts went.
    ///
    /// # Errors
    /// Whatever the backend reports.
    pub fn draw_layout<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<CurveLayout, Box<dyn Error>>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let area = root.titled(&self.title, (FONT, 26))?;
        let entries = self.entries();
        let (panels_area, legend_area) = legend::split(&area, &entries);
        let colour_of = |label: &str| {
            entries
                .iter()
                .find(|e| e.label.split(" (n=").next() == Some(label))
                .map_or(BLACK, |e| e.colour)
        };
        let (rows, cols) = grid(self.panels.len(), self.columns);
        let mut plots = Vec::new();
        for (panel, cell) in self
            .panels
            .iter()
            .zip(panels_area.split_evenly((rows, cols)))
        {
            plots.push(draw_curve_panel(panel, &cell, &colour_of)?);
        }
        let legend = legend::draw(&entries, &legend_area, plots.first().map(|p| p.1))?;
        Ok(CurveLayout {
            plots,
            legends: vec![legend],
            entries: entries
                .iter()
                .map(|e| (e.label.clone(), e.swatch == Swatch::Dashed))
                .collect(),
        })
    }
}

impl Figure for CurveFigure {
    fn size(&self) -> (u32, u32) {
        let (rows, cols) = grid(self.panels.len(), self.columns);
        (
            600 * cols as u32 + legend::width(&self.entries()),
            60 + 440 * rows as u32,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        self.draw_layout(root).map(|_| ())
    }
}

fn draw_curve_panel<DB: DrawingBackend>(
    p: &CurvePanel,
    area: &DrawingArea<DB, Shift>,
    colour_of: &dyn Fn(&str) -> RGBColor,
) -> Result<PixelRect, Box<dyn Error>>
where
    DB::ErrorType: 'static,
{
    let xs = p.curves.iter().flat_map(|c| c.x.iter().copied());
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    let ys = p
        .curves
        .iter()
        .flat_map(|c| c.lower.iter().chain(&c.upper).copied())
        .chain(p.reference.iter().map(|r| r.1));
    let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0, x1)
    } else {
        (0.0, 1.0)
    };
    let (y0, y1) = padded(y0, y1);
    // Episodes are whole numbers: ticks only there.
    let x_ticks = nice_ticks(x0, x1, 11, true);
    let y_ticks = nice_ticks(y0, y1, 8, false);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(ticked(x0, x1, x_ticks), ticked(y0, y1, y_ticks))?;
    chart
        .configure_mesh()
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    // Every band first, then the lines: no band dims another curve's line, so
    // each line has the colour its legend entry shows.
    for c in p.curves.iter().filter(|c| c.x.len() > 1) {
        let col = colour_of(&c.label);
        let band: Vec<(f64, f64)> =
            c.x.iter()
                .zip(&c.upper)
                .map(|(x, y)| (*x, *y))
                .chain(c.x.iter().zip(&c.lower).rev().map(|(x, y)| (*x, *y)))
                .collect();
        chart.draw_series(std::iter::once(Polygon::new(band, col.mix(0.18).filled())))?;
    }
    for c in &p.curves {
        chart.draw_series(LineSeries::new(
            c.x.iter().zip(&c.mean).map(|(x, y)| (*x, *y)),
            colour_of(&c.label).stroke_width(2),
        ))?;
    }
    if let Some((_, y)) = &p.reference {
        chart.draw_series(DashedLineSeries::new(
            [(x0, *y), (x1, *y)],
            DASH.0,
            DASH.1,
            REFERENCE_GREY.stroke_width(2),
        ))?;
    }
    Ok(rect_of(chart.plotting_area()))
}
