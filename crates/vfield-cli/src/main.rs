//! `vfield`: the command-line front of the toolkit. Each subcommand lives in its own module under `cmd/`
//! and only parses arguments and calls the library crates; no logic of its own.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

// mimalloc keeps freed tensor buffers for reuse; glibc hands large blocks back to the OS, and every big tensor of
// a train step then page-faults fresh memory (docs/BENCHMARKS.md, vfield-detect).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `mi_option_purge_delay` (15 in its v2 and v3 headers; libmimalloc-sys has no constant for it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc never to purge freed memory (hand its pages back to the OS), unless the user set
/// `MIMALLOC_PURGE_DELAY` themselves. With the default delay (1 s in mimalloc v3) training still frees and
/// re-faults large tensors, and the kernel's page zeroing took 8 % of an epoch; without purging an epoch of the
/// learning check is about 14 % shorter at the same peak memory (docs/BENCHMARKS.md).
#[allow(unsafe_code)]
fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return;
    }
    // SAFETY: mi_option_set only stores the value; it is not thread safe, and this runs first in main, before
    // any other thread exists.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
}

/// `vfield inspect DIR | head` closes the pipe early, and Rust's `println!` then panics with "failed printing to
/// stdout: Broken pipe". A command-line tool stops quietly there, as `cat` does: exit status 141 (128 + SIGPIPE),
/// no message. Every other panic goes to the default hook.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let msg =
            payload.downcast_ref::<String>().map(String::as_str).or_else(|| payload.downcast_ref::<&str>().copied());
        if msg.is_some_and(|m| m.starts_with("failed printing to stdout") && m.contains("Broken pipe")) {
            std::process::exit(141);
        }
        default(info);
    }));
}

mod cmd;

#[derive(Debug, Parser)]
#[command(name = "vfield", version, about = "3D-VField toolkit: robust LiDAR detection via adversarial vector fields")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Detect a dataset's layout (KITTI, CrashD, Waymo KITTI-format), load every frame, report contents and problems.
    Inspect(cmd::inspect::Args),
    /// Deform a demo object with a random ray-constrained field and print what moved.
    Demo(cmd::demo::Args),
    /// Evaluate KITTI-format predictions: AP R40 / R11 (2D, BEV, 3D, AOS), TP/FP/FN, ASR, group breakdown.
    Eval(Box<cmd::eval::Args>),
    /// Render a synthetic KITTI-like (`kitti`) or CrashD-like (`crashd`) dataset with the LiDAR simulator.
    Sim(cmd::sim::Args),
    /// Train the PointPillars detector of a TOML config on a KITTI-format directory (checkpoints, resume, AP).
    Train(cmd::train::Args),
    /// Run a trained detector over a dataset directory and write KITTI result files.
    Predict(cmd::predict::Args),
    /// Learn the G x N adversarial vector fields of a bank against a trained detector (resumable, shardable).
    Learn(Box<cmd::learn::Args>),
    /// Inspect a field bank, or merge the shards of a sharded `vfield learn`.
    Bank(cmd::bank::Args),
    /// Attack a split (a bank's fields, or a baseline of Table 1) and write the detector's predictions on it (for
    /// `vfield eval --asr-pred`).
    Attack(Box<cmd::attack::Args>),
    /// Dataset statistics: `sizes`, the mean box sizes of two datasets and the SN delta.
    Stats(cmd::stats::Args),
    /// Write an augmented copy of a KITTI split: the originals linked, N copies of every frame deformed by a field
    /// bank, new split files and a manifest (resumable; docs/AUGMENT.md).
    Augment(cmd::augment::Args),
    /// Figures: an object before and after a field coloured by displacement (`field`), a frame from above with
    /// ground truth and predictions (`bev`); PNG, and PLY for 3D viewers.
    Render(Box<cmd::render::Args>),
    /// Benchmarks: `kitti`, the paper's Table 1 as a resumable, shardable job graph (`cargo xtask bench-kitti`), and
    /// `report DIR`, its report from the jobs a run folder holds
    Bench(cmd::bench::Args),
    /// Convert a dataset: `crashd`, native CrashD to the KITTI layout with class-folder split files (for `vfield eval
    /// --crashd-splits` and `vfield bench kitti --crashd`)
    Convert(cmd::convert::Args),
}

