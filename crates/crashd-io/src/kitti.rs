//! The KITTI object layout (`training/{velodyne,label_2,calib,image_2,planes}`, `ImageSets/*.txt`) as a
//! [`FrameSource`]: boxes are converted to the LiDAR frame here, optionally points outside the camera view dropped.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::label::{fields_with_columns, parse_f64};
use crate::{BinOptions, Frame, FrameMeta, FrameSource, IoError, read_calib_file, read_label_file};

/// The KITTI image size used when `image_2` is absent (the most common KITTI resolution).
pub const DEFAULT_IMAGE_SIZE: (u32, u32) = (1242, 375);

/// How to read a KITTI object directory.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiOptions {
    /// `ImageSets/<split>.txt` to take the frame ids from (`train`, `val`, `test`, `trainval`); `None`: every
    /// `velodyne/*.bin`.
    pub split: Option<String>,
    /// Sub-folder holding the frames (`training` or `testing`); ignored when the root itself has `velodyne/`.
    pub subdir: String,
    /// Point layout and non-finite policy.
    pub bin: BinOptions,
    /// Drop points that project outside the image of camera 2 or lie behind it (needs the calibration).
    pub fov_filter: bool,
    /// Read the image size from `<image_dir>/<id>.png` when present.
    pub read_image_size: bool,
    /// Folder of the label files (`label_2` for KITTI; the Waymo conversion uses `label_0` / `label_all`).
    pub label_dir: String,
    /// Folder of the images whose PNG header gives the image size (`image_2`; `image_0` for Waymo).
    pub image_dir: String,
    /// A frame without its label file or calibration is an error rather than a warning (what training needs: a
    /// frame without labels trains on nothing). A label or calibration path that exists but is no readable file
    /// (a directory, a dangling link, a link loop) is an error either way.
    pub require_annotations: bool,
}

impl Default for KittiOptions {
    fn default() -> Self {
        Self {
            split: None,
            subdir: "training".to_string(),
            bin: BinOptions::kitti(),
            fov_filter: false,
            read_image_size: true,
            label_dir: "label_2".to_string(),
            image_dir: "image_2".to_string(),
            require_annotations: false,
        }
    }
}

/// Whether `path` is a readable file: `Ok(true)`; `Ok(false)` when nothing is there; an error naming `what` when
/// something is there that is no file (a directory, a dangling link, a link loop).
fn present_file(path: &Path, what: &str) -> Result<bool, IoError> {
    if path.is_file() {
        return Ok(true);
    }
    match std::fs::symlink_metadata(path) {
        Err(_) => Ok(false),
        Ok(m) => {
            let kind = if m.is_dir() {
                "a directory"
            } else if m.file_type().is_symlink() {
                "a link that leads to no file (dangling, or a loop)"
            } else {
                "not a regular file"
            };
            Err(IoError::Missing { path: path.to_path_buf(), what: format!("{what} (this path is {kind})") })
        }
    }
}

/// A KITTI object directory.
#[derive(Debug, Clone)]
pub struct KittiDir {
    root: PathBuf,
    frames_dir: PathBuf,
    ids: Vec<String>,
    opts: KittiOptions,
}

/// Parses a split file (`ImageSets/<split>.txt`, or any list of frame ids): one id per line, surrounding spaces
/// trimmed, blank lines skipped. Returns each id with its 1-based line, in file order.
///
/// # Errors
/// [`IoError::Text`] for a line with more than one field, or for an id already listed (the error is at the
/// repeat and names the line of the first).
pub fn parse_split_lines(text: &str, path: &Path) -> Result<Vec<(usize, String)>, IoError> {
    let mut ids = Vec::new();
    let mut first_line: HashMap<&str, usize> = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let text_error =
            |column: usize, msg: String| IoError::Text { path: path.to_path_buf(), line: i + 1, column, msg };
        match fields_with_columns(line).as_slice() {
            [] => {}
            [(col, id)] => {
                if let Some(first) = first_line.insert(id, i + 1) {
                    return Err(text_error(*col, format!("frame id {id:?} repeats line {first}")));
                }
                ids.push((i + 1, (*id).to_string()));
            }
            [_, (col, _), ..] => return Err(text_error(*col, "expected one frame id per line".to_string())),
        }
    }
    Ok(ids)
}

