//! Two photos in, their registration, epipolar geometry and a few novel views out.
//!
//! ```sh
//! cargo run --release --example register -- [IMAGE1 IMAGE2] [--out DIR] [--disparity GT.pfm]
//!     [--calibration REF.ron [--undistort] [--known-intrinsics]] [--settings S.ron] [--no-cache]
//! ```
//!
//! Runs [`register_files`] (hierarchical spline-based registration, robust `F`, focal length,
//! pose, tensor; the result is cached beside IMAGE1 unless `--no-cache`) and writes to DIR:
//! `flow.png` (direction as hue, length as brightness; unreliable pixels black),
//! `disparity.png` (`x1 - x2` as grey, unreliable pixels red), `confidence.png`,
//! `epipolar1.png` / `epipolar2.png` (matches and their epipolar lines on both images),
//! `correspondence.pfm` (the map as `(dx, dy, valid)`, usable as a scene's `Flow`
//! correspondence), and `view_N.png`, novel views from the correspondence layer between and
//! beyond the two cameras. With no images it registers `assets/motorcycle/` and compares with
//! its ground-truth disparity, including view synthesis of the right image from the recovered
//! correspondence and from the ground truth.
//!
//! `--calibration` compares `F`, focal length and pose with a reference (`assets/opencv/*.ron`);
//! `--undistort` first removes the lens distortion it gives (the undistorted images are written
//! to DIR and registered from there); `--known-intrinsics` gives its intrinsics to the
//! registration instead of recovering the focal length.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose};
use bevy_layered_ibr::error::IbrError;
use bevy_layered_ibr::frame::ReferenceView;
use bevy_layered_ibr::io::{
    ColorImage, MapEncoding, load_pfm_map, write_pfm, write_png_rgba, write_png_rgba_bytes,
};
use bevy_layered_ibr::layer::correspondence::{
    CorrespondenceLayer, CorrespondenceMap, PairSettings,
};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::registration::evaluate::{
    ReferenceCalibration, disparity_errors, fundamental_distance, occluded_from_disparity,
    rotation_angle_deg, translation_angle_deg,
};
use bevy_layered_ibr::registration::undistort::undistort;
use bevy_layered_ibr::registration::{
    CacheStatus, FocalEstimate, FundamentalSource, PairRegistration, Progress,
    RegistrationSettings, Stage, register_files_with_progress, register_pair_with_progress,
};
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use glam::{DMat3, DQuat, DVec2, DVec3};

/// The Motorcycle pair's calibration (assets/ATTRIBUTION.md): focal, principal points, baseline.
const MOTO_FOCAL: f64 = 994.978;
const MOTO_PRINCIPAL_LEFT: (f64, f64) = (311.193, 254.877);
const MOTO_DOFFS: f64 = 31.086;
const MOTO_BASELINE: f64 = 0.193001;

struct Args {
    image1: PathBuf,
    image2: PathBuf,
    out: PathBuf,
    disparity: Option<PathBuf>,
    calibration: Option<PathBuf>,
    undistort: bool,
    known: bool,
    settings: Option<PathBuf>,
    cache: bool,
}

/// Two photos in, their registration, epipolar geometry and a few novel views out (to DIR).
#[derive(clap::Parser, Debug)]
struct Cli {
    /// The photos (default: assets/motorcycle/left.png and right.png, with --disparity
    /// assets/motorcycle/disp_left.pfm).
    #[arg(value_names = ["IMAGE1", "IMAGE2"], num_args = 2)]
    images: Vec<PathBuf>,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "out/register")]
    out: PathBuf,
    /// Middlebury ground-truth disparity of IMAGE1 (PFM): prints its errors.
    #[arg(long, value_name = "GT.pfm")]
    disparity: Option<PathBuf>,
    /// Reference calibration RON (see assets/opencv/): prints F, focal and pose errors.
    #[arg(long, value_name = "REF.ron")]
    calibration: Option<PathBuf>,
    /// Remove the reference's lens distortion first.
    #[arg(long, requires = "calibration")]
    undistort: bool,
    /// Use the reference's intrinsics instead of recovering the focal length.
    #[arg(long = "known-intrinsics", requires = "calibration")]
    known: bool,
    /// RegistrationSettings as RON (default: the defaults).
    #[arg(long, value_name = "S.ron")]
    settings: Option<PathBuf>,
    /// Always register, never read or write the cache.
    #[arg(long)]
    no_cache: bool,
}

