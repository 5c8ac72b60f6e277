//! `fusionseg infer`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg infer`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg infer`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`infer` is not built yet".into()))
}
