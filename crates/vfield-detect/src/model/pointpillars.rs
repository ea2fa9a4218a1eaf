//! PointPillars (Lang et al. 2019) assembled from [`crate::model::pfn`], [`crate::model::scatter`], [`crate::model::backbone`] and
//! [`crate::model::head`], with its anchors, coder and losses; implements [`Detector`].

use std::collections::HashSet;
use std::path::Path;
use std::sync::Arc;

use burn::module::{ModuleMapper, Param, ParamId, RunningState};
use burn::prelude::*;

use crate::config::{ConfigError, ModelConfig};
use crate::detector::{AnchorProposal, DetectError, Detector, PointBatch, Proposals};
use crate::model::anchors::AnchorGrid;
use crate::model::backbone::Backbone;
use crate::model::head::{Head, HeadOutput};
use crate::model::loss::LossParts;
use crate::model::pfn::{CompactPillars, PillarFeatureNet, decorate, decorate_compact};
use crate::model::scatter::scatter;
use crate::model::voxel::{EMPTY_SLOT, PillarGrid, Pillars};
use crate::post::coder::BoxCoder;
use crate::post::decode::{FrameOutputs, decode_anchors, decode_frame};
use crate::post::nms::Detection;
use crate::targets::{GtBox, Targets, assign};

/// PointPillars' own errors (its configuration and weight files), apart from the seam's [`DetectError`].
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A weight file could not be written, read or applied.
    #[error("weights {path}: {source}")]
    Record {
        /// The file.
        path: std::path::PathBuf,
        /// burn's error.
        source: burn::store::RecordError,
    },
    /// The operating system refused a file operation on a weight file.
    #[error("weights {path}: {source}")]
    Os {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Hands out [`ParamId`]s 1, 2, ...; as a [`ModuleMapper`], to every parameter in module order except the
/// running statistics that already have theirs.
#[derive(Debug)]
struct SequentialIds {
    last: u64,
    running: HashSet<ParamId>,
}

impl SequentialIds {
    fn next(&mut self) -> ParamId {
        self.last += 1;
        ParamId::from(self.last)
    }

    fn assign<T: burn::module::ParameterValue>(&mut self, mut param: Param<T>) -> Param<T> {
        if !self.running.contains(&param.id) {
            param.id = self.next();
        }
        param
    }
}

impl ModuleMapper for SequentialIds {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.assign(param)
    }

    fn map_int<const D: usize>(&mut self, param: Param<Tensor<D, Int>>) -> Param<Tensor<D, Int>> {
        self.assign(param)
    }

    fn map_bool<const D: usize>(&mut self, param: Param<Tensor<D, Bool>>) -> Param<Tensor<D, Bool>> {
        self.assign(param)
    }
}

/// Everything about the model that is not a weight.
#[derive(Debug, Clone)]
pub struct Meta {
    /// The configuration it was built from.
    pub cfg: ModelConfig,
    /// The pillar grid.
    pub grid: PillarGrid,
    /// The anchors.
    pub anchors: AnchorGrid,
    /// The box coder.
    pub coder: BoxCoder,
    /// Decoding and NMS used by [`Detector::predict`].
    pub post: crate::config::PostConfig,
}

/// The network.
#[derive(Module, Debug)]
pub struct PointPillars {
    pfn: PillarFeatureNet,
    backbone: Backbone,
    head: Head,
    #[module(skip)]
    meta: Arc<Meta>,
}

/// Host-side tensors of a batch's pillars: the padded form (`slots`, `mask`, `centers` per pillar) for a
/// multi-layer PFN, the compact form (`rows`, `pillar_of`, `centers` per point, `starts`) otherwise.
struct PillarInputs {
    pillars: Vec<Pillars>,
    compact: bool,
    slots: Vec<i64>,
    mask: Vec<f32>,
    rows: Vec<i64>,
    pillar_of: Vec<i64>,
    starts: Vec<usize>,
    counts: Vec<f32>,
    centers: Vec<f32>,
    cells: Vec<i64>,
}

