//! OpenPCDet (`kitti_infos_*.pkl`, `*_dbinfos_*.pkl`) and mmdetection3d v1.x (`data_list` / `instances`) info
//! pickles: ground-truth boxes, point counts and annotations, for interop and as a cross-check of our own IO.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Point3, Vector3};
use vfield_geom::Box3;

use crate::pickle::{Value, read_pickle};
use crate::{CameraBox, CameraRig, IoError};

/// One frame of an info file.
#[derive(Debug, Clone, PartialEq)]
pub struct InfoFrame {
    /// Frame id (`lidar_idx` of OpenPCDet, `sample_idx` / `sample_id` of mmdetection3d, as text).
    pub id: String,
    /// The point-cloud file name when the info gives it.
    pub lidar_path: Option<String>,
    /// Floats per point (`num_features` / `num_pts_feats`).
    pub point_width: Option<usize>,
    /// Image `(width, height)`.
    pub image_size: Option<(u32, u32)>,
    /// Camera rig from the pickled P2 / R0_rect / Tr_velo_to_cam, when all three are present.
    pub rig: Option<CameraRig>,
    /// Objects, in file order.
    pub objects: Vec<InfoObject>,
}

/// One object of an info file.
#[derive(Debug, Clone, PartialEq)]
pub struct InfoObject {
    /// Class name (mmdetection3d labels are mapped through the dataset's class list; `DontCare` for -1).
    pub name: String,
    /// Truncation, when given.
    pub truncated: Option<f64>,
    /// Occlusion, when given.
    pub occluded: Option<i64>,
    /// Observation angle, when given.
    pub alpha: Option<f64>,
    /// 2D box `[x1, y1, x2, y2]`, when given.
    pub bbox2d: Option<[f64; 4]>,
    /// The KITTI camera box, when the file has one.
    pub camera_box: Option<CameraBox>,
    /// The LiDAR box (OpenPCDet `gt_boxes_lidar`; mmdetection3d LiDAR `bbox_3d`, bottom centre moved up by h/2).
    pub box_lidar: Option<Box3>,
    /// Points inside the box as the tool counted them (`num_points_in_gt` / `num_lidar_pts`); -1 for DontCare.
    pub num_points: Option<i64>,
    /// KITTI difficulty as the tool computed it.
    pub difficulty: Option<i64>,
}

struct Ctx<'a> {
    path: &'a Path,
}

impl Ctx<'_> {
    fn err(&self, at: &str, msg: impl std::fmt::Display) -> IoError {
        IoError::structure(self.path, format!("{at}: {msg}"))
    }
    fn get<'v>(&self, v: &'v Value, key: &str, at: &str) -> Result<&'v Value, IoError> {
        v.get(key).ok_or_else(|| self.err(at, format!("missing key {key:?} (found a {})", v.kind())))
    }
    fn rows(&self, v: &Value, cols: usize, at: &str) -> Result<Vec<Vec<f64>>, IoError> {
        let Some((shape, data)) = v.as_f64_array() else {
            return Err(self.err(at, format!("expected a numeric array, found {}", v.kind())));
        };
        let n = shape.first().copied().unwrap_or(0);
        let ok =
            (n == 0 && data.is_empty()) || (shape.len() == 2 && shape[1] == cols) || (cols == 1 && shape.len() == 1);
        if !ok {
            return Err(self.err(at, format!("expected shape [n, {cols}], found {shape:?}")));
        }
        Ok(data.chunks(cols).map(<[f64]>::to_vec).collect())
    }
    fn vec_n(&self, v: &Value, n: usize, at: &str) -> Result<Vec<f64>, IoError> {
        match v.as_f64_array() {
            Some((shape, d)) if d.len() == n && shape.iter().filter(|&&s| s != 1).count() <= 1 => Ok(d),
            Some((shape, _)) => Err(self.err(at, format!("expected {n} numbers, found shape {shape:?}"))),
            None => Err(self.err(at, format!("expected {n} numbers, found {}", v.kind()))),
        }
    }
    fn mat4(&self, v: &Value, at: &str) -> Result<Matrix4<f64>, IoError> {
        let Some((shape, d)) = v.as_f64_array() else { return Err(self.err(at, "expected a 4x4 matrix")) };
        match shape.as_slice() {
            [4, 4] => Ok(Matrix4::from_row_slice(&d)),
            [3, 4] => {
                let mut m = Matrix4::identity();
                m.fixed_view_mut::<3, 4>(0, 0).copy_from(&Matrix3x4::from_row_slice(&d));
                Ok(m)
            }
            [3, 3] => {
                let mut m = Matrix4::identity();
                m.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::from_row_slice(&d));
                Ok(m)
            }
            s => Err(self.err(at, format!("expected a 4x4 matrix, found shape {s:?}"))),
        }
    }
    fn rig(&self, p2: &Value, r0: &Value, tr: &Value, at: &str) -> Result<CameraRig, IoError> {
        let p2 = self.mat4(p2, &format!("{at}.P2"))?;
        let r0 = self.mat4(r0, &format!("{at}.R0_rect"))?;
        let tr = self.mat4(tr, &format!("{at}.Tr_velo_to_cam"))?;
        CameraRig::new(
            &r0.fixed_view::<3, 3>(0, 0).into_owned(),
            &tr.fixed_view::<3, 4>(0, 0).into_owned(),
            &p2.fixed_view::<3, 4>(0, 0).into_owned(),
        )
        .map_err(|_| IoError::SingularCalibration { path: self.path.to_path_buf() })
    }
}

