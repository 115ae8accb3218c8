//! The crate's RON scene as a Bevy asset, and an [`IbrScene`] component that spawns its layers.
//!
//! The loader reads the scene text and every image, depth, disparity, correspondence, mask or
//! model file a layer names through the [`LoadContext`] (so through Bevy's asset sources, on the
//! asset task pool: nothing blocks a frame), then builds the layer with the scene's own builder,
//! [`SceneDescription::layer_source_with`], from those bytes. A layer whose files are missing or
//! bad does not fail the scene: it is kept as an error, and its entity gets a [`LayerError`]
//! while the others render.
//!
//! What the builder opens from the filesystem is found under the plugin's asset root: a
//! `.gltf`'s external buffers and images, and a video layer's clip, which decodes its frames on
//! demand from its folder; that entity takes its frames from the clip
//! ([`VideoFrames`](super::VideoFrames)) and gets a [`VideoPlayback`] that plays it as the scene
//! says. A photographs layer is not registered by the loader: its entity gets
//! [`IbrSource::Photographs`] and is registered on the async compute pool
//! ([`IbrRegistration`](super::IbrRegistration)) while the rest of the scene renders.

use std::cell::Cell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy::app::{App, Plugin};
use bevy::asset::AssetLoader;
use bevy::asset::io::Reader;
use bevy::asset::{
    Asset, AssetApp, AssetPath, AssetServer, Assets, Handle, LoadContext, LoadState,
};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::log::error;
use bevy::reflect::std_traits::ReflectDefault;
use bevy::reflect::{Reflect, TypePath};
use bevy::tasks::futures_lite::AsyncReadExt;
use bevy::transform::components::Transform;

use crate::camera::{Camera, Intrinsics, Pose};
use crate::composite::{Environment, LayerSource};
use crate::error::{IbrError, Result};
use crate::layer::video::{Playback, VideoClip};
use crate::limits::{FileScope, Limits, normalize};
use crate::placement::Placement;
use crate::scene::{
    LayerSourceDescription, PhotographsDescription, SceneDescription, SceneFiles, SceneUsage,
    layer_label,
};
use crate::view::ViewSettings;

use super::IbrSystems;
use super::components::{Background, IbrLayer, IbrSource, IbrView, LayerError};
use super::convert::{transform_from_camera_pose, transform_from_placement};
use super::environment::{IbrEnvironment, LayerOf};
use super::playback::{VideoPlayback, VideoPlaybackPlugin};

/// Registers [`IbrSceneAsset`] and its loader, and spawns the layers of [`IbrScene`] entities.
pub struct IbrScenePlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
    /// Filesystem directory of the default asset source, for what layers open from the
    /// filesystem rather than through the asset reader: video clips, a glTF's external files,
    /// and the photographs of a photographs layer (registered, with the cache beside them).
    pub asset_root: Option<PathBuf>,
    /// What the loader reads: bytes per file, image and scene budgets, where files may come
    /// from ([`Limits::files`], checked against `asset_root`).
    pub limits: Limits,
}

impl Plugin for IbrScenePlugin {
    fn build(&self, app: &mut App) {
        if !app.is_plugin_added::<VideoPlaybackPlugin>() {
            app.add_plugins(VideoPlaybackPlugin {
                schedule: self.schedule,
            });
        }
        super::configure_sets(app, self.schedule);
        app.init_asset::<IbrSceneAsset>()
            .register_asset_loader(IbrSceneLoader {
                asset_root: self.asset_root.clone(),
                limits: self.limits.clone(),
            })
            .add_systems(self.schedule, spawn_scenes.in_set(IbrSystems::SpawnScenes));
    }
}

/// One layer of a loaded scene.
#[derive(Clone, Debug)]
pub struct SceneLayer {
    /// Its name in the scene.
    pub name: String,
    /// Where the scene places it (identity for the background).
    pub placement: Placement,
    /// Its reference views, or why they could not be built.
    pub source: std::result::Result<LayerSource, Arc<IbrError>>,
    /// For a video layer that loaded: its clip and how the scene says it plays. Its entity
    /// then takes its frames from the clip and gets a [`VideoPlayback`].
    pub video: Option<(Arc<VideoClip>, Playback)>,
    /// For a photographs layer: the photographs, with their paths on the filesystem. The
    /// loader does not register them (`source` says so); the layer's entity gets
    /// [`IbrSource::Photographs`] and the plugin registers it in the background
    /// ([`IbrRegistration`](super::IbrRegistration)).
    pub photographs: Option<PhotographsDescription>,
}

/// A scene description loaded with all its layers built.
#[derive(Asset, TypePath, Debug)]
pub struct IbrSceneAsset {
    /// The description as written (camera path, output settings).
    pub description: SceneDescription,
    /// The layers in the description's order; the first is the background.
    pub layers: Vec<SceneLayer>,
}

