//! Forward pixel transfer from reference views into a novel view.
//!
//! # The transfer
//! A reference pixel `x` (homogeneous, at the pixel centre) with inverse depth `rho = 1 / Z_ref`
//! lands in the target view at
//!
//! ```text
//! x_v ~ B x + rho b4
//! ```
//!
//! For calibrated cameras `B = K_v R K_r^-1` and `b4 = K_v t`, `(R, t)` the pose of the target
//! relative to the reference ([`TransferMap::new`]). The same `[B | b4]` is what the trilinear
//! tensor of the reference pair yields for a virtual camera ([`TransferMap::from_tensor`]), with
//! `rho` the projective depth the pair's correspondence fixes, so depth maps and correspondence
//! maps share one kernel; [`transfer_by_contraction`] is the explicit tensor contraction it is
//! tested against.
//!
//! The kernel multiplies the homogeneous point by the reference depth `Z_ref` (a positive scale,
//! which leaves the image point unchanged): `h = Z_ref (B x) + b4`. Then `h.z` is the target depth
//! itself and one reciprocal gives both coordinates. Along a reference row `B x` is affine in
//! the column: the row's start and step are computed once a row and each pixel evaluates
//! `start + column * step` (the incremental form without accumulated rounding), so a pixel costs
//! six multiply-adds and one reciprocal, no matrix product. A row is transferred as a structure
//! of arrays with no branches, so the compiler vectorises it.
//!
//! # Resampling
//! With [`Resample::Bilinear`] (the default) each reference sample also carries the colour the
//! target pixel it lands on should get: that pixel's centre is taken back into the reference by
//! the local inverse Jacobian of the transfer (exact to first order: `u = x + J^-1 (p - m)`, `m`
//! the landing point), and the reference is sampled bilinearly at `u`, using only taps of the
//! sample's layer whose depth is continuous with its own (renormalised weights; the common
//! case, a cell wholly on the sample's surface, is tested without branches next to the sample).
//! That removes the half-pixel jitter of nearest-pixel splatting: on a smooth surface the result
//! is within a fraction of a dB of exact geometry with bilinear resampling. When the tap nearest
//! to `u` is not on the sample's surface, the pixel centre lies beyond the surface's silhouette
//! and the sample does not cover the pixel (the hole fill then shows what is behind, instead of
//! the silhouette growing by up to a pixel). [`Resample::Nearest`] copies the sample's colour.
//!
//! # Visibility
//! Several reference pixels may land on one target pixel. Two orders decide which one shows
//! ([`TransferOrder`]):
//! - [`TransferOrder::ZBuffer`]: the nearest wins. The target rows are split into two bands per
//!   thread of Bevy's compute task pool, and each band's task owns that band's visibility slots
//!   and target pixels (disjoint slices, no atomics, no lock): it transfers every reference row
//!   that can land in the band (a conservative bound from the row's depth range) and keeps, per
//!   target pixel, the key of the nearest sample so far (`depth bits << 32 | source position`;
//!   positive `f32` depths order like their bit patterns), writing that sample's colour, depth
//!   and layer straight into the target: there is no resolve pass over the frame, and a band's
//!   buffers stay in its core's cache. Ties go to the lower source position, so the result does
//!   not depend on thread timing. (A single buffer updated with `AtomicU64::fetch_min` gives the same keys, but cannot
//!   keep a colour with its key, and its locked operations cost more than the rows two bands
//!   both transfer.)
//! - [`TransferOrder::OcclusionCompatible`]: McMillan and Bishop's painter order, no depth test:
//!   the last pixel drawn wins. The projection of the target's centre into the reference, the
//!   epipole `e = K_r (R_r C_v + t_r)`, splits the reference image along its row and column into
//!   up to four sheets (epipole inside the image: 4; beside it: 2; diagonal to it: 1). When
//!   `e_w > 0` (target centre in front of the reference camera) each sheet is scanned from the
//!   image border toward the epipole, otherwise from the epipole away. Two reference pixels that
//!   can land on the same target pixel lie on one epipolar ray, in one sheet, and that scan draws
//!   the nearer one last. When the centres coincide (pure rotation) `e = 0`: there is no parallax,
//!   no two pixels of one surface compete in depth order, and any order is right (rows top to
//!   bottom are used). When `e_w = 0` the epipole is at infinity in the direction `(e_x, e_y)`
//!   and every pixel is scanned along that direction. The painter is sequential.
//!
//! Where the view magnifies a surface, the samples land apart and leave cracks between them. With
//! [`TransferSettings::splat_cells`] (the default) the z-buffer transfer of the first reference
//! closes most of them itself: a reference cell (a pixel's square to the next column and row)
//! whose four corners lie on one surface is drawn over every target pixel centre its image
//! covers, with the bilinear colour at that centre's preimage, which is the colour the EWA's tent
//! would give the crack (`tests/pipeline/transfer.rs`: within a level of the bilinear interpolation at
//! the exact preimage, and as close to the exact render as the hole-filled view, 2 dB closer
//! beside silhouettes). Cells across a silhouette are not drawn, and their holes are classified
//! and filled as the paper has it.
//!
//! After the splat, far samples seen through one- or two-pixel cracks of a nearer magnified
//! surface are removed ([`TransferSettings::see_through_margin`]) so that the hole fill completes
//! the near surface.
//!
//! # Several references
//! [`ForwardTransfer::run`] transfers a list of references into one frame in turn. The first one
//! fills the frame; each later one fills what is still empty and replaces a covered pixel only
//! where it is nearer by the relative margin [`TransferSettings::merge_margin`], so the earlier
//! references have priority where both see the same surface. A later reference is splatted into
//! a second set of slots, and its band merged right after, over the pixels that pass reached
//! (which it lists; the merge empties those slots again).
//! Per target pixel the key of the winning sample stays, with the reference that won it, and
//! [`ForwardTransfer::sample`] gives them back to the EWA fill.

