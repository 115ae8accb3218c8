//! Scene assets: spawned scenes render like the library's build of the file, a missing file
//! fails only its layer, image assets as cut-outs, edited assets redraw.

use super::common::motorcycle;
use super::support::*;

/// A scene loaded as an asset and spawned renders exactly what the library builds from the file.
fn scene_matches_the_library(file: &str, size: (u32, u32), frame: u32) {
    let mut app = scene_app();
    let (scene, handle) = load_scene(&mut app, file);
    let asset = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .unwrap();
    let (view, transform) = asset.view(Some(size), frame).unwrap();
    let camera = asset.camera(Some(size), frame).unwrap();
    let settings = view.settings;
    let v = app.world_mut().spawn((view, transform)).id();
    app.update();

    // Loading and spawning drew every layer once, in one rebuild.
    let n = asset_layers(&app, &handle);
    assert_eq!(stats(&app).composite_rebuilds, 1);
    assert_eq!(stats(&app).layer_draws, n as u64);

    let path = format!("{}/assets/{file}", env!("CARGO_MANIFEST_DIR"));
    let desc = SceneDescription::load(&path).unwrap();
    let built = desc.build_environment().unwrap();
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    assert_eq!(children.len(), desc.layers.len());
    for (i, &child) in children.iter().enumerate() {
        let failed = built.failures.iter().any(|f| f.index == i);
        assert_eq!(
            app.world().get::<LayerError>(child).is_some(),
            failed,
            "layer {i}"
        );
        assert_eq!(layer_id(&app, child), built.layer_ids[i], "layer {i}");
    }
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(&built.environment, &camera, size.0, size.1, &settings)
        .unwrap();
    let want = out.frame.to_rgba8(desc.output_settings().background);
    // Layer poses pass through f32 `Transform`s: a few silhouette pixels may round the other way.
    let n = differing_pixels(&image_bytes(&app, v), &want);
    assert!(n <= (size.0 * size.1) as usize / 2000, "{n} pixels differ");
    // A real picture: most pixels covered.
    let covered = out.frame.layer.iter().filter(|&&l| l != NO_LAYER).count();
    assert!(covered > (size.0 * size.1) as usize * 9 / 10);
}

fn asset_layers(app: &App, handle: &Handle<IbrSceneAsset>) -> usize {
    let assets = app.world().resource::<Assets<IbrSceneAsset>>();
    assets.get(handle).unwrap().layers.len()
}

#[test]
fn motorcycle_scene_asset_renders_like_the_scene_file() {
    scene_matches_the_library("motorcycle.ron", (320, 240), 30);
}

#[test]
fn multilayer_scene_asset_renders_like_the_scene_file() {
    scene_matches_the_library("multilayer.ron", (400, 300), 13);
}

