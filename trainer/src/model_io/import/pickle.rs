//! A bounded pickle machine for `torch.save` state dicts: the opcodes of
//! pickle protocols 2 to 5 that state dicts use, values shared (not copied)
//! through the memo, every container's nesting depth tracked, and the total
//! work (values made or copied) capped, so no input can take more than a few
//! tens of MB or more than a linear pass. It never recurses except in `Drop`,
//! which the depth limit bounds.

use super::read::{limits, FloatType};
use std::collections::HashMap;
use std::rc::Rc;

/// A pickled value.
#[derive(Clone, Debug)]
pub(super) enum V {
    Global(String, String),
    Int(i64),
    Float,
    Str(String),
    Bytes,
    Bool,
    None,
    Tuple(Vec<Rc<Node>>),
    List(Vec<Rc<Node>>),
    Dict(Pairs),
    Reduce(Rc<Node>, Rc<Node>),
    Build(Rc<Node>, Rc<Node>),
    PersId(Rc<Node>),
}

/// A value and its nesting depth (1 for a scalar).
#[derive(Clone, Debug)]
pub(super) struct Node {
    depth: u32,
    pub(super) v: V,
}

impl V {
    /// What it is, in a few words (never its contents: they may be huge or deep).
    pub(super) fn kind(&self) -> String {
        match self {
            V::Global(m, n) => format!("the global {}.{}", short(m), short(n)),
            V::Int(i) => format!("the integer {i}"),
            V::Float => "a float".into(),
            V::Str(s) => format!("the string {:?}", short(s)),
            V::Bytes => "bytes".into(),
            V::Bool => "a bool".into(),
            V::None => "None".into(),
            V::Tuple(t) => format!("a tuple of {}", t.len()),
            V::List(l) => format!("a list of {}", l.len()),
            V::Dict(d) => format!("a dict of {}", d.len()),
            V::Reduce(f, _) => match &f.v {
                V::Global(m, n) => format!("a call of {}.{}", short(m), short(n)),
                _ => "a call".into(),
            },
            V::Build(..) => "a built object".into(),
            V::PersId(_) => "a persistent id".into(),
        }
    }
}

fn short(s: &str) -> String {
    if s.chars().count() > 48 {
        format!("{}...", s.chars().take(48).collect::<String>())
    } else {
        s.to_string()
    }
}

/// A new value, its depth from its children's.
fn node(v: V) -> Result<Rc<Node>, String> {
    let child = |n: &Rc<Node>| n.depth;
    let depth = 1 + match &v {
        V::Tuple(t) | V::List(t) => t.iter().map(child).max().unwrap_or(0),
        V::Dict(d) => d
            .iter()
            .map(|(k, v)| child(k).max(child(v)))
            .max()
            .unwrap_or(0),
        V::Reduce(a, b) | V::Build(a, b) => child(a).max(child(b)),
        V::PersId(a) => child(a),
        _ => 0,
    };
    with_depth(v, depth)
}

/// A container `v` that was of depth `depth` before `added` (the depths of its
/// new children) went in. Computed from the old depth, not over every child:
/// a pass over the list at each APPEND made n appends cost n^2 (a 1 MB pickle
/// ran for minutes).
fn grown(v: V, depth: u32, added: impl IntoIterator<Item = u32>) -> Result<Rc<Node>, String> {
    let depth = added.into_iter().map(|d| d + 1).fold(depth, u32::max);
    with_depth(v, depth)
}

fn with_depth(v: V, depth: u32) -> Result<Rc<Node>, String> {
    if depth > limits::MAX_PICKLE_DEPTH {
        return Err(format!(
            "values nested deeper than {} levels",
            limits::MAX_PICKLE_DEPTH
        ));
    }
    Ok(Rc::new(Node { depth, v }))
}

/// The machine's state.
pub(super) struct Machine<'b> {
    input: &'b [u8],
    pos: usize,
    stack: Vec<Rc<Node>>,
    marks: Vec<usize>,
    memo: HashMap<u32, Rc<Node>>,
    work: usize,
}

impl<'b> Machine<'b> {
    /// Runs `input` to its STOP and returns the value left.
    pub(super) fn run(input: &'b [u8]) -> Result<Rc<Node>, String> {
        let mut m = Machine {
            input,
            pos: 0,
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            work: 0,
        };
        loop {
            let at = m.pos;
            match m.step() {
                Ok(Some(v)) => return Ok(v),
                Ok(None) => {}
                Err(e) => return Err(format!("pickle byte {at}: {e}")),
            }
        }
    }

