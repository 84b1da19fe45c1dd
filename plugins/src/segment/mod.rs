//! Segmentation: RANSAC plane (PCL's `SACSegmentation` with `SACMODEL_PLANE`).

mod ransac_plane;

pub use ransac_plane::{PlaneFit, RansacConfig, RansacPlane, RansacPlaneParams, ransac_plane};

use flow_core::registry::Registry;

/// Registers the segment family.
pub fn register(r: &mut Registry) {
    r.add(RansacPlane);
}
