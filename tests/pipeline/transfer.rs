//! Forward transfer, hole classification and EWA fill against an exact ray-caster.

use bevy_layered_ibr::exact::solid::*;
use bevy_layered_ibr::geometry::trifocal::{Trifocal, projective_depth};
use bevy_layered_ibr::holes::HoleKind;
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::transfer::TransferMap;
use bevy_layered_ibr::transfer::{Resample, TransferOrder, transfer_by_contraction};
use bevy_layered_ibr::view::{MapSource, RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::*;
use glam::{DMat3, DVec2, DVec3};

/// The transfer as the paper has it, one target pixel per reference sample (no splatted
/// cells), in visibility order `order`.
fn settings(order: TransferOrder) -> RenderSettings {
    RenderSettings {
        order,
        ..pixels_only()
    }
}

/// The default settings with [`RenderSettings::splat_cells`] off: every magnification crack
/// goes to the classification and the EWA, whose behaviour these tests check; completion off,
/// so that what the transfer and the EWA leave empty stays empty.
fn pixels_only() -> RenderSettings {
    RenderSettings {
        splat_cells: false,
        completion: false,
        ..RenderSettings::default()
    }
}

fn mask_psnr(a: &[[u8; 4]], b: &[[u8; 4]], mask: &[bool]) -> f64 {
    psnr(a, b, Some(mask)).unwrap()
}

#[test]
fn translation_shifts_a_fronto_parallel_plane_by_f_t_over_z() {
    let (w, h, f, z) = (96u32, 64u32, 120.0, 4.0);
    let scene = Scene::default().with(wall(z), 0, BUSY);
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    // Camera 0.2 right and 1/6 down: the plane moves left by f t / Z = 6 px and up by 5 px.
    let t = DVec3::new(0.2, 1.0 / 6.0, 0.0);
    let vc = at(f, w, h, t);
    let map = TransferMap::new(&rc, &vc).unwrap();
    let shift = DVec2::new(-f * t.x / z, -f * t.y / z);
    assert!((shift - DVec2::new(-6.0, -5.0)).length() < 1e-12);
    for &(x, y) in &[(0.5, 0.5), (10.5, 33.5), (95.5, 63.5), (47.25, 12.75)] {
        let (p, d) = map.apply(DVec2::new(x, y), 1.0 / z).unwrap();
        assert!((p - DVec2::new(x, y) - shift).length() < 1e-9, "{p}");
        assert!((d - z).abs() < 1e-12);
    }
    // The f32 kernel, row by row.
    let mut row = Vec::new();
    for y in 0..h {
        let base = (y * w) as usize;
        map.transfer_row(y, &reference.frame.depth[base..base + w as usize], &mut row);
        for (x, p) in row.iter().enumerate() {
            let (p, d) = p.unwrap();
            let want = DVec2::new(x as f64 + 0.5, y as f64 + 0.5) + shift;
            assert!((p.as_dvec2() - want).length() < 1e-3, "{x},{y}: {p}");
            assert!((d as f64 - z).abs() < 1e-5);
        }
    }
    // The rendered view is the reference moved by exactly (-6, -5) px, colour for colour; the
    // uncovered band on the right and bottom is exterior.
    for order in [TransferOrder::ZBuffer, TransferOrder::OcclusionCompatible] {
        let mut r = ViewRenderer::new();
        let out = r
            .render(&[&reference], &vc, w, h, &settings(order))
            .unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                if x + 6 < w && y + 5 < h {
                    let j = ((y + 5) * w + x + 6) as usize;
                    assert_eq!(
                        out.frame.color[i], reference.frame.color[j],
                        "{order:?} pixel {x},{y}"
                    );
                    assert!((out.frame.depth[i] - z as f32).abs() < 1e-4);
                } else {
                    assert_eq!(out.holes.kind(i), Some(HoleKind::Exterior), "{x},{y}");
                }
            }
        }
    }
}

#[test]
fn rotation_about_the_centre_is_the_homography_k_r_k_inverse() {
    let (w, h, f) = (160u32, 120u32, 150.0);
    // Several depths: with no parallax they must not matter.
    let scene = Scene::default().with(wall(6.0), 0, SMOOTH).with(
        Shape::Rect {
            center: DVec3::new(-0.4, 0.1, 3.0),
            u: DVec3::X,
            v: DVec3::Y,
            half: DVec2::new(0.5, 0.4),
        },
        0,
        SMOOTH,
    );
    let k = Intrinsics::new(f, DVec2::new(w as f64 / 2.0, h as f64 / 2.0));
    let rc = Camera::new(k, Pose::IDENTITY);
    let (reference, ref_surface) = scene.reference(&rc, w, h).unwrap();
    let r = bevy_layered_ibr::camera::rotation(DVec3::new(0.3, 1.0, 0.1), 0.06);
    let vc = Camera::new(k, Pose::new(r, DVec3::ZERO));
    let map = TransferMap::new(&rc, &vc).unwrap();
    let hom = k.matrix() * r * k.inverse_matrix();
    let err = (map.b() - hom)
        .to_cols_array()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(err < 1e-9, "B differs from K R K^-1 by {err}");
    assert!(map.b4().length() < 1e-12);
    assert!(
        map.epipole().length() < 1e-12,
        "coincident centres have no epipole"
    );
    for &(x, y) in &[(3.5, 7.5), (80.0, 60.0), (150.5, 110.5)] {
        let hp = hom * DVec3::new(x, y, 1.0);
        let want = DVec2::new(hp.x / hp.z, hp.y / hp.z);
        for rho in [0.0, 0.2, 1.0 / 3.0] {
            let (p, _) = map.apply(DVec2::new(x, y), rho).unwrap();
            assert!((p - want).length() < 1e-9);
        }
    }
    // The image: compare with the exact homography warp of the reference (bilinear at
    // H^-1 x: the oracle for a pure rotation) and with the ray-cast truth.
    let (oracle_img, mask, truth) = oracle(&scene, &reference, &ref_surface, &vc, w, h).unwrap();
    let hinv = hom.inverse();
    let rf = &reference.frame;
    let mut warp = vec![[0u8; 4]; (w * h) as usize];
    let mut wmask = mask.clone();
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            let q = hinv * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
            let (fx, fy) = (q.x / q.z - 0.5, q.y / q.z - 0.5);
            if fx < 0.0 || fy < 0.0 || fx >= (w - 1) as f64 || fy >= (h - 1) as f64 {
                wmask[i] = false;
                continue;
            }
            let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
            let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
            let mut c = [0.0; 3];
            for (dx, dy, wt) in [
                (0, 0, (1.0 - ax) * (1.0 - ay)),
                (1, 0, ax * (1.0 - ay)),
                (0, 1, (1.0 - ax) * ay),
                (1, 1, ax * ay),
            ] {
                let col = rf.color[(y0 + dy) * w as usize + x0 + dx];
                for ch in 0..3 {
                    c[ch] += wt * col[ch] as f64;
                }
            }
            warp[i] = [
                c[0].round() as u8,
                c[1].round() as u8,
                c[2].round() as u8,
                255,
            ];
        }
    }
    let mut renderer = ViewRenderer::new();
    let out = renderer
        .render(&[&reference], &vc, w, h, &RenderSettings::default())
        .unwrap();
    let got = colors(&out.frame);
    let vs_warp = mask_psnr(&got, &warp, &wmask);
    let vs_truth = mask_psnr(&got, &truth.frame.color, &wmask);
    let oracle_vs_truth = mask_psnr(&oracle_img, &truth.frame.color, &wmask);
    println!(
        "rotation: vs homography warp {vs_warp:.2} dB, vs truth {vs_truth:.2} dB (oracle {oracle_vs_truth:.2} dB)"
    );
    assert!(vs_warp > 40.0, "render vs K R K^-1 warp: {vs_warp:.2} dB");
    assert!(vs_truth > oracle_vs_truth - 0.5);
}

