//! The live viewer: a scene rendered every frame by multi-layered IBR into a window.
//!
//! ```text
//! cargo run --release --example viewer [SCENE.ron] [--size WxH] [--frame N] [--no-hud]
//!                                      [--screenshot PATH] [--exit-after N]
//! ```
//! Without a scene it opens `assets/multilayer.ron` (or `assets/motorcycle.ron`). The view starts
//! at frame `N` (default 0) of the scene's camera path, at the scene's output size or `--size`.
//! `--screenshot PATH --exit-after N` saves the window after N rendered frames and exits;
//! `--exit-after N` alone just exits.
//!
//! Keys (the HUD lists them): WASD / R F move, arrows or right-drag turn, wheel moves forward,
//! Shift is faster, Space plays the camera path or pauses it (the keys above wait while it
//! plays), Home goes back to its start. Tab selects the next layer (then WASD/RF move it, arrows
//! turn it, Z/X roll it, +/- or the wheel scale it; Esc goes back to the camera). O transfer
//! order, I intralayer fill, L interlayer fill (forward / inverse / inverse into the layers' own
//! views / off), M cached/direct, H hole overlay, F1 HUD, F2 saves the scene with the layers
//! where they were moved (written to a temporary file and renamed over the scene file, so the
//! previous file is never lost).
//! `cargo test --release` checks every binding headless (`viewer/tests.rs`).
//!
//! Photographs layers (`assets/motorcycle_photos.ron`) are registered in the background while the
//! rest renders; the HUD shows their progress (the first run of a pair takes a few seconds, later
//! ones read the cache beside the photographs).

// Bevy queries with filters read best inline.
#![allow(clippy::type_complexity)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use bevy::core_pipeline::tonemapping::DebandDither;
use bevy::diagnostic::{DiagnosticsStore, FrameTimeDiagnosticsPlugin};
use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll, MouseScrollUnit};
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use bevy::window::{PresentMode, WindowResolution};
use bevy_layered_ibr::frame::NO_LAYER;
use bevy_layered_ibr::plugin::*;
use bevy_layered_ibr::transfer::TransferOrder;
use bevy_layered_ibr::view::{InterlayerFill, RenderMethod};

#[derive(Resource, Clone, Debug)]
struct Args {
    scene: PathBuf,
    size: Option<(u32, u32)>,
    frame: u32,
    hud: bool,
    screenshot: Option<PathBuf>,
    exit_after: Option<u32>,
}

/// The live viewer: a scene rendered every frame by multi-layered IBR into a window.
#[derive(clap::Parser, Debug)]
#[command(after_help = "The HUD lists the keys; F1 toggles it.")]
struct Cli {
    /// The scene file (default: assets/multilayer.ron, or assets/motorcycle.ron).
    scene: Option<PathBuf>,
    /// View size in pixels (default: the scene's output size).
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// The camera path frame the view starts at.
    #[arg(long, value_name = "N", default_value_t = 0)]
    frame: u32,
    /// Start with the HUD hidden.
    #[arg(long)]
    no_hud: bool,
    /// Save the window to PATH after the rendered frames of --exit-after (default 30), then exit.
    #[arg(long, value_name = "PATH")]
    screenshot: Option<PathBuf>,
    /// Exit after N rendered frames.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    exit_after: Option<u32>,
}

/// `WxH` with both sides in `1..=8192`.
fn parse_size(v: &str) -> Result<(u32, u32), String> {
    v.split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h): &(u32, u32)| (1..=8192).contains(&w) && (1..=8192).contains(&h))
        .ok_or_else(|| format!("{v:?} is not WxH with sides in 1..=8192"))
}

impl From<Cli> for Args {
    fn from(cli: Cli) -> Self {
        let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
        let scene = cli.scene.unwrap_or_else(|| {
            if assets.join("multilayer.ron").exists() {
                assets.join("multilayer.ron")
            } else {
                assets.join("motorcycle.ron")
            }
        });
        let exit_after = cli.exit_after.or(cli.screenshot.as_ref().map(|_| 30));
        Args {
            scene,
            size: cli.size,
            frame: cli.frame,
            hud: !cli.no_hud,
            screenshot: cli.screenshot,
            exit_after,
        }
    }
}

