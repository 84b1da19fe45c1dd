//! The `flow` binary: the CLI with the built-in plugins.

fn main() {
    // Output into a closed pipe (`flow plugins | head`) ends the process quietly, as it
    // does any Unix tool, instead of panicking inside `println!`.
    #[cfg(unix)]
    // SAFETY: restores a signal's default disposition at start-up, before any thread
    // exists; no handler code is involved.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    std::process::exit(flow::main_with(flow::builtin_registry()));
}