impl From<Cli> for Args {
    fn from(cli: Cli) -> Self {
        let (image1, image2, disparity) = match <[PathBuf; 2]>::try_from(cli.images) {
            Ok([a, b]) => (a, b, cli.disparity),
            // clap lets through two images or none.
            Err(_) => {
                let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/motorcycle");
                let gt = cli.disparity.unwrap_or(root.join("disp_left.pfm"));
                (root.join("left.png"), root.join("right.png"), Some(gt))
            }
        };
        Args {
            image1,
            image2,
            out: cli.out,
            disparity,
            calibration: cli.calibration,
            undistort: cli.undistort,
            known: cli.known,
            settings: cli.settings,
            cache: !cli.no_cache,
        }
    }
}

fn main() -> ExitCode {
    let a = Args::from(<Cli as clap::Parser>::parse());
    match run(&a) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("register: {e}");
            ExitCode::from(1)
        }
    }
}

/// The registration's progress as one stderr line rewritten in place: it reports a handful of
/// pyramid levels and stages, which a plain line shows as well as a progress-bar crate would.
fn show_progress(p: Progress) {
    eprint!(
        "\rregistering: {:>3.0} % ({:?})          ",
        100.0 * p.fraction,
        p.stage
    );
    if p.stage == Stage::Done {
        eprintln!();
    }
}

fn run(a: &Args) -> Result<(), IbrError> {
    std::fs::create_dir_all(&a.out).map_err(|e| IbrError::io(&a.out, e))?;
    let mut settings = match &a.settings {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| IbrError::io(p, e))?;
            ron::from_str(&text).map_err(|e| IbrError::bad_file(p, e.to_string()))?
        }
        None => RegistrationSettings::default(),
    };
    let reference = a
        .calibration
        .as_ref()
        .map(ReferenceCalibration::load)
        .transpose()?;
    if a.known
        && let Some(r) = &reference
    {
        settings.geometry.intrinsics = Some([r.intrinsics1, r.intrinsics2]);
    }
    let (mut p1, mut p2) = (a.image1.clone(), a.image2.clone());
    if a.undistort
        && let Some(r) = &reference
    {
        let u1 = undistort(
            &bevy_layered_ibr::io::load_color(&p1)?,
            &r.intrinsics1,
            &r.distortion1,
        )?;
        let u2 = undistort(
            &bevy_layered_ibr::io::load_color(&p2)?,
            &r.intrinsics2,
            &r.distortion2,
        )?;
        p1 = a.out.join("undistorted1.png");
        p2 = a.out.join("undistorted2.png");
        write_png_rgba(&p1, u1.width, u1.height, &u1.pixels)?;
        write_png_rgba(&p2, u2.width, u2.height, &u2.pixels)?;
        println!(
            "undistorted with the reference's lens model: {} {}",
            p1.display(),
            p2.display()
        );
    }
    let (img1, img2, reg) = if a.cache {
        let (i1, i2, reg, status) =
            register_files_with_progress(&p1, &p2, &settings, &show_progress)?;
        match &status {
            CacheStatus::Loaded(p) => println!("loaded from the cache {}", p.display()),
            CacheStatus::Written(p) => println!("registered; cached in {}", p.display()),
            CacheStatus::NotWritten(why) => println!("registered; not cached: {why}"),
        }
        (i1, i2, reg)
    } else {
        let i1 = bevy_layered_ibr::io::load_color(&p1)?;
        let i2 = bevy_layered_ibr::io::load_color(&p2)?;
        let reg = register_pair_with_progress(&i1, &i2, &settings, &show_progress)?;
        (i1, i2, reg)
    };
    report(&reg);
    write_pictures(a, &img1, &img2, &reg)?;
    if let Some(r) = &reference {
        compare_calibration(&reg, r, img1.width, img1.height);
    }
    if let Some(gt) = &a.disparity {
        compare_disparity(&reg, gt, &img1, &img2)?;
    }
    novel_views(a, &img1, &img2, &reg)?;
    Ok(())
}

