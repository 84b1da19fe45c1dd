//! flow-plugins: every built-in plugin of `flow`, one folder per family.

pub mod io;
