//! The core's enums parse and print by their lower-case names, the same in
//! `FromStr`, `Display` and serde's self-describing formats.

use std::fmt::{Debug, Display};
use std::str::FromStr;

use serde::de::DeserializeOwned;
use serde::Serialize;
use sfcomp_core::task::{EnvId, FeatureSet};

/// `value` parses from `name`, prints as it, and is it in JSON, both ways.
#[track_caller]
fn round_trips_by_name<T>(value: T, name: &str)
where
    T: Copy + FromStr + Display + Serialize + DeserializeOwned + PartialEq + Debug,
    T::Err: PartialEq + Debug,
{
    assert_eq!(name.parse::<T>(), Ok(value));
    assert_eq!(value.to_string(), name);
    let json = serde_json::to_string(&value).unwrap();
    assert_eq!(json, format!("\"{name}\""));
    assert_eq!(serde_json::from_str::<T>(&json).unwrap(), value);
}

#[test]
fn env_ids_and_feature_sets_round_trip_by_name() {
    for env in EnvId::ALL {
        round_trips_by_name(env, env.name());
    }
    for set in FeatureSet::ALL {
        round_trips_by_name(set, set.name());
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
