//! `fusionseg calibrate pnp`: ᶜT_E from 3-D/2-D correspondences (seed 000 §IV).

use clap::Subcommand;
use fusionseg::error::{Error, Result};
use fusionseg::geometry::pnp::PnpFile;
use fusionseg::geometry::solve_pnp;
use std::path::PathBuf;

/// Arguments of `fusionseg calibrate`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Subcommand)]
enum Which {
    /// PnP: the endoscope tracker's pose in the camera frame (ᶜT_E).
    Pnp(PnpArgs),
}

/// Arguments of `fusionseg calibrate pnp`.
#[derive(clap::Args)]
struct PnpArgs {
    /// Correspondence JSON (`{"camera": {...} | "camera_file": "...", "points": [{"object":
    /// [x,y,z], "pixel": [u,v]}, ...]}`), see docs/tracking.md.
    #[arg(long)]
    points: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Also write the camera JSON with `camera_from_endoscope` set to the solution.
    #[arg(long)]
    write_camera: Option<PathBuf>,
}

/// Runs `fusionseg calibrate`.
pub fn run(args: Args) -> Result<()> {
    let Which::Pnp(a) = args.which;
    let (mut cam, pts) = PnpFile::load(&a.points)?;
    let res = solve_pnp(&cam, &pts)
        .map_err(|e| Error::Invalid(format!("{}: {e}", a.points.display())))?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&res).map_err(|e| Error::Invalid(e.to_string()))?
        );
    } else {
        println!(
            "PnP ({} points, {} init, {} LM iterations)",
            pts.len(),
            res.method,
            res.iterations
        );
        println!("camera_from_endoscope (ᶜT_E):");
        for row in res.camera_from_object.to_rows() {
            println!(
                "  [{:>12.6}, {:>12.6}, {:>12.6}, {:>12.4}]",
                row[0], row[1], row[2], row[3]
            );
        }
        println!(
            "reprojection error: rms {:.4} px, max {:.4} px",
            res.rms_px, res.max_px
        );
        for (i, e) in res.errors_px.iter().enumerate() {
            println!("  point {i}: {e:.4} px");
        }
    }
    if let Some(p) = &a.write_camera {
        cam.camera_from_endoscope = Some(res.camera_from_object.into());
        cam.save(p)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}
