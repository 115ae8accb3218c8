//! Layers built from real and synthetic data: depth from disparity, the second reference view by
//! forward mapping, and depth from dense correspondence.

use std::path::{Path, PathBuf};

use crate::common::asset;
use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose, rotation};
use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::frame::{NO_LAYER, ReferenceView};
use bevy_layered_ibr::io::{
    ColorImage, FloatImage, MapEncoding, ScalarMap, load_color, load_pfm_map, write_pfm,
};
use bevy_layered_ibr::layer::correspondence::{
    CorrespondenceFormat, CorrespondenceLayer, CorrespondenceMap, PairSettings,
    cameras_from_projection, relative_projection,
};
use bevy_layered_ibr::layer::depth::{DepthKind, DepthLayer};
use bevy_layered_ibr::layer::splat::MeshSettings;
use glam::{DMat3, DVec2, DVec3};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-layers-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Middlebury Motorcycle calibration (scikit-image's 4x downsampled copy), baseline in metres.
const F: f64 = 994.978;
const CX: f64 = 311.193;
const CY: f64 = 254.877;
const DOFFS: f64 = 31.086;
const BASELINE: f64 = 0.193001;

fn motorcycle_intrinsics() -> Intrinsics {
    Intrinsics::new(F, DVec2::new(CX, CY))
}

fn disparity() -> ScalarMap {
    load_pfm_map(asset("motorcycle/disp_left.pfm"), &MapEncoding::default()).unwrap()
}

fn motorcycle() -> DepthLayer {
    DepthLayer::load(
        asset("motorcycle/left.png"),
        asset("motorcycle/disp_left.pfm"),
        DepthKind::Disparity {
            baseline: BASELINE,
            doffs: DOFFS,
        },
        &MapEncoding::default(),
        motorcycle_intrinsics(),
    )
    .unwrap()
}

fn motorcycle_views() -> (DepthLayer, ReferenceView, ReferenceView) {
    let layer = motorcycle();
    let v1 = layer.reference_view(0).unwrap();
    let right = load_color(asset("motorcycle/right.png")).unwrap();
    let cam2 = layer.rectified_second_camera().unwrap();
    let v2 = layer
        .second_view(&right, &cam2, 0, &MeshSettings::default())
        .unwrap();
    (layer, v1, v2)
}

/// Depth of view `v` at the continuous point `(x, y)` of row `y` (a pixel-centre row), by linear
/// interpolation of 1/Z between the two pixel centres around `x`, if both are covered and on
/// one surface.
fn depth_along_row(v: &ReferenceView, x: f64, row: u32) -> Option<f64> {
    let k = (x - 0.5).floor();
    if k < 0.0 || k + 1.0 >= v.frame.width() as f64 {
        return None;
    }
    let (i0, i1) = (
        v.frame.index(k as u32, row),
        v.frame.index(k as u32 + 1, row),
    );
    if !v.frame.is_covered(i0) || !v.frame.is_covered(i1) {
        return None;
    }
    let (z0, z1) = (v.frame.depth[i0] as f64, v.frame.depth[i1] as f64);
    if (z0 / z1 - 1.0).abs() > 0.01 {
        return None;
    }
    let t = x - 0.5 - k;
    Some(1.0 / ((1.0 - t) / z0 + t / z1))
}

#[test]
fn right_pixels_lie_exactly_on_the_left_surface() {
    // View 2's depth is view 1's surface (linear in disparity between neighbouring left pixels
    // of a row) cut at view 2's pixel centres: the disparity a right pixel's depth implies must
    // be the left disparity interpolated at its match.
    let (_, _, v2) = motorcycle_views();
    let disp = disparity();
    let mut errs = Vec::new();
    for y in 0..500u32 {
        for x in 0..741u32 {
            let i = v2.frame.index(x, y);
            if !v2.frame.is_covered(i) {
                continue;
            }
            let d = F * BASELINE / v2.frame.depth[i] as f64 - DOFFS;
            let xl = x as f64 + 0.5 + d;
            let k = (xl - 0.5).floor();
            if !(0.0..740.0).contains(&k) {
                continue;
            }
            let (Some(d0), Some(d1)) = (disp.get(k as u32, y), disp.get(k as u32 + 1, y)) else {
                continue;
            };
            if (d0 - d1).abs() > 1.0 {
                continue;
            }
            let t = xl - 0.5 - k;
            errs.push(((1.0 - t) * d0 as f64 + t * d1 as f64 - d).abs());
        }
    }
    errs.sort_by(f64::total_cmp);
    assert!(errs.len() > 250_000, "{}", errs.len());
    let q = |p: f64| errs[(p * errs.len() as f64) as usize];
    // f32 depths hold disparity to ~1e-5 px; the rest are pixels where a nearer surface won.
    assert!(
        q(0.5) < 1e-5 && q(0.98) < 1e-4,
        "median {} px, 98% {} px",
        q(0.5),
        q(0.98)
    );
}

#[test]
fn left_pixels_and_their_right_matches_are_the_same_3d_points() {
    let (layer, v1, v2) = motorcycle_views();
    let disp = disparity();
    let (mut occluded, mut errs) = (0usize, Vec::new());
    for y in (0..500).step_by(3) {
        for x in (0..741).step_by(3) {
            let Some(d) = disp.get(x, y) else { continue };
            // Middlebury: left (x, y) matches right (x - d, y).
            let (xl, yc) = (x as f64 + 0.5, y as f64 + 0.5);
            let Some(zr) = depth_along_row(&v2, xl - d as f64, y) else {
                continue;
            };
            let p_right = v2.camera.back_project(DVec2::new(xl - d as f64, yc), zr);
            let i = v1.frame.index(x, y);
            let p_left = v1
                .camera
                .back_project(DVec2::new(xl, yc), v1.frame.depth[i] as f64);
            // The ground truth has disparities for left pixels the right camera cannot see:
            // there view 2 shows the nearer occluder.
            if zr < 0.99 * p_left.z {
                occluded += 1;
                continue;
            }
            errs.push((p_right - p_left).length() / p_left.z);
        }
    }
    errs.sort_by(f64::total_cmp);
    let q = |p: f64| errs[(p * errs.len() as f64) as usize];
    assert!(errs.len() > 25_000, "{}", errs.len());
    assert!(occluded < errs.len() / 10, "{occluded}");
    // Sampling view 2 between its pixel centres re-interpolates a curved surface: 1e-3 of the
    // depth is ~0.07 px of disparity.
    assert!(
        q(0.5) < 1e-4 && q(0.99) < 1e-3,
        "median {}, 99% {}",
        q(0.5),
        q(0.99)
    );
    assert_eq!(layer.camera.pose, Pose::IDENTITY);
}

#[test]
fn right_view_colours_match_the_left_image_where_its_depth_says() {
    let (_, v1, v2) = motorcycle_views();
    let left = &v1.frame;
    // For a right pixel with depth Z the disparity is f b / Z - doffs and the left match is at
    // x + d. Compare colours there, and with the wrong sign of the shift as a control.
    let (mut good, mut bad, mut n) = (0.0, 0.0, 0usize);
    for y in 0..500u32 {
        for x in 0..741u32 {
            let i = v2.frame.index(x, y);
            if !v2.frame.is_covered(i) {
                continue;
            }
            let d = F * BASELINE / v2.frame.depth[i] as f64 - DOFFS;
            let sample = |xl: f64| {
                let xi = xl.floor();
                (0.0..741.0)
                    .contains(&xi)
                    .then(|| load(&left.color[left.index(xi as u32, y)]))
            };
            let c = load(&v2.frame.color[i]);
            if let (Some(m), Some(w)) = (sample(x as f64 + 0.5 + d), sample(x as f64 + 0.5 - d)) {
                good += dist(c, m);
                bad += dist(c, w);
                n += 1;
            }
        }
    }
    let (good, bad) = (good / n as f64, bad / n as f64);
    assert!(
        good < 8.0 && bad > 4.0 * good,
        "matched {good}, mismatched {bad}"
    );
}

fn load(c: &[u8; 4]) -> [f64; 3] {
    [c[0] as f64, c[1] as f64, c[2] as f64]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).abs() + (a[1] - b[1]).abs() + (a[2] - b[2]).abs()) / 3.0
}

