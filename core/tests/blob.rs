//! Blob format: round trip, every refusal the loader can give, and fuzzing
//! (random and mutated bytes never panic; any single bit flip is refused).

use proptest::prelude::*;
use sfcomp_core::arch::{model_table, Arch};
use sfcomp_core::blob::writer::{random_model, write_blob, BlobMeta, TensorData, WriteError};
use sfcomp_core::blob::{
    crc32, AlignedBytes, Blob, BlobError, ModelKind, FORMAT_VERSION, PREAMBLE_LEN, TENSOR_ALIGN,
};
use sfcomp_core::nets::{Pointer2dRegular, Pointmass2dRegular, SacModel};
use sfcomp_core::task::{EnvId, FeatureSet};

fn meta(kind: ModelKind, env: EnvId, features: FeatureSet) -> BlobMeta {
    BlobMeta::new(kind, env, features).unwrap()
}

fn pm2d() -> Vec<u8> {
    model(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        1,
    )
}

/// A random model of the writer (`seed`), as blob bytes.
fn model(kind: ModelKind, env: EnvId, features: FeatureSet, seed: u64) -> Vec<u8> {
    random_model(&meta(kind, env, features), seed).unwrap()
}

/// A random Pointer2D composition model with the regular feature set.
fn ptr2d(seed: u64) -> Vec<u8> {
    model(
        ModelKind::Composition,
        EnvId::Pointer2d,
        FeatureSet::Regular,
        seed,
    )
}

fn fix_crc(b: &mut [u8]) {
    let c = crc32(&b[PREAMBLE_LEN..]);
    b[10..14].copy_from_slice(&c.to_le_bytes());
}

fn header_len(b: &[u8]) -> usize {
    u32::from_le_bytes(b[6..10].try_into().unwrap()) as usize
}

/// Byte offset of tensor `i` from the blob's first byte.
fn offset_of(b: &[u8], i: usize) -> usize {
    let blob = Blob::parse(b).unwrap();
    blob.tensor_bytes(i).unwrap().as_ptr() as usize - b.as_ptr() as usize
}

/// The same blob in format version 1: tensors packed, no padding.
fn as_version_1(b: &[u8]) -> Vec<u8> {
    let blob = Blob::parse(b).unwrap();
    let end = PREAMBLE_LEN + header_len(b);
    let mut v1 = b[..end].to_vec();
    v1[4..6].copy_from_slice(&1u16.to_le_bytes());
    for i in 0..blob.header().tensors.len() {
        v1.extend_from_slice(blob.tensor_bytes(i).unwrap());
    }
    fix_crc(&mut v1);
    v1
}

/// Named tensors of the composition architecture with simple known values.
fn named(s: usize, a: usize, d: usize) -> Vec<(&'static str, Vec<usize>, Vec<f32>)> {
    model_table(ModelKind::Composition, s, a, d, Arch::REFERENCE)
        .iter()
        .map(|(n, [r, c])| {
            let (r, c) = (*r as usize, *c as usize);
            let dims = if c == 1 { vec![r] } else { vec![r, c] };
            (
                *n,
                dims,
                (0..r * c).map(|k| (k % 7) as f32 * 0.01).collect(),
            )
        })
        .collect()
}

