use super::*;
use crate::camera::{Camera, Intrinsics, Pose, rotation};
use crate::frame::NO_LAYER;
use crate::holes::classify;
use crate::transfer::TransferSettings;
use glam::{DVec2, DVec3};

/// Two reference views of one frame: a box (layer 1) in front of a background (layer 0) with a
/// step in it (disocclusions of one layer) and a column the reference does not see.
fn references() -> [ReferenceView; 2] {
    let (w, h) = (90u32, 70u32);
    let k = Intrinsics::new(80.0, DVec2::new(45.0, 35.0));
    let mut frame = Frame::new(w, h).unwrap();
    for y in 0..h {
        for x in 0..w {
            let i = frame.index(x, y);
            let in_box = (30..55).contains(&x) && (20..45).contains(&y);
            let unseen = (70..73).contains(&x) && (10..60).contains(&y);
            frame.depth[i] = if in_box {
                2.0 + 0.003 * x as f32
            } else if x < 15 {
                3.0
            } else {
                3.6 + 0.004 * y as f32
            };
            frame.layer[i] = if unseen {
                NO_LAYER
            } else if in_box {
                1
            } else {
                0
            };
            let v = (x * 31 + y * 67) as u8;
            frame.color[i] = [v, v.wrapping_mul(7), (x * 3) as u8, 200];
        }
    }
    let first = ReferenceView::new(Camera::new(k, Pose::IDENTITY), frame.clone()).unwrap();
    let second_pose = Pose::from_center(rotation(DVec3::Y, -0.02), DVec3::new(0.12, 0.0, 0.0));
    let second = ReferenceView::new(Camera::new(k, second_pose), frame).unwrap();
    [first, second]
}

/// A 160x120 view of `views` with focal length `focal` (the references have 80: above it
/// magnifies) from the `i`-th of three places, transferred by `settings`, and its holes.
fn view_of(
    views: &[&ReferenceView],
    focal: f64,
    i: usize,
    settings: &TransferSettings,
) -> (Frame, ForwardTransfer, HoleMap) {
    let c = [
        DVec3::new(0.1, 0.0, 0.1),
        DVec3::new(-0.15, 0.05, 0.3),
        DVec3::new(0.05, -0.1, -0.2),
    ][i];
    let tk = Intrinsics::new(focal, DVec2::new(80.0, 60.0));
    let cam = Camera::new(
        tk,
        Pose::from_center(rotation(DVec3::X, 0.02 * i as f64), c),
    );
    let maps: Vec<TransferMap> = views
        .iter()
        .map(|v| TransferMap::new(&v.camera, &cam).unwrap())
        .collect();
    let mut view = Frame::new(160, 120).unwrap();
    let mut transfer = ForwardTransfer::new();
    transfer.run(&mut view, views, &maps, settings).unwrap();
    let mut holes = HoleMap::new();
    classify(&view, &mut holes);
    (view, transfer, holes)
}

/// Reusing an anchor's set-up along a row gives the same bits as setting it up for every
/// hole pixel: magnified views without cell splats (cracks the EWA sum fills), a step within
/// the background (disocclusions of one layer) and a column the reference does not see
/// (extrapolated from the view), two layers, one and two references.
#[test]
fn anchor_reuse_equals_the_per_pixel_set_up() {
    let [first, second] = references();
    let views = [&first, &second];
    let settings = TransferSettings {
        splat_cells: false,
        ..TransferSettings::default()
    };
    let (mut filled, mut extrapolated) = (0, 0);
    for i in 0..3 {
        for refs in 1..=2 {
            let (view, transfer, holes) = view_of(&views[..refs], 130.0, i, &settings);
            let mut out = [view.clone(), view];
            let mut stats = [FillStats::default(); 2];
            for (k, (o, st)) in out.iter_mut().zip(&mut stats).enumerate() {
                let mut ewa = EwaFill::new();
                ewa.plain = k == 1;
                let ewa_settings = EwaSettings::default();
                *st = ewa
                    .fill(o, &holes, &transfer, &views[..refs], &ewa_settings)
                    .unwrap();
            }
            assert_eq!(stats[0], stats[1], "camera {i}, {refs} references");
            assert_eq!(out[0].color, out[1].color, "camera {i}, {refs} references");
            assert_eq!(out[0].depth, out[1].depth, "camera {i}, {refs} references");
            assert_eq!(out[0].layer, out[1].layer, "camera {i}, {refs} references");
            filled += stats[0].filled;
            extrapolated += stats[0].extrapolated;
        }
    }
    assert!(
        filled > 5_000 && extrapolated > 100,
        "{filled} {extrapolated}"
    );
}

