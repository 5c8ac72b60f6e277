//! `fusionseg boxes`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg boxes`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg boxes`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`boxes` is not built yet".into()))
}
