//! The quality benchmark: views of scenes whose exact views are known, scored by PSNR and SSIM
//! on the whole frame and per pixel class, for the default pipeline, the paper's settings, an
//! exact-geometry oracle and a plain DIBR baseline.
//!
//! ```sh
//! cargo run --release --example evaluate -- [--out DIR] [--no-write] [--errors DIR]
//! ```
//!
//! Prints one table and writes it, with the definitions and the pictures, to `DIR/evaluation.md`
//! and `DIR/evaluation/*.png` (default `DIR` = this crate's `docs/`).
//!
//! - **Analytic scenes** ([`bevy_layered_ibr::exact`]): a textured plane slanted in depth and
//!   three cut-out cards (one fronto-parallel, one turned about the vertical, one tilted about
//!   the horizontal), two reference cameras side by side and a virtual camera moved up, right
//!   and back and turned, at 320x240 and 1280x720 (the same world, the focal length scaled with
//!   the width). *Flat* input: each reference as one exact depth image. *Layered* input: the
//!   background's two exact views plus one cut-out per card, placed exactly.
//! - **N references** (the same world at 320x240, flat and layered): four reference cameras
//!   around the virtual one (left, right, above, below; the virtual camera a little off their
//!   middle, moved toward the scene and turned), so that each pair sees less of the view than
//!   the four do. Rows: *default* (the default settings: the 2 references the selection
//!   picks), *4 references* (all four, z-test), *4, angular* (all four, angular weighting), the
//!   oracle (over all four), the *baseline* from the references the default render used (the
//!   default's targets compare with it: the same input) and the *baseline, all 4*. The notes
//!   give the pixels the transfer covers from two and from four.
//! - **Motorcycle** (the bundled Middlebury pair): the right view synthesised from the left image
//!   and its ground-truth disparity alone, scored against the real right image.
//!
//! Pipelines: *default* (`ViewSettings::default()`), *paper* (the same with completion off: the
//! holes nothing fills keep the background colour, black), *oracle* (seen pixels only: the
//! bilinear sample of the first reference that sees the pixel at the exact projection of its
//! surface point) and *baseline*: each reference forward-warped with its depth to the nearest
//! pixel, a z-buffer across references, then the holes inpainted by a Telea-like fast-marching
//! fill written here ([`inpaint`]: pixels in order of their distance to the known ones, each
//! the mean of the known pixels within 3 px weighted by inverse squared distance and by
//! closeness in arrival distance; no gradient term).
//!
//! Pixel classes (from the exact geometry, never from the renderer; see
//! [`bevy_layered_ibr::exact::PixelClasses`]): *all*, *seen*, *disoccluded* (inside some
//! reference's field of view, hidden in all; also scored without the silhouette band, where a
//! pixel's surface depends on where exactly an edge falls), *outside* (outside every reference)
//! and the *silhouette* band (within 2 px of a boundary between surfaces). For Motorcycle, *seen* are
//! the right pixels the left ground truth reaches (its valid disparities forward-mapped with a
//! z-test) and *unseen* the rest; the other classes need geometry the pair does not give.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose};
use bevy_layered_ibr::composite::{Environment, LayerSource};
use bevy_layered_ibr::exact::{self, Card, ExactScene, PixelClasses, Plane, Texture, oracle};
use bevy_layered_ibr::frame::{Frame, ReferenceView};
use bevy_layered_ibr::io::{MapEncoding, load_color, load_pfm_map, write_png_rgba};
use bevy_layered_ibr::layer::depth::DepthLayer;
use bevy_layered_ibr::layer::splat::MeshSettings;
use bevy_layered_ibr::metrics::{psnr, ssim};
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::scene::SceneDescription;
use bevy_layered_ibr::view::{EnvironmentRenderer, ViewSettings};
use glam::{DMat3, DQuat, DVec2, DVec3};

/// Scores views against exact ones and writes docs/evaluation.md.
#[derive(clap::Parser, Debug)]
#[command(about = "Quality benchmark: PSNR/SSIM per pixel class against exact views")]
struct Cli {
    /// Folder for evaluation.md and evaluation/*.png (default: this crate's docs/).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the table only.
    #[arg(long)]
    no_write: bool,
    /// Also write error pictures of the analytic scenes to this folder (see [`diagnose`]) and
    /// print where the default render shows the wrong surface, per pixel class.
    #[arg(long, value_name = "DIR")]
    errors: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = <Cli as clap::Parser>::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("evaluate: {e}");
            ExitCode::FAILURE
        }
    }
}

/// RGBA8 pixels of one picture, row-major.
type Image = Vec<[u8; 4]>;

/// The classes a row reports, in table order.
const CLASSES: [&str; 6] = [
    "all",
    "seen",
    "disoccluded",
    "disoccluded off the band",
    "outside",
    "silhouette",
];

/// One scored pipeline on one scene.
struct Row {
    scene: String,
    pipeline: &'static str,
    /// PSNR per class of [`CLASSES`] (`None`: not scored or an empty class).
    psnr: [Option<f64>; 6],
    ssim: Option<f64>,
}

/// What one scene gives: its rows, its pixel counts per class and a picture strip.
struct Scored {
    rows: Vec<Row>,
    counts: [usize; 6],
    strip: Option<(String, u32, u32, Vec<[u8; 4]>)>,
    notes: Vec<String>,
}

