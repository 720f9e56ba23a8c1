//! Figures of the experiments, drawn with plotters: learning curves with shaded
//! +-2 sd bands, trajectory / end-point plots and heat maps. Every figure is
//! written twice, as `<stem>.png` and `<stem>.svg`.
//!
//! Text is drawn with the bundled DejaVu Sans (`assets/fonts`), so no system
//! font library is needed.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

type Res = Result<(), Box<dyn Error>>;

const FONT: &str = "sans-serif";

/// Registers the bundled font once (plotters' ab_glyph text needs it).
fn font() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../../assets/fonts/DejaVuSans.ttf"),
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

/// Writes `fig` as `<stem>.png` and `<stem>.svg`; returns both paths.
///
/// # Errors
/// A font, drawing or file error, with the file's name.
pub fn save<F: Figure>(fig: &F, stem: &Path) -> Result<Vec<PathBuf>, Box<dyn Error>> {
    font()?;
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let named = |p: &Path, e: Box<dyn Error>| -> Box<dyn Error> {
        format!("drawing {}: {e}", p.display()).into()
    };
    {
        let root = BitMapBackend::new(&png, fig.size()).into_drawing_area();
        fig.draw(&root).map_err(|e| named(&png, e))?;
        root.present().map_err(|e| named(&png, e.into()))?;
    }
    {
        let root = SVGBackend::new(&svg, fig.size()).into_drawing_area();
        fig.draw(&root).map_err(|e| named(&svg, e))?;
        root.present().map_err(|e| named(&svg, e.into()))?;
    }
    Ok(vec![png, svg])
}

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

fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let span = (hi - lo).abs().max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

fn grid(n: usize, columns: usize) -> (usize, usize) {
    let cols = columns.clamp(1, n.max(1));
    (n.max(1).div_ceil(cols), cols)
}

impl Figure for CurveFigure {
    fn size(&self) -> (u32, u32) {
        let (rows, cols) = grid(self.panels.len(), self.columns);
        (620 * cols as u32, 60 + 440 * rows as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let area = root.titled(&self.title, (FONT, 26))?;
        let (rows, cols) = grid(self.panels.len(), self.columns);
        for (panel, cell) in self.panels.iter().zip(area.split_evenly((rows, cols))) {
            draw_curve_panel(panel, &cell)?;
        }
        Ok(())
    }
}

fn draw_curve_panel<DB: DrawingBackend>(p: &CurvePanel, area: &DrawingArea<DB, Shift>) -> Res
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
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (i, c) in p.curves.iter().enumerate() {
        let col = colour(&c.label, i);
        if c.x.len() > 1 {
            let band: Vec<(f64, f64)> =
                c.x.iter()
                    .zip(&c.upper)
                    .map(|(x, y)| (*x, *y))
                    .chain(c.x.iter().zip(&c.lower).rev().map(|(x, y)| (*x, *y)))
                    .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, col.mix(0.18).filled())))?;
        }
        let label = format!("{} (n={})", c.label, c.seeds);
        chart
            .draw_series(LineSeries::new(
                c.x.iter().zip(&c.mean).map(|(x, y)| (*x, *y)),
                col.stroke_width(2),
            ))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], col.stroke_width(3)));
    }
    if let Some((label, y)) = &p.reference {
        let grey = RGBColor(120, 120, 120);
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, *y), (x1, *y)],
                6,
                4,
                grey.stroke_width(1),
            ))?
            .label(label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 22, y)], grey.stroke_width(1))
            });
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    Ok(())
}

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

/// Heat maps in a grid, each with its own colour scale (viridis) and a colour bar.
#[derive(Clone, Debug)]
pub struct HeatFigure {
    /// Title over all maps.
    pub title: String,
    /// x / y axis labels, with units.
    pub axes: (String, String),
    /// The maps, in rows of `columns`.
    pub maps: Vec<HeatMap>,
    /// Maps per row.
    pub columns: usize,
}