#[test]
fn what_the_left_camera_cannot_see_is_uncovered() {
    let (layer, v1, v2) = motorcycle_views();
    let disp = disparity();
    // Every valid disparity gives a covered left pixel with Z = f b / (d + doffs), the rest none.
    assert_eq!(v1.frame.covered_count(), disp.valid_count());
    for (i, &d) in disp.values.iter().enumerate() {
        if d.is_finite() {
            let z = F * BASELINE / (d as f64 + DOFFS);
            assert!((v1.frame.depth[i] as f64 / z - 1.0).abs() < 1e-6);
            assert_eq!(v1.frame.color[i], layer.color.pixels[i]);
        } else {
            assert_eq!(v1.frame.layer[i], NO_LAYER);
        }
    }
    // Right pixels beyond x = 741 - d_min (about 733.8) map outside the left image.
    for y in 0..500 {
        for x in 734..741 {
            assert!(!v2.frame.is_covered(v2.frame.index(x, y)), "({x}, {y})");
        }
    }
    let share = v2.frame.covered_count() as f64 / v2.frame.len() as f64;
    assert!((0.7..0.92).contains(&share), "{share}");
    // The right camera: same orientation, centre one baseline along +x, principal point + doffs.
    assert!((v2.camera.center() - DVec3::new(BASELINE, 0.0, 0.0)).length() < 1e-12);
    assert_eq!(v2.camera.intrinsics.principal.x, CX + DOFFS);
}

