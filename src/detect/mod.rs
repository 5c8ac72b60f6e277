//! Detection from segmentation masks (seed 001 §5.2): connected components and boxes scored by mean confidence.
