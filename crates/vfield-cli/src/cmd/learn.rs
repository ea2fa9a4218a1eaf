//! `vfield learn`: learns the G x N adversarial vector fields of a bank against a trained detector run, on a
//! dataset's training split (ASR on its validation split), with checkpoints every epoch (a rerun resumes) and a
//! progress bar; `--shard i/K` (or a scheduler's array index) learns only a share of the variants.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use vfield_bank::ShardSpec;
use vfield_core::learn::{EpochRecord, LearnObserver, LearnOptions, file_sha256, learn};
use vfield_detect::Sample;
use vfield_detect::run::train::{load_run, run_weights};

/// Arguments of `vfield learn`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The detector's run directory (written by `vfield train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Dataset directory; its training split (the detector config's `data.train_split`) teaches the fields, its
    /// validation split gives the ASR.
    #[arg(long)]
    pub data: PathBuf,
    /// The bank to write (`.safetensors`); a shard writes `NAME.shard-I-of-K.safetensors` beside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Learning configuration (TOML); the paper's defaults without one.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Backend: `flex` (CPU, default) or `wgpu`.
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// Learn only shard `i/K` of the variants. Without it, Slurm array tasks (`SLURM_ARRAY_TASK_ID` /
    /// `SLURM_ARRAY_TASK_COUNT`) and Kubernetes Indexed Jobs (`JOB_COMPLETION_INDEX` with `--shard-count`) give
    /// the shard.
    #[arg(long)]
    pub shard: Option<String>,
    /// The number of shards when the index comes from `JOB_COMPLETION_INDEX` (Kubernetes does not set it).
    #[arg(long)]
    pub shard_count: Option<usize>,
    /// Checkpoint directory (default: `OUT.work/`, or `OUT.shard-I-of-K.work/`).
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The shard this process learns: `--shard`, else the scheduler's environment, else all.
pub fn shard_from(
    arg: Option<&str>,
    count: Option<usize>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<ShardSpec>> {
    if let Some(s) = arg {
        return Ok(Some(ShardSpec::parse(s)?));
    }
    let num = |name: &str| -> Result<Option<usize>> {
        env(name)
            .map(|v| v.trim().parse::<usize>().with_context(|| format!("{name}=`{v}` is not a number")))
            .transpose()
    };
    if let Some(i) = num("SLURM_ARRAY_TASK_ID")? {
        let Some(k) = num("SLURM_ARRAY_TASK_COUNT")? else {
            bail!("SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not: submit with sbatch --array=0-(K-1)");
        };
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        return ShardSpec::new(i - min.min(i), k)
            .map(Some)
            .with_context(|| format!("Slurm array task {i} of {k} (min {min}) is not a shard i/K"));
    }
    if let Some(i) = num("JOB_COMPLETION_INDEX")? {
        let Some(k) = count else {
            bail!("JOB_COMPLETION_INDEX is set: pass --shard-count K (the Job's `completions`)");
        };
        return ShardSpec::new(i, k).map(Some).with_context(|| format!("Indexed Job index {i} is not below {k}"));
    }
    Ok(None)
}

/// `NAME.shard-I-of-K.EXT` beside `out`.
pub fn shard_path(out: &Path, s: ShardSpec) -> PathBuf {
    let stem = out.file_stem().map(|x| x.to_string_lossy().into_owned()).unwrap_or_else(|| "bank".into());
    let ext = out.extension().map(|x| x.to_string_lossy().into_owned()).unwrap_or_else(|| "safetensors".into());
    out.with_file_name(format!("{stem}.shard-{}-of-{}.{ext}", s.index, s.count))
}

struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl LearnObserver for Progress {
    fn step(&mut self, variant: usize, epoch: usize, _step: usize, _steps: usize) {
        if let Some(b) = &self.bar {
            b.inc(1);
            b.set_message(format!("variant {variant} epoch {}", epoch + 1));
        }
    }

    fn epoch(&mut self, r: &EpochRecord) {
        let line = format!(
            "variant {} epoch {:3}  L_adv {:.4} per object ({} objects, {} proposals)  {:.1} s{}",
            r.variant,
            r.epoch,
            r.l_adv,
            r.objects,
            r.proposals,
            r.seconds,
            asr_text(r)
        );
        match &self.bar {
            Some(b) => b.println(line),
            None => {
                let mut err = std::io::stderr().lock();
                let _ = writeln!(err, "{line}").and_then(|()| err.flush());
            }
        }
    }
}

/// The ASR part of an epoch's line: on the per-epoch frames, and on all the validation frames after the last epoch.
fn asr_text(r: &EpochRecord) -> String {
    match (r.asr, r.final_asr) {
        (Some(a), Some(f)) => format!("  ASR {a:.1} % ({} frames), {f:.1} % on all", r.asr_frames),
        (Some(a), None) => format!("  ASR {a:.1} % ({} frames)", r.asr_frames),
        (None, _) => String::new(),
    }
}

pub fn run(a: &Args) -> Result<()> {
    let cfg_path = a.config.clone().unwrap_or_else(|| PathBuf::from("<defaults>"));
    let cfg = match &a.config {
        Some(p) => vfield_core::Config::load(p)?,
        None => vfield_core::Config::default(),
    };
    let device = super::train::device(&a.device)?.autodiff();
    let (dcfg, detector) =
        load_run(&a.run, &device).with_context(|| format!("loading the detector {}", a.run.display()))?;
    let (weights, epoch) = run_weights(&a.run)?;
    if let Some(e) = epoch {
        eprintln!("warning: {} has not finished training; using its checkpoint of epoch {e}", a.run.display());
    }
    let classes = dcfg.model.class_names();
    let base = super::train::Frames {
        split: &dcfg.data.train_split,
        fov_filter: dcfg.data.fov_filter,
        classes: &classes,
        limit: cfg.learn.max_frames,
        require_annotations: true,
    };
    let train = super::train::load_split(&a.data, &base).context("loading the training frames")?;
    let val = if dcfg.data.val_split.is_empty() {
        Vec::new()
    } else {
        let f = super::train::Frames { split: &dcfg.data.val_split, limit: cfg.learn.max_val_frames, ..base };
        super::train::load_split(&a.data, &f).context("loading the validation frames")?.frames
    };
    let samples: Vec<Sample> = train.frames.into_iter().map(|f| f.sample).collect();
    let env = |k: &str| std::env::var(k).ok();
    let shard = shard_from(a.shard.as_deref(), a.shard_count, &env)?;
    let spec = shard.unwrap_or(ShardSpec::ALL);
    let target = match shard {
        Some(s) => shard_path(&a.out, s),
        None => a.out.clone(),
    };
    let work = a.work.clone().unwrap_or_else(|| {
        let mut w = target.clone().into_os_string();
        w.push(".work");
        PathBuf::from(w)
    });
    let opts = LearnOptions {
        run_dir: work.clone(),
        shard: spec,
        detector: vfield_bank::DetectorInfo { config: dcfg.name.clone(), weights_sha256: file_sha256(&weights)? },
        origin: nalgebra::Point3::origin(),
        stop_after_epochs: None,
    };
    let variants = spec.variants(cfg.learn.variants).len();
    eprintln!(
        "learning {} x {} fields ({} variant kind, this shard {spec}: {variants} variants) on {} frames ({} for the final ASR, {} for the ASR after each epoch), checkpoints in {}",
        cfg.grouping.groups,
        cfg.learn.variants,
        cfg.learn.variant,
        samples.len(),
        val.len(),
        vfield_core::config::LearnConfig::frames_within(cfg.learn.epoch_val_frames, val.len()),
        work.display()
    );
    let bar = (!a.quiet && std::io::stderr().is_terminal()).then(|| {
        let steps_per_epoch = samples.len().div_ceil(cfg.learn.batch_size.max(1));
        let b = indicatif::ProgressBar::new((variants * cfg.learn.epochs * steps_per_epoch) as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps eta {eta}  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut progress = Progress { bar };
    let out = learn(&detector, &samples, &val, &cfg, &cfg_path, &opts, &mut progress).context("learning the fields")?;
    if let Some(b) = &progress.bar {
        b.finish_and_clear();
    }
    if shard.is_some() {
        out.shard().save(&target)?;
        println!(
            "shard {spec} ({variants} variants) in {}; join the shards with `vfield bank merge`",
            target.display()
        );
    } else {
        let bank = out.bank()?;
        bank.save(&target)?;
        println!("bank of {} x {} fields in {}", bank.groups(), bank.variants(), target.display());
    }
    for v in &out.variants {
        println!(
            "variant {}: {} epochs, final L_adv {:.4}{}",
            v.variant,
            v.stats.epochs,
            v.stats.final_l_adv,
            v.stats.final_asr.map(|x| format!(", ASR {x:.1} %")).unwrap_or_default()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_come_from_the_flag_or_the_scheduler() {
        let none = |_: &str| None;
        assert_eq!(shard_from(Some("1/3"), None, &none).unwrap(), ShardSpec::new(1, 3));
        assert_eq!(shard_from(None, None, &none).unwrap(), None);
        let slurm = |k: &str| match k {
            "SLURM_ARRAY_TASK_ID" => Some("2".to_string()),
            "SLURM_ARRAY_TASK_COUNT" => Some("4".to_string()),
            _ => None,
        };
        assert_eq!(shard_from(None, None, &slurm).unwrap(), ShardSpec::new(2, 4));
        let k8s = |k: &str| (k == "JOB_COMPLETION_INDEX").then(|| "1".to_string());
        assert!(shard_from(None, None, &k8s).is_err(), "the count must be given");
        assert_eq!(shard_from(None, Some(2), &k8s).unwrap(), ShardSpec::new(1, 2));
        assert_eq!(
            shard_path(Path::new("/x/bank.safetensors"), ShardSpec::new(1, 4).unwrap()),
            PathBuf::from("/x/bank.shard-1-of-4.safetensors")
        );
    }
}
