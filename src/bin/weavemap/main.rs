//! The `weavemap` command line: one subcommand per pipeline stage.

mod cell;
mod config;
mod convergence;
mod export;
mod info;
mod input;
mod lattice;
mod paraview_script;
mod register;
mod report;
mod run;
mod segment;
mod stage_record;
mod synth;
mod transport;
mod validate;

use anyhow::Result;
use clap::{CommandFactory, Parser, Subcommand};

/// weavemap turns an X-ray CT volume of a 3D woven composite into its yarn architecture:
/// the weave's lattice, an ideal periodic volume, the unit cell's yarns, a finite-element
/// registration onto the real volume, and yarn geometry for FE preprocessors and ParaView.
#[derive(Debug, Parser)]
#[command(name = "weavemap", version, about, long_about = None)]
struct Cli {
    /// More log output (-v: info, -vv: debug).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// No progress bars.
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the whole pipeline (lattice, cell, registration, segmentation, transport, export) on a
    /// volume, or on the embedded synthetic default; unchanged stages are reused.
    Run(run::Args),
    /// Print the default configuration of `run` (every option of every stage) or check a file.
    Config(config::Args),
    /// Print a volume's shape, dtype, voxel size and grey-level statistics.
    Info(info::Args),
    /// Generate a synthetic woven pseudo-CT volume with its ground truth.
    Synth(synth::Args),
    /// Find the weave's lattice vectors from the 3D autocorrelation.
    Lattice(lattice::Args),
    /// Extract the unit cell and build the ideal periodic volume.
    Cell(cell::Args),
    /// Segment the unit cell's warp and weft yarns.
    Segment(segment::Args),
    /// Register a reference volume onto a real one by finite-element DVC.
    Register(register::Args),
    /// Carry the cell's yarns into the real volume with the registered displacement: whole
    /// yarns, labels, overlaps.
    Transport(transport::Args),
    /// Write the transported yarns for FE preprocessors and viewers (CSV, VTK, STL, OBJ, glTF,
    /// Abaqus, TexGen, labels).
    Export(export::Args),
    /// Measure the registration's accuracy on a scan: warp it by a known displacement, register
    /// it onto the warped copy, compare.
    Validate(validate::Args),
    /// Mesh convergence study: the same registration and transport on several element sizes,
    /// each compared with the finest mesh.
    Convergence(convergence::Args),
    /// Write DIR/report.html: every figure and number of a finished `weavemap run --out DIR`.
    Report(report::Args),
}

/// The one-line description of a subcommand, as `weavemap --help` gives it.
pub(crate) fn stage_about(name: &str) -> String {
    Cli::command().find_subcommand(name).and_then(|c| c.get_about().map(|a| a.to_string())).unwrap_or_default()
}

/// A reader that closes the pipe early (`weavemap info v.tif | head -1`) ends the program quietly
/// with the status of a broken pipe, as command-line tools do, instead of a panic of `println!`.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let msg = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

fn main() {
    quiet_on_broken_pipe();
    let cli = Cli::parse();
    init_logging(cli.verbose);
    weavemap::progress::set_quiet(cli.quiet);
    if let Some(n) = cli.threads {
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n).build_global() {
            eprintln!("error: cannot start {n} worker threads: {e}");
            std::process::exit(2);
        }
    }
    let result: Result<()> = match cli.command {
        Command::Run(a) => run::run(a),
        Command::Config(a) => config::run(a),
        Command::Info(a) => info::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Lattice(a) => lattice::run(a),
        Command::Cell(a) => cell::run(a),
        Command::Segment(a) => segment::run(a),
        Command::Register(a) => register::run(a),
        Command::Transport(a) => transport::run(a),
        Command::Export(a) => export::run(a),
        Command::Validate(a) => validate::run(a),
        Command::Convergence(a) => convergence::run(a),
        Command::Report(a) => report::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => log::LevelFilter::Warn,
        1 => log::LevelFilter::Info,
        _ => log::LevelFilter::Debug,
    };
    env_logger::Builder::new().filter_level(level).format_timestamp(None).format_target(false).init();
}
