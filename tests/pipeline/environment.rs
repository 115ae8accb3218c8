//! The multi-layer environment against an exact ray-caster.
//!
//! The scenes are textured planes at known depths: a background plane (layer 0, seen by one or
//! two reference cameras) and planar cut-out layers placed in front of it. Each layer's texture
//! lives in one colour channel only (background red, first cut-out green, second blue), so a
//! pixel that blends two layers shows two channels and is caught. The ray-caster of
//! `bevy_layered_ibr::exact` computes the true view from any camera; it shares nothing with the
//! code under test but the camera model.

use std::sync::Arc;

use bevy_layered_ibr::composite::{Environment, LayerSource};
use bevy_layered_ibr::exact::{self, ChannelTexture, ExactScene, Plane, Step};
use bevy_layered_ibr::holes::HoleKind;
use bevy_layered_ibr::layer::cutout::{CutOut, DepthProfile};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::view::{EnvironmentRenderer, InterlayerFill, RenderMethod, ViewSettings};
use bevy_layered_ibr::vision::*;
use glam::{DMat3, DQuat, DVec2, DVec3};

use crate::support::PoolTurn;

// ---------------------------------------------------------------------------------------------
// The scene: the exact ray-caster's, every layer textured in one channel of its own.

type Scene = ExactScene<ChannelTexture>;
type Card = exact::Card<ChannelTexture>;

/// What a cut-out has outside its mask: white, which no one-channel texture shows, so that a
/// masked pixel that reaches a view is caught.
const LOUD: [u8; 4] = [255, 255, 255, 0];

// ---------------------------------------------------------------------------------------------
// The standard scene.

const W: u32 = 160;
const H: u32 = 120;
const F: f64 = 150.0;

fn intrinsics() -> Intrinsics {
    Intrinsics::new(F, DVec2::new(W as f64 / 2.0, H as f64 / 2.0))
}

fn camera_at(center: DVec3, rotation: DMat3) -> Camera {
    Camera::new(intrinsics(), Pose::from_center(rotation, center))
}

/// Reference cameras: the origin and half a unit to the right.
fn reference_cameras() -> [Camera; 2] {
    [
        camera_at(DVec3::ZERO, DMat3::IDENTITY),
        camera_at(DVec3::new(0.5, 0.0, 0.0), DMat3::IDENTITY),
    ]
}

fn red() -> ChannelTexture {
    ChannelTexture {
        channel: 0,
        period: 1.1,
    }
}
fn green() -> ChannelTexture {
    ChannelTexture {
        channel: 1,
        period: 13.0,
    }
}
fn blue() -> ChannelTexture {
    ChannelTexture {
        channel: 2,
        period: 11.0,
    }
}

/// A slanted background at depth ~10, a round green card at depth 5 and a square blue card
/// turned 20 degrees at depth ~8 that the green one partly hides in the first reference.
fn standard_scene() -> Scene {
    Scene {
        background: Plane {
            z0: 10.0,
            slope: 0.05,
            texture: red(),
            step: None,
        },
        cards: vec![
            Card {
                width: 48,
                height: 40,
                round: true,
                depth: 5.0,
                focal: F,
                texture: green(),
                placement: Placement::new(DQuat::IDENTITY, DVec3::new(-0.3, 0.1, 0.0), 1.0),
            },
            Card {
                width: 40,
                height: 40,
                round: false,
                depth: 8.0,
                focal: F,
                texture: blue(),
                // Turned about its own centre (0, 0, 8), which goes to (0.64, -0.64, 8): pixel
                // (92, 48) of the first reference.
                placement: about_centre(
                    DQuat::from_rotation_y(20f64.to_radians()),
                    8.0,
                    DVec3::new(0.64, -0.64, 8.0),
                ),
            },
        ],
    }
}

/// The placement that turns a card at `depth` by `rotation` about its centre and puts that centre
/// at `centre`.
fn about_centre(rotation: DQuat, depth: f64, centre: DVec3) -> Placement {
    let c = DVec3::new(0.0, 0.0, depth);
    Placement::new(rotation, centre - rotation * c, 1.0)
}

/// The background layer's reference views, ray-cast from `cameras`.
fn background_source(scene: &Scene, cameras: &[Camera]) -> LayerSource {
    let views = cameras
        .iter()
        .map(|c| ReferenceView::new(*c, scene.cast(c, W, H, |id| id == 0).unwrap()).unwrap())
        .collect();
    LayerSource::views(views)
}

fn build(scene: &Scene, cameras: &[Camera]) -> Environment {
    let mut env = Environment::new("background", background_source(scene, cameras)).unwrap();
    for (k, card) in scene.cards.iter().enumerate() {
        let id = env
            .add_layer(
                format!("card {k}"),
                LayerSource::CutOut(Arc::new(card.cutout_with_outside(LOUD).unwrap())),
                card.placement,
            )
            .unwrap();
        assert_eq!(id as usize, k + 1);
    }
    let report = env.update();
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    env
}

/// The novel camera: up (image y is down), a little right and forward, turned a little. It sees
/// the background above the cards that both references (side by side) see hidden.
fn novel_camera() -> Camera {
    camera_at(
        DVec3::new(0.1, -0.55, -0.25),
        DMat3::from_rotation_y(1.5f64.to_radians()) * DMat3::from_rotation_x(-1.0f64.to_radians()),
    )
}

/// Pixels whose 3x3 neighbourhood shows one layer in `truth` (away from silhouettes, where a
/// pixel's coverage is decided to within a pixel).
fn interior(truth: &Frame) -> Vec<bool> {
    let (w, h) = (truth.width() as i64, truth.height() as i64);
    (0..truth.len())
        .map(|i| {
            let (x, y) = (i as i64 % w, i as i64 / w);
            let l = truth.layer[i];
            l != NO_LAYER
                && (-1..=1).all(|dy| {
                    (-1..=1).all(|dx| {
                        let (qx, qy) = (x + dx, y + dy);
                        qx < 0
                            || qy < 0
                            || qx >= w
                            || qy >= h
                            || truth.layer[(qy * w + qx) as usize] == l
                    })
                })
        })
        .collect()
}

/// Whether the point `truth` shows at pixel `i` of `camera` is inside some reference view.
fn seen_by_references(truth: &Frame, camera: &Camera, i: usize, refs: &[Camera]) -> bool {
    let w = truth.width() as usize;
    let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
    let p = camera.back_project(px, truth.depth[i] as f64);
    refs.iter().any(|c| {
        c.project(p).is_some_and(|q| {
            q.x >= 1.0 && q.y >= 1.0 && q.x < W as f64 - 1.0 && q.y < H as f64 - 1.0
        })
    })
}

fn settings(method: RenderMethod, interlayer: InterlayerFill) -> ViewSettings {
    ViewSettings {
        method,
        interlayer,
        ..ViewSettings::default()
    }
}

fn and(a: &[bool], b: &[bool]) -> Vec<bool> {
    a.iter().zip(b).map(|(x, y)| *x && *y).collect()
}

fn count(m: &[bool]) -> usize {
    m.iter().filter(|&&b| b).count()
}

/// The colour of a frame with uncovered pixels black.
fn colors(f: &Frame) -> Vec<[u8; 4]> {
    (0..f.len())
        .map(|i| {
            if f.is_covered(i) {
                f.color[i]
            } else {
                [0, 0, 0, 255]
            }
        })
        .collect()
}

/// With `IBR_TEST_DUMP=dir`, writes a picture for a person to look at.
fn dump(name: &str, w: u32, h: u32, rgba: &[u8]) {
    if let Some(dir) = std::env::var_os("IBR_TEST_DUMP") {
        let path = std::path::Path::new(&dir).join(format!("{name}.png"));
        bevy_layered_ibr::io::write_png_rgba_bytes(&path, w, h, rgba).unwrap();
    }
}

fn dump_frame(name: &str, f: &Frame) {
    dump(name, f.width(), f.height(), &f.to_rgba8([0, 0, 0, 255]));
}

// ---------------------------------------------------------------------------------------------
// Quality against the truth.

#[test]
fn the_filled_view_beats_the_unfilled_one_and_matches_the_ray_caster() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    let cam = novel_camera();
    let truth = scene.cast(&cam, W, H, |_| true).unwrap();
    let mut r = EnvironmentRenderer::new();
    r.render(
        &env,
        &cam,
        W,
        H,
        &settings(RenderMethod::Cached, InterlayerFill::Forward),
    )
    .unwrap();
    let stats = r.stats();
    assert!(
        stats.render.holes.interlayer > 100,
        "the camera path must open interlayer holes: {stats:?}"
    );
    let view = r.output();
    let unfilled: Vec<[u8; 4]> = view
        .unfilled_rgba8([0, 0, 0, 255])
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    let filled = colors(&view.frame);
    // Judge where the truth is a surface some reference saw, away from silhouettes.
    let seen: Vec<bool> = (0..truth.len())
        .map(|i| truth.is_covered(i) && seen_by_references(&truth, &cam, i, &refs))
        .collect();
    let mask = and(&seen, &interior(&truth));
    let p_unfilled = psnr(&unfilled, &truth.color, Some(&mask)).unwrap();
    let p_filled = psnr(&filled, &truth.color, Some(&mask)).unwrap();
    eprintln!("PSNR unfilled {p_unfilled:.2} dB, filled {p_filled:.2} dB, {stats:?}");
    assert!(p_filled > p_unfilled + 6.0, "{p_filled} vs {p_unfilled}");
    assert!(p_filled > 32.0, "filled PSNR {p_filled}");
    // Every judged pixel is covered after filling, and by the layer the truth shows.
    let wrong = (0..truth.len())
        .filter(|&i| mask[i] && view.frame.layer[i] != truth.layer[i])
        .count();
    assert!(
        wrong * 200 < count(&mask),
        "{wrong} of {} pixels show the wrong layer",
        count(&mask)
    );
}

#[test]
fn the_interlayer_fill_restores_the_disoccluded_texture_of_the_right_layer() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    let cam = novel_camera();
    let truth = scene.cast(&cam, W, H, |_| true).unwrap();
    let inner = interior(&truth);
    for method in [
        InterlayerFill::Forward,
        InterlayerFill::Inverse,
        InterlayerFill::InverseLayers,
    ] {
        let mut r = EnvironmentRenderer::new();
        let s = ViewSettings {
            extend_unseen: false,
            ..settings(RenderMethod::Cached, method)
        };
        let view = r.render(&env, &cam, W, H, &s).unwrap();
        let holes: Vec<bool> = (0..truth.len())
            .map(|i| view.holes.kind(i) == Some(HoleKind::Interlayer))
            .collect();
        let region = and(&holes, &inner);
        let n = count(&region);
        dump(
            &format!("disocclusion_holes_{method:?}"),
            W,
            H,
            &view.holes.to_rgba(&view.frame),
        );
        dump_frame(&format!("disocclusion_filled_{method:?}"), &view.frame);
        dump_frame("disocclusion_truth", &truth);
        // The disocclusions show the background and, above the green card, the blue one.
        let of = |l: LayerId| {
            (0..truth.len())
                .filter(|&i| region[i] && truth.layer[i] == l)
                .count()
        };
        assert!(
            of(0) > 150,
            "{method:?}: {} background pixels disoccluded",
            of(0)
        );
        assert!(
            of(2) > 20,
            "{method:?}: {} blue-card pixels disoccluded",
            of(2)
        );
        let right = (0..truth.len())
            .filter(|&i| region[i] && view.frame.layer[i] == truth.layer[i])
            .count();
        let p = psnr(&colors(&view.frame), &truth.color, Some(&region)).unwrap();
        // The same region with the interlayer fill off: black.
        let off = {
            let mut r = EnvironmentRenderer::new();
            let v = r
                .render(
                    &env,
                    &cam,
                    W,
                    H,
                    &ViewSettings {
                        extend_unseen: false,
                        ..settings(RenderMethod::Cached, InterlayerFill::Off)
                    },
                )
                .unwrap();
            psnr(&colors(&v.frame), &truth.color, Some(&region)).unwrap()
        };
        eprintln!(
            "{method:?}: {n} disoccluded pixels, {right} of the right layer, PSNR {p:.2} dB (off: {off:.2} dB)"
        );
        assert!(
            right * 100 >= n * 98,
            "{method:?}: {right} of {n} from the right layer"
        );
        assert!(p > 30.0, "{method:?}: PSNR on the disocclusions {p}");
        assert!(p > off + 15.0);
    }
}