fn main() -> AppExit {
    let args = Args::from(<Cli as clap::Parser>::parse());
    let scene = match std::path::absolute(&args.scene) {
        Ok(p) if p.is_file() => p,
        _ => {
            eprintln!("viewer: no scene file {}", args.scene.display());
            return AppExit::from_code(2);
        }
    };
    let dir = scene.parent().map(Path::to_path_buf).unwrap_or_default();
    let (w, h) = args.size.unwrap_or((960, 640));
    let mut app = App::new();
    app.add_plugins(
        DefaultPlugins
            .set(AssetPlugin {
                file_path: dir.to_string_lossy().into_owned(),
                ..Default::default()
            })
            // One view pixel is one window pixel: nearest keeps screenshots exact.
            .set(ImagePlugin::default_nearest())
            // The views render on the compute pool: give it every core.
            .set(TaskPoolPlugin {
                task_pool_options: ibr_task_pool_options(),
            })
            .set(WindowPlugin {
                primary_window: Some(Window {
                    title: format!("bevy_layered_ibr viewer: {}", scene.display()),
                    resolution: WindowResolution::new(w, h).with_scale_factor_override(1.0),
                    present_mode: PresentMode::AutoNoVsync,
                    ..Default::default()
                }),
                ..Default::default()
            }),
    )
    .add_plugins(LayeredIbrPlugin {
        asset_root: Some(dir),
        ..Default::default()
    });
    let file = scene
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default();
    add_viewer(&mut app, args, file);
    app.run()
}

/// The viewer's own part, on top of Bevy's plugins and [`LayeredIbrPlugin`]: `scene_file` is
/// the scene's path in the asset folder. The tests (`viewer/tests.rs`) drive it headless.
fn add_viewer(app: &mut App, args: Args, scene_file: String) {
    // The HUD's frame rate is Bevy's own frame-time diagnostic.
    app.add_plugins(FrameTimeDiagnosticsPlugin::default())
        .insert_resource(SceneFile(scene_file))
        .insert_resource(args)
        .init_resource::<Control>()
        .add_systems(Startup, setup)
        .add_observer(background_registered)
        .add_observer(show_view)
        .add_systems(
            Update,
            (
                select_layer,
                move_camera,
                move_layer,
                switch_settings,
                save_scene,
                fit_sprite,
                screenshot_and_exit,
            )
                .chain(),
        )
        // The HUD shows this frame's render, so it runs after the plugin's stages.
        .add_systems(PostUpdate, update_hud.after(IbrSystems::Diagnostics));
}

#[derive(Resource)]
struct SceneFile(String);

/// What the keyboard drives.
#[derive(Resource, Default)]
struct Control {
    scene: Handle<IbrSceneAsset>,
    scene_entity: Option<Entity>,
    view: Option<Entity>,
    /// The selected layer, with its pivot in the layer's own (Bevy) frame.
    selected: Option<(Entity, Vec3)>,
    playing: bool,
    path_time: f32,
    rendered_frames: u32,
    screenshot_requested: bool,
    hud_visible: bool,
    /// What the last F2 did.
    saved: Option<String>,
}

#[derive(Component)]
struct Hud;

#[derive(Component)]
struct ViewSprite;

fn setup(
    mut commands: Commands,
    server: Res<AssetServer>,
    file: Res<SceneFile>,
    args: Res<Args>,
    mut control: ResMut<Control>,
) {
    commands.spawn((Camera2d, DebandDither::Disabled));
    control.scene = server.load(file.0.clone());
    control.scene_entity = Some(
        commands
            .spawn(IbrScene(control.scene.clone()))
            .observe(scene_spawned)
            .id(),
    );
    control.hud_visible = args.hud;
    commands.spawn((
        Hud,
        Text::new("loading..."),
        TextFont {
            font_size: FontSize::Px(13.0),
            ..Default::default()
        },
        TextColor(Color::WHITE),
        Node {
            position_type: PositionType::Absolute,
            top: Val::Px(6.0),
            left: Val::Px(6.0),
            padding: UiRect::all(Val::Px(6.0)),
            ..Default::default()
        },
        BackgroundColor(Color::srgba(0.0, 0.0, 0.0, 0.6)),
        if args.hud {
            Visibility::Visible
        } else {
            Visibility::Hidden
        },
    ));
}