fn run(cli: &Cli) -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = cli.out.clone().unwrap_or_else(|| root.join("docs"));
    let mut all = Vec::new();
    for (w, h) in [(320u32, 240u32), (1280, 720)] {
        for layered in [false, true] {
            eprintln!("evaluate: analytic {w}x{h} {}", kind(layered));
            all.push(analytic(w, h, layered, cli.errors.as_deref())?);
        }
    }
    for layered in [false, true] {
        eprintln!(
            "evaluate: analytic 320x240 {}, 4 references around",
            kind(layered)
        );
        all.push(surrounded(320, 240, layered, cli.errors.as_deref())?);
    }
    eprintln!("evaluate: motorcycle");
    all.push(motorcycle(root)?);
    eprintln!("evaluate: motorcycle.ron side view");
    let side = side_view(root)?;

    let table = table(&all);
    println!("{table}");
    let targets = targets(&all, &side);
    println!("{targets}");
    if cli.no_write {
        return Ok(());
    }
    let pictures = out.join("evaluation");
    std::fs::create_dir_all(&pictures)?;
    let mut md = String::new();
    writeln!(md, "# View quality against exact views\n")?;
    writeln!(
        md,
        "Written by `cargo run --release --example evaluate` (the definitions are in the \
         example's documentation and in `bevy_layered_ibr::exact`). PSNR in dB on 8-bit RGB \
         over each pixel class, SSIM on the luminance of the whole frame; `-` where a pipeline \
         is not scored on a class (the oracle knows only seen pixels) or the class is empty.\n"
    )?;
    writeln!(
        md,
        "Pipelines: **default** (`ViewSettings::default()`), **paper** (completion off: what no \
         fill reaches stays black), **oracle** (bilinear sample of the first reference that \
         sees the pixel at the exact projection of its surface point), **baseline** (the \
         references the default render used forward-warped to the nearest pixel with a \
         z-buffer, then a Telea-like fast-marching inpainting of radius 3 written in the \
         example; on the 4-reference scene also **baseline, all 4**).\n"
    )?;
    writeln!(md, "{table}")?;
    writeln!(md, "## Pixels per class\n")?;
    writeln!(
        md,
        "| scene | all | seen | disoccluded | disoccluded off the band | outside | silhouette |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for s in &all {
        let c = s.counts;
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} |",
            s.rows[0].scene, c[0], c[1], c[2], c[3], c[4], c[5]
        )?;
    }
    writeln!(md, "\n## Targets of issue 13\n\n{targets}")?;
    for s in &all {
        for n in &s.notes {
            writeln!(md, "- {n}")?;
        }
    }
    writeln!(md, "\n## Pictures\n")?;
    for s in &all {
        if let Some((name, w, h, px)) = &s.strip {
            write_png_rgba(pictures.join(format!("{name}.png")), *w, *h, px)?;
            writeln!(
                md,
                "{}, left to right: exact, default, paper, baseline.\n\n![{name}](evaluation/{name}.png)\n",
                s.rows[0].scene
            )?;
        }
    }
    std::fs::write(out.join("evaluation.md"), md)?;
    eprintln!("evaluate: wrote {}", out.join("evaluation.md").display());
    Ok(())
}

fn kind(layered: bool) -> &'static str {
    if layered { "layered" } else { "flat" }
}

/// The analytic scene for a `w x h` view: the world is the same at every size; the focal length
/// scales with the width, and the cards' images and texture periods with it.
fn scene_for(w: u32) -> (ExactScene, Intrinsics) {
    let f = 0.9375 * w as f64;
    let tex = |period: f64, phase: [f64; 3], base: [f64; 3]| Texture {
        period,
        phase,
        base,
    };
    // A card of `size` world units at `depth`, its image at the view's scale.
    let card = |size: (f64, f64), depth: f64, round: bool, t: Texture, placement: Placement| {
        let px = |s: f64| (s * f / depth).round().max(4.0) as u32;
        Card {
            width: px(size.0),
            height: px(size.1),
            round,
            depth,
            focal: f,
            // The texture period is given in world units on the card: in card pixels here.
            texture: Texture {
                period: t.period * f / depth,
                ..t
            },
            placement,
        }
    };
    let about = |rotation: DQuat, depth: f64, centre: DVec3| {
        Placement::new(
            rotation,
            centre - rotation * DVec3::new(0.0, 0.0, depth),
            1.0,
        )
    };
    let scene = ExactScene {
        background: Plane {
            z0: 10.0,
            slope: 0.05,
            texture: tex(1.6, [0.0, 2.1, 4.2], [150.0, 120.0, 100.0]),
            step: None,
        },
        cards: vec![
            card(
                (1.6, 1.33),
                5.0,
                true,
                tex(0.45, [1.0, 0.3, 2.5], [70.0, 170.0, 90.0]),
                Placement::new(DQuat::IDENTITY, DVec3::new(-0.3, 0.1, 0.0), 1.0),
            ),
            card(
                (1.6, 1.6),
                8.0,
                false,
                tex(0.6, [2.0, 4.0, 0.5], [80.0, 100.0, 190.0]),
                about(
                    DQuat::from_rotation_y(20f64.to_radians()),
                    8.0,
                    DVec3::new(0.64, -0.64, 8.0),
                ),
            ),
            card(
                (1.4, 1.0),
                6.5,
                true,
                tex(0.5, [3.0, 1.5, 0.0], [200.0, 170.0, 60.0]),
                about(
                    DQuat::from_rotation_x(-35f64.to_radians()),
                    6.5,
                    DVec3::new(-1.3, 0.75, 6.5),
                ),
            ),
        ],
    };
    (scene, Intrinsics::new(f, DVec2::new(w as f64 / 2.0, 0.0)))
}

