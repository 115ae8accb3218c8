//! Fuzz target `clip`: see [`bevy_layered_ibr_fuzz::targets::clip`].
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| bevy_layered_ibr_fuzz::targets::clip(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    bevy_layered_ibr_fuzz::driver::main("clip", bevy_layered_ibr_fuzz::targets::clip);
}
