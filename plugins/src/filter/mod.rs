//! Filters: drop invalid points, crop to a box, voxel-grid downsampling, outlier removal,
//! lidar ground removal.

mod finite;
mod ground;
mod outlier;
mod passthrough;
mod voxel_grid;

pub use finite::{Finite, keep_finite};
pub use ground::{Ground, GroundConfig, GroundMethod, GroundParams, GroundSplit, ground_split};
pub use outlier::{
    RadiusOutlier, RadiusOutlierParams, StatisticalOutlier, StatisticalOutlierParams,
    radius_outlier, statistical_outlier,
};
pub use passthrough::{Passthrough, crop};
pub use voxel_grid::{VoxelGrid, VoxelGridParams, voxel_grid};

use flow_core::registry::Registry;

/// Registers the filter family.
pub fn register(r: &mut Registry) {
    r.add(Finite);
    r.add(Passthrough);
    r.add(VoxelGrid);
    r.add(StatisticalOutlier);
    r.add(RadiusOutlier);
    r.add(Ground);
}
