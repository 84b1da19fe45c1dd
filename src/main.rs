//! The `flow` binary: the CLI with the built-in plugins.

fn main() {
    std::process::exit(flow::main_with(flow::builtin_registry()));
}
