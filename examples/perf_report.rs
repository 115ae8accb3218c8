//! One-run performance report: every bundled scene along its camera path, split by stage, with
//! the ratios that make times from a shared machine comparable.
//!
//! ```sh
//! cargo run --release --example perf_report -- [--frames N] [--scene NAME]... [--no-ratios] [--out docs/perf.md]
//! ```
//!
//! `--scene` limits the table to the named scenes of `assets/` (file names, e.g.
//! `twelve_layers.ron`; the ratios are measured only when their scene is among them), and
//! `--no-ratios` leaves the ratio table out: with both, two builds of the library can be timed
//! alternately on one scene by a script (`tools/perf_alternate.sh`).
//!
//! For each scene of `assets/*.ron` at 1280x720 and 1920x1080 it renders the camera path (every
//! frame, or `N` frames evenly spaced along it) with the scene's own settings and prints, per
//! scene and size: the median and 95th-percentile frame time and frames/s, the median of each
//! stage (composite rebuild when one layer moves, transfer, classification, intralayer fill,
//! interlayer fill, models, extension, completion, upload), and the median hole pixels by kind
//! before filling. "Upload" is the copy of the frame into the RGBA bytes of an image, what the
//! Bevy plugin does each frame before Bevy sends the image to the GPU (not measured here).
//!
//! Ratios, measured in the same run on the same frames:
//! - the **floor**: a plain forward warp of the background's first reference view on one core
//!   (each pixel transferred with its depth by a full matrix product, a z-buffer test, the
//!   colour written; no fill, no second reference), written below without any of the
//!   library's kernels; every scene's frame time is also given as a multiple of it;
//! - cached composite against the direct layer-by-layer method;
//! - forward against inverse mapping for the interlayer fill;
//! - one thread against the whole compute pool, per stage ([`parallel::set_serial`]);
//! - the AVX2 copies of the kernels against their baseline copies
//!   ([`cpu::set_baseline_kernels`]; both give the same bits).
//!
//! Video layers show the scene's frame of the clip (the plugin plays clips; this report does
//! not). The machine (CPU, cores, load average before and after) is printed with the table,
//! which is also written to `docs/perf.md` (or `--out`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use bevy_layered_ibr::camera::Camera;
use bevy_layered_ibr::composite::Environment;
use bevy_layered_ibr::cpu;
use bevy_layered_ibr::frame::{Frame, NO_LAYER};
use bevy_layered_ibr::parallel;
use bevy_layered_ibr::scene::SceneDescription;
use bevy_layered_ibr::view::{
    EnvironmentRenderer, InterlayerFill, RenderMethod, StageTimes, ViewSettings,
};

const SIZES: [(u32, u32); 2] = [(1280, 720), (1920, 1080)];
/// The scene the ratios are measured on (the paper's Figure 7 experiment).
const RATIO_SCENE: &str = "twelve_layers.ron";

/// One-run performance report of every bundled scene (see the module docs).
#[derive(clap::Parser, Debug)]
#[command(name = "perf_report")]
struct Cli {
    /// Render N frames evenly spaced along each camera path (default: every frame).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    frames: Option<u32>,
    /// Where to write the markdown table (default: docs/perf.md of this crate).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Only these scenes of `assets/` (file name, e.g. `twelve_layers.ron`; repeatable).
    #[arg(long, value_name = "NAME")]
    scene: Vec<String>,
    /// Leave out the ratio table.
    #[arg(long)]
    no_ratios: bool,
}

fn main() -> ExitCode {
    let cli = <Cli as clap::Parser>::parse();
    let out = cli
        .out
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/perf.md")));
    match run(cli.frames, &cli.scene, cli.no_ratios, &out) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("perf_report: {e}");
            ExitCode::from(1)
        }
    }
}

/// Medians and tails of a set of durations, in milliseconds.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// One rendered frame.
#[derive(Clone, Copy, Default)]
struct Sample {
    times: StageTimes,
    upload: Duration,
    total: Duration,
    holes: [usize; 3],
}

/// A scene built for rendering.
struct Loaded {
    name: String,
    scene: SceneDescription,
    env: Environment,
    settings: ViewSettings,
    background: [u8; 4],
}

fn load(path: &Path) -> Result<Loaded, String> {
    let scene = SceneDescription::load(path).map_err(|e| e.to_string())?;
    let built = scene.build_environment().map_err(|e| e.to_string())?;
    for f in &built.failures {
        eprintln!("  skipping {f}");
    }
    let output = scene.output_settings();
    Ok(Loaded {
        name: path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        settings: output.view_settings(),
        background: output.background,
        env: built.environment,
        scene,
    })
}

