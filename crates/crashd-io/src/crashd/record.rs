//! The records of `crashd_infos_kittiformat.pkl` and the `anno/*.npy` corner arrays, and the conventions that
//! turn them into [`Box3`]: the format both the reader and the writer speak.

use std::path::Path;

use vfield_geom::{Box3, wrap_angle};

use crate::IoError;
use crate::pickle::Value;

/// How the pickled `location` and `rotation_y` are read. The format description says only "location x,y,z in
/// LiDAR coords, dimensions h,w,l, rotation_y": whether `location` is the bottom or the geometric centre and
/// whether `rotation_y` is KITTI's camera angle or the LiDAR yaw is not stated, so both are configurable and
/// `Auto` decides per object from the corner array (which is unambiguous).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RotationConvention {
    /// Pick the reading that agrees with the corners; without corners, [`Self::KittiCamera`].
    #[default]
    Auto,
    /// `yaw = -(rotation_y + pi/2)` (KITTI camera convention; what this crate writes).
    KittiCamera,
    /// `yaw = rotation_y`.
    LidarYaw,
}

/// See [`RotationConvention`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LocationConvention {
    /// Pick the reading that agrees with the corners; without corners, [`Self::Bottom`].
    #[default]
    Auto,
    /// `location` is the bottom centre (KITTI convention; what this crate writes).
    Bottom,
    /// `location` is the geometric centre.
    Center,
}

/// One object record of `crashd_infos_kittiformat.pkl`.
#[derive(Debug, Clone, PartialEq)]
pub struct CrashdRecord {
    /// `frame`, as text.
    pub frame: String,
    /// `type` (`car`).
    pub type_name: String,
    /// `location` x, y, z in the LiDAR frame.
    pub location: [f64; 3],
    /// `dimensions` h, w, l.
    pub dims_hwl: [f64; 3],
    /// `rotation_y`.
    pub rotation_y: f64,
    /// `occluded` (an integer, always 0 in the published data; read from an int or an integral float).
    pub occluded: i32,
    /// `truncated` (an integer, always 0 in the published data; read from an int or a float, which older output of
    /// this crate wrote).
    pub truncated: f64,
}

impl CrashdRecord {
    /// The box under the given conventions (`Auto` is taken as the writer's: bottom centre, KITTI camera angle).
    #[must_use]
    pub fn to_box(&self, rot: RotationConvention, loc: LocationConvention) -> Box3 {
        let [h, w, l] = self.dims_hwl;
        let yaw = match rot {
            RotationConvention::LidarYaw => wrap_angle(self.rotation_y),
            _ => wrap_angle(-(self.rotation_y + std::f64::consts::FRAC_PI_2)),
        };
        let [x, y, z] = self.location;
        let cz = match loc {
            LocationConvention::Center => z,
            _ => z + 0.5 * h,
        };
        Box3::new([x, y, cz], [l, w, h], yaw)
    }

    /// The record of a box, in the writer's conventions.
    #[must_use]
    pub fn from_box(frame: &str, b: &Box3, occluded: i32, truncated: f64) -> Self {
        Self {
            frame: frame.to_string(),
            type_name: "car".to_string(),
            location: [b.center.x, b.center.y, b.center.z - 0.5 * b.size.z],
            dims_hwl: [b.size.z, b.size.y, b.size.x],
            rotation_y: wrap_angle(-b.yaw - std::f64::consts::FRAC_PI_2),
            occluded,
            truncated,
        }
    }
}

/// The box a CrashD corner array describes (corner order front_bottom_left, front_bottom_right, front_top_left,
/// front_top_right, rear_bottom_left, rear_bottom_right, rear_top_left, rear_top_right), and the largest
/// distance between the given corners and those of the fitted box (0 for an exact box).
#[must_use]
pub fn box_from_corners(c: &[[f64; 3]; 8]) -> (Box3, f64) {
    let mean = |idx: &[usize]| {
        let mut m = [0.0; 3];
        for &i in idx {
            for k in 0..3 {
                m[k] += c[i][k] / idx.len() as f64;
            }
        }
        nalgebra::Point3::from(m)
    };
    let center = mean(&[0, 1, 2, 3, 4, 5, 6, 7]);
    let front = mean(&[0, 1, 2, 3]);
    let rear = mean(&[4, 5, 6, 7]);
    let left = mean(&[0, 2, 4, 6]);
    let right = mean(&[1, 3, 5, 7]);
    let top = mean(&[2, 3, 6, 7]);
    let bottom = mean(&[0, 1, 4, 5]);
    let fwd = front - rear;
    let b = Box3 {
        center,
        size: nalgebra::Vector3::new(fwd.norm(), (left - right).norm(), (top - bottom).norm()),
        yaw: wrap_angle(fwd.y.atan2(fwd.x)),
    };
    let fitted = b.corners();
    let resid = (0..8).map(|i| (fitted[i] - nalgebra::Point3::from(c[i])).norm()).fold(0.0, f64::max);
    (b, if resid.is_finite() { resid } else { f64::INFINITY })
}

