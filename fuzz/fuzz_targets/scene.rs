//! Fuzz target `scene`: see [`bevy_layered_ibr_fuzz::targets::scene`].
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| bevy_layered_ibr_fuzz::targets::scene(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    bevy_layered_ibr_fuzz::driver::main("scene", bevy_layered_ibr_fuzz::targets::scene);
}
