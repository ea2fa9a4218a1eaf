//! The benchmark's smoke run end to end (`vfield bench kitti --profile smoke`, what `cargo xtask bench-kitti
//! --profile smoke` runs): every job and the report; a run killed with `kill -9` (the whole process group, as a
//! lost machine) continues where it stopped and ends with the same metrics as an uninterrupted run; two shards
//! running side by side on one folder (one by `--shard`, one by a Slurm array task's environment), merged by
//! `vfield bench report`, give the same metrics again; and two whole runs at once on one folder share the jobs out
//! through their locks, each job run once, with the same metrics. A new folder with a larger CrashD-like set
//! takes a finished run's jobs (`--reuse`) and runs only what reads that set.
//!
//! A workspace-level test (the top-level `tests/` folder), built as a test of vfield-cli so that it runs the
//! `vfield` binary cargo built for it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ROWS: &str = "standard,l2,vfield,sn,no-learn";

fn vfield() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vfield"))
}

fn bench(out: &Path, extra: &[&str]) -> Command {
    let mut c = vfield();
    c.args(["bench", "kitti", "--profile", "smoke", "--rows", ROWS, "--quiet", "--out"]).arg(out).args(extra);
    c
}

fn ok(mut c: Command) -> String {
    let o = c.output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{c:?} failed:\n{text}");
    text
}

fn metrics(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap()
}