    fn charge(&mut self, n: usize) -> Result<(), String> {
        self.work = self.work.saturating_add(n);
        if self.work > limits::MAX_PICKLE_WORK {
            return Err(format!(
                "the pickle makes or copies more than {} values (the limit of a state dict)",
                limits::MAX_PICKLE_WORK
            ));
        }
        Ok(())
    }

    fn take(&mut self, n: usize) -> Result<&'b [u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.input.len());
        let Some(end) = end else {
            return Err(format!(
                "needs {n} bytes, {} left (truncated pickle)",
                self.input.len() - self.pos
            ));
        };
        let s = &self.input[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn len_u64(&mut self) -> Result<usize, String> {
        let b = self.take(8)?;
        let n = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
        usize::try_from(n).map_err(|_| format!("length {n} is too large"))
    }

    fn line(&mut self) -> Result<String, String> {
        let rest = &self.input[self.pos..];
        let n = rest
            .iter()
            .take(256)
            .position(|&b| b == b'\n')
            .ok_or("a GLOBAL name without a newline in 256 bytes")?;
        let s = self.take(n + 1)?;
        String::from_utf8(s[..n].to_vec()).map_err(|_| "a GLOBAL name is not UTF-8".to_string())
    }

    fn string(&mut self, n: usize) -> Result<String, String> {
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| "a string is not UTF-8".to_string())
    }

    fn push(&mut self, v: V) -> Result<(), String> {
        self.charge(1)?;
        let n = node(v)?;
        self.stack.push(n);
        Ok(())
    }

    /// Pushes back a container taken out by [`Self::pop_owned`] (of depth
    /// `depth` then) with the children of depths `added` put in.
    fn push_grown(
        &mut self,
        v: V,
        depth: u32,
        added: impl IntoIterator<Item = u32>,
    ) -> Result<(), String> {
        self.charge(1)?;
        let n = grown(v, depth, added)?;
        self.stack.push(n);
        Ok(())
    }