#[test]
fn forward_and_inverse_mapping_agree_on_exact_data() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    for cam in [
        novel_camera(),
        camera_at(DVec3::new(-0.3, 0.3, 0.2), DMat3::from_rotation_z(0.02)),
    ] {
        let render = |fill| {
            let mut r = EnvironmentRenderer::new();
            let s = ViewSettings {
                extend_unseen: false,
                inverse_tolerance: 0.5,
                ..settings(RenderMethod::Cached, fill)
            };
            r.render(&env, &cam, W, H, &s).unwrap();
            (
                r.output().frame.clone(),
                r.stats(),
                r.output().holes.clone(),
            )
        };
        let (fwd, sf, holes) = render(InterlayerFill::Forward);
        let (inv, si, _) = render(InterlayerFill::Inverse);
        assert!(sf.interlayer.hole_pixels > 50);
        assert_eq!(sf.interlayer.hole_pixels, si.interlayer.hole_pixels);
        let mut both = 0;
        let mut differ = 0;
        let mut max_diff = 0i32;
        for i in 0..fwd.len() {
            if holes.kind(i) != Some(HoleKind::Interlayer) {
                assert_eq!(
                    fwd.color[i], inv.color[i],
                    "pixel {i} is no interlayer hole"
                );
                continue;
            }
            match (fwd.is_covered(i), inv.is_covered(i)) {
                (true, true) => {
                    both += 1;
                    assert_eq!(fwd.layer[i], inv.layer[i], "pixel {i}");
                    let d = (0..3)
                        .map(|c| (fwd.color[i][c] as i32 - inv.color[i][c] as i32).abs())
                        .max()
                        .unwrap();
                    max_diff = max_diff.max(d);
                }
                (false, false) => {}
                _ => differ += 1,
            }
        }
        eprintln!(
            "forward filled {}, inverse filled {}, both {both}, only one {differ}, max colour difference {max_diff}",
            sf.interlayer.filled, si.interlayer.filled
        );
        assert!(both > 50);
        assert!(
            differ * 100 <= both,
            "{differ} pixels filled by one method only"
        );
        assert!(max_diff <= 2, "colours differ by {max_diff}");
    }
}

#[test]
fn no_interlayer_pixel_is_a_blend_of_two_layers() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    let cam = novel_camera();
    // With every fill on, and with only the interlayer fill (whose samples are then exactly
    // the layers' drawn pixels: the extension averages within one layer).
    for (method, exact) in [
        (InterlayerFill::Forward, false),
        (InterlayerFill::Inverse, false),
        (InterlayerFill::Forward, true),
        (InterlayerFill::Inverse, true),
    ] {
        let mut r = EnvironmentRenderer::new();
        let s = ViewSettings {
            extend_unseen: !exact,
            ..settings(RenderMethod::Cached, method)
        };
        r.render(&env, &cam, W, H, &s).unwrap();
        let stats = r.stats();
        let view = r.output();
        // Every colour a layer's drawings hold.
        let palette: Vec<std::collections::HashSet<[u8; 4]>> = (0..3)
            .map(|l| {
                env.drawings(l)
                    .iter()
                    .flat_map(|d| {
                        (0..d.frame.len())
                            .filter(|&i| d.frame.is_covered(i))
                            .map(|i| d.frame.color[i])
                    })
                    .collect()
            })
            .collect();
        let mut checked = 0;
        for c in view.holes.components() {
            if c.kind != HoleKind::Interlayer {
                continue;
            }
            let border = view.holes.border_layers(c);
            assert!(border.len() >= 2);
            for &p in view.holes.component_pixels(c) {
                let i = p as usize;
                if !view.frame.is_covered(i) {
                    continue;
                }
                let l = view.frame.layer[i];
                let col = view.frame.color[i];
                assert!(
                    border.contains(&l),
                    "{method:?}: pixel {i} from layer {l}, border {border:?}"
                );
                // One channel only, the layer's own...
                for ch in 0..3 {
                    assert_eq!(
                        col[ch] == 0,
                        ch != l as usize,
                        "{method:?}: pixel {i} = {col:?}"
                    );
                }
                // ...and exactly a colour of that layer's drawings.
                if exact {
                    assert!(palette[l as usize].contains(&col), "{method:?}: pixel {i}");
                }
                checked += 1;
            }
        }
        eprintln!("{method:?} (exact {exact}): {checked} interlayer pixels checked, {stats:?}");
        assert!(checked > 100);
    }
}

// ---------------------------------------------------------------------------------------------
// Classification.

#[test]
fn holes_are_classified_by_the_layers_around_them() {
    // A single reference; the background has a raised rectangle (a step inside layer 0), and a
    // card floats in front. The camera moves up and turns left, so the view sees: the background
    // disoccluded below the step (bordered by layer 0 only: intralayer), the background
    // disoccluded above the card (bordered by the card and the background: interlayer), and,
    // on the left, what the reference never saw (exterior).
    let scene = Scene {
        background: Plane {
            z0: 10.0,
            slope: 0.0,
            texture: red(),
            step: Some(Step {
                min: DVec2::new(0.8, -1.8),
                max: DVec2::new(2.6, -0.8),
                z: 8.0,
            }),
        },
        cards: vec![Card {
            width: 40,
            height: 30,
            round: false,
            depth: 5.0,
            focal: F,
            texture: green(),
            placement: Placement::new(DQuat::IDENTITY, DVec3::new(-0.5, 0.6, 0.0), 1.0),
        }],
    };
    let refs = [reference_cameras()[0]];
    let env = build(&scene, &refs);
    let cam = camera_at(
        DVec3::new(0.0, -0.6, 0.0),
        DMat3::from_rotation_y(-6f64.to_radians()),
    );
    let truth = scene.cast(&cam, W, H, |_| true).unwrap();
    let mut r = EnvironmentRenderer::new();
    let view = r
        .render(
            &env,
            &cam,
            W,
            H,
            &settings(RenderMethod::Cached, InterlayerFill::Forward),
        )
        .unwrap();
    let comp = &env.composite().views[0];
    // What each pixel should be: a hole where the true surface is hidden or outside the
    // reference, of a kind given by where the truth lies.
    let (mut expect, mut agree) = ([0usize; 3], [0usize; 3]);
    let w = W as usize;
    let inner = interior(&truth);
    for (i, &interior_pixel) in inner.iter().enumerate() {
        let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let p = cam.back_project(px, truth.depth[i] as f64);
        let q = refs[0].project(p).unwrap();
        let kind = if q.x < -8.0 {
            // Far outside the reference.
            HoleKind::Exterior
        } else if q.x < 1.0 || q.y < 1.0 || q.x >= W as f64 - 1.0 || q.y >= H as f64 - 1.0 {
            continue;
        } else {
            let j = comp.frame.index(q.x as u32, q.y as u32);
            let visible = (comp.frame.depth[j] as f64 - refs[0].depth_of(p)).abs() < 0.05;
            if visible || !interior_pixel {
                continue;
            }
            // Hidden in the reference: behind the card or behind the step?
            let hidden_by = comp.frame.layer[j];
            if hidden_by == 1 {
                HoleKind::Interlayer
            } else {
                HoleKind::Intralayer
            }
        };
        let k = kind as usize;
        expect[k] += 1;
        if view.holes.kind(i) == Some(kind) {
            agree[k] += 1;
        }
    }
    eprintln!("expected (intra, inter, exterior) {expect:?}, classified so {agree:?}");
    for k in 0..3 {
        assert!(
            expect[k] > 40,
            "the scene must make holes of kind {k}: {expect:?}"
        );
        assert!(
            agree[k] * 10 >= expect[k] * 9,
            "kind {k}: {} of {} classified so",
            agree[k],
            expect[k]
        );
    }
    // And the components know their borders.
    for c in view.holes.components() {
        let border = view.holes.border_layers(c);
        match c.kind {
            HoleKind::Intralayer => assert_eq!(border.len(), 1),
            HoleKind::Interlayer => assert!(border.len() >= 2 && border.contains(&1)),
            HoleKind::Exterior => {}
        }
    }
}

/// The pixels of a view whose true surface point (from the ray-cast `truth`) no composite
/// reference exposes while some reference has it in its field of view hidden behind another
/// layer: the disocclusions between layers, as the exact scene knows them.
fn disoccluded_between_layers(env: &Environment, truth: &Frame, camera: &Camera) -> Vec<bool> {
    let w = truth.width() as usize;
    (0..truth.len())
        .map(|i| {
            if !truth.is_covered(i) {
                return false;
            }
            let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let p = camera.back_project(px, truth.depth[i] as f64);
            let mut hidden_by_other = false;
            for v in &env.composite().views {
                let Some(q) = v.camera.project(p) else {
                    continue;
                };
                let (rw, rh) = (v.frame.width() as f64, v.frame.height() as f64);
                if !(q.x >= 0.0 && q.y >= 0.0 && q.x < rw && q.y < rh) {
                    continue;
                }
                let j = v.frame.index(q.x as u32, q.y as u32);
                let z = v.camera.depth_of(p);
                if !v.frame.is_covered(j) || (v.frame.depth[j] as f64 - z).abs() < 0.02 * z {
                    return false;
                }
                hidden_by_other |= v.frame.layer[j] != truth.layer[i];
            }
            hidden_by_other
        })
        .collect()
}

/// `mask` grown by `r` pixels (chessboard).
fn dilate(mask: &[bool], w: usize, r: i64) -> Vec<bool> {
    let h = (mask.len() / w) as i64;
    (0..mask.len())
        .map(|i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            (-r..=r).any(|dy| {
                (-r..=r).any(|dx| {
                    let (qx, qy) = (x + dx, y + dy);
                    qx >= 0
                        && qy >= 0
                        && qx < w as i64
                        && qy < h
                        && mask[(qy * w as i64 + qx) as usize]
                })
            })
        })
        .collect()
}