fn done(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join("jobs"))
        .map(|r| r.filter_map(Result::ok).filter(|e| e.path().join("done.json").is_file()))
        .into_iter()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn smoke_benchmark_resumes_after_kill_9_shards_merge_and_two_runs_share_a_folder_with_the_same_metrics() {
    let tmp = tempfile::tempdir().unwrap();

    // 1. Uninterrupted.
    let clean = tmp.path().join("clean");
    let log = ok(bench(&clean, &[]));
    assert!(log.contains("0 failed"), "{log}");
    assert!(log.contains("side by side, at SIMD level `"), "the run names its SIMD level: {log}");
    let reference = metrics(&clean);
    let records = reference.as_array().unwrap();
    for (domain, group) in [("kitti", ""), ("waymo", ""), ("crashd", "normal/clean"), ("crashd", "normal/crash")] {
        assert!(
            records
                .iter()
                .any(|r| r["row"] == "vfield" && r["domain"] == domain && r["group"] == group && r["metric"] == "3d"),
            "no 3D AP of the vfield row on {domain} {group}"
        );
    }
    for row in ["l2", "vfield", "no-learn", "table5:unleash", "table5:full"] {
        assert!(records.iter().any(|r| r["row"] == row && r["metric"] == "asr"), "no ASR of {row}");
    }
    assert!(records.iter().any(|r| r["domain"] == "crashd" && r["counts"].is_array()), "no TP / FP / FN");
    // Each row's paired difference to the standard row, on every test set, with its interval over frames.
    for (domain, group) in [("kitti", ""), ("waymo", ""), ("crashd", "normal/crash")] {
        let d = records.iter().find(|r| {
            r["row"] == "vfield" && r["metric"] == "3d_minus_standard" && r["domain"] == domain && r["group"] == group
        });
        let d = d.unwrap_or_else(|| panic!("no paired difference of the vfield row on {domain} {group}"));
        assert_eq!(d["over_seeds"], 1, "{d}");
        let ci = d["ci"].as_array().unwrap();
        assert!(ci[0].as_f64().unwrap() <= ci[1].as_f64().unwrap(), "{d}");
    }
    assert!(!records.iter().any(|r| r["row"] == "standard" && r["metric"] == "3d_minus_standard"));
    let report = std::fs::read_to_string(clean.join("report.md")).unwrap();
    for must in [
        "| 3D-VField |",
        "the paper's",
        "Table 5",
        "CrashD breakdown",
        "figures/ap_per_row.png",
        "figures/field.png",
        "paired over frames",
        "detector jobs (training, fields, attacks, predictions) ran at SIMD level `",
    ] {
        assert!(report.contains(must), "report.md lacks `{must}`");
    }
    for fig in ["ap_per_row.png", "field.png", "pr_standard.png", "pr_vfield.png"] {
        let bytes = std::fs::read(clean.join("figures").join(fig)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{fig}");
    }
    // A rerun does nothing.
    let again = ok(bench(&clean, &[]));
    assert!(again.contains("0 jobs run"), "{again}");

    // 1b. A larger CrashD-like set for the finished run: a new folder takes the run's done jobs (`--reuse`); only
    // what reads the CrashD-like set runs again (its data, the evaluations, the paired differences, the SN row's
    // training against it). The detectors are the same, so every KITTI-like and Waymo-like number is too.
    let larger = tmp.path().join("larger");
    let text = ok(bench(&larger, &["--crashd-scenes", "6", "--reuse", clean.to_str().unwrap()]));
    let taken: usize = text
        .lines()
        .find_map(|l| l.strip_suffix(&format!(" done jobs taken from {}", clean.display())))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no jobs taken:\n{text}"));
    let ran = jobs_run(&text);
    assert_eq!(taken + ran, jobs_run(&log), "{text}");
    let inode = |dir: &Path, job: &str| {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(dir.join("jobs").join(job).join("done.json")).unwrap().ino()
    };
    for job in ["data-kitti", "train-standard-s0", "train-vfield-s0", "bank-s0", "train-sn-s0", "asr-l2-s0"] {
        assert_eq!(inode(&larger, job), inode(&clean, job), "{job} ran again");
    }
    for job in ["data-crashd", "eval-standard-s0", "eval-vfield-s0", "train-sn-crashd-s0", "paired-vfield"] {
        assert_ne!(inode(&larger, job), inode(&clean, job), "{job} was taken though it reads the CrashD-like set");
    }
    let pick = |m: &serde_json::Value, crashd: bool| -> Vec<serde_json::Value> {
        let recs = m.as_array().unwrap().iter();
        recs.filter(|r| (r["domain"] == "crashd") == crashd && r["metric"] != "train_loss").cloned().collect()
    };
    let bigger = metrics(&larger);
    assert_eq!(pick(&bigger, false), pick(&reference, false), "the same detectors scored otherwise in domain");
    assert_ne!(pick(&bigger, true), pick(&reference, true), "the larger CrashD-like set scored the same");
    let report = std::fs::read_to_string(larger.join("report.md")).unwrap();
    assert!(report.contains("vfield sim crashd --frames 6 "), "the report does not name the set's size");
    assert_eq!(metrics(&clean), reference, "the reused folder changed");

    // 2. Killed with kill -9 (the process group: the benchmark and the step it runs) once some jobs are done.
    let killed = tmp.path().join("killed");
    let mut c = bench(&killed, &[]);
    c.stdout(Stdio::null()).stderr(Stdio::null()).process_group(0);
    let mut child = c.spawn().unwrap();
    let t = Instant::now();
    while done(&killed).len() < 8 && t.elapsed() < Duration::from_secs(600) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = done(&killed);
    // `--` before the negative id: procps' kill reads `-9 -PID` otherwise as options, and a stray `-1` is every
    // process of the user.
    let status = Command::new("kill").args(["-KILL", "--", &format!("-{}", child.id())]).status().unwrap();
    assert!(status.success());
    let _ = child.wait();
    assert!(before.len() >= 8, "only {before:?} were done");
    assert!(!killed.join("metrics.json").exists(), "the run ended before it was killed: give it more work");
    let resumed = ok(bench(&killed, &[]));
    let reused: usize = resumed
        .lines()
        .find_map(|l| l.split(" reused").next().and_then(|x| x.rsplit(' ').next()).and_then(|n| n.parse().ok()))
        .unwrap();
    assert!(reused >= before.len(), "{reused} reused of {} done before the kill:\n{resumed}", before.len());
    assert_eq!(metrics(&killed), reference, "the resumed run's metrics differ from the uninterrupted run's");

    // 3. Two shards at once on one folder, then the merge: shard 0 by its flag, shard 1 as a Slurm array task
    // finds it in the environment (which the steps it runs must not see: `vfield learn` would take it for its own).
    let sharded = tmp.path().join("sharded");
    let mut shards: Vec<_> = (0..2)
        .map(|i| {
            let mut c = if i == 0 { bench(&sharded, &["--shard", "0/2"]) } else { bench(&sharded, &[]) };
            if i == 1 {
                c.env("SLURM_ARRAY_TASK_ID", "1").env("SLURM_ARRAY_TASK_COUNT", "2");
            }
            c.stdout(Stdio::piped()).stderr(Stdio::piped());
            c.spawn().unwrap()
        })
        .collect();
    for s in shards.drain(..) {
        let o = s.wait_with_output().unwrap();
        assert!(o.status.success(), "a shard failed: {}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("shard done"));
    }
    assert!(!sharded.join("metrics.json").exists(), "a shard wrote the report");
    ok({
        let mut c = vfield();
        c.args(["bench", "report"]).arg(&sharded);
        c
    });
    assert_eq!(metrics(&sharded), reference, "the merged shards' metrics differ from the unsharded run's");

    // 4. Two whole runs at once on one folder (a second terminal): the job locks share the work out, so every
    // job runs once, in one of them, and both end with the report.
    let twice = tmp.path().join("twice");
    let runs: Vec<_> = (0..2)
        .map(|_| {
            let mut c = bench(&twice, &[]);
            c.stdout(Stdio::piped()).stderr(Stdio::piped());
            let child = c.spawn().unwrap();
            std::thread::sleep(Duration::from_millis(300));
            child
        })
        .collect();
    let mut ran = 0;
    for r in runs {
        let o = r.wait_with_output().unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert!(o.status.success() && text.contains("0 failed"), "a run failed:\n{text}");
        ran += jobs_run(&text);
    }
    assert_eq!(ran, jobs_run(&log), "the two runs together ran another number of jobs than one run alone");
    assert_eq!(steps(&twice), steps(&clean), "a job ran its steps more than once");
    assert_eq!(metrics(&twice), reference, "two runs at once end with other metrics than one run");
}

/// `N` of the run's last line `N jobs run, M reused, ...`.
fn jobs_run(log: &str) -> usize {
    let line = log.lines().rev().find(|l| l.contains(" jobs run, ")).expect("the run's summary line");
    line.split(" jobs run").next().and_then(|n| n.trim().rsplit(' ').next()).unwrap().parse().unwrap()
}

/// Per job, how many `vfield` steps its log records.
fn steps(dir: &Path) -> Vec<(String, usize)> {
    done(dir)
        .into_iter()
        .map(|j| {
            let log = std::fs::read_to_string(dir.join("jobs").join(&j).join("log.txt")).unwrap_or_default();
            let n = log.lines().filter(|l| l.starts_with("$ vfield")).count();
            (j, n)
        })
        .collect()
}
