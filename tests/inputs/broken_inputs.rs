//! A corpus of broken, huge and strange inputs, each with the error it must give: limits checked
//! from headers before anything large is allocated, special files refused before they are opened,
//! paths kept inside the scene's folder, degenerate input reported instead of drawn as nothing.
//!
//! Every file is made by the test itself (small PNG, JPEG, PFM, glTF and RON files, FIFOs), in a
//! scratch folder of its own; `/dev/zero` stands for an endless file.

use std::path::{Path, PathBuf};

use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::io::{
    FloatImage, decode_color, decode_color_with, decode_pfm_with, encode_pfm, load_color,
    probe_image, write_png_rgba,
};
use bevy_layered_ibr::layer::model::Model;
use bevy_layered_ibr::layer::video::VideoClip;
use bevy_layered_ibr::limits::{FileAccess, Limits, read_regular_file};
use bevy_layered_ibr::scene::SceneDescription;

/// A fresh folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-broken-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The limit error's file, setting and value (inside the layer that failed, if named); anything
/// else fails the test.
fn limit(e: IbrError) -> (PathBuf, &'static str, u64, u64) {
    match e.innermost() {
        IbrError::Limit {
            file,
            setting,
            value,
            limit,
            ..
        } => (file.clone(), setting, *value, *limit),
        other => panic!("expected a limit error, got {other}"),
    }
}

/// The bad-file error's file and reason (inside the layer that failed, if named).
fn bad_file(e: &IbrError) -> (&Path, &str) {
    match e.innermost() {
        IbrError::BadFile { path, reason } => (path, reason),
        other => panic!("expected a bad-file error, got {other}"),
    }
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn push_chunk(png: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    png.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = png.len();
    png.extend_from_slice(kind);
    png.extend_from_slice(data);
    let crc = crc32(&png[start..]);
    png.extend_from_slice(&crc.to_be_bytes());
}

/// A PNG whose header says `w`x`h` at `bit_depth` and `color_type`, followed by `idat` bytes of
/// image data (not a valid stream: the header is all that is read before the limits refuse it).
fn png_header(w: u32, h: u32, bit_depth: u8, color_type: u8, idat: usize) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[bit_depth, color_type, 0, 0, 0]);
    push_chunk(&mut png, b"IHDR", &ihdr);
    if color_type == 3 {
        push_chunk(&mut png, b"PLTE", &[0, 0, 0, 255, 255, 255]);
    }
    // A valid empty zlib stream, padded: enough compressed bytes for the plausibility check.
    let mut data = vec![0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01];
    data.resize(idat.max(8), 0);
    push_chunk(&mut png, b"IDAT", &data);
    push_chunk(&mut png, b"IEND", &[]);
    png
}

fn write_rgba(path: &Path, w: u32, h: u32) {
    let pixels: Vec<[u8; 4]> = (0..w * h)
        .map(|i| [(i * 7) as u8, (i * 3) as u8, 90, 255])
        .collect();
    write_png_rgba(path, w, h, &pixels).unwrap();
}

