//! `cargo xtask`: the project's own automation, plain Rust instead of shell scripts. It drives cargo and the
//! `vfield` binary as subprocesses, so it builds in seconds and never links the heavy crates itself.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};

mod background;
mod fields;
mod regress;

const USAGE: &str = "\
usage: cargo xtask <task>

tasks:
  ci        format check, clippy (-D warnings), the whole test suite and the burn-wgpu smoke test (needs a
            Vulkan driver: scripts/install-vulkan.sh): exactly what .ci/run runs
  bench-kitti
            the paper's Table 1 (PointPillars block and the no-learn row) on the embedded default: renders the
            KITTI-like, CrashD-like and Waymo-like sets, trains every row, learns the fields, attacks, evaluates and
            writes report.md, metrics.json and figures/ into --out (default target/bench-kitti/PROFILE). A job
            graph: a rerun continues a killed run. Options as `vfield bench kitti --help`: --profile smoke|default|
            paper, --seeds K, --rows A,B, --jobs N, --shard i/K, --kitti / --waymo / --crashd DIR (real data).
            Where the profile (paper) or --device runs on wgpu, vfield is built with burn-wgpu's kernel fusion
            (feature wgpu-fusion). `cargo xtask bench-kitti report DIR` merges what the shards of a run wrote
  ci-regress
            the smoke benchmark compared with the committed expected metrics (tests/expected/ci_regress.json);
            fails with a table of what moved. --update rewrites the expectations from --seeds K runs (default 3),
            the tolerance of each number from their spread; --exact fails on any number that is not the
            expectations' to the bit (for a CI whose machines share the expectations' SIMD level); --vfield BIN
            uses that binary instead of building one
  demo      the end-to-end run on the embedded default (see README)
  learning-check
            vfield-detect's learning check (about 22 minutes on 2 cores): simulate 600 KITTI-like frames, train
            the small profile for up to 40 epochs in at most 20 minutes (fewer epochs when they would not fit:
            the schedule is shortened, not cut), predict and evaluate Car on the whole val split
            (docs/BENCHMARKS.md); --out DIR (default target/learning-check), --epochs N (default 40),
            --no-time-limit (train exactly N epochs however long they take: the figure that compares across
            machines of different speeds)
  field-study
            the field measurements of docs/BENCHMARKS.md (Table 5 variants x seeds, supp. Table 10 aggregation x k,
            Table 7 G, each with the clamp on and off and shifted bins) against a trained detector:
            --run RUN --data DIR [--out DIR] [--epochs N] [--seeds K (Table 5)] [--ablation-seeds K]
            [--frames N] [--val-frames N] [--only table5|table10|table7] (one --out per choice of sizes)
";

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("ci") => ci(),
        Some("demo") => demo(&args[1..]),
        Some("bench-kitti") => bench_kitti(&args[1..]),
        Some("ci-regress") => regress::ci_regress(&args[1..]),
        Some("learning-check") => learning_check(&args[1..]),
        Some("field-study") => fields::field_study(&args[1..]),
        Some("-h" | "--help" | "help") | None => {
            print!("{USAGE}");
            Ok(())
        }
        Some(other) => bail!("unknown task `{other}`\n{USAGE}"),
    }
}

/// The workspace root: the parent of xtask's manifest directory as `cargo run` passes it at run time, else as it was
/// at build time. With a target directory shared between checkouts (`.ci/run`'s cache), cargo may reuse an xtask
/// binary built in another checkout, whose build-time path would make it act on that other tree.
pub(crate) fn root() -> Result<PathBuf> {
    root_of(std::env::var_os("CARGO_MANIFEST_DIR").map(PathBuf::from))
}

fn root_of(runtime_manifest: Option<PathBuf>) -> Result<PathBuf> {
    let manifest = runtime_manifest.unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    manifest.parent().map(Path::to_path_buf).context("xtask has no parent directory")
}

/// The sample data beside the repository, exported for the tests unless the caller set it.
fn sample_data(root: &Path) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("VFIELD_SAMPLE_DATA") {
        return Some(PathBuf::from(p));
    }
    let p = root.join("../shared/data");
    p.is_dir().then(|| p.canonicalize().unwrap_or(p))
}

