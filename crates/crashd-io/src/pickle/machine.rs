//! The pickle machine: runs the opcodes of protocols 2-5 into a heap of objects that refer to each other by id, as
//! Python's references do. It knows only numpy's array / dtype / scalar, `_codecs.encode`, `OrderedDict` and
//! `bytes` as globals and refuses any other, so no input can make it run foreign code.

use std::path::Path;

use crate::IoError;
use crate::npy::{NpyDtype, decode_f64};

pub(super) type Id = usize;

/// Heap objects during decoding: containers refer to other objects by id, as Python references do, so that a
/// memoized container filled (or `BUILD`-updated) later is seen filled by every later `GET`.
#[derive(Debug, Clone)]
pub(super) enum Obj {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    Dict(Vec<(Id, Id)>),
    Global(Global),
    Dtype { code: String, big_endian: bool },
    Array { dtype: Option<Id>, shape: Vec<usize>, state: Option<Id> },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Global {
    Reconstruct,
    NdArray,
    Dtype,
    Scalar,
    Encode,
    OrderedDict,
    /// `bytes()`: protocol 2 writes an empty `bytes` (e.g. the data of an empty array) this way.
    EmptyBytes,
}

fn global(module: &str, name: &str) -> Option<Global> {
    Some(match (module, name) {
        ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => Global::Reconstruct,
        ("numpy", "ndarray") => Global::NdArray,
        ("numpy", "dtype") => Global::Dtype,
        ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => Global::Scalar,
        ("_codecs", "encode") => Global::Encode,
        ("collections", "OrderedDict") => Global::OrderedDict,
        ("__builtin__" | "builtins", "bytes") => Global::EmptyBytes,
        _ => return None,
    })
}

/// The pickle virtual machine: runs the opcodes into a heap of [`Obj`] and returns the root's id.
pub(super) struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    /// The file, for errors.
    pub(super) path: &'a Path,
    /// Every object made, by id.
    pub(super) heap: Vec<Obj>,
    stack: Vec<Id>,
    marks: Vec<usize>,
    memo: std::collections::HashMap<u32, Id>,
    op_pos: usize,
}

impl<'a> Machine<'a> {
    /// A machine at the start of `data`.
    pub(super) fn new(data: &'a [u8], path: &'a Path) -> Self {
        Self {
            data,
            pos: 0,
            path,
            heap: Vec::new(),
            stack: Vec::new(),
            marks: Vec::new(),
            memo: std::collections::HashMap::new(),
            op_pos: 0,
        }
    }