#[test]
fn bad_depth_layer_inputs_are_clear_errors() {
    let mut k = motorcycle_intrinsics();
    k.focal = f64::NAN;
    let disp_kind = DepthKind::Disparity {
        baseline: BASELINE,
        doffs: DOFFS,
    };
    let load = |k: Intrinsics, kind: DepthKind, depth: &Path| {
        DepthLayer::load(
            asset("motorcycle/left.png"),
            depth,
            kind,
            &MapEncoding::default(),
            k,
        )
    };
    let pfm = asset("motorcycle/disp_left.pfm");
    assert!(matches!(
        load(k, disp_kind, &pfm),
        Err(IbrError::NonFinite(_))
    ));
    let k = motorcycle_intrinsics();
    let zero = DepthKind::Disparity {
        baseline: 0.0,
        doffs: DOFFS,
    };
    assert!(matches!(load(k, zero, &pfm), Err(IbrError::Invalid(m)) if m.contains("baseline")));
    let nan = DepthKind::Disparity {
        baseline: BASELINE,
        doffs: f64::NAN,
    };
    assert!(matches!(load(k, nan, &pfm), Err(IbrError::NonFinite(_))));
    match load(k, disp_kind, &asset("motorcycle/nothing.pfm")) {
        Err(IbrError::Io { path, .. }) => assert!(path.ends_with("nothing.pfm")),
        other => panic!("{other:?}"),
    }
    // A depth map one column short of the colour image: both files are named.
    let small = FloatImage::new(740, 500, 1, vec![20.0; 740 * 500]).unwrap();
    let path = scratch("mismatch").join("short.pfm");
    write_pfm(&path, &small).unwrap();
    let err = load(k, disp_kind, &path).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            IbrError::SizeMismatch {
                got_w: 740,
                want_w: 741,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("short.pfm") && msg.contains("left.png"),
        "{msg}"
    );

    let layer = motorcycle();
    assert!(matches!(
        layer.reference_view(NO_LAYER),
        Err(IbrError::Invalid(_))
    ));
    let right = load_color(asset("motorcycle/right.png")).unwrap();
    let same_place = layer.camera;
    assert!(matches!(
        layer.second_view(&right, &same_place, 0, &MeshSettings::default()),
        Err(IbrError::Degenerate(_))
    ));
    let mut nan_pose = layer.rectified_second_camera().unwrap();
    nan_pose.pose.translation.y = f64::NAN;
    assert!(matches!(
        layer.second_view(&right, &nan_pose, 0, &MeshSettings::default()),
        Err(IbrError::NonFinite(_))
    ));
}

/// A textured 64x48 image (every pixel different).
fn texture(w: u32, h: u32) -> ColorImage {
    let px = (0..w * h).map(|i| {
        [
            (i % w * 3) as u8,
            (i / w * 5) as u8,
            (i % 7 * 30) as u8,
            255,
        ]
    });
    ColorImage::new(w, h, px.collect()).unwrap()
}

/// The plane `n . X = 1` (camera-1 coordinates) seen by two general cameras, and the exact
/// match of every pixel of image 1.
struct PlaneScene {
    cam1: Camera,
    cam2: Camera,
    n: DVec3,
    matches: CorrespondenceMap,
}

fn plane_scene() -> PlaneScene {
    let cam1 = Camera::new(
        Intrinsics {
            focal: 80.0,
            aspect: 1.05,
            skew: 0.2,
            principal: DVec2::new(31.0, 25.0),
        },
        Pose::IDENTITY,
    );
    let cam2 = Camera::new(
        Intrinsics::new(90.0, DVec2::new(33.0, 23.5)),
        Pose::new(
            rotation(DVec3::new(0.1, 1.0, 0.05), 0.12),
            DVec3::new(-0.4, 0.05, 0.1),
        ),
    );
    let n = DVec3::new(0.03, -0.02, 0.2);
    let (w, h) = (64u32, 48u32);
    let targets = (0..w * h)
        .map(|i| {
            let x1 = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let ray = cam1.intrinsics.inverse_matrix() * x1.extend(1.0);
            cam2.project(ray / n.dot(ray))
        })
        .collect();
    PlaneScene {
        cam1,
        cam2,
        n,
        matches: CorrespondenceMap::new(w, h, targets).unwrap(),
    }
}

