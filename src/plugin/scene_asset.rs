//! The crate's RON scene as a Bevy asset, and an [`IbrScene`] component that spawns its layers.
//!
//! The loader reads the scene text and every image, depth, disparity or correspondence file it
//! names through the [`LoadContext`] (so through Bevy's asset sources, on the asset task pool:
//! nothing blocks a frame), decodes them with [`crate::io`]'s byte decoders and builds each
//! layer's reference views. A layer whose files are missing or bad does not fail the scene: it
//! is kept as an error, and its entity gets a [`LayerError`] while the others render.
//!
//! A 3-D model layer's glTF file is read through the asset source too (a `.gltf`'s external
//! buffers and images next to it on disk). A video layer's clip decodes its frames on demand
//! from its folder, so it is opened from the filesystem under the plugin's asset root (still on
//! the asset task pool); its entity takes its frames from the clip ([`VideoFrames`](super::VideoFrames)) and gets a
//! [`VideoPlayback`] that plays it as the scene says.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy::app::{App, Plugin};
use bevy::asset::AssetLoader;
use bevy::asset::io::Reader;
use bevy::asset::{
    Asset, AssetApp, AssetPath, AssetServer, Assets, Handle, LoadContext, LoadState,
};
use bevy::ecs::hierarchy::ChildOf;
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::log::error;
use bevy::reflect::TypePath;
use bevy::transform::components::Transform;

use crate::camera::{Camera, Intrinsics, Pose};
use crate::environment::{LayerSource, Placement, ViewSettings};
use crate::error::{IbrError, Result};
use crate::io::{ColorImage, MapEncoding, decode_color, decode_pfm, decode_scalar_map};
use crate::layer::correspondence::{CorrespondenceFormat, CorrespondenceLayer, CorrespondenceMap};
use crate::layer::cutout::CutOut;
use crate::layer::depth::{DepthKind, DepthLayer};
use crate::layer::model::Model;
use crate::layer::video::{Playback, VideoClip};
use crate::render::frame::LayerId;
use crate::scene::{LayerSourceDescription, SceneDescription};

use super::IbrSystems;
use super::components::{Background, IbrLayer, IbrView, LayerError};
use super::convert::{transform_from_camera_pose, transform_from_placement};
use super::playback::{VideoPlayback, VideoPlaybackPlugin};

/// Registers [`IbrSceneAsset`] and its loader, and spawns the layers of [`IbrScene`] entities.
pub struct IbrScenePlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
    /// Filesystem directory of the default asset source, for layer kinds this loader cannot
    /// read through the asset reader yet (they are built from files on the asset task pool).
    pub asset_root: Option<PathBuf>,
}