/// The scene has spawned (an observer on the scene entity): the view is spawned now, or, for a
/// photographs background, once it is registered ([`background_registered`]).
fn scene_spawned(
    spawned: On<SceneSpawned>,
    mut commands: Commands,
    mut control: ResMut<Control>,
    scenes: Res<Assets<IbrSceneAsset>>,
    args: Res<Args>,
    mut exit: MessageWriter<AppExit>,
) {
    if let Some(e) = &spawned.error {
        eprintln!("viewer: {e}");
        exit.write(AppExit::error());
        return;
    }
    let Some(asset) = scenes.get(&control.scene) else {
        return;
    };
    if let Some((view, transform)) = asset.view(args.size, args.frame) {
        spawn_view(&mut commands, &mut control, asset, &args, view, transform);
    } else if asset.layers.first().is_none_or(|l| l.photographs.is_none()) {
        eprintln!("viewer: the scene's background layer did not load");
        exit.write(AppExit::error());
    }
    // Otherwise the background registers on the async pool; the HUD shows the progress.
}

/// A photographs layer finished registering (an observer): when it is the background and no
/// view exists yet, the view is made from the cameras the registration found.
fn background_registered(
    finished: On<RegistrationFinished>,
    mut commands: Commands,
    mut control: ResMut<Control>,
    scenes: Res<Assets<IbrSceneAsset>>,
    args: Res<Args>,
    background: Query<&IbrRegistration, With<Background>>,
    mut exit: MessageWriter<AppExit>,
) {
    let Ok(registration) = background.get(finished.entity) else {
        return;
    };
    if control.view.is_some() {
        return;
    }
    let view = scenes.get(&control.scene).and_then(|asset| {
        let source = registration.source()?;
        Some((asset, asset.view_with(source, args.size, args.frame)?))
    });
    match (&finished.result, view) {
        (Ok(_), Some((asset, (view, transform)))) => {
            spawn_view(&mut commands, &mut control, asset, &args, view, transform)
        }
        (Err(e), _) => {
            eprintln!("viewer: the background did not register: {e}");
            exit.write(AppExit::error());
        }
        (Ok(_), None) => {
            eprintln!("viewer: the registered background has no reference view");
            exit.write(AppExit::error());
        }
    }
}

fn spawn_view(
    commands: &mut Commands,
    control: &mut Control,
    asset: &IbrSceneAsset,
    args: &Args,
    view: IbrView,
    transform: Transform,
) {
    println!(
        "viewer: {} layers, view {}x{} at frame {} of the camera path",
        asset.layers.len(),
        view.width,
        view.height,
        args.frame
    );
    control.path_time = args.frame as f32;
    let mut entity = commands.spawn((view, transform));
    if let Some(scene) = control.scene_entity {
        entity.insert(ViewOf(scene));
    }
    control.view = Some(entity.id());
}

/// Shows a view on a sprite as soon as it is spawned (an observer): the plugin has given it its
/// image then.
fn show_view(
    added: On<Add, IbrView>,
    mut commands: Commands,
    views: Query<(&IbrView, &IbrViewImage)>,
) {
    let Ok((view, image)) = views.get(added.entity) else {
        return;
    };
    // An odd size would put pixel centres on window pixel edges.
    let offset = Vec3::new(
        (view.width % 2) as f32 * 0.5,
        -((view.height % 2) as f32 * 0.5),
        0.0,
    );
    commands.spawn((
        ViewSprite,
        Sprite::from_image(image.0.clone()),
        Transform::from_translation(offset),
    ));
}

