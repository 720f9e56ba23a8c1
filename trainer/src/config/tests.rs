use super::layers::defaults_table;
use super::*;

fn set(k: &str, v: &str) -> (String, String) {
    (k.into(), v.into())
}

#[test]
fn every_builtin_preset_resolves_for_every_agent_and_env() {
    for (p, _) in PRESETS {
        for agent in Agent::ALL {
            for env in EnvId::ALL {
                let features = "regular";
                let cfg = resolve(
                    p,
                    &[
                        set("agent", agent.name()),
                        set("env", env.name()),
                        set("features", features),
                    ],
                )
                .unwrap_or_else(|e| panic!("{p} {agent} {env}: {e}"));
                assert_eq!(cfg.agent, agent);
            }
        }
    }
}

#[test]
fn paper_preset_mirrors_the_published_configuration() {
    let dac = resolve("paper", &[set("agent", "dac")]).unwrap();
    assert_eq!(
        (dac.robots, dac.batch_size, dac.buffer_size),
        (1024, 4096, 2_000_000)
    );
    assert_eq!(
        (dac.lr_sf, dac.lr_policy, dac.lr_alpha),
        (0.009145, 0.001234, 3e-4)
    );
    assert_eq!((dac.episodes, dac.eval_every), (50, 2));
    let gpi = resolve("paper", &[set("agent", "sfgpi")]).unwrap();
    assert_eq!((gpi.lr_sf, gpi.lr_policy), (0.004976, 0.001527));
    let sac = resolve("paper", &[set("agent", "sac")]).unwrap();
    assert_eq!((sac.lr_sf, sac.lr_policy), (0.00818, 0.003568));
    assert_eq!(sac.target_action(), TargetAction::Sample);
    let ptr = resolve("paper", &[set("env", "pointer2d")]).unwrap();
    assert_eq!((ptr.episodes, ptr.eval_every), (100, 4));
}

#[test]
fn overrides_apply_in_order_and_keep_types() {
    let c = resolve(
        "tiny",
        &[set("robots", "7"), set("gamma", "1"), set("robots", "9")],
    )
    .unwrap_err();
    assert!(c.to_string().contains("gamma"), "{c}");
    let c = resolve(
        "tiny",
        &[set("robots", "7"), set("gamma", "0.5"), set("robots", "9")],
    )
    .unwrap();
    assert_eq!((c.robots, c.gamma), (9, 0.5));
    let c = resolve("tiny", &[set("target_entropy", "-1")]).unwrap();
    assert_eq!(c.target_entropy(), -1.0);
    let back = load_str(&c.to_toml());
    assert_eq!(back, c);
}

fn load_str(s: &str) -> Config {
    let t: toml::Table = toml::from_str(s).unwrap();
    from_table(t).unwrap()
}

#[test]
fn bad_input_names_the_problem() {
    let e = |o: &[(String, String)]| resolve("tiny", o).unwrap_err().to_string();
    let s = e(&[set("robotz", "3")]);
    assert!(
        s.contains("unknown field `robotz`") && s.contains("did you mean `robots`?"),
        "{s}"
    );
    assert!(
        e(&[set("robots", "many")]).contains("field `robots`: expects a whole number, got string")
    );
    assert!(e(&[set("robots", "-4")]).contains("field `robots`: must not be negative"));
    assert!(e(&[set("robots", "0")]).contains("field `robots`: must be between 1"));
    assert!(e(&[set("agent", "ppo")]).contains("field `agent`"));
    let s = e(&[set("env", "quadrotor")]);
    assert!(
        s.contains("field `env`") && s.contains("`quadrotor`") && s.contains("pointer2d"),
        "{s}"
    );
    let s = e(&[set("also_eval", "eval-nav,eval-hoover")]);
    assert!(
        s.contains("also_eval") && s.contains("`eval-hoover`") && s.contains("eval-hov"),
        "{s}"
    );
    assert!(e(&[set("also_eval", "3")]).contains("field `also_eval`: expects a list of names"));
    let s = e(&[set("env", "pointer2d"), set("features", "simple")]);
    assert!(
        s.contains("field `features`") && s.contains("has: regular"),
        "{s}"
    );
    let s = e(&[set("agent", "msf"), set("features", "simple")]);
    assert!(
        s.contains("field `train_task`") && s.contains("w != 0"),
        "{s}"
    );
    let s = e(&[
        set("agent", "msf"),
        set("features", "simple"),
        set("train_task", "single"),
    ]);
    assert!(
        s.contains("field `eval_task`") && s.contains("hover part"),
        "{s}"
    );
    assert!(e(&[set("target_entropy_bonus", "true")]).contains("target_action"));
    let s = resolve("nosuchpreset", &[]).unwrap_err().to_string();
    assert!(
        s.contains("unknown preset `nosuchpreset`") && s.contains("tiny, quick, paper"),
        "{s}"
    );
    assert!(parse_override("robots").is_err());
}