/// A scene file in `dir` with a cut-out background read from `background` and `extra` layers.
fn write_scene(dir: &Path, background: &str, extra: &str) -> PathBuf {
    let text = format!(
        r#"(
    layers: [
        (name: "bg", source: CutOut((image: "{background}", depth: 3.0, focal: 20.0))),
        {extra}
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    let path = dir.join("scene.ron");
    std::fs::write(&path, text).unwrap();
    path
}

// ---- Images: limits from the header, per format -------------------------------------------

#[test]
fn a_one_bit_png_of_16384_squared_is_refused_from_its_header() {
    // The issue's bomb: 55 KB of 1-bit data claiming 268 million pixels.
    let png = png_header(16384, 16384, 1, 0, 56_000);
    let (file, setting, value, lim) = limit(decode_color(&png, "bomb.png").unwrap_err());
    assert_eq!(
        (file.as_path(), setting, value),
        (Path::new("bomb.png"), "image_pixels", 16384 * 16384)
    );
    assert_eq!(lim, Limits::default().image_pixels);
}

#[test]
fn decoded_memory_counts_the_bit_depth_and_palette_expansion() {
    let (w, h) = (512u32, 512u32);
    let px = (w * h) as u64;
    // Decoder bytes per pixel + the 8 bytes of the kept copies.
    for (depth, ct, per_pixel) in [(1, 0, 1 + 8), (8, 3, 4 + 8), (16, 6, 8 + 8), (16, 0, 2 + 8)] {
        let png = png_header(w, h, depth, ct, 64);
        let header = probe_image(&png, "p.png", &Limits::default()).unwrap();
        assert_eq!(
            header.decoded_bytes,
            px * per_pixel,
            "depth {depth} type {ct}"
        );
        // One byte less than that is refused, with the size it needs.
        let tight = Limits {
            image_bytes: px * per_pixel - 1,
            ..Limits::default()
        };
        let (_, setting, value, _) = limit(decode_color_with(&png, "p.png", &tight).unwrap_err());
        assert_eq!((setting, value), ("image_bytes", px * per_pixel));
    }
}

#[test]
fn a_jpeg_claiming_11000_squared_is_refused_before_decoding() {
    // A real 8x8 JPEG whose frame header is edited to claim 11000x11000.
    let mut jpeg = Vec::new();
    image::RgbImage::from_pixel(8, 8, image::Rgb([120, 120, 120]))
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    let sof = jpeg
        .windows(2)
        .position(|m| m == [0xff, 0xc0])
        .expect("a baseline frame header");
    jpeg[sof + 5..sof + 7].copy_from_slice(&11000u16.to_be_bytes());
    jpeg[sof + 7..sof + 9].copy_from_slice(&11000u16.to_be_bytes());
    let (file, setting, value, _) = limit(decode_color(&jpeg, "grey.jpg").unwrap_err());
    assert_eq!(
        (file.as_path(), setting, value),
        (Path::new("grey.jpg"), "image_pixels", 11000 * 11000)
    );
}

#[test]
fn a_pfm_over_the_pixel_limit_is_refused_and_a_truncated_one_named_as_such() {
    let img = FloatImage::new(100, 50, 1, vec![1.0; 5000]).unwrap();
    let bytes = encode_pfm(&img);
    let tight = Limits {
        image_pixels: 4999,
        ..Limits::default()
    };
    let (_, setting, value, _) = limit(decode_pfm_with(&bytes, "d.pfm", &tight).unwrap_err());
    assert_eq!((setting, value), ("image_pixels", 5000));
    assert_eq!(
        decode_pfm_with(&bytes, "d.pfm", &Limits::default()).unwrap(),
        img
    );
    let e = decode_pfm_with(&bytes[..bytes.len() - 1], "d.pfm", &tight).unwrap_err();
    assert!(bad_file(&e).1.contains("truncated"), "{e}");
}

// ---- Special files and byte caps ---------------------------------------------------------

#[cfg(unix)]
#[test]
fn devices_fifos_and_directories_are_refused_before_reading() {
    let dir = scratch("special");
    let fifo = dir.join("pipe.png");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    // Each returns at once (a FIFO's open would block forever; /dev/zero never ends).
    for (path, kind) in [
        (fifo.as_path(), "FIFO"),
        (Path::new("/dev/zero"), "character device"),
        (Path::new("/dev/urandom"), "character device"),
        (dir.as_path(), "directory"),
    ] {
        let e = load_color(path).unwrap_err();
        let (p, reason) = bad_file(&e);
        assert_eq!(p, path);
        assert!(reason.contains(kind), "{path:?}: {reason}");
    }
    // The same through a scene, for the background and for a glTF model and a video clip.
    write_rgba(&dir.join("bg.png"), 8, 8);
    std::os::unix::fs::symlink("/dev/zero", dir.join("zero.glb")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", dir.join("zero.ron")).unwrap();
    let scene = write_scene(
        &dir,
        "pipe.png",
        r#"(name: "m", source: Model((path: "zero.glb"))), (name: "v", source: Video((clip: "zero.ron")))"#,
    );
    // The links point out of the scene's folder: refused as such, unless /dev is allowed, and
    // then refused as devices.
    let linked = SceneDescription::load(&scene).unwrap();
    for i in [1, 2] {
        let e = linked.layer_source(i).err().unwrap();
        assert!(e.to_string().contains("symbolic link to /dev/zero"), "{e}");
    }
    let limits = Limits {
        files: FileAccess {
            roots: vec!["/dev".into()],
            absolute: false,
        },
        ..Limits::default()
    };
    let scene = SceneDescription::load_with(&scene, &limits).unwrap();
    let e = scene.build_environment().unwrap_err();
    assert!(e.to_string().contains("FIFO"), "{e}");
    for i in [1, 2] {
        let e = scene.layer_source(i).err().unwrap();
        assert!(e.to_string().contains("character device"), "{e}");
    }
    let e = SceneDescription::load(&fifo).unwrap_err();
    assert!(e.to_string().contains("FIFO"), "{e}");
    let e = Model::load("/dev/zero").unwrap_err();
    assert!(e.to_string().contains("character device"), "{e}");
    let e = VideoClip::load(&fifo).unwrap_err();
    assert!(e.to_string().contains("FIFO"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_file_over_the_byte_cap_is_refused() {
    let dir = scratch("bytes");
    let path = dir.join("bg.png");
    write_rgba(&path, 32, 32);
    let size = std::fs::metadata(&path).unwrap().len();
    let (file, setting, value, lim) = limit(read_regular_file(&path, size - 1).unwrap_err());
    assert_eq!(
        (file, setting, value, lim),
        (path.clone(), "file_bytes", size, size - 1)
    );
    // Through a scene whose limits say so.
    let scene_path = write_scene(&dir, "bg.png", "");
    let limits = Limits {
        file_bytes: size - 1,
        ..Limits::default()
    };
    let scene = SceneDescription::load_with(&scene_path, &limits).unwrap();
    let (file, setting, ..) = limit(scene.build_environment().unwrap_err());
    assert_eq!((file, setting), (path, "file_bytes"));
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---- Paths -------------------------------------------------------------------------------

#[test]
fn scene_paths_stay_inside_the_scene_folder_unless_allowed() {
    let root = scratch("paths");
    let dir = root.join("scene");
    std::fs::create_dir_all(&dir).unwrap();
    write_rgba(&root.join("outside.png"), 8, 8);
    let outside = root.join("outside.png");
    for (name, file) in [
        ("dots", "../outside.png".to_string()),
        ("deep", "a/../../outside.png".to_string()),
        ("absolute", outside.display().to_string()),
    ] {
        let scene_path = write_scene(&dir, &file, "");
        let scene = SceneDescription::load(&scene_path).unwrap();
        let e = scene.build_environment().unwrap_err();
        let (p, reason) = bad_file(&e);
        assert_eq!(p, scene_path, "{name}: the error names the scene");
        assert!(reason.contains("outside.png"), "{name}: {reason}");
        // Allowed once the folder is a root (relative) or absolute paths are (absolute).
        let limits = Limits {
            files: FileAccess {
                roots: vec![root.clone()],
                absolute: false,
            },
            ..Limits::default()
        };
        let scene = SceneDescription::load_with(&scene_path, &limits).unwrap();
        assert!(scene.build_environment().is_ok(), "{name}");
    }
    std::fs::remove_dir_all(&root).unwrap();
}

/// A glTF with one triangle whose buffer is `buffer_uri`, or the given accessor JSON instead.
fn gltf_text(buffer: &str, accessors: &str, views: &str) -> String {
    format!(
        r#"{{"asset":{{"version":"2.0"}},
"buffers":[{buffer}],
"bufferViews":[{views}],
"accessors":[{accessors}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
"nodes":[{{"mesh":0}}],"scenes":[{{"nodes":[0]}}],"scene":0}}"#
    )
}

/// 36 bytes: three vec3 positions of a triangle in front of the camera.
fn triangle_bytes() -> Vec<u8> {
    [0.0f32, 0.0, 2.0, 1.0, 0.0, 2.0, 0.0, 1.0, 2.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

const TRIANGLE_ACCESSOR: &str =
    r#"{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,2],"max":[1,1,2]}"#;
const TRIANGLE_VIEW: &str = r#"{"buffer":0,"byteLength":36}"#;

#[test]
fn gltf_buffer_uris_stay_inside_the_model_folder() {
    let root = scratch("gltf-paths");
    let dir = root.join("model");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(root.join("tri.bin"), triangle_bytes()).unwrap();
    std::fs::write(dir.join("tri.bin"), triangle_bytes()).unwrap();
    for (uri, ok) in [
        ("tri.bin", true),
        ("../tri.bin", false),
        ("a/../../tri.bin", false),
    ] {
        let text = gltf_text(
            &format!(r#"{{"byteLength":36,"uri":"{uri}"}}"#),
            TRIANGLE_ACCESSOR,
            TRIANGLE_VIEW,
        );
        let path = dir.join("m.gltf");
        std::fs::write(&path, text).unwrap();
        match Model::load(&path) {
            Ok(m) => assert!(ok && m.triangle_count() == 1, "{uri}"),
            Err(e) => {
                assert!(!ok, "{uri}: {e}");
                let (p, reason) = bad_file(&e);
                assert_eq!(p, path);
                assert!(reason.contains("leaves the folder"), "{reason}");
            }
        }
    }
    std::fs::remove_dir_all(&root).unwrap();
}

// ---- glTF counts ---------------------------------------------------------------------------

#[test]
fn a_sparse_accessor_of_four_billion_elements_is_refused_before_allocating() {
    // The issue's 579-byte file: count 4e9, no buffer view, a sparse block (it aborted with
    // "memory allocation of 48000000000 bytes failed").
    let data = "data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAAAAAA==";
    let text = gltf_text(
        &format!(r#"{{"byteLength":16,"uri":"{data}"}}"#),
        r#"{"componentType":5126,"count":4000000000,"type":"VEC3","min":[0,0,0],"max":[1,1,1],
            "sparse":{"count":1,"indices":{"bufferView":0,"componentType":5125},"values":{"bufferView":1}}}"#,
        r#"{"buffer":0,"byteLength":4},{"buffer":0,"byteOffset":4,"byteLength":12}"#,
    );
    assert!(text.len() < 1000);
    let source = Path::new("sparse.gltf");
    let e = Model::from_slice(text.as_bytes(), Path::new(""), source).unwrap_err();
    let (file, setting, value, _) = limit(e);
    assert_eq!(file, source);
    assert!(
        setting == "gltf_vertices" || setting == "gltf_accessor_elements",
        "{setting}"
    );
    assert_eq!(value, 4_000_000_000);
    // A TEXCOORD-like accessor that is not the position is caught by the element limit.
    let tight = Limits {
        gltf_vertices: u64::MAX,
        ..Limits::default()
    };
    let e = Model::from_slice_with(text.as_bytes(), Path::new(""), source, &tight).unwrap_err();
    assert_eq!(limit(e).1, "gltf_accessor_elements");
}

#[test]
fn a_position_attribute_naming_a_missing_accessor_is_an_error_not_a_panic() {
    // Found by the mutation tests below: gltf-json 1.4's validation indexed the accessors with
    // it and panicked.
    let text = gltf_text(
        r#"{"byteLength":36,"uri":"data:application/octet-stream;base64,AAAA"}"#,
        TRIANGLE_ACCESSOR,
        TRIANGLE_VIEW,
    )
    .replace(r#""POSITION":0"#, r#""POSITION":7"#);
    let e = Model::from_slice(text.as_bytes(), Path::new(""), Path::new("p.gltf")).unwrap_err();
    let (p, reason) = bad_file(&e);
    assert_eq!(p, Path::new("p.gltf"));
    assert!(
        reason.contains("accessor 7, which does not exist"),
        "{reason}"
    );
}

#[test]
fn gltf_vertex_index_and_texture_limits_apply() {
    let b64 = |bytes: &[u8]| {
        // Base64 by hand (the crate decodes it; the test only needs to encode 36 bytes).
        const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = String::new();
        for c in bytes.chunks(3) {
            let n = (c[0] as u32) << 16
                | (*c.get(1).unwrap_or(&0) as u32) << 8
                | *c.get(2).unwrap_or(&0) as u32;
            for k in 0..4 {
                if k <= c.len() {
                    s.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
                } else {
                    s.push('=');
                }
            }
        }
        s
    };
    let mut bytes = triangle_bytes();
    bytes.extend_from_slice(&[0, 0, 1, 0, 2, 0]);
    let buffer = format!(
        r#"{{"byteLength":{},"uri":"data:application/octet-stream;base64,{}"}}"#,
        bytes.len(),
        b64(&bytes)
    );
    let text = gltf_text(
        &buffer,
        &format!(
            r#"{TRIANGLE_ACCESSOR},{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}"#
        ),
        r#"{"buffer":0,"byteLength":36},{"buffer":0,"byteOffset":36,"byteLength":6}"#,
    )
    .replace(
        r#"{"attributes":{"POSITION":0}}"#,
        r#"{"attributes":{"POSITION":0},"indices":1}"#,
    );
    let src = Path::new("t.gltf");
    let m = Model::from_slice(text.as_bytes(), Path::new(""), src).unwrap();
    assert_eq!(m.triangle_count(), 1);
    let with = |f: &dyn Fn(&mut Limits)| {
        let mut l = Limits::default();
        f(&mut l);
        Model::from_slice_with(text.as_bytes(), Path::new(""), src, &l)
    };
    let (_, s, v, _) = limit(with(&|l| l.gltf_vertices = 2).unwrap_err());
    assert_eq!((s, v), ("gltf_vertices", 3));
    let (_, s, v, _) = limit(with(&|l| l.gltf_indices = 2).unwrap_err());
    assert_eq!((s, v), ("gltf_indices", 3));
    let (_, s, v, _) = limit(with(&|l| l.gltf_accessor_elements = 2).unwrap_err());
    assert_eq!((s, v), ("gltf_accessor_elements", 3));
}

// ---- Scene-wide limits ---------------------------------------------------------------------

#[test]
fn layer_and_scene_pixel_budgets_count_every_image_read() {
    let dir = scratch("budget");
    write_rgba(&dir.join("bg.png"), 16, 16);
    write_rgba(&dir.join("c.png"), 16, 8);
    let cutout = r#"(name: "c", source: CutOut((image: "c.png", depth: 2.0)))"#;
    let four = [cutout; 4].join(", ");
    let scene_path = write_scene(&dir, "bg.png", &four);
    // Room for the background and two cut-outs: the third and fourth fail, the rest builds.
    let limits = Limits {
        scene_pixels: 256 + 2 * 128,
        ..Limits::default()
    };
    let scene = SceneDescription::load_with(&scene_path, &limits).unwrap();
    let built = scene.build_environment().unwrap();
    let failed: Vec<usize> = built.failures.iter().map(|f| f.index).collect();
    assert_eq!(failed, vec![3, 4]);
    for f in &built.failures {
        // The layer's error, with the limit inside.
        let IbrError::Layer { layer, source, .. } = &*f.error else {
            panic!("{f}");
        };
        assert_eq!(*layer, format!("layer {} (\"c\")", f.index));
        let IbrError::Limit {
            file,
            setting,
            value,
            ..
        } = &**source
        else {
            panic!("{f}");
        };
        assert_eq!(
            (file.as_path(), *setting, *value),
            (dir.join("c.png").as_path(), "scene_pixels", 256 + 3 * 128)
        );
    }
    // A mask counts for its layer too: image and mask of 128 pixels each over a layer
    // limit of 200.
    let masked = r#"(name: "m", source: CutOut((image: "c.png", mask: "c.png", depth: 2.0)))"#;
    let scene_path = write_scene(&dir, "bg.png", masked);
    let limits = Limits {
        layer_pixels: 256,
        ..Limits::default()
    };
    let scene = SceneDescription::load_with(&scene_path, &limits).unwrap();
    assert!(scene.layer_source(1).is_ok());
    let limits = Limits {
        layer_pixels: 200,
        ..Limits::default()
    };
    let scene = SceneDescription::load_with(&scene_path, &limits).unwrap();
    let (_, s, v, _) = limit(scene.layer_source(1).err().unwrap());
    assert_eq!((s, v), ("layer_pixels", 256));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn layer_counts_frame_counts_and_output_sizes_are_limited() {
    let dir = scratch("counts");
    write_rgba(&dir.join("bg.png"), 8, 8);
    let cutout = r#"(name: "c", source: CutOut((image: "bg.png", depth: 2.0)))"#;
    let scene_path = write_scene(&dir, "bg.png", &[cutout; 3].join(", "));
    let limits = Limits {
        scene_layers: 3,
        ..Limits::default()
    };
    let (file, s, v, _) = limit(SceneDescription::load_with(&scene_path, &limits).unwrap_err());
    assert_eq!((file, s, v), (scene_path.clone(), "scene_layers", 4));

    // Frame counts that used to saturate at u32::MAX.
    let text = std::fs::read_to_string(&scene_path).unwrap().replace(
        "keyframes: [(position: (0.0, 0.0, 0.0))]",
        "keyframes: [(position: (0.0, 0.0, 0.0), frames: 4294967295), (position: (1.0, 0.0, 0.0), frames: 4294967295)], looped: true",
    );
    let e = SceneDescription::parse(&text, "t.ron", &dir).unwrap_err();
    let (_, s, v, _) = limit(e);
    assert_eq!((s, v), ("path_frames", 2 * 4294967295));

    // An output size of 16384x16384 (`--size`) and the same in a scene's camera path.
    let (file, s, v, _) = limit(
        Limits::default()
            .check_output(Path::new("--size"), 16384, 16384)
            .unwrap_err(),
    );
    assert_eq!(
        (file.as_path(), s, v),
        (Path::new("--size"), "output_pixels", 16384 * 16384)
    );
    let text = std::fs::read_to_string(&scene_path)
        .unwrap()
        .replace("keyframes:", "size: (16384, 16384), keyframes:");
    let (_, s, _, _) = limit(SceneDescription::parse(&text, "t.ron", &dir).unwrap_err());
    assert_eq!(s, "output_pixels");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_clip_with_more_frames_than_allowed_is_refused() {
    let dir = scratch("clip");
    write_rgba(&dir.join("c.png"), 4, 4);
    let img = FloatImage::new(4, 4, 1, vec![2.0; 16]).unwrap();
    std::fs::write(dir.join("d.pfm"), encode_pfm(&img)).unwrap();
    let frame = r#"(color: "c.png", depth: "d.pfm")"#;
    let text = format!(
        "(frame_rate: 10.0, intrinsics: (focal: 4.0, principal: (2.0, 2.0)), frames: [{}])",
        [frame; 3].join(", ")
    );
    let path = dir.join("clip.ron");
    std::fs::write(&path, text).unwrap();
    assert_eq!(VideoClip::load(&path).unwrap().frame_count(), 3);
    let limits = Limits {
        clip_frames: 2,
        ..Limits::default()
    };
    let (file, s, v, _) = limit(VideoClip::load_with(&path, &limits).unwrap_err());
    assert_eq!((file, s, v), (path.clone(), "clip_frames", 3));
    // A frame file outside the clip's folder.
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replacen("\"c.png\"", "\"../c.png\"", 1);
    std::fs::write(&path, text).unwrap();
    let e = VideoClip::load(&path).unwrap_err();
    assert!(e.to_string().contains("leaves the folder"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---- Degenerate input: an error naming layer, file and field, never an empty frame --------

/// A one-layer scene whose background is a 6x4 depth image with `depth` values everywhere.
fn depth_scene(dir: &Path, depth: f32, intrinsics: &str, pose: &str) -> PathBuf {
    write_rgba(&dir.join("c.png"), 6, 4);
    let img = FloatImage::new(6, 4, 1, vec![depth; 24]).unwrap();
    std::fs::write(dir.join("d.pfm"), encode_pfm(&img)).unwrap();
    let text = format!(
        r#"(
    layers: [
        (name: "wall", source: DepthImage(color: "c.png", depth: (path: "d.pfm"), intrinsics: {intrinsics})),
        (name: "card", source: CutOut((image: "c.png", depth: 2.0)){pose}),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    let path = dir.join("scene.ron");
    std::fs::write(&path, text).unwrap();
    path
}

const K: &str = "(focal: 5.0, principal: (3.0, 2.0))";

#[test]
fn a_background_without_a_usable_depth_is_an_error_naming_its_file() {
    let dir = scratch("no-depth");
    for depth in [f32::NAN, 0.0, -2.0, f32::INFINITY] {
        let scene = SceneDescription::load(depth_scene(&dir, depth, K, "")).unwrap();
        let e = scene.build_environment().unwrap_err();
        let text = e.to_string();
        assert!(text.contains("d.pfm"), "{depth}: {text}");
        assert!(text.contains("would draw nothing"), "{depth}: {text}");
    }
    // The same scene with a usable depth builds and draws both layers.
    let scene = SceneDescription::load(depth_scene(&dir, 4.0, K, "")).unwrap();
    let built = scene.build_environment().unwrap();
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn meaningless_focal_lengths_and_rotations_name_the_layer_and_the_field() {
    let dir = scratch("numbers");
    for (focal, field) in [
        ("1e-300", "intrinsics.focal"),
        ("1e300", "intrinsics.focal"),
    ] {
        let k = format!("(focal: {focal}, principal: (3.0, 2.0))");
        let e = SceneDescription::load(depth_scene(&dir, 4.0, &k, "")).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("layer 0 (background \"wall\")") && text.contains(field),
            "{text}"
        );
    }
    let e = SceneDescription::load(depth_scene(
        &dir,
        4.0,
        K,
        ", pose: (rotation_deg: (0.0, 1e308, 0.0))",
    ))
    .unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("layer 1 (\"card\")") && text.contains("pose.rotation_deg"),
        "{text}"
    );
    let path = depth_scene(&dir, 4.0, K, "");
    let text = std::fs::read_to_string(&path).unwrap().replace(
        "(position: (0.0, 0.0, 0.0))",
        "(position: (0.0, 0.0, 0.0), rotation_deg: (1e308, 0.0, 0.0))",
    );
    let e = SceneDescription::parse(&text, &path, &dir).unwrap_err();
    assert!(e.to_string().contains("keyframe 0 rotation_deg"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_video_frame_whose_depth_is_all_nan_names_the_file_and_the_cause() {
    let dir = scratch("clip-nan");
    write_rgba(&dir.join("c.png"), 4, 4);
    let img = FloatImage::new(4, 4, 1, vec![f32::NAN; 16]).unwrap();
    std::fs::write(dir.join("nan.pfm"), encode_pfm(&img)).unwrap();
    let path = dir.join("clip.ron");
    std::fs::write(
        &path,
        r#"(frame_rate: 10.0, intrinsics: (focal: 4.0, principal: (2.0, 2.0)), frames: [(color: "c.png", depth: "nan.pfm")])"#,
    )
    .unwrap();
    let clip = VideoClip::load(&path).unwrap();
    let e = clip.frame(0).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("nan.pfm")
            && text.contains("no pixel of the depth map")
            && text.contains("frame 0"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---- Mutated inputs: every reader returns, never panics, never allocates past the limits ----

mod mutated;

// ---- Symbolic links, photographs, the plugin's loader, the background's name --------------

mod paths;

mod degenerate;

mod links;

// ---- Fuzz regressions: every kept input through its fuzz target ----------------------------

#[test]
fn a_jpeg_that_panics_its_decoder_is_an_error_naming_the_file() {
    // Found by the fuzz target `jpeg`: zune-jpeg unwraps a None in its AVX2 IDCT.
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions/jpeg/zune-idct-avx2-unwrap.jpg");
    let bytes = std::fs::read(&path).unwrap();
    // The panic is in the decoder's AVX2 path; elsewhere the file may decode or fail otherwise.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        let e = decode_color(&bytes, &path).unwrap_err();
        let (p, reason) = bad_file(&e);
        assert_eq!(p, path);
        assert!(
            reason.starts_with("the Jpeg decoder failed on this corrupt file (it panicked: "),
            "{reason}"
        );
    }
    let _ = decode_color(&bytes, &path);
}

#[test]
fn a_gltf_image_without_a_source_is_a_bad_file() {
    // The fuzz finding kept in tests/fuzz_regressions/gltf: the image's `bufferView` misspelt,
    // and the same with the mimeType a buffer view needs removed instead.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/gltf");
    let bytes = std::fs::read(root.join("image-without-a-source.glb")).unwrap();
    let path = Path::new("box.glb");
    let e = Model::from_slice(&bytes, Path::new(""), path).unwrap_err();
    assert_eq!(
        bad_file(&e),
        (path, "image 0 has neither a uri nor a bufferView")
    );
    // Same length, so the GLB's chunk lengths still hold.
    let (from, to): (&[u8], &[u8]) = (
        b"\"bufferVIew\":3,\"mimeType\"",
        b"\"bufferView\":3,\"mimeTYpe\"",
    );
    let at = bytes.windows(from.len()).position(|w| w == from).unwrap();
    let mut fixed = bytes.clone();
    fixed[at..at + to.len()].copy_from_slice(to);
    let e = Model::from_slice(&fixed, Path::new(""), path).unwrap_err();
    assert_eq!(
        bad_file(&e),
        (path, "image 0 is in a bufferView but has no mimeType")
    );
}

#[test]
fn a_glb_whose_length_is_under_its_header_is_a_bad_file() {
    // The libFuzzer finding kept in tests/fuzz_regressions/gltf (gltf 1.4 subtracted the header
    // from that length unchecked).
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/gltf");
    let bytes = std::fs::read(root.join("glb-length-under-its-header.glb")).unwrap();
    let path = Path::new("x.glb");
    let e = Model::from_slice(&bytes, Path::new(""), path).unwrap_err();
    assert_eq!(
        bad_file(&e),
        (
            path,
            "GLB header length 0 is shorter than the 12-byte header"
        )
    );
}

#[path = "../../fuzz/src/targets.rs"]
mod fuzz_targets;

#[test]
fn fuzz_regression_inputs_run_through_their_targets() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    let mut ran = Vec::new();
    for (name, target) in fuzz_targets::TARGETS {
        let Ok(dir) = std::fs::read_dir(root.join(name)) else {
            continue;
        };
        let mut files: Vec<PathBuf> = dir.map(|e| e.unwrap().path()).collect();
        files.sort();
        for file in files {
            // No panic, no allocation past the targets' limits, no hang.
            target(&std::fs::read(&file).unwrap());
            ran.push(file);
        }
    }
    // The two kept so far, at least: a folder that went missing must not pass unnoticed.
    assert!(ran.len() >= 2, "{ran:?}");
}
