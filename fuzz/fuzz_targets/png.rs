//! Fuzz target `png`: see [`bevy_layered_ibr_fuzz::targets::png`].
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| bevy_layered_ibr_fuzz::targets::png(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    bevy_layered_ibr_fuzz::driver::main("png", bevy_layered_ibr_fuzz::targets::png);
}
