//! [`BankMeta`]: everything a bank's fields need to be applied as they were learned (lattice, eps, k, aggregation,
//! ray and clamp, the grouping and its bin edges, the class) and where they came from (seeds, detector, frames,
//! final loss and ASR). It becomes the safetensors `__metadata__`, one string per key.

use std::collections::BTreeMap;

use vfield_geom::{Aggregation, Bins, FieldParams, GroupBy, Slide};

/// The newest version of the file layout this crate writes and reads (it reads every version from 1). A bank is
/// written with the oldest version that can say what it holds: 1 for the paper's two-sided fields, 2 for a
/// one-sided [`Slide`] (the `slide` key), so that a reader that only knows version 1 refuses such a bank rather
/// than applying its fields both ways, and 3 for a pooled bank (variants learned against several detectors, the
/// `variant_detector_*` keys; [`crate::pool`]), so that an older reader refuses it rather than reporting one
/// detector for all its fields.
pub const FORMAT_VERSION: u32 = 3;

/// The bank-level `detector_config` of a pooled bank (its variants name their own detectors).
pub const POOLED: &str = "pooled";

/// The detector the fields were learned against.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct DetectorInfo {
    /// Its configuration's name (`small`, `kitti`, a file's `name`).
    pub config: String,
    /// sha256 of its weight file, hex.
    pub weights_sha256: String,
}

/// How one variant's learning ended.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct VariantStats {
    /// Its seed.
    pub seed: u64,
    /// Epochs run.
    pub epochs: usize,
    /// The adversarial loss of the last epoch (mean per deformed object).
    pub final_l_adv: f64,
    /// The attack success rate on the validation split at the end, percent (`None`: not measured).
    pub final_asr: Option<f64>,
    /// The detector this variant was learned against, in a pooled bank ([`crate::pool`]); `None` in a bank
    /// learned against one detector, whose [`BankMeta::detector`] says it.
    #[serde(default)]
    pub detector: Option<DetectorInfo>,
}

/// What a bank holds besides its vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct BankMeta {
    /// Lattice and application parameters.
    pub params: FieldParams,
    /// The grouping of objects into the G fields (kind and `G + 1` edges).
    pub bins: Bins,
    /// Variants per group (N).
    pub variants: usize,
    /// The object class the fields deform (KITTI spelling).
    pub class: String,
    /// Objects with fewer points inside their box are not deformed (in learning and in augmentation).
    pub min_points: usize,
    /// The Table 5 variant the fields were made as (`full`, `ray`, `unleash`, `no-learn`).
    pub variant_kind: String,
    /// The detector they were learned against.
    pub detector: DetectorInfo,
    /// Training frames used.
    pub frames: usize,
    /// Per variant, how its learning ended.
    pub stats: Vec<VariantStats>,
    /// The learning configuration, as TOML text (empty for hand-made banks).
    pub learn_config: String,
}

impl BankMeta {
    /// The oldest [`FORMAT_VERSION`] that holds this bank: 1, 2 for a one-sided [`Slide`], 3 for a pooled bank.
    #[must_use]
    pub fn format_version(&self) -> u32 {
        if self.is_pooled() {
            3
        } else if self.params.slide == Slide::Both {
            1
        } else {
            2
        }
    }

    /// Whether the variants name their own detectors (a pooled bank).
    #[must_use]
    pub fn is_pooled(&self) -> bool {
        self.stats.iter().any(|s| s.detector.is_some())
    }

    /// The detector variant `n` was learned against: its own in a pooled bank, else the bank's.
    #[must_use]
    pub fn detector_of(&self, n: usize) -> &DetectorInfo {
        self.stats.get(n).and_then(|s| s.detector.as_ref()).unwrap_or(&self.detector)
    }

    /// Metadata of a bank of `bins.len() x variants` fields with defaults for the rest.
    #[must_use]
    pub fn new(params: FieldParams, bins: Bins, variants: usize, class: &str) -> Self {
        Self {
            params,
            bins,
            variants,
            class: class.to_string(),
            min_points: 1,
            variant_kind: "full".to_string(),
            detector: DetectorInfo::default(),
            frames: 0,
            stats: Vec::new(),
            learn_config: String::new(),
        }
    }

