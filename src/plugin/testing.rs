//! Helpers for testing an app that uses the plugin, without a window: a headless app reading
//! assets from a folder, and a scene loaded and spawned in it. The crate's own plugin tests use
//! them too.
//!
//! ```no_run
//! use std::time::Duration;
//! use bevy_layered_ibr::plugin::testing::{headless_app, spawn_scene};
//! use bevy_layered_ibr::plugin::IbrView;
//!
//! let mut app = headless_app("assets");
//! let spawned = spawn_scene(&mut app, "motorcycle.ron", Duration::from_secs(20)).unwrap();
//! assert!(spawned.error.is_none());
//! // The scene's background is the first layer entity; a view can be spawned now.
//! # let _ = spawned.layers[0];
//! ```

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bevy::MinimalPlugins;
use bevy::app::App;
use bevy::asset::{AssetPlugin, AssetServer, Handle};
use bevy::ecs::entity::Entity;
use bevy::ecs::observer::On;
use bevy::ecs::world::World;
use bevy::image::ImagePlugin;

use crate::error::{IbrError, Result};

use super::{
    IbrEnvironment, IbrScene, IbrSceneAsset, LayerOf, LayeredIbrPlugin, SceneSpawned, ViewOf,
};

/// An app with `MinimalPlugins`, an `AssetPlugin` reading `asset_folder`, `ImagePlugin` and
/// [`LayeredIbrPlugin`], updated once (so `Startup` has run).
pub fn headless_app(asset_folder: impl AsRef<Path>) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: asset_folder.as_ref().to_string_lossy().into_owned(),
            ..Default::default()
        },
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin::default());
    app.update();
    app
}

/// Loads the scene at asset path `path`, spawns an [`IbrScene`] entity for it and updates `app`
/// until its [`SceneSpawned`] event (the layers are spawned, or the asset failed: see
/// [`SceneSpawned::error`]), then once more, so the layers are part of the environment. Fails
/// with [`IbrError::AssetFailed`] when nothing happened within `timeout`.
pub fn spawn_scene(app: &mut App, path: &str, timeout: Duration) -> Result<SceneSpawned> {
    let handle: Handle<IbrSceneAsset> = app.world().resource::<AssetServer>().load(path.to_owned());
    let seen: Arc<Mutex<Option<SceneSpawned>>> = Arc::default();
    let slot = seen.clone();
    app.world_mut()
        .spawn(IbrScene(handle))
        .observe(move |spawned: On<SceneSpawned>| {
            if let Ok(mut s) = slot.lock() {
                *s = Some(SceneSpawned::clone(&spawned));
            }
        });
    let start = Instant::now();
    loop {
        app.update();
        let event = seen.lock().ok().and_then(|mut s| s.take());
        if let Some(event) = event {
            app.update();
            return Ok(event);
        }
        if start.elapsed() > timeout {
            return Err(IbrError::AssetFailed {
                what: "scene".into(),
                path: path.into(),
                reason: format!("not loaded within {timeout:?}"),
            });
        }
        // The asset loads on Bevy's IO pool meanwhile.
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The app's environment when it has exactly one (the usual case of a test: one scene, or
/// layers that name no environment).
pub fn only_environment(world: &World) -> Option<&IbrEnvironment> {
    world.try_query::<&IbrEnvironment>()?.single(world).ok()
}

/// The environment of `entity`: its own when it is one, else the one its [`LayerOf`] or
/// [`ViewOf`] names.
pub fn environment_of(world: &World, entity: Entity) -> Option<&IbrEnvironment> {
    let e = world.get_entity(entity).ok()?;
    let target = match (e.get::<LayerOf>(), e.get::<ViewOf>()) {
        _ if e.contains::<IbrEnvironment>() => entity,
        (Some(of), _) => of.0,
        (None, Some(of)) => of.0,
        (None, None) => return None,
    };
    world.get::<IbrEnvironment>(target)
}
