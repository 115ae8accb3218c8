//! Registration of real and synthetic image pairs: dense flow against ground truth, `F`, focal
//! length and pose against known calibrations, refusal of pairs that do not determine a
//! geometry, and the cache.
//!
//! Thresholds are the values measured when the tests were written plus a small margin (see the
//! README's registration section for the numbers).

use std::path::Path;

use crate::common::asset;
use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::geometry::Match;
use bevy_layered_ibr::io::{ColorImage, MapEncoding, load_color, load_pfm_map};
use bevy_layered_ibr::layer::correspondence::{
    CorrespondenceLayer, CorrespondenceMap, PairSettings,
};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::registration::evaluate::{
    ReferenceCalibration, disparity_errors, fundamental_distance, occluded_from_disparity,
    rotation_angle_deg, translation_angle_deg,
};
use bevy_layered_ibr::registration::undistort::undistort;
use bevy_layered_ibr::registration::{
    CacheStatus, FocalEstimate, FundamentalSource, PairRegistration, RegistrationSettings, Stage,
    register_files, register_pair, register_pair_with_progress,
};
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::{Camera, Intrinsics, Pose};
use glam::{DMat3, DVec2, DVec3};

/// A band-limited texture: a sum of sinusoids with fixed pseudo-random directions and phases.
fn texture(x: f64, y: f64) -> f64 {
    let mut s = 0.0;
    let mut seed = 12345u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for k in 0..14 {
        let freq = 0.06 + 0.5 * next();
        let ang = std::f64::consts::TAU * next();
        let ph = std::f64::consts::TAU * next();
        let amp = 30.0 / (1.0 + 0.3 * k as f64);
        s += amp * (freq * (ang.cos() * x + ang.sin() * y) + ph).sin();
    }
    (128.0 + s).clamp(0.0, 255.0)
}

fn grey_image(w: u32, h: u32, f: impl Fn(f64, f64) -> f64) -> ColorImage {
    let px = (0..w * h)
        .map(|i| {
            let v = f((i % w) as f64 + 0.5, (i / w) as f64 + 0.5).round() as u8;
            [v, v, v, 255]
        })
        .collect();
    ColorImage::new(w, h, px).unwrap()
}

/// The horizontal shift of the synthetic right image: the right image at `(x, y)` shows the
/// texture at `x + shift(x, y)`.
fn shift(x: f64, y: f64) -> f64 {
    7.0 + 3.0 * (x / 37.0).sin() + 0.01 * y
}

