//! KITTI object calibration files (`calib/NNNNNN.txt`: P0-P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo).
//! Only the keys a frame is used for are required (P2, R0_rect, Tr_velo_to_cam); P0, P1, P3 and Tr_imu_to_velo
//! are kept when present. The parser is the only place that spells the KITTI names; the rest of the code sees
//! `a_from_b` transforms.

use std::path::Path;

use crate::IoError;
use crate::camera::{CameraRig, SingularCalibration};
use crate::label::{fields_with_columns, parse_f64};
use nalgebra::{Matrix3, Matrix3x4};

/// The calibration of one KITTI frame. Built only through [`parse_calib`] / [`Calib::new`] /
/// [`Calib::from_p2`], which check that the LiDAR-to-camera transform is invertible, so [`Calib::rig`] cannot fail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calib {
    /// `P2`, the only projection this crate uses.
    p2: Matrix3x4<f64>,
    /// `P0`, `P1`, `P3` when known (a file may omit them).
    p013: [Option<Matrix3x4<f64>>; 3],
    rect_from_cam: Matrix3<f64>,
    cam_from_velo: Matrix3x4<f64>,
    velo_from_imu: Option<Matrix3x4<f64>>,
    rig: CameraRig,
}

impl Calib {
    /// Builds a calibration from `P0`..`P3`, `R0_rect` (`rect_from_cam`), `Tr_velo_to_cam` (`cam_from_velo`) and
    /// the optional `Tr_imu_to_velo` (`velo_from_imu`).
    ///
    /// # Errors
    /// [`SingularCalibration`] when `R0_rect * Tr_velo_to_cam` is not invertible.
    pub fn new(
        p: [Matrix3x4<f64>; 4],
        rect_from_cam: Matrix3<f64>,
        cam_from_velo: Matrix3x4<f64>,
        velo_from_imu: Option<Matrix3x4<f64>>,
    ) -> Result<Self, SingularCalibration> {
        let [p0, p1, p2, p3] = p;
        Self::with_projections(p2, [Some(p0), Some(p1), Some(p3)], rect_from_cam, cam_from_velo, velo_from_imu)
    }

    /// Builds a calibration from the three matrices a frame needs: `P2` (`image_from_rect`), `R0_rect`
    /// (`rect_from_cam`) and `Tr_velo_to_cam` (`cam_from_velo`), plus the optional `Tr_imu_to_velo`; `P0`, `P1`
    /// and `P3` are then unknown ([`Calib::p`] gives `None` for them).
    ///
    /// # Errors
    /// [`SingularCalibration`] when `R0_rect * Tr_velo_to_cam` is not invertible.
    pub fn from_p2(
        p2: Matrix3x4<f64>,
        rect_from_cam: Matrix3<f64>,
        cam_from_velo: Matrix3x4<f64>,
        velo_from_imu: Option<Matrix3x4<f64>>,
    ) -> Result<Self, SingularCalibration> {
        Self::with_projections(p2, [None; 3], rect_from_cam, cam_from_velo, velo_from_imu)
    }

    fn with_projections(
        p2: Matrix3x4<f64>,
        p013: [Option<Matrix3x4<f64>>; 3],
        rect_from_cam: Matrix3<f64>,
        cam_from_velo: Matrix3x4<f64>,
        velo_from_imu: Option<Matrix3x4<f64>>,
    ) -> Result<Self, SingularCalibration> {
        let rig = CameraRig::new(&rect_from_cam, &cam_from_velo, &p2)?;
        Ok(Self { p2, p013, rect_from_cam, cam_from_velo, velo_from_imu, rig })
    }

    /// A nominal KITTI calibration: the mean KITTI camera intrinsics (P2 of the 2011-09-26 drives), `R0_rect = I`
    /// and the ideal axis permutation between the LiDAR and camera frames, with the camera 0.27 m ahead of and
    /// 0.08 m below the LiDAR. Used where a dataset has no calibration (CrashD, simulated data) but camera boxes
    /// and 2D boxes are still wanted.
    #[must_use]
    pub fn nominal_kitti() -> Self {
        let (f, cx, cy) = (721.5377, 609.5593, 172.854);
        let p0 = Matrix3x4::new(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0);
        let mut p2 = p0;
        p2[(0, 3)] = 44.85728;
        p2[(1, 3)] = 0.2163791;
        p2[(2, 3)] = 0.002745884;
        let mut p1 = p0;
        p1[(0, 3)] = -387.5744;
        let mut p3 = p2;
        p3[(0, 3)] = -339.5242;
        // camera x = -velo y, camera y = -velo z, camera z = velo x; translation as in KITTI (about -0.27 m in z).
        let cam_from_velo = Matrix3x4::new(0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, -0.08, 1.0, 0.0, 0.0, -0.27);
        // The permutation is orthonormal: it cannot be singular, so fall through to the identity rig never happens.
        match Self::new([p0, p1, p2, p3], Matrix3::identity(), cam_from_velo, None) {
            Ok(c) => c,
            Err(_) => unreachable_rig(),
        }
    }

