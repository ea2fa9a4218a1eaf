//! `vfield learn`, `vfield bank` and `vfield attack` through the built binary on a few simulator frames and the
//! tiny detector: a bank that `bank inspect` reads, shards that `bank merge` joins into the unsharded bank's bytes,
//! and an attack whose predictions and manifest are written. With `VFIELD_SLURM=1`, the same shards are learned as
//! a real Slurm array job on a one-node cluster (`scripts/slurm-local.sh`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{tiny_config, vfield};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A simulated dataset and a tiny detector trained on it for two epochs; a learning config small enough for a
/// test (4 groups, 2 variants, 1 epoch; every proposal counts, as an undertrained detector scores low).
struct Setup {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
    data: PathBuf,
    run: PathBuf,
    learn_cfg: PathBuf,
}

fn setup() -> Setup {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let data = dir.join("data");
    let run = dir.join("run");
    vfield(&["sim", "kitti", "--frames", "6", "--seed", "5", "--out", s(&data)]);
    let cfg = tiny_config(&dir, 2);
    vfield(&["train", "--config", s(&cfg), "--data", s(&data), "--out", s(&run), "--quiet"]);
    let learn_cfg = dir.join("learn.toml");
    std::fs::write(
        &learn_cfg,
        "name = \"test\"\n[grouping]\ngroups = 4\n[learn]\nvariants = 2\nepochs = 1\nbatch_size = 2\nmin_score = 0.0\n",
    )
    .unwrap();
    Setup { _tmp: tmp, dir, data, run, learn_cfg }
}

fn learn(st: &Setup, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["learn", "--run", s(&st.run), "--data", s(&st.data), "--out", s(out)];
    args.extend(["--config", s(&st.learn_cfg), "--quiet"]);
    args.extend(extra);
    vfield(&args)
}

