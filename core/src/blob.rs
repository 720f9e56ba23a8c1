//! The model blob: the one artefact that crosses from the trainer to a robot.
//!
//! Layout (all integers little-endian; full description in `docs/blob-format.md`):
//!
//! | bytes | content |
//! |---|---|
//! | 0..4 | magic `b"SFCB"` |
//! | 4..6 | format version (`u16`, currently [`FORMAT_VERSION`]) |
//! | 6..10 | header length `H` (`u32`) |
//! | 10..14 | CRC-32 (ISO-HDLC, as zlib) of bytes `14 .. end` (header and tensors) |
//! | 14..14+H | [`Header`], postcard-encoded |
//! | 14+H.. | zero padding to a multiple of [`TENSOR_ALIGN`] (64) bytes from the start (version 2) |
//! | ..end | tensor payload: the tensors of the header's table, in order, as little-endian `f32`; 2-D tensors transposed (`[in][out]`); each padded with zeros to a multiple of 64 bytes (version 2; version 1 packs them) |
//!
//! [`Blob::parse`] validates everything once (lengths, checksum, header, every
//! weight finite) and returns a typed [`BlobError`]; after that the nets read
//! the weights in place, with no copy. Parsing never panics, whatever the bytes.
//!
//! Sizes and offsets are computed in checked `u32` arithmetic on every target
//! (a blob longer than `u32::MAX` bytes is refused as [`BlobError::TooLarge`]),
//! so a test on a 64-bit host exercises exactly the arithmetic of a 32-bit
//! microcontroller. Rules every header must keep (checked after the CRC, so a
//! blob rewritten with a fresh CRC is still refused when it breaks one):
//! - every dimension is at least 1;
//! - `is_matrix` is true exactly when the tensor has more than one column
//!   (`shape[1] > 1`): the writer stores a one-column 2-D tensor as a vector,
//!   which is the same bytes ([`BlobError::BadTensor`]);
//! - all padding (after the header and after each tensor, version 2) is zero
//!   ([`BlobError::NonZeroPadding`]);
//! - the env / feature-set pair exists and agrees with `obs_dim`, `action_dim`
//!   and `feature_dim` ([`BlobError::BadEnv`]); `n_heads` is `feature_dim` for
//!   a composition model and 1 for SAC, and each task preset has `feature_dim`
//!   values ([`BlobError::DimMismatch`]);
//! - task presets are finite and the switch distance is finite and `>= 0`
//!   ([`BlobError::BadTaskPresets`]).

use core::fmt;

use heapless::{String, Vec};
use serde::{Deserialize, Serialize};

use crate::task::{feature_dim, EnvId, FeatureSet, MAX_FEATURES};

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"SFCB";
/// The format version the writer writes. The loader reads it and version 1.
pub const FORMAT_VERSION: u16 = 2;
/// Oldest version the loader still reads: version 1, the same header with the
/// tensors packed without padding.
pub const OLDEST_VERSION: u16 = 1;
/// Version 2 alignment: the payload and every tensor in it start a multiple of
/// this many bytes from the blob's first byte (zero padding in between). Held
/// at an address aligned to it ([`AlignedBytes`], or `#[repr(align(64))]` for
/// an embedded blob), every weight row the kernel loads as a 64-byte vector
/// lies in one cache line instead of straddling two (the 128 x 128 product is
/// markedly faster aligned: docs/benchmarks.md).
pub const TENSOR_ALIGN: usize = 64;
/// Bytes before the header: magic, version, header length, CRC.
pub const PREAMBLE_LEN: usize = 14;
/// Most tensors a blob may list.
pub const MAX_TENSORS: usize = 32;
/// Longest tensor name.
pub const MAX_NAME: usize = 32;

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// CRC-32 (ISO-HDLC, the zlib/PNG polynomial) as used by the blob.
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC.checksum(bytes)
}

/// What a blob holds (the architecture's own enum, re-exported here).
pub use crate::arch::ModelKind;