fn id_text(v: &Value) -> Option<String> {
    match v {
        Value::Str(s) => Some(s.clone()),
        Value::Int(i) => Some(i.to_string()),
        other => other.as_i64().map(|i| i.to_string()),
    }
}

fn to_u32(x: f64) -> Option<u32> {
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    (x >= 0.0 && x <= f64::from(u32::MAX) && x.fract() == 0.0).then_some(x as u32)
}

/// Reads an info pickle of either tool.
///
/// # Errors
/// [`IoError`] from the pickle decoder, or [`IoError::Structure`] naming the key path that does not hold what the
/// tool writes there.
pub fn read_infos(path: &Path) -> Result<Vec<InfoFrame>, IoError> {
    infos_from_value(&read_pickle(path)?, path)
}

/// Interprets a decoded info pickle (`path` names it in errors).
///
/// # Errors
/// As [`read_infos`].
pub fn infos_from_value(v: &Value, path: &Path) -> Result<Vec<InfoFrame>, IoError> {
    let cx = Ctx { path };
    match v {
        Value::List(frames) => frames.iter().enumerate().map(|(i, f)| openpcdet_frame(&cx, f, i)).collect(),
        Value::Dict(_) if v.get("data_list").is_some() => mmdet_frames(&cx, v),
        other => {
            Err(cx
                .err("top level", format!("expected a list of infos or a dict with data_list, found {}", other.kind())))
        }
    }
}

fn openpcdet_frame(cx: &Ctx<'_>, f: &Value, i: usize) -> Result<InfoFrame, IoError> {
    let at = format!("infos[{i}]");
    let pc = cx.get(f, "point_cloud", &at)?;
    let id = id_text(cx.get(pc, "lidar_idx", &format!("{at}.point_cloud"))?)
        .ok_or_else(|| cx.err(&format!("{at}.point_cloud.lidar_idx"), "not a str or int"))?;
    let point_width = pc.get("num_features").and_then(Value::as_i64).and_then(|n| usize::try_from(n).ok());
    let image_size =
        f.get("image").and_then(|im| im.get("image_shape")).and_then(Value::as_f64_array).and_then(|(_, d)| {
            match d.as_slice() {
                [h, w] => Some((to_u32(*w)?, to_u32(*h)?)),
                _ => None,
            }
        });
    let rig = match f.get("calib") {
        Some(c) => {
            let at = format!("{at}.calib");
            Some(cx.rig(cx.get(c, "P2", &at)?, cx.get(c, "R0_rect", &at)?, cx.get(c, "Tr_velo_to_cam", &at)?, &at)?)
        }
        None => None,
    };
    let objects = match f.get("annos") {
        Some(a) => openpcdet_annos(cx, a, &format!("{at}.annos"))?,
        None => Vec::new(),
    };
    Ok(InfoFrame { id, lidar_path: None, point_width, image_size, rig, objects })
}