#[test]
fn interlayer_holes_are_the_true_disocclusions_between_layers() {
    // The standard scene from the novel camera at the references' scale and magnified 1.7x (the
    // references' samples spread and leave cracks everywhere, which run into the disocclusions),
    // and a card magnified 1.25x by moving toward it, and 1.7x by zooming in too.
    let magnified = Scene {
        background: Plane {
            z0: 10.0,
            slope: 0.0,
            texture: red(),
            step: None,
        },
        cards: vec![Card {
            width: 50,
            height: 40,
            round: false,
            depth: 3.0,
            focal: F,
            texture: green(),
            placement: Placement::IDENTITY,
        }],
    };
    let zoom = |c: Camera, s: f64| {
        let k = Intrinsics::new(F * s, DVec2::new(W as f64 * s / 2.0, H as f64 * s / 2.0));
        (
            Camera::new(k, c.pose),
            (W as f64 * s) as u32,
            (H as f64 * s) as u32,
        )
    };
    let cases = [
        ("standard 1x", standard_scene(), zoom(novel_camera(), 1.0)),
        ("standard 1.7x", standard_scene(), zoom(novel_camera(), 1.7)),
        (
            "card 1.25x",
            magnified.clone(),
            zoom(camera_at(DVec3::new(0.1, -0.05, 0.6), DMat3::IDENTITY), 1.0),
        ),
        (
            "card 1.7x",
            magnified,
            zoom(
                camera_at(DVec3::new(0.1, -0.05, 0.6), DMat3::IDENTITY),
                1.36,
            ),
        ),
    ];
    let refs = reference_cameras();
    for (name, scene, (cam, w, h)) in cases {
        let env = build(&scene, &refs);
        let truth = scene.cast(&cam, w, h, |_| true).unwrap();
        let mut r = EnvironmentRenderer::new();
        let view = r
            .render(&env, &cam, w, h, &ViewSettings::default())
            .unwrap();
        let truly = disoccluded_between_layers(&env, &truth, &cam);
        // Where two layers meet in the truth, a seam of holes between them is a hole between
        // layers too (which of them a pixel there shows is decided to within a pixel).
        let silhouette: Vec<bool> = interior(&truth)
            .iter()
            .zip(&truth.layer)
            .map(|(&inside, &l)| !inside && l != NO_LAYER)
            .collect();
        let near = dilate(
            &truly
                .iter()
                .zip(&silhouette)
                .map(|(&a, &b)| a || b)
                .collect::<Vec<_>>(),
            w as usize,
            2,
        );
        let inter: Vec<bool> = (0..truth.len())
            .map(|i| view.holes.kind(i) == Some(HoleKind::Interlayer))
            .collect();
        let (t, c) = (count(&truly), count(&inter));
        let found = count(&and(&truly, &inter));
        let stray = (0..truth.len()).filter(|&i| inter[i] && !near[i]).count();
        let holes = view.stats.holes;
        eprintln!(
            "{name}: {t} pixels truly disoccluded between layers, {c} classified interlayer \
             ({found} of them truly, {stray} farther than 2 px from any and from the layers' \
             silhouettes), holes {holes:?}"
        );
        // Every disocclusion between layers is found...
        assert!(found * 100 >= t * 95, "{name}: {found} of {t} found");
        // ...and little else: the cracks are not (before the cracks were split off, 23895
        // pixels were interlayer in the standard scene at 1.7x, for 971, and 1058 on the card
        // at 1.25x, for none).
        assert!(
            c <= t * 2 + holes.total() / 20,
            "{name}: {c} interlayer for {t}"
        );
        assert!(
            stray * 100 <= holes.total(),
            "{name}: {stray} stray interlayer pixels"
        );
        dump(
            &format!("classes_{name}"),
            w,
            h,
            &view.holes.to_rgba(&view.frame),
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Cached composite against direct layer-by-layer.

#[test]
fn composite_then_transfer_equals_direct_where_no_resampling_differs() {
    // Every layer is seen by the reference camera itself, and the view moves sideways by a
    // whole number of pixels at every layer's depth (f = 100, depths 10, 5 and 4, a step of
    // 0.2: shifts of 2, 4 and 5 pixels). Then drawing into the composite is a copy, and both
    // methods take every visible pixel from the same source pixel.
    let k = Intrinsics::new(100.0, DVec2::new(W as f64 / 2.0, H as f64 / 2.0));
    let reference = Camera::new(k, Pose::IDENTITY);
    let scene = Scene {
        background: Plane {
            z0: 10.0,
            slope: 0.0,
            texture: red(),
            step: None,
        },
        cards: vec![
            Card {
                width: 36,
                height: 30,
                round: true,
                depth: 5.0,
                focal: 100.0,
                texture: green(),
                placement: Placement::new(DQuat::IDENTITY, DVec3::new(-0.4, 0.2, 0.0), 1.0),
            },
            Card {
                width: 30,
                height: 30,
                round: false,
                depth: 4.0,
                focal: 100.0,
                texture: blue(),
                placement: Placement::new(DQuat::IDENTITY, DVec3::new(0.2, -0.1, 0.0), 1.0),
            },
        ],
    };
    let view_of = |layer: LayerId| {
        let f = scene.cast(&reference, W, H, |id| id == layer).unwrap();
        LayerSource::views(vec![ReferenceView::new(reference, f).unwrap()])
    };
    let mut env = Environment::new("background", view_of(0)).unwrap();
    env.add_layer("green", view_of(1), Placement::IDENTITY)
        .unwrap();
    env.add_layer("blue", view_of(2), Placement::IDENTITY)
        .unwrap();
    assert!(env.update().failed.is_empty());
    // The drawings are exact copies of the layers' own views.
    for l in 1..3 {
        let d = &env.drawings(l)[0];
        let own = &env.placed_views(l)[0].frame;
        for y in 0..H {
            for x in 0..W {
                let i = own.index(x, y);
                assert_eq!(d.covers(x, y), own.is_covered(i));
                if let Some(s) = d.local_index(x, y).filter(|_| own.is_covered(i)) {
                    assert_eq!(d.frame.color[s], own.color[i]);
                }
            }
        }
    }
    for (center, fill) in [
        (DVec3::new(0.2, 0.0, 0.0), InterlayerFill::Forward),
        (DVec3::new(-0.2, 0.2, 0.0), InterlayerFill::Forward),
        (DVec3::new(-0.2, 0.2, 0.0), InterlayerFill::Inverse),
    ] {
        let cam = Camera::new(k, Pose::from_center(DMat3::IDENTITY, center));
        let mut cached = EnvironmentRenderer::new();
        let s = ViewSettings {
            inverse_tolerance: 0.5,
            ..settings(RenderMethod::Cached, fill)
        };
        cached.render(&env, &cam, W, H, &s).unwrap();
        let mut direct = EnvironmentRenderer::new();
        direct
            .render(&env, &cam, W, H, &settings(RenderMethod::Direct, fill))
            .unwrap();
        let (a, b) = (&cached.output().frame, &direct.output().frame);
        assert!(
            cached.stats().interlayer.filled > 50,
            "{:?}",
            cached.stats()
        );
        let differ = (0..a.len())
            .filter(|&i| a.layer[i] != b.layer[i] || (a.is_covered(i) && a.color[i] != b.color[i]))
            .count();
        let truth = scene.cast(&cam, W, H, |_| true).unwrap();
        // Judged where a layer gave the colour; completion's guesses (the band beyond the
        // reference) are the same in both methods but not exact.
        let mut judged: Vec<bool> = (0..truth.len()).map(|i| a.is_covered(i)).collect();
        for &p in cached.output().completed_pixels() {
            judged[p as usize] = false;
        }
        let p = psnr(
            &colors(a),
            &truth.color,
            Some(&and(&judged, &interior(&truth))),
        )
        .unwrap();
        eprintln!(
            "{center} {fill:?}: {differ} pixels differ between cached and direct; cached PSNR {p:.1} dB"
        );
        assert_eq!(differ, 0, "cached and direct differ at {differ} pixels");
        assert!(p > 45.0, "PSNR against the truth {p}");
    }
}

/// The frame of one transfer of every layer's placed views into the view, intralayer holes
/// filled (the direct method before it rendered the layers one by one): how far the per-layer
/// renders are from it.
fn one_transfer_of_all_layers(env: &Environment, cam: &Camera, w: u32, h: u32) -> Frame {
    use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
    let refs: Vec<&ReferenceView> = env
        .layer_ids()
        .into_iter()
        .flat_map(|id| env.placed_views(id).iter())
        .collect();
    let mut r = ViewRenderer::new();
    r.render(&refs, cam, w, h, &RenderSettings::default())
        .unwrap()
        .frame
        .clone()
}

#[test]
fn direct_layer_by_layer_matches_the_ray_caster() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    let cam = novel_camera();
    let truth = scene.cast(&cam, W, H, |_| true).unwrap();
    let seen: Vec<bool> = (0..truth.len())
        .map(|i| truth.is_covered(i) && seen_by_references(&truth, &cam, i, &refs))
        .collect();
    let mask = and(&seen, &interior(&truth));
    let judge = |f: &Frame| {
        let p = psnr(&colors(f), &truth.color, Some(&mask)).unwrap();
        let wrong = (0..truth.len())
            .filter(|&i| mask[i] && f.layer[i] != truth.layer[i])
            .count();
        (p, wrong)
    };
    let mut cached = EnvironmentRenderer::new();
    cached
        .render(
            &env,
            &cam,
            W,
            H,
            &settings(RenderMethod::Cached, InterlayerFill::Forward),
        )
        .unwrap();
    let mut direct = EnvironmentRenderer::new();
    direct
        .render(
            &env,
            &cam,
            W,
            H,
            &settings(RenderMethod::Direct, InterlayerFill::Forward),
        )
        .unwrap();
    let stats = direct.stats();
    let (pc, wc) = judge(&cached.output().frame);
    let (pd, wd) = judge(&direct.output().frame);
    let (po, wo) = judge(&one_transfer_of_all_layers(&env, &cam, W, H));
    eprintln!(
        "PSNR cached {pc:.2} dB ({wc} wrong), direct {pd:.2} dB ({wd} wrong), one transfer \
         {po:.2} dB ({wo} wrong) of {}; {stats:?}",
        count(&mask)
    );
    dump_frame("direct", &direct.output().frame);
    // Measured: cached 48.7 dB, direct 51.0 dB, one transfer of all layers 51.0 dB, no pixel of
    // the wrong layer. Every layer is complete in its own views, so the direct method needs no
    // interlayer fill and is at least as good; a merge that let a farther layer win shows the
    // background over the cards (thousands of pixels of the wrong layer, about 15 dB).
    assert!(pd > 45.0, "direct PSNR {pd}");
    assert!(pd > pc - 0.5, "direct {pd} dB against cached {pc} dB");
    assert!(pd > po - 0.5, "direct {pd} dB against one transfer {po} dB");
    assert!(wd * 500 < count(&mask), "{wd} pixels of the wrong layer");
    // Each layer was rendered on its own, into less than the view.
    assert_eq!((stats.layers, stats.failed_layers), (3, 0));
    assert!(stats.layer_pixels < 2 * (W * H) as usize, "{stats:?}");
    // The holes are the merged view's: what no layer covered.
    let view = direct.output();
    for i in 0..view.frame.len() {
        assert_eq!(
            view.holes.kind(i).is_some(),
            !view.frame.is_covered(i) || view.was_filled(i)
        );
    }
    assert_eq!(
        stats.render.holes.total(),
        view.holes.hole_pixels().len(),
        "{stats:?}"
    );
}

/// Three cards that overlap in every view, ids not in depth order: card 1 at depth 6, card 2
/// nearer than both at depth 4, card 3 behind both at depth 7, before a background at 10.
fn overlapping_scene() -> Scene {
    let card = |w, h, round, depth, texture, x, y| Card {
        width: w,
        height: h,
        round,
        depth,
        focal: F,
        texture,
        placement: Placement::new(DQuat::IDENTITY, DVec3::new(x, y, 0.0), 1.0),
    };
    Scene {
        background: Plane {
            z0: 10.0,
            slope: 0.0,
            texture: red(),
            step: None,
        },
        cards: vec![
            card(48, 40, false, 6.0, green(), -0.3, 0.0),
            card(40, 40, true, 4.0, blue(), 0.0, 0.05),
            card(
                56,
                44,
                false,
                7.0,
                ChannelTexture {
                    channel: 1,
                    period: 7.0,
                },
                0.35,
                -0.1,
            ),
        ],
    }
}

#[test]
fn direct_merge_keeps_the_nearer_layer_whatever_the_ids() {
    let scene = overlapping_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    let cam = novel_camera();
    let truth = scene.cast(&cam, W, H, |_| true).unwrap();
    // The pixels where two or more cards overlap in the true view.
    let alone: Vec<Frame> = (1..=3)
        .map(|l| scene.cast(&cam, W, H, |id| id == l).unwrap())
        .collect();
    let overlap: Vec<bool> = (0..truth.len())
        .map(|i| alone.iter().filter(|f| f.is_covered(i)).count() >= 2)
        .collect();
    let judged = and(&overlap, &interior(&truth));
    let winners: std::collections::BTreeSet<LayerId> = (0..truth.len())
        .filter(|&i| judged[i])
        .map(|i| truth.layer[i])
        .collect();
    // Card 2 wins over both others, card 1 over card 3: a merge by id order fails one of them.
    assert_eq!(winners, [1, 2].into());
    let mut r = EnvironmentRenderer::new();
    let s = settings(RenderMethod::Direct, InterlayerFill::Forward);
    let f = &r.render(&env, &cam, W, H, &s).unwrap().frame;
    let wrong = (0..truth.len())
        .filter(|&i| judged[i] && f.layer[i] != truth.layer[i])
        .count();
    // No pixel mixes two cards: a pixel of card 2 is blue only, one of card 1 green only.
    let mixed = (0..truth.len())
        .filter(|&i| {
            let c = f.color[i];
            judged[i]
                && match f.layer[i] {
                    2 => c[0] != 0 || c[1] != 0,
                    1 | 3 => c[0] != 0 || c[2] != 0,
                    _ => false,
                }
        })
        .count();
    let p = psnr(&colors(f), &truth.color, Some(&judged)).unwrap();
    eprintln!(
        "overlaps: {} pixels, {wrong} of the wrong layer, {mixed} mixed, PSNR {p:.1} dB",
        count(&judged)
    );
    dump_frame("direct_overlaps", f);
    assert!(count(&judged) > 800, "{}", count(&judged));
    assert_eq!(wrong, 0);
    assert_eq!(mixed, 0);
    assert!(p > 40.0, "PSNR {p}");
}

#[test]
fn direct_shows_what_is_behind_the_hole_of_a_ring() {
    // A square card with a round hole of radius 12 in its middle. Rendered alone, the hole is
    // bordered by the card only, an intralayer hole its fill would close; merged, that would
    // hide the background seen through it.
    let scene = standard_scene();
    let refs = reference_cameras();
    let mut env = Environment::new("background", background_source(&scene, &refs)).unwrap();
    let card = Card {
        width: 60,
        height: 60,
        round: false,
        ..scene.cards[0]
    };
    let in_hole = |u: f64, v: f64, r: f64| (u - 30.0).powi(2) + (v - 30.0).powi(2) < r * r;
    let mut cutout = card.cutout_with_outside(LOUD).unwrap();
    for j in 0..60 {
        for i in 0..60 {
            if in_hole(i as f64 + 0.5, j as f64 + 0.5, 12.0) {
                cutout.pixels[j * 60 + i][3] = 0;
            }
        }
    }
    let id = env
        .add_layer(
            "ring",
            LayerSource::CutOut(Arc::new(cutout)),
            card.placement,
        )
        .unwrap();
    assert!(env.update().failed.is_empty());
    let cam = novel_camera();
    // The pixels whose ray passes through the hole, a pixel and a half inside its rim.
    let (o, kinv, rt) = (
        cam.center(),
        cam.intrinsics.inverse_matrix(),
        cam.pose.rotation.transpose(),
    );
    let through: Vec<bool> = (0..(W * H) as usize)
        .map(|i| {
            let px = DVec3::new(
                (i as u32 % W) as f64 + 0.5,
                (i as u32 / W) as f64 + 0.5,
                1.0,
            );
            let d = rt * (kinv * px);
            card.hit(o, d).is_some_and(|(_, u, v)| in_hole(u, v, 10.5))
        })
        .collect();
    let background = scene.cast(&cam, W, H, |id| id == 0).unwrap();
    for method in [RenderMethod::Cached, RenderMethod::Direct] {
        let mut r = EnvironmentRenderer::new();
        let f = r
            .render(&env, &cam, W, H, &settings(method, InterlayerFill::Forward))
            .unwrap()
            .frame
            .clone();
        let wrong = (0..f.len())
            .filter(|&i| through[i] && f.layer[i] != 0)
            .count();
        let p = psnr(&colors(&f), &background.color, Some(&through)).unwrap();
        eprintln!(
            "{method:?}: {wrong} of {} pixels in the hole not the background, PSNR {p:.1} dB, {:?}",
            count(&through),
            r.stats()
        );
        dump_frame(&format!("ring_{method:?}"), &f);
        assert!(count(&through) > 200);
        assert_eq!(wrong, 0, "{method:?}");
        assert!(p > 40.0, "{method:?}: PSNR {p}");
        assert!(f.layer.contains(&id));
        if method == RenderMethod::Direct {
            assert!(r.stats().outside_layer > 100, "{:?}", r.stats());
        }
    }
}

#[test]
fn direct_footprints_render_what_whole_views_render() {
    let check = |name: &str, env: &Environment, cam: &Camera, w: u32, h: u32| {
        let s = settings(RenderMethod::Direct, InterlayerFill::Forward);
        let mut crop = EnvironmentRenderer::new();
        crop.render(env, cam, w, h, &s).unwrap();
        let mut whole = EnvironmentRenderer::new();
        whole.set_direct_footprint(false);
        whole.render(env, cam, w, h, &s).unwrap();
        let (a, b) = (&crop.output().frame, &whole.output().frame);
        // The rectangle's camera has its principal point moved by the rectangle's origin, so the
        // transfer's f32 per-row kernel rounds the landing positions (and the bilinear weights)
        // a little differently, by about 1e-5 pixel: coverage and layers are the same
        // everywhere, a colour may move by one level, and where a sample lies within that of a
        // pixel boundary it lands on the other side and that pixel takes its neighbour's sample
        // (of the same layer). That is a handful of pixels in ten thousand.
        assert!(a.layer == b.layer, "{name}: coverage or layers differ");
        let colour = |i: usize| (0..4).map(|c| a.color[i][c].abs_diff(b.color[i][c])).max();
        let differ = (0..a.len())
            .filter(|&i| a.color[i] != b.color[i] || a.depth[i] != b.depth[i])
            .count();
        let far = (0..a.len())
            .filter(|&i| colour(i) > Some(1) || (a.depth[i] - b.depth[i]).abs() > 1e-5 * a.depth[i])
            .count();
        let (sc, sw) = (crop.stats(), whole.stats());
        eprintln!(
            "{name}: {differ} pixels differ, {far} by more than a level; {} of {} pixels \
             rendered; {sc:?}",
            sc.layer_pixels, sw.layer_pixels
        );
        assert!(differ * 500 <= a.len(), "{name}: {differ} pixels differ");
        assert!(
            far * 10_000 <= a.len(),
            "{name}: {far} differ by more than a level"
        );
        assert_eq!(sc.render.holes, sw.render.holes, "{name}");
        assert!(crop.output().holes.hole_pixels() == whole.output().holes.hole_pixels());
        assert_eq!(sw.layer_pixels, sw.layers * (w * h) as usize);
        assert_eq!(sc.layers, sw.layers);
        sc
    };
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    let s = check("standard", &env, &novel_camera(), W, H);
    assert!(s.layer_pixels * 2 < s.layers * (W * H) as usize, "{s:?}");
    let scene = overlapping_scene();
    let env = build(&scene, &reference_cameras());
    check("overlapping", &env, &novel_camera(), W, H);
    // The twelve-layer scene from its side view: cut-outs magnified, some at the border.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/twelve_layers.ron");
    let desc = bevy_layered_ibr::scene::SceneDescription::load(path).unwrap();
    let built = desc.build_environment().unwrap();
    let env = built.environment;
    let bg = env.reference_cameras()[0];
    let (w, h) = (640, 400);
    let k = desc
        .camera_path
        .intrinsics_for((w, h), &bg.intrinsics, env.reference_size());
    let cam = Camera::new(k, desc.camera_path.pose_at(10).compose(&bg.pose));
    let s = check("twelve layers", &env, &cam, w, h);
    assert_eq!(s.layers, 12);
    assert!(s.layer_pixels < 2 * (w * h) as usize, "{s:?}");
}

#[test]
fn a_bad_layer_does_not_stop_the_others_in_direct() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let good = build(&scene, &refs);
    let cam = novel_camera();
    let s = settings(RenderMethod::Direct, InterlayerFill::Forward);
    let mut r = EnvironmentRenderer::new();
    let expected = r.render(&good, &cam, W, H, &s).unwrap().frame.clone();
    let want = r.stats();

    let mut env = build(&scene, &refs);
    let card = scene.cards[0];
    let mut empty = card.cutout_with_outside(LOUD).unwrap();
    empty.pixels.iter_mut().for_each(|p| p[3] = 0);
    let behind = Placement::new(DQuat::IDENTITY, DVec3::new(0.0, 0.0, -20.0), 1.0);
    let mut nan = card.placement;
    nan.translation.x = f64::NAN;
    // In front of the cameras, but far beside the view: drawn nowhere, rendered nowhere.
    let beside = Placement::new(DQuat::IDENTITY, DVec3::new(40.0, 0.0, 0.0), 1.0);
    let mut failing = vec![];
    for (name, c, p) in [
        ("empty mask", empty, card.placement),
        ("behind", card.cutout_with_outside(LOUD).unwrap(), behind),
        ("NaN", card.cutout_with_outside(LOUD).unwrap(), nan),
    ] {
        failing.push(
            env.add_layer(name, LayerSource::CutOut(Arc::new(c)), p)
                .unwrap(),
        );
    }
    let aside = env
        .add_layer(
            "beside",
            LayerSource::CutOut(Arc::new(card.cutout_with_outside(LOUD).unwrap())),
            beside,
        )
        .unwrap();
    let report = env.update();
    let failed: Vec<LayerId> = report.failed.iter().map(|(l, _)| *l).collect();
    assert_eq!(failed, failing);
    assert!(!env.placed_views(aside).is_empty());
    let got = r.render(&env, &cam, W, H, &s).unwrap();
    assert!(got.frame == expected);
    assert!(r.layer_failures().is_empty());
    let stats = r.stats();
    assert_eq!(stats, want);
    // The one beside the view is skipped by its footprint; over the whole view it renders
    // nothing and changes nothing.
    r.set_direct_footprint(false);
    let got = r.render(&env, &cam, W, H, &s).unwrap();
    assert!(got.frame == expected);
    assert_eq!(r.stats().layers, 4);
}

// ---------------------------------------------------------------------------------------------
// Changes: one layer moves, one is removed.

/// The parts of two environments' composites that must agree.
fn assert_same_composite(a: &Environment, b: &Environment) {
    let (ca, cb) = (a.composite(), b.composite());
    assert_eq!(ca.views.len(), cb.views.len());
    for (va, vb) in ca.views.iter().zip(&cb.views) {
        assert!(va.frame == vb.frame, "composite views differ");
    }
    for l in 0..ca.unexposed.len().max(cb.unexposed.len()) {
        let la = ca.unexposed.get(l).cloned().unwrap_or_default();
        let lb = cb.unexposed.get(l).cloned().unwrap_or_default();
        let nonempty =
            |v: Vec<Vec<u32>>| v.into_iter().filter(|x| !x.is_empty()).collect::<Vec<_>>();
        assert_eq!(nonempty(la), nonempty(lb), "unexposed pixels of layer {l}");
    }
}

#[test]
fn moving_one_layer_redraws_only_that_layer() {
    let mut scene = standard_scene();
    let refs = reference_cameras();
    let mut env = build(&scene, &refs);
    assert_eq!([0, 1, 2].map(|l| env.draw_count(l)), [1, 1, 1]);
    let before: Vec<Vec<Frame>> = (0..3)
        .map(|l| env.drawings(l).iter().map(|d| d.frame.clone()).collect())
        .collect();
    let merges = env.composite().merges;
    // Nothing changed: nothing is redrawn or merged.
    let report = env.update();
    assert!(report.redrawn.is_empty() && !report.merged);
    // The same placement again is no change either.
    env.set_placement(1, scene.cards[0].placement).unwrap();
    assert!(env.update().redrawn.is_empty());

    let moved = Placement::new(
        DQuat::from_rotation_z(0.2),
        DVec3::new(-0.1, 0.25, -0.5),
        1.2,
    );
    env.set_placement(1, moved).unwrap();
    let report = env.update();
    assert_eq!(report.redrawn, vec![1]);
    assert!(report.merged);
    assert_eq!(env.composite().merges, merges + 1);
    assert_eq!([0, 1, 2].map(|l| env.draw_count(l)), [1, 2, 1]);
    for l in [0, 2] {
        let now: Vec<Frame> = env.drawings(l).iter().map(|d| d.frame.clone()).collect();
        assert!(now == before[l as usize], "layer {l}'s drawings changed");
    }
    assert!(env.drawings(1)[0].frame != before[1][0]);
    // The merged result is what a fresh environment with the layer there gives (the move
    // re-merges only the rectangle the layer covered before or covers now).
    scene.cards[0].placement = moved;
    assert_same_composite(&env, &build(&scene, &refs));
    // And so on after more moves, of both cards, one at a time and together.
    let moves = [
        (
            1,
            Placement::new(DQuat::IDENTITY, DVec3::new(0.4, 0.0, 1.0), 0.8),
        ),
        (
            2,
            Placement::new(
                DQuat::from_rotation_y(0.3),
                DVec3::new(-0.5, 0.3, -1.0),
                1.0,
            ),
        ),
        (1, scene.cards[0].placement),
    ];
    for (l, p) in moves {
        env.set_placement(l, p).unwrap();
        scene.cards[l as usize - 1].placement = p;
        assert_eq!(env.update().redrawn, vec![l]);
        assert_same_composite(&env, &build(&scene, &refs));
    }
    for (l, p) in [(1, moves[0].1), (2, standard_scene().cards[1].placement)] {
        env.set_placement(l, p).unwrap();
        scene.cards[l as usize - 1].placement = p;
    }
    assert_eq!(env.update().redrawn, vec![1, 2]);
    assert_same_composite(&env, &build(&scene, &refs));
}

#[test]
fn a_removed_layer_leaves_the_composite_and_its_id_is_reused() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let mut env = build(&scene, &refs);
    let shown = env.composite().exposed_layers();
    assert_eq!(shown, vec![0, 1, 2]);
    env.remove_layer(1).unwrap();
    let report = env.update();
    assert!(report.merged && report.redrawn.is_empty());
    assert_eq!(env.layer_ids(), vec![0, 2]);
    assert_eq!(env.composite().exposed_layers(), vec![0, 2]);
    assert!(env.drawings(1).is_empty());
    // The same as an environment that never had it (layer ids 0 and 2 on both sides).
    let mut without = Environment::new("background", background_source(&scene, &refs)).unwrap();
    without
        .add_layer(
            "placeholder",
            LayerSource::CutOut(Arc::new(scene.cards[0].cutout_with_outside(LOUD).unwrap())),
            scene.cards[0].placement,
        )
        .unwrap();
    without
        .add_layer(
            "card 1",
            LayerSource::CutOut(Arc::new(scene.cards[1].cutout_with_outside(LOUD).unwrap())),
            scene.cards[1].placement,
        )
        .unwrap();
    without.remove_layer(1).unwrap();
    without.update();
    assert_same_composite(&env, &without);
    assert!(env.remove_layer(0).is_err());
    assert!(env.remove_layer(1).is_err(), "already removed");
    // A new layer takes the free id.
    let id = env
        .add_layer(
            "again",
            LayerSource::CutOut(Arc::new(scene.cards[0].cutout_with_outside(LOUD).unwrap())),
            scene.cards[0].placement,
        )
        .unwrap();
    assert_eq!(id, 1);
    env.update();
    assert_same_composite(&env, &build(&scene, &refs));
}

