//! Fuzz targets for `bevy_layered_ibr`'s readers: the scene parser, the PNG, JPEG and PFM readers
//! under limits, the glTF loader and the clip description ([`targets`]). With the `libfuzzer`
//! feature they build for cargo-fuzz; without it, as plain binaries run by [`driver`].

#[cfg(not(feature = "libfuzzer"))]
pub mod driver;
pub mod seeds;
pub mod targets;
