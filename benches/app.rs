//! The whole Bevy app, headless (MinimalPlugins + the plugin), rendering the bundled multi-layer
//! scene into one 1280x720 view every frame: the frame time, its transfer+fill and upload parts,
//! a frame where one layer moves (its redraw and the merge), and the allocations of a frame.
//!
//! `cargo bench --bench app`. The app gives the compute pool every core
//! (`ibr_task_pool_options`, as the examples do); with `IBR_BENCH_DEFAULT_POOLS=1` it keeps
//! Bevy's default pool sizes instead (one compute thread on a 2-core machine).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use bevy::asset::AssetPlugin;
use bevy::image::ImagePlugin;
use bevy::prelude::*;
use bevy_layered_ibr::plugin::*;
use criterion::{Criterion, criterion_group, criterion_main};

struct Counting;
static ON: AtomicBool = AtomicBool::new(false);
static COUNT: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; the counters have no effect on the memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ON.load(Ordering::Relaxed) {
            COUNT.fetch_add(1, Ordering::Relaxed);
            BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ON.load(Ordering::Relaxed) {
            COUNT.fetch_add(1, Ordering::Relaxed);
            BYTES.fetch_add(new_size, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const SIZE: (u32, u32) = (1280, 720);

fn scene_file() -> &'static str {
    let multi = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/multilayer.ron");
    if std::path::Path::new(multi).exists() {
        "multilayer.ron"
    } else {
        "motorcycle.ron"
    }
}

/// The app with the scene loaded, its layers spawned and one view of `size` (`None`: the scene's
/// own output size); returns the view.
fn build_app(size: Option<(u32, u32)>) -> (App, Entity) {
    let mut app = App::new();
    let pools = if std::env::var_os("IBR_BENCH_DEFAULT_POOLS").is_some() {
        TaskPoolOptions::default()
    } else {
        ibr_task_pool_options()
    };
    app.add_plugins((
        MinimalPlugins.set(TaskPoolPlugin {
            task_pool_options: pools,
        }),
        AssetPlugin {
            file_path: concat!(env!("CARGO_MANIFEST_DIR"), "/assets").into(),
            ..Default::default()
        },
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin::default());
    app.update();
    let handle: Handle<IbrSceneAsset> = app.world().resource::<AssetServer>().load(scene_file());
    let scene = app.world_mut().spawn(IbrScene(handle.clone())).id();
    for _ in 0..3000 {
        app.update();
        if app.world().get::<IbrSceneSpawned>(scene).is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (view, transform) = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .expect("the scene loads")
        .view(size, 3)
        .expect("the background loads");
    let view = app.world_mut().spawn((view, transform)).id();
    for _ in 0..3 {
        app.update();
    }
    (app, view)
}

/// Moves the view a little (every frame is a new transfer) and runs one frame.
fn frame(app: &mut App, view: Entity, i: u64) {
    let x = 0.002 * (i % 16) as f32;
    app.world_mut()
        .get_mut::<Transform>(view)
        .unwrap()
        .translation
        .x = x;
    app.update();
}

fn bench(c: &mut Criterion) {
    let (mut app, view) = build_app(Some(SIZE));
    let mut g = c.benchmark_group("app");
    g.sample_size(20).measurement_time(Duration::from_secs(12));
    let mut i = 0;
    g.bench_function("frame_1280x720", |b| {
        b.iter(|| {
            i += 1;
            frame(&mut app, view, i);
        })
    });
    // The stages, as the plugin measures them in `IbrStats`, over the same frames.
    g.bench_function("frame_1280x720/transfer_fill", |b| {
        b.iter_custom(|n| {
            let mut t = Duration::ZERO;
            for _ in 0..n {
                i += 1;
                frame(&mut app, view, i);
                t += app.world().resource::<IbrStats>().frame.render;
            }
            t
        })
    });
    g.bench_function("frame_1280x720/upload", |b| {
        b.iter_custom(|n| {
            let mut t = Duration::ZERO;
            for _ in 0..n {
                i += 1;
                frame(&mut app, view, i);
                t += app.world().resource::<IbrStats>().frame.upload;
            }
            t
        })
    });
    // A game moves one layer every frame: that layer is redrawn into both reference views and
    // the composite merged again, then the view is rendered.
    let mover = {
        let mut q = app
            .world_mut()
            .query_filtered::<Entity, (With<IbrLayer>, Without<Background>)>();
        q.iter(app.world()).next()
    };
    if let Some(layer) = mover {
        let start = app.world().get::<Transform>(layer).copied().unwrap();
        g.bench_function("frame_1280x720_one_layer_moving", |b| {
            b.iter(|| {
                i += 1;
                let mut t = app.world_mut().get_mut::<Transform>(layer).unwrap();
                t.translation = start.translation + Vec3::X * 0.003 * (i % 8) as f32;
                frame(&mut app, view, i);
            })
        });
        g.bench_function("frame_1280x720_one_layer_moving/rebuild", |b| {
            b.iter_custom(|n| {
                let mut t = Duration::ZERO;
                for _ in 0..n {
                    i += 1;
                    let mut tr = app.world_mut().get_mut::<Transform>(layer).unwrap();
                    tr.translation = start.translation + Vec3::X * 0.003 * (i % 8) as f32;
                    frame(&mut app, view, i);
                    t += app.world().resource::<IbrStats>().frame.rebuild;
                }
                t
            })
        });
    }
    // For scale: the scene's own output size (the references' size), where no magnification
    // cracks open.
    let (mut native, native_view) = build_app(None);
    let (nw, nh) = {
        let v = native.world().get::<IbrView>(native_view).unwrap();
        (v.width, v.height)
    };
    g.bench_function(format!("frame_native_{nw}x{nh}"), |b| {
        b.iter(|| {
            i += 1;
            frame(&mut native, native_view, i);
        })
    });
    drop(native);
    g.finish();

    // Allocations of whole steady frames (the plugin's and Bevy's own schedule work).
    for _ in 0..16 {
        i += 1;
        frame(&mut app, view, i);
    }
    let frames = 16;
    COUNT.store(0, Ordering::Relaxed);
    BYTES.store(0, Ordering::Relaxed);
    ON.store(true, Ordering::Relaxed);
    for _ in 0..frames {
        i += 1;
        frame(&mut app, view, i);
    }
    ON.store(false, Ordering::Relaxed);
    let stats = app.world().resource::<IbrStats>();
    println!(
        "app frame {}x{} ({}): {} allocations, {} bytes per whole frame; last frame: transfer+fill {:.2} ms, upload {:.3} ms, holes {:?}",
        SIZE.0,
        SIZE.1,
        scene_file(),
        COUNT.load(Ordering::Relaxed) / frames,
        BYTES.load(Ordering::Relaxed) / frames,
        stats.frame.render.as_secs_f64() * 1e3,
        stats.frame.upload.as_secs_f64() * 1e3,
        stats.frame.holes,
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