    fn pop(&mut self) -> Result<Rc<Node>, String> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err("stack underflow".into());
        }
        self.stack
            .pop()
            .ok_or_else(|| "stack underflow".to_string())
    }

    fn top(&self) -> Result<&Rc<Node>, String> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err("stack underflow".into());
        }
        self.stack
            .last()
            .ok_or_else(|| "stack underflow".to_string())
    }

    fn pop_mark(&mut self) -> Result<Vec<Rc<Node>>, String> {
        let m = self.marks.pop().ok_or("no MARK to pop to")?;
        Ok(self.stack.split_off(m.min(self.stack.len())))
    }

    /// Takes the top container out for mutation: unshared, or a shallow
    /// copy charged to the work limit; with its depth.
    fn pop_owned(&mut self) -> Result<(V, u32), String> {
        let top = self.pop()?;
        let depth = top.depth;
        match Rc::try_unwrap(top) {
            Ok(n) => Ok((n.v, depth)),
            Err(shared) => {
                let len = match &shared.v {
                    V::List(l) | V::Tuple(l) => l.len(),
                    V::Dict(d) => d.len(),
                    _ => 0,
                };
                self.charge(len)?;
                Ok((shared.v.clone(), depth))
            }
        }
    }

    fn memo_put(&mut self, key: u32) -> Result<(), String> {
        let top = self.top()?.clone();
        self.charge(1)?;
        self.memo.insert(key, top);
        Ok(())
    }

    fn memo_get(&mut self, key: u32) -> Result<(), String> {
        let v = self
            .memo
            .get(&key)
            .cloned()
            .ok_or_else(|| format!("memo entry {key} is not set"))?;
        self.charge(1)?;
        self.stack.push(v);
        Ok(())
    }

    fn step(&mut self) -> Result<Option<Rc<Node>>, String> {
        let op = self.u8()?;
        match op {
            0x80 => {
                let p = self.u8()?;
                if p > 5 {
                    return Err(format!("pickle protocol {p} (at most 5 is read)"));
                }
            }
            0x95 => {
                self.take(8)?; // FRAME: its length only
            }
            b'.' => return self.pop().map(Some),
            b'c' => {
                let module = self.line()?;
                let name = self.line()?;
                self.push(V::Global(module, name))?;
            }
            0x93 => {
                let name = self.pop()?;
                let module = self.pop()?;
                match (&module.v, &name.v) {
                    (V::Str(m), V::Str(n)) => {
                        let g = V::Global(m.clone(), n.clone());
                        self.push(g)?;
                    }
                    _ => return Err("STACK_GLOBAL of non-strings".into()),
                }
            }
            b'q' => {
                let k = self.u8()?;
                self.memo_put(u32::from(k))?;
            }
            b'r' => {
                let k = self.u32()?;
                self.memo_put(k)?;
            }
            0x94 => {
                let k = u32::try_from(self.memo.len()).map_err(|_| "memo too large")?;
                self.memo_put(k)?;
            }
            b'h' => {
                let k = self.u8()?;
                self.memo_get(u32::from(k))?;
            }
            b'j' => {
                let k = self.u32()?;
                self.memo_get(k)?;
            }
            b')' => self.push(V::Tuple(Vec::new()))?,
            b']' => self.push(V::List(Vec::new()))?,
            b'}' => self.push(V::Dict(Vec::new()))?,
            b'N' => self.push(V::None)?,
            0x88 | 0x89 => self.push(V::Bool)?,
            b'(' => {
                self.charge(1)?;
                self.marks.push(self.stack.len());
            }
            b'1' => {
                self.pop_mark()?;
            }
            b'0' => {
                self.pop()?;
            }
            b'2' => {
                let t = self.top()?.clone();
                self.charge(1)?;
                self.stack.push(t);
            }
            b't' => {
                let items = self.pop_mark()?;
                self.push(V::Tuple(items))?;
            }
            b'l' => {
                let items = self.pop_mark()?;
                self.push(V::List(items))?;
            }
            0x85..=0x87 => {
                let n = usize::from(op - 0x84);
                let mut items = Vec::with_capacity(n);
                for _ in 0..n {
                    items.push(self.pop()?);
                }
                items.reverse();
                self.push(V::Tuple(items))?;
            }
            b'd' => {
                let items = self.pop_mark()?;
                let d = pairs(items)?;
                self.push(V::Dict(d))?;
            }
            b'a' => {
                let value = self.pop()?;
                match self.pop_owned()? {
                    (V::List(mut l), depth) => {
                        let added = value.depth;
                        l.push(value);
                        self.push_grown(V::List(l), depth, [added])?;
                    }
                    (other, _) => return Err(format!("APPEND to {}", other.kind())),
                }
            }
            b'e' => {
                let items = self.pop_mark()?;
                match self.pop_owned()? {
                    (V::List(mut l), depth) => {
                        let added = items.iter().map(|n| n.depth).max();
                        l.extend(items);
                        self.push_grown(V::List(l), depth, added)?;
                    }
                    (other, _) => return Err(format!("APPENDS to {}", other.kind())),
                }
            }
            b's' | b'u' => {
                let items = if op == b's' {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    vec![k, v]
                } else {
                    self.pop_mark()?
                };
                let new = pairs(items)?;
                match self.pop_owned()? {
                    (V::Dict(mut d), depth) => {
                        let added = new.iter().map(|(k, v)| k.depth.max(v.depth)).max();
                        d.extend(new);
                        self.push_grown(V::Dict(d), depth, added)?;
                    }
                    (other, _) => return Err(format!("SETITEM on {}", other.kind())),
                }
            }
            b'X' => {
                let n = self.u32()? as usize;
                let s = self.string(n)?;
                self.push(V::Str(s))?;
            }
            0x8c => {
                let n = usize::from(self.u8()?);
                let s = self.string(n)?;
                self.push(V::Str(s))?;
            }
            0x8d => {
                let n = self.len_u64()?;
                let s = self.string(n)?;
                self.push(V::Str(s))?;
            }
            b'B' => {
                let n = self.u32()? as usize;
                self.take(n)?;
                self.push(V::Bytes)?;
            }
            b'C' => {
                let n = usize::from(self.u8()?);
                self.take(n)?;
                self.push(V::Bytes)?;
            }
            b'K' => {
                let v = self.u8()?;
                self.push(V::Int(i64::from(v)))?;
            }
            b'M' => {
                let b = self.take(2)?;
                let v = u16::from_le_bytes([b[0], b[1]]);
                self.push(V::Int(i64::from(v)))?;
            }
            b'J' => {
                let v = self.u32()? as i32;
                self.push(V::Int(i64::from(v)))?;
            }
            0x8a => {
                let n = usize::from(self.u8()?);
                if n > 8 {
                    return Err(format!("LONG1 of {n} bytes (at most 8 are read)"));
                }
                let b = self.take(n)?;
                let mut x = [0u8; 8];
                x[..n].copy_from_slice(b);
                if n > 0 && b[n - 1] & 0x80 != 0 {
                    x[n..].fill(0xff); // sign-extend
                }
                self.push(V::Int(i64::from_le_bytes(x)))?;
            }
            b'G' => {
                self.take(8)?;
                self.push(V::Float)?;
            }
            b'Q' => {
                let id = self.pop()?;
                self.push(V::PersId(id))?;
            }
            b'R' | 0x81 => {
                let args = self.pop()?;
                let f = self.pop()?;
                let ordered_dict = matches!(&f.v, V::Global(m, n)
                    if m == "collections" && n == "OrderedDict");
                if ordered_dict {
                    self.push(V::Dict(Vec::new()))?;
                } else {
                    self.push(V::Reduce(f, args))?;
                }
            }
            b'b' => {
                let state = self.pop()?;
                let obj = self.pop()?;
                if matches!(obj.v, V::Dict(_)) {
                    // A dict's state is its attributes (`_metadata`), not items.
                    self.charge(1)?;
                    self.stack.push(obj);
                } else {
                    self.push(V::Build(obj, state))?;
                }
            }
            other => {
                return Err(format!(
                    "opcode {other:#04x} is not one a torch.save state dict uses"
                ))
            }
        }
        Ok(None)
    }
}

