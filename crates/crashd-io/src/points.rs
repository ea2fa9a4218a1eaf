//! Point-cloud `.bin` files: little-endian `f32` records of a configurable width (KITTI 4, Waymo conversion 6).
//! Reading streams through a small buffer so the copy stays in cache; non-finite points error or are dropped.

use std::io::Read;
use std::path::Path;

use crate::IoError;

/// What to do with a point whose x, y or z is NaN or infinite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NonFinitePolicy {
    /// Fail with [`IoError::NonFinite`] (the default: such a file is corrupt).
    #[default]
    Error,
    /// Drop the point and count it in [`Points::dropped_non_finite`].
    Drop,
}

/// How to read a `.bin` point cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BinOptions {
    /// `f32` values per point, at least 3 (x, y, z, then intensity and any extra channels).
    pub point_width: usize,
    /// Policy for NaN / infinite coordinates.
    pub non_finite: NonFinitePolicy,
    /// Keep the channels past the fourth in [`Points::extra`] (otherwise they are skipped).
    pub keep_extra: bool,
}

impl Default for BinOptions {
    fn default() -> Self {
        Self { point_width: 4, non_finite: NonFinitePolicy::Error, keep_extra: false }
    }
}

impl BinOptions {
    /// KITTI: 4 floats per point.
    #[must_use]
    pub fn kitti() -> Self {
        Self::default()
    }
    /// The Waymo KITTI-format conversion: 6 floats per point (x, y, z, intensity, elongation, and a timestamp in
    /// microseconds in the sample data, a channel mmdetection3d does not load), extra channels kept.
    #[must_use]
    pub fn waymo() -> Self {
        Self { point_width: 6, non_finite: NonFinitePolicy::Error, keep_extra: true }
    }
}

/// A decoded point cloud: `xyzi` (x, y, z, and the fourth channel or 0 when the width is 3), plus the channels past
/// the fourth, row-major with `extra_width` per point.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Points {
    /// `[x, y, z, intensity]` per point.
    pub xyzi: Vec<[f32; 4]>,
    /// Channels 5.. of each point, `extra_width` per point (empty unless asked for).
    pub extra: Vec<f32>,
    /// Values per point in `extra`.
    pub extra_width: usize,
    /// Points dropped under [`NonFinitePolicy::Drop`].
    pub dropped_non_finite: usize,
}

// Read granularity: small enough that the bytes are still in L2 when decoded, large enough that the read
// syscalls cost little. Rounded down to whole points per width at run time.
const CHUNK_BYTES: usize = 128 * 1024;

struct Decoder<'a> {
    path: &'a Path,
    opts: BinOptions,
    out: Points,
    /// Points dropped before the current chunk, so that `first_index + xyzi.len()` is the file index.
    first_index: usize,
}

