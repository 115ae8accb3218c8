//! Soft cut-out edges ([`bevy_layered_ibr::layer::matte`]) against the analytic silhouette.
//!
//! The cut-out is a disc whose alpha is the exact fraction of each pixel it covers, placed in
//! front of a flat background, and seen from a novel camera. In the view the disc's coverage is
//! read from its colour channel (the background has none of it), the silhouette's
//! half-coverage crossing is located to sub-pixel along the rows and columns that cross it, and
//! each crossing is carried back to the disc's plane: its distance in the view from the exact
//! circle's point nearest to it there is the error.

use std::sync::Arc;

use bevy_layered_ibr::layer::cutout::{CutOut, MatteMode};
use bevy_layered_ibr::vision::*;
use glam::{DMat3, DQuat, DVec2, DVec3};

const W: u32 = 160;
const H: u32 = 120;
const F: f64 = 150.0;
/// Depth of the background plane and of the disc (world z; the first reference camera is at
/// the origin looking along +Z).
const BACKGROUND: f64 = 10.0;
const DISC: f64 = 5.0;
/// The disc's cut-out image: `SIZE x SIZE` pixels, the circle of radius `R` about its centre.
const SIZE: u32 = 48;
const R: f64 = 17.3;
/// Where the placement moves the cut-out's camera (and so the disc's centre) in x and y.
const SHIFT: DVec2 = DVec2::new(-0.3, 0.1);

/// The disc facing the first reference camera, moved by [`SHIFT`].
fn facing() -> Placement {
    Placement::new(DQuat::IDENTITY, SHIFT.extend(0.0), 1.0)
}

/// The disc turned 35 degrees about a slanted axis through its centre and scaled by 0.8 about
/// the cut-out camera, then moved by [`SHIFT`]: its outline is an ellipse in every view.
fn slanted() -> Placement {
    let rotation = DQuat::from_axis_angle(DVec3::new(0.3, 1.0, 0.1).normalize(), 0.61);
    let (s, c) = (0.8, DVec3::new(0.0, 0.0, DISC));
    // x -> s R x + t keeps the centre c * s at SHIFT + c * s.
    let centre = SHIFT.extend(0.0) + c * s;
    Placement::new(rotation, centre - s * (rotation * c), s)
}

fn camera_at(center: DVec3, rotation: DMat3) -> Camera {
    Camera::new(
        Intrinsics::new(F, DVec2::new(W as f64 / 2.0, H as f64 / 2.0)),
        Pose::from_center(rotation, center),
    )
}

/// The background's colour at world point `p` on its plane: stripes in red, never green, so
/// that green is the disc's coverage.
fn background_colour(p: DVec3) -> [u8; 4] {
    let red = 128.0 + 100.0 * (p.x * 9.0).sin() * (p.y * 7.0).cos();
    [red.round() as u8, 0, 40, 255]
}

/// The background plane seen from `camera`.
fn background_view(camera: &Camera) -> ReferenceView {
    let mut f = Frame::new(W, H).unwrap();
    let o = camera.center();
    for y in 0..H {
        for x in 0..W {
            let i = f.index(x, y);
            let d = camera.back_project(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), 1.0) - o;
            let p = o + d * ((BACKGROUND - o.z) / d.z);
            f.color[i] = background_colour(p);
            f.depth[i] = camera.depth_of(p) as f32;
            f.layer[i] = 0;
        }
    }
    ReferenceView::new(*camera, f).unwrap()
}

/// Fraction of the square `[x, x+1) x [y, y+1)` inside the circle of radius `R` about the
/// image centre: by 64 x 64 point sampling where the circle crosses the pixel (error below
/// 1e-3), else exactly 0 or 1.
fn coverage(x: u32, y: u32) -> f64 {
    let c = SIZE as f64 / 2.0;
    let (x0, y0) = (x as f64 - c, y as f64 - c);
    let corners = [
        (x0, y0),
        (x0 + 1.0, y0),
        (x0, y0 + 1.0),
        (x0 + 1.0, y0 + 1.0),
    ];
    let inside = corners
        .iter()
        .filter(|(a, b)| a * a + b * b <= R * R)
        .count();
    let nearest = (x0.max(0.0f64.min(x0 + 1.0)), y0.max(0.0f64.min(y0 + 1.0)));
    let near_inside = nearest.0 * nearest.0 + nearest.1 * nearest.1 <= R * R;
    if inside == 4 {
        return 1.0;
    }
    if inside == 0 && !near_inside {
        return 0.0;
    }
    let n = 64;
    let mut hits = 0;
    for j in 0..n {
        for i in 0..n {
            let (a, b) = (
                x0 + (i as f64 + 0.5) / n as f64,
                y0 + (j as f64 + 0.5) / n as f64,
            );
            if a * a + b * b <= R * R {
                hits += 1;
            }
        }
    }
    hits as f64 / (n * n) as f64
}

