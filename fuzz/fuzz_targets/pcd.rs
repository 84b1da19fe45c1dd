//! Fuzz target: the PCD reader (ascii, binary, binary_compressed). See `fuzz/src/lib.rs`.
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| flow_fuzz::pcd(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    std::process::exit(flow_fuzz::driver::main("pcd", flow_fuzz::pcd));
}