// ---------------------------------------------------------------------------------------------
// Bad input.

#[test]
fn a_bad_layer_is_reported_and_the_rest_renders() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let good = build(&scene, &refs);
    let cam = novel_camera();
    let mut r = EnvironmentRenderer::new();
    let expected = r
        .render(&good, &cam, W, H, &ViewSettings::default())
        .unwrap()
        .frame
        .clone();

    let card = scene.cards[0];
    let mut empty = card.cutout_with_outside(LOUD).unwrap();
    empty.pixels.iter_mut().for_each(|p| p[3] = 0);
    let behind = Placement::new(DQuat::IDENTITY, DVec3::new(0.0, 0.0, -20.0), 1.0);
    let mut nan_rotation = card.placement;
    nan_rotation.rotation.x_axis.y = f64::NAN;
    let mut nan_translation = card.placement;
    nan_translation.translation.z = f64::NAN;
    let scaled = |s: f64| Placement {
        scale: s,
        ..card.placement
    };
    let bad: Vec<(&str, CutOut, Placement)> = vec![
        ("empty mask", empty, card.placement),
        (
            "behind the cameras",
            card.cutout_with_outside(LOUD).unwrap(),
            behind,
        ),
        (
            "scale 0",
            card.cutout_with_outside(LOUD).unwrap(),
            scaled(0.0),
        ),
        (
            "negative scale",
            card.cutout_with_outside(LOUD).unwrap(),
            scaled(-1.0),
        ),
        (
            "NaN rotation",
            card.cutout_with_outside(LOUD).unwrap(),
            nan_rotation,
        ),
        (
            "NaN translation",
            card.cutout_with_outside(LOUD).unwrap(),
            nan_translation,
        ),
    ];
    let mut env = build(&scene, &refs);
    let mut ids = vec![];
    for (name, c, p) in &bad {
        ids.push(
            env.add_layer(*name, LayerSource::CutOut(Arc::new(c.clone())), *p)
                .unwrap(),
        );
    }
    let report = env.update();
    let failed: Vec<LayerId> = report.failed.iter().map(|(l, _)| *l).collect();
    assert_eq!(failed, ids);
    assert!(report.merged);
    for (id, (name, _, _)) in ids.iter().zip(&bad) {
        let e = env
            .layer_error(*id)
            .unwrap_or_else(|| panic!("{name}: no error"));
        eprintln!("{name}: {e}");
        assert!(env.drawings(*id).is_empty());
        let msg = e.to_string();
        let ok = match *name {
            "empty mask" => msg.contains("mask"),
            "behind the cameras" => msg.contains("behind"),
            "scale 0" | "negative scale" => msg.contains("scale"),
            _ => matches!(e, IbrError::NonFinite(_)),
        };
        assert!(ok, "{name}: unclear error {msg}");
    }
    // The good layers render exactly as without the bad ones.
    assert!(env.layer_error(1).is_none() && env.layer_error(2).is_none());
    let got = r
        .render(&env, &cam, W, H, &ViewSettings::default())
        .unwrap();
    assert!(got.frame == expected);
    // A bad layer that is fixed comes back; a good one made bad leaves.
    let elsewhere = Placement::new(DQuat::IDENTITY, DVec3::new(0.0, -0.5, -1.0), 1.0);
    env.set_placement(ids[2], elsewhere).unwrap();
    env.set_placement(2, scaled(-2.0)).unwrap();
    let report = env.update();
    assert_eq!(report.redrawn, vec![ids[2]]);
    assert_eq!(
        report.failed.iter().map(|(l, _)| *l).collect::<Vec<_>>(),
        vec![2]
    );
    assert!(env.composite().exposed_layers().contains(&ids[2]));
    assert!(!env.composite().exposed_layers().contains(&2));
    // The background cannot be moved, and unknown ids are errors.
    assert!(env.set_placement(0, card.placement).is_err());
    assert!(env.set_placement(99, card.placement).is_err());
}

