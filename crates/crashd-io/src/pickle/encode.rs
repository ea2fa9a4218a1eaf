//! The protocol-2 encoder: a [`Value`] as plain Python types (arrays become nested lists), the form the CrashD
//! writer puts in `crashd_infos_kittiformat.pkl`, written atomically.

use std::path::Path;

use super::value::{ArrayData, NdArray, Value};
use crate::IoError;

/// Encodes a value as a protocol-2 pickle of plain Python types: arrays become nested lists (of float, or of str),
/// bytes go through `_codecs.encode` as Python itself does in protocol 2.
///
/// # Errors
/// [`IoError::Unwritable`] for an integer outside what `LONG1` holds (never for `i64`), a non-latin-1 byte string
/// (never) or a malformed array (data length not matching the shape). `path` names the target in errors.
pub fn encode_pickle(v: &Value, path: &Path) -> Result<Vec<u8>, IoError> {
    let mut out = vec![0x80, 2];
    encode_value(v, &mut out, path, 0)?;
    out.push(b'.');
    Ok(out)
}

fn encode_str(s: &str, out: &mut Vec<u8>) {
    out.push(b'X');
    out.extend_from_slice(&u32::try_from(s.len()).unwrap_or(u32::MAX).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn encode_items(items: &[Value], out: &mut Vec<u8>, path: &Path, depth: usize) -> Result<(), IoError> {
    for chunk in items.chunks(1000) {
        out.push(b'(');
        for it in chunk {
            encode_value(it, out, path, depth + 1)?;
        }
        out.push(b'e');
    }
    Ok(())
}

fn encode_value(v: &Value, out: &mut Vec<u8>, path: &Path, depth: usize) -> Result<(), IoError> {
    if depth > 200 {
        return Err(IoError::Unwritable { path: path.to_path_buf(), msg: "value nested deeper than 200".into() });
    }
    match v {
        Value::None => out.push(b'N'),
        Value::Bool(true) => out.push(0x88),
        Value::Bool(false) => out.push(0x89),
        Value::Int(i) => {
            if let Ok(x) = i32::try_from(*i) {
                out.push(b'J');
                out.extend_from_slice(&x.to_le_bytes());
            } else {
                // LONG1: minimal two's-complement little-endian
                let bytes = i.to_le_bytes();
                let mut n = 8;
                while n > 1 {
                    let (last, prev) = (bytes[n - 1], bytes[n - 2]);
                    if (last == 0 && prev & 0x80 == 0) || (last == 0xff && prev & 0x80 != 0) {
                        n -= 1;
                    } else {
                        break;
                    }
                }
                out.extend_from_slice(&[0x8a, n as u8]);
                out.extend_from_slice(&bytes[..n]);
            }
        }
        Value::Float(f) => {
            out.push(b'G');
            out.extend_from_slice(&f.to_be_bytes());
        }
        Value::Str(s) => encode_str(s, out),
        Value::Bytes(b) => {
            out.extend_from_slice(b"c_codecs\nencode\n");
            let s: String = b.iter().map(|&c| char::from(c)).collect();
            encode_str(&s, out);
            encode_str("latin1", out);
            out.extend_from_slice(&[0x86, b'R']);
        }
        Value::List(items) => {
            out.push(b']');
            encode_items(items, out, path, depth)?;
        }
        Value::Tuple(items) => {
            out.push(b'(');
            for it in items {
                encode_value(it, out, path, depth + 1)?;
            }
            out.push(b't');
        }
        Value::Dict(items) => {
            out.push(b'}');
            for chunk in items.chunks(1000) {
                out.push(b'(');
                for (k, x) in chunk {
                    encode_value(k, out, path, depth + 1)?;
                    encode_value(x, out, path, depth + 1)?;
                }
                out.push(b'u');
            }
        }
        Value::Array(a) => encode_value(&array_to_lists(a, path)?, out, path, depth)?,
    }
    Ok(())
}

/// An array as nested Python lists (what `ndarray.tolist()` gives).
fn array_to_lists(a: &NdArray, path: &Path) -> Result<Value, IoError> {
    let leaves: Vec<Value> = match &a.data {
        ArrayData::Num(v) => v.iter().map(|&x| Value::Float(x)).collect(),
        ArrayData::Str(v) => v.iter().map(|s| Value::Str(s.clone())).collect(),
        ArrayData::Object(v) => v.clone(),
    };
    let count: usize = a.shape.iter().product();
    if count != leaves.len() {
        return Err(IoError::Unwritable {
            path: path.to_path_buf(),
            msg: format!("array of shape {:?} holds {} values", a.shape, leaves.len()),
        });
    }
    if a.shape.is_empty() {
        return Ok(leaves.into_iter().next().unwrap_or(Value::None));
    }
    fn nest(leaves: &[Value], shape: &[usize]) -> Value {
        match shape {
            [] | [_] => Value::List(leaves.to_vec()),
            [n, rest @ ..] => {
                let step = rest.iter().product::<usize>();
                Value::List((0..*n).map(|i| nest(&leaves[i * step..(i + 1) * step], rest)).collect())
            }
        }
    }
    Ok(nest(&leaves, &a.shape))
}

/// Writes a value as a protocol-2 pickle, atomically.
///
/// # Errors
/// As [`encode_pickle`], plus [`IoError::Os`] from the write.
pub fn write_pickle(path: &Path, v: &Value) -> Result<(), IoError> {
    crate::write_atomic(path, &encode_pickle(v, path)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pickle::parse_pickle;

    fn dict(items: Vec<(&str, Value)>) -> Value {
        Value::Dict(items.into_iter().map(|(k, v)| (Value::Str(k.to_string()), v)).collect())
    }

    #[test]
    fn writer_round_trip() {
        let v = Value::List(vec![
            dict(vec![
                ("frame", Value::Int(12)),
                ("big", Value::Int(-1_550_083_467_346_370)),
                ("type", Value::Str("car é".into())),
                ("location", Value::List(vec![Value::Float(1.5), Value::Float(-2.0), Value::Float(0.25)])),
                ("t", Value::Tuple(vec![Value::Bool(true), Value::None])),
                ("b", Value::Bytes(vec![0, 200, 255])),
            ]),
            Value::List((0..2500).map(Value::Int).collect()),
        ]);
        let bytes = encode_pickle(&v, Path::new("p")).unwrap();
        assert_eq!(parse_pickle(&bytes, Path::new("p")).unwrap(), v);
    }
}
