//! Options of the patch-correlation correspondence source (seed 001 §3.4): the field that is
//! correlated, the pyramid, the search windows and the acceptance gates.

pub use crate::align::orientation_field::PatchRepresentation;
use serde::{Deserialize, Serialize};

/// Options of the patch-correlation correspondence source.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PatchOptions {
    /// What is correlated (default orientation).
    pub representation: PatchRepresentation,
    /// Gaussian smoothing before the gradient, pixels of each pyramid level (default 0.8: a
    /// wider blur merges nearby edges whose strengths differ between the modalities, such as a
    /// coastline's skyline and waterline, and biases the peak).
    pub sigma: f64,
    /// Edge strength, in gradient-noise standard deviations, at which the orientation weight
    /// reaches ½ (`ε = k·σ_g`; default 3).
    pub noise_factor: f64,
    /// The coarsest pyramid level is the first at most this wide (default 200 px).
    pub max_level_width: usize,
    /// Search radius of the first matching pass on the coarsest level, and of a
    /// [`crate::align::patch_stack::SurfaceStack`]'s window, level pixels (default 4).
    pub search_radius: usize,
    /// Search radius of the later passes, level pixels (default 2).
    pub refine_radius: usize,
    /// Least normalised correlation at the peak for a patch to count (default 0.3).
    pub min_score: f64,
    /// Least stacked ZNCC at the peak for a place of a [`crate::align::patch_stack::SurfaceStack`] to count (default
    /// 0.15: stacking over frames lowers the correlation of modality-specific content while the
    /// peak of the shared structure stays put).
    pub stack_min_score: f64,
    /// Least mean `|D|²` in both patches (default 0.25; ≈ 1 for structure well above the noise,
    /// ≈ 0.1 for pure noise): flat or noise-only patches carry no correspondence.
    pub min_energy: f64,
    /// Side of the square patches, pixels of the level they are matched on (default 16;
    /// at most a quarter of the level's smaller side is used). Patches overlap by half.
    /// Small patches keep structures of different kinds (a coastline, the waves below it)
    /// apart, so each measures its own displacement.
    pub patch_size: usize,
    /// A patch is ambiguous, and dropped, when a shift at least 1.5 px away from the peak (in
    /// the peak's information metric) scores at least this fraction of it (default 0.85).
    pub ambiguity_ratio: f64,
    /// Prior standard deviation of the residual after pre-alignment, as a corner displacement in
    /// pixels (default 3; see [`crate::align::constraint_fit::fit_constraints`]).
    pub prior_sigma_px: f64,
    /// A single pair's estimate is accepted only when its predicted mean corner standard error
    /// is below this, thermal pixels (default 0.5).
    pub max_corner_sigma_px: f64,
}

impl Default for PatchOptions {
    fn default() -> Self {
        PatchOptions {
            representation: PatchRepresentation::Orientation,
            sigma: 0.8,
            noise_factor: 3.0,
            max_level_width: 200,
            search_radius: 4,
            refine_radius: 2,
            min_score: 0.3,
            stack_min_score: 0.15,
            min_energy: 0.25,
            patch_size: 16,
            ambiguity_ratio: 0.85,
            max_corner_sigma_px: 0.5,
            prior_sigma_px: 3.0,
        }
    }
}
