//! `vfield attack`: deforms every object of a split's frames with the bank field of its group and writes the
//! detector's predictions on the deformed frames (with a manifest of which object got which field), so that
//! `vfield eval --pred CLEAN --asr-pred OUT` gives the ASR; the ASR against the clean predictions is printed too.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use vfield_bank::FieldBank;
use vfield_core::attack::{VariantChoice, asr_between, attack_with_bank};
use vfield_detect::run::evaluate::predict_frames;
use vfield_detect::run::predict::write_predictions;
use vfield_detect::run::train::load_run;

/// Arguments of `vfield attack`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The detector's run directory.
    #[arg(long)]
    pub run: PathBuf,
    /// The field bank.
    #[arg(long)]
    pub bank: PathBuf,
    /// Dataset directory.
    #[arg(long)]
    pub data: PathBuf,
    /// The split to attack (`ImageSets/<split>.txt`; empty: every frame).
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Output directory for the deformed frames' prediction files.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw each object's variant from this seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use this variant for every object instead of drawing one.
    #[arg(long, conflicts_with = "all_variants")]
    pub variant: Option<usize>,
    /// Attack with every variant in turn: `OUT/variant_NN/` each.
    #[arg(long)]
    pub all_variants: bool,
    /// Backend: `flex` (CPU, default) or `wgpu`.
    #[arg(long, default_value = "flex")]
    pub device: String,
}

pub fn run(a: &Args) -> Result<()> {
    let device = super::train::device(&a.device)?;
    let (cfg, model) =
        load_run(&a.run, &device).with_context(|| format!("loading the detector {}", a.run.display()))?;
    let bank = FieldBank::load(&a.bank)?;
    let classes = cfg.model.class_names();
    let Some(class) = classes.iter().position(|c| c.eq_ignore_ascii_case(&bank.meta().class)) else {
        bail!(
            "the bank deforms `{}`, which the detector {} does not detect ({classes:?})",
            bank.meta().class,
            a.run.display()
        );
    };
    let spec = super::train::Frames {
        split: &a.split,
        fov_filter: cfg.data.fov_filter,
        classes: &classes,
        limit: 0,
        require_annotations: true,
    };
    let frames = super::train::load_split(&a.data, &spec)?.frames;
    let bs = cfg.train.batch_size;
    let clean = predict_frames(&model, &frames, bs)?;
    let choices: Vec<(VariantChoice, PathBuf)> = if a.all_variants {
        (0..bank.variants()).map(|v| (VariantChoice::Fixed(v), a.out.join(format!("variant_{v:02}")))).collect()
    } else if let Some(v) = a.variant {
        vec![(VariantChoice::Fixed(v), a.out.clone())]
    } else {
        vec![(VariantChoice::Seeded(a.seed), a.out.clone())]
    };
    let origin = nalgebra::Point3::origin();
    for (choice, out) in choices {
        let (deformed, applied) = attack_with_bank(&bank, &frames, class, choice, &origin)?;
        let dets = predict_frames(&model, &deformed, bs)?;
        write_predictions(&out, &deformed, &dets, &classes)?;
        let manifest: Vec<serde_json::Value> = frames
            .iter()
            .zip(&applied)
            .map(|(f, ap)| {
                serde_json::json!({
                    "frame": f.sample.id,
                    "objects": ap.iter().map(|(o, g, v)| serde_json::json!({"object": o, "group": g, "variant": v})).collect::<Vec<_>>(),
                })
            })
            .collect();
        let text = serde_json::to_string_pretty(&serde_json::json!({ "bank": a.bank, "frames": manifest }))?;
        crashd_io::write_atomic(&out.join("manifest.json"), text.as_bytes())?;
        let asr = asr_between(&model, &frames, &clean, &dets, &bank.meta().class)?;
        println!("{}: {}", out.display(), asr.definition());
    }
    Ok(())
}