/// A rectified synthetic pair and, per left pixel, its true match's x.
fn synthetic_pair(w: u32, h: u32) -> (ColorImage, ColorImage, Vec<f64>) {
    let left = grey_image(w, h, texture);
    let right = grey_image(w, h, |x, y| texture(x + shift(x, y), y));
    // Left x1 shows texture(x1); right x2 shows texture(x2 + shift(x2)): x2 + shift(x2) = x1.
    let truth = (0..w * h)
        .map(|i| {
            let (x1, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let mut x2 = x1 - 7.0;
            for _ in 0..50 {
                x2 = x1 - shift(x2, y);
            }
            x2
        })
        .collect();
    (left, right, truth)
}

#[test]
fn synthetic_rectified_pair_is_registered_to_a_tenth_of_a_pixel() {
    let (w, h) = (256, 192);
    let (a, b, truth) = synthetic_pair(w, h);
    let r = register_pair(&a, &b, &RegistrationSettings::default()).unwrap();
    let f = &r.flow.forward;
    let (mut n, mut sum, mut sum_y, mut worst) = (0usize, 0.0, 0.0, 0.0f64);
    for (i, (u, x2)) in f.flow.iter().zip(&truth).enumerate() {
        if !f.valid[i] {
            continue;
        }
        let x1 = (i % w as usize) as f64 + 0.5;
        let e = (x1 + u[0] as f64 - x2).abs();
        n += 1;
        sum += e;
        sum_y += (u[1] as f64).abs();
        worst = worst.max(e);
    }
    let coverage = n as f64 / f.flow.len() as f64;
    let (mae, mae_y) = (sum / n as f64, sum_y / n as f64);
    println!(
        "synthetic: coverage {coverage:.3}, mae {mae:.4} px, |dy| {mae_y:.4} px, worst {worst:.3}"
    );
    // Measured: coverage 0.96, mae 0.050 px, |dy| 0.007 px.
    assert!(coverage > 0.85, "coverage {coverage}");
    assert!(mae < 0.1, "mean error {mae}");
    assert!(mae_y < 0.05, "vertical error {mae_y}");
    // A rectified pair: the focal length is not determined, and the pose is a sideways move.
    let g = &r.geometry;
    assert!(
        matches!(g.focal, FocalEstimate::NotRecoverable { .. }),
        "{:?}",
        g.focal
    );
    assert!(
        g.epipole1.z.abs() < 1e-3 && g.epipole2.z.abs() < 1e-3,
        "{g:?}"
    );
    // Image 2 is the scene seen from the right (content moves left): t along -x.
    let t_err = translation_angle_deg(g.pose.translation, DVec3::new(-1.0, 0.0, 0.0));
    assert!(t_err < 2.0, "translation {:?}", g.pose.translation);
    assert!(rotation_angle_deg(&g.pose.rotation, &DMat3::IDENTITY) < 0.5);
}

#[test]
fn epipolar_pass_puts_every_match_on_the_cameras_epipolar_line() {
    let (a, b, _) = synthetic_pair(200, 150);
    let reports = std::sync::Mutex::new(Vec::new());
    let r = register_pair_with_progress(&a, &b, &RegistrationSettings::default(), &|p| {
        reports.lock().unwrap().push(p)
    })
    .unwrap();
    // Progress: every free level, the geometry, every epipolar level, done; never backwards.
    let reports = reports.into_inner().unwrap();
    let stages: Vec<Stage> = reports.iter().map(|p| p.stage).collect();
    assert!(stages.contains(&Stage::Free { level: 0 }) && stages.contains(&Stage::Geometry));
    assert!(stages.contains(&Stage::Epipolar { level: 0 }), "{stages:?}");
    assert_eq!(
        reports.last().map(|p| (p.stage, p.fraction)),
        Some((Stage::Done, 1.0))
    );
    assert!(
        reports.windows(2).all(|w| w[0].fraction <= w[1].fraction),
        "{reports:?}"
    );
    let f = r.geometry.camera_fundamental;
    let mut worst = 0.0f64;
    for (i, t) in r.correspondence.targets.iter().enumerate() {
        let Some(x2) = t else { continue };
        let x1 = DVec3::new((i % 200) as f64 + 0.5, (i / 200) as f64 + 0.5, 1.0);
        let l = f * x1;
        worst = worst.max(l.dot(x2.extend(1.0)).abs() / (l.x * l.x + l.y * l.y).sqrt());
    }
    assert!(worst < 1e-3, "a match is {worst} px off its epipolar line");
    // So the correspondence layer, which checks matches against the cameras, keeps them all.
    let layer = r.layer(a, b, &PairSettings::default()).unwrap();
    assert_eq!(layer.stats.off_epipolar, 0);
    assert_eq!(
        layer.stats.used + layer.stats.behind,
        r.correspondence.valid_count()
    );
}

/// The Motorcycle calibration (assets/ATTRIBUTION.md).
fn motorcycle_cameras() -> (Camera, Camera) {
    let p = DVec2::new(311.193, 254.877);
    let k1 = Intrinsics::new(994.978, p);
    let k2 = Intrinsics::new(994.978, p + DVec2::new(31.086, 0.0));
    let pose = Pose::new(DMat3::IDENTITY, DVec3::new(-0.193001, 0.0, 0.0));
    (Camera::new(k1, Pose::IDENTITY), Camera::new(k2, pose))
}

/// PSNR of view 1 transferred into camera 2 against image 2, on the covered pixels.
fn right_view_psnr(layer: &CorrespondenceLayer, right: &ColorImage) -> (f64, f64) {
    let view = layer.first_view(0).unwrap();
    let mut renderer = ViewRenderer::new();
    let out = renderer
        .render(
            &[&view],
            &layer.camera2,
            right.width,
            right.height,
            &RenderSettings::default(),
        )
        .unwrap();
    let mask: Vec<bool> = (0..out.frame.len())
        .map(|i| out.frame.is_covered(i))
        .collect();
    let share = mask.iter().filter(|m| **m).count() as f64 / mask.len() as f64;
    (
        psnr(&out.frame.color, &right.pixels, Some(&mask)).unwrap(),
        share,
    )
}

#[test]
fn motorcycle_disparity_and_view_synthesis_against_ground_truth() {
    let left = load_color(asset("motorcycle/left.png")).unwrap();
    let right = load_color(asset("motorcycle/right.png")).unwrap();
    let gt = load_pfm_map(asset("motorcycle/disp_left.pfm"), &MapEncoding::default()).unwrap();
    let r = register_pair(&left, &right, &RegistrationSettings::default()).unwrap();
    let f = &r.flow.forward;
    let all = disparity_errors(f, &gt, false, None).unwrap();
    let visible: Vec<bool> = occluded_from_disparity(&gt).iter().map(|o| !o).collect();
    let vis = disparity_errors(f, &gt, false, Some(&visible)).unwrap();
    let kept = disparity_errors(f, &gt, true, None).unwrap();
    println!("all {all:?}\nnon-occluded {vis:?}\nreliable {kept:?}");
    // Measured: all mae 2.34, >1 22.0 %, >2 16.9 %; non-occluded mae 1.24, >1 16.0 %,
    // >2 10.8 %; reliable 78.2 % of the ground truth with mae 0.78, >1 9.4 %, >2 5.7 %.
    assert!(
        all.mean_abs < 2.9 && all.bad1 < 0.245 && all.bad2 < 0.19,
        "{all:?}"
    );
    assert!(
        vis.mean_abs < 1.7 && vis.bad1 < 0.185 && vis.bad2 < 0.13,
        "{vis:?}"
    );
    assert!(kept.coverage > 0.74 && kept.mean_abs < 0.95, "{kept:?}");
    assert!(kept.bad1 < 0.11 && kept.bad2 < 0.07, "{kept:?}");
    // The left-right check drops most occluded pixels: measured 27 % of them kept.
    let occluded: Vec<bool> = visible.iter().map(|v| !v).collect();
    let occ = disparity_errors(f, &gt, true, Some(&occluded)).unwrap();
    println!("occluded pixels kept: {:.3}", occ.coverage);
    assert!(occ.coverage < 0.35, "{occ:?}");
    // The pair is rectified: F's epipoles are at infinity along x and the focal length is
    // reported as not recoverable rather than guessed.
    let g = &r.geometry;
    assert!(
        matches!(&g.focal, FocalEstimate::NotRecoverable { reason, .. } if reason.contains("infinity")),
        "{:?}",
        g.focal
    );
    for e in [g.epipole1, g.epipole2] {
        assert!(e.z.abs() < 1e-3 && e.y.abs() < 0.02, "epipole {e:?}");
    }
    // Camera 2 one baseline to the right: measured 0.34 degrees off, rotation 0.04 degrees.
    let t_err = translation_angle_deg(g.pose.translation, DVec3::new(-1.0, 0.0, 0.0));
    assert!(t_err < 1.0, "translation {:?}", g.pose.translation);
    assert!(rotation_angle_deg(&g.pose.rotation, &DMat3::IDENTITY) < 0.3);
    // View synthesis of the right image from the left one: recovered correspondence and
    // cameras against the ground-truth disparity and calibration. Measured 23.90 dB (93.2 %
    // covered) against 23.31 dB (95.9 %).
    let settings = PairSettings::default();
    let recovered = r.layer(left.clone(), right.clone(), &settings).unwrap();
    let (c1, c2) = motorcycle_cameras();
    let truth = CorrespondenceLayer::new(
        left.clone(),
        right.clone(),
        &CorrespondenceMap::from_disparity(&gt),
        c1,
        c2,
        &settings,
    )
    .unwrap();
    let (pr, cr) = right_view_psnr(&recovered, &right);
    let (pt, ct) = right_view_psnr(&truth, &right);
    println!("synthesis: recovered {pr:.2} dB ({cr:.3}), truth {pt:.2} dB ({ct:.3})");
    assert!(pr > pt - 0.6, "recovered {pr} dB vs ground truth {pt} dB");
    assert!(cr > 0.90, "covered {cr}");
}

/// The numbers of an RFC-8259 array of numbers nested in a JSON file, by key (JSON arrays of
/// numbers are valid RON).
fn json_array<T: serde::de::DeserializeOwned>(text: &str, key: &str) -> T {
    let start = text.find(&format!("\"{key}\"")).unwrap();
    let open = start + text[start..].find('[').unwrap();
    let mut depth = 0;
    let mut end = open;
    for (k, c) in text[open..].char_indices() {
        match c {
            '[' => depth += 1,
            ']' => {
                depth -= 1;
                if depth == 0 {
                    end = open + k + 1;
                    break;
                }
            }
            _ => {}
        }
    }
    ron::from_str(&text[open..end]).unwrap()
}

/// OpenCV's RANSAC inliers among the SIFT matches of the Leuven pair (tests/data).
fn leuven_sift_inliers() -> Vec<Match> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fundamental_leuven.json");
    let text = std::fs::read_to_string(path).unwrap();
    let m: Vec<Vec<f64>> = json_array(&text, "matches_x1y1x2y2");
    let mask: Vec<u8> = json_array(&text, "ransac_inlier_mask_1px");
    m.iter()
        .zip(&mask)
        .filter(|(v, k)| **k == 1 && v.len() == 4)
        .map(|(v, _)| (DVec2::new(v[0], v[1]), DVec2::new(v[2], v[3])))
        .collect()
}

