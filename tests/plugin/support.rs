//! What the plugin's tests share: the analytic scene (a textured plane and cards, exact in every
//! view), the headless apps, and reading views, images and environments back.

pub use std::path::{Path, PathBuf};
pub use std::sync::Arc;
pub use std::time::Duration;

pub use bevy::asset::AssetPlugin;
pub use bevy::image::ImagePlugin;
pub use bevy::prelude::*;
pub use bevy_layered_ibr::composite::Environment;
pub use bevy_layered_ibr::frame::{Frame, NO_LAYER, ReferenceView};
pub use bevy_layered_ibr::plugin::*;
pub use bevy_layered_ibr::prelude::*;
pub use bevy_layered_ibr::registration::{CacheStatus, Stage};
pub use bevy_layered_ibr::view::EnvironmentRenderer;
pub use bevy_layered_ibr::vision;
pub use glam::{DMat3, DVec2, DVec3};

pub const W: u32 = 96;
pub const H: u32 = 64;

pub fn k() -> Intrinsics {
    Intrinsics::new(80.0, DVec2::new(W as f64 / 2.0, H as f64 / 2.0))
}

/// A textured colour as a function of a world point (so every view of a surface agrees).
pub fn texture(p: DVec3, seed: f64) -> [u8; 4] {
    let c = |a: f64| (127.5 + 127.0 * a.sin()).round() as u8;
    [
        c(9.0 * p.x + seed),
        c(11.0 * p.y + 2.0 * seed),
        c(5.0 * (p.x + p.y) + 3.0 * seed),
        255,
    ]
}

/// The fronto-parallel plane z = `depth` seen by `camera` (which looks along +z, no rotation).
pub fn plane_view(camera: vision::Camera, depth: f64, seed: f64) -> ReferenceView {
    let mut f = Frame::new(W, H).unwrap();
    let c = camera.center();
    for y in 0..H {
        for x in 0..W {
            let i = f.index(x, y);
            let z = depth - c.z;
            let world = camera.back_project(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), z);
            f.color[i] = texture(world, seed);
            f.depth[i] = z as f32;
            f.layer[i] = 0;
        }
    }
    ReferenceView::new(camera, f).unwrap()
}

/// The background: a plane at depth 5 seen from the origin and from 0.2 to the right.
pub fn background() -> LayerSource {
    let right = vision::Camera::new(k(), Pose::new(DMat3::IDENTITY, DVec3::new(-0.2, 0.0, 0.0)));
    LayerSource::views(vec![
        plane_view(vision::Camera::new(k(), Pose::IDENTITY), 5.0, 0.0),
        plane_view(right, 5.0, 0.0),
    ])
}

/// A square card at depth `depth` in front of the middle of the view, in its own frame.
pub fn card(depth: f64, seed: f64) -> LayerSource {
    let camera = vision::Camera::new(k(), Pose::IDENTITY);
    let mut f = Frame::new(W, H).unwrap();
    for y in 20..44 {
        for x in 36..60 {
            let i = f.index(x, y);
            let world = camera.back_project(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), depth);
            f.color[i] = texture(world, seed);
            f.depth[i] = depth as f32;
            f.layer[i] = 0;
        }
    }
    LayerSource::views(vec![ReferenceView::new(camera, f).unwrap()])
}

pub fn app() -> App {
    // Bevy's default asset folder: these tests build their layers in code.
    testing::headless_app(AssetPlugin::default().file_path)
}

pub fn view_settings() -> ViewSettings {
    ViewSettings::default()
}

pub fn spawn_view(app: &mut App, transform: Transform) -> Entity {
    let view = IbrView::new(k(), W, H).with_settings(view_settings());
    app.world_mut().spawn((view, transform)).id()
}

pub fn image_bytes(app: &App, view: Entity) -> Vec<u8> {
    let handle = &app.world().get::<IbrViewImage>(view).unwrap().0;
    let images = app.world().resource::<Assets<Image>>();
    images.get(handle).unwrap().data.clone().unwrap()
}

/// The library's own render of `env` from `camera`, as the plugin writes it.
pub fn headless(
    env: &mut Environment,
    camera: &vision::Camera,
    settings: &ViewSettings,
) -> Vec<u8> {
    env.update();
    let mut r = EnvironmentRenderer::new();
    let out = r.render(env, camera, W, H, settings).unwrap();
    out.frame.to_rgba8([0, 0, 0, 255])
}

pub fn ibr_env(app: &App) -> &IbrEnvironment {
    testing::only_environment(app.world()).expect("the app has one environment")
}

pub fn layer_id(app: &App, layer: Entity) -> Option<u16> {
    app.world().get::<IbrLayerId>(layer).map(|id| id.0)
}

pub fn stats(app: &App) -> &IbrStats {
    app.world().resource::<IbrStats>()
}

pub fn draws(app: &App, layer: Entity) -> u64 {
    let id = layer_id(app, layer).expect("layer is in the environment");
    ibr_env(app).environment().unwrap().draw_count(id)
}

pub fn differing_pixels(a: &[u8], b: &[u8]) -> usize {
    assert_eq!(a.len(), b.len());
    a.chunks_exact(4)
        .zip(b.chunks_exact(4))
        .filter(|(p, q)| p != q)
        .count()
}

pub use super::common::assets;

/// Loads a scene asset headless, waiting (bounded) for the asset task pool.
pub fn load_scene(app: &mut App, path: &str) -> (Entity, Handle<IbrSceneAsset>) {
    let spawned = testing::spawn_scene(app, path, Duration::from_secs(30)).unwrap();
    let scene = spawned.entity;
    // The event came with the layers in place: the scene entity's children, in order, or none
    // and the entity's error when the asset failed.
    let failed = app.world().get::<LayerError>(scene).is_some();
    assert_eq!(spawned.error.is_some(), failed);
    let children = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .map(|c| c.to_vec());
    assert_eq!(spawned.layers, children.unwrap_or_default());
    assert!(app.world().get::<IbrSceneSpawned>(scene).is_some());
    let handle = app.world().get::<IbrScene>(scene).unwrap().0.clone();
    (scene, handle)
}

pub fn scene_app() -> App {
    testing::headless_app(concat!(env!("CARGO_MANIFEST_DIR"), "/assets"))
}
