//! `cargo xtask field-study`: the measurements of the paper's Table 5 (no-learn / unleash / ray / full), supp.
//! Table 10 (aggregation x k, G in {1, 12}) and Table 7 (G in {1, 4, 12, 24}), each with the displacement clamp on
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

    fn toml(&self, epochs: usize) -> String {
        format!(
            "name = \"{}\"\n[field]\naggregation = \"{}\"\nk = {}\nclamp = {}\n[grouping]\ngroups = {}\noffset_bins = {}\n\
             [learn]\nvariant = \"{}\"\nvariants = 1\nepochs = {epochs}\nseed = {}\nval_every = 0\n",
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

/// The cases of each table.
fn tables(seeds: u64) -> Vec<(&'static str, Vec<Case>)> {
    let mut t5 = Vec::new();
    for variant in ["no-learn", "unleash", "ray", "full"] {
        for seed in 0..seeds {
            t5.push(Case { variant, ..Case::base(seed) });
        }
    }
    let mut t10 = Vec::new();
    for groups in [1, 12] {
        for clamp in [true, false] {
            for (aggregation, k) in [
                ("nearest", 1),
                ("sum", 2),
                ("sum", 3),
                ("average", 2),
                ("average", 3),
                ("distance-literal", 2),
                ("distance-literal", 3),
                ("inverse-distance", 2),
                ("inverse-distance", 3),
            ] {
                t10.push(Case { aggregation, k, groups, clamp, ..Case::base(0) });
            }
        }
    }
    let mut t7 = Vec::new();
    for offset in [0.0, 0.5] {
        for clamp in [true, false] {
            for groups in [1, 4, 12, 24] {
                t7.push(Case { groups, clamp, offset, ..Case::base(0) });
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
    let (mut run, mut data, mut out, mut epochs, mut seeds, mut only) =
        (None, None, root.join("target/field-study"), 3usize, 3u64, None::<String>);
    let mut it = extra.iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--run" => run = Some(PathBuf::from(val()?)),
            "--data" => data = Some(PathBuf::from(val()?)),
            "--out" => out = PathBuf::from(val()?),
            "--epochs" => epochs = val()?.parse().context("--epochs")?,
            "--seeds" => seeds = val()?.parse().context("--seeds")?,
            "--only" => only = Some(val()?.clone()),
            other => bail!(
                "unknown field-study option `{other}` (--run RUN --data DIR [--out DIR] [--epochs N] [--seeds K] [--only table5|table10|table7])"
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
    for (table, cases) in tables(seeds) {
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
                std::fs::write(&cfg, case.toml(epochs)).with_context(|| format!("writing {}", cfg.display()))?;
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
    let md = report(&results, seeds, epochs);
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

fn report(results: &BTreeMap<String, (Case, Option<f64>, f64)>, seeds: u64, epochs: usize) -> String {
    use std::fmt::Write as _;
    let find = |c: &Case| results.get(&c.name()).and_then(|r| r.1);
    let cell = |c: &Case| find(c).map_or("-".to_string(), |a| format!("{a:.1}"));
    let mut s = String::new();
    let _ = writeln!(s, "# Field study ({epochs} epochs per field, one variant per run, ASR % on the val split)\n");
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
    let _ = writeln!(s, "\n## Table 10: aggregation x k (seed 0)\n");
    let heads = [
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
    let _ = writeln!(
        s,
        "| G | clamp | {} |\n|---|---|{}",
        heads.iter().map(|(a, k)| format!("{a} k{k}")).collect::<Vec<_>>().join(" | "),
        "---:|".repeat(heads.len())
    );
    for groups in [1, 12] {
        for clamp in [true, false] {
            let cells: Vec<String> = heads
                .iter()
                .map(|&(aggregation, k)| cell(&Case { aggregation, k, groups, clamp, ..Case::base(0) }))
                .collect();
            let _ = writeln!(s, "| {groups} | {} | {} |", if clamp { "on" } else { "off" }, cells.join(" | "));
        }
    }
    let _ = writeln!(s, "\n## Table 7: G (inverse-distance k = 2, seed 0)\n");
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
