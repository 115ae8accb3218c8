//! Scene layers made of two photographs (`Photographs`): registered through the cache, scaled to
//! the given baseline, checked against the Middlebury ground truth of the Motorcycle pair; the
//! registration's report; bad photographs as clear errors that leave the rest of a scene.
//!
//! Every test copies its photographs into its own temporary folder, so the registration cache
//! (`.ibr-cache/` beside image 1) is never written into the checkout.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::io::{MapEncoding, load_color, load_pfm_map, write_png_rgba};
use bevy_layered_ibr::registration::{CacheStatus, FocalEstimate};
use bevy_layered_ibr::scene::{LayerSourceDescription, SceneDescription};

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets")
}

/// A fresh temporary folder for one test.
fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-photo-pair-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The Motorcycle photographs copied to `dir/motorcycle/`.
fn copy_motorcycle(dir: &Path) {
    let to = dir.join("motorcycle");
    std::fs::create_dir_all(&to).unwrap();
    for f in ["left.png", "right.png"] {
        std::fs::copy(assets().join("motorcycle").join(f), to.join(f)).unwrap();
    }
}

/// The bundled `motorcycle_photos.ron`, its paths resolved in `dir`.
fn bundled_scene_in(dir: &Path) -> SceneDescription {
    let text = std::fs::read_to_string(assets().join("motorcycle_photos.ron")).unwrap();
    SceneDescription::parse(&text, "motorcycle_photos.ron", dir).unwrap()
}

/// A textured image: smooth colour waves, and their shift by `(dx, dy)` pixels.
fn textured(w: u32, h: u32, dx: f64, dy: f64) -> Vec<[u8; 4]> {
    let mut px = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f64 + dx, y as f64 + dy);
            let c = |a: f64| (127.5 + 120.0 * a.sin()).round() as u8;
            px.push([
                c(0.31 * u + 0.7 * (0.13 * v).sin()),
                c(0.23 * v + 0.9 * (0.11 * u).cos()),
                c(0.17 * (u + v)),
                255,
            ]);
        }
    }
    px
}

