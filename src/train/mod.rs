//! Training: reverse-mode gradients over the graph IR, losses, optimisers, the FCAE, segmentor,
//! ToolNet-H and WNet-family trainers.

pub mod augment;
pub mod autograd;
mod channel_max;
pub mod checkpoint;
pub mod commands;
mod conv;
pub mod curves;
pub mod data;
pub mod dcgan;
pub mod dcgan_job;
pub mod fcae;
pub mod fit;
mod gating;
mod heap;
mod layers;
pub mod loss;
pub mod optim;
pub mod params;
pub mod sources;
pub mod thermal_init;
mod token_layers;
pub mod toolnet;
pub mod toolnet_h;
pub mod wnet;
mod zero_pad;
mod zeroed;

pub use autograd::{backward, forward, Backward, ForwardOptions, Tape};
pub use params::Gradients;

#[cfg(test)]
mod gradcheck_tests;
