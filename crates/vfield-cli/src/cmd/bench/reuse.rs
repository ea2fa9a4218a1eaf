//! `vfield bench kitti --reuse DIR`: a new run folder takes the jobs another one has done, where their
//! fingerprints are the same (the fingerprint is what the job runs and what it reads, `graph::fingerprints`).
//! Larger test sets change the data and evaluation jobs alone, so a finished run's trainings, fields, banks and
//! attacks come over and only those run again.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{Context, Result};

use super::graph::{claim, fingerprints, is_done};
use super::plan::{Job, job_dir};

/// Takes into `root` every job of `mine` that `from` has done with this run's fingerprint and `root` has not
/// begun (no folder): its folder, file by file, as hard links (copies where a link cannot be made, as across
/// file systems), under a temporary name renamed into place once complete, so that a killed run leaves no half
/// job behind. Each job is taken under its lock (`graph::claim`), as a job is run: a job another process on
/// `root` holds is left to it, so two runs with `--reuse` on one folder never link one job at once. The two
/// folders then share those files; a job that runs again in `root` empties its folder first (`graph::run_job`
/// removes it, it never writes into a done job's files), so `from` is never changed. Returns the jobs taken, in
/// plan order.
///
/// # Errors
/// A file that can be neither linked nor copied, or a folder that cannot be made or renamed.
pub fn link_done(root: &Path, from: &Path, jobs: &[Job], mine: &BTreeSet<String>) -> Result<Vec<String>> {
    let fps = fingerprints(jobs)?;
    let mut taken = Vec::new();
    for j in jobs.iter().filter(|j| mine.contains(&j.name)) {
        let Some(_lock) = claim(root, &j.name)? else { continue };
        let dst = root.join(job_dir(&j.name));
        if dst.exists() || !is_done(from, &j.name, &fps[&j.name]) {
            continue;
        }
        let src = from.join(job_dir(&j.name));
        let tmp = root.join(job_dir(&format!(".reuse-{}", j.name)));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
        }
        link_tree(&src, &tmp)?;
        std::fs::rename(&tmp, &dst).with_context(|| format!("renaming {} to {}", tmp.display(), dst.display()))?;
        taken.push(j.name.clone());
    }
    Ok(taken)
}

/// `dst` made as a copy of the tree `src` whose files are hard links where the file system allows.
fn link_tree(src: &Path, dst: &Path) -> Result<()> {
    std::fs::create_dir_all(dst).with_context(|| format!("creating {}", dst.display()))?;
    for e in std::fs::read_dir(src).with_context(|| format!("reading {}", src.display()))? {
        let e = e.with_context(|| format!("reading {}", src.display()))?;
        let (from, to) = (e.path(), dst.join(e.file_name()));
        let kind = e.file_type().with_context(|| format!("reading {}", from.display()))?;
        if kind.is_dir() {
            link_tree(&from, &to)?;
        } else if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::cmd::bench::graph::tests::job;

    fn finish(root: &Path, jobs: &[Job]) {
        let fps = fingerprints(jobs).unwrap();
        for j in jobs {
            let dir = root.join(job_dir(&j.name));
            std::fs::create_dir_all(dir.join("sub")).unwrap();
            std::fs::write(dir.join("sub/weights.bin"), j.name.as_bytes()).unwrap();
            let marker = serde_json::json!({ "job": j.name, "fingerprint": fps[&j.name], "deps": j.deps });
            std::fs::write(dir.join("done.json"), marker.to_string()).unwrap();
        }
    }

    #[test]
    fn only_done_jobs_with_this_runs_fingerprint_are_taken_and_the_old_folder_is_untouched() {
        let tmp = tempfile::tempdir().unwrap();
        let (old, new) = (tmp.path().join("old"), tmp.path().join("new"));
        // The old run: data, a training on it, an evaluation on a test set; the new one has a larger test set.
        let before = vec![
            job("data", &[], "kitti"),
            job("test", &[], "600"),
            job("train", &["data"], "t"),
            job("eval", &["train", "test"], "e"),
        ];
        finish(&old, &before);
        let after = vec![
            job("data", &[], "kitti"),
            job("test", &[], "2400"),
            job("train", &["data"], "t"),
            job("eval", &["train", "test"], "e"),
            job("more", &["train"], "m"),
        ];
        let mine: BTreeSet<String> = after.iter().map(|j| j.name.clone()).collect();
        std::fs::create_dir_all(new.join("jobs")).unwrap();
        let taken = link_done(&new, &old, &after, &mine).unwrap();
        // The evaluation reads the changed test set, so its fingerprint changed too; `more` was never done.
        assert_eq!(taken, ["data", "train"]);
        let fps = fingerprints(&after).unwrap();
        for n in ["data", "train"] {
            assert!(is_done(&new, n, &fps[n]));
            let w = new.join(job_dir(n)).join("sub/weights.bin");
            assert_eq!(std::fs::read(&w).unwrap(), n.as_bytes());
        }
        for n in ["test", "eval", "more"] {
            assert!(!new.join(job_dir(n)).exists(), "{n} was taken");
        }
        assert!(
            !std::fs::read_dir(new.join("jobs"))
                .unwrap()
                .any(|e| { e.unwrap().file_name().to_string_lossy().starts_with(".reuse-") })
        );
        // A job another process on the folder holds is left to it.
        let third = tmp.path().join("third");
        let held = claim(&third, "train").unwrap().expect("a free lock");
        assert_eq!(link_done(&third, &old, &after, &mine).unwrap(), ["data"]);
        drop(held);
        assert_eq!(link_done(&third, &old, &after, &mine).unwrap(), ["train"]);
        // A job the new folder has begun is its own: never replaced.
        let taken = link_done(&new, &old, &after, &mine).unwrap();
        assert!(taken.is_empty(), "{taken:?}");
        // The run empties a job's folder before it runs again; the old run's files stay as they were.
        std::fs::remove_dir_all(new.join(job_dir("train"))).unwrap();
        assert_eq!(std::fs::read(old.join(job_dir("train")).join("sub/weights.bin")).unwrap(), b"train");
        // A shard takes only its jobs.
        let shard: BTreeSet<String> = ["data".to_string()].into();
        let other = tmp.path().join("other");
        std::fs::create_dir_all(other.join("jobs")).unwrap();
        assert_eq!(link_done(&other, &old, &after, &shard).unwrap(), ["data"]);
    }
}