    fn err(&self, msg: impl Into<String>) -> IoError {
        IoError::binary(self.path, self.op_pos as u64, format!("pickle: {}", msg.into()))
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], IoError> {
        if n > self.data.len() - self.pos {
            return Err(self.err(format!("needs {n} bytes, {} left", self.data.len() - self.pos)));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, IoError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, IoError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, IoError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64_len(&mut self) -> Result<usize, IoError> {
        let b = self.take(8)?;
        let n = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
        usize::try_from(n).map_err(|_| self.err("length does not fit in memory"))
    }
    fn line(&mut self) -> Result<&'a str, IoError> {
        let rest = &self.data[self.pos..];
        let Some(n) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.err("unterminated text argument"));
        };
        self.pos += n + 1;
        std::str::from_utf8(&rest[..n]).map_err(|_| self.err("text argument is not UTF-8"))
    }
    fn alloc(&mut self, o: Obj) -> Id {
        self.heap.push(o);
        self.heap.len() - 1
    }
    fn push(&mut self, o: Obj) {
        let id = self.alloc(o);
        self.stack.push(id);
    }
    fn pop(&mut self) -> Result<Id, IoError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow"));
        }
        self.stack.pop().ok_or_else(|| self.err("stack underflow"))
    }
    fn top(&self) -> Result<Id, IoError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("empty stack"));
        }
        self.stack.last().copied().ok_or_else(|| self.err("empty stack"))
    }
    fn pop_mark(&mut self) -> Result<Vec<Id>, IoError> {
        let Some(m) = self.marks.pop() else { return Err(self.err("no MARK on the stack")) };
        Ok(self.stack.split_off(m))
    }
    fn str_of(&self, id: Id) -> Option<&str> {
        match &self.heap[id] {
            Obj::Str(s) => Some(s),
            _ => None,
        }
    }
    fn memo_put(&mut self, key: u32) -> Result<(), IoError> {
        let id = self.top()?;
        self.memo.insert(key, id);
        Ok(())
    }
    fn memo_get(&mut self, key: u32) -> Result<(), IoError> {
        let Some(&id) = self.memo.get(&key) else { return Err(self.err(format!("memo key {key} not set"))) };
        self.stack.push(id);
        Ok(())
    }
    fn utf8(&mut self, n: usize) -> Result<(), IoError> {
        let b = self.take(n)?;
        let s = std::str::from_utf8(b).map_err(|_| self.err("string is not UTF-8"))?.to_string();
        self.push(Obj::Str(s));
        Ok(())
    }
    fn bytes(&mut self, n: usize) -> Result<(), IoError> {
        let b = self.take(n)?.to_vec();
        self.push(Obj::Bytes(b));
        Ok(())
    }
    fn long(&mut self, n: usize) -> Result<(), IoError> {
        let b = self.take(n)?;
        if n > 8 {
            return Err(self.err(format!("integer of {n} bytes exceeds 64 bits")));
        }
        let mut v = if b.last().is_some_and(|&x| x & 0x80 != 0) { [0xffu8; 8] } else { [0u8; 8] };
        v[..n].copy_from_slice(b);
        self.push(Obj::Int(i64::from_le_bytes(v)));
        Ok(())
    }

    pub(super) fn run(&mut self) -> Result<Id, IoError> {
        loop {
            self.op_pos = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let v = self.u8()?;
                    if v > 5 {
                        return Err(self.err(format!("unsupported protocol {v}")));
                    }
                }
                0x95 => {
                    self.take(8)?;
                } // FRAME: framing is only a hint
                b'.' => return self.pop(),
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let t = self.top()?;
                    self.stack.push(t);
                }
                b'N' => self.push(Obj::None),
                0x88 => self.push(Obj::Bool(true)),
                0x89 => self.push(Obj::Bool(false)),
                b'J' => {
                    let b = self.take(4)?;
                    self.push(Obj::Int(i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Obj::Int(i64::from(v)));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Obj::Int(i64::from(v)));
                }
                0x8a => {
                    let n = usize::from(self.u8()?);
                    self.long(n)?;
                }
                0x8b => {
                    let n = self.u32()? as usize;
                    self.long(n)?;
                }
                b'I' => {
                    let t = self.line()?;
                    let o = match t {
                        "00" => Obj::Bool(false),
                        "01" => Obj::Bool(true),
                        _ => Obj::Int(t.trim().parse().map_err(|_| self.err(format!("bad INT {t:?}")))?),
                    };
                    self.push(o);
                }
                b'L' => {
                    let t = self.line()?;
                    let v = t.trim().trim_end_matches('L').parse().map_err(|_| self.err(format!("bad LONG {t:?}")))?;
                    self.push(Obj::Int(v));
                }
                b'G' => {
                    let b = self.take(8)?;
                    let v = f64::from_be_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
                    self.push(Obj::Float(v));
                }
                b'F' => {
                    let t = self.line()?;
                    let v = t.trim().parse().map_err(|_| self.err(format!("bad FLOAT {t:?}")))?;
                    self.push(Obj::Float(v));
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    self.utf8(n)?;
                }
                0x8c => {
                    let n = usize::from(self.u8()?);
                    self.utf8(n)?;
                }
                0x8d => {
                    let n = self.u64_len()?;
                    self.utf8(n)?;
                }
                b'B' | b'T' => {
                    let n = self.u32()? as usize;
                    self.bytes(n)?;
                }
                b'C' | b'U' => {
                    let n = usize::from(self.u8()?);
                    self.bytes(n)?;
                }
                0x8e | 0x96 => {
                    let n = self.u64_len()?;
                    self.bytes(n)?;
                }
                b']' => self.push(Obj::List(Vec::new())),
                b'}' => self.push(Obj::Dict(Vec::new())),
                b')' => self.push(Obj::Tuple(Vec::new())),
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::List(items));
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::Tuple(items));
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let pairs = self.pairs(&items)?;
                    self.push(Obj::Dict(pairs));
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Obj::Tuple(items));
                }
                b'a' => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    self.append(l, vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    let l = self.top()?;
                    self.append(l, items)?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.top()?;
                    self.set_items(d, vec![(k, v)])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let pairs = self.pairs(&items)?;
                    let d = self.top()?;
                    self.set_items(d, pairs)?;
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    self.push_global(&module, &name)?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Some(m), Some(n)) =
                        (self.str_of(module).map(str::to_string), self.str_of(name).map(str::to_string))
                    else {
                        return Err(self.err("STACK_GLOBAL needs two strings"));
                    };
                    self.push_global(&m, &n)?;
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let out = self.reduce(f, args)?;
                    self.stack.push(out);
                }
                0x81 => {
                    // NEWOBJ cls args: only OrderedDict() reaches here in practice.
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let out = self.reduce(cls, args)?;
                    self.stack.push(out);
                }
                b'b' => {
                    let state = self.pop()?;
                    let obj = self.top()?;
                    self.build(obj, state)?;
                }
                b'q' => {
                    let k = u32::from(self.u8()?);
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.u32()?;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = u32::try_from(self.memo.len()).map_err(|_| self.err("memo full"))?;
                    self.memo_put(k)?;
                }
                b'p' => {
                    let t = self.line()?;
                    let k = t.trim().parse().map_err(|_| self.err(format!("bad PUT {t:?}")))?;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = u32::from(self.u8()?);
                    self.memo_get(k)?;
                }
                b'j' => {
                    let k = self.u32()?;
                    self.memo_get(k)?;
                }
                b'g' => {
                    let t = self.line()?;
                    let k = t.trim().parse().map_err(|_| self.err(format!("bad GET {t:?}")))?;
                    self.memo_get(k)?;
                }
                other => return Err(self.err(format!("unsupported opcode 0x{other:02x}"))),
            }
        }
    }

    fn pairs(&self, items: &[Id]) -> Result<Vec<(Id, Id)>, IoError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.err("odd number of items for a dict"));
        }
        Ok(items.chunks_exact(2).map(|c| (c[0], c[1])).collect())
    }

    fn append(&mut self, list: Id, items: Vec<Id>) -> Result<(), IoError> {
        match &mut self.heap[list] {
            Obj::List(v) => {
                v.extend(items);
                Ok(())
            }
            _ => Err(self.err("APPEND to a non-list")),
        }
    }

    fn set_items(&mut self, dict: Id, pairs: Vec<(Id, Id)>) -> Result<(), IoError> {
        // Duplicate keys are resolved when the value is built (linear time), not here.
        match &mut self.heap[dict] {
            Obj::Dict(items) => {
                items.extend(pairs);
                Ok(())
            }
            _ => Err(self.err("SETITEM on a non-dict")),
        }
    }

    /// A hashable form of a str / int / bool key (Python's `1 == True` is ignored: keys of dataset dicts are str).
    pub(super) fn scalar_key(&self, id: Id) -> Option<String> {
        match &self.heap[id] {
            Obj::Str(s) => Some(format!("s{s}")),
            Obj::Int(i) => Some(format!("i{i}")),
            _ => None,
        }
    }

    fn push_global(&mut self, module: &str, name: &str) -> Result<(), IoError> {
        let Some(g) = global(module, name) else {
            return Err(
                self.err(format!("unsupported global {module}.{name} (only numpy arrays, scalars and plain values)"))
            );
        };
        self.push(Obj::Global(g));
        Ok(())
    }

    fn tuple(&self, id: Id) -> Result<Vec<Id>, IoError> {
        match &self.heap[id] {
            Obj::Tuple(v) => Ok(v.clone()),
            _ => Err(self.err("expected a tuple of arguments")),
        }
    }

    fn reduce(&mut self, f: Id, args: Id) -> Result<Id, IoError> {
        let Obj::Global(g) = self.heap[f] else { return Err(self.err("REDUCE on a non-callable")) };
        let a = self.tuple(args)?;
        match g {
            Global::Reconstruct => {
                // _reconstruct(ndarray, (0,), b'b'): an empty array filled by BUILD.
                if !matches!(a.first().map(|&i| &self.heap[i]), Some(Obj::Global(Global::NdArray))) {
                    return Err(self.err("_reconstruct of something other than numpy.ndarray"));
                }
                Ok(self.alloc(Obj::Array { dtype: None, shape: Vec::new(), state: None }))
            }
            Global::Dtype => {
                let Some(code) = a.first().and_then(|&i| self.str_of(i)).map(str::to_string) else {
                    return Err(self.err("numpy.dtype needs a type string"));
                };
                let (big, code) = match code.as_bytes().first() {
                    Some(b'>') => (true, code[1..].to_string()),
                    Some(b'<' | b'|' | b'=') => (false, code[1..].to_string()),
                    _ => (false, code),
                };
                Ok(self.alloc(Obj::Dtype { code, big_endian: big }))
            }
            Global::Scalar => {
                let (Some(&dt), Some(&raw)) = (a.first(), a.get(1)) else {
                    return Err(self.err("numpy scalar needs (dtype, bytes)"));
                };
                let Obj::Dtype { code, big_endian } = &self.heap[dt] else {
                    return Err(self.err("numpy scalar without a dtype"));
                };
                let Obj::Bytes(b) = &self.heap[raw] else { return Err(self.err("numpy scalar without bytes")) };
                let v = decode_scalar(code, *big_endian, b).ok_or_else(|| {
                    self.err(format!("numpy scalar of dtype {code} with {} bytes is not supported", b.len()))
                })?;
                Ok(self.alloc(v))
            }
            Global::Encode => {
                let Some(s) = a.first().and_then(|&i| self.str_of(i)) else {
                    return Err(self.err("_codecs.encode needs a str"));
                };
                let enc = a.get(1).and_then(|&i| self.str_of(i)).unwrap_or("utf-8");
                let bytes = match enc {
                    "latin1" | "latin-1" | "iso-8859-1" => {
                        s.chars().map(|c| u8::try_from(u32::from(c)).ok()).collect::<Option<Vec<u8>>>()
                    }
                    "utf-8" | "utf8" => Some(s.as_bytes().to_vec()),
                    _ => None,
                };
                let Some(bytes) = bytes else {
                    return Err(self.err(format!("_codecs.encode with {enc:?} cannot encode the string")));
                };
                Ok(self.alloc(Obj::Bytes(bytes)))
            }
            Global::OrderedDict => {
                if !a.is_empty() {
                    return Err(self.err("OrderedDict with arguments is not supported"));
                }
                Ok(self.alloc(Obj::Dict(Vec::new())))
            }
            Global::EmptyBytes => {
                if !a.is_empty() {
                    return Err(self.err("bytes(...) with arguments is not supported"));
                }
                Ok(self.alloc(Obj::Bytes(Vec::new())))
            }
            Global::NdArray => Err(self.err("calling numpy.ndarray directly is not supported")),
        }
    }

    fn build(&mut self, obj: Id, state: Id) -> Result<(), IoError> {
        match self.heap[obj] {
            Obj::Dtype { .. } => {
                // (version, byteorder, subarray, names, fields, elsize, alignment, flags)
                let st = self.tuple(state)?;
                let order = st.get(1).and_then(|&i| self.str_of(i)).map(str::to_string);
                if let Obj::Dtype { big_endian, .. } = &mut self.heap[obj] {
                    *big_endian = order.as_deref() == Some(">");
                }
                Ok(())
            }
            Obj::Array { .. } => {
                // (version, shape, dtype, is_fortran, raw data or list)
                let st = self.tuple(state)?;
                let (Some(&shape_id), Some(&dtype_id), Some(&fortran_id), Some(&raw)) =
                    (st.get(1), st.get(2), st.get(3), st.get(4))
                else {
                    return Err(self.err("ndarray state is not (version, shape, dtype, fortran, data)"));
                };
                let mut shape = Vec::new();
                for d in self.tuple(shape_id)? {
                    match self.heap[d] {
                        Obj::Int(n) if n >= 0 => shape.push(usize::try_from(n).unwrap_or(usize::MAX)),
                        _ => return Err(self.err("ndarray shape holds a non-dimension")),
                    }
                }
                if !matches!(self.heap[dtype_id], Obj::Dtype { .. }) {
                    return Err(self.err("ndarray state without a dtype"));
                }
                if matches!(self.heap[fortran_id], Obj::Bool(true)) && shape.len() > 1 {
                    return Err(self.err("Fortran-ordered arrays are not supported"));
                }
                if let Obj::Array { dtype, shape: s, state: data } = &mut self.heap[obj] {
                    *dtype = Some(dtype_id);
                    *s = shape;
                    *data = Some(raw);
                }
                Ok(())
            }
            Obj::Dict(_) => {
                // obj.__dict__.update(state) for a dict subclass: treat as setitems.
                let pairs = match &self.heap[state] {
                    Obj::Dict(p) => p.clone(),
                    _ => return Err(self.err("BUILD with a non-dict state")),
                };
                self.set_items(obj, pairs)
            }
            _ => Err(self.err("BUILD on an object that is not a numpy array or dtype")),
        }
    }
}