#[test]
fn exact_matches_of_a_plane_give_its_depth() {
    let s = plane_scene();
    let img = texture(64, 48);
    let layer = CorrespondenceLayer::new(
        img.clone(),
        img,
        &s.matches,
        s.cam1,
        s.cam2,
        &PairSettings::default(),
    )
    .unwrap();
    assert_eq!(layer.stats.used, 64 * 48);
    let [v1, v2] = layer.reference_views(3).unwrap();
    for i in 0..v1.frame.len() {
        let x1 = DVec2::new((i % 64) as f64 + 0.5, (i / 64) as f64 + 0.5);
        let ray = s.cam1.intrinsics.inverse_matrix() * x1.extend(1.0);
        let want = 1.0 / s.n.dot(ray);
        let got = layer.depth1.values[i] as f64;
        // f32 storage limits this to ~1e-7 relative.
        assert!(
            (got / want - 1.0).abs() < 1e-6,
            "pixel {i}: {got} vs {want}"
        );
        assert_eq!(v1.frame.layer[i], 3);
    }
    // View 2: where covered, its depth is the plane's depth along camera 2's rays.
    let rel = s.cam1.relative_pose(&s.cam2);
    let plane_in_2 = |x2: DVec2| {
        // Points X1 = R^T (X2 - t) on n . X1 = 1: along the ray X2 = z r, solve for z.
        let r = s.cam2.intrinsics.inverse_matrix() * x2.extend(1.0);
        let rt = rel.rotation.transpose();
        (1.0 + s.n.dot(rt * rel.translation)) / s.n.dot(rt * r)
    };
    let mut covered = 0;
    for i in 0..v2.frame.len() {
        if v2.frame.is_covered(i) {
            covered += 1;
            let want = plane_in_2(DVec2::new((i % 64) as f64 + 0.5, (i / 64) as f64 + 0.5));
            let got = v2.frame.depth[i] as f64;
            assert!(
                (got / want - 1.0).abs() < 1e-5,
                "view 2 pixel {i}: {got} vs {want}"
            );
        }
    }
    assert!(covered > 64 * 48 / 2, "{covered}");
}

#[test]
fn matches_off_their_epipolar_line_are_rejected_and_counted() {
    let s = plane_scene();
    let mut matches = s.matches.clone();
    let (a, a4) = relative_projection(&s.cam1, &s.cam2);
    let mut moved = 0;
    for (i, t) in matches.targets.iter_mut().enumerate() {
        if i % 10 == 0 {
            // Push the match 3 px across its epipolar line.
            let x1 = DVec3::new((i % 64) as f64 + 0.5, (i / 64) as f64 + 0.5, 1.0);
            let l = a4.cross(a * x1);
            let normal = DVec2::new(l.x, l.y).normalize();
            *t = t.map(|x| x + 3.0 * normal);
            moved += 1;
        } else if i % 10 == 5 {
            *t = None;
        }
    }
    let img = texture(64, 48);
    let settings = PairSettings {
        epipolar_tolerance_px: 1.0,
        ..Default::default()
    };
    let layer =
        CorrespondenceLayer::new(img.clone(), img, &matches, s.cam1, s.cam2, &settings).unwrap();
    assert_eq!(layer.stats.off_epipolar, moved);
    assert_eq!(layer.stats.missing, 64 * 48 / 10);
    assert_eq!(layer.stats.used, 64 * 48 - moved - 64 * 48 / 10);
    let v1 = layer.first_view(0).unwrap();
    assert_eq!(v1.frame.covered_count(), layer.stats.used);
    assert!(!v1.frame.is_covered(0) && !v1.frame.is_covered(5) && v1.frame.is_covered(1));
}

#[test]
fn motorcycle_correspondence_layer_agrees_with_the_depth_layer() {
    let (depth_layer, dv1, dv2) = motorcycle_views();
    let k2 = Intrinsics::new(F, DVec2::new(CX + DOFFS, CY));
    let cam2 = Camera::new(
        k2,
        Pose::new(DMat3::IDENTITY, DVec3::new(-BASELINE, 0.0, 0.0)),
    );
    let layer = CorrespondenceLayer::load(
        asset("motorcycle/left.png"),
        asset("motorcycle/right.png"),
        asset("motorcycle/disp_left.pfm"),
        CorrespondenceFormat::Disparity,
        &MapEncoding::default(),
        Camera::new(motorcycle_intrinsics(), Pose::IDENTITY),
        cam2,
        &PairSettings::default(),
    )
    .unwrap();
    let disp = disparity();
    assert_eq!(layer.stats.used, disp.valid_count());
    assert_eq!(layer.stats.off_epipolar, 0);
    let [v1, v2] = layer.reference_views(0).unwrap();
    for (i, (&a, &b)) in v1.frame.depth.iter().zip(&dv1.frame.depth).enumerate() {
        assert_eq!(v1.frame.layer[i], dv1.frame.layer[i]);
        if v1.frame.is_covered(i) {
            assert!((a / b - 1.0).abs() < 1e-5, "pixel {i}: {a} vs {b}");
        }
    }
    let agree = (0..v2.frame.len())
        .filter(|&i| {
            v2.frame.layer[i] == dv2.frame.layer[i]
                && (!v2.frame.is_covered(i)
                    || (v2.frame.depth[i] / dv2.frame.depth[i] - 1.0).abs() < 1e-4)
        })
        .count();
    assert!(agree as f64 > 0.999 * v2.frame.len() as f64, "{agree}");
    assert_eq!(v2.camera, depth_layer.rectified_second_camera().unwrap());
}