/// A box standing in front of a wall: self-occlusion inside one layer.
fn box_scene() -> Scene {
    Scene::default().with(wall(5.0), 0, BUSY).with(
        Shape::Box {
            min: DVec3::new(-0.5, -0.4, 2.6),
            max: DVec3::new(0.4, 0.5, 3.4),
        },
        0,
        BOX,
    )
}

#[derive(Debug, PartialEq)]
enum Placement {
    Before,
    Inside,
    After,
}

fn placement(p: f64, n: u32) -> Placement {
    if p < 0.0 {
        Placement::Before
    } else if p > n as f64 {
        Placement::After
    } else {
        Placement::Inside
    }
}

#[test]
fn painter_order_and_zbuffer_agree_for_all_nine_epipole_placements() {
    let (w, h, f) = (128u32, 96u32, 110.0);
    let scene = box_scene();
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, ref_surface) = scene.reference(&rc, w, h).unwrap();
    let mut seen = Vec::new();
    for front in [true, false] {
        for (ix, ex) in [-1.0f64, 0.0, 1.0].iter().enumerate() {
            for (iy, ey) in [-1.0f64, 0.0, 1.0].iter().enumerate() {
                // Virtual centre at depth +-dz; its projection lands left/inside/right of the
                // image (and above/inside/below) as (ex, ey) are -1/0/+1.
                let dz: f64 = if front { 0.35 } else { -0.35 };
                let lateral = |e: f64, half: f64| {
                    if e == 0.0 {
                        0.1 * dz.abs()
                    } else {
                        e * 2.5 * half / f * dz.abs()
                    }
                };
                let c = DVec3::new(
                    lateral(*ex, w as f64 / 2.0),
                    lateral(*ey, h as f64 / 2.0) * 0.8,
                    dz,
                );
                // Keep the box in view: look at it.
                let pose = Pose::look_at(c, DVec3::new(0.0, 0.0, 3.0), DVec3::Y).unwrap();
                let vc = camera(f, w, h, pose);
                let map = TransferMap::new(&rc, &vc).unwrap();
                let e = map.epipole();
                assert_eq!(e.z > 0.0, front);
                let px = placement(e.x / e.z, w);
                let py = placement(e.y / e.z, h);
                let want = [Placement::Before, Placement::Inside, Placement::After];
                // Behind the reference the projection flips: the epipole is on the other side.
                let (wx, wy) = if front { (ix, iy) } else { (2 - ix, 2 - iy) };
                assert_eq!((&px, &py), (&want[wx], &want[wy]), "front {front} c {c}");
                seen.push((front, wx, wy));

                let (_, visible, truth) =
                    oracle(&scene, &reference, &ref_surface, &vc, w, h).unwrap();
                let mut a = ViewRenderer::new();
                let mut b = ViewRenderer::new();
                let za = a
                    .render(&[&reference], &vc, w, h, &settings(TransferOrder::ZBuffer))
                    .unwrap();
                let pb = b
                    .render(
                        &[&reference],
                        &vc,
                        w,
                        h,
                        &settings(TransferOrder::OcclusionCompatible),
                    )
                    .unwrap();
                // Same coverage (the set of pixels some sample lands on does not depend on order).
                let same_holes = (0..za.frame.len()).all(|i| za.holes.kind(i) == pb.holes.kind(i));
                assert!(
                    same_holes,
                    "hole maps differ, front {front} e ({px:?}, {py:?})"
                );
                let ca = colors(&za.frame);
                let cb = colors(&pb.frame);
                let agree = psnr(&ca, &cb, None).unwrap();
                // Both show the right surface where the reference sees what the view sees.
                let covered: Vec<bool> = (0..ca.len())
                    .map(|i| za.frame.is_covered(i) && visible[i])
                    .collect();
                let wrong_layer_depth = (0..ca.len())
                    .filter(|&i| {
                        covered[i]
                            && (pb.frame.depth[i] - truth.frame.depth[i]).abs()
                                > 0.05 * truth.frame.depth[i]
                    })
                    .count();
                if wrong_layer_depth > 20 {
                    for i in (0..ca.len())
                        .filter(|&i| {
                            covered[i]
                                && (pb.frame.depth[i] - truth.frame.depth[i]).abs()
                                    > 0.05 * truth.frame.depth[i]
                        })
                        .take(30)
                    {
                        let n = [i - 1, i + 1, i - w as usize, i + w as usize]
                            .map(|j| pb.frame.depth[j]);
                        println!(
                            "   {},{} got {} truth {} nb {:?}",
                            i % w as usize,
                            i / w as usize,
                            pb.frame.depth[i],
                            truth.frame.depth[i],
                            n
                        );
                    }
                }
                println!(
                    "front {front:5} epipole ({px:?}, {py:?}): z-buffer vs painter {agree:.1} dB, painter depth wrong at {wrong_layer_depth} px"
                );
                assert!(agree > 40.0, "z-buffer and painter differ: {agree:.1} dB");
                assert!(
                    wrong_layer_depth < ca.len() / 500,
                    "{wrong_layer_depth} pixels show the wrong surface"
                );
            }
        }
    }
    seen.sort();
    seen.dedup();
    assert_eq!(seen.len(), 18);
}

/// A plane tilted about the vertical axis (30 degrees), with the smooth texture.
fn tilted_plane() -> Scene {
    tilted_plane_with(SMOOTH)
}

fn tilted_plane_with(texture: Texture) -> Scene {
    let n = DVec3::new(0.5, 0.0, 0.75f64.sqrt());
    Scene::default().with(Shape::Plane { n, d: 4.0 * n.z }, 0, texture)
}