fn report(reg: &PairRegistration) {
    println!("registration: {:.2} s in all", reg.seconds);
    for t in &reg.flow.timings {
        if t.pass == 2 {
            println!("  sparse stage: {:.3} s", t.seconds);
            continue;
        }
        println!(
            "  {} level {} ({}x{}, {} control points): {:.3} s, {} steps, cost/px {:.2}",
            if t.pass == 0 { "free    " } else { "epipolar" },
            t.level,
            t.width,
            t.height,
            t.control_points,
            t.seconds,
            t.accepted,
            t.cost_per_pixel
        );
    }
    let f = &reg.flow.forward;
    let g = &reg.geometry;
    println!(
        "reliable matches: {:.1}% of image 1 ({} of {})",
        100.0 * f.valid_count() as f64 / f.flow.len() as f64,
        f.valid_count(),
        f.flow.len()
    );
    match &g.sparse {
        Some(sp) => println!(
            "sparse stage: {} + {} corners, {} distinctive matches, {} RANSAC inliers, {} after \
             guided matching (Sampson RMS {:.3} px)",
            sp.corners[0], sp.corners[1], sp.matches, sp.inliers, sp.guided_inliers, sp.sampson_rms
        ),
        None => println!("sparse stage: no geometry (the dense stage ran alone)"),
    }
    let source = match g.fundamental_source {
        FundamentalSource::Dense => "the dense flow",
        FundamentalSource::SparseGuided => {
            "the sparse inliers and the flow samples on their epipolar lines (the dense flow \
             alone disagreed)"
        }
    };
    println!(
        "F from {source}: {} samples, {} inliers, Sampson RMS {:.3} px, homography explains {:.1}%, \
         split-half disagreement {:.3} px",
        g.samples,
        g.inliers,
        g.sampson_rms,
        100.0 * g.homography_share,
        g.split_half_px
    );
    let m = g.fundamental;
    for r in 0..3 {
        println!(
            "  [{:+.6e} {:+.6e} {:+.6e}]",
            m.col(0)[r],
            m.col(1)[r],
            m.col(2)[r]
        );
    }
    println!("epipoles: {:?} {:?}", g.epipole1, g.epipole2);
    println!(
        "the cameras' F differs from it by {:.3} px (mean symmetric epipolar distance)",
        fundamental_distance(
            &g.camera_fundamental,
            &g.fundamental,
            f.width as u32,
            f.height as u32
        )
    );
    match &g.focal {
        FocalEstimate::Known { focal } => println!("focal length: given, {focal:.1} px"),
        FocalEstimate::Recovered {
            focal,
            uncertainty,
            reprojection_rms,
            closed_form,
        } => println!(
            "focal length: recovered {focal:.1} +- {uncertainty:.1} px (reprojection RMS \
             {reprojection_rms:.3} px; closed form {})",
            closed_form.map_or("none".into(), |v| format!("{v:.1}"))
        ),
        FocalEstimate::NotRecoverable { reason, assumed } => {
            println!(
                "focal length: NOT RECOVERABLE: {reason}; views use an assumed {assumed:.1} px"
            )
        }
    }
    let (axis, angle) = DQuat::from_mat3(&g.pose.rotation).to_axis_angle();
    println!(
        "pose of camera 2: rotation {:.2} deg about {:.3?}, translation direction {:.4?}",
        angle.to_degrees(),
        axis,
        g.pose.translation
    );
}

