//! 3-D and video layers: rasterizing a glTF model into the background's reference views, and
//! the cost of switching a video layer's frame.
//!
//! `cargo bench --bench raster` measures
//! - `raster/engine_2_views_1280x720`: Khronos' 2CylinderEngine (121 496 triangles, 84 657
//!   vertices once node instances are baked) drawn into two 1280x720 reference cameras, the
//!   work of redrawing a moved 3-D layer into the cached composite (vertex shading, setup,
//!   binning, banded rasterization);
//! - `raster/engine_masked_1280x720`: the same model drawn at 5 % of the pixels of one view
//!   (interlayer hole filling "at those pixels only");
//! - `raster/caffeine_2_views_1280x720`: the ball-and-stick molecule (20 288 triangles);
//! - `video/decode_frame_160x120` (a cache miss: PNG colour + 16-bit PNG depth read and turned
//!   into a reference view) and `video/cached_frame` (a hit), for the bundled spinning-box clip;
//! - `video/composite_rebuild_640x480`: an environment (a 640x480 background with two reference
//!   views, the clip as a video layer and a second layer) whose video layer moves to the next
//!   frame: the video layer is redrawn into both reference views and the composite re-merged
//!   (frames come from the clip's cache, so this is the rebuild alone).

use std::hint::black_box;
use std::path::Path;

use bevy_layered_ibr::composite::{Environment, LayerSource};
use bevy_layered_ibr::layer::model::{Model, ModelRenderer};
use bevy_layered_ibr::layer::video::VideoClip;
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::vision::*;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::{DMat3, DQuat, DVec3};

fn asset(rel: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets")
        .join(rel)
}

/// Two reference cameras 10 cm apart framing the model placed 2.5 radii in front of them.
fn setup(model: &Model, w: u32, h: u32) -> (Placement, [Camera; 2]) {
    let (centre, radius) = model.bounding_sphere();
    let s = 1.0 / radius;
    let rotation = DMat3::from_quat(DQuat::from_euler(glam::EulerRot::YXZ, 0.7, 0.4, 0.0));
    let placement = Placement {
        rotation,
        translation: DVec3::new(0.0, 0.0, 2.5) - s * (rotation * centre),
        scale: s,
    };
    let k = Intrinsics::from_fov(0.9, w, h);
    let cams = [
        Camera::new(k, Pose::IDENTITY),
        Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(-0.1, 0.0, 0.0))),
    ];
    (placement, cams)
}

/// A textured wall seen by two reference cameras 10 cm apart, the clip as layer 1 in front of
/// it, and a still frame of it as layer 2.
fn environment(clip: &VideoClip) -> Environment {
    let (w, h) = (640u32, 480u32);
    let k = Intrinsics::from_fov(0.9, w, h);
    let wall = |camera: Camera| {
        let mut f = Frame::new(w, h).unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = f.index(x, y);
                let world =
                    camera.back_project(glam::DVec2::new(x as f64 + 0.5, y as f64 + 0.5), 1.0);
                // The wall is the plane Z = 6 of the first camera.
                let ray = world - camera.center();
                let hit = camera.center() + ray * ((6.0 - camera.center().z) / ray.z);
                f.color[i] = [
                    (128.0 + 100.0 * (hit.x * 3.0).sin()) as u8,
                    (128.0 + 100.0 * (hit.y * 2.0).cos()) as u8,
                    90,
                    255,
                ];
                f.depth[i] = camera.depth_of(hit) as f32;
                f.layer[i] = 0;
            }
        }
        ReferenceView::new(camera, f).unwrap()
    };
    let cams = [
        Camera::new(k, Pose::IDENTITY),
        Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(-0.1, 0.0, 0.0))),
    ];
    let mut env = Environment::new("wall", LayerSource::views(cams.map(wall).to_vec())).unwrap();
    let front = Placement::new(DQuat::IDENTITY, DVec3::new(-0.5, 0.0, 3.5), 1.0);
    env.add_layer("video", LayerSource::Views(clip.frame(0).unwrap()), front)
        .unwrap();
    let side = Placement::new(DQuat::IDENTITY, DVec3::new(1.0, 0.2, 4.5), 1.0);
    env.add_layer("still", LayerSource::Views(clip.frame(12).unwrap()), side)
        .unwrap();
    let report = env.update();
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    env
}

fn bench(c: &mut Criterion) {
    let (w, h) = (1280u32, 720u32);
    let mut group = c.benchmark_group("raster");
    group.sample_size(20);
    for (name, file) in [
        ("engine", "models/2CylinderEngine.glb"),
        ("caffeine", "models/caffeine.glb"),
    ] {
        let model = Model::load(asset(file)).expect("bundled model");
        let (placement, cams) = setup(&model, w, h);
        let mut renderer = ModelRenderer::new();
        let mut frames = [Frame::new(w, h).unwrap(), Frame::new(w, h).unwrap()];
        group.throughput(Throughput::Elements(2 * model.triangle_count() as u64));
        group.bench_function(format!("{name}_2_views_1280x720"), |b| {
            b.iter(|| {
                for (cam, frame) in cams.iter().zip(frames.iter_mut()) {
                    renderer
                        .render(&model, cam, &placement, w, h, 1, frame)
                        .unwrap();
                }
                black_box(&frames);
            })
        });
        if name == "engine" {
            // Scattered 8x8 blocks over 5 % of the view, like interlayer holes.
            let mask: Vec<bool> = (0..(w * h) as usize)
                .map(|i| {
                    let (bx, by) = (i % w as usize / 8, i / w as usize / 8);
                    (bx * 7 + by * 13) % 20 == 0
                })
                .collect();
            let mut frame = Frame::new(w, h).unwrap();
            group.throughput(Throughput::Elements(model.triangle_count() as u64));
            group.bench_function("engine_masked_1280x720", |b| {
                b.iter(|| {
                    frame.clear();
                    renderer
                        .render_masked(&model, &cams[0], &placement, 1, &mask, &mut frame)
                        .unwrap();
                    black_box(&frame);
                })
            });
        }
    }
    group.finish();

    let clip = VideoClip::load(asset("video/spinning_box/clip.ron")).expect("bundled clip");
    let mut group = c.benchmark_group("video");
    let mut i = 0;
    group.bench_function("decode_frame_160x120", |b| {
        b.iter(|| {
            i = (i + 1) % clip.frame_count();
            black_box(clip.decode_frame(i).unwrap());
        })
    });
    clip.frame(3).unwrap();
    group.bench_function("cached_frame", |b| {
        b.iter(|| black_box(clip.frame(3).unwrap()))
    });

    let mut env = environment(&clip);
    clip.set_cache_capacity(clip.frame_count());
    let mut frame = 0;
    group.bench_function("composite_rebuild_640x480", |b| {
        b.iter(|| {
            frame = (frame + 1) % clip.frame_count();
            env.set_source(1, LayerSource::Views(clip.frame(frame).unwrap()))
                .unwrap();
            let report = env.update();
            assert_eq!(report.redrawn, vec![1]);
            black_box(env.composite());
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