/// The corner array of a box, in CrashD's order.
#[must_use]
pub fn corners_of(b: &Box3) -> [[f64; 3]; 8] {
    b.corners().map(|p| [p.x, p.y, p.z])
}

fn triple(v: &Value, key: &str, path: &Path, at: &str) -> Result<Vec<[f64; 3]>, IoError> {
    let Some((shape, d)) = v.get(key).and_then(Value::as_f64_array) else {
        return Err(IoError::structure(path, format!("{at}: {key:?} missing or not numbers")));
    };
    match shape.as_slice() {
        [3] => Ok(vec![[d[0], d[1], d[2]]]),
        [_, 3] | [0] => Ok(d.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()),
        s => Err(IoError::structure(path, format!("{at}: {key:?} has shape {s:?}, expected [3] or [n, 3]"))),
    }
}

fn frame_text(v: &Value) -> Option<String> {
    match v {
        Value::Str(s) => Some(s.clone()),
        other => other.as_i64().map(|i| i.to_string()),
    }
}

/// Parses a decoded `crashd_infos_kittiformat.pkl`: a list of dicts, one per object (`location` of 3 numbers) or
/// one per frame (`location` of shape `[n, 3]`, other keys of length n). `frame` may be a str (the format
/// description) or an int, `occluded` and `truncated` ints (the description) or floats (older output of this
/// crate's writer).
///
/// # Errors
/// [`IoError::Structure`] naming the list index and key that do not hold what the format describes, including a
/// negative size in `dimensions` and an `occluded` that is not an integer.
pub fn records_from_value(v: &Value, path: &Path) -> Result<Vec<CrashdRecord>, IoError> {
    let Value::List(items) = v else {
        return Err(IoError::structure(path, format!("top level: expected a list of dicts, found {}", v.kind())));
    };
    let mut out = Vec::new();
    for (i, it) in items.iter().enumerate() {
        let at = format!("[{i}]");
        if !matches!(it, Value::Dict(_)) {
            return Err(IoError::structure(path, format!("{at}: expected a dict, found {}", it.kind())));
        }
        let frame = it
            .get("frame")
            .and_then(frame_text)
            .ok_or_else(|| IoError::structure(path, format!("{at}: \"frame\" missing or not a str / int")))?;
        let locs = triple(it, "location", path, &at)?;
        let dims = triple(it, "dimensions", path, &at)?;
        if dims.len() != locs.len() {
            return Err(IoError::structure(path, format!("{at}: {} locations, {} dimensions", locs.len(), dims.len())));
        }
        let per = |key: &str| -> Result<Vec<f64>, IoError> {
            let Some(x) = it.get(key) else { return Ok(vec![0.0; locs.len()]) };
            if let Some(f) = x.as_f64().filter(|_| locs.len() == 1) {
                return Ok(vec![f]);
            }
            match x.as_f64_array() {
                Some((_, d)) if d.len() == locs.len() => Ok(d),
                _ => Err(IoError::structure(path, format!("{at}: {key:?} does not hold {} numbers", locs.len()))),
            }
        };
        let ry = if it.get("rotation_y").is_some() {
            per("rotation_y")?
        } else {
            return Err(IoError::structure(path, format!("{at}: \"rotation_y\" missing")));
        };
        if let Some(d) = dims.iter().find(|d| d.iter().any(|v| *v < 0.0)) {
            return Err(IoError::structure(path, format!("{at}: \"dimensions\" {d:?} has a negative size")));
        }
        let occ = per("occluded")?;
        if let Some(o) = occ.iter().find(|o| o.fract() != 0.0 || o.abs() > 1e6) {
            return Err(IoError::structure(path, format!("{at}: \"occluded\" {o} is not an integer state")));
        }
        let trunc = per("truncated")?;
        let types: Vec<String> = match it.get("type") {
            Some(Value::Str(s)) => vec![s.clone(); locs.len()],
            Some(x) => x.as_str_vec().filter(|v| v.len() == locs.len()).ok_or_else(|| {
                IoError::structure(path, format!("{at}: \"type\" is not a str or {} strs", locs.len()))
            })?,
            None => vec!["car".to_string(); locs.len()],
        };
        for k in 0..locs.len() {
            #[allow(clippy::cast_possible_truncation)]
            out.push(CrashdRecord {
                frame: frame.clone(),
                type_name: types[k].clone(),
                location: locs[k],
                dims_hwl: dims[k],
                rotation_y: ry[k],
                occluded: occ[k] as i32,
                truncated: trunc[k],
            });
        }
    }
    Ok(out)
}

