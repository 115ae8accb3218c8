//! Photographs layers registered in the background while the rest renders, then joining the
//! composite.

use super::common::motorcycle;
use super::support::*;

/// The `RegistrationFinished` messages an app has sent.
#[derive(Resource, Default)]
struct Finished(Vec<RegistrationFinished>);

fn collect_finished(mut messages: MessageReader<RegistrationFinished>, mut all: ResMut<Finished>) {
    all.0.extend(messages.read().cloned());
}

/// The `RegistrationFinished` entity events an app's observer saw: the layer entity, whether it
/// succeeded, and whether its `IbrRegistration` had ended when the observer ran.
#[derive(Resource, Default)]
struct Observed(Vec<(Entity, bool, bool)>);

/// A scene in a fresh temporary folder (so the registration cache never lands in the
/// checkout): the Motorcycle ground truth as background, the same two photographs registered as
/// a second layer (made smaller and moved left, so it stands in front), a photographs layer whose
/// second image has another size, and a cut-out.
fn photographs_scene_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-plugin-photos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("motorcycle")).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    for f in ["left.png", "right.png", "disp_left.pfm"] {
        std::fs::copy(
            assets.join("motorcycle").join(f),
            dir.join("motorcycle").join(f),
        )
        .unwrap();
    }
    std::fs::copy(assets.join("cutouts/logo.png"), dir.join("logo.png")).unwrap();
    let small = vec![[200, 10, 10, 255]; 64 * 64];
    bevy_layered_ibr::io::write_png_rgba(dir.join("small.png"), 64, 64, &small).unwrap();
    let background = motorcycle::depth_layer(
        "motorcycle",
        "motorcycle",
        "",
        &motorcycle::intrinsics_left(),
        true,
        "",
    );
    let photos = motorcycle::photographs("motorcycle");
    let text = format!(
        r#"(
    layers: [
        {background},
        (
            name: "photos",
            source: {photos},
            pose: (translation: (-0.375, 0.0, 0.0), scale: 0.625),
        ),
        (
            name: "broken photos",
            source: Photographs((image1: "motorcycle/left.png", image2: "small.png")),
        ),
        (
            name: "logo",
            source: CutOut((image: "logo.png", depth: 3.0)),
            pose: (translation: (0.5, -0.25, 0.0)),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    std::fs::write(dir.join("photos.ibr.ron"), text).unwrap();
    dir
}

fn photographs_app(dir: &Path) -> App {
    let mut app = testing::headless_app(dir);
    app.init_resource::<Finished>()
        .init_resource::<Observed>()
        .add_systems(Update, collect_finished)
        .add_observer(
            |done: On<RegistrationFinished>,
             registrations: Query<&IbrRegistration>,
             mut seen: ResMut<Observed>| {
                let ended = registrations
                    .get(done.entity)
                    .is_ok_and(|r| !r.is_running());
                seen.0.push((done.entity, done.result.is_ok(), ended));
            },
        );
    app
}

/// Runs `app` until no registration runs any more (bounded), recording the progress of
/// `layer` and whether every view rendered in every frame meanwhile.
fn run_registrations(app: &mut App, layer: Entity, view: Entity) -> (Vec<f32>, usize) {
    let mut fractions = vec![];
    let mut frames_rendered_meanwhile = 0;
    for _ in 0..6000 {
        app.update();
        let Some(r) = app.world().get::<IbrRegistration>(layer) else {
            continue;
        };
        if !r.is_running() {
            return (fractions, frames_rendered_meanwhile);
        }
        fractions.push(r.fraction);
        // Meanwhile the layer waits without an error and the others render.
        assert!(app.world().get::<LayerError>(layer).is_none());
        assert!(app.world().get::<IbrLayerId>(layer).is_none());
        let out = app.world().get::<IbrViewOutput>(view).unwrap();
        if let Some(r) = out.rendered() {
            assert!(out.error.is_none());
            assert!(r.frame.covered_count() > r.frame.len() * 3 / 4);
            frames_rendered_meanwhile += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("the registration did not finish in time");
}

#[test]
fn photographs_layers_register_in_the_background_and_join_the_composite() {
    let dir = photographs_scene_dir();
    let size = (320, 240);
    let mut app = photographs_app(&dir);
    let (scene, handle) = load_scene(&mut app, "photos.ibr.ron");
    let asset = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .unwrap();
    let (view, transform) = asset.view(Some(size), 0).unwrap();
    let camera = asset.camera(Some(size), 0).unwrap();
    let settings = view.settings;
    let v = app.world_mut().spawn((view, transform)).id();
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    let (photos, broken, logo) = (children[1], children[2], children[3]);

    let (fractions, rendered) = run_registrations(&mut app, photos, v);
    let mut steps = fractions.clone();
    steps.dedup();
    println!(
        "{} frames during the registration, {rendered} rendered; progress {steps:?}",
        fractions.len()
    );
    // Progress advanced through the pyramid levels, never backwards, while the background and
    // the cut-out rendered every frame.
    assert!(fractions.windows(2).all(|w| w[0] <= w[1]), "{fractions:?}");
    assert!(
        fractions.iter().any(|&f| f > 0.0 && f < 1.0),
        "{fractions:?}"
    );
    assert!(
        rendered > 10,
        "{rendered} frames rendered during the registration"
    );
    let r = app.world().get::<IbrRegistration>(photos).unwrap();
    assert_eq!((r.stage, r.fraction), (Some(Stage::Done), 1.0));
    let report = r.report().unwrap().clone();
    assert!(
        matches!(report.cache, CacheStatus::Written(_)),
        "{:?}",
        report.cache
    );

    // The broken pair failed with an error naming the odd file; the other layers stayed.
    app.update();
    app.update();
    let e = app.world().get::<LayerError>(broken).unwrap().to_string();
    assert!(e.contains("small.png"), "{e}");
    assert!(
        app.world()
            .get::<IbrRegistration>(broken)
            .unwrap()
            .error()
            .is_some()
    );
    let finished = &app.world().resource::<Finished>().0;
    assert_eq!(finished.len(), 2);
    for m in finished {
        assert_eq!(m.result.is_ok(), m.entity == photos, "{}", m.name);
    }
    // The same two endings reached an observer, each with its registration already ended.
    let mut observed = app.world().resource::<Observed>().0.clone();
    observed.sort();
    let mut want: Vec<_> = finished
        .iter()
        .map(|m| (m.entity, m.result.is_ok(), true))
        .collect();
    want.sort();
    assert_eq!(observed, want);
    let counts = stats(&app).registrations;
    assert_eq!(
        (
            counts.started,
            counts.finished,
            counts.failed,
            counts.cache_hits
        ),
        (2, 1, 1, 0)
    );
    assert!(app.world().get::<LayerError>(photos).is_none());
    assert!(app.world().get::<LayerError>(logo).is_none());

    // The layer joined the composite: the view equals the library's own build of the scene
    // file (which reads the registration from the cache the plugin wrote).
    let desc = SceneDescription::load(dir.join("photos.ibr.ron")).unwrap();
    let built = desc.build_environment().unwrap();
    assert_eq!(built.registrations.len(), 1);
    assert_eq!(built.registrations[0].index, 1);
    assert!(built.registrations[0].report.from_cache());
    assert_eq!(built.registrations[0].report.geometry, report.geometry);
    assert_eq!(
        built.failures.iter().map(|f| f.index).collect::<Vec<_>>(),
        vec![2]
    );
    // The same layers are in both; the registered one joined last in the plugin, so ids may
    // differ (they do not change the picture).
    let plugin_env = ibr_env(&app).environment().unwrap();
    let name =
        |env: &Environment, id: Option<u16>| id.and_then(|id| env.layer_name(id).map(String::from));
    for (i, &child) in children.iter().enumerate() {
        assert_eq!(
            name(plugin_env, layer_id(&app, child)),
            name(&built.environment, built.layer_ids[i]),
            "layer {i}"
        );
    }
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(&built.environment, &camera, size.0, size.1, &settings)
        .unwrap();
    let want = out.frame.to_rgba8(desc.output_settings().background);
    let got = image_bytes(&app, v);
    let n = differing_pixels(&got, &want);
    println!("{n} pixels differ from the library's render");
    assert!(n <= (size.0 * size.1) as usize / 2000, "{n} pixels differ");
    let photos_id = built.layer_ids[1].unwrap();
    let shown = out.frame.layer.iter().filter(|&&l| l == photos_id).count();
    assert!(shown > (size.0 * size.1) as usize / 5, "{shown}");

    // A second app with the same files starts from the cache and shows the same picture.
    drop(app);
    let mut again = photographs_app(&dir);
    let (scene2, _) = load_scene(&mut again, "photos.ibr.ron");
    let children2: Vec<Entity> = again
        .world()
        .get::<EnvironmentLayers>(scene2)
        .unwrap()
        .to_vec();
    let (view, transform) = again
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .iter()
        .next()
        .unwrap()
        .1
        .view(Some(size), 0)
        .unwrap();
    let v2 = again.world_mut().spawn((view, transform)).id();
    run_registrations(&mut again, children2[1], v2);
    again.update();
    let r = again.world().get::<IbrRegistration>(children2[1]).unwrap();
    assert!(r.report().unwrap().from_cache());
    let counts = stats(&again).registrations;
    assert_eq!((counts.finished, counts.cache_hits), (1, 1));
    assert_eq!(differing_pixels(&image_bytes(&again, v2), &got), 0);
    drop(again);

    // The photographs as the background (registered, here from the cache): the cut-out waits
    // for it without an error, then the scene renders from the registered cameras.
    let photos = motorcycle::photographs("motorcycle");
    let text = format!(
        r#"(
    layers: [
        (
            name: "photos",
            source: {photos},
        ),
        (name: "logo", source: CutOut((image: "logo.png", depth: 3.0)), pose: (translation: (0.5, -0.25, 0.0))),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    std::fs::write(dir.join("photos_background.ibr.ron"), text).unwrap();
    let mut bg_app = photographs_app(&dir);
    let (scene3, handle3) = load_scene(&mut bg_app, "photos_background.ibr.ron");
    let children3: Vec<Entity> = bg_app
        .world()
        .get::<EnvironmentLayers>(scene3)
        .unwrap()
        .to_vec();
    let asset = bg_app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle3)
        .unwrap();
    assert!(asset.view(Some(size), 0).is_none());
    for _ in 0..2000 {
        bg_app.update();
        assert!(bg_app.world().get::<LayerError>(children3[1]).is_none());
        if layer_id(&bg_app, children3[1]).is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let env = ibr_env(&bg_app).environment().unwrap();
    let asset = bg_app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle3)
        .unwrap();
    let (view, transform) = asset.view_in(env, Some(size), 0).unwrap();
    let camera = view.camera(&transform).unwrap();
    let settings = view.settings;
    let v3 = bg_app.world_mut().spawn((view, transform)).id();
    bg_app.update();
    let desc = SceneDescription::load(dir.join("photos_background.ibr.ron")).unwrap();
    let built = desc.build_environment().unwrap();
    assert!(built.failures.is_empty());
    assert!(built.registrations[0].report.from_cache());
    let out = EnvironmentRenderer::new()
        .render(&built.environment, &camera, size.0, size.1, &settings)
        .unwrap()
        .frame
        .to_rgba8(desc.output_settings().background);
    let n = differing_pixels(&image_bytes(&bg_app, v3), &out);
    assert!(n <= (size.0 * size.1) as usize / 2000, "{n} pixels differ");
    assert_eq!(stats(&bg_app).registrations.cache_hits, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_registration_reads_under_the_plugins_limits() {
    // Two photographs of 96x72 = 6912 pixels each, under a plugin limit of 6000 pixels an
    // image: the registration refuses photograph 1 with the limit's error, before decoding it
    // (the default limit allows 64 Mi pixels).
    let dir = std::env::temp_dir().join(format!("ibr-plugin-photo-limits-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (w, h) = (96u32, 72u32);
    let px: Vec<[u8; 4]> = (0..w * h)
        .map(|i| [(i * 7 % 251) as u8, (i * 13 % 241) as u8, 90, 255])
        .collect();
    let (p1, p2) = (dir.join("one.png"), dir.join("two.png"));
    bevy_layered_ibr::io::write_png_rgba(&p1, w, h, &px).unwrap();
    bevy_layered_ibr::io::write_png_rgba(&p2, w, h, &px).unwrap();
    let limits = bevy_layered_ibr::limits::Limits {
        image_pixels: 6000,
        ..Default::default()
    };
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin {
        limits,
        ..Default::default()
    });
    app.update();
    assert_eq!(
        app.world().resource::<RegistrationLimits>().0.image_pixels,
        6000
    );
    let layer = app
        .world_mut()
        .spawn(IbrLayer::from_photographs(
            bevy_layered_ibr::scene::PhotographsDescription::new(&p1, &p2),
        ))
        .id();
    let mut error = None;
    for _ in 0..2000 {
        app.update();
        if let Some(e) = app
            .world()
            .get::<IbrRegistration>(layer)
            .and_then(|r| r.error())
        {
            error = Some(e.clone());
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let error = error.expect("the registration did not fail in time");
    match error.innermost() {
        IbrError::Limit {
            file,
            setting,
            value,
            limit,
            ..
        } => assert_eq!(
            (file.as_path(), *setting, *value, *limit),
            (p1.as_path(), "image_pixels", (w * h) as u64, 6000)
        ),
        other => panic!("expected the limit's error, got {other}"),
    }
    // Nothing was registered, so nothing was cached.
    assert!(!dir.join(".ibr-cache").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
