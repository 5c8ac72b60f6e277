//! Trip accumulation (seed 001 §3.4.2 end, §3.6): correspondences are collected over the pairs
//! of one trip until at least N (default 3500) are spread over the image, `H_F` is estimated
//! once from all of them, and `H^F = H_F·H_R→T` (eq. (3.10)) aligns every frame of the trip —
//! including frames that have no usable features of their own.
//!
//! Two correspondence sources feed it: feature matches that pass the pair's RANSAC (§3.4.2),
//! and patch correlations of gradient orientation ([`crate::align::patches`]), which also work
//! across modalities where descriptors do not. Patch correspondences carry a direction weight
//! (a patch of horizon fixes only the vertical), so `H_F` is fitted by the robust,
//! direction-weighted least squares of [`fit_constraints`], started from the RANSAC estimate of
//! the feature points where there are enough.

use crate::align::constraint_fit::{fit_constraints, Constraint};
use crate::align::homography::{Decomposition, Homography};
use crate::align::matcher::{FeatureMatcher, OrbMatcher};
use crate::align::motion_model::Point;
use crate::align::pair::{prepare_pair, AlignOptions};
use crate::align::patch_stack::SurfaceStack;
use crate::align::ransac::{ransac, RansacOptions};
use crate::align::raster::Raster;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Options of a [`TripAligner`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TripOptions {
    /// Correspondences to collect before estimating (default 3500, §3.6).
    pub min_correspondences: usize,
    /// The image is divided into `grid × grid` cells to measure the spread (default 4).
    pub grid: usize,
    /// Fraction of cells that must hold correspondences (default 0.75).
    pub min_coverage: f64,
    /// Fewest per-pair RANSAC inliers for a pair's correspondences to be collected (default 12);
    /// the same bound applies to a pair's inlier patches.
    pub min_pair_inliers: usize,
    /// Collect feature matches (default true).
    pub use_features: bool,
    /// Stack patch correlation surfaces over the trip ([`crate::align::patch_stack::SurfaceStack`];
    /// default true).
    pub use_patches: bool,
    /// With patch correspondences, reject a trip estimate whose predicted mean corner standard
    /// error exceeds this, thermal pixels (default 1): parameters that the collected
    /// constraints leave undetermined must not move the pre-alignment.
    pub max_corner_sigma_px: f64,
    /// Model of the fit when patch correspondences are used (default similarity: the residual
    /// after pre-alignment is a scale, rotation and translation, eq. (3.9) — with line-like patch
    /// correspondences a general affine map would leave the first row undetermined where only
    /// horizontal structure (horizon, waves) is seen).
    pub patch_model: crate::align::motion_model::Model,
    /// With patch correspondences, how many times the kept frames are stacked again around
    /// the current estimate and refitted (default 2; [`SurfaceStack::constraints_at`]).
    pub refine_passes: usize,
}

impl Default for TripOptions {
    fn default() -> Self {
        TripOptions {
            min_correspondences: 3500,
            grid: 4,
            min_coverage: 0.75,
            min_pair_inliers: 12,
            use_features: true,
            use_patches: true,
            max_corner_sigma_px: 1.0,
            patch_model: crate::align::motion_model::Model::Similarity,
            refine_passes: 2,
        }
    }
}

/// What one pair contributed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameReport {
    /// Tentative matches.
    pub matches: usize,
    /// Per-pair RANSAC inliers collected (0 when the pair was too weak).
    pub collected: usize,
    /// Patch correlation surfaces the pair added to the trip's stack
    /// ([`crate::align::patch_stack::SurfaceStack`]).
    pub patches: usize,
}