/// Which rule of the module docs filled a pixel in [`reference_fill`].
#[derive(Clone, Copy, Debug, PartialEq)]
enum Path {
    Tent,
    Gaussian,
    Target,
}

/// The fill of intralayer hole pixel `p` written straight from the module docs, in `f64` and
/// sharing no code with [`Ctx`]: the anchor's local plane, the transfer's Jacobian on it by
/// central differences of [`TransferMap::apply`] (not the closed form), the preimage by the
/// affine map, the tent where the view magnifies, else the Gaussian sum with `exp` (not the
/// table), else the Gaussian-weighted average of the farthest surface around the pixel (only
/// farther than the anchor where the reference shows a farther surface at the preimage).
/// `None` where the pixel stays empty.
fn reference_fill(
    frame: &Frame,
    holes: &HoleMap,
    transfer: &ForwardTransfer,
    views: &[&ReferenceView],
    s: &EwaSettings,
    p: usize,
) -> Option<([f64; 4], f64, LayerId, Path)> {
    let (a, dist) = holes.anchor(p)?;
    if dist as u32 > s.max_radius {
        return None;
    }
    let (r, si) = transfer.sample(a)?;
    let layer = frame.layer[a];
    let f = &views[r].frame;
    let map = &transfer.maps()[r];
    let (rw, rh) = (f.width() as i64, f.height() as i64);
    let (sx, sy) = (si as i64 % rw, si as i64 / rw);
    let ds = f.depth[si] as f64;
    let tol = s.depth_tolerance as f64;
    let rho_s = 1.0 / ds;
    // The inverse depth of reference pixel (x, y) if it lies on the anchor's surface.
    let on = |x: i64, y: i64| -> Option<f64> {
        if x < 0 || y < 0 || x >= rw || y >= rh {
            return None;
        }
        let i = (y * rw + x) as usize;
        let d = f.depth[i] as f64;
        (f.layer[i] == layer && (d - ds).abs() <= tol * ds).then(|| 1.0 / d)
    };
    let slope = |lo: Option<f64>, hi: Option<f64>| match (lo, hi) {
        (Some(l), Some(h)) => (h - l) / 2.0,
        (Some(l), None) => rho_s - l,
        (None, Some(h)) => h - rho_s,
        (None, None) => 0.0,
    };
    let g = DVec2::new(
        slope(on(sx - 1, sy), on(sx + 1, sy)),
        slope(on(sx, sy - 1), on(sx, sy + 1)),
    );
    let xs = DVec2::new(sx as f64 + 0.5, sy as f64 + 0.5);
    let plane = |u: DVec2| rho_s + g.dot(u - xs);
    let land = |u: DVec2| map.apply(u, plane(u));
    let (m, _) = land(xs)?;
    let e = 1e-3;
    let column = |d: DVec2| Some((land(xs + d)?.0 - land(xs - d)?.0) / (2.0 * e));
    let (jx, jy) = (column(DVec2::new(e, 0.0))?, column(DVec2::new(0.0, e))?);
    let det = jx.x * jy.y - jy.x * jx.y;
    if !(det.abs() > 1e-12) {
        return None;
    }
    // K = J^-1, rows (k00, k01) and (k10, k11).
    let (k00, k01, k10, k11) = (jy.y / det, -jy.x / det, -jx.y / det, jx.x / det);
    let (px, py) = (p as u32 % frame.width(), p as u32 / frame.width());
    let d = DVec2::new(px as f64 + 0.5, py as f64 + 0.5) - m;
    let u = xs + DVec2::new(k00 * d.x + k01 * d.y, k10 * d.x + k11 * d.y);
    let rho_u = plane(u);
    if !(rho_u > 0.0) {
        return None;
    }
    let (_, depth) = map.apply(u, rho_u)?;
    if !(depth > 0.0 && depth.is_finite()) {
        return None;
    }
    let on_plane = |i: i64, j: i64| -> bool {
        let t = (j * rw + i) as usize;
        let rho = plane(DVec2::new(i as f64 + 0.5, j as f64 + 0.5));
        f.layer[t] == layer && ((f.depth[t] as f64) * rho - 1.0).abs() <= tol
    };
    let color = |i: i64, j: i64| f.color[(j * rw + i) as usize].map(|c| c as f64);
    let magnified = k00 * k00 + k01 * k01 <= 1.0 && k10 * k10 + k11 * k11 <= 1.0;
    if s.bilinear_when_magnified && magnified {
        let (gx, gy) = (u.x - 0.5, u.y - 0.5);
        let (x0, y0) = (gx.floor() as i64, gy.floor() as i64);
        let (fx, fy) = (gx - x0 as f64, gy - y0 as f64);
        let taps = [(0, 0), (1, 0), (0, 1), (1, 1)];
        let inside = x0 >= 0 && y0 >= 0 && x0 + 1 < rw && y0 + 1 < rh;
        if inside && taps.iter().all(|&(i, j)| on_plane(x0 + i, y0 + j)) {
            let mut acc = [0.0; 4];
            for (i, j) in taps {
                let wt = if i == 1 { fx } else { 1.0 - fx } * if j == 1 { fy } else { 1.0 - fy };
                let c = color(x0 + i, y0 + j);
                for (a, c) in acc.iter_mut().zip(c) {
                    *a += wt * c;
                }
            }
            return Some((acc, depth, layer, Path::Tent));
        }
    }
    // V = V_r + K V_h K^T in reference pixels, cut at `cutoff` standard deviations.
    let (vr, vh) = (s.reconstruction_variance as f64, s.lowpass_variance as f64);
    let (vxx, vxy, vyy) = (
        vr + vh * (k00 * k00 + k01 * k01),
        vh * (k00 * k10 + k01 * k11),
        vr + vh * (k10 * k10 + k11 * k11),
    );
    let vdet = vxx * vyy - vxy * vxy;
    let c2 = (s.cutoff as f64).powi(2);
    let cap = s.max_radius as f64;
    let (rx, ry) = (
        (s.cutoff as f64 * vxx.sqrt()).min(cap),
        (s.cutoff as f64 * vyy.sqrt()).min(cap),
    );
    let (mut acc, mut total) = ([0.0; 4], 0.0);
    for j in ((u.y - 0.5 - ry).ceil() as i64).max(0)..=((u.y - 0.5 + ry).floor() as i64).min(rh - 1)
    {
        for i in
            ((u.x - 0.5 - rx).ceil() as i64).max(0)..=((u.x - 0.5 + rx).floor() as i64).min(rw - 1)
        {
            let dd = DVec2::new(i as f64 + 0.5, j as f64 + 0.5) - u;
            let q = (vyy * dd.x * dd.x - 2.0 * vxy * dd.x * dd.y + vxx * dd.y * dd.y) / vdet;
            if q < c2 && on_plane(i, j) {
                let wt = (-0.5 * q).exp();
                for (a, c) in acc.iter_mut().zip(color(i, j)) {
                    *a += wt * c;
                }
                total += wt;
            }
        }
    }
    let mass = std::f64::consts::TAU * (1.0 - (-0.5 * c2).exp()) * vdet.sqrt();
    if total > 0.0 && total >= s.min_support as f64 * mass {
        return Some((acc.map(|a| a / total), depth, layer, Path::Gaussian));
    }
    let in_reference = u.x >= 0.0 && u.y >= 0.0 && u.x <= rw as f64 && u.y <= rh as f64;
    if !in_reference {
        return None;
    }
    // Where the reference shows a surface farther than the anchor's plane at the preimage, the
    // pixel looks past the anchor: only pixels farther than the anchor count.
    let t = ((u.y.floor() as i64).min(rh - 1) * rw + (u.x.floor() as i64).min(rw - 1)) as usize;
    let past = f.layer[t] != NO_LAYER && (f.depth[t] as f64) * rho_u > 1.0 + tol;
    let beyond = if past {
        frame.depth[a] as f64 * (1.0 + tol)
    } else {
        0.0
    };
    // A disocclusion: the farthest surface of the layer around the pixel, within the
    // distance to the hole's border plus one (at most 4).
    let rad = (dist as i64 + 1).min(4).min(s.max_radius as i64);
    let sigma = rad as f64 / 2.0 + 0.5;
    let (w, h) = (frame.width() as i64, frame.height() as i64);
    let (px, py) = (px as i64, py as i64);
    let window = || {
        (py - rad..=py + rad)
            .flat_map(move |y| (px - rad..=px + rad).map(move |x| (x, y)))
            .filter(move |&(x, y)| x >= 0 && y >= 0 && x < w && y < h)
            .map(move |(x, y)| (x, y, (y * w + x) as usize))
            .filter(|&(_, _, t)| frame.layer[t] == layer)
    };
    let zmax = window()
        .map(|(_, _, t)| frame.depth[t] as f64)
        .fold(0.0, f64::max);
    if !(zmax > 0.0 && zmax > beyond) {
        return None;
    }
    let (mut acc, mut total, mut zsum) = ([0.0; 4], 0.0, 0.0);
    for (x, y, t) in window() {
        let z = frame.depth[t] as f64;
        if z < (zmax * (1.0 - tol)).max(beyond) {
            continue;
        }
        let r2 = ((x - px).pow(2) + (y - py).pow(2)) as f64;
        let wt = (-r2 / (2.0 * sigma * sigma)).exp();
        for (a, &c) in acc.iter_mut().zip(&frame.color[t]) {
            *a += wt * c as f64;
        }
        total += wt;
        zsum += wt * z;
    }
    (total > 0.0).then(|| (acc.map(|a| a / total), zsum / total, layer, Path::Target))
}