#[test]
fn a_scene_with_a_missing_file_keeps_its_other_layers() {
    let dir = std::env::temp_dir().join(format!("ibr-plugin-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/motorcycle");
    let background = motorcycle::depth_layer(
        "motorcycle",
        assets,
        "",
        &motorcycle::intrinsics_left(),
        false,
        "",
    );
    let text = format!(
        r#"(
    layers: [
        {background},
        (
            name: "ghost",
            source: DepthImage(
                color: "does_not_exist.png",
                depth: (path: "neither.pfm"),
                intrinsics: (focal: 500.0, principal: (10.0, 10.0)),
            ),
            pose: (translation: (0.0, 0.0, -0.5)),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    std::fs::write(dir.join("broken.ibr.ron"), text).unwrap();
    let mut app = App::new();
    // The background's absolute paths are allowed by naming their folder.
    let limits = bevy_layered_ibr::limits::Limits {
        files: bevy_layered_ibr::limits::FileAccess {
            roots: vec![assets.into()],
            absolute: false,
        },
        ..Default::default()
    };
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
    let (scene, handle) = load_scene(&mut app, "broken.ibr.ron");
    let (view, transform) = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .unwrap()
        .view(Some((160, 120)), 0)
        .unwrap();
    let v = app.world_mut().spawn((view, transform)).id();
    app.update();
    app.update();
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    assert_eq!(children.len(), 2);
    assert!(app.world().get::<LayerError>(children[0]).is_none());
    let e = app
        .world()
        .get::<LayerError>(children[1])
        .unwrap()
        .to_string();
    assert!(e.contains("does_not_exist.png"), "{e}");
    let out = app.world().get::<IbrViewOutput>(v).unwrap();
    assert!(out.error.is_none());
    assert!(out.rendered().unwrap().frame.covered_count() > 160 * 120 / 2);
    // The scene is the environment: despawning it despawns its layers and its view.
    app.world_mut().despawn(scene);
    app.update();
    assert!(testing::only_environment(app.world()).is_none());
    for e in children.iter().chain([&v]) {
        assert!(app.world().get_entity(*e).is_err(), "{e} is despawned");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn image_assets_become_cut_out_layers() {
    use bevy::image::{CompressedImageFormats, ImageLoader};
    use bevy_layered_ibr::io::load_color;
    use bevy_layered_ibr::layer::cutout::CutOut;

    let mut app = scene_app();
    app.register_asset_loader(ImageLoader::new(CompressedImageFormats::empty()));
    let (_, scene) = load_scene(&mut app, "motorcycle.ron");
    let logo: Handle<Image> = app
        .world()
        .resource::<AssetServer>()
        .load("cutouts/logo.png");
    let layer = app
        .world_mut()
        .spawn((
            Name::new("logo"),
            IbrLayer::from_image(ImageCutOut::new(logo.clone(), 3.0)),
            Transform::from_xyz(0.25, 0.0, 0.0),
        ))
        .id();
    let (view, transform) = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&scene)
        .unwrap()
        .view(Some((320, 240)), 0)
        .unwrap();
    let settings = view.settings;
    let camera = view.camera(&transform).unwrap();
    let v = app.world_mut().spawn((view, transform)).id();
    // The image loads on the asset pool: the layer waits without an error, then appears.
    for _ in 0..2000 {
        app.update();
        if layer_id(&app, layer).is_some() {
            break;
        }
        assert!(app.world().get::<LayerError>(layer).is_none());
        std::thread::sleep(Duration::from_millis(10));
    }
    app.update();
    assert!(app.world().get::<LayerError>(layer).is_none());

    // The library with the same picture read from the file.
    let desc = SceneDescription::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/motorcycle.ron"
    ))
    .unwrap();
    let mut built = desc.build_environment().unwrap();
    let img = load_color(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/cutouts/logo.png"
    ))
    .unwrap();
    let focal = built.environment.reference_cameras()[0].intrinsics.focal;
    let mut cutout = CutOut::new(img.width, img.height, img.pixels, 3.0, focal).unwrap();
    cutout
        .pixels
        .iter_mut()
        .filter(|p| p[3] < 128)
        .for_each(|p| *p = [0; 4]);
    let id = built
        .environment
        .add_layer(
            "logo",
            LayerSource::CutOut(Arc::new(cutout)),
            Placement {
                translation: DVec3::new(0.25, 0.0, 0.0),
                ..Placement::IDENTITY
            },
        )
        .unwrap();
    built.environment.update();
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(&built.environment, &camera, 320, 240, &settings)
        .unwrap();
    assert!(out.frame.layer.iter().filter(|&&l| l == id).count() > 500);
    let want = out.frame.to_rgba8(desc.output_settings().background);
    assert_eq!(differing_pixels(&image_bytes(&app, v), &want), 0);

    // A handle to an image nobody loads is an error, not an endless wait.
    let orphan = app
        .world_mut()
        .spawn((
            Name::new("orphan"),
            IbrLayer::from_image(ImageCutOut::new(Handle::default(), 3.0)),
        ))
        .id();
    app.update();
    assert!(app.world().get::<LayerError>(orphan).is_some());
}

#[test]
fn an_edited_scene_asset_redraws_its_layers() {
    let mut app = scene_app();
    let (scene, handle) = load_scene(&mut app, "multilayer.ron");
    let n = asset_layers(&app, &handle) as u64;
    app.update();
    assert_eq!(stats(&app).layer_draws, n);
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    let id1 = layer_id(&app, children[1]).unwrap();
    let before = ibr_env(&app).environment().unwrap().drawings(id1)[0]
        .frame
        .clone();
    // Replace layer 1's source by layer 2's: only the edited asset's layers are redrawn (all of
    // them: the plugin does not know which one changed), and layer 1 now shows the other picture.
    {
        let mut assets = app.world_mut().resource_mut::<Assets<IbrSceneAsset>>();
        let mut asset = assets.get_mut(&handle).unwrap();
        let second = asset.layers[2].source.clone();
        asset.layers[1].source = second;
    }
    // Asset events are sent late in a frame: the layers see them by the next one.
    app.update();
    app.update();
    assert_eq!(stats(&app).layer_draws, 2 * n);
    assert_eq!(stats(&app).composite_rebuilds, 2);
    let env = ibr_env(&app).environment().unwrap();
    let after = env.drawings(id1)[0].frame.clone();
    assert_ne!(before, after, "layer 1 still shows its old picture");
    // Nothing more happens without a change.
    app.update();
    assert_eq!(stats(&app).layer_draws, 2 * n);
}
