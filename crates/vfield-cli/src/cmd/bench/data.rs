//! The datasets of a benchmark run: the jobs that render (or convert) the KITTI(-like), CrashD(-like) and
//! Waymo(-like) sets the user did not give, and where each set lies.

use std::path::PathBuf;

use super::plan::{Job, Profile, SIM_SEEDS, Sources, Step, args, job_dir, s};

/// The paths of the three datasets (relative to the run folder, or the user's absolute paths), the CrashD one
/// being its KITTI layout, and the jobs that render those the user did not give.
#[derive(Debug, Clone, PartialEq)]
pub struct Data {
    pub kitti: PathBuf,
    pub crashd: PathBuf,
    pub waymo: PathBuf,
    /// Job names the datasets need (for dependencies): what an evaluation waits for.
    pub jobs: Vec<String>,
    /// The job of the KITTI(-like) set alone, if one renders it: all that training, fields, banks and attacks
    /// read, so that another test set retrains nothing.
    pub kitti_jobs: Vec<String>,
    /// The job of the Waymo(-like) set, if one renders it (the SN statistics read it).
    pub waymo_jobs: Vec<String>,
    /// The job that renders or converts the CrashD(-like) set, if one does (the CrashD SN statistics read it).
    pub crashd_jobs: Vec<String>,
}

pub(super) fn data_jobs(p: &Profile, src: &Sources, jobs: &mut Vec<Job>) -> Data {
    let mut names = Vec::new();
    let mut sim = |kind: &str, frames: usize, seed: u64, given: &Option<PathBuf>| -> (PathBuf, Option<String>) {
        if let Some(g) = given {
            return (g.clone(), None);
        }
        let name = format!("data-{kind}");
        let out = job_dir(&name).join("ds");
        // The renderer's version is part of what the job runs: a simulator that renders other bytes renders
        // the set again (and every job that reads it runs again).
        let version = renderer_version(kind);
        jobs.push(Job {
            name: name.clone(),
            deps: Vec::new(),
            steps: vec![
                Step::Text {
                    path: job_dir(&name).join("renderer.txt"),
                    text: format!("vfield sim {kind}: renderer version {version}\n"),
                },
                Step::Vfield {
                    args: args(&[
                        "sim",
                        kind,
                        "--frames",
                        &frames.to_string(),
                        "--seed",
                        &seed.to_string(),
                        "--out",
                        &s(&out),
                        "--quiet",
                    ]),
                    capture: None,
                },
            ],
            cost: frames as f64 * 0.02,
        });
        (out, Some(name))
    };
    let seed = |k: &str| SIM_SEEDS.iter().find(|(n, _)| *n == k).map_or(0, |(_, s)| *s);
    let (kitti, a) = sim("kitti", p.kitti_frames, seed("kitti"), &src.kitti);
    // A given CrashD set is not rendered; a native one is converted by a job (after the rendered sets).
    let (crashd_root, b) = sim("crashd", p.crashd_scenes, seed("crashd"), &src.crashd);
    let (waymo, c) = sim("waymo", p.waymo_frames, seed("waymo"), &src.waymo);
    let kitti_jobs: Vec<String> = a.iter().cloned().collect();
    let waymo_jobs: Vec<String> = c.iter().cloned().collect();
    let mut crashd_jobs: Vec<String> = b.iter().cloned().collect();
    names.extend([a, b, c].into_iter().flatten());
    let crashd = match &src.crashd {
        Some(g) if src.crashd_native => {
            let out = job_dir("data-crashd").join("ds");
            jobs.push(Job {
                name: "data-crashd".into(),
                deps: Vec::new(),
                steps: vec![
                    // A killed conversion starts again: `vfield convert` refuses a folder that holds files.
                    Step::Clear { path: out.clone() },
                    Step::Vfield { args: args(&["convert", "crashd", &s(g), "--out", &s(&out)]), capture: None },
                ],
                cost: 20.0,
            });
            names.push("data-crashd".into());
            crashd_jobs.push("data-crashd".into());
            out
        }
        Some(_) => crashd_root,
        None => crashd_root.join("kitti"),
    };
    Data { kitti, crashd, waymo, jobs: names, kitti_jobs, waymo_jobs, crashd_jobs }
}

/// One test set of the table as `vfield eval` scores it: its name in a job's files (`pred_NAME`, `NAME.json`),
/// its labels, and the flags of its protocol (KITTI's val split; CrashD's groups without 2D boxes; Waymo's
/// transfer at IoU 0.5), which every evaluation of the set passes before its own.
#[derive(Debug, Clone, PartialEq)]
pub struct TestSet {
    pub domain: &'static str,
    pub gt: PathBuf,
    pub protocol: Vec<String>,
}

impl Data {
    /// The three test sets, in the table's order: KITTI(-like) val, CrashD(-like), Waymo(-like).
    pub fn test_sets(&self) -> [TestSet; 3] {
        [
            TestSet {
                domain: "kitti",
                gt: self.kitti.join("training/label_2"),
                protocol: args(&["--split", &s(&self.kitti.join("ImageSets/val.txt"))]),
            },
            TestSet {
                domain: "crashd",
                gt: self.crashd.join("training/label_2"),
                protocol: args(&["--no-2d", "--crashd-splits", &s(&self.crashd.join("ImageSets"))]),
            },
            TestSet {
                domain: "waymo",
                gt: self.waymo.join("training/label_0"),
                protocol: args(&["--no-2d", "--transfer", "--iou", "Car=0.5"]),
            },
        ]
    }
}

/// The simulator's renderer version of a dataset kind (`kitti`, `crashd`, `waymo`): what a data job's fingerprint
/// and the report's sources name.
pub fn renderer_version(kind: &str) -> u32 {
    vfield_sim::dataset::DatasetKind::from_name(kind).map_or(0, |k| k.render_version())
}
