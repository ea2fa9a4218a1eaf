//! Banks learned beyond one machine. A variant (its G fields, learned together on the same frames) is the unit of
//! work; [`ShardSpec`] `i/K` owns the variants `n` with `n % K == i`; a [`Shard`] file holds them with the full
//! bank's metadata, and [`merge`] joins the shards into the bank an unsharded run writes, byte for byte.

use std::path::{Path, PathBuf};

use vfield_geom::VectorField;

use crate::bank::FieldBank;
use crate::error::{BankError, MergeProblem, TensorProblem};
use crate::format::{Tensor32, from_bytes, read_file, to_bytes, write_atomic};
use crate::meta::{BankMeta, MetaError, MetaProblem, VariantStats};

/// A shard that is not `i/K` with `0 <= i < K`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("shard `{text}`: expected i/K with 0 <= i < K, e.g. 0/4")]
pub struct BadShard {
    /// The text given.
    pub text: String,
}

/// Shard `index` of `count` (0-based), as `vfield learn --shard i/K` or a scheduler's array index gives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSpec {
    /// This shard, `0..count`.
    pub index: usize,
    /// Shards in all.
    pub count: usize,
}

impl ShardSpec {
    /// The whole job in one shard.
    pub const ALL: Self = Self { index: 0, count: 1 };

    /// Parses `i/K`.
    ///
    /// # Errors
    /// [`BadShard`] quoting the text.
    pub fn parse(s: &str) -> Result<Self, BadShard> {
        let bad = || BadShard { text: s.to_string() };
        let (i, k) = s.split_once('/').ok_or_else(bad)?;
        let index = i.trim().parse::<usize>().map_err(|_| bad())?;
        let count = k.trim().parse::<usize>().map_err(|_| bad())?;
        Self::new(index, count).ok_or_else(bad)
    }

    /// `None` unless `index < count`.
    #[must_use]
    pub fn new(index: usize, count: usize) -> Option<Self> {
        (index < count).then_some(Self { index, count })
    }

    /// The variants of `0..variants` this shard owns.
    #[must_use]
    pub fn variants(&self, variants: usize) -> Vec<usize> {
        (0..variants).filter(|n| n % self.count == self.index).collect()
    }
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// A shard's content: the full bank's metadata (with the stats of its own variants only), and for each of its
/// variants the G fields.
#[derive(Debug, Clone, PartialEq)]
pub struct Shard {
    /// Which shard.
    pub spec: ShardSpec,
    /// The bank's metadata; `stats` holds this shard's variants, in `variants` order.
    pub meta: BankMeta,
    /// The variants held, ascending.
    pub variants: Vec<usize>,
    /// `fields[j][g]`: variant `variants[j]`, group `g`.
    pub fields: Vec<Vec<VectorField>>,
}

impl Shard {
    /// The file's bytes: `fields` `[G, J, R, 3]` and the metadata plus `shard` and `shard_variants`.
    #[must_use]
    pub fn to_bytes(&self) -> Vec<u8> {
        let g = self.meta.groups();
        let r = self.fields.first().and_then(|f| f.first()).map_or(0, |f| f.vectors.len());
        let data = (0..g)
            .flat_map(|gi| self.fields.iter().flat_map(move |v| v[gi].vectors.iter().flatten().copied()))
            .collect();
        let t = Tensor32 { name: "fields".into(), shape: vec![g, self.variants.len(), r, 3], data };
        let mut m = self.meta.to_strings();
        m.insert("shard".into(), self.spec.to_string());
        m.insert("shard_variants".into(), serde_json::json!(self.variants).to_string());
        to_bytes(&[t], &m)
    }

    /// Writes the shard atomically (a retried task writes the same bytes over it).
    ///
    /// # Errors
    /// [`BankError::Os`].
    pub fn save(&self, path: &Path) -> Result<(), BankError> {
        write_atomic(path, &self.to_bytes())
    }

    /// Reads a shard file.
    ///
    /// # Errors
    /// [`BankError`] for a malformed file or metadata.
    pub fn load(path: &Path) -> Result<Self, BankError> {
        let bytes = read_file(path)?;
        let (mut strings, tensors) = from_bytes(&bytes, path)?;
        let meta_err = |source: MetaError| BankError::Metadata { path: path.into(), source: Box::new(source) };
        let problem = |key: &str, p: MetaProblem| meta_err(MetaError::new(key, p));
        let spec_text = strings.remove("shard").ok_or_else(|| problem("shard", MetaProblem::NotAShard))?;
        let spec = ShardSpec::parse(&spec_text).map_err(|e| problem("shard", e.into()))?;
        let variants: Vec<usize> = strings
            .remove("shard_variants")
            .ok_or_else(|| problem("shard_variants", MetaProblem::Missing))
            .and_then(|t| serde_json::from_str(&t).map_err(|e| problem("shard_variants", e.into())))?;
        let meta = BankMeta::from_strings(&strings).map_err(meta_err)?;
        let g = meta.groups();
        let t = tensors.iter().find(|t| t.name == "fields").ok_or_else(|| BankError::Tensor {
            path: path.into(),
            tensor: "fields".into(),
            problem: TensorProblem::Missing,
        })?;
        let j = variants.len();
        let ok = t.shape.len() == 4 && t.shape[0] == g && t.shape[1] == j && t.shape[3] == 3;
        if !ok {
            return Err(BankError::Tensor {
                path: path.into(),
                tensor: "fields".into(),
                problem: TensorProblem::ShardShape { found: t.shape.clone(), groups: g, variants: j },
            });
        }
        let r = t.shape[2];
        let field = |gi: usize, ji: usize| VectorField {
            vectors: t.data[(gi * j + ji) * r * 3..(gi * j + ji + 1) * r * 3]
                .chunks_exact(3)
                .map(|v| [v[0], v[1], v[2]])
                .collect(),
        };
        let fields = (0..j).map(|ji| (0..g).map(|gi| field(gi, ji)).collect()).collect();
        Ok(Self { spec, meta, variants, fields })
    }

