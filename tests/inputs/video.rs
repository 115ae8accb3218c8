//! Video layers: the bundled clip (a glTF model rendered spinning by the crate's rasterizer) and
//! clips written here with known content: frames, cameras and depth as described, transfer of a
//! frame against the model rendered directly, mattes, correspondence frames, anchoring, errors
//! that name the frame, the frame cache, playback, and an environment that redraws only the
//! video layer when its frame changes.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy_layered_ibr::composite::{Environment, LayerSource};
use bevy_layered_ibr::io::{FloatImage, write_pfm, write_png_gray16, write_png_rgba};
use bevy_layered_ibr::layer::correspondence::CorrespondenceMap;
use bevy_layered_ibr::layer::model::Model;
use bevy_layered_ibr::layer::video::{Playback, VideoClip};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::placement::Placement;
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::*;
use glam::{DMat3, DVec2, DVec3};

fn clip_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/video/spinning_box")
}

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr_video_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let target = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &target);
        } else {
            std::fs::copy(&p, &target).unwrap();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The bundled clip.

/// The model's placement and the camera of frame `i` of `n`, as `examples/tools_make_video.rs` and
/// the clip's README describe them.
fn spin_setup(model: &Model, i: usize, n: usize, w: u32, h: u32) -> (Placement, Camera) {
    let (centre, radius) = model.bounding_sphere();
    let s = 1.0 / radius;
    let spin = std::f64::consts::TAU * i as f64 / n as f64;
    let rotation = DMat3::from_rotation_y(spin) * DMat3::from_rotation_x(20f64.to_radians());
    let placement = Placement {
        rotation,
        translation: -(s * (rotation * centre)),
        scale: s,
    };
    let swing = (-8.0 + 16.0 * i as f64 / (n - 1) as f64).to_radians();
    let e = 18f64.to_radians();
    let eye = 2.5 * DVec3::new(swing.sin() * e.cos(), -e.sin(), -swing.cos() * e.cos());
    let k = Intrinsics::new(0.95 * w as f64, DVec2::new(w as f64 / 2.0, h as f64 / 2.0));
    let pose = Pose::look_at(eye, DVec3::ZERO, DVec3::Y).unwrap();
    (placement, Camera::new(k, pose))
}

#[test]
fn bundled_clip_has_its_frames_cameras_and_depth() {
    let clip = VideoClip::load(clip_dir().join("clip.ron")).unwrap();
    assert_eq!(clip.frame_count(), 24);
    assert_eq!(clip.frame_rate(), 12.0);
    assert_eq!(clip.size(), (160, 120));
    assert!((clip.duration() - 2.0).abs() < 1e-12);
    let model =
        Model::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/BoxTextured.glb"))
            .unwrap();
    for i in [0, 7, 23] {
        let (_, want) = spin_setup(&model, i, 24, 160, 120);
        let got = clip.camera(i).unwrap();
        assert_eq!(got.intrinsics, want.intrinsics);
        assert!((got.center() - want.center()).length() < 1e-12, "frame {i}");
        let views = clip.frame(i).unwrap();
        assert_eq!(views.len(), 1);
        let v = &views[0];
        assert!(v.camera == got);
        // The cube fills a good part of the frame; depths are near the camera distance 2.5.
        let covered: Vec<f32> = (0..v.frame.len())
            .filter(|&p| v.frame.is_covered(p))
            .map(|p| v.frame.depth[p])
            .collect();
        assert!(covered.len() > 2000, "frame {i}: {} pixels", covered.len());
        assert!(covered.iter().all(|&z| z > 1.5 && z < 3.5), "frame {i}");
    }
}

/// A video frame is a reference view: transferred to another camera it matches the model at
/// that frame's pose rendered there directly.
#[test]
fn bundled_frames_transfer_like_the_model_rendered_at_their_pose() {
    let clip = VideoClip::load(clip_dir().join("clip.ron")).unwrap();
    let model =
        Model::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/BoxTextured.glb"))
            .unwrap();
    let (w, h) = clip.size();
    // A camera of the middle of the swing, moved a little: every frame is seen from it.
    let (_, mid) = spin_setup(&model, 12, 24, w, h);
    let view_camera = Camera::new(
        mid.intrinsics,
        Pose::new(DMat3::from_rotation_y(0.02), DVec3::new(0.04, -0.02, 0.05)).compose(&mid.pose),
    );
    let mut renderer = ViewRenderer::new();
    for i in [0, 5, 17] {
        let (placement, _) = spin_setup(&model, i, 24, w, h);
        let mut direct = Frame::new(w, h).unwrap();
        model
            .render(&view_camera, &placement, w, h, 0, &mut direct)
            .unwrap();
        let views = clip.frame(i).unwrap();
        let refs: Vec<&ReferenceView> = views.iter().collect();
        let out = renderer
            .render(&refs, &view_camera, w, h, &RenderSettings::default())
            .unwrap();
        let both: Vec<bool> = (0..direct.len())
            .map(|p| direct.is_covered(p) && out.frame.is_covered(p))
            .collect();
        let shared = both.iter().filter(|&&b| b).count();
        let p = psnr(&direct.color, &out.frame.color, Some(&both)).unwrap();
        println!(
            "frame {i}: {p:.2} dB over {shared} of {} pixels",
            direct.covered_count()
        );
        assert!(
            shared as f64 > 0.95 * direct.covered_count() as f64,
            "frame {i}"
        );
        assert!(p > 26.0, "frame {i}: {p:.2} dB");
        // The frame shows the cube turned by its own spin: another frame's pose fits worse.
        let (other, _) = spin_setup(&model, (i + 3) % 24, 24, w, h);
        let mut wrong = Frame::new(w, h).unwrap();
        model
            .render(&view_camera, &other, w, h, 0, &mut wrong)
            .unwrap();
        let both_wrong: Vec<bool> = (0..wrong.len())
            .map(|p| wrong.is_covered(p) && out.frame.is_covered(p))
            .collect();
        let q = psnr(&wrong.color, &out.frame.color, Some(&both_wrong)).unwrap();
        assert!(q < p - 4.0, "frame {i}: {q:.2} dB against the wrong pose");
    }
}

// ---------------------------------------------------------------------------------------------
// Clips written here.

/// Writes a `w x h` clip of a textured plane at depth `z` seen by `cameras` (centres along x),
/// frame `i` to `color/i.png` and `depth/i.pfm`; returns the folder.
fn plane_clip(name: &str, w: u32, h: u32, z: f32, centres: &[f64], extra_header: &str) -> PathBuf {
    let dir = scratch(name);
    std::fs::create_dir_all(dir.join("color")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let f = 50.0;
    let mut frames = String::new();
    for (i, &cx) in centres.iter().enumerate() {
        // The plane's texture is a function of the world x, so each frame shows it shifted.
        let color: Vec<[u8; 4]> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
                let wx = (x - w as f64 / 2.0) * z as f64 / f + cx;
                let v = (128.0 + 100.0 * (wx * 3.0).sin() * (y * 0.3).cos()) as u8;
                [v, 255 - v, (y * 4.0) as u8, 255]
            })
            .collect();
        write_png_rgba(dir.join(format!("color/{i}.png")), w, h, &color).unwrap();
        let depth = FloatImage::new(w, h, 1, vec![z; (w * h) as usize]).unwrap();
        write_pfm(dir.join(format!("depth/{i}.pfm")), &depth).unwrap();
        frames.push_str(&format!(
            "(color: \"color/{i}.png\", depth: \"depth/{i}.pfm\", camera: Pose(position: ({cx}, 0.0, 0.0))),\n"
        ));
    }
    let ron = format!(
        "(frame_rate: 10.0, intrinsics: (focal: {f}, principal: ({}, {})), {extra_header} frames: [\n{frames}])",
        w as f64 / 2.0,
        h as f64 / 2.0
    );
    std::fs::write(dir.join("clip.ron"), ron).unwrap();
    dir
}