/// Task weights the model was trained and is meant to be evaluated with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskPresets {
    /// Training task `w`.
    pub train: Vec<f32, MAX_FEATURES>,
    /// Evaluation task far from the goal (navigation).
    pub eval_nav: Vec<f32, MAX_FEATURES>,
    /// Evaluation task near the goal (hover).
    pub eval_hov: Vec<f32, MAX_FEATURES>,
    /// Mixture task: `eval_nav` while the goal is at least this far (m), else `eval_hov`.
    pub switch_distance: f32,
}

/// Name and shape of one tensor of the payload. The shape is PyTorch's
/// (`[out, in]` for a Linear weight, `[n]` for a vector stored as `[n, 1]`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorInfo {
    /// Parameter name as in the reference's `state_dict`, with its network prefix.
    pub name: String<MAX_NAME>,
    /// `[rows, cols]`; a 1-D tensor has `cols == 1` and `is_matrix == false`.
    pub shape: [u32; 2],
    /// 2-D tensor of more than one column (stored transposed) or vector; true
    /// exactly when `shape[1] > 1` (checked by [`Blob::parse`]).
    pub is_matrix: bool,
}

impl TensorInfo {
    /// Number of `f32` values (`None` when `rows * cols` overflows `u32`).
    pub fn numel(&self) -> Option<usize> {
        usize::try_from(self.shape[0].checked_mul(self.shape[1])?).ok()
    }

    /// Bytes of its values, 4 per value (`None` when that overflows `u32`).
    pub fn byte_len(&self) -> Option<u32> {
        self.shape[0].checked_mul(self.shape[1])?.checked_mul(4)
    }
}

/// The postcard-encoded header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Composition agent or SAC.
    pub kind: ModelKind,
    /// Robot the model drives.
    pub env: EnvId,
    /// Feature map `phi` it was trained with.
    pub features: FeatureSet,
    /// Observation size S.
    pub obs_dim: u16,
    /// Action size A.
    pub action_dim: u16,
    /// Feature size d.
    pub feature_dim: u16,
    /// Number of primitives (policy heads); d for composition models, 1 for SAC.
    pub n_heads: u16,
    /// Task weights.
    pub tasks: TaskPresets,
    /// The tensor table, in payload order.
    pub tensors: Vec<TensorInfo, MAX_TENSORS>,
}

impl Header {
    /// Bytes of tensor payload the table describes when each tensor occupies a
    /// multiple of `align` bytes (`None` when it overflows `u32`, whatever the
    /// target's pointer width).
    pub fn payload_len(&self, align: usize) -> Option<usize> {
        let align = u32::try_from(align).ok()?;
        let len = self.tensors.iter().try_fold(0u32, |acc, t| {
            acc.checked_add(padded(t.byte_len()?, align)?)
        })?;
        usize::try_from(len).ok()
    }
}

/// `len` rounded up to a multiple of `align` (`None` on overflow of `u32`).
fn padded(len: u32, align: u32) -> Option<u32> {
    len.checked_next_multiple_of(align.max(1))
}

/// Payload alignment of a format version.
fn version_align(version: u16) -> u32 {
    if version >= 2 {
        TENSOR_ALIGN as u32
    } else {
        1
    }
}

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

/// A validated blob: its header and in-place views of its tensors.
#[derive(Clone, Debug)]
pub struct Blob<'a> {
    header: Header,
    payload: &'a [u8],
    /// Bytes each tensor's slot is a multiple of (1: version 1, packed).
    align: u32,
}

fn read_u16(b: &[u8], at: usize) -> u16 {
    let mut x = [0u8; 2];
    if let Some(s) = b.get(at..at + 2) {
        x.copy_from_slice(s);
    }
    u16::from_le_bytes(x)
}

fn read_u32(b: &[u8], at: usize) -> u32 {
    let mut x = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        x.copy_from_slice(s);
    }
    u32::from_le_bytes(x)
}

