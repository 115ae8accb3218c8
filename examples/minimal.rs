//! The smallest app: the plugin, one scene, one view on screen.
//!
//! ```text
//! cargo run --release --example minimal
//! ```

use bevy::prelude::*;
use bevy_layered_ibr::prelude::*;

/// The smallest app: the plugin, one scene, one view on screen.
#[derive(clap::Parser)]
struct Cli;

fn main() {
    // No options: --help says what it does.
    let Cli = clap::Parser::parse();
    App::new()
        .add_plugins(DefaultPlugins.set(AssetPlugin {
            file_path: concat!(env!("CARGO_MANIFEST_DIR"), "/assets").into(),
            ..Default::default()
        }))
        .add_plugins(LayeredIbrPlugin::default())
        .add_systems(Startup, setup)
        // Every view gets its own image when it is spawned: show it as a sprite.
        .add_observer(show_view)
        .run();
}

fn setup(mut commands: Commands, server: Res<AssetServer>) {
    commands.spawn(Camera2d);
    // The scene entity is an environment; its layers are spawned once it has loaded...
    commands
        .spawn(IbrScene(server.load("motorcycle.ron")))
        // ...then a view of it from the first pose of its camera path.
        .observe(
            |spawned: On<SceneSpawned>,
             mut commands: Commands,
             scenes: Query<&IbrScene>,
             assets: Res<Assets<IbrSceneAsset>>| {
                let asset = scenes
                    .get(spawned.entity)
                    .ok()
                    .and_then(|s| assets.get(&s.0));
                if let Some(view) = asset.and_then(|a| a.view(None, 0)) {
                    commands.spawn((view, ViewOf(spawned.entity)));
                }
            },
        );
}

fn show_view(added: On<Add, IbrView>, mut commands: Commands, images: Query<&IbrViewImage>) {
    if let Ok(image) = images.get(added.entity) {
        commands.spawn(Sprite::from_image(image.0.clone()));
    }
}
