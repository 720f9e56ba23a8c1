//! Heat maps over the plane, one colour scale per row with a labelled
//! colourbar next to its panels.

use super::axes::{rect_of, ticked};
use super::{nice_ticks, tick_label, Figure, PixelRect, Res, FONT};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::error::Error;

/// A scalar field over a square grid of the plane.
#[derive(Clone, Debug)]
pub struct HeatMap {
    /// Caption.
    pub title: String,
    /// Cells per side.
    pub n: usize,
    /// Half-width of the square (m): the grid covers `[-extent, extent]^2`.
    pub extent: f64,
    /// `n * n` values, row `iy` (y from -extent up) then column `ix`.
    pub values: Vec<f64>,
}

/// The colour scale of a row of heat maps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// A fixed range (e.g. actions, `[-1, 1]`); values beyond it take the end colours.
    Fixed(f64, f64),
    /// From 0 to the largest value in the row.
    ZeroToMax,
}

/// Heat maps side by side that share one colour scale and one colour bar.
#[derive(Clone, Debug)]
pub struct HeatRow {
    /// The colour bar's label (what the colours are).
    pub label: String,
    /// The scale of every map in the row.
    pub scale: Scale,
    /// The maps, left to right.
    pub maps: Vec<HeatMap>,
}

impl HeatRow {
    /// The range the colours span.
    pub fn range(&self) -> (f64, f64) {
        match self.scale {
            Scale::Fixed(lo, hi) if hi > lo => (lo, hi),
            Scale::Fixed(lo, _) => (lo, lo + 1.0),
            Scale::ZeroToMax => {
                let hi = self
                    .maps
                    .iter()
                    .flat_map(|m| &m.values)
                    .copied()
                    .filter(|v| v.is_finite())
                    .fold(0.0f64, f64::max);
                (0.0, if hi > 0.0 { hi } else { 1.0 })
            }
        }
    }
}

/// Rows of heat maps (viridis), one colour scale and one labelled colour bar per row.
#[derive(Clone, Debug)]
pub struct HeatFigure {
    /// Title over all maps.
    pub title: String,
    /// x / y axis labels, with units.
    pub axes: (String, String),
    /// The rows, top to bottom.
    pub rows: Vec<HeatRow>,
}

/// Where a heat figure put its parts.
#[derive(Clone, Debug)]
pub struct HeatLayout {
    /// Per row: the plotting area of every map.
    pub maps: Vec<Vec<PixelRect>>,
    /// Per row: the colour bar (the bar itself) and the range it shows.
    pub bars: Vec<(PixelRect, (f64, f64))>,
    /// Per row: the area the bar's ticks and label are drawn in.
    pub bar_labels: Vec<PixelRect>,
}

const BAR_W: u32 = 110;
/// Room right of a colour bar for its ticks, their labels and its label.
const BAR_LABELS: u32 = 76;
const MAP_W: u32 = 380;
const MAP_H: u32 = 400;

impl HeatFigure {
    fn columns(&self) -> usize {
        self.rows
            .iter()
            .map(|r| r.maps.len())
            .max()
            .unwrap_or(1)
            .max(1)
    }

