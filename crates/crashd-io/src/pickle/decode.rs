//! The bounded decoder: the machine's object graph expanded into a [`Value`] under [`PickleLimits`] (nodes and
//! depth bounded by the input length, shared references counted each time), so that no input file makes the
//! decoder panic or allocate without bound.

use std::path::Path;

use super::machine::{Id, Machine, Obj, fixed_string};
use super::value::{ArrayData, NdArray, Value};
use crate::IoError;
use crate::npy::{NpyDtype, decode_f64};

/// Limits on decoding.
#[derive(Debug, Clone, Copy)]
pub struct PickleLimits {
    /// Largest number of value nodes the result may have (shared references are expanded; array elements and every
    /// 8 bytes of string data count as one node each).
    pub max_nodes: usize,
    /// Deepest nesting of the result.
    pub max_depth: usize,
}

impl PickleLimits {
    /// Defaults for an input of `len` bytes: up to 64 nodes per input byte plus 2^20, depth 200 (a node is one value,
    /// one array element, or 8 bytes of string data).
    #[must_use]
    pub fn for_len(len: usize) -> Self {
        Self { max_nodes: len.saturating_mul(64).saturating_add(1 << 20), max_depth: 200 }
    }
}

struct Builder<'a> {
    m: &'a Machine<'a>,
    nodes: usize,
    limits: PickleLimits,
}

