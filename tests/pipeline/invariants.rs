//! Invariants of the renderer under random cameras and random layer stacks, whatever the
//! geometry (proptest, bounded case counts): no panic; a render either fails with an error or
//! gives a frame of exactly the view's size whose every pixel is covered or counted as left
//! empty (the stats add up to the frame); no NaN or non-positive depth on a covered pixel; only
//! ids of layers that exist; the same frame (bit for bit) or the same error on one thread as on
//! the task pool.
//!
//! The layer stacks are built from small generated images: a background of two reference views
//! with random colours and depths (some pixels without a sample), and up to three cut-outs with
//! random masks, depths, focal lengths and placements. Most cameras are near the references;
//! the others (`wild`) include degenerate ones: behind the scene, rotated by hundreds of degrees,
//! with focal lengths from 1e-3 to 1e5 times the references' and principal points outside the
//! image.
//!
//! `INVARIANT_CASES=2000 cargo test --release --test pipeline invariants::` for a longer run (64 cases a
//! test by default).

use std::sync::Arc;

use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose};
use bevy_layered_ibr::composite::{Environment, LayerSource};
use bevy_layered_ibr::frame::{Frame, NO_LAYER, ReferenceView};
use bevy_layered_ibr::layer::cutout::CutOut;
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::transfer::{Resample, TransferOrder};
use bevy_layered_ibr::view::{EnvironmentRenderer, InterlayerFill, RenderMethod, ViewSettings};
use glam::{DMat3, DQuat, DVec2, DVec3, EulerRot};
use proptest::prelude::*;

use crate::support::PoolTurn;

/// A small xorshift generator: the images come from one seed, so that a failing case is its
/// seed and a few numbers.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Uniform in `lo..hi`.
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn byte(&mut self) -> u8 {
        (self.next() >> 56) as u8
    }
}

