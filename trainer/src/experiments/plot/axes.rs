//! Axes that read well: padded ranges, "nice" tick values and their labels,
//! panel grids, and the pixel rectangles the layout tests compare.

use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::CoordTranslate;
use plotters::prelude::*;

pub(super) fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let span = (hi - lo).abs().max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

pub(super) fn grid(n: usize, columns: usize) -> (usize, usize) {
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
pub(super) struct Ticked {
    range: RangedCoordf64,
    ticks: Vec<f64>,
}

pub(super) fn ticked(lo: f64, hi: f64, ticks: Vec<f64>) -> Ticked {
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

pub(super) fn rect_of<DB: DrawingBackend, CT: CoordTranslate>(
    a: &DrawingArea<DB, CT>,
) -> PixelRect {
    let (x, y) = a.get_pixel_range();
    (x.start, y.start, x.end, y.end)
}

/// Whether two pixel rectangles share a pixel.
pub fn overlaps(a: PixelRect, b: PixelRect) -> bool {
    a.0 < b.2 && b.0 < a.2 && a.1 < b.3 && b.1 < a.3
}
