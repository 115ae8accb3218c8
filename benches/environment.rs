//! The multi-layer environment: the paper's 12-layer experiment (Figure 7: 0.30 s a frame with
//! the cached composite against 0.35 s layer by layer), its two interlayer fills (Figure 4: 2.5
//! against 0.9 frames/s at 320x240), and the cost of moving one layer.
//!
//! ```sh
//! cargo bench --bench environment -- --warm-up-time 1 --measurement-time 3
//! ```
//!
//! - `twelve layers 1280x720/{cached,direct}`: `assets/twelve_layers.ron` (the Motorcycle pair,
//!   741x500, and eleven cut-outs) rendered into a 1280x720 view from the side view of its path,
//!   intralayer (EWA) and interlayer (forward mapping) holes filled; both methods in one run.
//!   `cached` transfers the composite pair once and fills the interlayer holes from the layers;
//!   `direct` is the paper's layer-by-layer method: each layer rendered alone (transfer,
//!   classification, EWA) over the rectangle of the view it can reach, the layers merged by
//!   depth, the merged view's remaining holes classified. The background covers the whole
//!   view and costs in `direct` about what the whole of `cached` does; the eleven cut-outs add
//!   about a tenth of the view's pixels (`layer_pixels` in the printed stats), so the two
//!   methods cost about the same here, as in the paper (0.30 s against 0.35 s).
//! - `twelve layers 1280x720, cut-outs 3x/{cached,direct}`: the same with every cut-out three
//!   times as large about its own centre, so that the layers cover and hide much more of the
//!   view (about twice the view's pixels rendered by `direct`): where the composite pays.
//! - `twelve layers 1280x720 direct parts/...`: where `direct`'s time goes: the background
//!   alone over the whole view, the classification of the merged view, and (for comparison)
//!   an empty render, which the direct method avoids.
//! - `interlayer 320x240/{forward,inverse}`: the same scene into a 320x240 view, cached, with
//!   each interlayer method.
//! - `twelve layers 1280x720 references/{cached,direct}`: the same twelve layers with the
//!   background at 1280x720 (the Motorcycle rendered into two 1280x720 reference cameras, the
//!   cut-outs' focal lengths scaled alike), viewed at 1280x720 from the side view; and its
//!   `direct parts`.
//! - `move one layer 1280x720/...`: in that environment one cut-out moves and the environment is
//!   updated (that layer redrawn into both references, the composite re-merged).

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;

use bevy_layered_ibr::composite::{Environment, LayerSource};
use bevy_layered_ibr::holes::{HoleMap, classify};
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::scene::{LayerSourceDescription, SceneDescription};
use bevy_layered_ibr::view::{EnvironmentRenderer, InterlayerFill, RenderMethod, ViewSettings};
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::*;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::{DQuat, DVec3};

fn scene() -> SceneDescription {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/twelve_layers.ron");
    SceneDescription::load(path).unwrap()
}

/// The virtual camera of path frame `f` with intrinsics for a `w x h` view.
fn camera(scene: &SceneDescription, env: &Environment, f: u32, w: u32, h: u32) -> Camera {
    let bg = env.reference_cameras()[0];
    let k = scene
        .camera_path
        .intrinsics_for((w, h), &bg.intrinsics, env.reference_size());
    Camera::new(k, scene.camera_path.pose_at(f).compose(&bg.pose))
}

/// The side view of the twelve-layer path (its second keyframe).
const SIDE_VIEW: u32 = 10;