/// The fill against [`reference_fill`], an independent per-pixel version of the module docs'
/// rules (the anchor-reuse test above compares two paths that share their set-up): magnified
/// and minified views, with and without cell splats, one and two references, on the task pool
/// and on one thread. The fill's lookup table of the Gaussian, its integer weights and `f32`
/// may decide a threshold (the surface tolerance, the cutoff, the support) the other way than
/// `f64` on a few pixels: at most 0.1 % of the hole pixels may be filled differently (one
/// filled and the other not, or by another rule: a channel more than 3 levels or the depth
/// more than 0.1 % apart). On the others the layers are the same and the colours at most 0.3
/// level apart on average (the table's weights are within 0.3 % of `exp`; on this scene none
/// of the 130 thousand hole pixels compared differ, and the mean is 0.18 level).
#[test]
fn fill_equals_an_independent_per_pixel_reference() {
    struct Serial;
    impl Drop for Serial {
        fn drop(&mut self) {
            crate::parallel::set_serial(false);
        }
    }
    let _serial = Serial;
    let [first, second] = references();
    let views = [&first, &second];
    let s = EwaSettings::default();
    let mut paths = [0usize; 3];
    let (mut pixels, mut apart, mut sum, mut count) = (0, 0, 0.0, 0);
    for (focal, cells) in [(130.0, false), (130.0, true), (60.0, false)] {
        let settings = TransferSettings {
            splat_cells: cells,
            ..TransferSettings::default()
        };
        for i in 0..3 {
            for refs in 1..=2 {
                let views = &views[..refs];
                let (view, transfer, holes) = view_of(views, focal, i, &settings);
                let want: Vec<_> = holes
                    .pixels_of_kind(HoleKind::Intralayer)
                    .map(|p| {
                        (
                            p as usize,
                            reference_fill(&view, &holes, &transfer, views, &s, p as usize),
                        )
                    })
                    .collect();
                for serial in [false, true] {
                    crate::parallel::set_serial(serial);
                    let mut out = view.clone();
                    EwaFill::new()
                        .fill(&mut out, &holes, &transfer, views, &s)
                        .unwrap();
                    crate::parallel::set_serial(false);
                    let what = format!(
                        "focal {focal}, cells {cells}, camera {i}, {refs} references, serial {serial}"
                    );
                    for &(p, want) in &want {
                        pixels += 1;
                        let filled = out.layer[p] != NO_LAYER;
                        let Some((color, depth, layer, path)) = want else {
                            apart += filled as usize;
                            continue;
                        };
                        if !filled {
                            apart += 1;
                            continue;
                        }
                        assert_eq!(out.layer[p], layer, "{what}, pixel {p}");
                        let errors = out.color[p].map(|c| c as f64);
                        let errors: Vec<f64> = errors
                            .iter()
                            .zip(color)
                            .map(|(g, w)| (g - w).abs())
                            .collect();
                        let dz = (out.depth[p] as f64 - depth).abs();
                        // Filled by another rule (a threshold decided the other way).
                        if errors.iter().any(|&e| e > 3.0) || dz > 1e-3 * depth {
                            apart += 1;
                            continue;
                        }
                        paths[path as usize] += 1;
                        sum += errors.iter().sum::<f64>();
                        count += errors.len();
                    }
                }
            }
        }
    }
    assert!(
        apart * 1000 <= pixels,
        "{apart} of {pixels} filled differently"
    );
    assert!(
        sum / count as f64 <= 0.3,
        "mean difference {}",
        sum / count as f64
    );
    // Every rule ran on many pixels.
    assert!(
        paths.iter().all(|&n| n > 300),
        "{paths:?} (tent, Gaussian, target)"
    );
}