    /// Draws the figure and says where its parts went.
    ///
    /// # Errors
    /// Whatever the backend reports.
    pub fn draw_layout<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<HeatLayout, Box<dyn Error>>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let area = root.titled(&self.title, (FONT, 24))?;
        let cols = self.columns();
        let mut layout = HeatLayout {
            maps: Vec::new(),
            bars: Vec::new(),
            bar_labels: Vec::new(),
        };
        for (row, row_area) in self
            .rows
            .iter()
            .zip(area.split_evenly((self.rows.len().max(1), 1)))
        {
            let (lo, hi) = row.range();
            let (maps_area, bar_area) = row_area.split_horizontally(MAP_W * cols as u32);
            let mut rects = Vec::new();
            for (m, cell) in row.maps.iter().zip(maps_area.split_evenly((1, cols))) {
                rects.push(draw_heat_map(m, &self.axes, (lo, hi), &cell)?);
            }
            // The bar spans the maps' plotting height, right of the last map.
            let (top, bottom) = rects
                .first()
                .map_or((0, bar_area.dim_in_pixel().1 as i32), |r| (r.1, r.3));
            let base_y = bar_area.get_base_pixel().1;
            let h = bar_area.dim_in_pixel().1 as i32;
            let ticks = nice_ticks(lo, hi, 6, false);
            let mut bar = ChartBuilder::on(&bar_area)
                .margin_top((top - base_y).max(0) as u32)
                .margin_bottom((base_y + h - bottom).max(0) as u32)
                .margin_left(6)
                .margin_right(BAR_LABELS)
                .build_cartesian_2d(0.0..1.0, lo..hi)?;
            let k = 64;
            bar.draw_series((0..k).map(|i| {
                let a = lo + (hi - lo) * f64::from(i) / f64::from(k);
                let b = lo + (hi - lo) * f64::from(i + 1) / f64::from(k);
                Rectangle::new(
                    [(0.0, a), (1.0, b)],
                    ViridisRGB::get_color_normalized(0.5 * (a + b), lo, hi).filled(),
                )
            }))?;
            // Ticks, their labels and the bar's label, right of the bar (drawn
            // by hand: plotters' right-axis alignment clips short labels).
            let r = rect_of(bar.plotting_area());
            let (ox, oy) = bar_area.get_base_pixel();
            bar_area.draw(&Rectangle::new(
                [(r.0 - ox, r.1 - oy), (r.2 - ox - 1, r.3 - oy - 1)],
                BLACK.stroke_width(1),
            ))?;
            let style =
                TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
            let mut widest = 0i32;
            for t in &ticks {
                let y = bar.backend_coord(&(1.0, *t)).1 - oy;
                let x = r.2 - ox;
                bar_area.draw(&PathElement::new(
                    vec![(x, y), (x + 5, y)],
                    BLACK.stroke_width(1),
                ))?;
                let text = tick_label(*t);
                widest = widest.max(bar_area.estimate_text_size(&text, &style)?.0 as i32);
                bar_area.draw_text(&text, &style, (x + 8, y))?;
            }
            let desc = TextStyle::from((FONT, 15).into_font())
                .transform(FontTransform::Rotate90)
                .pos(Pos::new(HPos::Center, VPos::Top));
            let mid = (r.1 + r.3) / 2 - oy;
            bar_area.draw_text(&row.label, &desc, (r.2 - ox + 8 + widest + 26, mid))?;
            let bar_rect = rect_of(bar.plotting_area());
            let (bx, by) = bar_area.get_pixel_range();
            layout.maps.push(rects);
            layout.bars.push((bar_rect, (lo, hi)));
            layout
                .bar_labels
                .push((bar_rect.2, by.start, bx.end, by.end));
        }
        Ok(layout)
    }
}

fn draw_heat_map<DB: DrawingBackend>(
    m: &HeatMap,
    axes: &(String, String),
    (lo, hi): (f64, f64),
    cell: &DrawingArea<DB, Shift>,
) -> Result<PixelRect, Box<dyn Error>>
where
    DB::ErrorType: 'static,
{
    let e = m.extent;
    // About five whole-metre ticks a side (-20, -10, 0, 10, 20).
    let ticks = nice_ticks(-e, e, 5, true);
    let mut chart = ChartBuilder::on(cell)
        .caption(&m.title, (FONT, 16))
        .margin(8)
        .x_label_area_size(42)
        .y_label_area_size(52)
        .build_cartesian_2d(ticked(-e, e, ticks.clone()), ticked(-e, e, ticks))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(&axes.0)
        .y_desc(&axes.1)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .draw()?;
    let n = m.n.max(1);
    let step = 2.0 * e / n as f64;
    chart.draw_series(m.values.iter().enumerate().map(|(k, v)| {
        let (iy, ix) = (k / n, k % n);
        let (x, y) = (-e + ix as f64 * step, -e + iy as f64 * step);
        let c = if v.is_finite() {
            ViridisRGB::get_color_normalized(v.clamp(lo, hi), lo, hi)
        } else {
            RGBColor(255, 0, 255)
        };
        Rectangle::new([(x, y), (x + step, y + step)], c.filled())
    }))?;
    Ok(rect_of(chart.plotting_area()))
}

impl Figure for HeatFigure {
    fn size(&self) -> (u32, u32) {
        (
            MAP_W * self.columns() as u32 + BAR_W,
            60 + MAP_H * self.rows.len().max(1) as u32,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        self.draw_layout(root).map(|_| ())
    }
}