    /// The camera rig (LiDAR <-> rectified camera <-> image of camera 2).
    #[must_use]
    pub fn rig(&self) -> CameraRig {
        self.rig
    }

    /// Projection matrix `P<i>` (i in 0..4): always `Some` for `P2`; `None` for `P0`, `P1`, `P3` when the file
    /// did not have them, and for `i > 3`.
    #[must_use]
    pub fn p(&self, i: usize) -> Option<Matrix3x4<f64>> {
        match i {
            0 | 1 => self.p013[i],
            2 => Some(self.p2),
            3 => self.p013[2],
            _ => None,
        }
    }

    /// `P2`, the left colour camera (`image_from_rect`).
    #[must_use]
    pub fn p2(&self) -> Matrix3x4<f64> {
        self.p2
    }

    /// `R0_rect`.
    #[must_use]
    pub fn rect_from_cam(&self) -> Matrix3<f64> {
        self.rect_from_cam
    }

    /// `Tr_velo_to_cam`.
    #[must_use]
    pub fn cam_from_velo(&self) -> Matrix3x4<f64> {
        self.cam_from_velo
    }

    /// `Tr_imu_to_velo`, when the file has it.
    #[must_use]
    pub fn velo_from_imu(&self) -> Option<Matrix3x4<f64>> {
        self.velo_from_imu
    }

    /// The same calibration for a LiDAR frame whose origin is `dz` metres higher (every point's z lowered by `dz`,
    /// as the transfer transform does): camera coordinates, 2D projections and camera boxes of the scene stay what
    /// they were, so boxes written through it land where the labels of the original frame are.
    #[must_use]
    pub fn with_lidar_lowered(&self, dz: f64) -> Self {
        let mut cam_from_velo = self.cam_from_velo;
        for r in 0..3 {
            cam_from_velo[(r, 3)] += cam_from_velo[(r, 2)] * dz;
        }
        let velo_from_imu = self.velo_from_imu.map(|mut m| {
            m[(2, 3)] -= dz;
            m
        });
        // A translation of the LiDAR frame keeps `R0_rect * Tr_velo_to_cam` invertible.
        match Self::with_projections(self.p2, self.p013, self.rect_from_cam, cam_from_velo, velo_from_imu) {
            Ok(c) => c,
            Err(_) => *self,
        }
    }

    /// The calibration as KITTI text, readable by [`parse_calib`]: `P0`-`P3` (those known), `R0_rect`,
    /// `Tr_velo_to_cam`, and `Tr_imu_to_velo` when known (7 lines for a complete calibration).
    #[must_use]
    pub fn to_kitti_text(&self) -> String {
        fn row(name: &str, vals: impl Iterator<Item = f64>) -> String {
            let v: Vec<String> = vals.map(|x| format!("{x:e}")).collect();
            format!("{name}: {}\n", v.join(" "))
        }
        let m34 = |m: Matrix3x4<f64>| (0..3).flat_map(move |r| (0..4).map(move |c| m[(r, c)]));
        let mut s = String::new();
        for i in 0..4 {
            if let Some(p) = self.p(i) {
                s.push_str(&row(&format!("P{i}"), m34(p)));
            }
        }
        let r = self.rect_from_cam;
        s.push_str(&row("R0_rect", (0..3).flat_map(|i| (0..3).map(move |j| r[(i, j)]))));
        s.push_str(&row("Tr_velo_to_cam", m34(self.cam_from_velo)));
        if let Some(m) = self.velo_from_imu {
            s.push_str(&row("Tr_imu_to_velo", m34(m)));
        }
        s
    }
}

// A separate cold function so `nominal_kitti` stays panic-free by construction: the identity-rotation rig.
#[cold]
fn unreachable_rig() -> Calib {
    let id = Matrix3x4::identity();
    let rig = CameraRig {
        rect_from_velo: nalgebra::Matrix4::identity(),
        velo_from_rect: nalgebra::Matrix4::identity(),
        image_from_rect: id,
    };
    Calib {
        p2: id,
        p013: [Some(id); 3],
        rect_from_cam: Matrix3::identity(),
        cam_from_velo: id,
        velo_from_imu: None,
        rig,
    }
}