#[test]
fn a_bad_background_is_an_error() {
    let cam = reference_cameras()[0];
    assert!(Environment::new("none", LayerSource::views(vec![])).is_err());
    let a = ReferenceView::new(cam, Frame::new(W, H).unwrap()).unwrap();
    let b = ReferenceView::new(cam, Frame::new(W / 2, H).unwrap()).unwrap();
    assert!(matches!(
        Environment::new("sizes", LayerSource::views(vec![a.clone(), b])),
        Err(IbrError::SizeMismatch { .. })
    ));
    assert!(Environment::new("three", LayerSource::views(vec![a.clone(), a.clone(), a])).is_err());
}

// ---------------------------------------------------------------------------------------------
// Depth profiles in the environment.

#[test]
fn profiles_shape_the_drawn_depth() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let mut env = build(&scene, &refs);
    let card = scene.cards[0];
    // A bump: nearer in the middle than at the rim, by the depth scale.
    let mut bump = card.cutout_with_outside(LOUD).unwrap();
    bump.profile = DepthProfile::Bump;
    bump.depth_scale = 1.0;
    let at_centre = Placement::new(DQuat::IDENTITY, DVec3::new(0.0, 0.0, -1.0), 1.0);
    let b = env
        .add_layer("bump", LayerSource::CutOut(Arc::new(bump)), at_centre)
        .unwrap();
    // The background's relief (slope 0.05 in X) under a card at depth 3.
    let mut follow = card.cutout_with_outside(LOUD).unwrap();
    follow.profile = DepthProfile::Background;
    follow.depth = 3.0;
    follow.depth_scale = 1.0;
    let f = env
        .add_layer(
            "follows",
            LayerSource::CutOut(Arc::new(follow)),
            Placement::IDENTITY,
        )
        .unwrap();
    let report = env.update();
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    let d = &env.drawings(b)[0];
    let (cx, cy) = (W / 2, H / 2);
    let mid = d.frame.depth[d.local_index(cx, cy).unwrap()];
    // The bump is drawn at 5 - 1 = 4 with its middle 1 nearer: 3.
    assert!((mid - 3.0).abs() < 0.05, "bump middle at {mid}");
    let rim_x = (0..W).rev().find(|&x| d.covers(x, cy)).unwrap();
    let rim = d.frame.depth[d.local_index(rim_x, cy).unwrap()];
    assert!(rim > 3.5 && rim <= 4.0, "bump rim at {rim}");
    // The follower's depth slope along x is the background's: d Z / d X = 0.05 per unit, and
    // at depth ~3 one pixel is 3 / 150 units of X on the background at ~10... it copies the
    // background's depth at the same pixel: 10 / (1 - 0.05 (x - cx) / F) there.
    let d = &env.drawings(f)[0];
    let bg = &env.placed_views(0)[0].frame;
    let (x0, x1) = (cx - 15, cx + 15);
    let slope_card = d.frame.depth[d.local_index(x1, cy).unwrap()]
        - d.frame.depth[d.local_index(x0, cy).unwrap()];
    let slope_bg = bg.depth[bg.index(x1, cy)] - bg.depth[bg.index(x0, cy)];
    assert!(slope_bg > 0.1);
    assert!(
        (slope_card - slope_bg).abs() < 0.01 * slope_bg + 1e-3,
        "{slope_card} vs {slope_bg}"
    );
    // Changing the background redraws the follower too.
    let other = Scene {
        background: Plane {
            slope: -0.05,
            ..scene.background
        },
        ..scene.clone()
    };
    env.set_source(0, background_source(&other, &refs)).unwrap();
    let report = env.update();
    assert_eq!(report.redrawn, vec![0, f]);
    let d = &env.drawings(f)[0];
    let slope = d.frame.depth[d.local_index(x1, cy).unwrap()]
        - d.frame.depth[d.local_index(x0, cy).unwrap()];
    assert!(slope < -0.09, "follower did not follow: {slope}");
}

// ---------------------------------------------------------------------------------------------
// Magnification cracks.

#[test]
fn a_magnified_layer_shows_no_farther_layer_through_its_cracks() {
    // A card at depth 3 and a camera 0.6 closer: the card grows by a quarter, its samples spread
    // and leave cracks that run to its silhouette, where they meet the holes around it. The
    // cracks are the card's own intralayer holes, so the background's hidden pixels behind the
    // card must not show through.
    let scene = Scene {
        background: Plane {
            z0: 10.0,
            slope: 0.0,
            texture: red(),
            step: None,
        },
        cards: vec![Card {
            width: 50,
            height: 40,
            round: false,
            depth: 3.0,
            focal: F,
            texture: green(),
            placement: Placement::IDENTITY,
        }],
    };
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    let cam = camera_at(DVec3::new(0.1, -0.05, 0.6), DMat3::IDENTITY);
    let truth = scene.cast(&cam, W, H, |_| true).unwrap();
    let card: Vec<bool> = interior(&truth)
        .iter()
        .zip(&truth.layer)
        .map(|(&i, &l)| i && l == 1)
        .collect();
    for fill in [InterlayerFill::Forward, InterlayerFill::Inverse] {
        let mut r = EnvironmentRenderer::new();
        r.render(&env, &cam, W, H, &settings(RenderMethod::Cached, fill))
            .unwrap();
        let (view, stats) = (r.output(), r.stats());
        let wrong = (0..truth.len())
            .filter(|&i| card[i] && view.frame.layer[i] != 1)
            .count();
        let p = psnr(&colors(&view.frame), &truth.color, Some(&card)).unwrap();
        eprintln!(
            "{fill:?}: {wrong} of {} card pixels show another layer, PSNR {p:.1} dB, {stats:?}",
            count(&card)
        );
        // The scene does exercise it: the card's cracks reach its silhouette.
        assert!(stats.cracks > 500, "{stats:?}");
        let on_card = (0..truth.len())
            .filter(|&i| card[i] && view.holes.kind(i) == Some(HoleKind::Interlayer))
            .count();
        assert_eq!(on_card, 0, "interlayer holes on the card");
        assert_eq!(wrong, 0);
        assert!(p > 40.0, "card PSNR {p}");
    }
}