fn run(step: &str, cmd: &mut Command) -> Result<()> {
    println!("\n==> {step}: {cmd:?}");
    let status = cmd.status().with_context(|| format!("cannot start {cmd:?}"))?;
    if !status.success() {
        bail!("step `{step}` failed ({status})");
    }
    Ok(())
}

/// Cargo's target directory: `CARGO_TARGET_DIR` (`.ci/run`'s cache), else the workspace's `target/`.
fn target_dir(root: &Path) -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root.join("target"), PathBuf::from)
}

fn cargo(root: &Path) -> Command {
    let mut c = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
    c.current_dir(root);
    c
}

/// The features of CI's one workspace test build: burn-wgpu, and vfield-geom's optional parallel (rayon) and serde
/// paths. One build for all: a separate `cargo test -p vfield-geom --all-features` unified features over
/// vfield-geom alone and rebuilt criterion, proptest and clap with other features than the workspace build.
const CI_FEATURES: &str = "vfield-detect/wgpu,vfield-geom/rayon,vfield-geom/serde";

/// The test target, in vfield-core and in vfield-detect, that runs burn-wgpu (its tests' names hold `wgpu`, which
/// the workspace run skips).
const WGPU_TESTS: &str = "backend_wgpu";

fn ci() -> Result<()> {
    let root = root()?;
    let data = sample_data(&root);
    match &data {
        Some(p) => println!("sample data: {}", p.display()),
        None => println!("sample data: not found beside the repository; tests that need it will be skipped"),
    }
    run("format", cargo(&root).args(["fmt", "--all", "--check"]))?;
    run("clippy", cargo(&root).args(["clippy", "--workspace", "--all-targets", "--", "-D", "warnings"]))?;
    // burn-wgpu runs on a Vulkan adapter (Mesa's software lavapipe on a machine without a GPU; `.ci/run` installs
    // it through scripts/install-vulkan.sh): `tests/backend_wgpu.rs` checks the same outputs and gradients as
    // burn-flex, and a train step.
    let icd = vulkan_icd().context(
        "no Vulkan driver found (/usr/share/vulkan/icd.d is empty): run scripts/install-vulkan.sh, which installs \
         Mesa's software Vulkan driver, then rerun",
    )?;
    println!("vulkan driver: {}", icd.display());
    // One build of the workspace tests, with burn-wgpu and vfield-geom's optional features compiled in, so that
    // nothing is compiled a second time with other features (burn alone takes about 10 minutes on a fresh 2-core
    // machine). Every test picks its device by name (`train::device_by_name`), so burn-flex stays the backend of
    // all tests but the wgpu ones.
    let test_cmd = || {
        let mut c = cargo(&root);
        c.args(["test", "--workspace", "--features", CI_FEATURES]);
        if let Some(p) = &data {
            c.env("VFIELD_SAMPLE_DATA", p);
        }
        c
    };
    let mut build = test_cmd();
    build.arg("--no-run");
    run("test build (burn-wgpu and vfield-geom's rayon / serde compiled in)", &mut build)?;
    // The wgpu tests compile their shaders on one core (seconds now, minutes with fusion): they run beside the
    // remaining steps (xtask/src/background.rs), and the workspace run below skips exactly their names. Cargo names
    // their executables in its JSON messages, which a second `--no-run` prints at once for the fresh build (the
    // first kept cargo's progress).
    let mut list = test_cmd();
    list.args(["--no-run", "--message-format=json-render-diagnostics"]).stdout(Stdio::piped());
    let listed = list.output().with_context(|| format!("cannot start {list:?}"))?;
    if !listed.status.success() {
        bail!("`{list:?}` failed ({})", listed.status);
    }
    let target = target_dir(&root);
    let wgpu = background::test_binaries(&String::from_utf8_lossy(&listed.stdout), WGPU_TESTS)?;
    if wgpu.is_empty() {
        bail!(
            "cargo built no `{WGPU_TESTS}` test target (vfield-core's and vfield-detect's): the wgpu tests would not run"
        );
    }
    let mut beside = Vec::new();
    for t in &wgpu {
        let out = Command::new(&t.exe)
            .args(["--list", "--format", "terse"])
            .current_dir(&t.package_dir)
            .output()
            .with_context(|| format!("cannot list the tests of {}", t.exe.display()))?;
        if !out.status.success() {
            bail!("`{} --list` failed ({})", t.exe.display(), out.status);
        }
        let names = background::listed_tests(&String::from_utf8_lossy(&out.stdout));
        if names.is_empty() {
            bail!("{} lists no tests: the wgpu tests would not run", t.exe.display());
        }
        beside.extend(names);
    }
    let jobs = wgpu
        .iter()
        .map(|t| {
            let mut c = Command::new(&t.exe);
            c.current_dir(&t.package_dir).env("CARGO_MANIFEST_DIR", &t.package_dir);
            if let Some(p) = &data {
                c.env("VFIELD_SAMPLE_DATA", p);
            }
            let pkg = t.package_dir.file_name().map_or_else(|| "?".into(), |n| n.to_string_lossy().into_owned());
            let log = target.join("ci-logs").join(format!("{WGPU_TESTS}-{pkg}.log"));
            (format!("{pkg} {WGPU_TESTS} ({})", t.exe.display()), c, log)
        })
        .collect();
    println!("\n==> {WGPU_TESTS} ({} test binaries): started beside the next steps, one after the other", wgpu.len());
    let wgpu = background::Background::start(jobs);
    let mut test = test_cmd();
    test.args(["--", "--exact"]);
    for name in &beside {
        test.args(["--skip", name]);
    }
    run("tests (all but the wgpu ones, which run beside)", &mut test)?;
    // The smoke benchmark against its committed expectations, with the `vfield` binary the test step built (a
    // release build would compile burn a second time).
    let debug_vfield = target.join("debug/vfield").to_string_lossy().into_owned();
    println!("\n==> ci-regress (the smoke benchmark against tests/expected/ci_regress.json)");
    regress::ci_regress(&["--vfield".to_string(), debug_vfield])?;
    python_package(&root)?;
    println!("\n==> {WGPU_TESTS}: waiting for the tests started after the build");
    let mut failed = Vec::new();
    for o in wgpu.finish()? {
        let log = std::fs::read_to_string(&o.log).unwrap_or_else(|e| format!("(cannot read {}: {e})", o.log.display()));
        println!("--- {} ({:.0} s, log {}):\n{log}", o.label, o.wall.as_secs_f64(), o.log.display());
        match o.status {
            Ok(s) if s.success() => {}
            Ok(s) => failed.push(format!("{} ({s})", o.label)),
            Err(e) => failed.push(format!("{} (cannot run: {e})", o.label)),
        }
    }
    if !failed.is_empty() {
        bail!("step `{WGPU_TESTS}` failed: {}", failed.join(", "));
    }
    println!("\nci: all steps passed");
    Ok(())
}