impl Plugin for IbrScenePlugin {
    fn build(&self, app: &mut App) {
        if !app.is_plugin_added::<VideoPlaybackPlugin>() {
            app.add_plugins(VideoPlaybackPlugin {
                schedule: self.schedule,
            });
        }
        app.init_asset::<IbrSceneAsset>()
            .register_asset_loader(IbrSceneLoader {
                asset_root: self.asset_root.clone(),
            })
            .add_systems(
                self.schedule,
                spawn_scenes
                    .in_set(IbrSystems::SyncLayers)
                    .before(super::layers::sync_layers),
            );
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
        match self.layers.first()?.source.as_ref().ok()? {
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

    /// The virtual camera at `frame` of the scene's camera path (world to camera, vision axes).
    pub fn path_pose(&self, frame: u32) -> Pose {
        self.description.camera_path.pose_at(frame)
    }

    /// A view as the scene describes it: its output size (or `size`), the camera path's
    /// intrinsics, the output settings, and the `Transform` of the path's frame `frame`.
    pub fn view(&self, size: Option<(u32, u32)>, frame: u32) -> Option<(IbrView, Transform)> {
        let (bg_size, bg_k) = self.background_view()?;
        let path = &self.description.camera_path;
        let size = path.output_size(bg_size, size);
        let k = path.intrinsics_for(size, &bg_k, bg_size);
        let output = self.description.output_settings();
        let mut view = IbrView::new(k, size.0, size.1).with_settings(ViewSettings {
            render: output.render,
            ..ViewSettings::default()
        });
        view.background = output.background;
        Some((view, transform_from_camera_pose(&self.path_pose(frame))))
    }

    /// The camera of [`IbrSceneAsset::view`], for a headless render of the same view.
    pub fn camera(&self, size: Option<(u32, u32)>, frame: u32) -> Option<Camera> {
        let (view, transform) = self.view(size, frame)?;
        view.camera(&transform).ok()
    }
}

/// Loads `.ibr.ron` scene files (any RON scene when loaded as `Handle<IbrSceneAsset>`).
#[derive(TypePath)]
pub struct IbrSceneLoader {
    asset_root: Option<PathBuf>,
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
        let mut bytes = Vec::new();
        reader
            .read_to_end(&mut bytes)
            .await
            .map_err(|e| IbrError::io(&shown, e))?;
        let text = std::str::from_utf8(&bytes)
            .map_err(|e| IbrError::bad_file(&shown, format!("not UTF-8 text: {e}")))?;
        let base = scene_path
            .path()
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let description = SceneDescription::parse(text, &shown, base)?;
        let mut layers = Vec::with_capacity(description.layers.len());
        for i in 0..description.layers.len() {
            let layer = &description.layers[i];
            let placement = layer.placement().unwrap_or_default();
            let mut video = None;
            let built = match &layer.source {
                LayerSourceDescription::Video(v) => {
                    load_video(&description, i, self.asset_root.as_deref()).map(|clip| {
                        let source = LayerSource::video(&clip, v.frame);
                        video = Some((clip.clone(), v.playback(&clip)));
                        source
                    })
                }
                _ => Ok(build_layer(
                    &description,
                    i,
                    &scene_path,
                    self.asset_root.as_deref(),
                    ctx,
                )
                .await),
            };
            let source = built.and_then(|r| r).map_err(|e| {
                let e = IbrError::Scene {
                    path: shown.clone(),
                    reason: format!("layer {i} ({:?}): {e}", layer.name),
                };
                error!("bevy_layered_ibr: {e}");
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

/// The scene as read from the filesystem under `asset_root`, for the layer kinds that are
/// built from files.
fn on_disk(scene: &SceneDescription, asset_root: Option<&Path>) -> SceneDescription {
    let mut on_disk = scene.clone();
    let root = asset_root.map(Path::to_path_buf).unwrap_or_default();
    on_disk.base_dir = root.join(&scene.base_dir);
    on_disk
}

/// The clip of a video layer. A clip decodes its frames on demand from its folder, so it is
/// read from the filesystem (on the asset task pool, like the whole loader).
fn load_video(
    scene: &SceneDescription,
    index: usize,
    asset_root: Option<&Path>,
) -> Result<Arc<VideoClip>> {
    on_disk(scene, asset_root).load_video(index).map(Arc::new)
}

/// Reads a file the scene names, through the asset source of the scene.
async fn read(
    ctx: &mut LoadContext<'_>,
    scene: &AssetPath<'static>,
    file: &Path,
) -> Result<(Vec<u8>, PathBuf)> {
    let path = if file.is_absolute() {
        AssetPath::from_path_buf(file.to_path_buf())
    } else {
        scene.resolve_embed(&AssetPath::from_path(file))
    };
    let shown = PathBuf::from(path.to_string());
    let bytes = ctx
        .read_asset_bytes(path)
        .await
        .map_err(|e| IbrError::bad_file(&shown, format!("cannot read: {e}")))?;
    Ok((bytes, shown))
}

async fn read_color(
    ctx: &mut LoadContext<'_>,
    scene: &AssetPath<'static>,
    file: &Path,
) -> Result<(ColorImage, PathBuf)> {
    let (bytes, shown) = read(ctx, scene, file).await?;
    Ok((decode_color(&bytes, &shown)?, shown))
}

fn size_check(what: &Path, of: &Path, got: (u32, u32), want: (u32, u32)) -> Result<()> {
    if got == want {
        return Ok(());
    }
    Err(IbrError::SizeMismatch {
        what: format!("{} (for {})", what.display(), of.display()),
        got_w: got.0,
        got_h: got.1,
        want_w: want.0,
        want_h: want.1,
    })
}

/// Builds layer `index`: what [`SceneDescription::build_layer`] does, with the files read
/// through the asset source.
async fn build_layer(
    scene: &SceneDescription,
    index: usize,
    scene_path: &AssetPath<'static>,
    asset_root: Option<&Path>,
    ctx: &mut LoadContext<'_>,
) -> Result<LayerSource> {
    let id = index as LayerId;
    let layer = &scene.layers[index];
    let views = match &layer.source {
        LayerSourceDescription::DepthImage {
            color,
            depth,
            intrinsics,
            second_view,
            mesh,
        } => {
            let (color, color_path) = read_color(ctx, scene_path, color).await?;
            let (bytes, depth_path) = read(ctx, scene_path, &depth.path).await?;
            let encoding = MapEncoding {
                scale: depth.scale,
                invalid: depth.invalid,
            };
            let map = decode_scalar_map(&bytes, &depth_path, &encoding)?;
            size_check(
                &depth_path,
                &color_path,
                (map.width, map.height),
                (color.width, color.height),
            )?;
            let d = match depth.kind {
                DepthKind::Depth => {
                    DepthLayer::new(color, map, Camera::new(*intrinsics, Pose::IDENTITY))?
                }
                DepthKind::Disparity { baseline, doffs } => {
                    DepthLayer::from_disparity(color, &map, *intrinsics, baseline, doffs)?
                }
            };
            let mut views = vec![d.reference_view(id)?];
            if let Some(sv) = second_view {
                let (color2, _) = read_color(ctx, scene_path, &sv.color).await?;
                let camera2 = match &sv.camera {
                    Some(c) => c.camera(*intrinsics)?,
                    None => d
                        .rectified_second_camera()
                        .ok_or_else(|| IbrError::Invalid("second_view needs a camera".into()))?,
                };
                views.push(d.second_view(&color2, &camera2, id, mesh)?);
            }
            views
        }
        LayerSourceDescription::ImagePair {
            image1,
            image2,
            correspondence,
            intrinsics1,
            camera2,
            settings,
        } => {
            let (img1, p1) = read_color(ctx, scene_path, image1).await?;
            let (img2, _) = read_color(ctx, scene_path, image2).await?;
            let (bytes, pc) = read(ctx, scene_path, &correspondence.path).await?;
            let map = match correspondence.format {
                CorrespondenceFormat::Disparity => {
                    let encoding = MapEncoding {
                        scale: correspondence.scale,
                        invalid: correspondence.invalid,
                    };
                    CorrespondenceMap::from_disparity(&decode_scalar_map(&bytes, &pc, &encoding)?)
                }
                CorrespondenceFormat::Flow => {
                    CorrespondenceMap::from_flow(&decode_pfm(&bytes, &pc)?, &pc)?
                }
            };
            size_check(&pc, &p1, (map.width, map.height), (img1.width, img1.height))?;
            let pair = CorrespondenceLayer::new(
                img1,
                img2,
                &map,
                Camera::new(*intrinsics1, Pose::IDENTITY),
                camera2.camera(*intrinsics1)?,
                settings,
            )?;
            pair.reference_views(id)?.into()
        }
        LayerSourceDescription::CutOut(c) => {
            let focal = c
                .focal
                .or(scene.background_focal())
                .ok_or_else(|| IbrError::Invalid("the cut-out needs a focal length".into()))?;
            let (mut image, image_path) = read_color(ctx, scene_path, &c.image).await?;
            let mut shown = image_path;
            if let Some(mask) = &c.mask {
                let (mask, mask_path) = read_color(ctx, scene_path, mask).await?;
                size_check(
                    &mask_path,
                    &shown,
                    (mask.width, mask.height),
                    (image.width, image.height),
                )?;
                // The mask's alpha if it has one, else its grey level (as the scene builder).
                let has_alpha = mask.pixels.iter().any(|p| p[3] != 255);
                for (px, m) in image.pixels.iter_mut().zip(&mask.pixels) {
                    px[3] = if has_alpha {
                        m[3]
                    } else {
                        ((54 * m[0] as u32 + 183 * m[1] as u32 + 19 * m[2] as u32) >> 8) as u8
                    };
                }
                shown = mask_path;
            }
            let mut cutout = CutOut {
                width: image.width,
                height: image.height,
                pixels: image.pixels,
                profile: c.profile,
                depth: c.depth,
                depth_scale: c.depth_scale,
                focal,
                alpha_threshold: c.alpha_threshold,
            };
            cutout
                .validate()
                .map_err(|e| IbrError::bad_file(&shown, e.to_string()))?;
            let threshold = cutout.alpha_threshold;
            cutout
                .pixels
                .iter_mut()
                .filter(|p| p[3] < threshold)
                .for_each(|p| *p = [0; 4]);
            return Ok(LayerSource::CutOut(Arc::new(cutout)));
        }
        LayerSourceDescription::Model(m) => {
            if index == 0 {
                return Err(IbrError::Invalid(
                    "the background must be made of reference views, not a 3-D model".into(),
                ));
            }
            let (bytes, shown) = read(ctx, scene_path, &m.path).await?;
            // A `.gltf`'s external buffers and images are read next to it on disk (a `.glb` or
            // a `.gltf` with `data:` URIs needs nothing more).
            let model_path = on_disk(scene, asset_root).resolve(&m.path);
            let base = model_path
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default();
            return Ok(LayerSource::Model(Arc::new(Model::from_slice(
                &bytes, &base, &shown,
            )?)));
        }
        // Video clips are read from disk by the caller (`load_video`).
        LayerSourceDescription::Video(_) => {
            let clip = load_video(scene, index, asset_root)?;
            let frame = match &layer.source {
                LayerSourceDescription::Video(v) => v.frame,
                _ => 0,
            };
            return LayerSource::video(&clip, frame);
        }
    };
    Ok(LayerSource::views(views))
}

/// Spawns a loaded scene's layers as children of this entity: one [`IbrLayer`] per scene layer,
/// its `Transform` from the scene's pose, the first one the [`Background`]. Layer poses are read
/// as local transforms: this entity's own `Transform` does not move them. Despawning it removes
/// the layers; editing or reloading the asset redraws them.
#[derive(Component, Clone, Debug, Default)]
#[require(Transform)]
pub struct IbrScene(pub Handle<IbrSceneAsset>);

/// Inserted on an [`IbrScene`] entity once its layers are spawned (or its asset failed).
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct IbrSceneSpawned;

fn spawn_scenes(
    mut commands: Commands,
    scenes: Query<(Entity, &IbrScene), Without<IbrSceneSpawned>>,
    assets: Res<Assets<IbrSceneAsset>>,
    server: Option<Res<AssetServer>>,
) {
    for (entity, scene) in &scenes {
        if let Some(asset) = assets.get(&scene.0) {
            for (i, layer) in asset.layers.iter().enumerate() {
                let mut e = commands.spawn((
                    IbrLayer::from_scene(layer.name.clone(), scene.0.clone(), i),
                    transform_from_placement(&layer.placement),
                    ChildOf(entity),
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
            }
            commands.entity(entity).insert(IbrSceneSpawned);
        } else if let Some(LoadState::Failed(e)) =
            server.as_ref().map(|s| s.load_state(scene.0.id()))
        {
            let e = IbrError::Invalid(format!("the scene asset failed to load: {e}"));
            error!("bevy_layered_ibr: scene {entity}: {e}");
            commands
                .entity(entity)
                .insert((IbrSceneSpawned, LayerError(Arc::new(e))));
        }
    }
}