/// The ids of a split file, as [`parse_split_lines`] reads them.
///
/// # Errors
/// As [`parse_split_lines`].
pub fn parse_split(text: &str, path: &Path) -> Result<Vec<String>, IoError> {
    Ok(parse_split_lines(text, path)?.into_iter().map(|(_, id)| id).collect())
}

/// Reads a split file: its ids with their 1-based lines ([`parse_split_lines`]).
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`] when it cannot be read, [`IoError::Binary`] for invalid UTF-8, else as
/// [`parse_split_lines`].
pub fn read_split_lines(path: &Path) -> Result<Vec<(usize, String)>, IoError> {
    parse_split_lines(&crate::error::read_text(path)?, path)
}

/// Reads a split file: its ids in file order ([`parse_split_lines`]). The one reader of split files, used by
/// [`KittiDir`] and by vfield-eval.
///
/// # Errors
/// As [`read_split_lines`].
pub fn read_split(path: &Path) -> Result<Vec<String>, IoError> {
    parse_split(&crate::error::read_text(path)?, path)
}

/// Parses a KITTI `planes/<id>.txt` road plane (`# Plane`, `Width 4`, `Height 1`, then `a b c d`).
///
/// # Errors
/// [`IoError::Structure`] when no line holds four numbers, [`IoError::Number`] for a bad number.
pub fn parse_plane(text: &str, path: &Path) -> Result<[f64; 4], IoError> {
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate().rev() {
        let f = fields_with_columns(line);
        if f.len() == 4 && !line.trim_start().starts_with('#') && f[0].1 != "Width" {
            let mut p = [0.0; 4];
            for (k, field) in f.iter().enumerate() {
                p[k] = parse_f64(*field, i + 1, path)?;
            }
            return Ok(p);
        }
    }
    Err(IoError::structure(path, "no line with the four plane coefficients"))
}

