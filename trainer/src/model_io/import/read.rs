//! Reading tensors from files: safetensors, and `torch.save` zips through the
//! bounded pickle machine ([`super::pickle`]). Every size is checked against
//! the bytes present before anything is allocated.

use super::*;

/// Whether a blob tensor is a vector (bias, LayerNorm weight) rather than a matrix.
pub(super) fn is_vector(name: &str) -> bool {
    name.ends_with(".bias") || [".1.", ".4."].iter().any(|i| name.contains(i))
}

pub(super) fn shape_str(s: &[usize]) -> String {
    let parts: Vec<String> = s.iter().map(|d| d.to_string()).collect();
    format!("[{}]", parts.join(", "))
}

/// Reads every tensor of a PyTorch zip/pickle file (`torch.save`) or a
/// safetensors file, converted to `f32`. The format is recognised from the
/// first bytes. Nothing is allocated beyond [`limits`], whatever the file
/// holds; a panic (a bug: none is known) becomes [`ImportError::Internal`].
///
/// # Errors
/// Unreadable file, unknown format, a limit passed, a tensor that is not a
/// float tensor or whose shape does not fit the bytes present.
pub fn read_tensor_file(path: &Path) -> Result<Vec<RawTensor>, ImportError> {
    use std::io::Read;
    let io_err = |error| ImportError::Io {
        path: path.to_owned(),
        error,
    };
    let format_err = |message: String| ImportError::Format {
        path: path.to_owned(),
        message,
    };
    let file = std::fs::File::open(path).map_err(io_err)?;
    let too_big = || {
        format_err(format!(
            "larger than {} bytes, more than any model file: not read",
            limits::MAX_FILE_BYTES
        ))
    };
    if file
        .metadata()
        .is_ok_and(|m| m.is_file() && m.len() > limits::MAX_FILE_BYTES)
    {
        return Err(too_big());
    }
    let mut bytes = Vec::new();
    file.take(limits::MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io_err)?;
    if bytes.len() as u64 > limits::MAX_FILE_BYTES {
        return Err(too_big());
    }
    let mut out = without_panics(|| read_tensor_bytes(&bytes))
        .map_err(|message| ImportError::Internal {
            path: path.to_owned(),
            message,
        })?
        .map_err(format_err)?;
    if out.is_empty() {
        return Err(ImportError::Empty {
            path: path.to_owned(),
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// The tensors of a file's bytes, in file order (see [`read_tensor_file`]);
/// never panics, whatever the bytes.
///
/// # Errors
/// A message naming the problem (and the tensor, where there is one).
pub fn read_tensor_bytes(bytes: &[u8]) -> Result<Vec<RawTensor>, String> {
    if bytes.starts_with(b"PK\x03\x04") {
        read_torch_zip(bytes).map_err(|e| format!("cannot read as a PyTorch zip file: {e}"))
    } else if bytes.first() == Some(&0x80) {
        Err(
            "looks like a legacy (pre-1.6, non-zip) torch.save file, which is not read: \
             re-save it with a current PyTorch (torch.save(torch.load(path), path))"
                .into(),
        )
    } else {
        read_safetensors(bytes)
    }
}

/// Limits of the readers: every input beyond them is refused with an error
/// before anything of its size is allocated (docs/reliability.md).
pub mod limits {
    /// Largest file read (the reference's largest network file is about 95 KB).
    pub const MAX_FILE_BYTES: u64 = 256 << 20;
    /// Largest `data.pkl` (the reference's are under 4 KB) and largest
    /// safetensors JSON header.
    pub const MAX_METADATA_BYTES: u64 = 1 << 20;
    /// Work of the pickle machine: values made plus values copied.
    pub const MAX_PICKLE_WORK: usize = 1 << 20;
    /// Deepest nesting of pickled values (a state dict needs 6).
    pub const MAX_PICKLE_DEPTH: u32 = 32;
    /// Most values of one tensor.
    pub const MAX_TENSOR_VALUES: usize = 1 << 24;
    /// Most values of all tensors of one file.
    pub const MAX_FILE_VALUES: usize = 1 << 25;
    /// Highest tensor rank.
    pub const MAX_RANK: usize = 8;
}

/// The float dtypes read, and how their bytes become `f32`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum FloatType {
    F32,
    F64,
    F16,
    Bf16,
}

impl FloatType {
    const fn size(self) -> usize {
        match self {
            FloatType::F32 => 4,
            FloatType::F64 => 8,
            FloatType::F16 | FloatType::Bf16 => 2,
        }
    }

    /// The value of element `i` of little-endian `bytes` (0.0 out of range,
    /// which the callers' bounds checks rule out).
    fn get(self, bytes: &[u8], i: usize) -> f32 {
        let s = self.size();
        let Some(b) = i.checked_mul(s).and_then(|at| bytes.get(at..at + s)) else {
            return 0.0;
        };
        match self {
            FloatType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            FloatType::F64 => {
                f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32
            }
            FloatType::F16 => f16_to_f32(u16::from_le_bytes([b[0], b[1]])),
            FloatType::Bf16 => f32::from_bits(u32::from(u16::from_le_bytes([b[0], b[1]])) << 16),
        }
    }
}

/// IEEE half precision to `f32` (exact: every f16 is an f32).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let man = u32::from(h & 0x3ff);
    let bits = match exp {
        0 => {
            // Zero or subnormal: man * 2^-24, exact in f32.
            let v = man as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        0x1f => sign | 0x7f80_0000 | (man << 13),
        _ => sign | ((exp + 112) << 23) | (man << 13),
    };
    f32::from_bits(bits)
}

/// `shape`'s element count, checked against [`limits::MAX_TENSOR_VALUES`].
fn checked_numel(name: &str, shape: &[usize]) -> Result<usize, String> {
    if shape.len() > limits::MAX_RANK {
        return Err(format!(
            "tensor `{name}` has rank {} (at most {} is read)",
            shape.len(),
            limits::MAX_RANK
        ));
    }
    shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .filter(|&n| n <= limits::MAX_TENSOR_VALUES)
        .ok_or_else(|| {
            format!(
                "tensor `{name}` has shape {}: more values than the {} of a tensor that are read",
                shape_str(shape),
                limits::MAX_TENSOR_VALUES
            )
        })
}

/// The first key of a JSON object that comes twice in it (`None` for none,
/// or for text that is no JSON object: the reader has refused that already).
fn first_repeated_key(header: &[u8]) -> Option<String> {
    struct Keys(Vec<String>);
    impl<'de> serde::Deserialize<'de> for Keys {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct Visit;
            impl<'de> serde::de::Visitor<'de> for Visit {
                type Value = Keys;
                fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                    f.write_str("a JSON object")
                }
                fn visit_map<M: serde::de::MapAccess<'de>>(
                    self,
                    mut m: M,
                ) -> Result<Keys, M::Error> {
                    let mut keys = Vec::new();
                    while let Some(k) = m.next_key::<String>()? {
                        m.next_value::<serde::de::IgnoredAny>()?;
                        keys.push(k);
                    }
                    Ok(Keys(keys))
                }
            }
            d.deserialize_map(Visit)
        }
    }
    let Keys(mut keys) = serde_json::from_slice(header).ok()?;
    let mut seen = std::collections::HashSet::new();
    keys.retain(|k| !seen.insert(k.clone()));
    keys.into_iter().next()
}

