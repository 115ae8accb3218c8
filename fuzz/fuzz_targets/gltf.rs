//! Fuzz target `gltf`: see [`bevy_layered_ibr_fuzz::targets::gltf`].
#![cfg_attr(feature = "libfuzzer", no_main)]

#[cfg(feature = "libfuzzer")]
libfuzzer_sys::fuzz_target!(|data: &[u8]| bevy_layered_ibr_fuzz::targets::gltf(data));

#[cfg(not(feature = "libfuzzer"))]
fn main() {
    bevy_layered_ibr_fuzz::driver::main("gltf", bevy_layered_ibr_fuzz::targets::gltf);
}
