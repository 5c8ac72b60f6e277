//! `fusionseg eval`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg eval`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg eval`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`eval` is not built yet".into()))
}
