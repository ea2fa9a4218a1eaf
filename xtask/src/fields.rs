//! `cargo xtask field-study`: the measurements of the paper's Table 5 (no-learn / unleash / ray / full), supp.
//! Table 10 (aggregation x k, G = 12) and Table 7 (G in {1, 4, 12, 24}), each with the displacement clamp on
//! and off and the rotation bins as they are and shifted by half a bin, against one trained detector run. Every
//! configuration is one `vfield learn` (one variant per seed) whose bank records its final ASR on the val split;
//! a bank already there is not learned again, so a killed study continues where it stopped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::Vfield;

/// One learning configuration of the study.
#[derive(Debug, Clone, PartialEq)]
struct Case {
    variant: &'static str,
    aggregation: &'static str,
    k: usize,
    groups: usize,
    clamp: bool,
    offset: f64,
    seed: u64,
}

impl Case {
    fn base(seed: u64) -> Self {
        Self { variant: "full", aggregation: "inverse-distance", k: 2, groups: 12, clamp: true, offset: 0.0, seed }
    }

    fn name(&self) -> String {
        format!(
            "{}_{}_k{}_g{}_{}_off{}_s{}",
            self.variant,
            self.aggregation,
            self.k,
            self.groups,
            if self.clamp { "clamp" } else { "noclamp" },
            (self.offset * 10.0).round() as i64,
            self.seed
        )
    }

    fn toml(&self, s: &Study) -> String {
        let (epochs, frames, val_frames) = (s.epochs, s.frames, s.val_frames);
        format!(
            "name = \"{}\"\n[field]\naggregation = \"{}\"\nk = {}\nclamp = {}\n[grouping]\ngroups = {}\noffset_bins = {}\n\
             [learn]\nvariant = \"{}\"\nvariants = 1\nepochs = {epochs}\nseed = {}\nval_every = 0\n\
             max_frames = {frames}\nmax_val_frames = {val_frames}\n",
            self.name(),
            self.aggregation,
            self.k,
            self.clamp,
            self.groups,
            self.offset,
            self.variant,
            self.seed
        )
    }
}

/// The study's sizes.
#[derive(Debug, Clone, Copy)]
struct Study {
    /// Epochs per field.
    epochs: usize,
    /// Seeds of Table 5.
    seeds: u64,
    /// Seeds of the ablations (Tables 10 and 7).
    ablation_seeds: u64,
    /// Training frames per field (0: the whole train split).
    frames: usize,
    /// Validation frames for the ASR (0: the whole val split).
    val_frames: usize,
}

/// The aggregation x k columns of Table 10.
const TABLE10: [(&str, usize); 9] = [
    ("nearest", 1),
    ("sum", 2),
    ("sum", 3),
    ("average", 2),
    ("average", 3),
    ("distance-literal", 2),
    ("distance-literal", 3),
    ("inverse-distance", 2),
    ("inverse-distance", 3),
];

/// The cases of each table.
fn tables(seeds: u64, ablation_seeds: u64) -> Vec<(&'static str, Vec<Case>)> {
    let mut t5 = Vec::new();
    for variant in ["no-learn", "unleash", "ray", "full"] {
        for seed in 0..seeds {
            t5.push(Case { variant, ..Case::base(seed) });
        }
    }
    let mut t10 = Vec::new();
    let mut t7 = Vec::new();
    for seed in 0..ablation_seeds {
        for clamp in [true, false] {
            for (aggregation, k) in TABLE10 {
                t10.push(Case { aggregation, k, clamp, ..Case::base(seed) });
            }
        }
        for offset in [0.0, 0.5] {
            for clamp in [true, false] {
                for groups in [1, 4, 12, 24] {
                    t7.push(Case { groups, clamp, offset, ..Case::base(seed) });
                }
            }
        }
    }
    vec![("table5", t5), ("table10", t10), ("table7", t7)]
}

