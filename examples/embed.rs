//! An IBR view inside an ordinary Bevy game: a sprite "player" walks on a platform, and a UI
//! panel shows a live image-based view of the Motorcycle scene in which a cut-out layer (an image
//! asset) follows the player and bobs, while the virtual camera sways.
//!
//! ```text
//! cargo run --release --example embed [--exit-after N] [--screenshot PATH]
//! ```
//! Arrow keys or A/D move the player.

use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use bevy_layered_ibr::plugin::*;

#[derive(Resource)]
struct ExitAfter(Option<u32>, Option<std::path::PathBuf>);

/// An IBR view inside an ordinary Bevy game.
#[derive(clap::Parser, Debug)]
struct Cli {
    /// Exit after N rendered frames.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    exit_after: Option<u32>,
    /// Save the window to PATH after the rendered frames of --exit-after (default 30), then exit.
    #[arg(long, value_name = "PATH")]
    screenshot: Option<std::path::PathBuf>,
}

fn main() -> AppExit {
    let Cli {
        exit_after,
        screenshot,
    } = clap::Parser::parse();
    let exit_after = exit_after.or(screenshot.as_ref().map(|_| 30));
    App::new()
        .add_plugins(
            DefaultPlugins
                .set(AssetPlugin {
                    file_path: concat!(env!("CARGO_MANIFEST_DIR"), "/assets").into(),
                    ..Default::default()
                })
                // The view renders on the compute pool: give it every core.
                .set(TaskPoolPlugin {
                    task_pool_options: ibr_task_pool_options(),
                })
                .set(WindowPlugin {
                    primary_window: Some(Window {
                        title: "bevy_layered_ibr: an IBR view in a game".into(),
                        resolution: (1000, 600).into(),
                        ..Default::default()
                    }),
                    ..Default::default()
                }),
        )
        .add_plugins(LayeredIbrPlugin::default())
        .insert_resource(ExitAfter(exit_after, screenshot))
        .insert_resource(ClearColor(Color::srgb(0.12, 0.14, 0.2)))
        .add_systems(Startup, setup)
        // Every view gets its image when it is spawned: show it in the panel then.
        .add_observer(show_view)
        .add_systems(
            Update,
            (
                walk,
                // The game drives the IBR layer and camera; the plugin (in PostUpdate) redraws
                // the moved layer and renders the view in the same frame.
                (follow_player, sway_camera),
                stop_after_frames,
            )
                .chain(),
        )
        .run()
}

#[derive(Component)]
struct Player;

#[derive(Component)]
struct FollowsPlayer;

#[derive(Component)]
struct Panel;

fn setup(mut commands: Commands, server: Res<AssetServer>) {
    commands.spawn(Camera2d);
    // Ordinary game content: a platform and a player.
    commands.spawn((
        Sprite::from_color(Color::srgb(0.3, 0.5, 0.3), Vec2::new(900.0, 30.0)),
        Transform::from_xyz(0.0, -250.0, 0.0),
    ));
    commands.spawn((
        Player,
        Sprite::from_color(Color::srgb(0.9, 0.7, 0.2), Vec2::new(40.0, 60.0)),
        Transform::from_xyz(-300.0, -205.0, 1.0),
    ));
    // The IBR environment: the scene (its entity is the environment) and a cut-out made of an
    // image asset, added to it.
    let scene = commands
        .spawn(IbrScene(server.load("motorcycle.ron")))
        .observe(add_view)
        .id();
    commands.spawn((
        FollowsPlayer,
        Name::new("logo"),
        IbrLayer::from_image(ImageCutOut::new(server.load("cutouts/logo.png"), 2.0)),
        Transform::default(),
        LayerOf(scene),
    ));
    // The UI panel the view will be shown in.
    commands
        .spawn((
            Panel,
            Node {
                position_type: PositionType::Absolute,
                top: Val::Px(16.0),
                right: Val::Px(16.0),
                padding: UiRect::all(Val::Px(8.0)),
                flex_direction: FlexDirection::Column,
                row_gap: Val::Px(6.0),
                ..Default::default()
            },
            BackgroundColor(Color::srgba(0.0, 0.0, 0.0, 0.5)),
        ))
        .with_child((
            Text::new("IBR view (multi-layered image-based rendering)"),
            TextFont {
                font_size: FontSize::Px(14.0),
                ..Default::default()
            },
        ));
    commands.spawn((
        Text::new("A/D or arrows: walk. The logo in the IBR view follows you."),
        Node {
            position_type: PositionType::Absolute,
            bottom: Val::Px(12.0),
            left: Val::Px(12.0),
            ..Default::default()
        },
    ));
}

