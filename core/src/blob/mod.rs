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
//! | 14..14+H | [`Header`], postcard-encoded; in version 3 followed by its [`Arch`], postcard-encoded |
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

use heapless::{String, Vec};
use serde::{Deserialize, Serialize};

use crate::arch::Arch;
use crate::task::{feature_dim, EnvId, FeatureSet, MAX_FEATURES};

mod error;
#[cfg(feature = "alloc")]
mod owned;
#[cfg(feature = "alloc")]
pub mod writer;

#[cfg(feature = "alloc")]
pub use owned::{AlignedBytes, OwnedBlob};

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"SFCB";
/// The newest format version. The loader reads it and every version back to
/// [`OLDEST_VERSION`]. The writer writes the oldest version that holds the
/// model ([`version_for`]): 2 for the reference architecture, so that every
/// loader since version 2 reads it, and 3 for a model with other
/// architecture switches ([`Header::arch`]).
pub const FORMAT_VERSION: u16 = 3;
/// Oldest version the loader still reads: version 1, the version-2 header with
/// the tensors packed without padding.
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
    /// The networks' LayerNorm and activation switches. Not part of the
    /// postcard-encoded struct: version 3 encodes them right after it, in the
    /// header's bytes; versions 1 and 2 have none, which means
    /// [`Arch::REFERENCE`].
    #[serde(skip)]
    pub arch: Arch,
}

/// The format version that holds a model with the switches `arch`: 2 for the
/// reference networks, 3 for any other.
pub fn version_for(arch: &Arch) -> u16 {
    if *arch == Arch::REFERENCE {
        2
    } else {
        3
    }
}

/// The header as stored: the postcard-encoded [`Header`], then, from version
/// 3, its [`Arch`]. The encoding holds nothing else.
fn decode_header(bytes: &[u8], version: u16) -> Option<Header> {
    let (mut h, mut rest) = postcard::take_from_bytes::<Header>(bytes).ok()?;
    if version >= 3 {
        (h.arch, rest) = postcard::take_from_bytes::<Arch>(rest).ok()?;
    }
    rest.is_empty().then_some(h)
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

pub use error::BlobError;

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
        let header = decode_header(header_bytes, version).ok_or(BlobError::BadHeader)?;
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
    pub fn expect_tensors(
        &self,
        expected: &[(&'static str, [u32; 2])],
    ) -> Result<Vec<&'a [u8], MAX_TENSORS>, BlobError> {
        let n = expected.len();
        if self.header.tensors.len() != n {
            return Err(BlobError::TensorCount {
                expected: n,
                found: self.header.tensors.len(),
            });
        }
        let mut out: Vec<&'a [u8], MAX_TENSORS> = Vec::new();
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
            let bytes =
                self.payload
                    .get(start..start.saturating_add(len))
                    .ok_or(BlobError::Truncated {
                        needed: start.saturating_add(len),
                        found: self.payload.len(),
                    })?;
            out.push(bytes).map_err(|_| BlobError::TensorCount {
                expected: n,
                found: MAX_TENSORS,
            })?;
        }
        Ok(out)
    }
}