impl IbrSceneAsset {
    /// Size and calibration of the background's first reference view (`None` when the
    /// background failed to build).
    pub fn background_view(&self) -> Option<((u32, u32), Intrinsics)> {
        first_view(self.layers.first()?.source.as_ref().ok()?)
    }

    /// The virtual camera at `frame` of the scene's camera path (world to camera, vision axes).
    pub fn path_pose(&self, frame: u32) -> Pose {
        self.description.camera_path.pose_at(frame)
    }

    /// A view as the scene describes it: its output size (or `size`), the camera path's
    /// intrinsics, the output settings, and the `Transform` of the path's frame `frame`.
    /// `None` when the background failed to build, or is a photographs layer (its cameras are
    /// known once it is registered: then use [`IbrSceneAsset::view_in`]).
    pub fn view(&self, size: Option<(u32, u32)>, frame: u32) -> Option<(IbrView, Transform)> {
        let (bg_size, bg_k) = self.background_view()?;
        Some(self.view_for(bg_size, bg_k, size, frame))
    }

    /// [`IbrSceneAsset::view`] with the background's size and calibration taken from
    /// `environment` (the scene entity's [`IbrEnvironment`], once its background is built), so
    /// that it also works for a registered photographs background.
    pub fn view_in(
        &self,
        environment: &Environment,
        size: Option<(u32, u32)>,
        frame: u32,
    ) -> Option<(IbrView, Transform)> {
        let k = environment.reference_cameras().first()?.intrinsics;
        Some(self.view_for(environment.reference_size(), k, size, frame))
    }

    /// [`IbrSceneAsset::view`] with the background's size and calibration taken from
    /// `background`, the background layer's source: for a photographs background, the source its
    /// registration made ([`IbrRegistration::source`](super::IbrRegistration::source)).
    pub fn view_with(
        &self,
        background: &LayerSource,
        size: Option<(u32, u32)>,
        frame: u32,
    ) -> Option<(IbrView, Transform)> {
        let (bg_size, bg_k) = first_view(background)?;
        Some(self.view_for(bg_size, bg_k, size, frame))
    }

    fn view_for(
        &self,
        bg_size: (u32, u32),
        bg_k: Intrinsics,
        size: Option<(u32, u32)>,
        frame: u32,
    ) -> (IbrView, Transform) {
        let path = &self.description.camera_path;
        let size = path.output_size(bg_size, size);
        let k = path.intrinsics_for(size, &bg_k, bg_size);
        let output = self.description.output_settings();
        let mut view = IbrView::new(k, size.0, size.1).with_settings(ViewSettings {
            render: output.render,
            ..ViewSettings::default()
        });
        view.background = output.background;
        (view, transform_from_camera_pose(&self.path_pose(frame)))
    }

    /// The camera of [`IbrSceneAsset::view`], for a headless render of the same view.
    pub fn camera(&self, size: Option<(u32, u32)>, frame: u32) -> Option<Camera> {
        let (view, transform) = self.view(size, frame)?;
        view.camera(&transform).ok()
    }
}

/// Size and calibration of a layer source's first reference view (`None` for a model).
fn first_view(source: &LayerSource) -> Option<((u32, u32), Intrinsics)> {
    match source {
        LayerSource::Views(v) => {
            let first = v.first()?;
            Some((
                (first.frame.width(), first.frame.height()),
                first.camera.intrinsics,
            ))
        }
        LayerSource::CutOut(c) => Some(((c.width, c.height), c.camera().intrinsics)),
        LayerSource::Model(_) => None,
    }
}

/// Loads `.ibr.ron` scene files (any RON scene when loaded as `Handle<IbrSceneAsset>`).
///
/// Everything is read under the plugin's [`Limits`]: the scene text and each layer file at most
/// [`Limits::file_bytes`], images checked from their headers against the image, layer and scene
/// budgets (counted over the whole scene), paths kept inside the scene's folder (lexically and
/// through symbolic links, against the asset root). Before a layer file is asked of the asset
/// source, its file under the asset root, when there is one, must be a regular file: a FIFO or
/// a device is refused, not opened.
#[derive(TypePath)]
pub struct IbrSceneLoader {
    asset_root: Option<PathBuf>,
    limits: Limits,
}