#[test]
fn ewa_leaves_no_hole_under_pure_magnification_and_keeps_covered_pixels() {
    let (w, h, f) = (120u32, 90u32, 100.0);
    for scene in [Scene::default().with(wall(4.0), 0, SMOOTH), tilted_plane()] {
        let rc = at(f, w, h, DVec3::ZERO);
        let (reference, _) = scene.reference(&rc, w, h).unwrap();
        for zoom in [2.0, 2.5, 3.0, 4.0] {
            // Zoom in by the focal length (same centre), and by moving toward the plane.
            let dolly = DVec3::new(0.0, 0.0, 4.0 * (1.0 - 1.0 / zoom));
            for (name, vc) in [
                ("focal", at(f * zoom, w, h, DVec3::ZERO)),
                ("dolly", at(f, w, h, dolly)),
            ] {
                let truth = scene.render(&vc, w, h).unwrap();
                let mut r = ViewRenderer::new();
                let off = RenderSettings {
                    intralayer_fill: false,
                    ..pixels_only()
                };
                let unfilled = r.render(&[&reference], &vc, w, h, &off).unwrap();
                let (before, holes) = (unfilled.frame.clone(), unfilled.holes.counts());
                assert!(
                    holes.intralayer as f64
                        > 0.4 * before.len() as f64 * (1.0 - 1.0 / (zoom * zoom)),
                    "{name} x{zoom}: {holes:?}"
                );
                assert_eq!(holes.interlayer, 0);
                let out = r.render(&[&reference], &vc, w, h, &pixels_only()).unwrap();
                let uncovered = out.frame.len() - out.frame.covered_count();
                assert_eq!(
                    uncovered, 0,
                    "{name} x{zoom}: {uncovered} holes left, {:?}",
                    out.stats
                );
                for i in 0..before.len() {
                    if before.is_covered(i) {
                        assert_eq!(
                            out.frame.color[i], before.color[i],
                            "covered pixel {i} changed"
                        );
                        assert_eq!(out.frame.depth[i], before.depth[i]);
                    }
                }
                let filled_db = psnr(&colors(&out.frame), &truth.frame.color, None).unwrap();
                let unfilled_db = psnr(&colors(&before), &truth.frame.color, None).unwrap();
                println!(
                    "x{zoom} {name}: filled {filled_db:.2} dB, unfilled {unfilled_db:.2} dB, {:?}",
                    out.stats
                );
                assert!(filled_db > 28.0 && filled_db > unfilled_db + 10.0);
            }
        }
    }
}

/// Under magnification the EWA's low-pass maps inside one reference pixel and the reconstruction
/// shapes the fill alone; with `bilinear_when_magnified` (the default) that is the tent, so a
/// hole pixel is the bilinear interpolation of the reference at its preimage. A focal zoom about
/// the same centre has an exact preimage, `u = c_r + (p - c_v) / zoom`, to check it against.
#[test]
fn magnified_holes_are_the_bilinear_interpolation_at_their_preimage() {
    let (w, h, f) = (120u32, 90u32, 100.0);
    let scene = Scene::default().with(wall(4.0), 0, SMOOTH);
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    let bilinear_at = |u: DVec2| -> Option<[f64; 4]> {
        let (gx, gy) = (u.x - 0.5, u.y - 0.5);
        let (x0, y0) = (gx.floor(), gy.floor());
        if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= w as f64 || y0 + 1.0 >= h as f64 {
            return None;
        }
        let (fx, fy) = (gx - x0, gy - y0);
        let c = |x: f64, y: f64| reference.frame.color[reference.frame.index(x as u32, y as u32)];
        let mut out = [0.0; 4];
        for (ch, o) in out.iter_mut().enumerate() {
            let v = |x: f64, y: f64| c(x, y)[ch] as f64;
            *o = (1.0 - fx) * (1.0 - fy) * v(x0, y0)
                + fx * (1.0 - fy) * v(x0 + 1.0, y0)
                + (1.0 - fx) * fy * v(x0, y0 + 1.0)
                + fx * fy * v(x0 + 1.0, y0 + 1.0);
        }
        Some(out)
    };
    for zoom in [1.6, 2.5] {
        let vc = at(f * zoom, w, h, DVec3::ZERO);
        let truth = scene.render(&vc, w, h).unwrap();
        let mut worst = [0.0f64; 2];
        let mut db = [0.0; 2];
        for (k, tent) in [true, false].into_iter().enumerate() {
            let mut settings = pixels_only();
            settings.ewa.bilinear_when_magnified = tent;
            let mut r = ViewRenderer::new();
            let out = r.render(&[&reference], &vc, w, h, &settings).unwrap();
            let mut checked = 0;
            for p in out.holes.pixels_of_kind(HoleKind::Intralayer) {
                let p = p as usize;
                let q = DVec2::new((p as u32 % w) as f64 + 0.5, (p as u32 / w) as f64 + 0.5);
                let c = DVec2::new(w as f64 / 2.0, h as f64 / 2.0);
                let Some(want) = bilinear_at(c + (q - c) / zoom) else {
                    continue;
                };
                let got = out.frame.color[p];
                for ch in 0..4 {
                    worst[k] = worst[k].max((got[ch] as f64 - want[ch]).abs());
                }
                checked += 1;
            }
            assert!(checked > (w * h) as usize / 3, "x{zoom}: {checked} checked");
            db[k] = psnr(&colors(&out.frame), &truth.frame.color, None).unwrap();
        }
        println!(
            "x{zoom}: tent {:.2} dB (worst {} levels from bilinear), Gaussian {:.2} dB (worst {})",
            db[0], worst[0], db[1], worst[1]
        );
        // Rounding of the preimage in f32 and of the result: a level at most.
        assert!(worst[0] <= 1.0, "x{zoom}: tent off by {}", worst[0]);
        assert!(
            worst[1] > 2.0,
            "x{zoom}: the Gaussian sum is not the bilinear one"
        );
        assert!(db[0] >= db[1], "x{zoom}: {db:?}");
    }
}

#[test]
fn splatted_cells_give_the_bilinear_interpolation_at_each_pixels_preimage() {
    // A focal zoom has an exact preimage for every target pixel, `u = c_r + (p - c_v) / zoom`:
    // with `splat_cells` (the default) each pixel a cell covers holds the bilinear
    // interpolation of the reference there, nearly every pixel of the view.
    let (w, h, f) = (120u32, 90u32, 100.0);
    let scene = Scene::default().with(wall(4.0), 0, SMOOTH);
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    let rf = &reference.frame;
    for zoom in [1.3, 1.6, 2.5, 3.5] {
        let vc = at(f * zoom, w, h, DVec3::ZERO);
        let mut r = ViewRenderer::new();
        let out = r
            .render(&[&reference], &vc, w, h, &RenderSettings::default())
            .unwrap();
        let (mut checked, mut worst) = (0, 0.0f64);
        for p in 0..out.frame.len() {
            let q = DVec2::new((p as u32 % w) as f64 + 0.5, (p as u32 / w) as f64 + 0.5);
            let c = DVec2::new(w as f64 / 2.0, h as f64 / 2.0);
            let u = c + (q - c) / zoom - DVec2::splat(0.5);
            let (x0, y0) = (u.x.floor(), u.y.floor());
            if out.holes.kind(p).is_some()
                || x0 < 0.0
                || y0 < 0.0
                || x0 + 1.0 >= w as f64
                || y0 + 1.0 >= h as f64
            {
                continue;
            }
            let (fx, fy) = (u.x - x0, u.y - y0);
            let tap = |dx: f64, dy: f64, ch: usize| {
                rf.color[rf.index((x0 + dx) as u32, (y0 + dy) as u32)][ch] as f64
            };
            for ch in 0..4 {
                let want = (1.0 - fx) * (1.0 - fy) * tap(0.0, 0.0, ch)
                    + fx * (1.0 - fy) * tap(1.0, 0.0, ch)
                    + (1.0 - fx) * fy * tap(0.0, 1.0, ch)
                    + fx * fy * tap(1.0, 1.0, ch);
                worst = worst.max((out.frame.color[p][ch] as f64 - want).abs());
            }
            checked += 1;
        }
        println!(
            "x{zoom}: {checked} pixels checked, worst {worst:.2} levels from bilinear, {} holes",
            out.stats.holes.total()
        );
        // Covered pixels away from the reference's last row and column: at most a sliver.
        assert!(checked * 10 > (w * h) as usize * 9, "x{zoom}: {checked}");
        // The 1/256 weights and the preimage in f32: a level at most.
        assert!(worst <= 1.0, "x{zoom}: off by {worst}");
    }
}