/// Reads a safetensors file's tensors (float dtypes only).
fn read_safetensors(bytes: &[u8]) -> Result<Vec<RawTensor>, String> {
    use safetensors::{Dtype, SafeTensors};
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]));
    if let Some(n) = n {
        if n > limits::MAX_METADATA_BYTES && n <= bytes.len() as u64 {
            return Err(format!(
                "safetensors header of {n} bytes (at most {} are read)",
                limits::MAX_METADATA_BYTES
            ));
        }
    }
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| format!("neither a PyTorch zip file (torch.save) nor safetensors: {e}"))?;
    // The header parsed: its length is known good. The safetensors crate keeps
    // the last of two entries of one name; which tensor was meant is unknown.
    let len = n.unwrap_or(0) as usize;
    if let Some(name) = first_repeated_key(&bytes[8..8 + len]) {
        return Err(format!(
            "the safetensors header names tensor `{}` twice",
            crate::input::shown(&name, 80)
        ));
    }
    let mut out = Vec::new();
    let mut total = 0usize;
    for (name, view) in st.tensors() {
        let ty = match view.dtype() {
            Dtype::F32 => FloatType::F32,
            Dtype::F64 => FloatType::F64,
            Dtype::F16 => FloatType::F16,
            Dtype::BF16 => FloatType::Bf16,
            other => return Err(non_float(&name, &format!("{other:?}"))),
        };
        let shape = view.shape().to_vec();
        let numel = checked_numel(&name, &shape)?;
        total = total.saturating_add(numel);
        if total > limits::MAX_FILE_VALUES {
            return Err(too_many_values());
        }
        let data = view.data();
        if numel.checked_mul(ty.size()) != Some(data.len()) {
            return Err(format!(
                "tensor `{name}` has {} bytes, its shape {} needs {numel} values of {} bytes",
                data.len(),
                shape_str(&shape),
                ty.size()
            ));
        }
        let data = (0..numel).map(|i| ty.get(data, i)).collect();
        out.push(RawTensor { name, shape, data });
    }
    Ok(out)
}