fn analytic(
    w: u32,
    h: u32,
    layered: bool,
    errors: Option<&Path>,
) -> Result<Scored, Box<dyn std::error::Error>> {
    let (scene, mut k) = scene_for(w);
    k.principal.y = h as f64 / 2.0;
    let cam = |c: DVec3, r: DMat3| Camera::new(k, Pose::from_center(r, c));
    let refs_cam = [
        cam(DVec3::ZERO, DMat3::IDENTITY),
        cam(DVec3::new(0.5, 0.0, 0.0), DMat3::IDENTITY),
    ];
    let virt = cam(
        DVec3::new(0.1, -0.55, -0.25),
        DMat3::from_rotation_y(1.5f64.to_radians()) * DMat3::from_rotation_x(-1.0f64.to_radians()),
    );
    let refs: Vec<ReferenceView> = refs_cam
        .iter()
        .map(|c| scene.flat_view(c, w, h))
        .collect::<Result<_, _>>()?;
    let truth = scene.cast(&virt, w, h, |_| true)?;
    let classes = PixelClasses::new(&truth, &virt, &refs);
    let env = if layered {
        scene.layered_environment(&refs_cam, w, h)?
    } else {
        scene.flat_environment(&refs_cam, w, h)?
    };
    let name = format!("analytic {w}x{h} {}", kind(layered));
    let (default, paper) = render_both(&env, &virt, w, h)?;
    if let Some(dir) = errors {
        let mut r = EnvironmentRenderer::new();
        let view = r.render(&env, &virt, w, h, &ViewSettings::default())?;
        diagnose(dir, &name, &truth, view, &classes)?;
    }
    let base = baseline(&refs, &virt, w, h);
    let orc = oracle(&classes, &refs);
    // The disoccluded pixels away from the silhouette band, where a pixel's layer is not
    // decided by where exactly a silhouette falls.
    let off_band: Vec<bool> = classes
        .disoccluded
        .iter()
        .zip(&classes.silhouette)
        .map(|(&d, &s)| d && !s)
        .collect();
    let masks = [
        &classes.all,
        &classes.seen,
        &classes.disoccluded,
        &off_band,
        &classes.outside,
        &classes.silhouette,
    ];
    let rows = score_rows(
        &name,
        &truth.color,
        w,
        h,
        &masks,
        &default,
        &paper,
        &orc,
        &base,
    )?;
    let strip = (w == 320 && layered).then(|| {
        (
            "analytic_320x240_layered".to_string(),
            w * 4,
            h,
            side_by_side(w, h, &[&truth.color, &default, &paper, &base]),
        )
    });
    Ok(Scored {
        rows,
        counts: masks.map(|m| PixelClasses::count(m)),
        strip,
        notes: vec![],
    })
}

/// The default render and the paper's (completion off) of one view, as colours (uncovered
/// pixels black).
fn render_both(
    env: &Environment,
    camera: &Camera,
    w: u32,
    h: u32,
) -> Result<(Image, Image), Box<dyn std::error::Error>> {
    let mut r = EnvironmentRenderer::new();
    let default = colors(&r.render(env, camera, w, h, &ViewSettings::default())?.frame);
    let mut paper = ViewSettings::default();
    paper.render.completion = false;
    let paper = colors(&r.render(env, camera, w, h, &paper)?.frame);
    Ok((default, paper))
}