fn select_layer(
    keys: Res<ButtonInput<KeyCode>>,
    mut control: ResMut<Control>,
    layers: Query<(Entity, &IbrLayerId, &Transform), (With<IbrLayer>, Without<Background>)>,
    environments: Query<&IbrEnvironment>,
) {
    let Some(env) = control.scene_entity.and_then(|e| environments.get(e).ok()) else {
        return;
    };
    if keys.just_pressed(KeyCode::Escape) {
        control.selected = None;
    }
    if !keys.just_pressed(KeyCode::Tab) {
        return;
    }
    let mut all: Vec<(u16, Entity, Transform)> =
        layers.iter().map(|(e, id, t)| (id.0, e, *t)).collect();
    all.sort_by_key(|l| l.0);
    let current = control
        .selected
        .and_then(|(e, _)| all.iter().position(|l| l.1 == e));
    let next = match current {
        None => all.first(),
        Some(i) => all.get(i + 1),
    };
    control.selected = next.map(|&(id, e, t)| (e, layer_pivot(env, id, &t)));
}

/// The middle of a layer's covered pixels, in the layer's own Bevy frame: turns and scaling
/// happen about it.
fn layer_pivot(env: &IbrEnvironment, id: u16, transform: &Transform) -> Vec3 {
    let Some(view) = env
        .environment()
        .and_then(|e| e.placed_views(id).first().cloned())
    else {
        return Vec3::ZERO;
    };
    let f = &view.frame;
    let w = f.width() as usize;
    let (mut sum, mut n) = (glam::DVec3::ZERO, 0.0);
    for i in (0..f.len()).step_by(7) {
        if f.layer[i] == NO_LAYER {
            continue;
        }
        let px = glam::DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        sum += view.camera.back_project(px, f.depth[i] as f64);
        n += 1.0;
    }
    if n == 0.0 {
        return Vec3::ZERO;
    }
    let vision = sum / n;
    // The environment frame in Bevy's axes (the same change of axes as the plugin's).
    let world = transform_from_placement(&bevy_layered_ibr::placement::Placement {
        translation: vision,
        ..Default::default()
    })
    .translation;
    transform.compute_affine().inverse().transform_point3(world)
}

fn speed(keys: &ButtonInput<KeyCode>) -> f32 {
    if keys.pressed(KeyCode::ShiftLeft) || keys.pressed(KeyCode::ShiftRight) {
        4.0
    } else {
        1.0
    }
}

/// Keyboard motion along the camera's right, up and back axes.
fn key_motion(keys: &ButtonInput<KeyCode>) -> Vec3 {
    let mut m = Vec3::ZERO;
    for (k, d) in [
        (KeyCode::KeyD, Vec3::X),
        (KeyCode::KeyA, -Vec3::X),
        (KeyCode::KeyR, Vec3::Y),
        (KeyCode::KeyF, -Vec3::Y),
        (KeyCode::KeyS, Vec3::Z),
        (KeyCode::KeyW, -Vec3::Z),
    ] {
        if keys.pressed(k) {
            m += d;
        }
    }
    m
}

fn key_turn(keys: &ButtonInput<KeyCode>) -> Vec2 {
    let mut t = Vec2::ZERO;
    for (k, d) in [
        (KeyCode::ArrowLeft, Vec2::X),
        (KeyCode::ArrowRight, -Vec2::X),
        (KeyCode::ArrowUp, Vec2::Y),
        (KeyCode::ArrowDown, -Vec2::Y),
    ] {
        if keys.pressed(k) {
            t += d;
        }
    }
    t
}