/// The header rules [`Blob::parse`] checks after the CRC (see the module docs).
fn check_header(h: &Header) -> Result<(), BlobError> {
    let env_ok = h.env.obs_dim() == h.obs_dim as usize
        && h.env.action_dim() == h.action_dim as usize
        && feature_dim(h.env, h.features) == Some(h.feature_dim as usize);
    if !env_ok {
        return Err(BlobError::BadEnv {
            env: h.env,
            features: h.features,
        });
    }
    let d = h.feature_dim as usize;
    let heads = match h.kind {
        ModelKind::Composition => d,
        ModelKind::Sac => 1,
    };
    let t = &h.tasks;
    for (what, expected, found) in [
        ("n_heads", heads, h.n_heads as usize),
        ("train task length", d, t.train.len()),
        ("eval_nav task length", d, t.eval_nav.len()),
        ("eval_hov task length", d, t.eval_hov.len()),
    ] {
        if expected != found {
            return Err(BlobError::DimMismatch {
                what,
                expected,
                found,
            });
        }
    }
    let presets_ok = t
        .train
        .iter()
        .chain(t.eval_nav.iter())
        .chain(t.eval_hov.iter())
        .all(|v| v.is_finite())
        && t.switch_distance.is_finite()
        && t.switch_distance >= 0.0;
    if !presets_ok {
        return Err(BlobError::BadTaskPresets);
    }
    for ti in &h.tensors {
        let [rows, cols] = ti.shape;
        let problem = if rows == 0 || cols == 0 {
            Some("a dimension is 0")
        } else if ti.is_matrix != (cols > 1) {
            Some(if ti.is_matrix {
                "flagged as a matrix but has one column (a one-column tensor is stored as a vector)"
            } else {
                "flagged as a vector but has more than one column"
            })
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(BlobError::BadTensor {
                tensor: ti.name.clone(),
                problem,
            });
        }
    }
    Ok(())
}

