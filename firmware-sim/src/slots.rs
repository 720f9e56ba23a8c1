//! The models this firmware flies, read from the board's two flash slots.
//!
//! The slot layout and the A/B decision are the core's ([`sfcomp_core::slot`]);
//! this module adds what is particular to the firmware: the shapes it has a
//! plant model and a build of the networks for. A valid blob of any other
//! shape (another robot, another feature set, or a SAC model) is refused like
//! a damaged one, with the loader's message, and the other slot flies.

use sfcomp_core::blob::Blob;
use sfcomp_core::slot::{self, Boot, ModelName, SlotError};
use sfcomp_core::{CompositionModel, ModelKind, Shape};

/// What [`check`] accepts, for messages.
pub const FLIES: &str = "pointmass2d regular or pointer2d regular composition models";

/// A validated model of a shape this firmware flies.
#[derive(Clone, Copy, Debug)]
pub enum Flyable<'a> {
    /// Pointmass2D, regular features (S 7, A 2, D 6).
    Pointmass2d(CompositionModel<'a, 7, 2, 6>),
    /// Pointer2D, regular features (S 10, A 2, D 5).
    Pointer2d(CompositionModel<'a, 10, 2, 5>),
}

impl Flyable<'_> {
    /// The robot, feature set and kind, for reports.
    pub fn name(&self) -> ModelName {
        let (env, features) = match self {
            Flyable::Pointmass2d(m) => (m.info.env, m.info.features),
            Flyable::Pointer2d(m) => (m.info.env, m.info.features),
        };
        ModelName {
            env,
            features,
            kind: ModelKind::Composition,
        }
    }
}

/// Validates one blob (every check of the core's loader) and views it as a
/// model this firmware flies.
///
/// # Errors
/// [`SlotError::Blob`] with the loader's error, or [`SlotError::Unsupported`].
pub fn check(bytes: &[u8]) -> Result<Flyable<'_>, SlotError> {
    let blob = Blob::parse(bytes)?;
    let h = blob.header();
    let found = ModelName {
        env: h.env,
        features: h.features,
        kind: h.kind,
    };
    let unsupported = SlotError::Unsupported {
        found,
        flies: FLIES,
    };
    if h.kind != ModelKind::Composition {
        return Err(unsupported);
    }
    match Shape::of(h.env, h.features) {
        Some(Shape::Pointmass2dRegular) => {
            Ok(Flyable::Pointmass2d(CompositionModel::from_blob(&blob)?))
        }
        Some(Shape::Pointer2dRegular) => {
            Ok(Flyable::Pointer2d(CompositionModel::from_blob(&blob)?))
        }
        _ => Err(unsupported),
    }
}

/// Validates both slot regions (each the whole partition, or at least its
/// header and blob) and decides which to fly.
pub fn boot<'a>(a: &'a [u8], b: &'a [u8]) -> Boot<Flyable<'a>> {
    slot::select(a, b, check)
}
