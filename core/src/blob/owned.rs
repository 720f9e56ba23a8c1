//! Blob bytes a host owns (feature `alloc`): held on cache lines, and checked
//! once.

use core::fmt;

use super::{Blob, BlobError, Header, TENSOR_ALIGN};

/// Blob bytes owned at a [`TENSOR_ALIGN`]-aligned address (feature `alloc`), so
/// that a version-2 blob's tensors start on cache lines: a `Vec<u8>` from the
/// allocator or `std::fs::read` is only 16-byte aligned, and every 64-byte
/// weight load would straddle two lines. Hosts load blobs into this before
/// viewing them with a model; firmware gets the same from a
/// `#[repr(align(64))]` static.
#[derive(Clone)]
pub struct AlignedBytes {
    buf: alloc::vec::Vec<u8>,
    start: usize,
    len: usize,
}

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

impl From<alloc::vec::Vec<u8>> for AlignedBytes {
    fn from(v: alloc::vec::Vec<u8>) -> Self {
        Self::copy_from(&v)
    }
}

impl core::ops::Deref for AlignedBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}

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
#[derive(Clone, Debug)]
pub struct OwnedBlob {
    bytes: AlignedBytes,
    header: Header,
    payload_start: usize,
    align: u32,
}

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
