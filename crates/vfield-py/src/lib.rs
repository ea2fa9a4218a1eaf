//! # vfield-py
//!
//! The extension module `vfield._vfield` of the `vfield` Python package: [`vfield_bank::FieldBank`] on numpy
//! arrays, and the two helpers a data loader needs around it: a KITTI label's LiDAR boxes ([`kitti_boxes`], by
//! crashd-io's reader) and the points inside boxes ([`points_in_boxes`], vfield-geom's test). The Python side (`python/vfield/`) re-exports it and adds the OpenPCDet and mmdetection3d plug-ins.
//!
//! Every call copies its inputs out of the numpy arrays while it holds the GIL, releases the GIL for the work
//! (`Python::detach`), and builds the output arrays when it holds it again, so DataLoader threads run side by
//! side and no Rust code reads memory that Python may change meanwhile. Every error is a Python exception
//! carrying the Rust error's message: `OSError` (or `FileNotFoundError`) for the file system, `vfield.VfieldError`
//! (a `ValueError`) for a bad bank file or bad arguments; nothing panics across the boundary.
//!
//! Box formats are named, never guessed ([`BoxFormat`]): OpenPCDet's `[x, y, z, dx, dy, dz, heading]` with z the
//! box's gravity centre, and mmdetection3d 1.x `LiDARInstance3DBoxes`, the same seven numbers with z the bottom
//! centre (origin `(0.5, 0.5, 0)`). Both frames are the LiDAR frame (x forward, y left, z up; heading 0 along +x,
//! counter-clockwise positive), which is also `vfield_geom::Box3`'s.

use std::hash::{BuildHasher, Hasher};
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use numpy::ndarray::{Array2, ArrayView2, ArrayViewD};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray2, PyArray4, PyArrayLike1, PyArrayLike2, PyArrayLikeDyn, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use vfield_bank::{BankError, BankMeta, ObjectPolicy, ScenePolicy};
use vfield_geom::field::Lattice;
use vfield_geom::rng::SplitMix64;
use vfield_geom::{Bins, Box3, FieldParams, VectorField};

pyo3::create_exception!(
    vfield,
    VfieldError,
    PyValueError,
    "A bad bank file, bank, or argument; the message is the Rust error's, cause included."
);

/// The message of an error with its causes, `a: b: c`, skipping a cause its parent already spells out.
fn chain(e: &dyn std::error::Error) -> String {
    let mut msg = e.to_string();
    let mut cur = e.source();
    while let Some(s) = cur {
        let part = s.to_string();
        if !msg.contains(&part) {
            msg.push_str(": ");
            msg.push_str(&part);
        }
        cur = s.source();
    }
    msg
}

fn bank_err(e: &BankError) -> PyErr {
    match e {
        BankError::Os { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(chain(e))
        }
        BankError::Os { .. } => PyOSError::new_err(chain(e)),
        _ => VfieldError::new_err(chain(e)),
    }
}

fn value_err(msg: impl Into<String>) -> PyErr {
    VfieldError::new_err(msg.into())
}

/// How a `[M, 7]` box array is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoxFormat {
    /// OpenPCDet `gt_boxes`: `[x, y, z, dx, dy, dz, heading]`, z the gravity centre.
    OpenPcdet,
    /// mmdetection3d 1.x `LiDARInstance3DBoxes`: `[x, y, z, x_size, y_size, z_size, yaw]`, z the bottom centre.
    Mmdet3d,
}

impl BoxFormat {
    fn parse(name: &str) -> PyResult<Self> {
        match name {
            "openpcdet" => Ok(Self::OpenPcdet),
            "mmdet3d" => Ok(Self::Mmdet3d),
            other => Err(value_err(format!(
                "box_format {other:?}: expected \"openpcdet\" (z at the gravity centre) or \"mmdet3d\" \
                 (mmdet3d 1.x LiDAR boxes, z at the bottom centre)"
            ))),
        }
    }

    /// The box of one row.
    fn to_box(self, r: [f64; 7]) -> Box3 {
        let z = match self {
            Self::OpenPcdet => r[2],
            Self::Mmdet3d => r[2] + 0.5 * r[5],
        };
        Box3::new([r[0], r[1], z], [r[3], r[4], r[5]], r[6])
    }
}

