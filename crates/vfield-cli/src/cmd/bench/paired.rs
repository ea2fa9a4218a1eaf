//! The `paired-ROW` jobs: each row's difference to the standard row on every test set, paired over frames and
//! averaged over the seeds (`vfield eval --pair`): the test set's sampling of the difference, which the seeds'
//! spread leaves out. They read the predictions the evaluation jobs kept.

use super::data::Data;
use super::plan::{Job, Profile, Step, args, job_dir, s};
use super::rows::Row;

/// One job per row but the standard one, after every seed's evaluation of both; none without the standard row.
pub(super) fn paired_jobs(p: &Profile, data: &Data, rows: &[Row], seeds: u64) -> Vec<Job> {
    if !rows.iter().any(|r| r.id == "standard") {
        return Vec::new();
    }
    let boot = p.bootstrap.to_string();
    let evals = |id: &str| (0..seeds).map(|k| format!("eval-{id}-s{k}")).collect::<Vec<_>>();
    let sets = data.test_sets();
    rows.iter()
        .filter(|r| r.id != "standard")
        .map(|r| {
            let name = format!("paired-{}", r.id);
            let dir = job_dir(&name);
            let steps = sets
                .iter()
                .map(|t| {
                    let pred =
                        |id: &str, k: u64| s(&job_dir(&format!("eval-{id}-s{k}")).join(format!("pred_{}", t.domain)));
                    let mut a = args(&[
                        "eval",
                        "--gt",
                        &s(&t.gt),
                        "--pred",
                        &pred("standard", 0),
                        "--classes",
                        "Car",
                        "--metrics",
                        "3d",
                        "--bootstrap",
                        &boot,
                        "--pairs-json",
                        &s(&dir.join(format!("{}.json", t.domain))),
                        "--quiet",
                    ]);
                    a.extend(t.protocol.iter().cloned());
                    let difficulties = if t.domain == "kitti" { "easy,moderate,hard" } else { "visible" };
                    a.extend(args(&["--difficulties", difficulties]));
                    for k in 0..seeds {
                        a.extend(["--pair".to_string(), pred("standard", k), pred(r.id, k)]);
                    }
                    Step::Vfield { args: a, capture: None }
                })
                .collect();
            Job {
                name,
                deps: [data.jobs.clone(), evals("standard"), evals(r.id)].concat(),
                steps,
                cost: (p.kitti_frames / 2 + p.crashd_scenes * 2 + p.waymo_frames) as f64 * 0.002 * seeds as f64 + 0.5,
            }
        })
        .collect()
}
