//! `fusionseg bench`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg bench`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg bench`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`bench` is not built yet".into()))
}