/// The stems of the files `dir/*.<ext>` (frame ids of a `velodyne/`, `label_2/` or predictions folder), sorted;
/// hidden files (`.name`) and sub-folders are skipped.
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`] when `dir` cannot be listed.
pub fn list_stems(dir: &Path, ext: &str) -> Result<Vec<String>, IoError> {
    let rd = std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| IoError::os(dir, e))?;
        let p = entry.path();
        if p.extension().and_then(|e| e.to_str()) == Some(ext)
            && p.is_file()
            && let Some(stem) = p.file_stem().and_then(|s| s.to_str())
            && !stem.starts_with('.')
        {
            out.push(stem.to_string());
        }
    }
    out.sort();
    Ok(out)
}

impl KittiDir {
    /// Opens a KITTI object directory. `root` is the dataset root (with `training/` and `ImageSets/`) or a frames
    /// folder that holds `velodyne/` directly.
    ///
    /// # Errors
    /// [`IoError::Missing`] when neither `root/velodyne` nor `root/<subdir>/velodyne` exists or the split file is
    /// absent; [`IoError::Text`] for a malformed split file (see [`read_split`]).
    pub fn open(root: &Path, opts: KittiOptions) -> Result<Self, IoError> {
        let frames_dir = if root.join("velodyne").is_dir() { root.to_path_buf() } else { root.join(&opts.subdir) };
        let velo = frames_dir.join("velodyne");
        if !velo.is_dir() {
            return Err(IoError::Missing { path: velo, what: "KITTI velodyne/ folder".to_string() });
        }
        let ids = match &opts.split {
            Some(split) => {
                let candidates = [root.join("ImageSets").join(format!("{split}.txt")), PathBuf::from(split)];
                let Some(file) = candidates.iter().find(|p| p.is_file()) else {
                    return Err(IoError::Missing {
                        path: candidates[0].clone(),
                        what: format!("split file for {split:?}"),
                    });
                };
                read_split(file)?
            }
            None => list_stems(&velo, "bin")?,
        };
        Ok(Self { root: root.to_path_buf(), frames_dir, ids, opts })
    }

    /// The dataset root given to [`Self::open`].
    #[must_use]
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The folder holding `velodyne/`, `label_2/`...
    #[must_use]
    pub fn frames_dir(&self) -> &Path {
        &self.frames_dir
    }

    /// Frame ids in index order.
    #[must_use]
    pub fn ids(&self) -> &[String] {
        &self.ids
    }

    /// The path of `<sub>/<id>.<ext>`.
    #[must_use]
    pub fn file(&self, sub: &str, id: &str, ext: &str) -> PathBuf {
        self.frames_dir.join(sub).join(format!("{id}.{ext}"))
    }

    /// Loads the frame with id `id` (whether or not it is in the split).
    ///
    /// # Errors
    /// The first file of the frame that fails: point cloud, calibration, labels, image header, plane.
    pub fn load_id(&self, id: &str) -> Result<Frame, IoError> {
        let lidar = self.file("velodyne", id, "bin");
        let pts = crate::read_points(&lidar, &self.opts.bin)?;
        let mut meta =
            FrameMeta { lidar_path: Some(lidar), dropped_non_finite: pts.dropped_non_finite, ..FrameMeta::default() };
        let calib_path = self.file("calib", id, "txt");
        let calib = if present_file(&calib_path, "calibration file")? {
            Some(read_calib_file(&calib_path)?)
        } else if self.opts.require_annotations {
            return Err(IoError::Missing { path: calib_path, what: "calibration file".to_string() });
        } else {
            meta.warnings
                .push(format!("{}: missing calibration; boxes stay in the camera frame", calib_path.display()));
            None
        };
        let label_path = self.file(&self.opts.label_dir, id, "txt");
        let mut objects = if present_file(&label_path, "label file")? {
            read_label_file(&label_path)?
        } else if self.opts.require_annotations {
            let what = if self.frames_dir.join(&self.opts.label_dir).is_dir() {
                "label file".to_string()
            } else {
                format!("label file ({}/ is missing altogether: is this a test split?)", self.opts.label_dir)
            };
            return Err(IoError::Missing { path: label_path, what });
        } else {
            meta.warnings.push(format!("{}: missing label file", label_path.display()));
            Vec::new()
        };
        if let Some(c) = &calib {
            let rig = c.rig();
            for o in &mut objects {
                o.attach_rig(&rig);
            }
        }
        if self.opts.read_image_size {
            let png = self.file(&self.opts.image_dir, id, "png");
            if png.is_file() {
                meta.image_size = Some(crate::png::read_png_size(&png)?);
            }
        }
        let plane_path = self.file("planes", id, "txt");
        if plane_path.is_file() {
            meta.plane = Some(parse_plane(&crate::error::read_text(&plane_path)?, &plane_path)?);
        }
        meta.extra = (pts.extra_width > 0).then_some(crate::ExtraChannels { width: pts.extra_width, data: pts.extra });
        let mut frame = Frame { id: id.to_string(), points: pts.xyzi, objects, calib, meta };
        if self.opts.fov_filter && !apply_fov_filter(&mut frame, DEFAULT_IMAGE_SIZE) {
            frame.meta.warnings.push(format!("{id}: no calibration, camera field-of-view filter skipped"));
        }
        Ok(frame)
    }
}

/// Whether a LiDAR point projects inside the image of camera 2, exactly as OpenPCDet's `get_fov_flag` decides it:
/// rectified depth `>= 0`, `u = (P2 * p)_x / depth` in `[0, width)`, `v` likewise in `[0, height)` (OpenPCDet divides
/// by the rectified depth, not by the projected third coordinate; the two differ by P2's tiny `t_z`).
#[must_use]
pub fn in_camera_fov(rig: &crate::CameraRig, image_size: (u32, u32), p: &[f32; 4]) -> bool {
    let rect = rig.rect_from_velo_point(&vfield_geom::point::xyz_f64(p));
    if rect.z.is_nan() || rect.z < 0.0 {
        return false;
    }
    let h = rig.image_from_rect * rect.to_homogeneous();
    let (u, v) = (h.x / rect.z, h.y / rect.z);
    u >= 0.0 && u < f64::from(image_size.0) && v >= 0.0 && v < f64::from(image_size.1)
}

/// Removes the points outside the camera field of view ([`in_camera_fov`]) from a frame, counting them in
/// `meta.filtered_points`. Frames without calibration are left as they are (returns `false`).
pub fn apply_fov_filter(frame: &mut Frame, default_image_size: (u32, u32)) -> bool {
    let Some(c) = &frame.calib else { return false };
    let rig = c.rig();
    let size = frame.meta.image_size.unwrap_or(default_image_size);
    let keep: Vec<bool> = frame.points.iter().map(|p| in_camera_fov(&rig, size, p)).collect();
    let before = frame.points.len();
    retain_with_extra(&mut frame.points, frame.meta.extra.as_mut(), &keep);
    frame.meta.filtered_points += before - frame.points.len();
    true
}

/// Keeps the points (and their extra channels) whose `keep` flag is set.
pub(crate) fn retain_with_extra(points: &mut Vec<[f32; 4]>, extra: Option<&mut crate::ExtraChannels>, keep: &[bool]) {
    if let Some(e) = extra
        && e.width > 0
    {
        let w = e.width;
        let mut out = Vec::with_capacity(e.data.len());
        for (i, k) in keep.iter().enumerate() {
            if *k && let Some(s) = e.data.get(i * w..(i + 1) * w) {
                out.extend_from_slice(s);
            }
        }
        e.data = out;
    }
    let mut it = keep.iter();
    points.retain(|_| it.next().copied().unwrap_or(false));
}

impl FrameSource for KittiDir {
    fn len(&self) -> usize {
        self.ids.len()
    }
    fn id(&self, i: usize) -> Option<String> {
        self.ids.get(i).cloned()
    }
    fn load(&self, i: usize) -> Result<Frame, IoError> {
        let Some(id) = self.ids.get(i) else {
            return Err(crate::frame::out_of_range(&self.root, i, self.ids.len()));
        };
        self.load_id(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_and_plane() {
        assert_eq!(parse_split("000000\n\n000003\n", Path::new("s")).unwrap(), ["000000", "000003"]);
        assert!(matches!(parse_split("a b\n", Path::new("s")), Err(IoError::Text { line: 1, column: 3, .. })));
        // trimmed, blank lines skipped, each id with its line
        let lines = parse_split_lines("  000001 \n\n\t000004\n", Path::new("s")).unwrap();
        assert_eq!(lines, [(1, "000001".to_string()), (3, "000004".to_string())]);
        // a repeated id is an error at the repeat that names the first line
        let e = parse_split("000001\n000002\n\n 000001\n", Path::new("s.txt")).unwrap_err();
        assert!(matches!(e, IoError::Text { line: 4, column: 2, .. }), "{e:?}");
        assert_eq!(e.to_string(), "s.txt:4:2: frame id \"000001\" repeats line 1");
        let p = parse_plane("# Plane\nWidth 4\nHeight 1\n-7.0e-03 -9.9e-01 -7.5e-03 1.65\n", Path::new("p")).unwrap();
        assert_eq!(p[3], 1.65);
        assert!(parse_plane("# Plane\n", Path::new("p")).is_err());
    }

    #[test]
    fn stems_of_plain_files_only() {
        let dir = tempfile::tempdir().unwrap();
        for f in ["000002.txt", "000001.txt", ".hidden.txt", "000003.bin"] {
            std::fs::write(dir.path().join(f), "").unwrap();
        }
        std::fs::create_dir(dir.path().join("folder.txt")).unwrap();
        assert_eq!(list_stems(dir.path(), "txt").unwrap(), ["000001", "000002"]);
        assert!(matches!(list_stems(&dir.path().join("absent"), "txt"), Err(IoError::Missing { .. })));
    }
}