#[allow(clippy::too_many_arguments)]
fn move_camera(
    keys: Res<ButtonInput<KeyCode>>,
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    time: Res<Time>,
    mut control: ResMut<Control>,
    scenes: Res<Assets<IbrSceneAsset>>,
    mut views: Query<&mut Transform, With<IbrView>>,
) {
    let Some(mut t) = control.view.and_then(|v| views.get_mut(v).ok()) else {
        return;
    };
    let dt = time.delta_secs();
    if keys.just_pressed(KeyCode::Space) {
        control.playing = !control.playing;
    }
    if keys.just_pressed(KeyCode::Home) {
        control.path_time = 0.0;
        if let Some(a) = scenes.get(&control.scene) {
            *t = transform_from_camera_pose(&a.path_pose(0));
        }
    }
    if control.playing {
        // The path's frames at 24 per second.
        control.path_time += 24.0 * dt;
        if let Some(a) = scenes.get(&control.scene) {
            let n = a.description.frame_count().max(1) as f32;
            control.path_time %= n;
            *t = transform_from_camera_pose(&a.path_pose(control.path_time as u32));
        }
        // The path drives the camera while it plays: a key would only jolt it off the path
        // for one frame.
        return;
    }
    if control.selected.is_some() {
        return;
    }
    let v = speed(&keys) * 0.3 * dt;
    let m = key_motion(&keys);
    if m != Vec3::ZERO {
        let r = t.rotation;
        t.translation += r * m * v;
    }
    let wheel = match scroll.unit {
        MouseScrollUnit::Line => scroll.delta.y * 0.05,
        MouseScrollUnit::Pixel => scroll.delta.y * 0.002,
    };
    if wheel != 0.0 {
        let f = t.forward();
        t.translation += f * wheel * speed(&keys);
    }
    let mut turn = key_turn(&keys) * 0.4 * dt * speed(&keys);
    if buttons.pressed(MouseButton::Right) {
        turn -= motion.delta * 0.002;
    }
    if turn != Vec2::ZERO {
        t.rotate_y(turn.x);
        t.rotate_local_x(turn.y);
    }
}

fn move_layer(
    keys: Res<ButtonInput<KeyCode>>,
    scroll: Res<AccumulatedMouseScroll>,
    time: Res<Time>,
    control: Res<Control>,
    views: Query<&Transform, (With<IbrView>, Without<IbrLayer>)>,
    mut layers: Query<&mut Transform, With<IbrLayer>>,
) {
    let Some((layer, pivot_local)) = control.selected else {
        return;
    };
    let Some(view) = control.view.and_then(|v| views.get(v).ok()) else {
        return;
    };
    let Ok(mut t) = layers.get_mut(layer) else {
        return;
    };
    let dt = time.delta_secs() * speed(&keys);
    let pivot = t.transform_point(pivot_local);
    let m = key_motion(&keys);
    if m != Vec3::ZERO {
        t.translation += view.rotation * m * 0.3 * dt;
    }
    let turn = key_turn(&keys) * 0.6 * dt;
    let mut roll = 0.0;
    if keys.pressed(KeyCode::KeyZ) {
        roll += 0.6 * dt;
    }
    if keys.pressed(KeyCode::KeyX) {
        roll -= 0.6 * dt;
    }
    if turn != Vec2::ZERO || roll != 0.0 {
        let q = Quat::from_axis_angle(view.up().into(), turn.x)
            * Quat::from_axis_angle(view.right().into(), -turn.y)
            * Quat::from_axis_angle(view.back().into(), roll);
        t.rotate_around(pivot, q);
    }
    let mut grow = 0.0;
    if keys.pressed(KeyCode::Equal) || keys.pressed(KeyCode::NumpadAdd) {
        grow += dt;
    }
    if keys.pressed(KeyCode::Minus) || keys.pressed(KeyCode::NumpadSubtract) {
        grow -= dt;
    }
    grow += match scroll.unit {
        MouseScrollUnit::Line => scroll.delta.y * 0.05,
        MouseScrollUnit::Pixel => scroll.delta.y * 0.002,
    };
    if grow != 0.0 {
        let k = (1.0 + grow).clamp(0.5, 2.0);
        t.scale *= k;
        t.translation = pivot + (t.translation - pivot) * k;
    }
}

/// F2: writes the scene file with each moved layer's pose (the scene entity's layers are in the
/// scene's order; one whose `Transform` is still the scene's keeps its pose as
/// written, the background is never moved).
fn save_scene(
    keys: Res<ButtonInput<KeyCode>>,
    args: Res<Args>,
    mut control: ResMut<Control>,
    scenes: Res<Assets<IbrSceneAsset>>,
    scene_layers: Query<&EnvironmentLayers>,
    layers: Query<&Transform, With<IbrLayer>>,
) {
    if !keys.just_pressed(KeyCode::F2) {
        return;
    }
    let (Some(asset), Some(root)) = (scenes.get(&control.scene), control.scene_entity) else {
        return;
    };
    let mut description = asset.description.clone();
    let layer_entities = scene_layers
        .get(root)
        .map(|c| c.to_vec())
        .unwrap_or_default();
    let result = layer_entities
        .iter()
        .enumerate()
        .skip(1)
        .try_for_each(|(i, &entity)| {
            let (Some(layer), Some(built), Ok(t)) = (
                description.layers.get_mut(i),
                asset.layers.get(i),
                layers.get(entity),
            ) else {
                return Ok(());
            };
            if *t == transform_from_placement(&built.placement) {
                return Ok(());
            }
            layer.set_placement(&placement_from_transform(t)?)
        })
        .and_then(|()| description.save(&args.scene));
    let message = match result {
        Ok(()) => format!("saved {}", args.scene.display()),
        Err(e) => format!("save failed: {e}"),
    };
    eprintln!("viewer: {message}");
    control.saved = Some(message);
}

