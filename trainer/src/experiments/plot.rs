//! Figures of the experiments, drawn with plotters: learning curves with shaded
//! +-2 sd bands, trajectory / end-point plots and heat maps. Every figure is
//! written twice, as `<stem>.png` and `<stem>.svg`.
//!
//! Text is drawn with the bundled DejaVu Sans (`assets/fonts`), so no system
//! font library is needed.

use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters::style::text_anchor::{HPos, Pos, VPos};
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

/// A tick label without needless decimals: `-1000`, `0.5`, `2.25`, never `-1000.0`.
pub fn tick_label(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let r = v.round();
    if (v - r).abs() <= 1e-9 * v.abs().max(1.0) {
        // `+ 0.0` turns -0 into 0.
        return format!("{:.0}", r + 0.0);
    }
    let s = format!("{v:.6}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// At most `max` ticks at multiples of a round step (1, 2, 2.5 or 5 times a
/// power of ten) within `[lo, hi]`; with `integer`, the step is at least 1, so
/// every tick is a whole number (episodes, metres).
pub fn nice_ticks(lo: f64, hi: f64, max: usize, integer: bool) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi < lo {
        return Vec::new();
    }
    let max = max.max(2);
    let span = (hi - lo).max(f64::MIN_POSITIVE);
    let mut mag = 10f64.powf((span / max as f64).log10().floor());
    let step = loop {
        let found = [1.0, 2.0, 2.5, 5.0]
            .iter()
            .map(|m| m * mag)
            .filter(|s| !integer || (*s >= 1.0 && s.fract() == 0.0))
            .find(|s| (((hi / s).floor() - (lo / s).ceil()) as usize) < max);
        if let Some(s) = found {
            break s;
        }
        mag *= 10.0;
    };
    let (first, last) = ((lo / step).ceil() as i64, (hi / step).floor() as i64);
    (first..=last).map(|k| k as f64 * step).collect()
}

/// An f64 axis with the given ticks, labelled by [`tick_label`].
struct Ticked {
    range: RangedCoordf64,
    ticks: Vec<f64>,
}

fn ticked(lo: f64, hi: f64, ticks: Vec<f64>) -> Ticked {
    Ticked {
        range: (lo..hi).into(),
        ticks,
    }
}

impl Ranged for Ticked {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.range.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.range.range()
    }
}

impl ValueFormatter<f64> for Ticked {
    fn format(value: &f64) -> String {
        tick_label(*value)
    }
}

/// A drawn rectangle in pixels: `(x0, y0, x1, y1)`, ends exclusive.
pub type PixelRect = (i32, i32, i32, i32);

fn rect_of<DB: DrawingBackend, CT: CoordTranslate>(a: &DrawingArea<DB, CT>) -> PixelRect {
    let (x, y) = a.get_pixel_range();
    (x.start, y.start, x.end, y.end)
}

/// Whether two pixel rectangles share a pixel.
pub fn overlaps(a: PixelRect, b: PixelRect) -> bool {
    a.0 < b.2 && b.0 < a.2 && a.1 < b.3 && b.1 < a.3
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

/// One legend entry: what is drawn in the plot, drawn the same way beside its label.
#[derive(Clone, Debug)]
struct Entry {
    label: String,
    colour: RGBColor,
    /// A mean line over a shaded band (a curve) or a dashed line (a reference).
    dashed: bool,
}

const REFERENCE_GREY: RGBColor = RGBColor(110, 110, 110);
/// The reference line's dash and gap, in pixels (plot and legend alike).
const DASH: (u32, u32) = (7, 5);
const LEGEND_FONT: u32 = 14;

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
                        dashed: false,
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
                    dashed: true,
                });
            }
        }
        out
    }

    fn legend_width(&self) -> u32 {
        let chars = self
            .entries()
            .iter()
            .map(|e| e.label.chars().count())
            .max()
            .unwrap_or(0);
        (70 + 9 * chars as u32).clamp(160, 420)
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
        let width = area.dim_in_pixel().0;
        let (panels_area, legend_area) =
            area.split_horizontally(width.saturating_sub(self.legend_width()));
        let entries = self.entries();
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
        let legend = draw_legend(&entries, &legend_area, plots.first().map(|p| p.1))?;
        Ok(CurveLayout {
            plots,
            legends: vec![legend],
            entries: entries
                .iter()
                .map(|e| (e.label.clone(), e.dashed))
                .collect(),
        })
    }
}