// ---------------------------------------------------------------------------------------------
// Scenes.

mod scenes {
    use super::*;
    use crate::common::{assets, motorcycle};
    use bevy_layered_ibr::io::{load_color, write_png_rgba};
    use bevy_layered_ibr::scene::SceneDescription;

    /// A scene with the Motorcycle background and the given layers (RON), read relative to
    /// `assets/`.
    fn scene(layers: &str) -> SceneDescription {
        let background = motorcycle::depth_layer(
            "motorcycle",
            "motorcycle",
            "",
            &motorcycle::intrinsics_left(),
            true,
            "",
        );
        let text = format!(
            r#"(
    layers: [
        {background},
        {layers}
    ],
    camera_path: (keyframes: [(position: (0.0, -0.05, 0.0))]),
)"#
        );
        SceneDescription::parse(&text, "test.ron", assets()).unwrap()
    }

    #[test]
    fn a_scene_builds_its_environment_and_names_the_layers_that_fail() {
        let dir = std::env::temp_dir().join(format!("ibr-env-scene-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Masks for the 52x50 coin_00: a grey disc, and an empty one.
        let (w, h) = (52u32, 50u32);
        let disc: Vec<[u8; 4]> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 - 25.5, (i / w) as f64 - 24.5);
                let v = if x * x + y * y < 15.0 * 15.0 { 255 } else { 0 };
                [v, v, v, 255]
            })
            .collect();
        write_png_rgba(dir.join("disc.png"), w, h, &disc).unwrap();
        write_png_rgba(
            dir.join("empty.png"),
            w,
            h,
            &vec![[0, 0, 0, 255]; (w * h) as usize],
        )
        .unwrap();
        let d = dir.display();
        let mut s = scene(&format!(
            r#"
        (name: "logo", source: CutOut((image: "cutouts/logo.png", depth: 3.0, focal: 2000.0)),
         pose: (translation: (0.5, -0.2, 0.0), rotation_deg: (0.0, 30.0, 0.0)), pivot: (0.0, 0.0, 3.0)),
        (name: "missing", source: CutOut((image: "cutouts/nothing_here.png", depth: 2.0))),
        (name: "masked coin", source: CutOut((image: "cutouts/coin_00.png", mask: "{d}/disc.png", depth: 2.0))),
        (name: "empty mask", source: CutOut((image: "cutouts/coin_00.png", mask: "{d}/empty.png", depth: 2.0))),
        (name: "wrong mask size", source: CutOut((image: "cutouts/coin_02.png", mask: "{d}/disc.png", depth: 2.0))),
        (name: "behind", source: CutOut((image: "cutouts/coin_03.png", depth: 2.0)), pose: (translation: (0.0, 0.0, -5.0))),
        (name: "bump", source: CutOut((image: "cutouts/coin_04.png", profile: Bump, depth: 2.0, depth_scale: 0.05)),
         pose: (translation: (-0.3, 0.3, 0.0))),
"#
        ));
        // The masks are written to a scratch folder outside the scene's.
        s.limits.files.roots.push(dir.clone());
        let built = s.build_environment().unwrap();
        let failed: Vec<(&str, String)> = built
            .failures
            .iter()
            .map(|f| (f.name.as_str(), f.to_string()))
            .collect();
        for f in &failed {
            eprintln!("{}", f.1);
        }
        let names: Vec<&str> = failed.iter().map(|f| f.0).collect();
        assert_eq!(
            names,
            ["missing", "empty mask", "wrong mask size", "behind"]
        );
        assert!(failed[0].1.contains("nothing_here.png"), "{}", failed[0].1);
        assert!(failed[1].1.contains("empty.png") && failed[1].1.contains("mask is empty"));
        assert!(failed[2].1.contains("disc.png"));
        assert!(failed[3].1.contains("behind"));
        // Every message names the layer.
        for (name, msg) in &failed {
            assert!(msg.contains(name), "{msg}");
        }
        let env = &built.environment;
        // Loaded layers keep ids; the missing ones have none.
        assert_eq!(built.layer_ids[2], None);
        assert_eq!(built.layer_ids[4], None);
        assert_eq!(built.layer_ids[5], None);
        let behind = built.layer_ids[6].unwrap();
        assert!(env.layer_error(behind).is_some());
        let shown = env.composite().exposed_layers();
        for i in [0, 1, 3, 7] {
            assert!(
                shown.contains(&built.layer_ids[i].unwrap()),
                "layer {i} not shown"
            );
        }
        // The separate mask decides coverage: the coin covers its disc (within resampling at
        // the edge: the cut-out's centre falls between background pixels).
        let coin = built.layer_ids[3].unwrap();
        let covered = env.drawings(coin)[0].frame.covered_count() as f64;
        let disc_area = std::f64::consts::PI * 15.0 * 15.0;
        assert!(
            (covered - disc_area).abs() < 0.08 * disc_area,
            "{covered} vs {disc_area}"
        );
        // Its focal length is the background's: at the identity pose it has its native size.
        let b = env.drawings(coin)[0].bounds.unwrap();
        assert!((b.x1 - b.x0).abs_diff(30) <= 2, "{b:?}");
        // The pivot: the logo turned about its middle stays centred where its translation puts
        // it, (0.5, -0.2, 3) -> pixel (477, 189).
        let logo = env.drawings(built.layer_ids[1].unwrap())[0].bounds.unwrap();
        let (cx, cy) = (
            (logo.x0 + logo.x1) as f64 / 2.0,
            (logo.y0 + logo.y1) as f64 / 2.0,
        );
        assert!(
            (cx - 477.0).abs() < 3.0 && (cy - 188.6).abs() < 3.0,
            "{logo:?}"
        );
        // It renders.
        let mut r = EnvironmentRenderer::new();
        let bg = env.reference_cameras()[0];
        let cam = Camera::new(bg.intrinsics, s.camera_path.pose_at(0).compose(&bg.pose));
        r.render(env, &cam, 741, 500, &s.output_settings().view_settings())
            .unwrap();
        assert!(r.stats().render.covered > 300_000);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_cut_out_background_needs_a_focal_length_and_a_bad_one_is_named() {
        let text = |focal: &str| {
            format!(
                r#"(layers: [(name: "card", source: CutOut((image: "cutouts/logo.png", depth: 2.0{focal})))],
                    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]))"#
            )
        };
        let e = SceneDescription::parse(&text(""), "t.ron", assets()).unwrap_err();
        assert!(e.to_string().contains("focal"), "{e}");
        let e = SceneDescription::parse(&text(", focal: -3.0"), "t.ron", assets()).unwrap_err();
        assert!(
            e.to_string().contains("card") && e.to_string().contains("-3"),
            "{e}"
        );
        let e = SceneDescription::parse(
            &text(", focal: 300.0, profile: Background"),
            "t.ron",
            assets(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("background"), "{e}");
        // A cut-out is a valid background: one reference view.
        let s = SceneDescription::parse(&text(", focal: 300.0"), "t.ron", assets()).unwrap();
        let built = s.build_environment().unwrap();
        assert_eq!(built.environment.reference_cameras().len(), 1);
        assert_eq!(built.environment.reference_size(), (245, 244));
    }

    #[test]
    fn the_bundled_multilayer_scenes_build_and_open_every_kind_of_hole() {
        for (file, layers, frame) in [
            ("multilayer.ron", 6, 6),
            ("twelve_layers.ron", 12, 10),
            // Turned and raised, the view reaches beyond both references (the left view's
            // unknown border columns, once exterior holes nearer the left camera, get a depth
            // by the occlusion rule).
            ("motorcycle.ron", 1, 21),
            ("figure6.ron", 3, 8),
        ] {
            let s = SceneDescription::load(assets().join(file)).unwrap();
            let built = s.build_environment().unwrap();
            assert!(built.failures.is_empty(), "{file}: {:?}", built.failures);
            let env = &built.environment;
            assert_eq!(env.layer_ids().len(), layers, "{file}");
            // Every layer is drawn into the composite: shown somewhere, or hidden there (the
            // coin behind the engine, which the engine's pixels cover in both references once
            // their unknown disparities get a depth).
            let composite = env.composite();
            let shown: Vec<LayerId> = composite
                .views
                .iter()
                .flat_map(|v| v.frame.layer.iter().copied())
                .filter(|&l| l != NO_LAYER)
                .chain(env.layer_ids().into_iter().filter(|&l| {
                    composite.unexposed[l as usize]
                        .iter()
                        .any(|u| !u.is_empty())
                }))
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect();
            assert_eq!(shown, env.layer_ids(), "{file}");
            let bg = env.reference_cameras()[0];
            let cam = Camera::new(
                bg.intrinsics,
                s.camera_path.pose_at(frame).compose(&bg.pose),
            );
            let mut r = EnvironmentRenderer::new();
            let (w, h) = env.reference_size();
            let view = r
                .render(env, &cam, w, h, &s.output_settings().view_settings())
                .unwrap();
            let c = view.stats.holes;
            eprintln!("{file} frame {frame}: {:?}, {:?}", c, r.stats().interlayer);
            assert!(c.intralayer > 1000 && c.exterior > 1000, "{file}: {c:?}");
            if layers > 1 {
                assert!(c.interlayer > 1000, "{file}: {c:?}");
                assert!(r.stats().interlayer.filled > 500, "{file}: {:?}", r.stats());
            }
        }
    }

    #[test]
    fn a_loaded_cut_out_reads_its_alpha() {
        let s = scene(
            r#"(name: "chelsea", source: CutOut((image: "cutouts/chelsea_face.png", depth: 2.0)))"#,
        );
        let c = s.load_cutout(1).unwrap();
        let img = load_color(assets().join("cutouts/chelsea_face.png")).unwrap();
        assert_eq!(
            (c.width, c.height, c.focal),
            (img.width, img.height, 994.978)
        );
        let inside = (0..img.pixels.len()).filter(|&i| c.inside(i)).count();
        let alpha = img.pixels.iter().filter(|p| p[3] >= 128).count();
        assert_eq!(inside, alpha);
        assert!(inside > 1000 && inside < img.pixels.len());
    }
}

// ---------------------------------------------------------------------------------------------
// 3-D model layers.

mod models {
    use super::*;
    use bevy_layered_ibr::layer::model::Model;

    fn box_model() -> Arc<Model> {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/BoxTextured.glb");
        Arc::new(Model::load(path).unwrap())
    }