fn compare_calibration(reg: &PairRegistration, r: &ReferenceCalibration, w: u32, h: u32) {
    let g = &reg.geometry;
    println!("against {}:", r.source);
    match (&g.focal, g.focal.recovered()) {
        (_, Some(f)) => println!(
            "  focal length {:.1} px vs {:.1} px: {:+.1}%",
            f,
            r.intrinsics1.focal,
            100.0 * (f / r.intrinsics1.focal - 1.0)
        ),
        (FocalEstimate::Known { focal }, None) => println!(
            "  focal length given ({focal:.1} px; reference {:.1} px), not estimated",
            r.intrinsics1.focal
        ),
        (_, None) => println!(
            "  focal length not recoverable from this pair (reference {:.1} px)",
            r.intrinsics1.focal
        ),
    }
    if let Some(p) = r.pose {
        println!(
            "  rotation error {:.2} deg (reference rotation {:.2} deg), translation direction \
             error {:.2} deg",
            rotation_angle_deg(&g.pose.rotation, &p.rotation),
            rotation_angle_deg(&p.rotation, &DMat3::IDENTITY),
            translation_angle_deg(g.pose.translation, p.translation)
        );
        if let Some(fr) = r.fundamental() {
            println!(
                "  F vs the reference F: mean symmetric epipolar distance {:.2} px",
                fundamental_distance(&g.fundamental, &fr, w, h)
            );
        }
    }
    for (note, p) in &r.other_poses {
        println!(
            "  vs {note}: rotation {:.2} deg, translation direction {:.2} deg",
            rotation_angle_deg(&g.pose.rotation, &p.rotation),
            translation_angle_deg(g.pose.translation, p.translation)
        );
    }
}

/// The Motorcycle cameras of the ground truth (right camera one baseline along +x).
fn motorcycle_cameras() -> (Camera, Camera) {
    let p = DVec2::new(MOTO_PRINCIPAL_LEFT.0, MOTO_PRINCIPAL_LEFT.1);
    let k1 = Intrinsics::new(MOTO_FOCAL, p);
    let k2 = Intrinsics::new(MOTO_FOCAL, p + DVec2::new(MOTO_DOFFS, 0.0));
    let pose2 = Pose::new(DMat3::IDENTITY, DVec3::new(-MOTO_BASELINE, 0.0, 0.0));
    (Camera::new(k1, Pose::IDENTITY), Camera::new(k2, pose2))
}

/// PSNR of reference view 1 transferred into camera 2 against the real image 2, on the pixels
/// the transfer covers, and the covered share.
fn synthesis_psnr(layer: &CorrespondenceLayer, img2: &ColorImage) -> Result<(f64, f64), IbrError> {
    let view = layer.first_view(0)?;
    let mut renderer = ViewRenderer::new();
    let settings = RenderSettings::default();
    let out = renderer.render(&[&view], &layer.camera2, img2.width, img2.height, &settings)?;
    let mask: Vec<bool> = (0..out.frame.len())
        .map(|i| out.frame.is_covered(i))
        .collect();
    let share = mask.iter().filter(|m| **m).count() as f64 / mask.len() as f64;
    Ok((psnr(&out.frame.color, &img2.pixels, Some(&mask))?, share))
}

fn compare_disparity(
    reg: &PairRegistration,
    path: &Path,
    img1: &ColorImage,
    img2: &ColorImage,
) -> Result<(), IbrError> {
    let gt = load_pfm_map(path, &MapEncoding::default())?;
    let f = &reg.flow.forward;
    let occ = occluded_from_disparity(&gt);
    let visible: Vec<bool> = occ.iter().map(|o| !o).collect();
    println!("disparity against {}:", path.display());
    for (name, only_valid, mask) in [
        ("all ground-truth pixels", false, None),
        ("non-occluded pixels", false, Some(visible.as_slice())),
        ("pixels marked reliable", true, None),
    ] {
        let e = disparity_errors(f, &gt, only_valid, mask)?;
        println!(
            "  {name}: {} px ({:.1}% of ground truth), mean abs error {:.3} px, >1 px {:.1}%, \
             >2 px {:.1}%",
            e.pixels,
            100.0 * e.coverage,
            e.mean_abs,
            100.0 * e.bad1,
            100.0 * e.bad2
        );
    }
    // View synthesis of the right image: the recovered correspondence with the recovered
    // cameras, and the ground-truth disparity with the true cameras.
    let settings = PairSettings::default();
    let recovered = reg.layer(img1.clone(), img2.clone(), &settings)?;
    let (c1, c2) = motorcycle_cameras();
    let truth = CorrespondenceLayer::new(
        img1.clone(),
        img2.clone(),
        &CorrespondenceMap::from_disparity(&gt),
        c1,
        c2,
        &settings,
    )?;
    let (pr, cr) = synthesis_psnr(&recovered, img2)?;
    let (pt, ct) = synthesis_psnr(&truth, img2)?;
    println!(
        "right image synthesised from the left one: recovered correspondence PSNR {pr:.2} dB \
         ({:.1}% covered), ground truth PSNR {pt:.2} dB ({:.1}% covered)",
        100.0 * cr,
        100.0 * ct
    );
    Ok(())
}

