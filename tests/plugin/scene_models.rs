//! Scenes with 3-D model and video layers (assets/figure5.ron, assets/video.ron): they build,
//! the models and the clip show where their poses put them, a missing file fails only its
//! layer, and the plugin's `VideoPlayback` steps a video layer at the clip's frame rate,
//! redrawing only that layer.

use std::path::Path;
use std::time::Duration;

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_layered_ibr::composite::Environment;
use bevy_layered_ibr::frame::{Frame, LayerId};
use bevy_layered_ibr::layer::model::Model;
use bevy_layered_ibr::plugin::*;
use bevy_layered_ibr::scene::{LayerSourceDescription, SceneDescription, SceneEnvironment};
use bevy_layered_ibr::view::EnvironmentRenderer;
use bevy_layered_ibr::vision;
use glam::{DVec2, DVec3};

use super::support::{self, assets};

fn scene(file: &str) -> SceneDescription {
    SceneDescription::load(assets().join(file)).unwrap()
}

fn build(scene: &SceneDescription) -> SceneEnvironment {
    scene.build_environment().unwrap()
}

/// The view of the background's first reference camera, at its size.
fn render_first_view(env: &Environment) -> Frame {
    let camera = env.reference_cameras()[0];
    let (w, h) = env.reference_size();
    let mut r = EnvironmentRenderer::new();
    let settings = Default::default();
    r.render(env, &camera, w, h, &settings)
        .unwrap()
        .frame
        .clone()
}

/// Pixels of layer `id` and their centroid.
fn coverage(frame: &Frame, id: LayerId) -> (usize, DVec2) {
    let (mut n, mut sum) = (0usize, DVec2::ZERO);
    for y in 0..frame.height() {
        for x in 0..frame.width() {
            if frame.layer[frame.index(x, y)] == id {
                n += 1;
                sum += DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            }
        }
    }
    (n, sum / n.max(1) as f64)
}

/// Where a point of layer `index` (in the layer's own frame) lands in the first reference view,
/// and the pixel size of a length `r` of the layer there.
fn projected(
    scene: &SceneDescription,
    env: &Environment,
    index: usize,
    point: DVec3,
    r: f64,
) -> (DVec2, f64) {
    let p = scene.layers[index].placement().unwrap();
    let world = p.scale * (p.rotation * point) + p.translation;
    let camera: vision::Camera = env.reference_cameras()[0];
    let x = camera.project(world).unwrap();
    let z = (camera.pose.rotation * world + camera.pose.translation).z;
    (x, camera.intrinsics.focal * p.scale * r / z)
}

fn model_of(scene: &SceneDescription, index: usize) -> Model {
    let LayerSourceDescription::Model(m) = &scene.layers[index].source else {
        panic!("layer {index} is not a model");
    };
    Model::load(scene.resolve(&m.path)).unwrap()
}

/// What the scene shows of a model layer, against the model rendered alone from the same
/// camera: (pixels the model covers alone, how many of them show it in the scene, how many
/// pixels show it where it does not cover alone, how many hidden pixels show a nearer surface).
fn model_visibility(
    scene: &SceneDescription,
    built: &SceneEnvironment,
    frame: &Frame,
    index: usize,
) -> (usize, usize, usize, usize) {
    let env = &built.environment;
    let id = built.layer_ids[index].unwrap();
    let camera = env.reference_cameras()[0];
    let (w, h) = env.reference_size();
    let mut alone = Frame::new(w, h).unwrap();
    let placement = env.world_placement(id).unwrap();
    model_of(scene, index)
        .render(&camera, &placement, w, h, id, &mut alone)
        .unwrap();
    let (mut covered, mut shown, mut stray, mut nearer) = (0, 0, 0, 0);
    for i in 0..alone.layer.len() {
        let here = alone.layer[i] == id;
        let seen = frame.layer[i] == id;
        covered += here as usize;
        shown += (here && seen) as usize;
        stray += (!here && seen) as usize;
        nearer += (here && !seen && frame.depth[i] < alone.depth[i]) as usize;
    }
    (covered, shown, stray, nearer)
}

