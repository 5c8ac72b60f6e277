//! RGB–thermal alignment (seed 001 §3.2–3.4, §3.6): calibration homography, undistortion,
//! warping and box propagation, preprocessing, FFT phase correlation, log-polar rotation and
//! scale, features + RANSAC, and accumulation of correspondences over a trip.
//!
//! Pixel convention: pixel centres at integer coordinates (`x` = column, `y` = row); every
//! homography maps such coordinates. Fine alignment estimates `H_F` from the pre-warped RGB
//! image (moving) to the thermal image (fixed), and the full map is `H^F = H_F·H_R→T` (eq. (3.10)).

pub mod calibration;
pub mod constraint_fit;
pub mod homography;
pub mod raster;
pub mod undistort;
pub mod warp;

pub use calibration::{Calibration, CameraParams};
pub use homography::{Decomposition, Homography};
pub use raster::{Plane, Raster};
pub mod features;
pub mod fft;
pub mod logpolar;
pub mod matcher;
pub mod motion_model;
pub mod orientation_field;
pub mod pair;
pub mod patch_options;
pub mod patch_stack;
pub mod patch_surface;
pub mod patches;
pub mod phase;
pub mod preprocess;
pub mod ransac;
pub mod superglue;
pub mod superpoint;
pub mod synthetic;
pub mod trip;
pub use constraint_fit::Constraint;
pub use motion_model::Model;
pub use pair::{align_pair, AlignOptions, Alignment, Gates, Method};
pub use patch_options::{PatchOptions, PatchRepresentation};
pub use trip::{TripAligner, TripAlignment, TripOptions};