fn switch_settings(
    keys: Res<ButtonInput<KeyCode>>,
    mut control: ResMut<Control>,
    mut views: Query<&mut IbrView>,
    mut hud: Query<&mut Visibility, With<Hud>>,
) {
    if keys.just_pressed(KeyCode::F1) {
        control.hud_visible = !control.hud_visible;
        for mut v in &mut hud {
            *v = if control.hud_visible {
                Visibility::Visible
            } else {
                Visibility::Hidden
            };
        }
    }
    let Some(mut view) = control.view.and_then(|v| views.get_mut(v).ok()) else {
        return;
    };
    // Touch the view only on a key press, so change detection stays quiet otherwise.
    let pressed = |k| keys.just_pressed(k);
    if pressed(KeyCode::KeyO) {
        let s = &mut view.settings.render.order;
        *s = match *s {
            TransferOrder::ZBuffer => TransferOrder::OcclusionCompatible,
            TransferOrder::OcclusionCompatible => TransferOrder::ZBuffer,
        };
    }
    if pressed(KeyCode::KeyI) {
        view.settings.render.intralayer_fill = !view.settings.render.intralayer_fill;
    }
    if pressed(KeyCode::KeyL) {
        let s = &mut view.settings.interlayer;
        *s = match *s {
            InterlayerFill::Forward => InterlayerFill::Inverse,
            InterlayerFill::Inverse => InterlayerFill::InverseLayers,
            InterlayerFill::InverseLayers => InterlayerFill::Off,
            InterlayerFill::Off => InterlayerFill::Forward,
        };
    }
    if pressed(KeyCode::KeyM) {
        let s = &mut view.settings.method;
        *s = match *s {
            RenderMethod::Cached => RenderMethod::Direct,
            RenderMethod::Direct => RenderMethod::Cached,
        };
    }
    if pressed(KeyCode::KeyH) {
        view.overlay = match view.overlay {
            ViewOverlay::Off => ViewOverlay::Holes,
            ViewOverlay::Holes => ViewOverlay::Off,
        };
    }
}

/// Scales the picture to the window, keeping its aspect (1:1 when the window has the view's size).
fn fit_sprite(
    windows: Query<&Window>,
    control: Res<Control>,
    views: Query<&IbrView>,
    mut sprites: Query<&mut Sprite, With<ViewSprite>>,
) {
    let (Ok(window), Some(view)) = (
        windows.single(),
        control.view.and_then(|v| views.get(v).ok()),
    ) else {
        return;
    };
    let (ww, wh) = (window.width(), window.height());
    let (vw, vh) = (view.width as f32, view.height as f32);
    let k = (ww / vw).min(wh / vh);
    let size = if (k - 1.0).abs() < 1e-3 || k >= 1.0 && vw <= ww && vh <= wh {
        None
    } else {
        Some(Vec2::new(vw, vh) * k)
    };
    for mut s in &mut sprites {
        if s.custom_size != size {
            s.custom_size = size;
        }
    }
}

