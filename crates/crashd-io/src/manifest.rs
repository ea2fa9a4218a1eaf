//! `vfield-manifest.json`: what a dataset written by one of our tools says about itself (the tool, its version, the
//! options that determine the bytes, the files of each folder) and whether the writer finished; its reader and
//! writer, and the completeness checks every dataset reader of this crate runs on open ([`completeness_warnings`]).
//!
//! The protocol (docs/SIM.md, "Complete datasets"): the writer writes the manifest with `finished: false` before
//! any frame, writes the frames, then rewrites it with `finished: true` and the file count of every folder, last,
//! by rename. A set whose manifest says `false` was interrupted; a finished set whose folders no longer hold the
//! counted files was changed afterwards. A folder without a manifest (real KITTI, CrashD, Waymo) is not suspect,
//! unless it holds the simulator's object table or temporary files of an interrupted write.
//!
//! The file is JSON (serde_json), read with line:column on error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::IoError;
use crate::inspect::Warning;

/// The manifest's file name, at the dataset root.
pub const MANIFEST_FILE: &str = "vfield-manifest.json";
/// The format version this crate writes and reads.
pub const MANIFEST_FORMAT: u64 = 1;
/// The largest manifest read, bytes (a manifest holds a few hundred bytes per folder).
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;
/// The per-object table `vfield sim` writes at the root of every KITTI layout it renders: a folder holding it was
/// written by the simulator, so it should have a manifest.
pub const SIM_OBJECT_TABLE: &str = "sim_objects.csv";
/// How many folders above a dataset path the readers look for a manifest (`root/kitti/training/label_2` -> `root`).
pub const MANIFEST_SEARCH_LEVELS: usize = 3;
/// Folder levels below the dataset root that [`survey`] and the temporary-file checks look into.
pub const SURVEY_DEPTH: usize = 6;
/// Entries that [`survey`] reads at most.
pub const SURVEY_MAX_ENTRIES: usize = 4_000_000;

/// A dataset's manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Manifest {
    /// The writer, e.g. `vfield-sim`.
    pub tool: String,
    /// Its version (`CARGO_PKG_VERSION`); another version may write other bytes.
    pub version: String,
    /// The command that writes this set, without its output folder (`vfield sim kitti --frames 4 --seed 9`).
    pub command: String,
    /// The options that determine the bytes (not the output folder, not the thread count), as text.
    pub options: BTreeMap<String, String>,
    /// Frames of the set (in its KITTI layout).
    pub frames: u64,
    /// Per folder below the root (`.` for the root itself, `/`-separated), the regular files it holds (hidden
    /// files and the manifest excluded): what [`survey`] found when the writer finished; empty while unfinished.
    pub folders: BTreeMap<String, u64>,
    /// Whether the writer finished: the last thing it does is to rewrite the manifest with `true`.
    pub finished: bool,
}

impl Manifest {
    /// Whether `other` describes the same run: tool, version and options (the command is their spelling).
    #[must_use]
    pub fn same_run(&self, other: &Self) -> bool {
        self.tool == other.tool && self.version == other.version && self.options == other.options
    }

    /// The options of `other` that differ from these, as `key: ours vs theirs` (a missing one is `-`).
    #[must_use]
    pub fn differences(&self, other: &Self) -> Vec<String> {
        let mut out = Vec::new();
        if self.tool != other.tool || self.version != other.version {
            out.push(format!("tool: {} {} vs {} {}", self.tool, self.version, other.tool, other.version));
        }
        let keys: std::collections::BTreeSet<&String> = self.options.keys().chain(other.options.keys()).collect();
        for k in keys {
            let (a, b) = (self.options.get(k), other.options.get(k));
            if a != b {
                let show = |v: Option<&String>| v.map_or_else(|| "-".to_string(), Clone::clone);
                out.push(format!("{k}: {} vs {}", show(a), show(b)));
            }
        }
        out
    }

    /// The file's text: pretty-printed JSON, keys in a fixed order (the same manifest gives the same bytes).
    #[must_use]
    pub fn to_json(&self) -> String {
        let m = self.clone();
        let wire = Wire {
            format: MANIFEST_FORMAT,
            tool: m.tool,
            version: m.version,
            command: m.command,
            options: m.options,
            frames: m.frames,
            folders: m.folders,
            finished: m.finished,
        };
        // Serialising strings, whole numbers, booleans and string-keyed maps cannot fail.
        serde_json::to_string_pretty(&wire).map_or_else(|e| format!("{{\"error\": \"{e}\"}}"), |t| t + "\n")
    }

