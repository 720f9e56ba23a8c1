//! A blob as a board flashes it: the slot image (`sfcomp export --format
//! bin`: the core's 64-byte slot header, then the blob) and the same bytes as
//! Intel HEX at the slot's address (`--format ihex`), for probe-rs, OpenOCD
//! and STM32CubeProgrammer. Layout and addresses are the core's
//! ([`sfcomp_core::slot`]), which the firmware reads with.

use sfcomp_core::slot::{self, Board, SlotId, HEADER_LEN};
use thiserror::Error;

/// Bytes of data per Intel HEX record (the common 16, as objcopy writes).
const HEX_RECORD: usize = 16;

/// Why no flash image could be made.
#[derive(Debug, Error)]
pub enum FlashError {
    /// Header and blob are larger than the slot.
    #[error(
        "the blob ({blob} bytes) and its {HEADER_LEN}-byte slot header do not fit slot {slot} of {board} ({capacity} bytes)"
    )]
    TooLarge {
        /// Blob bytes.
        blob: usize,
        /// Slot name.
        slot: &'static str,
        /// Board name.
        board: &'static str,
        /// Slot size.
        capacity: u32,
    },
    /// The image would run past the 32-bit address space (a bug in the board table).
    #[error("the image does not fit the 32-bit address space at {address:#010x}")]
    AddressSpace {
        /// Start address.
        address: u32,
    },
    /// The HEX writer refused a record (a bug in the record split).
    #[error("Intel HEX writer: {0}")]
    Hex(#[from] ihex::WriterError),
}

/// The slot image of `blob` at `generation`, checked to fit `slot` of `board`.
///
/// # Errors
/// [`FlashError::TooLarge`].
pub fn slot_image(
    blob: &[u8],
    generation: u32,
    board: Board,
    slot: SlotId,
) -> Result<Vec<u8>, FlashError> {
    let capacity = board.slot(slot).len;
    let too_large = || FlashError::TooLarge {
        blob: blob.len(),
        slot: slot.name(),
        board: board.name,
        capacity,
    };
    let len = u32::try_from(blob.len()).map_err(|_| too_large())?;
    if HEADER_LEN + blob.len() > capacity as usize {
        return Err(too_large());
    }
    let mut image = Vec::with_capacity(HEADER_LEN + blob.len());
    image.extend_from_slice(&slot::header(generation, len));
    image.extend_from_slice(blob);
    Ok(image)
}

/// `bytes` at `address` as Intel HEX (I32HEX: extended linear address records,
/// 16-byte data records, end-of-file; no start address, since a slot holds
/// data, not a program to jump to).
///
/// # Errors
/// [`FlashError::AddressSpace`] when the bytes run past 4 GiB.
pub fn intel_hex(bytes: &[u8], address: u32) -> Result<String, FlashError> {
    use ihex::Record;
    let end = u64::from(address) + bytes.len() as u64;
    if end > 1 << 32 {
        return Err(FlashError::AddressSpace { address });
    }
    let mut records = Vec::with_capacity(bytes.len() / HEX_RECORD + 8);
    let mut upper = None;
    let mut at = 0usize;
    while at < bytes.len() {
        let addr = address as usize + at;
        let (hi, lo) = ((addr >> 16) as u16, (addr & 0xffff) as u16);
        if upper != Some(hi) {
            records.push(Record::ExtendedLinearAddress(hi));
            upper = Some(hi);
        }
        // A data record never crosses a 64 KiB boundary (its offset is 16-bit).
        let room = 0x1_0000 - usize::from(lo);
        let n = HEX_RECORD.min(room).min(bytes.len() - at);
        records.push(Record::Data {
            offset: lo,
            value: bytes[at..at + n].to_vec(),
        });
        at += n;
    }
    records.push(Record::EndOfFile);
    // One record per line, each ended by a newline (the last one too).
    Ok(ihex::create_object_file_representation(&records)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads Intel HEX back into (address, bytes) runs with the ihex crate's reader.
    fn read_hex(text: &str) -> Vec<(u32, u8)> {
        let mut upper = 0u32;
        let mut out = Vec::new();
        for r in ihex::Reader::new(text) {
            match r.unwrap() {
                ihex::Record::ExtendedLinearAddress(h) => upper = u32::from(h) << 16,
                ihex::Record::Data { offset, value } => {
                    for (i, b) in value.into_iter().enumerate() {
                        out.push((upper + u32::from(offset) + i as u32, b));
                    }
                }
                ihex::Record::EndOfFile => {}
                other => panic!("unexpected record {other:?}"),
            }
        }
        out
    }

    #[test]
    fn intel_hex_holds_every_byte_at_its_address_across_64k_boundaries() {
        let bytes: Vec<u8> = (0..70_000u32).map(|i| (i * 7 + 3) as u8).collect();
        // Starts 5 bytes before a 64 KiB boundary: records must split there.
        let address = 0x0801_fffb;
        let text = intel_hex(&bytes, address).unwrap();
        let got = read_hex(&text);
        assert_eq!(got.len(), bytes.len());
        for (i, (a, b)) in got.iter().enumerate() {
            assert_eq!((*a, *b), (address + i as u32, bytes[i]));
        }
        assert!(text.ends_with(":00000001FF\n") && !text.ends_with("\n\n"));
        assert!(intel_hex(&bytes, u32::MAX - 10).is_err());
    }

    #[test]
    fn a_slot_image_is_the_core_header_then_the_blob_and_must_fit() {
        let blob = vec![0xab; 1000];
        let board = Board::NETDUINOPLUS2;
        let image = slot_image(&blob, 9, board, SlotId::B).unwrap();
        let (h, got) = slot::read(&image).unwrap();
        assert_eq!((h.generation, h.blob_len), (9, 1000));
        assert_eq!(got, &blob[..]);
        let huge = vec![0; board.slot_b.len as usize - HEADER_LEN + 1];
        let e = slot_image(&huge, 1, board, SlotId::B)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "the blob (262081 bytes) and its 64-byte slot header do not fit slot B of netduinoplus2 (262144 bytes)"
        );
    }
}
