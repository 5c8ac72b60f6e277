//! `fusionseg detect`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg detect`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg detect`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`detect` is not built yet".into()))
}
