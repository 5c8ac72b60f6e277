//! `fusionseg demo`.

use crate::error::{Error, Result};

/// Arguments of `fusionseg demo`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `fusionseg demo`.
pub fn run(_args: Args) -> Result<()> {
    Err(Error::Invalid("`demo` is not built yet".into()))
}
