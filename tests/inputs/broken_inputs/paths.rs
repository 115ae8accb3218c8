//! Symbolic links out of the scene's folder, photographs layers, the Bevy plugin's scene loader
//! and how a failed background is named.

use std::time::Duration;

use bevy::prelude::*;
use bevy_layered_ibr::plugin::testing::spawn_scene;
use bevy_layered_ibr::plugin::{IbrSceneAsset, LayeredIbrPlugin};

use super::*;

const LINK_HINT: &str =
    "(add the folder it points to to FileAccess::roots, or set FileAccess::absolute)";

/// The limit error's file, setting, value and limit, inside any layer wrapper.
fn limit_of(e: &IbrError) -> (PathBuf, &'static str, u64, u64) {
    match e.innermost() {
        IbrError::Limit {
            file,
            setting,
            value,
            limit,
            ..
        } => (file.clone(), setting, *value, *limit),
        other => panic!("expected a limit error, got {other}"),
    }
}

fn canonical(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap()
}

#[cfg(unix)]
#[test]
fn a_symbolic_link_out_of_the_scene_folder_is_refused_unless_its_target_is_allowed() {
    use std::os::unix::fs::symlink;
    let root = scratch("links");
    let (dir, outside) = (root.join("scene"), root.join("outside"));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    write_rgba(&outside.join("x.png"), 8, 8);
    write_rgba(&dir.join("inside.png"), 8, 8);
    symlink(outside.join("x.png"), dir.join("file-link.png")).unwrap();
    symlink(&outside, dir.join("dir-link")).unwrap();
    symlink(dir.join("inside.png"), dir.join("inner-link.png")).unwrap();
    for (file, ok) in [
        ("inner-link.png", true),
        ("file-link.png", false),
        ("dir-link/x.png", false),
    ] {
        let scene_path = write_scene(&dir, file, "");
        let scene = SceneDescription::load(&scene_path).unwrap();
        match scene.build_environment() {
            Ok(_) => assert!(ok, "{file} was read"),
            Err(e) => {
                assert!(!ok, "{file}: {e}");
                let (p, reason) = bad_file(&e);
                assert_eq!(p, scene_path, "{file}: the error names the scene");
                assert_eq!(
                    reason,
                    format!(
                        "the path {file} leads through a symbolic link to {}, outside the folder {} {LINK_HINT}",
                        canonical(&outside.join("x.png")).display(),
                        dir.display()
                    )
                );
            }
        }
        // Allowed once the folder the link points to is a root.
        let limits = Limits {
            files: FileAccess {
                roots: vec![outside.clone()],
                absolute: false,
            },
            ..Limits::default()
        };
        let scene = SceneDescription::load_with(&scene_path, &limits).unwrap();
        assert!(scene.build_environment().is_ok(), "{file} with its root");
    }
    // A scene folder reached through a link is compared by where it really is: its own files
    // (and links among them) are inside it.
    symlink(&dir, root.join("alias")).unwrap();
    write_scene(&dir, "inner-link.png", "");
    let scene = SceneDescription::load(root.join("alias/scene.ron")).unwrap();
    assert!(scene.build_environment().is_ok());
    // A glTF's buffer linked from outside its folder.
    std::fs::write(outside.join("tri.bin"), triangle_bytes()).unwrap();
    symlink(outside.join("tri.bin"), dir.join("tri.bin")).unwrap();
    let model = dir.join("m.gltf");
    std::fs::write(
        &model,
        gltf_text(
            r#"{"byteLength":36,"uri":"tri.bin"}"#,
            TRIANGLE_ACCESSOR,
            TRIANGLE_VIEW,
        ),
    )
    .unwrap();
    let e = Model::load(&model).unwrap_err();
    let (p, reason) = bad_file(&e);
    assert_eq!(p, model);
    assert_eq!(
        reason,
        format!(
            "the path tri.bin leads through a symbolic link to {}, outside the folder {} {LINK_HINT}",
            canonical(&outside.join("tri.bin")).display(),
            dir.display()
        )
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A scene in `dir` with a cut-out background and a photographs layer of `image1` and `image2`.
fn photographs_scene(dir: &Path, image1: &str, image2: &str) -> PathBuf {
    write_scene(
        dir,
        "bg.png",
        &format!(
            r#"(name: "photos", source: Photographs((image1: "{image1}", image2: "{image2}", focal: 20.0)))"#
        ),
    )
}

/// The error of scene layer 1, which must have failed.
fn layer_1_error(scene: &SceneDescription) -> std::sync::Arc<IbrError> {
    let built = scene.build_environment().unwrap();
    assert_eq!(built.failures.len(), 1, "{:?}", built.failures);
    assert_eq!(built.failures[0].index, 1);
    built.failures[0].error.clone()
}

#[cfg(unix)]
#[test]
fn photographs_are_confined_refused_as_special_files_and_budgeted_before_registering() {
    let root = scratch("photographs");
    let dir = root.join("scene");
    std::fs::create_dir_all(&dir).unwrap();
    write_rgba(&dir.join("bg.png"), 8, 8);
    write_rgba(&dir.join("a.png"), 16, 12);
    write_rgba(&dir.join("b.png"), 16, 12);
    write_rgba(&root.join("outside.png"), 16, 12);
    let made = std::process::Command::new("mkfifo")
        .arg(dir.join("pipe.png"))
        .status()
        .unwrap();
    assert!(made.success());

    // Out of the folder: refused, naming the scene.
    let path = photographs_scene(&dir, "../outside.png", "b.png");
    let e = layer_1_error(&SceneDescription::load(&path).unwrap());
    let (p, reason) = bad_file(&e);
    assert_eq!(p, path);
    assert_eq!(
        reason,
        format!(
            "the path ../outside.png leaves the folder {} (add the folder it points to to FileAccess::roots)",
            dir.display()
        )
    );

    // A FIFO: refused at once (its open would block the registration forever).
    let path = photographs_scene(&dir, "a.png", "pipe.png");
    let e = layer_1_error(&SceneDescription::load(&path).unwrap());
    let (p, reason) = bad_file(&e);
    assert_eq!(p, dir.join("pipe.png"));
    assert_eq!(reason, "a FIFO (named pipe), not a regular file: refused");

    // Counted from the headers like every other layer's images: the second photograph takes
    // the layer past its budget (8x8 background not counted: it is another layer).
    let path = photographs_scene(&dir, "a.png", "b.png");
    let limits = Limits {
        layer_pixels: 2 * 16 * 12 - 1,
        ..Limits::default()
    };
    let e = layer_1_error(&SceneDescription::load_with(&path, &limits).unwrap());
    let (file, setting, value, limit) = limit_of(&e);
    assert_eq!(
        (file, setting, value, limit),
        (dir.join("b.png"), "layer_pixels", 384, 383)
    );
    // And the scene's budget counts the background with them.
    let limits = Limits {
        scene_pixels: 64 + 2 * 16 * 12 - 1,
        ..Limits::default()
    };
    let e = layer_1_error(&SceneDescription::load_with(&path, &limits).unwrap());
    let (file, setting, value, limit) = limit_of(&e);
    assert_eq!(
        (file, setting, value, limit),
        (dir.join("b.png"), "scene_pixels", 448, 447)
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_background_that_fails_is_named_as_layer_0_the_background() {
    let dir = scratch("background-name");
    let scene_path = write_scene(&dir, "missing.png", "");
    let e = SceneDescription::load(&scene_path)
        .unwrap()
        .build_environment()
        .unwrap_err();
    match &e {
        IbrError::Layer {
            scene,
            layer,
            source,
        } => {
            assert_eq!(scene, &scene_path);
            assert_eq!(layer, "layer 0 (background \"bg\")");
            assert!(
                matches!(&**source, IbrError::Io { path, .. } if *path == dir.join("missing.png")),
                "{source}"
            );
        }
        other => panic!("expected the layer's error, got {other}"),
    }
    let prefix = format!(
        "scene {}: layer 0 (background \"bg\"): cannot read {}: ",
        scene_path.display(),
        dir.join("missing.png").display()
    );
    assert!(e.to_string().starts_with(&prefix), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A PNG of `w`x`h` noise: it does not compress, so its size is known to be over `w * h` bytes.
fn write_noise(path: &Path, w: u32, h: u32) {
    let mut state = 0x2545_f491u32;
    let pixels: Vec<[u8; 4]> = (0..w * h)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let [a, b, c, _] = state.to_le_bytes();
            [a, b, c, 255]
        })
        .collect();
    write_png_rgba(path, w, h, &pixels).unwrap();
}

/// A headless app whose asset folder is `dir`, with the plugin under `limits`.
fn app_with(dir: &Path, limits: Limits) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: dir.to_string_lossy().into_owned(),
            ..Default::default()
        },
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin {
        limits,
        ..Default::default()
    });
    app.update();
    app
}

#[cfg(unix)]
#[test]
fn the_plugin_loader_reads_under_the_limits_and_only_regular_files_inside_the_folder() {
    let root = scratch("plugin-loader");
    let dir = root.join("assets");
    std::fs::create_dir_all(&dir).unwrap();
    write_rgba(&dir.join("bg.png"), 8, 8);
    write_noise(&dir.join("big.png"), 40, 40);
    write_rgba(&root.join("outside.png"), 8, 8);
    std::os::unix::fs::symlink(root.join("outside.png"), dir.join("link.png")).unwrap();
    let made = std::process::Command::new("mkfifo")
        .arg(dir.join("pipe.png"))
        .status()
        .unwrap();
    assert!(made.success());
    let cutout = |name: &str, image: &str| {
        format!(r#"(name: "{name}", source: CutOut((image: "{image}", depth: 2.0)))"#)
    };
    let extra = [
        cutout("fifo", "pipe.png"),
        cutout("big", "big.png"),
        cutout("dots", "../outside.png"),
        cutout("link", "link.png"),
        cutout("fine", "bg.png"),
    ]
    .join(", ");
    let scene_path = write_scene(&dir, "bg.png", &extra);
    let big = std::fs::metadata(dir.join("big.png")).unwrap().len();
    let cap = 4096;
    assert!(big > cap && std::fs::metadata(&scene_path).unwrap().len() < cap);
    let limits = Limits {
        file_bytes: cap,
        ..Limits::default()
    };

    let mut app = app_with(&dir, limits.clone());
    let spawned = spawn_scene(&mut app, "scene.ron", Duration::from_secs(60)).unwrap();
    assert!(spawned.error.is_none(), "{:?}", spawned.error);
    let assets = app.world().resource::<Assets<IbrSceneAsset>>();
    let (_, asset) = assets.iter().next().unwrap();
    let errors: Vec<Option<&IbrError>> = asset
        .layers
        .iter()
        .map(|l| l.source.as_ref().err().map(|e| e.innermost()))
        .collect();
    assert!(errors[0].is_none() && errors[5].is_none(), "{errors:?}");
    let (p, reason) = bad_file(errors[1].unwrap());
    assert_eq!(
        (p, reason),
        (
            dir.join("pipe.png").as_path(),
            "a FIFO (named pipe), not a regular file: refused"
        )
    );
    match errors[2].unwrap() {
        IbrError::Limit {
            file,
            setting,
            value,
            limit,
            ..
        } => assert_eq!(
            (file, *setting, *value, *limit),
            (&dir.join("big.png"), "file_bytes", big, cap)
        ),
        other => panic!("expected a limit error, got {other}"),
    }
    let (p, reason) = bad_file(errors[3].unwrap());
    assert_eq!(p, Path::new("scene.ron"));
    assert!(
        reason.starts_with("the path ../outside.png leaves the folder"),
        "{reason}"
    );
    let (p, reason) = bad_file(errors[4].unwrap());
    assert_eq!(p, Path::new("scene.ron"));
    assert!(
        reason.starts_with(&format!(
            "the path link.png leads through a symbolic link to {}",
            canonical(&root.join("outside.png")).display()
        )),
        "{reason}"
    );
    // The layer names its scene and says which layer it is.
    let shown = asset.layers[1].source.as_ref().unwrap_err().to_string();
    assert!(
        shown.starts_with("scene scene.ron: layer 1 (\"fifo\"): "),
        "{shown}"
    );

    // The scene text itself is capped.
    let tight = Limits {
        file_bytes: 64,
        ..limits
    };
    let mut app = app_with(&dir, tight);
    let spawned = spawn_scene(&mut app, "scene.ron", Duration::from_secs(60)).unwrap();
    let e = spawned
        .error
        .expect("the scene is over the cap")
        .to_string();
    assert!(e.contains("file_bytes") && e.contains("scene.ron"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn the_opened_file_is_checked_not_only_its_path() {
    // A link swapped in between the path's check and the open would be followed by the open:
    // the opened file's own path is checked too (on Linux, where /proc shows it).
    let dir = scratch("opened");
    let inside = dir.join("scene");
    std::fs::create_dir_all(&inside).unwrap();
    std::fs::write(inside.join("a.png"), b"inside").unwrap();
    std::fs::write(dir.join("outside.png"), b"outside").unwrap();
    let access = FileAccess::default();
    let naming = inside.join("s.ron");
    let file = Path::new("a.png");
    let ok = std::fs::File::open(inside.join("a.png")).unwrap();
    assert!(access.confine_opened(&naming, &inside, file, &ok).is_ok());
    // As if a.png had been swapped for a link to ../outside.png after the check.
    let swapped = std::fs::File::open(dir.join("outside.png")).unwrap();
    if cfg!(target_os = "linux") {
        let e = access
            .confine_opened(&naming, &inside, file, &swapped)
            .unwrap_err();
        let (path, reason) = bad_file(&e);
        assert_eq!(path, naming.as_path());
        assert!(
            reason.contains(&canonical(&dir.join("outside.png")).display().to_string()),
            "{reason}"
        );
        // Allowed once its folder is.
        let roots = FileAccess {
            roots: vec![dir.clone()],
            absolute: false,
        };
        assert!(
            roots
                .confine_opened(&naming, &inside, file, &swapped)
                .is_ok()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Opens the FIFO at `path` for writing and closes it at once, from another thread: a reader
/// blocked in its `open` then sees the end of the file and returns.
#[cfg(unix)]
fn unblock_fifo(path: &Path) {
    let path = path.to_path_buf();
    std::thread::spawn(move || drop(std::fs::OpenOptions::new().write(true).open(path)));
}

#[cfg(unix)]
#[test]
fn a_fifo_scene_through_the_checked_asset_source_fails_its_load_naming_the_file() {
    use bevy::asset::io::AssetSourceId;
    use bevy_layered_ibr::plugin::regular_file_source;
    let root = scratch("fifo-scene");
    let dir = root.join("assets");
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("fifo.ibr.ron");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    write_rgba(&dir.join("bg.png"), 8, 8);
    write_scene(&dir, "bg.png", "");
    std::fs::write(
        root.join("outside.ibr.ron"),
        std::fs::read(dir.join("scene.ron")).unwrap(),
    )
    .unwrap();
    std::os::unix::fs::symlink(root.join("outside.ibr.ron"), dir.join("link.ibr.ron")).unwrap();
    let folder = dir.to_string_lossy().into_owned();
    let mut app = App::new();
    app.register_asset_source(
        AssetSourceId::Default,
        regular_file_source(&folder, Limits::default()),
    )
    .add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: folder,
            ..Default::default()
        },
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin::default());
    app.update();

    // The timeout is the guard: with a reader that opens the FIFO, the load never ends and
    // spawn_scene gives up (then the FIFO is unblocked, so no thread stays stuck in `open`).
    let spawned = spawn_scene(&mut app, "fifo.ibr.ron", Duration::from_secs(30));
    let spawned = spawned.inspect_err(|_| unblock_fifo(&fifo)).unwrap();
    let e = spawned.error.expect("a FIFO scene fails").to_string();
    let refused = format!(
        "{}: a FIFO (named pipe), not a regular file: refused",
        fifo.display()
    );
    assert!(e.contains("fifo.ibr.ron") && e.contains(&refused), "{e}");

    // A scene reached through a link out of the asset folder is refused the same way.
    let spawned = spawn_scene(&mut app, "link.ibr.ron", Duration::from_secs(30)).unwrap();
    let e = spawned.error.expect("a linked-out scene fails").to_string();
    assert!(
        e.contains(&format!(
            "the path link.ibr.ron leads through a symbolic link to {}",
            canonical(&root.join("outside.ibr.ron")).display()
        )),
        "{e}"
    );

    // A regular scene loads through the same source, its layers read as before.
    let spawned = spawn_scene(&mut app, "scene.ron", Duration::from_secs(60)).unwrap();
    assert!(spawned.error.is_none(), "{:?}", spawned.error);
    assert_eq!(spawned.layers.len(), 1);
    std::fs::remove_dir_all(&root).unwrap();
}