/// The pickle value this crate writes for a list of records: one dict per object, plain Python types, with the
/// types of the format description: `frame` a str, `occluded` and `truncated` ints (a fractional `truncated`,
/// which [`crate::crashd::CrashdFolderWriter`] refuses, stays a float rather than be rounded).
#[must_use]
pub fn records_to_value(records: &[CrashdRecord]) -> Value {
    let s = |x: &str| Value::Str(x.to_string());
    let f3 = |a: [f64; 3]| Value::List(a.iter().map(|&x| Value::Float(x)).collect());
    Value::List(
        records
            .iter()
            .map(|r| {
                #[allow(clippy::cast_possible_truncation)]
                let truncated = if r.truncated.fract() == 0.0 && r.truncated.abs() < 1e15 {
                    Value::Int(r.truncated as i64)
                } else {
                    Value::Float(r.truncated)
                };
                Value::Dict(vec![
                    (s("frame"), s(&r.frame)),
                    (s("type"), s(&r.type_name)),
                    (s("location"), f3(r.location)),
                    (s("dimensions"), f3(r.dims_hwl)),
                    (s("rotation_y"), Value::Float(r.rotation_y)),
                    (s("occluded"), Value::Int(i64::from(r.occluded))),
                    (s("truncated"), truncated),
                ])
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_round_trip() {
        let b = Box3::new([12.0, -3.0, -0.9], [4.2, 1.8, 1.5], 2.8);
        let (back, resid) = box_from_corners(&corners_of(&b));
        assert!(resid < 1e-9);
        assert!((back.center - b.center).norm() < 1e-9 && (back.size - b.size).norm() < 1e-9);
        assert!(wrap_angle(back.yaw - b.yaw).abs() < 1e-9);
        let r = CrashdRecord::from_box("5", &b, 1, 0.0);
        let again = r.to_box(RotationConvention::KittiCamera, LocationConvention::Bottom);
        assert!((again.center - b.center).norm() < 1e-12 && wrap_angle(again.yaw - b.yaw).abs() < 1e-12);
    }

    fn record_dict(frame: Value, occluded: Value, truncated: Value, dims: [f64; 3]) -> Value {
        let s = |x: &str| Value::Str(x.to_string());
        let f3 = |a: [f64; 3]| Value::List(a.iter().map(|&x| Value::Float(x)).collect());
        Value::List(vec![Value::Dict(vec![
            (s("frame"), frame),
            (s("type"), s("car")),
            (s("location"), f3([10.0, 1.0, -1.7])),
            (s("dimensions"), f3(dims)),
            (s("rotation_y"), Value::Float(0.3)),
            (s("occluded"), occluded),
            (s("truncated"), truncated),
        ])])
    }

    #[test]
    fn writes_the_described_types_and_reads_old_ones() {
        let b = Box3::new([12.0, -3.0, -0.9], [4.2, 1.8, 1.5], 2.8);
        let recs = [CrashdRecord::from_box("7", &b, 0, 0.0), CrashdRecord::from_box("000123", &b, 1, 0.0)];
        let Value::List(items) = records_to_value(&recs) else { panic!("not a list") };
        for (it, frame) in items.iter().zip(["7", "000123"]) {
            assert_eq!(it.get("frame"), Some(&Value::Str(frame.to_string())));
            assert!(matches!(it.get("occluded"), Some(Value::Int(_))));
            assert_eq!(it.get("truncated"), Some(&Value::Int(0)));
        }
        // the old writer's types: int frame, float truncated (and a float occluded)
        let p = Path::new("old.pkl");
        let old = record_dict(Value::Int(7), Value::Float(1.0), Value::Float(0.0), [1.5, 1.6, 3.9]);
        let r = records_from_value(&old, p).unwrap();
        assert_eq!((r[0].frame.as_str(), r[0].occluded, r[0].truncated), ("7", 1, 0.0));
        let new = record_dict(Value::Str("7".into()), Value::Int(0), Value::Int(0), [1.5, 1.6, 3.9]);
        assert_eq!(records_from_value(&new, p).unwrap()[0].frame, "7");
    }

    #[test]
    fn negative_size_and_fractional_occlusion_are_errors() {
        let p = Path::new("bad.pkl");
        let neg = record_dict(Value::Str("1".into()), Value::Int(0), Value::Int(0), [1.5, -1.6, 3.9]);
        let e = records_from_value(&neg, p).unwrap_err().to_string();
        assert!(e.starts_with("bad.pkl: [0]: \"dimensions\"") && e.contains("negative size"), "{e}");
        let half = record_dict(Value::Str("1".into()), Value::Float(0.5), Value::Int(0), [1.5, 1.6, 3.9]);
        let e = records_from_value(&half, p).unwrap_err().to_string();
        assert!(e.contains("\"occluded\" 0.5 is not an integer"), "{e}");
    }
}
