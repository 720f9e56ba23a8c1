//! Flash slots: where a board keeps its models, so that a new model is a
//! flash write, not a firmware build, and a damaged one is survived.
//!
//! A board has two slots, A and B, at fixed flash addresses ([`Board`]). A slot
//! holds a 64-byte [`SlotHeader`] (generation number, blob length, its own
//! CRC) and then the blob itself. At boot, [`select`] validates both (header,
//! then the blob with the core's loader: magic, version, CRC, shapes,
//! finiteness) and flies the valid one with the higher generation; it falls
//! back to the other when one is damaged, and reports both verdicts.
//!
//! Layout of a slot (integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 0..4 | magic `b"SFSL"` |
//! | 4..6 | slot layout version (`u16`, [`SLOT_VERSION`]) |
//! | 6..8 | zero |
//! | 8..12 | generation (`u32`; the exporter's `--generation`) |
//! | 12..16 | blob length `L` (`u32`) |
//! | 16..20 | CRC-32 of bytes 0..16 |
//! | 20..64 | zero |
//! | 64..64+L | the blob (its own preamble, header, CRC and tensors) |
//! | 64+L.. | whatever the flash holds (erased: `0xff`), never read |
//!
//! The header is 64 bytes so that a slot starting on a flash sector keeps the
//! blob's tensors on their 64-byte alignment.

mod board;
mod boot;

pub use board::{Board, Region};
pub use boot::{select, Boot, Choice, Report, Verdict};

use core::fmt;

use crate::blob::{crc32, BlobError};

/// First four bytes of a slot.
pub const SLOT_MAGIC: [u8; 4] = *b"SFSL";
/// The slot layout version written and read.
pub const SLOT_VERSION: u16 = 1;
/// Bytes before the blob.
pub const HEADER_LEN: usize = 64;

/// One of the two slots.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlotId {
    /// Slot A.
    A,
    /// Slot B.
    B,
}

impl SlotId {
    /// Both, in the order they are validated (and preferred on a tie).
    pub const ALL: [SlotId; 2] = [SlotId::A, SlotId::B];

    /// `"A"` or `"B"`.
    pub const fn name(self) -> &'static str {
        match self {
            SlotId::A => "A",
            SlotId::B => "B",
        }
    }

    /// The other slot.
    pub const fn other(self) -> SlotId {
        match self {
            SlotId::A => SlotId::B,
            SlotId::B => SlotId::A,
        }
    }
}

/// The decoded header of a slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotHeader {
    /// Higher is newer.
    pub generation: u32,
    /// Length of the blob after the header.
    pub blob_len: u32,
}

/// Why a slot cannot be flown.
#[derive(Clone, Debug, PartialEq)]
pub enum SlotError {
    /// The header is erased flash (every byte `0xff`): nothing was written.
    Erased,
    /// The slot region is shorter than the header or the blob it announces.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes the slot region has.
        found: usize,
    },
    /// Not a slot header.
    BadMagic {
        /// The bytes found.
        found: [u8; 4],
    },
    /// Another slot layout version.
    UnsupportedVersion {
        /// The version found.
        found: u16,
    },
    /// The header's CRC disagrees with its bytes (or its reserved bytes are not zero).
    HeaderChecksum {
        /// CRC stored.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// The blob, refused by the core's loader.
    Blob(BlobError),
    /// A valid blob of a model this firmware does not fly.
    Unsupported {
        /// What the blob holds, e.g. `pointmass3d regular composition`.
        found: ModelName,
        /// What the firmware flies, e.g. `pointmass2d regular or pointer2d regular composition models`.
        flies: &'static str,
    },
}

/// A model's robot, feature set and kind, for messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModelName {
    /// Robot.
    pub env: crate::EnvId,
    /// Feature set.
    pub features: crate::FeatureSet,
    /// Composition or SAC.
    pub kind: crate::ModelKind,
}

impl fmt::Display for ModelName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {} {}",
            self.env.name(),
            self.features.name(),
            self.kind.name()
        )
    }
}

impl fmt::Display for SlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SlotError::Erased => write!(f, "empty (erased flash, no slot header)"),
            SlotError::Truncated { needed, found } => write!(
                f,
                "slot truncated: needs {needed} bytes, the slot region has {found}"
            ),
            SlotError::BadMagic { found } => write!(
                f,
                "no slot header: magic is {found:02x?}, expected \"SFSL\""
            ),
            SlotError::UnsupportedVersion { found } => write!(
                f,
                "slot layout version {found} is not supported (this firmware reads version {SLOT_VERSION})"
            ),
            SlotError::HeaderChecksum { stored, computed } => write!(
                f,
                "slot header damaged: stored CRC {stored:#010x}, computed {computed:#010x}"
            ),
            SlotError::Blob(e) => write!(f, "blob rejected by the loader: {e}"),
            SlotError::Unsupported { found, flies } => write!(
                f,
                "blob rejected by the loader: a {found} model; this firmware flies {flies}"
            ),
        }
    }
}

impl From<BlobError> for SlotError {
    fn from(e: BlobError) -> Self {
        SlotError::Blob(e)
    }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The header bytes for a blob of `blob_len` bytes at `generation`.
pub fn header(generation: u32, blob_len: u32) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..4].copy_from_slice(&SLOT_MAGIC);
    h[4..6].copy_from_slice(&SLOT_VERSION.to_le_bytes());
    h[8..12].copy_from_slice(&generation.to_le_bytes());
    h[12..16].copy_from_slice(&blob_len.to_le_bytes());
    let crc = crc32(&h[..16]);
    h[16..20].copy_from_slice(&crc.to_le_bytes());
    h
}

/// Reads a slot region (the whole partition, or at least header and blob):
/// the header, checked, and the blob's bytes, not yet validated.
///
/// # Errors
/// Every [`SlotError`] but `Blob` and `Unsupported`.
pub fn read(region: &[u8]) -> Result<(SlotHeader, &[u8]), SlotError> {
    let h = region.get(..HEADER_LEN).ok_or(SlotError::Truncated {
        needed: HEADER_LEN,
        found: region.len(),
    })?;
    if h.iter().all(|&b| b == 0xff) {
        return Err(SlotError::Erased);
    }
    let magic = [h[0], h[1], h[2], h[3]];
    if magic != SLOT_MAGIC {
        return Err(SlotError::BadMagic { found: magic });
    }
    let version = u16::from_le_bytes([h[4], h[5]]);
    if version != SLOT_VERSION {
        return Err(SlotError::UnsupportedVersion { found: version });
    }
    let stored = u32_at(h, 16);
    let computed = crc32(&h[..16]);
    let reserved_zero = h[6..8].iter().chain(&h[20..]).all(|&b| b == 0);
    if stored != computed || !reserved_zero {
        return Err(SlotError::HeaderChecksum { stored, computed });
    }
    let header = SlotHeader {
        generation: u32_at(h, 8),
        blob_len: u32_at(h, 12),
    };
    let end = HEADER_LEN.saturating_add(header.blob_len as usize);
    let blob = region.get(HEADER_LEN..end).ok_or(SlotError::Truncated {
        needed: end,
        found: region.len(),
    })?;
    Ok((header, blob))
}

#[cfg(test)]
mod tests;