/// The final ASR a bank file records (its `final_asr` metadata, first variant).
fn asr_of(vf: &Vfield, bank: &Path) -> Result<Option<f64>> {
    let out = vf.output(&["bank", "inspect", "--json", &bank.to_string_lossy()])?;
    let json: serde_json::Value =
        serde_json::from_str(&out).with_context(|| format!("bank inspect {}", bank.display()))?;
    let text = json["metadata"]["final_asr"].as_str().unwrap_or("[]");
    let list: serde_json::Value = serde_json::from_str(text).unwrap_or(serde_json::Value::Null);
    Ok(list.get(0).and_then(serde_json::Value::as_f64))
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

pub fn field_study(extra: &[String]) -> Result<()> {
    let root = crate::root()?;
    let (mut run, mut data, mut out, mut only) = (None, None, root.join("target/field-study"), None::<String>);
    let mut study = Study { epochs: 3, seeds: 3, ablation_seeds: 1, frames: 0, val_frames: 0 };
    let mut it = extra.iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--run" => run = Some(PathBuf::from(val()?)),
            "--data" => data = Some(PathBuf::from(val()?)),
            "--out" => out = PathBuf::from(val()?),
            "--epochs" => study.epochs = val()?.parse().context("--epochs")?,
            "--seeds" => study.seeds = val()?.parse().context("--seeds")?,
            "--ablation-seeds" => study.ablation_seeds = val()?.parse().context("--ablation-seeds")?,
            "--frames" => study.frames = val()?.parse().context("--frames")?,
            "--val-frames" => study.val_frames = val()?.parse().context("--val-frames")?,
            "--only" => only = Some(val()?.clone()),
            other => bail!(
                "unknown field-study option `{other}` (--run RUN --data DIR [--out DIR] [--epochs N] [--seeds K] \
                 [--ablation-seeds K] [--frames N] [--val-frames N] [--only table5|table10|table7])"
            ),
        }
    }
    let (Some(run), Some(data)) = (run, data) else {
        bail!("field-study needs --run RUN (a trained detector, e.g. the learning check's) and --data DIR");
    };
    let vf = Vfield::build(&root)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut results: BTreeMap<String, (Case, Option<f64>, f64)> = BTreeMap::new();
    let s = |p: &Path| p.to_string_lossy().into_owned();
    for (table, cases) in tables(study.seeds, study.ablation_seeds) {
        if only.as_deref().is_some_and(|o| o != table) {
            continue;
        }
        for case in cases {
            let name = case.name();
            if results.contains_key(&name) {
                continue;
            }
            let bank = out.join(format!("{name}.safetensors"));
            let t0 = std::time::Instant::now();
            if !bank.exists() {
                let cfg = out.join(format!("{name}.toml"));
                std::fs::write(&cfg, case.toml(&study)).with_context(|| format!("writing {}", cfg.display()))?;
                vf.run(
                    &format!("{table}: {name}"),
                    &[
                        "learn",
                        "--run",
                        &s(&run),
                        "--data",
                        &s(&data),
                        "--out",
                        &s(&bank),
                        "--config",
                        &s(&cfg),
                        "--quiet",
                    ],
                )?;
            }
            let asr = asr_of(&vf, &bank)?;
            results.insert(name, (case, asr, t0.elapsed().as_secs_f64()));
        }
    }
    let md = report(&results, &study);
    std::fs::write(out.join("results.md"), &md).context("writing results.md")?;
    let json: Vec<serde_json::Value> = results
        .iter()
        .map(|(n, (c, a, t))| {
            serde_json::json!({"name": n, "variant": c.variant, "aggregation": c.aggregation, "k": c.k, "groups": c.groups,
                "clamp": c.clamp, "offset_bins": c.offset, "seed": c.seed, "asr": a, "seconds": t})
        })
        .collect();
    std::fs::write(out.join("results.json"), serde_json::to_string_pretty(&json)?).context("writing results.json")?;
    print!("{md}");
    Ok(())
}

fn report(results: &BTreeMap<String, (Case, Option<f64>, f64)>, study: &Study) -> String {
    use std::fmt::Write as _;
    let find = |c: &Case| results.get(&c.name()).and_then(|r| r.1);
    // Mean +- sd of a case over the ablation seeds (the value alone for one seed).
    let cell = |c: &Case| {
        let v: Vec<f64> = (0..study.ablation_seeds).filter_map(|seed| find(&Case { seed, ..c.clone() })).collect();
        match v.len() {
            0 => "-".to_string(),
            1 => format!("{:.1}", v[0]),
            _ => {
                let (m, sd) = mean_sd(&v);
                format!("{m:.1} +- {sd:.1}")
            }
        }
    };
    let seeds = study.seeds;
    let frames = |n: usize| if n == 0 { "all".to_string() } else { n.to_string() };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Field study ({} epochs per field, one variant per run, {} training frames, ASR % on {} val frames)\n",
        study.epochs,
        frames(study.frames),
        frames(study.val_frames)
    );
    let _ = writeln!(
        s,
        "## Table 5: constraints (G = 12, inverse-distance k = 2, clamp on; mean +- sd over {seeds} seeds)\n"
    );
    let _ = writeln!(s, "| variant | ASR | per seed |\n|---|---:|---|");
    for variant in ["no-learn", "unleash", "ray", "full"] {
        let v: Vec<f64> = (0..seeds).filter_map(|seed| find(&Case { variant, ..Case::base(seed) })).collect();
        let (m, sd) = mean_sd(&v);
        let per: Vec<String> = v.iter().map(|x| format!("{x:.1}")).collect();
        let _ = writeln!(s, "| {variant} | {m:.1} +- {sd:.1} | {} |", per.join(", "));
    }
    let over = if study.ablation_seeds > 1 {
        format!("mean +- sd over {} seeds", study.ablation_seeds)
    } else {
        "seed 0".to_string()
    };
    let _ = writeln!(s, "\n## Table 10: aggregation x k ({over})\n");
    let _ = writeln!(
        s,
        "| G | clamp | {} |\n|---|---|{}",
        TABLE10.iter().map(|(a, k)| format!("{a} k{k}")).collect::<Vec<_>>().join(" | "),
        "---:|".repeat(TABLE10.len())
    );
    for clamp in [true, false] {
        let cells: Vec<String> =
            TABLE10.iter().map(|&(aggregation, k)| cell(&Case { aggregation, k, clamp, ..Case::base(0) })).collect();
        let _ = writeln!(s, "| 12 | {} | {} |", if clamp { "on" } else { "off" }, cells.join(" | "));
    }
    let _ = writeln!(s, "\n## Table 7: G (inverse-distance k = 2, {over})\n");
    let _ = writeln!(s, "| bins | clamp | G = 1 | G = 4 | G = 12 | G = 24 |\n|---|---|---:|---:|---:|---:|");
    for offset in [0.0, 0.5] {
        for clamp in [true, false] {
            let cells: Vec<String> =
                [1, 4, 12, 24].iter().map(|&groups| cell(&Case { groups, clamp, offset, ..Case::base(0) })).collect();
            let bins = if offset == 0.0 { "as today" } else { "shifted 1/2" };
            let _ = writeln!(s, "| {bins} | {} | {} |", if clamp { "on" } else { "off" }, cells.join(" | "));
        }
    }
    s
}