fn main() -> ExitCode {
    keep_freed_memory();
    quiet_on_broken_pipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Inspect(a) => cmd::inspect::run(&a),
        Command::Demo(a) => cmd::demo::run(&a),
        Command::Eval(a) => cmd::eval::run(&a),
        Command::Sim(a) => cmd::sim::run(&a),
        Command::Train(a) => cmd::train::run(&a),
        Command::Predict(a) => cmd::predict::run(&a),
        Command::Learn(a) => cmd::learn::run(&a),
        Command::Bank(a) => cmd::bank::run(&a),
        Command::Attack(a) => cmd::attack::run(&a),
        Command::Stats(a) => cmd::stats::run(&a),
        Command::Augment(a) => cmd::augment::run(&a),
        Command::Render(a) => cmd::render::run(&a),
        Command::Bench(a) => cmd::bench::run(&a),
        Command::Convert(a) => cmd::convert::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprint!("{}", report(&e));
            ExitCode::FAILURE
        }
    }
}

/// An error as the user reads it: the cause on the top line (once: a message that an outer one already quotes
/// is not repeated, and an OS error that names no file is joined to the step that names it), then what was being
/// done, innermost first, then a hint where the fix is known.
fn report(e: &anyhow::Error) -> String {
    let mut chain: Vec<String> = e.chain().map(ToString::to_string).collect();
    let mut i = chain.len();
    while i > 1 {
        i -= 1;
        if chain[i - 1].contains(chain[i].as_str()) {
            chain.remove(i);
        }
    }
    let mut top = chain.pop().unwrap_or_default();
    let bare_os_error = e.chain().last().is_some_and(|c| c.downcast_ref::<std::io::Error>().is_some());
    if bare_os_error && let Some(step) = chain.pop() {
        top = format!("{step}: {top}");
    }
    let mut out = format!("error: {top}\n");
    for step in chain.iter().rev() {
        out.push_str(&format!("  while {step}\n"));
    }
    if let Some(h) = hint(e) {
        out.push_str(&format!("hint: {h}\n"));
    }
    out
}

/// The fix for the errors whose fix is known.
fn hint(e: &anyhow::Error) -> Option<&'static str> {
    use vfield_detect::run::train::TrainError;
    e.chain().find_map(|c| match c.downcast_ref::<TrainError>()? {
        TrainError::Exists { .. } => Some(
            "pass --resume to continue that run (a finished one with a larger --epochs is extended), or give a new \
             --out",
        ),
        TrainError::NoData => Some(
            "check that --data holds frames of the split the config trains on (data.train_split): `vfield inspect \
             DIR` lists what it finds",
        ),
        _ => None,
    })
}
#[cfg(test)]
mod tests {
    /// The option number is mimalloc's purge delay: it reads v3's default of 1000 ms, and -1 after the call.
    #[test]
    #[allow(unsafe_code)]
    fn freed_memory_is_kept() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
            println!("skipped: MIMALLOC_PURGE_DELAY is set, so vfield leaves the option to the user");
            return;
        }
        // SAFETY: reads and stores one option value; nothing else in this test binary touches mimalloc's options.
        let get = || unsafe { libmimalloc_sys::mi_option_get(super::MI_OPTION_PURGE_DELAY) };
        assert_eq!(get(), 1000, "not mimalloc's purge delay (whose default is 1000 ms in mimalloc v3)");
        super::keep_freed_memory();
        assert_eq!(get(), -1);
    }

    #[test]
    fn the_top_line_states_the_cause_once() {
        use anyhow::Context as _;
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory (os error 2)");
        let e = Err::<(), _>(io).context("reading /x/config.toml").context("training").unwrap_err();
        assert_eq!(
            super::report(&e),
            "error: reading /x/config.toml: No such file or directory (os error 2)\n  while training\n"
        );
        // A wrapper that quotes its cause does not repeat it.
        let inner = anyhow::anyhow!("/d/ImageSets/train.txt:3: duplicate id 000007");
        let e = inner.context("opening /d: /d/ImageSets/train.txt:3: duplicate id 000007").context("training");
        assert_eq!(
            super::report(&e),
            "error: opening /d: /d/ImageSets/train.txt:3: duplicate id 000007\n  while training\n"
        );
        let e = anyhow::Error::from(vfield_detect::run::train::TrainError::NoData).context("training into r");
        let text = super::report(&e);
        assert!(text.starts_with("error: no training frames\n  while training into r\nhint: "), "{text}");
    }
}
