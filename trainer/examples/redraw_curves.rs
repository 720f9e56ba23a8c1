//! Redraws the learning-curve figures of `sfcomp experiment` from the
//! `curves.csv` files it wrote, without the runs (e.g. the copies in
//! docs/results/):
//!
//! ```sh
//! cargo run --release -p sfcomp-trainer --example redraw_curves -- docs/results
//! ```
//!
//! For each of transfer, features and single it reads `<dir>/<name>-curves.csv`
//! (or `<dir>/<name>/curves.csv`, a suite's output folder) and writes
//! `<dir>/<figure>.png` and `.svg`, with the titles the experiment gives them.

use sfcomp_core::env::EPISODE_STEPS;
use sfcomp_trainer::experiments::plot::{self, CurveFigure, CurvePanel};
use sfcomp_trainer::experiments::{plan_experiment, Name, Plan};
use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "docs/results".into()),
    );
    for name in [Name::Transfer, Name::Features, Name::Single] {
        let csv = [
            dir.join(format!("{}-curves.csv", name.name())),
            dir.join(name.name()).join("curves.csv"),
        ]
        .into_iter()
        .find(|p| p.is_file());
        let Some(csv) = csv else {
            eprintln!("{}: no curves.csv in {}", name.name(), dir.display());
            continue;
        };
        for f in redraw(name, &csv, &dir)? {
            println!("{}", f.display());
        }
    }
    Ok(())
}

fn redraw(name: Name, csv: &Path, out: &Path) -> Result<Vec<PathBuf>, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(csv).map_err(|e| format!("{}: {e}", csv.display()))?;
    // The experiment's own plan gives the figure and panel titles.
    let plan = Plan {
        no_train: true,
        ..Plan::new(name, out)
    };
    let spec = plan_experiment(name, &plan)?;
    let mut files = Vec::new();
    for fig in &spec.figures {
        let read = plot::curves_from_csv(&text, &fig.stem)?;
        let mut panels = Vec::new();
        for p in &fig.panels {
            let Some(r) = read.iter().find(|r| r.id == p.id) else {
                continue;
            };
            let robots = r
                .robot_steps_per_episode
                .map(|s| (s / EPISODE_STEPS as f64).round() as usize);
            panels.push(CurvePanel {
                title: p.title.clone(),
                // As `sfcomp experiment` labels them.
                x_label: match robots {
                    Some(n) => format!("training episodes ({EPISODE_STEPS} steps of {n} robots)"),
                    None => format!("training episodes ({EPISODE_STEPS} steps)"),
                },
                y_label: "eval return (mean over robots, one episode)".into(),
                curves: r.curves.clone(),
                reference: r.random.map(|v| ("uniform random actions".to_string(), v)),
            });
        }
        if panels.is_empty() {
            continue;
        }
        let figure = CurveFigure {
            title: format!("{} (mean and +-2 sd over seeds)", fig.title),
            columns: if panels.len() == 4 { 2 } else { 3 },
            panels,
        };
        files.extend(plot::save(&figure, &out.join(&fig.stem))?);
    }
    Ok(files)
}
