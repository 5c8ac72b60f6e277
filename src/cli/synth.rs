//! `fusionseg synth`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg synth`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg synth`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`synth` is not built yet".into()))
}