    /// G.
    #[must_use]
    pub fn groups(&self) -> usize {
        self.bins.len()
    }

    /// The name of a grouping kind in files.
    #[must_use]
    pub fn group_by_name(by: GroupBy) -> &'static str {
        match by {
            GroupBy::RelativeRotation => "relative-rotation",
            GroupBy::Distance => "distance",
            GroupBy::PointCount => "point-count",
        }
    }

    fn group_by_from_name(s: &str) -> Option<GroupBy> {
        Some(match s {
            "relative-rotation" => GroupBy::RelativeRotation,
            "distance" => GroupBy::Distance,
            "point-count" => GroupBy::PointCount,
            _ => return None,
        })
    }

    /// The metadata as safetensors strings (keys sorted; numbers in their shortest round-trip form, lists as JSON
    /// arrays of numbers, so that Python's `json.loads` reads them).
    #[must_use]
    pub fn to_strings(&self) -> BTreeMap<String, String> {
        let p = &self.params;
        let json = |v: serde_json::Value| v.to_string();
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_string(), v);
        };
        put("format", "vfield-bank".into());
        put("format_version", self.format_version().to_string());
        put("class", self.class.clone());
        put("groups", self.groups().to_string());
        put("variants", self.variants.to_string());
        put("t", p.t.to_string());
        put("eps", p.eps.to_string());
        put("k", p.k.to_string());
        put("aggregation", p.aggregation.name().to_string());
        put("ray_constraint", p.ray_constraint.to_string());
        put("clamp", p.clamp.to_string());
        if p.slide != Slide::Both {
            put("slide", p.slide.name().to_string());
        }
        put("box_margin", p.box_margin.to_string());
        put("default_box", json(serde_json::json!(p.default_box)));
        put("grouping", Self::group_by_name(self.bins.by).to_string());
        put("bin_edges", json(serde_json::json!(self.bins.edges)));
        put("min_points", self.min_points.to_string());
        put("variant_kind", self.variant_kind.clone());
        put("detector_config", self.detector.config.clone());
        put("detector_sha256", self.detector.weights_sha256.clone());
        put("frames", self.frames.to_string());
        put("seeds", json(serde_json::json!(self.stats.iter().map(|s| s.seed).collect::<Vec<_>>())));
        put("epochs", json(serde_json::json!(self.stats.iter().map(|s| s.epochs).collect::<Vec<_>>())));
        put("final_l_adv", json(serde_json::json!(self.stats.iter().map(|s| s.final_l_adv).collect::<Vec<_>>())));
        put("final_asr", json(serde_json::json!(self.stats.iter().map(|s| s.final_asr).collect::<Vec<_>>())));
        if self.is_pooled() {
            let of = |n: usize| self.detector_of(n);
            let n = self.stats.len();
            put("variant_detector_config", json(serde_json::json!((0..n).map(|i| &of(i).config).collect::<Vec<_>>())));
            put(
                "variant_detector_sha256",
                json(serde_json::json!((0..n).map(|i| &of(i).weights_sha256).collect::<Vec<_>>())),
            );
        }
        put("learn_config", self.learn_config.clone());
        put("root_order", "(ix * ny + iy) * nz + iz, x along the heading, cell centres of B_o".into());
        m
    }

    /// Parses [`Self::to_strings`].
    ///
    /// # Errors
    /// [`MetaError`] naming the first missing or malformed key and what is wrong with it.
    pub fn from_strings(m: &std::collections::HashMap<String, String>) -> Result<Self, MetaError> {
        use MetaProblem as P;
        let get = |k: &str| m.get(k).ok_or_else(|| MetaError::new(k, P::Missing));
        let parse = |k: &str| -> Result<f64, MetaError> {
            let v = get(k)?;
            v.parse::<f64>().map_err(|source| MetaError::new(k, P::NotANumber { value: v.clone(), source }))
        };
        let parse_usize = |k: &str| -> Result<usize, MetaError> {
            let v = get(k)?;
            v.parse::<usize>().map_err(|source| MetaError::new(k, P::NotACount { value: v.clone(), source }))
        };
        let parse_bool = |k: &str| -> Result<bool, MetaError> {
            let v = get(k)?;
            v.parse::<bool>().map_err(|source| MetaError::new(k, P::NotABool { value: v.clone(), source }))
        };
        // Lists of numbers are parsed number by number with Rust's correctly rounded parser (serde_json's default
        // float parser may be off by an ulp, and a bank must read back bit for bit).
        let parse_list = |k: &str| -> Result<Vec<Option<f64>>, MetaError> {
            let v = get(k)?;
            number_list(v).map_err(|p| MetaError::new(k, p))
        };
        let floats = |k: &str| -> Result<Vec<f64>, MetaError> {
            parse_list(k)?.into_iter().map(|x| x.ok_or_else(|| MetaError::new(k, P::NullInList))).collect()
        };
        if get("format")? != "vfield-bank" {
            return Err(MetaError::new("format", P::NotABank { format: get("format")?.clone() }));
        }
        let version = parse_usize("format_version")?;
        if version == 0 || version > FORMAT_VERSION as usize {
            return Err(MetaError::new("format_version", P::Version { version }));
        }
        // Version 1 cannot hold `slide` (a writer that put one there made a file no reader can trust).
        let slide = match m.get("slide") {
            None => Slide::Both,
            Some(_) if version < 2 => return Err(MetaError::new("slide", P::SlideInVersion1)),
            Some(name) => {
                Slide::from_name(name).ok_or_else(|| MetaError::new("slide", P::UnknownSlide { name: name.clone() }))?
            }
        };
        let agg = get("aggregation")?;
        let aggregation = Aggregation::from_name(agg)
            .ok_or_else(|| MetaError::new("aggregation", P::UnknownAggregation { name: agg.clone() }))?;
        let default_box: [f64; 3] = floats("default_box")?
            .try_into()
            .map_err(|v: Vec<f64>| MetaError::new("default_box", P::BoxLength { numbers: v.len() }))?;
        let params = FieldParams {
            t: parse("t")?,
            default_box,
            eps: parse("eps")?,
            k: parse_usize("k")?,
            aggregation,
            ray_constraint: parse_bool("ray_constraint")?,
            clamp: parse_bool("clamp")?,
            box_margin: parse("box_margin")?,
            slide,
        };
        let by_name = get("grouping")?;
        let by = Self::group_by_from_name(by_name)
            .ok_or_else(|| MetaError::new("grouping", P::UnknownGrouping { name: by_name.clone() }))?;
        let edges = floats("bin_edges")?;
        let seeds = get("seeds").and_then(|v| {
            let t = v.trim().trim_start_matches('[').trim_end_matches(']');
            t.split(',')
                .filter(|x| !x.trim().is_empty())
                .map(|x| {
                    x.trim()
                        .parse::<u64>()
                        .map_err(|source| MetaError::new("seeds", P::BadSeed { value: x.into(), source }))
                })
                .collect::<Result<Vec<u64>, _>>()
        })?;
        let epochs = floats("epochs")?;
        let l_adv = floats("final_l_adv")?;
        let asr = parse_list("final_asr")?;
        if [epochs.len(), l_adv.len(), asr.len()].iter().any(|&n| n != seeds.len()) {
            return Err(MetaError::new("seeds", P::StatsLength));
        }
        // A pooled bank's detectors, one per variant (version 3 only, both lists or neither).
        let strings = |k: &str| -> Result<Option<Vec<String>>, MetaError> {
            match m.get(k) {
                None => Ok(None),
                Some(_) if version < 3 => Err(MetaError::new(k, P::PooledBeforeVersion3 { version })),
                Some(v) => serde_json::from_str(v).map(Some).map_err(|e| MetaError::new(k, e.into())),
            }
        };
        let detectors = match (strings("variant_detector_config")?, strings("variant_detector_sha256")?) {
            (None, None) => None,
            (Some(c), Some(h)) if c.len() == seeds.len() && h.len() == seeds.len() => Some(
                c.into_iter()
                    .zip(h)
                    .map(|(config, weights_sha256)| DetectorInfo { config, weights_sha256 })
                    .collect::<Vec<_>>(),
            ),
            (Some(_), Some(_)) => return Err(MetaError::new("variant_detector_config", P::StatsLength)),
            (c, _) => {
                let k = if c.is_none() { "variant_detector_config" } else { "variant_detector_sha256" };
                return Err(MetaError::new(k, P::Missing));
            }
        };
        let stats = (0..seeds.len())
            .map(|i| VariantStats {
                seed: seeds[i],
                epochs: epochs[i] as usize,
                final_l_adv: l_adv[i],
                final_asr: asr[i],
                detector: detectors.as_ref().map(|d| d[i].clone()),
            })
            .collect();
        Ok(Self {
            params,
            bins: Bins { by, edges },
            variants: parse_usize("variants")?,
            class: get("class")?.clone(),
            min_points: parse_usize("min_points")?,
            variant_kind: get("variant_kind")?.clone(),
            detector: DetectorInfo {
                config: get("detector_config")?.clone(),
                weights_sha256: get("detector_sha256")?.clone(),
            },
            frames: parse_usize("frames")?,
            stats,
            learn_config: get("learn_config")?.clone(),
        })
    }
}

