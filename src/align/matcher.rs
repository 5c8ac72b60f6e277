//! Where the features method (seed 001 §3.4.2) gets its tentative correspondences between the
//! pre-aligned RGB image and the thermal image: ORB-like binary features (the default, no
//! weights needed), SuperPoint keypoints matched as mutual nearest neighbours, or SuperPoint
//! keypoints matched by SuperGlue (weights given by the user).

use crate::align::motion_model::Point;
use crate::align::pair::{pair_matches, AlignOptions, PreparedPair};
use crate::align::raster::Plane;
use crate::align::superglue::{KeypointSet, SuperGlue};
use crate::align::superpoint::{mutual_nearest_neighbours, SuperPoint, SuperPointFeatures};
use crate::error::Result;

/// A source of tentative correspondences (pre-aligned RGB → thermal pixels) for RANSAC.
pub trait FeatureMatcher {
    /// Name for reports (`orb`, `superpoint`).
    fn name(&self) -> &'static str;
    /// Tentative correspondences of one prepared pair.
    fn matches(&mut self, pair: &PreparedPair, opts: &AlignOptions) -> Result<Vec<(Point, Point)>>;
}

/// The ORB-like detector and Hamming matcher of [`crate::align::features`] on the preprocessed
/// images (CLAHE, inversion, blur).
pub struct OrbMatcher;

impl FeatureMatcher for OrbMatcher {
    fn name(&self) -> &'static str {
        "orb"
    }

    fn matches(&mut self, pair: &PreparedPair, opts: &AlignOptions) -> Result<Vec<(Point, Point)>> {
        pair_matches(pair, opts)
    }
}

/// SuperPoint on both grey images (each stretched to [0, 1]), RGB keypoints whose
/// neighbourhood the pre-alignment did not fully see dropped, then mutual nearest neighbours
/// with at least `min_similarity` cosine similarity, within the translation gate + 10 px.
pub struct SuperPointMatcher {
    /// The network.
    pub net: SuperPoint,
    /// Least descriptor cosine similarity of a match (default 0.7 in [`SuperPointMatcher::new`]).
    pub min_similarity: f32,
}

impl SuperPointMatcher {
    /// A matcher around `net` with the default similarity threshold.
    pub fn new(net: SuperPoint) -> Self {
        SuperPointMatcher {
            net,
            min_similarity: 0.7,
        }
    }
}

impl FeatureMatcher for SuperPointMatcher {
    fn name(&self) -> &'static str {
        "superpoint"
    }

    fn matches(&mut self, pair: &PreparedPair, opts: &AlignOptions) -> Result<Vec<(Point, Point)>> {
        let rgb = seen_keypoints(&mut self.net, pair)?;
        let thermal = self.net.detect(&stretched(&pair.thermal_gray))?;
        let max_d = max_displacement(opts);
        Ok(
            mutual_nearest_neighbours(&rgb, &thermal, self.min_similarity)
                .into_iter()
                .map(|(i, j)| (rgb.keypoints[i], thermal.keypoints[j]))
                .filter(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1) <= max_d)
                .collect(),
        )
    }
}

/// SuperPoint on both grey images (as [`SuperPointMatcher`], the same RGB keypoints dropped),
/// then SuperGlue's matches (Fig. 3.18), within the translation gate + 10 px.
pub struct SuperGlueMatcher {
    /// The keypoint detector and descriptor.
    pub superpoint: SuperPoint,
    /// The matcher.
    pub superglue: SuperGlue,
}

impl FeatureMatcher for SuperGlueMatcher {
    fn name(&self) -> &'static str {
        "superglue"
    }

    fn matches(&mut self, pair: &PreparedPair, opts: &AlignOptions) -> Result<Vec<(Point, Point)>> {
        let rgb = seen_keypoints(&mut self.superpoint, pair)?;
        let thermal = self.superpoint.detect(&stretched(&pair.thermal_gray))?;
        let size = |p: &Plane| (p.width, p.height);
        let m = self.superglue.match_sets(
            &KeypointSet::of(&rgb, size(&pair.rgb_gray)),
            &KeypointSet::of(&thermal, size(&pair.thermal_gray)),
        )?;
        let max_d = max_displacement(opts);
        Ok(m.matches0
            .iter()
            .enumerate()
            .filter_map(|(i, j)| j.map(|j| (rgb.keypoints[i], thermal.keypoints[j])))
            .filter(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1) <= max_d)
            .collect())
    }
}

/// SuperPoint features of the pre-aligned RGB image, without the keypoints whose neighbourhood
/// (±8 px) the pre-alignment did not fully see.
fn seen_keypoints(net: &mut SuperPoint, pair: &PreparedPair) -> Result<SuperPointFeatures> {
    let r = 8.0;
    let seen = |x: f64, y: f64| pair.valid.sample(x, y).is_some_and(|v| v > 0.99);
    Ok(net.detect(&stretched(&pair.rgb_gray))?.retain(|(x, y)| {
        seen(x - r, y - r) && seen(x + r, y - r) && seen(x - r, y + r) && seen(x + r, y + r)
    }))
}

/// Longest accepted displacement of a correspondence: the matching option, else the
/// translation gate + 10 px.
fn max_displacement(opts: &AlignOptions) -> f64 {
    opts.matching
        .max_displacement
        .unwrap_or(opts.gates.max_translation_px + 10.0)
}

/// The plane min–max stretched to [0, 1] (a constant plane becomes 0): thermal images use a
/// narrow part of their 16-bit range, SuperPoint expects the full grey range.
pub fn stretched(p: &Plane) -> Plane {
    let (lo, hi) = p.min_max();
    let span = hi - lo;
    Plane {
        width: p.width,
        height: p.height,
        data: p
            .data
            .iter()
            .map(|&v| if span > 0.0 { (v - lo) / span } else { 0.0 })
            .collect(),
    }
}