/// The Python package (crates/vfield-py, a cargo workspace of its own): its format and clippy, then the wheel built
/// and its pytest tests run in a venv by scripts/python-package.sh (which skips, saying why, without the package
/// index). Its own target directory under cargo's, so that its pyo3 / numpy features never touch the main build.
fn python_package(root: &Path) -> Result<()> {
    let manifest = root.join("crates/vfield-py/Cargo.toml");
    let manifest = manifest.to_str().context("the repository path is not UTF-8")?;
    let target = target_dir(root).join("vfield-py");
    run("format (vfield-py)", cargo(root).args(["fmt", "--manifest-path", manifest, "--check"]))?;
    run(
        "clippy (vfield-py)",
        cargo(root)
            .args(["clippy", "--manifest-path", manifest, "--all-targets", "--", "-D", "warnings"])
            .env("CARGO_TARGET_DIR", &target),
    )?;
    run("python package (wheel + pytest)", Command::new(root.join("scripts/python-package.sh")).current_dir(root))
}

/// The first Vulkan driver manifest (ICD) on this machine, lavapipe first when several exist.
fn vulkan_icd() -> Option<PathBuf> {
    let mut found: Vec<PathBuf> = ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"]
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    found.sort_by_key(|p| !p.to_string_lossy().contains("lvp"));
    found.into_iter().next()
}