/// Where the direct method's time goes: the background layer rendered alone over the whole view
/// (the transfer, classification and EWA fill the cached method does once for all layers), and
/// the classification of the merged view. The rest of `direct` is the eleven cut-outs over their
/// footprints, the merges and the outline checks. (`empty render`: what resetting the output by
/// rendering nothing would cost, most of it classifying an empty view.)
fn direct_parts(c: &mut Criterion, env: &Environment, cam: &Camera, w: u32, h: u32, name: &str) {
    let mut group = c.benchmark_group(name);
    group.throughput(Throughput::Elements((w * h) as u64));
    let refs: Vec<&ReferenceView> = env.placed_views(0).iter().collect();
    let settings = RenderSettings::default();
    let mut r = ViewRenderer::new();
    group.bench_function("background alone", |b| {
        b.iter(|| black_box(r.render(&refs, cam, w, h, &settings).unwrap().stats))
    });
    let off = RenderSettings {
        intralayer_fill: false,
        ..settings
    };
    group.bench_function("empty render", |b| {
        b.iter(|| black_box(r.render_with_maps(&[], &[], w, h, &off).unwrap().stats))
    });
    let mut direct = EnvironmentRenderer::new();
    let s = ViewSettings {
        method: RenderMethod::Direct,
        extend_unseen: false,
        ..ViewSettings::default()
    };
    let merged = direct.render(env, cam, w, h, &s).unwrap().frame.clone();
    let mut holes = HoleMap::new();
    group.bench_function("classify merged", |b| {
        b.iter(|| {
            classify(&merged, &mut holes);
            black_box(holes.counts())
        })
    });
    group.finish();
}

/// Group `name`: the cached and the direct method rendering `env` from `cam` into a `w x h`
/// view with the default settings (forward interlayer fill), their stats printed once.
fn cached_vs_direct(
    c: &mut Criterion,
    name: &str,
    env: &Environment,
    cam: &Camera,
    w: u32,
    h: u32,
) {
    let mut group = c.benchmark_group(name);
    group.throughput(Throughput::Elements((w * h) as u64));
    for method in [RenderMethod::Cached, RenderMethod::Direct] {
        let settings = ViewSettings {
            method,
            ..ViewSettings::default()
        };
        let mut r = EnvironmentRenderer::new();
        r.render(env, cam, w, h, &settings).unwrap();
        eprintln!("{name}, {method:?}: {:?}", r.stats());
        let id = format!("{method:?}").to_lowercase();
        group.bench_function(id, |b| {
            b.iter(|| {
                r.render(env, cam, w, h, &settings).unwrap();
                black_box(r.output().frame.color[0])
            })
        });
    }
    group.finish();
}

fn twelve_layers(c: &mut Criterion) {
    let scene = scene();
    let built = scene.build_environment().unwrap();
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    let env = built.environment;
    assert_eq!(env.layer_ids().len(), 12);

    let (w, h) = (1280, 720);
    let cam = camera(&scene, &env, SIDE_VIEW, w, h);
    cached_vs_direct(c, "twelve layers 1280x720", &env, &cam, w, h);
    direct_parts(c, &env, &cam, w, h, "twelve layers 1280x720 direct parts");

    // The same twelve layers with every cut-out three times as large (scaled about its own
    // centre, which stays where it was): now the cut-outs cover much of the view and hide much
    // of each other and of the background, the case the paper made the composite for ("a
    // complete rendering of all of the other layers is undesirable, since most of their pixels
    // will be overwritten").
    let mut large = scene.build_environment().unwrap().environment;
    for (i, id) in large.layer_ids().into_iter().enumerate().skip(1) {
        let LayerSourceDescription::CutOut(desc) = &scene.layers[i].source else {
            continue;
        };
        let p = large.placement(id).unwrap();
        // The cut-out's centre in its own frame: on its camera's axis at its depth.
        let centre = DVec3::new(0.0, 0.0, desc.depth);
        let scale = p.scale * 3.0;
        let translation = p.transform_point(centre) - scale * (p.rotation * centre);
        large
            .set_placement(
                id,
                Placement {
                    scale,
                    translation,
                    ..p
                },
            )
            .unwrap();
    }
    let report = large.update();
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    cached_vs_direct(c, "twelve layers 1280x720, cut-outs 3x", &large, &cam, w, h);

    let (w, h) = (320, 240);
    let cam = camera(&scene, &env, SIDE_VIEW, w, h);
    let mut group = c.benchmark_group("interlayer 320x240");
    group.throughput(Throughput::Elements((w * h) as u64));
    for fill in [InterlayerFill::Forward, InterlayerFill::Inverse] {
        let settings = ViewSettings {
            interlayer: fill,
            ..ViewSettings::default()
        };
        let mut r = EnvironmentRenderer::new();
        r.render(&env, &cam, w, h, &settings).unwrap();
        eprintln!("{fill:?}: {:?}", r.stats());
        let name = format!("{fill:?}").to_lowercase();
        group.bench_function(name, |b| {
            b.iter(|| {
                r.render(&env, &cam, w, h, &settings).unwrap();
                black_box(r.output().frame.color[0])
            })
        });
    }
    group.finish();
}