/// Decodes one fixed-width string cell (`unit` 4: UCS-4 `U`, 1: latin-1 `S`), stopping at the first NUL.
pub(super) fn fixed_string(cell: &[u8], unit: usize, big: bool) -> Option<String> {
    let mut s = String::new();
    for ch in cell.chunks_exact(unit) {
        let c = if unit == 4 {
            let a = [ch[0], ch[1], ch[2], ch[3]];
            if big { u32::from_be_bytes(a) } else { u32::from_le_bytes(a) }
        } else {
            u32::from(ch[0])
        };
        if c == 0 {
            break;
        }
        s.push(char::from_u32(c)?);
    }
    Some(s)
}

fn decode_scalar(code: &str, big: bool, b: &[u8]) -> Option<Obj> {
    if code.starts_with('U') && b.len().is_multiple_of(4) {
        return fixed_string(b, 4, big).map(Obj::Str);
    }
    if code.starts_with('S') {
        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        return Some(Obj::Bytes(b[..end].to_vec()));
    }
    let dt = NpyDtype::from_code(code)?;
    let v = decode_f64(b, dt, big);
    if v.len() != 1 {
        return None;
    }
    Some(match dt {
        NpyDtype::Bool => Obj::Bool(v[0] != 0.0),
        NpyDtype::F32 | NpyDtype::F64 => Obj::Float(v[0]),
        NpyDtype::Int(_) | NpyDtype::UInt(_) => {
            // exact for 8-byte integers too (decode_f64 would round above 2^53)
            let mut x = [0u8; 8];
            x[..b.len()].copy_from_slice(b);
            if big {
                x[..b.len()].reverse();
            }
            let n = b.len();
            let raw = u64::from_le_bytes(x);
            match dt {
                NpyDtype::Int(_) => {
                    let shift = 64 - 8 * n as u32;
                    Obj::Int(((raw << shift) as i64) >> shift)
                }
                _ => Obj::Int(i64::try_from(raw).ok()?),
            }
        }
    })
}
