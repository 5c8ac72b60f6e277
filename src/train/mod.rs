//! Training: reverse-mode gradients over the graph IR, losses, optimisers, the FCAE, segmentor and WNet-family trainers.