fn update_hud(
    diagnostics: Res<DiagnosticsStore>,
    control: Res<Control>,
    stats: Res<IbrStats>,
    views: Query<(&IbrView, &IbrViewOutput)>,
    layers: Query<(&Name, Option<&LayerError>), With<IbrLayer>>,
    registrations: Query<(&Name, &IbrRegistration)>,
    mut hud: Query<&mut Text, With<Hud>>,
) {
    if !control.hud_visible {
        return;
    }
    let Ok(mut text) = hud.single_mut() else {
        return;
    };
    // Photographs layers registering in the background.
    let registering: String = registrations
        .iter()
        .filter(|(_, r)| r.is_running())
        .map(|(l, r)| {
            let stage = r.stage.map_or("starting".into(), |s| format!("{s:?}"));
            format!(
                "\nregistering \"{}\": {:.0} % ({stage})",
                l.as_str(),
                100.0 * r.fraction
            )
        })
        .collect();
    let Some((view, out)) = control.view.and_then(|v| views.get(v).ok()) else {
        if !registering.is_empty() {
            text.0 = format!("loading...{registering}");
        }
        return;
    };
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let s = &view.settings;
    let h = &out.stats.render.holes;
    let selected = control
        .selected
        .and_then(|(e, _)| layers.get(e).ok())
        .map(|(l, err)| match err {
            Some(e) => format!("layer \"{}\": {e}", l.as_str()),
            None => format!("layer \"{}\"", l.as_str()),
        })
        .unwrap_or_else(|| "camera".into());
    let failed = layers.iter().filter(|(_, e)| e.is_some()).count();
    text.0 = format!(
        "{:.0} fps  {}x{}  transfer+fill {:.1} ms  upload {:.2} ms\n\
         rebuild {:.1} ms (#{}, {} layer(s) redrawn)\n\
         holes: intra {}  inter {}  exterior {}  |  filled {} + {}\n\
         [M] {:?} [O] {:?} [I] fill {} [L] {:?} [H] {:?}\n\
         [Tab] {} {}\n\
         WASD RF move, arrows turn, Space path, Esc camera, F1 HUD, F2 save{}{}",
        diagnostics
            .get(&FrameTimeDiagnosticsPlugin::FPS)
            .and_then(|d| d.smoothed())
            .unwrap_or(0.0),
        view.width,
        view.height,
        ms(out.render_time),
        ms(out.upload_time),
        ms(stats.last_rebuild.duration),
        stats.composite_rebuilds,
        stats.last_rebuild.redrawn,
        h.intralayer,
        h.interlayer,
        h.exterior,
        out.stats.render.filled + out.stats.render.extrapolated,
        out.stats.interlayer.filled,
        s.method,
        s.render.order,
        if s.render.intralayer_fill {
            "on"
        } else {
            "off"
        },
        s.interlayer,
        view.overlay,
        selected,
        if failed > 0 {
            format!("({failed} layer(s) failed, see the log)")
        } else {
            String::new()
        },
        registering,
        control
            .saved
            .as_ref()
            .map_or(String::new(), |m| format!("\n{m}")),
    );
}

fn screenshot_and_exit(
    mut commands: Commands,
    mut control: ResMut<Control>,
    args: Res<Args>,
    views: Query<&IbrViewOutput>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(out) = control.view.and_then(|v| views.get(v).ok()) else {
        return;
    };
    if out.rendered().is_some() {
        control.rendered_frames += 1;
    }
    let Some(n) = args.exit_after else {
        return;
    };
    if control.rendered_frames < n || control.screenshot_requested {
        return;
    }
    control.screenshot_requested = true;
    let Some(path) = args.screenshot.clone() else {
        exit.write(AppExit::Success);
        return;
    };
    commands.spawn(Screenshot::primary_window()).observe(
        move |captured: On<ScreenshotCaptured>, mut exit: MessageWriter<AppExit>| {
            let result = captured
                .image
                .clone()
                .try_into_dynamic()
                .map_err(|e| e.to_string())
                .and_then(|img| img.to_rgb8().save(&path).map_err(|e| e.to_string()));
            match result {
                Ok(()) => {
                    println!("viewer: saved {}", path.display());
                    exit.write(AppExit::Success);
                }
                Err(e) => {
                    eprintln!("viewer: cannot save {}: {e}", path.display());
                    exit.write(AppExit::error());
                }
            }
        },
    );
}

// Headless tests of the key handling: `cargo test --release` runs them (Cargo.toml sets
// `test = true` for this example).
#[cfg(test)]
#[path = "viewer/tests.rs"]
mod tests;
