//! `fusionseg calibrate`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg calibrate`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg calibrate`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`calibrate` is not built yet".into()))
}
