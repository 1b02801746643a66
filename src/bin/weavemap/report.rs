//! `weavemap report DIR`: `DIR/report.html` for a finished `weavemap run --out DIR`, one
//! self-contained page with every stage's figures and numbers (see
//! `weavemap::report::run_report`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The output folder of `weavemap run` (with its stage sub-folders).
    pub dir: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let t0 = std::time::Instant::now();
    let path = weavemap::report::run_report::write_run_report(&args.dir)
        .with_context(|| format!("cannot write the report of {}", args.dir.display()))?;
    eprintln!("report      {} ({:.1} s)", path.display(), t0.elapsed().as_secs_f64());
    Ok(())
}