impl PointPillars {
    /// A freshly initialised network whose weights come from the device's generator, most of them when first
    /// read (burn initialises parameters lazily): the draws may happen in another thread's turn. For weights that
    /// depend on a seed alone, use [`PointPillars::seeded`].
    ///
    /// # Errors
    /// [`ModelError::Config`] when the configuration is inconsistent.
    pub fn new(cfg: &ModelConfig, device: &Device) -> Result<Self, ModelError> {
        cfg.validate(Path::new("<model>"))?;
        let pfn = PillarFeatureNet::new(&cfg.pfn_channels, cfg.bn_eps, cfg.bn_momentum, device);
        let backbone = Backbone::new(&cfg.backbone, pfn.out_channels(), cfg.bn_eps, cfg.bn_momentum, device);
        let h = &cfg.head;
        let head = Head::new(
            cfg.backbone.upsample_channels.iter().sum(),
            cfg.anchors_per_location(),
            h.anchors.len(),
            h.use_direction_classifier.then_some(h.num_dir_bins),
            h.prior_probability,
            device,
        );
        let meta = Meta {
            cfg: cfg.clone(),
            grid: PillarGrid::new(&cfg.voxel),
            anchors: AnchorGrid::new(cfg),
            coder: BoxCoder {
                num_dir_bins: h.num_dir_bins,
                dir_offset_rad: h.dir_offset_rad,
                dir_limit_offset: h.dir_limit_offset,
            },
            post: crate::config::PostConfig::default(),
        };
        Ok(Self { pfn, backbone, head, meta: Arc::new(meta) }.with_sequential_ids())
    }

