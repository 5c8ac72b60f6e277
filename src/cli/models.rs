//! `fusionseg models`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg models`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg models`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`models` is not built yet".into()))
}
