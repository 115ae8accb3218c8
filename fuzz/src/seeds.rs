//! Built-in seed inputs of each target, small valid files the mutations start from (the driver
//! writes them into `corpus/<target>/` beside the files kept there).

use std::io::Cursor;

use bevy_layered_ibr::io::{FloatImage, encode_pfm};

/// A scene with a cut-out background, a posed cut-out and a two-keyframe camera path.
pub const SCENE: &str = r#"(
    layers: [
        (name: "bg", source: CutOut((image: "bg.png", depth: 3.0, focal: 20.0))),
        (name: "c", source: CutOut((image: "c.png", depth: 2.0, profile: Bump)), pose: (translation: (0.1, 0.0, 0.0), rotation_deg: (0.0, 10.0, 0.0), scale: 0.5), pivot: (0.0, 0.0, 2.0)),
        (name: "d", source: DepthImage(color: "l.png", depth: (path: "d.pfm", kind: Disparity(baseline: 0.2, doffs: 3.0)), intrinsics: (focal: 50.0, principal: (8.0, 6.0)), second_view: (color: "r.png"))),
        (name: "m", source: Model((path: "m.glb"))),
        (name: "v", source: Video((clip: "clip.ron", frame: 1, looped: true))),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0), frames: 3), (position: (0.1, 0.0, 0.0), rotation_deg: (0.0, 5.0, 0.0))], size: (64, 48), looped: true),
)"#;

/// A clip of two frames with depth and cameras.
pub const CLIP: &str = r#"(frame_rate: 10.0, intrinsics: (focal: 4.0, principal: (2.0, 2.0)), depth: (kind: Depth, scale: 0.001, invalid: Some(0)), frames: [(color: "c.png", depth: "d.png", camera: LookAt(eye: (0.0, 0.0, -2.0), target: (0.0, 0.0, 0.0), down: (0.0, 1.0, 0.0))), (color: "c1.png", matte: "m1.png", depth: "d1.png")])"#;

/// A glTF with one indexed triangle in an embedded base64 buffer.
pub fn gltf() -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut bytes: Vec<u8> = [0.0f32, 0.0, 2.0, 1.0, 0.0, 2.0, 0.0, 1.0, 2.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    bytes.extend_from_slice(&[0, 0, 1, 0, 2, 0]);
    let data: String = bytes
        .chunks(3)
        .flat_map(|c| {
            let n = (c[0] as u32) << 16 | (c[1] as u32) << 8 | c[2] as u32;
            (0..4).map(move |k| T[(n >> (18 - 6 * k) & 63) as usize] as char)
        })
        .collect();
    format!(
        r#"{{"asset":{{"version":"2.0"}},
"buffers":[{{"byteLength":42,"uri":"data:application/octet-stream;base64,{data}"}}],
"bufferViews":[{{"buffer":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,2],"max":[1,1,2]}},{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1,"mode":4}}]}}],
"nodes":[{{"mesh":0,"translation":[0,0,1]}}],"scenes":[{{"nodes":[0]}}],"scene":0}}"#
    )
}

fn encode(img: &image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = Vec::new();
    // Encoding a small in-memory image into memory cannot fail.
    let _ = img.write_to(&mut Cursor::new(&mut out), format);
    out
}

/// The seeds of target `name` (none for an unknown name).
pub fn seeds(name: &str) -> Vec<Vec<u8>> {
    let rgba = image::DynamicImage::ImageRgba8(image::RgbaImage::from_fn(9, 7, |x, y| {
        image::Rgba([x as u8 * 20, y as u8 * 30, 7, 200])
    }));
    let grey16 = image::DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(6, 5, |x, y| {
        image::Luma([(x * 1000 + y * 7) as u16])
    }));
    let palette_like = image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(16, 3, |x, _| {
        image::Luma([if x % 2 == 0 { 0 } else { 255 }])
    }));
    let rgb = image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(16, 9, |x, y| {
        image::Rgb([x as u8 * 9, y as u8 * 20, 99])
    }));
    let pfm = |w: u32, h: u32, c: usize| {
        let n = (w * h) as usize * c;
        let data = (0..n)
            .map(|v| {
                if v % 7 == 3 {
                    f32::INFINITY
                } else {
                    v as f32 * 0.5
                }
            })
            .collect();
        // Sizes and counts are consistent by construction.
        FloatImage::new(w, h, c, data)
            .map(|f| encode_pfm(&f))
            .unwrap_or_default()
    };
    match name {
        "scene" => vec![SCENE.as_bytes().to_vec()],
        "clip" => vec![CLIP.as_bytes().to_vec()],
        "gltf" => vec![gltf().into_bytes()],
        "png" => vec![
            encode(&rgba, image::ImageFormat::Png),
            encode(&grey16, image::ImageFormat::Png),
            encode(&palette_like, image::ImageFormat::Png),
        ],
        "jpeg" => vec![
            encode(&rgb, image::ImageFormat::Jpeg),
            encode(&palette_like, image::ImageFormat::Jpeg),
        ],
        "pfm" => vec![pfm(5, 3, 1), pfm(2, 2, 3)],
        _ => vec![],
    }
}