    /// A freshly initialised network whose weights depend on `seed` alone, whatever other threads draw: the
    /// generator is seeded and every parameter drawn, in module order, under [`crate::run::device::with_seed`].
    ///
    /// # Errors
    /// [`ModelError::Config`] when the configuration is inconsistent.
    pub fn seeded(cfg: &ModelConfig, device: &Device, seed: u64) -> Result<Self, ModelError> {
        struct Initialise;
        impl burn::module::ModuleVisitor for Initialise {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let _ = param.val();
            }
        }
        crate::run::device::with_seed(device, seed, || {
            let model = Self::new(cfg, device)?;
            model.visit(&mut Initialise);
            Ok(model)
        })
    }

    /// Every parameter and running statistic with a sequential [`ParamId`] (1, 2, ...: the batch norms' running
    /// statistics, then the parameters in module order). burn draws each id from the OS's entropy, and the ids
    /// are saved with the weights and key the optimiser state, so two runs with the same seed wrote different
    /// bytes. Loading a file restores the ids it holds.
    fn with_sequential_ids(mut self) -> Self {
        let mut ids = SequentialIds { last: 0, running: HashSet::new() };
        // A running statistic keeps its own id through a mapper: it gets its id here, and the mapper skips it.
        for norm in self.pfn.batch_norms_mut().chain(self.backbone.batch_norms_mut()) {
            for state in [&mut norm.running_mean, &mut norm.running_var] {
                let id = ids.next();
                *state = RunningState::with_id(id, state.value());
                ids.running.insert(id);
            }
        }
        self.map(&mut ids)
    }

    /// Configuration, grid, anchors and coder.
    #[must_use]
    pub fn meta(&self) -> &Meta {
        &self.meta
    }

    /// Sets the decoding and NMS settings [`Detector::predict`] uses.
    #[must_use]
    pub fn with_post(mut self, post: crate::config::PostConfig) -> Self {
        Arc::make_mut(&mut self.meta).post = post;
        self
    }

    fn head_device(&self) -> Device {
        self.devices().into_iter().next().unwrap_or_default()
    }

    /// Folds every batch norm's pending running-statistics update into its value. burn keeps the latest update of
    /// a `RunningState` per thread until the next one (or an explicit sync), and saving reads the value without
    /// syncing: a file written without this lacks the last step's statistics.
    fn sync_running_statistics(&self) {
        // Clones share their running states, so syncing the clone's syncs this network's.
        let mut m = self.clone();
        for norm in m.pfn.batch_norms_mut().chain(m.backbone.batch_norms_mut()) {
            let _ = norm.running_mean.value_sync();
            let _ = norm.running_var.value_sync();
        }
    }

    /// Saves the weights (burnpack) atomically: a temporary file beside `path`, then a rename. Pending
    /// running-statistics updates are folded in first, so the file holds the statistics the network uses.
    ///
    /// # Errors
    /// [`ModelError::Record`] or [`ModelError::Os`] naming the file.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.sync_running_statistics();
        let tmp = path.with_extension("tmp.bpk");
        self.clone().save_file(&tmp).map_err(|source| ModelError::Record { path: tmp.clone(), source })?;
        std::fs::rename(&tmp, path).map_err(|source| ModelError::Os { path: path.to_path_buf(), source })
    }

    /// Loads weights saved by [`Self::save`] into this network (same configuration).
    ///
    /// # Errors
    /// [`ModelError::Record`] for a missing, corrupt or mismatched file.
    pub fn load(self, path: &Path) -> Result<Self, ModelError> {
        self.try_load_file(path).map_err(|source| ModelError::Record { path: path.to_path_buf(), source })
    }

    fn pillar_inputs(&self, frames: &[Vec<[f32; 4]>], shifted: Option<&[f32]>, training: bool) -> PillarInputs {
        let g = &self.meta.grid;
        let m = g.max_points;
        let v = &self.meta.cfg.voxel;
        let max_pillars = if training { v.max_pillars_train } else { v.max_pillars_test };
        let n_total: usize = frames.iter().map(Vec::len).sum();
        let compact = self.pfn.compact_layer().is_some();
        let mut out = PillarInputs {
            pillars: Vec::with_capacity(frames.len()),
            compact,
            slots: Vec::new(),
            mask: Vec::new(),
            rows: Vec::new(),
            pillar_of: Vec::new(),
            starts: vec![0],
            counts: Vec::new(),
            centers: Vec::new(),
            cells: Vec::new(),
        };
        let mut offset = 0usize;
        for (b, f) in frames.iter().enumerate() {
            let pillars = match shifted {
                Some(d) => {
                    let moved: Vec<[f32; 3]> = f
                        .iter()
                        .enumerate()
                        .map(|(i, p)| {
                            let k = 3 * (offset + i);
                            [p[0] + d[k], p[1] + d[k + 1], p[2] + d[k + 2]]
                        })
                        .collect();
                    g.voxelize(&moved, max_pillars)
                }
                None => g.voxelize(f, max_pillars),
            };
            for (pid, c) in pillars.coords.iter().enumerate() {
                let ctr = g.center(c[0], c[1]);
                let global = out.counts.len() as i64;
                for k in 0..m {
                    let s = pillars.slots[pid * m + k];
                    match (compact, s == EMPTY_SLOT) {
                        (true, true) => {}
                        (true, false) => {
                            out.rows.push((offset + s as usize) as i64);
                            out.pillar_of.push(global);
                            out.centers.extend_from_slice(&ctr);
                        }
                        (false, true) => {
                            out.slots.push(n_total as i64);
                            out.mask.push(0.0);
                        }
                        (false, false) => {
                            out.slots.push((offset + s as usize) as i64);
                            out.mask.push(1.0);
                        }
                    }
                }
                out.counts.push(pillars.counts[pid].max(1) as f32);
                if compact {
                    out.starts.push(out.rows.len());
                } else {
                    out.centers.extend_from_slice(&ctr);
                }
                out.cells.push((b * g.ny * g.nx + c[1] as usize * g.nx + c[0] as usize) as i64);
            }
            offset += f.len();
            out.pillars.push(pillars);
        }
        out
    }

    /// The raw head outputs of a batch (see [`Detector::forward`]).
    ///
    /// # Errors
    /// As [`Detector::forward`].
    pub fn forward_raw(
        &self,
        batch: &PointBatch<'_>,
        displacements: Option<Tensor<2>>,
    ) -> Result<(HeadOutput, Vec<Pillars>), DetectError> {
        let device = self.head_device();
        let n_total = batch.num_points();
        let host_disp: Option<Vec<f32>> = match &displacements {
            Some(d) => {
                let dims = d.dims();
                if dims != [n_total, 3] {
                    return Err(DetectError::DisplacementShape { got: dims.to_vec(), points: n_total });
                }
                Some(DetectError::read("displacements", d.clone().detach())?)
            }
            None => None,
        };
        let inputs = self.pillar_inputs(batch.frames, host_disp.as_deref(), batch.training);
        let g = &self.meta.grid;
        let m = g.max_points;
        let np = inputs.counts.len();
        let b = batch.frames.len();
        let c = self.pfn.out_channels();
        let canvas = if np == 0 {
            Tensor::<4>::zeros([b, c, g.ny, g.nx], &device)
        } else {
            let mut flat: Vec<f32> = Vec::with_capacity(4 * (n_total + 1));
            for f in batch.frames {
                for p in f {
                    flat.extend_from_slice(p);
                }
            }
            flat.extend_from_slice(&[0.0; 4]);
            let mut points = Tensor::<2>::from_data(TensorData::new(flat, [n_total + 1, 4]), &device);
            if let Some(d) = displacements {
                // [N, 3] -> [N + 1, 4]: no displacement of the intensity, none of the dummy row.
                let d = Tensor::cat(vec![d, Tensor::zeros([n_total, 1], &device)], 1);
                let d = Tensor::cat(vec![d, Tensor::zeros([1, 4], &device)], 0);
                points = points + d;
            }
            let cells = Tensor::<1, Int>::from_data(TensorData::new(inputs.cells, [np]), &device);
            let pillar_features = if let Some(layer) = self.pfn.compact_layer().filter(|_| inputs.compact) {
                let nu = inputs.rows.len();
                let cp = CompactPillars {
                    rows: Tensor::from_data(TensorData::new(inputs.rows, [nu]), &device),
                    pillar_of: Tensor::from_data(TensorData::new(inputs.pillar_of, [nu]), &device),
                    centers: Tensor::from_data(TensorData::new(inputs.centers, [nu, 2]), &device),
                    counts: Tensor::from_data(TensorData::new(inputs.counts, [np, 1]), &device),
                    starts: inputs.starts,
                    max_points: m,
                };
                layer.forward_compact(decorate_compact(points, &cp), &cp)?
            } else {
                let slots = Tensor::<1, Int>::from_data(TensorData::new(inputs.slots, [np * m]), &device);
                let mask = Tensor::<3>::from_data(TensorData::new(inputs.mask, [np, m, 1]), &device);
                let counts = Tensor::<3>::from_data(TensorData::new(inputs.counts, [np, 1, 1]), &device);
                let centers = Tensor::<3>::from_data(TensorData::new(inputs.centers, [np, 1, 2]), &device);
                self.pfn.forward(decorate(points, slots, mask, counts, centers))
            };
            scatter(pillar_features, cells, b, g.nx, g.ny)
        };
        Ok((self.head.forward_maps(self.backbone.maps(canvas)), inputs.pillars))
    }

    /// Targets of every frame of a batch (`gt[b]` the ground truth of frame `b`).
    #[must_use]
    pub fn targets(&self, gt: &[Vec<GtBox>]) -> Vec<Targets> {
        use rayon::prelude::*;
        let m = &self.meta;
        gt.par_iter().map(|g| assign(&m.anchors, &m.cfg.head.anchors, g, &m.coder)).collect()
    }

    /// The training losses of a forward pass.
    #[must_use]
    pub fn loss(&self, out: &HeadOutput, targets: &[Targets]) -> LossParts {
        crate::model::loss::loss(out, targets, &self.meta.cfg.loss)
    }

    /// The host copies of raw outputs: class logits, residuals, direction logits (empty without them).
    fn host_outputs(cls: &Tensor<3>, reg: &Tensor<3>, dir: Option<&Tensor<3>>) -> Result<HostOutputs, DetectError> {
        let cls_h = DetectError::read("class logits", cls.clone().detach())?;
        let reg_h = DetectError::read("box residuals", reg.clone().detach())?;
        let dir_h = match dir {
            Some(d) => DetectError::read("direction logits", d.clone().detach())?,
            None => Vec::new(),
        };
        Ok((cls_h, reg_h, dir_h))
    }

    /// Frame `f`'s slice of host outputs of `a` anchors, `c` classes, `bins` direction bins.
    fn frame_outputs<'a>(host: &'a HostOutputs, f: usize, a: usize, c: usize, bins: usize) -> FrameOutputs<'a> {
        let (cls, reg, dir) = host;
        FrameOutputs {
            cls_logits: &cls[f * a * c..(f + 1) * a * c],
            residuals: &reg[f * a * 7..(f + 1) * a * 7],
            dir_logits: if bins > 0 { &dir[f * a * bins..(f + 1) * a * bins] } else { &[] },
            num_classes: c,
        }
    }

    /// Decodes raw outputs into detections per frame (score threshold, top-k, direction, NMS).
    ///
    /// # Errors
    /// [`DetectError::Readback`].
    pub fn decode(
        &self,
        out: &HeadOutput,
        post: &crate::config::PostConfig,
    ) -> Result<Vec<Vec<Detection>>, DetectError> {
        let [b, a, c] = out.cls.dims();
        let bins = out.dir.as_ref().map_or(0, |d| d.dims()[2]);
        let host = Self::host_outputs(&out.cls, &out.reg, out.dir.as_ref())?;
        let m = &self.meta;
        Ok((0..b)
            .map(|f| decode_frame(&m.anchors, &m.coder, post, Self::frame_outputs(&host, f, a, c, bins)))
            .collect())
    }
}

