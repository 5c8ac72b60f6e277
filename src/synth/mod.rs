//! Deterministic synthetic data with ground truth: endoscope sequences (seed 000) and maritime RGB–thermal trips (seed 001).
