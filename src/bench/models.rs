//! `fusionseg bench models`.

use super::Row;
use crate::error::{Error, Result};

/// Options shared by the benchmark families.
pub use crate::cli::BenchOptions as Options;

/// Runs the `models` benchmarks and returns their rows.
pub fn run(_opts: &Options) -> Result<Vec<Row>> {
    Err(Error::Invalid("`bench models` is not built yet".into()))
}
