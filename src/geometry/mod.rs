//! Camera and instrument geometry (seed 000 §IV): pinhole camera with distortion, poses, instrument shape, projection, convex hull, rasterisation, PnP.