#[test]
fn preset_files_are_checked_too() {
    let dir = std::env::temp_dir().join(format!("sfcomp-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("mine.toml");
    std::fs::write(&p, "robots = 3\n[agents.sac]\nlr_sf = 0.1\n").unwrap();
    let c = resolve(p.to_str().unwrap(), &[set("agent", "sac")]).unwrap();
    assert_eq!((c.robots, c.lr_sf), (3, 0.1));
    std::fs::write(&p, "robots = 3\n[agents.sac]\nlr_sff = 0.1\n").unwrap();
    let s = resolve(p.to_str().unwrap(), &[set("agent", "sac")])
        .unwrap_err()
        .to_string();
    assert!(
        s.contains("unknown field `lr_sff`") && s.contains("[agents.sac]"),
        "{s}"
    );
    // A table for a robot or agent that does not exist would never apply.
    for (text, want) in [
        (
            "[envs.pointmas2d]\nrobots = 16\n",
            "unknown env `pointmas2d`",
        ),
        ("[envs.mars]\nrobots = 16\n", "unknown env `mars`"),
        ("[agents.dac-gpi]\nrobots = 16\n", "unknown agent `dac-gpi`"),
        // A table that changed the env or agent would apply the old one's
        // table and skip the new one's.
        (
            "[envs.pointmass2d]\nenv = \"pointer2d\"\n[envs.pointer2d]\nrobots = 3\n",
            "[envs.pointmass2d] sets `env`",
        ),
        (
            "[agents.sac]\nagent = \"dac\"\n[agents.dac]\nrobots = 3\n",
            "[agents.sac] sets `agent`",
        ),
        (
            "[agents.dac]\nenv = \"pointer2d\"\n",
            "[agents.dac] sets `env`",
        ),
    ] {
        std::fs::write(&p, text).unwrap();
        let s = resolve(p.to_str().unwrap(), &[set("agent", "sac")])
            .unwrap_err()
            .to_string();
        assert!(s.contains(want), "{s}");
    }
    std::fs::write(&p, "[envs.pointmas2d]\nrobots = 16\n").unwrap();
    let s = resolve(p.to_str().unwrap(), &[]).unwrap_err().to_string();
    assert!(s.contains("did you mean `pointmass2d`?"), "{s}");
    std::fs::write(&p, "[agents.foo]\nrobots = 16\n").unwrap();
    let s = resolve(p.to_str().unwrap(), &[]).unwrap_err().to_string();
    assert!(!s.contains("did you mean"), "{s}");
    std::fs::write(&p, "[agents.dac-gpi]\nrobots = 16\n").unwrap();
    let s = resolve(p.to_str().unwrap(), &[]).unwrap_err().to_string();
    assert!(s.contains("did you mean `dacgpi`?"), "{s}");
    std::fs::write(&p, "robots = [").unwrap();
    assert!(resolve(p.to_str().unwrap(), &[])
        .unwrap_err()
        .to_string()
        .contains("cannot read config"));
    // The error quotes the line at fault, cut after 200 characters.
    std::fs::write(&p, format!("robots = {}", "[".repeat(20_000))).unwrap();
    let s = resolve(p.to_str().unwrap(), &[]).unwrap_err().to_string();
    assert!(
        s.len() < 1000 && s.contains("[[[..."),
        "{} bytes: {s}",
        s.len()
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn field_docs_cover_every_field() {
    // Every serialised field plus the optional ones left out of the defaults.
    let mut fields: Vec<String> = defaults_table().keys().cloned().collect();
    fields.extend(["target_entropy".to_string(), "target_action".to_string()]);
    fields.sort();
    assert_eq!(field_names(), fields);
    for (name, doc) in FIELD_DOCS {
        assert!(doc.len() > 5, "{name}");
    }
    let docs = field_docs();
    for f in field_names() {
        assert!(
            docs.lines()
                .any(|l| l.starts_with(&f) && l.len() > f.len() + 5),
            "{f}"
        );
    }
}

#[test]
fn sac_bootstraps_with_a_sample_unless_told_otherwise() {
    let sac = Config {
        agent: Agent::Sac,
        ..Config::default()
    };
    assert_eq!(sac.target_action(), TargetAction::Sample);
    assert_eq!(Config::default().target_action(), TargetAction::Mean);
    // A user preset without [agents.sac] gets the method's value.
    let dir = std::env::temp_dir().join(format!("sfcomp-cfg-sac-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("nosac.toml");
    std::fs::write(&p, "robots = 3\n[agents.dac]\nlr_sf = 0.1\n").unwrap();
    let path = p.to_str().unwrap();
    let c = resolve(path, &[set("agent", "sac")]).unwrap();
    assert_eq!(c.target_action(), TargetAction::Sample);
    let c = resolve(path, &[set("agent", "dac")]).unwrap();
    assert_eq!(c.target_action(), TargetAction::Mean);
    let c = resolve(path, &[set("agent", "sac"), set("target_action", "mean")]).unwrap();
    assert_eq!(c.target_action(), TargetAction::Mean);
    assert_eq!(load_str(&c.to_toml()), c);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn also_eval_is_a_list_and_reads_old_comma_strings() {
    let c = resolve("tiny", &[set("also_eval", "[\"eval-nav\", \"eval-hov\"]")]).unwrap();
    assert_eq!(c.also_eval, vec![TaskName::EvalNav, TaskName::EvalHov]);
    assert!(c
        .to_toml()
        .contains("also_eval = [\"eval-nav\", \"eval-hov\"]"));
    let c2 = resolve("tiny", &[set("also_eval", "eval-nav, eval-hov")]).unwrap();
    assert_eq!(c2, c);
    // A run folder's config.toml from before the list.
    let mut t: toml::Table = toml::from_str(&Config::default().to_toml()).unwrap();
    t.insert("also_eval".into(), toml::Value::String("eval-nav".into()));
    assert_eq!(from_table(t).unwrap().also_eval, vec![TaskName::EvalNav]);
    let none = resolve("tiny", &[set("also_eval", "")]).unwrap();
    assert!(none.also_eval.is_empty());
}