/// Parses the text of a KITTI calibration file (`KEY: numbers` per line). Also accepts the raw-data spellings
/// `R_rect`, `Tr_velo_cam`, `Tr_imu_velo`, and the Waymo conversion's `Tr_velo_to_cam_0` (front camera; `P4` and
/// the other cameras' transforms are ignored). Required are only the keys a frame is used for: `P2`, `R0_rect` and
/// `Tr_velo_to_cam`; `P0`, `P1`, `P3` and `Tr_imu_to_velo` are optional (kept when present, checked when present).
///
/// # Errors
/// [`IoError::MissingKey`], [`IoError::Columns`] (wrong number of values), [`IoError::Number`],
/// [`IoError::Text`] (a line without `KEY:` or a duplicate key), [`IoError::SingularCalibration`].
pub fn parse_calib(text: &str, path: &Path) -> Result<Calib, IoError> {
    let mut p: [Option<Matrix3x4<f64>>; 4] = [None; 4];
    let mut r0: Option<Matrix3<f64>> = None;
    let mut tr: Option<Matrix3x4<f64>> = None;
    let mut imu: Option<Matrix3x4<f64>> = None;
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let f = fields_with_columns(line);
        let Some(&(col, key)) = f.first() else { continue };
        let Some(key) = key.strip_suffix(':') else {
            return Err(IoError::Text {
                path: path.to_path_buf(),
                line: ln,
                column: col,
                msg: format!("expected `KEY:` at the start of the line, found {key:?}"),
            });
        };
        let want = match key {
            "R0_rect" | "R_rect" => 9,
            "P0" | "P1" | "P2" | "P3" | "Tr_velo_to_cam" | "Tr_velo_cam" | "Tr_velo_to_cam_0" | "Tr_imu_to_velo"
            | "Tr_imu_velo" => 12,
            // Unknown keys (Tr_cam_to_road in some conversions...) are ignored, not errors.
            _ => continue,
        };
        let vals = &f[1..];
        if vals.len() != want {
            return Err(IoError::Columns {
                path: path.to_path_buf(),
                line: ln,
                expected: format!("{} (key + {want} values)", want + 1),
                found: f.len(),
            });
        }
        let mut v = [0.0; 12];
        for (k, field) in vals.iter().enumerate() {
            v[k] = parse_f64(*field, ln, path)?;
        }
        let m34 = Matrix3x4::from_row_slice(&v);
        let slot_dup = |taken: bool| -> Result<(), IoError> {
            if taken {
                Err(IoError::Text {
                    path: path.to_path_buf(),
                    line: ln,
                    column: col,
                    msg: format!("duplicate key {key}"),
                })
            } else {
                Ok(())
            }
        };
        match key {
            "R0_rect" | "R_rect" => {
                slot_dup(r0.is_some())?;
                r0 = Some(Matrix3::from_row_slice(&v[..9]));
            }
            // The Waymo KITTI-format conversion has one transform per camera; `_0` is the front camera of label_0.
            "Tr_velo_to_cam" | "Tr_velo_cam" | "Tr_velo_to_cam_0" => {
                slot_dup(tr.is_some())?;
                tr = Some(m34);
            }
            "Tr_imu_to_velo" | "Tr_imu_velo" => {
                slot_dup(imu.is_some())?;
                imu = Some(m34);
            }
            _ => {
                let idx = usize::from(key.as_bytes()[1] - b'0');
                slot_dup(p[idx].is_some())?;
                p[idx] = Some(m34);
            }
        }
    }
    let missing = |k: &str| IoError::MissingKey { path: path.to_path_buf(), key: k.to_string() };
    let p2 = p[2].ok_or_else(|| missing("P2"))?;
    let r0 = r0.ok_or_else(|| missing("R0_rect"))?;
    let tr = tr.ok_or_else(|| missing("Tr_velo_to_cam"))?;
    Calib::with_projections(p2, [p[0], p[1], p[3]], r0, tr, imu)
        .map_err(|_| IoError::SingularCalibration { path: path.to_path_buf() })
}

