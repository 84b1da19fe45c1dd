//! Filters: drop invalid points, crop to a box.

mod finite;
mod passthrough;

pub use finite::{Finite, keep_finite};
pub use passthrough::{Passthrough, crop};

use flow_core::registry::Registry;

/// Registers the filter family.
pub fn register(r: &mut Registry) {
    r.add(Finite);
    r.add(Passthrough);
}