/// The twelve-layer scene with its background re-rendered at 1280x720: the Motorcycle views
/// transferred into two 1280x720 cameras at the reference poses (EWA-filled), and the cut-outs'
/// focal lengths scaled alike so that they keep their size in the view.
fn environment_1280x720(scene: &SceneDescription) -> Environment {
    let (w, h) = (1280u32, 720u32);
    let small = scene.build_layer(0).unwrap().views;
    let (sw, sh) = (small[0].frame.width(), small[0].frame.height());
    let (sx, sy) = (w as f64 / sw as f64, h as f64 / sh as f64);
    let refs: Vec<&ReferenceView> = small.iter().collect();
    let mut renderer = ViewRenderer::new();
    let views: Vec<ReferenceView> = small
        .iter()
        .map(|v| {
            let cam = Camera::new(v.camera.intrinsics.scaled(sx, sy), v.camera.pose);
            let out = renderer
                .render(&refs, &cam, w, h, &RenderSettings::default())
                .unwrap();
            ReferenceView::new(cam, out.frame.clone()).unwrap()
        })
        .collect();
    let mut env = Environment::new("motorcycle 1280x720", LayerSource::views(views)).unwrap();
    let bg_focal = scene.background_focal().unwrap();
    for (i, layer) in scene.layers.iter().enumerate().skip(1) {
        let LayerSourceDescription::CutOut(desc) = &layer.source else {
            continue;
        };
        let mut cutout = scene.load_cutout(i).unwrap();
        cutout.focal = desc.focal.unwrap_or(bg_focal) * sx.min(sy);
        env.add_layer(
            layer.name.clone(),
            LayerSource::CutOut(Arc::new(cutout)),
            layer.placement().unwrap(),
        )
        .unwrap();
    }
    let report = env.update();
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    env
}

fn move_one_layer(c: &mut Criterion) {
    let scene = scene();
    let mut env = environment_1280x720(&scene);
    assert_eq!(env.reference_size(), (1280, 720));

    // First the views of this environment: references and view both 1280x720, so that the
    // view is not a 1.7x magnification of the references as above.
    let (w, h) = (1280, 720);
    let cam = camera(&scene, &env, SIDE_VIEW, w, h);
    cached_vs_direct(c, "twelve layers 1280x720 references", &env, &cam, w, h);
    direct_parts(
        c,
        &env,
        &cam,
        w,
        h,
        "twelve layers 1280x720 references direct parts",
    );

    let mut group = c.benchmark_group("move one layer 1280x720");
    // The largest cut-out (the cat, about 140x130 pixels in the 1280x720 references) and a
    // small one (a coin, about 90x90).
    for name in ["chelsea", "coin 02"] {
        let id = env
            .layer_ids()
            .into_iter()
            .find(|&l| env.layer_name(l) == Some(name))
            .unwrap();
        let home = env.placement(id).unwrap();
        let nudged = Placement {
            translation: home.translation + DVec3::new(0.02, -0.01, 0.0),
            rotation: home.rotation * glam::DMat3::from_quat(DQuat::from_rotation_y(0.05)),
            ..home
        };
        let draws = env.draw_count(0);
        let mut flip = false;
        group.bench_function(format!("{name}: redraw + merge"), |b| {
            b.iter(|| {
                flip = !flip;
                env.set_placement(id, if flip { nudged } else { home })
                    .unwrap();
                let report = env.update();
                debug_assert_eq!(report.redrawn, vec![id]);
                black_box(report.merged)
            })
        });
        // Counted, not timed: the move redrew only that layer.
        assert_eq!(env.draw_count(0), draws);
    }
    group.finish();
}

criterion_group!(benches, twelve_layers, move_one_layer);
criterion_main!(benches);