#[test]
fn one_pixel_cracks_are_filled() {
    // A slight magnification leaves isolated cracks.
    let (w, h, f) = (160u32, 120u32, 140.0);
    let scene = tilted_plane();
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    let vc = at(f * 1.06, w, h, DVec3::new(0.0, 0.0, 0.05));
    let mut r = ViewRenderer::new();
    let out = r
        .render(&[&reference], &vc, w, h, &RenderSettings::default())
        .unwrap();
    // Cracks: a few percent of the pixels, every one next to a covered pixel.
    let cracks: Vec<u32> = out.holes.pixels_of_kind(HoleKind::Intralayer).collect();
    assert!(cracks.len() > out.frame.len() / 50, "{:?}", out.stats);
    assert!(
        cracks
            .iter()
            .all(|&p| out.holes.anchor(p as usize).is_some_and(|(_, d)| d == 1))
    );
    assert_eq!(out.remaining(HoleKind::Intralayer), 0);
    assert_eq!(out.stats.unfilled, 0);
}

#[test]
fn quality_is_within_half_a_db_of_the_bilinear_oracle() {
    let (w, h, f) = (320u32, 240u32, 280.0);
    // Texture periods of about 24 and 8 pixels.
    for period in [0.35, 0.12] {
        let scene = tilted_plane_with(Texture { period, ..SMOOTH });
        let rc = at(f, w, h, DVec3::ZERO);
        let (reference, ref_surface) = scene.reference(&rc, w, h).unwrap();
        // A realistic small motion: 2-3 % of the depth, one degree of rotation.
        let motions = [
            (
                DVec3::new(0.08, -0.04, 0.1),
                DVec3::new(0.2, 1.0, 0.0),
                0.017,
            ),
            (
                DVec3::new(-0.1, 0.05, -0.08),
                DVec3::new(1.0, 0.3, 0.2),
                -0.015,
            ),
            (DVec3::new(0.0, 0.1, 0.15), DVec3::new(0.0, 0.2, 1.0), 0.02),
        ];
        for (t, axis, angle) in motions {
            let pose = Pose::from_center(bevy_layered_ibr::camera::rotation(axis, angle), t);
            let vc = camera(f, w, h, pose);
            let (oracle_img, mask, truth) =
                oracle(&scene, &reference, &ref_surface, &vc, w, h).unwrap();
            let mut r = ViewRenderer::new();
            let out = r
                .render(&[&reference], &vc, w, h, &RenderSettings::default())
                .unwrap();
            let got = colors(&out.frame);
            let ours = mask_psnr(&got, &truth.frame.color, &mask);
            let best = mask_psnr(&oracle_img, &truth.frame.color, &mask);
            let filled = out.stats.filled;
            let nearest = {
                let s = RenderSettings {
                    resample: Resample::Nearest,
                    ..RenderSettings::default()
                };
                let out = ViewRenderer::new()
                    .render(&[&reference], &vc, w, h, &s)
                    .unwrap()
                    .frame
                    .clone();
                mask_psnr(&colors(&out), &truth.frame.color, &mask)
            };
            let visible = mask.iter().filter(|&&m| m).count();
            println!(
                "period {period} motion {t}: ours {ours:.2} dB, oracle {best:.2} dB, nearest-pixel {nearest:.2} dB on {visible} px ({filled} holes filled)"
            );
            assert!(visible > (w * h) as usize * 3 / 4);
            assert!(ours > best - 0.5, "{ours:.2} dB vs oracle {best:.2} dB");
            assert!(ours > nearest + 3.0);
        }
    }
}

#[test]
fn splatted_cells_match_the_hole_fill_and_leave_few_holes_where_a_view_magnifies() {
    // `splat_cells`: where the view magnifies, each reference cell on one surface is splatted
    // over the target pixels it covers with the bilinear colour at their preimage, which is what
    // the EWA's tent gives the cracks otherwise. Against the exact render the picture must be as
    // good as the hole-filled one (and near the bilinear oracle), with a small fraction of the
    // holes; the box scene's silhouettes keep going to the fills.
    let (w, h, f) = (240u32, 180u32, 200.0);
    let scenes = [
        (
            "plane",
            tilted_plane_with(Texture {
                period: 0.35,
                ..SMOOTH
            }),
        ),
        (
            "fine plane",
            tilted_plane_with(Texture {
                period: 0.12,
                ..SMOOTH
            }),
        ),
        ("box", box_scene()),
    ];
    for (name, scene) in scenes {
        let rc = at(f, w, h, DVec3::ZERO);
        let (reference, ref_surface) = scene.reference(&rc, w, h).unwrap();
        for zoom in [1.3, 1.7, 2.5] {
            let pose = Pose::from_center(
                bevy_layered_ibr::camera::rotation(DVec3::new(0.2, 1.0, 0.1), 0.01),
                DVec3::new(0.05, -0.03, 0.05),
            );
            let vc = camera(f * zoom, w, h, pose);
            let (oracle_img, mask, truth) =
                oracle(&scene, &reference, &ref_surface, &vc, w, h).unwrap();
            let mut db = [0.0; 2];
            let mut holes = [0usize; 2];
            let mut frames = Vec::new();
            for (k, cells) in [false, true].into_iter().enumerate() {
                let s = RenderSettings {
                    splat_cells: cells,
                    ..RenderSettings::default()
                };
                let mut r = ViewRenderer::new();
                let view = r.render(&[&reference], &vc, w, h, &s).unwrap();
                let out = (view.frame.clone(), view.stats);
                db[k] = mask_psnr(&colors(&out.0), &truth.frame.color, &mask);
                holes[k] = out.1.holes.intralayer + out.1.holes.interlayer;
                frames.push(out.0);
            }
            let best = mask_psnr(&oracle_img, &truth.frame.color, &mask);
            let whole: Vec<f64> = frames
                .iter()
                .map(|f| psnr(&colors(f), &truth.frame.color, None).unwrap())
                .collect();
            println!(
                "{name} x{zoom}: hole fill {:.2} dB ({} holes), cells {:.2} dB ({} holes), oracle {best:.2} dB; whole frame {:.2} / {:.2} dB",
                db[0], holes[0], db[1], holes[1], whole[0], whole[1]
            );
            assert!(db[1] > db[0] - 0.2, "{name} x{zoom}: {db:?}");
            assert!(
                db[1] > best - 0.5,
                "{name} x{zoom}: {:.2} vs oracle {best:.2}",
                db[1]
            );
            assert!(whole[1] > whole[0] - 0.2, "{name} x{zoom}: {whole:?}");
            assert!(holes[1] * 10 < holes[0], "{name} x{zoom}: {holes:?}");
        }
    }
}

