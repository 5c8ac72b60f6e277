//! Alignment of one RGB–thermal pair (seed 001 §3.4): pre-alignment by the calibration
//! homography (eq. (3.3), after undistortion where the RGB camera has distortion), then a fine
//! correction `H_F` by phase correlation, log-polar or features + RANSAC, accepted only when
//! its magnitude passes the gates of eq. (3.9); the full map is `H^F = H_F·H_R→T` (eq. (3.10)).

use crate::align::calibration::Calibration;
use crate::align::features::{
    detect_and_describe, match_features, FeatureOptions, Features, MatchOptions,
};
use crate::align::homography::{Decomposition, Homography};
use crate::align::logpolar::{log_polar_register, LogPolarOptions};
use crate::align::matcher::{FeatureMatcher, OrbMatcher};
use crate::align::motion_model::{Model, Point};
use crate::align::patch_options::PatchOptions;
use crate::align::patches::{patch_align, PatchAlignment};
use crate::align::phase::{phase_correlate, PhaseOptions};
use crate::align::preprocess::Preprocess;
use crate::align::ransac::{ransac, RansacOptions};
use crate::align::raster::{Plane, Raster};
use crate::align::undistort::undistort_image;
use crate::align::warp::warp_image_with_mask;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// The fine-alignment method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// FFT phase correlation: translation only (eqs. (3.6)–(3.8)).
    Phase,
    /// Log-polar rotation and scale, then translation (§3.4.1).
    Logpolar,
    /// Features + RANSAC (§3.4.2).
    Features,
    /// Local patch correlation of contrast-invariant gradient orientation, robust
    /// direction-weighted fit ([`crate::align::patches`]).
    Patches,
}

/// Magnitude gates of §3.4.2 on the decomposition of eq. (3.9): an estimate beyond them is
/// implausible after pre-alignment and the pre-alignment is kept instead.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gates {
    /// Largest |rotation|, degrees (default 5).
    pub max_rotation_deg: f64,
    /// Largest translation norm, pixels (default 30).
    pub max_translation_px: f64,
    /// Largest |scale − 1| (default 0.1).
    pub max_scale_change: f64,
    /// Largest norm of the projective row (default 1e-3).
    pub max_perspective: f64,
}

impl Default for Gates {
    fn default() -> Self {
        Gates {
            max_rotation_deg: 5.0,
            max_translation_px: 30.0,
            max_scale_change: 0.1,
            max_perspective: 1e-3,
        }
    }
}

impl Gates {
    /// `Err(reason)` when the decomposition exceeds a gate. The translation is measured at the
    /// image centre `(cx, cy)` so that a rotation about the centre does not count as a shift.
    pub fn check(&self, h: &Homography, cx: f64, cy: f64) -> std::result::Result<(), String> {
        let d = h.decompose();
        let t = h
            .apply(cx, cy)
            .map(|(x, y)| (x - cx).hypot(y - cy))
            .unwrap_or(f64::INFINITY);
        if !h.is_finite() {
            return Err("non-finite estimate".into());
        }
        if d.rotation_deg.abs() > self.max_rotation_deg {
            return Err(format!(
                "rotation {:.2}° exceeds ±{}°",
                d.rotation_deg, self.max_rotation_deg
            ));
        }
        if (d.scale - 1.0).abs() > self.max_scale_change {
            return Err(format!(
                "scale {:.4} exceeds 1 ± {}",
                d.scale, self.max_scale_change
            ));
        }
        if t > self.max_translation_px {
            return Err(format!(
                "translation {t:.1} px exceeds {} px",
                self.max_translation_px
            ));
        }
        if d.perspective > self.max_perspective {
            return Err(format!(
                "perspective {:.2e} exceeds {:.0e}",
                d.perspective, self.max_perspective
            ));
        }
        Ok(())
    }
}

/// Everything [`align_pair`] needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlignOptions {
    /// Calibration for the pre-alignment; `None` = identity (images of equal size).
    pub calibration: Option<Calibration>,
    /// Fine-alignment method (default features).
    pub method: Method,
    /// Model for the features method (default affine, §3.6).
    pub model: Model,
    /// RGB preprocessing (default CLAHE + inversion + blur, Fig. 3.7).
    pub rgb_preprocess: Preprocess,
    /// Thermal preprocessing.
    pub thermal_preprocess: Preprocess,
    /// Phase-correlation options.
    pub phase: PhaseOptions,
    /// Log-polar options.
    pub logpolar: LogPolarOptions,
    /// Feature detector options.
    pub features: FeatureOptions,
    /// Matcher options (its `max_displacement` defaults to the translation gate + 10 px).
    pub matching: MatchOptions,
    /// RANSAC options (its `model` is overridden by `model`).
    pub ransac: RansacOptions,
    /// Magnitude gates of eq. (3.9).
    pub gates: Gates,
    /// Fewest RANSAC inliers for a features estimate to count (default 12); also the fewest
    /// inlier patches for a patches estimate.
    pub min_inliers: usize,
    /// Patch-correlation options (method `patches` and trip accumulation).
    pub patches: PatchOptions,
}

