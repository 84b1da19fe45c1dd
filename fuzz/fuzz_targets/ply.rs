//! Fuzz target: the PLY reader (ascii and binary). See `fuzz/src/lib.rs`.
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| flow_fuzz::ply(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    std::process::exit(flow_fuzz::driver::main("ply", flow_fuzz::ply));
}
