//! `fusionseg align`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg align`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg align`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`align` is not built yet".into()))
}
