//! `sfcomp import-torch` on hostile input: hand-made torch zips for every way
//! the old reader (candle 0.11's pickle reader) panicked, aborted or ran out of
//! memory, non-float dtypes, shapes that do not fit the bytes present, and
//! fuzzing (proptest) of the zip + pickle reader and the safetensors reader.
//! Every input gives `Ok` or a clean `Err`; nothing panics, and every case
//! finishes in bounded time and memory.
//!
//! The counts printed (`--nocapture`) are the figures of docs/reliability.md.

use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use sfcomp_trainer::model_io::import::{f16_to_f32, limits, read_tensor_bytes, read_tensor_file};

// ---------------------------------------------------------------- builders

/// A pickled integer as torch.save writes it.
fn int(v: i64) -> Vec<u8> {
    if (0..=255).contains(&v) {
        vec![b'K', v as u8]
    } else if i32::try_from(v).is_ok() {
        let mut b = vec![b'J'];
        b.extend_from_slice(&(v as i32).to_le_bytes());
        b
    } else {
        let mut b = vec![0x8a, 8];
        b.extend_from_slice(&v.to_le_bytes());
        b
    }
}

fn string(s: &str) -> Vec<u8> {
    let mut b = vec![b'X'];
    b.extend_from_slice(&(s.len() as u32).to_le_bytes());
    b.extend_from_slice(s.as_bytes());
    b
}

fn global(module: &str, name: &str) -> Vec<u8> {
    format!("c{module}\n{name}\n").into_bytes()
}

fn tuple(items: &[Vec<u8>]) -> Vec<u8> {
    let mut b = vec![b'('];
    for i in items {
        b.extend_from_slice(i);
    }
    b.push(b't');
    b
}

/// One state-dict entry, fields as `_rebuild_tensor_v2` takes them.
#[derive(Clone)]
struct Entry {
    name: String,
    class: String,
    key: String,
    numel: i64,
    offset: i64,
    shape: Vec<i64>,
    stride: Vec<i64>,
}

fn entry(name: &str, key: &str, shape: &[i64]) -> Entry {
    let mut stride = vec![1i64; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        stride[i] = stride[i + 1] * shape[i + 1];
    }
    Entry {
        name: name.into(),
        class: "FloatStorage".into(),
        key: key.into(),
        numel: shape.iter().product(),
        offset: 0,
        shape: shape.to_vec(),
        stride,
    }
}

/// `_rebuild_tensor_v2(...)` of an entry, as bytes (the REDUCE included).
fn rebuild(e: &Entry) -> Vec<u8> {
    let storage = tuple(&[
        string("storage"),
        global("torch", &e.class),
        string(&e.key),
        string("cpu"),
        int(e.numel),
    ]);
    let mut pid = storage;
    pid.push(b'Q');
    let hooks = [global("collections", "OrderedDict"), vec![b')', b'R']].concat();
    let args = tuple(&[
        pid,
        int(e.offset),
        tuple(&e.shape.iter().map(|&d| int(d)).collect::<Vec<_>>()),
        tuple(&e.stride.iter().map(|&d| int(d)).collect::<Vec<_>>()),
        vec![0x89],
        hooks,
    ]);
    [
        global("torch._utils", "_rebuild_tensor_v2"),
        args,
        vec![b'R'],
    ]
    .concat()
}

/// data.pkl of an OrderedDict of `(name, value bytes)`, protocol 2, as torch.save.
fn state_dict(items: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut b = vec![0x80, 2];
    b.extend(global("collections", "OrderedDict"));
    b.extend_from_slice(b"q\x00)Rq\x01(");
    for (name, value) in items {
        b.extend(string(name));
        b.extend_from_slice(value);
    }
    b.push(b'u');
    // `_metadata` state, as torch writes it.
    b.extend_from_slice(b"}");
    b.extend(string("_metadata"));
    b.extend_from_slice(b"h\x00)R");
    b.extend_from_slice(b"sb.");
    b
}

fn pickle_of(entries: &[Entry]) -> Vec<u8> {
    let items: Vec<(String, Vec<u8>)> = entries
        .iter()
        .map(|e| (e.name.clone(), rebuild(e)))
        .collect();
    state_dict(&items)
}

