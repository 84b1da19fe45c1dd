//! Sensor simulators with ground truth.
//!
//! - `sim.binpick`: a time-of-flight camera above a bin of pipe fittings.
//! - `sim.lidar`: a spinning multi-beam lidar on a car in a street, in sequences.
//! - `sim.tabletop`: a time-of-flight camera over a table with household objects,
//!   optionally one of them moving (for tracking).
//! - `sim.primitives`: the primitive-shape sets (boxes, cylinders, spheres) of a
//!   PointNet study and clouds of YCB-like sizes.

use flow_core::registry::Registry;

pub mod binpick;
pub mod body;
pub mod lidar;
pub mod mesh;
pub mod primitives;
pub mod scene;
pub mod tabletop;
pub mod tof;

#[cfg(test)]
mod tests;

pub use binpick::{BinpickParams, render_scene};

/// Registers the simulator sources.
pub fn register(registry: &mut Registry) {
    registry.add_source(binpick::Binpick);
    registry.add_source(lidar::Lidar);
    registry.add_source(tabletop::Tabletop);
    registry.add_source(primitives::Primitives);
}
