//! Headless renderer: a scene file in, PNG frames and hole pictures out.
//!
//! ```sh
//! cargo run --release --example render -- [SCENE] [--out DIR] [--frames A..B] [--size WxH]
//!     [--method cached|direct] [--interlayer forward|inverse|inverse-layers|off]
//!     [--order mcmillan|zbuffer]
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

/// Headless renderer: a scene file in, PNG frames and hole pictures out (progress on stderr).
#[derive(clap::Parser, Debug)]
struct Cli {
    /// RON scene file (default: assets/motorcycle.ron of this crate).
    scene: Option<PathBuf>,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "out")]
    out: PathBuf,
    /// Frames A (inclusive) to B (exclusive) of the camera path; also A, A.., ..B.
    #[arg(long, value_name = "A..B", value_parser = parse_frames)]
    frames: Option<(Option<u32>, Option<u32>)>,
    /// Output size in pixels (default: the scene's).
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// cached: transfer the cached composite and fill holes by type (default); direct:
    /// transfer every layer on its own and merge by depth.
    #[arg(long, value_name = "cached|direct", value_parser = parse_method)]
    method: Option<RenderMethod>,
    /// How interlayer holes are filled: forward mapping of the layers' hidden pixels, inverse
    /// mapping by epipolar search in the composite's drawings (inverse) or in the layers' own
    /// views (inverse-layers), or off (default: the scene's, else forward).
    #[arg(
        long,
        value_name = "forward|inverse|inverse-layers|off",
        value_parser = parse_interlayer
    )]
    interlayer: Option<InterlayerFill>,
    /// Visibility order of the transfer: mcmillan (McMillan-Bishop painter order) or zbuffer
    /// (default: the scene's, else zbuffer).
    #[arg(long, value_name = "mcmillan|zbuffer", value_parser = parse_order)]
    order: Option<TransferOrder>,
}

fn parse_method(s: &str) -> Result<RenderMethod, String> {
    parse_choice(
        "--method",
        s,
        &[
            ("cached", RenderMethod::Cached),
            ("direct", RenderMethod::Direct),
        ],
    )
}

fn parse_interlayer(s: &str) -> Result<InterlayerFill, String> {
    parse_choice(
        "--interlayer",
        s,
        &[
            ("forward", InterlayerFill::Forward),
            ("inverse", InterlayerFill::Inverse),
            ("inverse-layers", InterlayerFill::InverseLayers),
            ("off", InterlayerFill::Off),
        ],
    )
}

fn parse_order(s: &str) -> Result<TransferOrder, String> {
    parse_choice(
        "--order",
        s,
        &[
            ("mcmillan", TransferOrder::OcclusionCompatible),
            ("zbuffer", TransferOrder::ZBuffer),
        ],
    )
}

impl From<Cli> for Args {
    fn from(cli: Cli) -> Self {
        Args {
            scene: cli.scene.unwrap_or_else(|| {
                PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/motorcycle.ron")
            }),
            out: cli.out,
            frames: cli.frames.unwrap_or((None, None)),
            size: cli.size,
            method: cli.method,
            interlayer: cli.interlayer,
            order: cli.order,
        }
    }
}

fn main() -> ExitCode {
    let args = Args::from(<Cli as clap::Parser>::parse());
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(e)) => {
            eprintln!("render: {e} (see --help)");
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
        if let Some(warning) = s.warning() {
            eprintln!("warning: frame #{f}: {warning}");
        }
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