    #[test]
    fn a_model_is_rasterized_into_the_references_and_into_the_holes_it_opens() {
        let model = box_model();
        let (lo, hi) = model.bounds();
        eprintln!("box bounds {lo} .. {hi}");
        let scene = Scene {
            background: Plane {
                z0: 10.0,
                slope: 0.0,
                texture: red(),
                step: None,
            },
            cards: vec![],
        };
        let refs = reference_cameras();
        let mut env = Environment::new("background", background_source(&scene, &refs)).unwrap();
        // A unit box 5 units away, turned so that the view sees a face the references do not.
        let placement = Placement::new(
            DQuat::from_rotation_y(0.5) * DQuat::from_rotation_x(0.4),
            DVec3::new(0.2, 0.0, 5.0),
            1.2,
        );
        let id = env.add_model("box", model.clone(), placement).unwrap();
        assert!(env.update().failed.is_empty());
        // The drawing is the model rendered straight into the reference camera.
        for (k, cam) in refs.iter().enumerate() {
            let mut direct = Frame::new(W, H).unwrap();
            model
                .render(
                    cam,
                    &env.world_placement(id).unwrap(),
                    W,
                    H,
                    id,
                    &mut direct,
                )
                .unwrap();
            assert!(direct.covered_count() > 500);
            let d = &env.drawings(id)[k];
            for y in 0..H {
                for x in 0..W {
                    let i = direct.index(x, y);
                    assert_eq!(d.covers(x, y), direct.is_covered(i), "ref {k} ({x}, {y})");
                    if let Some(s) = d.local_index(x, y).filter(|_| direct.is_covered(i)) {
                        // The crop moves the principal point: the rasterizer's arithmetic rounds a
                        // little differently.
                        let (a, b) = (d.frame.color[s], direct.color[i]);
                        assert!((0..3).all(|c| a[c].abs_diff(b[c]) <= 2), "{a:?} vs {b:?}");
                        assert!((d.frame.depth[s] - direct.depth[i]).abs() < 1e-4);
                    }
                }
            }
        }
        // A view from above and the side: the background disoccluded behind the box comes from
        // its hidden pixels, the box's newly seen face is rasterized there.
        let cam = camera_at(
            DVec3::new(-0.6, -0.6, 0.0),
            DMat3::from_rotation_y(-4f64.to_radians()),
        );
        let mut r = EnvironmentRenderer::new();
        r.render(&env, &cam, W, H, &ViewSettings::default())
            .unwrap();
        let stats = r.stats();
        let view = r.output();
        eprintln!("{stats:?}");
        assert!(stats.model_fragments > 20, "{stats:?}");
        let mut truth_box = Frame::new(W, H).unwrap();
        model
            .render(
                &cam,
                &env.world_placement(id).unwrap(),
                W,
                H,
                id,
                &mut truth_box,
            )
            .unwrap();
        let truth = scene.cast(&cam, W, H, |id| id == 0).unwrap();
        // The true view: the box where it is, else the background.
        let mut want = truth.clone();
        for i in 0..want.len() {
            if truth_box.is_covered(i) {
                want.color[i] = truth_box.color[i];
                want.layer[i] = id;
            }
        }
        let judged: Vec<bool> = and(
            &interior(&want),
            &(0..want.len())
                .map(|i| seen_by_references(&truth, &cam, i, &refs))
                .collect::<Vec<_>>(),
        );
        let wrong = (0..want.len())
            .filter(|&i| judged[i] && view.frame.layer[i] != want.layer[i])
            .count();
        let p = psnr(&colors(&view.frame), &want.color, Some(&judged)).unwrap();
        eprintln!(
            "model view: {wrong} of {} pixels of the wrong layer, PSNR {p:.1} dB",
            count(&judged)
        );
        assert!(wrong * 100 < count(&judged), "{wrong}");
        assert!(p > 28.0, "PSNR {p}");
        // The direct method renders the model from its drawings into the references, its placed
        // views: the box where the references saw it, the face they did not see missing.
        let mut direct = EnvironmentRenderer::new();
        let s = ViewSettings {
            method: RenderMethod::Direct,
            ..ViewSettings::default()
        };
        let f = &direct.render(&env, &cam, W, H, &s).unwrap().frame;
        let on_box: Vec<bool> = (0..want.len())
            .map(|i| judged[i] && want.layer[i] == id)
            .collect();
        let shown = (0..want.len())
            .filter(|&i| on_box[i] && f.layer[i] == id)
            .count();
        let wrong_direct = (0..want.len())
            .filter(|&i| judged[i] && f.layer[i] != want.layer[i])
            .count();
        let p_direct = psnr(&colors(f), &want.color, Some(&judged)).unwrap();
        eprintln!(
            "direct: the box at {shown} of {} pixels, {wrong_direct} of the wrong layer, PSNR \
             {p_direct:.1} dB; {:?}",
            count(&on_box),
            direct.stats()
        );
        // Measured: the box at all 2046 of its pixels, none of the wrong layer, 35.2 dB.
        assert!(count(&on_box) > 1000 && shown * 100 >= count(&on_box) * 98);
        assert!(wrong_direct * 100 < count(&judged), "{wrong_direct}");
        assert!(p_direct > 28.0, "direct PSNR {p_direct}");
        // Moving the model redraws only it; behind the cameras it is an error.
        env.set_placement(
            id,
            Placement {
                translation: DVec3::new(-0.5, 0.2, 6.0),
                ..placement
            },
        )
        .unwrap();
        let report = env.update();
        assert_eq!(report.redrawn, vec![id]);
        assert_eq!(env.draw_count(0), 1);
        env.set_placement(
            id,
            Placement {
                translation: DVec3::new(0.0, 0.0, -10.0),
                ..placement
            },
        )
        .unwrap();
        let report = env.update();
        assert_eq!(report.failed.len(), 1);
        assert!(report.failed[0].1.to_string().contains("behind"));
        assert_eq!(env.composite().exposed_layers(), vec![0]);
        assert!(env.set_model(0, model).is_err());
    }
}

#[test]
fn an_unchanged_view_is_not_rendered_again() {
    let scene = standard_scene();
    let mut env = build(&scene, &reference_cameras());
    let cam = novel_camera();
    let s = settings(RenderMethod::Cached, InterlayerFill::Forward);
    let mut r = EnvironmentRenderer::new();
    let first = r.render(&env, &cam, W, H, &s).unwrap().frame.clone();
    assert!(!r.stats().reused);
    assert!(r.times().transfer > std::time::Duration::ZERO);
    // Same environment, camera, size and settings: the last frame, no stage run.
    let again = r.render(&env, &cam, W, H, &s).unwrap().frame.clone();
    assert!(r.stats().reused);
    assert!(again == first);
    // A fresh renderer renders the same frame: what was reused is what would be rendered.
    let mut fresh = EnvironmentRenderer::new();
    assert!(fresh.render(&env, &cam, W, H, &s).unwrap().frame == first);

    // Each change renders again: the camera, the settings, the size, a moved layer, and an
    // explicit invalidation.
    let mut moved = cam;
    moved.pose.translation.x += 0.01;
    let other = r.render(&env, &moved, W, H, &s).unwrap().frame.clone();
    assert!(!r.stats().reused);
    assert!(other != first);
    r.render(&env, &cam, W, H, &s).unwrap();
    assert!(!r.stats().reused);
    let direct = settings(RenderMethod::Direct, InterlayerFill::Forward);
    r.render(&env, &cam, W, H, &direct).unwrap();
    assert!(!r.stats().reused);
    r.render(&env, &cam, W / 2, H / 2, &direct).unwrap();
    assert!(!r.stats().reused);
    r.render(&env, &cam, W, H, &s).unwrap();
    r.invalidate();
    r.render(&env, &cam, W, H, &s).unwrap();
    assert!(!r.stats().reused);
    let id = env.layer_ids()[1];
    let mut p = env.placement(id).unwrap();
    p.translation.x += 0.05;
    env.set_placement(id, p).unwrap();
    env.update();
    let after = r.render(&env, &cam, W, H, &s).unwrap().frame.clone();
    assert!(!r.stats().reused);
    assert!(after != first);
    // Another environment with the same layers is another environment.
    let twin = build(&scene, &reference_cameras());
    r.render(&twin, &cam, W, H, &s).unwrap();
    assert!(!r.stats().reused);
}

#[test]
fn serial_and_parallel_renders_agree() {
    // One thread (the caller alone) against the compute pool, for both methods and both
    // interlayer fills: the band split must not change a bit of the frame.
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    let cam = novel_camera();
    for (method, fill) in [
        (RenderMethod::Cached, InterlayerFill::Forward),
        (RenderMethod::Cached, InterlayerFill::Inverse),
        (RenderMethod::Direct, InterlayerFill::Forward),
    ] {
        let s = settings(method, fill);
        let mut r = EnvironmentRenderer::new();
        let turn = PoolTurn::take();
        let pooled = r.render(&env, &cam, W, H, &s).unwrap();
        let (frame, holes) = (pooled.frame.clone(), pooled.holes.clone());
        turn.set_serial(true);
        let mut one = EnvironmentRenderer::new();
        let serial = one
            .render(&env, &cam, W, H, &s)
            .map(|v| (v.frame.clone(), v.holes.clone()));
        drop(turn);
        let (sf, sh) = serial.unwrap();
        assert!(sf == frame, "{method:?} {fill:?}");
        assert!(
            (0..frame.len()).all(|i| sh.kind(i) == holes.kind(i)),
            "{method:?} {fill:?}"
        );
        assert_eq!(one.stats(), r.stats());
    }
}

// ---------------------------------------------------------------------------------------------
// Completion: every pixel gets a value.

/// A camera that sees beyond the references: backed off and turned, so that a band of the view
/// is outside both references' field of view and the cards open disocclusions.
fn wide_camera() -> Camera {
    camera_at(
        DVec3::new(-0.4, -0.3, -1.5),
        DMat3::from_rotation_y(-6f64.to_radians()) * DMat3::from_rotation_x(3f64.to_radians()),
    )
}

#[test]
fn completion_fills_every_pixel_and_raises_the_whole_frame_psnr() {
    let scene = standard_scene();
    let refs = reference_cameras();
    let env = build(&scene, &refs);
    for method in [RenderMethod::Cached, RenderMethod::Direct] {
        for cam in [novel_camera(), wide_camera()] {
            let truth = scene.cast(&cam, W, H, |_| true).unwrap();
            let whole: Vec<bool> = (0..truth.len()).map(|i| truth.is_covered(i)).collect();
            let mut r = EnvironmentRenderer::new();
            let mut s = settings(method, InterlayerFill::Forward);
            s.render.completion = false;
            r.render(&env, &cam, W, H, &s).unwrap();
            let off = r.output().frame.clone();
            let off_stats = r.stats();
            s.render.completion = true;
            r.render(&env, &cam, W, H, &s).unwrap();
            let on = r.output();
            let stats = r.stats();
            let empty_before = off.len() - off.covered_count();
            assert!(empty_before > 50, "{method:?}: the view must have holes");
            assert_eq!(off_stats.render.empty, empty_before);
            assert_eq!(off_stats.render.completed, 0);
            // No pixel is left empty, and completion counts exactly what was empty.
            assert_eq!(on.frame.covered_count(), on.frame.len(), "{method:?}");
            assert_eq!(stats.render.completed, empty_before);
            assert_eq!(stats.render.empty, 0);
            assert_eq!(on.completed_pixels().len(), empty_before);
            // Completion only adds: every other pixel is the one the paper's settings give.
            let mut restored = on.frame.clone();
            for &p in on.completed_pixels() {
                let i = p as usize;
                assert!(!off.is_covered(i));
                restored.layer[i] = NO_LAYER;
                restored.color[i] = [0; 4];
                restored.depth[i] = 0.0;
            }
            assert_eq!(restored, off, "{method:?}");
            let p_off = psnr(&colors(&off), &truth.color, Some(&whole)).unwrap();
            let p_on = psnr(&colors(&on.frame), &truth.color, Some(&whole)).unwrap();
            let holes: Vec<bool> = (0..truth.len()).map(|i| !off.is_covered(i)).collect();
            let p_holes = psnr(&colors(&on.frame), &truth.color, Some(&holes)).unwrap();
            eprintln!(
                "{method:?}: whole frame {p_off:.2} dB without completion, {p_on:.2} dB with; \
                 {empty_before} completed pixels at {p_holes:.2} dB"
            );
            assert!(p_on > p_off + 3.0, "{method:?}: {p_on} vs {p_off}");
            // The completed pixels show the background's red, as the truth there does, far
            // better than black would.
            let p_black = psnr(&colors(&off), &truth.color, Some(&holes)).unwrap();
            assert!(p_holes > p_black + 6.0, "{p_holes} vs {p_black}");
            dump_frame(
                &format!("completion_{method:?}_{}", empty_before),
                &on.frame,
            );
        }
    }
}

