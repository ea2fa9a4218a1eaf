//! Running a job graph: every job has its folder `jobs/NAME/`, a fingerprint of what it runs (its steps and its
//! dependencies' fingerprints) written when it starts, and a done marker `done.json` written atomically when its
//! last step succeeded. A rerun skips the jobs whose marker carries their fingerprint, continues the others (each
//! step is itself resumable: `vfield train --resume`, `vfield learn`'s checkpoints, `vfield sim`'s earlier try,
//! the baselines' example caches) and recomputes a job whose inputs changed, with its folder emptied first.
//! Independent jobs run side by side (`--jobs N`); a shard runs only its jobs and waits for the done markers of
//! the jobs of other shards it needs. A job runs under an exclusive lock (`jobs/.locks/NAME.lock`), and its
//! marker is read again once the lock is taken: two runs on one folder wait for each other's jobs instead of
//! running them twice.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use vfield_bank::ShardSpec;
use vfield_detect::config::{AugmentStep, Config};

use super::plan::{Job, Step, job_dir, with_needs};

/// The variables through which Slurm array tasks and Kubernetes Indexed Jobs name a shard.
const SCHEDULER_ENV: [&str; 4] =
    ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN", "JOB_COMPLETION_INDEX"];

/// 64-bit FNV-1a: a job's fingerprint (stable across platforms and runs; not a security hash).
fn fnv(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Every job's fingerprint: its steps and the fingerprints of the jobs it needs.
///
/// # Errors
/// A dependency that is not an earlier job (a bug of the plan).
pub fn fingerprints(jobs: &[Job]) -> Result<BTreeMap<String, String>> {
    let mut out: BTreeMap<String, String> = BTreeMap::new();
    for j in jobs {
        let mut text = format!("{:?}", j.steps);
        for d in &j.deps {
            let f =
                out.get(d).with_context(|| format!("job `{}` needs `{d}`, which is not planned before it", j.name))?;
            text.push_str(f);
        }
        out.insert(j.name.clone(), format!("{:016x}", fnv(&text)));
    }
    Ok(out)
}

/// The done marker of a job.
pub fn marker(root: &Path, name: &str) -> PathBuf {
    root.join(job_dir(name)).join("done.json")
}

/// Whether a job is done with this fingerprint.
pub fn is_done(root: &Path, name: &str, fingerprint: &str) -> bool {
    std::fs::read_to_string(marker(root, name))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v["fingerprint"] == fingerprint)
}

/// The lock file of a job: beside the job folders, not in its own, which a changed fingerprint empties.
pub fn lock_path(root: &Path, name: &str) -> PathBuf {
    root.join(job_dir(".locks")).join(format!("{name}.lock"))
}

/// Takes a job's lock (an exclusive advisory lock, released when the file is dropped or the process dies), or
/// `None` when another process holds it. Two runs on one folder (a second terminal, shards on one disk) thus
/// never run one job twice at a time; a killed run's locks go with it, once the step it was running has ended
/// too: each step holds its job's lock as its standard input ([`hold_lock`]), so a step that outlives its run
/// (the run alone killed, not its process group) is not started again beside itself.
///
/// # Errors
/// The lock file cannot be created or locked for another reason than another holder.
pub fn claim(root: &Path, name: &str) -> Result<Option<std::fs::File>> {
    let path = lock_path(root, name);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(std::fs::TryLockError::WouldBlock) => Ok(None),
        Err(std::fs::TryLockError::Error(e)) => Err(e).with_context(|| format!("locking {}", path.display())),
    }
}

/// Gives a step's process the job's lock as its standard input (no step reads it): the lock belongs to the open
/// file, which the child then shares, so it is held until both the run and the step have let it go.
///
/// # Errors
/// The lock file's descriptor cannot be duplicated.
fn hold_lock(cmd: &mut Command, lock: &std::fs::File) -> Result<()> {
    cmd.stdin(Stdio::from(lock.try_clone().context("duplicating a job lock's descriptor")?));
    Ok(())
}

/// The jobs of shard `s`: the i-th job (in plan order) belongs to shard `i mod K`.
pub fn shard_of(jobs: &[Job], s: Option<ShardSpec>) -> BTreeSet<String> {
    jobs.iter()
        .enumerate()
        .filter(|(i, _)| s.is_none_or(|s| i % s.count == s.index))
        .map(|(_, j)| j.name.clone())
        .collect()
}