/// A reference view of `w`x`h` seen by `camera`: random colours, depths between `near` and
/// `far` (a tilted plane plus noise), about one pixel in ten without a sample.
fn reference(rng: &mut Rng, camera: Camera, w: u32, h: u32, near: f64, far: f64) -> ReferenceView {
    let mut frame = Frame::new(w, h).unwrap();
    let (tilt_x, tilt_y) = (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
    for j in 0..h {
        for i in 0..w {
            let k = (j * w + i) as usize;
            if rng.range(0.0, 1.0) < 0.1 {
                continue;
            }
            let t = 0.5
                + 0.25 * (tilt_x * (i as f64 / w as f64 - 0.5) + tilt_y * (j as f64 / h as f64));
            let d = near + (far - near) * (t + rng.range(-0.05, 0.05)).clamp(0.0, 1.0);
            frame.color[k] = [rng.byte(), rng.byte(), rng.byte(), 255];
            frame.depth[k] = d as f32;
            frame.layer[k] = 0;
        }
    }
    ReferenceView::new(camera, frame).unwrap()
}

/// A `w`x`h` cut-out: an ellipse of opaque random colours, a few transparent pixels inside
/// (`None` when no pixel is left in it: the library refuses an empty mask).
fn cutout(rng: &mut Rng, w: u32, h: u32, depth: f64, focal: f64) -> Option<CutOut> {
    let (rx, ry) = (w as f64 / 2.0, h as f64 / 2.0);
    let pixels = (0..w * h)
        .map(|k| {
            let (x, y) = ((k % w) as f64 + 0.5 - rx, (k / w) as f64 + 0.5 - ry);
            let inside = (x / rx).powi(2) + (y / ry).powi(2) <= 1.0 && rng.range(0.0, 1.0) > 0.05;
            let alpha = if inside { 255 } else { 0 };
            [rng.byte(), rng.byte(), rng.byte(), alpha]
        })
        .collect();
    CutOut::new(w, h, pixels, depth, focal).ok()
}

/// A cut-out of a case: size, depth, scale, rotation (degrees), translation.
type Card = ((u32, u32), f64, f64, [f64; 3], [f64; 3]);

/// What a case is made of.
#[derive(Clone, Debug)]
struct Case {
    seed: u64,
    /// Background size.
    background: (u32, u32),
    cutouts: Vec<Card>,
    /// The background's focal length (pixels).
    focal: f64,
    /// Virtual camera: log10 of its focal length over the background's, principal point (in
    /// view sizes), rotation (degrees), centre; all of them scaled down to a camera near the
    /// references unless `wild`.
    camera: (f64, [f64; 2], [f64; 3], [f64; 3]),
    /// Whether the camera may be anywhere (behind the scene, turned, any focal length).
    wild: bool,
    /// View size.
    view: (u32, u32),
    method: usize,
    interlayer: usize,
    /// Transfer order (even: occlusion-compatible, odd: z-buffer), resampling (< 2: bilinear).
    order: usize,
    completion: bool,
}

fn case() -> impl Strategy<Value = Case> {
    let size = (2u32..24, 2u32..18);
    let cut = (
        (1u32..12, 1u32..12),
        0.5f64..15.0,
        0.2f64..3.0,
        prop::array::uniform3(-60.0f64..60.0),
        prop::array::uniform3(-1.5f64..1.5),
    );
    let camera = (
        -3.0f64..5.0,
        prop::array::uniform2(-1.0f64..2.0),
        // Huge rotations are the same as small ones: they must give the same kind of result.
        prop::array::uniform3(-900.0f64..900.0),
        // Up to 20 units away: behind the scene too (its depths are 1..12).
        prop::array::uniform3(-20.0f64..20.0),
    );
    (
        (any::<u64>(), 5.0f64..60.0, prop::bool::weighted(0.3)),
        size,
        prop::collection::vec(cut, 0..4),
        camera,
        (1u32..40, 1u32..30),
        0..2usize,
        0..4usize,
        0..4usize,
        any::<bool>(),
    )
        .prop_map(
            |(
                (seed, focal, wild),
                background,
                cutouts,
                camera,
                view,
                method,
                interlayer,
                order,
                completion,
            )| {
                Case {
                    seed,
                    focal,
                    wild,
                    background,
                    cutouts,
                    camera,
                    view,
                    method,
                    interlayer,
                    order,
                    completion,
                }
            },
        )
}

/// The environment of a case (built once; layers that fail to draw are left out by it).
fn environment(c: &Case) -> Environment {
    let mut rng = Rng(c.seed | 1);
    let (w, h) = c.background;
    let focal = c.focal;
    let k = Intrinsics::new(focal, DVec2::new(w as f64 / 2.0, h as f64 / 2.0));
    let baseline = rng.range(0.02, 0.5);
    let cam1 = Camera::new(k, Pose::IDENTITY);
    let cam2 = Camera::new(
        k,
        Pose::new(DMat3::IDENTITY, DVec3::new(-baseline, 0.0, 0.0)),
    );
    let views = vec![
        reference(&mut rng, cam1, w, h, 1.0, 12.0),
        reference(&mut rng, cam2, w, h, 1.0, 12.0),
    ];
    let mut env = Environment::new("background", LayerSource::views(views)).unwrap();
    for (i, &((cw, ch), depth, scale, rot, t)) in c.cutouts.iter().enumerate() {
        let Some(card) = cutout(&mut rng, cw, ch, depth, focal) else {
            continue;
        };
        let r = rot.map(f64::to_radians);
        let placement = Placement::new(
            DQuat::from_euler(EulerRot::ZYX, r[2], r[1], r[0]),
            DVec3::from_array(t),
            scale,
        );
        // A card the environment refuses (behind the references, degenerate) is an error,
        // not a panic; the others are kept.
        let _ = env.add_layer(
            format!("card {i}"),
            LayerSource::CutOut(Arc::new(card)),
            placement,
        );
    }
    let _ = env.update();
    env
}

fn camera(c: &Case) -> Camera {
    let (log_f, mut p, mut rot, mut centre) = c.camera;
    let mut log_f = log_f;
    if !c.wild {
        // Near the reference cameras: within a factor 1.6 of their focal length (for the
        // view's size), 15 degrees and a quarter unit.
        log_f /= 15.0;
        p = p.map(|v| 0.5 + (v - 0.5) / 8.0);
        rot = rot.map(|v| v / 60.0);
        centre = centre.map(|v| v / 80.0);
    }
    let (w, h) = (c.view.0 as f64, c.view.1 as f64);
    let scale = w / c.background.0 as f64;
    let k = Intrinsics::new(
        c.focal * scale * 10f64.powf(log_f),
        DVec2::new(p[0] * w, p[1] * h),
    );
    let r = rot.map(f64::to_radians);
    let rotation = DMat3::from_euler(EulerRot::ZYX, r[2], r[1], r[0]);
    // World to camera: x_cam = R (X - C).
    let centre = DVec3::from_array(centre);
    Camera::new(k, Pose::new(rotation, -(rotation * centre)))
}

fn settings(c: &Case) -> ViewSettings {
    let mut s = ViewSettings {
        method: [RenderMethod::Cached, RenderMethod::Direct][c.method],
        interlayer: [
            InterlayerFill::Off,
            InterlayerFill::Forward,
            InterlayerFill::Inverse,
            InterlayerFill::InverseLayers,
        ][c.interlayer],
        ..ViewSettings::default()
    };
    s.render.order = [TransferOrder::OcclusionCompatible, TransferOrder::ZBuffer][c.order % 2];
    s.render.resample = [Resample::Bilinear, Resample::Nearest][c.order / 2];
    s.render.completion = c.completion;
    s
}

/// The render of a case, on one thread (`serial`) or on the task pool: the frame and the
/// counts the invariants need, or the error's text.
type Outcome = Result<(Frame, usize, usize, usize), String>;

fn render(env: &Environment, c: &Case, turn: &PoolTurn, serial: bool) -> Outcome {
    turn.set_serial(serial);
    let mut r = EnvironmentRenderer::new();
    let out = r.render(env, &camera(c), c.view.0, c.view.1, &settings(c));
    turn.set_serial(false);
    let frame = out.map_err(|e| e.to_string())?.frame.clone();
    let s = r.stats();
    Ok((
        frame,
        s.render.covered,
        s.render.holes.total(),
        s.render.empty,
    ))
}

/// Whether two frames are equal bit for bit (depths compared as bits: NaN must not hide).
fn same_frame(a: &Frame, b: &Frame) -> bool {
    a.color == b.color
        && a.layer == b.layer
        && a.depth
            .iter()
            .map(|d| d.to_bits())
            .eq(b.depth.iter().map(|d| d.to_bits()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("INVARIANT_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64)
    ))]

    #[test]
    fn every_pixel_is_covered_or_counted_and_one_thread_renders_what_the_pool_does(c in case()) {
        let turn = PoolTurn::take();
        let env = environment(&c);
        let ids = env.layer_ids();
        let pool = render(&env, &c, &turn, false);
        let serial = render(&env, &c, &turn, true);
        let (w, h) = c.view;
        let n = w as usize * h as usize;
        match (&pool, &serial) {
            (Ok((frame, covered, holes, empty)), Ok((serial_frame, ..))) => {
                // No write outside the frame: every buffer is the view's size.
                prop_assert_eq!((frame.width(), frame.height()), (w, h));
                prop_assert_eq!((frame.color.len(), frame.depth.len(), frame.layer.len()), (n, n, n));
                // Every pixel is covered at the end or counted as left empty.
                prop_assert_eq!(frame.covered_count() + empty, n);
                if c.method == 0 {
                    // The cached method's transfer: covered or a classified hole.
                    prop_assert_eq!(covered + holes, n);
                }
                for (i, (&d, &l)) in frame.depth.iter().zip(&frame.layer).enumerate() {
                    if l != NO_LAYER {
                        prop_assert!(d.is_finite() && d > 0.0, "pixel {}: depth {}", i, d);
                        prop_assert!(ids.contains(&l), "pixel {}: layer {} is not in {:?}", i, l, ids);
                    }
                }
                prop_assert!(same_frame(frame, serial_frame), "one thread and the pool differ");
            }
            (Err(a), Err(b)) => prop_assert_eq!(a, b),
            _ => prop_assert!(false, "pool {:?} but one thread {:?}", pool.as_ref().err(), serial.as_ref().err()),
        }
    }
}
