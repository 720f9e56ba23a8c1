//! `sfcomp experiment` on tiny runs: aggregation against the runs' own metrics,
//! figures written, finished runs reused, a changed config refused, a stop
//! resumable, the probes' outputs, and bad plans explained.

use sfcomp_core::task::EnvId;
use sfcomp_trainer::config::Agent;
use sfcomp_trainer::experiments::{self, mean_sd, Name, Plan};
use sfcomp_trainer::running::train::read_metrics;
use std::path::Path;
use std::process::Command;

mod support;
use support::tmp;

fn plan(name: Name, out: &Path, envs: &[EnvId], agents: &[Agent], seeds: usize) -> Plan {
    let set = |k: &str, v: &str| (k.to_string(), v.to_string());
    Plan {
        envs: Some(envs.to_vec()),
        agents: Some(agents.to_vec()),
        seeds,
        preset: "tiny".into(),
        sets: vec![
            set("robots", "8"),
            set("eval_robots", "4"),
            set("batch_size", "32"),
            set("warmup", "64"),
            set("save_buffer", "false"),
        ],
        jobs: 2,
        ..Plan::new(name, out)
    }
}

fn csv(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn transfer_aggregates_the_runs_and_reuses_them() {
    let out = tmp("transfer");
    let p = plan(
        Name::Transfer,
        &out,
        &[EnvId::Pointmass2d],
        &[Agent::Dacgpi, Agent::Sac],
        2,
    );
    let reports = experiments::run(&p).unwrap();
    assert_eq!(reports.len(), 1);
    let r = &reports[0];
    assert_eq!(r.runs.len(), 4);
    assert!(r.runs.iter().all(|x| x.status == "trained"), "{:?}", r.runs);
    for f in [
        "transfer.png",
        "transfer.svg",
        "curves.csv",
        "final.csv",
        "experiment.json",
    ] {
        let len = std::fs::metadata(out.join(f)).unwrap().len();
        assert!(len > 100, "{f}: {len} bytes");
    }
    // Every row is the mean and sd over the two seeds of that evaluation.
    let rows = csv(&out.join("curves.csv"));
    let head = &rows[0];
    let col = |n: &str| head.iter().position(|h| h == n).unwrap();
    let mut checked = 0;
    for agent in ["dacgpi", "sac"] {
        let runs: Vec<_> = (1..=2)
            .map(|s| {
                read_metrics(&out.join(format!(
                    "runs/{agent}-pointmass2d-regular-train-mixture-s{s}"
                )))
                .unwrap()
            })
            .collect();
        let mine: Vec<&Vec<String>> = rows[1..]
            .iter()
            .filter(|r| r[col("curve")] == agent)
            .collect();
        assert_eq!(mine.len(), runs[0].len(), "{agent}: one row per evaluation");
        for (k, row) in mine.iter().enumerate() {
            let vals: Vec<f64> = runs.iter().map(|m| f64::from(m[k].eval_return)).collect();
            let (m, sd) = mean_sd(&vals);
            let got = |n: &str| row[col(n)].parse::<f64>().unwrap();
            assert_eq!(row[col("seeds")], "2");
            assert!((got("mean") - m).abs() < 1e-2, "{row:?} vs {m}");
            assert!((got("two_sd") - 2.0 * sd).abs() < 1e-2, "{row:?} vs {sd}");
            assert!((got("lower") - (m - 2.0 * sd)).abs() < 2e-2);
            assert!((got("upper") - (m + 2.0 * sd)).abs() < 2e-2);
            checked += 1;
        }
    }
    assert!(checked >= 4);
    // Two agents and the uniform-random baseline on the same evaluation robots.
    assert_eq!(r.finals.len(), 3);
    let random = r.finals.iter().find(|f| f.curve == "random").unwrap();
    assert!(
        random.final_mean.is_finite() && random.final_mean < 0.0,
        "{random:?}"
    );

    // Run again: nothing is retrained.
    let again = experiments::run(&p).unwrap();
    assert!(
        again[0].runs.iter().all(|x| x.status == "done"),
        "{:?}",
        again[0].runs
    );

    // A changed config of the same run is refused, naming the field.
    let mut changed = p.clone();
    changed.sets.push(("lr_sf".into(), "0.001".into()));
    let e = experiments::run(&changed).unwrap_err().to_string();
    assert!(e.contains("another config") && e.contains("lr_sf"), "{e}");

    // The primitives probe reads one of these runs.
    let mut prim = plan(
        Name::Primitives,
        &out.join("prim"),
        &[EnvId::Pointmass2d],
        &[Agent::Dacgpi],
        1,
    );
    prim.from = Some(out.join("runs/dacgpi-pointmass2d-regular-train-mixture-s1"));
    let pr = experiments::run(&prim).unwrap();
    assert!(
        pr[0].probes[0].contains("x-primitive"),
        "{:?}",
        pr[0].probes
    );
    let traj = csv(&out.join("prim/primitives-pointmass2d.csv"));
    assert_eq!(traj[0].join(","), "policy,trajectory,step,x,y,yaw");
    for label in ["x-primitive", "y-primitive", "composite"] {
        let ends = traj.iter().filter(|r| r[0] == label && r[2] == "0").count();
        assert_eq!(ends, 20, "{label}: 20 trajectories");
    }
    assert!(traj[1..]
        .iter()
        .all(|r| r[3].parse::<f32>().unwrap().is_finite()));
    assert!(out.join("prim/primitives-pointmass2d.png").is_file());

    // --from is checked before anything is written: a folder its probes
    // cannot read, or an experiment without a probe.
    let run1 = out.join("runs/dacgpi-pointmass2d-regular-train-mixture-s1");
    let from = |name: Name, envs: &[EnvId], dir: &Path, folder: &Path| {
        let mut q = plan(name, &out.join(dir), envs, &[Agent::Dacgpi], 1);
        q.from = Some(folder.to_path_buf());
        let e = experiments::run(&q).unwrap_err();
        assert!(
            !out.join(dir).exists(),
            "{e}: {} was written",
            dir.display()
        );
        (sfcomp_trainer::cli::error::exit_code(&e), e.to_string())
    };
    let both = [EnvId::Pointmass2d, EnvId::Pointer2d];
    let pm = [EnvId::Pointmass2d];
    for (name, envs, folder, want) in [
        (
            Name::Primitives,
            &pm[..],
            out.join("nothere"),
            "does not exist",
        ),
        (
            Name::Primitives,
            &pm[..],
            out.join("curves.csv"),
            "is not a folder",
        ),
        (Name::Primitives, &pm[..], out.clone(), "has no model.sfc"),
        (
            Name::Primitives,
            &both[..],
            run1.clone(),
            "is a pointmass2d run, and primitives probes pointer2d too: add --env pointmass2d",
        ),
        (
            Name::Transfer,
            &pm[..],
            run1.clone(),
            "experiment transfer has no probe",
        ),
    ] {
        let (code, e) = from(name, envs, Path::new("from-refused"), &folder);
        assert_eq!(code, 2, "{e}");
        assert!(e.contains(want), "`{want}` not in {e}");
    }

    // A damaged line of a run's history fails the aggregation, naming it
    // (the means were over one seed fewer, without a word).
    let metrics = out.join("runs/sac-pointmass2d-regular-train-mixture-s1/metrics.jsonl");
    let good = std::fs::read_to_string(&metrics).unwrap();
    let mut lines: Vec<&str> = good.lines().collect();
    lines[1] = "garbage";
    std::fs::write(&metrics, lines.join("\n") + "\n").unwrap();
    let mut again = p.clone();
    again.no_train = true;
    let e = experiments::run(&again).unwrap_err();
    assert_eq!(sfcomp_trainer::cli::error::exit_code(&e), 2, "{e}");
    assert!(e.to_string().contains("metrics.jsonl line 2"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_stopped_experiment_continues_and_kappa_is_drawn() {
    let out = tmp("kappa");
    let p = plan(Name::Kappa, &out, &[EnvId::Pointmass2d], &[Agent::Dac], 1);
    p.stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let e = experiments::run(&p).unwrap_err().to_string();
    assert!(e.contains("run the same command again"), "{e}");
    p.stop.store(false, std::sync::atomic::Ordering::SeqCst);
    let r = experiments::run(&p).unwrap();
    assert_eq!(r[0].runs[0].status, "trained");
    assert!(r[0].probes[0].contains("kappa"), "{:?}", r[0].probes);
    let rows = csv(&out.join("kappa.csv"));
    assert_eq!(rows[0].join(","), "dx,dy,head,component,action,kappa");
    assert_eq!(rows.len() - 1, 41 * 41 * 4);
    for row in &rows[1..] {
        let k: f32 = row[5].parse().unwrap();
        let a: f32 = row[4].parse().unwrap();
        assert!(k.is_finite() && k >= 0.0, "{row:?}");
        assert!(a.abs() <= 1.0, "{row:?}");
    }
    assert!(out.join("kappa.png").is_file() && out.join("kappa.svg").is_file());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_plans_are_explained_before_training() {
    let out = tmp("bad");
    let refusal = |p: &Plan| experiments::run(p).unwrap_err().to_string();
    for (name, env, agent, seeds, wants) in [
        (
            Name::Features,
            EnvId::Pointer2d,
            Agent::Dac,
            1,
            &["augment", "pointer2d"][..],
        ),
        (Name::Kappa, EnvId::Pointmass2d, Agent::Sac, 1, &["dac"]),
        (
            Name::Single,
            EnvId::Pointmass2d,
            Agent::Sac,
            0,
            &["--seeds"],
        ),
    ] {
        let e = refusal(&plan(name, &out, &[env], &[agent], seeds));
        assert!(wants.iter().all(|w| e.contains(w)), "{e}");
    }
    let mut p = plan(Name::Single, &out, &[EnvId::Pointmass2d], &[Agent::Sac], 1);
    p.sets.push(("robots".into(), "-3".into()));
    let e = refusal(&p);
    assert!(e.contains("robots"), "{e}");
    assert!(
        !out.join("runs").exists(),
        "nothing may be trained for a bad plan"
    );

    let o = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(["experiment", "nonsense"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("transfer") && err.contains("suite"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn only_run_trains_one_run_of_the_pool_in_its_order() {
    let out = tmp("only-run");
    let mut p = plan(
        Name::Transfer,
        &out,
        &[EnvId::Pointmass2d],
        &[Agent::Dacgpi, Agent::Sac],
        1,
    );
    p.sets.push(("episodes".into(), "1".into()));
    let (_, runs) = experiments::pool(&p).unwrap();
    let names: Vec<String> = runs.iter().map(|r| r.dir_name()).collect();
    assert_eq!(names.len(), 2);
    assert!(names.windows(2).all(|w| w[0] < w[1]), "{names:?}");
    p.only_run = Some(2);
    assert!(experiments::run(&p).unwrap().is_empty());
    // Run 2 and nothing else: no other run, no outputs.
    assert!(out.join("runs").join(&names[1]).join("model.sfc").is_file());
    assert!(!out.join("runs").join(&names[0]).exists());
    assert!(!out.join("final.csv").exists());
    p.only_run = Some(3);
    let e = experiments::run(&p).unwrap_err().to_string();
    assert_eq!(e, "--only-run 3: the pool has 2 runs (1 to 2)");
    // The aggregation of a pool that Slurm tasks trained finds run 2 done.
    p.only_run = Some(1);
    experiments::run(&p).unwrap();
    p.only_run = None;
    p.no_train = true;
    let r = experiments::run(&p).unwrap();
    assert!(
        r[0].runs.iter().all(|x| x.status == "done"),
        "{:?}",
        r[0].runs
    );
    assert!(out.join("final.csv").is_file());
    let _ = std::fs::remove_dir_all(&out);
}

/// `sfcomp experiment single` of one SAC run on Pointmass2D, tiny preset.
const SINGLE_SAC: [&str; 10] = [
    "experiment",
    "single",
    "--env",
    "pointmass2d",
    "--agents",
    "sac",
    "--seeds",
    "1",
    "--preset",
    "tiny",
];

/// The tiny plan's settings as `--set` flags, plus `extra`.
fn set_flags(extra: &[&str]) -> Vec<String> {
    [
        "robots=8",
        "eval_robots=4",
        "batch_size=32",
        "warmup=64",
        "save_buffer=false",
    ]
    .iter()
    .chain(extra)
    .flat_map(|s| ["--set".to_string(), (*s).to_string()])
    .collect()
}

#[test]
fn paths_and_only_run_are_refused_as_bad_input_before_training() {
    use std::os::unix::ffi::OsStrExt;
    let dir = tmp("bad-paths");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("afile");
    std::fs::write(&file, b"not a folder").unwrap();
    let not_utf8 = dir.join(std::ffi::OsStr::from_bytes(b"bad\xffname"));
    let base = [&SINGLE_SAC[..], &["--progress", "quiet"]].concat();
    let run = |extra: &[&std::ffi::OsStr]| {
        Command::new(env!("CARGO_BIN_EXE_sfcomp"))
            .args(&base)
            .args(set_flags(&["episodes=1"]))
            .args(extra)
            .output()
            .unwrap()
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    let (o_out, o_runs, o_only) = (os("--out"), os("--runs"), os("--only-run"));
    for (args, wants) in [
        (
            vec![o_out.as_os_str(), not_utf8.as_os_str()],
            &["--out", "not valid UTF-8"][..],
        ),
        (
            vec![
                o_out.as_os_str(),
                dir.join("o").as_os_str(),
                o_runs.as_os_str(),
                not_utf8.as_os_str(),
            ],
            &["--runs", "not valid UTF-8"],
        ),
        (
            vec![o_out.as_os_str(), file.as_os_str()],
            &["--out", "afile", "not a folder"],
        ),
        (
            vec![
                o_out.as_os_str(),
                dir.join("o").as_os_str(),
                o_only.as_os_str(),
                std::ffi::OsStr::new("0"),
            ],
            &["--only-run 0", "the pool has 1 runs"],
        ),
    ] {
        let o = run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(wants.iter().all(|w| err.contains(w)), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    assert!(
        !not_utf8.exists(),
        "nothing may be written for a refused path"
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"not a folder");
    assert!(
        !dir.join("o").join("runs").exists(),
        "nothing may be trained"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stopped_experiment_says_how_to_go_on_and_its_partial_runs_are_not_final() {
    let out = tmp("partial");
    let args: Vec<String> = [&SINGLE_SAC[..], &["--progress", "lines", "--out"]]
        .concat()
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .chain(set_flags(&["episodes=200"]))
        .collect();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Stopped once the run has an evaluation (its first metrics line).
    let started = std::time::Instant::now();
    let has_eval = || {
        std::fs::read_dir(out.join("runs"))
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| {
                std::fs::read_to_string(e.path().join("metrics.jsonl"))
                    .is_ok_and(|m| m.contains('\n'))
            })
    };
    while !has_eval() {
        assert!(
            started.elapsed().as_secs() < 120,
            "no evaluation after 120 s"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the experiment ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(
        err.contains("run the same command again to continue (0 of 1 runs finished)"),
        "{err}"
    );
    // --no-train aggregates what exists: the curve shows the evaluations so
    // far, but the stopped run's last one is not its final return.
    let mut again = args.clone();
    again.push("--no-train".into());
    let o = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(&again)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        said.contains("not finished, so not in final / best") && said.contains("(partial (step"),
        "{said}"
    );
    let finals = csv(&out.join("final.csv"));
    assert!(
        finals[1..].iter().all(|r| r[3] == "random"),
        "a partial run reported as final: {finals:?}"
    );
    let curves = csv(&out.join("curves.csv"));
    assert!(curves[1..].iter().any(|r| r[3] != "random"), "{curves:?}");
    let _ = std::fs::remove_dir_all(&out);
}
