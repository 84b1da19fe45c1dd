//! flow-plugins: every built-in plugin of `flow`, one folder per family.

use flow_core::registry::Registry;

pub mod classify;
pub mod cluster;
pub mod deep;
pub mod describe;
pub mod evaluate;
pub mod filter;
pub mod geom;
pub mod groundtruth;
pub mod io;
pub mod segment;
pub mod sim;
pub mod track;

/// Registers every built-in plugin.
pub fn register(registry: &mut Registry) {
    filter::register(registry);
    io::register(registry);
    segment::register(registry);
    cluster::register(registry);
    describe::register(registry);
    classify::register(registry);
    deep::register(registry);
    evaluate::register(registry);
    sim::register(registry);
    track::register(registry);
}
