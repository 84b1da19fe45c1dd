//! Deep classifiers on raw points, in candle on the CPU (`algorithms.md` §12–§13):
//!
//! - `classify.pointnet`: PointNet with both T-nets and the orthogonality regulariser.
//! - `classify.voxnet`: VoxNet on a 32³ occupancy grid.
//!
//! Both plug into the classifiers' training machinery: `flow train` collects each object's
//! prepared cloud and true class and fits at the end; `flow run` loads the safetensors
//! model (the model header rides in its metadata and is checked against the graph) and
//! labels every object of a frame in one forward pass.

pub mod conv3d;
pub mod dense_bn;
pub mod layers;
pub mod memory;
pub mod net;
pub mod ops;
pub mod optim;
pub mod pointnet;
pub mod recipe;
pub mod voxnet;

pub use pointnet::{PointNetParams, PointNetPlugin};
pub use voxnet::{VoxNetParams, VoxNetPlugin};

use flow_core::prelude::*;

/// Registers the deep classifiers.
pub fn register(r: &mut Registry) {
    r.add(PointNetPlugin);
    r.add(VoxNetPlugin);
}