/// A missing or malformed metadata entry (the reader of a file wraps it in [`crate::BankError::Metadata`],
/// which adds the file).
#[derive(Debug, thiserror::Error)]
#[error("metadata `{key}`: {problem}")]
pub struct MetaError {
    /// The key.
    pub key: String,
    /// What is wrong with it.
    pub problem: MetaProblem,
}

impl MetaError {
    /// The error of `key`.
    #[must_use]
    pub fn new(key: &str, problem: MetaProblem) -> Self {
        Self { key: key.to_string(), problem }
    }
}

/// What is wrong with a metadata entry.
#[derive(Debug, thiserror::Error)]
pub enum MetaProblem {
    /// The key is absent.
    #[error("missing")]
    Missing,
    /// A shard file's `shard` key is absent.
    #[error("missing: not a shard file")]
    NotAShard,
    /// Not a float.
    #[error("`{value}` is not a number: {source}")]
    NotANumber {
        /// The text.
        value: String,
        /// The parser's error.
        source: std::num::ParseFloatError,
    },
    /// Not a count.
    #[error("`{value}` is not a count: {source}")]
    NotACount {
        /// The text.
        value: String,
        /// The parser's error.
        source: std::num::ParseIntError,
    },
    /// Not `true` / `false`.
    #[error("`{value}` is not true/false: {source}")]
    NotABool {
        /// The text.
        value: String,
        /// The parser's error.
        source: std::str::ParseBoolError,
    },
    /// Not `[...]`.
    #[error("`{text}` is not a list of numbers")]
    NotAList {
        /// The text.
        text: String,
    },
    /// An item of a list is not a number.
    #[error("`{value}` in `{text}`: {source}")]
    BadListItem {
        /// The item.
        value: String,
        /// The whole list.
        text: String,
        /// The parser's error.
        source: std::num::ParseFloatError,
    },
    /// A `null` where every item must be a number.
    #[error("null in a list of numbers")]
    NullInList,
    /// The `format` key names something else.
    #[error("`{format}` is not a vfield bank")]
    NotABank {
        /// What it names.
        format: String,
    },
    /// Another format version.
    #[error("version {version}; this build reads versions 1 to {FORMAT_VERSION}")]
    Version {
        /// The file's.
        version: usize,
    },
    /// An aggregation mode this build does not know.
    #[error("unknown mode `{name}`")]
    UnknownAggregation {
        /// The name.
        name: String,
    },
    /// A slide this build does not know.
    #[error("unknown slide `{name}` ({})", vfield_geom::Slide::CHOICES)]
    UnknownSlide {
        /// The name.
        name: String,
    },
    /// A `slide` key in a version-1 file, which has none.
    #[error("a version-1 bank has no `slide` (one-sided banks are version 2)")]
    SlideInVersion1,
    /// `default_box` is not three numbers.
    #[error("{numbers} numbers, expected [l, w, h]")]
    BoxLength {
        /// How many there are.
        numbers: usize,
    },
    /// A grouping this build does not know.
    #[error("unknown grouping `{name}`")]
    UnknownGrouping {
        /// The name.
        name: String,
    },
    /// A seed that is not a u64.
    #[error("`{value}`: {source}")]
    BadSeed {
        /// The text.
        value: String,
        /// The parser's error.
        source: std::num::ParseIntError,
    },
    /// The per-variant lists differ in length.
    #[error("seeds, epochs, final_l_adv, final_asr and (pooled) variant_detector_* differ in length")]
    StatsLength,
    /// A pooled bank's per-variant detectors in a file of a version before 3.
    #[error("version {version} has no per-variant detectors (pooled banks are version 3)")]
    PooledBeforeVersion3 {
        /// The file's version.
        version: usize,
    },
    /// The bin edges are not G + 1 ascending numbers.
    #[error("{edges} edges, expected G + 1 ascending ones")]
    BinEdges {
        /// How many there are.
        edges: usize,
    },
    /// A shard's `shard` key is not `i/K`.
    #[error(transparent)]
    Shard(#[from] crate::shard::BadShard),
    /// A shard's `shard_variants` key is not a JSON list of counts.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

/// A JSON list of numbers (or `null`s), parsed with Rust's correctly rounded float parser.
fn number_list(text: &str) -> Result<Vec<Option<f64>>, MetaProblem> {
    let t = text.trim();
    let inner = t
        .strip_prefix('[')
        .and_then(|r| r.strip_suffix(']'))
        .ok_or_else(|| MetaProblem::NotAList { text: t.to_string() })?;
    if inner.trim().is_empty() {
        return Ok(Vec::new());
    }
    inner
        .split(',')
        .map(|x| match x.trim() {
            "null" => Ok(None),
            v => v.parse::<f64>().map(Some).map_err(|source| MetaProblem::BadListItem {
                value: v.to_string(),
                text: t.to_string(),
                source,
            }),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_reads_back_bit_for_bit() {
        let mut m = BankMeta::new(FieldParams::default(), Bins::relative_rotation(12), 3, "Car");
        m.stats = (0..3)
            .map(|i| VariantStats {
                seed: u64::MAX - i,
                epochs: 4,
                final_l_adv: 0.1 + i as f64 / 3.0,
                final_asr: (i > 0).then_some(61.0 / 3.0),
                detector: None,
            })
            .collect();
        let strings: std::collections::HashMap<String, String> = m.to_strings().into_iter().collect();
        assert_eq!(BankMeta::from_strings(&strings).unwrap(), m);
        assert!(!strings.contains_key("variant_detector_config") && strings["format_version"] == "1");
        assert_eq!(number_list("[1, null, -2.5e-3]").unwrap(), vec![Some(1.0), None, Some(-0.0025)]);
        assert!(number_list("1, 2").is_err());
        let mut bad = strings.clone();
        bad.insert("format_version".into(), "7".into());
        assert_eq!(BankMeta::from_strings(&bad).unwrap_err().key, "format_version");
    }

    #[test]
    fn a_one_sided_bank_needs_version_2_and_a_two_sided_one_stays_version_1() {
        let both = BankMeta::new(FieldParams::default(), Bins::relative_rotation(12), 1, "Car");
        let s = both.to_strings();
        assert_eq!((s["format_version"].as_str(), s.get("slide")), ("1", None));
        for slide in [Slide::Away, Slide::Toward] {
            let p = FieldParams { slide, ..FieldParams::default() };
            let m = BankMeta::new(p, Bins::relative_rotation(12), 1, "Car");
            let strings: std::collections::HashMap<String, String> = m.to_strings().into_iter().collect();
            assert_eq!((strings["format_version"].as_str(), strings["slide"].as_str()), ("2", slide.name()));
            assert_eq!(BankMeta::from_strings(&strings).unwrap().params.slide, slide);
            // A version-1 file cannot say `slide`.
            let mut v1 = strings.clone();
            v1.insert("format_version".into(), "1".into());
            assert_eq!(BankMeta::from_strings(&v1).unwrap_err().key, "slide");
            let mut bad = strings.clone();
            bad.insert("slide".into(), "sideways".into());
            let e = BankMeta::from_strings(&bad).unwrap_err();
            assert_eq!(e.key, "slide");
            assert!(e.to_string().contains("sideways"), "{e}");
        }
    }
}