impl BoxFormat {
    /// The row of one box (the inverse of [`Self::to_box`]).
    fn row_of(self, b: &Box3) -> [f64; 7] {
        let z = match self {
            Self::OpenPcdet => b.center.z,
            Self::Mmdet3d => b.center.z - 0.5 * b.size.z,
        };
        [b.center.x, b.center.y, z, b.size.x, b.size.y, b.size.z, b.yaw]
    }
}

fn io_err(e: &crashd_io::IoError) -> PyErr {
    match e {
        crashd_io::IoError::Missing { .. } => PyFileNotFoundError::new_err(chain(e)),
        crashd_io::IoError::Os { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(chain(e))
        }
        crashd_io::IoError::Os { .. } => PyOSError::new_err(chain(e)),
        _ => VfieldError::new_err(chain(e)),
    }
}

/// The boxes of a `[M, 7]` array (any float dtype), checked: finite, positive sizes.
fn boxes_of(arr: ArrayView2<'_, f64>, format: BoxFormat) -> PyResult<Vec<Box3>> {
    if arr.ncols() != 7 {
        return Err(value_err(format!("boxes have shape {:?}, expected [M, 7]", arr.shape())));
    }
    arr.rows()
        .into_iter()
        .enumerate()
        .map(|(i, row)| {
            let r: [f64; 7] = std::array::from_fn(|c| row[c]);
            if !r.iter().all(|v| v.is_finite()) {
                return Err(value_err(format!("box {i} is not finite: {r:?}")));
            }
            if r[3..6].iter().any(|s| *s <= 0.0) {
                return Err(value_err(format!("box {i} has a size that is not positive: {r:?}")));
            }
            Ok(format.to_box(r))
        })
        .collect()
}

/// A float32 `[N, 3 + C]` point array, or a `TypeError` that says so.
fn points_of<'py>(points: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArray2<'py, f32>> {
    let arr = points.extract::<PyReadonlyArray2<'py, f32>>().map_err(|_| {
        let got = points
            .getattr("dtype")
            .and_then(|d| points.getattr("shape").map(|s| format!("an array of dtype {d}, shape {s}")))
            .unwrap_or_else(|_| format!("{}", points.get_type()));
        PyTypeError::new_err(format!("points must be a float32 numpy array [N, 3 + C]; got {got}"))
    })?;
    if arr.shape()[1] < 3 {
        return Err(value_err(format!("points have shape {:?}, expected [N, 3 + C]", arr.shape())));
    }
    Ok(arr)
}

/// The `[x, y, z, c0]` rows the deformation works on (c0 is carried along, never read by it).
fn packed(points: &Array2<f32>) -> Vec<[f32; 4]> {
    points.rows().into_iter().map(|r| [r[0], r[1], r[2], if r.len() > 3 { r[3] } else { 0.0 }]).collect()
}

fn unpack(points: &mut Array2<f32>, packed: &[[f32; 4]]) {
    for (mut row, p) in points.rows_mut().into_iter().zip(packed) {
        row[0] = p[0];
        row[1] = p[1];
        row[2] = p[2];
    }
}

fn origin_of(origin: (f64, f64, f64)) -> PyResult<Point3<f64>> {
    let o = Point3::new(origin.0, origin.1, origin.2);
    if o.iter().all(|c| c.is_finite()) { Ok(o) } else { Err(value_err(format!("origin {origin:?} is not finite"))) }
}

/// A seed for `seed=None`: std's per-process random hasher keys, mixed with the time.
fn fresh_seed() -> u64 {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    h.write_u128(nanos);
    h.finish()
}

/// A bank of `G x N` 3D-VField vector fields: load it, apply it to numpy arrays.
///
/// `FieldBank.load(path)` reads a `.safetensors` bank that `vfield learn` wrote (every check of the Rust
/// reader applies). `bank.deform(points, boxes, ...)` is the paper's augmentation on one scene;
/// `bank.deform_object(points, box, group, variant)` applies one named field. A bank pickles as its path
/// (a DataLoader worker in spawn mode reloads it) or, for one made in memory, as its bytes.
#[pyclass(module = "vfield", frozen, name = "FieldBank")]
#[derive(Debug)]
pub struct PyFieldBank {
    bank: vfield_bank::FieldBank,
    path: Option<PathBuf>,
}