/// The frames of the path to render: all, or `n` evenly spaced.
fn path_frames(count: u32, n: Option<u32>) -> Vec<u32> {
    match n {
        Some(n) if n < count => (0..n).map(|i| i * count / n).collect(),
        _ => (0..count).collect(),
    }
}

fn camera(l: &Loaded, f: u32, size: (u32, u32)) -> Camera {
    let bg = l.env.reference_cameras()[0];
    let k = l
        .scene
        .camera_path
        .intrinsics_for(size, &bg.intrinsics, l.env.reference_size());
    Camera::new(k, l.scene.camera_path.pose_at(f).compose(&bg.pose))
}

/// Renders `frames` of `l` at `size` with `settings`, each from scratch.
fn render_path(
    l: &Loaded,
    frames: &[u32],
    size: (u32, u32),
    settings: &ViewSettings,
) -> Result<Vec<Sample>, String> {
    let mut r = EnvironmentRenderer::new();
    let mut bytes = vec![0u8; size.0 as usize * size.1 as usize * 4];
    let mut out = Vec::with_capacity(frames.len());
    for &f in frames {
        let cam = camera(l, f, size);
        r.invalidate();
        let t = Instant::now();
        r.render(&l.env, &cam, size.0, size.1, settings)
            .map_err(|e| format!("{} frame {f}: {e}", l.name))?;
        let total = t.elapsed();
        let t = Instant::now();
        r.output()
            .frame
            .write_rgba8(&mut bytes, l.background)
            .map_err(|e| e.to_string())?;
        let upload = t.elapsed();
        let h = r.stats().render.holes;
        out.push(Sample {
            times: r.times(),
            upload,
            total: total + upload,
            holes: [h.intralayer, h.interlayer, h.exterior],
        });
    }
    Ok(out)
}

/// Median time of moving one non-background layer by a centimetre and updating the
/// environment (that layer redrawn into every reference view, the composite re-merged).
fn rebuild_time(l: &mut Loaded) -> Option<f64> {
    let id = *l.env.layer_ids().get(1)?;
    let mut times = Vec::new();
    for k in 0..5 {
        let mut p = l.env.placement(id)?;
        p.translation.x += if k % 2 == 0 { 0.01 } else { -0.01 };
        l.env.set_placement(id, p).ok()?;
        let t = Instant::now();
        l.env.update();
        times.push(ms(t.elapsed()));
    }
    Some(quantile(&mut times, 0.5))
}

/// The floor: the background's first reference view forward-warped into `cam` on one core,
/// written plainly (a full matrix product per pixel, a z-buffer, nearest pixel, no fill).
fn naive_warp(env: &Environment, cam: &Camera, size: (u32, u32), z: &mut [f32], c: &mut [u32]) {
    let reference = &env.composite().views[0];
    let f: &Frame = &reference.frame;
    let rel = reference.camera.relative_pose(cam);
    let m = cam.intrinsics.matrix() * rel.rotation * reference.camera.intrinsics.inverse_matrix();
    let t = cam.intrinsics.matrix() * rel.translation;
    let (m, t) = (m.as_mat3(), t.as_vec3());
    z.fill(f32::INFINITY);
    c.fill(0);
    let (w, h) = (f.width() as usize, f.height() as usize);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let d = f.depth[i];
            if f.layer[i] == NO_LAYER || !(d.is_finite() && d > 0.0) {
                continue;
            }
            let p = m * glam::Vec3::new(x as f32 + 0.5, y as f32 + 0.5, 1.0) * d + t;
            // Behind the camera, or NaN.
            if p.z.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                continue;
            }
            let (u, v) = (p.x / p.z, p.y / p.z);
            if !(u >= 0.0 && v >= 0.0 && u < size.0 as f32 && v < size.1 as f32) {
                continue;
            }
            let j = v as usize * size.0 as usize + u as usize;
            if p.z < z[j] {
                z[j] = p.z;
                c[j] = u32::from_le_bytes(f.color[i]);
            }
        }
    }
}

fn naive_time(l: &Loaded, frames: &[u32], size: (u32, u32)) -> f64 {
    let n = size.0 as usize * size.1 as usize;
    let (mut z, mut c) = (vec![0f32; n], vec![0u32; n]);
    let mut times: Vec<f64> = frames
        .iter()
        .map(|&f| {
            let cam = camera(l, f, size);
            let t = Instant::now();
            naive_warp(&l.env, &cam, size, &mut z, &mut c);
            std::hint::black_box(&c);
            ms(t.elapsed())
        })
        .collect();
    quantile(&mut times, 0.5)
}