#[test]
fn flow_files_round_trip_and_disparity_means_x_minus_d() {
    let disp = ScalarMap::new(3, 2, vec![1.0, 2.0, f32::INFINITY, 0.5, 0.0, 3.0]).unwrap();
    let m = CorrespondenceMap::from_disparity(&disp);
    assert_eq!(m.targets[0], Some(DVec2::new(-0.5, 0.5)));
    assert_eq!(m.targets[1], Some(DVec2::new(-0.5, 0.5)));
    assert_eq!(m.targets[2], None);
    assert_eq!(m.targets[5], Some(DVec2::new(-0.5, 1.5)));
    let path = scratch("flow").join("flow.pfm");
    write_pfm(&path, &m.to_flow()).unwrap();
    let back = CorrespondenceMap::load(&path, CorrespondenceFormat::Flow, &MapEncoding::default())
        .unwrap();
    assert_eq!(back, m);
    // A one-channel file is not a flow map.
    let one = scratch("flow").join("one.pfm");
    write_pfm(&one, &disp.to_float_image()).unwrap();
    let err = CorrespondenceMap::load(&one, CorrespondenceFormat::Flow, &MapEncoding::default());
    assert!(matches!(err, Err(IbrError::BadFile { reason, .. }) if reason.contains("3 channels")));
}

#[test]
fn pair_cameras_round_trip_through_the_projection_and_degenerate_pairs_fail() {
    let s = plane_scene();
    let (a, a4) = relative_projection(&s.cam1, &s.cam2);
    let (c1, c2) = cameras_from_projection(s.cam1.intrinsics, s.cam2.intrinsics, a, a4).unwrap();
    assert_eq!(c1.pose, Pose::IDENTITY);
    let rel = s.cam1.relative_pose(&s.cam2);
    assert!((c2.pose.translation - rel.translation).length() < 1e-12);
    assert!((c2.pose.rotation - rel.rotation).abs_diff_eq(DMat3::ZERO, 1e-12));
    // A projective (non-Euclidean) A is refused.
    let skewed = a * DMat3::from_diagonal(DVec3::new(1.0, 1.3, 1.0));
    assert!(matches!(
        cameras_from_projection(s.cam1.intrinsics, s.cam2.intrinsics, skewed, a4),
        Err(IbrError::Invalid(_))
    ));
    // Cameras with one centre cannot triangulate.
    let img = texture(64, 48);
    let turned = Camera::new(
        s.cam2.intrinsics,
        Pose::new(rotation(DVec3::Y, 0.1), DVec3::ZERO),
    );
    let err = CorrespondenceLayer::new(
        img.clone(),
        img.clone(),
        &s.matches,
        s.cam1,
        turned,
        &PairSettings::default(),
    );
    assert!(matches!(err, Err(IbrError::Degenerate(_))));
    let mut nan = s.cam2;
    nan.intrinsics.principal.x = f64::INFINITY;
    let err = CorrespondenceLayer::new(
        img.clone(),
        img,
        &s.matches,
        s.cam1,
        nan,
        &PairSettings::default(),
    );
    assert!(matches!(err, Err(IbrError::NonFinite(_))));
}

#[test]
fn a_sixteen_bit_depth_png_gives_metric_depth_and_zero_means_uncovered() {
    // A slanted plane, stored in millimetres, with a hole of zeros.
    let (w, h) = (40u32, 30u32);
    let raw: Vec<u16> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if (10..14).contains(&x) && (5..8).contains(&y) {
                0
            } else {
                (2000 + 10 * x + 3 * y) as u16
            }
        })
        .collect();
    let dir = scratch("depth16");
    let (depth_path, color_path) = (dir.join("depth.png"), dir.join("color.png"));
    bevy_layered_ibr::io::write_png_gray16(&depth_path, w, h, &raw).unwrap();
    let color = texture(w, h);
    bevy_layered_ibr::io::write_png_rgba(&color_path, w, h, &color.pixels).unwrap();
    let k = Intrinsics::new(50.0, DVec2::new(20.0, 15.0));
    let enc = MapEncoding {
        scale: 0.001,
        invalid: Some(0),
    };
    let layer = DepthLayer::load(&color_path, &depth_path, DepthKind::Depth, &enc, k).unwrap();
    assert!(layer.rectified_second_camera().is_none());
    let v = layer.reference_view(7).unwrap();
    assert_eq!(v.frame.covered_count(), (w * h - 12) as usize);
    for (i, &r) in raw.iter().enumerate() {
        if r == 0 {
            assert_eq!(v.frame.layer[i], NO_LAYER);
        } else {
            assert_eq!(v.frame.layer[i], 7);
            assert!((v.frame.depth[i] as f64 - r as f64 * 1e-3).abs() < 1e-6);
        }
    }
    // A second view moved 5 cm to the right: a point's depth is unchanged, its image shifts
    // left by f * 0.05 / Z (about 1.2 px), so the right view's column x sees the left's column
    // near x + 1.2.
    let cam2 = Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(-0.05, 0.0, 0.0)));
    let v2 = layer
        .second_view(&color, &cam2, 7, &MeshSettings::default())
        .unwrap();
    let (x, y) = (25u32, 20u32);
    let z = v2.frame.depth[v2.frame.index(x, y)] as f64;
    // Solve x + 0.5 = xl - f b / Z(xl) with Z(xl) = 2 + 0.01 (xl - 0.5) + 0.003 y (xl a centre).
    let zl = |xl: f64| 2.0 + 0.01 * (xl - 0.5) + 0.003 * y as f64;
    let mut xl = x as f64 + 0.5 + 1.2;
    for _ in 0..50 {
        xl = x as f64 + 0.5 + 50.0 * 0.05 / zl(xl);
    }
    // The mesh interpolates 1/Z between pixel centres, this depth is linear in x: they differ
    // by up to ~1.3e-5 here; a pixel's error would be 1e-2.
    assert!((z - zl(xl)).abs() < 3e-5, "{z} vs {}", zl(xl));
}