fn openpcdet_annos(cx: &Ctx<'_>, a: &Value, at: &str) -> Result<Vec<InfoObject>, IoError> {
    let k = |key: &str| format!("{at}.{key}");
    let names = cx.get(a, "name", at)?.as_str_vec().ok_or_else(|| cx.err(&k("name"), "expected an array of str"))?;
    let n = names.len();
    let opt_rows = |key: &str, cols: usize| -> Result<Option<Vec<Vec<f64>>>, IoError> {
        match a.get(key) {
            None => Ok(None),
            Some(v) => {
                let r = cx.rows(v, cols, &k(key))?;
                Ok(Some(r))
            }
        }
    };
    let check_len = |key: &str, r: &Option<Vec<Vec<f64>>>, want: usize| -> Result<(), IoError> {
        match r {
            Some(r) if r.len() != want => Err(cx.err(&k(key), format!("{} rows for {want} objects", r.len()))),
            _ => Ok(()),
        }
    };
    let trunc = opt_rows("truncated", 1)?;
    let occ = opt_rows("occluded", 1)?;
    let alpha = opt_rows("alpha", 1)?;
    let bbox = opt_rows("bbox", 4)?;
    let dims = opt_rows("dimensions", 3)?;
    let loc = opt_rows("location", 3)?;
    let ry = opt_rows("rotation_y", 1)?;
    let diff = opt_rows("difficulty", 1)?;
    let npts = opt_rows("num_points_in_gt", 1)?;
    let lidar = opt_rows("gt_boxes_lidar", 7)?;
    for (key, r) in [("truncated", &trunc), ("occluded", &occ), ("alpha", &alpha), ("bbox", &bbox)] {
        check_len(key, r, n)?;
    }
    for (key, r) in [("dimensions", &dims), ("location", &loc), ("rotation_y", &ry)] {
        check_len(key, r, n)?;
    }
    // gt_boxes_lidar covers the objects other than DontCare, which OpenPCDet sorts last.
    let n_care = names.iter().filter(|s| s.as_str() != "DontCare").count();
    check_len("gt_boxes_lidar", &lidar, n_care)?;
    let pick = |r: &Option<Vec<Vec<f64>>>, i: usize| r.as_ref().and_then(|r| r.get(i)).cloned();
    let mut out = Vec::with_capacity(n);
    for (i, name) in names.into_iter().enumerate() {
        let camera_box = match (pick(&dims, i), pick(&loc, i), pick(&ry, i)) {
            (Some(d), Some(l), Some(r)) => Some(CameraBox {
                location: Point3::new(l[0], l[1], l[2]),
                // OpenPCDet stores dimensions as (l, h, w)
                dims_hwl: Vector3::new(d[1], d[2], d[0]),
                rotation_y: r[0],
            }),
            _ => None,
        };
        #[allow(clippy::cast_possible_truncation)]
        out.push(InfoObject {
            name,
            truncated: pick(&trunc, i).map(|r| r[0]),
            occluded: pick(&occ, i).map(|r| r[0] as i64),
            alpha: pick(&alpha, i).map(|r| r[0]),
            bbox2d: pick(&bbox, i).map(|r| [r[0], r[1], r[2], r[3]]),
            camera_box,
            box_lidar: pick(&lidar, i).map(|r| Box3::from_array([r[0], r[1], r[2], r[3], r[4], r[5], r[6]])),
            num_points: pick(&npts, i).map(|r| r[0] as i64),
            difficulty: pick(&diff, i).map(|r| r[0] as i64),
        });
    }
    Ok(out)
}

const KITTI_MMDET_CLASSES: [&str; 8] =
    ["Pedestrian", "Cyclist", "Car", "Van", "Truck", "Person_sitting", "Tram", "Misc"];