/// Hue wheel for a flow vector, brightness by its length relative to `max`.
fn flow_colour(u: [f32; 2], max: f32) -> [u8; 4] {
    let a = u[1].atan2(u[0]) / std::f32::consts::TAU + 0.5;
    let v = ((u[0] * u[0] + u[1] * u[1]).sqrt() / max).clamp(0.0, 1.0);
    let h = a * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let c = |k: f32| (255.0 * v * (0.25 + 0.75 * k)) as u8;
    [c(r), c(g), c(b), 255]
}

fn put(img: &mut ColorImage, x: i64, y: i64, c: [u8; 4]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width && (y as u32) < img.height {
        let i = y as usize * img.width as usize + x as usize;
        img.pixels[i] = c;
    }
}

/// Draws the part of the line `l` (homogeneous) inside the image.
fn draw_line(img: &mut ColorImage, l: DVec3, c: [u8; 4]) {
    let (w, h) = (img.width as f64, img.height as f64);
    if l.y.abs() > l.x.abs() {
        for x in 0..img.width {
            let xc = x as f64 + 0.5;
            let y = -(l.x * xc + l.z) / l.y;
            if y >= 0.0 && y < h {
                put(img, x as i64, y as i64, c);
            }
        }
    } else {
        for y in 0..img.height {
            let yc = y as f64 + 0.5;
            let x = -(l.y * yc + l.z) / l.x;
            if x >= 0.0 && x < w {
                put(img, x as i64, y as i64, c);
            }
        }
    }
}

fn draw_cross(img: &mut ColorImage, p: DVec2, c: [u8; 4]) {
    for d in -4..=4i64 {
        put(img, p.x as i64 + d, p.y as i64, c);
        put(img, p.x as i64, p.y as i64 + d, c);
    }
}

