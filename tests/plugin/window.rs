//! The examples in a real window (Xvfb with Mesa's software Vulkan): the viewer's screenshot must
//! show what the library renders headless for the same view, and the game example must show the
//! view in its UI panel.
//!
//! Needs `xvfb-run` (Debian: xvfb xauth mesa-vulkan-drivers libvulkan1 and the X client
//! libraries; `.ci/run` installs them) or a running X server (`DISPLAY`). Without either the test
//! says so and passes, except under CI (`CI=true`), where it must run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::plugin::{IbrView, transform_from_camera_pose};
use bevy_layered_ibr::scene::SceneDescription;
use bevy_layered_ibr::view::{EnvironmentRenderer, ViewSettings};

const SIZE: (u32, u32) = (640, 480);
/// A camera-path frame away from the reference viewpoints, so the view really moved.
const PATH_FRAME: u32 = 5;

fn on_path(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(program).is_file()))
}

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Builds an example (a no-op when it is fresh) and returns its path.
fn example_binary(name: &str) -> PathBuf {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .args(["build", "--release", "--example", name])
        .current_dir(manifest())
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building the {name} example failed");
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest().join("target"));
    let target = if target.is_absolute() {
        target
    } else {
        manifest().join(target)
    };
    let exe = target
        .join("release")
        .join("examples")
        .join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(exe.is_file(), "no {name} binary at {}", exe.display());
    exe
}

fn scene_path() -> PathBuf {
    let multi = manifest().join("assets/multilayer.ron");
    if multi.exists() {
        multi
    } else {
        manifest().join("assets/motorcycle.ron")
    }
}

/// What the library renders for the viewer's view: the scene built from its file, the camera of
/// path frame `PATH_FRAME` at `SIZE`, passed through the same `Transform` as in the viewer.
fn headless_rgb(scene: &Path) -> Vec<u8> {
    let desc = SceneDescription::load(scene).unwrap();
    let built = desc.build_environment().unwrap();
    let env = &built.environment;
    let bg_k = env.reference_cameras()[0].intrinsics;
    let path = &desc.camera_path;
    let size = path.output_size(env.reference_size(), Some(SIZE));
    let k = path.intrinsics_for(size, &bg_k, env.reference_size());
    let output = desc.output_settings();
    let settings = ViewSettings {
        render: output.render,
        ..ViewSettings::default()
    };
    let camera = IbrView::new(k, size.0, size.1)
        .camera(&transform_from_camera_pose(&path.pose_at(PATH_FRAME)))
        .unwrap();
    let mut r = EnvironmentRenderer::new();
    let out = r.render(env, &camera, size.0, size.1, &settings).unwrap();
    out.frame
        .to_rgba8(output.background)
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect()
}

/// Whether a window can be opened; `false` (after saying why) when the test must be skipped.
fn window_available(test: &str) -> Option<bool> {
    let xvfb = on_path("xvfb-run");
    if !xvfb && std::env::var_os("DISPLAY").is_none() {
        let ci = std::env::var("CI").is_ok_and(|v| v == "true");
        assert!(
            !ci,
            "CI must run the window tests: install xvfb xauth mesa-vulkan-drivers libvulkan1"
        );
        eprintln!(
            "SKIPPED {test}: no xvfb-run and no DISPLAY \
             (install xvfb xauth mesa-vulkan-drivers libvulkan1 to run it)"
        );
        return None;
    }
    Some(xvfb)
}

/// One window test at a time: `xvfb-run -a` started twice at once can pick the same display.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs an example binary in a window (under Xvfb when `xvfb`), waiting at most 180 s; returns
/// its output, failing the test if it fails.
fn run_in_window(exe: &Path, args: &[String], xvfb: bool, dir: &Path) -> String {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let runtime = dir.join("xdg");
    std::fs::create_dir_all(&runtime).unwrap();
    let mut cmd = if xvfb {
        let mut c = Command::new("xvfb-run");
        c.args(["-a", "-s", "-screen 0 1280x720x24"]).arg(exe);
        c
    } else {
        Command::new(exe)
    };
    cmd.args(args)
        .env("WGPU_BACKEND", "vulkan")
        .env("XDG_RUNTIME_DIR", &runtime)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("the example starts");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(180) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{} did not exit within 180 s:\n{}",
                exe.display(),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().unwrap();
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        status.success(),
        "{} failed ({status}):\n{log}",
        exe.display()
    );
    log
}