/// The trip's alignment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TripAlignment {
    /// `H_R→T` from the calibration (identity without one).
    pub prealign: Homography,
    /// `H_F` estimated from the accumulated correspondences (identity when rejected).
    pub fine: Homography,
    /// `H^F = H_F·H_R→T`, eq. (3.10): RGB → thermal pixels for every frame of the trip.
    pub full: Homography,
    /// Decomposition of the estimated `H_F` (eq. (3.9)), before gating.
    pub decomposition: Decomposition,
    /// Correspondences of the final fit (feature points and patches; with refinement passes,
    /// those of the last pass).
    pub correspondences: usize,
    /// Of which patch correspondences.
    pub patch_correspondences: usize,
    /// Predicted standard error of the mapped corners from the final fit, thermal pixels
    /// (infinite, `null` in JSON, without patch correspondences or without a fit).
    pub corner_sigma_px: f64,
    /// Of which inliers of the final fit.
    pub inliers: usize,
    /// Fraction of grid cells holding correspondences.
    pub coverage: f64,
    /// Pairs added / pairs that contributed.
    pub frames_added: usize,
    /// Pairs whose correspondences were collected.
    pub frames_contributing: usize,
    /// Whether the estimate passed the gates and was used.
    pub accepted: bool,
    /// Why not, if rejected.
    pub reason: Option<String>,
}

/// Accumulates correspondences over a trip; see the module doc.
pub struct TripAligner {
    align: AlignOptions,
    trip: TripOptions,
    cons: Vec<Constraint>,
    stack: SurfaceStack,
    size: Option<(usize, usize)>,
    prealign: Homography,
    frames_added: usize,
    frames_contributing: usize,
}

impl TripAligner {
    /// A new, empty accumulator. `align` gives calibration, preprocessing, features, the model
    /// (affine by default, as §3.6), the RANSAC threshold and the gates.
    pub fn new(align: AlignOptions, trip: TripOptions) -> Self {
        TripAligner {
            align,
            trip,
            cons: Vec::new(),
            stack: SurfaceStack::new(),
            size: None,
            prealign: Homography::identity(),
            frames_added: 0,
            frames_contributing: 0,
        }
    }

    /// Matches one pair and collects its per-pair RANSAC inliers and inlier patch
    /// correspondences (pre-aligned RGB → thermal).
    pub fn add_pair(&mut self, rgb: &Raster, thermal: &Raster) -> Result<FrameReport> {
        self.add_pair_with(rgb, thermal, &mut OrbMatcher)
    }

    /// [`TripAligner::add_pair`] with the feature correspondences from `matcher`.
    pub fn add_pair_with(
        &mut self,
        rgb: &Raster,
        thermal: &Raster,
        matcher: &mut dyn FeatureMatcher,
    ) -> Result<FrameReport> {
        if let Some((w, h)) = self.size {
            if (thermal.width, thermal.height) != (w, h) {
                return Err(Error::Shape(format!(
                    "trip: thermal frame is {}x{} but earlier frames were {w}x{h}",
                    thermal.width, thermal.height
                )));
            }
        }
        let p = prepare_pair(rgb, thermal, &self.align)?;
        self.size = Some((thermal.width, thermal.height));
        self.prealign = p.prealign;
        self.frames_added += 1;
        let m = if self.trip.use_features {
            // a pair too small or flat for descriptors still gives patches
            matcher.matches(&p, &self.align).unwrap_or_default()
        } else {
            Vec::new()
        };
        let (src, dst): (Vec<Point>, Vec<Point>) = m.iter().copied().unzip();
        let ro = RansacOptions {
            model: self.align.model,
            seed: self
                .align
                .ransac
                .seed
                .wrapping_add(self.frames_added as u64),
            ..self.align.ransac
        };
        let collected = match ransac(&src, &dst, &ro) {
            Ok(r) if r.n_inliers >= self.trip.min_pair_inliers => {
                for (i, _) in r.inliers.iter().enumerate().filter(|(_, &b)| b) {
                    self.cons.push(Constraint::point(src[i], dst[i]));
                }
                r.n_inliers
            }
            _ => 0,
        };
        let patches = if self.trip.use_patches {
            self.stack
                .add(&p.thermal_gray, &p.rgb_gray, &p.valid, &self.align.patches)?
        } else {
            0
        };
        if collected > 0 || patches > 0 {
            self.frames_contributing += 1;
        }
        Ok(FrameReport {
            matches: m.len(),
            collected,
            patches,
        })
    }