/// The release `vfield` binary, built on demand, run from the repository root.
pub(crate) struct Vfield {
    root: PathBuf,
    bin: PathBuf,
}

impl Vfield {
    /// An existing binary (a CI build's `target/debug/vfield`).
    pub(crate) fn at(root: &Path, bin: PathBuf) -> Self {
        Self { root: root.to_path_buf(), bin }
    }

    pub(crate) fn build(root: &Path) -> Result<Self> {
        Self::build_with(root, None)
    }

    /// With vfield-cli's cargo `features` (`wgpu-fusion` for a run on a GPU).
    pub(crate) fn build_with(root: &Path, features: Option<&str>) -> Result<Self> {
        let mut build = cargo(root);
        build.args(["build", "--release", "-q", "-p", "vfield-cli"]);
        if let Some(f) = features {
            build.args(["--features", f]);
        }
        run("build the vfield binary", &mut build)?;
        let target = target_dir(root);
        Ok(Self { root: root.to_path_buf(), bin: target.join("release/vfield") })
    }

    pub(crate) fn run(&self, step: &str, args: &[&str]) -> Result<()> {
        run(step, Command::new(&self.bin).current_dir(&self.root).args(args))
    }

    /// Runs `vfield ARGS` and returns its stdout.
    pub(crate) fn output(&self, args: &[&str]) -> Result<String> {
        let out = Command::new(&self.bin).current_dir(&self.root).args(args).output()?;
        if !out.status.success() {
            bail!("vfield {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// Predicts the val split of `data` with the run in `run_dir` into `pred`, then evaluates Car with the devkit's
    /// semantics, writing the JSON metrics to `json`.
    fn predict_and_evaluate(&self, data: &Path, run_dir: &Path, pred: &Path, json: &Path, step: &str) -> Result<()> {
        let s = |p: &Path| p.to_string_lossy().into_owned();
        self.run(
            "predict on val",
            &["predict", "--run", &s(run_dir), "--data", &s(data), "--split", "val", "--out", &s(pred)],
        )?;
        let (gt, split) = (data.join("training/label_2"), data.join("ImageSets/val.txt"));
        self.run(
            step,
            &[
                "eval",
                "--gt",
                &s(&gt),
                "--pred",
                &s(pred),
                "--split",
                &s(&split),
                "--classes",
                "Car",
                "--json",
                &s(json),
            ],
        )
    }
}

/// The value of option `name` in `args` (`--name VALUE` or `--name=VALUE`; the last one given).
fn option_value<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    let mut found = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == name {
            found = it.next().map(String::as_str);
        } else if let Some(v) = a.strip_prefix(name).and_then(|rest| rest.strip_prefix('=')) {
            found = Some(v);
        }
    }
    found
}

/// The vfield-cli features a `vfield bench kitti` run with these arguments needs: its backend is `--device`, or
/// else its profile's (`paper`: wgpu). On wgpu burn's kernel fusion and autotune come with it (`wgpu-fusion`).
fn bench_features(extra: &[String]) -> Option<&'static str> {
    let device = option_value(extra, "--device").unwrap_or(match option_value(extra, "--profile") {
        Some("paper") => "wgpu",
        _ => "flex",
    });
    match device {
        "wgpu" => Some("wgpu-fusion"),
        "cpu" => Some("cpu"),
        _ => None,
    }
}

/// `cargo xtask bench-kitti [ARGS]`: `vfield bench kitti ARGS` with the release binary (`report DIR`: `vfield bench
/// report DIR`), the run folder defaulting to `target/bench-kitti/PROFILE`.
fn bench_kitti(extra: &[String]) -> Result<()> {
    let root = root()?;
    let mut args: Vec<String> = vec!["bench".into()];
    let vf = if extra.first().map(String::as_str) == Some("report") {
        args.extend(extra.iter().cloned());
        Vfield::build(&root)?
    } else {
        args.push("kitti".into());
        args.extend(extra.iter().cloned());
        if option_value(extra, "--out").is_none() {
            let profile = option_value(extra, "--profile").unwrap_or("default");
            args.push("--out".into());
            args.push(root.join("target/bench-kitti").join(profile).to_string_lossy().into_owned());
        }
        Vfield::build_with(&root, bench_features(extra))?
    };
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    vf.run("bench-kitti", &refs)
}

