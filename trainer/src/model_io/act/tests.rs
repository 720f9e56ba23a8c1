use super::*;
use sfcomp_core::blob::writer::{random_model, BlobMeta};

fn blob(kind: ModelKind, env: EnvId, features: FeatureSet) -> Vec<u8> {
    random_model(&BlobMeta::new(kind, env, features).unwrap(), 3).unwrap()
}

fn opts(rule: Option<RuleChoice>) -> ActOptions {
    ActOptions {
        rule,
        ..ActOptions::default()
    }
}

#[test]
fn parse_accepts_nested_and_flat() {
    let a = parse_input(r#"{"obs": [[1, 2], [3, 4.5]], "w": [1, -2]}"#).unwrap();
    assert_eq!(a.obs, vec![vec![1.0, 2.0], vec![3.0, 4.5]]);
    assert_eq!(a.w, Some(vec![vec![1.0, -2.0]]));
    let b = parse_input(r#"{"obs": [1, 2]}"#).unwrap();
    assert_eq!(b.obs, vec![vec![1.0, 2.0]]);
    assert_eq!(b.w, None);
}

#[test]
fn parse_errors_name_the_problem() {
    let msg = |t: &str| parse_input(t).unwrap_err().to_string();
    assert!(msg(r#"{"obs": [[1, NaN]]}"#).contains("NaN"));
    assert!(msg("{\"obs\": [[1,\n -Infinity]]}").contains("line 2"));
    assert!(msg(r#"{"obs": [[1, null]]}"#).contains("obs[0][1] is null"));
    assert!(msg(r#"{"obs": [[1, 1e39]]}"#).contains("not a finite f32"));
    assert!(msg(r#"{"obs": [[1], 2]}"#).contains("obs[1] is a number"));
    assert!(msg(r#"{"obs": []}"#).contains("empty"));
    assert!(msg(r#"{"ob": [[1]]}"#).contains("unknown key \"ob\""));
    assert!(msg(r#"{"w": [[1]]}"#).contains("no \"obs\""));
    assert!(msg(r#"[1]"#).contains("expected an object"));
    assert!(msg(r#"{"obs": [[1]"#).contains("not valid JSON"));
}

#[test]
fn lengths_and_rules_are_checked() {
    let b = blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Simple,
    );
    let dac = Some(RuleChoice::Compose(Rule::Dac));
    let run = |t: &str, o: ActOptions| {
        act(&b, &parse_input(t).unwrap(), &o)
            .unwrap_err()
            .to_string()
    };
    let ok_obs = "[0, 0, 0, 0, 0, 0, 0]";
    assert!(run(r#"{"obs": [[1, 2]], "w": [1, 1]}"#, opts(dac)).contains("observes 7"));
    assert!(run(&format!(r#"{{"obs": {ok_obs}, "w": [1]}}"#), opts(dac)).contains("2 features"));
    assert!(run(&format!(r#"{{"obs": {ok_obs}}}"#), opts(dac)).contains("no \"w\""));
    assert!(run(
        &format!(r#"{{"obs": [{ok_obs}, {ok_obs}, {ok_obs}], "w": [[1, 1], [1, 1]]}}"#),
        opts(dac)
    )
    .contains("2 rows"));
    let input = format!(r#"{{"obs": {ok_obs}, "w": [1, 1]}}"#);
    assert!(run(&input, opts(None)).contains("needs --rule"));
    assert!(run(&input, opts(Some(RuleChoice::Sac))).contains("needs --rule"));
    let wrong_env = ActOptions {
        expect_env: Some(EnvId::Pointer2d),
        ..opts(dac)
    };
    assert!(run(&input, wrong_env).contains("for pointmass2d, not pointer2d"));
    // Paper-mode MSF refuses a negative task, naming the row.
    let neg = format!(r#"{{"obs": [{ok_obs}, {ok_obs}], "w": [[1, 1], [1, -1]]}}"#);
    assert!(run(&neg, opts(Some(RuleChoice::Compose(Rule::Msf)))).starts_with("row 1:"));
}

#[test]
fn sac_blobs_act_with_their_policy() {
    let b = blob(ModelKind::Sac, EnvId::Pointer2d, FeatureSet::Regular);
    let input = parse_input(r#"{"obs": [[0, 0, 0, 0, 0, 0, 0, 0, 1, 2]]}"#).unwrap();
    let out = act(&b, &input, &opts(None)).unwrap();
    assert_eq!(out.rule, "sac");
    assert_eq!(out.actions.len(), 1);
    let q = out.q.as_ref().unwrap();
    assert_eq!((q.shape(), q.len()), (RowShape::Scalar, 1));
    let err = act(&b, &input, &opts(Some(RuleChoice::Compose(Rule::SfGpi)))).unwrap_err();
    assert!(err.to_string().contains("SAC model"));
    let sampled = ActOptions {
        mode: Mode::Explore,
        ..opts(Some(RuleChoice::Sac))
    };
    let a = act(&b, &input, &sampled).unwrap();
    let b2 = act(&b, &input, &sampled).unwrap();
    assert_eq!(a, b2, "same seed, same samples");
}

#[test]
fn fresh_rows_do_not_depend_on_their_neighbours() {
    let b = blob(
        ModelKind::Composition,
        EnvId::Pointmass3d,
        FeatureSet::Regular,
    );
    let o = "[0.5, -1, 0.2, 0, 0, 0, 0.1, 0, 0, 0]";
    let w = "[1, 0, 0, 0, 0, 1, 0, 10]";
    let explore = ActOptions {
        mode: Mode::Explore,
        seed: 9,
        ..opts(Some(RuleChoice::Compose(Rule::DacGpi)))
    };
    let two = parse_input(&format!(r#"{{"obs": [{o}, {o}], "w": {w}}}"#)).unwrap();
    let one = parse_input(&format!(r#"{{"obs": [{o}], "w": {w}}}"#)).unwrap();
    let det = opts(Some(RuleChoice::Compose(Rule::DacGpi)));
    let d2 = act(&b, &two, &det).unwrap();
    assert_eq!(
        d2.impact.as_ref().unwrap().row(0),
        d2.impact.as_ref().unwrap().row(1)
    );
    let seq = act(
        &b,
        &two,
        &ActOptions {
            sequence: true,
            ..det
        },
    )
    .unwrap();
    assert_ne!(
        seq.impact.as_ref().unwrap().row(0),
        seq.impact.as_ref().unwrap().row(1),
        "the smoothed impact carries over in a sequence"
    );
    let e2 = act(&b, &two, &explore).unwrap();
    let e1 = act(&b, &one, &explore).unwrap();
    assert_eq!(e2.actions.row(0), e1.actions.row(0));
    assert_ne!(
        e2.actions.row(0),
        e2.actions.row(1),
        "rows draw from their own streams"
    );
}

#[test]
fn parse_refuses_a_key_given_twice() {
    let msg = |t: &str| parse_input(t).unwrap_err().to_string();
    assert!(msg(r#"{"obs": [1], "w": [1], "w": [2]}"#).contains("key \"w\" is given twice"));
    assert!(msg(r#"{"obs": [1], "obs": [1]}"#).contains("key \"obs\" is given twice"));
}

#[test]
fn long_keys_are_quoted_cut_at_a_character_boundary() {
    let key = "é".repeat(100);
    let m = parse_input(&format!(r#"{{"obs": [1], "{key}": 1}}"#))
        .unwrap_err()
        .to_string();
    assert!(
        m.contains(&format!("\"{}...\" (200 bytes)", "é".repeat(40))),
        "{m}"
    );
    assert!(parse_input(r#"{"obs": [1], "ob": 1}"#)
        .unwrap_err()
        .to_string()
        .contains("unknown key \"ob\" (expected"));
}

#[test]
fn control_characters_of_a_key_are_escaped_in_the_message() {
    let m = parse_input(r#"{"obs": [1], "\u001b[2J\u0000w\n": 1}"#)
        .unwrap_err()
        .to_string();
    assert!(m.contains(r#""\u{1b}[2J\0w\n""#), "{m}");
    assert!(!m.contains(['\u{1b}', '\0', '\n']), "{m:?}");
}

#[test]
fn the_table_names_only_the_diagnostics_its_rule_gives() {
    let b = blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Simple,
    );
    let input = parse_input(r#"{"obs": [0, 0, 0, 0, 0, 0, 0], "w": [1, 1]}"#).unwrap();
    for rule in Rule::ALL {
        let out = act(&b, &input, &opts(Some(RuleChoice::Compose(rule)))).unwrap();
        let json = serde_json::to_value(&out).unwrap();
        let t = table(&out);
        let footer = t.lines().last().unwrap();
        let listed: Vec<&str> = footer
            .trim_start_matches("(all diagnostics: ")
            .trim_end_matches(": --json)")
            .split(", ")
            .collect();
        for d in [
            "q",
            "impact",
            "advantage",
            "kappa",
            "gating",
            "composed_std",
            "chosen",
        ] {
            assert_eq!(
                listed.contains(&d),
                json.get(d).is_some(),
                "{}: {d} in {footer:?}",
                rule.name()
            );
        }
    }
}
