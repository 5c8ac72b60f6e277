//! RGB–thermal alignment (seed 001 §3): calibration homography, preprocessing, phase correlation, log-polar, features + RANSAC, trip accumulation.
