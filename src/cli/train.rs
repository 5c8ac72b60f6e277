//! `fusionseg train`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg train`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg train`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`train` is not built yet".into()))
}