/// Dict items: `(key, value)` pairs.
type Pairs = Vec<(Rc<Node>, Rc<Node>)>;

fn pairs(mut items: Vec<Rc<Node>>) -> Result<Pairs, String> {
    if !items.len().is_multiple_of(2) {
        return Err("a dict of an odd number of keys and values".into());
    }
    let mut out = Vec::with_capacity(items.len() / 2);
    let mut it = items.drain(..);
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

/// A tensor of the state dict: where its values are.
pub(super) struct TensorRef {
    pub(super) name: String,
    pub(super) ty: FloatType,
    pub(super) key: String,
    pub(super) storage_numel: usize,
    pub(super) offset: usize,
    pub(super) shape: Vec<usize>,
    pub(super) stride: Vec<usize>,
}

/// The tensors of a state dict (`torch.save(net.state_dict(), path)`).
pub(super) fn state_dict(root: &Node) -> Result<Vec<TensorRef>, String> {
    let root = match &root.v {
        // A TorchScript module's attributes.
        V::Build(obj, state) => match &obj.v {
            V::Reduce(f, _) if matches!(&f.v, V::Global(m, n) if m == "__torch__" && n == "Module") => {
                state.as_ref()
            }
            _ => root,
        },
        _ => root,
    };
    let V::Dict(items) = &root.v else {
        return Err(format!(
            "holds {}, not a state dict (torch.save(net.state_dict(), path))",
            root.v.kind()
        ));
    };
    let mut out = Vec::with_capacity(items.len());
    for (i, (k, v)) in items.iter().enumerate() {
        let V::Str(name) = &k.v else {
            return Err(format!(
                "state-dict key #{i} is {}, not a string",
                k.v.kind()
            ));
        };
        out.push(tensor(name, v).map_err(|e| format!("tensor `{name}`: {e}"))?);
    }
    Ok(out)
}

fn global(n: &Node) -> Option<(&str, &str)> {
    match &n.v {
        V::Global(m, c) => Some((m, c)),
        _ => None,
    }
}

fn tuple(n: &Node, what: &str) -> Result<Vec<Rc<Node>>, String> {
    match &n.v {
        V::Tuple(t) => Ok(t.clone()),
        other => Err(format!("{what} is {}, expected a tuple", other.kind())),
    }
}

fn uint(n: &Node, what: &str) -> Result<usize, String> {
    match &n.v {
        V::Int(i) => usize::try_from(*i).map_err(|_| format!("{what} is {i}, expected >= 0")),
        other => Err(format!("{what} is {}, expected an integer", other.kind())),
    }
}

fn ints(n: &Node, what: &str) -> Result<Vec<usize>, String> {
    let t = tuple(n, what)?;
    if t.len() > limits::MAX_RANK {
        return Err(format!(
            "{what} has {} dimensions (at most {} are read)",
            t.len(),
            limits::MAX_RANK
        ));
    }
    t.iter().map(|d| uint(d, what)).collect()
}

fn tensor(name: &str, v: &Node) -> Result<TensorRef, String> {
    let V::Reduce(f, args) = &v.v else {
        return Err(format!("is {}, not a tensor", v.v.kind()));
    };
    match global(f) {
        Some(("torch._utils", "_rebuild_tensor_v2")) => rebuild(name, args),
        Some(("torch._utils", "_rebuild_parameter")) => {
            let a = tuple(args, "the arguments of _rebuild_parameter")?;
            let inner = a.first().ok_or("_rebuild_parameter without arguments")?;
            match &inner.v {
                V::Reduce(g, args) if global(g) == Some(("torch._utils", "_rebuild_tensor_v2")) => {
                    rebuild(name, args)
                }
                other => Err(format!("a parameter of {}, not of a tensor", other.kind())),
            }
        }
        Some(("torch._tensor", "_rebuild_from_type_v2")) => {
            let a = tuple(args, "the arguments of _rebuild_from_type_v2")?;
            match (a.first(), a.get(2)) {
                (Some(g), Some(args))
                    if global(g) == Some(("torch._utils", "_rebuild_tensor_v2")) =>
                {
                    rebuild(name, args)
                }
                _ => Err("a _rebuild_from_type_v2 of something other than a tensor".into()),
            }
        }
        _ => Err(format!("is {}, not a tensor", v.v.kind())),
    }
}

/// `_rebuild_tensor_v2(storage, storage_offset, size, stride, ...)`, the
/// storage being the persistent id `('storage', torch.XStorage, key, location, numel)`.
fn rebuild(name: &str, args: &Node) -> Result<TensorRef, String> {
    let a = tuple(args, "the arguments of _rebuild_tensor_v2")?;
    if a.len() < 4 {
        return Err(format!(
            "_rebuild_tensor_v2 with {} arguments, expected at least 4",
            a.len()
        ));
    }
    let V::PersId(id) = &a[0].v else {
        return Err(format!(
            "its storage is {}, expected a persistent id",
            a[0].v.kind()
        ));
    };
    let s = tuple(id, "its storage id")?;
    if s.len() != 5 {
        return Err(format!("its storage id has {} fields, expected 5", s.len()));
    }
    let (module, class) =
        global(&s[1]).ok_or_else(|| format!("its storage type is {}", s[1].v.kind()))?;
    let ty = match (module, class) {
        ("torch", "FloatStorage") => FloatType::F32,
        ("torch", "DoubleStorage") => FloatType::F64,
        ("torch", "HalfStorage") => FloatType::F16,
        ("torch", "BFloat16Storage") => FloatType::Bf16,
        _ => {
            let dtype = match class {
                "ByteStorage" => "uint8",
                "CharStorage" => "int8",
                "ShortStorage" => "int16",
                "IntStorage" => "int32",
                "LongStorage" => "int64",
                "BoolStorage" => "bool",
                "ComplexFloatStorage" => "complex64",
                "ComplexDoubleStorage" => "complex128",
                c if c.starts_with("Float8") => "float8",
                c if c.starts_with("QInt") || c.starts_with("QUInt") => "quantized",
                _ => "unknown",
            };
            return Err(format!(
                "has dtype {dtype} (storage {}.{}): only float tensors (float32, float64, float16, bfloat16) are imported",
                short(module),
                short(class)
            ));
        }
    };
    let V::Str(key) = &s[2].v else {
        return Err(format!("its storage key is {}", s[2].v.kind()));
    };
    if key.is_empty()
        || key.len() > 64
        || !key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
    {
        return Err(format!(
            "its storage key {:?} is not a name torch.save writes",
            short(key)
        ));
    }
    Ok(TensorRef {
        name: name.to_string(),
        ty,
        key: key.clone(),
        storage_numel: uint(&s[4], "its storage size")?,
        offset: uint(&a[1], "its storage offset")?,
        shape: ints(&a[2], "its shape")?,
        stride: {
            let st = ints(&a[3], "its stride")?;
            let rank = tuple(&a[2], "its shape")?.len();
            if st.len() != rank {
                return Err(format!(
                    "its stride has {} dimensions, its shape {rank}",
                    st.len()
                ));
            }
            st
        },
    })
}