/// The named jobs and every job they need, directly or through others (`--only`). `jobs` in dependency order,
/// as a plan is.
///
/// # Errors
/// A name that is no job of the graph (the message lists the graph's jobs).
pub fn needed_by(jobs: &[Job], names: &[String]) -> Result<BTreeSet<String>> {
    if let Some(n) = names.iter().find(|n| !jobs.iter().any(|j| &j.name == *n)) {
        let all: Vec<&str> = jobs.iter().map(|j| j.name.as_str()).collect();
        bail!("--only {n}: no such job; this benchmark's jobs are {}", all.join(", "));
    }
    Ok(with_needs(jobs, names.iter().cloned().collect()))
}

/// How a run of the graph went.
#[derive(Debug, Default)]
pub struct Outcome {
    /// Jobs done before this run.
    pub reused: Vec<String>,
    /// Jobs this run did.
    pub ran: Vec<String>,
    /// Jobs that failed, with the reason.
    pub failed: Vec<(String, String)>,
    /// Jobs not run because a job they need failed.
    pub skipped: Vec<String>,
}

/// Options of [`run`].
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The `vfield` executable the steps run.
    pub exe: PathBuf,
    /// Jobs side by side.
    pub parallel: usize,
    /// How long to wait for a job of another shard, seconds.
    pub wait_s: u64,
    /// No progress bar.
    pub quiet: bool,
}