/// Symmetric epipolar distance of a match, pixels.
fn epipolar_distance(f: &DMat3, m: &Match) -> f64 {
    let (x1, x2) = (m.0.extend(1.0), m.1.extend(1.0));
    let (l2, l1) = (*f * x1, f.transpose() * x2);
    let e = x2.dot(l2).abs();
    0.5 * (e / (l2.x * l2.x + l2.y * l2.y).sqrt() + e / (l1.x * l1.x + l1.y * l1.y).sqrt())
}

#[test]
fn leuven_focal_length_pose_and_f_against_the_calibration() {
    let a = load_color(asset("opencv/leuvenA.jpg")).unwrap();
    let b = load_color(asset("opencv/leuvenB.jpg")).unwrap();
    let cal = ReferenceCalibration::load(asset("opencv/leuven_calibration.ron")).unwrap();
    let r = register_pair(&a, &b, &RegistrationSettings::default()).unwrap();
    let g = &r.geometry;
    let FocalEstimate::Recovered {
        focal, uncertainty, ..
    } = g.focal
    else {
        panic!("focal length not recovered: {:?}", g.focal);
    };
    let rel = focal / cal.intrinsics1.focal - 1.0;
    println!(
        "focal {focal:.1} +- {uncertainty:.1} ({:+.1} %)",
        100.0 * rel
    );
    // Measured 616.0 +- 1.5 px against 651.4 (-5.4 %); OpenCV's SIFT matches give about 620
    // (src/geometry/focal.rs): the gap is the lens, not the matching.
    assert!(rel.abs() < 0.07, "focal {focal}");
    let reference = cal.pose.unwrap();
    let rot = rotation_angle_deg(&g.pose.rotation, &reference.rotation);
    let tra = translation_angle_deg(g.pose.translation, reference.translation);
    println!("rotation error {rot:.2} deg, translation error {tra:.2} deg");
    // Measured 1.71 and 1.12 degrees (the rotation itself is 23.4 degrees).
    assert!(rot < 2.5 && tra < 2.0, "rotation {rot}, translation {tra}");
    // F against matches it never saw: OpenCV's 198 SIFT inliers. Measured median 0.135 px.
    let sift = leuven_sift_inliers();
    let mut d: Vec<f64> = sift
        .iter()
        .map(|m| epipolar_distance(&g.fundamental, m))
        .collect();
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    println!(
        "SIFT inliers ({}): median epipolar distance {median:.3} px",
        d.len()
    );
    assert!(median < 0.3, "median {median}");
}