/// Stage medians of `samples`, in the order of [`STAGES`].
fn stage_medians(samples: &[Sample]) -> [f64; 8] {
    let pick: [fn(&Sample) -> Duration; 8] = [
        |s| s.times.transfer,
        |s| s.times.classify,
        |s| s.times.intralayer,
        |s| s.times.interlayer,
        |s| s.times.models,
        |s| s.times.extend,
        |s| s.times.completion,
        |s| s.upload,
    ];
    pick.map(|p| {
        let mut v: Vec<f64> = samples.iter().map(|s| ms(p(s))).collect();
        quantile(&mut v, 0.5)
    })
}

const STAGES: [&str; 8] = [
    "transfer",
    "classify",
    "intralayer",
    "interlayer",
    "models",
    "extend",
    "completion",
    "upload",
];

fn totals(samples: &[Sample]) -> (f64, f64) {
    let mut v: Vec<f64> = samples.iter().map(|s| ms(s.total)).collect();
    (quantile(&mut v, 0.5), quantile(&mut v, 0.95))
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_owned());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!(
        "{cpu}, {cores} core(s), compute pool of {} thread(s), AVX2 kernels {}",
        parallel::task_pool().thread_num(),
        if cfg!(target_arch = "x86_64") && std::is_x86_feature_detected!("avx2") {
            "available"
        } else {
            "not available"
        }
    )
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn run(frames: Option<u32>, only: &[String], no_ratios: bool, out: &Path) -> Result<(), String> {
    let t0 = Instant::now();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(&assets)
        .map_err(|e| format!("{}: {e}", assets.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "ron"))
        .filter(|p| {
            only.is_empty()
                || p.file_name()
                    .is_some_and(|n| only.iter().any(|o| n.to_string_lossy() == *o))
        })
        .collect();
    scenes.sort();
    if scenes.is_empty() {
        return Err(format!("no scene of {} matches {only:?}", assets.display()));
    }
    let load_before = load_average();
    let mut md = String::new();
    let _ = writeln!(md, "# Performance report\n");
    let _ = writeln!(
        md,
        "Made by `cargo run --release --example perf_report{}` in one process: {}; load average \
         (1, 5, 15 min) {load_before} at the start.\n",
        {
            let mut args: Vec<String> = frames
                .map(|n| format!("--frames {n}"))
                .into_iter()
                .collect();
            args.extend(only.iter().map(|s| format!("--scene {s}")));
            if no_ratios {
                args.push("--no-ratios".into());
            }
            if args.is_empty() {
                String::new()
            } else {
                format!(" -- {}", args.join(" "))
            }
        },
        machine()
    );
    let _ = writeln!(
        md,
        "Times in ms, medians over the path frames unless marked p95. `floor` is a plain \
         forward warp of the background's first reference view on one core at the same size \
         (no fill); `x floor` is the frame's median over it. `rebuild` is one layer moved \
         and the composite updated (not part of a frame where nothing moves). `upload` is \
         the copy into the image's RGBA bytes.\n"
    );
    let _ = writeln!(
        md,
        "| scene | size | frames | median | p95 | frames/s | x floor | floor | rebuild | {} | intralayer px | interlayer px | exterior px |",
        STAGES.join(" | ")
    );
    let _ = writeln!(md, "|{}", "---|".repeat(13 + STAGES.len()));
    let mut ratio_scene: Option<(Loaded, Vec<u32>)> = None;
    for path in &scenes {
        eprintln!("[{:5.1} s] {}", t0.elapsed().as_secs_f64(), path.display());
        let mut l = match load(path) {
            Ok(l) => l,
            Err(e) => {
                eprintln!("  cannot build: {e}");
                let _ = writeln!(md, "| {} | | cannot build: {e} |", path.display());
                continue;
            }
        };
        let picked = path_frames(l.scene.frame_count().max(1), frames);
        let rebuild = rebuild_time(&mut l);
        for size in SIZES {
            let samples = render_path(&l, &picked, size, &l.settings)?;
            let floor = naive_time(&l, &picked, size);
            let (median, p95) = totals(&samples);
            let stages = stage_medians(&samples);
            let holes: Vec<usize> = (0..3)
                .map(|k| {
                    let mut v: Vec<f64> = samples.iter().map(|s| s.holes[k] as f64).collect();
                    quantile(&mut v, 0.5) as usize
                })
                .collect();
            eprintln!(
                "  {}x{}: median {median:.1} ms, p95 {p95:.1} ms over {} frame(s)",
                size.0,
                size.1,
                picked.len()
            );
            let _ = writeln!(
                md,
                "| {} | {}x{} | {} | {median:.1} | {p95:.1} | {:.0} | {:.1} | {floor:.1} | {} | {} | {} | {} | {} |",
                l.name,
                size.0,
                size.1,
                picked.len(),
                1e3 / median.max(1e-9),
                median / floor.max(1e-9),
                rebuild.map_or("-".into(), |r| format!("{r:.1}")),
                stages.map(|s| format!("{s:.1}")).join(" | "),
                holes[0],
                holes[1],
                holes[2],
            );
        }
        if l.name == RATIO_SCENE && !no_ratios {
            ratio_scene = Some((l, picked));
        }
    }

    let _ = writeln!(md);
    if let Some((l, picked)) = ratio_scene {
        // Every third frame of the ones above keeps the ratios' share of the run small.
        let few: Vec<u32> = picked.iter().copied().step_by(3).collect();
        let size = SIZES[0];
        eprintln!(
            "[{:5.1} s] ratios on {}",
            t0.elapsed().as_secs_f64(),
            l.name
        );
        let _ = writeln!(
            md,
            "## Ratios, {} at {}x{}, {} path frames, measured alternately in this run\n",
            l.name,
            size.0,
            size.1,
            few.len()
        );
        let _ = writeln!(
            md,
            "| comparison | this | against | ratio |\n|---|---|---|---|"
        );
        let base = l.settings;
        let direct = ViewSettings {
            method: RenderMethod::Direct,
            ..base
        };
        let inverse = ViewSettings {
            interlayer: InterlayerFill::Inverse,
            ..base
        };
        let row = |md: &mut String, what: &str, a: f64, b: f64| {
            let _ = writeln!(
                md,
                "| {what} | {a:.2} ms | {b:.2} ms | {:.2} |",
                a / b.max(1e-9)
            );
        };
        // Alternate the two sides frame by frame so that load changes hit both alike.
        let pairs =
            |x: &ViewSettings, y: &ViewSettings| -> Result<(Vec<Sample>, Vec<Sample>), String> {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for &f in &few {
                    a.extend(render_path(&l, &[f], size, x)?);
                    b.extend(render_path(&l, &[f], size, y)?);
                }
                Ok((a, b))
            };
        let (c, d) = pairs(&base, &direct)?;
        row(
            &mut md,
            "cached / direct, frame",
            totals(&c).0,
            totals(&d).0,
        );
        let (fw, inv) = pairs(&base, &inverse)?;
        row(
            &mut md,
            "forward / inverse interlayer fill",
            stage_medians(&fw)[3],
            stage_medians(&inv)[3],
        );
        row(
            &mut md,
            "frame / floor (one-core plain warp of one reference)",
            totals(&c).0,
            naive_time(&l, &few, size),
        );
        // All threads against one, alternately.
        let (mut all, mut one) = (Vec::new(), Vec::new());
        for &f in &few {
            all.extend(render_path(&l, &[f], size, &base)?);
            parallel::set_serial(true);
            let s = render_path(&l, &[f], size, &base);
            parallel::set_serial(false);
            one.extend(s?);
        }
        row(
            &mut md,
            "all threads / one thread, frame",
            totals(&all).0,
            totals(&one).0,
        );
        let (sa, so) = (stage_medians(&all), stage_medians(&one));
        for (k, name) in STAGES.iter().enumerate() {
            if so[k] > 0.05 {
                row(
                    &mut md,
                    &format!("all threads / one thread, {name}"),
                    sa[k],
                    so[k],
                );
            }
        }
        let (mut wide, mut narrow) = (Vec::new(), Vec::new());
        for &f in &few {
            wide.extend(render_path(&l, &[f], size, &base)?);
            cpu::set_baseline_kernels(true);
            let s = render_path(&l, &[f], size, &base);
            cpu::set_baseline_kernels(false);
            narrow.extend(s?);
        }
        row(
            &mut md,
            "AVX2 kernels / baseline (SSE2) kernels, frame",
            totals(&wide).0,
            totals(&narrow).0,
        );
    }
    let _ = writeln!(
        md,
        "\nLoad average at the end: {}; the whole report took {:.0} s.",
        load_average(),
        t0.elapsed().as_secs_f64()
    );
    println!("{md}");
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::write(out, &md).map_err(|e| format!("{}: {e}", out.display()))?;
    eprintln!("written to {}", out.display());
    Ok(())
}
