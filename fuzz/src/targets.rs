//! What each fuzz target does with its input: call one reader of the crate under small limits
//! and check what it returned. A reader may fail (with an `IbrError`); it must not panic, hang or
//! allocate past the limits, and what it accepts must be within them.
//!
//! This file is shared: the fuzz crate runs it, and `tests/inputs/broken_inputs.rs` includes it to run
//! every regression input kept in `tests/fuzz_regressions/` through the same target.

use std::path::Path;

use bevy_layered_ibr::io::{
    MapEncoding, decode_color_with, decode_pfm_with, decode_scalar_map_with,
};
use bevy_layered_ibr::layer::model::Model;
use bevy_layered_ibr::layer::video::VideoDescription;
use bevy_layered_ibr::limits::Limits;
use bevy_layered_ibr::scene::SceneDescription;

/// A target: what it does with one input.
pub type Target = fn(&[u8]);

/// The targets by name, as the fuzz crate's binaries and the regression folders call them.
pub const TARGETS: [(&str, Target); 6] = [
    ("scene", scene),
    ("png", png),
    ("jpeg", jpeg),
    ("pfm", pfm),
    ("gltf", gltf),
    ("clip", clip),
];

/// Limits small enough that whatever passes them decodes in well under a millisecond.
pub fn limits() -> Limits {
    Limits {
        file_bytes: 1 << 20,
        image_pixels: 1 << 16,
        image_bytes: 1 << 22,
        gltf_vertices: 1 << 16,
        gltf_indices: 1 << 16,
        gltf_accessor_elements: 1 << 16,
        texture_pixels: 1 << 16,
        clip_frames: 1 << 10,
        path_frames: 1 << 20,
        ..Limits::default()
    }
}

/// A scene file: parsed and validated; a scene that validates is written back with `to_ron`
/// and must parse and validate again to the same description.
pub fn scene(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let l = limits();
    if let Ok(s) = SceneDescription::parse_with(&text, "fuzz.ron", "", &l) {
        assert!(s.camera_path.frame_count_u64() <= l.path_frames);
        if let Ok(written) = s.to_ron() {
            match SceneDescription::parse_with(&written, "fuzz.ron", "", &l) {
                Ok(again) => assert_eq!(
                    again.to_ron().ok().as_deref(),
                    Some(written.as_str()),
                    "a scene written back does not read back the same"
                ),
                Err(e) => panic!("a scene written back does not parse: {e}\n{written}"),
            }
        }
    }
}

/// Any image bytes through every image reader: colour, scalar map, PFM.
fn image(data: &[u8]) {
    let l = limits();
    if let Ok(img) = decode_color_with(data, "fuzz", &l) {
        let n = img.width as u64 * img.height as u64;
        assert!(n <= l.image_pixels && img.pixels.len() as u64 == n);
    }
    if let Ok(map) = decode_scalar_map_with(data, "fuzz", &MapEncoding::default(), &l) {
        let n = map.width as u64 * map.height as u64;
        assert!(n <= l.image_pixels && map.values.len() as u64 == n);
        assert!(
            map.values
                .iter()
                .all(|v| v.is_finite() || *v == f32::INFINITY)
        );
    }
    if let Ok(f) = decode_pfm_with(data, "fuzz", &l) {
        let n = f.width as u64 * f.height as u64;
        assert!(n <= l.image_pixels && f.data.len() as u64 == n * f.channels as u64);
    }
}

/// PNG input (the image readers; seeds are PNGs).
pub fn png(data: &[u8]) {
    image(data)
}

/// JPEG input (the image readers; seeds are JPEGs).
pub fn jpeg(data: &[u8]) {
    image(data)
}

/// PFM input (the image readers; seeds are PFMs).
pub fn pfm(data: &[u8]) {
    image(data)
}

/// A glTF (`.gltf` JSON or `.glb`) with embedded buffers; external files resolve in a folder
/// that does not exist, so nothing outside the input is read.
pub fn gltf(data: &[u8]) {
    let l = limits();
    let base = Path::new("fuzz-no-such-folder");
    if let Ok(m) = Model::from_slice_with(data, base, Path::new("fuzz.gltf"), &l) {
        assert!(m.vertex_count() as u64 <= l.gltf_vertices);
    }
}

/// A video clip description (`clip.ron`).
pub fn clip(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let _ = VideoDescription::parse(&text, Path::new("fuzz.ron"));
}
