//! The live viewer in a real window (Xvfb with Mesa's software Vulkan): its screenshot must show
//! what the library renders headless for the same view.
//!
//! Needs `xvfb-run` (Debian: xvfb xauth mesa-vulkan-drivers libvulkan1 and the X client
//! libraries; `.ci/run` installs them) or a running X server (`DISPLAY`). Without either the test
//! says so and passes, except under CI (`CI=true`), where it must run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bevy_layered_ibr::environment::{EnvironmentRenderer, ViewSettings};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::plugin::{IbrView, transform_from_camera_pose};
use bevy_layered_ibr::scene::SceneDescription;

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

/// Builds the viewer example (a no-op when it is fresh) and returns its path.
fn viewer_binary() -> PathBuf {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .args(["build", "--release", "--example", "viewer"])
        .current_dir(manifest())
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building the viewer failed");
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
        .join(format!("viewer{}", std::env::consts::EXE_SUFFIX));
    assert!(exe.is_file(), "no viewer binary at {}", exe.display());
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

#[test]
fn viewer_screenshot_matches_the_headless_render() {
    let xvfb = on_path("xvfb-run");
    if !xvfb && std::env::var_os("DISPLAY").is_none() {
        let ci = std::env::var("CI").is_ok_and(|v| v == "true");
        assert!(
            !ci,
            "CI must run the window test: install xvfb xauth mesa-vulkan-drivers libvulkan1"
        );
        eprintln!(
            "SKIPPED viewer_screenshot_matches_the_headless_render: no xvfb-run and no DISPLAY \
             (install xvfb xauth mesa-vulkan-drivers libvulkan1 to run it)"
        );
        return;
    }
    let exe = viewer_binary();
    let scene = scene_path();
    let dir = std::env::temp_dir().join(format!("ibr-viewer-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let shot = dir.join("shot.png");
    let runtime = dir.join("xdg");
    std::fs::create_dir_all(&runtime).unwrap();

    let viewer_args: Vec<String> = vec![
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
    let mut cmd = if xvfb {
        let mut c = Command::new("xvfb-run");
        c.args(["-a", "-s", "-screen 0 1280x720x24"]).arg(&exe);
        c
    } else {
        Command::new(&exe)
    };
    cmd.args(&viewer_args)
        .env("WGPU_BACKEND", "vulkan")
        .env("XDG_RUNTIME_DIR", &runtime)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("the viewer starts");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(180) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "the viewer did not exit within 180 s:\n{}",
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
    assert!(status.success(), "the viewer failed ({status}):\n{log}");
    assert!(shot.is_file(), "no screenshot:\n{log}");

    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), SIZE, "the window has another size");
    let got = img.into_raw();
    let want = headless_rgb(&scene);

    // Not blank: a real picture with contrast.
    let mean = got.iter().map(|&v| v as f64).sum::<f64>() / got.len() as f64;
    let var = got.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / got.len() as f64;
    assert!(
        var.sqrt() > 20.0,
        "the screenshot is nearly uniform (std {})",
        var.sqrt()
    );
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
