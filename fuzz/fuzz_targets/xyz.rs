//! Fuzz target: the XYZ/CSV text reader. See `fuzz/src/lib.rs`.
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| flow_fuzz::xyz(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    std::process::exit(flow_fuzz::driver::main("xyz", flow_fuzz::xyz));
}