#[test]
fn figure5_models_show_in_front_of_and_behind_the_motorcycle() {
    let scene = scene("figure5.ron");
    let built = build(&scene);
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    let env = &built.environment;
    let frame = render_first_view(env);
    for index in 1..scene.layers.len() {
        let id = built.layer_ids[index].unwrap();
        assert!(env.model(id).is_some(), "layer {index} is a model layer");
        // Its pixels lie around where its pose projects its bounding sphere.
        let model = model_of(&scene, index);
        let (centre, radius) = model.bounding_sphere();
        let (at, r_px) = projected(&scene, env, index, centre, radius);
        let (n, centroid) = coverage(&frame, id);
        assert!(n > 0, "layer {index} is not visible");
        assert!(
            centroid.distance(at) < r_px,
            "layer {index}: centroid {centroid} is {} px from {at} (radius {r_px})",
            centroid.distance(at)
        );
        let (covered, shown, stray, nearer) = model_visibility(&scene, &built, &frame, index);
        // Nothing shows the model where it is not (up to a rim of resampled edge pixels).
        assert!(
            stray * 20 < covered,
            "layer {index}: {stray} stray pixels of {covered}"
        );
        // Where it is hidden, a nearer surface hides it.
        assert!(
            (covered - shown - nearer) * 50 < covered,
            "layer {index}: {} pixels hidden by nothing nearer",
            covered - shown - nearer
        );
        if index == 1 {
            // The molecule is in front of everything it covers.
            assert!(
                shown * 100 >= covered * 97,
                "caffeine: {shown} of {covered} shown"
            );
        } else {
            // The box is partly behind the motorcycle.
            assert!(
                shown * 10 >= covered && shown * 10 <= covered * 9,
                "box: {shown} of {covered} shown"
            );
        }
    }
}

#[test]
fn video_scene_shows_the_clip_frame_where_its_pose_puts_it() {
    let scene = scene("video.ron");
    let built = build(&scene);
    assert!(built.failures.is_empty(), "{:?}", built.failures);
    let env = &built.environment;
    let frame = render_first_view(env);
    let id = built.layer_ids[1].unwrap();
    // The clip's cube (radius 1 about the layer origin) is in front of the background.
    let (at, r_px) = projected(&scene, env, 1, DVec3::ZERO, 1.0);
    let (n, centroid) = coverage(&frame, id);
    assert!(
        centroid.distance(at) < 0.1 * r_px,
        "centroid {centroid}, expected {at}"
    );
    // A cube of radius 1 (half-diagonal) seen from any side covers between the disc of its
    // inscribed sphere and that of its circumscribed one.
    let disc = std::f64::consts::PI * r_px * r_px;
    let n = n as f64;
    assert!(
        n > disc / 3.0 && n < disc,
        "{n} px, circumscribed disc {disc}"
    );
    // The layer shows the scene's frame: another frame of the clip draws other pixels.
    let LayerSourceDescription::Video(v) = &scene.layers[1].source else {
        panic!("layer 1 is a video layer");
    };
    assert_eq!(v.frame, 3);
    let mut other = build(&scene);
    let clip = scene.load_video(1).unwrap();
    other
        .environment
        .set_source(
            id,
            bevy_layered_ibr::composite::LayerSource::video(&clip, 9).unwrap(),
        )
        .unwrap();
    other.environment.update();
    let moved = render_first_view(&other.environment);
    let differing = frame
        .color
        .iter()
        .zip(&moved.color)
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        differing as f64 > 0.1 * n,
        "frames 3 and 9 differ at {differing} pixels"
    );
}

/// The figure 5 scene with its molecule's file replaced by `model`, and the video scene with
/// its clip replaced by `clip`.
fn with_missing_files(model: &Path, clip: &Path) -> (SceneDescription, SceneDescription) {
    let mut fig5 = scene("figure5.ron");
    let LayerSourceDescription::Model(m) = &mut fig5.layers[1].source else {
        panic!("layer 1 is a model");
    };
    m.path = model.to_path_buf();
    let mut video = scene("video.ron");
    let LayerSourceDescription::Video(v) = &mut video.layers[1].source else {
        panic!("layer 1 is a video layer");
    };
    v.clip = clip.to_path_buf();
    (fig5, video)
}

#[test]
fn a_missing_model_or_video_frame_fails_only_its_layer() {
    let dir = std::env::temp_dir().join(format!("scene_models_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The clip with frame 3's colour file missing (the others are the bundled ones).
    let clip_dir = assets().join("video/spinning_box");
    let text = std::fs::read_to_string(clip_dir.join("clip.ron")).unwrap();
    let absolute = text
        .replace("\"color/", &format!("\"{}/color/", clip_dir.display()))
        .replace("\"depth/", &format!("\"{}/depth/", clip_dir.display()))
        .replace(
            &format!("{}/color/003.png", clip_dir.display()),
            "gone/003.png",
        );
    let clip = dir.join("clip.ron");
    std::fs::write(&clip, absolute).unwrap();
    let (fig5, mut video) = with_missing_files(Path::new("models/no_such_model.glb"), &clip);
    // The scene names the clip, and the clip its frames, by absolute paths outside their folders.
    video.limits.files = bevy_layered_ibr::limits::FileAccess::unrestricted();

    let built = build(&fig5);
    assert_eq!(built.failures.len(), 1, "{:?}", built.failures);
    let failure = &built.failures[0];
    assert_eq!((failure.index, failure.name.as_str()), (1, "caffeine"));
    assert!(
        failure.error.to_string().contains("no_such_model.glb"),
        "{failure}"
    );
    assert_eq!(built.layer_ids[1], None);
    // The box still builds and shows.
    let box_id = built.layer_ids[2].unwrap();
    assert!(built.environment.model(box_id).is_some());
    assert!(coverage(&render_first_view(&built.environment), box_id).0 > 0);

    let built = build(&video);
    assert_eq!(built.failures.len(), 1, "{:?}", built.failures);
    let failure = &built.failures[0];
    assert_eq!((failure.index, failure.name.as_str()), (1, "spinning box"));
    assert!(failure.error.to_string().contains("003.png"), "{failure}");
    assert_eq!(built.layer_ids, vec![Some(0), None]);
    std::fs::remove_dir_all(&dir).ok();
}

fn scene_app() -> App {
    let mut app = testing::headless_app(assets());
    // Time stands still while the scene loads.
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::ZERO));
    app
}

