use alloc::string::ToString;
use alloc::vec::Vec;

use super::*;
use crate::blob::writer::{random_model, BlobMeta};
use crate::blob::Blob;
use crate::{EnvId, FeatureSet, ModelKind};

fn blob(env: EnvId, features: FeatureSet, seed: u64) -> Vec<u8> {
    let meta = BlobMeta::new(ModelKind::Composition, env, features).unwrap();
    random_model(&meta, seed).unwrap().to_vec()
}

/// A slot region of `len` bytes of erased flash holding `blob` at `generation`.
fn region(generation: u32, blob: &[u8], len: usize) -> Vec<u8> {
    let mut r = Vec::new();
    r.extend_from_slice(&header(generation, blob.len() as u32));
    r.extend_from_slice(blob);
    r.resize(len, 0xff);
    r
}

fn check(bytes: &[u8]) -> Result<EnvId, SlotError> {
    Ok(Blob::parse(bytes)?.header().env)
}

#[test]
fn a_written_slot_reads_back_its_generation_and_blob() {
    let b = blob(EnvId::Pointmass2d, FeatureSet::Regular, 1);
    let r = region(7, &b, b.len() + 4096);
    let (h, got) = read(&r).unwrap();
    assert_eq!(
        h,
        SlotHeader {
            generation: 7,
            blob_len: b.len() as u32
        }
    );
    assert_eq!(got, &b[..]);
}

#[test]
fn every_damage_to_the_header_is_named() {
    let b = blob(EnvId::Pointmass2d, FeatureSet::Regular, 1);
    let good = region(3, &b, b.len() + 64);
    assert_eq!(read(&[0xff; 300]), Err(SlotError::Erased));
    assert_eq!(
        read(&good[..10]),
        Err(SlotError::Truncated {
            needed: HEADER_LEN,
            found: 10
        })
    );
    let mut r = good.clone();
    r[0] = b'X';
    assert!(matches!(read(&r), Err(SlotError::BadMagic { .. })));
    let mut r = good.clone();
    r[4] = 9;
    assert_eq!(read(&r), Err(SlotError::UnsupportedVersion { found: 9 }));
    // A flipped generation bit, a flipped length bit, a non-zero reserved byte.
    for at in [8, 13, 40] {
        let mut r = good.clone();
        r[at] ^= 1;
        assert!(
            matches!(read(&r), Err(SlotError::HeaderChecksum { .. })),
            "byte {at}"
        );
    }
    // A header that announces more blob than the region holds.
    let short = &good[..HEADER_LEN + b.len() - 1];
    assert_eq!(
        read(short),
        Err(SlotError::Truncated {
            needed: HEADER_LEN + b.len(),
            found: short.len()
        })
    );
}

#[test]
fn the_newer_valid_slot_flies_and_a_damaged_one_falls_back() {
    let pm = blob(EnvId::Pointmass2d, FeatureSet::Regular, 1);
    let ptr = blob(EnvId::Pointer2d, FeatureSet::Regular, 2);
    let len = pm.len().max(ptr.len()) + 1024;
    let a = region(1, &pm, len);
    let b = region(2, &ptr, len);

    let boot = select(&a, &b, check);
    assert_eq!(boot.choice(), Some((SlotId::B, Choice::Newer)));
    assert_eq!(boot.flown(), Some((SlotId::B, 2, &EnvId::Pointer2d)));
    assert_eq!(
        boot.report().to_string(),
        "flying slot B (generation 2): newer than slot A (generation 1)"
    );

    let same = region(2, &pm, len);
    assert_eq!(
        select(&same, &b, check).choice(),
        Some((SlotId::A, Choice::TieGoesToA))
    );

    // One payload bit of B flipped: the blob's own CRC refuses it, A flies.
    let mut damaged = b.clone();
    damaged[HEADER_LEN + ptr.len() - 3] ^= 0x10;
    let boot = select(&a, &damaged, check);
    assert_eq!(boot.flown(), Some((SlotId::A, 1, &EnvId::Pointmass2d)));
    let line = boot.report().to_string();
    assert!(
        line.starts_with(
            "flying slot A (generation 1): slot B refused: blob rejected by the loader: blob checksum mismatch"
        ),
        "{line}"
    );
    assert!(matches!(
        boot.b,
        Verdict::Refused(SlotError::Blob(crate::BlobError::ChecksumMismatch { .. }))
    ));

    let erased = [0xffu8; 512];
    let boot = select(&erased, &damaged, check);
    assert_eq!(boot.flown(), None);
    assert_eq!(boot.choice(), None);
    let line = boot.report().to_string();
    assert!(
        line.starts_with("safe mode: slot A refused: empty (erased flash, no slot header); slot B refused: blob rejected by the loader:"),
        "{line}"
    );
}

#[test]
fn the_board_table_keeps_firmware_and_slots_apart_inside_flash() {
    for board in Board::ALL {
        let [fw, a, b] = [board.firmware, board.slot_a, board.slot_b];
        assert!(fw.end() <= a.start && a.end() <= b.start, "{}", board.name);
        assert!(board.flash.start <= fw.start && b.end() <= board.flash.end());
        // Slots on 64-byte boundaries keep the blob's tensor alignment.
        assert_eq!(a.start % 64, 0);
        assert_eq!(b.start % 64, 0);
        assert_eq!(Board::by_name(board.name), Some(board));
        // The exporter checks a board-less `--format bin` against this size.
        assert_eq!((a.len, b.len), (256 * 1024, 256 * 1024));
    }
    assert_eq!(Board::by_name("stm32f4-discovery"), None);
}
