//! Segmentation: RANSAC plane (PCL's `SACSegmentation` with `SACMODEL_PLANE`), several
//! planes in sequence, and the polygonal prism above a plane (PCL's
//! `ExtractPolygonalPrismData`).

mod multi_plane;
mod prism;
mod ransac_plane;

pub use multi_plane::{FoundPlane, MultiPlane, MultiPlaneConfig, MultiPlaneParams, multi_plane};
pub use prism::{Prism, PrismParams, PrismPlugin};
pub use ransac_plane::{
    PlaneFit, RansacConfig, RansacPlane, RansacPlaneParams, ransac_plane, ransac_plane_among,
};

use flow_core::registry::Registry;

/// Registers the segment family.
pub fn register(r: &mut Registry) {
    r.add(RansacPlane);
    r.add(MultiPlane);
    r.add(PrismPlugin);
}