fn colors(f: &Frame) -> Vec<[u8; 4]> {
    f.color
        .iter()
        .zip(&f.layer)
        .map(|(c, &l)| {
            if l == bevy_layered_ibr::frame::NO_LAYER {
                [0, 0, 0, 255]
            } else {
                [c[0], c[1], c[2], 255]
            }
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn score_rows(
    scene: &str,
    truth: &[[u8; 4]],
    w: u32,
    h: u32,
    masks: &[&Vec<bool>],
    default: &[[u8; 4]],
    paper: &[[u8; 4]],
    orc: &[[u8; 4]],
    base: &[[u8; 4]],
) -> Result<Vec<Row>, Box<dyn std::error::Error>> {
    let score = |img: &[[u8; 4]], only: Option<usize>| -> [Option<f64>; 6] {
        let mut out = [None; 6];
        for (k, m) in masks.iter().enumerate() {
            if only.is_some_and(|o| o != k) {
                continue;
            }
            out[k] = psnr(img, truth, Some(m)).ok();
        }
        out
    };
    let mut rows = vec![];
    for (pipeline, img) in [("default", default), ("paper", paper), ("baseline", base)] {
        rows.push(Row {
            scene: scene.to_string(),
            pipeline,
            psnr: score(img, None),
            ssim: Some(ssim(img, truth, w, h)?),
        });
    }
    rows.insert(
        2,
        Row {
            scene: scene.to_string(),
            pipeline: "oracle",
            psnr: score(orc, Some(1)),
            ssim: None,
        },
    );
    Ok(rows)
}

/// The plain DIBR baseline: every covered pixel of each reference forward-warped with its depth
/// to the nearest pixel of the view (a z-buffer across references), then [`inpaint`].
fn baseline(refs: &[ReferenceView], camera: &Camera, w: u32, h: u32) -> Vec<[u8; 4]> {
    let n = (w * h) as usize;
    let mut color = vec![[0u8, 0, 0, 255]; n];
    let mut z = vec![f64::INFINITY; n];
    for r in refs {
        let f = &r.frame;
        let fw = f.width() as usize;
        for i in 0..f.len() {
            if !f.is_covered(i) {
                continue;
            }
            let px = DVec2::new((i % fw) as f64 + 0.5, (i / fw) as f64 + 0.5);
            let p = r.camera.back_project(px, f.depth[i] as f64);
            let Some(q) = camera.project(p) else { continue };
            let (x, y) = (q.x.floor(), q.y.floor());
            if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                continue;
            }
            let j = y as usize * w as usize + x as usize;
            let d = camera.depth_of(p);
            if d < z[j] {
                z[j] = d;
                color[j] = [f.color[i][0], f.color[i][1], f.color[i][2], 255];
            }
        }
    }
    let mut known: Vec<bool> = z.iter().map(|d| d.is_finite()).collect();
    inpaint(&mut color, &mut known, w, h, 3.0);
    color
}

/// Telea-like fast-marching inpainting: the unknown pixels are visited in order of their
/// arrival distance `T` from the known region (Dijkstra over 8-neighbours with Euclidean
/// steps), each set to the mean of the known pixels (original or already filled) within
/// `radius`, weighted by `1 / d^2` and `1 / (1 + |T_p - T_q|)` (Telea's distance and level-set
/// terms; his direction term is left out). Pixels with no known pixel anywhere stay as they are.
fn inpaint(color: &mut [[u8; 4]], known: &mut [bool], w: u32, h: u32, radius: f64) {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let (w, h) = (w as usize, h as usize);
    let n = w * h;
    let mut t = vec![f64::INFINITY; n];
    let mut heap = BinaryHeap::new();
    let neighbours = |i: usize| {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        (-1..=1i64).flat_map(move |dy| {
            (-1..=1i64).filter_map(move |dx| {
                let (xx, yy) = (x + dx, y + dy);
                ((dx, dy) != (0, 0) && xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h)
                    .then(|| {
                        (
                            yy as usize * w + xx as usize,
                            ((dx * dx + dy * dy) as f64).sqrt(),
                        )
                    })
            })
        })
    };
    for i in 0..n {
        if known[i] {
            t[i] = 0.0;
        }
    }
    for i in 0..n {
        if known[i] {
            for (j, step) in neighbours(i) {
                if !known[j] && step < t[j] {
                    t[j] = step;
                    heap.push(Reverse((step.to_bits(), j)));
                }
            }
        }
    }
    let r = radius.ceil() as i64;
    while let Some(Reverse((bits, i))) = heap.pop() {
        if known[i] || f64::from_bits(bits) > t[i] {
            continue;
        }
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        let mut sum = [0.0f64; 3];
        let mut wsum = 0.0;
        for dy in -r..=r {
            for dx in -r..=r {
                let (xx, yy) = (x + dx, y + dy);
                let d2 = (dx * dx + dy * dy) as f64;
                if d2 == 0.0 || d2 > radius * radius {
                    continue;
                }
                if xx < 0 || yy < 0 || xx as usize >= w || yy as usize >= h {
                    continue;
                }
                let j = yy as usize * w + xx as usize;
                if !known[j] {
                    continue;
                }
                let wt = 1.0 / d2 / (1.0 + (t[i] - t[j]).abs());
                for k in 0..3 {
                    sum[k] += wt * color[j][k] as f64;
                }
                wsum += wt;
            }
        }
        if wsum > 0.0 {
            for k in 0..3 {
                color[i][k] = (sum[k] / wsum).round() as u8;
            }
        }
        known[i] = true;
        for (j, step) in neighbours(i) {
            let tj = t[i] + step;
            if !known[j] && tj < t[j] {
                t[j] = tj;
                heap.push(Reverse((tj.to_bits(), j)));
            }
        }
    }
}

/// Motorcycle: the right view from the left image and its ground-truth disparity alone.
fn motorcycle(root: &Path) -> Result<Scored, Box<dyn std::error::Error>> {
    let dir = root.join("assets/motorcycle");
    let k = Intrinsics::new(994.978, DVec2::new(311.193, 254.877));
    let (baseline_m, doffs) = (0.193001, 31.086);
    let left = load_color(dir.join("left.png"))?;
    let right = load_color(dir.join("right.png"))?;
    let disp = load_pfm_map(dir.join("disp_left.pfm"), &MapEncoding::default())?;
    let layer = DepthLayer::from_disparity(left.clone(), &disp, k, baseline_m, doffs)?;
    let cam2 = layer
        .rectified_second_camera()
        .ok_or("the disparity layer has no rectified second camera")?;
    let (w, h) = (right.width, right.height);
    // What the left ground truth reaches in the right view: its valid depths carried over.
    let measured = MeshSettings {
        occlusion_fill: false,
        ..MeshSettings::default()
    };
    let reached = layer.second_view(&right, &cam2, 0, &measured)?;
    let seen: Vec<bool> = (0..reached.frame.len())
        .map(|i| reached.frame.is_covered(i))
        .collect();
    let all = vec![true; seen.len()];
    let unseen: Vec<bool> = seen.iter().map(|s| !s).collect();
    let left_view = layer.reference_view(0)?;
    // Oracle: the left image sampled bilinearly where the ground truth maps each seen pixel.
    let orc: Vec<[u8; 4]> = (0..seen.len())
        .map(|i| {
            if !seen[i] {
                return [0, 0, 0, 255];
            }
            let px = DVec2::new((i % w as usize) as f64 + 0.5, (i / w as usize) as f64 + 0.5);
            let p = cam2.back_project(px, reached.frame.depth[i] as f64);
            match layer.camera.project(p) {
                Some(q) => exact::bilinear_rgba(&left.pixels, left.width, left.height, q),
                None => [0, 0, 0, 255],
            }
        })
        .collect();
    // The pipeline's input: the left view alone, its unknown disparities filled by the
    // occlusion rule along the rows (the default), or left out (the paper's).
    let views = layer.views(0, None, &MeshSettings::default())?;
    let filled_px = views[0].counts().inferred;
    let env = Environment::new(
        "motorcycle",
        LayerSource::views(views.into_iter().map(|v| v.view).collect()),
    )?;
    let mut env = env;
    env.update();
    let (default, paper) = render_both(&env, &cam2, w, h)?;
    let base = baseline(&[left_view], &cam2, w, h);
    let truth: Vec<[u8; 4]> = right
        .pixels
        .iter()
        .map(|c| [c[0], c[1], c[2], 255])
        .collect();
    let none = vec![false; seen.len()];
    // Columns: all, seen, (unseen in the disoccluded column), outside and silhouette unknown.
    let masks = [&all, &seen, &unseen, &none, &none, &none];
    let rows = score_rows(
        "Motorcycle right from left (unseen in the disoccluded column)",
        &truth,
        w,
        h,
        &masks,
        &default,
        &paper,
        &orc,
        &base,
    )?;
    let half = |img: &[[u8; 4]]| downsample2(img, w, h);
    let (hw, hh) = (w / 2, h / 2);
    let strip = side_by_side(
        hw,
        hh,
        &[&half(&truth), &half(&default), &half(&paper), &half(&base)],
    );
    Ok(Scored {
        rows,
        counts: [
            all.len(),
            PixelClasses::count(&seen),
            PixelClasses::count(&unseen),
            0,
            0,
            0,
        ],
        strip: Some(("motorcycle_right".to_string(), hw * 4, hh, strip)),
        notes: vec![format!(
            "Motorcycle: {filled_px} left pixels without ground-truth disparity got a depth by \
             the occlusion rule; {} of the right view's {} pixels are unseen.",
            PixelClasses::count(&unseen),
            all.len()
        )],
    })
}

/// `assets/motorcycle.ron` frame 10 at 1280x720 with the default settings: the pixels only
/// completion reached, and those left empty.
fn side_view(root: &Path) -> Result<(usize, usize, usize), Box<dyn std::error::Error>> {
    let scene = SceneDescription::load(root.join("assets/motorcycle.ron"))?;
    let built = scene.build_environment()?;
    let env = &built.environment;
    let bg = env.reference_cameras()[0];
    let size = env.reference_size();
    let (w, h) = scene.camera_path.output_size(size, Some((1280, 720)));
    let k = scene
        .camera_path
        .intrinsics_for((w, h), &bg.intrinsics, size);
    let camera = Camera::new(k, scene.camera_path.pose_at(10).compose(&bg.pose));
    let mut r = EnvironmentRenderer::new();
    let view = r.render(env, &camera, w, h, &scene.output_settings().view_settings())?;
    Ok((view.stats.completed, view.stats.empty, (w * h) as usize))
}

/// Images of one size side by side.
fn side_by_side(w: u32, h: u32, images: &[&[[u8; 4]]]) -> Vec<[u8; 4]> {
    let (w, h) = (w as usize, h as usize);
    let mut out = Vec::with_capacity(w * h * images.len());
    for y in 0..h {
        for img in images {
            out.extend_from_slice(&img[y * w..(y + 1) * w]);
        }
    }
    out
}

/// Halves an image by averaging 2x2 blocks.
fn downsample2(img: &[[u8; 4]], w: u32, h: u32) -> Vec<[u8; 4]> {
    let (w, hw, hh) = (w as usize, w as usize / 2, h as usize / 2);
    let mut out = Vec::with_capacity(hw * hh);
    for y in 0..hh {
        for x in 0..hw {
            let mut c = [0u32; 4];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = img[(2 * y + dy) * w + 2 * x + dx];
                for k in 0..4 {
                    c[k] += p[k] as u32;
                }
            }
            out.push(c.map(|v| ((v + 2) / 4) as u8));
        }
    }
    out
}

/// The analytic world seen from a virtual camera amid four references (see the module docs),
/// rendered from the 2 references the selection picks (the default) and from all four.
fn surrounded(
    w: u32,
    h: u32,
    layered: bool,
    errors: Option<&Path>,
) -> Result<Scored, Box<dyn std::error::Error>> {
    use bevy_layered_ibr::references::{ReferenceMerge, ReferenceSettings};
    let (scene, mut k) = scene_for(w);
    k.principal.y = h as f64 / 2.0;
    // Reference 0 at the world origin: the layered input's placements are relative to the
    // background's first camera.
    let centre = DVec3::new(0.45, 0.0, 0.0);
    let refs_cam: Vec<Camera> = [
        DVec3::new(-0.45, 0.0, 0.0),
        DVec3::new(0.45, 0.0, 0.0),
        DVec3::new(0.0, -0.35, 0.0),
        DVec3::new(0.0, 0.35, 0.0),
    ]
    .iter()
    .map(|&d| Camera::new(k, Pose::from_center(DMat3::IDENTITY, centre + d)))
    .collect();
    let virt = Camera::new(
        k,
        Pose::from_center(
            DMat3::from_rotation_y(1.5f64.to_radians())
                * DMat3::from_rotation_x(-1.0f64.to_radians()),
            centre + DVec3::new(0.05, 0.03, 0.1),
        ),
    );
    let refs: Vec<ReferenceView> = refs_cam
        .iter()
        .map(|c| scene.flat_view(c, w, h))
        .collect::<Result<_, _>>()?;
    let truth = scene.cast(&virt, w, h, |_| true)?;
    let classes = PixelClasses::new(&truth, &virt, &refs);
    let env = if layered {
        scene.layered_environment(&refs_cam, w, h)?
    } else {
        scene.flat_environment(&refs_cam, w, h)?
    };
    let name = format!("analytic {w}x{h} {}, 4 references around", kind(layered));
    let mut r = EnvironmentRenderer::new();
    let mut render = |count: usize, merge: ReferenceMerge| {
        let mut s = ViewSettings::default();
        s.render.references = ReferenceSettings { count, merge };
        r.render(&env, &virt, w, h, &s)
            .map(|out| (colors(&out.frame), out.stats.covered))
    };
    if let Some(dir) = errors {
        for count in [2, 4] {
            let mut s = ViewSettings::default();
            s.render.references.count = count;
            let mut r = EnvironmentRenderer::new();
            let view = r.render(&env, &virt, w, h, &s)?;
            diagnose(dir, &format!("{name}, {count}"), &truth, view, &classes)?;
        }
    }
    let (two, covered2) = render(2, ReferenceMerge::ZTest)?;
    let (four, covered4) = render(4, ReferenceMerge::ZTest)?;
    let (angular, _) = render(4, ReferenceMerge::Angular)?;
    let base = baseline(&refs, &virt, w, h);
    // The baseline from the references the default render used (a fair comparison with it).
    let mut selector = EnvironmentRenderer::new();
    selector.render(&env, &virt, w, h, &ViewSettings::default())?;
    let used: Vec<usize> = selector.selected().to_vec();
    let same: Vec<ReferenceView> = used.iter().map(|&i| refs[i].clone()).collect();
    let base_same = baseline(&same, &virt, w, h);
    if errors.is_some() && !layered {
        for a in 0..refs_cam.len() {
            for b in a + 1..refs_cam.len() {
                let pair = scene.flat_environment(&[refs_cam[a], refs_cam[b]], w, h)?;
                let mut r = EnvironmentRenderer::new();
                let out = r.render(&pair, &virt, w, h, &ViewSettings::default())?;
                let c = out.stats.covered;
                let p = psnr(&colors(&out.frame), &truth.color, None).ok();
                eprintln!(
                    "pairs: {name}: references {a},{b}: covered {c}, whole frame {}",
                    fmt(p)
                );
            }
        }
    }
    let orc = oracle(&classes, &refs);
    let off_band: Vec<bool> = classes
        .disoccluded
        .iter()
        .zip(&classes.silhouette)
        .map(|(&d, &s)| d && !s)
        .collect();
    let masks = [
        &classes.all,
        &classes.seen,
        &classes.disoccluded,
        &off_band,
        &classes.outside,
        &classes.silhouette,
    ];
    let score = |img: &[[u8; 4]]| -> [Option<f64>; 6] {
        let mut out = [None; 6];
        for (k, m) in masks.iter().enumerate() {
            out[k] = psnr(img, &truth.color, Some(m)).ok();
        }
        out
    };
    let mut rows = vec![];
    for (pipeline, img) in [
        ("default", &two),
        ("4 references", &four),
        ("4, angular", &angular),
        ("baseline", &base_same),
        ("baseline, all 4", &base),
    ] {
        rows.push(Row {
            scene: name.clone(),
            pipeline,
            psnr: score(img),
            ssim: Some(ssim(img, &truth.color, w, h)?),
        });
    }
    let mut orc_psnr = [None; 6];
    orc_psnr[1] = psnr(&orc, &truth.color, Some(&classes.seen)).ok();
    rows.insert(
        3,
        Row {
            scene: name.clone(),
            pipeline: "oracle",
            psnr: orc_psnr,
            ssim: None,
        },
    );
    let (p2, p4) = (rows[0].psnr[0], rows[1].psnr[0]);
    // Views numbered from 1 as everywhere: 1 left, 2 right, 3 above, 4 below.
    let named: Vec<usize> = used.iter().map(|i| i + 1).collect();
    let note = format!(
        "{name}: the transfer covers {covered4} pixels from 4 references against {covered2} from \
         the 2 the default selects (views {named:?} of 1 left, 2 right, 3 above, 4 below); whole \
         frame {} dB against {} dB",
        fmt(p4),
        fmt(p2)
    );
    eprintln!("evaluate: {note}");
    Ok(Scored {
        rows,
        counts: masks.map(|m| PixelClasses::count(m)),
        strip: None,
        notes: vec![note],
    })
}

/// Error pictures of one render against the exact view, written to `dir/<name>.png` (spaces and
/// commas as `_`): left to right the exact view, the render, `4 |render - exact|` per channel,
/// and the surface map: grey where the render's depth agrees with the exact depth within 1 %,
/// red where it is nearer (a nearer surface shown: a silhouette dilated, a fill that took the
/// foreground), blue where it is farther (a silhouette eroded, a surface dropped), black where
/// it is empty; each pixel's class tints the grey (seen grey, disoccluded magenta, outside
/// cyan, silhouette band yellow). Prints, per class, the pixels nearer / farther / agreeing
/// and the share of the class's squared error each group holds.
fn diagnose(
    dir: &Path,
    name: &str,
    truth: &Frame,
    view: &bevy_layered_ibr::view::RenderedView,
    classes: &PixelClasses,
) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(dir)?;
    let frame = &view.frame;
    let mut completed = vec![false; frame.len()];
    for &p in view.completed_pixels() {
        completed[p as usize] = true;
    }
    // The stage that gave a pixel its value: 0 transfer, 1 intralayer fill, 2 interlayer
    // fill, 3 exterior (by a fill), 4 completion.
    let stage = |i: usize| -> usize {
        use bevy_layered_ibr::holes::HoleKind;
        if completed[i] {
            return 4;
        }
        match view.holes.kind(i) {
            None => 0,
            Some(HoleKind::Intralayer) => 1,
            Some(HoleKind::Interlayer) => 2,
            Some(_) => 3,
        }
    };
    let (w, h) = (truth.width(), truth.height());
    let n = truth.len();
    let err = |i: usize| -> f64 {
        (0..3)
            .map(|k| (frame.color[i][k] as f64 - truth.color[i][k] as f64).powi(2))
            .sum::<f64>()
            / 3.0
    };
    // 0 agrees, 1 nearer, 2 farther, 3 empty.
    let surface = |i: usize| -> usize {
        if frame.layer[i] == bevy_layered_ibr::frame::NO_LAYER {
            return 3;
        }
        let (z, t) = (frame.depth[i] as f64, truth.depth[i] as f64);
        if !t.is_finite() {
            return 2;
        }
        if z < t * 0.99 {
            1
        } else if z > t * 1.01 {
            2
        } else {
            0
        }
    };
    let mut abs = Vec::with_capacity(n);
    let mut map = Vec::with_capacity(n);
    for i in 0..n {
        let mut e = [0u8, 0, 0, 255];
        for (k, v) in e.iter_mut().take(3).enumerate() {
            let d = (frame.color[i][k] as i32 - truth.color[i][k] as i32).unsigned_abs();
            *v = (4 * d).min(255) as u8;
        }
        abs.push(e);
        map.push(match surface(i) {
            1 => [230, 40, 40, 255],
            2 => [40, 80, 230, 255],
            3 => [0, 0, 0, 255],
            _ if classes.silhouette[i] => [170, 170, 90, 255],
            _ if classes.disoccluded[i] => [170, 90, 170, 255],
            _ if classes.outside[i] => [90, 170, 170, 255],
            _ => [128, 128, 128, 255],
        });
    }
    let shown = colors(frame);
    let strip = side_by_side(w, h, &[&truth.color, &shown, &abs, &map]);
    let file: String = name
        .chars()
        .map(|c| if c == ' ' || c == ',' { '_' } else { c })
        .collect();
    write_png_rgba(dir.join(format!("{file}.png")), w * 4, h, &strip)?;
    for (class, mask) in [
        ("seen", &classes.seen),
        ("disoccluded", &classes.disoccluded),
        ("outside", &classes.outside),
        ("silhouette", &classes.silhouette),
    ] {
        let mut count = [0usize; 4];
        let mut sq = [0.0f64; 4];
        let mut by_stage = [[0usize; 5]; 4];
        for i in (0..n).filter(|&i| mask[i]) {
            let s = surface(i);
            count[s] += 1;
            sq[s] += err(i);
            by_stage[s][stage(i)] += 1;
        }
        let total: f64 = sq.iter().sum::<f64>().max(1e-9);
        let all: usize = count.iter().sum();
        let psnr_of = |s: f64, c: usize| {
            if c == 0 || s == 0.0 {
                "-".to_string()
            } else {
                format!("{:.1}", 10.0 * (65025.0 / (s / c as f64)).log10())
            }
        };
        eprintln!(
            "errors: {name}: {class} ({all} px): agrees {} ({:.0} % of the error, {} dB), nearer {} \
             ({:.0} %, {} dB), farther {} ({:.0} %, {} dB), empty {}",
            count[0],
            100.0 * sq[0] / total,
            psnr_of(sq[0], count[0]),
            count[1],
            100.0 * sq[1] / total,
            psnr_of(sq[1], count[1]),
            count[2],
            100.0 * sq[2] / total,
            psnr_of(sq[2], count[2]),
            count[3]
        );
        eprintln!(
            "errors: {name}: {class}: by stage (transfer, intralayer, interlayer, exterior, \
             completion): agrees {:?}, nearer {:?}, farther {:?}",
            by_stage[0], by_stage[1], by_stage[2]
        );
    }
    Ok(())
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

fn table(all: &[Scored]) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| scene | pipeline | all | SSIM | seen | disoccluded | disoccluded off the band | outside | silhouette |"
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|");
    for s in all {
        for r in &s.rows {
            let _ = writeln!(
                t,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.scene,
                r.pipeline,
                fmt(r.psnr[0]),
                r.ssim.map_or("-".into(), |v| format!("{v:.4}")),
                fmt(r.psnr[1]),
                fmt(r.psnr[2]),
                fmt(r.psnr[3]),
                fmt(r.psnr[4]),
                fmt(r.psnr[5]),
            );
        }
    }
    debug_assert_eq!(CLASSES.len(), 6);
    t
}

