//! Headless renderer: a scene file in, PNG frames and hole pictures out.
//!
//! ```sh
//! cargo run --release --example render -- [SCENE] [--out DIR] [--frames A..B] [--size WxH]
//!     [--method cached|direct] [--interlayer forward|inverse|off] [--order mcmillan|zbuffer]
//! ```
//!
//! The scene's layers are placed in one [`Environment`]: the first is the background, whose
//! reference views are the cached composite's viewpoints; every other layer is drawn into them.
//! For every frame of the scene's camera path (or of `--frames`), writes `DIR/frame_NNNN.png`
//! (the rendered view, holes filled by type, then what is still empty completed from the farther
//! side of its hole; with `render: (completion: false)` in the scene's output settings, the
//! paper's behaviour, it shows the scene's background colour there) and `DIR/holes_NNNN.png`
//! (the holes the transfer left, before any filling: intralayer yellow, interlayer magenta,
//! exterior blue, the pixels completion filled green, covered pixels grey). Progress goes to
//! stderr. With no SCENE it renders `assets/motorcycle.ron`.
//!
//! A layer other than the background that cannot be loaded or drawn is reported and left out.
//! A layer made of two photographs (`Photographs`, e.g. `assets/motorcycle_photos.ron`) is
//! registered first, or read from its cache beside the photographs, and what the registration
//! found is printed: the share of reliable matches, `F`'s inliers and residuals, whether the
//! focal length could be recovered, and the pose.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use bevy_layered_ibr::camera::Camera;
use bevy_layered_ibr::composite::Environment;
use bevy_layered_ibr::frame::MAX_DIMENSION;
use bevy_layered_ibr::holes::HoleKind;
use bevy_layered_ibr::io::write_png_rgba_bytes;
use bevy_layered_ibr::registration::{Progress, Stage};
use bevy_layered_ibr::scene::{SceneDescription, SceneDirectory};
use bevy_layered_ibr::transfer::TransferOrder;
use bevy_layered_ibr::view::{EnvironmentRenderer, InterlayerFill, RenderMethod};

