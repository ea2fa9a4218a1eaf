//! `vfield`: the command-line front of the toolkit. Each subcommand lives in its own module under `cmd/`
//! and only parses arguments and calls the library crates; no logic of its own.

use anyhow::Result;
use clap::{Parser, Subcommand};

// mimalloc keeps freed tensor buffers for reuse; glibc hands large blocks back to the OS, and every big tensor of
// a train step then page-faults fresh memory (docs/BENCHMARKS.md, vfield-detect).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
    /// Run a trained detector over a KITTI-format directory and write KITTI result files.
    Predict(cmd::predict::Args),
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Inspect(a) => cmd::inspect::run(&a),
        Command::Demo(a) => cmd::demo::run(&a),
        Command::Eval(a) => cmd::eval::run(&a),
        Command::Sim(a) => cmd::sim::run(&a),
        Command::Train(a) => cmd::train::run(&a),
        Command::Predict(a) => cmd::predict::run(&a),
    }
}