const WAYMO_MMDET_CLASSES: [&str; 3] = ["Car", "Pedestrian", "Cyclist"];

fn mmdet_frames(cx: &Ctx<'_>, v: &Value) -> Result<Vec<InfoFrame>, IoError> {
    let meta = v.get("metainfo");
    let dataset = meta
        .and_then(|m| m.get("dataset").or_else(|| m.get("DATASET")))
        .and_then(Value::as_str)
        .unwrap_or("")
        .to_ascii_lowercase();
    let waymo = dataset.contains("waymo");
    // Class names: the file's own `categories` {name: label} when present, else the tool's defaults.
    let mut classes: Vec<String> = if waymo {
        WAYMO_MMDET_CLASSES.map(String::from).to_vec()
    } else {
        KITTI_MMDET_CLASSES.map(String::from).to_vec()
    };
    if let Some(Value::Dict(items)) = meta.and_then(|m| m.get("categories")) {
        let mut named: Vec<(i64, String)> =
            items.iter().filter_map(|(k, x)| Some((x.as_i64()?, k.as_str()?.to_string()))).collect();
        named.sort();
        if !named.is_empty() {
            classes = named.into_iter().map(|(_, s)| s).collect();
        }
    }
    let Some(Value::List(list)) = v.get("data_list") else {
        return Err(cx.err("data_list", "expected a list"));
    };
    let mut out = Vec::with_capacity(list.len());
    for (i, f) in list.iter().enumerate() {
        let at = format!("data_list[{i}]");
        let id = f
            .get("sample_idx")
            .or_else(|| f.get("sample_id"))
            .and_then(id_text)
            .ok_or_else(|| cx.err(&at, "missing sample_idx / sample_id"))?;
        let lp = f.get("lidar_points");
        let lidar_path = lp.and_then(|l| l.get("lidar_path")).and_then(Value::as_str).map(str::to_string);
        let point_width =
            lp.and_then(|l| l.get("num_pts_feats")).and_then(Value::as_i64).and_then(|n| usize::try_from(n).ok());
        let cam = f.get("images").and_then(|im| im.get("CAM2").or_else(|| im.get("CAM_FRONT")));
        let image_size = cam.and_then(|c| {
            let w = to_u32(c.get("width")?.as_f64()?)?;
            let h = to_u32(c.get("height")?.as_f64()?)?;
            Some((w, h))
        });
        let rig = match (
            cam.and_then(|c| c.get("cam2img")),
            f.get("images").and_then(|im| im.get("R0_rect")),
            lp.and_then(|l| l.get("Tr_velo_to_cam")),
        ) {
            (Some(p2), Some(r0), Some(tr)) => Some(cx.rig(p2, r0, tr, &at)?),
            _ => None,
        };
        let mut objects = Vec::new();
        if let Some(Value::List(inst)) = f.get("instances") {
            for (j, o) in inst.iter().enumerate() {
                objects.push(mmdet_instance(cx, o, &format!("{at}.instances[{j}]"), &classes, waymo)?);
            }
        }
        out.push(InfoFrame { id, lidar_path, point_width, image_size, rig, objects });
    }
    Ok(out)
}