impl Default for AlignOptions {
    fn default() -> Self {
        AlignOptions {
            calibration: None,
            method: Method::Features,
            model: Model::Affine,
            rgb_preprocess: Preprocess::rgb_default(),
            thermal_preprocess: Preprocess::thermal_default(),
            phase: PhaseOptions::default(),
            logpolar: LogPolarOptions::default(),
            features: FeatureOptions::default(),
            matching: MatchOptions::default(),
            ransac: RansacOptions::default(),
            gates: Gates::default(),
            min_inliers: 12,
            patches: PatchOptions::default(),
        }
    }
}

impl AlignOptions {
    /// Options for registering two images of one modality (no inversion, same chain on both).
    pub fn same_modality() -> Self {
        AlignOptions {
            rgb_preprocess: Preprocess::plain(),
            thermal_preprocess: Preprocess::plain(),
            ..Default::default()
        }
    }
}

/// The result of aligning one pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    /// Pre-alignment `H_R→T` (eq. (3.3); identity without calibration).
    pub prealign: Homography,
    /// Fine correction `H_F` in thermal pixels (identity when rejected).
    pub fine: Homography,
    /// `H^F = H_F·H_R→T` (eq. (3.10)): RGB pixels → thermal pixels.
    pub full: Homography,
    /// Decomposition of the fine correction (eq. (3.9)) as estimated (before gating).
    pub decomposition: Decomposition,
    /// Method used.
    pub method: Method,
    /// Model (features method) or the implied one (translation, similarity).
    pub model: String,
    /// Tentative matches (features method; 0 otherwise).
    pub matches: usize,
    /// RANSAC inliers (features method; 0 otherwise).
    pub inliers: usize,
    /// Confidence in `[0, 1]`: correlation peak strength (phase, log-polar) or inlier ratio.
    pub confidence: f64,
    /// Whether the estimate passed the checks and gates and is used in `fine`.
    pub accepted: bool,
    /// Why it was rejected, if so.
    pub reason: Option<String>,
    /// Inlier correspondences (pre-aligned RGB → thermal pixels), for trip accumulation.
    #[serde(skip)]
    pub correspondences: Vec<(Point, Point)>,
}

/// The preprocessed thermal image and the preprocessed, pre-aligned RGB image with its
/// validity mask, all at thermal resolution.
pub struct PreparedPair {
    /// Pre-alignment homography.
    pub prealign: Homography,
    /// Preprocessed thermal (fixed) image.
    pub thermal: Plane,
    /// Preprocessed RGB warped into the thermal frame (moving); unseen pixels hold the mean.
    pub rgb: Plane,
    /// 1 where the warped RGB saw the input.
    pub valid: Plane,
    /// Thermal grey image without preprocessing (for [`crate::align::patches`]).
    pub thermal_gray: Plane,
    /// RGB grey image without preprocessing, pre-warped into the thermal frame (0 unseen).
    pub rgb_gray: Plane,
}