/// The disc: green, its alpha the exact coverage (`soft`) or 255 where the pixel centre is
/// inside the circle (a hard matte).
fn disc(soft: bool, matte: MatteMode) -> CutOut {
    let c = SIZE as f64 / 2.0;
    let pixels = (0..SIZE * SIZE)
        .map(|i| {
            let (x, y) = (i % SIZE, i / SIZE);
            let a = if soft {
                (coverage(x, y) * 255.0).round() as u8
            } else {
                let (u, v) = (x as f64 + 0.5 - c, y as f64 + 0.5 - c);
                if u * u + v * v <= R * R { 255 } else { 0 }
            };
            if a == 0 { [0; 4] } else { [0, 255, 0, a] }
        })
        .collect();
    let mut cut = CutOut::new(SIZE, SIZE, pixels, DISC, F).unwrap();
    cut.matte = matte;
    cut
}

fn environment(disc: Option<CutOut>) -> (Environment, Option<LayerId>) {
    environment_placed(disc, facing())
}

fn environment_placed(
    disc: Option<CutOut>,
    placement: Placement,
) -> (Environment, Option<LayerId>) {
    let refs = [
        camera_at(DVec3::ZERO, DMat3::IDENTITY),
        camera_at(DVec3::new(0.5, 0.0, 0.0), DMat3::IDENTITY),
    ];
    let views = refs.iter().map(background_view).collect();
    let mut env = Environment::new("background", LayerSource::views(views)).unwrap();
    let id = disc.map(|d| {
        env.add_layer("disc", LayerSource::CutOut(Arc::new(d)), placement)
            .unwrap()
    });
    let report = env.update();
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    (env, id)
}

/// Novel cameras: moved sideways, up and forward, turned a little, so the disc moves over the
/// background by a few pixels of parallax.
fn novel_cameras() -> [Camera; 3] {
    [
        camera_at(
            DVec3::new(0.2, -0.15, -0.4),
            DMat3::from_rotation_y(2f64.to_radians()) * DMat3::from_rotation_x(-1f64.to_radians()),
        ),
        camera_at(
            DVec3::new(-0.25, 0.2, 0.6),
            DMat3::from_rotation_y(-3f64.to_radians()),
        ),
        camera_at(
            DVec3::new(0.45, 0.05, -1.2),
            DMat3::from_rotation_z(4f64.to_radians()),
        ),
    ]
}

fn render(env: &Environment, camera: &Camera) -> Frame {
    let mut r = EnvironmentRenderer::new();
    r.render(env, camera, W, H, &ViewSettings::default())
        .unwrap()
        .frame
        .clone()
}

/// Signed distance, in view pixels, from the exact silhouette of the disc placed by
/// `placement` to view point `p` (positive outside): `p`'s ray is cut with the disc's plane and
/// mapped into the cut-out image, the circle's point nearest to it there is projected back into
/// the view, and the two are compared.
fn silhouette_error(camera: &Camera, placement: &Placement, p: DVec2) -> f64 {
    let cut = Camera::new(
        Intrinsics::new(F, DVec2::splat(SIZE as f64 / 2.0)),
        Pose::IDENTITY,
    );
    let placed = placement.place_camera(&cut);
    let depth = DISC * placement.scale;
    let o = camera.center();
    let d = camera.back_project(p, 1.0) - o;
    // The placed cut-out camera's depth is affine along the ray.
    let (a, b) = (
        placed.depth_of(o),
        placed.depth_of(o + d) - placed.depth_of(o),
    );
    let hit = o + d * ((depth - a) / b);
    let u = placed.project(hit).unwrap();
    let centre = DVec2::splat(SIZE as f64 / 2.0);
    let r = (u - centre).length();
    let nearest = centre + (u - centre) * (R / r);
    let q = camera.project(placed.back_project(nearest, depth)).unwrap();
    (p - q).length() * (r - R).signum()
}