#[pymethods]
impl PyFieldBank {
    /// Loads a bank file, checking shapes, finiteness, eps, the lattice and the metadata.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let bank = py.detach(|| vfield_bank::FieldBank::load(&path)).map_err(|e| bank_err(&e))?;
        let path = std::fs::canonicalize(&path).unwrap_or(path);
        Ok(Self { bank, path: Some(path) })
    }

    /// A bank from the bytes of a bank file.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: &[u8]) -> PyResult<Self> {
        let data = data.to_vec();
        let bank =
            py.detach(|| vfield_bank::FieldBank::from_bytes(&data, Path::new("<bytes>"))).map_err(|e| bank_err(&e))?;
        Ok(Self { bank, path: None })
    }

    /// A bank of random fields, each vector uniform in `[-amplitude, amplitude]^3` (default: eps), in `groups`
    /// relative-rotation bins: for tests and for the no-learn baseline. Deterministic in `seed`. `slide`: `both`
    /// (the paper's), or `away` / `toward` for a one-sided bank (format version 2).
    #[staticmethod]
    #[pyo3(signature = (groups = 1, variants = 1, *, seed = 0, amplitude = None, eps = 0.3, t = 0.2, class_name = "Car", slide = "both"))]
    #[allow(clippy::too_many_arguments)]
    fn random(
        groups: usize,
        variants: usize,
        seed: u64,
        amplitude: Option<f64>,
        eps: f64,
        t: f64,
        class_name: &str,
        slide: &str,
    ) -> PyResult<Self> {
        let mut meta = meta_for(groups, variants, eps, t, class_name)?;
        meta.params.slide = vfield_geom::Slide::from_name(slide)
            .ok_or_else(|| value_err(format!("slide `{slide}` (use {})", vfield_geom::Slide::CHOICES)))?;
        let lattice = Lattice::new(&meta.params).map_err(|e| value_err(chain(&e)))?;
        let a = amplitude.unwrap_or(eps);
        if !(a.is_finite() && a >= 0.0 && a <= eps) {
            return Err(value_err(format!("amplitude {a} must lie in [0, eps = {eps}]")));
        }
        let fields = (0..groups * variants)
            .map(|i| VectorField::random_uniform(&lattice, a, seed.wrapping_mul(0x9E37_79B9).wrapping_add(i as u64)))
            .collect();
        let bank = vfield_bank::FieldBank::new(meta, fields).map_err(|e| bank_err(&e))?;
        Ok(Self { bank, path: None })
    }

    /// A bank from a `[G, N, R, 3]` array of root vectors (object frame, the lattice's root order, see
    /// `roots`), with the default parameters otherwise and `G` relative-rotation bins.
    #[staticmethod]
    #[pyo3(signature = (fields, *, eps = 0.3, t = 0.2, class_name = "Car"))]
    fn from_fields(
        fields: PyArrayLikeDyn<'_, f32, AllowTypeChange>,
        eps: f64,
        t: f64,
        class_name: &str,
    ) -> PyResult<Self> {
        let view: ArrayViewD<'_, f32> = fields.as_array();
        let shape = view.shape().to_vec();
        if shape.len() != 4 || shape[3] != 3 || shape[0] == 0 || shape[1] == 0 {
            return Err(value_err(format!("fields have shape {shape:?}, expected [G, N, R, 3] with G, N >= 1")));
        }
        let (g, n, r) = (shape[0], shape[1], shape[2]);
        let meta = meta_for(g, n, eps, t, class_name)?;
        let flat: Vec<f32> = view.iter().copied().collect();
        let fields = flat
            .chunks_exact(r * 3)
            .map(|c| VectorField { vectors: c.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect() })
            .collect();
        let bank = vfield_bank::FieldBank::new(meta, fields).map_err(|e| bank_err(&e))?;
        Ok(Self { bank, path: None })
    }

    /// One bank of the variants of `banks` (learned against several detectors, e.g. one per training seed), in
    /// the order given: what `vfield bank pool` writes (format version 3, each variant naming its detector in
    /// `metadata["variant_detector_config"]`). The banks must apply their fields alike and carry per-variant stats.
    #[staticmethod]
    fn pool(py: Python<'_>, banks: Vec<PyRef<'_, PyFieldBank>>) -> PyResult<Self> {
        let named: Vec<(PathBuf, vfield_bank::FieldBank)> = banks
            .iter()
            .enumerate()
            .map(|(i, b)| (b.path.clone().unwrap_or_else(|| PathBuf::from(format!("<bank {i}>"))), b.bank.clone()))
            .collect();
        let bank = py.detach(|| vfield_bank::pool(&named)).map_err(|e| bank_err(&e))?;
        Ok(Self { bank, path: None })
    }

    /// Writes the bank atomically (the same bytes `vfield learn` writes).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| self.bank.save(&path)).map_err(|e| bank_err(&e))
    }

    /// The bank file's bytes.
    fn to_bytes<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.bank.to_bytes())
    }

    /// G, the number of groups (bins).
    #[getter]
    fn groups(&self) -> usize {
        self.bank.groups()
    }

    /// N, the variants per group.
    #[getter]
    fn variants(&self) -> usize {
        self.bank.variants()
    }

    /// The class the fields were learned for (the objects `deform` should be given as eligible).
    #[getter]
    fn class_name(&self) -> String {
        self.bank.meta().class.clone()
    }

    /// The file the bank was loaded from, or None.
    #[getter]
    fn path(&self) -> Option<PathBuf> {
        self.path.clone()
    }

    /// Points an object needs inside its box to be deformed by `deform`.
    #[getter]
    fn min_points(&self) -> usize {
        self.bank.meta().min_points
    }

    /// The deformation's parameters: t, default_box, eps, k, aggregation, ray_constraint, box_margin, clamp, slide
    /// (`both`, the paper's; `away` or `toward` for a one-sided bank).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p: &FieldParams = &self.bank.meta().params;
        let d = PyDict::new(py);
        d.set_item("t", p.t)?;
        d.set_item("default_box", p.default_box.to_vec())?;
        d.set_item("eps", p.eps)?;
        d.set_item("k", p.k)?;
        d.set_item("aggregation", p.aggregation.name())?;
        d.set_item("ray_constraint", p.ray_constraint)?;
        d.set_item("box_margin", p.box_margin)?;
        d.set_item("clamp", p.clamp)?;
        d.set_item("slide", p.slide.name())?;
        Ok(d)
    }

    /// The file's metadata strings (what `safetensors.safe_open(path, "np").metadata()` gives).
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in self.bank.meta().to_strings() {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// The fields, float32 `[G, N, R, 3]`, in the object frame, root `r` at `roots[r]` (a copy).
    #[getter]
    fn fields<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray4<f32>>> {
        let (g, n, r) = (self.bank.groups(), self.bank.variants(), self.bank.lattice().len());
        let flat: Vec<f32> = self.bank.fields().iter().flat_map(|f| f.vectors.iter().flatten().copied()).collect();
        let arr = numpy::ndarray::Array4::from_shape_vec((g, n, r, 3), flat).map_err(|e| value_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// The lattice roots, float32 `[R, 3]`, in the default box's frame (x-major: `(ix * ny + iy) * nz + iz`).
    #[getter]
    fn roots<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let roots = self.bank.lattice().roots();
        let flat: Vec<f32> = roots.iter().flatten().copied().collect();
        let arr = Array2::from_shape_vec((roots.len(), 3), flat).map_err(|e| value_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// The group (bin) of one box seen from `origin`; `points_inside` matters for point-count groupings only.
    #[pyo3(signature = (box_, *, box_format = "openpcdet", origin = (0.0, 0.0, 0.0), points_inside = 0))]
    fn group_of(
        &self,
        box_: PyArrayLike1<'_, f64, AllowTypeChange>,
        box_format: &str,
        origin: (f64, f64, f64),
        points_inside: usize,
    ) -> PyResult<usize> {
        let b = one_box(&box_, BoxFormat::parse(box_format)?)?;
        Ok(self.bank.group_of(&b, &origin_of(origin)?, points_inside))
    }

    /// The paper's augmentation on one scene: among the eligible objects (`eligible`, a bool `[M]`; all when
    /// None) with at least `min_points` points in their box, deforms one chosen at random (or, with
    /// `fraction=f`, each with probability f), each with a random variant of its group's field. Returns
    /// `(points, fields)`: a new float32 array like `points` (only x, y, z of points inside deformed boxes
    /// change; extra columns and the order are kept) and an int64 `[M, 2]` array of `(group, variant)` per box,
    /// `(-1, -1)` for boxes left alone. The same seed gives the same bytes; `seed=None` draws a fresh one.
    #[pyo3(signature = (points, boxes, *, seed = None, fraction = None, eligible = None, box_format = "openpcdet", origin = (0.0, 0.0, 0.0)))]
    #[allow(clippy::too_many_arguments)]
    fn deform<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        boxes: PyArrayLike2<'py, f64, AllowTypeChange>,
        seed: Option<u64>,
        fraction: Option<f64>,
        eligible: Option<PyArrayLike1<'py, bool, AllowTypeChange>>,
        box_format: &str,
        origin: (f64, f64, f64),
    ) -> PyResult<Bound<'py, PyTuple>> {
        let pts = points_of(points)?;
        let boxes = boxes_of(boxes.as_array(), BoxFormat::parse(box_format)?)?;
        let eligible: Vec<bool> = match eligible {
            None => vec![true; boxes.len()],
            Some(e) => {
                let e: Vec<bool> = e.as_array().iter().copied().collect();
                if e.len() != boxes.len() {
                    return Err(value_err(format!("eligible has {} entries for {} boxes", e.len(), boxes.len())));
                }
                e
            }
        };
        let objects = match fraction {
            None => ObjectPolicy::One,
            Some(f) if (0.0..=1.0).contains(&f) => ObjectPolicy::Fraction(f),
            Some(f) => return Err(value_err(format!("fraction {f} must lie in [0, 1]"))),
        };
        let policy = ScenePolicy { objects, origin: origin_of(origin)? };
        let seed = seed.unwrap_or_else(fresh_seed);
        let mut out = pts.as_array().to_owned();
        let applied = py.detach(|| {
            let mut packed = packed(&out);
            let mut rng = SplitMix64::new(seed);
            let applied = self.bank.deform_scene(&mut packed, &boxes, &eligible, &policy, &mut rng)?;
            unpack(&mut out, &packed);
            Ok::<_, BankError>(applied)
        });
        let applied = applied.map_err(|e| bank_err(&e))?;
        let mut fields = Array2::from_elem((boxes.len(), 2), -1i64);
        for a in &applied {
            fields[[a.object, 0]] = a.group as i64;
            fields[[a.object, 1]] = a.variant as i64;
        }
        PyTuple::new(py, [out.into_pyarray(py).into_any(), fields.into_pyarray(py).into_any()])
    }

    /// Deforms the points inside one box with field `(group, variant)`; deterministic. Returns a new float32
    /// array like `points`.
    #[pyo3(signature = (points, box_, group, variant, *, box_format = "openpcdet", origin = (0.0, 0.0, 0.0)))]
    #[allow(clippy::too_many_arguments)]
    fn deform_object<'py>(
        &self,
        py: Python<'py>,
        points: &Bound<'py, PyAny>,
        box_: PyArrayLike1<'py, f64, AllowTypeChange>,
        group: usize,
        variant: usize,
        box_format: &str,
        origin: (f64, f64, f64),
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let pts = points_of(points)?;
        let b = one_box(&box_, BoxFormat::parse(box_format)?)?;
        let origin = origin_of(origin)?;
        self.bank.field(group, variant).map_err(|e| bank_err(&e))?;
        let mut out = pts.as_array().to_owned();
        py.detach(|| {
            let mut packed = packed(&out);
            self.bank.deform_object(&mut packed, &b, group, variant, &origin, None)?;
            unpack(&mut out, &packed);
            Ok::<_, BankError>(())
        })
        .map_err(|e| bank_err(&e))?;
        Ok(out.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        let m = self.bank.meta();
        let from = self.path.as_ref().map_or_else(|| "in memory".to_owned(), |p| format!("{}", p.display()));
        format!(
            "FieldBank(class={:?}, groups={}, variants={}, eps={}, t={}, {from})",
            m.class,
            m.groups(),
            m.variants,
            m.params.eps,
            m.params.t
        )
    }

    /// Pickles as `FieldBank.load(path)` when the bank came from a file, else as its bytes.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let cls = py.get_type::<Self>();
        match &self.path {
            Some(p) => PyTuple::new(py, [cls.getattr("load")?, PyTuple::new(py, [p.clone()])?.into_any()]),
            None => {
                let bytes = PyBytes::new(py, &self.bank.to_bytes());
                PyTuple::new(py, [cls.getattr("from_bytes")?, PyTuple::new(py, [bytes])?.into_any()])
            }
        }
    }
}

