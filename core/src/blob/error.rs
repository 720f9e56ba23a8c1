//! Why a blob was refused: one variant per check, each naming what failed.

use core::fmt;

use heapless::String;

use super::{ModelKind, MAX_NAME, OLDEST_VERSION};
use crate::task::{EnvId, FeatureSet};

/// Why a blob was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BlobError {
    /// Fewer bytes than the preamble/header/tensor table says.
    Truncated {
        /// Bytes required.
        needed: usize,
        /// Bytes present.
        found: usize,
    },
    /// Not a blob: the first four bytes are not `SFCB`.
    BadMagic {
        /// The bytes found.
        found: [u8; 4],
    },
    /// Written in a format version this loader does not read.
    UnsupportedVersion {
        /// The version found.
        found: u16,
        /// The newest version this loader reads (it reads every version from
        /// [`OLDEST_VERSION`] up to this one).
        supported: u16,
    },
    /// The header bytes do not decode (postcard), or decode with bytes left over.
    BadHeader,
    /// Stored CRC-32 differs from the CRC of the bytes: corrupted in storage or transfer.
    ChecksumMismatch {
        /// CRC stored in the preamble.
        stored: u32,
        /// CRC computed over the bytes.
        computed: u32,
    },
    /// Bytes after the last tensor.
    TrailingBytes {
        /// How many.
        extra: usize,
    },
    /// Composition model expected and SAC found, or the reverse.
    WrongKind {
        /// Kind the caller asked for.
        expected: ModelKind,
        /// Kind in the blob.
        found: ModelKind,
    },
    /// A model dimension differs from the one the caller was built for.
    DimMismatch {
        /// `obs_dim`, `action_dim`, `feature_dim`, `n_heads`, or a task preset length.
        what: &'static str,
        /// Dimension expected.
        expected: usize,
        /// Dimension found.
        found: usize,
    },
    /// The header's env/feature-set pair does not exist, or disagrees with its dimensions.
    BadEnv {
        /// Env in the header.
        env: EnvId,
        /// Feature set in the header.
        features: FeatureSet,
    },
    /// The tensor table has the wrong number of tensors for this model.
    TensorCount {
        /// Count expected.
        expected: usize,
        /// Count found.
        found: usize,
    },
    /// A tensor has another name than expected at its position.
    UnexpectedTensor {
        /// Position in the table.
        index: usize,
        /// Name expected there.
        expected: &'static str,
    },
    /// A tensor has another shape than the architecture needs.
    ShapeMismatch {
        /// Tensor (layer) name.
        tensor: &'static str,
        /// Shape expected (`[rows, cols]`, PyTorch convention).
        expected: [u32; 2],
        /// Shape found.
        found: [u32; 2],
    },
    /// A weight is NaN or infinite.
    NonFinite {
        /// Tensor name.
        tensor: String<MAX_NAME>,
        /// Index of the value inside the tensor (in stored order).
        index: usize,
    },
    /// A task preset holds a NaN or infinite value, or a negative switch distance.
    BadTaskPresets,
    /// A size or offset does not fit 32-bit arithmetic (the blob would be
    /// longer than `u32::MAX` bytes).
    TooLarge {
        /// Which size.
        what: &'static str,
    },
    /// A tensor-table entry breaks a rule of the format.
    BadTensor {
        /// Tensor name.
        tensor: String<MAX_NAME>,
        /// The rule broken.
        problem: &'static str,
    },
    /// A padding byte is not zero.
    NonZeroPadding {
        /// Offset of the first non-zero padding byte from the blob's first byte.
        offset: usize,
    },
    /// Tensors validated against the table could not be viewed as layers
    /// (the table and the network code disagree: a bug in sfcomp).
    Layout {
        /// Network or layer.
        tensor: &'static str,
    },
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlobError::Truncated { needed, found } => {
                write!(f, "blob truncated: needs {needed} bytes, has {found}")
            }
            // A flash slot image is the likely mix-up: say what it is.
            BlobError::BadMagic { found } if *found == crate::slot::SLOT_MAGIC => write!(
                f,
                "not an sfcomp blob but a flash slot image (magic \"SFSL\"): its blob follows the {}-byte slot header; give the .sfc file (`sfcomp export --format sfc`)",
                crate::slot::HEADER_LEN
            ),
            BlobError::BadMagic { found } => write!(
                f,
                "not an sfcomp blob: magic is {found:02x?}, expected \"SFCB\""
            ),
            BlobError::UnsupportedVersion { found, supported } => write!(
                f,
                "blob format version {found} is not supported (this loader reads versions {OLDEST_VERSION} to {supported})"
            ),
            BlobError::BadHeader => write!(f, "blob header does not decode"),
            BlobError::ChecksumMismatch { stored, computed } => write!(
                f,
                "blob checksum mismatch: stored {stored:#010x}, computed {computed:#010x} (corrupted)"
            ),
            BlobError::TrailingBytes { extra } => {
                write!(f, "blob has {extra} trailing bytes after the last tensor")
            }
            BlobError::WrongKind { expected, found } => write!(
                f,
                "blob holds a {} model, expected a {} model",
                found.name(),
                expected.name()
            ),
            BlobError::DimMismatch {
                what,
                expected,
                found,
            } => write!(f, "blob {what} is {found}, expected {expected}"),
            BlobError::BadEnv { env, features } => write!(
                f,
                "blob env {} with feature set {} does not exist or disagrees with its dimensions",
                env.name(),
                features.name()
            ),
            BlobError::TensorCount { expected, found } => {
                write!(f, "blob lists {found} tensors, expected {expected}")
            }
            BlobError::UnexpectedTensor { index, expected } => {
                write!(f, "blob tensor #{index} is not `{expected}`")
            }
            BlobError::ShapeMismatch {
                tensor,
                expected,
                found,
            } => write!(
                f,
                "tensor `{tensor}` has shape {found:?}, expected {expected:?}"
            ),
            BlobError::NonFinite { tensor, index } => write!(
                f,
                "tensor `{tensor}` has a non-finite value at index {index}"
            ),
            BlobError::Layout { tensor } => {
                write!(f, "internal error: `{tensor}` does not fit its layer views")
            }
            BlobError::BadTaskPresets => {
                write!(f, "blob task presets hold a non-finite or negative value")
            }
            BlobError::TooLarge { what } => write!(
                f,
                "blob {what} overflows 32-bit arithmetic (a blob is at most {} bytes)",
                u32::MAX
            ),
            BlobError::BadTensor { tensor, problem } => {
                write!(f, "blob tensor `{tensor}`: {problem}")
            }
            BlobError::NonZeroPadding { offset } => {
                write!(f, "blob padding byte at offset {offset} is not zero")
            }
        }
    }
}

impl core::error::Error for BlobError {}