/// Standard deviation of the luma of packed RGB pixels.
fn std_dev(rgb: &[u8]) -> f64 {
    let luma: Vec<f64> = rgb
        .chunks_exact(3)
        .map(|p| 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64)
        .collect();
    let mean = luma.iter().sum::<f64>() / luma.len() as f64;
    (luma.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / luma.len() as f64).sqrt()
}

#[test]
fn viewer_screenshot_matches_the_headless_render() {
    let Some(xvfb) = window_available("viewer_screenshot_matches_the_headless_render") else {
        return;
    };
    let exe = example_binary("viewer");
    let scene = scene_path();
    let dir = std::env::temp_dir().join(format!("ibr-viewer-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let shot = dir.join("shot.png");
    let args: Vec<String> = vec![
        scene.to_string_lossy().into_owned(),
        "--size".into(),
        format!("{}x{}", SIZE.0, SIZE.1),
        "--frame".into(),
        PATH_FRAME.to_string(),
        "--no-hud".into(),
        "--screenshot".into(),
        shot.to_string_lossy().into_owned(),
        "--exit-after".into(),
        "5".into(),
    ];
    let log = run_in_window(&exe, &args, xvfb, &dir);
    assert!(shot.is_file(), "no screenshot:\n{log}");

    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), SIZE, "the window has another size");
    let got = img.into_raw();
    let want = headless_rgb(&scene);

    // Not blank: a real picture with contrast.
    let sd = std_dev(&got);
    assert!(sd > 20.0, "the screenshot is nearly uniform (std {sd})");
    // Close to the library's render: the display path only rounds (sRGB texture to an sRGB
    // surface), and layer poses pass through f32 transforms.
    let rgba =
        |v: &[u8]| -> Vec<[u8; 4]> { v.chunks_exact(3).map(|c| [c[0], c[1], c[2], 255]).collect() };
    let p = psnr(&rgba(&got), &rgba(&want), None).unwrap();
    let close = got
        .chunks_exact(3)
        .zip(want.chunks_exact(3))
        .filter(|(a, b)| a.iter().zip(b.iter()).all(|(x, y)| x.abs_diff(*y) <= 3))
        .count();
    let fraction = close as f64 / (SIZE.0 * SIZE.1) as f64;
    eprintln!(
        "viewer screenshot vs headless: PSNR {p:.1} dB, {:.2}% within 3 levels",
        fraction * 100.0
    );
    assert!(p > 45.0, "PSNR {p:.1} dB");
    assert!(
        fraction > 0.995,
        "only {:.2}% of pixels agree",
        fraction * 100.0
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn embed_example_shows_the_view_in_its_panel() {
    let Some(xvfb) = window_available("embed_example_shows_the_view_in_its_panel") else {
        return;
    };
    let exe = example_binary("embed");
    let dir = std::env::temp_dir().join(format!("ibr-embed-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let shot = dir.join("embed.png");
    let args = vec![
        "--exit-after".to_string(),
        "10".into(),
        "--screenshot".into(),
        shot.to_string_lossy().into_owned(),
    ];
    let log = run_in_window(&exe, &args, xvfb, &dir);
    let img = image::open(&shot)
        .unwrap_or_else(|e| panic!("no screenshot ({e}):\n{log}"))
        .to_rgb8();
    // The panel (top right) shows a photograph; the game area below it is the flat clear colour
    // with two sprites.
    let (w, h) = img.dimensions();
    assert_eq!((w, h), (1000, 600), "the window has another size");
    let crop = |x0: u32, y0: u32, x1: u32, y1: u32| -> Vec<u8> {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .flat_map(|(x, y)| img.get_pixel(x, y).0)
            .collect()
    };
    let panel = crop(w - 370, 60, w - 30, 280);
    let sky = crop(50, 100, 400, 300);
    assert!(std_dev(&panel) > 25.0, "the IBR panel is blank:\n{log}");
    assert!(
        std_dev(&sky) < 2.0,
        "the game area is not the clear colour (std {}, {}x{} screenshot at {})",
        std_dev(&sky),
        img.width(),
        img.height(),
        shot.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
