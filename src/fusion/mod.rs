//! Fusion of CNN confidence and projected silhouettes (seed 000 §V): likelihood eq. (4), particle filter (Algorithm 1), template-matching baseline.