/// An exact rectified pair: a textured wall at Z = 10 and a card at Z = 4 in front of it, both
/// views ray-cast with their own depth (camera Z, the same as world Z for this pair).
fn exact_pair_view(camera: &Camera, w: u32, h: u32) -> (ColorImage, ScalarMap) {
    let kinv = camera.intrinsics.inverse_matrix();
    let o = camera.center();
    let (mut px, mut zs) = (Vec::new(), Vec::new());
    for y in 0..h {
        for x in 0..w {
            let d = kinv * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
            let card = o + d * (4.0 / d.z);
            let (p, z) = if (-0.5..0.3).contains(&card.x) && (-0.4..0.4).contains(&card.y) {
                (card, 4.0)
            } else {
                (o + d * (10.0 / d.z), 10.0)
            };
            let v = 128.0 + 100.0 * (3.0 * p.x).sin() * (2.0 * p.y + z).cos();
            px.push([v as u8, (z * 20.0) as u8, 255 - v as u8, 255]);
            zs.push(z as f32);
        }
    }
    (
        ColorImage::new(w, h, px).unwrap(),
        ScalarMap::new(w, h, zs).unwrap(),
    )
}

#[test]
fn a_second_view_with_its_own_depth_keeps_what_only_it_sees() {
    let (w, h) = (120, 80);
    let k = Intrinsics::new(100.0, DVec2::new(60.0, 40.0));
    let left = Camera::new(k, Pose::IDENTITY);
    let right = Camera::new(
        k,
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.4, 0.0, 0.0)),
    );
    let (c1, z1) = exact_pair_view(&left, w, h);
    let (c2, z2) = exact_pair_view(&right, w, h);
    let layer = DepthLayer::new(c1, z1, left).unwrap();
    let carried = layer
        .second_view(&c2, &right, 0, &MeshSettings::default())
        .unwrap();
    let own = layer.second_view_with_depth(&c2, &z2, &right, 0).unwrap();
    // Its own depth, exactly, at every pixel: nothing of view 2 is discarded.
    for i in 0..own.frame.len() {
        assert!(own.frame.is_covered(i));
        assert_eq!(own.frame.depth[i], z2.values[i]);
        assert_eq!(own.frame.color[i], c2.pixels[i]);
    }
    // Carried from view 1, the strip beyond view 1's field of view (f b / Z = 4 px of the wall,
    // 80 rows) and the wall the card hides from view 1 (f b (1/4 - 1/10) = 6 px beside the
    // card, 20 rows: 0.8 tall at Z = 4) are lost: 440 pixels, give or take the rounding at
    // the edges.
    let lost = (0..own.frame.len())
        .filter(|&i| !carried.frame.is_covered(i))
        .count();
    assert!(
        (4 * 80 + 6 * 20 - 20..=4 * 80 + 6 * 20 + 60).contains(&lost),
        "{lost} pixels uncovered"
    );
    // Where view 1 sees the surface too, the carried depth is the surface's (within a pixel of
    // the card's silhouette, either surface).
    let mut agree = 0;
    let mut both = 0;
    for i in 0..own.frame.len() {
        if carried.frame.is_covered(i) {
            both += 1;
            if (carried.frame.depth[i] / own.frame.depth[i] - 1.0).abs() < 0.01 {
                agree += 1;
            }
        }
    }
    assert!(agree * 100 >= both * 98, "{agree} of {both}");
    // A depth map of another size than its image is an error naming it.
    let small = ScalarMap::new(w - 1, h, vec![10.0; ((w - 1) * h) as usize]).unwrap();
    let err = layer
        .second_view_with_depth(&c2, &small, &right, 0)
        .unwrap_err();
    assert!(matches!(err, IbrError::SizeMismatch { .. }), "{err:?}");
    assert!(err.to_string().contains("second view"), "{err}");
    // So is a camera with a NaN or one at view 1's centre.
    let mut nan = right;
    nan.pose.translation.y = f64::NAN;
    assert!(layer.second_view_with_depth(&c2, &z2, &nan, 0).is_err());
    assert!(layer.second_view_with_depth(&c2, &z2, &left, 0).is_err());
}