    /// Correspondences collected so far.
    pub fn len(&self) -> usize {
        self.cons.len() + self.stack.observations()
    }

    /// Whether nothing has been collected.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The correspondences an estimate would use now: the collected feature points (`Ω = I`)
    /// and one direction-weighted correspondence per place of the stacked patch surfaces.
    pub fn constraints(&self) -> Vec<Constraint> {
        let mut all = self.cons.clone();
        all.extend(self.stack.constraints(&self.align.patches));
        all
    }

    /// The correspondences of a refinement pass around `fine` (pre-aligned RGB → thermal): the
    /// collected feature points and the kept frames' patches stacked again with the RGB side
    /// warped by `fine` ([`SurfaceStack::constraints_at`]).
    pub fn constraints_around(&self, fine: &Homography) -> Vec<Constraint> {
        let mut all = self.cons.clone();
        all.extend(self.stack.constraints_at(fine, &self.align.patches));
        all
    }

    /// Fraction of the `grid × grid` cells of the thermal image holding a correspondence.
    pub fn coverage(&self) -> f64 {
        let Some((w, h)) = self.size else { return 0.0 };
        let g = self.trip.grid.max(1);
        let mut cells = vec![false; g * g];
        let centres = self.stack.centres();
        for q in self.cons.iter().map(|c| &c.dst).chain(&centres) {
            let cx = ((q.0 / w as f64 * g as f64) as usize).min(g - 1);
            let cy = ((q.1 / h as f64 * g as f64) as usize).min(g - 1);
            cells[cy * g + cx] = true;
        }
        cells.iter().filter(|&&c| c).count() as f64 / (g * g) as f64
    }

    /// Whether enough, well-spread correspondences have been collected.
    pub fn is_ready(&self) -> bool {
        self.len() >= self.trip.min_correspondences && self.coverage() >= self.trip.min_coverage
    }