/// The half-coverage crossings of the disc's silhouette in `frame` along rows and columns that
/// meet it within 45 degrees of its normal, as the error of each ([`silhouette_error`]).
fn crossing_errors(frame: &Frame, camera: &Camera, placement: &Placement) -> Vec<f64> {
    let cov = |x: u32, y: u32| frame.color[frame.index(x, y)][1] as f64 / 255.0;
    let mut errors = Vec::new();
    // Rows (dir 0) and columns (dir 1).
    for dir in 0..2 {
        let (lines, along) = if dir == 0 { (H, W) } else { (W, H) };
        for l in 0..lines {
            for k in 0..along - 1 {
                let (a, b) = if dir == 0 {
                    (cov(k, l), cov(k + 1, l))
                } else {
                    (cov(l, k), cov(l, k + 1))
                };
                if (a - 0.5) * (b - 0.5) > 0.0 || a == b {
                    continue;
                }
                let t = k as f64 + 0.5 + (0.5 - a) / (b - a);
                let p = if dir == 0 {
                    DVec2::new(t, l as f64 + 0.5)
                } else {
                    DVec2::new(l as f64 + 0.5, t)
                };
                // The coverage's gradient (from the neighbours across the line) against the
                // scan: a crossing within 45 degrees of tangent is ill-conditioned along it.
                let (x, y) = (p.x.floor() as u32, p.y.floor() as u32);
                if x == 0 || y == 0 || x + 1 >= W || y + 1 >= H {
                    continue;
                }
                let gx = cov(x + 1, y) - cov(x - 1, y);
                let gy = cov(x, y + 1) - cov(x, y - 1);
                let (g_along, g_across) = if dir == 0 { (gx, gy) } else { (gy, gx) };
                if g_along.abs() < g_across.abs() {
                    continue;
                }
                errors.push(silhouette_error(camera, placement, p));
            }
        }
    }
    errors
}

fn mean_abs(e: &[f64]) -> f64 {
    e.iter().map(|e| e.abs()).sum::<f64>() / e.len() as f64
}

fn max_abs(e: &[f64]) -> f64 {
    e.iter().fold(0.0f64, |m, e| m.max(e.abs()))
}

#[test]
fn a_soft_disc_lands_within_half_a_pixel() {
    for placement in [facing(), slanted()] {
        let (soft, _) = environment_placed(Some(disc(true, MatteMode::Soft)), placement);
        let (hard, _) = environment_placed(Some(disc(true, MatteMode::Hard)), placement);
        for camera in novel_cameras() {
            let s = crossing_errors(&render(&soft, &camera), &camera, &placement);
            let h = crossing_errors(&render(&hard, &camera), &camera, &placement);
            let (sm, sx, hm, hx) = (mean_abs(&s), max_abs(&s), mean_abs(&h), max_abs(&h));
            println!(
                "{} crossings: soft mean {sm:.3} max {sx:.3} px, hard mean {hm:.3} max {hx:.3} px",
                s.len()
            );
            // Every row and column that meets the silhouette steeply crosses it twice.
            assert!(s.len() >= 60, "{} crossings", s.len());
            assert!(sm < 0.15 && sx < 0.5, "soft: mean {sm}, max {sx}");
            // The hard threshold is the paper's behaviour: aliased, and farther off on average.
            assert!(sm < 0.5 * hm, "soft mean {sm} against hard {hm}");
        }
    }
}

#[test]
fn the_edge_blends_over_what_the_view_sees_behind_it() {
    let (soft, _) = environment(Some(disc(true, MatteMode::Soft)));
    let (bare, _) = environment(None);
    for camera in novel_cameras() {
        let f = render(&soft, &camera);
        let b = render(&bare, &camera);
        let (mut worst, mut sum) = (0.0f64, 0.0f64);
        let (mut edge, mut far) = (0, 0);
        for i in 0..f.len() {
            let alpha = f.color[i][1] as f64 / 255.0;
            if !(alpha > 0.05 && alpha < 0.95) {
                continue;
            }
            edge += 1;
            // The disc has no red: what red the pixel has is the background behind, by
            // (1 - coverage).
            let want = (1.0 - alpha) * b.color[i][0] as f64;
            let e = (f.color[i][0] as f64 - want).abs();
            worst = worst.max(e);
            sum += e;
            far += (e > 6.0) as usize;
        }
        let mean = sum / edge as f64;
        println!(
            "{edge} edge pixels, red difference mean {mean:.2}, worst {worst:.1}, {far} over 6"
        );
        assert!(edge >= 100, "{edge} edge pixels");
        // The rounding of the 8-bit blends and of the coverage read back from green, and where
        // the view disoccludes background the disc hid from a reference, the interlayer fill
        // against the bare view's transfer. The background the reference saw behind the edge
        // (a halo) would be the stripes a few pixels of parallax away: tens of levels off.
        assert!(
            mean <= 1.5 && far * 20 <= edge,
            "red difference mean {mean}, {far} of {edge} over 6"
        );
    }
}