mod cells;
mod forward;
mod map;
mod painter;
mod see_through;
mod settings;
mod taps;
mod zbuffer;

pub use forward::*;
pub use map::*;
use painter::*;
use see_through::*;
pub use settings::*;
use taps::*;
use zbuffer::*;

/// `floor(x)` as an integer, for `|x|` well inside the `i32` range (no library call on targets
/// without SSE4.1).
#[inline(always)]
pub(crate) fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    i - ((i as f32) > x) as i32
}

/// `ceil(x)` as an integer (see [`floor_i32`]).
#[inline(always)]
pub(crate) fn ceil_i32(x: f32) -> i32 {
    let i = x as i32;
    i + ((i as f32) < x) as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Camera;
    use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
    use glam::{DMat3, DVec2, DVec3};

    fn spans(n: u32, p: f64, toward: bool) -> Vec<Vec<u32>> {
        split_axis(n, p, toward)
            .iter()
            .map(|s| s.iter().collect())
            .collect()
    }

    #[test]
    fn blend_is_the_bilinear_interpolation_to_a_level() {
        // A small linear congruential generator: weight pairs on a grid and random colours,
        // against the real-valued bilinear interpolation (weights in 1/256, each within half
        // a unit, plus the final rounding: at most 1.5 levels).
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        for wx in (0..=256).step_by(8) {
            for wy in (0..=256).step_by(8) {
                let c = [0; 4].map(|_: u8| next().to_le_bytes());
                let got = blend(c.map(u32::from_le_bytes), wx, wy).to_le_bytes();
                let (fx, fy) = (wx as f64 / 256.0, wy as f64 / 256.0);
                for ch in 0..4 {
                    let v = |k: usize| c[k][ch] as f64;
                    let want = (1.0 - fx) * (1.0 - fy) * v(0)
                        + fx * (1.0 - fy) * v(1)
                        + (1.0 - fx) * fy * v(2)
                        + fx * fy * v(3);
                    assert!((got[ch] as f64 - want).abs() <= 1.5, "{c:?} {wx} {wy} {ch}");
                }
            }
        }
        // The weights sum to exactly 256: white stays white for every fraction (the rounding
        // used to overflow a lane there).
        let white = [[255u8; 4]; 4];
        for wx in 0..=256 {
            for wy in [0, 1, 85, 128, 171, 255, 256] {
                assert_eq!(
                    blend(white.map(u32::from_le_bytes), wx, wy),
                    u32::MAX,
                    "{wx} {wy}"
                );
            }
        }
        let c = [
            [10, 20, 30, 40],
            [50, 60, 70, 80],
            [90, 100, 110, 120],
            [130, 140, 150, 160],
        ];
        let c32 = c.map(u32::from_le_bytes);
        assert_eq!(blend(c32, 0, 0), u32::from_le_bytes(c[0]));
        assert_eq!(blend(c32, 256, 0), u32::from_le_bytes(c[1]));
        assert_eq!(blend(c32, 0, 256), u32::from_le_bytes(c[2]));
        assert_eq!(blend(c32, 256, 256), u32::from_le_bytes(c[3]));
    }

    /// The SSE2 blend of a splatted cell's pixels gives the bits of the plain blend for every
    /// weight pair, on random colours and on the extremes.
    #[test]
    fn blend_wide_equals_blend() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 32) as u32
        };
        let mut sets: Vec<[u32; 4]> = (0..6).map(|_| [0; 4].map(|_: u32| next())).collect();
        sets.push([u32::MAX; 4]);
        sets.push([0, u32::MAX, 0, u32::MAX]);
        sets.push([u32::MAX, 0, 0, u32::MAX]);
        for c in sets {
            let taps = WideTaps::new(c);
            for wx in 0..=256 {
                for wy in 0..=256 {
                    assert_eq!(
                        blend_wide(taps, wx, wy),
                        blend(c, wx, wy),
                        "{c:x?} {wx} {wy}"
                    );
                }
            }
        }
    }

    /// The chunked clear of the uncovered pixels gives the plain per-pixel clear's bits, on
    /// both kernel copies, for band lengths that leave a tail and uncovered fractions from
    /// none to all.
    #[test]
    fn chunked_clear_equals_the_plain_clear() {
        let _guard = SerialGuard;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        for (n, empty_in_256) in [(1000, 0), (1003, 3), (517, 80), (64, 256), (15, 128)] {
            let layer: Vec<LayerId> = (0..n)
                .map(|_| {
                    if next() % 256 < empty_in_256 {
                        NO_LAYER
                    } else {
                        (next() % 5) as LayerId
                    }
                })
                .collect();
            let vis: Vec<Slot> = (0..n)
                .map(|_| (next() as u64) << 20 | next() as u64)
                .collect();
            let color: Vec<[u8; 4]> = (0..n).map(|_| next().to_le_bytes()).collect();
            let depth: Vec<f32> = (0..n).map(|_| 1.0 + next() as f32 * 1e-9).collect();
            let mut want = (vis.clone(), color.clone(), depth.clone());
            clear_uncovered_plain(&mut want.0, &mut want.1, &mut want.2, &layer);
            for baseline in [false, true] {
                crate::cpu::set_baseline_kernels(baseline);
                let mut got = (vis.clone(), color.clone(), depth.clone());
                clear_uncovered(&mut got.0, &mut got.1, &mut got.2, &layer);
                crate::cpu::set_baseline_kernels(false);
                assert_eq!(got.0, want.0, "{n} {empty_in_256} {baseline}");
                assert_eq!(got.1, want.1, "{n} {empty_in_256} {baseline}");
                let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got.2), bits(&want.2), "{n} {empty_in_256} {baseline}");
            }
            let cleared = want.0.iter().filter(|&&v| v == EMPTY).count();
            let uncovered = layer.iter().filter(|&&l| l == NO_LAYER).count();
            assert_eq!(cleared, uncovered, "{n} {empty_in_256}");
        }
    }

    #[test]
    fn axis_split_scans_toward_and_away_from_the_epipole() {
        assert_eq!(spans(5, 2.2, true), vec![vec![0, 1], vec![4, 3, 2]]);
        assert_eq!(spans(5, 2.2, false), vec![vec![1, 0], vec![2, 3, 4]]);
        // Epipole left of the image: everything is after it.
        assert_eq!(spans(3, -4.0, true), vec![vec![], vec![2, 1, 0]]);
        // Right of the image: everything before it.
        assert_eq!(spans(3, 10.0, true), vec![vec![0, 1, 2], vec![]]);
    }

    #[test]
    fn sheet_counts_follow_the_epipole_placement() {
        let count = |ex: f64, ey: f64| painter_sheets(10, 8, DVec3::new(ex, ey, 1.0)).count();
        assert_eq!(count(5.0, 4.0), 4);
        assert_eq!(count(5.0, -3.0), 2);
        assert_eq!(count(-3.0, 4.0), 2);
        assert_eq!(count(20.0, 20.0), 1);
        assert_eq!(painter_sheets(10, 8, DVec3::ZERO).count(), 1);
    }

    #[test]
    fn projective_map_matches_calibrated_map() {
        let k = crate::camera::Intrinsics::new(300.0, DVec2::new(160.0, 120.0));
        let a = Camera::new(k, crate::camera::Pose::IDENTITY);
        let pose = crate::camera::Pose::new(
            crate::camera::rotation(DVec3::Y, 0.1),
            DVec3::new(0.3, 0.1, -0.2),
        );
        let b = Camera::new(k, pose);
        let m = TransferMap::new(&a, &b).unwrap();
        let p = TransferMap::from_projective(m.b(), m.b4()).unwrap();
        let e = p.epipole() / p.epipole().z - m.epipole() / m.epipole().z;
        assert!(e.length() < 1e-9, "{e}");
        assert!(m.epipole().z * p.epipole().z > 0.0);
        assert!(TransferMap::from_projective(DMat3::ZERO, DVec3::X).is_err());
    }

    /// A reference with a box in front of a sloped background, a second layer and a hole
    /// column, seen magnified (a cell's image covers about 2 to 9 target pixels).
    fn magnified_reference() -> ReferenceView {
        let (w, h) = (80u32, 60u32);
        let k = crate::camera::Intrinsics::new(70.0, DVec2::new(40.0, 30.0));
        let mut frame = Frame::new(w, h).unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = frame.index(x, y);
                let in_box = (25..50).contains(&x) && (15..40).contains(&y);
                let hole = (62..65).contains(&x) && (5..50).contains(&y);
                frame.depth[i] = if in_box {
                    2.0 + 0.004 * y as f32
                } else {
                    3.0 + 0.01 * x as f32 + 0.005 * y as f32
                };
                frame.layer[i] = if hole {
                    NO_LAYER
                } else if in_box {
                    1
                } else {
                    0
                };
                let v = (x * 29 + y * 83) as u8;
                frame.color[i] = [v, v.wrapping_mul(5), (y * 7) as u8, 255 - x as u8];
            }
        }
        ReferenceView::new(Camera::new(k, crate::camera::Pose::IDENTITY), frame).unwrap()
    }

    /// Resets `set_serial` when dropped, so that a failing assertion does not leave the other
    /// tests of the process on one thread.
    struct SerialGuard;

    impl Drop for SerialGuard {
        fn drop(&mut self) {
            crate::parallel::set_serial(false);
            crate::cpu::set_baseline_kernels(false);
        }
    }

    /// The fast paths of the z-buffer splat against its plain references, bit for bit: cells
    /// set up by the vectorised row pass (`SplatJob::row_cells`) against the plain per-sample
    /// set-up (`SplatJob::splat_cell`), and later references merged over the pixels their pass
    /// reached (`merge_listed`) against the merge over the whole band (`merge`). Magnified
    /// views from several places, one to three references, both kernel copies, on the task
    /// pool and on one thread (whose bands differ); and they do splat and merge: without cells
    /// far fewer pixels are covered, and the later references win many pixels.
    #[test]
    fn fast_splat_paths_equal_the_plain_references() {
        let _guard = SerialGuard;
        let view = magnified_reference();
        let (tw, th) = (200u32, 150u32);
        let tk = crate::camera::Intrinsics::new(150.0, DVec2::new(100.0, 75.0));
        let (mut splatted, mut merged) = (0, 0);
        for (i, c) in [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.08, -0.03, 0.2),
            DVec3::new(-0.1, 0.05, 0.4),
            DVec3::new(0.02, 0.1, -0.1),
        ]
        .into_iter()
        .enumerate()
        {
            let r = crate::camera::rotation(DVec3::new(0.3, 1.0, -0.2), 0.03 * i as f64);
            let cam = Camera::new(tk, crate::camera::Pose::from_center(r, c));
            let map = TransferMap::new(&view.camera, &cam).unwrap();
            let other = |angle: f64, x: f64| {
                let pose = crate::camera::Pose::from_center(
                    crate::camera::rotation(DVec3::Y, angle),
                    DVec3::new(x, 0.0, 0.0),
                );
                ReferenceView::new(
                    Camera::new(view.camera.intrinsics, pose),
                    view.frame.clone(),
                )
                .unwrap()
            };
            let (view2, view3) = (other(0.02, 0.1), other(-0.03, -0.12));
            let map2 = TransferMap::new(&view2.camera, &cam).unwrap();
            let map3 = TransferMap::new(&view3.camera, &cam).unwrap();
            let refs: [(&[&ReferenceView], &[TransferMap]); 3] = [
                (&[&view], &[map]),
                (&[&view, &view2], &[map, map2]),
                (&[&view, &view2, &view3], &[map, map2, map3]),
            ];
            for (views, maps) in refs {
                for (baseline, serial) in [(false, false), (true, false), (false, true)] {
                    crate::cpu::set_baseline_kernels(baseline);
                    crate::parallel::set_serial(serial);
                    let mut out = [(); 3].map(|_| Frame::new(tw, th).unwrap());
                    let mut transfers = [(); 3].map(|_| ForwardTransfer::new());
                    transfers[1].plain_cells = true;
                    transfers[1].plain_merge = true;
                    for (k, (t, f)) in transfers.iter_mut().zip(&mut out).enumerate() {
                        let settings = TransferSettings {
                            splat_cells: k < 2,
                            ..TransferSettings::default()
                        };
                        t.run(f, views, maps, &settings).unwrap();
                    }
                    crate::cpu::set_baseline_kernels(false);
                    crate::parallel::set_serial(false);
                    let what = format!(
                        "camera {i}, {} references, {baseline} {serial}",
                        views.len()
                    );
                    assert_eq!(out[0].color, out[1].color, "{what}");
                    assert_eq!(out[0].depth, out[1].depth, "{what}");
                    assert_eq!(out[0].layer, out[1].layer, "{what}");
                    for p in 0..out[0].len() {
                        assert_eq!(transfers[0].sample(p), transfers[1].sample(p), "{what} {p}");
                    }
                    let covered = |f: &Frame| f.layer.iter().filter(|&&l| l != NO_LAYER).count();
                    assert!(covered(&out[0]) > covered(&out[2]) + 1000, "{what}");
                    splatted += covered(&out[0]) - covered(&out[2]);
                    merged += (0..out[0].len())
                        .filter(|&p| matches!(transfers[0].sample(p), Some((r, _)) if r > 0))
                        .count();
                }
            }
        }
        assert!(splatted > 50_000, "{splatted}");
        assert!(merged > 5_000, "{merged}");
    }

    /// The z-buffer takes its colours from the vectorised row pass (on CPUs with AVX2), the
    /// painter from the per-sample path: wherever both keep the same sample, the colours must
    /// be the same bits. The scene has a silhouette, a crease and a second layer, so the slow
    /// path (taps off the surface) runs too.
    #[test]
    fn vector_colour_pass_equals_the_per_sample_path() {
        let (w, h) = (96u32, 72u32);
        let k = crate::camera::Intrinsics::new(80.0, DVec2::new(48.0, 36.0));
        let mut frame = Frame::new(w, h).unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = frame.index(x, y);
                let in_box = (30..60).contains(&x) && (20..50).contains(&y);
                let hole = (70..74).contains(&x) && (10..60).contains(&y);
                // Below the box, steps of 6 % every 3 columns: just past the depth tolerance.
                let steps = y >= 50 && x < 60;
                frame.depth[i] = if in_box {
                    2.0
                } else if steps {
                    3.0 * 1.06f32.powi((x / 3) as i32)
                } else {
                    3.0 + 0.01 * x as f32
                };
                frame.layer[i] = if hole {
                    NO_LAYER
                } else if in_box {
                    1
                } else {
                    0
                };
                let v = (x * 37 + y * 91) as u8;
                frame.color[i] = [v, v.wrapping_mul(3), (x * 5) as u8, 255 - y as u8];
            }
        }
        let view =
            ReferenceView::new(Camera::new(k, crate::camera::Pose::IDENTITY), frame).unwrap();
        let mut colour_sets = 0;
        for (i, c) in [
            DVec3::new(0.05, 0.02, 0.0),
            DVec3::new(-0.04, 0.03, -0.1),
            DVec3::new(0.02, -0.05, 0.15),
        ]
        .into_iter()
        .enumerate()
        {
            let r = crate::camera::rotation(DVec3::new(0.2, 1.0, 0.1), 0.01 * i as f64);
            let cam = Camera::new(k, crate::camera::Pose::from_center(r, c));
            let map = TransferMap::new(&view.camera, &cam).unwrap();
            let mut out = [Frame::new(w, h).unwrap(), Frame::new(w, h).unwrap()];
            let mut transfers = [ForwardTransfer::new(), ForwardTransfer::new()];
            for (k, order) in [TransferOrder::ZBuffer, TransferOrder::OcclusionCompatible]
                .into_iter()
                .enumerate()
            {
                let settings = TransferSettings {
                    order,
                    ..TransferSettings::default()
                };
                transfers[k]
                    .run(&mut out[k], &[&view], &[map], &settings)
                    .unwrap();
            }
            let (mut shared, mut covered) = (0, 0);
            for p in 0..out[0].len() {
                if out[0].layer[p] == NO_LAYER {
                    continue;
                }
                covered += 1;
                if out[1].layer[p] != NO_LAYER && transfers[0].sample(p) == transfers[1].sample(p) {
                    shared += 1;
                    assert_eq!(out[0].color[p], out[1].color[p], "pixel {p}, camera {i}");
                }
            }
            assert!(shared * 10 > covered * 9, "{shared} of {covered}");
            colour_sets += shared;
        }
        assert!(colour_sets > 10_000);
    }
}