    /// Splits a bank into the shard `spec` would have written.
    #[must_use]
    pub fn of_bank(bank: &FieldBank, spec: ShardSpec) -> Self {
        let n = bank.variants();
        let variants = spec.variants(n);
        let mut meta = bank.meta().clone();
        meta.stats = variants.iter().filter_map(|&v| bank.meta().stats.get(v).cloned()).collect();
        let fields =
            variants.iter().map(|&v| (0..bank.groups()).map(|g| bank.fields()[g * n + v].clone()).collect()).collect();
        Self { spec, meta, variants, fields }
    }
}

/// Joins shards into the bank: every variant exactly once, the same metadata apart from the stats, which are put
/// in variant order. The result equals, byte for byte, the bank of an unsharded run.
///
/// # Errors
/// [`BankError::Merge`] naming the shard that does not fit (other metadata, a variant twice, one missing), or the
/// bank's own checks.
pub fn merge(shards: &[(PathBuf, Shard)]) -> Result<FieldBank, BankError> {
    let Some((first_path, first)) = shards.first() else {
        return Err(BankError::Merge { path: PathBuf::from("<no shards>"), problem: MergeProblem::NoShards });
    };
    let n = first.meta.variants;
    let g = first.meta.groups();
    let base = |m: &BankMeta| BankMeta { stats: Vec::new(), ..m.clone() };
    let mut slots: Vec<Option<(Vec<VectorField>, VariantStats)>> = vec![None; n];
    for (path, s) in shards {
        let err = |problem: MergeProblem| BankError::Merge { path: path.clone(), problem };
        if base(&s.meta) != base(&first.meta) {
            return Err(err(MergeProblem::MetadataDiffers { first: first_path.clone() }));
        }
        if s.fields.len() != s.variants.len() || s.meta.stats.len() != s.variants.len() {
            return Err(err(MergeProblem::Counts {
                variants: s.variants.len(),
                fields: s.fields.len(),
                stats: s.meta.stats.len(),
            }));
        }
        for ((&v, f), st) in s.variants.iter().zip(&s.fields).zip(&s.meta.stats) {
            if v >= n || f.len() != g {
                return Err(err(MergeProblem::DoesNotFit { variant: v, groups_held: f.len(), groups: g, variants: n }));
            }
            if slots[v].is_some() {
                return Err(err(MergeProblem::Twice { variant: v }));
            }
            slots[v] = Some((f.clone(), st.clone()));
        }
    }
    let mut per_variant = Vec::with_capacity(n);
    let mut stats = Vec::with_capacity(n);
    for (v, slot) in slots.into_iter().enumerate() {
        let Some((f, st)) = slot else {
            return Err(BankError::Merge { path: first_path.clone(), problem: MergeProblem::Missing { variant: v } });
        };
        per_variant.push(f);
        stats.push(st);
    }
    let fields = (0..g).flat_map(|gi| per_variant.iter().map(move |f| f[gi].clone())).collect();
    FieldBank::new(BankMeta { stats, ..base(&first.meta) }, fields)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vfield_geom::field::Lattice;
    use vfield_geom::{Bins, FieldParams};

    fn bank() -> FieldBank {
        let mut meta = BankMeta::new(FieldParams::default(), Bins::relative_rotation(3), 5, "Car");
        meta.stats = (0..5)
            .map(|v| VariantStats { seed: 10 + v, epochs: 2, final_l_adv: 0.5, final_asr: None, detector: None })
            .collect();
        let lattice = Lattice::new(&meta.params).unwrap();
        let fields = (0..15).map(|i| VectorField::random_uniform(&lattice, 0.3, i)).collect();
        FieldBank::new(meta, fields).unwrap()
    }

    #[test]
    fn shards_merge_into_the_same_bytes() {
        let b = bank();
        let dir = tempfile::tempdir().unwrap();
        let mut shards = Vec::new();
        for i in (0..3).rev() {
            let spec = ShardSpec::new(i, 3).unwrap();
            let path = dir.path().join(format!("shard_{i}.safetensors"));
            Shard::of_bank(&b, spec).save(&path).unwrap();
            shards.push((path.clone(), Shard::load(&path).unwrap()));
        }
        assert_eq!(shards[2].1.variants, vec![0, 3]);
        assert_eq!(merge(&shards).unwrap().to_bytes(), b.to_bytes());
        // A shard missing, or given twice: named.
        let e = merge(&shards[..2]).unwrap_err();
        assert!(e.to_string().contains("variant 0 is in no shard"), "{e}");
        let twice = vec![shards[0].clone(), shards[0].clone()];
        assert!(merge(&twice).unwrap_err().to_string().contains("is in two shards"));
        // Another run's shard.
        let mut other = shards.clone();
        other[1].1.meta.class = "Van".into();
        assert!(merge(&other).unwrap_err().to_string().contains("metadata differs"));
    }

    #[test]
    fn shard_specs_parse_and_partition() {
        assert_eq!(ShardSpec::parse("1/4").unwrap(), ShardSpec { index: 1, count: 4 });
        assert!(ShardSpec::parse("4/4").is_err());
        assert!(ShardSpec::parse("x").is_err());
        let all: Vec<usize> = (0..3).flat_map(|i| ShardSpec::new(i, 3).unwrap().variants(7)).collect();
        let mut sorted = all.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..7).collect::<Vec<_>>());
    }
}