/// Class logits, box residuals and direction logits of a batch on the host.
type HostOutputs = (Vec<f32>, Vec<f32>, Vec<f32>);

/// Whether any float parameter requires a gradient or any layer flag (batch norm's training) is on.
#[derive(Debug, Default)]
struct Trainable {
    grad: bool,
    flag: bool,
}

impl burn::module::ModuleVisitor for Trainable {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.grad |= param.val().is_require_grad();
    }

    fn visit_flag(&mut self, flag: &Param<burn::module::Flag>) {
        self.flag |= flag.val().is_enabled();
    }
}

impl Detector for PointPillars {
    fn class_names(&self) -> Vec<String> {
        self.meta.cfg.class_names()
    }

    fn device(&self) -> Device {
        self.head_device()
    }

    fn freeze(self) -> Self {
        Module::freeze(self)
    }

    fn is_frozen(&self) -> bool {
        let mut t = Trainable::default();
        self.visit(&mut t);
        !t.grad && !t.flag
    }

    fn forward(&self, batch: &PointBatch<'_>, displacements: Option<Tensor<2>>) -> Result<Proposals, DetectError> {
        let (out, pillars) = self.forward_raw(batch, displacements)?;
        let used_points = pillars.iter().zip(batch.frames).map(|(p, f)| p.used_points(f.len())).collect();
        Ok(Proposals { cls_logits: out.cls, box_residuals: out.reg, dir_logits: out.dir, used_points })
    }

