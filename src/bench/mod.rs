//! Benchmarks printing tables of medians (never timed assertions).