impl AssetLoader for IbrSceneLoader {
    type Asset = IbrSceneAsset;
    type Settings = ();
    type Error = IbrError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        ctx: &mut LoadContext<'_>,
    ) -> Result<IbrSceneAsset> {
        let scene_path = ctx.path().clone_owned();
        let shown = PathBuf::from(scene_path.to_string());
        let cap = self.limits.file_bytes;
        let mut bytes = Vec::new();
        AsyncReadExt::take(reader, cap.saturating_add(1))
            .read_to_end(&mut bytes)
            .await
            .map_err(|e| IbrError::io(&shown, e))?;
        Limits::check(&shown, "the file", "file_bytes", bytes.len() as u64, cap)?;
        let text = std::str::from_utf8(&bytes)
            .map_err(|e| IbrError::bad_file(&shown, format!("not UTF-8 text: {e}")))?;
        let base = scene_path
            .path()
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let description = SceneDescription::parse_with(text, &shown, base, &self.limits)?;
        let usage = Cell::new(SceneUsage::default());
        let mut layers = Vec::with_capacity(description.layers.len());
        for i in 0..description.layers.len() {
            let layer = &description.layers[i];
            let placement = layer.placement().unwrap_or_default();
            let mut files = AssetFiles {
                read: HashMap::new(),
                asset_root: self.asset_root.clone().unwrap_or_default(),
            };
            let mut video = None;
            let mut photographs = None;
            let built = match &layer.source {
                // Registered by the plugin on the async compute pool once the layer is spawned,
                // so that the scene (and the other layers) do not wait for it.
                LayerSourceDescription::Photographs(_) => description
                    .local_photographs_counted(i, &files, &usage)
                    .and_then(|p| {
                        photographs = Some(p);
                        Err(IbrError::Invalid(
                            "a photographs layer is registered by the plugin once spawned (see \
                             SceneLayer::photographs)"
                                .into(),
                        ))
                    }),
                LayerSourceDescription::Video(v) => {
                    description.load_video_with(i, &files).and_then(|clip| {
                        let clip = Arc::new(clip);
                        let source = LayerSource::video(&clip, v.frame);
                        video = Some((clip.clone(), v.playback(&clip)));
                        source
                    })
                }
                _ => match files.read_all(ctx, &scene_path, &description, i).await {
                    Ok(()) => description.layer_source_counted(i, &mut files, &usage),
                    Err(e) => Err(e),
                },
            };
            let source = built.map_err(|e| {
                let e = match e {
                    // Already names the scene and the layer.
                    e @ (IbrError::Scene { .. } | IbrError::Layer { .. }) => e,
                    e => IbrError::Layer {
                        scene: shown.clone(),
                        layer: layer_label(i, &layer.name),
                        source: Arc::new(e),
                    },
                };
                if photographs.is_none() {
                    error!("bevy_layered_ibr: {e}");
                }
                Arc::new(e)
            });
            if source.is_err() {
                video = None;
            }
            layers.push(SceneLayer {
                name: layer.name.clone(),
                placement,
                source,
                video,
                photographs,
            });
        }
        Ok(IbrSceneAsset {
            description,
            layers,
        })
    }

    fn extensions(&self) -> &[&str] {
        &["ibr.ron", "ibr"]
    }
}

/// A layer's files read through the scene's asset source before the (synchronous) layer
/// builder of [`SceneDescription::layer_source_with`] runs; what the builder opens from the
/// filesystem (video clips, a glTF's external buffers, photographs) is under `asset_root`.
struct AssetFiles {
    /// By the path the scene writes: the bytes and the asset path errors show.
    read: HashMap<PathBuf, (Vec<u8>, PathBuf)>,
    /// Filesystem directory of the default asset source.
    asset_root: PathBuf,
}

impl AssetFiles {
    /// Reads every file layer `index` needs ([`SceneDescription::layer_files`]).
    async fn read_all(
        &mut self,
        ctx: &mut LoadContext<'_>,
        scene_path: &AssetPath<'static>,
        scene: &SceneDescription,
        index: usize,
    ) -> Result<()> {
        for file in scene.layer_files(index) {
            if self.read.contains_key(&file) {
                continue;
            }
            let path = if file.is_absolute() {
                AssetPath::from_path_buf(file.clone())
            } else {
                scene_path.resolve_embed(&AssetPath::from_path(&file))
            };
            let shown = PathBuf::from(path.to_string());
            let cap = scene.limits.file_bytes;
            // A file under the asset root is read as the library reads it: checked, opened only
            // as a regular file, checked again once open (a link swapped in is not read).
            let bytes = match self.local_scope(scene).read(&file) {
                Ok((bytes, _)) => bytes,
                // Not on the filesystem under the asset root: another kind of asset source
                // (or missing), which reports it itself.
                Err(IbrError::Io { source, .. })
                    if source.kind() == std::io::ErrorKind::NotFound =>
                {
                    ctx.read_asset_bytes(path)
                        .await
                        .map_err(|e| IbrError::bad_file(&shown, format!("cannot read: {e}")))?
                }
                Err(e) => return Err(e),
            };
            Limits::check(&shown, "the file", "file_bytes", bytes.len() as u64, cap)?;
            self.read.insert(file, (bytes, shown));
        }
        Ok(())
    }
}