#[test]
fn filling_beats_not_filling_against_the_exact_render() {
    let (w, h, f) = (160u32, 120u32, 140.0);
    let scene = box_scene();
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, ref_surface) = scene.reference(&rc, w, h).unwrap();
    let pose = Pose::look_at(
        DVec3::new(0.25, -0.1, 0.5),
        DVec3::new(0.0, 0.0, 3.0),
        DVec3::Y,
    )
    .unwrap();
    let vc = camera(f * 1.1, w, h, pose);
    let (_, mask, truth) = oracle(&scene, &reference, &ref_surface, &vc, w, h).unwrap();
    let mut r = ViewRenderer::new();
    let out = r
        .render(&[&reference], &vc, w, h, &RenderSettings::default())
        .unwrap();
    assert!(out.stats.holes.intralayer > 100, "{:?}", out.stats);
    let filled = colors(&out.frame);
    let unfilled: Vec<[u8; 4]> = out
        .unfilled_rgba8([0, 0, 0, 255])
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    let all: Vec<bool> = (0..filled.len())
        .map(|i| truth.frame.is_covered(i))
        .collect();
    for (name, m) in [("commonly visible", &mask), ("all", &all)] {
        let a = mask_psnr(&filled, &truth.frame.color, m);
        let b = mask_psnr(&unfilled, &truth.frame.color, m);
        println!(
            "{name}: filled {a:.2} dB, unfilled {b:.2} dB ({:?})",
            out.stats
        );
        assert!(a > b + 3.0, "{name}: filled {a:.2} dB, unfilled {b:.2} dB");
    }
}

fn calibrated_triple() -> (Intrinsics, Camera, Camera, Camera) {
    let k = Intrinsics {
        focal: 300.0,
        aspect: 1.02,
        skew: 0.4,
        principal: DVec2::new(82.0, 61.0),
    };
    let c1 = Camera::new(k, Pose::IDENTITY);
    // Second reference: the pair's baseline; third: the virtual camera moved from it.
    let c2 = Camera::new(
        k,
        Pose::new(
            bevy_layered_ibr::camera::rotation(DVec3::new(0.1, 1.0, 0.0), 0.05),
            DVec3::new(-0.3, 0.02, 0.01),
        ),
    );
    let motion = Pose::new(
        bevy_layered_ibr::camera::rotation(DVec3::new(1.0, 0.2, -0.3), 0.04),
        DVec3::new(0.1, -0.05, 0.08),
    );
    let c3 = Camera::new(k, motion.compose(&c2.pose));
    (k, c1, c2, c3)
}

#[test]
fn tensor_map_equals_the_calibrated_map() {
    let (k, c1, c2, c3) = calibrated_triple();
    let km = k.matrix();
    let kinv = k.inverse_matrix();
    let a = km * c2.pose.rotation * kinv;
    let a4 = km * c2.pose.translation;
    // The paper's route: the <1,2,2> seed, updated for the motion from view 2 (Avidan-Shashua).
    let motion = c2.relative_pose(&c3);
    let g = Trifocal::seed(a, a4).avidan_shashua(
        &a,
        &(km * motion.rotation * kinv),
        &(km * motion.translation),
    );
    let direct = TransferMap::new(&c1, &c3).unwrap();
    // The tensor is known up to scale: a negative one must give the same map.
    for scale in [1.0, -0.37] {
        let tm = TransferMap::from_tensor(&g.scaled(scale), &a, &a4).unwrap();
        for &(x, y, z) in &[
            (10.5, 20.5, 3.0),
            (150.0, 7.0, 9.0),
            (80.0, 60.0, 1.5),
            (3.0, 110.0, 25.0),
        ] {
            let p = DVec2::new(x, y);
            let (pd, dd) = direct.apply(p, 1.0 / z).unwrap();
            let (pt, dt) = tm.apply(p, 1.0 / z).unwrap();
            assert!((pd - pt).length() < 1e-6, "scale {scale}: {pd} vs {pt}");
            assert!((dt / dd - scale.abs()).abs() < 1e-6, "depth {dd} vs {dt}");
        }
    }
}

#[test]
fn scalar_contraction_path_agrees_with_the_fast_kernel() {
    let (k, c1, c2, c3) = calibrated_triple();
    let km = k.matrix();
    let kinv = k.inverse_matrix();
    let a = km * c2.pose.rotation * kinv;
    let a4 = km * c2.pose.translation;
    let g = Trifocal::from_cameras(
        (a, a4),
        (km * c3.pose.rotation * kinv, km * c3.pose.translation),
    )
    .normalized();
    let map = TransferMap::from_tensor(&g, &a, &a4).unwrap();
    let (w, h) = (164u32, 122u32);
    let scene = box_scene();
    let (reference, _) = scene.reference(&c1, w, h).unwrap();
    let mut row = Vec::new();
    let mut worst = 0.0f64;
    let mut count = 0;
    for y in 0..h {
        let base = (y * w) as usize;
        let depth = &reference.frame.depth[base..base + w as usize];
        map.transfer_row(y, depth, &mut row);
        for x in 0..w {
            let z = depth[x as usize] as f64;
            let p = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            // rho from the correspondence the pair would give, as the image-pair layer does.
            let x2 = c2.project(c1.back_project(p, z)).unwrap();
            let rho = projective_depth(&a, &a4, p, x2).unwrap();
            assert!((rho - 1.0 / z).abs() < 1e-9 / z);
            let slow = transfer_by_contraction(&g, &a, &a4, p, rho).unwrap();
            let exact = c3.project(c1.back_project(p, z)).unwrap();
            assert!((slow - exact).length() < 1e-6);
            let (fast, _) = row[x as usize].unwrap();
            worst = worst.max((fast.as_dvec2() - slow).length());
            count += 1;
        }
    }
    println!("fast f32 kernel vs explicit contraction over {count} pixels: worst {worst:.2e} px");
    assert!(worst < 1e-3);
}