/// A disocclusion inside one layer (one depth image: a square at depth 2 on a wall at 4)
/// opens a 10-pixel strip beside the square when the camera moves 0.4 to the left; every
/// pixel of the strip sees the wall. The EWA fills the strip's pixels from the wall or
/// leaves them to completion, never from the square: a pixel anchored on the square looks
/// past its edge (the reference shows the wall at its preimage).
#[test]
fn a_disocclusion_is_never_filled_from_the_nearer_side() {
    let (w, h) = (80u32, 60u32);
    let k = Intrinsics::new(100.0, DVec2::new(40.0, 30.0));
    let mut frame = Frame::new(w, h).unwrap();
    let square = |x: u32, y: u32| (30..50).contains(&x) && (20..40).contains(&y);
    for y in 0..h {
        for x in 0..w {
            let i = frame.index(x, y);
            frame.depth[i] = if square(x, y) { 2.0 } else { 4.0 };
            frame.layer[i] = 0;
            let v = (x * 37 + y * 11) as u8;
            frame.color[i] = if square(x, y) {
                [250, v, 0, 255]
            } else {
                [0, v, 250, 255]
            };
        }
    }
    let reference = ReferenceView::new(Camera::new(k, Pose::IDENTITY), frame).unwrap();
    let view = Camera::new(
        k,
        Pose::from_center(glam::DMat3::IDENTITY, DVec3::new(-0.4, 0.0, 0.0)),
    );
    let map = TransferMap::new(&reference.camera, &view).unwrap();
    let mut out = Frame::new(w, h).unwrap();
    let mut transfer = ForwardTransfer::new();
    transfer
        .run(
            &mut out,
            &[&reference],
            &[map],
            &TransferSettings::default(),
        )
        .unwrap();
    let mut holes = HoleMap::new();
    classify(&out, &mut holes);
    // The strip: view columns 40..50 (the wall shifts by 10 pixels, the square by 20).
    let strip: Vec<usize> = (20..40)
        .flat_map(|y| (40..50).map(move |x| (y * w + x) as usize))
        .collect();
    let holes_in_strip = strip.iter().filter(|&&i| holes.kind(i).is_some()).count();
    assert!(holes_in_strip >= 180, "{holes_in_strip} of 200 are holes");
    let mut ewa = EwaFill::new();
    ewa.fill(
        &mut out,
        &holes,
        &transfer,
        &[&reference],
        &EwaSettings::default(),
    )
    .unwrap();
    let (mut wall, mut empty) = (0, 0);
    for &i in &strip {
        if out.layer[i] == NO_LAYER {
            empty += 1;
            continue;
        }
        assert!(
            out.depth[i] > 3.8 && out.color[i][0] < 50,
            "pixel ({}, {}): depth {} colour {:?}",
            i % w as usize,
            i / w as usize,
            out.depth[i],
            out.color[i]
        );
        wall += 1;
    }
    // The wall's side of the strip is filled, the square's left to completion.
    assert!(wall >= 40 && empty >= 40, "wall {wall}, empty {empty}");
}