fn mmdet_instance(cx: &Ctx<'_>, o: &Value, at: &str, classes: &[String], waymo: bool) -> Result<InfoObject, IoError> {
    let label = o.get("bbox_label_3d").or_else(|| o.get("bbox_label")).and_then(Value::as_i64).unwrap_or(-1);
    let name = usize::try_from(label)
        .ok()
        .and_then(|l| classes.get(l).cloned())
        .unwrap_or_else(|| if label < 0 { "DontCare".to_string() } else { format!("label_{label}") });
    let b3 = match o.get("bbox_3d") {
        Some(v) => Some(cx.vec_n(v, 7, &format!("{at}.bbox_3d"))?),
        None => None,
    };
    let (camera_box, box_lidar) = match b3 {
        Some(b) if waymo => {
            // mmdetection3d LiDAR boxes: bottom centre, (l, w, h), yaw about +z.
            (None, Some(Box3::new([b[0], b[1], b[2] + 0.5 * b[5]], [b[3], b[4], b[5]], b[6])))
        }
        Some(b) => (
            // mmdetection3d camera boxes: bottom centre, (l, h, w), rotation_y.
            Some(CameraBox {
                location: Point3::new(b[0], b[1], b[2]),
                dims_hwl: Vector3::new(b[4], b[5], b[3]),
                rotation_y: b[6],
            }),
            None,
        ),
        None => (None, None),
    };
    let bbox2d = o.get("bbox").and_then(Value::as_f64_array).and_then(|(_, d)| match d.as_slice() {
        [a, b, c, e] => Some([*a, *b, *c, *e]),
        _ => None,
    });
    Ok(InfoObject {
        name,
        truncated: o.get("truncated").and_then(Value::as_f64),
        occluded: o.get("occluded").and_then(Value::as_i64),
        alpha: o.get("alpha").and_then(Value::as_f64),
        bbox2d,
        camera_box,
        box_lidar,
        num_points: o.get("num_lidar_pts").and_then(Value::as_i64),
        difficulty: o.get("difficulty").and_then(Value::as_i64),
    })
}

/// One entry of an OpenPCDet / mmdetection3d GT database info (`*_dbinfos_train.pkl`).
#[derive(Debug, Clone, PartialEq)]
pub struct DbInfo {
    /// Class name.
    pub name: String,
    /// The points file, relative to the dataset root.
    pub path: String,
    /// Frame id.
    pub image_idx: String,
    /// Index of the object in its frame.
    pub gt_idx: i64,
    /// The box in the LiDAR frame as the tool stores it (OpenPCDet: centre; mmdetection3d: bottom centre).
    pub box3d_lidar: [f64; 7],
    /// Points in the box.
    pub num_points_in_gt: i64,
    /// Difficulty.
    pub difficulty: i64,
}

/// Reads a GT-database info pickle: a dict from class name to a list of entries.
///
/// # Errors
/// As [`read_infos`].
pub fn read_dbinfos(path: &Path) -> Result<Vec<DbInfo>, IoError> {
    dbinfos_from_value(&read_pickle(path)?, path)
}

/// Interprets a decoded GT-database info pickle (`path` names it in errors).
///
/// # Errors
/// [`IoError::Structure`] naming the class, entry and key that do not hold what OpenPCDet writes.
pub fn dbinfos_from_value(v: &Value, path: &Path) -> Result<Vec<DbInfo>, IoError> {
    let cx = Ctx { path };
    let Value::Dict(classes) = v else {
        return Err(cx.err("top level", format!("expected a dict, found {}", v.kind())));
    };
    let mut out = Vec::new();
    for (k, list) in classes {
        let cls = k.as_str().unwrap_or("?");
        let Value::List(entries) = list else { return Err(cx.err(cls, "expected a list")) };
        for (i, e) in entries.iter().enumerate() {
            let at = format!("{cls}[{i}]");
            let b = cx.vec_n(cx.get(e, "box3d_lidar", &at)?, 7, &format!("{at}.box3d_lidar"))?;
            let s = |key: &str| -> Result<String, IoError> {
                id_text(cx.get(e, key, &at)?).ok_or_else(|| cx.err(&format!("{at}.{key}"), "not a str or int"))
            };
            let int = |key: &str| -> Result<i64, IoError> {
                cx.get(e, key, &at)?.as_i64().ok_or_else(|| cx.err(&format!("{at}.{key}"), "not an integer"))
            };
            out.push(DbInfo {
                name: s("name")?,
                path: s("path")?,
                image_idx: s("image_idx")?,
                gt_idx: int("gt_idx")?,
                box3d_lidar: [b[0], b[1], b[2], b[3], b[4], b[5], b[6]],
                num_points_in_gt: int("num_points_in_gt")?,
                difficulty: int("difficulty")?,
            });
        }
    }
    Ok(out)
}