/// An exact rectified pair: a textured wall slanted in depth (Z = 10 + 0.5 X) and a card at
/// Z = 4 in front of it. Returns colour, camera-space depth (camera Z = world Z: no rotation,
/// centres at Z = 0) and, per pixel, the world point hit.
fn slanted_pair_view(camera: &Camera, w: u32, h: u32) -> (ColorImage, ScalarMap, Vec<DVec3>) {
    let kinv = camera.intrinsics.inverse_matrix();
    let o = camera.center();
    let (mut px, mut zs, mut hits) = (Vec::new(), Vec::new(), Vec::new());
    for y in 0..h {
        for x in 0..w {
            let d = kinv * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
            let card = o + d * (4.0 / d.z);
            let p = if (-0.5..0.3).contains(&card.x) && (-0.4..0.4).contains(&card.y) {
                card
            } else {
                o + d * ((10.0 + 0.5 * o.x - o.z) / (d.z - 0.5 * d.x))
            };
            px.push(slanted_pair_color(p));
            zs.push(p.z as f32);
            hits.push(p);
        }
    }
    (
        ColorImage::new(w, h, px).unwrap(),
        ScalarMap::new(w, h, zs).unwrap(),
        hits,
    )
}

/// The texture of [`slanted_pair_view`]'s surfaces at world point `p`: smooth enough that a
/// resampled pixel is close to the exact one.
fn slanted_pair_color(p: DVec3) -> [u8; 4] {
    let v = 128.0 + 90.0 * (2.0 * p.x).sin() * (1.5 * p.y + p.z).cos();
    [v as u8, (p.z * 20.0) as u8, 255 - v as u8, 255]
}

#[test]
fn what_only_view_2_sees_reaches_the_view_with_the_farther_surface_depth() {
    use bevy_layered_ibr::layer::depth::SecondView;
    use bevy_layered_ibr::layer::occlusion::Confidence;
    use bevy_layered_ibr::metrics::psnr;
    use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};

    let (w, h) = (120, 80);
    let k = Intrinsics::new(100.0, DVec2::new(60.0, 40.0));
    let left = Camera::new(k, Pose::IDENTITY);
    let right = Camera::new(
        k,
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.4, 0.0, 0.0)),
    );
    let (c1, z1, _) = slanted_pair_view(&left, w, h);
    let (c2, z2, _) = slanted_pair_view(&right, w, h);
    let layer = DepthLayer::new(c1, z1.clone(), left).unwrap();
    let second = SecondView {
        color: &c2,
        camera: right,
        depth: None,
    };
    let filled = layer
        .views(0, Some(second), &MeshSettings::default())
        .unwrap();
    let off = MeshSettings {
        occlusion_fill: false,
        ..MeshSettings::default()
    };
    let carried = layer.views(0, Some(second), &off).unwrap();
    // View 1 has a depth everywhere: nothing to infer there.
    assert_eq!(filled[0].counts().measured, (w * h) as usize);
    // View 2: the strip beyond view 1's field of view (f b / Z: about 3 px of the wall at its
    // right edge, 80 rows) and the wall beside the card that the card hides from view 1
    // (f b (1/4 - 1/Z): about 6 px, 20 rows) are inferred, with the wall's depth.
    let counts = filled[1].counts();
    assert_eq!(counts.none, 0);
    assert_eq!(counts.inferred, carried[1].counts().none);
    assert!(counts.inferred > 2 * 80 + 5 * 20, "{counts:?}");
    let mut worst: f64 = 0.0;
    for (i, c) in filled[1].confidence.iter().enumerate() {
        if *c == Confidence::Inferred {
            // On the wall (the farther surface), to 1/Z extended linearly: exact for a plane,
            // up to f32 rounding.
            assert!(z2.values[i] > 6.0, "pixel {i} is on the card");
            worst = worst.max((filled[1].view.frame.depth[i] / z2.values[i] - 1.0).abs() as f64);
        }
    }
    assert!(worst < 1e-3, "inferred depth off by {worst}");

    // A view beyond view 2 (0.15 further right): its pixels whose surface point view 2 sees
    // and view 1 does not.
    let virt = Camera::new(
        k,
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.55, 0.0, 0.0)),
    );
    let (exact, exact_z, hits) = slanted_pair_view(&virt, w, h);
    let sees = |cam: &Camera, z: &ScalarMap, p: DVec3| {
        let q = cam.project(p)?;
        let (x, y) = (q.x.floor(), q.y.floor());
        let inside = x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64;
        let zc = cam.pose.transform_point(p).z;
        inside
            .then(|| (z.values[(y as u32 * w + x as u32) as usize] as f64 / zc - 1.0).abs() < 0.01)
    };
    let strip: Vec<bool> = hits
        .iter()
        .map(|&p| sees(&right, &z2, p) == Some(true) && sees(&left, &z1, p) != Some(true))
        .collect();
    let n_strip = strip.iter().filter(|&&s| s).count();
    assert!(n_strip > 2 * 80 + 5 * 20, "{n_strip}");
    let mut renderer = ViewRenderer::new();
    let settings = RenderSettings::default();
    let mut render = |views: &[bevy_layered_ibr::layer::depth::ConfidentView]| {
        let refs: Vec<&ReferenceView> = views.iter().map(|v| &v.view).collect();
        renderer
            .render(&refs, &virt, w, h, &settings)
            .unwrap()
            .frame
            .clone()
    };
    let with_rule = render(&filled);
    let without = render(&carried);
    let on = psnr(&with_rule.color, &exact.pixels, Some(&strip)).unwrap();
    let before = psnr(&without.color, &exact.pixels, Some(&strip)).unwrap();
    // The strip is drawn from view 2's own pixels, at the wall's depth.
    let mut depth_ok = 0;
    for i in (0..strip.len()).filter(|&i| strip[i]) {
        if with_rule.is_covered(i) && (with_rule.depth[i] / exact_z.values[i] - 1.0).abs() < 0.01 {
            depth_ok += 1;
        }
    }
    println!(
        "strip: {n_strip} px, PSNR {on:.2} dB with the rule, {before:.2} dB without; depth within 1 % at {depth_ok}"
    );
    assert!(depth_ok * 100 >= n_strip * 98, "{depth_ok} of {n_strip}");
    assert!(on > 30.0, "{on}");
    assert!(on > before + 3.0, "{on} vs {before}");
}

