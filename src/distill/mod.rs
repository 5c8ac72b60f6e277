//! Dataset distillation (seed 001 §3.5, Figs. 3.32–3.34): an embedding per image from an
//! encoder the engine runs (eq. (3.13)), each trip projected into the plane (t-SNE for trips
//! longer than 100 images, UMAP otherwise), clustered with DBSCAN, each cluster split again
//! with Affinity Propagation or K-Means, and the image closest to each sub-cluster's centroid
//! selected. `fusionseg distill` writes the embeddings, the selection (`selection.json`) and a
//! scatter plot per trip; `fusionseg train wnet --data selection.json` trains on it.

pub mod affinity;
pub mod cluster;
pub mod encoder;
pub mod images;
pub mod pipeline;
pub mod projection;
pub mod scatter;
pub mod selection;
pub mod trustworthiness;