    /// Parses a manifest (unknown keys are ignored, so a later format can add some).
    ///
    /// # Errors
    /// [`IoError::Text`] at line:column for malformed JSON, a missing or mistyped key, or another format.
    pub fn parse(text: &str, path: &Path) -> Result<Self, IoError> {
        let text_err = |e: serde_json::Error| {
            // serde_json appends " at line L column C"; the position goes in front, as every parser here does.
            let msg = e.to_string();
            let msg = msg.rsplit_once(" at line ").map_or(msg.as_str(), |(m, _)| m).to_string();
            IoError::Text { path: path.to_path_buf(), line: e.line(), column: e.column(), msg }
        };
        let head: Head = serde_json::from_str(text).map_err(text_err)?;
        if head.format != MANIFEST_FORMAT {
            return Err(IoError::Text {
                path: path.to_path_buf(),
                line: 0,
                column: 0,
                msg: format!("manifest format {}; this reader knows format {MANIFEST_FORMAT}", head.format),
            });
        }
        let w: Wire = serde_json::from_str(text).map_err(text_err)?;
        Ok(Self {
            tool: w.tool,
            version: w.version,
            command: w.command,
            options: w.options,
            frames: w.frames,
            folders: w.folders,
            finished: w.finished,
        })
    }

    /// Reads `path` (a manifest file).
    ///
    /// # Errors
    /// [`IoError::Missing`] / [`IoError::Os`], [`IoError::Structure`] for a file over [`MAX_MANIFEST_BYTES`],
    /// [`IoError::Binary`] for invalid UTF-8, else as [`Self::parse`].
    pub fn read(path: &Path) -> Result<Self, IoError> {
        let len = std::fs::metadata(path).map_err(|e| IoError::os(path, e))?.len();
        if len > MAX_MANIFEST_BYTES {
            return Err(IoError::structure(
                path,
                format!("{len} bytes: larger than a manifest can be ({MAX_MANIFEST_BYTES} bytes)"),
            ));
        }
        Self::parse(&crate::error::read_text(path)?, path)
    }

    /// Writes `dir/vfield-manifest.json` atomically and returns its path.
    ///
    /// # Errors
    /// [`IoError::Os`] from the write.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, IoError> {
        let path = dir.join(MANIFEST_FILE);
        crate::write_atomic(&path, self.to_json().as_bytes())?;
        Ok(path)
    }
}

/// The file as written: the format version, then the manifest's keys (spelled out rather than flattened, so that
/// serde_json's errors point at the value that is wrong).
#[derive(Serialize, Deserialize)]
struct Wire {
    format: u64,
    tool: String,
    version: String,
    command: String,
    options: BTreeMap<String, String>,
    frames: u64,
    folders: BTreeMap<String, u64>,
    finished: bool,
}

/// The format version alone, read before the rest (a later format may change the other keys).
#[derive(Deserialize)]
struct Head {
    format: u64,
}

/// The manifest that covers `path`: `path/vfield-manifest.json`, else the first one in the folders above it, up to
/// [`MANIFEST_SEARCH_LEVELS`] levels (`root/kitti/training/label_2` is covered by `root`'s).
#[must_use]
pub fn find_manifest(path: &Path) -> Option<PathBuf> {
    search_dirs(path).into_iter().map(|d| d.join(MANIFEST_FILE)).find(|m| m.is_file())
}

/// `path` and the folders above it that [`find_manifest`] looks at.
fn search_dirs(path: &Path) -> Vec<PathBuf> {
    let start = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    start.ancestors().take(MANIFEST_SEARCH_LEVELS + 1).map(Path::to_path_buf).collect()
}

fn counted(name: &str) -> bool {
    !name.starts_with('.')
}