fn write_named(m: &BlobMeta, t: &[(&'static str, Vec<usize>, Vec<f32>)]) -> Vec<u8> {
    let data: Vec<TensorData<'_>> = t
        .iter()
        .map(|(name, shape, data)| TensorData { name, shape, data })
        .collect();
    write_blob(m, &data).unwrap()
}

#[test]
fn round_trip_keeps_header_and_weights() {
    let m = meta(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    let t = named(7, 2, 6);
    let bytes = write_named(&m, &t);
    let blob = Blob::parse(&bytes).unwrap();
    let h = blob.header();
    assert_eq!((h.kind, h.env, h.features), (m.kind, m.env, m.features));
    assert_eq!(
        (h.obs_dim, h.action_dim, h.feature_dim, h.n_heads),
        (7, 2, 6, 6)
    );
    assert_eq!(
        h.tasks.eval_nav.as_slice(),
        &[1.0, 1.0, 0.0, 0.0, 0.0, 10.0]
    );
    assert_eq!(h.tasks.train.as_slice(), &[0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
    assert_eq!(h.tasks.switch_distance, 3.0);
    assert_eq!(h.tensors.len(), 26);
    // Matrices are stored transposed: element (o, i) of fc1.weight [64, 7] at i * 64 + o.
    let fc1 = blob.tensor_bytes(0).unwrap();
    let (o, i) = (5, 3);
    let at = 4 * (i * 64 + o);
    let stored = f32::from_le_bytes(fc1[at..at + 4].try_into().unwrap());
    assert_eq!(stored, t[0].2[o * 7 + i]);
    let model = Pointmass2dRegular::from_bytes(&bytes).unwrap();
    assert_eq!(model.info.eval_hov, [0.0, 0.0, 0.0, 0.0, 1.0, 10.0]);
}

#[test]
fn blob_sizes_of_the_deployment_shapes() {
    // The figures of docs/blob-format.md.
    let pm = pm2d();
    let ptr = ptr2d(1);
    let payload = |s: usize, a: usize, d: usize| -> usize {
        model_table(ModelKind::Composition, s, a, d, Arch::REFERENCE)
            .iter()
            .map(|(_, [r, c])| 4 * (*r as usize) * (*c as usize))
            .sum()
    };
    assert!(
        pm.len() > payload(7, 2, 6) && pm.len() < payload(7, 2, 6) + 1024,
        "{}",
        pm.len()
    );
    assert!(
        ptr.len() > payload(10, 2, 5) && ptr.len() < payload(10, 2, 5) + 1024,
        "{}",
        ptr.len()
    );
    println!(
        "pointmass2d-regular blob: {} bytes; pointer2d-regular blob: {} bytes",
        pm.len(),
        ptr.len()
    );
}

#[test]
fn truncated() {
    let b = pm2d();
    assert!(
        matches!(Blob::parse(&b[..b.len() - 1]), Err(BlobError::Truncated { found, needed }) if needed == b.len() && found == b.len() - 1)
    );
    assert!(matches!(
        Blob::parse(&b[..5]),
        Err(BlobError::Truncated {
            needed: 14,
            found: 5
        })
    ));
    assert!(matches!(Blob::parse(&[]), Err(BlobError::Truncated { .. })));
    let hl = header_len(&b);
    assert!(matches!(
        Blob::parse(&b[..PREAMBLE_LEN + hl - 1]),
        Err(BlobError::Truncated { .. })
    ));
}

#[test]
fn bad_magic() {
    let mut b = pm2d();
    b[0] = b'X';
    assert_eq!(
        Blob::parse(&b).unwrap_err(),
        BlobError::BadMagic { found: *b"XFCB" }
    );
    assert!(matches!(
        Blob::parse(b"PK\x03\x04"),
        Err(BlobError::BadMagic { .. })
    ));
}

#[test]
fn tensors_start_on_64_byte_boundaries_with_zero_padding() {
    for b in [
        pm2d(),
        ptr2d(2),
        model(ModelKind::Sac, EnvId::Pointer2d, FeatureSet::Regular, 3),
    ] {
        let blob = Blob::parse(&b).unwrap();
        let n = blob.header().tensors.len();
        let mut expect = (PREAMBLE_LEN + header_len(&b)).next_multiple_of(TENSOR_ALIGN);
        assert!(b[PREAMBLE_LEN + header_len(&b)..expect]
            .iter()
            .all(|&x| x == 0));
        for i in 0..n {
            let at = offset_of(&b, i);
            assert_eq!(at, expect, "tensor {i}");
            assert_eq!(at % TENSOR_ALIGN, 0);
            let len = blob.tensor_bytes(i).unwrap().len();
            expect = (at + len).next_multiple_of(TENSOR_ALIGN);
            assert!(
                b[at + len..expect].iter().all(|&x| x == 0),
                "padding of {i}"
            );
        }
        assert_eq!(expect, b.len());
        // Held aligned, every tensor's address is a multiple of 64.
        let held = AlignedBytes::copy_from(&b);
        assert_eq!(&held[..], &b[..]);
        assert_eq!(held.as_ptr() as usize % TENSOR_ALIGN, 0);
        let blob = Blob::parse(&held).unwrap();
        for i in 0..n {
            assert_eq!(
                blob.tensor_bytes(i).unwrap().as_ptr() as usize % TENSOR_ALIGN,
                0
            );
        }
    }
}

#[test]
fn version_1_blobs_still_load_with_the_same_weights() {
    let b = pm2d();
    let v1 = as_version_1(&b);
    assert!(v1.len() < b.len());
    let (new, old) = (Blob::parse(&b).unwrap(), Blob::parse(&v1).unwrap());
    assert_eq!(new.header(), old.header());
    for i in 0..new.header().tensors.len() {
        assert_eq!(new.tensor_bytes(i), old.tensor_bytes(i), "tensor {i}");
    }
    let (a, c) = (
        Pointmass2dRegular::from_bytes(&b).unwrap(),
        Pointmass2dRegular::from_bytes(&v1).unwrap(),
    );
    let obs = [0.3, -1.0, 2.0, 0.1, 0.0, 1.5, -0.7];
    assert_eq!(a.policy.forward(&obs).mean, c.policy.forward(&obs).mean);
    // Version 1 had no padding: a padded length is trailing bytes there.
    let mut longer = v1.clone();
    longer.extend_from_slice(&[0; 4]);
    fix_crc(&mut longer);
    assert_eq!(
        Blob::parse(&longer).unwrap_err(),
        BlobError::TrailingBytes { extra: 4 }
    );
}

#[test]
fn unsupported_version() {
    let mut b = pm2d();
    b[4..6].copy_from_slice(&7u16.to_le_bytes());
    assert_eq!(
        Blob::parse(&b).unwrap_err(),
        BlobError::UnsupportedVersion {
            found: 7,
            supported: FORMAT_VERSION
        }
    );
}

#[test]
fn bad_header() {
    let mut b = pm2d();
    // A header length one short leaves postcard bytes undecodable or unconsumed.
    let hl = header_len(&b) as u32;
    b[6..10].copy_from_slice(&(hl - 1).to_le_bytes());
    assert_eq!(Blob::parse(&b).unwrap_err(), BlobError::BadHeader);
    let mut b = pm2d();
    b[PREAMBLE_LEN] = 0xff; // not a ModelKind variant
    assert_eq!(Blob::parse(&b).unwrap_err(), BlobError::BadHeader);
}

#[test]
fn checksum_mismatch() {
    let mut b = pm2d();
    let at = offset_of(&b, 25) + 8;
    b[at] ^= 0x01; // low mantissa bit of a weight: still finite, only the CRC can tell
    assert!(matches!(
        Blob::parse(&b),
        Err(BlobError::ChecksumMismatch { .. })
    ));
    let mut b = pm2d();
    b[10] ^= 0x80;
    assert!(matches!(
        Blob::parse(&b),
        Err(BlobError::ChecksumMismatch { .. })
    ));
}

#[test]
fn trailing_bytes() {
    let mut b = pm2d();
    b.extend_from_slice(&[0, 0, 0]);
    assert_eq!(
        Blob::parse(&b).unwrap_err(),
        BlobError::TrailingBytes { extra: 3 }
    );
}

#[test]
fn non_finite_weight_names_tensor_and_index() {
    let mut b = pm2d();
    // Tensor 1 is policy.fc1.bias; index 3.
    let at = offset_of(&b, 1) + 4 * 3;
    b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    fix_crc(&mut b);
    match Blob::parse(&b).unwrap_err() {
        BlobError::NonFinite { tensor, index } => {
            assert_eq!((tensor.as_str(), index), ("policy.fc1.bias", 3));
        }
        e => panic!("{e}"),
    }
}

#[test]
fn bad_task_presets() {
    let mut m = meta(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    m.eval_nav[0] = f32::INFINITY;
    let b = write_named(&m, &named(7, 2, 6));
    assert_eq!(Blob::parse(&b).unwrap_err(), BlobError::BadTaskPresets);
}

#[test]
fn wrong_kind_and_dimension() {
    let sac = model(ModelKind::Sac, EnvId::Pointmass2d, FeatureSet::Regular, 3);
    assert_eq!(
        Pointmass2dRegular::from_bytes(&sac).unwrap_err(),
        BlobError::WrongKind {
            expected: ModelKind::Composition,
            found: ModelKind::Sac
        }
    );
    assert!(SacModel::<7, 2, 6>::from_bytes(&sac).is_ok());
    let ptr = ptr2d(3);
    assert_eq!(
        Pointmass2dRegular::from_bytes(&ptr).unwrap_err(),
        BlobError::DimMismatch {
            what: "obs_dim",
            expected: 7,
            found: 10
        }
    );
    assert!(Pointer2dRegular::from_bytes(&ptr).is_ok());
}

#[test]
fn env_disagreeing_with_dimensions() {
    let mut m = meta(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    m.env = EnvId::Pointer2d; // dims stay 7/2/6
    let b = write_named(&m, &named(7, 2, 6));
    assert_eq!(
        Pointmass2dRegular::from_bytes(&b).unwrap_err(),
        BlobError::BadEnv {
            env: EnvId::Pointer2d,
            features: FeatureSet::Regular
        }
    );
}

#[test]
fn tensor_table_errors() {
    let m = meta(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    let mut t = named(7, 2, 6);
    t.pop();
    assert_eq!(
        Pointmass2dRegular::from_bytes(&write_named(&m, &t)).unwrap_err(),
        BlobError::TensorCount {
            expected: 26,
            found: 25
        }
    );
    let mut t = named(7, 2, 6);
    t[8].0 = "sf1.SF.9.weight";
    assert_eq!(
        Pointmass2dRegular::from_bytes(&write_named(&m, &t)).unwrap_err(),
        BlobError::UnexpectedTensor {
            index: 8,
            expected: "sf1.SF.1.weight"
        }
    );
    let mut t = named(7, 2, 6);
    t[0].1 = vec![32, 7];
    t[0].2.truncate(32 * 7);
    assert_eq!(
        Pointmass2dRegular::from_bytes(&write_named(&m, &t)).unwrap_err(),
        BlobError::ShapeMismatch {
            tensor: "policy.fc1.weight",
            expected: [64, 7],
            found: [32, 7]
        }
    );
}

#[test]
fn writer_reports_missing_and_misshaped_tensors() {
    let m = meta(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    let t = named(7, 2, 6);
    let err = sfcomp_core::blob::writer::write_model(&m, |name| {
        if name == "sf2.SF.4.bias" {
            return None;
        }
        let (_, dims, data) = t.iter().find(|(n, _, _)| *n == name)?;
        if name == "policy.fc2.weight" {
            return Some((vec![64, 63], data.clone()));
        }
        Some((dims.clone(), data.clone()))
    })
    .unwrap_err();
    match &err {
        WriteError::Tensors { missing, misshaped } => {
            assert_eq!(missing, &["sf2.SF.4.bias".to_string()]);
            assert_eq!(misshaped[0].0, "policy.fc2.weight");
            assert_eq!(misshaped[0].1, [64, 64]);
        }
        e => panic!("{e}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("missing `sf2.SF.4.bias`") && msg.contains("policy.fc2.weight"),
        "{msg}"
    );
}

#[test]
fn crc_is_the_zlib_crc32() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
}

#[test]
fn errors_have_clear_messages() {
    let e = BlobError::ShapeMismatch {
        tensor: "sf1.SF.0.weight",
        expected: [128, 9],
        found: [128, 12],
    };
    assert_eq!(
        e.to_string(),
        "tensor `sf1.SF.0.weight` has shape [128, 12], expected [128, 9]"
    );
    let e = BlobError::ChecksumMismatch {
        stored: 1,
        computed: 2,
    };
    assert!(e.to_string().contains("corrupted"));
}

#[test]
fn every_bit_flip_of_preamble_and_header_is_refused() {
    let b = model(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Simple,
        9,
    );
    let end = PREAMBLE_LEN + header_len(&b);
    for byte in 0..end {
        for bit in 0..8 {
            let mut m = b.clone();
            m[byte] ^= 1 << bit;
            assert!(
                Blob::parse(&m).is_err(),
                "flip of byte {byte} bit {bit} accepted"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let _ = Blob::parse(&bytes);
        let _ = Pointmass2dRegular::from_bytes(&bytes);
    }

    #[test]
    fn random_bytes_behind_a_valid_preamble_never_panic(
        hl in 0u32..4096, body in proptest::collection::vec(any::<u8>(), 0..4096)
    ) {
        let mut b = b"SFCB".to_vec();
        b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        b.extend_from_slice(&hl.to_le_bytes());
        b.extend_from_slice(&[0; 4]);
        b.extend_from_slice(&body);
        fix_crc(&mut b);
        let _ = Blob::parse(&b);
        let _ = Pointer2dRegular::from_bytes(&b);
    }

    #[test]
    fn any_single_bit_flip_is_refused(pos in any::<prop::sample::Index>(), bit in 0u8..8) {
        let b = pm2d();
        let mut m = b.clone();
        let at = pos.index(m.len());
        m[at] ^= 1 << bit;
        prop_assert!(Pointmass2dRegular::from_bytes(&m).is_err());
    }

    #[test]
    fn mutated_blobs_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        recrc in any::<bool>(),
    ) {
        let mut m = pm2d();
        for (i, v) in &edits {
            let at = i.index(m.len());
            m[at] = *v;
        }
        let keep = m.len() - cut.index(64);
        m.truncate(keep);
        if recrc && m.len() > PREAMBLE_LEN {
            fix_crc(&mut m);
        }
        let _ = Pointmass2dRegular::from_bytes(&m);
    }
}

/// The architecture switches: the reference networks are written as version
/// 2 (every loader since version 2 reads them), any other as version 3, whose
/// header carries the switches after the version-2 fields; both read back.
#[test]
fn architecture_switches_round_trip_in_the_oldest_version_that_holds_them() {
    use sfcomp_core::arch::{Activation, NetOptions};
    let mut meta = BlobMeta::new(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    )
    .unwrap();
    let reference = random_model(&meta, 3).unwrap();
    assert_eq!(u16::from_le_bytes([reference[4], reference[5]]), 2);
    assert_eq!(
        Blob::parse(&reference).unwrap().header().arch,
        Arch::REFERENCE
    );
    meta.arch = Arch {
        policy: NetOptions {
            layer_norm: true,
            activation: Activation::Tanh,
        },
        sf: NetOptions {
            layer_norm: false,
            activation: Activation::Selu,
        },
    };
    let other = random_model(&meta, 3).unwrap();
    assert_eq!(u16::from_le_bytes([other[4], other[5]]), FORMAT_VERSION);
    let blob = Blob::parse(&other).unwrap();
    assert_eq!(blob.header().arch, meta.arch);
    // 10 policy tensors (with ln1, ln2), 6 per twin without norms.
    assert_eq!(blob.header().tensors.len(), 22);
    assert_eq!(blob.header().tensors[6].name.as_str(), "policy.ln1.weight");
    assert_eq!(blob.header().tensors[12].name.as_str(), "sf1.SF.2.weight");
    // The same bytes labelled version 2 have two bytes too many in the header.
    let mut relabelled = other.clone();
    relabelled[4..6].copy_from_slice(&2u16.to_le_bytes());
    fix_crc(&mut relabelled);
    assert_eq!(Blob::parse(&relabelled).unwrap_err(), BlobError::BadHeader);
    // And a reference blob labelled version 3 lacks them.
    let mut relabelled = reference.clone();
    relabelled[4..6].copy_from_slice(&3u16.to_le_bytes());
    fix_crc(&mut relabelled);
    assert_eq!(Blob::parse(&relabelled).unwrap_err(), BlobError::BadHeader);
}
