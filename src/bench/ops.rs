//! `fusionseg bench ops`.

use super::Row;
use crate::error::{Error, Result};

/// Options shared by the benchmark families.
pub use crate::cli::BenchOptions as Options;

/// Runs the `ops` benchmarks and returns their rows.
pub fn run(_opts: &Options) -> Result<Vec<Row>> {
    Err(Error::Invalid("`bench ops` is not built yet".into()))
}
