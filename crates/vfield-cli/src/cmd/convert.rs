//! `vfield convert crashd`: a CrashD set in its native layout (class folders of `.bin` sweeps and info pickles,
//! one or both downloads) written in the KITTI layout that `vfield eval --crashd-splits` and `vfield bench kitti
//! --crashd` read: `training/{velodyne,label_2,calib}/<id>.*` with new, unique ids (the native frame ids repeat
//! across folders), one split file per class folder in `ImageSets/` (a damaged class and its clean twin list their
//! twin frames line by line, in the same order; frames without a twin follow), `ImageSets/val.txt` with every
//! frame, and `ids.csv` mapping each new id to its folder and native frame. Labels go through the nominal KITTI
//! calibration the reader gives CrashD (it has none), class `Car`, truncation and 2D box in that camera as the
//! simulator computes them; evaluate with `--no-2d`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use crashd_io::crashd::{CrashdDir, CrashdOptions};
use crashd_io::{FrameSource, Points};

/// Arguments of `vfield convert`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: ConvertCommand,
}

/// The conversions.
#[derive(Debug, clap::Subcommand)]
pub enum ConvertCommand {
    /// Native CrashD (one root or both downloads) to the KITTI layout with class-folder split files.
    Crashd {
        /// The CrashD root(s): folders of class folders (`21_linear_unusual_hard/`, `clean_ex21/`, ...).
        #[arg(required = true)]
        roots: Vec<PathBuf>,
        /// The output folder (created; one that already holds files is refused).
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(a: &Args) -> Result<()> {
    match &a.command {
        ConvertCommand::Crashd { roots, out } => crashd(roots, out),
    }
}

fn crashd(roots: &[PathBuf], out: &Path) -> Result<()> {
    if out.exists() && std::fs::read_dir(out).with_context(|| format!("listing {}", out.display()))?.next().is_some() {
        bail!("{} is not empty: give a new --out", out.display());
    }
    let dir = CrashdDir::open_roots(roots, CrashdOptions::default()).with_context(|| {
        format!("opening {}", roots.iter().map(|r| r.display().to_string()).collect::<Vec<_>>().join(", "))
    })?;
    for p in dir.problems() {
        eprintln!("warning: {p}");
    }
    let n = dir.len();
    if n == 0 {
        bail!("no CrashD frame in {}", roots.iter().map(|r| r.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    let width = n.to_string().len().max(6);
    let id = |i: usize| format!("{i:0width$}");
    let t = out.join("training");
    for sub in ["velodyne", "label_2", "calib"] {
        std::fs::create_dir_all(t.join(sub)).with_context(|| format!("creating {}", t.join(sub).display()))?;
    }
    let calib = crashd_io::Calib::nominal_kitti();
    let rig = calib.rig();
    let calib_text = calib.to_kitti_text();
    let mut map = String::from("id,folder,frame\n");
    let mut folder_of: Vec<String> = Vec::with_capacity(n);
    let mut failed = 0usize;
    for i in 0..n {
        let (folder, native) =
            dir.frame_key(i).map(|(f, s)| (f.category.folder.clone(), s.to_string())).unwrap_or_default();
        let f = match dir.load(i) {
            Ok(f) => f,
            Err(e) => {
                // A frame that does not read is reported and left out: its id is skipped in every list.
                eprintln!("warning: {e}");
                failed += 1;
                folder_of.push(String::new());
                continue;
            }
        };
        let k = id(i);
        let objects: Vec<crashd_io::Object> = f.objects.into_iter().map(|o| kitti_object(o, &rig)).collect();
        let points = Points { xyzi: f.points, extra: Vec::new(), extra_width: 0, dropped_non_finite: 0 };
        crashd_io::points::write_points(&t.join("velodyne").join(format!("{k}.bin")), &points)?;
        crashd_io::write_label_file(&t.join("label_2").join(format!("{k}.txt")), &objects)?;
        crashd_io::write_atomic(&t.join("calib").join(format!("{k}.txt")), calib_text.as_bytes())?;
        let _ = writeln!(map, "{k},{folder},{native}");
        folder_of.push(folder);
    }
    // Split files: a damaged class lists its frames with a twin first, its clean twin folder the twins in the same
    // order, then each the frames without one.
    let mut lists: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    let mut placed = vec![false; n];
    for i in 0..n {
        if folder_of[i].is_empty() || placed[i] {
            continue;
        }
        if let Some(j) = dir.twin(i).filter(|j| !folder_of[*j].is_empty() && !placed[*j]) {
            let damaged_first = !folder_of[i].starts_with("clean");
            let (d, c) = if damaged_first { (i, j) } else { (j, i) };
            lists.entry(folder_of[d].clone()).or_default().push(d);
            lists.entry(folder_of[c].clone()).or_default().push(c);
            placed[d] = true;
            placed[c] = true;
        }
    }
    for i in 0..n {
        if !folder_of[i].is_empty() && !placed[i] {
            lists.entry(folder_of[i].clone()).or_default().push(i);
        }
    }
    let sets = out.join("ImageSets");
    std::fs::create_dir_all(&sets).with_context(|| format!("creating {}", sets.display()))?;
    let write_list = |name: &str, ids: &mut dyn Iterator<Item = usize>| -> Result<()> {
        let text: String = ids.map(|i| format!("{}\n", id(i))).collect();
        crashd_io::write_atomic(&sets.join(format!("{name}.txt")), text.as_bytes())?;
        Ok(())
    };
    for (folder, ids) in &lists {
        write_list(folder, &mut ids.iter().copied())?;
    }
    write_list("val", &mut (0..n).filter(|i| !folder_of[*i].is_empty()))?;
    crashd_io::write_atomic(&out.join("ids.csv"), map.as_bytes())?;
    println!(
        "{} frames of {} class folders written to {} in the KITTI layout ({failed} unreadable, left out); evaluate with \
         `vfield eval --gt {} --no-2d --crashd-splits {}`",
        n - failed,
        lists.len(),
        out.display(),
        t.join("label_2").display(),
        sets.display()
    );
    Ok(())
}

/// A CrashD car as KITTI labels it: class `Car`, and the truncation (and 2D box) of its box in the nominal KITTI
/// camera, as `vfield sim` computes them, so that the out-of-domain protocol's `visible` means the same on the
/// converted set as on the simulator's own KITTI layout (the larger of it and the record's own truncation).
fn kitti_object(mut o: crashd_io::Object, rig: &crashd_io::CameraRig) -> crashd_io::Object {
    if o.class_name.eq_ignore_ascii_case(crashd_io::crashd::CAR) {
        o.class_name = "Car".to_string();
    }
    if let Some(b) = o.box3 {
        let (w, h) = crashd_io::kitti::DEFAULT_IMAGE_SIZE;
        let (bbox, truncation) = vfield_sim::label::image_box_and_truncation(rig, &b, (f64::from(w), f64::from(h)));
        o.bbox2d = bbox.unwrap_or([0.0; 4]);
        o.truncation = o.truncation.max(truncation);
    }
    o
}
