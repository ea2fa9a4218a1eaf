//! Checkpoint and resume: a training process killed with SIGKILL after some epochs resumes from its last
//! checkpoint, losing at most the epoch in progress, and ends with the files of an uninterrupted run of the same
//! seed, byte for byte (weights with their batch-norm statistics, optimiser state); a finished run is left as it
//! is, and a run refuses to resume on other data.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] functions

mod common;

use std::path::Path;
use std::time::Duration;

use vfield_detect::Config;
use vfield_detect::data::LabelledFrame;
use vfield_detect::run::train::{ExistingRun, NoProgress, RunState, TrainError, TrainOptions, train};

fn config() -> Config {
    let mut cfg = Config::builtin("tiny").unwrap();
    cfg.train.epochs = 6;
    cfg.train.batch_size = 2;
    cfg
}

fn samples() -> Vec<vfield_detect::Sample> {
    (0..4).map(|i| common::scene(&format!("{i:06}"), 2, 300 + i)).collect()
}

/// The child: trains into the directory named by the environment until killed.
#[test]
fn child_trainer() {
    let Ok(dir) = std::env::var("VFIELD_DETECT_RESUME_CHILD") else { return };
    let _ = train(&config(), &samples(), &[], Path::new(&dir), &TrainOptions::flex(), &mut NoProgress);
}

fn epochs_done(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("state.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<RunState>(&t).ok())
        .map_or(0, |s| s.epochs_done)
}

#[test]
fn kill_9_then_resume() {
    let killed = tempfile::tempdir().unwrap();
    common::kill_when("child_trainer", "VFIELD_DETECT_RESUME_CHILD", killed.path(), Duration::from_secs(120), |d| {
        epochs_done(d) >= 2
    });
    let at_kill = epochs_done(killed.path());
    assert!((2..6).contains(&at_kill), "killed after {at_kill} epochs");

    let resumed = train(&config(), &samples(), &[], killed.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    assert_eq!(resumed.resumed_from, at_kill);
    assert_eq!(resumed.history.len(), 6);
    assert_eq!(resumed.history.iter().map(|m| m.epoch).collect::<Vec<_>>(), (1..=6).collect::<Vec<_>>());

    // The same seed without interruption writes the same files, byte for byte, and the same losses.
    let clean = tempfile::tempdir().unwrap();
    let full = train(&config(), &samples(), &[], clean.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    let losses = |h: &[vfield_detect::run::train::EpochMetrics]| h.iter().map(|m| (m.loss, m.lr)).collect::<Vec<_>>();
    assert_eq!(losses(&resumed.history), losses(&full.history));
    let bytes = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    for f in ["model.bpk", "checkpoints/epoch_0006.model.bpk", "checkpoints/epoch_0006.optim.bpk"] {
        assert!(
            bytes(killed.path(), f) == bytes(clean.path(), f),
            "{f} differs between the resumed and the uninterrupted run"
        );
    }
    // The final weights are the last checkpoint's.
    assert!(bytes(clean.path(), "model.bpk") == bytes(clean.path(), "checkpoints/epoch_0006.model.bpk"));

    // A finished run is left as it is: a rerun trains nothing and rewrites nothing.
    let before = std::fs::metadata(clean.path().join("model.bpk")).unwrap().modified().unwrap();
    let again = train(&config(), &samples(), &[], clean.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    assert_eq!((again.resumed_from, again.history.len()), (6, 6));
    assert_eq!(std::fs::metadata(clean.path().join("model.bpk")).unwrap().modified().unwrap(), before);

    // Other training data is refused, naming what the run trained on.
    let mut other_data = samples();
    other_data[0].id = "999999".into();
    let e = train(&config(), &other_data, &[], clean.path(), &TrainOptions::flex(), &mut NoProgress).unwrap_err();
    assert!(e.to_string().contains("refusing to resume on other data"), "{e}");

    // A different config in the same directory is refused.
    let mut other = config();
    other.train.seed = 99;
    assert!(train(&other, &samples(), &[], killed.path(), &TrainOptions::flex(), &mut NoProgress).is_err());

    // A caller that did not ask to resume is told the directory holds a run.
    let refuse = TrainOptions { existing: ExistingRun::Refuse, ..TrainOptions::flex() };
    let e = train(&config(), &samples(), &[], clean.path(), &refuse, &mut NoProgress).unwrap_err();
    assert!(matches!(e, TrainError::Exists { epochs_done: 6, planned_epochs: 6, .. }), "{e}");
    // Fewer epochs than are done cannot shorten it.
    let mut shorter = config();
    shorter.train.epochs = 5;
    assert!(train(&shorter, &samples(), &[], clean.path(), &TrainOptions::flex(), &mut NoProgress).is_err());
    // Only train.epochs grown: the finished run is extended, its history kept, two more epochs trained on the
    // schedule of 8, and final weights written anew.
    let mut longer = config();
    longer.train.epochs = 8;
    let ext = train(&longer, &samples(), &[], clean.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    assert_eq!((ext.resumed_from, ext.history.len(), ext.planned_epochs), (6, 8, 8));
    // (The history comes back from state.json, as `again`'s did: serde_json's default float parsing may differ
    // from the in-memory value in the last bit, so it is compared with the history read the same way.)
    assert_eq!(losses(&ext.history[..6]), losses(&again.history));
    assert!(bytes(clean.path(), "model.bpk") == bytes(clean.path(), "checkpoints/epoch_0008.model.bpk"));
    assert_eq!(vfield_detect::Config::load(&clean.path().join("config.toml")).unwrap(), longer);
}

#[test]
fn a_time_limit_shortens_the_schedule_instead_of_cutting_it() {
    // A limit that the first epoch alone exceeds: no further epoch fits, so the plan shrinks to the one done,
    // that epoch counts as the last (validated), and the state records the shortened plan.
    let mut cfg = config();
    cfg.train.time_limit_s = 1e-6;
    let val: Vec<LabelledFrame> = samples()
        .into_iter()
        .take(1)
        .map(|sample| LabelledFrame { sample, objects: Vec::new(), calib: None, image_size: None })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let r = train(&cfg, &samples(), &val, dir.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    assert_eq!((r.history.len(), r.planned_epochs), (1, 1));
    assert_eq!(r.history[0].planned_epochs, 1);
    assert!(!r.history[0].val.is_empty(), "the last epoch of the plan is validated");
    let state: RunState =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("state.json")).unwrap()).unwrap();
    assert_eq!((state.epochs_done, state.planned_epochs), (1, 1));
    // Calling again continues the shortened plan: it is complete, nothing more is trained.
    let again = train(&cfg, &samples(), &val, dir.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    assert_eq!((again.resumed_from, again.history.len()), (1, 1));

    // Without fitting, the same limit stops after the first epoch with the full plan left unfinished.
    cfg.train.fit_time_limit = false;
    let dir = tempfile::tempdir().unwrap();
    let r = train(&cfg, &samples(), &val, dir.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    assert_eq!((r.history.len(), r.planned_epochs), (1, 6));
}
