//! The `flow` command line, as a library so that plugin crates can start it.
