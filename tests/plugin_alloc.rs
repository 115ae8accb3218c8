//! Steady-state frames allocate no image-sized buffer: the transfer and fill reuse the view's
//! buffers and the image is written in place. Counted with a global allocator around the
//! plugin's view rendering (transfer, hole classification, EWA and interlayer fill, upload).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use bevy::ecs::schedule::SingleThreadedExecutor;
use bevy::prelude::*;
use bevy_layered_ibr::plugin::*;

struct Counting;

static ON: AtomicBool = AtomicBool::new(false);
static COUNT: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);
static LARGEST: AtomicUsize = AtomicUsize::new(0);

fn record(size: usize) {
    if ON.load(Ordering::Relaxed) {
        COUNT.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(size, Ordering::Relaxed);
        LARGEST.fetch_max(size, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; the counters have no effect on the memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const W: u32 = 1280;
const H: u32 = 720;

fn start_counting() {
    COUNT.store(0, Ordering::Relaxed);
    BYTES.store(0, Ordering::Relaxed);
    LARGEST.store(0, Ordering::Relaxed);
    ON.store(true, Ordering::Relaxed);
}

fn stop_counting() {
    ON.store(false, Ordering::Relaxed);
}

#[test]
fn steady_frames_allocate_no_image_buffers() {
    steady_frames_of("motorcycle.ron");
}

/// The multi-layer scene adds the interlayer path (crack estimates, forward fill).
#[test]
fn steady_multilayer_frames_allocate_no_image_buffers() {
    steady_frames_of("multilayer.ron");
}

/// The counters are global: one measured app at a time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn steady_frames_of(file: &str) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut app = testing::headless_app(concat!(env!("CARGO_MANIFEST_DIR"), "/assets"));
    // One thread runs PostUpdate, so that between the two markers only the view rendering runs.
    app.edit_schedule(PostUpdate, |s| {
        s.set_executor(SingleThreadedExecutor::new());
    });
    app.add_systems(
        PostUpdate,
        (
            start_counting
                .after(IbrSystems::RebuildComposite)
                .before(IbrSystems::RenderViews),
            stop_counting
                .after(IbrSystems::RenderViews)
                .before(IbrSystems::Diagnostics),
        ),
    );
    let scene = testing::spawn_scene(&mut app, file, Duration::from_secs(20))
        .unwrap()
        .entity;
    let handle = app.world().get::<IbrScene>(scene).unwrap().0.clone();
    let (view, transform) = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .expect("the scene loaded")
        .view(Some((W, H)), 0)
        .unwrap();
    let view = app.world_mut().spawn((view, transform)).id();
    // The camera moves every frame, so each frame is a new transfer and fill. A first pass over
    // the path lets buffers that depend on the content (hole lists, fill queues) grow to what
    // these views need; the second pass is measured.
    let frames = 8;
    let measure = |app: &mut App| {
        let (mut count, mut bytes, mut largest) = (0, 0, 0);
        for i in 0..frames {
            app.world_mut()
                .get_mut::<Transform>(view)
                .unwrap()
                .translation
                .x = 0.01 * i as f32;
            app.update();
            let c = COUNT.load(Ordering::Relaxed);
            let b = BYTES.load(Ordering::Relaxed);
            let l = LARGEST.load(Ordering::Relaxed);
            count += c;
            bytes += b;
            largest = largest.max(l);
        }
        (count, bytes, largest)
    };
    measure(&mut app);
    let (count, bytes, largest) = measure(&mut app);
    let out = app.world().get::<IbrViewOutput>(view).unwrap();
    assert!(out.error.is_none());
    assert_eq!(app.world().resource::<IbrStats>().frame.views, 1);
    let frame_bytes = (W * H) as usize * 4;
    eprintln!(
        "{file}: render+upload of a {W}x{H} view: {} allocations, {} bytes per frame (largest {largest})",
        count / frames,
        bytes / frames
    );
    // An image-sized buffer (a colour, depth or layer plane, the image bytes) is at least
    // `W * H * 2` bytes; nothing near that size may be allocated in a steady frame. What is left
    // is the task pool's per-call bookkeeping (spawned row tasks, their queue blocks of 8 KiB) and
    // the renderer's list of reference views.
    assert!(
        largest <= 16 * 1024,
        "a {largest}-byte allocation in a steady frame"
    );
    assert!(
        bytes / frames < frame_bytes / 16,
        "{} bytes per frame",
        bytes / frames
    );
    assert!(
        count / frames < 500,
        "{} allocations per frame",
        count / frames
    );
}
