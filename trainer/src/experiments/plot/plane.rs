//! Trajectory and end-point plots in the plane: the same square axes in
//! every panel (whole metres on the ticks), one legend beside the panels.

use super::axes::{padded, rect_of, ticked};
use super::legend::{self, Entry, Swatch};
use super::{colour, nice_ticks, Figure, PixelRect, Res, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::error::Error;

/// Points `(x, y)` in metres.
pub type Points = Vec<(f64, f64)>;

/// A set of 2-D paths and points in the plane (metres).
#[derive(Clone, Debug)]
pub struct PlanePanel {
    /// Caption.
    pub title: String,
    /// Paths: label (one colour and one legend entry per label), points.
    pub paths: Vec<(String, Points)>,
    /// Marked points: label, marker size, points.
    pub points: Vec<(String, u32, Points)>,
}

/// A figure of plane panels side by side, same axes in each.
#[derive(Clone, Debug)]
pub struct PlaneFigure {
    /// Title over all panels.
    pub title: String,
    /// Panels.
    pub panels: Vec<PlanePanel>,
}

/// Where a plane figure put its parts (for the layout tests).
#[derive(Clone, Debug)]
pub struct PlaneLayout {
    /// Plotting areas, one per panel.
    pub plots: Vec<PixelRect>,
    /// The figure's one legend.
    pub legend: PixelRect,
}

const PANEL: u32 = 480;

impl PlaneFigure {
    /// Every label once, in order of appearance: paths first, then points,
    /// each with the colour it has in every panel.
    pub(super) fn entries(&self) -> Vec<Entry> {
        let mut out: Vec<Entry> = Vec::new();
        let paths = self.panels.iter().flat_map(|p| &p.paths);
        let points = self.panels.iter().flat_map(|p| &p.points);
        let swatches = paths
            .map(|(label, _)| (label, Swatch::Line, 0))
            .chain(points.map(|(label, size, _)| (label, Swatch::Dot(*size), 7)));
        for (label, swatch, offset) in swatches {
            if !out.iter().any(|e| e.label == *label) {
                let colour = colour(label, out.len() + offset);
                out.push(Entry {
                    label: label.clone(),
                    colour,
                    swatch,
                });
            }
        }
        out
    }

    /// The square range every panel shows: all paths and points, padded.
    fn range(&self) -> (f64, f64) {
        let all = self.panels.iter().flat_map(|p| {
            p.paths
                .iter()
                .flat_map(|(_, v)| v.iter())
                .chain(p.points.iter().flat_map(|(_, _, v)| v.iter()))
        });
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in all {
            lo = lo.min(x).min(y);
            hi = hi.max(x).max(y);
        }
        padded(lo, hi)
    }

    /// Draws the figure and says where its parts went.
    ///
    /// # Errors
    /// Whatever the backend reports.
    pub fn draw_layout<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<PlaneLayout, Box<dyn Error>>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let area = root.titled(&self.title, (FONT, 22))?;
        let entries = self.entries();
        let (panels_area, legend_area) = legend::split(&area, &entries);
        let colour_of = |label: &str| {
            entries
                .iter()
                .find(|e| e.label == label)
                .map_or(BLACK, |e| e.colour)
        };
        let (lo, hi) = self.range();
        let mut plots = Vec::new();
        for (p, cell) in self
            .panels
            .iter()
            .zip(panels_area.split_evenly((1, self.panels.len().max(1))))
        {
            plots.push(draw_panel(p, &cell, (lo, hi), &colour_of)?);
        }
        let legend = legend::draw(&entries, &legend_area, plots.first().map(|r| r.1))?;
        Ok(PlaneLayout { plots, legend })
    }
}

impl Figure for PlaneFigure {
    fn size(&self) -> (u32, u32) {
        (
            (PANEL + 60) * self.panels.len().max(1) as u32 + legend::width(&self.entries()),
            // The plotting area comes out square: the 72 pixels of margins and
            // y labels across match the title, caption, margins and x labels up.
            PANEL + 104,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        self.draw_layout(root).map(|_| ())
    }
}

fn draw_panel<DB: DrawingBackend>(
    p: &PlanePanel,
    cell: &DrawingArea<DB, Shift>,
    (lo, hi): (f64, f64),
    colour_of: &dyn Fn(&str) -> RGBColor,
) -> Result<PixelRect, Box<dyn Error>>
where
    DB::ErrorType: 'static,
{
    // Metres are whole numbers on the ticks; both axes the same.
    let ticks = nice_ticks(lo, hi, 9, true);
    let mut chart = ChartBuilder::on(cell)
        .caption(&p.title, (FONT, 17))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(48)
        .build_cartesian_2d(ticked(lo, hi, ticks.clone()), ticked(lo, hi, ticks))?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (label, path) in &p.paths {
        let col = colour_of(label);
        chart.draw_series(LineSeries::new(
            path.iter().copied(),
            col.mix(0.7).stroke_width(1),
        ))?;
    }
    for (label, size, pts) in &p.points {
        let (col, size) = (colour_of(label), *size);
        chart.draw_series(
            pts.iter()
                .map(move |&(x, y)| Circle::new((x, y), size, col.filled())),
        )?;
    }
    Ok(rect_of(chart.plotting_area()))
}
