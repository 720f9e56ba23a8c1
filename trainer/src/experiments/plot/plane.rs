//! Trajectory and end-point plots in the plane.

use super::axes::padded;
use super::{colour, Figure, Res, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Points `(x, y)` in metres.
pub type Points = Vec<(f64, f64)>;

/// A set of 2-D paths and points in the plane (metres).
#[derive(Clone, Debug)]
pub struct PlanePanel {
    /// Caption.
    pub title: String,
    /// Paths: label (legend shows the first of each label), colour index key, points.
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

impl Figure for PlaneFigure {
    fn size(&self) -> (u32, u32) {
        (520 * self.panels.len().max(1) as u32, 580)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let area = root.titled(&self.title, (FONT, 24))?;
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
        let (lo, hi) = padded(lo, hi);
        for (p, cell) in self
            .panels
            .iter()
            .zip(area.split_evenly((1, self.panels.len().max(1))))
        {
            let mut chart = ChartBuilder::on(&cell)
                .caption(&p.title, (FONT, 17))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(lo..hi, lo..hi)?;
            chart
                .configure_mesh()
                .x_desc("x (m)")
                .y_desc("y (m)")
                .label_style((FONT, 13))
                .axis_desc_style((FONT, 14))
                .light_line_style(WHITE.mix(0.0))
                .draw()?;
            // One colour per label: a policy's paths (and heading ticks) share it.
            let mut seen: Vec<&str> = Vec::new();
            for (label, path) in &p.paths {
                let first = !seen.contains(&label.as_str());
                if first {
                    seen.push(label);
                }
                let k = seen.iter().position(|l| *l == label.as_str()).unwrap_or(0);
                let col = colour(label, k);
                let s = chart.draw_series(LineSeries::new(
                    path.iter().copied(),
                    col.mix(0.7).stroke_width(1),
                ))?;
                if first {
                    s.label(label.clone()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                    });
                }
            }
            for (k, (label, size, pts)) in p.points.iter().enumerate() {
                let col = colour(label, k + 7);
                let size = *size;
                chart
                    .draw_series(
                        pts.iter()
                            .map(move |&(x, y)| Circle::new((x, y), size, col.filled())),
                    )?
                    .label(label.clone())
                    .legend(move |(x, y)| Circle::new((x + 10, y), size.min(6), col.filled()));
            }
            chart
                .configure_series_labels()
                .label_font((FONT, 12))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.5))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()?;
        }
        Ok(())
    }
}
