//! Why a task, a feature map or their inputs were refused.

use super::{feature_dim, EnvId, FeatureSet, MAX_FEATURES};

/// What went wrong with a task, a feature map or their inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskError {
    /// The env has no such feature set (the pointer has only `regular`).
    NoSuchFeatureSet {
        /// The env asked for.
        env: EnvId,
        /// The feature set asked for.
        features: FeatureSet,
    },
    /// An observation of the wrong length for the env.
    ObservationLength {
        /// The env.
        env: EnvId,
        /// Its observation size S.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A feature buffer of the wrong length.
    FeatureLength {
        /// Feature dimension d.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A weight vector of the wrong length.
    WeightLength {
        /// Feature dimension d.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// More than [`MAX_FEATURES`] weights.
    TooManyFeatures {
        /// The length given.
        got: usize,
    },
    /// A task weight is NaN or infinite.
    NonFiniteWeight {
        /// Its index in the weight vector.
        index: usize,
    },
    /// A mixture's switch distance is negative or not finite.
    BadSwitchDistance,
    /// The observation gives no finite goal distance (it holds a NaN).
    NonFiniteObservation,
}

impl core::fmt::Display for TaskError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            TaskError::NoSuchFeatureSet { env, features } => {
                write!(f, "env {env} has no feature set {features}")?;
                let mut sep = " (it has: ";
                for set in FeatureSet::ALL {
                    if feature_dim(env, set).is_some() {
                        write!(f, "{sep}{set}")?;
                        sep = ", ";
                    }
                }
                f.write_str(")")
            }
            TaskError::ObservationLength { env, expected, got } => {
                write!(f, "observation of {env} has {expected} values, got {got}")
            }
            TaskError::FeatureLength { expected, got } => {
                write!(f, "feature vector has {expected} values, got {got}")
            }
            TaskError::WeightLength { expected, got } => {
                write!(f, "task weights need {expected} values, got {got}")
            }
            TaskError::TooManyFeatures { got } => {
                write!(f, "at most {MAX_FEATURES} features, got {got}")
            }
            TaskError::NonFiniteWeight { index } => {
                write!(f, "task weight w[{index}] is not finite")
            }
            TaskError::BadSwitchDistance => {
                f.write_str("the mixture's switch distance must be finite and >= 0")
            }
            TaskError::NonFiniteObservation => {
                f.write_str("the observation's goal distance is not finite")
            }
        }
    }
}

impl core::error::Error for TaskError {}
