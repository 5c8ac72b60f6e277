//! `fusionseg info`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg info`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg info`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`info` is not built yet".into()))
}
