//! Fuzz target `pfm`: see [`bevy_layered_ibr_fuzz::targets::pfm`].
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| bevy_layered_ibr_fuzz::targets::pfm(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    bevy_layered_ibr_fuzz::driver::main("pfm", bevy_layered_ibr_fuzz::targets::pfm);
}