#[test]
fn missing_frames_and_mismatched_sizes_are_errors_naming_the_frame() {
    let dir = scratch("missing");
    copy_dir(&clip_dir(), &dir);
    std::fs::remove_file(dir.join("color/005.png")).unwrap();
    let e = VideoClip::load(dir.join("clip.ron"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 5") && e.contains("005.png"), "{e}");

    let dir = scratch("size");
    copy_dir(&clip_dir(), &dir);
    write_png_gray16(dir.join("depth/003.png"), 80, 60, &vec![25000; 80 * 60]).unwrap();
    let e = VideoClip::load(dir.join("clip.ron")).unwrap_err();
    assert!(
        matches!(
            e,
            IbrError::SizeMismatch {
                got_w: 80,
                got_h: 60,
                want_w: 160,
                want_h: 120,
                ..
            }
        ),
        "{e}"
    );
    let msg = e.to_string();
    assert!(msg.contains("frame 3") && msg.contains("003.png"), "{msg}");

    // A file replaced after loading is caught when the frame is decoded.
    let dir = scratch("late");
    copy_dir(&clip_dir(), &dir);
    let clip = VideoClip::load(dir.join("clip.ron")).unwrap();
    write_png_rgba(dir.join("color/009.png"), 10, 10, &[[0; 4]; 100]).unwrap();
    let e = clip.frame(9).unwrap_err().to_string();
    assert!(e.contains("frame 9") && e.contains("009.png"), "{e}");
    std::fs::remove_file(dir.join("depth/010.png")).unwrap();
    let e = clip.frame(10).unwrap_err().to_string();
    assert!(e.contains("frame 10") && e.contains("010.png"), "{e}");
    // Past the end: the typed error callers can match, with the clip's length.
    assert!(matches!(
        clip.frame(24),
        Err(IbrError::IndexOutOfRange {
            index: 24,
            len: 24,
            ..
        })
    ));
    // Other frames still decode.
    assert_eq!(clip.frame(11).unwrap().len(), 1);
}

#[test]
fn bad_descriptions_are_errors() {
    let dir = plane_clip("bad", 16, 12, 3.0, &[0.0, 0.1], "");
    let text = std::fs::read_to_string(dir.join("clip.ron")).unwrap();
    let cases = [
        (
            text.replace("frame_rate: 10.0", "frame_rate: 0.0"),
            "frame rate",
        ),
        (
            text.replace(", depth: \"depth/1.pfm\"", ""),
            "frame 1: needs a depth map",
        ),
        (
            text.replace(
                "depth: \"depth/0.pfm\"",
                "depth: \"depth/0.pfm\", correspondence: \"x.pfm\"",
            ),
            "frame 0: give a depth map or a correspondence map, not both",
        ),
        (
            text.replace("intrinsics: (focal: 50", "intrinsics: (focal: -50"),
            "frame 0",
        ),
        (
            text.replace("frame_rate", "frame_rat"),
            "not a video clip description",
        ),
    ];
    for (k, (t, want)) in cases.iter().enumerate() {
        std::fs::write(dir.join(format!("c{k}.ron")), t).unwrap();
        let e = VideoClip::load(dir.join(format!("c{k}.ron")))
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "case {k}: {e}");
        assert!(
            e.contains(&format!("c{k}.ron")),
            "case {k} does not name the file: {e}"
        );
    }
}

#[test]
fn mattes_cut_the_frame_and_depth_is_per_pixel() {
    let dir = plane_clip("matte", 16, 12, 3.0, &[0.0, 0.1], "");
    // A matte that keeps the right half of frame 1.
    let matte: Vec<[u8; 4]> = (0..16 * 12)
        .map(|p| {
            if p % 16 >= 8 {
                [255, 255, 255, 255]
            } else {
                [0, 0, 0, 255]
            }
        })
        .collect();
    write_png_rgba(dir.join("matte1.png"), 16, 12, &matte).unwrap();
    let text = std::fs::read_to_string(dir.join("clip.ron"))
        .unwrap()
        .replace(
            "(color: \"color/1.png\",",
            "(color: \"color/1.png\", matte: \"matte1.png\",",
        );
    std::fs::write(dir.join("clip.ron"), text).unwrap();
    let clip = VideoClip::load(dir.join("clip.ron")).unwrap();
    let f0 = clip.frame(0).unwrap();
    let f1 = clip.frame(1).unwrap();
    assert_eq!(f0[0].frame.covered_count(), 16 * 12);
    for p in 0..16 * 12 {
        assert_eq!(f1[0].frame.is_covered(p), p % 16 >= 8, "pixel {p}");
        assert_eq!(f0[0].frame.depth[p], 3.0);
    }
    assert!((f1[0].camera.center() - DVec3::new(0.1, 0.0, 0.0)).length() < 1e-12);
}

/// A frame given by its correspondence to the previous frame: the two frames become the layer's
/// two reference views, with the depth triangulated from the matches.
#[test]
fn correspondence_frames_triangulate_depth_from_the_previous_frame() {
    let (w, h, z) = (40u32, 30u32, 4.0f32);
    let dir = plane_clip(
        "corr",
        w,
        h,
        z,
        &[0.0, 0.25, 0.5],
        "correspondence: (format: Flow),",
    );
    // Frame 1 (camera at x = 0.25) matches frame 0 (x = 0) at x0 = x1 + f * 0.25 / z.
    let shift = 50.0 * 0.25 / z as f64;
    let targets = (0..w * h)
        .map(|p| {
            let (x, y) = ((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
            (x + shift < w as f64).then_some(DVec2::new(x + shift, y))
        })
        .collect();
    let map = CorrespondenceMap::new(w, h, targets).unwrap();
    write_pfm(dir.join("flow1.pfm"), &map.to_flow()).unwrap();
    let text = std::fs::read_to_string(dir.join("clip.ron"))
        .unwrap()
        .replace("depth: \"depth/1.pfm\"", "correspondence: \"flow1.pfm\"");
    std::fs::write(dir.join("clip.ron"), text).unwrap();
    let clip = VideoClip::load(dir.join("clip.ron")).unwrap();
    let views = clip.frame(1).unwrap();
    assert_eq!(views.len(), 2);
    assert!((views[0].camera.center().x - 0.25).abs() < 1e-12);
    assert!((views[1].camera.center().x - 0.0).abs() < 1e-12);
    let covered: Vec<usize> = (0..views[0].frame.len())
        .filter(|&p| views[0].frame.is_covered(p))
        .collect();
    assert!(covered.len() > 900, "{}", covered.len());
    for &p in &covered {
        assert!(
            (views[0].frame.depth[p] - z).abs() < 1e-3,
            "pixel {p}: {}",
            views[0].frame.depth[p]
        );
    }
    // The other frames keep their depth maps.
    assert_eq!(clip.frame(2).unwrap().len(), 1);
}

#[test]
fn camera_anchor_puts_each_frame_at_the_layer_origin() {
    let dir = plane_clip("anchor", 16, 12, 3.0, &[0.0, 0.3, -0.2], "anchor: Camera,");
    let clip = VideoClip::load(dir.join("clip.ron")).unwrap();
    for i in 0..3 {
        let v = clip.frame(i).unwrap();
        assert!(v[0].camera.pose.translation.length() < 1e-12, "frame {i}");
        assert!((clip.camera(i).unwrap().center().x - [0.0, 0.3, -0.2][i]).abs() < 1e-12);
    }
}

#[test]
fn frames_are_cached_least_recently_used() {
    let dir = plane_clip("cache", 16, 12, 3.0, &[0.0, 0.1, 0.2, 0.3], "");
    let clip = VideoClip::load(dir.join("clip.ron")).unwrap();
    clip.set_cache_capacity(2);
    let a = clip.frame(0).unwrap();
    let b = clip.frame(0).unwrap();
    assert!(Arc::ptr_eq(&a, &b));
    assert_eq!(clip.decode_count(), 1);
    clip.frame(1).unwrap();
    clip.frame(0).unwrap(); // 0 is now the most recent, 1 the least
    clip.frame(2).unwrap(); // evicts 1
    assert_eq!(clip.decode_count(), 3);
    clip.frame(0).unwrap();
    assert_eq!(clip.decode_count(), 3);
    clip.frame(1).unwrap();
    assert_eq!(clip.decode_count(), 4);
    // An uncached decode gives the same views.
    assert!(clip.decode_frame(1).unwrap()[..] == clip.frame(1).unwrap()[..]);
}

// ---------------------------------------------------------------------------------------------
// Playback.

#[test]
fn playback_advances_loops_pauses_and_seeks() {
    let mut p = Playback::new(10.0, 5).unwrap();
    assert_eq!((p.index(), p.duration()), (0, 0.5));
    assert!(!p.advance(0.05));
    assert!(p.advance(0.06));
    assert_eq!(p.index(), 1);
    // 0.11 + 0.42 = 0.53 wraps to 0.03: frame 0.
    assert!(p.advance(0.42));
    assert_eq!(p.index(), 0);
    assert!((p.time - 0.03).abs() < 1e-12);
    p.pause();
    assert!(!p.advance(1.0));
    assert_eq!(p.index(), 0);
    p.play();
    p.rate = -1.0;
    assert!(p.advance(0.04)); // backwards past 0: wraps to 0.49, frame 4
    assert_eq!(p.index(), 4);
    p.rate = 2.0;
    assert!(p.seek_frame(2));
    assert_eq!(p.index(), 2);
    assert!(!p.seek_frame(2));
    assert!(p.seek(1.37)); // wraps: 0.37 s is frame 3
    assert_eq!(p.index(), 3);
    // Not looped: stops at the last frame, and backwards at the first.
    p.looped = false;
    assert!(p.advance(1.0));
    assert_eq!((p.index(), p.playing), (4, false));
    p.play();
    p.rate = -1.0;
    p.advance(10.0);
    assert_eq!((p.index(), p.playing, p.time), (0, false, 0.0));
    assert!(!p.seek(f64::NAN));
    assert!(p.seek(7.0));
    assert_eq!(p.index(), 4);
    assert!(Playback::new(0.0, 5).is_err());
    assert!(Playback::new(10.0, 0).is_err());
    // Odd frame rates still land on the frame sought.
    let mut q = Playback::new(29.97, 300).unwrap();
    for i in [1, 7, 100, 299] {
        q.seek_frame(i);
        assert_eq!(q.index(), i);
    }
}

#[test]
fn playback_follows_the_clip() {
    let clip = VideoClip::load(clip_dir().join("clip.ron")).unwrap();
    let mut p = Playback::for_clip(&clip);
    let mut changes = 0;
    // 3 seconds at 60 updates a second: 1.5 loops of a 2 s, 24-frame clip.
    for _ in 0..180 {
        changes += p.advance(1.0 / 60.0) as usize;
    }
    assert_eq!(changes, 36);
    assert_eq!(p.index(), 12);
}

// ---------------------------------------------------------------------------------------------
// In an environment.

/// Changing the video layer's frame redraws that layer and nothing else.
#[test]
fn a_frame_change_redraws_only_the_video_layer() {
    let (w, h) = (160u32, 120u32);
    let k = Intrinsics::new(150.0, DVec2::new(80.0, 60.0));
    let mut wall = Frame::new(w, h).unwrap();
    for i in 0..wall.len() {
        wall.color[i] = [(i % 160) as u8, (i / 160 * 2) as u8, 90, 255];
        wall.depth[i] = 8.0;
        wall.layer[i] = 0;
    }
    let background = ReferenceView::new(Camera::new(k, Pose::IDENTITY), wall).unwrap();
    let mut env = Environment::new("wall", LayerSource::views(vec![background])).unwrap();
    let clip = VideoClip::load(clip_dir().join("clip.ron")).unwrap();
    let in_front = Placement::new(glam::DQuat::IDENTITY, DVec3::new(-0.8, 0.0, 4.0), 1.0);
    let video = env
        .add_layer(
            "video",
            LayerSource::Views(clip.frame(0).unwrap()),
            in_front,
        )
        .unwrap();
    let beside = Placement::new(glam::DQuat::IDENTITY, DVec3::new(1.2, 0.3, 5.0), 1.0);
    let other = env
        .add_layer("still", LayerSource::Views(clip.frame(12).unwrap()), beside)
        .unwrap();
    let first = env.update();
    assert!(first.failed.is_empty(), "{:?}", first.failed);
    assert_eq!(first.redrawn.len(), 3);
    let counts = |env: &Environment| [0, video, other].map(|id| env.draw_count(id));
    let before = counts(&env);
    let mut playback = Playback::for_clip(&clip);
    let mut frames_seen = vec![];
    for _ in 0..4 {
        if playback.advance(1.0 / 12.0) {
            env.set_source(
                video,
                LayerSource::Views(clip.frame(playback.index()).unwrap()),
            )
            .unwrap();
            let report = env.update();
            assert_eq!(report.redrawn, vec![video]);
            assert!(report.merged);
            frames_seen.push(playback.index());
        }
    }
    assert_eq!(frames_seen, vec![1, 2, 3, 4]);
    let after = counts(&env);
    assert_eq!(after[0], before[0]);
    assert_eq!(after[2], before[2]);
    assert_eq!(after[1], before[1] + 4);
    // The composite shows the video layer's pixels.
    let shown = env.composite().views[0]
        .frame
        .layer
        .iter()
        .filter(|&&l| l == video)
        .count();
    assert!(shown > 1000, "{shown}");
}
