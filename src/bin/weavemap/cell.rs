//! `weavemap cell`. (Being written.)

use anyhow::Result;
use clap::Args as ClapArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`weavemap cell` is not available yet")
}
