//! Learning fields end to end on the tiny profile (synthetic scenes, no data on disk): the loss falls, every
//! vector stays within eps, the same seed gives the same bank bytes, two shards merge into the unsharded bank
//! byte for byte, and a learner killed with SIGKILL resumes from its last epoch and ends with the bank an
//! uninterrupted run writes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../../vfield-detect/tests/common/mod.rs"]
mod common;

use std::path::Path;
use std::time::Duration;

use burn::prelude::*;
use vfield_bank::ShardSpec;
use vfield_core::learn::{LearnOptions, Quiet, learn};
use vfield_detect::{Config as DetectConfig, Frozen, PointPillars, Sample};

/// The tiny profile, untrained (seeded): its proposals all score about 0.01, so the test counts every proposal
/// (`min_score = 0`); the loss then pushes the scores near the objects further down.
fn detector() -> Frozen<PointPillars> {
    let cfg = DetectConfig::builtin("tiny").unwrap();
    let device = Device::flex().autodiff();
    Frozen::new(PointPillars::seeded(&cfg.model, &device, 1).unwrap())
}

fn config(epochs: usize) -> vfield_core::Config {
    let text = format!(
        "[grouping]\ngroups = 4\n[learn]\nvariants = 3\nepochs = {epochs}\nbatch_size = 2\nmin_score = 0.0\nmin_points = 5\nval_every = 0\n"
    );
    vfield_core::Config::from_toml_str(&text, Path::new("test.toml")).unwrap()
}

fn frames() -> Vec<Sample> {
    (0..6).map(|i| common::scene(&format!("{i:06}"), 3, 40 + i)).collect()
}

fn options(dir: &Path, shard: ShardSpec) -> LearnOptions {
    LearnOptions {
        run_dir: dir.to_path_buf(),
        shard,
        detector: vfield_bank::DetectorInfo { config: "tiny".into(), weights_sha256: "seed-1".into() },
        origin: nalgebra::Point3::origin(),
        stop_after_epochs: None,
    }
}

/// The unsharded run of `config(epochs)` in `dir`, without validation frames.
fn learn_in(dir: &Path, epochs: usize) -> Result<vfield_core::LearnOutput, vfield_core::LearnError> {
    learn(
        &detector(),
        &frames(),
        &[],
        &config(epochs),
        Path::new("test.toml"),
        &options(dir, ShardSpec::ALL),
        &mut Quiet,
    )
}

fn bank_bytes(dir: &Path, epochs: usize) -> Vec<u8> {
    learn_in(dir, epochs).unwrap().bank().unwrap().to_bytes()
}

#[test]
fn learning_lowers_the_loss_keeps_eps_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let out = learn_in(dir.path(), 4).unwrap();
    assert_eq!(out.variants.len(), 3);
    for v in &out.variants {
        let first = v.history.first().unwrap().l_adv;
        let last = v.history.last().unwrap().l_adv;
        assert!(v.history.iter().all(|r| r.objects > 0 && r.proposals > 0));
        assert!(last < first, "variant {}: L_adv {first} -> {last}", v.variant);
    }
    let bank = out.bank().unwrap();
    assert_eq!((bank.groups(), bank.variants()), (4, 3));
    assert!(bank.fields().iter().all(|f| f.linf_norm() <= 0.3 + 1e-6));
    // The fields moved away from their +-1 cm start.
    assert!(bank.fields().iter().any(|f| f.linf_norm() > 0.05), "the fields did not learn");
    // Variants differ (own seeds, own orders).
    assert_ne!(bank.fields()[0], bank.fields()[1]);
    // Same seed, same bytes (a fresh directory: nothing resumed).
    let again = tempfile::tempdir().unwrap();
    assert_eq!(bank_bytes(again.path(), 4), bank.to_bytes());
    // The finished run's checkpoints are final: learning again in the same directory changes nothing.
    assert_eq!(bank_bytes(dir.path(), 4), bank.to_bytes());
}

#[test]
fn shards_merge_into_the_unsharded_bank() {
    let whole = tempfile::tempdir().unwrap();
    let expected = bank_bytes(whole.path(), 2);
    let mut shards = Vec::new();
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    for (i, dir) in dirs.iter().enumerate() {
        let spec = ShardSpec::new(i, 2).unwrap();
        let out = learn(
            &detector(),
            &frames(),
            &[],
            &config(2),
            Path::new("test.toml"),
            &options(dir.path(), spec),
            &mut Quiet,
        )
        .unwrap();
        let path = dir.path().join("shard.safetensors");
        out.shard().save(&path).unwrap();
        // A retried task writes the same bytes.
        let again = std::fs::read(&path).unwrap();
        out.shard().save(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), again);
        shards.push((path.clone(), vfield_bank::Shard::load(&path).unwrap()));
    }
    assert_eq!(vfield_bank::merge(&shards).unwrap().to_bytes(), expected);
}

/// The child: learns into the directory named by the environment until killed.
#[test]
fn child_learner() {
    let Ok(dir) = std::env::var("VFIELD_CORE_LEARN_CHILD") else { return };
    let _ = bank_bytes(Path::new(&dir), 6);
}

