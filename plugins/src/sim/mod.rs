//! Sensor simulators with ground truth.
//!
//! - `sim.binpick`: a time-of-flight camera above a bin of pipe fittings.

use flow_core::registry::Registry;

pub mod binpick;
pub mod mesh;
pub mod scene;
pub mod tof;

#[cfg(test)]
mod tests;

pub use binpick::{BinpickParams, render_scene};

/// Registers the simulator sources.
pub fn register(registry: &mut Registry) {
    registry.add_source(binpick::Binpick);
}