/// Loads a scene asset headless, waiting (bounded) for the asset task pool.
fn load_scene(app: &mut App, path: &str) -> Entity {
    support::load_scene(app, path).0
}

fn layer_entities(app: &mut App) -> Vec<(Entity, String, bool)> {
    let mut q = app
        .world_mut()
        .query_filtered::<(Entity, &Name, Option<&LayerError>), With<IbrLayer>>();
    let mut v: Vec<_> = q
        .iter(app.world())
        .map(|(e, name, err)| (e, name.as_str().to_owned(), err.is_none()))
        .collect();
    v.sort_by_key(|(e, ..)| *e);
    v
}

fn draws(app: &App, layer: Entity) -> u64 {
    let state = testing::environment_of(app.world(), layer).unwrap();
    let id = app
        .world()
        .get::<IbrLayerId>(layer)
        .expect("layer is in the environment");
    state.environment().unwrap().draw_count(id.0)
}

#[test]
fn plugin_loads_model_layers() {
    let mut app = scene_app();
    load_scene(&mut app, "figure5.ron");
    let layers = layer_entities(&mut app);
    assert_eq!(layers.len(), 3);
    for (entity, name, ok) in &layers {
        assert!(ok, "layer {name} has an error");
        let state = testing::environment_of(app.world(), *entity).unwrap();
        let id = app.world().get::<IbrLayerId>(*entity).unwrap().0;
        let env = state.environment().unwrap();
        assert_eq!(env.model(id).is_some(), name != "motorcycle", "{name}");
        assert_eq!(env.draw_count(id), 1, "{name}");
    }
}

#[test]
fn video_playback_steps_the_reference_index_at_the_clip_rate() {
    let mut app = scene_app();
    load_scene(&mut app, "video.ron");
    let layers = layer_entities(&mut app);
    assert_eq!(layers.len(), 2);
    assert!(layers.iter().all(|(_, _, ok)| *ok));
    let mut players = app
        .world_mut()
        .query_filtered::<Entity, With<VideoPlayback>>();
    let players: Vec<Entity> = players.iter(app.world()).collect();
    assert_eq!(players.len(), 1);
    let video = players[0];
    let background = layers.iter().find(|(e, ..)| *e != video).unwrap().0;
    let rate = app.world().get::<VideoPlayback>(video).unwrap().frame_rate;
    assert_eq!(rate, 12.0);
    let index = |app: &App| app.world().get::<ReferenceIndex>(video).unwrap().0;
    // The scene's frame, drawn once; time has not moved while loading.
    assert_eq!(index(&app), 3);
    let (bg_draws, mut video_draws) = (draws(&app, background), draws(&app, video));

    // 0.36 clip frames an update: the index moves on every second or third update, and only
    // then is the video layer (and nothing else) redrawn.
    let dt = 0.03;
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        dt,
    )));
    let mut last = 3;
    let mut changes = 0;
    for k in 1..=20 {
        app.update();
        let expected = (3.0 + 0.36 * k as f64).floor() as usize % 24;
        assert_eq!(index(&app), expected, "update {k}");
        if expected != last {
            video_draws += 1;
            changes += 1;
        }
        last = expected;
        assert_eq!(draws(&app, video), video_draws, "update {k}");
        assert_eq!(draws(&app, background), bg_draws, "update {k}");
    }
    assert_eq!(changes, 7);

    // Paused, the index stays; a seek through the component's time shows that frame.
    app.world_mut()
        .get_mut::<VideoPlayback>(video)
        .unwrap()
        .playing = false;
    for _ in 0..5 {
        app.update();
    }
    assert_eq!(index(&app), last);
    assert_eq!(draws(&app, video), video_draws);
    app.world_mut()
        .get_mut::<VideoPlayback>(video)
        .unwrap()
        .time = 20.5 / 12.0;
    app.update();
    assert_eq!(index(&app), 20);
    assert_eq!(draws(&app, video), video_draws + 1);
    assert_eq!(draws(&app, background), bg_draws);
}
