//! The TOML configuration of `vfield learn`: the field (lattice, eps, k, aggregation, ray, clamp), the grouping,
//! and the learning schedule. Every default is the paper's (supp. implementation details) unless stated.

use std::path::Path;

use serde::{Deserialize, Serialize};
use vfield_geom::{Aggregation, Bins, FieldParams, GroupBy, Slide, Variant};

/// Errors of reading a configuration: vfield-detect's (the same file-and-place messages for every TOML of the
/// project).
pub use vfield_detect::config::ConfigError;

/// How the vectors are laid out and applied (`[field]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FieldConfig {
    /// Lattice step, metres (0.20).
    pub t: f64,
    /// `B_o` `(l, w, h)`, metres (4.6, 1.8, 1.6).
    pub default_box: [f64; 3],
    /// The L-inf bound on the vectors, metres (0.30).
    pub eps: f64,
    /// Neighbour roots per point (2).
    pub k: usize,
    /// `nearest`, `sum`, `average`, `distance-literal`, `inverse-distance`.
    pub aggregation: String,
    /// Slide points along their view rays only (true).
    pub ray_constraint: bool,
    /// Also bound each point's displacement by eps (true).
    pub clamp: bool,
    /// Which way along the ray points may move: `both` (the paper's), or the one-sided diagnostics `away` (dents
    /// only) and `toward` (bulges only). Left out of a written config when `both`, so that configs and banks of
    /// the paper's fields keep their bytes.
    #[serde(skip_serializing_if = "is_both")]
    pub slide: String,
}

fn is_both(s: &str) -> bool {
    s == Slide::Both.name()
}

impl Default for FieldConfig {
    fn default() -> Self {
        let p = FieldParams::default();
        Self {
            t: p.t,
            default_box: p.default_box,
            eps: p.eps,
            k: p.k,
            aggregation: p.aggregation.name().to_string(),
            ray_constraint: p.ray_constraint,
            clamp: p.clamp,
            slide: p.slide.name().to_string(),
        }
    }
}

/// How objects are grouped into the G fields (`[grouping]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroupingConfig {
    /// `relative-rotation` (the paper's), `distance`, `point-count` (supp. Table 9).
    pub by: String,
    /// G (12).
    pub groups: usize,
    /// Relative-rotation bins shifted by this fraction of a bin (0: bin 0 starts at -pi, so the rear, side and
    /// front views fall on bin edges; 0.5 centres them in bins).
    pub offset_bins: f64,
}

impl Default for GroupingConfig {
    fn default() -> Self {
        Self { by: "relative-rotation".into(), groups: 12, offset_bins: 0.0 }
    }
}

/// The learning schedule (`[learn]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnConfig {
    /// The attacked class (KITTI spelling; must be one of the detector's).
    pub class: String,
    /// Table 5 variant: `full` (ray, k and aggregation as `[field]`), `ray` (k = 1), `unleash` (no ray, k = 1),
    /// `no-learn` (a random field under the full constraints, not learned).
    pub variant: String,
    /// N: variants per group (6).
    pub variants: usize,
    /// Objects with fewer points inside their box are not deformed (and not grouped).
    pub min_points: usize,
    /// Epochs over the training frames.
    pub epochs: usize,
    /// Frames per optimiser step.
    pub batch_size: usize,
    /// Adam's learning rate (0.05).
    pub lr: f64,
    /// Initial vectors uniform in `+-init` metres (0.01).
    pub init: f64,
    /// Master seed; variant `n` draws from its own seed derived from it.
    pub seed: u64,
    /// Proposals scoring at least this take part in the loss (0.1).
    pub min_score: f32,
    /// Use at most this many training frames (0: all).
    pub max_frames: usize,
    /// Measure the ASR on the validation frames every this many epochs (0: only at the end).
    pub val_every: usize,
    /// Use at most this many validation frames (0: all).
    pub max_val_frames: usize,
    /// The ASR logged after each epoch is measured on the first this many validation frames (0: all of them), the
    /// same frames every epoch so that the curve compares; a variant's final ASR (the bank's `final_asr`) is always
    /// measured on all of them.
    pub epoch_val_frames: usize,
    /// Stop a variant when its epoch loss has not fallen by `min_delta` (relative) for this many epochs (0: run
    /// every epoch).
    pub patience: usize,
    /// The relative improvement `patience` asks for.
    pub min_delta: f64,
}