#[test]
fn invalid_depth_inside_a_plane_gets_the_plane_back() {
    use bevy_layered_ibr::layer::occlusion::Confidence;
    // The slanted wall alone, seen by the left camera, with blocks of invalid depth (NaN,
    // +inf, 0 and negative: a matcher's unknown pixels) inside it.
    let (w, h) = (120, 80);
    let k = Intrinsics::new(100.0, DVec2::new(60.0, 40.0));
    let left = Camera::new(k, Pose::IDENTITY);
    let kinv = k.inverse_matrix();
    let truth: Vec<f32> = (0..w * h)
        .map(|i| {
            let d = kinv * DVec3::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5, 1.0);
            (10.0 / (d.z - 0.5 * d.x) * d.z) as f32
        })
        .collect();
    let mut holes = truth.clone();
    let bad = [f32::NAN, f32::INFINITY, 0.0, -3.0];
    for (b, (x0, y0)) in [(10u32, 10u32), (50, 30), (90, 60), (30, 55)]
        .iter()
        .enumerate()
    {
        for y in *y0..y0 + 8 {
            for x in *x0..x0 + 12 {
                holes[(y * w + x) as usize] = bad[b];
            }
        }
    }
    let color = texture(w, h);
    let layer = DepthLayer::new(color, ScalarMap::new(w, h, holes).unwrap(), left).unwrap();
    let views = layer.views(3, None, &MeshSettings::default()).unwrap();
    let v = &views[0];
    assert_eq!(v.counts().inferred, 4 * 8 * 12);
    for (i, &t) in truth.iter().enumerate() {
        assert!(v.view.frame.is_covered(i) && v.view.frame.layer[i] == 3);
        if v.confidence[i] == Confidence::Inferred {
            // 1/Z interpolated along the row between the two sides of the gap: exact for a
            // plane, up to f32 rounding.
            let err = (v.view.frame.depth[i] / t - 1.0).abs();
            assert!(err < 1e-5, "pixel {i}: {err}");
        }
    }
    // Never where the layer has no colour: a transparent pixel stays uncovered.
    let mut clear = texture(w, h);
    clear.pixels[(12 * w + 15) as usize][3] = 0;
    let mut holes = truth.clone();
    holes[(12 * w + 15) as usize] = f32::INFINITY;
    let layer = DepthLayer::new(clear, ScalarMap::new(w, h, holes).unwrap(), left).unwrap();
    let v = &layer.views(3, None, &MeshSettings::default()).unwrap()[0];
    assert!(!v.view.frame.is_covered((12 * w + 15) as usize));
    assert_eq!(v.counts().inferred, 0);
    // A layer whose every depth is invalid is an error naming the view.
    let none = ScalarMap::new(w, h, vec![f32::INFINITY; (w * h) as usize]).unwrap();
    let layer = DepthLayer::new(texture(w, h), none, left).unwrap();
    let err = layer.views(3, None, &MeshSettings::default()).unwrap_err();
    assert!(err.to_string().contains("view 1"), "{err}");
}