fn write_pictures(
    a: &Args,
    img1: &ColorImage,
    img2: &ColorImage,
    reg: &PairRegistration,
) -> Result<(), IbrError> {
    let f = &reg.flow.forward;
    let (w, h) = (f.width as u32, f.height as u32);
    let max = f
        .flow
        .iter()
        .zip(&f.valid)
        .filter(|(_, v)| **v)
        .map(|(u, _)| (u[0] * u[0] + u[1] * u[1]).sqrt())
        .fold(1.0f32, f32::max);
    let flow: Vec<[u8; 4]> = (0..f.flow.len())
        .map(|i| {
            if f.valid[i] {
                flow_colour(f.flow[i], max)
            } else {
                [0, 0, 0, 255]
            }
        })
        .collect();
    write_png_rgba(a.out.join("flow.png"), w, h, &flow)?;
    let disp: Vec<[u8; 4]> = (0..f.flow.len())
        .map(|i| {
            let d = (255.0 * (-f.flow[i][0] / max).clamp(0.0, 1.0)) as u8;
            if f.valid[i] {
                [d, d, d, 255]
            } else {
                [200, 0, 0, 255]
            }
        })
        .collect();
    write_png_rgba(a.out.join("disparity.png"), w, h, &disp)?;
    let conf: Vec<[u8; 4]> = f
        .confidence
        .iter()
        .map(|c| {
            let v = (255.0 * c.clamp(0.0, 1.0)) as u8;
            [v, v, v, 255]
        })
        .collect();
    write_png_rgba(a.out.join("confidence.png"), w, h, &conf)?;
    write_pfm(
        a.out.join("correspondence.pfm"),
        &reg.correspondence.to_flow(),
    )?;
    // Epipolar lines: a dozen confident matches spread over image 1.
    let fm = reg.geometry.fundamental;
    let (mut e1, mut e2) = (img1.clone(), img2.clone());
    let colours = [
        [255, 40, 40, 255],
        [40, 255, 40, 255],
        [60, 120, 255, 255],
        [255, 255, 0, 255],
        [255, 0, 255, 255],
        [0, 255, 255, 255],
    ];
    let mut k = 0;
    for gy in 1..4 {
        for gx in 1..5 {
            let (cx, cy) = (gx * f.width / 5, gy * f.height / 4);
            // The most confident valid pixel in a small window around the grid point.
            let best = (cy.saturating_sub(20)..(cy + 20).min(f.height))
                .flat_map(|y| (cx.saturating_sub(20)..(cx + 20).min(f.width)).map(move |x| (x, y)))
                .filter(|&(x, y)| f.valid[y * f.width + x])
                .max_by(|p, q| {
                    f.confidence[p.1 * f.width + p.0].total_cmp(&f.confidence[q.1 * f.width + q.0])
                });
            let Some((x, y)) = best else {
                continue;
            };
            let u = f.flow[y * f.width + x];
            let x1 = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            let x2 = x1 + DVec2::new(u[0] as f64, u[1] as f64);
            let c = colours[k % colours.len()];
            k += 1;
            draw_line(&mut e2, fm * x1.extend(1.0), c);
            draw_line(&mut e1, fm.transpose() * x2.extend(1.0), c);
            draw_cross(&mut e1, x1, c);
            draw_cross(&mut e2, x2, c);
        }
    }
    write_png_rgba(a.out.join("epipolar1.png"), e1.width, e1.height, &e1.pixels)?;
    write_png_rgba(a.out.join("epipolar2.png"), e2.width, e2.height, &e2.pixels)?;
    println!("pictures in {}", a.out.display());
    Ok(())
}

fn novel_views(
    a: &Args,
    img1: &ColorImage,
    img2: &ColorImage,
    reg: &PairRegistration,
) -> Result<(), IbrError> {
    let layer = reg.layer(img1.clone(), img2.clone(), &PairSettings::default())?;
    println!(
        "correspondence layer: {} depths, {} pixels without a match, {} off their epipolar \
         line, {} behind a camera",
        layer.stats.used, layer.stats.missing, layer.stats.off_epipolar, layer.stats.behind
    );
    let views: [ReferenceView; 2] = layer.reference_views(0)?;
    let (c1, c2) = reg.cameras();
    let rot = DQuat::from_mat3(&c2.pose.rotation);
    let mut renderer = ViewRenderer::new();
    let settings = RenderSettings::default();
    // Camera centres along the baseline (and a little beyond), orientation interpolated.
    for (n, s) in [0.25f64, 0.5, 0.75, 1.25].into_iter().enumerate() {
        let centre = c2.center() * s;
        // World-to-camera rotation interpolated; `from_center` takes camera-to-world.
        let r = DMat3::from_quat(DQuat::IDENTITY.slerp(rot, s.min(1.0)));
        let cam = Camera::new(c1.intrinsics, Pose::from_center(r.transpose(), centre));
        let out = renderer.render(
            &[&views[0], &views[1]],
            &cam,
            img1.width,
            img1.height,
            &settings,
        )?;
        let path = a.out.join(format!("view_{n}.png"));
        let bytes = out.frame.to_rgba8([0, 0, 0, 255]);
        write_png_rgba_bytes(&path, img1.width, img1.height, &bytes)?;
        println!(
            "view {n} at {s:.2} of the baseline: {:.1}% covered, {} holes filled, {} left",
            100.0 * out.stats.covered as f64 / out.frame.len() as f64,
            out.stats.filled + out.stats.extrapolated,
            out.frame.len() - out.frame.covered_count()
        );
    }
    Ok(())
}
