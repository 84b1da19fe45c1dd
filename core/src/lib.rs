//! flow-core: the engine of `flow`. It knows no algorithm: it defines what travels on
//! edges, the plugin contract, graph files and their checker, and the runtime.

pub mod cloud;
pub mod objects;
pub mod truth;
