//! Degenerate geometry that would draw nothing usable: depth maps at infinity, a second view
//! that no sample reaches, a camera that sees no layer.

use bevy_layered_ibr::camera::{Camera, Pose};
use bevy_layered_ibr::io::MAX_DEPTH;
use bevy_layered_ibr::view::{EnvironmentRenderer, ViewSettings};
use glam::{DMat3, DVec3};

use super::*;

const AT_INFINITY: &str = "every usable pixel of the 16x12 map gives a depth of 1e20 or more \
                           (at infinity): the layer would have no parallax and no position";

/// A one-layer scene in `dir`: a 16x12 depth-image background whose depth (or disparity) map
/// holds `values`, with `extra` inside its `DepthImage(..)` and `kind` in its depth map.
fn wall(dir: &Path, values: &[f32], kind: &str, extra: &str) -> PathBuf {
    write_rgba(&dir.join("c.png"), 16, 12);
    let img = FloatImage::new(16, 12, 1, values.to_vec()).unwrap();
    std::fs::write(dir.join("d.pfm"), encode_pfm(&img)).unwrap();
    std::fs::write(dir.join("d2.pfm"), encode_pfm(&img)).unwrap();
    let text = format!(
        r#"(
    layers: [
        (name: "wall", source: DepthImage(color: "c.png", depth: (path: "d.pfm"{kind}), intrinsics: (focal: 20.0, principal: (8.0, 6.0)){extra})),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    let path = dir.join("scene.ron");
    std::fs::write(&path, text).unwrap();
    path
}

/// The background's error: the layer it names and the bad-file error inside.
fn background_failure(scene: &Path) -> (String, PathBuf, String) {
    match SceneDescription::load(scene).unwrap().build_environment() {
        Err(IbrError::Layer { layer, source, .. }) => match &*source {
            IbrError::BadFile { path, reason } => (layer, path.clone(), reason.clone()),
            other => panic!("expected a bad-file error, got {other}"),
        },
        Err(other) => panic!("expected the background's error, got {other}"),
        Ok(_) => panic!("the scene built"),
    }
}

#[test]
fn a_depth_map_at_infinity_is_an_error_naming_the_layer_the_view_and_the_file() {
    let dir = scratch("infinity");
    let bg = "layer 0 (background \"wall\")".to_string();
    for far in [3e38f32, 1e30, MAX_DEPTH] {
        let scene = wall(&dir, &[far; 192], "", "");
        assert_eq!(
            background_failure(&scene),
            (
                bg.clone(),
                dir.join("d.pfm"),
                format!("view 1: {AT_INFINITY}")
            ),
            "{far}"
        );
    }
    // The second view's own depth map, the first one usable.
    let second = r#", second_view: (color: "c.png", camera: (position: (0.1, 0.0, 0.0)), depth: (path: "d2.pfm"))"#;
    let scene = wall(&dir, &[4.0; 192], "", second);
    let img = FloatImage::new(16, 12, 1, vec![3e38; 192]).unwrap();
    std::fs::write(dir.join("d2.pfm"), encode_pfm(&img)).unwrap();
    assert_eq!(
        background_failure(&scene),
        (
            bg.clone(),
            dir.join("d2.pfm"),
            format!("view 2: {AT_INFINITY}")
        )
    );
    // A disparity so large that every point sits at the first camera's centre: nothing lands
    // in the rectified second view.
    let scene = wall(
        &dir,
        &[3e38; 192],
        ", kind: Disparity(baseline: 0.1, doffs: 0.0)",
        r#", second_view: (color: "c.png")"#,
    );
    assert_eq!(
        background_failure(&scene),
        (
            bg,
            dir.join("d.pfm"),
            format!(
                "view 2 ({}): no pixel of this map puts a sample in front of the second camera \
                 and inside its image",
                dir.join("c.png").display()
            )
        )
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn far_pixels_beside_usable_ones_are_drawn_at_the_largest_depth() {
    let dir = scratch("far-half");
    // The left half at 4 units, the right half at 3e38 (a sky written as "very far").
    let values: Vec<f32> = (0..192)
        .map(|i| if i % 16 < 8 { 4.0 } else { 3e38 })
        .collect();
    let built = SceneDescription::load(wall(&dir, &values, "", ""))
        .unwrap()
        .build_environment()
        .unwrap();
    let env = &built.environment;
    let reference = env.reference_cameras()[0];
    let mut r = EnvironmentRenderer::new();
    r.render(env, &reference, 16, 12, &ViewSettings::default())
        .unwrap();
    // From the reference camera every pixel is its own sample: the far half too, at MAX_DEPTH
    // (it would overflow the transfer's f32 products at 3e38 and land nowhere).
    assert_eq!(r.stats().render.covered, 192);
    for (i, d) in r.output().frame.depth.iter().enumerate() {
        let want = if i % 16 < 8 { 4.0 } else { MAX_DEPTH };
        assert!(
            (d / want - 1.0).abs() < 1e-5,
            "pixel {i}: depth {d}, want {want}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_camera_that_sees_nothing_is_reported_not_drawn_as_an_empty_frame() {
    let dir = scratch("sees-nothing");
    let built = SceneDescription::load(wall(&dir, &[4.0; 192], "", ""))
        .unwrap()
        .build_environment()
        .unwrap();
    let env = &built.environment;
    let k = env.reference_cameras()[0].intrinsics;
    let turned = |deg: f64| {
        Camera::new(
            k,
            Pose::new(DMat3::from_rotation_y(deg.to_radians()), DVec3::ZERO),
        )
    };
    let mut r = EnvironmentRenderer::new();
    // Facing the wall: seen, no warning.
    r.render(env, &turned(0.0), 16, 12, &ViewSettings::default())
        .unwrap();
    assert!(!r.stats().sees_nothing() && r.stats().warning().is_none());
    // Turned away (the wall behind the camera), or aside past the wall's edge: a warning, and
    // the counts say the whole frame is left empty.
    for deg in [180.0, 90.0] {
        r.render(env, &turned(deg), 16, 12, &ViewSettings::default())
            .unwrap();
        let s = r.stats();
        assert!(s.sees_nothing(), "{deg}: {s:?}");
        assert_eq!(
            s.warning(),
            Some(
                "the camera sees nothing: no sample of any layer lands in the view (it looks \
                 away from the layers, or they are behind it); the frame is only the background \
                 colour"
            )
        );
        assert_eq!((s.render.covered, s.render.empty), (0, 192), "{deg}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_video_frame_at_infinity_names_the_file_and_the_frame() {
    let dir = scratch("clip-infinity");
    write_rgba(&dir.join("c.png"), 4, 4);
    let img = FloatImage::new(4, 4, 1, vec![3e38; 16]).unwrap();
    std::fs::write(dir.join("far.pfm"), encode_pfm(&img)).unwrap();
    let path = dir.join("clip.ron");
    std::fs::write(
        &path,
        r#"(frame_rate: 10.0, intrinsics: (focal: 4.0, principal: (2.0, 2.0)), frames: [(color: "c.png", depth: "far.pfm")])"#,
    )
    .unwrap();
    let e = VideoClip::load(&path).unwrap().frame(0).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("frame 0")
            && text.contains(&format!(
                "{}: the frame's view: every usable pixel of the 4x4 map gives a depth of 1e20 or more (at infinity)",
                dir.join("far.pfm").display()
            )),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_mostly_invalid_depth_map_of_an_unrectified_pair_is_filled_in_one_pass_per_line() {
    use bevy_layered_ibr::camera::Intrinsics;
    use bevy_layered_ibr::layer::occlusion::{EpipolarLines, fill_occluded};
    use glam::DVec2;
    // A 1600x1000 map (1.6 megapixels) with two valid depths a row, such as a sparse scan or a
    // failed stereo match gives, for a view whose partner is turned and moved forward: the
    // epipole lies beside the image, so the lines are neither rows nor parallel. The plain
    // march from every pixel takes seconds here; the fill must finish and give every pixel
    // with colour a depth from its line's neighbours (the timing is in the report, not here).
    let (w, h) = (1600u32, 1000u32);
    let k = Intrinsics::new(1200.0, DVec2::new(800.0, 500.0));
    let view = Camera::new(k, Pose::IDENTITY);
    let turn = DMat3::from_rotation_y(0.2);
    let other = Camera::new(k, Pose::from_center(turn, DVec3::new(0.3, 0.05, 0.4)));
    let lines = EpipolarLines::between(&view, &other, w, h).unwrap();
    let EpipolarLines::Through(e) = lines else {
        panic!("expected an epipole, got {lines:?}");
    };
    assert!(
        !(0.0..w as f64).contains(&e.x) || !(0.0..h as f64).contains(&e.y),
        "{e}"
    );
    let n = (w * h) as usize;
    let mut depth = vec![f32::NAN; n];
    let mut state = 0x5eed_u64;
    for y in 0..h as usize {
        for _ in 0..2 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let x = (state >> 33) as usize % w as usize;
            depth[y * w as usize + x] = 2.0 + (x % 7) as f32 * 0.25;
        }
    }
    let measured: Vec<bool> = depth.iter().map(|z| z.is_finite()).collect();
    let has_color = vec![true; n];
    let filled = fill_occluded(&mut depth, w, h, &has_color, lines, 1.05);
    let count = filled.iter().filter(|&&f| f).count();
    // Nearly every pixel has a neighbour along its line: only lines that pass beside every
    // valid pixel leave theirs empty.
    assert!(count > n * 3 / 4, "{count} of {n}");
    for i in 0..n {
        assert!(!(filled[i] && measured[i]), "pixel {i} had a depth");
        if filled[i] {
            // Between the nearest and the farthest depth given.
            assert!((2.0..=3.5).contains(&depth[i]), "pixel {i}: {}", depth[i]);
        } else if !measured[i] {
            assert!(depth[i].is_nan());
        }
    }
}
