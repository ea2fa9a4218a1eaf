//! `vfield bank inspect BANK` (shapes, metadata, per-group magnitudes and the share of vectors at the eps bound)
//! `vfield bank merge --out BANK SHARD...` (joins the shards of a sharded `vfield learn`) and
//! `vfield bank pool --out BANK BANK...` (the variants of banks learned against several detectors, as one bank).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use vfield_bank::{FieldBank, Shard};

/// Arguments of `vfield bank`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Print a bank's shapes, metadata and per-group magnitude statistics.
    Inspect {
        /// The bank file.
        bank: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Join shard files into one bank (every variant exactly once).
    Merge {
        /// The bank to write.
        #[arg(long)]
        out: PathBuf,
        /// The shard files.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
    },
    /// Pool the variants of banks learned against several detectors (e.g. each seed's standard detector) into one
    /// bank, in the order given; they must apply their fields alike (docs/BANK.md, "Pooled banks").
    Pool {
        /// The bank to write.
        #[arg(long)]
        out: PathBuf,
        /// The banks, two or more.
        #[arg(required = true, num_args = 2..)]
        banks: Vec<PathBuf>,
    },
}

/// Magnitudes of one group's fields (all variants).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GroupStats {
    /// The group.
    pub group: usize,
    /// Mean `|v|_2`, metres.
    pub mean_norm_m: f64,
    /// Largest `|v|_inf`, metres.
    pub max_abs_m: f64,
    /// Share of vector components at the eps bound (within 0.1 %), percent.
    pub at_bound_percent: f64,
}

/// Per-group statistics of a bank.
#[must_use]
pub fn group_stats(bank: &FieldBank) -> Vec<GroupStats> {
    let eps = bank.meta().params.eps;
    (0..bank.groups())
        .map(|g| {
            let (mut sum, mut max, mut at, mut n, mut comps) = (0.0f64, 0.0f64, 0usize, 0usize, 0usize);
            for v in 0..bank.variants() {
                for vec in &bank.fields()[g * bank.variants() + v].vectors {
                    sum += vec.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt();
                    n += 1;
                    for c in vec {
                        let a = f64::from(c.abs());
                        max = max.max(a);
                        at += usize::from(a >= eps * 0.999);
                        comps += 1;
                    }
                }
            }
            GroupStats {
                group: g,
                mean_norm_m: sum / n.max(1) as f64,
                max_abs_m: max,
                at_bound_percent: 100.0 * at as f64 / comps.max(1) as f64,
            }
        })
        .collect()
}

/// A pooled bank's variants as runs of one detector: `(first, past the last, detector)`.
#[must_use]
pub fn detector_runs(meta: &vfield_bank::BankMeta) -> Vec<(usize, usize, vfield_bank::DetectorInfo)> {
    let mut runs: Vec<(usize, usize, vfield_bank::DetectorInfo)> = Vec::new();
    for n in 0..meta.variants {
        let d = meta.detector_of(n);
        match runs.last_mut() {
            Some((_, to, last)) if last == d => *to = n + 1,
            _ => runs.push((n, n + 1, d.clone())),
        }
    }
    runs
}

/// Each file read by `load`, beside its path (an error names the file as a `what`).
fn load_each<T>(
    paths: &[PathBuf],
    what: &str,
    load: impl Fn(&Path) -> Result<T, vfield_bank::BankError>,
) -> Result<Vec<(PathBuf, T)>> {
    paths.iter().map(|p| Ok((p.clone(), load(p).with_context(|| format!("reading {what} {}", p.display()))?))).collect()
}

/// Writes the bank that `count` files (`what`) were joined into, and says so.
fn write_joined(verb: &str, count: usize, what: &str, bank: &FieldBank, out: &Path) -> Result<()> {
    bank.save(out).with_context(|| format!("writing {}", out.display()))?;
    println!("{verb} {count} {what} into a bank of {} x {} fields: {}", bank.groups(), bank.variants(), out.display());
    Ok(())
}

pub fn run(a: &Args) -> Result<()> {
    match &a.command {
        Command::Inspect { bank, json } => {
            let b = FieldBank::load(bank)?;
            let stats = group_stats(&b);
            let meta = b.meta().to_strings();
            if *json {
                let v = serde_json::json!({
                    "fields": [b.groups(), b.variants(), b.lattice().len(), 3],
                    "roots": [b.lattice().len(), 3],
                    "metadata": meta,
                    "groups": stats,
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
                return Ok(());
            }
            println!("{}", bank.display());
            println!(
                "  fields  f32 [{}, {}, {}, 3]  (G groups, N variants, R roots)",
                b.groups(),
                b.variants(),
                b.lattice().len()
            );
            println!("  roots   f32 [{}, 3]  lattice {:?}", b.lattice().len(), b.lattice().dims());
            for (k, v) in &meta {
                if !matches!(k.as_str(), "learn_config" | "variant_detector_config" | "variant_detector_sha256") {
                    println!("  {k:<16} {v}");
                }
            }
            if b.meta().is_pooled() {
                println!("  pooled from");
                for (from, to, d) in detector_runs(b.meta()) {
                    println!("    variants {from}..{to}  {}  sha256 {}", d.config, d.weights_sha256);
                }
            }
            println!("  group  mean |v|_2   max |v|_inf   at eps bound");
            for s in &stats {
                println!(
                    "  {:5}  {:8.1} cm  {:9.1} cm  {:10.1} %",
                    s.group,
                    100.0 * s.mean_norm_m,
                    100.0 * s.max_abs_m,
                    s.at_bound_percent
                );
            }
            Ok(())
        }
        Command::Merge { out, shards } => {
            let loaded = load_each(shards, "shard", Shard::load)?;
            write_joined("merged", loaded.len(), "shards", &vfield_bank::merge(&loaded)?, out)
        }
        Command::Pool { out, banks } => {
            let loaded = load_each(banks, "bank", FieldBank::load)?;
            write_joined("pooled", loaded.len(), "banks", &vfield_bank::pool(&loaded)?, out)
        }
    }
}