#[test]
fn a_hard_matte_renders_bit_for_bit_as_the_threshold() {
    let (soft, id) = environment(Some(disc(false, MatteMode::Soft)));
    let (hard, _) = environment(Some(disc(false, MatteMode::Hard)));
    assert!(
        soft.matte(id.unwrap()).is_none(),
        "a 0/255 matte has no edge"
    );
    for camera in novel_cameras() {
        let (s, h) = (render(&soft, &camera), render(&hard, &camera));
        assert_eq!(s.color, h.color);
        assert_eq!(s.depth, h.depth);
        assert_eq!(s.layer, h.layer);
    }
    for k in 0..2 {
        assert_eq!(soft.composite().views[k], hard.composite().views[k]);
    }
}

#[test]
fn a_soft_matte_keeps_its_interior_and_lists_its_edge() {
    let cut = disc(true, MatteMode::Soft);
    let (view, edge) = cut.reference_view_and_edge(1, None, None).unwrap();
    let partial = cut.pixels.iter().filter(|p| p[3] > 0 && p[3] < 255).count();
    assert!(partial > 0);
    // Every partly covered pixel is in the edge, none in the drawn interior; every covered
    // pixel is in one of the two.
    for (i, p) in cut.pixels.iter().enumerate() {
        let listed = edge.iter().any(|e| e.index as usize == i);
        let drawn = view.frame.is_covered(i);
        assert!(!(listed && drawn), "pixel {i} both drawn and listed");
        assert_eq!(p[3] > 0, listed || drawn, "pixel {i}");
        if p[3] < 255 && p[3] > 0 {
            assert!(listed, "partly covered pixel {i} not listed");
        }
    }
    assert!(edge.iter().all(|e| e.depth == DISC as f32));
    // The hard threshold draws every pixel from the threshold on and lists none.
    let mut hard = cut.clone();
    hard.matte = MatteMode::Hard;
    let (view, edge) = hard.reference_view_and_edge(1, None, None).unwrap();
    assert!(edge.is_empty());
    let drawn = cut.pixels.iter().filter(|p| p[3] >= 128).count();
    assert_eq!(view.frame.covered_count(), drawn);
}

#[test]
fn empty_and_translucent_mattes() {
    // All zero: an error, as before.
    assert!(CutOut::new(8, 8, vec![[9, 9, 9, 0]; 64], 2.0, 100.0).is_err());
    // Translucent everywhere: no opaque interior, so the hard threshold draws it.
    let c = CutOut::new(8, 8, vec![[9, 9, 9, 200]; 64], 2.0, 100.0).unwrap();
    let (view, edge) = c.reference_view_and_edge(1, None, None).unwrap();
    assert!(edge.is_empty());
    assert_eq!(view.frame.covered_count(), 64);
}

#[test]
fn edge_pixels_outside_the_profile_mask_take_the_depth_beside_them() {
    // A bump: the profile's mask is alpha >= 128, so the edge pixels below it have no profile
    // depth of their own and take their neighbours'.
    let mut cut = disc(true, MatteMode::Soft);
    cut.profile = bevy_layered_ibr::layer::cutout::DepthProfile::Bump;
    cut.depth_scale = 1.0;
    let (view, edge) = cut.reference_view_and_edge(1, None, None).unwrap();
    let (w, n) = (SIZE as usize, (SIZE * SIZE) as usize);
    let top = (0..n)
        .filter(|&i| view.frame.is_covered(i))
        .map(|i| view.frame.depth[i])
        .fold(f32::INFINITY, f32::min);
    assert!(
        (top - (DISC - 1.0) as f32).abs() < 0.05,
        "bump top at {top}"
    );
    let below: Vec<_> = edge
        .iter()
        .filter(|e| cut.pixels[e.index as usize][3] < 128)
        .collect();
    assert!(!below.is_empty());
    let depth_at = |i: usize| edge.iter().find(|e| e.index as usize == i).map(|e| e.depth);
    for e in below {
        let i = e.index as usize;
        let (x, y) = (i % w, i / w);
        // The mean of the neighbours that had a depth when it was reached: between the
        // nearest and the farthest of its neighbours' depths.
        let around: Vec<f32> = (y.saturating_sub(1)..(y + 2).min(w))
            .flat_map(|yy| (x.saturating_sub(1)..(x + 2).min(w)).map(move |xx| yy * w + xx))
            .filter(|&j| j != i)
            .filter_map(|j| {
                if view.frame.is_covered(j) {
                    Some(view.frame.depth[j])
                } else {
                    depth_at(j)
                }
            })
            .collect();
        let lo = around.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = around.iter().copied().fold(0.0f32, f32::max);
        assert!(
            e.depth >= lo - 1e-5 && e.depth <= hi + 1e-5 && e.depth <= DISC as f32,
            "pixel ({x}, {y}) at depth {} outside its neighbours' {lo}..{hi}",
            e.depth
        );
    }
}
