//! The RON scene description: parsing (with positions in errors), validation of bad numbers,
//! camera paths, and building the bundled scenes' reference views.

use std::path::Path;
use std::sync::Arc;

use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose};
use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::layer::depth::DepthKind;
use bevy_layered_ibr::scene::{
    CameraPath, Interpolation, Keyframe, LayerPose, LayerSourceDescription, SceneDescription,
    rotation_from_degrees,
};
use bevy_layered_ibr::view::EnvironmentRenderer;
use glam::{DMat3, DVec2, DVec3};

use crate::common::{assets, motorcycle};

/// A one-layer scene in memory whose file paths point into `assets/`.
fn scene_text(layer_extra: &str, depth_extra: &str, intrinsics: &str) -> String {
    let bike = motorcycle::depth_layer(
        "bike",
        "motorcycle",
        depth_extra,
        intrinsics,
        false,
        layer_extra,
    );
    format!(
        r#"(
    layers: [
        {bike},
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    )
}

const GOOD_K: &str = "(focal: 994.978, principal: (311.193, 254.877))";

fn parse(text: &str) -> Result<SceneDescription, IbrError> {
    SceneDescription::parse(text, "test.ron", assets())
}

/// The reason of an error about the scene as a whole (its syntax, its camera path).
fn scene_reason(r: Result<SceneDescription, IbrError>) -> String {
    match r {
        Err(IbrError::Scene { path, reason }) => {
            assert_eq!(path, Path::new("test.ron"));
            reason
        }
        other => panic!("expected a scene error, got {other:?}"),
    }
}

/// The cause inside an error about one layer of `test.ron`, checking that it names `layer`.
fn layer_cause<T: std::fmt::Debug>(r: Result<T, IbrError>, layer: &str) -> Arc<IbrError> {
    match r {
        Err(e) => layer_cause_of(&e, layer),
        Ok(v) => panic!("expected an error of {layer}, got {v:?}"),
    }
}

/// [`layer_cause`] of an error kept by reference (a scene's layer failure).
fn layer_cause_of(e: &IbrError, layer: &str) -> Arc<IbrError> {
    match e {
        IbrError::Layer {
            scene,
            layer: named,
            source,
        } => {
            assert_eq!(
                (scene.as_path(), named.as_str()),
                (Path::new("test.ron"), layer)
            );
            source.clone()
        }
        other => panic!("expected an error of {layer}, got {other:?}"),
    }
}

/// [`layer_cause`] of the background, "bike", as its message.
fn bike_reason(r: Result<SceneDescription, IbrError>) -> String {
    layer_cause(r, BIKE).to_string()
}

const BIKE: &str = "layer 0 (background \"bike\")";

#[test]
fn the_bundled_scene_builds_both_reference_views() {
    let scene = SceneDescription::load(assets().join("motorcycle.ron")).unwrap();
    assert_eq!(scene.layers.len(), 1);
    assert_eq!(scene.frame_count(), 48);
    let layers = scene.build_layers().unwrap();
    let views = &layers[0].views;
    assert_eq!(views.len(), 2);
    assert_eq!(
        (views[0].frame.width(), views[0].frame.height()),
        (741, 500)
    );
    // View 2 is the rectified right camera, one baseline along +x.
    assert!((views[1].camera.center() - DVec3::new(0.193001, 0.0, 0.0)).length() < 1e-12);
    // The path starts at the left camera and comes back to it.
    let p0 = scene.camera_path.pose_at(0);
    assert!((p0.center()).length() < 1e-12 && p0.rotation.abs_diff_eq(DMat3::IDENTITY, 1e-12));
    assert!(scene.camera_path.pose_at(24).center().length() > 0.1);

    // Every pixel of both photographs reaches the renderer: the occlusion rule gives the
    // unknown disparities of view 1 and what view 1 does not see of view 2 a depth.
    for v in views {
        assert_eq!(v.frame.covered_count(), v.frame.len());
    }
    // The layer says which depths were inferred: view 1's unknown disparities, and in view 2
    // what view 1's depth does not reach.
    let valid = bevy_layered_ibr::io::load_pfm_map(
        assets().join("motorcycle/disp_left.pfm"),
        &Default::default(),
    )
    .unwrap()
    .values
    .iter()
    .filter(|d| d.is_finite() && **d + 31.086 > 0.0)
    .count();
    let c = &layers[0].confidence;
    assert_eq!(c.len(), 2);
    assert_eq!((c[0].measured, c[0].carried, c[0].none), (valid, 0, 0));
    assert_eq!(c[0].inferred, views[0].frame.len() - valid);
    assert_eq!((c[1].measured, c[1].none), (0, 0));
    assert!(
        c[1].carried > views[1].frame.len() / 2 && c[1].inferred > 0,
        "{c:?}"
    );

    // The pair description of the same data gives the same cameras and depths (without the
    // occlusion rule, which image pairs do not apply).
    let mut measured = scene.clone();
    if let LayerSourceDescription::DepthImage { mesh, .. } = &mut measured.layers[0].source {
        mesh.occlusion_fill = false;
    }
    let measured_views = &measured.build_layers().unwrap()[0].views;
    let pair = SceneDescription::load(assets().join("motorcycle_pair.ron")).unwrap();
    let pair_views = &pair.build_layers().unwrap()[0].views;
    assert!(matches!(
        pair.layers[0].source,
        LayerSourceDescription::ImagePair { .. }
    ));
    for ((a, b), filled) in pair_views.iter().zip(measured_views).zip(views) {
        // The rule only adds pixels: the measured and carried ones are unchanged.
        for i in 0..b.frame.len() {
            if b.frame.is_covered(i) {
                assert_eq!(b.frame.depth[i], filled.frame.depth[i]);
            }
        }
        assert!(
            a.camera
                .pose
                .translation
                .abs_diff_eq(b.camera.pose.translation, 1e-12)
        );
        assert_eq!(a.camera.intrinsics, b.camera.intrinsics);
        let same = (0..a.frame.len())
            .filter(|&i| {
                a.frame.layer[i] == b.frame.layer[i]
                    && (!a.frame.is_covered(i)
                        || (a.frame.depth[i] / b.frame.depth[i] - 1.0).abs() < 1e-4)
            })
            .count();
        assert!(same as f64 > 0.999 * a.frame.len() as f64);
    }
}

#[test]
fn scenes_round_trip_through_ron() {
    let scene = SceneDescription::load(assets().join("motorcycle.ron")).unwrap();
    let text = scene.to_ron().unwrap();
    let back = SceneDescription::parse(&text, &scene.source_path, scene.base_dir.clone()).unwrap();
    assert_eq!(back, scene);
    // `Some(...)` may be written out or left implicit.
    for output in [
        "Some((background: (1, 2, 3, 255)))",
        "(background: (1, 2, 3, 255))",
    ] {
        let text = scene_text("", "", GOOD_K).replace(
            "    camera_path:",
            &format!("    output: {output},\n    camera_path:"),
        );
        let scene = parse(&text).unwrap();
        assert_eq!(scene.output_settings().background, [1, 2, 3, 255]);
    }
}

#[test]
fn parse_errors_carry_the_file_and_position() {
    // Line 7 (1-based) has a misspelled field.
    let text = scene_text("", "", GOOD_K).replace("intrinsics:", "intrinsix:");
    let line = text.lines().position(|l| l.contains("intrinsix")).unwrap() + 1;
    let reason = scene_reason(parse(&text));
    assert!(
        reason.starts_with(&format!("line {line}, column")),
        "{reason}"
    );
    assert!(reason.contains("intrinsix"), "{reason}");
    // A syntax error: an unclosed tuple at the end.
    let reason = scene_reason(parse("(\n  layers: [\n    (name: \"x\"\n"));
    assert!(reason.contains("line "), "{reason}");
    // From a file: the error names it.
    let dir = std::env::temp_dir().join(format!("ibr-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("broken.ron");
    std::fs::write(&file, "(layers: [], camera_path: (keyframes: [])) trailing").unwrap();
    match SceneDescription::load(&file) {
        Err(IbrError::Scene { path, reason }) => {
            assert_eq!(path, file);
            assert!(reason.contains("line 1, column"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        SceneDescription::load(dir.join("absent.ron")),
        Err(IbrError::Io { .. })
    ));
}

#[test]
fn bad_numbers_in_a_scene_are_named() {
    // A layer's bad number is that layer's error (the layer, then the field and the problem).
    let nan_k = "(focal: NaN, principal: (311.193, 254.877))";
    let cause = layer_cause(parse(&scene_text("", "", nan_k)), BIKE);
    assert!(
        matches!(&*cause, IbrError::Invalid(m) if m.starts_with("intrinsics: non-finite")),
        "{cause:?}"
    );
    let inf_k = "(focal: 994.978, principal: (inf, 254.877))";
    assert!(bike_reason(parse(&scene_text("", "", inf_k))).contains("non-finite"));
    let reason = bike_reason(parse(&scene_text("", ", scale: 0.0", GOOD_K)));
    assert!(
        reason.contains("scale") && reason.contains("positive"),
        "{reason}"
    );
    // The background's pose must be the identity; a pose's scale must be positive.
    let reason = bike_reason(parse(&scene_text(
        "pose: (translation: (1.0, 0.0, 0.0)),",
        "",
        GOOD_K,
    )));
    assert!(reason.contains("background"), "{reason}");
    let reason = bike_reason(parse(&scene_text("pose: (scale: 0.0),", "", GOOD_K)));
    assert!(reason.contains("scale must be positive"), "{reason}");
    let reason = bike_reason(parse(&scene_text(
        "pose: (rotation_deg: (NaN, 0.0, 0.0)),",
        "",
        GOOD_K,
    )));
    assert!(reason.contains("non-finite"), "{reason}");
    // A disparity map needs a positive baseline.
    let zero_b = scene_text("", "", GOOD_K).replace("baseline: 0.193001", "baseline: 0.0");
    assert!(bike_reason(parse(&zero_b)).contains("baseline"));
    // The message reads as before: the scene, the layer, the problem.
    let text = parse(&zero_b).unwrap_err().to_string();
    assert!(
        text.starts_with(&format!("scene test.ron: {BIKE}: ")),
        "{text}"
    );
    // Empty scenes and keyframes with no frames are the scene's, not a layer's.
    assert!(
        scene_reason(parse(
            "(layers: [], camera_path: (keyframes: [(frames: 3)]))"
        ))
        .contains("no layers")
    );
    let no_frames =
        scene_text("", "", GOOD_K).replace("(position: (0.0, 0.0, 0.0))", "(frames: 0)");
    assert!(scene_reason(parse(&no_frames)).contains("frames: 0"));
}

#[test]
fn missing_layer_files_name_the_resolved_path() {
    let text = scene_text("", "", GOOD_K).replace("motorcycle/left.png", "motorcycle/nope.png");
    let scene = parse(&text).unwrap();
    let cause = layer_cause(scene.build_layer(0), BIKE);
    match &*cause {
        IbrError::Io { path, .. } => assert_eq!(*path, assets().join("motorcycle/nope.png")),
        other => panic!("{other:?}"),
    }
    // There is no layer 1: the scene's error.
    assert!(matches!(
        scene.build_layer(1),
        Err(IbrError::Scene { reason, .. }) if reason == "no layer 1"
    ));
}

fn path(keyframes: Vec<Keyframe>, interpolation: Interpolation, looped: bool) -> CameraPath {
    CameraPath {
        size: None,
        intrinsics: None,
        keyframes,
        interpolation,
        looped,
    }
}

fn key(position: [f64; 3], ry: f64, frames: u32) -> Keyframe {
    Keyframe {
        position,
        rotation_deg: [0.0, ry, 0.0],
        frames,
    }
}

#[test]
fn camera_paths_interpolate_between_keyframes() {
    let open = path(
        vec![
            key([0.0, 0.0, 0.0], 0.0, 4),
            key([1.0, 0.0, 2.0], 20.0, 2),
            key([1.0, 1.0, 2.0], 20.0, 9),
        ],
        Interpolation::Linear,
        false,
    );
    // 4 + 2 frames between keyframes, plus the last keyframe itself.
    assert_eq!(open.frame_count(), 7);
    let c = |f: u32| open.pose_at(f).center();
    assert!((c(1) - DVec3::new(0.25, 0.0, 0.5)).length() < 1e-12);
    assert!((c(5) - DVec3::new(1.0, 0.5, 2.0)).length() < 1e-12);
    assert!((c(6) - DVec3::new(1.0, 1.0, 2.0)).length() < 1e-12);
    assert!(
        (c(100) - c(6)).length() < 1e-12,
        "frames past the end hold the last pose"
    );
    // Rotation slerps: half way from 0 to 20 degrees is 10 degrees.
    let r2 = open.pose_at(2).rotation.transpose();
    assert!(r2.abs_diff_eq(rotation_from_degrees([0.0, 10.0, 0.0]), 1e-12));
    // Positive ry pans right: the camera's forward axis turns toward +x.
    let forward = r2 * DVec3::Z;
    assert!(forward.x > 0.17 && forward.x < 0.18, "{forward}");

    let looped = path(
        vec![key([0.0; 3], 0.0, 4), key([2.0, 0.0, 0.0], 0.0, 4)],
        Interpolation::Smooth,
        true,
    );
    assert_eq!(looped.frame_count(), 8);
    // Smoothstep at t = 1/4 is 5/32 of the way.
    assert!((looped.pose_at(1).center().x - 2.0 * 5.0 / 32.0).abs() < 1e-12);
    // The second half goes back toward the start.
    assert!((looped.pose_at(6).center().x - 1.0).abs() < 1e-12);
}

#[test]
fn output_intrinsics_default_to_the_background_scaled_to_the_output() {
    let bg = Intrinsics::new(1000.0, DVec2::new(370.0, 250.0));
    let p = path(vec![key([0.0; 3], 0.0, 1)], Interpolation::Linear, false);
    let size = p.output_size((740, 500), Some((370, 250)));
    assert_eq!(size, (370, 250));
    let k = p.intrinsics_for(size, &bg, (740, 500));
    assert_eq!(k.focal, 500.0);
    assert_eq!(k.principal, DVec2::new(185.0, 125.0));
    // Explicit intrinsics are for the path's own size.
    let mut q = p.clone();
    q.size = Some([200, 100]);
    q.intrinsics = Some(Intrinsics::new(100.0, DVec2::new(100.0, 50.0)));
    assert_eq!(q.output_size((740, 500), None), (200, 100));
    let k = q.intrinsics_for((400, 200), &bg, (740, 500));
    assert_eq!((k.focal, k.principal), (200.0, DVec2::new(200.0, 100.0)));
    // Another aspect ratio keeps square pixels and centres the references' field of view.
    let k = p.intrinsics_for((1280, 720), &bg, (740, 500));
    assert_eq!(k.aspect, 1.0);
    assert!((k.focal - 1000.0 * 720.0 / 500.0).abs() < 1e-9);
    let left = (1280.0 - 740.0 * 720.0 / 500.0) / 2.0;
    assert!((k.principal - DVec2::new(370.0 * 1.44 + left, 360.0)).length() < 1e-9);
}

#[test]
fn layer_poses_are_similarities() {
    let pose = LayerPose {
        translation: [1.0, 2.0, 3.0],
        rotation_deg: [0.0, 0.0, 90.0],
        scale: 2.0,
    };
    let p = pose.to_placement().unwrap();
    // X_bg = 2 Rz(90) X + t: (1, 0, 0) -> 2 (0, 1, 0) + t.
    assert!((p.transform_point(DVec3::X) - DVec3::new(1.0, 4.0, 3.0)).length() < 1e-12);
    assert!(
        LayerPose::default()
            .to_placement()
            .unwrap()
            .transform_point(DVec3::ONE)
            == DVec3::ONE
    );
    for scale in [0.0, -1.0, f64::NAN] {
        assert!(
            LayerPose {
                scale,
                ..Default::default()
            }
            .to_placement()
            .is_err()
        );
    }
    // Kinds read from RON as written in the docs.
    let scene = parse(&scene_text("", "", GOOD_K)).unwrap();
    match &scene.layers[0].source {
        LayerSourceDescription::DepthImage { depth, .. } => {
            assert_eq!(
                depth.kind,
                DepthKind::Disparity {
                    baseline: 0.193001,
                    doffs: 31.086
                }
            );
            assert_eq!((depth.scale, depth.invalid), (1.0, Some(0)));
        }
        other => panic!("{other:?}"),
    }
}

/// The bundled pair with a depth map given for the second view too.
fn second_view_scene(color2: &str) -> String {
    format!(
        r#"(
    layers: [
        (
            name: "bike",
            source: DepthImage(
                color: "motorcycle/left.png",
                depth: (path: "motorcycle/disp_left.pfm", kind: Disparity(baseline: 0.193001, doffs: 31.086)),
                intrinsics: {GOOD_K},
                second_view: (
                    color: "{color2}",
                    depth: (path: "motorcycle/disp_left.pfm", kind: Disparity(baseline: 0.193001, doffs: 31.086)),
                ),
            ),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    )
}

#[test]
fn a_second_view_takes_its_own_depth_map_from_the_scene() {
    // The bundle has no right disparity; the left one stands in for it (any map of the right
    // size): view 2's depth must be that map's, not view 1's carried over.
    let scene = parse(&second_view_scene("motorcycle/right.png")).unwrap();
    let layers = scene.build_layers().unwrap();
    let v2 = &layers[0].views[1];
    let disp = bevy_layered_ibr::io::load_pfm_map(
        assets().join("motorcycle/disp_left.pfm"),
        &Default::default(),
    )
    .unwrap();
    let (mut covered, mut inferred) = (0, 0);
    for (i, &d) in disp.values.iter().enumerate() {
        let z = 994.978 * 0.193001 / (d as f64 + 31.086);
        if d.is_finite() && z > 0.0 {
            assert!(v2.frame.is_covered(i));
            assert!((v2.frame.depth[i] as f64 / z - 1.0).abs() < 1e-5);
            covered += 1;
        } else {
            // No depth in the map: one by the occlusion rule (a reference view holds finite,
            // positive depths only; the rule's values are tested on exact geometry).
            assert!(v2.frame.is_covered(i));
            inferred += 1;
        }
    }
    assert!(covered > disp.values.len() / 2);
    assert!(inferred > 0);
    // A depth map of another size than the second image: the layer, the view and both files.
    let bad = parse(&second_view_scene("cutouts/coin_00.png")).unwrap();
    let cause = layer_cause(bad.build_layers(), BIKE);
    let IbrError::SizeMismatch { what, .. } = &*cause else {
        panic!("expected a size mismatch, got {cause:?}");
    };
    for word in ["second view", "disp_left.pfm", "coin_00.png"] {
        assert!(what.contains(word), "{word:?} not in {what}");
    }
}

/// The bundled pair as background, then `layers` (RON layer entries), in `test.ron`.
fn scene_with_layers(layers: &str) -> SceneDescription {
    parse(&scene_text("", "", GOOD_K).replace(
        "    ],\n    camera_path:",
        &format!("{layers}\n    ],\n    camera_path:"),
    ))
    .unwrap()
}

const LOGO: &str = r#"        (
            name: "logo",
            source: CutOut((image: "cutouts/logo.png", depth: 3.0)),
            pose: (translation: (0.2, 0.0, 0.0)),
        ),"#;

#[test]
fn a_good_layer_after_broken_ones_is_rendered_as_if_they_were_not_there() {
    // Layer 1 names a missing image, layer 2 a depth map of another size than its colour.
    let broken = r#"        (
            name: "missing",
            source: CutOut((image: "cutouts/nope.png", depth: 2.0)),
        ),
        (
            name: "odd depth",
            source: DepthImage(
                color: "cutouts/coin_00.png",
                depth: (path: "motorcycle/disp_left.pfm", kind: Disparity(baseline: 0.193001, doffs: 31.086)),
                intrinsics: (focal: 994.978, principal: (311.193, 254.877)),
            ),
        ),"#;
    let scene = scene_with_layers(&format!("{broken}\n{LOGO}"));
    let built = scene.build_environment().unwrap();
    let failed: Vec<(usize, &str)> = built
        .failures
        .iter()
        .map(|f| (f.index, f.name.as_str()))
        .collect();
    assert_eq!(failed, [(1, "missing"), (2, "odd depth")]);
    // Each failure is its layer's error, with the file and the problem inside.
    let missing = layer_cause_of(&built.failures[0].error, "layer 1 (\"missing\")");
    assert!(
        matches!(&*missing, IbrError::Io { path, .. } if *path == assets().join("cutouts/nope.png")),
        "{missing:?}"
    );
    let odd = layer_cause_of(&built.failures[1].error, "layer 2 (\"odd depth\")");
    assert!(
        matches!(&*odd, IbrError::SizeMismatch { what, .. }
            if what.contains("disp_left.pfm") && what.contains("coin_00.png")),
        "{odd:?}"
    );
    assert_eq!(
        built.failures[0].to_string(),
        format!("scene test.ron: layer 1 (\"missing\"): {}", missing)
    );
    assert_eq!(&built.layer_ids[..3], &[Some(0), None, None]);
    let logo = built.layer_ids[3].unwrap();

    // The same scene without the broken layers renders the same view, pixel for pixel.
    let alone = scene_with_layers(LOGO).build_environment().unwrap();
    assert!(alone.failures.is_empty(), "{:?}", alone.failures);
    let logo_alone = alone.layer_ids[1].unwrap();
    let env = &built.environment;
    let camera = env.reference_cameras()[0];
    let moved = Camera::new(
        camera.intrinsics,
        Pose::new(DMat3::IDENTITY, DVec3::new(-0.05, 0.02, 0.0)).compose(&camera.pose),
    );
    let (w, h) = env.reference_size();
    let settings = scene.output_settings().view_settings();
    let mut r1 = EnvironmentRenderer::new();
    let a = r1.render(env, &moved, w, h, &settings).unwrap();
    let mut r2 = EnvironmentRenderer::new();
    let b = r2
        .render(&alone.environment, &moved, w, h, &settings)
        .unwrap();
    let logo_pixels = a.frame.layer.iter().filter(|&&l| l == logo).count();
    assert!(logo_pixels > 1000, "{logo_pixels}");
    assert_eq!(a.frame.color, b.frame.color);
    assert_eq!(a.frame.depth, b.frame.depth);
    let renamed: Vec<_> = b
        .frame
        .layer
        .iter()
        .map(|&l| if l == logo_alone { logo } else { l })
        .collect();
    assert_eq!(a.frame.layer, renamed);
}