/// Reads and parses a KITTI calibration file.
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`], else as [`parse_calib`].
pub fn read_calib_file(path: &Path) -> Result<Calib, IoError> {
    let text = crate::error::read_text(path)?;
    parse_calib(&text, path)
}

/// Writes a calibration as KITTI text (7 lines, or 6 without `Tr_imu_to_velo`), atomically.
///
/// # Errors
/// [`IoError::Os`] from the write.
pub fn write_calib_file(path: &Path, calib: &Calib) -> Result<(), IoError> {
    crate::write_atomic(path, calib.to_kitti_text().as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\nP2: 700 0 600 45 0 700 170 0.2 0 0 1 0.003\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\nTr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0\n";

    #[test]
    fn parses_and_round_trips() {
        let c = parse_calib(TEXT, Path::new("c")).unwrap();
        assert_eq!(c.p2()[(0, 2)], 600.0);
        let again = parse_calib(&c.to_kitti_text(), Path::new("c")).unwrap();
        assert_eq!(c, again);
        let n = Calib::nominal_kitti();
        assert_eq!(parse_calib(&n.to_kitti_text(), Path::new("n")).unwrap(), n);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("calib/000000.txt");
        write_calib_file(&p, &c).unwrap();
        assert_eq!(read_calib_file(&p).unwrap(), c);
    }

    #[test]
    fn errors() {
        let no_tr: String = TEXT.lines().filter(|l| !l.starts_with("Tr_velo")).map(|l| format!("{l}\n")).collect();
        assert!(
            matches!(parse_calib(&no_tr, Path::new("c")), Err(IoError::MissingKey { key, .. }) if key == "Tr_velo_to_cam")
        );
        let short = TEXT.replace("R0_rect: 1 0 0 0 1 0 0 0 1", "R0_rect: 1 0 0");
        assert!(matches!(parse_calib(&short, Path::new("c")), Err(IoError::Columns { line: 5, .. })));
        let bad = TEXT.replace("P2: 700", "P2: 7x0");
        assert_eq!(
            parse_calib(&bad, Path::new("c")).unwrap_err().to_string(),
            "c:3:5: expected a finite number: \"7x0\""
        );
        let sing = TEXT.replace("Tr_velo_to_cam: 0 -1 0", "Tr_velo_to_cam: 0 0 0");
        assert!(matches!(parse_calib(&sing, Path::new("c")), Err(IoError::SingularCalibration { .. })));
        let no_imu: String = TEXT.lines().filter(|l| !l.starts_with("Tr_imu")).map(|l| format!("{l}\n")).collect();
        assert!(parse_calib(&no_imu, Path::new("c")).unwrap().velo_from_imu().is_none());
    }

    #[test]
    fn only_p2_r0_and_tr_are_required() {
        let keep = |keys: &[&str]| -> String {
            TEXT.lines().filter(|l| keys.iter().any(|k| l.starts_with(k))).map(|l| format!("{l}\n")).collect()
        };
        let minimal = keep(&["P2:", "R0_rect:", "Tr_velo_to_cam:"]);
        let c = parse_calib(&minimal, Path::new("c")).unwrap();
        let full = parse_calib(TEXT, Path::new("c")).unwrap();
        assert_eq!(c.rig(), full.rig());
        assert_eq!(c.p2(), full.p2());
        assert_eq!((c.p(0), c.p(1), c.p(3), c.p(4)), (None, None, None, None));
        assert_eq!(full.p(3).map(|m| m[(0, 0)]), Some(1.0));
        // what is written is what was read: a round trip keeps the missing keys missing
        let text = c.to_kitti_text();
        assert_eq!(text.lines().count(), 3);
        assert_eq!(parse_calib(&text, Path::new("c")).unwrap(), c);
        let from_parts = Calib::from_p2(full.p2(), full.rect_from_cam(), full.cam_from_velo(), None).unwrap();
        assert_eq!(from_parts, c);
        // each of the three is still required, by name
        for (drop, key) in [("P2:", "P2"), ("R0_rect:", "R0_rect"), ("Tr_velo_to_cam:", "Tr_velo_to_cam")] {
            let text: String = minimal.lines().filter(|l| !l.starts_with(drop)).map(|l| format!("{l}\n")).collect();
            let e = parse_calib(&text, Path::new("c")).unwrap_err();
            assert!(matches!(&e, IoError::MissingKey { key: k, .. } if k == key), "{e}");
        }
        // an optional key that is present is still checked
        let bad = TEXT.replace("P1: 1 0 0", "P1: 1 0");
        assert!(matches!(parse_calib(&bad, Path::new("c")), Err(IoError::Columns { line: 2, .. })));
    }

    /// Found by the mutation fuzzer (tests/mutation_fuzz.rs): a finite but huge Tr_velo_to_cam whose inverse
    /// overflows to NaN was accepted, and every LiDAR box of the frame would have been NaN.
    #[test]
    fn overflowing_inverse_is_singular() {
        for tr in ["0 -1 1e301 0 0 0 -1 7e10 1 0 0 -0.27", "1e200 0 0 0 0 1e200 0 0 0 0 1e200 0"] {
            let text = TEXT.replace("0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27", tr);
            assert!(text.contains(tr));
            let r = parse_calib(&text, Path::new("c"));
            assert!(matches!(r, Err(IoError::SingularCalibration { .. })), "{tr}: {r:?}");
        }
    }
}
