//! The core's enums parse and print by their lower-case names, the same in
//! `FromStr`, `Display` and serde's self-describing formats.

use sfcomp_core::task::{EnvId, FeatureSet};

#[test]
fn env_ids_and_feature_sets_round_trip_by_name() {
    for env in EnvId::ALL {
        assert_eq!(env.name().parse::<EnvId>(), Ok(env));
        assert_eq!(env.to_string(), env.name());
        let json = serde_json::to_string(&env).unwrap();
        assert_eq!(json, format!("\"{}\"", env.name()));
        assert_eq!(serde_json::from_str::<EnvId>(&json).unwrap(), env);
    }
    for set in FeatureSet::ALL {
        assert_eq!(set.name().parse::<FeatureSet>(), Ok(set));
        assert_eq!(set.to_string(), set.name());
        let json = serde_json::to_string(&set).unwrap();
        assert_eq!(json, format!("\"{}\"", set.name()));
        assert_eq!(serde_json::from_str::<FeatureSet>(&json).unwrap(), set);
    }
}

#[test]
fn unknown_names_list_the_valid_ones() {
    let e = "quadrotor".parse::<EnvId>().unwrap_err().to_string();
    assert_eq!(
        e,
        "unknown env (expected one of: pointmass2d, pointer2d, pointmass3d)"
    );
    let e = "fancy".parse::<FeatureSet>().unwrap_err().to_string();
    assert_eq!(
        e,
        "unknown feature set (expected one of: simple, regular, augment)"
    );
    // Names are case-sensitive, as on the command line.
    assert!("Pointmass2d".parse::<EnvId>().is_err());
}
