//! The detector's TOML configuration: voxel grid, network sizes, anchors, losses, post-processing, training and the
//! ordered augmentation list. Every field has the OpenPCDet KITTI PointPillars default; a run saves the resolved copy.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Errors reading, writing or checking a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not match the schema.
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line of the error (0 when unknown).
        line: usize,
        /// 1-based column of the error (0 when unknown).
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// The values parse but do not make a consistent detector.
    #[error("{path}: invalid configuration: {message}")]
    Invalid {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What is inconsistent.
        message: String,
    },
}

/// The whole configuration of a detector and its training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Free-form profile name (`kitti`, `small`, `tiny`).
    #[serde(default)]
    pub name: String,
    /// Network and target assignment.
    #[serde(default)]
    pub model: ModelConfig,
    /// Decoding and NMS.
    #[serde(default)]
    pub post: PostConfig,
    /// Optimiser, schedule, checkpoints, validation.
    #[serde(default)]
    pub train: TrainConfig,
    /// Which frames and objects are used.
    #[serde(default)]
    pub data: DataConfig,
    /// Ordered training-time augmentation (`[[augment]]` tables with a `kind`).
    #[serde(default = "default_augment")]
    pub augment: Vec<AugmentStep>,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            name: "kitti".to_string(),
            model: ModelConfig::default(),
            post: PostConfig::default(),
            train: TrainConfig::default(),
            data: DataConfig::default(),
            augment: default_augment(),
        }
    }
}