/// A match as the RON files write it: `((x1, y1), (x2, y2))`.
type PointPair = ((f64, f64), (f64, f64));

/// OpenCV's 54 chessboard corners of pair `NN` of the stereo sample, in the undistorted images
/// (assets/opencv/chessboard_corners.ron).
fn chessboard_corners(pair: &str) -> Vec<Match> {
    let text = std::fs::read_to_string(asset("opencv/chessboard_corners.ron")).unwrap();
    let all: std::collections::BTreeMap<String, Vec<PointPair>> = ron::from_str(&text).unwrap();
    all[pair]
        .iter()
        .map(|(a, b)| (DVec2::new(a.0, a.1), DVec2::new(b.0, b.1)))
        .collect()
}

/// Median and largest symmetric epipolar distance of matches under `f`.
fn epipolar_median_max(f: &DMat3, m: &[Match]) -> (f64, f64) {
    let mut d: Vec<f64> = m.iter().map(|m| epipolar_distance(f, m)).collect();
    d.sort_by(f64::total_cmp);
    (d[d.len() / 2], d[d.len() - 1])
}

#[test]
fn chessboard_stereo_pair_f_and_pose_against_the_calibration() {
    // A repetitive chessboard over weakly textured walls, ~128 px of disparity on the board
    // and ~40 px on the wall of a 640 px image: the dense flow alone slides along the pattern
    // and is refused; the sparse stage's distinctive corner matches find F, seed the flow and
    // fit F with the flow samples that lie on its lines.
    let cal = ReferenceCalibration::load(asset("opencv/chessboard_calibration.ron")).unwrap();
    let a = load_color(asset("opencv/left01.jpg")).unwrap();
    let b = load_color(asset("opencv/right01.jpg")).unwrap();
    let ua = undistort(&a, &cal.intrinsics1, &cal.distortion1).unwrap();
    let ub = undistort(&b, &cal.intrinsics2, &cal.distortion2).unwrap();
    let mut dense_only = RegistrationSettings::default();
    dense_only.sparse.enabled = false;
    let m = degenerate(register_pair(&ua, &ub, &dense_only));
    println!("dense stage alone: {m}");
    assert!(m.contains("agree") || m.contains("stable"), "{m}");

    let r = register_pair(&ua, &ub, &RegistrationSettings::default()).unwrap();
    let g = &r.geometry;
    let sparse = g.sparse.clone().unwrap();
    println!(
        "sparse stage: {sparse:?}, F from {:?}",
        g.fundamental_source
    );
    assert_eq!(g.fundamental_source, FundamentalSource::SparseGuided);
    // F against OpenCV's corners of the board, which the registration never saw, and the
    // reference calibration's F on the same corners (the calibration's RMS is 1.8 px).
    let corners = chessboard_corners("01");
    let reference = cal.fundamental().unwrap();
    let (med, max) = epipolar_median_max(&g.fundamental, &corners);
    let (ref_med, ref_max) = epipolar_median_max(&reference, &corners);
    let zhang = fundamental_distance(&g.fundamental, &reference, ua.width, ua.height);
    println!(
        "corners: recovered F median {med:.3} px, max {max:.3}; reference F median \
         {ref_med:.3}, max {ref_max:.3}; distance to the reference F {zhang:.2} px"
    );
    // Measured: median 0.71 px, max 2.20 (the reference's F: 0.79, 6.89).
    assert!(med < 1.0 && max < 3.0, "median {med}, max {max}");
    // The dense correspondence at the corners: the median flow of the reliable pixels within
    // 3 px of each corner, against OpenCV's partner.
    let f = &r.flow.forward;
    let w = f.width as i64;
    let mut errors = Vec::new();
    for (x1, x2) in &corners {
        let (cx, cy) = (x1.x as i64, x1.y as i64);
        let mut dx: Vec<f64> = Vec::new();
        for y in cy - 3..=cy + 3 {
            for x in cx - 3..=cx + 3 {
                let i = (y * w + x) as usize;
                if f.valid[i] {
                    dx.push(f.flow[i][0] as f64);
                }
            }
        }
        if dx.is_empty() {
            continue;
        }
        dx.sort_by(f64::total_cmp);
        errors.push((x1.x + dx[dx.len() / 2] - x2.x).abs());
    }
    errors.sort_by(f64::total_cmp);
    let wrong = errors.iter().filter(|e| **e > 5.0).count();
    println!(
        "dense flow at the corners: {} of 54 reliable, median |x error| {:.2} px, {wrong} off by \
         more than 5 px",
        errors.len(),
        errors[errors.len() / 2]
    );
    // Measured: 41 of 54 reliable, median 0.46 px, 11 off by more than 5 px (most of them by
    // two squares: a band of the board where the flow locked onto the wrong repeat and both
    // directions agree on it, so the left-right check keeps it).
    assert!(
        errors.len() >= 35,
        "{} corners with reliable flow",
        errors.len()
    );
    assert!(errors[errors.len() / 2] < 1.0 && wrong <= 14, "{errors:?}");
    // Near-parallel rig: the focal length is reported as not recoverable, not guessed.
    assert!(
        matches!(&g.focal, FocalEstimate::NotRecoverable { .. }),
        "{:?}",
        g.focal
    );

    // With the calibration's intrinsics, the pose against both reference poses (which differ
    // from each other by 6.4 degrees in the direction of t: the reference's own uncertainty).
    let mut known = RegistrationSettings::default();
    known.geometry.intrinsics = Some([cal.intrinsics1, cal.intrinsics2]);
    let rk = register_pair(&ua, &ub, &known).unwrap();
    let pose = rk.geometry.pose;
    let first = cal.pose.unwrap();
    let second = cal.other_poses[0].1;
    let rot = rotation_angle_deg(&pose.rotation, &first.rotation);
    let tra = translation_angle_deg(pose.translation, first.translation);
    let rot2 = rotation_angle_deg(&pose.rotation, &second.rotation);
    let tra2 = translation_angle_deg(pose.translation, second.translation);
    let between = translation_angle_deg(first.translation, second.translation);
    println!(
        "known intrinsics: rotation {rot:.2} / {rot2:.2} deg, translation direction \
         {tra:.2} / {tra2:.2} deg from the reference / second pose (they differ by \
         {between:.2}); t = {:?}",
        pose.translation
    );
    // Measured: rotation 1.97 / 2.19 degrees, translation direction 3.40 / 10.13 degrees (the
    // two references differ by 6.99): they disagree in t_z, the component a near-parallel rig
    // pins down worst (unit t_z: ours -0.19, the references -0.14 and -0.02).
    assert!(rot < 2.6 && rot2 < 2.8, "rotation {rot} / {rot2}");
    assert!(tra < 5.0 && tra2 < 12.0, "translation {tra} / {tra2}");
}