impl Figure for HeatFigure {
    fn size(&self) -> (u32, u32) {
        let (rows, cols) = grid(self.maps.len(), self.columns);
        (430 * cols as u32, 60 + 400 * rows as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let area = root.titled(&self.title, (FONT, 24))?;
        let (rows, cols) = grid(self.maps.len(), self.columns);
        for (m, cell) in self.maps.iter().zip(area.split_evenly((rows, cols))) {
            let (lo, hi) = m
                .values
                .iter()
                .filter(|v| v.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(*v), b.max(*v))
                });
            let (lo, hi) = if lo.is_finite() && hi > lo {
                (lo, hi)
            } else if lo.is_finite() {
                (lo - 0.5, lo + 0.5)
            } else {
                (0.0, 1.0)
            };
            let (map_area, bar_area) = cell.split_horizontally(cell.dim_in_pixel().0 - 105);
            let e = m.extent;
            let mut chart = ChartBuilder::on(&map_area)
                .caption(&m.title, (FONT, 16))
                .margin(8)
                .x_label_area_size(38)
                .y_label_area_size(45)
                .build_cartesian_2d(-e..e, -e..e)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(&self.axes.0)
                .y_desc(&self.axes.1)
                .label_style((FONT, 12))
                .axis_desc_style((FONT, 13))
                .draw()?;
            let n = m.n.max(1);
            let step = 2.0 * e / n as f64;
            chart.draw_series(m.values.iter().enumerate().map(|(k, v)| {
                let (iy, ix) = (k / n, k % n);
                let (x, y) = (-e + ix as f64 * step, -e + iy as f64 * step);
                let c = if v.is_finite() {
                    ViridisRGB::get_color_normalized(*v, lo, hi)
                } else {
                    RGBColor(255, 0, 255)
                };
                Rectangle::new([(x, y), (x + step, y + step)], c.filled())
            }))?;
            // Colour bar with its range.
            let mut bar = ChartBuilder::on(&bar_area)
                .margin_top(40)
                .margin_bottom(46)
                .margin_right(30)
                .y_label_area_size(62)
                .build_cartesian_2d(0.0..1.0, lo..hi)?;
            bar.configure_mesh()
                .disable_mesh()
                .disable_x_axis()
                .y_labels(5)
                .label_style((FONT, 11))
                .draw()?;
            let k = 64;
            bar.draw_series((0..k).map(|i| {
                let a = lo + (hi - lo) * i as f64 / k as f64;
                let b = lo + (hi - lo) * (i + 1) as f64 / k as f64;
                Rectangle::new(
                    [(0.0, a), (1.0, b)],
                    ViridisRGB::get_color_normalized(0.5 * (a + b), lo, hi).filled(),
                )
            }))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sfcomp-plot-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn every_figure_kind_writes_png_and_svg() {
        let d = tmp("kinds");
        let curve = |label: &str, off: f64| Curve {
            label: label.into(),
            seeds: 3,
            x: vec![0.0, 2.0, 4.0],
            mean: vec![-5000.0 + off, -3000.0 + off, -2000.0 + off],
            lower: vec![-5500.0 + off, -3600.0 + off, -2500.0 + off],
            upper: vec![-4500.0 + off, -2400.0 + off, -1500.0 + off],
        };
        let fig = CurveFigure {
            title: "Transfer".into(),
            columns: 2,
            panels: vec![CurvePanel {
                title: "Pointmass2D".into(),
                x_label: "episode".into(),
                y_label: "return".into(),
                curves: vec![curve("dacgpi", 0.0), curve("sac", -1000.0)],
                reference: Some(("random".into(), -5100.0)),
            }],
        };
        let plane = PlaneFigure {
            title: "Primitives".into(),
            panels: vec![PlanePanel {
                title: "x".into(),
                paths: vec![("dacgpi".into(), vec![(0.0, 0.0), (1.0, 2.0)])],
                points: vec![("end".into(), 4, vec![(1.0, 2.0)])],
            }],
        };
        let heat = HeatFigure {
            title: "kappa".into(),
            axes: ("dx (m)".into(), "dy (m)".into()),
            columns: 2,
            maps: vec![HeatMap {
                title: "k".into(),
                n: 4,
                extent: 20.0,
                values: (0..16).map(f64::from).collect(),
            }],
        };
        let mut files = save(&fig, &d.join("curves")).unwrap();
        files.extend(save(&plane, &d.join("plane")).unwrap());
        files.extend(save(&heat, &d.join("heat")).unwrap());
        for f in files {
            let bytes = std::fs::read(&f).unwrap();
            assert!(
                bytes.len() > 1000,
                "{} is {} bytes",
                f.display(),
                bytes.len()
            );
            if f.extension().is_some_and(|e| e == "png") {
                assert_eq!(&bytes[1..4], b"PNG");
            } else {
                let text = String::from_utf8(bytes).unwrap();
                assert!(text.contains("<svg") && text.trim_end().ends_with("</svg>"));
                if f.ends_with("curves.svg") {
                    // Text stays text: legends and captions are searchable.
                    assert!(text.contains("dacgpi (n=3)") && text.contains("Pointmass2D"));
                }
            }
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