impl Builder<'_> {
    fn err(&self, msg: impl Into<String>) -> IoError {
        IoError::structure(self.m.path, format!("pickle: {}", msg.into()))
    }
    fn value(&mut self, id: Id, depth: usize) -> Result<Value, IoError> {
        // One unit per node plus one per 8 bytes of string data, charged before the copy: a string shared by many
        // references (a "billion laughs" pickle) exhausts the budget instead of memory.
        self.nodes += 1 + match &self.m.heap[id] {
            Obj::Str(s) => s.len() / 8,
            Obj::Bytes(b) => b.len() / 8,
            _ => 0,
        };
        if self.nodes > self.limits.max_nodes {
            return Err(self.err(format!("more than {} values (shared references expanded)", self.limits.max_nodes)));
        }
        if depth > self.limits.max_depth {
            return Err(self.err(format!("nesting deeper than {} (or a cycle)", self.limits.max_depth)));
        }
        Ok(match &self.m.heap[id] {
            Obj::None => Value::None,
            Obj::Bool(b) => Value::Bool(*b),
            Obj::Int(i) => Value::Int(*i),
            Obj::Float(f) => Value::Float(*f),
            Obj::Str(s) => Value::Str(s.clone()),
            Obj::Bytes(b) => Value::Bytes(b.clone()),
            Obj::List(v) => Value::List(v.iter().map(|&i| self.value(i, depth + 1)).collect::<Result<_, _>>()?),
            Obj::Tuple(v) => Value::Tuple(v.iter().map(|&i| self.value(i, depth + 1)).collect::<Result<_, _>>()?),
            Obj::Dict(v) => {
                // A later duplicate key replaces the value but keeps the first position, as in Python.
                let mut pos: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
                let mut kept: Vec<(Id, Id)> = Vec::with_capacity(v.len());
                for &(k, x) in v {
                    match self.m.scalar_key(k) {
                        Some(key) => match pos.get(&key) {
                            Some(&i) => kept[i].1 = x,
                            None => {
                                pos.insert(key, kept.len());
                                kept.push((k, x));
                            }
                        },
                        None => kept.push((k, x)),
                    }
                }
                Value::Dict(
                    kept.iter()
                        .map(|&(k, x)| Ok((self.value(k, depth + 1)?, self.value(x, depth + 1)?)))
                        .collect::<Result<_, IoError>>()?,
                )
            }
            Obj::Global(_) => return Err(self.err("a bare global (numpy type or function) is not a value")),
            Obj::Dtype { .. } => return Err(self.err("a bare numpy dtype is not a value")),
            Obj::Array { dtype, shape, state } => self.array(*dtype, shape, *state, depth)?,
        })
    }

    fn array(&mut self, dtype: Option<Id>, shape: &[usize], state: Option<Id>, depth: usize) -> Result<Value, IoError> {
        let (Some(dt), Some(raw)) = (dtype, state) else {
            return Err(self.err("numpy array never received its state (BUILD)"));
        };
        let Obj::Dtype { code, big_endian } = &self.m.heap[dt] else { return Err(self.err("array dtype")) };
        let count =
            shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or_else(|| self.err("array too large"))?;
        self.nodes = self.nodes.saturating_add(count);
        if self.nodes > self.limits.max_nodes {
            return Err(self.err(format!("more than {} values (shared references expanded)", self.limits.max_nodes)));
        }
        let data = match &self.m.heap[raw] {
            // numpy writes the object dtype as `O8` (its pointer size) in the pickle
            Obj::List(items) if code.starts_with('O') => {
                if items.len() != count {
                    return Err(self.err(format!("object array of shape {shape:?} holds {} items", items.len())));
                }
                ArrayData::Object(items.iter().map(|&i| self.value(i, depth + 1)).collect::<Result<_, _>>()?)
            }
            Obj::Bytes(b) => {
                if let Some(dt) = NpyDtype::from_code(code) {
                    let need = count.checked_mul(b.len().checked_div(count.max(1)).unwrap_or(0));
                    let size = match dt {
                        NpyDtype::F32 => 4,
                        NpyDtype::F64 => 8,
                        NpyDtype::Int(n) | NpyDtype::UInt(n) => n,
                        NpyDtype::Bool => 1,
                    };
                    if count.checked_mul(size) != Some(b.len()) || need.is_none() {
                        return Err(self.err(format!(
                            "array of shape {shape:?} and dtype {code} needs {} bytes, has {}",
                            count.saturating_mul(size),
                            b.len()
                        )));
                    }
                    ArrayData::Num(decode_f64(b, dt, *big_endian))
                } else if let Some(n) = code.strip_prefix('U').and_then(|n| n.parse::<usize>().ok()) {
                    ArrayData::Str(self.fixed_strings(b, count, n, 4, *big_endian, shape, code)?)
                } else if let Some(n) = code.strip_prefix('S').and_then(|n| n.parse::<usize>().ok()) {
                    ArrayData::Str(self.fixed_strings(b, count, n, 1, false, shape, code)?)
                } else {
                    return Err(self.err(format!("unsupported array dtype {code:?}")));
                }
            }
            _ => return Err(self.err(format!("array of dtype {code} without raw bytes"))),
        };
        Ok(Value::Array(NdArray { dtype: code.clone(), shape: shape.to_vec(), data }))
    }

    #[allow(clippy::too_many_arguments)]
    fn fixed_strings(
        &self,
        b: &[u8],
        count: usize,
        chars: usize,
        unit: usize,
        big: bool,
        shape: &[usize],
        code: &str,
    ) -> Result<Vec<String>, IoError> {
        let width = chars.checked_mul(unit).ok_or_else(|| self.err("string width overflow"))?;
        if count.checked_mul(width) != Some(b.len()) {
            return Err(self.err(format!("array of shape {shape:?} and dtype {code} has {} bytes", b.len())));
        }
        if width == 0 {
            return Ok(vec![String::new(); count]);
        }
        let mut out = Vec::with_capacity(count);
        for cell in b.chunks_exact(width) {
            out.push(fixed_string(cell, unit, big).ok_or_else(|| self.err("invalid code point in a string array"))?);
        }
        Ok(out)
    }
}

/// Decodes a pickle held in memory (`path` names it in errors) with [`PickleLimits::for_len`].
///
/// # Errors
/// [`IoError::Binary`] with the byte offset of the opcode that failed (truncation, bad opcode, unsupported global,
/// stack misuse); [`IoError::Structure`] when the decoded graph exceeds the limits or holds something that is not a
/// value (a bare dtype...).
pub fn parse_pickle(bytes: &[u8], path: &Path) -> Result<Value, IoError> {
    parse_pickle_with(bytes, path, PickleLimits::for_len(bytes.len()))
}