#[test]
fn the_restricted_inverse_search_equals_the_whole_walk() {
    use bevy_layered_ibr::composite::LayerDrawing;
    use bevy_layered_ibr::fill::interlayer::{fill_inverse, fill_inverse_unrestricted};
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    // The interlayer holes of a few views, unfilled, then filled by both walks.
    let views = [
        novel_camera(),
        camera_at(
            DVec3::new(-0.3, 0.2, -0.4),
            DMat3::from_rotation_y(-2.0f64.to_radians()),
        ),
        camera_at(
            DVec3::new(0.5, -0.1, 0.3),
            DMat3::from_rotation_x(2.0f64.to_radians()),
        ),
    ];
    let ids = env.layer_ids();
    let max = ids.iter().copied().max().unwrap() as usize;
    let drawings: Vec<&[LayerDrawing]> = (0..=max).map(|id| env.drawings(id as LayerId)).collect();
    let mut filled_any = 0;
    for cam in views {
        let mut s = ViewSettings {
            extend_unseen: false,
            ..settings(RenderMethod::Cached, InterlayerFill::Off)
        };
        s.render.completion = false;
        let mut r = EnvironmentRenderer::new();
        let out = r.render(&env, &cam, W, H, &s).unwrap();
        let mask: Vec<bool> = (0..out.frame.len())
            .map(|i| out.holes.kind(i) == Some(HoleKind::Interlayer) && !out.frame.is_covered(i))
            .collect();
        for tolerance in [0.5, 0.75, 1.5] {
            let (mut a, mut b) = (out.frame.clone(), out.frame.clone());
            let sa =
                fill_inverse(&mut a, &mask, &cam, env.composite(), &drawings, tolerance).unwrap();
            let sb = fill_inverse_unrestricted(
                &mut b,
                &mask,
                &cam,
                env.composite(),
                &drawings,
                tolerance,
            )
            .unwrap();
            assert!(a == b, "tolerance {tolerance}");
            assert_eq!(sa, sb);
            filled_any += sa.filled;
        }
    }
    assert!(filled_any > 100, "{filled_any}");
}

/// Views that disocclude both layers behind the green card, for the inverse-mapping tests.
fn disoccluding_views() -> [Camera; 3] {
    [
        novel_camera(),
        camera_at(
            DVec3::new(-0.3, 0.2, -0.4),
            DMat3::from_rotation_y(-2.0f64.to_radians()),
        ),
        camera_at(
            DVec3::new(0.5, -0.1, 0.3),
            DMat3::from_rotation_x(2.0f64.to_radians()),
        ),
    ]
}

#[test]
fn inverse_mapping_into_the_layers_own_views_scores_within_a_db_of_the_forward_fill() {
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    // The third view disoccludes only silhouette pixels.
    for cam in &disoccluding_views()[..2] {
        let cam = *cam;
        let truth = scene.cast(&cam, W, H, |_| true).unwrap();
        let inner = interior(&truth);
        let render = |fill| {
            let mut s = ViewSettings {
                extend_unseen: false,
                ..settings(RenderMethod::Cached, fill)
            };
            s.render.completion = false;
            let mut r = EnvironmentRenderer::new();
            r.render(&env, &cam, W, H, &s).unwrap();
            (
                r.output().frame.clone(),
                r.output().holes.clone(),
                r.stats(),
            )
        };
        let (fwd, holes, sf) = render(InterlayerFill::Forward);
        let (own, _, so) = render(InterlayerFill::InverseLayers);
        let (comp, _, _) = render(InterlayerFill::Inverse);
        // The disocclusions away from silhouettes, where the truth is one layer's texture.
        let region: Vec<bool> = (0..truth.len())
            .map(|i| holes.kind(i) == Some(HoleKind::Interlayer) && inner[i])
            .collect();
        let n = count(&region);
        assert!(n > 100, "{n} interlayer pixels to score");
        let score = |f: &Frame| psnr(&colors(f), &truth.color, Some(&region)).unwrap();
        let (pf, po, pc) = (score(&fwd), score(&own), score(&comp));
        let right = (0..truth.len())
            .filter(|&i| region[i] && own.layer[i] == truth.layer[i])
            .count();
        eprintln!(
            "{n} interlayer pixels: forward {pf:.2} dB ({} filled), inverse into the layers' \
             views {po:.2} dB ({} filled, {right} of the right layer), inverse into the \
             composite {pc:.2} dB",
            sf.interlayer.filled, so.interlayer.filled
        );
        assert!(po > pf - 1.0, "{po} dB against the forward fill's {pf} dB");
        assert!(po > 30.0, "{po} dB");
        assert!(right * 100 >= n * 98, "{right} of {n} from the right layer");
        assert!(so.interlayer.filled * 100 >= sf.interlayer.filled * 98);
        // Only the interlayer holes differ.
        for i in 0..truth.len() {
            if holes.kind(i) != Some(HoleKind::Interlayer) {
                assert_eq!(fwd.color[i], own.color[i], "pixel {i}");
            }
        }
    }
}

#[test]
fn the_epipolar_walk_into_the_layers_views_equals_testing_every_sample() {
    use bevy_layered_ibr::fill::layer_inverse::{
        fill_inverse_layers, fill_inverse_layers_everywhere,
    };
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    let ids = env.layer_ids();
    let max = ids.iter().copied().max().unwrap() as usize;
    let placed: Vec<&[ReferenceView]> = (0..=max)
        .map(|id| env.placed_views(id as LayerId))
        .collect();
    let mut filled_any = 0;
    for cam in disoccluding_views() {
        let mut s = ViewSettings {
            extend_unseen: false,
            ..settings(RenderMethod::Cached, InterlayerFill::Off)
        };
        s.render.completion = false;
        let mut r = EnvironmentRenderer::new();
        let out = r.render(&env, &cam, W, H, &s).unwrap();
        let mask: Vec<bool> = (0..out.frame.len())
            .map(|i| out.holes.kind(i) == Some(HoleKind::Interlayer) && !out.frame.is_covered(i))
            .collect();
        for tolerance in [0.5, 0.75, 1.5] {
            let (mut a, mut b) = (out.frame.clone(), out.frame.clone());
            let sa = fill_inverse_layers(&mut a, &mask, &cam, &placed, tolerance).unwrap();
            let sb =
                fill_inverse_layers_everywhere(&mut b, &mask, &cam, &placed, tolerance).unwrap();
            let differ = (0..a.len())
                .filter(|&i| a.color[i] != b.color[i] || a.layer[i] != b.layer[i])
                .count();
            assert_eq!(differ, 0, "tolerance {tolerance}: {differ} pixels differ");
            assert!(a == b, "tolerance {tolerance}");
            assert_eq!(sa.filled, sb.filled);
            filled_any += sa.filled;
        }
    }
    assert!(filled_any > 100, "{filled_any}");
}

#[test]
fn inverse_mapping_into_the_layers_views_refuses_a_bad_mask_or_tolerance() {
    use bevy_layered_ibr::fill::layer_inverse::fill_inverse_layers;
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    let placed: Vec<&[ReferenceView]> = env
        .layer_ids()
        .iter()
        .map(|&id| env.placed_views(id))
        .collect();
    let cam = novel_camera();
    let mut frame = Frame::new(W, H).unwrap();
    let short = vec![true; frame.len() - 1];
    let e = fill_inverse_layers(&mut frame, &short, &cam, &placed, 0.75).unwrap_err();
    assert!(e.to_string().contains("hole mask"), "{e}");
    let mask = vec![true; frame.len()];
    for tolerance in [-1.0, f64::NAN, f64::INFINITY] {
        let e = fill_inverse_layers(&mut frame, &mask, &cam, &placed, tolerance).unwrap_err();
        assert!(e.to_string().contains("tolerance"), "{tolerance}: {e}");
    }
    // A huge tolerance is searched a bounded ring away from the line: it returns.
    let stats = fill_inverse_layers(&mut frame, &mask, &cam, &placed, 1e12).unwrap();
    assert_eq!(stats.hole_pixels, frame.len());
    assert!(stats.filled > 0);
}

#[test]
fn the_fast_forward_fill_equals_the_plain_pass() {
    use bevy_layered_ibr::composite::LayerDrawing;
    use bevy_layered_ibr::fill::interlayer::{
        InterlayerScratch, fill_forward, fill_forward_reference,
    };
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    let views = [
        novel_camera(),
        wide_camera(),
        camera_at(
            DVec3::new(-0.3, 0.2, -0.4),
            DMat3::from_rotation_y(-2.0f64.to_radians()),
        ),
    ];
    let ids = env.layer_ids();
    let max = ids.iter().copied().max().unwrap() as usize;
    let drawings: Vec<&[LayerDrawing]> = (0..=max).map(|id| env.drawings(id as LayerId)).collect();
    // One scratch for every call: entries a call leaves must not leak into the next.
    let mut scratch = InterlayerScratch::default();
    let mut filled_any = 0;
    for cam in views {
        let mut s = ViewSettings {
            extend_unseen: false,
            ..settings(RenderMethod::Cached, InterlayerFill::Off)
        };
        s.render.completion = false;
        let mut r = EnvironmentRenderer::new();
        let out = r.render(&env, &cam, W, H, &s).unwrap();
        let holes: Vec<bool> = (0..out.frame.len())
            .map(|i| out.holes.kind(i) == Some(HoleKind::Interlayer) && !out.frame.is_covered(i))
            .collect();
        // The same with every fifth covered pixel marked too: those keep their sample unless a
        // nearer one arrives (the ceiling).
        let with_covered: Vec<bool> = (0..out.frame.len())
            .map(|i| holes[i] || (out.frame.is_covered(i) && i % 5 == 0))
            .collect();
        for mask in [&holes, &with_covered] {
            for serial in [false, true] {
                let turn = PoolTurn::take();
                turn.set_serial(serial);
                let (mut a, mut b) = (out.frame.clone(), out.frame.clone());
                let sa = fill_forward(&mut a, mask, &cam, env.composite(), &drawings, &mut scratch);
                drop(turn);
                let sa = sa.unwrap();
                let sb =
                    fill_forward_reference(&mut b, mask, &cam, env.composite(), &drawings).unwrap();
                assert!(a == b, "serial {serial}");
                assert_eq!(sa, sb);
                filled_any += sa.filled;
            }
        }
    }
    assert!(filled_any > 100, "{filled_any}");
}

#[test]
fn inverse_mappings_hold_when_the_view_moves_along_its_axis() {
    // Moving along the optical axis changes every depth a lot (by 2 units against depths of 5
    // to 10): the search must bound the epipolar line by the layers' depths in the view, not
    // in their reference views.
    let scene = standard_scene();
    let env = build(&scene, &reference_cameras());
    for z in [-2.0, 2.0] {
        let cam = camera_at(DVec3::new(0.1, -0.4, z), DMat3::IDENTITY);
        let truth = scene.cast(&cam, W, H, |_| true).unwrap();
        let inner = interior(&truth);
        let render = |fill| {
            let mut s = ViewSettings {
                extend_unseen: false,
                ..settings(RenderMethod::Cached, fill)
            };
            s.render.completion = false;
            let mut r = EnvironmentRenderer::new();
            r.render(&env, &cam, W, H, &s).unwrap();
            (
                r.output().frame.clone(),
                r.output().holes.clone(),
                r.stats(),
            )
        };
        let (fwd, holes, sf) = render(InterlayerFill::Forward);
        let (own, _, so) = render(InterlayerFill::InverseLayers);
        let (comp, _, sc) = render(InterlayerFill::Inverse);
        let region: Vec<bool> = (0..truth.len())
            .map(|i| holes.kind(i) == Some(HoleKind::Interlayer) && inner[i])
            .collect();
        let n = count(&region);
        assert!(n > 80, "z {z}: {n} interlayer pixels to score");
        let pf = psnr(&colors(&fwd), &truth.color, Some(&region)).unwrap();
        let po = psnr(&colors(&own), &truth.color, Some(&region)).unwrap();
        eprintln!(
            "z {z}: {n} interlayer pixels, forward {pf:.2} dB ({} filled), inverse into the \
             layers' views {po:.2} dB ({} filled)",
            sf.interlayer.filled, so.interlayer.filled
        );
        let pc = psnr(&colors(&comp), &truth.color, Some(&region)).unwrap();
        eprintln!(
            "z {z}: inverse into the composite {pc:.2} dB ({} filled)",
            sc.interlayer.filled
        );
        assert!(po > pf - 1.0, "z {z}: {po} dB against {pf} dB");
        assert!(so.interlayer.filled >= sf.interlayer.filled, "z {z}");
        // The composite's search bounds its lines by view depths too (a bound by the
        // drawings' reference depths scored 20.4 dB here).
        assert!(
            pc > pf - 1.0,
            "z {z}: composite inverse {pc} dB against {pf} dB"
        );
    }
}
