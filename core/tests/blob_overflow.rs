//! Blob sizes at the edges of 32-bit arithmetic and every header rule, each
//! with a freshly computed CRC so that only the validation can refuse them.
//!
//! `Blob::parse` does its size arithmetic in checked `u32` on every target, so
//! these host tests run the same arithmetic a 32-bit microcontroller does:
//! sizes that only overflow 32 bits (a 1 GiB tensor, tables summing past 4 GiB)
//! are refused here just as they would be on a thumbv7em.

use proptest::prelude::*;
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{
    crc32, Blob, BlobError, Header, ModelKind, TensorInfo, PREAMBLE_LEN, TENSOR_ALIGN,
};
use sfcomp_core::nets::{Pointmass2dRegular, SacModel};
use sfcomp_core::task::{EnvId, FeatureSet};

fn model(kind: ModelKind) -> Vec<u8> {
    let meta = BlobMeta::new(kind, EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
    random_model(&meta, 5).unwrap()
}

fn header_len(b: &[u8]) -> usize {
    u32::from_le_bytes(b[6..10].try_into().unwrap()) as usize
}

fn header_of(b: &[u8]) -> Header {
    Blob::parse(b).unwrap().header().clone()
}

fn fix_crc(b: &mut [u8]) {
    let c = crc32(&b[PREAMBLE_LEN..]);
    b[10..14].copy_from_slice(&c.to_le_bytes());
}

/// A version-2 blob of `header` followed by `payload`, with a correct CRC
/// (whatever the payload's length).
fn encode(header: &Header, payload: &[u8]) -> Vec<u8> {
    let hb = postcard::to_allocvec(header).unwrap();
    let mut out = b"SFCB".to_vec();
    out.extend_from_slice(&2u16.to_le_bytes());
    out.extend_from_slice(&(hb.len() as u32).to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&hb);
    out.resize(out.len().next_multiple_of(TENSOR_ALIGN), 0);
    out.extend_from_slice(payload);
    fix_crc(&mut out);
    out
}

/// The payload of a valid blob.
fn payload_of(b: &[u8]) -> Vec<u8> {
    let start = (PREAMBLE_LEN + header_len(b)).next_multiple_of(TENSOR_ALIGN);
    b[start..].to_vec()
}

fn too_large(b: &[u8]) -> &'static str {
    match Blob::parse(b) {
        Err(BlobError::TooLarge { what }) => what,
        other => panic!("expected TooLarge, got {other:?}"),
    }
}

#[test]
fn numel_and_byte_len_are_checked_u32() {
    let t = |r, c| TensorInfo {
        name: "x".try_into().unwrap(),
        shape: [r, c],
        is_matrix: c > 1,
    };
    assert_eq!(t(64, 7).numel(), Some(448));
    assert_eq!(t(64, 7).byte_len(), Some(1792));
    assert_eq!(t(u32::MAX, u32::MAX).numel(), None);
    assert_eq!(t(u32::MAX, u32::MAX).byte_len(), None);
    assert_eq!(t(u32::MAX, 2).numel(), None);
    assert_eq!(t(u32::MAX, 1).numel(), Some(u32::MAX as usize));
    assert_eq!(t(u32::MAX, 1).byte_len(), None);
    // 2^30 values fit; their 2^32 bytes do not (a usize on a 64-bit host would hold them).
    assert_eq!(t(1 << 15, 1 << 15).numel(), Some(1 << 30));
    assert_eq!(t(1 << 15, 1 << 15).byte_len(), None);
    assert_eq!(t(1 << 14, 1 << 14).byte_len(), Some(1 << 30));
    let mut h = header_of(&model(ModelKind::Sac));
    for ti in h.tensors.iter_mut() {
        ti.shape = [1 << 14, 1 << 14]; // 1 GiB each: the sum passes 4 GiB
        ti.is_matrix = true;
    }
    assert_eq!(h.payload_len(TENSOR_ALIGN), None);
    h.tensors.truncate(3); // 3 GiB fits
    assert_eq!(h.payload_len(TENSOR_ALIGN), Some(3 << 30));
    // Offsets are u32: an alignment or a slot near usize::MAX (64-bit) is no
    // size, and rounding 3 GiB + 1 up to 2^31 overflows 32 bits.
    assert_eq!(h.payload_len(usize::MAX), None);
    assert_eq!(h.payload_len(1 << 32), None);
    assert_eq!(h.payload_len(1 << 31), None);
    assert_eq!(h.payload_len(1 << 30), Some(3 << 30));
}