impl Figure for CurveFigure {
    fn size(&self) -> (u32, u32) {
        let (rows, cols) = grid(self.panels.len(), self.columns);
        (
            600 * cols as u32 + self.legend_width(),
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

/// The legend, top-aligned with the first panel's plotting area (`top`, in pixels).
fn draw_legend<DB: DrawingBackend>(
    entries: &[Entry],
    area: &DrawingArea<DB, Shift>,
    top: Option<i32>,
) -> Result<PixelRect, Box<dyn Error>>
where
    DB::ErrorType: 'static,
{
    let (ax, ay) = (area.get_base_pixel().0, area.get_base_pixel().1);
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
        if e.dashed {
            for d in dashes(s0, s1, y) {
                area.draw(&d)?;
            }
        } else {
            // As in the plot: the +-2 sd band with the mean line over it.
            area.draw(&Rectangle::new(
                [(s0, y - 6), (s1, y + 6)],
                e.colour.mix(0.18).filled(),
            ))?;
            area.draw(&PathElement::new(
                vec![(s0, y), (s1, y)],
                e.colour.stroke_width(2),
            ))?;
        }
        area.draw_text(&e.label, &style, (s1 + 8, y))?;
    }
    Ok((ax + x0, ay + y0, ax + x1, ay + y1))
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

/// One panel read back from an experiment's `curves.csv`.
#[derive(Clone, Debug)]
pub struct CsvPanel {
    /// Column `panel`.
    pub id: String,
    /// Its curves, in the file's order.
    pub curves: Vec<Curve>,
    /// The `random` row's mean, if any.
    pub random: Option<f64>,
    /// Robots per episode (`robot_steps / (episode * steps)` of the first row after episode 0).
    pub robot_steps_per_episode: Option<f64>,
}

/// The panels of figure `figure` in a `curves.csv` written by `sfcomp experiment`
/// (columns by name: figure, panel, curve, episode, robot_steps, seeds, mean,
/// lower, upper), so a figure can be redrawn without its runs.
///
/// # Errors
/// A missing column or a number that does not parse, with its line.
pub fn curves_from_csv(text: &str, figure: &str) -> Result<Vec<CsvPanel>, String> {
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |n: &str| {
        head.iter()
            .position(|h| *h == n)
            .ok_or_else(|| format!("curves.csv has no column {n}"))
    };
    let (cf, cp, cc) = (col("figure")?, col("panel")?, col("curve")?);
    let (ce, cr, cs) = (col("episode")?, col("robot_steps")?, col("seeds")?);
    let (cm, cl, cu) = (col("mean")?, col("lower")?, col("upper")?);
    let mut panels: Vec<CsvPanel> = Vec::new();
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < head.len() || f[cf] != figure {
            continue;
        }
        let num = |k: usize| {
            f[k].parse::<f64>()
                .map_err(|e| format!("curves.csv line {}: {}: {e}", i + 2, f[k]))
        };
        let k = match panels.iter().position(|p| p.id == f[cp]) {
            Some(k) => k,
            None => {
                panels.push(CsvPanel {
                    id: f[cp].to_string(),
                    curves: Vec::new(),
                    random: None,
                    robot_steps_per_episode: None,
                });
                panels.len() - 1
            }
        };
        let p = &mut panels[k];
        if f[cc] == "random" {
            p.random = Some(num(cm)?);
            continue;
        }
        let (episode, steps) = (num(ce)?, num(cr)?);
        if p.robot_steps_per_episode.is_none() && episode > 0.0 {
            p.robot_steps_per_episode = Some(steps / episode);
        }
        let seeds = f[cs]
            .parse::<usize>()
            .map_err(|e| format!("curves.csv line {}: {e}", i + 2))?;
        let c = match p.curves.iter().position(|c| c.label == f[cc]) {
            Some(c) => c,
            None => {
                p.curves.push(Curve {
                    label: f[cc].to_string(),
                    seeds: 0,
                    x: Vec::new(),
                    mean: Vec::new(),
                    lower: Vec::new(),
                    upper: Vec::new(),
                });
                p.curves.len() - 1
            }
        };
        let c = &mut p.curves[c];
        c.seeds = c.seeds.max(seeds);
        c.x.push(episode);
        c.mean.push(num(cm)?);
        c.lower.push(num(cl)?);
        c.upper.push(num(cu)?);
    }
    Ok(panels)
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

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sfcomp-plot-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn heat_figure() -> HeatFigure {
        let map = |title: &str, scale: f64| HeatMap {
            title: title.into(),
            n: 4,
            extent: 20.0,
            values: (0..16).map(|v| scale * f64::from(v)).collect(),
        };
        HeatFigure {
            title: "kappa".into(),
            axes: ("dx (m)".into(), "dy (m)".into()),
            rows: vec![
                HeatRow {
                    label: "action".into(),
                    scale: Scale::Fixed(-1.0, 1.0),
                    maps: vec![map("a", 0.2), map("b", -0.01)],
                },
                HeatRow {
                    label: "kappa".into(),
                    scale: Scale::ZeroToMax,
                    maps: vec![map("k1", 0.5), map("k2", 0.1)],
                },
            ],
        }
    }

    fn transfer_figure() -> CurveFigure {
        let curve = |label: &str, off: f64| Curve {
            label: label.into(),
            seeds: 5,
            x: vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0],
            mean: vec![
                -5000.0 + off,
                -3000.0 + off,
                -2000.0 + off,
                -1900.0,
                -1800.0,
                -1700.0,
            ],
            lower: vec![
                -5500.0 + off,
                -3600.0 + off,
                -2500.0 + off,
                -2000.0,
                -1900.0,
                -1800.0,
            ],
            upper: vec![
                -4500.0 + off,
                -2400.0 + off,
                -1500.0 + off,
                -1000.0,
                -900.0,
                -800.0,
            ],
        };
        let panel = |title: &str| CurvePanel {
            title: title.into(),
            x_label: "episode".into(),
            y_label: "return".into(),
            curves: vec![curve("dacgpi", 0.0), curve("sac", -1000.0)],
            reference: Some(("uniform random actions".into(), -5100.0)),
        };
        CurveFigure {
            title: "Transfer".into(),
            columns: 3,
            panels: vec![panel("a"), panel("b"), panel("c")],
        }
    }

    #[test]
    fn ticks_are_round_and_labelled_without_needless_decimals() {
        assert_eq!(tick_label(-1000.0), "-1000");
        assert_eq!(tick_label(1.0), "1");
        assert_eq!(tick_label(-0.0), "0");
        assert_eq!(tick_label(0.5), "0.5");
        assert_eq!(tick_label(0.1 + 0.2), "0.3");
        assert_eq!(tick_label(2.25), "2.25");
        // Episodes and metres: whole numbers only, however short the axis.
        for (lo, hi) in [
            (0.0, 10.0),
            (0.0, 2.0),
            (0.0, 1.0),
            (0.0, 100.0),
            (-20.0, 20.0),
        ] {
            let t = nice_ticks(lo, hi, 11, true);
            assert!(t.len() >= 2 && t.len() <= 11, "{lo}..{hi}: {t:?}");
            for v in &t {
                assert!(
                    v.fract() == 0.0 && *v >= lo && *v <= hi,
                    "{lo}..{hi}: {t:?}"
                );
                assert!(!tick_label(*v).contains('.'));
            }
        }
        assert_eq!(
            nice_ticks(0.0, 10.0, 11, true),
            (0..=10).map(f64::from).collect::<Vec<_>>()
        );
        // The heat maps: about five ticks a side.
        assert_eq!(
            nice_ticks(-20.0, 20.0, 5, true),
            vec![-20.0, -10.0, 0.0, 10.0, 20.0]
        );
        // Returns: round thousands or halves, never "-1000.0".
        let y = nice_ticks(-6200.0, -800.0, 8, false);
        assert!(y.len() >= 4 && y.len() <= 8, "{y:?}");
        assert!(y.iter().all(|v| v % 500.0 == 0.0), "{y:?}");
        assert_eq!(
            nice_ticks(-1.0, 1.0, 6, false),
            vec![-1.0, -0.5, 0.0, 0.5, 1.0]
        );
    }

    #[test]
    fn a_curve_figure_has_one_legend_outside_every_plot() {
        let fig = transfer_figure();
        let (w, h) = fig.size();
        let mut buf = vec![0u8; (w * h * 3) as usize];
        font().unwrap();
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let layout = fig.draw_layout(&root).unwrap();
        assert_eq!(layout.plots.len(), 3);
        assert_eq!(layout.legends.len(), 1, "one legend per figure");
        let legend = layout.legends[0];
        assert!(
            legend.2 <= w as i32 && legend.3 <= h as i32,
            "{legend:?} in {w}x{h}"
        );
        for p in &layout.plots {
            assert!(!overlaps(*p, legend), "legend {legend:?} over plot {p:?}");
        }
        // Each label once; the random baseline dashed, as in the plot.
        assert_eq!(
            layout.entries,
            vec![
                ("dacgpi (n=5)".to_string(), false),
                ("sac (n=5)".to_string(), false),
                ("uniform random actions".to_string(), true),
            ]
        );
    }

    #[test]
    fn a_heat_figure_has_one_scale_and_one_bar_per_row() {
        let fig = heat_figure();
        let (w, h) = fig.size();
        let mut buf = vec![0u8; (w * h * 3) as usize];
        font().unwrap();
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let layout = fig.draw_layout(&root).unwrap();
        assert_eq!(layout.bars.len(), 2, "one bar per row");
        // Actions on [-1, 1] whatever the values; kappa from 0 to the row's largest value.
        assert_eq!(layout.bars[0].1, (-1.0, 1.0));
        assert_eq!(layout.bars[1].1, (0.0, 7.5));
        for ((maps, (bar, _)), labels) in
            layout.maps.iter().zip(&layout.bars).zip(&layout.bar_labels)
        {
            let last = maps.last().unwrap();
            // The bar is beside its row's last map, as tall as the maps, its labels inside the figure.
            assert!(
                bar.0 >= last.2 && bar.0 - last.2 < 40,
                "{bar:?} far from {last:?}"
            );
            assert_eq!((bar.1, bar.3), (last.1, last.3));
            assert!(labels.2 <= w as i32 && labels.0 >= bar.2 && labels.2 - labels.0 >= 60);
            for m in maps {
                assert!(!overlaps(*m, *bar));
            }
        }
    }

    #[test]
    fn curves_read_back_from_csv() {
        let csv = "experiment,figure,panel,curve,measure,episode,robot_steps,seeds,mean,sd,two_sd,lower,upper,wall_s
t,transfer,p1,dac,eval_return,0,0,5,-10.000,1,2,-12.000,-8.000,0.5
t,transfer,p1,dac,eval_return,2,128000,5,-5.000,1,2,-7.000,-3.000,9.5
t,other,p9,dac,eval_return,0,0,5,-1.000,1,2,-3.000,1.000,0.5
t,transfer,p1,random,eval_return,0,0,1,-20.000,0,0,-20.000,-20.000,0
";
        let p = curves_from_csv(csv, "transfer").unwrap();
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].id, "p1");
        assert_eq!(p[0].random, Some(-20.0));
        assert_eq!(p[0].robot_steps_per_episode, Some(64000.0));
        let c = &p[0].curves[0];
        assert_eq!((c.label.as_str(), c.seeds), ("dac", 5));
        assert_eq!(
            (c.x.clone(), c.mean.clone()),
            (vec![0.0, 2.0], vec![-10.0, -5.0])
        );
        assert_eq!((c.lower[1], c.upper[1]), (-7.0, -3.0));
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
        let heat = heat_figure();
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