impl<'a> Blob<'a> {
    /// Validates `bytes` completely. Checks, in order: preamble length, magic,
    /// version, header length, header decoding, sizes (checked `u32`), total
    /// length (truncated / trailing), CRC, the header rules of the module docs
    /// (env and dimensions, heads, task presets, tensor shapes and `is_matrix`),
    /// zero padding, and that every weight is finite.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, BlobError> {
        if bytes.len() < PREAMBLE_LEN {
            if bytes.len() >= 4 && bytes[..4] != MAGIC {
                return Err(BlobError::BadMagic {
                    found: [bytes[0], bytes[1], bytes[2], bytes[3]],
                });
            }
            return Err(BlobError::Truncated {
                needed: PREAMBLE_LEN,
                found: bytes.len(),
            });
        }
        let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(BlobError::BadMagic { found: magic });
        }
        let version = read_u16(bytes, 4);
        if !(OLDEST_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(BlobError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let header_len = read_u32(bytes, 6);
        let stored_crc = read_u32(bytes, 10);
        let too_large = |what| BlobError::TooLarge { what };
        // Every size below is u32 arithmetic, checked, on every target.
        let header_end = (PREAMBLE_LEN as u32)
            .checked_add(header_len)
            .ok_or(too_large("header length"))?;
        let header_bytes =
            bytes
                .get(PREAMBLE_LEN..header_end as usize)
                .ok_or(BlobError::Truncated {
                    needed: header_end as usize,
                    found: bytes.len(),
                })?;
        let header: Header = match postcard::take_from_bytes(header_bytes) {
            Ok((h, [])) => h,
            _ => return Err(BlobError::BadHeader),
        };
        let align = version_align(version);
        let payload_start = padded(header_end, align).ok_or(too_large("header length"))?;
        let payload_len = header
            .tensors
            .iter()
            .try_fold(0u32, |acc, t| {
                acc.checked_add(padded(t.byte_len()?, align)?)
            })
            .ok_or(too_large("tensor table"))?;
        let total = payload_start
            .checked_add(payload_len)
            .ok_or(too_large("blob length"))? as usize;
        if bytes.len() < total {
            return Err(BlobError::Truncated {
                needed: total,
                found: bytes.len(),
            });
        }
        if bytes.len() > total {
            return Err(BlobError::TrailingBytes {
                extra: bytes.len() - total,
            });
        }
        let computed = crc32(&bytes[PREAMBLE_LEN..]);
        if computed != stored_crc {
            return Err(BlobError::ChecksumMismatch {
                stored: stored_crc,
                computed,
            });
        }
        check_header(&header)?;
        let payload_start = payload_start as usize;
        let header_pad = bytes.get(header_end as usize..payload_start).unwrap_or(&[]);
        if let Some(i) = header_pad.iter().position(|&b| b != 0) {
            return Err(BlobError::NonZeroPadding {
                offset: header_end as usize + i,
            });
        }
        let payload = bytes.get(payload_start..).unwrap_or(&[]);
        let blob = Blob {
            header,
            payload,
            align,
        };
        for (t, (start, len)) in blob.header.tensors.iter().zip(blob.spans()) {
            let data = payload.get(start..start.saturating_add(len)).unwrap_or(&[]);
            if let Some(index) = data
                .chunks_exact(4)
                .position(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite())
            {
                return Err(BlobError::NonFinite {
                    tensor: t.name.clone(),
                    index,
                });
            }
            // Zero padding up to the next slot (version 2; none in version 1).
            let end = start.saturating_add(len);
            let slot_end =
                padded(len as u32, align).map_or(end, |p| start.saturating_add(p as usize));
            let pad = payload.get(end..slot_end).unwrap_or(&[]);
            if let Some(i) = pad.iter().position(|&b| b != 0) {
                return Err(BlobError::NonZeroPadding {
                    offset: payload_start + end + i,
                });
            }
        }
        Ok(blob)
    }
    /// The decoded header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The bytes of tensor `index` of the table (`None` past the end).
    pub fn tensor_bytes(&self, index: usize) -> Option<&'a [u8]> {
        let (start, len) = self.spans().nth(index)?;
        self.payload.get(start..start.saturating_add(len))
    }

    /// `(offset in the payload, byte length)` of each tensor of the table, in
    /// order: each slot is its length rounded up to the version's alignment.
    /// Sizes are checked `u32` arithmetic; an entry that overflows (impossible
    /// after [`Blob::parse`]) and those after it read as `(usize::MAX, 0)`,
    /// which no slice holds.
    fn spans(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let align = self.align;
        self.header.tensors.iter().scan(Some(0u32), move |next, t| {
            let span = next.zip(t.byte_len());
            *next = span.and_then(|(start, len)| start.checked_add(padded(len, align)?));
            Some(span.map_or((usize::MAX, 0), |(start, len)| {
                (start as usize, len as usize)
            }))
        })
    }

    /// Checks the tensor table against an expected list of (name, shape) and
    /// returns each tensor's bytes in that order.
    pub fn expect_tensors<const N: usize>(
        &self,
        expected: &[(&'static str, [u32; 2]); N],
    ) -> Result<[&'a [u8]; N], BlobError> {
        if self.header.tensors.len() != N {
            return Err(BlobError::TensorCount {
                expected: N,
                found: self.header.tensors.len(),
            });
        }
        let mut out: [&'a [u8]; N] = [&[]; N];
        let tensors = expected.iter().zip(self.header.tensors.iter());
        for (i, (((name, shape), t), (start, len))) in tensors.zip(self.spans()).enumerate() {
            if t.name.as_str() != *name {
                return Err(BlobError::UnexpectedTensor {
                    index: i,
                    expected: name,
                });
            }
            if t.shape != *shape {
                return Err(BlobError::ShapeMismatch {
                    tensor: name,
                    expected: *shape,
                    found: t.shape,
                });
            }
            out[i] =
                self.payload
                    .get(start..start.saturating_add(len))
                    .ok_or(BlobError::Truncated {
                        needed: start.saturating_add(len),
                        found: self.payload.len(),
                    })?;
        }
        Ok(out)
    }
}

/// Blob bytes owned at a [`TENSOR_ALIGN`]-aligned address (feature `alloc`), so
/// that a version-2 blob's tensors start on cache lines: a `Vec<u8>` from the
/// allocator or `std::fs::read` is only 16-byte aligned, and every 64-byte
/// weight load would straddle two lines. Hosts load blobs into this before
/// viewing them with a model; firmware gets the same from a
/// `#[repr(align(64))]` static.
#[cfg(feature = "alloc")]
#[derive(Clone)]
pub struct AlignedBytes {
    buf: alloc::vec::Vec<u8>,
    start: usize,
    len: usize,
}

#[cfg(feature = "alloc")]
impl AlignedBytes {
    /// A copy of `bytes` at an aligned address.
    pub fn copy_from(bytes: &[u8]) -> Self {
        let mut buf = alloc::vec![0u8; bytes.len() + TENSOR_ALIGN - 1];
        // `align_offset` may decline (never on the platforms we build for);
        // the copy is then merely unaligned, never wrong.
        let start = match buf.as_ptr().align_offset(TENSOR_ALIGN) {
            off if off < TENSOR_ALIGN => off,
            _ => 0,
        };
        let len = bytes.len();
        if let Some(dst) = buf.get_mut(start..start + len) {
            dst.copy_from_slice(bytes);
        }
        Self { buf, start, len }
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        self.buf
            .get(self.start..self.start + self.len)
            .unwrap_or(&[])
    }
}

#[cfg(feature = "alloc")]
impl From<alloc::vec::Vec<u8>> for AlignedBytes {
    fn from(v: alloc::vec::Vec<u8>) -> Self {
        Self::copy_from(&v)
    }
}

#[cfg(feature = "alloc")]
impl core::ops::Deref for AlignedBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}

#[cfg(feature = "alloc")]
impl fmt::Debug for AlignedBytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "AlignedBytes({} bytes)", self.len)
    }
}