    /// Estimates `H_F` from everything collected, gates it and composes eq. (3.10). With only
    /// feature points: RANSAC + least-squares refit. With patch correspondences: the robust
    /// direction-weighted fit of [`fit_constraints`] over all of them, started from the RANSAC
    /// estimate of the feature points when that exists and passes the gates, else from the
    /// identity (the pre-alignment), then refined `refine_passes` times on the kept frames
    /// stacked again around the estimate. Works before [`Self::is_ready`] too (the caller
    /// decides).
    pub fn estimate(&self) -> Result<TripAlignment> {
        let Some((w, h)) = self.size else {
            return Err(Error::Invalid("trip: no pairs were added".into()));
        };
        let ro = RansacOptions {
            model: self.align.model,
            ..self.align.ransac
        };
        let base = TripAlignment {
            prealign: self.prealign,
            fine: Homography::identity(),
            full: self.prealign,
            decomposition: Homography::identity().decompose(),
            correspondences: self.len(),
            patch_correspondences: 0,
            corner_sigma_px: f64::INFINITY,
            inliers: 0,
            coverage: self.coverage(),
            frames_added: self.frames_added,
            frames_contributing: self.frames_contributing,
            accepted: false,
            reason: None,
        };
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let cons = self.constraints();
        let n_patches = cons.len() - self.cons.len();
        let (src, dst): (Vec<Point>, Vec<Point>) = self
            .cons
            .iter()
            .filter(|c| c.info == [1.0, 0.0, 1.0])
            .map(|c| (c.src, c.dst))
            .unzip();
        let rs = ransac(&src, &dst, &ro);
        // (estimate, inliers, predicted corner σ, correspondences of the final fit)
        let (est, n_inliers, sigma, n_used) = if n_patches == 0 {
            match rs {
                Ok(r) => (r.homography, r.n_inliers, f64::INFINITY, cons.len()),
                Err(e) => {
                    return Ok(TripAlignment {
                        reason: Some(if self.stack.observations() > 0 {
                            format!(
                                "no estimate from {} feature correspondences ({} patch observations, none with a clear stacked peak): {e}",
                                self.cons.len(),
                                self.stack.observations()
                            )
                        } else {
                            format!("no estimate from {} correspondences: {e}", self.cons.len())
                        }),
                        ..base
                    })
                }
            }
        } else {
            let init = match &rs {
                Ok(r) if self.align.gates.check(&r.homography, cx, cy).is_ok() => r.homography,
                _ => Homography::identity(),
            };
            let fit = |cons: &[Constraint], init: &Homography| {
                fit_constraints(
                    self.trip.patch_model,
                    cons,
                    init,
                    self.align.ransac.threshold_px,
                    Some(self.align.patches.prior_sigma_px),
                    w,
                    h,
                )
            };
            let mut cur = match fit(&cons, &init) {
                Ok(f) => (f.homography, f.n_inliers, f.corner_sigma_px, cons.len()),
                Err(e) => {
                    return Ok(TripAlignment {
                        reason: Some(format!(
                            "no estimate from {} correspondences: {e}",
                            self.len()
                        )),
                        ..base
                    })
                }
            };
            // Coarse to fine over the trip: stack the kept frames again around the estimate,
            // so the peaks are measured near zero shift, and refit.
            for _ in 0..self.trip.refine_passes {
                if self.align.gates.check(&cur.0, cx, cy).is_err() {
                    break;
                }
                let refined = self.constraints_around(&cur.0);
                match fit(&refined, &cur.0) {
                    Ok(f) if refined.len() > self.cons.len() => {
                        cur = (f.homography, f.n_inliers, f.corner_sigma_px, refined.len())
                    }
                    _ => break,
                }
            }
            cur
        };
        let reason = self.align.gates.check(&est, cx, cy).err().or_else(|| {
            (n_patches > 0 && (sigma.is_nan() || sigma > self.trip.max_corner_sigma_px)).then(|| {
                format!(
                    "predicted corner error ±{sigma:.2} px exceeds {} px: the correspondences do not determine H_F",
                    self.trip.max_corner_sigma_px
                )
            })
        });
        let accepted = reason.is_none();
        let fine = if accepted {
            est
        } else {
            Homography::identity()
        };
        Ok(TripAlignment {
            fine,
            full: fine.compose(&self.prealign),
            decomposition: est.decompose(),
            inliers: n_inliers,
            corner_sigma_px: sigma,
            correspondences: n_used,
            patch_correspondences: n_used - self.cons.len(),
            accepted,
            reason,
            ..base
        })
    }
}

/// The `(rgb, thermal)` image paths of a trip directory: files `NNNN_rgb.png` with a matching
/// `NNNN_thermal.png`, sorted by name.
pub fn list_trip_frames(dir: &Path) -> Result<Vec<(PathBuf, PathBuf)>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut frames = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(stem) = name.strip_suffix("_rgb.png") {
            let th = dir.join(format!("{stem}_thermal.png"));
            if th.exists() {
                frames.push((entry.path(), th));
            }
        }
    }
    frames.sort();
    Ok(frames)
}

/// Runs a [`TripAligner`] over a trip directory's frames in order until it is ready (or the
/// frames run out), then estimates, with the feature correspondences from `matcher`. Errors on a directory without frames.
pub fn align_trip_dir(
    dir: &Path,
    align: &AlignOptions,
    trip: &TripOptions,
    matcher: &mut dyn FeatureMatcher,
) -> Result<TripAlignment> {
    let frames = list_trip_frames(dir)?;
    if frames.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no NNNN_rgb.png / NNNN_thermal.png pairs",
            dir.display()
        )));
    }
    let mut acc = TripAligner::new(align.clone(), *trip);
    for (rgb, th) in &frames {
        let (r, t) = (Raster::load(rgb)?, Raster::load(th)?);
        acc.add_pair_with(&r, &t, matcher)?;
        if acc.is_ready() {
            break;
        }
    }
    let mut out = acc.estimate()?;
    if !acc.is_ready() && out.accepted {
        out.reason = Some(format!(
            "only {} correspondences (coverage {:.2}) after all {} frames; estimate used anyway",
            acc.len(),
            acc.coverage(),
            frames.len()
        ));
    }
    Ok(out)
}