/// Checks sizes, undistorts, preprocesses and pre-warps a pair (see [`PreparedPair`]).
pub fn prepare_pair(rgb: &Raster, thermal: &Raster, opts: &AlignOptions) -> Result<PreparedPair> {
    let (tw, th) = (thermal.width, thermal.height);
    let (rgb_img, prealign) = match &opts.calibration {
        None => {
            if (rgb.width, rgb.height) != (tw, th) {
                return Err(Error::Shape(format!(
                    "align: without a calibration the images must have one size, got rgb {}x{} and thermal {tw}x{th}",
                    rgb.width, rgb.height
                )));
            }
            (rgb.clone(), Homography::identity())
        }
        Some(cal) => {
            let (cr, ct) = (&cal.rgb, &cal.thermal);
            if (rgb.width, rgb.height) != (cr.width as usize, cr.height as usize) {
                return Err(Error::Shape(format!(
                    "align: rgb image is {}x{} but the calibration's rgb camera is {}x{}",
                    rgb.width, rgb.height, cr.width, cr.height
                )));
            }
            if (tw, th) != (ct.width as usize, ct.height as usize) {
                return Err(Error::Shape(format!(
                    "align: thermal image is {tw}x{th} but the calibration's thermal camera is {}x{}",
                    ct.width, ct.height
                )));
            }
            let img = if cr.intrinsics().is_distorted() {
                undistort_image(rgb, cr, [cr.fx, cr.fy, cr.cx, cr.cy], rgb.width, rgb.height)?
            } else {
                rgb.clone()
            };
            (img, cal.homography_rgb_to_thermal()?)
        }
    };
    let raw_rgb = rgb_img.to_gray();
    let raw_th = thermal.to_gray();
    let g_rgb = opts.rgb_preprocess.apply(&raw_rgb)?;
    let g_th = opts.thermal_preprocess.apply(&raw_th)?;
    let (rgb_gray, _) = warp_image_with_mask(&raw_rgb.to_raster(), &prealign, tw, th)?;
    let (warped, valid) = warp_image_with_mask(&g_rgb.to_raster(), &prealign, tw, th)?;
    let n_valid = valid.data.iter().filter(|&&v| v > 0.5).count();
    if n_valid < tw * th / 4 {
        return Err(Error::Invalid(format!(
            "align: the pre-aligned rgb image covers only {n_valid} of {} thermal pixels; check the calibration",
            tw * th
        )));
    }
    let mean = warped
        .data
        .iter()
        .zip(&valid.data)
        .filter(|(_, m)| **m > 0.5)
        .map(|(v, _)| *v as f64)
        .sum::<f64>()
        / n_valid as f64;
    let data = warped
        .data
        .iter()
        .zip(&valid.data)
        .map(|(v, m)| if *m > 0.5 { *v } else { mean as f32 })
        .collect();
    Ok(PreparedPair {
        prealign,
        thermal: g_th,
        rgb: Plane::from_vec(tw, th, data)?,
        valid,
        thermal_gray: raw_th,
        rgb_gray: Plane::from_vec(tw, th, rgb_gray.data)?,
    })
}

/// Removes keypoints whose descriptor patch touches pixels the warp did not reach.
fn keep_valid(f: Features, valid: &Plane) -> Features {
    let r = 16.0;
    let ok = |x: f64, y: f64| valid.sample(x, y).is_some_and(|v| v > 0.99);
    let (mut k, mut d) = (Vec::new(), Vec::new());
    for (kp, ds) in f.keypoints.into_iter().zip(f.descriptors) {
        if ok(kp.x - r, kp.y - r)
            && ok(kp.x + r, kp.y - r)
            && ok(kp.x - r, kp.y + r)
            && ok(kp.x + r, kp.y + r)
        {
            k.push(kp);
            d.push(ds);
        }
    }
    Features {
        keypoints: k,
        descriptors: d,
    }
}

/// Tentative correspondences (pre-aligned RGB → thermal) from features matched between the
/// prepared images.
pub fn pair_matches(p: &PreparedPair, opts: &AlignOptions) -> Result<Vec<(Point, Point)>> {
    let fm = keep_valid(detect_and_describe(&p.rgb, &opts.features)?, &p.valid);
    let ff = detect_and_describe(&p.thermal, &opts.features)?;
    let mut mo = opts.matching;
    if mo.max_displacement.is_none() {
        mo.max_displacement = Some(opts.gates.max_translation_px + 10.0);
    }
    Ok(match_features(&fm, &ff, &mo)
        .into_iter()
        .map(|m| {
            let (a, b) = (fm.keypoints[m.a], ff.keypoints[m.b]);
            ((a.x, a.y), (b.x, b.y))
        })
        .collect())
}

/// Patch correspondences of a prepared pair ([`crate::align::patches`]), with the model, the
/// RANSAC threshold and the translation gate of `opts`.
pub fn pair_patches(p: &PreparedPair, opts: &AlignOptions) -> Result<PatchAlignment> {
    patch_align(
        &p.thermal_gray,
        &p.rgb_gray,
        &p.valid,
        opts.model,
        opts.ransac.threshold_px,
        opts.gates.max_translation_px,
        &opts.patches,
    )
}

/// Aligns one pair (see the module doc). `rgb` is the moving image, `thermal` the fixed one.
pub fn align_pair(rgb: &Raster, thermal: &Raster, opts: &AlignOptions) -> Result<Alignment> {
    align_pair_with(rgb, thermal, opts, &mut OrbMatcher)
}

