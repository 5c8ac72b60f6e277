//! `fusionseg weights`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg weights`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg weights`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`weights` is not built yet".into()))
}
