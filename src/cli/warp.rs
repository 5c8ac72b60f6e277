//! `fusionseg warp`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg warp`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg warp`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`warp` is not built yet".into()))
}