#[test]
fn bad_input_is_an_error() {
    let (w, h) = (32u32, 24u32);
    let scene = Scene::default().with(wall(3.0), 0, SMOOTH);
    let rc = at(40.0, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    let mut r = ViewRenderer::new();
    let s = RenderSettings::default();
    // A virtual camera with NaN in its pose or intrinsics.
    let mut bad = at(40.0, w, h, DVec3::new(0.1, 0.0, 0.0));
    bad.pose.translation.y = f64::NAN;
    let e = r.render(&[&reference], &bad, w, h, &s).unwrap_err();
    assert!(matches!(e, IbrError::NonFinite(_)), "{e}");
    assert!(e.to_string().contains("virtual camera"), "{e}");
    let mut bad = rc;
    bad.intrinsics.focal = f64::INFINITY;
    assert!(r.render(&[&reference], &bad, w, h, &s).is_err());
    assert!(TransferMap::new(&rc, &bad).is_err());
    assert!(TransferMap::from_projective(DMat3::IDENTITY, DVec3::new(f64::NAN, 0.0, 0.0)).is_err());
    // A reference with a NaN (or negative) depth is refused when it is built.
    for d in [f32::NAN, -1.0, f32::INFINITY] {
        let mut frame = reference.frame.clone();
        frame.depth[37] = d;
        let e = ReferenceView::new(rc, frame).unwrap_err();
        assert!(matches!(e, IbrError::NonFinite(_)), "{e}");
    }
    // Target sizes.
    for (tw, th) in [(0, 24), (32, 0), (100_000, 10)] {
        assert!(matches!(
            r.render(&[&reference], &rc, tw, th, &s),
            Err(IbrError::Invalid(_))
        ));
    }
    // Settings out of range.
    let mut s2 = s;
    s2.ewa.max_radius = 0;
    assert!(r.render(&[&reference], &rc, w, h, &s2).is_err());
    let mut s3 = s;
    s3.merge_margin = f32::NAN;
    assert!(r.render(&[&reference], &rc, w, h, &s3).is_err());
    // A reference whose depth was corrupted after it was built is skipped, not a panic.
    let mut corrupt = reference.clone();
    corrupt
        .frame
        .depth
        .iter_mut()
        .step_by(3)
        .for_each(|d| *d = f32::NAN);
    let out = r.render(&[&corrupt], &rc, w, h, &s).unwrap();
    assert!(out.stats.covered > 0);
    // Nothing to render from: every pixel is an exterior hole.
    let out = r.render(&[], &rc, w, h, &s).unwrap();
    assert_eq!(out.stats.holes.exterior, (w * h) as usize);
}

#[test]
fn a_second_reference_fills_what_the_first_does_not_see() {
    // The two references of a pair, left and right of the view: each sees wall the other's box
    // hides.
    let (w, h, f) = (160u32, 120u32, 140.0);
    let scene = box_scene();
    let left = at(f, w, h, DVec3::new(-0.3, 0.0, 0.0));
    let right = at(f, w, h, DVec3::new(0.3, 0.0, 0.0));
    let (a, _) = scene.reference(&left, w, h).unwrap();
    let (b, _) = scene.reference(&right, w, h).unwrap();
    let view = at(f, w, h, DVec3::new(0.1, -0.05, 0.0));
    let truth = scene.render(&view, w, h).unwrap();
    let s = RenderSettings {
        intralayer_fill: false,
        completion: false,
        ..RenderSettings::default()
    };
    let mut one = ViewRenderer::new();
    let only_a = one.render(&[&a], &view, w, h, &s).unwrap();
    let mut two = ViewRenderer::new();
    let both = two.render(&[&a, &b], &view, w, h, &s).unwrap();
    let holes_a = only_a.stats.holes.total() - only_a.stats.holes.exterior;
    let holes_ab = both.stats.holes.total() - both.stats.holes.exterior;
    println!("holes (not exterior): first reference alone {holes_a}, both {holes_ab}");
    assert!(
        holes_a > 200 && holes_ab * 3 < holes_a,
        "{holes_a} -> {holes_ab}"
    );
    // The first reference keeps its pixels unless the second is nearer by the margin.
    let margin = s.merge_margin;
    let mut from_b = 0;
    for i in 0..only_a.frame.len() {
        let from = both.transfer().sample(i).map(|(r, _)| r);
        if only_a.frame.is_covered(i) {
            assert!(both.frame.is_covered(i));
            if from == Some(0) {
                assert_eq!(both.frame.color[i], only_a.frame.color[i]);
            } else {
                assert!(both.frame.depth[i] < only_a.frame.depth[i] * (1.0 - margin));
            }
        } else if both.frame.is_covered(i) {
            assert_eq!(from, Some(1));
            from_b += 1;
        }
    }
    assert!(from_b > 200);
    let covered: Vec<bool> = (0..truth.frame.len())
        .map(|i| truth.frame.is_covered(i))
        .collect();
    let pa = mask_psnr(&colors(&only_a.frame), &truth.frame.color, &covered);
    let pab = mask_psnr(&colors(&both.frame), &truth.frame.color, &covered);
    println!("PSNR vs exact render: first reference {pa:.2} dB, both {pab:.2} dB");
    assert!(pab > pa + 2.0);
    // Rendering again reuses the buffers and gives the same image.
    let again = two
        .render(&[&a, &b], &view, w, h, &s)
        .unwrap()
        .frame
        .clone();
    let first = ViewRenderer::new()
        .render(&[&a, &b], &view, w, h, &s)
        .unwrap()
        .frame
        .clone();
    assert_eq!(again, first);
}

#[test]
fn every_covered_pixel_names_the_reference_sample_that_landed_in_it() {
    // The EWA starts from the sample behind each anchor: `ForwardTransfer::sample` must give the
    // reference and pixel whose transfer lands in that target pixel at its depth, for a pair of
    // references of different widths, in both visibility orders, and nothing where no sample
    // landed (also after a render that covered those pixels).
    let (h, f) = (100u32, 130.0);
    let scene = box_scene();
    let left = at(f, 150, h, DVec3::new(-0.3, 0.0, 0.0));
    let right = at(f, 130, h, DVec3::new(0.3, 0.0, 0.0));
    let (a, _) = scene.reference(&left, 150, h).unwrap();
    let (b, _) = scene.reference(&right, 130, h).unwrap();
    let (w, vh) = (140u32, 96u32);
    let near = at(f, w, vh, DVec3::new(0.05, 0.0, 0.0));
    let far = at(f * 1.6, w, vh, DVec3::new(0.1, -0.05, 0.1));
    for order in [TransferOrder::ZBuffer, TransferOrder::OcclusionCompatible] {
        let s = RenderSettings {
            intralayer_fill: false,
            ..settings(order)
        };
        let mut r = ViewRenderer::new();
        r.render(&[&a, &b], &near, w, vh, &s).unwrap();
        let out = r.render(&[&a, &b], &far, w, vh, &s).unwrap();
        let t = out.transfer();
        let (mut from, mut empty) = ([0usize; 2], 0);
        for i in 0..out.frame.len() {
            if !out.frame.is_covered(i) {
                // Uncovered: no sample, or (see-through removal) one that was taken away.
                if t.sample(i).is_none() {
                    empty += 1;
                }
                continue;
            }
            let (k, src) = t.sample(i).expect("a covered pixel has a sample");
            let refv = [&a, &b][k];
            let rw = refv.frame.width() as usize;
            let (sx, sy) = (src % rw, src / rw);
            let z = refv.frame.depth[src] as f64;
            let map = TransferMap::new(&refv.camera, &far).unwrap();
            let (p, d) = map
                .apply(DVec2::new(sx as f64 + 0.5, sy as f64 + 0.5), 1.0 / z)
                .unwrap();
            let (x, y) = ((i as u32 % w) as f64, (i as u32 / w) as f64);
            assert!(
                p.x >= x - 1e-3 && p.x < x + 1.0 + 1e-3 && p.y >= y - 1e-3 && p.y < y + 1.0 + 1e-3,
                "{order:?}: pixel {x},{y} names reference {k} pixel {sx},{sy}, which lands at {p}"
            );
            assert!((d as f32 - out.frame.depth[i]).abs() <= 1e-4 * d as f32);
            assert_eq!(out.frame.layer[i], refv.frame.layer[src]);
            from[k] += 1;
        }
        println!("{order:?}: {from:?} pixels from each reference, {empty} uncovered without one");
        assert!(from[0] > 3000 && from[1] > 500, "{order:?}: {from:?}");
        assert!(empty > 500, "{order:?}: {empty}");
    }
}

#[test]
fn the_tensor_map_of_a_pair_equals_the_calibrated_map() {
    // The per-frame map read from the Avidan–Shashua update of the pair's seed tensor against
    // the map straight from the cameras, over varied intrinsics and poses.
    let k1 = Intrinsics::new(150.0, DVec2::new(80.0, 60.0));
    let mut k2 = Intrinsics::new(160.0, DVec2::new(76.0, 63.0));
    k2.skew = 0.5;
    let reference = camera(150.0, 160, 120, Pose::IDENTITY);
    let reference = Camera::new(k1, reference.pose);
    let partner = Camera::new(
        k2,
        Pose::from_center(
            bevy_layered_ibr::camera::rotation(DVec3::new(0.1, 1.0, 0.0), 0.04),
            DVec3::new(0.4, 0.02, -0.05),
        ),
    );
    for (axis, angle, centre, focal) in [
        (DVec3::Y, 0.05, DVec3::new(0.1, -0.05, 0.2), 140.0),
        (
            DVec3::new(1.0, 0.3, 0.2),
            -0.1,
            DVec3::new(-0.3, 0.1, -0.4),
            200.0,
        ),
        (DVec3::Z, 0.3, DVec3::new(0.5, 0.4, 0.1), 90.0),
    ] {
        let target = Camera::new(
            Intrinsics::new(focal, DVec2::new(100.0, 70.0)),
            Pose::from_center(bevy_layered_ibr::camera::rotation(axis, angle), centre),
        );
        let calibrated = TransferMap::new(&reference, &target).unwrap();
        let tensor = TransferMap::by_tensor(&reference, &partner, &target).unwrap();
        for (x, y, z) in [(10.5, 20.5, 3.0), (150.5, 100.5, 7.5), (80.0, 60.0, 1.5)] {
            let (p, zc) = calibrated.apply(DVec2::new(x, y), 1.0 / z).unwrap();
            let (q, zt) = tensor.apply(DVec2::new(x, y), 1.0 / z).unwrap();
            assert!((p - q).length() < 1e-6, "{p} vs {q}");
            assert!((zc - zt).abs() < 1e-9 * zc, "depth {zc} vs {zt}");
        }
        assert!(
            (calibrated.epipole() - tensor.epipole()).length()
                < 1e-6 * calibrated.epipole().length()
        );
    }
    // No baseline: the tensor does not determine the target.
    let same_centre = Camera::new(
        k2,
        Pose::new(
            bevy_layered_ibr::camera::rotation(DVec3::Y, 0.1),
            DVec3::ZERO,
        ),
    );
    let target = at(150.0, 160, 120, DVec3::new(0.1, 0.0, 0.0));
    assert!(matches!(
        TransferMap::by_tensor(&reference, &same_centre, &target),
        Err(IbrError::Degenerate(_))
    ));
}

#[test]
fn views_rendered_through_the_tensor_match_the_calibrated_maps() {
    // The renderer's default transfers a reference pair through its tensor: against the
    // calibrated maps the two renders agree to rounding (the f32 kernels differ in the last
    // bits, which may move a pixel's bilinear weight by 1/256 or flip a tie).
    let (w, h, f) = (160u32, 120u32, 140.0);
    let scene = box_scene();
    let left = at(f, w, h, DVec3::new(-0.3, 0.0, 0.0));
    let right = at(f, w, h, DVec3::new(0.3, 0.0, 0.0));
    let (a, _) = scene.reference(&left, w, h).unwrap();
    let (b, _) = scene.reference(&right, w, h).unwrap();
    let view = at(f, w, h, DVec3::new(0.1, -0.05, -0.2));
    let tensor = RenderSettings::default();
    assert_eq!(tensor.maps, MapSource::Tensor);
    let calibrated = RenderSettings {
        maps: MapSource::Calibrated,
        ..tensor
    };
    let mut r1 = ViewRenderer::new();
    let by_tensor = r1.render(&[&a, &b], &view, w, h, &tensor).unwrap();
    let expected = [
        TransferMap::by_tensor(&left, &right, &view).unwrap(),
        TransferMap::by_tensor(&right, &left, &view).unwrap(),
    ];
    assert_eq!(by_tensor.transfer().maps(), &expected);
    let mut r2 = ViewRenderer::new();
    let by_cameras = r2.render(&[&a, &b], &view, w, h, &calibrated).unwrap();
    let n = by_tensor.frame.len();
    let same = (0..n)
        .filter(|&i| by_tensor.frame.color[i] == by_cameras.frame.color[i])
        .count();
    let p = psnr(&by_tensor.frame.color, &by_cameras.frame.color, None).unwrap();
    println!("tensor vs calibrated: {same} of {n} pixels identical, {p:.1} dB");
    assert!(
        same as f64 > 0.995 * n as f64 && p > 50.0,
        "{same}/{n}, {p} dB"
    );
}

#[test]
fn a_reused_renderer_gives_what_a_fresh_one_gives() {
    // The EWA keeps per-anchor kernels between pixels of a fill; nothing may leak from one
    // render into the next (other view, other magnification, other hole pixels).
    let (w, h, f) = (160u32, 120u32, 140.0);
    let scene = box_scene();
    let left = at(f, w, h, DVec3::new(-0.3, 0.0, 0.0));
    let (a, _) = scene.reference(&left, w, h).unwrap();
    // With splatted cells most magnification cracks never open, so fewer pixels reach the EWA.
    for (s, least) in [(pixels_only(), 500), (RenderSettings::default(), 200)] {
        let mut reused = ViewRenderer::new();
        for (k, centre) in [
            DVec3::new(0.1, -0.05, 0.0),
            DVec3::new(-0.2, 0.05, 0.1),
            DVec3::new(0.0, 0.0, -0.1),
        ]
        .into_iter()
        .enumerate()
        {
            let view = at(f * (1.5 + 0.2 * k as f64), w, h, centre);
            let again = reused.render(&[&a], &view, w, h, &s).unwrap();
            assert!(again.stats.filled > least, "{:?}", again.stats);
            let fresh = ViewRenderer::new()
                .render(&[&a], &view, w, h, &s)
                .unwrap()
                .frame
                .clone();
            assert!(
                again.frame == fresh,
                "view {k} differs after reuse (cells {})",
                s.splat_cells
            );
        }
    }
}

#[test]
fn the_crack_fill_closes_the_cracks_and_leaves_the_rest_to_the_ewa() {
    // A magnified view of a textured surface: most intralayer holes are cracks. With the crack
    // fill on they are filled across the crack and only the other holes go to the EWA. The
    // all-EWA picture resamples the reference and is the better one against the exact render:
    // measured 45.4 dB against 42.3 dB, so the crack fill is a speed option that costs about
    // 3 dB here (the bound below leaves half a dB of slack).
    let (w, h, f) = (240u32, 180u32, 200.0);
    let scene = tilted_plane_with(Texture {
        period: 0.35,
        ..SMOOTH
    });
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    let vc = at(f * 1.6, w, h, DVec3::new(0.05, -0.02, 0.0));
    let truth = scene.render(&vc, w, h).unwrap();
    let ewa_only = pixels_only();
    assert!(!ewa_only.crack_fill);
    let with_cracks = RenderSettings {
        crack_fill: true,
        ..ewa_only
    };
    let mut a = ViewRenderer::new();
    let by_ewa = a.render(&[&reference], &vc, w, h, &ewa_only).unwrap();
    let cracks = by_ewa.holes.crack_count();
    assert!(
        cracks as f64 > 0.5 * by_ewa.stats.holes.intralayer as f64,
        "{cracks} cracks of {:?}",
        by_ewa.stats.holes
    );
    let mut b = ViewRenderer::new();
    let by_cracks = b.render(&[&reference], &vc, w, h, &with_cracks).unwrap();
    assert_eq!(by_cracks.stats.holes, by_ewa.stats.holes);
    for (i, &l) in by_cracks.frame.layer.iter().enumerate() {
        if by_cracks.holes.is_crack(i) {
            assert_ne!(l, NO_LAYER, "crack pixel {i} left open");
        }
    }
    assert_eq!(by_cracks.stats.unfilled, by_ewa.stats.unfilled);
    // Only intralayer hole pixels differ: covered pixels are the transfer's in both.
    for i in 0..by_ewa.frame.len() {
        if by_ewa.frame.color[i] != by_cracks.frame.color[i] {
            assert_eq!(
                by_ewa.holes.kind(i),
                Some(HoleKind::Intralayer),
                "pixel {i}"
            );
        }
    }
    let covered: Vec<bool> = (0..truth.frame.len())
        .map(|i| truth.frame.is_covered(i))
        .collect();
    let p_ewa = mask_psnr(&by_ewa.frame.color, &truth.frame.color, &covered);
    let p_cracks = mask_psnr(&by_cracks.frame.color, &truth.frame.color, &covered);
    println!(
        "1.6x: {cracks} crack pixels; EWA everywhere {p_ewa:.2} dB, crack fill {p_cracks:.2} dB"
    );
    // The crack fill trades about 4 dB here for speed (46.0 against 42.3 dB when measured).
    assert!(
        p_ewa > p_cracks && p_cracks > p_ewa - 4.5,
        "{p_cracks} vs {p_ewa}"
    );
}

/// Several renders' pixels (colour, depth bits, layer), hashed (FNV-1a).
fn frame_hash(frames: &[&Frame]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |b: u8| h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    for f in frames {
        for i in 0..f.len() {
            f.color[i].iter().for_each(|&b| eat(b));
            f.depth[i]
                .to_bits()
                .to_le_bytes()
                .iter()
                .for_each(|&b| eat(b));
            f.layer[i].to_le_bytes().iter().for_each(|&b| eat(b));
        }
    }
    h
}

/// The render kernels have a baseline copy and, on CPUs with AVX2, a wider one
/// (`src/cpu.rs`); both must give the same bits. This test renders a few views (two
/// references, z-buffer and painter, magnified and not) and compares its result with the same
/// test run again in a child process with `IBR_NO_AVX2=1`, which keeps the baseline copies. On a
/// CPU without AVX2 both runs take the baseline and agree trivially.
#[test]
fn the_wide_and_baseline_kernels_render_the_same_bits() {
    let (w, h, f) = (160u32, 120u32, 140.0);
    let scene = tilted_plane();
    let (a, _) = scene.reference(&at(f, w, h, DVec3::ZERO), w, h).unwrap();
    let (b, _) = scene
        .reference(&at(f, w, h, DVec3::new(0.3, 0.0, 0.0)), w, h)
        .unwrap();
    let mut frames = Vec::new();
    for (zoom, order) in [
        (1.0, TransferOrder::ZBuffer),
        (1.7, TransferOrder::ZBuffer),
        (1.3, TransferOrder::OcclusionCompatible),
    ] {
        let pose = Pose::from_center(
            bevy_layered_ibr::camera::rotation(DVec3::new(0.2, 1.0, 0.1), 0.02),
            DVec3::new(0.1, -0.05, 0.2),
        );
        let vc = camera(f * zoom, w, h, pose);
        let settings = RenderSettings {
            order,
            ..RenderSettings::default()
        };
        let mut r = ViewRenderer::new();
        let out = r.render(&[&a, &b], &vc, w, h, &settings).unwrap();
        assert!(out.stats.filled > 0);
        frames.push(out.frame.clone());
    }
    let hash = frame_hash(&frames.iter().collect::<Vec<_>>());
    if std::env::var_os("IBR_KERNEL_CHILD").is_some() {
        println!("HASH {hash:016x}");
        return;
    }
    let child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            // The test's name in this binary: its module path less the crate's.
            &format!(
                "{}::the_wide_and_baseline_kernels_render_the_same_bits",
                module_path!().split_once("::").map_or("", |(_, m)| m)
            ),
            "--nocapture",
            "--test-threads=1",
        ])
        .env("IBR_NO_AVX2", "1")
        .env("IBR_KERNEL_CHILD", "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&child.stdout);
    let theirs = stdout
        .lines()
        .find_map(|l| l.split("HASH ").nth(1))
        .map(|rest| rest.trim())
        .unwrap_or_else(|| panic!("no hash from the child: {stdout}"));
    assert_eq!(
        theirs,
        format!("{hash:016x}"),
        "baseline and wide kernels differ"
    );
}