/// The pillar grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoxelConfig {
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]`, metres, LiDAR frame.
    pub range_m: [f32; 6],
    /// Pillar footprint `[x, y]`, metres (a pillar spans the whole z range).
    pub pillar_m: [f32; 2],
    /// Points kept per pillar (the first ones in point order).
    pub max_points_per_pillar: usize,
    /// Pillars kept per frame while training (the first ones in point order).
    pub max_pillars_train: usize,
    /// Pillars kept per frame at inference.
    pub max_pillars_test: usize,
}

impl Default for VoxelConfig {
    fn default() -> Self {
        Self {
            range_m: [0.0, -39.68, -3.0, 69.12, 39.68, 1.0],
            pillar_m: [0.16, 0.16],
            max_points_per_pillar: 32,
            max_pillars_train: 16000,
            max_pillars_test: 40000,
        }
    }
}

impl VoxelConfig {
    /// Canvas size `(nx, ny)` in pillars.
    #[must_use]
    pub fn grid_size(&self) -> (usize, usize) {
        let nx = ((self.range_m[3] - self.range_m[0]) / self.pillar_m[0]).round();
        let ny = ((self.range_m[4] - self.range_m[1]) / self.pillar_m[1]).round();
        (nx.max(0.0) as usize, ny.max(0.0) as usize)
    }
}

/// The 2D backbone (Lang et al. 2019, OpenPCDet `BaseBEVBackbone`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackboneConfig {
    /// Convolutions per block, the strided one included (OpenPCDet's `LAYER_NUMS` + 1).
    pub convs_per_block: Vec<usize>,
    /// Stride of each block's first convolution.
    pub strides: Vec<usize>,
    /// Channels of each block.
    pub channels: Vec<usize>,
    /// Stride of each block's transposed convolution back to the common resolution.
    pub upsample_strides: Vec<usize>,
    /// Channels of each upsampled map (concatenated for the head).
    pub upsample_channels: Vec<usize>,
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self {
            convs_per_block: vec![4, 6, 6],
            strides: vec![2, 2, 2],
            channels: vec![64, 128, 256],
            upsample_strides: vec![1, 2, 4],
            upsample_channels: vec![128, 128, 128],
        }
    }
}

/// Anchors of one class and the IoU thresholds that match them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorClassConfig {
    /// KITTI class name the anchors detect.
    pub class_name: String,
    /// Anchor sizes `(l, w, h)`, metres.
    pub sizes_m: Vec<[f32; 3]>,
    /// Anchor yaws, radians.
    pub rotations_rad: Vec<f32>,
    /// Bottom of the anchors, metres (OpenPCDet's `anchor_bottom_heights`; the centre is at bottom + h / 2).
    pub bottom_z_m: f32,
    /// BEV IoU at or above which an anchor is positive.
    pub matched_threshold: f32,
    /// BEV IoU below which an anchor is background.
    pub unmatched_threshold: f32,
}

impl AnchorClassConfig {
    /// The KITTI car anchors: (3.9, 1.6, 1.56), bottom at -1.78 m, yaws 0 and pi/2, 0.6 / 0.45.
    #[must_use]
    pub fn kitti_car() -> Self {
        Self {
            class_name: "Car".to_string(),
            sizes_m: vec![[3.9, 1.6, 1.56]],
            rotations_rad: vec![0.0, std::f32::consts::FRAC_PI_2],
            bottom_z_m: -1.78,
            matched_threshold: 0.6,
            unmatched_threshold: 0.45,
        }
    }

    /// Anchors per feature-map cell.
    #[must_use]
    pub fn per_location(&self) -> usize {
        self.sizes_m.len() * self.rotations_rad.len()
    }
}

/// The SSD head and its direction classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeadConfig {
    /// One entry per detected class, in class-index order.
    pub anchors: Vec<AnchorClassConfig>,
    /// Predict the heading bin (resolves the pi ambiguity the sine-difference loss leaves).
    pub use_direction_classifier: bool,
    /// Direction bins.
    pub num_dir_bins: usize,
    /// OpenPCDet's `DIR_OFFSET`, radians.
    pub dir_offset_rad: f32,
    /// OpenPCDet's `DIR_LIMIT_OFFSET`.
    pub dir_limit_offset: f32,
    /// Prior probability the classification bias starts at (focal-loss initialisation).
    pub prior_probability: f32,
}

impl Default for HeadConfig {
    // OpenPCDet writes DIR_OFFSET as the literal 0.78539, a hair below pi / 4; kept for identical bins.
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self {
            anchors: vec![AnchorClassConfig::kitti_car()],
            use_direction_classifier: true,
            num_dir_bins: 2,
            dir_offset_rad: 0.78539,
            dir_limit_offset: 0.0,
            prior_probability: 0.01,
        }
    }
}

/// Loss weights and shapes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// Focal loss alpha.
    pub focal_alpha: f32,
    /// Focal loss gamma.
    pub focal_gamma: f32,
    /// Smooth-L1 beta of the box regression.
    pub smooth_l1_beta: f32,
    /// Weight of the classification loss.
    pub cls_weight: f32,
    /// Weight of the box regression loss.
    pub loc_weight: f32,
    /// Weight of the direction classifier loss.
    pub dir_weight: f32,
    /// Per-residual weights `(x, y, z, l, w, h, yaw)`.
    pub code_weights: [f32; 7],
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            focal_alpha: 0.25,
            focal_gamma: 2.0,
            smooth_l1_beta: 1.0 / 9.0,
            cls_weight: 1.0,
            loc_weight: 2.0,
            dir_weight: 0.2,
            code_weights: [1.0; 7],
        }
    }
}

/// Network, anchors and losses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Pillar grid.
    pub voxel: VoxelConfig,
    /// Output channels of the pillar feature net's layers (the last one is the canvas depth).
    pub pfn_channels: Vec<usize>,
    /// 2D backbone.
    pub backbone: BackboneConfig,
    /// Head and anchors.
    pub head: HeadConfig,
    /// Losses.
    pub loss: LossConfig,
    /// Batch-norm epsilon (OpenPCDet 1e-3).
    pub bn_eps: f64,
    /// Batch-norm momentum in PyTorch's sense (OpenPCDet 0.01).
    pub bn_momentum: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            voxel: VoxelConfig::default(),
            pfn_channels: vec![64],
            backbone: BackboneConfig::default(),
            head: HeadConfig::default(),
            loss: LossConfig::default(),
            bn_eps: 1e-3,
            bn_momentum: 0.01,
        }
    }
}

impl ModelConfig {
    /// The feature map's size `(fx, fy)` and its stride relative to the canvas (every upsampled map lands on
    /// block 0's resolution times its upsampling factor; [`Self::validate`] checks they agree).
    #[must_use]
    pub fn feature_map_size(&self) -> (usize, usize, usize) {
        let (nx, ny) = self.voxel.grid_size();
        let b = &self.backbone;
        let down = b.strides.first().copied().unwrap_or(1).max(1);
        let up = b.upsample_strides.first().copied().unwrap_or(1).max(1);
        let s = (down / up).max(1);
        (nx / s, ny / s, s)
    }

    /// Names of the detected classes, in class-index order.
    #[must_use]
    pub fn class_names(&self) -> Vec<String> {
        self.head.anchors.iter().map(|a| a.class_name.clone()).collect()
    }

    /// Anchors per feature-map cell, all classes together.
    #[must_use]
    pub fn anchors_per_location(&self) -> usize {
        self.head.anchors.iter().map(AnchorClassConfig::per_location).sum()
    }

    /// Checks that the sizes make a network that runs.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the inconsistency.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid { path: path.to_path_buf(), message: m });
        let v = &self.voxel;
        for i in 0..3 {
            if v.range_m[i + 3].partial_cmp(&v.range_m[i]) != Some(std::cmp::Ordering::Greater) {
                return bad(format!("voxel.range_m axis {i}: max {} <= min {}", v.range_m[i + 3], v.range_m[i]));
            }
        }
        if !(v.pillar_m[0] > 0.0 && v.pillar_m[1] > 0.0) {
            return bad(format!("voxel.pillar_m {:?} must be positive", v.pillar_m));
        }
        let (nx, ny) = v.grid_size();
        for (axis, n, span, step) in [
            ("x", nx, v.range_m[3] - v.range_m[0], v.pillar_m[0]),
            ("y", ny, v.range_m[4] - v.range_m[1], v.pillar_m[1]),
        ] {
            if ((n as f32) * step - span).abs() > 1e-3 * step.max(1e-3) + 1e-4 {
                return bad(format!(
                    "voxel range along {axis} ({span} m) is not a whole number of pillars of {step} m"
                ));
            }
        }
        if v.max_points_per_pillar == 0 || v.max_pillars_train == 0 || v.max_pillars_test == 0 {
            return bad("voxel.max_points_per_pillar / max_pillars_* must be positive".to_string());
        }
        if self.pfn_channels.is_empty() || self.pfn_channels.contains(&0) {
            return bad("pfn_channels must be non-empty and positive".to_string());
        }
        let b = &self.backbone;
        let k = b.channels.len();
        if k == 0
            || b.strides.len() != k
            || b.convs_per_block.len() != k
            || b.upsample_strides.len() != k
            || b.upsample_channels.len() != k
        {
            return bad("backbone: channels, strides, convs_per_block, upsample_strides, upsample_channels need equal non-zero lengths".to_string());
        }
        if b.channels.contains(&0) || b.upsample_channels.contains(&0) || b.convs_per_block.contains(&0) {
            return bad("backbone sizes must be positive".to_string());
        }
        if b.strides.contains(&0) || b.upsample_strides.contains(&0) {
            return bad("backbone strides must be positive".to_string());
        }
        // All upsampled maps must land on one resolution: cumulative stride / upsample stride equal for all blocks.
        let mut cum = 1usize;
        let mut common = None;
        for i in 0..k {
            cum *= b.strides[i];
            if !cum.is_multiple_of(b.upsample_strides[i]) {
                return bad(format!(
                    "backbone block {i}: cumulative stride {cum} not divisible by upsample stride {}",
                    b.upsample_strides[i]
                ));
            }
            let s = cum / b.upsample_strides[i];
            match common {
                None => common = Some(s),
                Some(c) if c != s => {
                    return bad(format!("backbone block {i}: output stride {s} differs from block 0's {c}"));
                }
                Some(_) => {}
            }
        }
        if nx % cum != 0 || ny % cum != 0 {
            return bad(format!("canvas {nx} x {ny} must be divisible by the total backbone stride {cum}"));
        }
        let h = &self.head;
        if h.anchors.is_empty() {
            return bad("head.anchors: at least one class".to_string());
        }
        for a in &h.anchors {
            if a.sizes_m.is_empty() || a.rotations_rad.is_empty() {
                return bad(format!("anchors of {}: sizes and rotations must be non-empty", a.class_name));
            }
            if a.sizes_m.iter().any(|s| s.iter().any(|d| d.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater))) {
                return bad(format!("anchors of {}: sizes must be positive", a.class_name));
            }
            if a.unmatched_threshold.partial_cmp(&a.matched_threshold).is_none_or(|o| o == std::cmp::Ordering::Greater)
            {
                return bad(format!("anchors of {}: unmatched threshold above matched threshold", a.class_name));
            }
        }
        if h.use_direction_classifier && h.num_dir_bins < 2 {
            return bad("head.num_dir_bins must be at least 2".to_string());
        }
        Ok(())
    }
}

/// Decoding and rotated NMS.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PostConfig {
    /// Boxes scoring below are dropped before NMS.
    pub score_threshold: f32,
    /// BEV IoU above which the lower-scoring box is suppressed.
    pub nms_iou_threshold: f32,
    /// Boxes entering NMS (highest scores first).
    pub pre_nms_max: usize,
    /// Boxes kept after NMS.
    pub post_nms_max: usize,
    /// Box voting: each kept box becomes the score-weighted mean of the candidates (those that entered NMS,
    /// itself included) whose BEV IoU with it is at least this (centre, size, and yaw modulo pi about its own;
    /// its score and heading stay). `0` turns voting off: plain NMS, as in OpenPCDet.
    pub vote_iou: f32,
}

impl Default for PostConfig {
    fn default() -> Self {
        Self { score_threshold: 0.1, nms_iou_threshold: 0.01, pre_nms_max: 4096, post_nms_max: 500, vote_iou: 0.0 }
    }
}

/// Optimiser and run control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Epochs over the training frames.
    pub epochs: usize,
    /// Frames per step.
    pub batch_size: usize,
    /// Peak learning rate of the one-cycle schedule.
    pub lr_max: f64,
    /// The schedule starts at `lr_max / div_factor`.
    pub div_factor: f64,
    /// ... and ends at `lr_max / div_factor / final_div_factor`.
    pub final_div_factor: f64,
    /// Fraction of the steps spent warming up.
    pub pct_start: f64,
    /// Adam beta 1.
    pub beta1: f32,
    /// Adam beta 2.
    pub beta2: f32,
    /// Decoupled weight decay (AdamW, as OpenPCDet's `adam_onecycle` with `true_wd`).
    pub weight_decay: f32,
    /// Per-parameter gradient norm clip (0: off).
    pub grad_clip_norm: f32,
    /// Seed of initialisation, shuffling and augmentation.
    pub seed: u64,
    /// Validate every N epochs (0: never; the last epoch is always validated when a validation set is given).
    pub val_every: usize,
    /// Use at most this many training frames (0: all).
    pub max_train_frames: usize,
    /// Use at most this many validation frames (0: all).
    pub max_val_frames: usize,
    /// Stop after this many seconds of training in one call (0: no limit); the current epoch is finished and
    /// checkpointed.
    pub time_limit_s: f64,
    /// With a time limit: after each epoch, when the epochs left would not fit in the time left at the mean epoch
    /// time so far (validation included), shorten the planned epochs to those that fit, so that the one-cycle
    /// schedule still anneals to its end instead of being cut off at a high learning rate. The run then depends
    /// on the machine's speed (the epochs it fits), not only on the seed. `false`: stop where the limit falls.
    pub fit_time_limit: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 80,
            batch_size: 4,
            lr_max: 0.003,
            div_factor: 10.0,
            final_div_factor: 1e4,
            pct_start: 0.4,
            beta1: 0.9,
            beta2: 0.99,
            weight_decay: 0.01,
            grad_clip_norm: 10.0,
            seed: 0,
            val_every: 10,
            max_train_frames: 0,
            max_val_frames: 0,
            time_limit_s: 0.0,
            fit_time_limit: true,
        }
    }
}

/// Which frames feed the detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// `ImageSets/<split>.txt` for training (`None` / empty: every frame).
    pub train_split: String,
    /// `ImageSets/<split>.txt` for validation (empty: no validation).
    pub val_split: String,
    /// Drop points outside the camera's field of view (KITTI practice).
    pub fov_filter: bool,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self { train_split: "train".to_string(), val_split: "val".to_string(), fov_filter: true }
    }
}

/// Objects of one class a GT-database sampler tops a scene up to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleGroup {
    /// Class name.
    pub class_name: String,
    /// Wanted number of objects of that class per scene (existing ones count).
    pub count: usize,
    /// Database objects with fewer points are never sampled.
    pub min_points: usize,
}

/// One augmentation step, in the order written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum AugmentStep {
    /// GT-database object sampling (the database is built from the training frames).
    GtSampling {
        /// Per-class targets.
        groups: Vec<SampleGroup>,
        /// Set each sampled object down on the scene's ground under it (OpenPCDet's `USE_ROAD_PLANE`, with the
        /// ground estimated from the scene's own points since there are no plane files): an object copied from
        /// another frame otherwise floats or sinks by the difference of the two frames' ground heights there.
        #[serde(default = "yes")]
        align_to_ground: bool,
    },
    /// A deformation supplied by the caller under this name (e.g. the 3D-VField augmentation); runs in the sensor
    /// frame, so it must come before the global transforms.
    External {
        /// The name the caller registers the step under.
        name: String,
    },
    /// The 3D-VField augmentation (paper Sec. 3.3): objects of the bank's class with at least the bank's
    /// `min_points` points are deformed by a random variant of the field of their group, sliding their points
    /// along the sensor's rays. By default one random object per scene; `fraction` deforms each eligible object
    /// with that probability instead (supp. Table 8).
    Vfield {
        /// The field bank (safetensors, `vfield learn`'s output); a relative path is relative to the working
        /// directory of the process that trains.
        bank: std::path::PathBuf,
        /// Deform each eligible object with this probability instead of one object per scene.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fraction: Option<f64>,
    },
    /// Statistical normalisation (SN, Wang et al. 2020): every box of `class` and its points resized by
    /// `delta = target mean (l, w, h) - source mean` (`vfield stats sizes` computes it from two datasets' labels).
    Sn {
        /// The class whose boxes are resized.
        class: String,
        /// `(dl, dw, dh)`, metres.
        delta: [f64; 3],
    },
    /// A sample-specific adversarial example of the training frame (a baseline of Table 1) in place of its clean
    /// objects, from a cache that the caller prepares against a frozen detector (`vfield train` does, through
    /// vfield-core); registered as the external step `adversarial:<method>`. It must come before GT sampling:
    /// the cached examples are of the frame as loaded.
    Adversarial {
        /// The attack: `l2`, `chamfer`, `generation` or `removal`.
        method: String,
        /// The run directory of the detector the examples are learned against.
        detector: std::path::PathBuf,
        /// Where the examples are cached (one subfolder per method, budget and detector weights).
        cache: std::path::PathBuf,
        /// Replace each cached object with this probability instead of one object per scene.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fraction: Option<f64>,
        /// Optimisation steps of each example (vfield-core's budget default when absent).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        iterations: Option<usize>,
    },
    /// Mirror the scene about the x axis (y -> -y) with probability 1/2.
    WorldFlip {
        /// Axes to flip about (`"x"`, `"y"`).
        axes: Vec<String>,
    },
    /// Rotate the scene about +z by a uniform angle.
    WorldRotation {
        /// `[min, max]`, radians.
        range_rad: [f64; 2],
    },
    /// Scale the scene by a uniform factor.
    WorldScaling {
        /// `[min, max]`.
        range: [f64; 2],
    },
    /// Shuffle the point order (which points a full pillar keeps).
    PointShuffle,
    /// Drop points outside the voxel range and boxes whose centre is outside it.
    RangeFilter,
}

fn yes() -> bool {
    true
}

fn default_augment() -> Vec<AugmentStep> {
    standard_augment(15)
}

/// OpenPCDet's KITTI PointPillars augmentation list (the default of a config without `[[augment]]`, and the
/// standard row of the benchmark): GT sampling of `car_count` cars with at least 5 points, set down on the ground,
/// flip about x, rotation in +-pi/4, scaling in [0.95, 1.05], the range filter and the point shuffle.
#[must_use]
pub fn standard_augment(car_count: usize) -> Vec<AugmentStep> {
    vec![
        AugmentStep::GtSampling {
            groups: vec![SampleGroup { class_name: "Car".to_string(), count: car_count, min_points: 5 }],
            align_to_ground: true,
        },
        AugmentStep::WorldFlip { axes: vec!["x".to_string()] },
        AugmentStep::WorldRotation { range_rad: [-std::f64::consts::FRAC_PI_4, std::f64::consts::FRAC_PI_4] },
        AugmentStep::WorldScaling { range: [0.95, 1.05] },
        AugmentStep::RangeFilter,
        AugmentStep::PointShuffle,
    ]
}

impl Config {
    /// Parses TOML text; `path` names the source in errors.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] with line and column, or [`ConfigError::Invalid`].
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = parse_toml(text, path)?;
        cfg.model.validate(path)?;
        if cfg.train.batch_size == 0 {
            return Err(ConfigError::Invalid {
                path: path.to_path_buf(),
                message: "train.batch_size must be positive".into(),
            });
        }
        Ok(cfg)
    }

    /// Reads a TOML file.
    ///
    /// # Errors
    /// As [`Self::from_toml_str`], plus [`ConfigError::Io`].
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_toml_str(&read_text(path)?, path)
    }

    /// The resolved configuration (every default written out) as TOML.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] if serialisation fails (it does not for valid configs).
    pub fn to_toml_string(&self) -> Result<String, ConfigError> {
        toml::to_string_pretty(self)
            .map_err(|e| ConfigError::Invalid { path: PathBuf::from("<memory>"), message: e.to_string() })
    }

    /// Writes the resolved configuration atomically.
    ///
    /// # Errors
    /// [`ConfigError::Io`].
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let text = self.to_toml_string()?;
        crashd_io::write_atomic(path, text.as_bytes())
            .map_err(|e| ConfigError::Io { path: path.to_path_buf(), source: std::io::Error::other(e.to_string()) })
    }

    /// The configuration with `key=value` overrides applied, as mmdetection3d's `--cfg-options`: `key` is a dotted
    /// path into the TOML (`train.lr_max`, `post.vote_iou`, `augment.0.kind`: a number indexes an array), `value`
    /// a TOML value (`0.001`, `true`, `[1, 2]`, `"val"`; a bare word is a string). A key that does not exist is an
    /// error (a typo must not be ignored), and the result is checked like a file.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the override that does not fit, or the checks of [`Self::from_toml_str`].
    pub fn with_overrides(&self, sets: &[String]) -> Result<Self, ConfigError> {
        if sets.is_empty() {
            return Ok(self.clone());
        }
        let invalid = |message: String| ConfigError::Invalid { path: PathBuf::from("--set"), message };
        let mut root = toml::Value::try_from(self).map_err(|e| invalid(e.to_string()))?;
        for set in sets {
            let Some((key, raw)) = set.split_once('=') else {
                return Err(invalid(format!("`{set}`: expected key=value, e.g. train.lr_max=0.001")));
            };
            let (key, raw) = (key.trim(), raw.trim());
            let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(raw.to_string()));
            let mut at = &mut root;
            for (i, part) in key.split('.').enumerate() {
                let here = key.split('.').take(i).collect::<Vec<_>>().join(".");
                at = match at {
                    toml::Value::Table(t) => {
                        let known: Vec<&str> = t.keys().map(String::as_str).collect();
                        let list = known.join(", ");
                        t.get_mut(part)
                            .ok_or_else(|| invalid(format!("`{set}`: no key `{part}` in `{here}` (it has: {list})")))?
                    }
                    toml::Value::Array(a) => {
                        let n = a.len();
                        let idx = part.parse::<usize>().ok().filter(|&i| i < n);
                        let Some(idx) = idx else {
                            return Err(invalid(format!("`{set}`: `{here}` is a list of {n}; `{part}` is no index")));
                        };
                        &mut a[idx]
                    }
                    _ => return Err(invalid(format!("`{set}`: `{here}` is a value, not a table"))),
                };
            }
            *at = value;
            // Checked after each override, so that an error names the one that does not fit.
            let text = toml::to_string(&root).map_err(|e| invalid(format!("`{set}`: {e}")))?;
            if let Err(e) = Self::from_toml_str(&text, Path::new("--set")) {
                let why = match e {
                    ConfigError::Parse { message, .. } | ConfigError::Invalid { message, .. } => message,
                    ConfigError::Io { source, .. } => source.to_string(),
                };
                return Err(invalid(format!("`{set}`: {why}")));
            }
        }
        let text = toml::to_string(&root).map_err(|e| invalid(e.to_string()))?;
        Self::from_toml_str(&text, Path::new("--set"))
    }

    /// One of the profiles shipped in `configs/` (`kitti`, `small`, `tiny`), compiled in.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for an unknown name.
    pub fn builtin(name: &str) -> Result<Self, ConfigError> {
        let text = match name {
            "kitti" | "pointpillars_kitti" => include_str!("../configs/pointpillars_kitti.toml"),
            "small" | "pointpillars_small" => include_str!("../configs/pointpillars_small.toml"),
            "tiny" | "pointpillars_tiny" => include_str!("../configs/pointpillars_tiny.toml"),
            _ => {
                return Err(ConfigError::Invalid {
                    path: PathBuf::from(name),
                    message: "unknown built-in profile (kitti, small, tiny)".into(),
                });
            }
        };
        Self::from_toml_str(text, Path::new(name))
    }
}

/// Parses TOML text into `T`; a syntax or schema error names `path`, its line and column.
///
/// # Errors
/// [`ConfigError::Parse`].
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| {
        let (line, column) = e.span().map_or((0, 0), |s| line_col(text, s.start));
        ConfigError::Parse { path: path.to_path_buf(), line, column, message: e.message().to_string() }
    })
}

/// A configuration file's text.
///
/// # Errors
/// [`ConfigError::Io`] naming the file.
pub fn read_text(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_path_buf(), source })
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_kitti_pointpillars() {
        let c = Config::default();
        assert_eq!(c.model.voxel.grid_size(), (432, 496));
        assert_eq!(c.model.feature_map_size(), (216, 248, 2));
        assert_eq!(c.model.anchors_per_location(), 2);
        c.model.validate(Path::new("x")).unwrap();
    }

    #[test]
    fn builtins_parse_and_validate() {
        for name in ["kitti", "small", "tiny"] {
            let c = Config::builtin(name).unwrap();
            assert_eq!(c.name, name);
        }
        assert_eq!(Config::builtin("kitti").unwrap().model, ModelConfig::default());
    }

    #[test]
    fn resolved_round_trip() {
        let c = Config::builtin("small").unwrap();
        let text = c.to_toml_string().unwrap();
        let back = Config::from_toml_str(&text, Path::new("r")).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn errors_carry_line_and_column() {
        let text = "name = \"x\"\n[model]\npfn_channels = \"oops\"\n";
        match Config::from_toml_str(text, Path::new("f.toml")) {
            Err(ConfigError::Parse { line, column, .. }) => {
                assert_eq!(line, 3);
                assert!(column >= 1);
            }
            other => panic!("{other:?}"),
        }
        let bad = "[model.voxel]\npillar_m = [0.3, 0.16]\n";
        assert!(matches!(Config::from_toml_str(bad, Path::new("f")), Err(ConfigError::Invalid { .. })));
    }

    #[test]
    fn augment_list_parses_in_order() {
        let text = r#"
[[augment]]
kind = "gt_sampling"
groups = [{ class_name = "Car", count = 10, min_points = 5 }]
[[augment]]
kind = "external"
name = "vfield"
[[augment]]
kind = "world_flip"
axes = ["x"]
[[augment]]
kind = "point_shuffle"
"#;
        let c = Config::from_toml_str(text, Path::new("a")).unwrap();
        assert_eq!(c.augment.len(), 4);
        assert!(matches!(&c.augment[1], AugmentStep::External { name } if name == "vfield"));
    }

    #[test]
    fn overrides_set_dotted_keys_and_refuse_typos() {
        let c = Config::builtin("small").unwrap();
        let sets = ["train.lr_max=0.001", "train.epochs = 7", "data.val_split=test", "post.score_threshold=0.2"];
        let o = c.with_overrides(&sets.map(String::from)).unwrap();
        assert_eq!(o.train.lr_max, 0.001);
        assert_eq!(o.train.epochs, 7);
        assert_eq!(o.data.val_split, "test");
        assert_eq!(o.post.score_threshold, 0.2);
        // Everything else is as it was.
        let back = Config { train: c.train.clone(), data: c.data.clone(), post: c.post.clone(), ..o.clone() };
        assert_eq!(back, c);
        let indexed = c.with_overrides(&["augment.3.range=[0.9, 1.1]".to_string()]).unwrap();
        assert!(matches!(indexed.augment[3], AugmentStep::WorldScaling { range } if range == [0.9, 1.1]));
        for bad in ["train.lr_mx=1", "train", "augment.99.kind=x", "train.epochs.x=1", "train.batch_size=0"] {
            let e = c.with_overrides(&[bad.to_string()]).unwrap_err().to_string();
            assert!(e.contains("--set"), "{bad}: {e}");
        }
        let e = c.with_overrides(&["train.lr_mx=1".to_string()]).unwrap_err().to_string();
        assert!(e.contains("no key `lr_mx` in `train`") && e.contains("lr_max"), "{e}");
        // A value of the wrong type is refused by the schema, naming the key.
        let e = c.with_overrides(&["train.epochs=many".to_string()]).unwrap_err().to_string();
        assert_eq!(
            e,
            "--set: invalid configuration: `train.epochs=many`: invalid type: string \"many\", expected usize"
        );
    }

    #[test]
    fn every_profile_validates_on_another_split_than_it_trains_on() {
        for name in ["kitti", "small", "tiny"] {
            let c = Config::builtin(name).unwrap();
            assert!(!c.data.train_split.is_empty(), "{name}");
            assert_ne!(c.data.train_split, c.data.val_split, "{name}");
        }
    }
}