#[test]
fn learn_inspect_shard_merge_attack() {
    let st = setup();
    let bank = st.dir.join("bank.safetensors");
    let out = learn(&st, &bank, &[]);
    assert!(out.contains("bank of 4 x 2 fields"), "{out}");
    assert!(out.contains("variant 1: 1 epochs"), "{out}");
    // The one epoch is the last: its line gives the per-epoch frames' ASR and the whole split's.
    assert!(out.contains("for the ASR after each epoch") && out.contains(" % on all"), "{out}");
    let inspect = vfield(&["bank", "inspect", s(&bank)]);
    assert!(inspect.contains("fields  f32 [4, 2, 1656, 3]"), "{inspect}");
    assert!(inspect.contains("detector_config  tiny"), "{inspect}");
    let json: serde_json::Value = serde_json::from_str(&vfield(&["bank", "inspect", "--json", s(&bank)])).unwrap();
    assert_eq!(json["groups"].as_array().unwrap().len(), 4);

    // Two shards, merged: the unsharded bank, byte for byte.
    let sharded = st.dir.join("sharded.safetensors");
    let mut shards = Vec::new();
    for i in 0..2 {
        let spec = format!("{i}/2");
        let out = learn(&st, &sharded, &["--shard", &spec]);
        assert!(out.contains(&format!("shard {spec}")), "{out}");
        shards.push(st.dir.join(format!("sharded.shard-{i}-of-2.safetensors")));
    }
    let merged = st.dir.join("merged.safetensors");
    let mut args = vec!["bank", "merge", "--out", s(&merged)];
    args.extend(shards.iter().map(|p| s(p)));
    vfield(&args);
    assert_eq!(std::fs::read(&merged).unwrap(), std::fs::read(&bank).unwrap());
    // A missing shard is an error that says which variant is missing.
    let bad = Command::new(env!("CARGO_BIN_EXE_vfield"))
        .args(["bank", "merge", "--out", s(&st.dir.join("bad.safetensors")), s(&shards[0])])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("variant 1 is in no shard"));

    // Pooling: the same bank twice is refused; a bank of other seeds pools with it into one of 2 + 2 variants,
    // format version 3, whose inspection names the detector of each run of variants.
    let pooled = st.dir.join("pooled.safetensors");
    let twice = Command::new(env!("CARGO_BIN_EXE_vfield"))
        .args(["bank", "pool", "--out", s(&pooled), s(&bank), s(&merged)])
        .output()
        .unwrap();
    assert!(!twice.status.success() && !pooled.exists());
    assert!(String::from_utf8_lossy(&twice.stderr).contains("is already pooled, from the same detector"));
    let other_cfg = st.dir.join("learn-other.toml");
    std::fs::write(&other_cfg, std::fs::read_to_string(&st.learn_cfg).unwrap() + "seed = 9\n").unwrap();
    let other = st.dir.join("other.safetensors");
    vfield(
        &["learn", "--run", s(&st.run), "--data", s(&st.data), "--out", s(&other)]
            .into_iter()
            .chain(["--config", s(&other_cfg), "--quiet"])
            .collect::<Vec<_>>(),
    );
    let out = vfield(&["bank", "pool", "--out", s(&pooled), s(&bank), s(&other)]);
    assert!(out.contains("pooled 2 banks into a bank of 4 x 4 fields"), "{out}");
    let inspect = vfield(&["bank", "inspect", s(&pooled)]);
    assert!(inspect.contains("fields  f32 [4, 4, 1656, 3]") && inspect.contains("format_version   3"), "{inspect}");
    assert!(
        inspect.contains("detector_config  pooled") && inspect.contains("    variants 0..4  tiny  sha256 "),
        "{inspect}"
    );
    let json: serde_json::Value = serde_json::from_str(&vfield(&["bank", "inspect", "--json", s(&pooled)])).unwrap();
    let seeds =
        |j: &serde_json::Value| -> Vec<u64> { serde_json::from_str(j["metadata"]["seeds"].as_str().unwrap()).unwrap() };
    let parts: serde_json::Value = serde_json::from_str(&vfield(&["bank", "inspect", "--json", s(&other)])).unwrap();
    let first: serde_json::Value = serde_json::from_str(&vfield(&["bank", "inspect", "--json", s(&bank)])).unwrap();
    assert_eq!(seeds(&json), [seeds(&first), seeds(&parts)].concat());

    // The attack writes one result file per frame of the split and says which object got which field.
    let attacked = st.dir.join("attacked");
    let out =
        vfield(&["attack", "--run", s(&st.run), "--bank", s(&bank), "--data", s(&st.data), "--out", s(&attacked)]);
    assert!(out.contains("ASR = "), "{out}");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(attacked.join("manifest.json")).unwrap()).unwrap();
    let val = std::fs::read_to_string(st.data.join("ImageSets/val.txt")).unwrap();
    assert_eq!(manifest["frames"].as_array().unwrap().len(), val.lines().count());
    // A result file per frame, the manifest and attack.json.
    assert_eq!(std::fs::read_dir(&attacked).unwrap().count(), val.lines().count() + 2);

    // A baseline of Table 1, learned on the split it attacks: predictions, manifest, the ASR with the time per
    // object, and its examples cached; a rerun reuses every one of them.
    let removal = st.dir.join("removal");
    let cache = st.dir.join("examples");
    let args = [
        "attack",
        "--run",
        s(&st.run),
        "--method",
        "removal",
        "--iterations",
        "2",
        "--data",
        s(&st.data),
        "--cache",
        s(&cache),
        "--out",
        s(&removal),
    ];
    let out = vfield(&args);
    assert!(out.contains("ASR = ") && out.contains("s per object"), "{out}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(removal.join("attack.json")).unwrap()).unwrap();
    assert_eq!(report["method"], "removal");
    assert_eq!(report["budget"]["iterations"], 2);
    assert!(report["seconds_per_object"].as_f64().unwrap() > 0.0);
    let again = vfield(&args);
    let reused = format!("0 frames attacked now (0 batches from a kept L2 stage), {} reused", val.lines().count());
    assert!(again.contains(&reused), "{again}");
    // L2 in the same cache starts every batch from the stage removal kept, and reports the time it took.
    let l2_out = st.dir.join("l2");
    let l2_args: Vec<&str> = args
        .iter()
        .map(|a| {
            if *a == "removal" {
                "l2"
            } else if *a == s(&removal) {
                s(&l2_out)
            } else {
                a
            }
        })
        .collect();
    let l2 = vfield(&l2_args);
    let attacked_now = format!("l2: {} frames attacked now (", val.lines().count());
    assert!(l2.contains(&attacked_now) && !l2.contains("(0 batches from a kept L2 stage)"), "{l2}");
    let l2_report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(l2_out.join("attack.json")).unwrap()).unwrap();
    assert!(l2_report["seconds_per_object"].as_f64().unwrap() > 0.0);
    // --bank belongs to --method vfield.
    let err = common::fails(&[
        "attack",
        "--run",
        s(&st.run),
        "--method",
        "l2",
        "--bank",
        s(&bank),
        "--data",
        s(&st.data),
        "--out",
        s(&removal),
    ]);
    assert!(err.contains("--bank is for --method vfield"), "{err}");

    // Training with the new steps, as a config names them: the removal baseline's cached examples (prepared
    // first against the run's detector), the bank's fields and SN. A second run recomputes no example.
    let train_ids = std::fs::read_to_string(st.data.join("ImageSets/train.txt")).unwrap().lines().count();
    let sizes =
        vfield(&["stats", "sizes", "--source", s(&st.data), "--target", s(&st.data), "--target-split", "train"]);
    assert!(sizes.contains("kind = \"sn\"") && sizes.contains("delta = [0, 0, 0]"), "{sizes}");
    let steps = format!(
        "[[augment]]\nkind = \"adversarial\"\nmethod = \"removal\"\ndetector = {:?}\ncache = {:?}\niterations = 2\n\n\
         [[augment]]\nkind = \"vfield\"\nbank = {:?}\n\n\
         [[augment]]\nkind = \"sn\"\nclass = \"Car\"\ndelta = [0.1, 0.0, 0.0]\n\n\
         [[augment]]\nkind = \"point_shuffle\"",
        s(&st.run),
        s(&cache),
        s(&bank)
    );
    let cfg_text = std::fs::read_to_string(tiny_config(&st.dir, 1)).unwrap();
    assert!(cfg_text.contains("[[augment]]\nkind = \"point_shuffle\""));
    let augmented = st.dir.join("augmented.toml");
    std::fs::write(&augmented, cfg_text.replace("[[augment]]\nkind = \"point_shuffle\"", &steps)).unwrap();
    let run2 = st.dir.join("run-augmented");
    let args = ["train", "--config", s(&augmented), "--data", s(&st.data), "--out", s(&run2), "--quiet"];
    let out = vfield(&args);
    assert!(
        out.contains(&format!(
            "adversarial:removal: {train_ids} examples computed (0 batches from a kept L2 stage), 0 reused"
        )),
        "{out}"
    );
    let resumed = vfield(&[&args[..], &["--resume"]].concat());
    let resumed_line =
        format!("adversarial:removal: 0 examples computed (0 batches from a kept L2 stage), {train_ids} reused");
    assert!(resumed.contains(&resumed_line), "{resumed}");
    // The adversarial step must come before GT sampling and the global transforms.
    let late = cfg_text.replace(
        "[[augment]]\nkind = \"point_shuffle\"",
        &format!("[[augment]]\nkind = \"world_scaling\"\nrange = [1.0, 1.0]\n\n{steps}"),
    );
    std::fs::write(&augmented, late).unwrap();
    let err =
        common::fails(&["train", "--config", s(&augmented), "--data", s(&st.data), "--out", s(&st.dir.join("late"))]);
    assert!(err.contains("must come before gt_sampling"), "{err}");
}