#[test]
fn overflowing_shapes_are_refused_before_the_crc() {
    let b = model(ModelKind::Composition);
    let payload = payload_of(&b);
    for (shape, what) in [
        ([u32::MAX, u32::MAX], "tensor table"),
        ([u32::MAX, 1], "tensor table"),
        ([u32::MAX, 2], "tensor table"),
        ([1 << 15, 1 << 15], "tensor table"), // 2^32 bytes: overflows only in 32 bits
        ([1 << 30, 4], "tensor table"),
    ] {
        let mut h = header_of(&b);
        h.tensors[0].shape = shape;
        h.tensors[0].is_matrix = shape[1] > 1;
        let mut m = encode(&h, &payload);
        assert_eq!(too_large(&m), what, "{shape:?}");
        m[10] ^= 1; // even with a wrong CRC: sizes come first
        assert_eq!(too_large(&m), what, "{shape:?}");
    }
    // A tensor of 1 GiB and three of 1 GiB - 256 bytes: each fits u32, and so
    // do the first three together; with the rest of the table the sum passes 4 GiB.
    let mut h = header_of(&b);
    h.tensors[0].shape = [1 << 14, 1 << 14];
    for t in &mut h.tensors[1..4] {
        t.shape = [(1 << 26) - 16, 4];
        t.is_matrix = true;
    }
    assert_eq!(too_large(&encode(&h, &payload)), "tensor table");
    h.tensors.truncate(3);
    match Blob::parse(&encode(&h, &payload)) {
        Err(BlobError::Truncated { needed, .. }) => assert!(needed > (3 << 30) - 1024, "{needed}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn header_lengths_near_the_limit() {
    let b = model(ModelKind::Composition);
    for hl in [u32::MAX, u32::MAX - 13, u32::MAX - 14, u32::MAX - 100] {
        let mut m = b.clone();
        m[6..10].copy_from_slice(&hl.to_le_bytes());
        fix_crc(&mut m);
        match Blob::parse(&m) {
            Err(BlobError::TooLarge {
                what: "header length",
            }) => assert!(hl > u32::MAX - 14),
            Err(BlobError::Truncated { needed, found }) => {
                assert_eq!(needed, PREAMBLE_LEN + hl as usize);
                assert_eq!(found, m.len());
            }
            other => panic!("{hl}: {other:?}"),
        }
    }
}

#[test]
fn is_matrix_must_agree_with_the_shape() {
    let b = model(ModelKind::Composition);
    let payload = payload_of(&b);
    assert!(Blob::parse(&encode(&header_of(&b), &payload)).is_ok());
    for (i, t) in header_of(&b).tensors.iter().enumerate() {
        let mut h = header_of(&b);
        h.tensors[i].is_matrix = !t.is_matrix;
        match Blob::parse(&encode(&h, &payload)).unwrap_err() {
            BlobError::BadTensor { tensor, problem } => {
                assert_eq!(tensor, t.name);
                assert!(problem.contains("flagged as a"), "{problem}");
            }
            e => panic!("{}: {e}", t.name),
        }
    }
    // A zero dimension.
    let mut h = header_of(&b);
    h.tensors[1].shape = [0, 1];
    let e = Blob::parse(&encode(&h, &payload[256..])).unwrap_err();
    assert_eq!(
        e,
        BlobError::BadTensor {
            tensor: "policy.fc1.bias".try_into().unwrap(),
            problem: "a dimension is 0"
        }
    );
    assert!(e.to_string().contains("policy.fc1.bias"));
}

#[test]
fn padding_must_be_zero() {
    let b = model(ModelKind::Composition);
    let hend = PREAMBLE_LEN + header_len(&b);
    let pstart = hend.next_multiple_of(TENSOR_ALIGN);
    assert!(pstart > hend, "the test needs header padding");
    let mut m = b.clone();
    m[pstart - 1] = 1;
    fix_crc(&mut m);
    assert_eq!(
        Blob::parse(&m).unwrap_err(),
        BlobError::NonZeroPadding { offset: pstart - 1 }
    );
    // Tensor padding: policy.fc1.bias is 64 values (256 bytes, no padding);
    // find a tensor with some and set its last padding byte.
    let blob = Blob::parse(&b).unwrap();
    let (i, len) = (0..blob.header().tensors.len())
        .map(|i| (i, blob.tensor_bytes(i).unwrap().len()))
        .find(|(_, len)| len % TENSOR_ALIGN != 0)
        .expect("a padded tensor");
    let at = blob.tensor_bytes(i).unwrap().as_ptr() as usize - b.as_ptr() as usize;
    let pad_end = (at + len).next_multiple_of(TENSOR_ALIGN);
    let mut m = b.clone();
    m[pad_end - 1] = 0x80;
    fix_crc(&mut m);
    assert_eq!(
        Blob::parse(&m).unwrap_err(),
        BlobError::NonZeroPadding {
            offset: pad_end - 1
        }
    );
}

#[test]
fn header_fields_are_validated() {
    let b = model(ModelKind::Composition);
    let payload = payload_of(&b);
    let refuse = |f: &dyn Fn(&mut Header)| {
        let mut h = header_of(&b);
        f(&mut h);
        Blob::parse(&encode(&h, &payload)).unwrap_err()
    };
    let dim = |what, expected, found| BlobError::DimMismatch {
        what,
        expected,
        found,
    };
    assert_eq!(refuse(&|h| h.n_heads = 5), dim("n_heads", 6, 5));
    assert_eq!(
        refuse(&|h| h.tasks.train.push(1.0).unwrap()),
        dim("train task length", 6, 7)
    );
    assert_eq!(
        refuse(&|h| {
            h.tasks.eval_nav.pop();
        }),
        dim("eval_nav task length", 6, 5)
    );
    assert_eq!(
        refuse(&|h| h.tasks.eval_hov.clear()),
        dim("eval_hov task length", 6, 0)
    );
    for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        assert_eq!(
            refuse(&|h| h.tasks.eval_hov[2] = v),
            BlobError::BadTaskPresets
        );
        assert_eq!(
            refuse(&|h| h.tasks.switch_distance = v),
            BlobError::BadTaskPresets
        );
    }
    assert_eq!(
        refuse(&|h| h.tasks.switch_distance = -0.5),
        BlobError::BadTaskPresets
    );
    assert_eq!(
        refuse(&|h| h.obs_dim = 8),
        BlobError::BadEnv {
            env: EnvId::Pointmass2d,
            features: FeatureSet::Regular
        }
    );
    assert_eq!(
        refuse(&|h| h.features = FeatureSet::Simple),
        BlobError::BadEnv {
            env: EnvId::Pointmass2d,
            features: FeatureSet::Simple
        }
    );
    // SAC: one head.
    let sac = model(ModelKind::Sac);
    let mut h = header_of(&sac);
    h.n_heads = 6;
    assert_eq!(
        Blob::parse(&encode(&h, &payload_of(&sac))).unwrap_err(),
        dim("n_heads", 1, 6)
    );
    assert!(SacModel::<7, 2, 6>::from_bytes(&sac).is_ok());
}

#[test]
fn header_bit_flips_with_a_fresh_crc_are_refused_unless_only_a_preset_value_changed() {
    let b = model(ModelKind::Composition);
    let orig = header_of(&b);
    let end = PREAMBLE_LEN + header_len(&b);
    let (mut refused, mut preset_values) = (0, 0);
    for byte in PREAMBLE_LEN..end {
        for bit in 0..8 {
            let mut m = b.clone();
            m[byte] ^= 1 << bit;
            fix_crc(&mut m);
            match Pointmass2dRegular::from_bytes(&m) {
                Err(_) => refused += 1,
                Ok(_) => {
                    // Accepted: then it must be a task-preset number changed to
                    // another finite number (a legitimate blob), nothing else.
                    let h = header_of(&m);
                    let mut same = h.clone();
                    same.tasks = orig.tasks.clone();
                    assert_eq!(same, orig, "flip of byte {byte} bit {bit} accepted");
                    let t = &h.tasks;
                    assert!(t
                        .train
                        .iter()
                        .chain(&t.eval_nav)
                        .chain(&t.eval_hov)
                        .all(|v| v.is_finite()));
                    preset_values += 1;
                }
            }
        }
    }
    println!("header flips with fresh CRC: {refused} refused, {preset_values} finite preset changes accepted");
    assert!(refused > 0);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Any shapes in the table, any version, a fresh CRC: an error or a blob
    /// whose spans lie inside it, never a panic.
    #[test]
    fn arbitrary_shapes_never_panic(
        shapes in proptest::collection::vec((any::<u32>(), any::<u32>(), any::<bool>()), 1..32),
        v1 in any::<bool>(),
        big in any::<bool>(),
    ) {
        let b = model(ModelKind::Sac);
        let mut h = header_of(&b);
        h.tensors.clear();
        for (i, (r, c, m)) in shapes.iter().enumerate() {
            let (r, c) = if big { (*r, *c) } else { (r % 300, c % 300) };
            h.tensors.push(TensorInfo {
                name: heapless::String::try_from(format!("t{i}").as_str()).unwrap(),
                shape: [r, c],
                is_matrix: *m,
            }).unwrap();
        }
        let payload = vec![0u8; 1 << 16];
        let mut m = encode(&h, &payload);
        if v1 {
            m[4..6].copy_from_slice(&1u16.to_le_bytes());
            fix_crc(&mut m);
        }
        if let Ok(blob) = Blob::parse(&m) {
            for i in 0..blob.header().tensors.len() {
                prop_assert!(blob.tensor_bytes(i).is_some());
            }
        }
    }
}