impl SceneFiles for AssetFiles {
    fn read(&mut self, _scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)> {
        // Every file of the layer was read beforehand; a miss is a layer kind whose files
        // `layer_files` does not list.
        self.read.get(file).cloned().ok_or_else(|| {
            IbrError::Invalid(format!(
                "{} was not read through the asset source",
                file.display()
            ))
        })
    }

    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf {
        self.asset_root.join(scene.resolve(file))
    }

    fn local_checked(&self, scene: &SceneDescription, file: &Path) -> Result<PathBuf> {
        self.local_scope(scene).resolve(file)
    }

    fn local_scope(&self, scene: &SceneDescription) -> FileScope {
        // The scene's folder as it is on the filesystem, so that symbolic links are resolved
        // where they really are.
        FileScope::new(
            &scene.source_path,
            normalize(&self.asset_root.join(&scene.base_dir)),
            &scene.limits,
        )
    }
}

/// A scene's environment: this entity is an [`IbrEnvironment`] (a required component), and
/// once the asset has loaded it gets the scene's layers, one [`IbrLayer`] entity per scene layer
/// with [`LayerOf`] this entity, the scene's layer name as its `Name`, its `Transform` from the
/// scene's pose, the first one the [`Background`]. Layer poses are read as local transforms:
/// this entity's own `Transform` does not move them. Despawning it despawns the layers (and the
/// views of it); editing or reloading the asset redraws them.
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Clone, Debug, Default)]
#[require(Transform, IbrEnvironment)]
pub struct IbrScene(pub Handle<IbrSceneAsset>);

/// Triggered on an [`IbrScene`] entity once its layers are spawned, or its asset failed (then
/// with the error, which the entity also carries as its [`LayerError`]). React with an observer
/// on the scene entity (`commands.spawn(IbrScene(h)).observe(|spawned: On<SceneSpawned>| ..)`)
/// or on the app; the layers' own components are in place when it runs.
#[derive(EntityEvent, Clone, Debug)]
pub struct SceneSpawned {
    /// The scene entity.
    pub entity: Entity,
    /// The layer entities spawned, in the scene's order (the first is the background).
    pub layers: Vec<Entity>,
    /// Why the scene asset failed to load.
    pub error: Option<Arc<IbrError>>,
}

/// Inserted on an [`IbrScene`] entity once its layers are spawned (or its asset failed).
#[derive(Component, Clone, Copy, Debug, Default, Reflect)]
#[reflect(Component, Clone, Debug, Default)]
pub struct IbrSceneSpawned;

fn spawn_scenes(
    mut commands: Commands,
    scenes: Query<(Entity, &IbrScene), Without<IbrSceneSpawned>>,
    assets: Res<Assets<IbrSceneAsset>>,
    server: Option<Res<AssetServer>>,
) {
    for (entity, scene) in &scenes {
        if let Some(asset) = assets.get(&scene.0) {
            let mut layers = Vec::with_capacity(asset.layers.len());
            for (i, layer) in asset.layers.iter().enumerate() {
                let source = match &layer.photographs {
                    Some(p) => IbrSource::Photographs(Box::new(p.clone())),
                    None => IbrSource::Scene {
                        scene: scene.0.clone(),
                        layer: i,
                    },
                };
                let mut e = commands.spawn((
                    Name::new(layer.name.clone()),
                    IbrLayer::new(source),
                    transform_from_placement(&layer.placement),
                    LayerOf(entity),
                ));
                if let Some((clip, playback)) = &layer.video {
                    // Its frames come from the clip, selected by the playback's index.
                    e.insert(VideoPlayback::layer(
                        layer.name.clone(),
                        clip.clone(),
                        *playback,
                    ));
                }
                if i == 0 {
                    e.insert(Background);
                }
                layers.push(e.id());
            }
            commands.entity(entity).insert(IbrSceneSpawned);
            commands.trigger(SceneSpawned {
                entity,
                layers,
                error: None,
            });
        } else if let Some(LoadState::Failed(e)) =
            server.as_ref().map(|s| s.load_state(scene.0.id()))
        {
            let e = IbrError::AssetFailed {
                what: "scene".into(),
                path: scene
                    .0
                    .path()
                    .map_or_else(|| format!("{:?}", scene.0.id()), |p| p.to_string()),
                reason: e.to_string(),
            };
            error!("bevy_layered_ibr: scene {entity}: {e}");
            let e = Arc::new(e);
            commands
                .entity(entity)
                .insert((IbrSceneSpawned, LayerError(e.clone())));
            commands.trigger(SceneSpawned {
                entity,
                layers: Vec::new(),
                error: Some(e),
            });
        }
    }
}