impl LearnConfig {
    /// How many of `available` frames a limit of this config uses (`max_frames`, `max_val_frames`,
    /// `epoch_val_frames`): all of them for 0, otherwise at most the limit.
    #[must_use]
    pub fn frames_within(limit: usize, available: usize) -> usize {
        if limit == 0 { available } else { limit.min(available) }
    }
}

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            class: "Car".into(),
            variant: "full".into(),
            variants: 6,
            min_points: 5,
            epochs: 5,
            batch_size: 4,
            lr: 0.05,
            init: 0.01,
            seed: 0,
            min_score: 0.1,
            max_frames: 0,
            val_every: 1,
            max_val_frames: 0,
            epoch_val_frames: 100,
            patience: 0,
            min_delta: 0.01,
        }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Name recorded in the bank.
    pub name: String,
    /// `[field]`.
    pub field: FieldConfig,
    /// `[grouping]`.
    pub grouping: GroupingConfig,
    /// `[learn]`.
    pub learn: LearnConfig,
}

impl Config {
    /// Parses and checks TOML text (`path` names it in errors).
    ///
    /// # Errors
    /// [`ConfigError::Parse`] with line and column, [`ConfigError::Invalid`] for values that cannot work.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = vfield_detect::config::parse_toml(text, path)?;
        cfg.field_params(path)?;
        cfg.bins_checked(path)?;
        let invalid = |message: String| ConfigError::Invalid { path: path.to_path_buf(), message };
        let l = &cfg.learn;
        if l.variants == 0 || l.batch_size == 0 {
            return Err(invalid("learn.variants and learn.batch_size must be positive".into()));
        }
        let (lr_ok, init_ok) = (l.lr.is_finite() && l.lr > 0.0, l.init.is_finite() && l.init >= 0.0);
        if !(lr_ok && init_ok) {
            return Err(invalid(format!(
                "learn.lr ({}) must be positive and learn.init ({}) non-negative",
                l.lr, l.init
            )));
        }
        if !(0.0..1.0).contains(&l.min_score) {
            return Err(invalid(format!("learn.min_score {} must be in [0, 1)", l.min_score)));
        }
        Ok(cfg)
    }

    /// Reads a file.
    ///
    /// # Errors
    /// As [`Self::from_toml_str`], plus [`ConfigError::Io`].
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_toml_str(&vfield_detect::config::read_text(path)?, path)
    }

    /// The configuration as TOML (what a bank records).
    #[must_use]
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The Table 5 variant.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for an unknown name.
    pub fn variant(&self, path: &Path) -> Result<Variant, ConfigError> {
        Variant::from_name(&self.learn.variant).ok_or_else(|| ConfigError::Invalid {
            path: path.to_path_buf(),
            message: format!("learn.variant `{}` (use full, ray, unleash or no-learn)", self.learn.variant),
        })
    }

    /// The field parameters, with the variant's constraints applied over `[field]`.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for an unknown aggregation or variant, or a lattice that cannot be built.
    pub fn field_params(&self, path: &Path) -> Result<FieldParams, ConfigError> {
        let invalid = |message: String| ConfigError::Invalid { path: path.to_path_buf(), message };
        let f = &self.field;
        let aggregation = Aggregation::from_name(&f.aggregation).ok_or_else(|| {
            invalid(format!(
                "field.aggregation `{}` (use nearest, sum, average, distance-literal or inverse-distance)",
                f.aggregation
            ))
        })?;
        let slide = Slide::from_name(&f.slide)
            .ok_or_else(|| invalid(format!("field.slide `{}` (use {})", f.slide, Slide::CHOICES)))?;
        if !(f.eps.is_finite() && f.eps > 0.0) || f.k == 0 {
            return Err(invalid(format!("field.eps ({}) and field.k ({}) must be positive", f.eps, f.k)));
        }
        let base = FieldParams {
            t: f.t,
            default_box: f.default_box,
            eps: f.eps,
            k: f.k,
            aggregation,
            ray_constraint: f.ray_constraint,
            clamp: f.clamp,
            box_margin: 0.0,
            slide,
        };
        let params = match self.variant(path)? {
            // `full` is `[field]` as written (so the aggregation ablation can vary k and the mode).
            Variant::Full => base,
            v => base.with_variant(v),
        };
        vfield_geom::field::Lattice::new(&params).map_err(|e| invalid(format!("field: {e}")))?;
        Ok(params)
    }

    fn bins_checked(&self, path: &Path) -> Result<(), ConfigError> {
        let g = &self.grouping;
        let invalid = |message: String| ConfigError::Invalid { path: path.to_path_buf(), message };
        if g.groups == 0 {
            return Err(invalid("grouping.groups must be positive".into()));
        }
        if !matches!(g.by.as_str(), "relative-rotation" | "distance" | "point-count") {
            return Err(invalid(format!("grouping.by `{}` (use relative-rotation, distance or point-count)", g.by)));
        }
        if !(g.offset_bins.is_finite() && (0.0..1.0).contains(&g.offset_bins)) {
            return Err(invalid(format!("grouping.offset_bins {} must be in [0, 1)", g.offset_bins)));
        }
        Ok(())
    }

    /// The grouping's kind.
    #[must_use]
    pub fn group_by(&self) -> GroupBy {
        match self.grouping.by.as_str() {
            "distance" => GroupBy::Distance,
            "point-count" => GroupBy::PointCount,
            _ => GroupBy::RelativeRotation,
        }
    }

    /// The bins: equal relative-rotation bins (shifted by `offset_bins`), or quantiles of `values` (the training
    /// objects' distances or point counts) for the other groupings.
    #[must_use]
    pub fn bins(&self, values: &[f64]) -> Bins {
        let g = self.grouping.groups;
        match self.group_by() {
            GroupBy::RelativeRotation => {
                let pi = std::f64::consts::PI;
                let off = 2.0 * pi / g as f64 * self.grouping.offset_bins;
                Bins::equal_width(GroupBy::RelativeRotation, -pi + off, pi + off, g)
            }
            by => Bins::quantiles(by, values, g),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_errors_name_the_place() {
        let c = Config::from_toml_str("", Path::new("x.toml")).unwrap();
        let p = c.field_params(Path::new("x.toml")).unwrap();
        assert_eq!((p.t, p.eps, p.k, p.ray_constraint), (0.2, 0.3, 2, true));
        assert_eq!((c.grouping.groups, c.learn.variants, c.learn.lr, c.learn.init), (12, 6, 0.05, 0.01));
        let e = Config::from_toml_str("[learn]\nepochs = \"x\"\n", Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().starts_with("x.toml:2:"), "{e}");
        let e = Config::from_toml_str("[field]\naggregation = \"median\"\n", Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().contains("field.aggregation `median`"), "{e}");
        assert!(Config::from_toml_str("[learn]\nvariant = \"best\"\n", Path::new("x.toml")).is_err());
        assert!(Config::from_toml_str("[grouping]\noffset_bins = 1.5\n", Path::new("x.toml")).is_err());
        // The variants override the field's constraints.
        let c = Config::from_toml_str("[learn]\nvariant = \"unleash\"\n", Path::new("x.toml")).unwrap();
        let p = c.field_params(Path::new("x.toml")).unwrap();
        assert_eq!((p.k, p.ray_constraint), (1, false));
        // Half-bin shift: the side view (relative rotation pi / 2) falls in the middle of a bin.
        let c = Config::from_toml_str("[grouping]\noffset_bins = 0.5\n", Path::new("x.toml")).unwrap();
        let b = c.bins(&[]);
        let w = 2.0 * std::f64::consts::PI / 12.0;
        let half = std::f64::consts::FRAC_PI_2;
        assert_eq!(b.bin(half - 0.49 * w), b.bin(half + 0.49 * w));
    }

    #[test]
    fn slide_is_read_checked_and_written_only_when_one_sided() {
        let c = Config::from_toml_str("", Path::new("x.toml")).unwrap();
        assert_eq!(c.field_params(Path::new("x.toml")).unwrap().slide, Slide::Both);
        assert!(!c.to_toml().contains("slide"), "{}", c.to_toml());
        let c = Config::from_toml_str("[field]\nslide = \"away\"\n", Path::new("x.toml")).unwrap();
        assert_eq!(c.field_params(Path::new("x.toml")).unwrap().slide, Slide::Away);
        assert!(c.to_toml().contains("slide = \"away\""), "{}", c.to_toml());
        // A variant keeps the side (a random one-sided field is `no-learn` with `slide`).
        let c = Config::from_toml_str(
            "[field]\nslide = \"toward\"\n[learn]\nvariant = \"no-learn\"\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(c.field_params(Path::new("x.toml")).unwrap().slide, Slide::Toward);
        // Refused when the file is read, naming it.
        let e = Config::from_toml_str("[field]\nslide = \"out\"\n", Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().contains("x.toml") && e.to_string().contains("field.slide `out`"), "{e}");
    }
}