const USAGE: &str = "\
usage: render [SCENE] [--out DIR] [--frames A..B] [--size WxH]
              [--method cached|direct] [--interlayer forward|inverse|off] [--order mcmillan|zbuffer]

  SCENE          RON scene file (default: assets/motorcycle.ron of this crate)
  --out DIR      output directory (default: out)
  --frames A..B  frames A (inclusive) to B (exclusive) of the camera path; also A, A.., ..B
  --size WxH     output size in pixels (default: the scene's)
  --method M     cached: transfer the cached composite and fill holes by type (default);
                 direct: transfer every layer on its own and merge by depth
  --interlayer I how interlayer holes are filled: forward mapping of the layers' hidden pixels,
                 inverse mapping by epipolar search, or off (default: the scene's, else forward)
  --order O      visibility order of the transfer: mcmillan (McMillan-Bishop painter order) or
                 zbuffer (default: the scene's, else zbuffer)
  -h, --help     this text";

/// The parsed command line.
struct Args {
    scene: PathBuf,
    out: PathBuf,
    frames: (Option<u32>, Option<u32>),
    size: Option<(u32, u32)>,
    method: Option<RenderMethod>,
    interlayer: Option<InterlayerFill>,
    order: Option<TransferOrder>,
}

fn parse_choice<T: Copy>(flag: &str, s: &str, choices: &[(&str, T)]) -> Result<T, String> {
    choices
        .iter()
        .find(|(name, _)| *name == s)
        .map(|&(_, v)| v)
        .ok_or_else(|| {
            let names: Vec<&str> = choices.iter().map(|(n, _)| *n).collect();
            format!("{flag}: expected one of {}, got {s:?}", names.join(", "))
        })
}

fn parse_frames(s: &str) -> Result<(Option<u32>, Option<u32>), String> {
    let num = |t: &str| -> Result<Option<u32>, String> {
        if t.is_empty() {
            Ok(None)
        } else {
            t.parse()
                .map(Some)
                .map_err(|_| format!("--frames: {t:?} is not a frame number"))
        }
    };
    match s.split_once("..") {
        Some((a, b)) => {
            let (a, b) = (num(a)?, num(b)?);
            if let (Some(a), Some(b)) = (a, b)
                && a >= b
            {
                return Err(format!("--frames: empty range {s}"));
            }
            Ok((a, b))
        }
        None => {
            let a = num(s)?.ok_or("--frames needs a value")?;
            Ok((Some(a), Some(a.saturating_add(1))))
        }
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("--size: expected WxH, got {s:?}"))?;
    let (w, h): (u32, u32) = match (w.parse(), h.parse()) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(format!("--size: expected WxH, got {s:?}")),
    };
    if w == 0 || h == 0 || w > MAX_DIMENSION || h > MAX_DIMENSION {
        return Err(format!(
            "--size: {w}x{h} is outside 1..={MAX_DIMENSION} per side"
        ));
    }
    Ok((w, h))
}

/// `Ok(None)` means help was asked for.
fn parse_args(mut it: impl Iterator<Item = String>) -> Result<Option<Args>, String> {
    let mut scene = None;
    let mut out = PathBuf::from("out");
    let mut frames = (None, None);
    let mut size = None;
    let (mut method, mut interlayer, mut order) = (None, None, None);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().ok_or_else(|| format!("{name} needs a value"));
        match a.as_str() {
            "-h" | "--help" => return Ok(None),
            "--out" => out = PathBuf::from(value("--out")?),
            "--frames" => frames = parse_frames(&value("--frames")?)?,
            "--size" => size = Some(parse_size(&value("--size")?)?),
            "--method" => {
                method = Some(parse_choice(
                    "--method",
                    &value("--method")?,
                    &[
                        ("cached", RenderMethod::Cached),
                        ("direct", RenderMethod::Direct),
                    ],
                )?)
            }
            "--interlayer" => {
                interlayer = Some(parse_choice(
                    "--interlayer",
                    &value("--interlayer")?,
                    &[
                        ("forward", InterlayerFill::Forward),
                        ("inverse", InterlayerFill::Inverse),
                        ("off", InterlayerFill::Off),
                    ],
                )?)
            }
            "--order" => {
                order = Some(parse_choice(
                    "--order",
                    &value("--order")?,
                    &[
                        ("mcmillan", TransferOrder::OcclusionCompatible),
                        ("zbuffer", TransferOrder::ZBuffer),
                    ],
                )?)
            }
            s if s.starts_with('-') => return Err(format!("unknown option {s}")),
            s => {
                if scene.replace(PathBuf::from(s)).is_some() {
                    return Err("more than one SCENE given".into());
                }
            }
        }
    }
    let scene = scene
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/motorcycle.ron"));
    Ok(Some(Args {
        scene,
        out,
        frames,
        size,
        method,
        interlayer,
        order,
    }))
}

fn main() -> ExitCode {
    let args = match parse_args(std::env::args().skip(1)) {
        Ok(Some(a)) => a,
        Ok(None) => {
            // Ignore a closed stdout (`render --help | head`).
            let _ = writeln!(std::io::stdout(), "{USAGE}");
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("render: {e}\n\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(e)) => {
            eprintln!("render: {e}\n\n{USAGE}");
            ExitCode::from(2)
        }
        Err(Failure::Scene(e)) => {
            eprintln!("render: {e}");
            ExitCode::from(1)
        }
    }
}

/// Why a run failed: a command line that does not fit the scene (exit 2), or a scene that
/// cannot be loaded, built or rendered (exit 1).
enum Failure {
    Usage(String),
    Scene(Box<dyn std::error::Error>),
}

impl<E: Into<Box<dyn std::error::Error>>> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure::Scene(e.into())
    }
}