/// The shards as a Slurm array job (`sbatch --array=0-1 --wait`), each task finding its shard in
/// `SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT`; merged, the bank of an unsharded run.
#[test]
fn slurm_array_job_learns_the_same_bank() {
    if std::env::var_os("VFIELD_SLURM").is_none() {
        println!(
            "skipped: set VFIELD_SLURM=1 to start a one-node Slurm cluster (scripts/slurm-local.sh) and test a real array job"
        );
        return;
    }
    let root = crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")).join("../..");
    let up = Command::new("bash").arg(root.join("scripts/slurm-local.sh")).output().unwrap();
    assert!(up.status.success(), "slurm-local.sh: {}", String::from_utf8_lossy(&up.stderr));
    let st = setup();
    let bank = st.dir.join("bank.safetensors");
    learn(&st, &bank, &[]);
    let out = st.dir.join("slurm.safetensors");
    let script = st.dir.join("learn.sbatch");
    std::fs::write(
        &script,
        format!(
            "#!/bin/bash\n#SBATCH --job-name=vfield-learn\n#SBATCH --output={}/slurm-%A_%a.out\n{} learn --run {} --data {} --out {} --config {} --quiet\n",
            s(&st.dir),
            env!("CARGO_BIN_EXE_vfield"),
            s(&st.run),
            s(&st.data),
            s(&out),
            s(&st.learn_cfg)
        ),
    )
    .unwrap();
    let sb = Command::new("sbatch").args(["--array=0-1", "--wait", s(&script)]).output().unwrap();
    let logs: String = (0..2)
        .filter_map(|i| {
            std::fs::read_dir(&st.dir).ok()?.filter_map(Result::ok).find(|e| {
                e.file_name().to_string_lossy().starts_with("slurm-")
                    && e.file_name().to_string_lossy().ends_with(&format!("_{i}.out"))
            })
        })
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    assert!(
        sb.status.success(),
        "sbatch: {}{}\n{logs}",
        String::from_utf8_lossy(&sb.stdout),
        String::from_utf8_lossy(&sb.stderr)
    );
    let merged = st.dir.join("merged.safetensors");
    let shards: Vec<PathBuf> = (0..2).map(|i| st.dir.join(format!("slurm.shard-{i}-of-2.safetensors"))).collect();
    let mut args = vec!["bank", "merge", "--out", s(&merged)];
    args.extend(shards.iter().map(|p| s(p)));
    vfield(&args);
    assert_eq!(std::fs::read(&merged).unwrap(), std::fs::read(&bank).unwrap(), "{logs}");
}