/// Once the scene's layers are spawned, a view of it from its first camera-path pose.
fn add_view(
    spawned: On<SceneSpawned>,
    mut commands: Commands,
    scenes: Query<&IbrScene>,
    assets: Res<Assets<IbrSceneAsset>>,
) {
    let asset = scenes
        .get(spawned.entity)
        .ok()
        .and_then(|s| assets.get(&s.0));
    if let Some((view, transform)) = asset.and_then(|a| a.view(Some((360, 243)), 0)) {
        commands.spawn((view, transform, ViewOf(spawned.entity)));
    }
}

/// A new view's image (created with it) goes into the UI panel.
fn show_view(
    added: On<Add, IbrView>,
    mut commands: Commands,
    views: Query<(&IbrView, &IbrViewImage)>,
    panel: Single<Entity, With<Panel>>,
) {
    let Ok((view, image)) = views.get(added.entity) else {
        return;
    };
    commands.entity(*panel).with_child((
        ImageNode::new(image.0.clone()),
        Node {
            width: Val::Px(view.width as f32),
            height: Val::Px(view.height as f32),
            ..Default::default()
        },
    ));
}

fn walk(
    keys: Res<ButtonInput<KeyCode>>,
    time: Res<Time>,
    mut player: Query<&mut Transform, With<Player>>,
) {
    let Ok(mut t) = player.single_mut() else {
        return;
    };
    let mut dx = 0.0;
    if keys.any_pressed([KeyCode::ArrowLeft, KeyCode::KeyA]) {
        dx -= 1.0;
    }
    if keys.any_pressed([KeyCode::ArrowRight, KeyCode::KeyD]) {
        dx += 1.0;
    }
    if dx == 0.0 {
        // Nobody at the keys: pace back and forth.
        t.translation.x = 380.0 * (0.4 * time.elapsed_secs()).sin();
    } else {
        t.translation.x = (t.translation.x + dx * 250.0 * time.delta_secs()).clamp(-430.0, 430.0);
    }
}

/// The cut-out layer goes where the player is (1 m of the scene across the platform) and bobs.
fn follow_player(
    time: Res<Time>,
    player: Query<&Transform, (With<Player>, Without<FollowsPlayer>)>,
    mut layer: Query<&mut Transform, With<FollowsPlayer>>,
) {
    let (Ok(p), Ok(mut t)) = (player.single(), layer.single_mut()) else {
        return;
    };
    t.translation.x = p.translation.x / 430.0 * 0.5;
    t.translation.y = 0.05 * (3.0 * time.elapsed_secs()).sin();
}

/// The virtual camera sways slowly left and right of the reference viewpoint.
fn sway_camera(time: Res<Time>, mut views: Query<&mut Transform, With<IbrView>>) {
    for mut t in &mut views {
        let s = time.elapsed_secs();
        t.translation.x = 0.08 * (0.7 * s).sin();
        t.rotation = Quat::from_rotation_y(0.03 * (0.7 * s).sin());
    }
}

fn stop_after_frames(
    mut commands: Commands,
    limit: Res<ExitAfter>,
    views: Query<&IbrViewOutput>,
    mut frames: Local<u32>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(n) = limit.0 else {
        return;
    };
    if views.iter().any(|v| v.rendered().is_some()) {
        *frames += 1;
    }
    if *frames != n {
        return;
    }
    if views.iter().any(|v| v.error.is_some()) {
        exit.write(AppExit::error());
        return;
    }
    let Some(path) = limit.1.clone() else {
        exit.write(AppExit::Success);
        return;
    };
    commands.spawn(Screenshot::primary_window()).observe(
        move |shot: On<ScreenshotCaptured>, mut exit: MessageWriter<AppExit>| {
            let saved = shot
                .image
                .clone()
                .try_into_dynamic()
                .map_err(|e| e.to_string())
                .and_then(|i| i.to_rgb8().save(&path).map_err(|e| e.to_string()));
            if let Err(e) = saved {
                eprintln!("embed: cannot save {}: {e}", path.display());
                exit.write(AppExit::error());
            } else {
                exit.write(AppExit::Success);
            }
        },
    );
}