fn one_box(b: &PyArrayLike1<'_, f64, AllowTypeChange>, format: BoxFormat) -> PyResult<Box3> {
    let v = b.as_array();
    if v.len() != 7 {
        return Err(value_err(format!("box has {} numbers, expected 7", v.len())));
    }
    let row = v.to_owned().into_shape_with_order((1, 7)).map_err(|e| value_err(e.to_string()))?;
    Ok(boxes_of(row.view(), format)?[0])
}

fn meta_for(groups: usize, variants: usize, eps: f64, t: f64, class_name: &str) -> PyResult<BankMeta> {
    if groups == 0 || variants == 0 {
        return Err(value_err(format!("a bank needs groups >= 1 and variants >= 1, got {groups} x {variants}")));
    }
    if !(eps.is_finite() && eps > 0.0 && t.is_finite() && t > 0.0) {
        return Err(value_err(format!("eps = {eps} and t = {t} must be positive")));
    }
    let params = FieldParams { eps, t, ..FieldParams::default() };
    Ok(BankMeta::new(params, Bins::relative_rotation(groups), variants, class_name))
}

/// The LiDAR-frame boxes `[M, 7]` (float64) of a KITTI label file's objects of `classes` (exact class names,
/// in file order), with the frame's calibration file: the convention of every KITTI tool (the bottom centre
/// transformed, raised by h / 2, `heading = -(rotation_y + pi / 2)`), as crashd-io reads labels everywhere else.
#[pyfunction]
#[pyo3(signature = (label, calib, classes = vec!["Car".to_string()], *, box_format = "openpcdet"))]
fn kitti_boxes<'py>(
    py: Python<'py>,
    label: PathBuf,
    calib: PathBuf,
    classes: Vec<String>,
    box_format: &str,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let format = BoxFormat::parse(box_format)?;
    let rows = py.detach(|| -> Result<Vec<[f64; 7]>, crashd_io::IoError> {
        let rig = crashd_io::read_calib_file(&calib)?.rig();
        let objects = crashd_io::read_label_file(&label)?;
        Ok(objects
            .iter()
            .filter(|o| classes.contains(&o.class_name))
            .map(|o| format.row_of(&rig.velo_from_camera_box(&o.camera_box)))
            .collect())
    });
    let rows = rows.map_err(|e| io_err(&e))?;
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    let arr = Array2::from_shape_vec((rows.len(), 7), flat).map_err(|e| value_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// For every box of `boxes` (`[M, 7]`), the indices (int64, ascending) of the points of `points` (float32
/// `[N, 3 + C]`) inside it: boundary included, `margin` metres added on every side (negative shrinks), the
/// in-box test the deformation itself uses.
#[pyfunction]
#[pyo3(signature = (points, boxes, *, box_format = "openpcdet", margin = 0.0))]
fn points_in_boxes<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    boxes: PyArrayLike2<'py, f64, AllowTypeChange>,
    box_format: &str,
    margin: f64,
) -> PyResult<Vec<Bound<'py, numpy::PyArray1<i64>>>> {
    let format = BoxFormat::parse(box_format)?;
    if !margin.is_finite() {
        return Err(value_err(format!("margin {margin} is not finite")));
    }
    let pts: Vec<[f32; 3]> = points_of(points)?.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();
    let bxs = boxes_of(boxes.as_array(), format)?;
    let lists = py.detach(|| vfield_geom::points_in_boxes(&pts, &bxs, margin));
    Ok(lists.into_iter().map(|l| l.into_iter().map(i64::from).collect::<Vec<_>>().into_pyarray(py)).collect())
}

/// The module `vfield._vfield`.
#[pymodule]
fn _vfield(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFieldBank>()?;
    m.add_function(wrap_pyfunction!(kitti_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(points_in_boxes, m)?)?;
    m.add("VfieldError", m.py().get_type::<VfieldError>())?;
    m.add("FORMAT_VERSION", vfield_bank::FORMAT_VERSION)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
