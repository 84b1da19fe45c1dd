//! Fuzz target: the graph parser (as YAML and as RON) and the checker, in run and train mode. See `fuzz/src/lib.rs`.
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| flow_fuzz::graph(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    std::process::exit(flow_fuzz::driver::main("graph", flow_fuzz::graph));
}
