//! Instrument tracking (seed 000 §V), the fusion of the CNN confidence map with silhouettes
//! projected from the kinematic pose: the shape-matching likelihood of eq. (4) (literal
//! reference, fast CPU path, GPU kernel), the particle filter of Algorithm 1 with weight
//! suppression eq. (5), and the template-matching baseline [21].

pub mod device_map;
pub mod filter;
pub mod gpu_likelihood;
pub mod likelihood;
pub mod occlusion;
pub mod template;
pub mod tracker;

pub use device_map::{DeviceMap, FrameReadback};
pub use filter::{CovarianceFrame, FilterConfig, FrameEstimate, ParticleFilter};
pub use likelihood::{ConfidenceMap, LikelihoodTerms, ParticleScene, DEFAULT_KERNEL};
pub use template::{TemplateMatch, TemplateMatcher};