impl Decoder<'_> {
    fn push_chunk(&mut self, chunk: &[u8]) -> Result<(), IoError> {
        let w = self.opts.point_width;
        let pb = w * 4;
        let start = self.out.xyzi.len();
        // Decode first, check afterwards: both loops are branch-free over fixed-size records, so they vectorise;
        // the rare non-finite point then takes the slow path.
        let f = |r: &[u8], k: usize| f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]]);
        if w == 4 {
            self.out.xyzi.extend(chunk.chunks_exact(16).map(|r| [f(r, 0), f(r, 1), f(r, 2), f(r, 3)]));
        } else {
            let fourth = w > 3;
            self.out.xyzi.extend(
                chunk.chunks_exact(pb).map(|r| [f(r, 0), f(r, 1), f(r, 2), if fourth { f(r, 3) } else { 0.0 }]),
            );
        }
        let extra_start = self.out.extra.len();
        if self.opts.keep_extra && w > 4 {
            for r in chunk.chunks_exact(pb) {
                self.out.extra.extend((4..w).map(|k| f(r, k)));
            }
        }
        let new = &self.out.xyzi[start..];
        let finite = |p: &[f32; 4]| p[0].is_finite() & p[1].is_finite() & p[2].is_finite();
        if let Some(bad) = new.iter().position(|p| !finite(p)) {
            let index = self.first_index + start + bad;
            match self.opts.non_finite {
                NonFinitePolicy::Error => {
                    return Err(IoError::NonFinite {
                        path: self.path.to_path_buf(),
                        index,
                        offset: (index * pb) as u64,
                    });
                }
                NonFinitePolicy::Drop => {
                    let keep: Vec<bool> = new.iter().map(finite).collect();
                    let dropped = keep.iter().filter(|k| !**k).count();
                    self.out.dropped_non_finite += dropped;
                    self.first_index += dropped;
                    let mut it = keep.iter();
                    let mut tail = self.out.xyzi.split_off(start);
                    tail.retain(|_| it.next().copied().unwrap_or(false));
                    self.out.xyzi.extend(tail);
                    let ew = self.out.extra_width;
                    if ew > 0 {
                        let extra_tail = self.out.extra.split_off(extra_start);
                        for (i, k) in keep.iter().enumerate() {
                            if *k {
                                self.out.extra.extend_from_slice(&extra_tail[i * ew..(i + 1) * ew]);
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn check_width(path: &Path, opts: &BinOptions) -> Result<(), IoError> {
    if opts.point_width < 3 || opts.point_width > 64 {
        return Err(IoError::structure(path, format!("point width {} not in 3..=64", opts.point_width)));
    }
    Ok(())
}

fn new_decoder<'a>(path: &'a Path, opts: &BinOptions, n_points: usize) -> Decoder<'a> {
    let extra_width = if opts.keep_extra { opts.point_width.saturating_sub(4) } else { 0 };
    Decoder {
        path,
        opts: *opts,
        out: Points {
            xyzi: Vec::with_capacity(n_points),
            extra: Vec::with_capacity(n_points * extra_width),
            extra_width,
            dropped_non_finite: 0,
        },
        first_index: 0,
    }
}

/// Decodes a point cloud held in memory (`path` names it in errors).
///
/// # Errors
/// [`IoError::BinSize`] when the length is not a multiple of the point size, [`IoError::NonFinite`] under the
/// error policy, [`IoError::Structure`] for a point width outside 3..=64.
pub fn parse_points(bytes: &[u8], path: &Path, opts: &BinOptions) -> Result<Points, IoError> {
    check_width(path, opts)?;
    let pb = opts.point_width * 4;
    if !bytes.len().is_multiple_of(pb) {
        return Err(IoError::BinSize { path: path.to_path_buf(), len: bytes.len() as u64, point_bytes: pb });
    }
    let mut d = new_decoder(path, opts, bytes.len() / pb);
    d.push_chunk(bytes)?;
    Ok(d.out)
}

/// Reads a `.bin` point cloud with the given options.
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`], else as [`parse_points`].
pub fn read_points(path: &Path, opts: &BinOptions) -> Result<Points, IoError> {
    let mut out = Points::default();
    read_points_into(path, opts, &mut out)?;
    Ok(out)
}

/// [`read_points`] into an existing buffer, reusing its allocations (a data loader that reads many frames saves the
/// page faults of a fresh multi-megabyte vector per frame). On error `out` is left empty.
///
/// # Errors
/// As [`read_points`].
pub fn read_points_into(path: &Path, opts: &BinOptions, out: &mut Points) -> Result<(), IoError> {
    check_width(path, opts)?;
    let mut file = std::fs::File::open(path).map_err(|e| IoError::os(path, e))?;
    let len = file.metadata().map_err(|e| IoError::os(path, e))?.len();
    let pb = opts.point_width * 4;
    if len % pb as u64 != 0 {
        return Err(IoError::BinSize { path: path.to_path_buf(), len, point_bytes: pb });
    }
    let n = usize::try_from(len / pb as u64).unwrap_or(0);
    #[cfg(target_endian = "little")]
    if opts.point_width == 4 {
        return read_kitti_direct(&mut file, path, opts, n, out);
    }
    let mut d = new_decoder(path, opts, 0);
    d.out = std::mem::take(out);
    d.out.xyzi.clear();
    d.out.extra.clear();
    d.out.dropped_non_finite = 0;
    d.out.extra_width = if opts.keep_extra { opts.point_width.saturating_sub(4) } else { 0 };
    d.out.xyzi.reserve(n);
    d.out.extra.reserve(n * d.out.extra_width);
    // A buffer that holds whole points, so no record straddles two reads.
    let chunk = CHUNK_BYTES - CHUNK_BYTES % pb;
    let mut buf = vec![0u8; chunk];
    let mut total = 0u64;
    loop {
        let mut filled = 0;
        while filled < chunk {
            match file.read(&mut buf[filled..]) {
                Ok(0) => break,
                Ok(k) => filled += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(IoError::os(path, e)),
            }
        }
        total += filled as u64;
        if filled % pb != 0 {
            // The file changed size under us (truncated or appended while reading).
            return Err(IoError::BinSize { path: path.to_path_buf(), len: total, point_bytes: pb });
        }
        d.push_chunk(&buf[..filled])?;
        if filled < chunk {
            break;
        }
    }
    *out = d.out;
    Ok(())
}

/// The KITTI layout on a little-endian machine is already the memory layout of `[f32; 4]`: read the file straight
/// into the output (one kernel copy, as `cat` does), then check finiteness in place.
#[cfg(target_endian = "little")]
fn read_kitti_direct(
    file: &mut std::fs::File,
    path: &Path,
    opts: &BinOptions,
    n: usize,
    out: &mut Points,
) -> Result<(), IoError> {
    let mut xyzi = std::mem::take(&mut out.xyzi);
    *out = Points::default();
    xyzi.clear();
    // zeroed allocation: fresh pages come zeroed from the kernel, no memset pass
    xyzi.resize(n, [0.0; 4]);
    if let Err(e) = file.read_exact(bytemuck::cast_slice_mut::<[f32; 4], u8>(&mut xyzi)) {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            // The file shrank between the size check and the read.
            return Err(IoError::BinSize { path: path.to_path_buf(), len: (n * 16) as u64, point_bytes: 16 });
        }
        return Err(IoError::os(path, e));
    }
    let finite = |p: &[f32; 4]| p[0].is_finite() & p[1].is_finite() & p[2].is_finite();
    if let Some(bad) = xyzi.iter().position(|p| !finite(p)) {
        match opts.non_finite {
            NonFinitePolicy::Error => {
                return Err(IoError::NonFinite { path: path.to_path_buf(), index: bad, offset: (bad * 16) as u64 });
            }
            NonFinitePolicy::Drop => {
                let before = xyzi.len();
                xyzi.retain(finite);
                out.dropped_non_finite = before - xyzi.len();
            }
        }
    }
    out.xyzi = xyzi;
    Ok(())
}

/// Reads a `.bin` point cloud of `point_width` floats per point as `[x, y, z, intensity]`, failing on any
/// non-finite coordinate. Channels past the fourth are skipped.
///
/// # Errors
/// As [`read_points`].
pub fn read_velodyne_bin(path: &Path, point_width: usize) -> Result<Vec<[f32; 4]>, IoError> {
    let opts = BinOptions { point_width, ..BinOptions::default() };
    Ok(read_points(path, &opts)?.xyzi)
}

/// Largest plausible intensity of a point (KITTI stores [0, 1], other sensors and simulators [0, 255]).
pub const MAX_PLAUSIBLE_INTENSITY: f32 = 255.0;
/// Largest plausible |z| of a vehicle LiDAR's point, metres.
pub const MAX_PLAUSIBLE_ABS_Z: f32 = 20.0;
/// Share of points outside those ranges above which a reading is implausible.
const IMPLAUSIBLE_SHARE: f64 = 0.05;

/// Why points decoded with some point width do not look like a vehicle LiDAR scan: more than 5 % of them with a
/// height |z| above [`MAX_PLAUSIBLE_ABS_Z`] or (when `intensity` is set) an intensity outside
/// [0, [`MAX_PLAUSIBLE_INTENSITY`]]. A cloud of 3 floats per point read as 4 (or the reverse) looks like this: its
/// x, y and z values rotate through the z and intensity slots. `None` when the reading is plausible (or empty).
#[must_use]
pub fn implausible_points(points: &[[f32; 4]], intensity: bool) -> Option<String> {
    if points.is_empty() {
        return None;
    }
    let share = |bad: usize| bad as f64 / points.len() as f64;
    let high = share(points.iter().filter(|p| !(-MAX_PLAUSIBLE_ABS_Z..=MAX_PLAUSIBLE_ABS_Z).contains(&p[2])).count());
    let dim = share(points.iter().filter(|p| !(0.0..=MAX_PLAUSIBLE_INTENSITY).contains(&p[3])).count());
    let mut why = Vec::new();
    if high > IMPLAUSIBLE_SHARE {
        why.push(format!("{:.0} % of the points have |z| > {MAX_PLAUSIBLE_ABS_Z} m", 100.0 * high));
    }
    if intensity && dim > IMPLAUSIBLE_SHARE {
        why.push(format!("{:.0} % an intensity outside [0, {MAX_PLAUSIBLE_INTENSITY}]", 100.0 * dim));
    }
    (!why.is_empty()).then(|| why.join(" and "))
}

/// Encodes points as a KITTI `.bin` (4 little-endian `f32` per point).
#[must_use]
pub fn encode_velodyne_bin(points: &[[f32; 4]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes points as a KITTI `.bin`, atomically.
///
/// # Errors
/// [`IoError::Os`] from the write.
pub fn write_velodyne_bin(path: &Path, points: &[[f32; 4]]) -> Result<(), IoError> {
    crate::write_atomic(path, &encode_velodyne_bin(points))
}

/// Writes points with their extra channels (`4 + extra_width` floats per point), atomically.
///
/// # Errors
/// [`IoError::Unwritable`] when `extra` does not hold `extra_width` values per point, [`IoError::Os`] from the write.
pub fn write_points(path: &Path, points: &Points) -> Result<(), IoError> {
    if points.extra.len() != points.xyzi.len() * points.extra_width {
        return Err(IoError::Unwritable {
            path: path.to_path_buf(),
            msg: format!(
                "{} extra values for {} points of {} extra channels",
                points.extra.len(),
                points.xyzi.len(),
                points.extra_width
            ),
        });
    }
    let w = 4 + points.extra_width;
    let mut out = Vec::with_capacity(points.xyzi.len() * w * 4);
    for (i, p) in points.xyzi.iter().enumerate() {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in &points.extra[i * points.extra_width..(i + 1) * points.extra_width] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    crate::write_atomic(path, &out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        let pts: Vec<[f32; 4]> = (0..20_000).map(|i| [i as f32, -(i as f32), 0.5, 0.25]).collect();
        write_velodyne_bin(&p, &pts).unwrap();
        assert_eq!(read_velodyne_bin(&p, 4).unwrap(), pts);
        // width 6 over the same bytes: 80,000 floats / 6 is not whole
        assert!(matches!(read_velodyne_bin(&p, 6), Err(IoError::BinSize { len: 320_000, point_bytes: 24, .. })));
        std::fs::write(&p, [0u8; 17]).unwrap();
        assert!(matches!(read_velodyne_bin(&p, 4), Err(IoError::BinSize { len: 17, .. })));
        assert!(matches!(read_velodyne_bin(&dir.path().join("none.bin"), 4), Err(IoError::Missing { .. })));
        std::fs::write(&p, []).unwrap();
        assert!(read_velodyne_bin(&p, 4).unwrap().is_empty());
    }

    #[test]
    fn non_finite_policy() {
        let mut pts = vec![[1.0f32, 2.0, 3.0, 0.0]; 5];
        pts[3][1] = f32::NAN;
        pts[4][2] = f32::INFINITY;
        let bytes = encode_velodyne_bin(&pts);
        let e = parse_points(&bytes, Path::new("n.bin"), &BinOptions::default()).unwrap_err();
        assert_eq!(e.to_string(), "n.bin: byte 48: point 3 has a non-finite coordinate");
        let opts = BinOptions { non_finite: NonFinitePolicy::Drop, ..BinOptions::default() };
        let ok = parse_points(&bytes, Path::new("n.bin"), &opts).unwrap();
        assert_eq!((ok.xyzi.len(), ok.dropped_non_finite), (3, 2));
        // dropping keeps the extra channels aligned, across read chunks too
        let n = 20_000;
        let pts = Points {
            xyzi: (0..n).map(|i| [i as f32, if i % 7 == 3 { f32::NAN } else { 0.0 }, 0.0, 0.0]).collect(),
            extra: (0..2 * n).map(|i| (i / 2) as f32).collect(),
            extra_width: 2,
            dropped_non_finite: 0,
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.bin");
        write_points(&p, &pts).unwrap();
        let opts = BinOptions { non_finite: NonFinitePolicy::Drop, ..BinOptions::waymo() };
        let got = read_points(&p, &opts).unwrap();
        assert_eq!(got.dropped_non_finite, (0..n).filter(|i| i % 7 == 3).count());
        for (k, q) in got.xyzi.iter().enumerate() {
            assert_eq!(got.extra[2 * k], q[0]);
            assert!(q[1].is_finite());
        }
        let e = read_points(&p, &BinOptions::waymo()).unwrap_err();
        assert!(matches!(e, IoError::NonFinite { index: 3, offset: 72, .. }), "{e}");
    }

    #[test]
    fn wide_points_keep_extra() {
        let pts = Points {
            xyzi: vec![[1.0, 2.0, 3.0, 4.0]; 3],
            extra: vec![5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
            extra_width: 2,
            dropped_non_finite: 0,
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.bin");
        write_points(&p, &pts).unwrap();
        assert_eq!(read_points(&p, &BinOptions::waymo()).unwrap(), pts);
        assert_eq!(read_velodyne_bin(&p, 6).unwrap(), pts.xyzi);
        let w3 =
            parse_points(&[0u8; 24], Path::new("x"), &BinOptions { point_width: 3, ..BinOptions::default() }).unwrap();
        assert_eq!(w3.xyzi.len(), 2);
    }

    /// A small scan: ground ring at z = -1.7 and a car-like cluster, intensities in [0, 1].
    fn scan(n: usize) -> Vec<[f32; 4]> {
        (0..n)
            .map(|i| {
                let a = i as f32 * 0.37;
                let r = 5.0 + (i % 40) as f32;
                [r * a.cos(), r * a.sin(), if i % 5 == 0 { -0.8 } else { -1.7 }, (i % 100) as f32 / 100.0]
            })
            .collect()
    }

    #[test]
    fn width_plausibility() {
        let pts = scan(300);
        assert_eq!(implausible_points(&pts, true), None);
        assert_eq!(implausible_points(&[], true), None);
        // the same scan written with 3 floats per point, read as 4
        let bytes3: Vec<u8> = pts.iter().flat_map(|p| p[..3].iter().flat_map(|v| v.to_le_bytes())).collect();
        let as4 = parse_points(&bytes3, Path::new("x"), &BinOptions::default()).unwrap();
        let why = implausible_points(&as4.xyzi, true).unwrap();
        assert!(why.contains("|z| > 20 m") && why.contains("intensity outside"), "{why}");
        let as3 =
            parse_points(&bytes3, Path::new("x"), &BinOptions { point_width: 3, ..BinOptions::default() }).unwrap();
        assert_eq!(implausible_points(&as3.xyzi, false), None);
        // and the 4-float scan read as 3
        let bytes4 = encode_velodyne_bin(&pts);
        let w3 =
            parse_points(&bytes4, Path::new("x"), &BinOptions { point_width: 3, ..BinOptions::default() }).unwrap();
        assert!(implausible_points(&w3.xyzi, false).is_some());
        // a few outliers are not enough
        let mut odd = pts;
        odd[0][3] = 1000.0;
        odd[1][2] = 45.0;
        assert_eq!(implausible_points(&odd, true), None);
    }
}