/// Every pair of OpenCV's chessboard stereo set (13 pairs; only pair 01 is bundled): run with
/// the Debian package `opencv-doc` unpacked (assets/opencv/README.md) as
/// `OPENCV_DOC_DATA=/tmp/ocv/usr/share/doc/opencv-doc/examples/data cargo test --release --test
/// registration -- --ignored --nocapture chessboard_set`. Each pair must be either refused or
/// registered with the focal length reported as not recoverable and, given the intrinsics, a
/// translation direction near the reference's.
#[test]
#[ignore]
fn chessboard_set_each_pair_is_refused_or_near_the_reference() {
    let Ok(dir) = std::env::var("OPENCV_DOC_DATA") else {
        println!("OPENCV_DOC_DATA is not set: nothing to survey");
        return;
    };
    let cal = ReferenceCalibration::load(asset("opencv/chessboard_calibration.ron")).unwrap();
    let reference = cal.fundamental().unwrap();
    let first = cal.pose.unwrap();
    let mut known = RegistrationSettings::default();
    known.geometry.intrinsics = Some([cal.intrinsics1, cal.intrinsics2]);
    let mut registered = 0;
    for k in [
        "01", "02", "03", "04", "05", "06", "07", "08", "09", "11", "12", "13", "14",
    ] {
        let load = |side: &str| {
            let img = load_color(Path::new(&dir).join(format!("{side}{k}.jpg"))).unwrap();
            let (ki, di) = if side == "left" {
                (&cal.intrinsics1, &cal.distortion1)
            } else {
                (&cal.intrinsics2, &cal.distortion2)
            };
            undistort(&img, ki, di).unwrap()
        };
        let (a, b) = (load("left"), load("right"));
        let corners = chessboard_corners(k);
        let (ref_med, _) = epipolar_median_max(&reference, &corners);
        let r = match register_pair(&a, &b, &RegistrationSettings::default()) {
            Err(IbrError::Degenerate(m)) => {
                println!("{k}: refused ({m})");
                continue;
            }
            other => other.unwrap(),
        };
        registered += 1;
        let g = &r.geometry;
        let (med, max) = epipolar_median_max(&g.fundamental, &corners);
        assert!(
            matches!(g.focal, FocalEstimate::NotRecoverable { .. }),
            "{k}: {:?}",
            g.focal
        );
        let pose = register_pair(&a, &b, &known).unwrap().geometry.pose;
        let rot = rotation_angle_deg(&pose.rotation, &first.rotation);
        let tra = translation_angle_deg(pose.translation, first.translation);
        println!(
            "{k}: corners median {med:.2} px, max {max:.2} (reference F {ref_med:.2}); known \
             intrinsics: rotation {rot:.2} deg, translation direction {tra:.2} deg"
        );
        assert!(tra < 10.0, "{k}: translation direction {tra} degrees off");
    }
    println!("{registered} of 13 pairs registered");
}

