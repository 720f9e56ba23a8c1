//! The boot decision: which slot to fly, and why.

use core::fmt;

use super::{read, SlotError, SlotId};

/// What [`select`] found in one slot.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict<T> {
    /// Valid: its generation and the validated model.
    Valid {
        /// The header's generation.
        generation: u32,
        /// What the caller's check made of the blob.
        model: T,
    },
    /// Refused, with the reason.
    Refused(SlotError),
}

impl<T> Verdict<T> {
    fn generation(&self) -> Option<u32> {
        match self {
            Verdict::Valid { generation, .. } => Some(*generation),
            Verdict::Refused(_) => None,
        }
    }
}

/// Why the flown slot was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Choice {
    /// Both valid; this one has the higher generation.
    Newer,
    /// Both valid with the same generation: A, by rule.
    TieGoesToA,
    /// The other slot was refused.
    Fallback,
}

/// The boot decision over both slots.
#[derive(Clone, Debug, PartialEq)]
pub struct Boot<T> {
    /// Slot A's verdict.
    pub a: Verdict<T>,
    /// Slot B's verdict.
    pub b: Verdict<T>,
}

impl<T> Boot<T> {
    /// One slot's verdict.
    pub fn verdict(&self, slot: SlotId) -> &Verdict<T> {
        match slot {
            SlotId::A => &self.a,
            SlotId::B => &self.b,
        }
    }

    /// The slot to fly and why; `None` when neither is valid (safe mode).
    pub fn choice(&self) -> Option<(SlotId, Choice)> {
        match (self.a.generation(), self.b.generation()) {
            (Some(a), Some(b)) if b > a => Some((SlotId::B, Choice::Newer)),
            (Some(a), Some(b)) if a > b => Some((SlotId::A, Choice::Newer)),
            (Some(_), Some(_)) => Some((SlotId::A, Choice::TieGoesToA)),
            (Some(_), None) => Some((SlotId::A, Choice::Fallback)),
            (None, Some(_)) => Some((SlotId::B, Choice::Fallback)),
            (None, None) => None,
        }
    }

    /// The model to fly, its slot and generation; `None` in safe mode.
    pub fn flown(&self) -> Option<(SlotId, u32, &T)> {
        let (slot, _) = self.choice()?;
        match self.verdict(slot) {
            Verdict::Valid { generation, model } => Some((slot, *generation, model)),
            Verdict::Refused(_) => None,
        }
    }

    /// The report line for people: `flying slot A (generation 3): newer than
    /// slot B (generation 2)`, `flying slot B (generation 1): slot A refused:
    /// ...`, or `safe mode: slot A refused: ...; slot B refused: ...`.
    pub fn report(&self) -> Report<'_, T> {
        Report(self)
    }
}

/// [`Boot::report`]'s line.
pub struct Report<'b, T>(&'b Boot<T>);

impl<T> fmt::Display for Report<'_, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let boot = self.0;
        let refused = |f: &mut fmt::Formatter<'_>, slot: SlotId| match boot.verdict(slot) {
            Verdict::Refused(e) => write!(f, "slot {} refused: {e}", slot.name()),
            Verdict::Valid { generation, .. } => {
                write!(f, "slot {} (generation {generation})", slot.name())
            }
        };
        match boot.flown() {
            None => {
                write!(f, "safe mode: ")?;
                refused(f, SlotId::A)?;
                write!(f, "; ")?;
                refused(f, SlotId::B)
            }
            Some((slot, generation, _)) => {
                write!(f, "flying slot {} (generation {generation}): ", slot.name())?;
                match boot.choice() {
                    Some((_, Choice::Newer)) => write!(f, "newer than ")?,
                    Some((_, Choice::TieGoesToA)) => write!(f, "same generation as ")?,
                    _ => {}
                }
                refused(f, slot.other())
            }
        }
    }
}

/// Validates both slot regions and decides. `check` validates a blob's bytes
/// (the core's loader, and whatever the firmware adds: the shapes it flies)
/// and returns the model view the firmware flies.
pub fn select<'a, T>(
    a: &'a [u8],
    b: &'a [u8],
    mut check: impl FnMut(&'a [u8]) -> Result<T, SlotError>,
) -> Boot<T> {
    let mut verdict = |region: &'a [u8]| match read(region) {
        Err(e) => Verdict::Refused(e),
        Ok((header, blob)) => match check(blob) {
            Ok(model) => Verdict::Valid {
                generation: header.generation,
                model,
            },
            Err(e) => Verdict::Refused(e),
        },
    };
    Boot {
        a: verdict(a),
        b: verdict(b),
    }
}
