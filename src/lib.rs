//! The `flow` command line, as a library so that a plugin crate can start it with its
//! own plugins: build a [`Registry`], add plugins, call [`main_with`].
//!
//! ```no_run
//! let mut registry = flow::builtin_registry();
//! // registry.add(MyPlugin);
//! std::process::exit(flow::main_with(registry));
//! ```

mod bench;
mod cli;
mod cluster;
mod compare;
mod experiment;
mod files;
mod report;
mod sim;
mod stats;
mod sweep;

pub use cli::main_with;
pub use flow_core::registry::Registry;

/// A registry holding every built-in plugin, plus the engine's `test.*` helpers.
pub fn builtin_registry() -> Registry {
    let mut r = Registry::new();
    flow_plugins::register(&mut r);
    flow_core::testkit::register(&mut r);
    r
}
