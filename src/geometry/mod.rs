//! Camera and instrument geometry (seed 000 §IV): the camera intrinsics with OpenCV distortion
//! (the one intrinsics and distortion model of both seeds: the calibration cameras of seed 001
//! use it too), the endoscope camera with its circular field of view, rigid poses and the
//! navigation chain, the instrument shape with its grid of surface points, projection → convex
//! hull → rasterised silhouette mask, the per-frame pose files, and PnP calibration of ᶜT_E.
//!
//! Units: lengths in millimetres, image coordinates in pixels with OpenCV's convention (the centre
//! of pixel `(x, y)` is at the continuous coordinate `(x, y)`).

pub mod camera;
pub mod distortion;
pub mod hull;
pub mod instrument;
pub mod intrinsics;
pub mod pnp;
pub mod pose;
pub mod poses_file;
pub mod projection;
pub mod raster;

pub use camera::{Camera, FieldOfView};
pub use distortion::Distortion;
pub use hull::convex_hull;
pub use instrument::{Instrument, SurfaceGrid, TipShape};
pub use intrinsics::Intrinsics;
pub use pnp::{solve_pnp, Correspondence, PnpResult};
pub use pose::{PoseInput, RigidTransform};
pub use poses_file::{load_poses, PoseSequence};
pub use projection::{project_silhouette, Silhouette};
pub use raster::{Mask, RowSpans, SpanBand};
