//! flow-plugins: every built-in plugin of `flow`, one folder per family.

use flow_core::registry::Registry;

pub mod io;

/// Registers every built-in plugin.
pub fn register(_registry: &mut Registry) {}
