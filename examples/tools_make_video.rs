//! Renders a glTF model spinning into a matted video clip for a video layer: RGBA PNG frames
//! (alpha 0 outside the model), 16-bit PNG depth maps and a RON description with every frame's
//! camera (see `bevy_layered_ibr::layer::video`).
//!
//! ```text
//! cargo run --release --example tools_make_video -- [model.glb] [out_dir] [frames] [WIDTHxHEIGHT]
//! cargo run --release --example tools_make_video -- assets/models/BoxTextured.glb assets/video/spinning_box 24 160x120
//! ```
//!
//! The motion (the bundled clip's README repeats it, and tests rebuild it):
//! - the model, centred on its bounding sphere and scaled to radius 1, is tilted 20 degrees about
//!   the x axis and turned `360 * i / frames` degrees about the vertical (vision y) axis in frame
//!   `i` (so the loop is seamless);
//! - the camera looks at the origin from distance 2.5, 18 degrees above the horizon, swinging
//!   from 8 degrees left to 8 degrees right of the -Z axis over the clip (so the frames have
//!   different cameras); focal length `0.95 * width`, principal point at the image centre;
//! - depth is the camera-space Z, stored as `round(Z / 0.0001)` (0.1 mm units, 0 = no depth).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use bevy_layered_ibr::camera::{Camera, Intrinsics, Pose};
use bevy_layered_ibr::error::Result;
use bevy_layered_ibr::frame::{Frame, NO_LAYER};
use bevy_layered_ibr::io::{write_png_gray16, write_png_rgba};
use bevy_layered_ibr::layer::model::{Model, ModelRenderer};
use bevy_layered_ibr::layer::video::{FrameCamera, FrameDescription, VideoDescription};
use bevy_layered_ibr::placement::Placement;
use glam::{DMat3, DVec2, DVec3};

/// Depth units of the 16-bit PNGs.
const DEPTH_SCALE: f64 = 1e-4;
/// Frames per second of the clip.
const FRAME_RATE: f64 = 12.0;

/// The model's placement and the camera of frame `i` of `n` (see the module docs).
fn frame_setup(
    model: &Model,
    i: usize,
    n: usize,
    width: u32,
    height: u32,
) -> Result<(Placement, Camera)> {
    let (centre, radius) = model.bounding_sphere();
    let s = 1.0 / radius.max(1e-9);
    let spin = std::f64::consts::TAU * i as f64 / n as f64;
    let rotation = DMat3::from_rotation_y(spin) * DMat3::from_rotation_x(20f64.to_radians());
    // X_layer = s R (X_model - centre).
    let placement = Placement {
        rotation,
        translation: -(s * (rotation * centre)),
        scale: s,
    };
    let swing = if n > 1 {
        (-8.0 + 16.0 * i as f64 / (n - 1) as f64).to_radians()
    } else {
        0.0
    };
    let elevation = 18f64.to_radians();
    // Vision axes: y is down, so "above" is -y; the camera sits on the -Z side looking at +Z.
    let eye = 2.5
        * DVec3::new(
            swing.sin() * elevation.cos(),
            -elevation.sin(),
            -swing.cos() * elevation.cos(),
        );
    let k = Intrinsics::new(
        0.95 * width as f64,
        DVec2::new(width as f64 / 2.0, height as f64 / 2.0),
    );
    let pose = Pose::look_at(eye, DVec3::ZERO, DVec3::Y)?;
    Ok((placement, Camera::new(k, pose)))
}

fn eye_of(camera: &Camera) -> [f64; 3] {
    camera.center().to_array()
}

