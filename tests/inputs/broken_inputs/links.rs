//! Every reader of a file another file names (a clip's frames, a glTF's images, photographs
//! and their registration cache, the scene's clip, the plugin's loader) reads it through
//! `FileScope`: a file outside the folder reached through a symbolic link is refused, naming
//! the file that named it and where the link leads. A file swapped for such a link after it was
//! checked is refused too (the video frame below is swapped after the clip loaded).

#![cfg(unix)]

use std::os::unix::fs::symlink;
use std::time::Duration;

use bevy::prelude::*;
use bevy_layered_ibr::plugin::testing::spawn_scene;
use bevy_layered_ibr::plugin::{IbrSceneAsset, LayeredIbrPlugin};

use bevy_layered_ibr::registration::CacheStatus;

use super::*;

/// The reason a link from `file` to `target` out of `folder` is refused with.
fn link_reason(file: &str, target: &Path, folder: &Path) -> String {
    format!(
        "the path {file} leads through a symbolic link to {}, outside the folder {} (add the \
         folder it points to to FileAccess::roots, or set FileAccess::absolute)",
        std::fs::canonicalize(target).unwrap().display(),
        folder.display()
    )
}

/// A clip of two depth frames in `dir`, reading `color` for frame 1.
fn write_clip(dir: &Path, color: &str) -> PathBuf {
    write_rgba(&dir.join("c.png"), 4, 4);
    let img = FloatImage::new(4, 4, 1, vec![2.0; 16]).unwrap();
    std::fs::write(dir.join("d.pfm"), encode_pfm(&img)).unwrap();
    let text = format!(
        r#"(frame_rate: 10.0, intrinsics: (focal: 4.0, principal: (2.0, 2.0)), frames: [
            (color: "c.png", depth: "d.pfm"),
            (color: "{color}", depth: "d.pfm", camera: Pose(position: (0.1, 0.0, 0.0))),
        ])"#
    );
    let path = dir.join("clip.ron");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_video_frame_reached_through_a_link_out_is_refused_at_load_and_at_decode() {
    let root = scratch("link-video");
    let dir = root.join("clip");
    std::fs::create_dir_all(&dir).unwrap();
    write_rgba(&root.join("outside.png"), 4, 4);
    symlink(root.join("outside.png"), dir.join("link.png")).unwrap();
    let clip = write_clip(&dir, "link.png");
    let e = VideoClip::load(&clip).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "scene {}: frame 1: colour image: {}: {}",
            clip.display(),
            clip.display(),
            link_reason("link.png", &root.join("outside.png"), &dir)
        )
    );

    // Loaded with an inside file, which is then swapped for the link: the frame decoded later
    // is refused, not read from outside.
    write_rgba(&dir.join("own.png"), 4, 4);
    let clip = write_clip(&dir, "own.png");
    let loaded = VideoClip::load(&clip).unwrap();
    std::fs::remove_file(dir.join("own.png")).unwrap();
    symlink(root.join("outside.png"), dir.join("own.png")).unwrap();
    assert!(loaded.frame(0).is_ok());
    let e = loaded.frame(1).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "scene {}: frame 1: {}: {}",
            clip.display(),
            clip.display(),
            link_reason("own.png", &root.join("outside.png"), &dir)
        )
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_scene_clip_reached_through_a_link_out_is_refused_naming_the_scene() {
    let root = scratch("link-clip");
    let (dir, outside) = (root.join("scene"), root.join("outside"));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    write_rgba(&dir.join("bg.png"), 8, 8);
    write_clip(&outside, "c.png");
    symlink(outside.join("clip.ron"), dir.join("clip.ron")).unwrap();
    let scene_path = write_scene(
        &dir,
        "bg.png",
        r#"(name: "clip", source: Video((clip: "clip.ron")))"#,
    );
    let scene = SceneDescription::load(&scene_path).unwrap();
    let built = scene.build_environment().unwrap();
    assert_eq!(built.failures.len(), 1, "{:?}", built.failures);
    let (p, reason) = bad_file(&built.failures[0].error);
    assert_eq!(p, scene_path);
    assert_eq!(
        reason,
        link_reason("clip.ron", &outside.join("clip.ron"), &dir)
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_gltf_image_reached_through_a_link_out_is_refused_naming_the_model() {
    let root = scratch("link-gltf-image");
    let dir = root.join("model");
    std::fs::create_dir_all(&dir).unwrap();
    let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/BoxTextured");
    for f in ["BoxTextured.gltf", "BoxTextured0.bin"] {
        std::fs::copy(bundled.join(f), dir.join(f)).unwrap();
    }
    let model = dir.join("BoxTextured.gltf");
    std::fs::copy(
        bundled.join("CesiumLogoFlat.png"),
        dir.join("CesiumLogoFlat.png"),
    )
    .unwrap();
    assert!(Model::load(&model).is_ok());
    std::fs::rename(dir.join("CesiumLogoFlat.png"), root.join("logo.png")).unwrap();
    symlink(root.join("logo.png"), dir.join("CesiumLogoFlat.png")).unwrap();
    let e = Model::load(&model).unwrap_err();
    let (p, reason) = bad_file(&e);
    assert_eq!(p, model);
    assert_eq!(
        reason,
        link_reason("CesiumLogoFlat.png", &root.join("logo.png"), &dir)
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A scene in `dir` whose layer 1 registers the bundled Motorcycle photographs copied to
/// `dir/photos/` at half size (calibrated, so the registration is the cheap one).
fn motorcycle_photographs_scene(dir: &Path) -> PathBuf {
    let photos = dir.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/motorcycle");
    for f in ["left.png", "right.png"] {
        // Half size, so that registering twice stays quick.
        let full = image::open(bundled.join(f)).unwrap().into_rgba8();
        let (w, h) = (full.width() / 2, full.height() / 2);
        image::imageops::resize(&full, w, h, image::imageops::FilterType::Triangle)
            .save(photos.join(f))
            .unwrap();
    }
    write_rgba(&dir.join("bg.png"), 8, 8);
    write_scene(
        dir,
        "bg.png",
        r#"(name: "photos", source: Photographs((
            image1: "photos/left.png",
            image2: "photos/right.png",
            baseline: 0.193001,
            intrinsics1: (focal: 497.489, principal: (155.597, 127.439)),
            intrinsics2: (focal: 497.489, principal: (171.140, 127.439)),
        )))"#,
    )
}

#[test]
fn photographs_and_their_cache_reached_through_a_link_out_are_not_read() {
    let root = scratch("link-photos");
    let dir = root.join("scene");
    std::fs::create_dir_all(&dir).unwrap();
    let scene_path = motorcycle_photographs_scene(&dir);
    let scene = SceneDescription::load(&scene_path).unwrap();

    // Registered once: the cache entry is written beside photograph 1.
    let built = scene.build_environment().unwrap();
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    let entry = match &built.registrations[0].report.cache {
        CacheStatus::Written(entry) => entry.clone(),
        other => panic!("expected a written cache entry, got {other:?}"),
    };
    assert!(entry.starts_with(dir.join("photos")), "{}", entry.display());
    assert!(
        scene.build_environment().unwrap().registrations[0]
            .report
            .from_cache()
    );
    // The entry moved out of the folder and linked back: not read (registered again, and the
    // link replaced by the new entry).
    std::fs::rename(&entry, root.join("entry.ibrreg")).unwrap();
    symlink(root.join("entry.ibrreg"), &entry).unwrap();
    let again = scene.build_environment().unwrap();
    assert!(
        matches!(&again.registrations[0].report.cache, CacheStatus::Written(e) if *e == entry),
        "{:?}",
        again.registrations[0].report.cache
    );
    assert!(!std::fs::symlink_metadata(&entry).unwrap().is_symlink());

    // A photograph linked from outside: refused before registering, naming the scene.
    std::fs::rename(dir.join("photos/right.png"), root.join("right.png")).unwrap();
    symlink(root.join("right.png"), dir.join("photos/right.png")).unwrap();
    let built = scene.build_environment().unwrap();
    assert_eq!(built.failures.len(), 1, "{:?}", built.failures);
    let (p, reason) = bad_file(&built.failures[0].error);
    assert_eq!(p, scene_path);
    assert_eq!(
        reason,
        link_reason("photos/right.png", &root.join("right.png"), &dir)
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn the_plugin_loader_refuses_a_clip_and_photographs_reached_through_a_link_out() {
    let root = scratch("link-plugin");
    let dir = root.join("assets");
    let outside = root.join("outside");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    write_rgba(&dir.join("bg.png"), 8, 8);
    write_clip(&outside, "c.png");
    symlink(outside.join("clip.ron"), dir.join("clip.ron")).unwrap();
    write_rgba(&dir.join("a.png"), 16, 12);
    write_rgba(&outside.join("b.png"), 16, 12);
    symlink(outside.join("b.png"), dir.join("b.png")).unwrap();
    write_scene(
        &dir,
        "bg.png",
        r#"(name: "clip", source: Video((clip: "clip.ron"))),
           (name: "photos", source: Photographs((image1: "a.png", image2: "b.png", focal: 20.0)))"#,
    );
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: dir.to_string_lossy().into_owned(),
            ..Default::default()
        },
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin::default());
    app.update();
    let spawned = spawn_scene(&mut app, "scene.ron", Duration::from_secs(60)).unwrap();
    assert!(spawned.error.is_none(), "{:?}", spawned.error);
    let assets = app.world().resource::<Assets<IbrSceneAsset>>();
    let (_, asset) = assets.iter().next().unwrap();
    assert!(asset.layers[0].source.is_ok());
    for (layer, file, target) in [
        (1, "clip.ron", outside.join("clip.ron")),
        (2, "b.png", outside.join("b.png")),
    ] {
        let e = asset.layers[layer].source.as_ref().unwrap_err();
        assert!(asset.layers[layer].photographs.is_none());
        let (p, reason) = bad_file(e.innermost());
        assert_eq!(p, Path::new("scene.ron"), "layer {layer}");
        assert_eq!(reason, link_reason(file, &target, &dir), "layer {layer}");
    }
    std::fs::remove_dir_all(&root).unwrap();
}