fn run(args: &Args) -> Result<(), Failure> {
    let t0 = Instant::now();
    let scene = SceneDescription::load(&args.scene)?;
    // Refused before anything is built: a huge output would only fail once allocated.
    if let Some((w, h)) = args.size {
        scene
            .limits
            .check_output(std::path::Path::new("--size"), w, h)?;
    }
    let count = scene.frame_count();
    let first = args.frames.0.unwrap_or(0);
    let end = args.frames.1.unwrap_or(count).min(count);
    if first >= end {
        return Err(Failure::Usage(format!(
            "--frames {first}..{} selects no frame: the camera path has {count} (0..{count})",
            args.frames.1.map_or(String::new(), |b| b.to_string())
        )));
    }
    // The background fixes the reference frame: without it nothing renders. Any other layer
    // that fails is reported and left out. Photographs layers are registered here (or read
    // from their cache), with progress on stderr.
    let progress = |index: usize, p: Progress| {
        eprint!(
            "\rregistering layer {index} ({:?}): {:>3.0} % ({:?})          ",
            scene.layers[index].name,
            100.0 * p.fraction,
            p.stage
        );
        if p.stage == Stage::Done {
            eprintln!();
        }
    };
    let built = scene.build_environment_with(&mut SceneDirectory, &progress)?;
    for r in &built.registrations {
        eprintln!(
            "layer {} ({:?}) from photographs: {}",
            r.index, r.name, r.report
        );
    }
    for f in &built.failures {
        eprintln!("render: skipping {f}");
    }
    let env: &Environment = &built.environment;
    let bg_camera = env.reference_cameras()[0];
    let bg_size = env.reference_size();
    let (width, height) = scene.camera_path.output_size(bg_size, args.size);
    let intrinsics =
        scene
            .camera_path
            .intrinsics_for((width, height), &bg_camera.intrinsics, bg_size);
    let output = scene.output_settings();
    let mut settings = output.view_settings();
    if let Some(m) = args.method {
        settings.method = m;
    }
    if let Some(i) = args.interlayer {
        settings.interlayer = i;
    }
    if let Some(o) = args.order {
        settings.render.order = o;
    }
    eprintln!(
        "scene {}: {} of {} layer(s) drawn into {} reference view(s) of {}x{}, frames {first}..{end} of {count} \
         at {width}x{height}, {:?} method, interlayer {:?}, order {:?} (loaded in {:.0} ms)",
        args.scene.display(),
        env.layer_ids()
            .iter()
            .filter(|&&l| env.layer_error(l).is_none())
            .count(),
        scene.layers.len(),
        env.reference_cameras().len(),
        bg_size.0,
        bg_size.1,
        settings.method,
        settings.interlayer,
        settings.render.order,
        t0.elapsed().as_secs_f64() * 1e3
    );
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("cannot create output directory {}: {e}", args.out.display()))?;

    let mut renderer = EnvironmentRenderer::new();
    let (mut render_total, mut write_total) = (0.0f64, 0.0f64);
    for f in first..end {
        // Path poses are relative to the background's first reference camera.
        let pose = scene.camera_path.pose_at(f).compose(&bg_camera.pose);
        let camera = Camera::new(intrinsics, pose);
        let t = Instant::now();
        renderer.render(env, &camera, width, height, &settings)?;
        let render_s = t.elapsed().as_secs_f64();
        let view = renderer.output();
        let t = Instant::now();
        let frame_png = args.out.join(format!("frame_{f:04}.png"));
        write_png_rgba_bytes(
            &frame_png,
            width,
            height,
            &view.frame.to_rgba8(output.background),
        )?;
        let holes_png = args.out.join(format!("holes_{f:04}.png"));
        write_png_rgba_bytes(&holes_png, width, height, &view.hole_picture())?;
        let write_s = t.elapsed().as_secs_f64();
        render_total += render_s;
        write_total += write_s;
        let s = renderer.stats();
        eprintln!(
            "frame {}/{} (#{f}): render {:.1} ms, write {:.1} ms; holes intralayer {} ({} cracks; \
             filled {}, {} unfilled), interlayer {} ({} filled, {} extended), exterior {}; \
             completed {}, left empty {}",
            f - first + 1,
            end - first,
            render_s * 1e3,
            write_s * 1e3,
            s.render.holes.pixels(HoleKind::Intralayer),
            s.cracks,
            s.render.filled + s.render.extrapolated,
            s.render.unfilled,
            s.render.holes.pixels(HoleKind::Interlayer),
            s.interlayer.filled,
            s.extended,
            s.render.holes.pixels(HoleKind::Exterior),
            s.render.completed,
            s.render.empty,
        );
    }
    let n = (end - first) as f64;
    eprintln!(
        "done: {} frame(s) in {}, render {:.1} ms/frame, PNG writing {:.1} ms/frame, total {:.2} s",
        end - first,
        args.out.display(),
        render_total / n * 1e3,
        write_total / n * 1e3,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