/// The regular files of `dir` that a manifest counts (hidden ones excluded; [`MANIFEST_FILE`] too when `root`).
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`] when `dir` cannot be listed.
fn count_files(dir: &Path, root: bool) -> Result<u64, IoError> {
    let mut n = 0;
    for e in std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))? {
        let e = e.map_err(|e| IoError::os(dir, e))?;
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        if counted(name) && !(root && name == MANIFEST_FILE) && e.file_type().is_ok_and(|t| t.is_file()) {
            n += 1;
        }
    }
    Ok(n)
}

/// What [`Manifest::folders`] holds for the tree under `root`: every folder down to [`SURVEY_DEPTH`] levels that
/// holds counted files, with their number (`.` is `root`). Links are not followed; the walk reads at most
/// [`SURVEY_MAX_ENTRIES`] entries.
///
/// # Errors
/// [`IoError::Os`] naming a folder that cannot be listed.
pub fn survey(root: &Path) -> Result<BTreeMap<String, u64>, IoError> {
    let mut out = BTreeMap::new();
    let mut seen = 0usize;
    let mut stack = vec![(root.to_path_buf(), String::from("."), 0usize)];
    while let Some((dir, rel, depth)) = stack.pop() {
        let mut files = 0u64;
        for e in std::fs::read_dir(&dir).map_err(|e| IoError::os(&dir, e))? {
            let e = e.map_err(|e| IoError::os(&dir, e))?;
            seen += 1;
            if seen > SURVEY_MAX_ENTRIES {
                return Err(IoError::structure(root, format!("more than {SURVEY_MAX_ENTRIES} entries")));
            }
            let name = e.file_name();
            let Some(name) = name.to_str() else { continue };
            let Ok(kind) = e.file_type() else { continue };
            if !counted(name) {
                continue;
            }
            if kind.is_dir() && depth < SURVEY_DEPTH {
                let sub = if rel == "." { name.to_string() } else { format!("{rel}/{name}") };
                stack.push((e.path(), sub, depth + 1));
            } else if kind.is_file() && !(depth == 0 && name == MANIFEST_FILE) {
                files += 1;
            }
        }
        if files > 0 {
            out.insert(rel, files);
        }
    }
    Ok(out)
}

/// Folder mismatches reported one by one, at most.
const MAX_FOLDER_WARNINGS: usize = 5;

/// What the readers report about the completeness of the dataset at `path` (a dataset root, or a folder inside
/// one such as `training/` or `label_2/`):
/// - its manifest ([`find_manifest`]) is unreadable, or says `finished: false` (the writer was interrupted: rerun
///   the same command), or a folder it counts now holds another number of files (files were removed or added);
/// - no manifest, but the simulator's object table ([`SIM_OBJECT_TABLE`]) is there: written by a `vfield sim`
///   older than the manifest, or copied in part;
/// - temporary files of an interrupted atomic write ([`crate::atomic::is_temp_name`]) under the dataset root.
///
/// A folder without a manifest and without those files (real KITTI, CrashD, Waymo) gets no warning.
#[must_use]
pub fn completeness_warnings(path: &Path) -> Vec<Warning> {
    let mut out = Vec::new();
    let warn = |place: &Path, warning: String| Warning { frame: place.display().to_string(), warning };
    let manifest = find_manifest(path);
    let root = manifest.as_ref().and_then(|m| m.parent()).map_or_else(|| path.to_path_buf(), Path::to_path_buf);
    match &manifest {
        Some(m_path) => match Manifest::read(m_path) {
            Err(e) => out.push(warn(m_path, format!("unreadable dataset manifest ({e}): the set may be incomplete"))),
            Ok(m) if !m.finished => out.push(warn(
                m_path,
                format!(
                    "unfinished dataset: {} was interrupted while writing it (the manifest says \"finished\": false); \
                     run `{} --out {}` again to finish it",
                    m.tool,
                    m.command,
                    root.display()
                ),
            )),
            Ok(m) => {
                let mut bad = Vec::new();
                for (folder, want) in &m.folders {
                    let dir = if folder == "." { root.clone() } else { root.join(folder) };
                    match count_files(&dir, folder == ".") {
                        Ok(n) if n == *want => {}
                        Ok(n) => bad.push(format!("{folder}/ holds {n} files, the manifest counts {want}")),
                        Err(_) => bad.push(format!("{folder}/ is missing (the manifest counts {want} files in it)")),
                    }
                }
                let total = bad.len();
                for b in bad.into_iter().take(MAX_FOLDER_WARNINGS) {
                    out.push(warn(m_path, format!("{b}: files were removed or added after {} finished", m.tool)));
                }
                if total > MAX_FOLDER_WARNINGS {
                    out.push(warn(m_path, format!("... and {} more folders differ", total - MAX_FOLDER_WARNINGS)));
                }
            }
        },
        None => {
            if let Some(table) = search_dirs(path).into_iter().map(|d| d.join(SIM_OBJECT_TABLE)).find(|t| t.is_file()) {
                out.push(warn(
                    &table,
                    format!(
                        "written by vfield sim but without a {MANIFEST_FILE}: an older vfield wrote it or it is a \
                         partial copy, so it may be incomplete (render it again into a fresh --out)"
                    ),
                ));
            }
        }
    }
    let temp = crate::atomic::find_temp_files(&root, SURVEY_DEPTH);
    if let Some(first) = temp.first() {
        out.push(warn(
            &root,
            format!(
                "{} temporary file(s) of an interrupted write, e.g. {}: a writer was killed, so the set may be \
                 incomplete (rerunning the same vfield sim command removes them)",
                temp.len(),
                first.display()
            ),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Manifest {
        Manifest {
            tool: "vfield-sim".into(),
            version: "0.1.0".into(),
            command: "vfield sim kitti --frames 2 --seed 9".into(),
            options: [("kind", "kitti"), ("frames", "2"), ("note", "a \"quoted\"\tline\u{1}é")]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            frames: 2,
            folders: [("training/velodyne".to_string(), 2), (".".to_string(), 1)].into_iter().collect(),
            finished: true,
        }
    }

    #[test]
    fn round_trip_and_foreign_formatting() {
        let m = sample();
        let text = m.to_json();
        assert_eq!(Manifest::parse(&text, Path::new("m")).unwrap(), m);
        // what Python's json.dump writes (other order, no indent, \u escapes, an unknown key) reads the same
        let python = r#"{"finished": true, "extra": [1, 2.5, null, {"x": []}], "folders": {".": 1, "training/velodyne": 2},
            "frames": 2, "options": {"frames": "2", "kind": "kitti", "note": "a \"quoted\"\tline\u0001\u00e9"},
            "command": "vfield sim kitti --frames 2 --seed 9", "version": "0.1.0", "tool": "vfield-sim", "format": 1}"#;
        assert_eq!(Manifest::parse(python, Path::new("m")).unwrap(), m);
        assert_eq!(Manifest::parse(&text, Path::new("m")).unwrap().to_json(), text, "same manifest, same bytes");
    }

    #[track_caller]
    fn check_error(text: &str, expected: &str) {
        let e = Manifest::parse(text, Path::new("m.json")).unwrap_err().to_string();
        assert_eq!(e, expected);
    }

    #[test]
    fn malformed_manifests_name_line_and_column() {
        let good = sample().to_json();
        check_error(
            &good.replace("\"finished\": true", "\"finished\": 1"),
            "m.json:16:15: invalid type: integer `1`, expected a boolean",
        );
        check_error(
            &good.replace("\"frames\": 2,", "\"frames\": -2,"),
            "m.json:11:14: invalid value: integer `-2`, expected u64",
        );
        check_error(
            &good.replace("\"format\": 1", "\"format\": 2"),
            "m.json:0:0: manifest format 2; this reader knows format 1",
        );
        check_error(&good.replace("  \"tool\": \"vfield-sim\",\n", ""), "m.json:16:1: missing field `tool`");
        check_error(&good[..good.len() - 3], "m.json:16:18: EOF while parsing an object");
        check_error("[1,", "m.json:1:3: trailing characters");
        check_error("", "m.json:1:0: EOF while parsing a value");
        check_error("{\"format\": 1, \"tool\": \"\\x\"}", "m.json:1:25: invalid escape");
        check_error("{\"format\": 1} x", "m.json:1:15: trailing characters");
    }

    #[test]
    fn completeness_of_a_set() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let velo = root.join("training/velodyne");
        std::fs::create_dir_all(&velo).unwrap();
        let names = |ws: &[Warning]| ws.iter().map(|w| w.warning.clone()).collect::<Vec<_>>().join("\n");
        // a real dataset: no manifest, nothing suspect
        std::fs::write(velo.join("000000.bin"), b"").unwrap();
        assert!(completeness_warnings(root).is_empty());
        // the simulator's table without a manifest
        std::fs::write(root.join(SIM_OBJECT_TABLE), b"").unwrap();
        let w = names(&completeness_warnings(&root.join("training")));
        assert!(w.contains("written by vfield sim but without a vfield-manifest.json"), "{w}");
        // unfinished: named, with the command to finish it, from the root and from a folder below it
        let mut m = Manifest { finished: false, folders: BTreeMap::new(), ..sample() };
        m.write(root).unwrap();
        for p in [root.to_path_buf(), velo.clone()] {
            let w = completeness_warnings(&p);
            assert_eq!(w.len(), 1, "{}", names(&w));
            assert!(w[0].warning.contains("unfinished dataset") && w[0].warning.contains("--frames 2 --seed 9 --out"));
            assert!(w[0].frame.ends_with(MANIFEST_FILE), "{}", w[0].frame);
        }
        // finished, with the survey: no warning
        m.finished = true;
        m.folders = survey(root).unwrap();
        assert_eq!(m.folders, [(".".to_string(), 1), ("training/velodyne".to_string(), 1)].into_iter().collect());
        m.write(root).unwrap();
        assert!(completeness_warnings(&velo).is_empty(), "{}", names(&completeness_warnings(&velo)));
        // a frame added after the end, and a temporary file of a killed write
        std::fs::write(velo.join("000001.bin"), b"").unwrap();
        std::fs::write(velo.join(".000002.bin.tmp.7.0"), b"").unwrap();
        let w = names(&completeness_warnings(root));
        assert!(w.contains("training/velodyne/ holds 2 files, the manifest counts 1"), "{w}");
        assert!(w.contains("1 temporary file(s) of an interrupted write"), "{w}");
        // a broken manifest is reported, not fatal
        std::fs::write(root.join(MANIFEST_FILE), "{").unwrap();
        let w = names(&completeness_warnings(root));
        assert!(w.contains("unreadable dataset manifest"), "{w}");
    }
}
