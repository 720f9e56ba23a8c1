//! Aggregation: per curve and evaluation, the mean and standard deviation over
//! seeds; per curve, the first, final and best returns.

use super::plan::{CurveSpec, Measure};
use crate::running::train::{self, Metrics, TrainError};
use serde::Serialize;
use std::path::Path;

/// Sample mean and standard deviation (n - 1; 0 for one value).
pub fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = x.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, 0.0);
    }
    let v = x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1) as f64;
    (m, v.sqrt())
}

/// One evaluation of a curve, aggregated over its seeds.
#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    /// Training episodes done.
    pub episode: f64,
    /// Robot-steps done.
    pub robot_steps: u64,
    /// Seeds that reached this evaluation.
    pub seeds: usize,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation over seeds.
    pub sd: f64,
    /// Mean training seconds at this evaluation.
    pub wall_s: f64,
}

pub(super) fn measure_of(m: &Metrics, measure: &Measure) -> Option<f64> {
    match measure {
        Measure::Eval => Some(f64::from(m.eval_return)),
        Measure::Also(t) => m.eval_also.get(t.name()).map(|v| f64::from(*v)),
    }
}

/// Aggregates a curve's runs: evaluation `k` of every seed that has it; also
/// each run's metrics, with its folder name. A run without a metrics.jsonl
/// has not started and is left out (final.csv counts its seeds); one whose
/// metrics.jsonl cannot be read or holds a line that is not a record is an
/// error, as for every other reader of a run's history: the means would
/// otherwise be over fewer seeds than the pool holds, without a word.
///
/// # Errors
/// [`TrainError::Read`], [`TrainError::BadMetrics`].
pub(super) fn aggregate(curve: &CurveSpec, runs: &Path) -> Result<Aggregated, TrainError> {
    let mut named: Vec<(String, Vec<Metrics>)> = Vec::new();
    for r in &curve.runs {
        let name = r.dir_name();
        match train::read_metrics(&runs.join(&name)) {
            Ok(m) if !m.is_empty() => named.push((name, m)),
            Ok(_) => {}
            Err(TrainError::Read(_, e)) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    let metrics: Vec<&Vec<Metrics>> = named.iter().map(|(_, m)| m).collect();
    let len = metrics.iter().map(|m| m.len()).max().unwrap_or(0);
    let points = (0..len)
        .filter_map(|k| {
            let at: Vec<&Metrics> = metrics.iter().filter_map(|m| m.get(k)).collect();
            let vals: Vec<f64> = at
                .iter()
                .filter_map(|m| measure_of(m, &curve.measure))
                .collect();
            if vals.is_empty() {
                return None;
            }
            let (mean, sd) = mean_sd(&vals);
            let first = at.first()?;
            Some(CurvePoint {
                episode: first.episode,
                robot_steps: first.robot_steps,
                seeds: vals.len(),
                mean,
                sd,
                wall_s: at.iter().map(|m| m.wall_s).sum::<f64>() / at.len() as f64,
            })
        })
        .collect();
    Ok((points, named))
}

/// A curve's points, and each run's metrics with its folder name.
pub(super) type Aggregated = (Vec<CurvePoint>, Vec<(String, Vec<Metrics>)>);

/// Final and best returns of a curve over its seeds.
#[derive(Clone, Debug, Serialize)]
pub struct FinalRow {
    /// Figure stem.
    pub figure: String,
    /// Panel id.
    pub panel: String,
    /// Curve label.
    pub curve: String,
    /// Seeds with a finished run.
    pub seeds: usize,
    /// Mean over seeds of the first evaluation (untrained networks).
    pub first_mean: f64,
    /// Mean over seeds of the last evaluation.
    pub final_mean: f64,
    /// Two standard deviations of the last evaluation over seeds.
    pub final_two_sd: f64,
    /// Mean over seeds of each seed's best evaluation.
    pub best_mean: f64,
    /// Two standard deviations of the best evaluations.
    pub best_two_sd: f64,
    /// Mean training seconds of a run.
    pub wall_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_sd() {
        let (m, s) = mean_sd(&[1.0, 2.0, 3.0, 4.0]);
        assert!((m - 2.5).abs() < 1e-12);
        assert!((s - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(mean_sd(&[7.0]), (7.0, 0.0));
        assert!(mean_sd(&[]).0.is_nan());
    }
}