fn non_float(name: &str, dtype: &str) -> String {
    format!(
        "tensor `{name}` has dtype {dtype}: only float tensors (float32, float64, float16, bfloat16) are imported"
    )
}

fn too_many_values() -> String {
    format!(
        "the file's tensors hold more than {} values (the limit of a file)",
        limits::MAX_FILE_VALUES
    )
}

/// Reads a PyTorch zip file (`torch.save`, stored entries) with sfcomp's own
/// bounded pickle machine ([`pickle`]).
fn read_torch_zip(bytes: &[u8]) -> Result<Vec<RawTensor>, String> {
    use std::io::Read;
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| format!("not a readable zip archive: {e}"))?;
    // The archive would be read by its last entry of each name, silently.
    if zip.has_duplicate_names() {
        return Err(
            "the zip holds two entries of one name; torch.save writes each once (a damaged or edited file?)"
                .into(),
        );
    }
    let pkls: Vec<String> = zip
        .file_names()
        .filter_map(|n| n.ok().map(std::borrow::Cow::into_owned))
        .filter(|n| n == "data.pkl" || n.ends_with("/data.pkl"))
        .collect();
    let pkl_name = match &pkls[..] {
        [one] => one.clone(),
        [] => return Err("the zip holds no data.pkl: not a torch.save file".into()),
        _ => {
            return Err(format!(
                "the zip holds {} data.pkl entries; a torch.save file has one",
                pkls.len()
            ))
        }
    };
    let dir = pkl_name.strip_suffix("data.pkl").unwrap_or("").to_owned();
    let mut read_entry = |name: &str, limit: u64| -> Result<Option<Vec<u8>>, String> {
        let mut f = match zip.by_name(name) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(format!("zip entry `{name}`: {e}")),
        };
        // torch.save stores its entries uncompressed; a compressed one is a
        // file re-zipped by another tool.
        if f.compression() != zip::CompressionMethod::Stored {
            return Err(format!(
                "zip entry `{name}` is compressed ({}); torch.save writes its entries uncompressed: \
                 save the state dict again with torch.save, or re-zip the file with `zip -0`",
                f.compression()
            ));
        }
        let size = f.size();
        if size > limit || size > bytes.len() as u64 {
            return Err(format!(
                "zip entry `{name}` claims {size} bytes (at most {} are read here, and the file has {})",
                limit.min(bytes.len() as u64),
                bytes.len()
            ));
        }
        let mut buf = Vec::with_capacity(size as usize);
        (&mut f)
            .take(size)
            .read_to_end(&mut buf)
            .map_err(|e| format!("zip entry `{name}`: {e}"))?;
        // Read to the end so the zip reader checks the entry's CRC-32.
        let mut rest = [0u8; 1];
        let extra = f
            .read(&mut rest)
            .map_err(|e| format!("zip entry `{name}`: {e}"))?;
        if buf.len() as u64 != size || extra != 0 {
            return Err(format!(
                "zip entry `{name}` holds another number of bytes than its header's {size}"
            ));
        }
        Ok(Some(buf))
    };
    if let Some(order) = read_entry(&format!("{dir}byteorder"), 16)? {
        if order != b"little" {
            return Err(format!(
                "byteorder is `{}`: only little-endian files are read",
                String::from_utf8_lossy(&order)
            ));
        }
    }
    let pkl = read_entry(&pkl_name, limits::MAX_METADATA_BYTES)?
        .ok_or_else(|| format!("zip entry `{pkl_name}` vanished"))?;
    let root = pickle::Machine::run(&pkl).map_err(|e| format!("{pkl_name}: {e}"))?;
    let refs = pickle::state_dict(&root).map_err(|e| format!("{pkl_name}: {e}"))?;
    drop(root);
    let mut storages: BTreeMap<String, Vec<u8>> = BTreeMap::new();
    let mut out = Vec::with_capacity(refs.len());
    let mut total = 0usize;
    for t in refs {
        let name = &t.name;
        let numel = checked_numel(name, &t.shape)?;
        total = total.saturating_add(numel);
        if total > limits::MAX_FILE_VALUES {
            return Err(too_many_values());
        }
        let storage_bytes = t
            .storage_numel
            .checked_mul(t.ty.size())
            .filter(|&n| n as u64 <= limits::MAX_FILE_BYTES)
            .ok_or_else(|| {
                format!(
                    "tensor `{name}`: its storage of {} values is larger than any file read",
                    t.storage_numel
                )
            })?;
        if numel > 0 {
            // Last element reached: offset + sum((size_i - 1) * stride_i).
            let last = t
                .shape
                .iter()
                .zip(&t.stride)
                .try_fold(t.offset, |acc, (&d, &s)| {
                    acc.checked_add((d - 1).checked_mul(s)?)
                });
            if last.is_none_or(|l| l >= t.storage_numel) {
                return Err(format!(
                    "tensor `{name}`: shape {} with strides {} from offset {} reaches past its storage of {} values",
                    shape_str(&t.shape),
                    shape_str(&t.stride),
                    t.offset,
                    t.storage_numel
                ));
            }
        }
        let path = format!("{dir}data/{}", t.key);
        if !storages.contains_key(&t.key) {
            let data = read_entry(&path, limits::MAX_FILE_BYTES)?.ok_or_else(|| {
                format!("tensor `{name}`: its storage `{path}` is not in the zip")
            })?;
            storages.insert(t.key.clone(), data);
        }
        let data = &storages[&t.key];
        if data.len() != storage_bytes {
            return Err(format!(
                "tensor `{name}`: storage `{path}` has {} bytes, the pickle says {} values of {} bytes",
                data.len(),
                t.storage_numel,
                t.ty.size()
            ));
        }
        // Gather in row-major order through the strides (bounds checked above).
        let mut values = Vec::with_capacity(numel);
        let mut idx = vec![0usize; t.shape.len()];
        for _ in 0..numel {
            let at = idx
                .iter()
                .zip(&t.stride)
                .fold(t.offset, |acc, (&i, &s)| acc + i * s);
            values.push(t.ty.get(data, at));
            for d in (0..idx.len()).rev() {
                idx[d] += 1;
                if idx[d] < t.shape[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        out.push(RawTensor {
            name: t.name,
            shape: t.shape,
            data: values,
        });
    }
    Ok(out)
}