/// A blob checked once and then owned (feature `alloc`): [`OwnedBlob::blob`]
/// views it again without a second checksum or finiteness pass, for hosts that
/// act with the same model many times between loads (the trainer's actors).
/// The only way to make one is [`OwnedBlob::parse`], so every view is of
/// bytes that passed [`Blob::parse`].
#[cfg(feature = "alloc")]
#[derive(Clone, Debug)]
pub struct OwnedBlob {
    bytes: AlignedBytes,
    header: Header,
    payload_start: usize,
    align: u32,
}

#[cfg(feature = "alloc")]
impl OwnedBlob {
    /// Copies `bytes` to an aligned buffer and validates them ([`Blob::parse`]).
    ///
    /// # Errors
    /// As [`Blob::parse`].
    pub fn parse(bytes: &[u8]) -> Result<Self, BlobError> {
        let bytes = AlignedBytes::copy_from(bytes);
        let (header, payload_start, align) = {
            let blob = Blob::parse(&bytes)?;
            (blob.header, bytes.len() - blob.payload.len(), blob.align)
        };
        Ok(Self {
            bytes,
            header,
            payload_start,
            align,
        })
    }

    /// The validated blob, viewed in place.
    pub fn blob(&self) -> Blob<'_> {
        Blob {
            header: self.header.clone(),
            payload: self.bytes.get(self.payload_start..).unwrap_or(&[]),
            align: self.align,
        }
    }

    /// The blob's bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes
    }
}

/// Host-side blob writer (feature `alloc`): tests, the trainer's exporter and the
/// PyTorch importer build blobs with it. Tensors are given in PyTorch layout
/// (row-major `[out, in]`) and transposed here.
#[cfg(feature = "alloc")]
pub mod writer {
    use super::*;
    use alloc::vec::Vec as AVec;