#[test]
fn the_bundled_photographs_register_into_a_metric_layer_and_a_second_build_hits_the_cache() {
    let dir = temp_dir("bundled");
    copy_motorcycle(&dir);
    let scene = bundled_scene_in(&dir);
    assert!(matches!(
        scene.layers[0].source,
        LayerSourceDescription::Photographs(_)
    ));
    let built = scene.build_environment().unwrap();
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    assert_eq!(built.registrations.len(), 1);
    let r = &built.registrations[0];
    assert_eq!(r.index, 0);
    let report = &r.report;
    println!("{report}");
    // Computed, and cached beside the copied photograph (not in the checkout).
    let entry = match &report.cache {
        CacheStatus::Written(p) => p.clone(),
        other => panic!("expected a new cache entry, got {other:?}"),
    };
    assert!(
        entry.starts_with(dir.join("motorcycle/.ibr-cache")),
        "{entry:?}"
    );
    assert!(entry.is_file());
    assert_eq!(report.size, (741, 500));
    // The calibration was given, so the focal length is the given one.
    assert_eq!(
        report.geometry.focal,
        FocalEstimate::Known { focal: 994.978 }
    );
    assert_eq!(report.recovered_focal(), None);
    // Accuracy numbers as measured (76 % reliable, 4360 of 4408 inliers at 0.17 px, 0.05
    // degrees): most pixels reliable, F fits
    // its inliers to a fraction of a pixel, the pose is a translation along +x.
    assert!(
        report.reliable_share > 0.7 && report.reliable_share < 1.0,
        "{}",
        report.reliable_share
    );
    assert!(report.mean_confidence > 0.2 && report.mean_confidence <= 1.0);
    assert!(report.geometry.inliers as f64 > 0.9 * report.geometry.samples as f64);
    assert!(report.geometry.sampson_rms < 0.5);
    assert!(report.rotation_deg() < 0.5, "{}", report.rotation_deg());

    // Metric: camera 2 is one baseline (0.193001 m) from camera 1, to the right.
    let env = &built.environment;
    let cams = env.reference_cameras();
    assert_eq!(cams.len(), 2);
    let c2 = cams[1].center() - cams[0].center();
    assert!((c2.length() - 0.193001).abs() < 1e-9, "{c2}");
    assert!(c2.x / c2.length() > 0.999, "{c2}");
    assert!((report.camera2_center() - c2).length() < 1e-9);

    // The recovered depth against the ground truth, Z = f b / (d + doffs).
    let gt = load_pfm_map(
        assets().join("motorcycle/disp_left.pfm"),
        &MapEncoding {
            scale: 1.0,
            invalid: None,
        },
    )
    .unwrap();
    let view = &env.composite().views[0];
    let mut rel: Vec<f64> = Vec::new();
    for i in 0..view.frame.len() {
        let d = gt.values[i] as f64;
        if view.frame.is_covered(i) && d.is_finite() && d > 0.0 {
            let z = 994.978 * 0.193001 / (d + 31.086);
            rel.push((view.frame.depth[i] as f64 / z - 1.0).abs());
        }
    }
    rel.sort_by(f64::total_cmp);
    let median = rel[rel.len() / 2];
    let within5 = rel.iter().filter(|&&e| e < 0.05).count() as f64 / rel.len() as f64;
    println!(
        "depth against ground truth: {} pixels, median relative error {:.4}, {:.1} % within 5 %",
        rel.len(),
        median,
        100.0 * within5
    );
    assert!(rel.len() > 741 * 500 / 2);
    assert!(median < 0.02, "{median}");
    assert!(within5 > 0.9, "{within5}");

    // A second build reads the cache and builds exactly the same layer.
    let again = scene.build_environment().unwrap();
    let report2 = &again.registrations[0].report;
    assert_eq!(report2.cache, CacheStatus::Loaded(entry));
    assert!(report2.from_cache());
    assert_eq!(report2.geometry, report.geometry);
    for (a, b) in again
        .environment
        .composite()
        .views
        .iter()
        .zip(&env.composite().views)
    {
        assert_eq!(a.frame, b.frame);
        assert_eq!(a.camera, b.camera);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Motorcycle photographs at half size (2x2 box filter), written to `dir`.
fn half_size_motorcycle(dir: &Path) {
    for f in ["left.png", "right.png"] {
        let img = load_color(assets().join("motorcycle").join(f)).unwrap();
        let (w, h) = (img.width / 2, img.height / 2);
        let mut px = Vec::with_capacity((w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let mut sum = [0u32; 4];
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let p = img.pixels[((2 * y + dy) * img.width + 2 * x + dx) as usize];
                    for c in 0..4 {
                        sum[c] += p[c] as u32;
                    }
                }
                px.push(sum.map(|s| ((s + 2) / 4) as u8));
            }
        }
        write_png_rgba(dir.join(f), w, h, &px).unwrap();
    }
}

#[test]
fn a_rectified_pair_without_calibration_says_its_focal_length_is_not_recoverable() {
    let dir = temp_dir("uncalibrated");
    half_size_motorcycle(&dir);
    let scene = photos_scene(&dir, "left.png", "right.png", ", baseline: 0.193001").unwrap();
    let built = scene.build_environment().unwrap();
    let report = &built.registrations[0].report;
    println!("{report}");
    let FocalEstimate::NotRecoverable { assumed, reason } = &report.geometry.focal else {
        panic!("{:?}", report.geometry.focal);
    };
    assert!(!reason.is_empty());
    assert_eq!(report.recovered_focal(), None);
    // The cameras use the assumed focal length (the default 50 degree field of view), and the
    // report's text says so.
    let k = built.environment.reference_cameras()[0].intrinsics;
    assert_eq!(k.focal, *assumed);
    let want = 370.0 / 2.0 / 25f64.to_radians().tan();
    assert!((assumed - want).abs() < 1.0, "{assumed} vs {want}");
    assert!(report.to_string().contains("not recoverable"));
    // Still one baseline between the cameras.
    let cams = built.environment.reference_cameras();
    assert!(((cams[1].center() - cams[0].center()).length() - 0.193001).abs() < 1e-9);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A scene of one photographs layer with these two images (and extra fields).
fn photos_scene(
    dir: &Path,
    image1: &str,
    image2: &str,
    extra: &str,
) -> Result<SceneDescription, IbrError> {
    let text = format!(
        r#"(
    layers: [
        (name: "photos", source: Photographs((image1: "{image1}", image2: "{image2}"{extra}))),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    SceneDescription::parse(&text, "photos.ron", dir)
}

/// The cause inside an error of `photos.ron`'s only layer, checking that the error names it.
fn photos_cause<T: std::fmt::Debug>(r: Result<T, IbrError>) -> Arc<IbrError> {
    match r {
        Err(IbrError::Layer {
            scene,
            layer,
            source,
        }) => {
            assert_eq!(
                (scene.as_path(), layer.as_str()),
                (Path::new("photos.ron"), "layer 0 (background \"photos\")")
            );
            source
        }
        other => panic!("expected the photographs layer's error, got {other:?}"),
    }
}

#[test]
fn bad_photographs_are_clear_errors_naming_the_files() {
    let dir = temp_dir("bad");
    let (w, h) = (96, 72);
    write_png_rgba(dir.join("a.png"), w, h, &textured(w, h, 0.0, 0.0)).unwrap();
    write_png_rgba(
        dir.join("narrow.png"),
        w - 8,
        h,
        &textured(w - 8, h, 3.0, 0.0),
    )
    .unwrap();
    let grey = vec![[128, 128, 128, 255]; (w * h) as usize];
    write_png_rgba(dir.join("grey1.png"), w, h, &grey).unwrap();
    write_png_rgba(dir.join("grey2.png"), w, h, &grey).unwrap();
    // Two unrelated noise images: no consistent matches.
    let noise = |seed: u64| -> Vec<[u8; 4]> {
        let mut s = seed;
        (0..w * h)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let v = (s >> 56) as u8;
                [v, v, v, 255]
            })
            .collect()
    };
    write_png_rgba(dir.join("noise1.png"), w, h, &noise(1)).unwrap();
    write_png_rgba(dir.join("noise2.png"), w, h, &noise(2)).unwrap();

    // Different sizes.
    let e = photos_cause(
        photos_scene(&dir, "a.png", "narrow.png", "")
            .unwrap()
            .build_layer(0),
    );
    println!("{e}");
    assert!(
        matches!(&*e, IbrError::SizeMismatch { what, got_w, want_w, .. }
            if what.contains("narrow.png") && (*got_w, *want_w) == (w - 8, w)),
        "{e:?}"
    );
    // A missing file: the resolved path.
    let e = photos_cause(
        photos_scene(&dir, "a.png", "nope.png", "")
            .unwrap()
            .build_layer(0),
    );
    match &*e {
        IbrError::Io { path, .. } => assert_eq!(*path, dir.join("nope.png")),
        other => panic!("{other:?}"),
    }
    // Textureless and unrelated photographs: no geometry, and both files named.
    for (a, b) in [("grey1.png", "grey2.png"), ("noise1.png", "noise2.png")] {
        let e = photos_cause(photos_scene(&dir, a, b, "").unwrap().build_layer(0));
        println!("{e}");
        match &*e {
            IbrError::Degenerate(text) => assert!(text.contains(a) && text.contains(b), "{text}"),
            other => panic!("{other:?}"),
        }
    }
    // Nothing failed was cached.
    assert!(!dir.join(".ibr-cache").exists());

    // Numbers and calibration hints are checked when the scene is read.
    for (extra, what) in [
        (", baseline: 0.0", "baseline"),
        (", baseline: NaN", "non-finite"),
        (", focal: -2.0", "focal"),
        (
            ", focal: 100.0, intrinsics1: (focal: 100.0, principal: (48.0, 36.0))",
            "once",
        ),
        (
            ", intrinsics2: (focal: 100.0, principal: (48.0, 36.0))",
            "intrinsics1",
        ),
    ] {
        let reason = photos_cause(photos_scene(&dir, "a.png", "a.png", extra)).to_string();
        assert!(reason.contains(what), "{extra}: {reason}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_photographs_layer_leaves_the_rest_of_the_environment() {
    let dir = temp_dir("env");
    let (w, h) = (96, 72);
    let grey = vec![[90, 90, 90, 255]; (w * h) as usize];
    write_png_rgba(dir.join("flat1.png"), w, h, &grey).unwrap();
    write_png_rgba(dir.join("flat2.png"), w, h, &grey).unwrap();
    let m = assets().join("motorcycle");
    let text = format!(
        r#"(
    layers: [
        (
            name: "motorcycle",
            source: DepthImage(
                color: "{m}/left.png",
                depth: (path: "{m}/disp_left.pfm", kind: Disparity(baseline: 0.193001, doffs: 31.086)),
                intrinsics: (focal: 994.978, principal: (311.193, 254.877)),
            ),
        ),
        (name: "flat photos", source: Photographs((image1: "flat1.png", image2: "flat2.png", baseline: 0.1))),
        (
            name: "logo",
            source: CutOut((image: "{c}", depth: 3.0)),
            pose: (translation: (0.2, 0.0, 0.0)),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#,
        m = m.display(),
        c = assets().join("cutouts/logo.png").display(),
    );
    let mut scene = SceneDescription::parse(&text, "env.ron", &dir).unwrap();
    // The background and the logo are named by absolute paths into `assets/`.
    scene.limits.files.roots.push(assets());
    let built = scene.build_environment().unwrap();
    assert_eq!(built.failures.len(), 1);
    let f = &built.failures[0];
    assert_eq!((f.index, f.name.as_str()), (1, "flat photos"));
    // The layer's error: the scene and the layer, then why, naming both photographs.
    let IbrError::Layer {
        scene,
        layer,
        source,
    } = &*f.error
    else {
        panic!("expected the layer's error, got {:?}", f.error);
    };
    assert_eq!(
        (scene.as_path(), layer.as_str()),
        (Path::new("env.ron"), "layer 1 (\"flat photos\")")
    );
    match &**source {
        IbrError::Degenerate(text) => assert!(
            text.contains("flat1.png") && text.contains("flat2.png"),
            "{text}"
        ),
        other => panic!("{other:?}"),
    }
    assert_eq!(f.to_string(), format!("scene env.ron: {layer}: {source}"));
    assert!(built.registrations.is_empty());
    // The cut-out after it is drawn.
    assert_eq!(built.layer_ids[1], None);
    let logo = built.layer_ids[2].unwrap();
    assert!(built.environment.layer_error(logo).is_none());
    let covered = built.environment.composite().views[0]
        .frame
        .layer
        .iter()
        .filter(|&&l| l == logo)
        .count();
    assert!(covered > 1000, "{covered}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_scene_module_docs_example_parses_with_its_photographs_layer() {
    // The first RON block of the module docs of src/scene/mod.rs is a whole scene.
    let source = include_str!("../../src/scene/mod.rs");
    let text: String = source
        .lines()
        .skip_while(|l| !l.starts_with("//! ```ron"))
        .skip(1)
        .take_while(|l| !l.starts_with("//! ```"))
        .map(|l| {
            l.trim_start_matches("//!")
                .trim_start_matches(' ')
                .to_owned()
                + "\n"
        })
        .collect();
    let scene = SceneDescription::parse(&text, "scene.rs docs", assets()).unwrap();
    let photos = scene
        .layers
        .iter()
        .find_map(|l| match &l.source {
            LayerSourceDescription::Photographs(p) => Some(p),
            _ => None,
        })
        .unwrap();
    assert_eq!(photos.baseline, 0.193001);
    assert_eq!(photos.given_focal(), Some(994.978));
}

/// The bundled scene `name` with the files it names copied into a fresh folder (so its
/// photographs register from scratch: no cache from an earlier run is beside them, and none is
/// written into the checkout).
fn bundled_scene_cold(name: &str, files: &[&str]) -> (PathBuf, SceneDescription) {
    let dir = temp_dir(&name.replace('.', "-"));
    for f in files {
        let to = dir.join(f);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(assets().join(f), to).unwrap();
    }
    let text = std::fs::read_to_string(assets().join(name)).unwrap();
    let scene = SceneDescription::parse(&text, name, &dir).unwrap();
    (dir, scene)
}

/// Renders path frame `frame` of a built scene at the background's size, with the scene's
/// settings and completion on or off: the shares of the frame's pixels the transfer covered and
/// completion filled, and how many pixels were left empty.
fn render_path_frame(
    scene: &SceneDescription,
    built: &bevy_layered_ibr::scene::SceneEnvironment,
    frame: u32,
    completion: bool,
) -> (f64, f64, usize) {
    use bevy_layered_ibr::camera::Camera;
    use bevy_layered_ibr::view::EnvironmentRenderer;
    let env = &built.environment;
    let bg = env.reference_cameras()[0];
    let size = env.reference_size();
    let k = scene.camera_path.intrinsics_for(size, &bg.intrinsics, size);
    let camera = Camera::new(k, scene.camera_path.pose_at(frame).compose(&bg.pose));
    let mut settings = scene.output_settings().view_settings();
    settings.render.completion = completion;
    let mut r = EnvironmentRenderer::new();
    let view = r.render(env, &camera, size.0, size.1, &settings).unwrap();
    let pixels = view.frame.len();
    let empty = (0..pixels).filter(|&i| !view.frame.is_covered(i)).count();
    let stats = r.stats().render;
    assert_eq!(empty, stats.empty);
    let share = |n: usize| n as f64 / pixels as f64;
    (share(stats.covered), share(stats.completed), empty)
}

/// Checks path frame `frame` of a built photographs scene against what was measured here for
/// it: with completion off, the transfer alone covers at least `min_covered` of the frame (a
/// registration that lost its matches, or a transfer that sends them elsewhere, covers less);
/// with completion on, completion fills at most `max_completed` and no pixel is left empty.
fn check_path_frame(
    scene: &SceneDescription,
    built: &bevy_layered_ibr::scene::SceneEnvironment,
    frame: u32,
    min_covered: f64,
    max_completed: f64,
) {
    let (covered, completed, empty) = render_path_frame(scene, built, frame, false);
    assert_eq!(completed, 0.0, "frame {frame}: completion off");
    assert!(empty > 0, "frame {frame}: holes left without completion");
    let (covered_on, completed_on, empty_on) = render_path_frame(scene, built, frame, true);
    eprintln!(
        "frame {frame}: covered {covered:.4} (completion on: {covered_on:.4}), completed \
         {completed_on:.4}"
    );
    assert_eq!(
        covered_on, covered,
        "frame {frame}: completion changes only the holes"
    );
    assert!(covered >= min_covered, "frame {frame}: covered {covered}");
    assert!(
        completed_on <= max_completed,
        "frame {frame}: completed {completed_on}"
    );
    assert_eq!(empty_on, 0, "frame {frame}: {empty_on} pixels empty");
}

#[test]
fn the_leuven_scene_recovers_the_calibrated_focal_length_and_pose_from_a_cold_cache() {
    use bevy_layered_ibr::registration::evaluate::{
        ReferenceCalibration, rotation_angle_deg, translation_angle_deg,
    };
    // What the gallery claims for assets/leuven_photos.ron (docs/FIGURES.md, self-calibration):
    // the focal length recovered from the two photographs alone near OpenCV's calibration
    // (651.4 px), and camera 2's pose near OpenCV's recoverPose.
    let (dir, scene) = bundled_scene_cold(
        "leuven_photos.ron",
        &["opencv/leuvenA.jpg", "opencv/leuvenB.jpg"],
    );
    let built = scene.build_environment().unwrap();
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    let report = &built.registrations[0].report;
    assert!(
        matches!(report.cache, CacheStatus::Written(_)),
        "{:?}",
        report.cache
    );
    let cal = ReferenceCalibration::load(assets().join("opencv/leuven_calibration.ron")).unwrap();
    let g = &report.geometry;
    let FocalEstimate::Recovered { focal, .. } = g.focal else {
        panic!("focal length not recovered: {:?}", g.focal);
    };
    // Within 7 % (the gallery shows -5.4 %; the lens is not a pinhole, see
    // tests/inputs/registration.rs), and the environment's cameras use it.
    let rel = focal / cal.intrinsics1.focal - 1.0;
    assert!(
        rel.abs() < 0.07,
        "focal {focal} against {}",
        cal.intrinsics1.focal
    );
    let cameras = built.environment.reference_cameras();
    assert!((cameras[0].intrinsics.focal - focal).abs() < 1e-9 * focal);
    let reference = cal.pose.unwrap();
    let rot = rotation_angle_deg(&g.pose.rotation, &reference.rotation);
    let tra = translation_angle_deg(g.pose.translation, reference.translation);
    assert!(
        rot < 2.5 && tra < 2.0,
        "rotation {rot} deg, translation {tra} deg"
    );
    // Camera 2 of the layer is that pose at the scene's baseline of 1.
    let c2 = cameras[1].center() - cameras[0].center();
    assert!((c2.length() - 1.0).abs() < 1e-6, "{c2}");
    // A view between the two photographs: the transfer covers what the matches give (9.96 %
    // of the frame here, from 11.5 % of photograph 1 matched) and completion fills most of the
    // rest (77.7 % here).
    check_path_frame(&scene, &built, scene.frame_count() / 4, 0.08, 0.85);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_figure5_photographs_scene_registers_with_the_gallerys_match_share_from_a_cold_cache() {
    // What the gallery claims for assets/figure5_photos.ron (docs/FIGURES.md, Figure 5 from
    // the photographs): about three quarters of the pixels with a reliable match and F from
    // almost all its samples; both models drawn, and the path's views mostly transferred, the
    // rest completed.
    let (dir, scene) = bundled_scene_cold(
        "figure5_photos.ron",
        &[
            "motorcycle/left.png",
            "motorcycle/right.png",
            "models/caffeine.glb",
            "models/BoxTextured.glb",
        ],
    );
    let built = scene.build_environment().unwrap();
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    assert_eq!(built.registrations.len(), 1);
    let report = &built.registrations[0].report;
    assert!(
        matches!(report.cache, CacheStatus::Written(_)),
        "{:?}",
        report.cache
    );
    let g = &report.geometry;
    assert!(report.reliable_share > 0.7, "{}", report.reliable_share);
    assert!(g.inliers > 4000, "{} inliers", g.inliers);
    assert!(
        g.inliers as f64 > 0.95 * g.samples as f64,
        "{} of {}",
        g.inliers,
        g.samples
    );
    assert!(g.sampson_rms < 0.3, "{}", g.sampson_rms);
    // The calibration is given, so the layer's cameras are the given ones.
    assert!(
        matches!(g.focal, FocalEstimate::Known { .. }),
        "{:?}",
        g.focal
    );
    // The transfer covers 69-79 % of these three frames here, completion fills 4.0-7.9 %.
    for frame in [0, scene.frame_count() / 4, scene.frame_count() / 2] {
        check_path_frame(&scene, &built, frame, 0.6, 0.12);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
