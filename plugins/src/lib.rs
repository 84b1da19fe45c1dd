//! flow-plugins: every built-in plugin of `flow`, one folder per family.

use flow_core::registry::Registry;

pub mod filter;
pub mod io;

/// Registers every built-in plugin.
pub fn register(registry: &mut Registry) {
    filter::register(registry);
    io::register(registry);
}