fn epochs_checkpointed(dir: &Path) -> usize {
    (0..3).filter(|n| dir.join(format!("variant_{n:02}.ckpt")).exists()).count()
}

#[test]
fn kill_9_then_resume_gives_the_same_bank() {
    let killed = tempfile::tempdir().unwrap();
    // Killed once the second variant has checkpointed an epoch: mid-run, with a finished variant behind it.
    common::kill_when("child_learner", "VFIELD_CORE_LEARN_CHILD", killed.path(), Duration::from_secs(300), |d| {
        epochs_checkpointed(d) >= 2
    });
    let resumed = bank_bytes(killed.path(), 6);
    let clean = tempfile::tempdir().unwrap();
    assert_eq!(resumed, bank_bytes(clean.path(), 6), "the resumed run ends with the uninterrupted run's bank");
    // A checkpoint of another configuration is refused, not silently mixed in.
    let other = learn_in(killed.path(), 5);
    assert!(other.unwrap_err().to_string().contains("another configuration"), "a foreign checkpoint is refused");
}

/// The per-epoch ASR is measured on the first `epoch_val_frames` validation frames, the final one on all of them
/// (also when the stopping rule ends a variant early and `val_every = 0`), and each is what an attack with the
/// learned fields measures on those frames. The untrained detector finds no car, so every ASR here is 0: the test
/// checks which frames are measured after which epoch, not the values (tests/bench_smoke.rs and ci-regress see
/// real ones).
#[test]
fn per_epoch_asr_on_a_subset_final_asr_on_all() {
    let val: Vec<vfield_detect::LabelledFrame> = (0..5)
        .map(|i| vfield_detect::LabelledFrame {
            sample: common::scene(&format!("v{i:05}"), 2, 90 + i),
            objects: Vec::new(),
            calib: None,
            image_size: None,
        })
        .collect();
    let base = "[grouping]\ngroups = 4\n[learn]\nvariants = 1\nbatch_size = 2\nmin_score = 0.0\nmin_points = 5\n";
    let det = detector();
    let run = |extra: &str| {
        let cfg = vfield_core::Config::from_toml_str(&format!("{base}{extra}"), Path::new("test.toml")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        learn(&det, &frames(), &val, &cfg, Path::new("test.toml"), &options(dir.path(), ShardSpec::ALL), &mut Quiet)
            .unwrap()
    };
    let asr_on = |out: &vfield_core::learn::LearnOutput, k: usize| {
        let cfg = vfield_core::Config::from_toml_str(base, Path::new("test.toml")).unwrap();
        let params = cfg.field_params(Path::new("test.toml")).unwrap();
        let index = vfield_geom::FieldIndex::new(&params).unwrap();
        let samples: Vec<Sample> = val[..k].iter().map(|f| f.sample.clone()).collect();
        let origin = nalgebra::Point3::origin();
        let scenes = vfield_core::scenes::plan_scenes(&samples, &index, &params, &out.meta.bins, 0, 5, &origin);
        let clean = vfield_detect::run::evaluate::predict_frames(&det, &val[..k], 2).unwrap();
        let fields = &out.variants[0].fields;
        vfield_core::attack::asr_of(&det, &val[..k], &scenes, fields, &clean, "Car", 2).unwrap().asr_percent
    };

    let out = run("epochs = 3\nval_every = 1\nepoch_val_frames = 2\n");
    let h = &out.variants[0].history;
    assert_eq!(h.len(), 3);
    assert!(h.iter().all(|r| r.asr.is_some() && r.asr_frames == 2), "{h:?}");
    assert!(h[..2].iter().all(|r| r.final_asr.is_none()), "{h:?}");
    assert_eq!(h[2].asr, Some(asr_on(&out, 2)));
    assert_eq!(h[2].final_asr, Some(asr_on(&out, 5)));
    assert_eq!(out.variants[0].stats.final_asr, h[2].final_asr);

    // Stopped by the stopping rule after two of ten epochs, with no per-epoch ASR asked for: the final ASR is still
    // measured, after the epoch the run ended with.
    let out = run("epochs = 10\nval_every = 0\npatience = 1\nmin_delta = 0.99\n");
    let h = &out.variants[0].history;
    assert_eq!(h.len(), 2, "{h:?}");
    assert_eq!((h[0].asr, h[0].asr_frames), (None, 0));
    assert_eq!((h[1].asr_frames, h[1].final_asr), (5, h[1].asr));
    assert_eq!(h[1].final_asr, Some(asr_on(&out, 5)));
}

/// A checkpoint that does not read (truncated, or another version's layout) is an error that names the file and
/// says what to do, never a panic or a silent fresh start.
#[test]
fn an_unreadable_checkpoint_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("variant_00.ckpt");
    std::fs::write(&path, [7u8; 11]).unwrap();
    let err = learn_in(dir.path(), 1).unwrap_err().to_string();
    assert!(err.contains(&path.display().to_string()) && err.contains("use a new run directory"), "{err}");
    // The file is left as it was.
    assert_eq!(std::fs::read(&path).unwrap(), [7u8; 11]);
}