    /// Why a blob could not be written.
    #[derive(Clone, Debug, PartialEq, Eq)]
    pub enum WriteError {
        /// A tensor's data length differs from its shape.
        DataLength {
            /// Tensor name.
            name: alloc::string::String,
            /// Values the shape needs.
            expected: usize,
            /// Values given.
            found: usize,
        },
        /// More than [`MAX_TENSORS`] tensors, a name longer than [`MAX_NAME`], or
        /// a task preset longer than [`MAX_FEATURES`].
        TooLarge(&'static str),
        /// A value is NaN or infinite.
        NonFinite(alloc::string::String),
        /// postcard failed to encode the header.
        Encode,
        /// The env/feature-set pair does not exist.
        BadEnv(crate::task::TaskError),
        /// The named tensors do not match the model's architecture.
        Tensors {
            /// Tensors the architecture needs that were not given.
            missing: AVec<alloc::string::String>,
            /// `(name, expected shape, found shape)`.
            misshaped: AVec<(alloc::string::String, [u32; 2], AVec<usize>)>,
        },
    }

    impl fmt::Display for WriteError {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            match self {
                WriteError::DataLength {
                    name,
                    expected,
                    found,
                } => write!(
                    f,
                    "tensor `{name}` has {found} values, its shape needs {expected}"
                ),
                WriteError::TooLarge(what) => write!(f, "blob limit exceeded: {what}"),
                WriteError::NonFinite(name) => write!(f, "tensor `{name}` has a non-finite value"),
                WriteError::Encode => write!(f, "header encoding failed"),
                WriteError::BadEnv(e) => write!(f, "{e}"),
                WriteError::Tensors { missing, misshaped } => {
                    write!(f, "tensors do not match the architecture:")?;
                    for m in missing {
                        write!(f, " missing `{m}`;")?;
                    }
                    for (n, e, g) in misshaped {
                        write!(f, " `{n}` has shape {g:?}, expected {e:?};")?;
                    }
                    Ok(())
                }
            }
        }
    }

    impl core::error::Error for WriteError {}