/// The options of a task that takes `--out DIR` (default `out`) and `--<name> N` (default `default`, returned as
/// written; the task checks the number).
fn out_and_number(task: &str, extra: &[String], out: PathBuf, name: &str, default: &str) -> Result<(PathBuf, String)> {
    let (mut out, mut value) = (out, default.to_owned());
    let flag = format!("--{name}");
    let mut it = extra.iter();
    while let Some(a) = it.next() {
        if a == "--out" {
            out = PathBuf::from(it.next().context("--out needs a directory")?);
        } else if *a == flag {
            value = it.next().with_context(|| format!("{flag} needs a number"))?.clone();
        } else {
            bail!("unknown {task} option `{a}` (known: --out DIR, {flag} N)");
        }
    }
    Ok((out, value))
}

/// The learning check of vfield-detect: the small profile on 300 simulated training frames, 20 minutes of training
/// at most (the one-cycle schedule shortened to the epochs that fit, `train.fit_time_limit`), then Car AP on all
/// 300 val frames.
fn learning_check(extra: &[String]) -> Result<()> {
    let root = root()?;
    // Fewer epochs: a quick check of the plumbing, not the learning check.
    let no_limit = extra.iter().any(|a| a == "--no-time-limit");
    let extra: Vec<String> = extra.iter().filter(|a| *a != "--no-time-limit").cloned().collect();
    let (out, epochs) = out_and_number("learning-check", &extra, root.join("target/learning-check"), "epochs", "40")?;
    if epochs.parse::<u32>().map_or(true, |e| e == 0) {
        bail!("--epochs needs a positive number, got `{epochs}`");
    }
    let vf = Vfield::build(&root)?;
    let vfield = |step: &str, args: &[&str]| vf.run(step, args);
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let data = out.join("simk600");
    if !data.join("ImageSets/val.txt").is_file() {
        vfield("simulate", &["sim", "kitti", "--frames", "600", "--seed", "7", "--out", &s(&data)])?;
    }
    let config = root.join("crates/vfield-detect/configs/pointpillars_small.toml");
    let mut text = std::fs::read_to_string(&config).with_context(|| format!("reading {}", config.display()))?;
    for (from, to) in [
        ("name = \"small\"", "name = \"small-learning-check\""),
        ("epochs = 40", &*format!("epochs = {epochs}")),
        (
            "val_every = 10",
            if no_limit {
                "val_every = 7\nmax_val_frames = 150"
            } else {
                "val_every = 7\nmax_val_frames = 150\ntime_limit_s = 1200.0"
            },
        ),
    ] {
        if !text.contains(from) {
            bail!("{} no longer contains `{from}`: update the learning check", config.display());
        }
        text = text.replace(from, to);
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let check_config = out.join("pointpillars_small_learning_check.toml");
    std::fs::write(&check_config, text).with_context(|| format!("writing {}", check_config.display()))?;
    let run_dir = out.join("run");
    let pred = out.join("pred");
    vfield(
        "train (resumes if interrupted)",
        &["train", "--config", &s(&check_config), "--data", &s(&data), "--out", &s(&run_dir), "--quiet", "--resume"],
    )?;
    vf.predict_and_evaluate(&data, &run_dir, &pred, &out.join("eval.json"), "evaluate Car on the whole val split")?;
    println!(
        "\nlearning check: metrics per epoch in {}, evaluation in {}",
        s(&run_dir.join("metrics.json")),
        s(&out.join("eval.json"))
    );
    Ok(())
}

/// The end-to-end run on the embedded default: simulate a small KITTI-like dataset, inspect it, train the tiny
/// PointPillars profile on its train split (resumable), predict on val, evaluate with KITTI semantics, learn a small
/// field bank against the detector, attack the val split with it, and show the field deformation. Outputs go to `target/demo/` (or `--out DIR`); `--frames N` sizes the dataset.
fn demo(extra: &[String]) -> Result<()> {
    let root = root()?;
    let (out, frames) = out_and_number("demo", extra, root.join("target/demo"), "frames", "40")?;
    let vf = Vfield::build(&root)?;
    let data = out.join("kitti-synth");
    let run_dir = out.join("run");
    let pred = out.join("pred");
    let vfield = |step: &str, args: &[&str]| vf.run(step, args);
    let s = |p: &Path| p.to_string_lossy().into_owned();
    if !data.join("ImageSets/val.txt").is_file() {
        vfield("simulate", &["sim", "kitti", "--frames", &frames, "--seed", "0", "--out", &s(&data)])?;
    }
    vfield("inspect", &["inspect", &s(&data)])?;
    // The tiny profile (it trains on the simulator's train split and validates on its val split).
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    vfield(
        "train (resumes if interrupted)",
        &["train", "--config", "tiny", "--data", &s(&data), "--out", &s(&run_dir), "--resume"],
    )?;
    vf.predict_and_evaluate(&data, &run_dir, &pred, &out.join("metrics.json"), "evaluate (KITTI semantics, Car)")?;
    // 3D-VField on the tiny detector: a small bank (12 groups x 2 variants, 2 epochs; the paper's 6 variants and a
    // trained detector are the benchmark's), its contents, and the attack it makes on the val split. The tiny
    // detector scores low after a few epochs, so the demo counts proposals from 0.02 (the paper: 0.1).
    let learn_config = out.join("learn_demo.toml");
    let learn_text = "name = \"demo\"\n[learn]\nvariants = 2\nepochs = 2\nmin_score = 0.02\n";
    std::fs::write(&learn_config, learn_text).with_context(|| format!("writing {}", learn_config.display()))?;
    let bank = out.join("bank.safetensors");
    vfield(
        "learn a field bank (resumes if interrupted)",
        &["learn", "--run", &s(&run_dir), "--data", &s(&data), "--out", &s(&bank), "--config", &s(&learn_config)],
    )?;
    vfield("inspect the bank", &["bank", "inspect", &s(&bank)])?;
    vfield(
        "attack the val split with the bank",
        &[
            "attack",
            "--run",
            &s(&run_dir),
            "--bank",
            &s(&bank),
            "--data",
            &s(&data),
            "--out",
            &s(&out.join("attacked")),
        ],
    )?;
    vfield("deformation demo", &["demo"])?;
    println!("\ndemo: outputs in {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_root_follows_the_run_time_manifest_directory() {
        let elsewhere = root_of(Some(PathBuf::from("/elsewhere/clone/xtask"))).unwrap();
        assert_eq!(elsewhere, PathBuf::from("/elsewhere/clone"));
        let built = root_of(None).unwrap();
        assert_eq!(built, Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap());
    }

    #[test]
    fn a_bench_on_the_gpu_backend_builds_vfield_with_kernel_fusion() {
        let args = |a: &[&str]| a.iter().map(|s| (*s).to_string()).collect::<Vec<_>>();
        assert_eq!(bench_features(&args(&[])), None);
        assert_eq!(bench_features(&args(&["--seeds", "3", "--profile", "smoke"])), None);
        assert_eq!(bench_features(&args(&["--profile", "paper"])), Some("wgpu-fusion"));
        assert_eq!(bench_features(&args(&["--profile=paper", "--jobs", "2"])), Some("wgpu-fusion"));
        assert_eq!(bench_features(&args(&["--profile", "paper", "--device", "flex"])), None);
        assert_eq!(bench_features(&args(&["--device=wgpu"])), Some("wgpu-fusion"));
        assert_eq!(bench_features(&args(&["--profile", "smoke", "--device", "cpu"])), Some("cpu"));
        assert_eq!(option_value(&args(&["--out", "a", "--out=b"]), "--out"), Some("b"));
        assert_eq!(option_value(&args(&["--outer", "a"]), "--out"), None);
        assert_eq!(option_value(&args(&["--out"]), "--out"), None);
    }
}
