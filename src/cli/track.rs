//! `fusionseg track`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg track`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg track`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`track` is not built yet".into()))
}