    fn decode_all(&self, proposals: &Proposals, min_score: f32) -> Result<Vec<AnchorProposal>, DetectError> {
        let [b, a, c] = proposals.cls_logits.dims();
        let m = &self.meta;
        if a != m.anchors.len() {
            return Err(DetectError::ProposalShape { frames: b, anchors: a, expected: m.anchors.len() });
        }
        let bins = proposals.dir_logits.as_ref().map_or(0, |d| d.dims()[2]);
        let host = Self::host_outputs(&proposals.cls_logits, &proposals.box_residuals, proposals.dir_logits.as_ref())?;
        Ok((0..b)
            .flat_map(|frame| {
                decode_anchors(&m.anchors, &m.coder, Self::frame_outputs(&host, frame, a, c, bins), min_score)
                    .into_iter()
                    .map(move |(anchor, class, score, box3)| AnchorProposal { frame, anchor, class, score, box3 })
            })
            .collect())
    }

    fn predict(&self, batch: &PointBatch<'_>) -> Result<Vec<Vec<Detection>>, DetectError> {
        let (out, _) = self.forward_raw(batch, None)?;
        self.decode(&out, &self.meta.post)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::ModuleVisitor;

    /// The ids of every parameter and running statistic, in module order.
    struct Ids(Vec<u64>);

    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.id.val());
        }
    }

    fn ids(model: &PointPillars) -> Vec<u64> {
        let mut ids = Ids(Vec::new());
        model.visit(&mut ids);
        ids.0
    }

    /// Same seed, same bytes: the ids of a fresh network are 1, 2, ..., n, each once, whatever the OS's entropy;
    /// two networks get the same ids, and loading a file restores its ids.
    #[test]
    fn parameter_ids_are_sequential_and_survive_a_round_trip() {
        let cfg = crate::Config::builtin("tiny").unwrap();
        let device = Device::flex();
        let model = PointPillars::new(&cfg.model, &device).unwrap();
        let got = ids(&model);
        let norms = model.clone().pfn.batch_norms_mut().count() + model.clone().backbone.batch_norms_mut().count();
        assert!(norms >= 3, "{norms} batch norms");
        let mut sorted = got.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (1..=got.len() as u64).collect::<Vec<_>>(), "ids 1..n, each once: {got:?}");
        assert_eq!(ids(&PointPillars::new(&cfg.model, &device).unwrap()), got);

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.bpk");
        model.save(&path).unwrap();
        // A network whose parameter ids were drawn at random (a mapper cannot reach the running statistics')
        // takes the file's.
        let random = PointPillars::new(&cfg.model, &device).unwrap().map(&mut RandomIds);
        let replaced = ids(&random).iter().filter(|&&id| id > got.len() as u64).count();
        assert_eq!(replaced, got.len() - 2 * norms, "the parameter ids were replaced");
        assert_eq!(ids(&random.load(&path).unwrap()), got);
    }

    /// burn's own ids, drawn from the OS's entropy.
    struct RandomIds;

    impl ModuleMapper for RandomIds {
        fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            param.id = ParamId::new();
            param
        }
    }
}
