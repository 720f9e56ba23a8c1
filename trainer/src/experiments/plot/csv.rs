//! Curves read back from an experiment's `curves.csv` (to redraw a figure).

use super::Curve;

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
