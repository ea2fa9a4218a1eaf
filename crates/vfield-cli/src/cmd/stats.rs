//! `vfield stats sizes`: the mean box size of a class in a source and a target dataset, and the SN
//! (statistical normalisation, Wang et al. 2020) delta `target - source` as the config's `sn` step.

use std::path::PathBuf;

use anyhow::{Result, bail};

/// Arguments of `vfield stats`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

/// What to compute.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Mean (l, w, h) of a class in two datasets and the SN delta (target minus source), as a config snippet.
    Sizes(SizesArgs),
}

/// Arguments of `vfield stats sizes`.
#[derive(Debug, clap::Args)]
pub struct SizesArgs {
    /// The source dataset (the one trained on).
    #[arg(long)]
    pub source: PathBuf,
    /// Its split (empty: every frame).
    #[arg(long, default_value = "train")]
    pub source_split: String,
    /// The target dataset (whose statistics SN adapts to).
    #[arg(long)]
    pub target: PathBuf,
    /// Its split (empty: every frame).
    #[arg(long, default_value = "")]
    pub target_split: String,
    /// The class.
    #[arg(long, default_value = "Car")]
    pub class: String,
}

/// Mean `(l, w, h)` and the count of the class's boxes in a dataset.
fn mean_size(data: &std::path::Path, split: &str, class: &str) -> Result<([f64; 3], usize)> {
    let classes = [class.to_string()];
    let spec =
        super::train::Frames { split, fov_filter: false, classes: &classes, limit: 0, require_annotations: true };
    let frames = super::train::load_split(data, &spec)?.frames;
    let mut sum = [0.0f64; 3];
    let mut n = 0usize;
    for f in &frames {
        for (b, &c) in f.sample.boxes.iter().zip(&f.sample.classes) {
            if c == 0 {
                sum[0] += b.l();
                sum[1] += b.w();
                sum[2] += b.h();
                n += 1;
            }
        }
    }
    if n == 0 {
        bail!("{} (split `{split}`) has no `{class}` box: no mean size", data.display());
    }
    Ok((sum.map(|s| s / n as f64), n))
}

pub fn run(a: &Args) -> Result<()> {
    let What::Sizes(s) = &a.what;
    let (src, ns) = mean_size(&s.source, &s.source_split, &s.class)?;
    let (dst, nt) = mean_size(&s.target, &s.target_split, &s.class)?;
    let delta: Vec<f64> = (0..3).map(|k| ((dst[k] - src[k]) * 1e4).round() / 1e4).collect();
    println!(
        "source {}: {ns} {} boxes, mean l w h = {:.4} {:.4} {:.4} m",
        s.source.display(),
        s.class,
        src[0],
        src[1],
        src[2]
    );
    println!(
        "target {}: {nt} {} boxes, mean l w h = {:.4} {:.4} {:.4} m",
        s.target.display(),
        s.class,
        dst[0],
        dst[1],
        dst[2]
    );
    println!("\n# SN (Wang et al. 2020): resize every {} box and its points by target - source", s.class);
    println!("[[augment]]\nkind = \"sn\"\nclass = \"{}\"\ndelta = [{}, {}, {}]", s.class, delta[0], delta[1], delta[2]);
    Ok(())
}
