//! Fuzz target `jpeg`: see [`bevy_layered_ibr_fuzz::targets::jpeg`].
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| bevy_layered_ibr_fuzz::targets::jpeg(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    bevy_layered_ibr_fuzz::driver::main("jpeg", bevy_layered_ibr_fuzz::targets::jpeg);
}