fn degenerate(r: Result<PairRegistration, IbrError>) -> String {
    match r {
        Err(IbrError::Degenerate(m)) => m,
        Err(e) => panic!("expected Degenerate, got {e}"),
        Ok(r) => panic!("expected an error, got a geometry {:?}", r.geometry),
    }
}

#[test]
fn bad_inputs_give_clear_errors() {
    let s = RegistrationSettings::default();
    let (a, b, _) = synthetic_pair(160, 120);
    // Different sizes.
    let small = grey_image(150, 120, texture);
    match register_pair(&a, &small, &s) {
        Err(IbrError::SizeMismatch { got_w, want_w, .. }) => {
            assert_eq!((got_w, want_w), (150, 160))
        }
        other => panic!("{other:?}"),
    }
    // Too small to register.
    let tiny = grey_image(20, 20, texture);
    assert!(matches!(
        register_pair(&tiny, &tiny, &s),
        Err(IbrError::Invalid(_))
    ));
    // Identical images: no parallax.
    let m = degenerate(register_pair(&a, &a, &s));
    assert!(m.contains("barely differ"), "{m}");
    // Textureless: nothing to match.
    let flat = grey_image(160, 120, |_, _| 120.0);
    let m = degenerate(register_pair(&flat, &flat, &s));
    assert!(m.contains("reliable matches"), "{m}");
    let ramp = grey_image(160, 120, |x, y| 60.0 + 0.5 * x + 0.3 * y);
    let ramp2 = grey_image(160, 120, |x, y| 60.0 + 0.5 * (x + 4.0) + 0.3 * y);
    let m = degenerate(register_pair(&ramp, &ramp2, &s));
    assert!(m.contains("reliable matches"), "{m}");
    // A whole image shifted: one homography explains everything, F is not determined.
    let moved = grey_image(160, 120, |x, y| texture(x + 5.0, y + 2.0));
    let m = degenerate(register_pair(&a, &moved, &s));
    assert!(m.contains("homography") || m.contains("determine"), "{m}");
    // Unrelated images.
    let other = grey_image(160, 120, |x, y| texture(1.7 * y + 300.0, 0.6 * x - 80.0));
    let m = degenerate(register_pair(&a, &other, &s));
    println!("unrelated: {m}");
    // Bad settings.
    let mut bad = RegistrationSettings::default();
    bad.flow.spacing = 0;
    assert!(matches!(
        register_pair(&a, &b, &bad),
        Err(IbrError::Invalid(_))
    ));
    bad = RegistrationSettings::default();
    bad.flow.sigma = f32::NAN;
    assert!(matches!(
        register_pair(&a, &b, &bad),
        Err(IbrError::Invalid(_))
    ));
}