/// [`align_pair`] with the features method's correspondences from `matcher`.
pub fn align_pair_with(
    rgb: &Raster,
    thermal: &Raster,
    opts: &AlignOptions,
    matcher: &mut dyn FeatureMatcher,
) -> Result<Alignment> {
    let p = prepare_pair(rgb, thermal, opts)?;
    let (w, h) = (thermal.width, thermal.height);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (est, model, matches, inliers, confidence, corr, fail) = match opts.method {
        Method::Phase => {
            let s = phase_correlate(&p.thermal, &p.rgb, &opts.phase)?;
            (
                Homography::translation(s.dx, s.dy),
                "translation".to_string(),
                0,
                0,
                s.confidence,
                vec![],
                None,
            )
        }
        Method::Logpolar => {
            let s = log_polar_register(&p.thermal, &p.rgb, &opts.logpolar)?;
            let c = s.confidence_rotation_scale.min(s.confidence_translation);
            (
                s.homography,
                "similarity".to_string(),
                0,
                0,
                c,
                vec![],
                None,
            )
        }
        Method::Patches => {
            let pa = pair_patches(&p, opts)?;
            let n = pa.constraints.len();
            match pa.fit {
                Some(f)
                    if f.n_inliers >= opts.min_inliers
                        && f.corner_sigma_px <= opts.patches.max_corner_sigma_px =>
                {
                    let corr = pa
                        .constraints
                        .iter()
                        .zip(&f.inliers)
                        .filter(|(c, &i)| i && c.is_pointlike())
                        .map(|(c, _)| (c.src, c.dst))
                        .collect();
                    (
                        f.homography,
                        opts.model.name().to_string(),
                        n,
                        f.n_inliers,
                        f.n_inliers as f64 / n as f64,
                        corr,
                        None,
                    )
                }
                Some(f) => (
                    f.homography,
                    opts.model.name().to_string(),
                    n,
                    f.n_inliers,
                    0.0,
                    vec![],
                    Some(format!(
                        "{} inlier patches (need {}), predicted corner error ±{:.2} px (need ≤ {})",
                        f.n_inliers,
                        opts.min_inliers,
                        f.corner_sigma_px,
                        opts.patches.max_corner_sigma_px
                    )),
                ),
                None => (
                    Homography::identity(),
                    opts.model.name().to_string(),
                    n,
                    0,
                    0.0,
                    vec![],
                    Some(format!("no estimate from {n} patch correspondences")),
                ),
            }
        }
        Method::Features => {
            let m = matcher.matches(&p, opts)?;
            let ro = RansacOptions {
                model: opts.model,
                ..opts.ransac
            };
            let (src, dst): (Vec<Point>, Vec<Point>) = m.iter().copied().unzip();
            match ransac(&src, &dst, &ro) {
                Ok(r) if r.n_inliers >= opts.min_inliers => {
                    let corr = m
                        .iter()
                        .zip(&r.inliers)
                        .filter(|(_, &i)| i)
                        .map(|(c, _)| *c)
                        .collect();
                    let conf = r.n_inliers as f64 / m.len() as f64;
                    (
                        r.homography,
                        opts.model.name().to_string(),
                        m.len(),
                        r.n_inliers,
                        conf,
                        corr,
                        None,
                    )
                }
                Ok(r) => (
                    Homography::identity(),
                    opts.model.name().to_string(),
                    m.len(),
                    r.n_inliers,
                    0.0,
                    vec![],
                    Some(format!(
                        "only {} inliers (< {})",
                        r.n_inliers, opts.min_inliers
                    )),
                ),
                Err(e) => (
                    Homography::identity(),
                    opts.model.name().to_string(),
                    m.len(),
                    0,
                    0.0,
                    vec![],
                    Some(format!("no estimate: {e}")),
                ),
            }
        }
    };
    let reason = fail.or_else(|| opts.gates.check(&est, cx, cy).err());
    let accepted = reason.is_none();
    let fine = if accepted {
        est
    } else {
        Homography::identity()
    };
    Ok(Alignment {
        prealign: p.prealign,
        fine,
        full: fine.compose(&p.prealign),
        decomposition: est.decompose(),
        method: opts.method,
        model,
        matches,
        inliers,
        confidence,
        accepted,
        reason,
        correspondences: if accepted { corr } else { vec![] },
    })
}