/// Runs the jobs in `mine` (and waits for the others they need), in `root`.
///
/// # Errors
/// Only for the run folder itself (a job's failure is in the [`Outcome`]).
pub fn run(root: &Path, jobs: &[Job], mine: &BTreeSet<String>, opts: &RunOptions) -> Result<Outcome> {
    let fps = fingerprints(jobs)?;
    let mut out = Outcome::default();
    let mut done: BTreeSet<String> = BTreeSet::new();
    for j in jobs {
        if is_done(root, &j.name, &fps[&j.name]) {
            done.insert(j.name.clone());
            if mine.contains(&j.name) {
                out.reused.push(j.name.clone());
            }
        }
    }
    let todo: Vec<&Job> = jobs.iter().filter(|j| mine.contains(&j.name) && !done.contains(&j.name)).collect();
    let total: f64 = todo.iter().map(|j| j.cost).sum::<f64>().max(1e-9);
    let bar = (!opts.quiet).then(|| {
        let b = indicatif::ProgressBar::new(1000);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {percent:>3}%  ETA {eta}  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b
    });
    let say = |line: String| match &bar {
        Some(b) => b.println(line),
        None => println!("{line}"),
    };
    say(format!(
        "{} jobs here ({} done before), {} to run, {} side by side, at SIMD level `{}` (the report checks that \
         a table's detector jobs share one)",
        jobs.iter().filter(|j| mine.contains(&j.name)).count(),
        out.reused.len(),
        todo.len(),
        opts.parallel,
        vfield_detect::run::device::simd_level()
    ));
    let (tx, rx) = mpsc::channel::<(String, Result<f64, String>)>();
    let mut pending: Vec<&Job> = todo;
    let mut running: BTreeSet<String> = BTreeSet::new();
    let mut failed: BTreeSet<String> = BTreeSet::new();
    let mut waiting_since: BTreeMap<String, Instant> = BTreeMap::new();
    // Jobs held by another process running on this folder.
    let mut elsewhere: BTreeSet<String> = BTreeSet::new();
    let mut progress = 0.0f64;
    loop {
        // Skip what can no longer run; start what can.
        let mut i = 0;
        while i < pending.len() {
            let j = pending[i];
            if let Some(d) = j.deps.iter().find(|d| failed.contains(*d) || out.skipped.contains(*d)) {
                say(format!("skip {}: {d} failed", j.name));
                out.skipped.push(j.name.clone());
                pending.remove(i);
                continue;
            }
            // A job of another shard is done when its marker is there.
            for d in &j.deps {
                if !done.contains(d) && !mine.contains(d) && is_done(root, d, &fps[d]) {
                    done.insert(d.clone());
                }
            }
            let ready = j.deps.iter().all(|d| done.contains(d));
            if ready && running.len() < opts.parallel {
                // Another process on this folder may hold the job or have finished it since this run began.
                let lock = match claim(root, &j.name) {
                    Ok(lock) => lock,
                    Err(e) => {
                        say(format!("FAILED {}: {e:#}", j.name));
                        out.failed.push((j.name.clone(), format!("{e:#}")));
                        failed.insert(j.name.clone());
                        pending.remove(i);
                        continue;
                    }
                };
                let Some(lock) = lock else {
                    if elsewhere.insert(j.name.clone()) {
                        say(format!("wait {}: another process on this folder runs it", j.name));
                    }
                    i += 1;
                    continue;
                };
                elsewhere.remove(&j.name);
                if is_done(root, &j.name, &fps[&j.name]) {
                    say(format!("done {} (by another process on this folder)", j.name));
                    done.insert(j.name.clone());
                    out.reused.push(j.name.clone());
                    progress += j.cost;
                    pending.remove(i);
                    // Something may have become ready: look again from the start.
                    i = 0;
                    continue;
                }
                running.insert(j.name.clone());
                let (job, fp, tx, root, exe) =
                    (j.clone(), fps[&j.name].clone(), tx.clone(), root.to_path_buf(), opts.exe.clone());
                std::thread::spawn(move || {
                    let t = Instant::now();
                    let r = run_job(&root, &job, &fp, &exe, &lock)
                        .map(|()| t.elapsed().as_secs_f64())
                        .map_err(|e| format!("{e:#}"));
                    // The lock goes with the thread: released when the job has ended, done or not.
                    drop(lock);
                    let _ = tx.send((job.name, r));
                });
                pending.remove(i);
                continue;
            }
            if !ready && j.deps.iter().any(|d| !done.contains(d) && !mine.contains(d)) {
                let since = *waiting_since.entry(j.name.clone()).or_insert_with(Instant::now);
                if since.elapsed().as_secs() > opts.wait_s {
                    let d = j.deps.iter().find(|d| !done.contains(*d)).cloned().unwrap_or_default();
                    say(format!("fail {}: waited {} s for `{d}` of another shard", j.name, opts.wait_s));
                    out.failed.push((j.name.clone(), format!("waited {} s for {d}", opts.wait_s)));
                    failed.insert(j.name.clone());
                    pending.remove(i);
                    continue;
                }
            }
            i += 1;
        }
        if let Some(b) = &bar {
            b.set_message(running.iter().cloned().collect::<Vec<_>>().join(", "));
        }
        if running.is_empty() && pending.is_empty() {
            break;
        }
        if running.is_empty()
            && elsewhere.is_empty()
            && pending.iter().all(|j| j.deps.iter().all(|d| mine.contains(d) || done.contains(d)))
        {
            // Nothing runs and nothing waits for another shard: the rest needs jobs that will never be done.
            for j in pending.drain(..) {
                out.skipped.push(j.name.clone());
            }
            break;
        }
        match rx.recv_timeout(Duration::from_secs(2)) {
            Ok((name, r)) => {
                running.remove(&name);
                let cost = jobs.iter().find(|j| j.name == name).map_or(0.0, |j| j.cost);
                progress += cost;
                if let Some(b) = &bar {
                    b.set_position((1000.0 * progress / total).round() as u64);
                }
                match r {
                    Ok(secs) => {
                        say(format!("done {name} ({secs:.1} s)"));
                        done.insert(name.clone());
                        out.ran.push(name);
                    }
                    Err(e) => {
                        say(format!(
                            "FAILED {name}: {e}\n  (log: {})",
                            root.join(job_dir(&name)).join("log.txt").display()
                        ));
                        failed.insert(name.clone());
                        out.failed.push((name, e));
                    }
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("the job threads stopped"),
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    Ok(out)
}

/// Runs one job's steps in `root`, after emptying its folder when it holds another fingerprint's work.
fn run_job(root: &Path, job: &Job, fingerprint: &str, exe: &Path, lock: &std::fs::File) -> Result<()> {
    let dir = root.join(job_dir(&job.name));
    let fp_file = dir.join("fingerprint");
    match std::fs::read_to_string(&fp_file) {
        Ok(old) if old.trim() == fingerprint => {}
        Ok(_) => {
            // Its inputs changed: what is there is another computation's.
            std::fs::remove_dir_all(&dir).with_context(|| format!("emptying {}", dir.display()))?;
        }
        Err(_) => {}
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    crashd_io::write_atomic(&fp_file, fingerprint.as_bytes())?;
    let log_path = dir.join("log.txt");
    for step in &job.steps {
        match step {
            Step::Text { path, text } => crashd_io::write_atomic(&root.join(path), text.as_bytes())?,
            Step::Clear { path } => {
                let p = root.join(path);
                if p.exists() {
                    std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
                }
            }
            Step::DetectorConfig { path, config, sn_from, sn_at } => {
                let mut cfg: Config = (**config).clone();
                if let Some(sn) = sn_from {
                    let at = (*sn_at).min(cfg.augment.len());
                    cfg.augment.insert(at, sn_step(&root.join(sn))?);
                }
                let text = cfg.to_toml_string().with_context(|| format!("the config of {}", job.name))?;
                crashd_io::write_atomic(&root.join(path), text.as_bytes())?;
            }
            Step::Vfield { args, capture } => {
                let mut log = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&log_path)
                    .with_context(|| format!("opening {}", log_path.display()))?;
                writeln!(log, "\n$ vfield {}", args.join(" "))
                    .with_context(|| format!("writing {}", log_path.display()))?;
                let stdout = if capture.is_some() { Stdio::piped() } else { Stdio::from(log.try_clone()?) };
                let mut cmd = Command::new(exe);
                // A step takes its shard from its arguments, never from the scheduler's environment, which
                // describes the benchmark's own shard.
                for var in SCHEDULER_ENV {
                    cmd.env_remove(var);
                }
                hold_lock(&mut cmd, lock)?;
                let child = cmd
                    .args(args)
                    .current_dir(root)
                    .stdout(stdout)
                    .stderr(Stdio::from(log.try_clone()?))
                    .spawn()
                    .with_context(|| format!("starting {}", exe.display()))?;
                let output = child.wait_with_output().with_context(|| format!("running vfield {}", args.join(" ")))?;
                if let Some(c) = capture {
                    log.write_all(&output.stdout).with_context(|| format!("writing {}", log_path.display()))?;
                    if output.status.success() {
                        crashd_io::write_atomic(&root.join(c), &output.stdout)?;
                    }
                }
                if !output.status.success() {
                    let tail = last_lines(&log_path, 6);
                    bail!("`vfield {}` failed ({}):\n{tail}", args.first().map_or("", String::as_str), output.status);
                }
            }
        }
    }
    // Where it ran: the detector's bytes depend on the SIMD level burn-flex dispatches to (the report checks that
    // a table's detector jobs share one).
    let done = serde_json::json!({
        "job": job.name,
        "fingerprint": fingerprint,
        "deps": job.deps,
        "simd": vfield_detect::run::device::simd_level(),
    });
    crashd_io::write_atomic(&dir.join("done.json"), serde_json::to_string_pretty(&done)?.as_bytes())?;
    Ok(())
}

/// The SN step of a `vfield stats sizes` output (its `[[augment]]` snippet).
fn sn_step(path: &Path) -> Result<AugmentStep> {
    #[derive(serde::Deserialize)]
    struct Snippet {
        augment: Vec<AugmentStep>,
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let from = text.find("[[augment]]").with_context(|| format!("{}: no [[augment]] snippet", path.display()))?;
    let s: Snippet =
        toml::from_str(&text[from..]).with_context(|| format!("parsing the SN snippet of {}", path.display()))?;
    s.augment.into_iter().next().with_context(|| format!("{}: an empty snippet", path.display()))
}

fn last_lines(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A job of one text step (its fingerprint is its text and its dependencies'); also the reuse tests'.
    pub(crate) fn job(name: &str, deps: &[&str], text: &str) -> Job {
        Job {
            name: name.into(),
            deps: deps.iter().map(|d| (*d).to_string()).collect(),
            steps: vec![Step::Text { path: job_dir(name).join("out.txt"), text: text.into() }],
            cost: 1.0,
        }
    }

    /// A step holds its job's lock while it lives, even once the run has let go of it (as when the run alone is
    /// killed): another run on the folder cannot claim the job until the step has ended.
    #[test]
    fn a_step_holds_its_jobs_lock_until_it_ends() {
        let dir = tempfile::tempdir().unwrap();
        let lock = claim(dir.path(), "j").unwrap().expect("a free lock");
        let mut cmd = Command::new("sh");
        cmd.args(["-c", "sleep 1"]);
        hold_lock(&mut cmd, &lock).unwrap();
        let mut child = cmd.spawn().unwrap();
        // The command keeps its copy of the descriptor until dropped (`run_job` drops it with each step).
        drop(cmd);
        drop(lock);
        assert!(claim(dir.path(), "j").unwrap().is_none(), "the running step holds the lock");
        assert!(child.wait().unwrap().success());
        assert!(claim(dir.path(), "j").unwrap().is_some(), "released once the step has ended");
        // Without it, the lock goes with the run's file at once.
        let lock = claim(dir.path(), "k").unwrap().expect("a free lock");
        let mut child = Command::new("sh").args(["-c", "sleep 1"]).spawn().unwrap();
        drop(lock);
        assert!(claim(dir.path(), "k").unwrap().is_some());
        child.wait().unwrap();
    }

    #[test]
    fn a_changed_input_changes_every_fingerprint_downstream() {
        let a = [job("a", &[], "1"), job("b", &["a"], "2"), job("c", &[], "3")];
        let b = [job("a", &[], "changed"), job("b", &["a"], "2"), job("c", &[], "3")];
        let (fa, fb) = (fingerprints(&a).unwrap(), fingerprints(&b).unwrap());
        assert_ne!(fa["a"], fb["a"]);
        assert_ne!(fa["b"], fb["b"]);
        assert_eq!(fa["c"], fb["c"]);
        assert!(fingerprints(&[job("b", &["a"], "2")]).is_err());
    }

    #[test]
    fn shards_split_the_jobs_and_a_rerun_does_nothing_twice() {
        let dir = tempfile::tempdir().unwrap();
        let jobs = [job("a", &[], "1"), job("b", &["a"], "2"), job("c", &["b"], "3")];
        let s0 = shard_of(&jobs, Some(ShardSpec::new(0, 2).unwrap()));
        let s1 = shard_of(&jobs, Some(ShardSpec::new(1, 2).unwrap()));
        assert_eq!(s0.iter().map(String::as_str).collect::<Vec<_>>(), ["a", "c"]);
        assert_eq!(s1.iter().map(String::as_str).collect::<Vec<_>>(), ["b"]);
        let opts = RunOptions { exe: PathBuf::from("/nonexistent"), parallel: 2, wait_s: 30, quiet: true };
        // Shard 1 waits for `a` of shard 0 (run in another thread), and shard 0's `c` for `b`.
        let root = dir.path().to_path_buf();
        let (r0, j0, o0) = (root.clone(), jobs.to_vec(), opts.clone());
        let t = std::thread::spawn(move || run(&r0, &j0, &s0, &o0).unwrap());
        let o1 = run(&root, &jobs, &s1, &opts).unwrap();
        let o0 = t.join().unwrap();
        assert_eq!(o1.ran, ["b"]);
        assert_eq!(o0.ran, ["a", "c"]);
        assert_eq!(std::fs::read_to_string(dir.path().join("jobs/c/out.txt")).unwrap(), "3");
        // A rerun of everything reuses all three; a changed job reruns with what needs it.
        let all = shard_of(&jobs, None);
        let again = run(&root, &jobs, &all, &opts).unwrap();
        assert_eq!((again.reused.len(), again.ran.len()), (3, 0));
        let changed = [job("a", &[], "1"), job("b", &["a"], "two"), job("c", &["b"], "3")];
        let third = run(&root, &changed, &all, &opts).unwrap();
        assert_eq!((third.reused, third.ran), (vec!["a".to_string()], vec!["b".to_string(), "c".to_string()]));
        assert_eq!(std::fs::read_to_string(dir.path().join("jobs/b/out.txt")).unwrap(), "two");
    }

    #[test]
    fn only_runs_the_named_jobs_and_what_they_need() {
        let dir = tempfile::tempdir().unwrap();
        let jobs = [
            job("data", &[], "d"),
            job("train-s0", &["data"], "0"),
            job("train-s1", &["data"], "1"),
            job("eval-s1", &["train-s1"], "e1"),
            job("paired", &["eval-s1", "train-s0"], "p"),
        ];
        let sel = needed_by(&jobs, &["eval-s1".to_string()]).unwrap();
        assert_eq!(sel.iter().map(String::as_str).collect::<Vec<_>>(), ["data", "eval-s1", "train-s1"]);
        let err = needed_by(&jobs, &["eval-s2".to_string()]).unwrap_err().to_string();
        assert!(err.contains("eval-s2") && err.contains("train-s0"), "{err}");
        let opts = RunOptions { exe: PathBuf::from("/nonexistent"), parallel: 2, wait_s: 30, quiet: true };
        let o = run(dir.path(), &jobs, &sel, &opts).unwrap();
        assert_eq!(o.ran, ["data", "train-s1", "eval-s1"]);
        assert!(o.failed.is_empty() && o.skipped.is_empty());
        assert!(!dir.path().join("jobs/train-s0").exists(), "a job the selection does not need is not run");
        // The whole graph later runs only what the selection left.
        let o = run(dir.path(), &jobs, &shard_of(&jobs, None), &opts).unwrap();
        assert_eq!((o.reused.len(), o.ran), (3, vec!["train-s0".to_string(), "paired".to_string()]));
    }

    /// A job whose only step fails: run, it would show in `failed`.
    fn must_not_run(name: &str) -> Job {
        Job {
            name: name.into(),
            deps: Vec::new(),
            steps: vec![Step::Vfield { args: vec!["must-not-run".into()], capture: None }],
            cost: 1.0,
        }
    }

    fn marker_text(name: &str, fingerprint: &str) -> String {
        serde_json::json!({ "job": name, "fingerprint": fingerprint, "deps": [] }).to_string()
    }

    #[test]
    fn a_job_another_process_holds_is_waited_for_not_run_twice() {
        let dir = tempfile::tempdir().unwrap();
        let jobs = [must_not_run("a"), job("b", &["a"], "2")];
        let fps = fingerprints(&jobs).unwrap();
        let opts = RunOptions { exe: PathBuf::from("false"), parallel: 2, wait_s: 1, quiet: true };
        // "Another process" holds `a` before this run starts, and finishes it later.
        let held = claim(dir.path(), "a").unwrap().expect("a free lock");
        assert!(claim(dir.path(), "a").unwrap().is_none(), "the lock is exclusive");
        let (root, j, o) = (dir.path().to_path_buf(), jobs.to_vec(), opts.clone());
        let t = std::thread::spawn(move || run(&root, &j, &shard_of(&j, None), &o).unwrap());
        std::thread::sleep(Duration::from_millis(300));
        assert!(!t.is_finished(), "the run waits for the held job instead of giving up on `b`");
        std::fs::create_dir_all(dir.path().join("jobs/a")).unwrap();
        std::fs::write(marker(dir.path(), "a"), marker_text("a", &fps["a"])).unwrap();
        drop(held);
        let o = t.join().unwrap();
        assert!(o.failed.is_empty(), "{:?}", o.failed);
        assert_eq!((o.reused, o.ran), (vec!["a".to_string()], vec!["b".to_string()]));
        // A killed holder's lock goes with it: the next run takes it.
        assert!(claim(dir.path(), "a").unwrap().is_some());
    }

    #[test]
    fn a_job_done_since_the_run_began_is_not_run_again() {
        let dir = tempfile::tempdir().unwrap();
        let late = must_not_run("late");
        let fp = fingerprints(std::slice::from_ref(&late)).unwrap()["late"].clone();
        // `first` runs alone (one slot) and, as another process would, finishes `late` meanwhile.
        let first = Job {
            name: "first".into(),
            deps: Vec::new(),
            steps: vec![Step::Text { path: job_dir("late").join("done.json"), text: marker_text("late", &fp) }],
            cost: 1.0,
        };
        let jobs = [first, late];
        let opts = RunOptions { exe: PathBuf::from("false"), parallel: 1, wait_s: 1, quiet: true };
        std::fs::create_dir_all(dir.path().join("jobs/late")).unwrap();
        let o = run(dir.path(), &jobs, &shard_of(&jobs, None), &opts).unwrap();
        assert!(o.failed.is_empty(), "{:?}", o.failed);
        assert_eq!((o.ran, o.reused), (vec!["first".to_string()], vec!["late".to_string()]));
    }

    #[test]
    fn a_failed_job_skips_what_needs_it_and_names_its_log() {
        let dir = tempfile::tempdir().unwrap();
        let bad = Job {
            name: "bad".into(),
            deps: Vec::new(),
            steps: vec![Step::Vfield { args: vec!["no-such-command".into()], capture: None }],
            cost: 1.0,
        };
        let jobs = [bad, job("after", &["bad"], "x"), job("free", &[], "y")];
        let opts = RunOptions { exe: PathBuf::from("false"), parallel: 1, wait_s: 1, quiet: true };
        let o = run(dir.path(), &jobs, &shard_of(&jobs, None), &opts).unwrap();
        assert_eq!(o.failed.len(), 1);
        assert_eq!(o.failed[0].0, "bad");
        assert_eq!(o.skipped, ["after"]);
        assert_eq!(o.ran, ["free"]);
        assert!(!marker(dir.path(), "bad").exists());
        assert!(dir.path().join("jobs/bad/log.txt").is_file());
    }
}