    /// One tensor to write: PyTorch name, PyTorch shape (`[n]` or `[out, in]`),
    /// row-major values.
    #[derive(Clone, Debug)]
    pub struct TensorData<'t> {
        /// Name, e.g. `sf1.SF.0.weight`.
        pub name: &'t str,
        /// `[n]` (vector) or `[rows, cols]` (matrix).
        pub shape: &'t [usize],
        /// Values, row-major.
        pub data: &'t [f32],
    }

    /// Fixed fields of a header (everything but the tensor table).
    #[derive(Clone, Debug)]
    pub struct BlobMeta {
        /// Composition or SAC.
        pub kind: ModelKind,
        /// Robot.
        pub env: EnvId,
        /// Feature set.
        pub features: FeatureSet,
        /// S.
        pub obs_dim: usize,
        /// A.
        pub action_dim: usize,
        /// d.
        pub feature_dim: usize,
        /// Primitives.
        pub n_heads: usize,
        /// Training task.
        pub train: AVec<f32>,
        /// Evaluation task, navigation part.
        pub eval_nav: AVec<f32>,
        /// Evaluation task, hover part.
        pub eval_hov: AVec<f32>,
        /// Mixture switch distance (m).
        pub switch_distance: f32,
    }

    fn small_vec(v: &[f32]) -> Result<Vec<f32, MAX_FEATURES>, WriteError> {
        Vec::from_slice(v).map_err(|_| WriteError::TooLarge("task preset longer than MAX_FEATURES"))
    }

    /// Encodes a blob. 2-D tensors are transposed to the stored `[in][out]` order.
    pub fn write_blob(meta: &BlobMeta, tensors: &[TensorData<'_>]) -> Result<AVec<u8>, WriteError> {
        let mut table: Vec<TensorInfo, MAX_TENSORS> = Vec::new();
        let mut payload = AVec::new();
        for t in tensors {
            // A one-column matrix is stored as a vector: the same bytes, and
            // the rule `is_matrix == (cols > 1)` that `Blob::parse` checks.
            let (shape, is_matrix) = match *t.shape {
                [n] => ([n, 1], false),
                [r, c] => ([r, c], c > 1),
                _ => return Err(WriteError::TooLarge("tensor of rank other than 1 or 2")),
            };
            let numel = shape[0]
                .checked_mul(shape[1])
                .ok_or(WriteError::TooLarge("dimension"))?;
            if t.data.len() != numel {
                return Err(WriteError::DataLength {
                    name: t.name.into(),
                    expected: numel,
                    found: t.data.len(),
                });
            }
            if !t.data.iter().all(|v| v.is_finite()) {
                return Err(WriteError::NonFinite(t.name.into()));
            }
            let name = String::try_from(t.name)
                .map_err(|_| WriteError::TooLarge("tensor name longer than MAX_NAME"))?;
            let dims = [
                u32::try_from(shape[0]).map_err(|_| WriteError::TooLarge("dimension"))?,
                u32::try_from(shape[1]).map_err(|_| WriteError::TooLarge("dimension"))?,
            ];
            table
                .push(TensorInfo {
                    name,
                    shape: dims,
                    is_matrix,
                })
                .map_err(|_| WriteError::TooLarge("more than MAX_TENSORS tensors"))?;
            if is_matrix {
                let (rows, cols) = (shape[0], shape[1]);
                for c in 0..cols {
                    for r in 0..rows {
                        payload.extend_from_slice(&t.data[r * cols + c].to_le_bytes());
                    }
                }
            } else {
                for v in t.data {
                    payload.extend_from_slice(&v.to_le_bytes());
                }
            }
            payload.resize(payload.len().next_multiple_of(TENSOR_ALIGN), 0);
        }
        let dim = |x: usize| u16::try_from(x).map_err(|_| WriteError::TooLarge("dimension"));
        let header = Header {
            kind: meta.kind,
            env: meta.env,
            features: meta.features,
            obs_dim: dim(meta.obs_dim)?,
            action_dim: dim(meta.action_dim)?,
            feature_dim: dim(meta.feature_dim)?,
            n_heads: dim(meta.n_heads)?,
            tasks: TaskPresets {
                train: small_vec(&meta.train)?,
                eval_nav: small_vec(&meta.eval_nav)?,
                eval_hov: small_vec(&meta.eval_hov)?,
                switch_distance: meta.switch_distance,
            },
            tensors: table,
        };
        let header_bytes = postcard::to_allocvec(&header).map_err(|_| WriteError::Encode)?;
        let header_end = PREAMBLE_LEN + header_bytes.len();
        let payload_start = header_end.next_multiple_of(TENSOR_ALIGN);
        let mut out = AVec::with_capacity(payload_start + payload.len());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let header_len =
            u32::try_from(header_bytes.len()).map_err(|_| WriteError::TooLarge("header"))?;
        out.extend_from_slice(&header_len.to_le_bytes());
        out.extend_from_slice(&[0; 4]);
        out.extend_from_slice(&header_bytes);
        out.resize(payload_start, 0);
        out.extend_from_slice(&payload);
        let crc = crc32(&out[PREAMBLE_LEN..]);
        out[10..14].copy_from_slice(&crc.to_le_bytes());
        Ok(out)
    }

    /// Writes a composition or SAC blob (by `meta.kind`), fetching each tensor the
    /// architecture needs by its reference name with `get` (PyTorch layout and
    /// shape). Missing and mis-shaped tensors are all reported at once.
    pub fn write_model(
        meta: &BlobMeta,
        mut get: impl FnMut(&str) -> Option<(AVec<usize>, AVec<f32>)>,
    ) -> Result<AVec<u8>, WriteError> {
        let table = meta.table();
        let mut missing = AVec::new();
        let mut misshaped = AVec::new();
        let mut owned = AVec::new();
        for (name, shape) in table.iter() {
            match get(name) {
                None => missing.push((*name).into()),
                Some((dims, data)) => {
                    let as_table = match dims[..] {
                        [n] => Some([n, 1]),
                        [r, c] => Some([r, c]),
                        _ => None,
                    };
                    let ok = as_table.is_some_and(|[r, c]| {
                        [u32::try_from(r).ok(), u32::try_from(c).ok()]
                            == [Some(shape[0]), Some(shape[1])]
                    });
                    if ok {
                        owned.push((*name, dims, data));
                    } else {
                        misshaped.push(((*name).into(), *shape, dims));
                    }
                }
            }
        }
        if !missing.is_empty() || !misshaped.is_empty() {
            return Err(WriteError::Tensors { missing, misshaped });
        }
        let tensors: AVec<TensorData<'_>> = owned
            .iter()
            .map(|(name, dims, data)| TensorData {
                name,
                shape: dims,
                data,
            })
            .collect();
        write_blob(meta, &tensors)
    }

    impl BlobMeta {
        /// The tensor table this header's model must carry.
        fn table(&self) -> crate::arch::Table {
            crate::arch::model_table(self.kind, self.obs_dim, self.action_dim, self.feature_dim)
        }

        /// The header fields of a `kind` model for `env` / `features`, with the
        /// task presets of [`crate::task`] (train, eval nav, eval hov, 3 m switch).
        pub fn new(kind: ModelKind, env: EnvId, features: FeatureSet) -> Result<Self, WriteError> {
            use crate::task::{Preset, Weights, EVAL_SWITCH_DISTANCE};
            let d = crate::task::feature_dim(env, features).ok_or(WriteError::BadEnv(
                crate::task::TaskError::NoSuchFeatureSet { env, features },
            ))?;
            let preset = |p| {
                Weights::preset(env, features, p)
                    .map(|w| w.as_slice().into())
                    .map_err(WriteError::BadEnv)
            };
            Ok(Self {
                kind,
                env,
                features,
                obs_dim: env.obs_dim(),
                action_dim: env.action_dim(),
                feature_dim: d,
                n_heads: if kind == ModelKind::Sac { 1 } else { d },
                train: preset(Preset::Train)?,
                eval_nav: preset(Preset::EvalNav)?,
                eval_hov: preset(Preset::EvalHov)?,
                switch_distance: EVAL_SWITCH_DISTANCE,
            })
        }
    }

    /// A model with random weights, drawn like the golden fixtures: Linear weights
    /// `N(0, (g / sqrt(fan_in))^2)` (`g = 3` on the SF/Q output layer, else 1),
    /// biases `N(0, 0.1^2)`, LayerNorm `1 + N(0, 0.1^2)` and `N(0, 0.1^2)`.
    /// For tests, benchmarks and demos: its SFs mean nothing.
    pub fn random_model(meta: &BlobMeta, seed: u64) -> Result<AVec<u8>, WriteError> {
        let table = meta.table();
        let mut rng = crate::rng::seeded(seed);
        let mut tensors = AVec::new();
        for (name, [r, c]) in table.iter() {
            let (r, c) = (*r as usize, *c as usize);
            let is_ln = name.contains(".1.") || name.contains(".4.");
            let values: AVec<f32> = (0..r * c)
                .map(|_| {
                    let z = crate::rng::normal(&mut rng);
                    if name.ends_with("weight") && !is_ln {
                        let g = if name.contains(".6.") { 3.0 } else { 1.0 };
                        z * g / crate::math::sqrt(c as f32)
                    } else if name.ends_with("weight") {
                        1.0 + 0.1 * z
                    } else {
                        0.1 * z
                    }
                })
                .collect();
            let dims = if name.ends_with("weight") && !is_ln {
                alloc::vec![r, c]
            } else {
                alloc::vec![r]
            };
            tensors.push((*name, dims, values));
        }
        write_model(meta, |n| {
            tensors
                .iter()
                .find(|(t, _, _)| *t == n)
                .map(|(_, d, v)| (d.clone(), v.clone()))
        })
    }
}