fn run(model_path: &Path, out: &Path, frames: usize, width: u32, height: u32) -> Result<()> {
    let model = Model::load(model_path)?;
    for sub in ["color", "depth"] {
        std::fs::create_dir_all(out.join(sub))
            .map_err(|e| bevy_layered_ibr::error::IbrError::io(out.join(sub), e))?;
    }
    let mut renderer = ModelRenderer::new();
    let mut frame = Frame::new(width, height)?;
    let mut descriptions = Vec::with_capacity(frames);
    for i in 0..frames {
        let (placement, camera) = frame_setup(&model, i, frames, width, height)?;
        renderer.render(&model, &camera, &placement, width, height, 0, &mut frame)?;
        let mut rgba = frame.color.clone();
        let mut depth = vec![0u16; frame.len()];
        for p in 0..frame.len() {
            if frame.layer[p] == NO_LAYER {
                rgba[p] = [0; 4];
            } else {
                depth[p] = (frame.depth[p] as f64 / DEPTH_SCALE)
                    .round()
                    .clamp(1.0, 65535.0) as u16;
            }
        }
        let color = PathBuf::from(format!("color/{i:03}.png"));
        let depth_file = PathBuf::from(format!("depth/{i:03}.png"));
        write_png_rgba(out.join(&color), width, height, &rgba)?;
        write_png_gray16(out.join(&depth_file), width, height, &depth)?;
        descriptions.push(FrameDescription {
            color,
            matte: None,
            depth: Some(depth_file),
            correspondence: None,
            intrinsics: None,
            camera: FrameCamera::LookAt {
                eye: eye_of(&camera),
                target: [0.0; 3],
                down: [0.0, 1.0, 0.0],
            },
        });
    }
    let (_, c0) = frame_setup(&model, 0, frames, width, height)?;
    let k = c0.intrinsics;
    let mut text = format!(
        "// {} spinning, rendered by examples/tools_make_video.rs ({frames} frames, {width}x{height}).\n\
         // Depth PNGs hold camera Z in units of {DEPTH_SCALE} (0 = no depth); see README.md.\n\
         (\n    frame_rate: {FRAME_RATE:?},\n    intrinsics: (focal: {:?}, principal: ({:?}, {:?})),\n    \
         depth: (kind: Depth, scale: {DEPTH_SCALE:?}, invalid: Some(0)),\n    frames: [\n",
        model_path.display(),
        k.focal,
        k.principal.x,
        k.principal.y,
    );
    for f in &descriptions {
        let (Some(depth), FrameCamera::LookAt { eye, .. }) = (&f.depth, f.camera) else {
            continue;
        };
        text.push_str(&format!(
            "        (color: {:?}, depth: {:?}, camera: LookAt(eye: ({:?}, {:?}, {:?}), target: (0.0, 0.0, 0.0), down: (0.0, 1.0, 0.0))),\n",
            f.color.display().to_string(),
            depth.display().to_string(),
            eye[0],
            eye[1],
            eye[2],
        ));
    }
    text.push_str("    ],\n)\n");
    // The hand-written text must mean the same as the description it was written from.
    let parsed = VideoDescription::parse(&text, &out.join("clip.ron"))?;
    if parsed.frames.len() != frames {
        return Err(bevy_layered_ibr::error::IbrError::Invalid(
            "clip.ron does not read back".into(),
        ));
    }
    let ron_path = out.join("clip.ron");
    std::fs::write(&ron_path, text)
        .map_err(|e| bevy_layered_ibr::error::IbrError::io(&ron_path, e))?;
    // Read it back: the written clip must load.
    let clip = bevy_layered_ibr::layer::video::VideoClip::load(&ron_path)?;
    clip.frame(0)?;
    println!(
        "{}: {} frames of {}x{} at {} fps",
        ron_path.display(),
        clip.frame_count(),
        width,
        height,
        clip.frame_rate()
    );
    Ok(())
}

/// Renders a glTF model spinning into a video clip (colour and depth frames and its clip.ron).
#[derive(clap::Parser, Debug)]
struct Cli {
    /// The model.
    #[arg(default_value = "assets/models/BoxTextured.glb")]
    model: PathBuf,
    /// The clip's folder.
    #[arg(default_value = "assets/video/spinning_box")]
    out: PathBuf,
    /// How many frames (1..=1000).
    #[arg(default_value_t = 24, value_parser = clap::value_parser!(u16).range(1..=1000))]
    frames: u16,
    /// Frame size, WIDTHxHEIGHT.
    #[arg(default_value = "160x120", value_parser = parse_size)]
    size: (u32, u32),
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    s.split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h): &(u32, u32)| w > 0 && h > 0)
        .ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT, e.g. 160x120"))
}

fn main() -> ExitCode {
    let Cli {
        model,
        out,
        frames,
        size: (w, h),
    } = clap::Parser::parse();
    let frames = usize::from(frames);
    match run(&model, &out, frames, w, h) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("make_video: {e}");
            ExitCode::FAILURE
        }
    }
}