/// [`parse_pickle`] with explicit limits.
///
/// # Errors
/// As [`parse_pickle`].
pub fn parse_pickle_with(bytes: &[u8], path: &Path, limits: PickleLimits) -> Result<Value, IoError> {
    let mut m = Machine::new(bytes, path);
    let root = m.run()?;
    let mut b = Builder { m: &m, nodes: 0, limits };
    b.value(root, 0)
}

/// Reads and decodes a pickle file.
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`], else as [`parse_pickle`].
pub fn read_pickle(path: &Path) -> Result<Value, IoError> {
    parse_pickle(&crate::error::read_bytes(path)?, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duplicate_keys_keep_first_position_last_value() {
        // {'a': 1, 'b': 2, 'a': 3} built with SETITEMS, as Python resolves it: {'a': 3, 'b': 2}
        let b = b"\x80\x02}(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00bK\x02X\x01\x00\x00\x00aK\x03u.";
        let v = parse_pickle(b, Path::new("d")).unwrap();
        assert_eq!(
            v,
            Value::Dict(vec![(Value::Str("a".into()), Value::Int(3)), (Value::Str("b".into()), Value::Int(2))])
        );
    }

    #[test]
    fn memo_sees_later_mutation() {
        // EMPTY_LIST MEMOIZE ... the memoized list is filled after being memoized, then fetched again:
        // [ [1], [1] ] as Python would build it: l = []; memo; l.append(1); outer = [l, l]
        let bytes = [0x80, 4, b']', 0x94, b'K', 1, b'a', b'0', b']', b'(', b'h', 0, b'h', 0, b'e', b'.'];
        let v = parse_pickle(&bytes, Path::new("m")).unwrap();
        let inner = Value::List(vec![Value::Int(1)]);
        assert_eq!(v, Value::List(vec![inner.clone(), inner]));
    }

    #[test]
    fn refuses_other_globals_and_bombs() {
        let evil = b"\x80\x02cos\nsystem\nX\x02\x00\x00\x00lsq\x85R.";
        let e = parse_pickle(evil, Path::new("e.pkl")).unwrap_err().to_string();
        assert!(e.contains("unsupported global os.system"), "{e}");
        assert!(e.starts_with("e.pkl: byte 2:"), "{e}");
        // a 200-byte string referenced 2^20 times: refused by the budget, not copied
        let mut s = vec![0x80, 4, 0x8c, 200];
        s.extend_from_slice(&[b'a'; 200]);
        s.extend_from_slice(&[0x94, b']', 0x94]);
        for _ in 0..20 {
            s.extend_from_slice(&[b'(', b'h', 0, b'e']);
        }
        s.push(b'.');
        assert!(parse_pickle(&s, Path::new("s")).is_ok(), "20 references are fine");
        let mut big = vec![0x80, 4, 0x8c, 200];
        big.extend_from_slice(&[b'a'; 200]);
        big.push(0x94);
        for i in 0..20u8 {
            // each list holds the previous twice: 2^20 references to the string at the end
            big.extend_from_slice(&[b']', b'(', b'h', i, b'h', i, b'e', 0x94]);
        }
        big.push(b'.');
        assert!(matches!(parse_pickle(&big, Path::new("b")), Err(IoError::Structure { .. })));
        // a list that holds itself 2 x 2 x ... times: exponential when expanded, refused by the node budget
        let mut b = vec![0x80, 4, b']', 0x94];
        for i in 0..40u8 {
            b.extend_from_slice(&[b']', b'(', b'h', i, b'h', i, b'e', 0x94]);
        }
        b.push(b'.');
        assert!(matches!(parse_pickle(&b, Path::new("b")), Err(IoError::Structure { .. })));
        assert!(parse_pickle(b"\x80\x02]q\x00(h\x00a.", Path::new("c")).is_err());
    }
}
