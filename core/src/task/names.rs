//! The robots' and feature sets' names: printed, parsed (`FromStr`, naming the
//! valid values), and offered to clap (`ValueEnum`, behind the `clap` feature).

use super::{EnvId, FeatureSet};

impl core::fmt::Display for EnvId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

impl core::fmt::Display for FeatureSet {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no [`EnvId`] or [`FeatureSet`]; its message lists the valid names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnknownName {
    /// What kind of name was asked for (`env`, `feature set`).
    pub kind: &'static str,
    /// The valid names, in variant order.
    pub expected: &'static [&'static str],
}

impl core::fmt::Display for UnknownName {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "unknown {} (expected one of: ", self.kind)?;
        for (i, name) in self.expected.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            f.write_str(name)?;
        }
        f.write_str(")")
    }
}

impl core::error::Error for UnknownName {}

const ENV_NAMES: [&str; 3] = [
    EnvId::ALL[0].name(),
    EnvId::ALL[1].name(),
    EnvId::ALL[2].name(),
];
const FEATURE_SET_NAMES: [&str; 3] = [
    FeatureSet::ALL[0].name(),
    FeatureSet::ALL[1].name(),
    FeatureSet::ALL[2].name(),
];

impl core::str::FromStr for EnvId {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Self::from_name(s).ok_or(UnknownName {
            kind: "env",
            expected: &ENV_NAMES,
        })
    }
}

impl core::str::FromStr for FeatureSet {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Self::from_name(s).ok_or(UnknownName {
            kind: "feature set",
            expected: &FEATURE_SET_NAMES,
        })
    }
}

// By hand rather than derived: the derive would spell the names itself, and
// they must stay the ones `name()` (and serde) give.
#[cfg(feature = "clap")]
impl clap::ValueEnum for EnvId {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}

#[cfg(feature = "clap")]
impl clap::ValueEnum for FeatureSet {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}