/// Whether each target of issue 13 holds, with the numbers.
fn targets(all: &[Scored], side: &(usize, usize, usize)) -> String {
    let mut t = String::new();
    let get = |s: &Scored, p: &str, k: usize| {
        s.rows
            .iter()
            .find(|r| r.pipeline == p)
            .and_then(|r| r.psnr[k])
    };
    let yes = |b: bool| if b { "holds" } else { "does not hold" };
    for s in all {
        let name = &s.rows[0].scene;
        if let (Some(d), Some(b)) = (get(s, "default", 0), get(s, "baseline", 0)) {
            let _ = writeln!(
                t,
                "- {name}: whole frame {d:.2} dB against the baseline's {b:.2} (target +2 dB: {})",
                yes(d >= b + 2.0)
            );
        }
        if let (Some(d), Some(b)) = (get(s, "4 references", 0), get(s, "baseline, all 4", 0)) {
            let _ = writeln!(
                t,
                "- {name}: whole frame from all 4 references {d:.2} dB against the baseline's \
                 from all 4, {b:.2} (target +2 dB: {})",
                yes(d >= b + 2.0)
            );
        }
        if let (Some(d), Some(o)) = (get(s, "4 references", 1), get(s, "oracle", 1)) {
            let _ = writeln!(
                t,
                "- {name}: seen from all 4 references {d:.2} dB against the oracle's {o:.2} \
                 (target within 0.5 dB: {})",
                yes(d >= o - 0.5)
            );
        }
        if let (Some(d), Some(o)) = (get(s, "default", 1), get(s, "oracle", 1)) {
            let _ = writeln!(
                t,
                "- {name}: seen {d:.2} dB against the oracle's {o:.2} (target within 0.5 dB: {})",
                yes(d >= o - 0.5)
            );
        }
        if name.contains("layered")
            && let (Some(dis), Some(seen)) = (get(s, "default", 2), get(s, "default", 1))
        {
            let off = get(s, "default", 3).map_or("-".into(), |v| format!("{v:.2}"));
            let _ = writeln!(
                t,
                "- {name}: disoccluded {dis:.2} dB against seen {seen:.2} (target within 1.5 dB: \
                 {}); off the silhouette band the disoccluded pixels score {off} dB",
                yes(dis >= seen - 1.5)
            );
        }
    }
    let (completed, empty, total) = *side;
    let unfilled = 100.0 * (completed + empty) as f64 / total as f64;
    let _ = writeln!(
        t,
        "- motorcycle.ron frame 10 at 1280x720 (default settings): {empty} pixels left empty, \
         {completed} ({unfilled:.2} % of the frame) reached only by completion, the guess beyond \
         what the references see (target under 0.5 % unfilled: {} counting those as unfilled, \
         {} counting only empty pixels)",
        yes(unfilled < 0.5),
        yes(100.0 * empty as f64 / (total as f64) < 0.5)
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inpainting_keeps_known_pixels_and_fills_a_constant_hole_with_the_constant() {
        let (w, h) = (20u32, 10u32);
        let mut img = vec![[50u8, 100, 150, 255]; 200];
        let mut known = vec![true; 200];
        for y in 3..7 {
            for x in 5..15 {
                img[y * 20 + x] = [0, 0, 0, 255];
                known[y * 20 + x] = false;
            }
        }
        inpaint(&mut img, &mut known, w, h, 3.0);
        assert!(known.iter().all(|&k| k));
        assert!(img.iter().all(|&c| c == [50, 100, 150, 255]));
    }

    #[test]
    fn inpainting_a_ramp_stays_between_its_sides() {
        // A horizontal ramp with a hole: every filled value lies within the ramp's range over
        // the hole's columns widened by the radius.
        let (w, h) = (40u32, 12u32);
        let ramp = |x: usize| (x * 6) as u8;
        let mut img: Vec<[u8; 4]> = (0..w * h)
            .map(|i| {
                let v = ramp((i % w) as usize);
                [v, v, v, 255]
            })
            .collect();
        let mut known = vec![true; img.len()];
        for y in 2..10 {
            for x in 15..25 {
                known[y * 40 + x] = false;
                img[y * 40 + x] = [0, 0, 0, 255];
            }
        }
        inpaint(&mut img, &mut known, w, h, 3.0);
        for y in 2..10 {
            for x in 15..25 {
                let v = img[y * 40 + x][0];
                assert!(v >= ramp(12) && v <= ramp(27), "({x},{y}) {v}");
            }
        }
    }

    #[test]
    fn the_baseline_warps_a_reference_onto_itself_exactly() {
        let (scene, mut k) = scene_for(64);
        k.principal.y = 24.0;
        let cam = Camera::new(k, Pose::IDENTITY);
        let r = scene.flat_view(&cam, 64, 48).unwrap();
        let out = baseline(std::slice::from_ref(&r), &cam, 64, 48);
        for i in 0..out.len() {
            assert_eq!(out[i][..3], r.frame.color[i][..3]);
        }
    }
}
