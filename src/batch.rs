//! Batch processing over many independent items (frames, image pairs) for the `track` and
//! `detect` commands: job-array sharding (`--shard i/n`), resume (items whose outputs already
//! exist are skipped), a progress bar, and bad items reported and skipped with a summary at the
//! end instead of aborting the run.

use crate::error::{Error, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// One slice of a dataset split across `count` machines: this is slice `index` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The whole dataset.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether item number `i` (in a stable order) belongs to this shard (round-robin).
    pub fn contains(&self, i: usize) -> bool {
        i % self.count == self.index
    }
}

impl FromStr for Shard {
    type Err = Error;
    /// Parses `i/n` with `0 ≤ i < n`.
    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::Invalid(format!("--shard '{s}': expected i/n with 0 <= i < n"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// An item to process: a stable name (for messages) and the output files that mark it done.
#[derive(Clone, Debug)]
pub struct Item<T> {
    pub name: String,
    pub outputs: Vec<PathBuf>,
    pub payload: T,
}

/// Why an item was not finished: a bad item is reported and skipped; anything else (an output
/// that cannot be written: a full disk) stops the run, since every later item would fail too.
#[derive(Debug)]
pub enum ItemError {
    /// The item is bad: reported in the summary, the run goes on.
    Skip(Error),
    /// The run cannot go on: reported in the summary, no further item is tried.
    Abort(Error),
}

impl From<Error> for ItemError {
    fn from(e: Error) -> Self {
        ItemError::Skip(e)
    }
}

/// What happened to the items of one run.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Summary {
    /// Items processed in this run.
    pub done: usize,
    /// Items skipped because all their outputs already existed (resume).
    pub skipped_existing: usize,
    /// Items belonging to other shards.
    pub other_shards: usize,
    /// Items that failed: `(name, error message)`.
    pub failed: Vec<(String, String)>,
    /// The error that stopped the run early, if one did: `(item name, error message)`.
    pub aborted: Option<(String, String)>,
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} processed, {} already done (skipped), {} failed",
            self.done,
            self.skipped_existing,
            self.failed.len()
        )?;
        if self.other_shards > 0 {
            write!(f, ", {} left to other shards", self.other_shards)?;
        }
        for (name, err) in &self.failed {
            write!(f, "\n  {name}: {err}")?;
        }
        if let Some((name, err)) = &self.aborted {
            write!(f, "\n  stopped at {name}: {err}")?;
        }
        Ok(())
    }
}

/// Runs `process` on every item of `shard` whose outputs do not all exist yet. Errors from
/// `process` are collected in the summary, not propagated; an [`ItemError::Abort`] stops the
/// run. `process` must write its outputs atomically so an interrupted run never leaves a file
/// that looks finished.
pub fn run<T>(
    items: Vec<Item<T>>,
    shard: Shard,
    label: &str,
    show_progress: bool,
    mut process: impl FnMut(&Item<T>) -> std::result::Result<(), ItemError>,
) -> Summary {
    let mut summary = Summary::default();
    let mine: Vec<Item<T>> = items
        .into_iter()
        .enumerate()
        .filter_map(|(i, item)| {
            if shard.contains(i) {
                Some(item)
            } else {
                summary.other_shards += 1;
                None
            }
        })
        .collect();
    let bar = if show_progress {
        ProgressBar::new(mine.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    for item in &mine {
        if !item.outputs.is_empty() && item.outputs.iter().all(|p| p.exists()) {
            summary.skipped_existing += 1;
        } else {
            bar.set_message(item.name.clone());
            match process(item) {
                Ok(()) => summary.done += 1,
                Err(ItemError::Skip(e)) => summary.failed.push((item.name.clone(), e.to_string())),
                Err(ItemError::Abort(e)) => {
                    summary.aborted = Some((item.name.clone(), e.to_string()));
                    break;
                }
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    summary
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_parsing_and_membership() {
        let s: Shard = "1/3".parse().unwrap();
        assert!(s.contains(1) && s.contains(4) && !s.contains(0));
        assert!("3/3".parse::<Shard>().is_err());
        assert!("1/0".parse::<Shard>().is_err());
        assert!("x".parse::<Shard>().is_err());
    }

    #[test]
    fn failures_are_collected_and_existing_outputs_skipped() {
        let dir = std::env::temp_dir().join(format!("fusionseg-batch-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let done = dir.join("a.out");
        std::fs::write(&done, b"x").unwrap();
        let items: Vec<Item<u32>> = ["a", "b", "c"]
            .iter()
            .enumerate()
            .map(|(i, n)| Item {
                name: n.to_string(),
                outputs: vec![dir.join(format!("{n}.out"))],
                payload: i as u32,
            })
            .collect();
        let mut seen = vec![];
        let summary = run(items, Shard::ALL, "test", false, |item| {
            seen.push(item.payload);
            if item.name == "c" {
                Err(Error::Invalid("corrupt".into()).into())
            } else {
                Ok(())
            }
        });
        assert_eq!(seen, vec![1, 2]);
        assert_eq!(summary.done, 1);
        assert_eq!(summary.skipped_existing, 1);
        assert_eq!(
            summary.failed,
            vec![("c".to_string(), "invalid input: corrupt".to_string())]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