#[test]
fn cache_keeps_the_result_beside_the_inputs() {
    let dir = std::env::temp_dir().join(format!("ibr-registration-cache-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (a, b, _) = synthetic_pair(160, 120);
    let (p1, p2) = (dir.join("one.png"), dir.join("two.png"));
    bevy_layered_ibr::io::write_png_rgba(&p1, a.width, a.height, &a.pixels).unwrap();
    bevy_layered_ibr::io::write_png_rgba(&p2, b.width, b.height, &b.pixels).unwrap();
    let s = RegistrationSettings::default();
    let (_, _, first, status) = register_files(&p1, &p2, &s).unwrap();
    let CacheStatus::Written(entry) = status else {
        panic!("{status:?}")
    };
    assert!(
        entry.starts_with(dir.join(".ibr-cache")),
        "{}",
        entry.display()
    );
    let (i1, _, second, status) = register_files(&p1, &p2, &s).unwrap();
    assert_eq!(status, CacheStatus::Loaded(entry.clone()));
    assert_eq!(i1, a);
    assert_eq!(first, second);
    // Other settings: another entry.
    let mut t = s.clone();
    t.flow.lambda *= 2.0;
    let (_, _, _, status) = register_files(&p1, &p2, &t).unwrap();
    assert!(
        matches!(&status, CacheStatus::Written(e) if *e != entry),
        "{status:?}"
    );
    // A damaged entry is recomputed, not trusted.
    let bytes = std::fs::read(&entry).unwrap();
    std::fs::write(&entry, &bytes[..bytes.len() / 2]).unwrap();
    let (_, _, third, status) = register_files(&p1, &p2, &s).unwrap();
    assert_eq!(status, CacheStatus::Written(entry.clone()));
    assert_eq!(third.geometry, first.geometry);
    let _ = std::fs::remove_dir_all(&dir);
}
