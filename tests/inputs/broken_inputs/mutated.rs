//! Mutated inputs: every reader returns, never panics, never allocates past the limits.

use super::*;
use bevy_layered_ibr::io::{MapEncoding, decode_scalar_map_with};
use bevy_layered_ibr::layer::video::VideoDescription;
use proptest::prelude::*;

/// Small limits, so that a mutated header that passes them still decodes quickly.
fn small() -> Limits {
    Limits {
        image_pixels: 1 << 16,
        image_bytes: 1 << 22,
        gltf_vertices: 1 << 16,
        gltf_indices: 1 << 16,
        gltf_accessor_elements: 1 << 16,
        texture_pixels: 1 << 16,
        ..Limits::default()
    }
}

/// `bytes` with each `(position, value)` written over it (positions wrap), cut to at most
/// `keep` bytes.
fn mutate(mut bytes: Vec<u8>, edits: &[(usize, u8)], keep: usize) -> Vec<u8> {
    if !bytes.is_empty() {
        for &(i, v) in edits {
            let n = bytes.len();
            bytes[i % n] = v;
        }
    }
    bytes.truncate(keep);
    bytes
}

fn png() -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbaImage::from_fn(9, 7, |x, y| {
        image::Rgba([x as u8 * 20, y as u8 * 30, 7, 200])
    })
    .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
    .unwrap();
    out
}

fn jpeg() -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::from_fn(16, 9, |x, y| image::Rgb([x as u8 * 9, y as u8 * 20, 99]))
        .write_to(
            &mut std::io::Cursor::new(&mut out),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    out
}

fn pfm() -> Vec<u8> {
    encode_pfm(&FloatImage::new(5, 3, 1, (0..15).map(|v| v as f32).collect()).unwrap())
}

const SCENE: &str = r#"(
layers: [
    (name: "bg", source: CutOut((image: "bg.png", depth: 3.0, focal: 20.0))),
    (name: "c", source: CutOut((image: "c.png", depth: 2.0)), pose: (translation: (0.1, 0.0, 0.0), rotation_deg: (0.0, 10.0, 0.0), scale: 0.5), pivot: (0.0, 0.0, 2.0)),
],
camera_path: (keyframes: [(position: (0.0, 0.0, 0.0), frames: 3), (position: (0.1, 0.0, 0.0))], size: (64, 48)),
)"#;

const CLIP: &str = r#"(frame_rate: 10.0, intrinsics: (focal: 4.0, principal: (2.0, 2.0)), depth: (kind: Depth, scale: 0.001, invalid: Some(0)), frames: [(color: "c.png", depth: "d.png", camera: LookAt(eye: (0.0, 0.0, -2.0), target: (0.0, 0.0, 0.0), down: (0.0, 1.0, 0.0)))])"#;

fn gltf() -> String {
    let data: String = {
        const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut bytes = triangle_bytes();
        bytes.extend_from_slice(&[0, 0, 1, 0, 2, 0]);
        bytes
            .chunks(3)
            .flat_map(|c| {
                let n = (c[0] as u32) << 16 | (c[1] as u32) << 8 | c[2] as u32;
                (0..4).map(move |k| T[(n >> (18 - 6 * k) & 63) as usize] as char)
            })
            .collect()
    };
    gltf_text(
        &format!(r#"{{"byteLength":42,"uri":"data:application/octet-stream;base64,{data}"}}"#),
        &format!(
            r#"{TRIANGLE_ACCESSOR},{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}"#
        ),
        r#"{"buffer":0,"byteLength":36},{"buffer":0,"byteOffset":36,"byteLength":6}"#,
    )
    .replace(
        r#"{"attributes":{"POSITION":0}}"#,
        r#"{"attributes":{"POSITION":0},"indices":1,"mode":4}"#,
    )
}

fn edits() -> impl Strategy<Value = (Vec<(usize, u8)>, usize)> {
    (
        proptest::collection::vec((any::<usize>(), any::<u8>()), 0..12),
        any::<usize>(),
    )
}

proptest! {
    // 400 cases a target in `cargo test`; a longer run:
    // BROKEN_INPUT_CASES=20000 cargo test --release --test inputs broken_inputs::mutated
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("BROKEN_INPUT_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(400)
    ))]

    #[test]
    fn images_and_maps((e, keep) in edits(), which in 0..3usize) {
        let original = [png(), jpeg(), pfm()][which].clone();
        let keep = keep % (original.len() + 8);
        let bytes = mutate(original, &e, keep);
        let limits = small();
        if let Ok(img) = decode_color_with(&bytes, "m", &limits) {
            prop_assert!(img.width as u64 * img.height as u64 <= limits.image_pixels);
        }
        if let Ok(map) = decode_scalar_map_with(&bytes, "m", &MapEncoding::default(), &limits) {
            prop_assert!(map.width as u64 * map.height as u64 <= limits.image_pixels);
        }
        let _ = decode_pfm_with(&bytes, "m", &limits);
    }

    #[test]
    fn scene_and_clip_text((e, keep) in edits(), which in 0..2usize) {
        let original = [SCENE, CLIP][which].as_bytes().to_vec();
        let keep = keep % (original.len() + 8);
        let text = String::from_utf8_lossy(&mutate(original, &e, keep)).into_owned();
        if which == 0 {
            if let Ok(scene) = SceneDescription::parse_with(&text, "m.ron", "", &small()) {
                // A scene that validates has frames and a size within the limits.
                prop_assert!(scene.camera_path.frame_count_u64() <= Limits::default().path_frames);
                let _ = scene.to_ron();
            }
        } else {
            let _ = VideoDescription::parse(&text, Path::new("m.ron"));
        }
    }

    #[test]
    fn gltf_documents((e, keep) in edits()) {
        let original = gltf().into_bytes();
        let keep = keep % (original.len() + 8);
        let bytes = mutate(original, &e, keep);
        if let Ok(m) = Model::from_slice_with(&bytes, Path::new(""), Path::new("m.gltf"), &small()) {
            prop_assert!(m.vertex_count() as u64 <= small().gltf_vertices);
        }
    }
}

#[test]
fn the_unmutated_inputs_are_accepted() {
    let limits = small();
    assert_eq!(decode_color_with(&png(), "p", &limits).unwrap().width, 9);
    assert_eq!(decode_color_with(&jpeg(), "j", &limits).unwrap().width, 16);
    assert_eq!(decode_pfm_with(&pfm(), "f", &limits).unwrap().width, 5);
    assert_eq!(
        SceneDescription::parse_with(SCENE, "s", "", &limits)
            .unwrap()
            .frame_count(),
        4
    );
    assert_eq!(
        VideoDescription::parse(CLIP, Path::new("c"))
            .unwrap()
            .frames
            .len(),
        1
    );
    let m =
        Model::from_slice_with(gltf().as_bytes(), Path::new(""), Path::new("m"), &limits).unwrap();
    assert_eq!(m.triangle_count(), 1);
}
