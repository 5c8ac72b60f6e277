//! `fusionseg merge`: one COCO results file and image list from the folders of a sharded
//! `fusionseg detect` (see [`fusionseg::detect::merge`] and docs/scale-out.md).

use fusionseg::detect::merge::merge;
use fusionseg::error::Result;
use std::path::PathBuf;

/// Arguments of `fusionseg merge`.
#[derive(clap::Args)]
pub struct Args {
    /// The output folders of `detect --shard i/n`, one per shard, in any order.
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Folder for the merged `detections.json` and `images.json`.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `fusionseg merge`.
pub fn run(a: Args) -> Result<()> {
    let m = merge(&a.shards, &a.out)?;
    println!(
        "merged {} shard(s): {} images, {} detections → {}",
        m.shards,
        m.images,
        m.detections,
        a.out.join("detections.json").display()
    );
    Ok(())
}