/// A torch.save zip: `archive/data.pkl`, `archive/byteorder`, `archive/data/<key>`.
fn torch_zip(pkl: &[u8], storages: &[(&str, Vec<u8>)], byteorder: Option<&str>) -> Vec<u8> {
    use zip::write::SimpleFileOptions;
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opt = SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    w.start_file("archive/data.pkl", opt).unwrap();
    w.write_all(pkl).unwrap();
    if let Some(o) = byteorder {
        w.start_file("archive/byteorder", opt).unwrap();
        w.write_all(o.as_bytes()).unwrap();
    }
    for (key, data) in storages {
        w.start_file(format!("archive/data/{key}"), opt).unwrap();
        w.write_all(data).unwrap();
    }
    w.start_file("archive/version", opt).unwrap();
    w.write_all(b"3\n").unwrap();
    w.finish().unwrap().into_inner()
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A valid two-tensor file: `w` [2, 3] = 0..6 and `b` [3] = 10, 11, 12.
fn valid_zip() -> Vec<u8> {
    let pkl = pickle_of(&[entry("w", "0", &[2, 3]), entry("b", "1", &[3])]);
    torch_zip(
        &pkl,
        &[
            ("0", f32_bytes(&[0., 1., 2., 3., 4., 5.])),
            ("1", f32_bytes(&[10., 11., 12.])),
        ],
        Some("little"),
    )
}

/// A safetensors file of `(name, dtype, shape, data)`.
fn safetensors_file(tensors: &[(&str, &str, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let mut header = String::from("{");
    let mut data = Vec::new();
    for (i, (name, dtype, shape, bytes)) in tensors.iter().enumerate() {
        if i > 0 {
            header.push(',');
        }
        let shape: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
        header.push_str(&format!(
            "\"{name}\":{{\"dtype\":\"{dtype}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}",
            shape.join(","),
            data.len(),
            data.len() + bytes.len()
        ));
        data.extend_from_slice(bytes);
    }
    header.push('}');
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

/// Counts of one family of bad inputs.
static TRIED: AtomicUsize = AtomicUsize::new(0);
static REFUSED: AtomicUsize = AtomicUsize::new(0);

/// Reads `bytes`, expecting a clean refusal; returns the message.
fn refused(bytes: &[u8]) -> String {
    TRIED.fetch_add(1, Ordering::Relaxed);
    let t = Instant::now();
    let r = read_tensor_bytes(bytes);
    assert!(
        t.elapsed() < Duration::from_secs(2),
        "took {:?}",
        t.elapsed()
    );
    match r {
        Ok(t) => panic!("accepted: {} tensors", t.len()),
        Err(e) => {
            REFUSED.fetch_add(1, Ordering::Relaxed);
            e
        }
    }
}

// ---------------------------------------------------------------- hand-made cases

#[test]
fn handmade_zip_reads_with_strides_and_float_dtypes() {
    let t = read_tensor_bytes(&valid_zip()).unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!((t[0].name.as_str(), &t[0].shape[..]), ("w", &[2, 3][..]));
    assert_eq!(t[0].data, [0., 1., 2., 3., 4., 5.]);
    assert_eq!(t[1].data, [10., 11., 12.]);

    // A transposed view ([3, 2], strides [1, 3]) and an offset view share storage 0.
    let mut tr = entry("wt", "0", &[3, 2]);
    tr.numel = 6;
    tr.stride = vec![1, 3];
    let mut tail = entry("tail", "0", &[2]);
    tail.numel = 6;
    tail.offset = 4;
    let z = torch_zip(
        &pickle_of(&[tr, tail]),
        &[("0", f32_bytes(&[0., 1., 2., 3., 4., 5.]))],
        None,
    );
    let t = read_tensor_bytes(&z).unwrap();
    assert_eq!(t[0].data, [0., 3., 1., 4., 2., 5.]);
    assert_eq!(t[1].data, [4., 5.]);

    // f64, f16 and bf16 become f32.
    let mut e64 = entry("d", "0", &[2]);
    e64.class = "DoubleStorage".into();
    let mut e16 = entry("h", "1", &[2]);
    e16.class = "HalfStorage".into();
    let mut eb = entry("bf", "2", &[2]);
    eb.class = "BFloat16Storage".into();
    let z = torch_zip(
        &pickle_of(&[e64, e16, eb]),
        &[
            (
                "0",
                [0.5f64, -3.25]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "1",
                [0x3c00u16, 0xc500]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
            (
                "2",
                [0x3f80u16, 0x4049]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            ),
        ],
        Some("little"),
    );
    let t = read_tensor_bytes(&z).unwrap();
    assert_eq!(t[0].data, [0.5, -3.25]);
    assert_eq!(t[1].data, [1.0, -5.0]);
    assert_eq!(t[2].data, [1.0, 3.140625]);
}

#[test]
fn f16_conversion_matches_candle_for_every_bit_pattern() {
    use candle_core::{DType, Device, Tensor};
    let bytes: Vec<u8> = (0..=u16::MAX).flat_map(|h| h.to_le_bytes()).collect();
    let theirs = Tensor::from_raw_buffer(&bytes, DType::F16, &[65536], &Device::Cpu)
        .and_then(|t| t.to_dtype(DType::F32))
        .and_then(|t| t.to_vec1::<f32>())
        .unwrap();
    for (h, want) in (0..=u16::MAX).zip(theirs) {
        let got = f16_to_f32(h);
        assert!(
            got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
            "{h:#06x}: {got} vs {want}"
        );
    }
}

#[test]
fn shapes_beyond_the_bytes_present_are_refused_before_allocating() {
    let data = vec![("0", f32_bytes(&[1.0; 6]))];
    let cases: Vec<(Entry, &str)> = vec![
        // Capacity overflow in the old reader.
        (
            Entry {
                numel: 6,
                ..entry("big", "0", &[(1 << 31) - 1, (1 << 31) - 1])
            },
            "has shape [2147483647, 2147483647]",
        ),
        // An 8.6 TB allocation in the old reader.
        (
            Entry {
                numel: 6,
                ..entry("big", "0", &[(1 << 31) - 1, 1000])
            },
            "has shape [2147483647, 1000]",
        ),
        // Fits the value limit, but not the storage.
        (
            Entry {
                numel: 6,
                ..entry("w", "0", &[4, 3])
            },
            "reaches past its storage of 6 values",
        ),
        // Storage claims more values than the entry holds.
        (
            entry("w", "0", &[4, 4]),
            "has 24 bytes, the pickle says 16 values",
        ),
        // Offset past the end.
        (
            Entry {
                numel: 6,
                offset: 5,
                ..entry("w", "0", &[2])
            },
            "reaches past its storage",
        ),
        // Strides that overflow.
        (
            Entry {
                numel: 6,
                stride: vec![i64::MAX, 1],
                ..entry("w", "0", &[2, 3])
            },
            "reaches past its storage",
        ),
        // A storage size that overflows bytes.
        (
            Entry {
                numel: i64::MAX / 2,
                ..entry("w", "0", &[2])
            },
            "larger than any file",
        ),
        // Negative sizes.
        (
            Entry {
                shape: vec![-1, 6],
                ..entry("w", "0", &[1, 6])
            },
            "its shape is -1",
        ),
        (
            Entry {
                offset: -4,
                ..entry("w", "0", &[6])
            },
            "its storage offset is -4",
        ),
        // Rank and stride-rank mismatches.
        (
            Entry {
                shape: vec![1; 9],
                stride: vec![1; 9],
                ..entry("w", "0", &[6])
            },
            "9 dimensions",
        ),
        (
            Entry {
                stride: vec![1],
                ..entry("w", "0", &[2, 3])
            },
            "its stride has 1 dimensions, its shape 2",
        ),
        // Storage not in the zip; a key that is no storage name.
        (
            entry("w", "7", &[6]),
            "its storage `archive/data/7` is not in the zip",
        ),
        (entry("w", "../0", &[6]), "is not a name torch.save writes"),
    ];
    for (e, want) in cases {
        let msg = refused(&torch_zip(
            &pickle_of(std::slice::from_ref(&e)),
            &data,
            None,
        ));
        assert!(msg.contains(want), "{want}: {msg}");
        assert!(msg.contains(&format!("`{}`", e.name)), "{msg}");
    }
    // More values than a tensor may have, in bounds of a (fake) huge storage:
    // stride 0 broadcasting one value to 2^31 - 1 x 1000.
    let e = Entry {
        numel: 1,
        stride: vec![0, 0],
        ..entry("bcast", "0", &[(1 << 31) - 1, 1000])
    };
    let z = torch_zip(&pickle_of(&[e]), &[("0", f32_bytes(&[1.0]))], None);
    assert!(refused(&z).contains("more values than the"));
}

#[test]
fn the_short_tuples_that_panicked_candle_are_errors() {
    let rebuild_v2 = global("torch._utils", "_rebuild_tensor_v2");
    let param = global("torch._utils", "_rebuild_parameter");
    let from_type = global("torch._tensor", "_rebuild_from_type_v2");
    let e = entry("w", "0", &[6]);
    let full = rebuild(&e);
    let cases: Vec<(Vec<u8>, &str)> = vec![
        // pickle.rs:628: rebuild_args with fewer than 4 arguments.
        (
            [rebuild_v2.clone(), tuple(&[int(0), int(1)]), vec![b'R']].concat(),
            "with 2 arguments",
        ),
        (
            [rebuild_v2.clone(), vec![b')', b'R']].concat(),
            "with 0 arguments",
        ),
        // pickle.rs:633: a storage id of fewer than 5 fields.
        (
            [
                rebuild_v2.clone(),
                tuple(&[
                    [
                        tuple(&[string("storage"), global("torch", "FloatStorage")]),
                        vec![b'Q'],
                    ]
                    .concat(),
                    int(0),
                    tuple(&[int(6)]),
                    tuple(&[int(1)]),
                ]),
                vec![b'R'],
            ]
            .concat(),
            "storage id has 2 fields",
        ),
        // pickle.rs:228/236: _rebuild_from_type_v2 / _rebuild_parameter with short tuples.
        (
            [
                from_type.clone(),
                tuple(std::slice::from_ref(&full)),
                vec![b'R'],
            ]
            .concat(),
            "_rebuild_from_type_v2 of something",
        ),
        (
            [from_type, vec![b')', b'R']].concat(),
            "_rebuild_from_type_v2",
        ),
        (
            [param.clone(), vec![b')', b'R']].concat(),
            "_rebuild_parameter without arguments",
        ),
        (
            [param, tuple(&[int(3)]), vec![b'R']].concat(),
            "a parameter of the integer 3",
        ),
        // Not a tensor at all.
        (int(5), "is the integer 5, not a tensor"),
        (string("x"), "not a tensor"),
    ];
    let data = vec![("0", f32_bytes(&[1.0; 6]))];
    for (value, want) in cases {
        let pkl = state_dict(&[("w".into(), value)]);
        let msg = refused(&torch_zip(&pkl, &data, None));
        assert!(msg.contains(want), "{want}: {msg}");
        assert!(msg.contains("`w`"), "{msg}");
    }
    // _rebuild_parameter and _rebuild_from_type_v2 of a good tensor still read.
    let param = [
        global("torch._utils", "_rebuild_parameter"),
        tuple(&[
            full.clone(),
            vec![0x88],
            global("collections", "OrderedDict"),
            vec![b')', b'R'],
        ]),
        vec![b'R'],
    ]
    .concat();
    let ok =
        read_tensor_bytes(&torch_zip(&state_dict(&[("w".into(), param)]), &data, None)).unwrap();
    assert_eq!(ok[0].data, [1.0; 6]);
}

#[test]
fn non_float_dtypes_are_refused_by_name() {
    for (class, dtype) in [
        ("LongStorage", "int64"),
        ("IntStorage", "int32"),
        ("ByteStorage", "uint8"),
        ("CharStorage", "int8"),
        ("BoolStorage", "bool"),
        ("Float8_e4m3fnStorage", "float8"),
        ("Float8_e5m2Storage", "float8"),
        ("ComplexFloatStorage", "complex64"),
        ("UntypedStorage", "unknown"),
    ] {
        let e = Entry {
            class: class.into(),
            ..entry("fc1.weight", "0", &[6])
        };
        let z = torch_zip(&pickle_of(&[e]), &[("0", vec![1u8; 48])], None);
        let msg = refused(&z);
        assert!(msg.contains("`fc1.weight`"), "{msg}");
        assert!(msg.contains(&format!("has dtype {dtype}")), "{msg}");
        assert!(msg.contains(class), "{msg}");
    }
    for dtype in [
        "I64", "I32", "U8", "I8", "BOOL", "F8_E4M3", "F8_E5M2", "U16",
    ] {
        let st = safetensors_file(&[("policy.fc1.bias", dtype, vec![2], vec![1u8; 16])]);
        let st = match read_tensor_bytes(&st) {
            // The crate may check the byte count per dtype first.
            Err(e) => e,
            Ok(_) => panic!("{dtype} accepted"),
        };
        TRIED.fetch_add(1, Ordering::Relaxed);
        REFUSED.fetch_add(1, Ordering::Relaxed);
        assert!(
            st.contains("policy.fc1.bias") || st.contains("neither a PyTorch"),
            "{dtype}: {st}"
        );
    }
    // The right byte counts: then the dtype is what is named.
    for (dtype, n) in [
        ("I64", 16),
        ("U8", 2),
        ("BOOL", 2),
        ("F8_E4M3", 2),
        ("I32", 8),
    ] {
        let st = safetensors_file(&[("policy.fc1.bias", dtype, vec![2], vec![1u8; n])]);
        let msg = refused(&st);
        assert!(msg.contains("`policy.fc1.bias` has dtype"), "{msg}");
    }
    // Float safetensors convert.
    let st = safetensors_file(&[
        (
            "a",
            "F16",
            vec![2],
            [0x3c00u16, 0x4000]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
        ),
        ("b", "F64", vec![1], 2.5f64.to_le_bytes().to_vec()),
    ]);
    let mut t = read_tensor_bytes(&st).unwrap();
    t.sort_by(|a, b| a.name.cmp(&b.name));
    assert_eq!(
        (t[0].data.clone(), t[1].data.clone()),
        (vec![1.0, 2.0], vec![2.5])
    );
}

#[test]
fn memory_and_work_of_the_pickle_machine_are_bounded() {
    let wrap = |pkl: &[u8]| torch_zip(pkl, &[], None);
    // Memo doubling: x = (x, x) 40 times. Candle copied the value at every
    // get (3 GB from 529 bytes); here values are shared and nesting is capped.
    let mut p = vec![0x80, 2, b']', b'q', 0];
    for _ in 0..40 {
        p.extend_from_slice(b"h\x00h\x00\x86q\x00");
    }
    p.push(b'.');
    assert!(p.len() < 300);
    assert!(refused(&wrap(&p)).contains("nested deeper than 32"));
    // Width instead of depth: a list of 2^19 references to one big tuple.
    let mut p = vec![0x80, 2];
    p.push(b'(');
    for i in 0..1000 {
        p.extend(int(i));
    }
    p.extend_from_slice(b"tq\x00]q\x01(");
    for _ in 0..(1 << 18) {
        p.extend_from_slice(b"h\x00");
    }
    p.extend_from_slice(b"e.");
    let msg = refused(&wrap(&p));
    assert!(
        msg.contains("holds a list of 262144, not a state dict"),
        "{msg}"
    );
    // The same through copies of a shared list being appended to.
    let mut p = vec![0x80, 2, b']'];
    for i in 0..(1 << 17) {
        p.extend_from_slice(b"q\x00");
        p.extend(int(i % 200));
        p.push(b'a');
    }
    p.push(b'.');
    let msg = refused(&wrap(&p));
    assert!(msg.contains("more than 1048576 values"), "{msg}");
    // 500,000 APPENDs of None to one list, under the work limit and in a 1 MB
    // pickle: each used to rescan the whole list for its depth, so this took
    // minutes (n^2); the depth now follows from the list's own.
    let mut p = vec![0x80, 2, b']'];
    for _ in 0..500_000 {
        p.extend_from_slice(b"Na");
    }
    p.push(b'.');
    assert!((p.len() as u64) < limits::MAX_METADATA_BYTES);
    let msg = refused(&wrap(&p));
    assert!(msg.contains("holds a list of 500000"), "{msg}");
    // The same with APPENDS and SETITEMS, a thousand items at a time.
    let mut p = vec![0x80, 2, b']'];
    for _ in 0..100 {
        p.push(b'(');
        p.extend(std::iter::repeat_n(b'N', 1000));
        p.push(b'e');
    }
    p.push(b'.');
    assert!(refused(&wrap(&p)).contains("holds a list of 100000"));
    let mut p = vec![0x80, 2, b'}'];
    for i in 0..100 {
        p.push(b'(');
        for j in 0..500 {
            p.extend(int(i * 500 + j));
            p.push(b'N');
        }
        p.push(b'u');
    }
    p.push(b'.');
    let msg = refused(&wrap(&p));
    assert!(msg.contains("key #0 is the integer 0"), "{msg}");
    // 100,000 nested one-tuples (the old reader's drop would overflow the stack).
    let mut p = vec![0x80, 2, b'N'];
    p.extend(std::iter::repeat_n(0x85u8, 100_000));
    p.push(b'.');
    assert!(refused(&wrap(&p)).contains("nested deeper"));
    // A 4 GB string length in 5 bytes: nothing allocated, truncated.
    let p = [
        vec![0x80, 2, b'X'],
        u32::MAX.to_le_bytes().to_vec(),
        b"abc".to_vec(),
    ]
    .concat();
    assert!(refused(&wrap(&p)).contains("truncated pickle"));
    let p = [vec![0x80, 2, 0x8d], u64::MAX.to_le_bytes().to_vec()].concat();
    assert!(!refused(&wrap(&p)).is_empty());
    // LONG1 of 255 bytes (a shift overflow in the old reader).
    let p = [vec![0x80, 2, 0x8a, 255], vec![1; 255], vec![b'.']].concat();
    assert!(refused(&wrap(&p)).contains("LONG1 of 255 bytes"));
    // A data.pkl larger than the limit.
    let big = vec![b'N'; limits::MAX_METADATA_BYTES as usize + 1];
    assert!(refused(&wrap(&big)).contains("data.pkl"));
    // Stack underflow, no STOP, unknown opcodes, odd dicts, bad marks.
    for (p, want) in [
        (&b"\x80\x02."[..], "stack underflow"),
        (b"\x80\x02}K\x01s.", "stack underflow"),
        (b"\x80\x02N(.", "stack underflow"),
        (b"\x80\x02N", "truncated"),
        (b"\x80\x02\xff", "opcode 0xff"),
        (b"\x80\x02(K\x01d.", "odd number"),
        (b"\x80\x02t.", "no MARK"),
        (b"\x80\x02h\x05.", "memo entry 5"),
        (b"\x80\x09N.", "protocol 9"),
        (b"\x80\x02K\x01K\x02a.", "APPEND to the integer 1"),
        (b"\x80\x02N.", "holds None, not a state dict"),
        (b"\x80\x02}K\x01K\x02s.", "key #0 is the integer 1"),
    ] {
        let msg = refused(&wrap(p));
        assert!(msg.contains(want), "{want}: {msg}");
    }
}

#[test]
fn zip_level_problems_are_refused() {
    let good = valid_zip();
    // Entries marked deflated (method 8, as another zip tool writes them):
    // the message says how to get the file torch.save writes.
    let mut deflated = good.clone();
    for at in 0..deflated.len().saturating_sub(12) {
        match &deflated[at..at + 4] {
            b"PK\x03\x04" => deflated[at + 8] = 8,
            b"PK\x01\x02" => deflated[at + 10] = 8,
            _ => {}
        }
    }
    let msg = refused(&deflated);
    assert!(
        msg.contains("torch.save writes its entries uncompressed"),
        "{msg}"
    );
    // A flipped data byte: the zip's CRC-32 refuses it.
    let at = good
        .windows(4)
        .position(|w| w == 3.0f32.to_le_bytes())
        .unwrap();
    let mut m = good.clone();
    m[at] ^= 1;
    assert!(refused(&m).contains("archive/data/0"));
    // Big-endian files, two or no data.pkl, truncations.
    let pkl = pickle_of(&[entry("w", "0", &[1])]);
    let msg = refused(&torch_zip(&pkl, &[("0", f32_bytes(&[1.0]))], Some("big")));
    assert!(msg.contains("byteorder is `big`"), "{msg}");
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opt =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for n in ["a/data.pkl", "b/data.pkl"] {
        w.start_file(n, opt).unwrap();
        w.write_all(&pkl).unwrap();
    }
    assert!(refused(&w.finish().unwrap().into_inner()).contains("2 data.pkl"));
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    w.start_file("x", opt).unwrap();
    assert!(refused(&w.finish().unwrap().into_inner()).contains("no data.pkl"));
    // Two entries of one name, the last of which a zip reader would use
    // silently (the writer refuses them, so the second is renamed in place).
    let mut z = torch_zip(
        &pkl,
        &[("0", f32_bytes(&[1.0])), ("Q", f32_bytes(&[0.0]))],
        None,
    );
    let (from, to) = (b"archive/data/Q", b"archive/data/0");
    let mut renamed = 0;
    for i in 0..z.len() - from.len() {
        if &z[i..i + from.len()] == from {
            z[i..i + from.len()].copy_from_slice(to);
            renamed += 1;
        }
    }
    assert_eq!(renamed, 2, "the local and the central header");
    let msg = refused(&z);
    assert!(msg.contains("two entries of one name"), "{msg}");
    for cut in [4, 30, good.len() / 2, good.len() - 1] {
        refused(&good[..cut]);
    }
    // Legacy and empty inputs.
    assert!(refused(b"\x80\x02}.").contains("legacy"));
    refused(b"");
    refused(b"PK\x03\x04");
}

// ---------------------------------------------------------------- the binary

fn sfcomp_import(file: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(["import-torch", "--policy"])
        .arg(file)
        .args(["--env", "pointmass2d", "--features", "regular", "-o"])
        .arg(out)
        .output()
        .expect("run sfcomp")
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sfcomp-import-fuzz-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn the_binary_exits_2_with_a_message_and_writes_nothing() {
    let dir = scratch("bin");
    let out = dir.join("m.sfc");
    let huge = Entry {
        numel: 6,
        ..entry("fc1.weight", "0", &[(1 << 31) - 1, 1000])
    };
    let long = Entry {
        class: "LongStorage".into(),
        ..entry("fc1.weight", "0", &[6])
    };
    let short = state_dict(&[(
        "fc1.weight".into(),
        [
            global("torch._utils", "_rebuild_tensor_v2"),
            vec![b')', b'R'],
        ]
        .concat(),
    )]);
    let mut doubling = vec![0x80, 2, b']', b'q', 0];
    for _ in 0..40 {
        doubling.extend_from_slice(b"h\x00h\x00\x86q\x00");
    }
    doubling.push(b'.');
    let data = [("0", f32_bytes(&[1.0; 6]))];
    let entry_a = r#""a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}"#;
    let header = format!("{{{entry_a},{entry_a}}}");
    let repeated_key = [
        (header.len() as u64).to_le_bytes().to_vec(),
        header.into_bytes(),
        f32_bytes(&[1.0]),
    ]
    .concat();
    for (tag, bytes, want) in [
        (
            "huge",
            torch_zip(&pickle_of(&[huge]), &data, None),
            "has shape [2147483647, 1000]",
        ),
        (
            "long",
            torch_zip(&pickle_of(&[long]), &data, None),
            "`fc1.weight`: has dtype int64",
        ),
        ("short", torch_zip(&short, &data, None), "with 0 arguments"),
        ("doubling", torch_zip(&doubling, &[], None), "nested deeper"),
        // A name from the file is shown escaped (raw, `ESC [2J` clears the
        // terminal) and a huge one cut.
        (
            "escape",
            // (`\u001b` is JSON's escape of ESC.)
            safetensors_file(&[(r"\u001b[2Jx", "F32", vec![1], f32_bytes(&[1.0]))]),
            "policy.\\u{1b}[2Jx (from --policy",
        ),
        (
            "long name",
            safetensors_file(&[(&"n".repeat(500_000), "F32", vec![1], f32_bytes(&[1.0]))]),
            "n... (500007 bytes) (from --policy",
        ),
        // Two entries of one name: which tensor was meant is unknown (the
        // safetensors crate kept the last).
        (
            "repeated",
            repeated_key,
            "the safetensors header names tensor `a` twice",
        ),
    ] {
        let f = dir.join(tag);
        std::fs::write(&f, &bytes).unwrap();
        TRIED.fetch_add(1, Ordering::Relaxed);
        let t = Instant::now();
        let o = sfcomp_import(&f, &out);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{tag}: {err}");
        assert!(err.contains(want), "{tag}: {err}");
        assert!(!err.contains("panicked"), "{tag}: {err}");
        assert!(!err.contains('\x1b') && err.len() < 10_000, "{tag}: {err}");
        assert!(t.elapsed() < Duration::from_secs(10));
        assert!(!out.exists());
        REFUSED.fetch_add(1, Ordering::Relaxed);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn files_beyond_the_size_limit_are_not_read() {
    let dir = scratch("size");
    let f = dir.join("big");
    let file = std::fs::File::create(&f).unwrap();
    file.set_len(limits::MAX_FILE_BYTES + 1).unwrap(); // sparse
    let e = read_tensor_file(&f).unwrap_err().to_string();
    assert!(e.contains("larger than"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------- fuzzing

/// Adds one fuzz run's counts to the totals that [`zz_report`] prints; returns them.
fn add_to_totals(ok: AtomicUsize, err: AtomicUsize) -> (usize, usize) {
    let (ok, err) = (ok.into_inner(), err.into_inner());
    TRIED.fetch_add(ok + err, Ordering::Relaxed);
    REFUSED.fetch_add(err, Ordering::Relaxed);
    (ok, err)
}

/// Runs `cases` inputs of `strategy` through the reader; every one must give
/// Ok or Err without panicking (a panic fails the test), each in bounded time.
fn fuzz<S: Strategy>(what: &str, cases: u32, strategy: S, to_bytes: impl Fn(S::Value) -> Vec<u8>)
where
    S::Value: std::fmt::Debug,
{
    let ok = AtomicUsize::new(0);
    let err = AtomicUsize::new(0);
    let slowest = std::sync::Mutex::new(Duration::ZERO);
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&strategy, |v| {
            let bytes = to_bytes(v);
            let t = Instant::now();
            match read_tensor_bytes(&bytes) {
                Ok(_) => ok.fetch_add(1, Ordering::Relaxed),
                Err(e) => {
                    prop_assert!(!e.is_empty());
                    err.fetch_add(1, Ordering::Relaxed)
                }
            };
            let dt = t.elapsed();
            prop_assert!(dt < Duration::from_secs(2), "took {dt:?}");
            let mut s = slowest.lock().unwrap();
            *s = (*s).max(dt);
            Ok(())
        })
        .unwrap();
    let (ok, err) = add_to_totals(ok, err);
    println!(
        "fuzz {what}: {} inputs, {ok} read, {err} refused, 0 panics, slowest {:?}",
        ok + err,
        slowest.into_inner().unwrap()
    );
}

/// [`fuzz`] on `base` with 1 to 7 bytes changed and perhaps cut short (see
/// [`mutate`]), then passed through `wrap`.
fn fuzz_mutations(what: &str, cases: u32, base: &[u8], wrap: impl Fn(Vec<u8>) -> Vec<u8>) {
    let edits = proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8);
    fuzz(
        what,
        cases,
        (edits, proptest::option::of(any::<prop::sample::Index>())),
        |(e, c)| wrap(mutate(base.to_vec(), &e, c)),
    );
}

/// Opcodes the machine knows, and some it does not.
const OPCODES: &[u8] =
    b"\x80\x95.c\x93qr\x94hj)]}N\x88\x89(102tl\x85\x86\x87daesuX\x8c\x8dBCKMJ\x8aGQR\x81b\xff\x00I";

fn golden_policy() -> Vec<u8> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/golden/pm2d_regular/torch/policy");
    std::fs::read(p).expect("golden torch file")
}

fn mutate(
    mut b: Vec<u8>,
    edits: &[(prop::sample::Index, u8)],
    cut: Option<prop::sample::Index>,
) -> Vec<u8> {
    for (i, v) in edits {
        if !b.is_empty() {
            let at = i.index(b.len());
            b[at] = *v;
        }
    }
    if let Some(c) = cut {
        let keep = c.index(b.len() + 1);
        b.truncate(keep);
    }
    b
}

#[test]
fn fuzz_the_zip_pickle_and_safetensors_readers() {
    let t0 = Instant::now();
    let golden = golden_policy();
    assert!(read_tensor_bytes(&golden).is_ok());
    let golden_pkl = {
        let mut z = zip::ZipArchive::new(Cursor::new(&golden[..])).unwrap();
        let mut f = z.by_name("policy/data.pkl").unwrap();
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut v).unwrap();
        v
    };
    let storages: Vec<(String, Vec<u8>)> = (0..6)
        .map(|k| {
            let mut z = zip::ZipArchive::new(Cursor::new(&golden[..])).unwrap();
            let mut f = z.by_name(&format!("policy/data/{k}")).unwrap();
            let mut v = Vec::new();
            std::io::Read::read_to_end(&mut f, &mut v).unwrap();
            (k.to_string(), v)
        })
        .collect();
    let rezip = |pkl: &[u8]| {
        let s: Vec<(&str, Vec<u8>)> = storages
            .iter()
            .map(|(k, v)| (k.as_str(), v.clone()))
            .collect();
        torch_zip(pkl, &s, Some("little"))
    };

    // 1. Random bytes, bare and behind a zip signature.
    fuzz(
        "random bytes",
        1000,
        proptest::collection::vec(any::<u8>(), 0..2048),
        |b| b,
    );
    fuzz(
        "random bytes after PK\\x03\\x04",
        1000,
        proptest::collection::vec(any::<u8>(), 0..2048),
        |b| [b"PK\x03\x04".to_vec(), b].concat(),
    );
    // 2. The golden torch file with bytes changed or cut (mostly caught by the zip's CRC).
    fuzz_mutations("mutated golden zip", 1000, &golden, |b| b);
    // 3. Its data.pkl mutated and re-zipped with fresh CRCs (the pickle machine sees it).
    fuzz_mutations("mutated data.pkl, fresh zip CRCs", 2000, &golden_pkl, |b| {
        rezip(&b)
    });
    // 4. Opcode soup: random sequences of opcodes and argument bytes.
    fuzz(
        "random opcode sequences",
        2000,
        proptest::collection::vec(
            prop_oneof![
                3 => proptest::sample::select(OPCODES.to_vec()),
                1 => any::<u8>(),
            ],
            0..400,
        ),
        |ops| rezip(&[vec![0x80, 2], ops].concat()),
    );
    // 5. Hand-made state dicts with arbitrary numbers in every field.
    fuzz(
        "arbitrary tensor fields",
        1000,
        (
            proptest::collection::vec(any::<i64>().prop_map(|x| x % (1 << 33)), 0..4),
            proptest::collection::vec(prop_oneof![any::<i64>(), 0i64..8], 0..4),
            prop_oneof![any::<i64>(), 0i64..64],
            prop_oneof![any::<i64>(), 0i64..8],
            proptest::sample::select(vec![
                "FloatStorage",
                "HalfStorage",
                "DoubleStorage",
                "BFloat16Storage",
                "LongStorage",
            ]),
        ),
        |(shape, stride, numel, offset, class)| {
            let e = Entry {
                name: "w".into(),
                class: class.into(),
                key: "0".into(),
                numel,
                offset,
                shape,
                stride,
            };
            torch_zip(&pickle_of(&[e]), &[("0", vec![0u8; 256])], None)
        },
    );
    // 6. Safetensors: a valid file mutated, and random headers.
    let st = safetensors_file(&[
        ("policy.fc1.weight", "F32", vec![2, 3], f32_bytes(&[1.0; 6])),
        ("policy.fc1.bias", "F16", vec![2], vec![0, 0x3c, 0, 0x40]),
    ]);
    assert!(read_tensor_bytes(&st).is_ok());
    fuzz_mutations("mutated safetensors", 1000, &st, |b| b);
    fuzz(
        "safetensors with arbitrary headers",
        1000,
        (
            proptest::sample::select(vec![
                "F32", "F16", "BF16", "F64", "I64", "U8", "BOOL", "F8_E4M3", "X",
            ]),
            proptest::collection::vec(prop_oneof![any::<u64>(), 0u64..10], 0..5),
            any::<u64>(),
            any::<u64>(),
            0usize..64,
        ),
        |(dtype, shape, a, b, n)| {
            let shape: Vec<String> = shape.iter().map(u64::to_string).collect();
            let h = format!(
                "{{\"t\":{{\"dtype\":\"{dtype}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}}}",
                shape.join(","),
                a % 128,
                if b % 2 == 0 { b % 128 } else { b }
            );
            [
                (h.len() as u64).to_le_bytes().to_vec(),
                h.into_bytes(),
                vec![0u8; n],
            ]
            .concat()
        },
    );
    let elapsed = t0.elapsed();
    let hwm = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        });
    println!("fuzz total: {elapsed:?}, peak resident memory of the test process: {hwm:?} kB");
    if let Some(kb) = hwm {
        assert!(kb < 2 << 20, "peak memory {kb} kB");
    }
}

/// The whole import (reader, checks against the architecture, blob writer)
/// on the golden policy with a mutated data.pkl beside the real SF files:
/// a blob that parses, or an error; never a panic.
#[test]
fn fuzz_the_whole_import_of_a_mutated_policy() {
    use sfcomp_core::task::{EnvId, FeatureSet};
    use sfcomp_trainer::model_io::import::{import, ImportConfig, Role};
    let golden_dir =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/golden/pm2d_regular/torch");
    let golden = golden_policy();
    let mut z = zip::ZipArchive::new(Cursor::new(&golden[..])).unwrap();
    let read = |z: &mut zip::ZipArchive<Cursor<&[u8]>>, n: &str| {
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut z.by_name(n).unwrap(), &mut v).unwrap();
        v
    };
    let pkl = read(&mut z, "policy/data.pkl");
    let storages: Vec<(String, Vec<u8>)> = (0..6)
        .map(|k| (k.to_string(), read(&mut z, &format!("policy/data/{k}"))))
        .collect();
    let dir = scratch("whole");
    let policy = dir.join("policy");
    let (ok, err) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let mut runner = TestRunner::new(Config {
        cases: 300,
        failure_persistence: None,
        ..Config::default()
    });
    let edits = proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6);
    runner
        .run(
            &(edits, proptest::option::of(any::<prop::sample::Index>())),
            |(e, c)| {
                let s: Vec<(&str, Vec<u8>)> = storages
                    .iter()
                    .map(|(k, v)| (k.as_str(), v.clone()))
                    .collect();
                std::fs::write(
                    &policy,
                    torch_zip(&mutate(pkl.clone(), &e, c), &s, Some("little")),
                )
                .unwrap();
                let cfg = ImportConfig {
                    env: EnvId::Pointmass2d,
                    features: FeatureSet::Regular,
                    kind: None,
                    sources: vec![
                        (Some(Role::Policy), policy.clone()),
                        (Some(Role::Sf1), golden_dir.join("sf1")),
                        (Some(Role::Sf2), golden_dir.join("sf2")),
                    ],
                };
                match import(&cfg) {
                    Ok(m) => {
                        prop_assert!(sfcomp_core::blob::Blob::parse(&m.blob).is_ok());
                        ok.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => {
                        prop_assert!(!e.to_string().is_empty());
                        prop_assert!(!e.to_string().contains("internal error"), "{e}");
                        err.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(())
            },
        )
        .unwrap();
    let (ok, err) = add_to_totals(ok, err);
    println!(
        "fuzz whole import: {} inputs, {ok} imported, {err} refused, 0 panics",
        ok + err
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn zz_report() {
    // Printed last only by chance (tests run in parallel); the per-test lines
    // above carry the figures.
    println!(
        "hand-made + fuzz so far: {} tried, {} refused",
        TRIED.load(Ordering::Relaxed),
        REFUSED.load(Ordering::Relaxed)
    );
}
