//! The safetensors layout of banks and shards: f32 tensors and string metadata. The writer is ours so that the
//! same bank gives the same bytes (the safetensors crate keeps metadata in a `HashMap`, whose order changes from
//! run to run); the reader is the safetensors crate's, which checks the header and the offsets.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crate::error::{BankError, TensorProblem};

/// A named f32 tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor32 {
    /// Name in the file.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub data: Vec<f32>,
}

/// Serialises `tensors` (names distinct) and `metadata` as safetensors: an 8-byte little-endian header length, the
/// JSON header (keys sorted, `__metadata__` first, padded with spaces to 8 bytes, as the safetensors crate pads),
/// then the tensors' little-endian data in name order.
#[must_use]
pub fn to_bytes(tensors: &[Tensor32], metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut order: Vec<&Tensor32> = tensors.iter().collect();
    order.sort_by(|a, b| a.name.cmp(&b.name));
    // The header as the safetensors crate writes it (`__metadata__` first, then each tensor's `dtype`, `shape`,
    // `data_offsets` in that order), with the metadata keys sorted.
    let mut text = String::from("{\"__metadata__\":{");
    for (i, (k, v)) in metadata.iter().enumerate() {
        if i > 0 {
            text.push(',');
        }
        push_json_string(&mut text, k);
        text.push(':');
        push_json_string(&mut text, v);
    }
    text.push('}');
    let mut offset = 0usize;
    for t in &order {
        let n = 4 * t.data.len();
        text.push(',');
        push_json_string(&mut text, &t.name);
        let shape: Vec<String> = t.shape.iter().map(usize::to_string).collect();
        text.push_str(&format!(
            ":{{\"dtype\":\"F32\",\"shape\":[{}],\"data_offsets\":[{offset},{}]}}",
            shape.join(","),
            offset + n
        ));
        offset += n;
    }
    text.push('}');
    let mut text = text.into_bytes();
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + offset);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    for t in order {
        for v in &t.data {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Appends `s` as a JSON string, escaped as serde_json escapes it (`"` and `\`; `\b \t \n \f \r`; other control
/// characters as `\u00xx`; everything else as is), so the header is the one the safetensors crate writes. Written
/// out rather than through a serialiser so that no error can turn into an empty or partial header.
fn push_json_string(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\u{8}' => out.push_str("\\b"),
            '\t' => out.push_str("\\t"),
            '\n' => out.push_str("\\n"),
            '\u{c}' => out.push_str("\\f"),
            '\r' => out.push_str("\\r"),
            c if u32::from(c) < 0x20 => out.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
}

/// Reads a safetensors buffer: its metadata and every tensor, which must be f32. `path` names the file in errors.
///
/// # Errors
/// [`BankError::Format`] for anything safetensors refuses (truncation, a corrupt header, bad offsets);
/// [`BankError::Tensor`] for a tensor of another dtype.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<(HashMap<String, String>, Vec<Tensor32>), BankError> {
    let fmt = |source: safetensors::SafeTensorError| BankError::Format { path: path.to_path_buf(), source };
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).map_err(fmt)?;
    let metadata = header.metadata().clone().unwrap_or_default();
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(fmt)?;
    let mut tensors = Vec::new();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(BankError::Tensor {
                path: path.to_path_buf(),
                tensor: name,
                problem: TensorProblem::Dtype { found: view.dtype() },
            });
        }
        let data = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        tensors.push(Tensor32 { name, shape: view.shape().to_vec(), data });
    }
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    Ok((metadata, tensors))
}

/// Reads a whole file.
///
/// # Errors
/// [`BankError::Os`].
pub fn read_file(path: &Path) -> Result<Vec<u8>, BankError> {
    std::fs::read(path).map_err(|source| BankError::Os { path: path.to_path_buf(), source })
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, flushed, then renamed over it, so a reader
/// never sees half a bank and a killed writer leaves the old file (or none). A failed write removes its
/// temporary file.
///
/// # Errors
/// [`BankError::NoFileName`] for a path that names no file (nothing is written); [`BankError::Os`] naming the
/// file that failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), BankError> {
    use std::io::Write;
    let Some(name) = path.file_name() else {
        return Err(BankError::NoFileName { path: path.to_path_buf() });
    };
    let tmp = path.with_file_name(format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id()));
    let written = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.sync_all()))
        .map_err(|source| BankError::Os { path: tmp.clone(), source })
        .and_then(|()| {
            std::fs::rename(&tmp, path).map_err(|source| BankError::Os { path: path.to_path_buf(), source })
        });
    if written.is_err() {
        // Best effort: the error returned is the write's or the rename's, not this one's.
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safetensors_reads_what_we_write_and_the_bytes_are_stable() {
        let t = vec![
            Tensor32 { name: "roots".into(), shape: vec![2, 3], data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] },
            Tensor32 { name: "fields".into(), shape: vec![1, 2, 3], data: vec![0.5; 6] },
        ];
        let mut m = BTreeMap::new();
        m.insert("b".to_string(), "2".to_string());
        m.insert("a".to_string(), "[1,2]".to_string());
        let bytes = to_bytes(&t, &m);
        assert_eq!(bytes, to_bytes(&[t[1].clone(), t[0].clone()], &m), "tensor order does not matter");
        let (meta, back) = from_bytes(&bytes, Path::new("x")).unwrap();
        assert_eq!(meta.get("a").map(String::as_str), Some("[1,2]"));
        assert_eq!(back, vec![t[1].clone(), t[0].clone()]);
        // With one metadata key (where a HashMap has one order) the safetensors crate writes the same bytes.
        let one: BTreeMap<String, String> = [("k".to_string(), "v".to_string())].into();
        let le: Vec<Vec<u8>> = t.iter().map(|x| x.data.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = t
            .iter()
            .zip(&le)
            .map(|(x, b)| {
                (
                    x.name.clone(),
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, x.shape.clone(), b).unwrap(),
                )
            })
            .collect();
        let theirs = safetensors::serialize(views, Some(one.clone().into_iter().collect())).unwrap();
        assert_eq!(to_bytes(&t, &one), theirs);
        let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert_eq!(header_len % 8, 0);
        assert_eq!(bytes.len(), 8 + header_len + 4 * 12);
        // Truncated and corrupt files are refused with the file's name.
        let e = from_bytes(&bytes[..bytes.len() - 3], Path::new("cut.safetensors")).unwrap_err();
        assert!(e.to_string().starts_with("cut.safetensors: not a valid safetensors file"), "{e}");
        let mut bad = bytes.clone();
        bad[9] = b'#';
        assert!(matches!(from_bytes(&bad, Path::new("x")), Err(BankError::Format { .. })));
        assert!(matches!(from_bytes(&[1, 2], Path::new("x")), Err(BankError::Format { .. })));
    }

    /// A path that names no file is refused before anything is written; a write that fails (here the rename onto
    /// a folder that is not empty) names the file and leaves no temporary file behind.
    #[test]
    fn atomic_writes_refuse_a_path_without_a_file_name_and_clean_up_after_a_failure() {
        let dir = tempfile::tempdir().unwrap();
        let up = dir.path().join("sub").join("..");
        let e = write_atomic(&up, b"x").unwrap_err();
        assert!(matches!(&e, BankError::NoFileName { path } if *path == up), "{e}");
        assert!(e.to_string().ends_with("names no file to write"), "{e}");
        let busy = dir.path().join("busy.safetensors");
        std::fs::create_dir(&busy).unwrap();
        std::fs::write(busy.join("inside"), b"kept").unwrap();
        let e = write_atomic(&busy, b"x").unwrap_err();
        assert!(matches!(&e, BankError::Os { path, .. } if *path == busy), "{e}");
        let mut left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        left.sort();
        assert_eq!(left, vec![std::ffi::OsString::from("busy.safetensors")]);
        assert_eq!(std::fs::read(busy.join("inside")).unwrap(), b"kept");
        write_atomic(&dir.path().join("ok.safetensors"), b"bytes").unwrap();
        assert_eq!(std::fs::read(dir.path().join("ok.safetensors")).unwrap(), b"bytes");
    }

    proptest::proptest! {
        /// Header strings are escaped exactly as serde_json (and so the safetensors crate) escapes them, and read
        /// back unchanged.
        #[test]
        fn header_strings_are_escaped_as_serde_json_escapes_them(
            key in "[\\x00-\\x7f\u{e9}\u{2028}\u{1f600}]{0,12}",
            value in "\\PC{0,12}|[\\x00-\\x1f\"\\\\]{0,12}",
        ) {
            let mut ours = String::new();
            push_json_string(&mut ours, &value);
            proptest::prop_assert_eq!(&ours, &serde_json::to_string(&value).unwrap());
            let m: BTreeMap<String, String> = [(key.clone(), value.clone())].into();
            let name = format!("t{key}");
            let t = [Tensor32 { name: name.clone(), shape: vec![1], data: vec![0.25] }];
            let (meta, back) = from_bytes(&to_bytes(&t, &m), Path::new("x")).unwrap();
            proptest::prop_assert_eq!(meta.get(&key), Some(&value));
            proptest::prop_assert_eq!(&back[0].name, &name);
        }
    }
}
