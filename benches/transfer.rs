//! Forward transfer and EWA fill for one layer at 320x240 and 1280x720.
//!
//! `cargo bench --bench transfer` prints the time per frame and, as throughput, megapixels of
//! the target view per second (criterion's `Melem/s`). Frames per second are `1 / time`.
//!
//! The layer is a textured wall with a box in front of it (a depth discontinuity, so there are
//! disocclusions as well as cracks), seen again after a small camera motion: 1.5 % of the depth
//! sideways and forward, half a degree of rotation. Reference and target are the same size.
//! The `1280x720 magnified` group renders the same motion with the focal length 1.7 times
//! longer (most of the view's pixels fall between the reference's samples), with the
//! transfer's splatted cells (the default) and without them (every crack to the EWA).

use std::hint::black_box;

use bevy_layered_ibr::fill::ewa::EwaFill;
use bevy_layered_ibr::holes::{HoleMap, classify};
use bevy_layered_ibr::transfer::{ForwardTransfer, TransferOrder};
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::*;
use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use glam::{DVec2, DVec3};

/// A procedural reference: depth 4 wall with a box at depth 2.8 in the middle, colour from the
/// pixel position.
fn reference(w: u32, h: u32) -> ReferenceView {
    let f = 0.9 * w as f64;
    let k = Intrinsics::new(f, DVec2::new(w as f64 / 2.0, h as f64 / 2.0));
    let mut frame = Frame::new(w, h).unwrap();
    for y in 0..h {
        for x in 0..w {
            let i = frame.index(x, y);
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            let in_box = (0.35..0.6).contains(&u) && (0.3..0.7).contains(&v);
            let z = if in_box { 2.8 } else { 4.0 + 0.5 * u };
            let s = (x as f32 * 0.31).sin() * (y as f32 * 0.23).cos();
            let t = ((x + 2 * y) as f32 * 0.11).sin();
            frame.color[i] = [
                (128.0 + 100.0 * s) as u8,
                (128.0 + 90.0 * t) as u8,
                if in_box { 220 } else { 60 },
                255,
            ];
            frame.depth[i] = z;
            frame.layer[i] = 0;
        }
    }
    ReferenceView::new(Camera::new(k, Pose::IDENTITY), frame).unwrap()
}

fn moved(view: &ReferenceView) -> Camera {
    let r = bevy_layered_ibr::camera::rotation(DVec3::new(0.3, 1.0, 0.1), 0.5f64.to_radians());
    let pose = Pose::from_center(r, DVec3::new(0.06, -0.03, 0.06));
    Camera::new(view.camera.intrinsics, pose)
}

fn bench(c: &mut Criterion) {
    for (w, h) in [(320u32, 240u32), (1280, 720)] {
        let view = reference(w, h);
        let cam = moved(&view);
        let map = TransferMap::new(&view.camera, &cam).unwrap();
        let settings = RenderSettings::default();
        let mut group = c.benchmark_group(format!("{w}x{h}"));
        group.throughput(Throughput::Elements((w * h) as u64));

        for (name, order) in [
            ("transfer (z-buffer)", TransferOrder::ZBuffer),
            ("transfer (painter)", TransferOrder::OcclusionCompatible),
        ] {
            let mut transfer = ForwardTransfer::new();
            let mut frame = Frame::new(w, h).unwrap();
            let ts = RenderSettings { order, ..settings }.transfer();

            group.bench_function(name, |b| {
                b.iter(|| {
                    transfer
                        .run(&mut frame, &[black_box(&view)], &[map], &ts)
                        .unwrap()
                })
            });
        }

        // The fill alone: the transferred frame and its hole map are prepared once; each
        // iteration fills a fresh copy of the frame.
        let mut transfer = ForwardTransfer::new();
        let mut frame = Frame::new(w, h).unwrap();
        transfer
            .run(&mut frame, &[&view], &[map], &settings.transfer())
            .unwrap();
        let mut holes = HoleMap::new();
        classify(&frame, &mut holes);
        let mut ewa = EwaFill::new();
        let stats = ewa
            .fill(
                &mut frame.clone(),
                &holes,
                &transfer,
                &[&view],
                &settings.ewa,
            )
            .unwrap();
        eprintln!("{w}x{h}: {:?}, EWA {stats:?}", holes.counts());
        group.bench_function("classify", |b| {
            b.iter(|| classify(black_box(&frame), &mut holes))
        });
        group.bench_function("EWA fill", |b| {
            b.iter_batched_ref(
                || frame.clone(),
                |f| {
                    ewa.fill(f, &holes, &transfer, &[&view], &settings.ewa)
                        .unwrap()
                },
                BatchSize::LargeInput,
            )
        });

        let mut renderer = ViewRenderer::new();
        group.bench_function("transfer+EWA (render)", |b| {
            b.iter(|| {
                renderer
                    .render(&[black_box(&view)], &cam, w, h, &settings)
                    .unwrap();
            })
        });
        group.finish();
    }
    let (w, h) = (1280u32, 720u32);
    let view = reference(w, h);
    let mut cam = moved(&view);
    cam.intrinsics.focal *= 1.7;
    let mut group = c.benchmark_group("1280x720 magnified 1.7x");
    group.throughput(Throughput::Elements((w * h) as u64));
    for (name, cells) in [("render (splat cells)", true), ("render (EWA only)", false)] {
        let settings = RenderSettings {
            splat_cells: cells,
            ..RenderSettings::default()
        };
        let mut renderer = ViewRenderer::new();
        let stats = renderer
            .render(&[&view], &cam, w, h, &settings)
            .unwrap()
            .stats;
        eprintln!("1280x720 magnified, {name}: {stats:?}");
        group.bench_function(name, |b| {
            b.iter(|| {
                renderer
                    .render(&[black_box(&view)], &cam, w, h, &settings)
                    .unwrap();
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
