//! The components a user puts on layer and view entities, and the ones the plugin adds.

use std::fmt;
use std::sync::Arc;

use bevy::asset::{AssetId, Assets, Handle, RenderAssetUsages};
use bevy::ecs::component::Component;
use bevy::ecs::lifecycle::HookContext;
use bevy::ecs::reflect::ReflectComponent;
use bevy::ecs::world::DeferredWorld;
use bevy::image::Image;
use bevy::reflect::Reflect;
use bevy::reflect::std_traits::ReflectDefault;
use bevy::transform::components::Transform;
use wgpu_types::{Extent3d, TextureDimension, TextureFormat};

use crate::camera::{Camera, Intrinsics};
use crate::composite::LayerSource;
use crate::error::{IbrError, Result};
use crate::frame::LayerId;
use crate::layer::cutout::{CutOut, DepthProfile, MatteMode};
use crate::scene::PhotographsDescription;
use crate::view::RenderedView;
use crate::view::{EnvironmentRenderer, ViewSettings, ViewStats};

use super::convert::camera_pose_from_transform;
use super::environment::LayerSync;
use super::scene_asset::IbrSceneAsset;

/// Sources that hold several items (the frames of a video, the poses of a model) and hand out
/// the one a [`ReferenceIndex`] selects, possibly decoding it on demand.
pub trait SourceProvider: Send + Sync + fmt::Debug + 'static {
    /// How many items there are; indices `0..count()` are valid.
    fn count(&self) -> usize;
    /// Item `index` as a layer source.
    fn source(&self, index: usize) -> Result<LayerSource>;
}

/// Where a layer's pixels come from. Reflected as an opaque value (it holds shared sources and
/// user providers).
#[derive(Clone, Debug, Reflect)]
#[reflect(opaque, Clone, Debug)]
pub enum IbrSource {
    /// One source (an image pair, a depth image, a cut-out); only reference index 0 exists.
    Single(LayerSource),
    /// Several sources, one per reference index (for example the frames of a video).
    Indexed(Arc<[LayerSource]>),
    /// Sources produced on demand by user code.
    Provider(Arc<dyn SourceProvider>),
    /// Layer `layer` of a scene asset; the layer waits (without an error) while the asset loads.
    Scene {
        /// The scene.
        scene: Handle<IbrSceneAsset>,
        /// Index of the layer in the scene (0 is its background).
        layer: usize,
    },
    /// A cut-out made of a Bevy image asset (its alpha is the mask); the layer waits while the
    /// image loads. The image is read once, when it arrives or when this component changes.
    Image(ImageCutOut),
    /// An image pair layer made of two photographs by the registration pipeline, run on Bevy's
    /// `AsyncComputeTaskPool` (or read from its cache beside `image1`); the entity gets an
    /// [`IbrRegistration`](super::IbrRegistration) with its progress, the layer waits (without
    /// an error) until it is done, and a
    /// [`RegistrationFinished`](super::RegistrationFinished) message says how it ended. Its
    /// paths are filesystem paths (relative ones to the working directory). Changing the
    /// description registers again. The layer takes its environment id when it joins, so it
    /// may get another id than [`SceneDescription::build_environment`](crate::scene::SceneDescription::build_environment)
    /// gives it (the picture is the same).
    Photographs(Box<PhotographsDescription>),
}

/// A cut-out layer from an image asset: see [`CutOut`] for the meaning of the numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageCutOut {
    /// The image (RGBA8, straight alpha).
    pub image: Handle<Image>,
    /// Base depth along the cut-out camera's axis.
    pub depth: f64,
    /// Focal length of the cut-out's camera in pixels (`None`: the background's).
    pub focal: Option<f64>,
    /// How the depth varies over the mask.
    pub profile: DepthProfile,
    /// Relief of the profile.
    pub depth_scale: f64,
    /// Alpha from which a pixel belongs to the cut-out.
    pub alpha_threshold: u8,
    /// Hard threshold or soft coverage.
    pub matte: MatteMode,
}

impl ImageCutOut {
    /// A flat cut-out of `image` at `depth`, seen with the background's focal length.
    pub fn new(image: Handle<Image>, depth: f64) -> Self {
        ImageCutOut {
            image,
            depth,
            focal: None,
            profile: DepthProfile::Flat,
            depth_scale: 0.0,
            alpha_threshold: 128,
            matte: MatteMode::Soft,
        }
    }

    /// The cut-out of `image` (the loaded asset) with these settings; `background_focal` stands
    /// in for a missing [`ImageCutOut::focal`].
    pub fn cutout(&self, image: &Image, background_focal: Option<f64>) -> Result<CutOut> {
        let focal = self.focal.or(background_focal).ok_or_else(|| {
            IbrError::Invalid("the image cut-out needs a focal length (no background yet)".into())
        })?;
        let format = image.texture_descriptor.format;
        if !matches!(
            format,
            TextureFormat::Rgba8UnormSrgb | TextureFormat::Rgba8Unorm
        ) {
            return Err(IbrError::Invalid(format!(
                "the image cut-out needs an RGBA8 image, this one is {format:?}"
            )));
        }
        let (w, h) = (image.width(), image.height());
        let data = image
            .data
            .as_deref()
            .ok_or_else(|| IbrError::Invalid("the image has no CPU data".into()))?;
        if data.len() != w as usize * h as usize * 4 {
            return Err(IbrError::Invalid(format!(
                "the image has {} bytes, {w}x{h} RGBA8 needs {}",
                data.len(),
                w as usize * h as usize * 4
            )));
        }
        let threshold = self.alpha_threshold;
        // Under a soft matte every pixel with some coverage shows.
        let shown = match self.matte {
            MatteMode::Hard => threshold,
            MatteMode::Soft => 1,
        };
        let pixels = data
            .chunks_exact(4)
            // Colour outside the mask is never shown.
            .map(|p| {
                if p[3] < shown {
                    [0; 4]
                } else {
                    [p[0], p[1], p[2], p[3]]
                }
            })
            .collect();
        let cutout = CutOut {
            width: w,
            height: h,
            pixels,
            profile: self.profile,
            depth: self.depth,
            depth_scale: self.depth_scale,
            focal,
            alpha_threshold: threshold,
            matte: self.matte,
        };
        cutout.validate()?;
        Ok(cutout)
    }
}

impl From<LayerSource> for IbrSource {
    fn from(source: LayerSource) -> Self {
        IbrSource::Single(source)
    }
}

/// A layer of an environment: a source, placed by the entity's [`Transform`] and selected by its
/// [`ReferenceIndex`]. Its environment is the one its [`LayerOf`](super::LayerOf) names (the
/// default environment without one); its name in messages is the entity's `Name` when it has
/// one.
///
/// The `Transform` is the layer's pose relative to the background, in Bevy's axes (y up, -Z
/// forward) of the background's first reference camera: the identity leaves the layer where its
/// own cameras say it is; translation, rotation and a *uniform* scale move it. It is read as a
/// local transform (a parent's transform does not apply), and the background's own `Transform` is
/// ignored: the background defines the frame.
///
/// Changing the component (its source), the `Transform` or the `ReferenceIndex` redraws
/// this layer, and only it, into its environment's cached composite.
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Clone, Debug)]
#[require(Transform, ReferenceIndex, LayerSync)]
pub struct IbrLayer {
    /// Where its pixels come from.
    pub source: IbrSource,
}

impl IbrLayer {
    /// A layer with one source.
    pub fn new(source: impl Into<IbrSource>) -> Self {
        IbrLayer {
            source: source.into(),
        }
    }

    /// A layer whose [`ReferenceIndex`] selects one of `sources`.
    pub fn indexed(sources: Vec<LayerSource>) -> Self {
        IbrLayer::new(IbrSource::Indexed(sources.into()))
    }

    /// A layer whose sources come from `provider`.
    pub fn provided(provider: Arc<dyn SourceProvider>) -> Self {
        IbrLayer::new(IbrSource::Provider(provider))
    }

    /// A cut-out layer made of an image asset.
    pub fn from_image(cutout: ImageCutOut) -> Self {
        IbrLayer::new(IbrSource::Image(cutout))
    }

    /// A layer made of two photographs, registered in the background (see
    /// [`IbrSource::Photographs`]).
    pub fn from_photographs(photographs: PhotographsDescription) -> Self {
        IbrLayer::new(IbrSource::Photographs(Box::new(photographs)))
    }

    /// Layer `layer` of a scene asset.
    pub fn from_scene(scene: Handle<IbrSceneAsset>, layer: usize) -> Self {
        IbrLayer::new(IbrSource::Scene { scene, layer })
    }
}

/// Which item of the layer's source is shown: the frame of a video, the pose of a model, the
/// image of a sequence. 0 for single sources.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Reflect)]
#[reflect(Component, Clone, Debug, Default, PartialEq, Hash)]
pub struct ReferenceIndex(pub usize);

/// Marks the background layer: its reference views are the environment's reference viewpoints.
/// Exactly one [`IbrLayer`] entity carries it; the others are drawn into its views.
#[derive(Component, Clone, Copy, Debug, Default, Reflect)]
#[reflect(Component, Clone, Debug, Default)]
pub struct Background;

/// Why a layer is not rendered: its source failed to load or draw, its `Transform` is not a
/// similarity, its reference index is out of range, or a second [`Background`] was found.
/// The plugin inserts it (and logs the error) and removes it once the layer draws again.
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(opaque, Component, Clone, Debug)]
pub struct LayerError(pub Arc<IbrError>);

impl fmt::Display for LayerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

/// The id the environment gave a layer (what a [`Frame`](crate::frame::Frame)'s
/// `layer` buffer holds for its pixels). Inserted by the plugin while the layer is part of the
/// environment.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Hash, Reflect)]
#[reflect(Component, Clone, Debug, PartialEq, Hash)]
pub struct IbrLayerId(pub LayerId);

/// What a view writes into its image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Reflect)]
#[reflect(Clone, Debug, Default, PartialEq)]
pub enum ViewOverlay {
    /// The rendered colour; uncovered pixels take [`IbrView::background`].
    #[default]
    Off,
    /// The holes the transfer left, in their kind's colour
    /// ([`HoleKind::color`](crate::holes::HoleKind::color)), over a dimmed grey of the
    /// covered pixels.
    Holes,
}

/// A virtual camera onto an environment (the one its [`ViewOf`](super::ViewOf) names, the
/// default environment without one), rendered every frame into its [`IbrViewImage`].
///
/// Its pose is the entity's [`Transform`], in the same frame as the layers': relative to the
/// background's first reference camera, in Bevy's axes. The identity `Transform` therefore
/// looks exactly like the background's first reference view; the transform's scale is ignored.
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Clone, Debug, PartialEq)]
#[require(Transform, IbrViewImage, IbrViewOutput)]
#[component(on_add = create_view_image)]
pub struct IbrView {
    /// Calibration for an image of `width x height`.
    pub intrinsics: Intrinsics,
    /// Output width in pixels.
    pub width: u32,
    /// Output height in pixels.
    pub height: u32,
    /// Method, transfer order and hole filling.
    pub settings: ViewSettings,
    /// Colour of pixels nothing covers (straight RGBA8, sRGB).
    pub background: [u8; 4],
    /// Colour or hole picture.
    pub overlay: ViewOverlay,
    /// When false the view is not rendered and its image keeps its last contents.
    pub active: bool,
}

impl IbrView {
    /// A view of `width x height` with calibration `intrinsics` and default settings.
    pub fn new(intrinsics: Intrinsics, width: u32, height: u32) -> Self {
        IbrView {
            intrinsics,
            width,
            height,
            settings: ViewSettings::default(),
            background: [0, 0, 0, 255],
            overlay: ViewOverlay::Off,
            active: true,
        }
    }

    /// The same view with other settings.
    pub fn with_settings(mut self, settings: ViewSettings) -> Self {
        self.settings = settings;
        self
    }

    /// The vision camera this view renders from when its entity has `transform`.
    pub fn camera(&self, transform: &Transform) -> Result<Camera> {
        let camera = Camera::new(self.intrinsics, camera_pose_from_transform(transform)?);
        camera.validate()?;
        Ok(camera)
    }
}

/// The texture format of view images: the colour is straight sRGB RGBA8.
pub const VIEW_IMAGE_FORMAT: TextureFormat = TextureFormat::Rgba8UnormSrgb;

/// A blank view image of `width x height` filled with `color`, usable by the renderer
/// (`MAIN_WORLD | RENDER_WORLD`, so its bytes stay in the main world and are written in place).
pub fn new_view_image(width: u32, height: u32, color: [u8; 4]) -> Image {
    Image::new_fill(
        Extent3d {
            width: width.max(1),
            height: height.max(1),
            depth_or_array_layers: 1,
        },
        TextureDimension::D2,
        &color,
        VIEW_IMAGE_FORMAT,
        RenderAssetUsages::MAIN_WORLD | RenderAssetUsages::RENDER_WORLD,
    )
}

/// When a view is spawned without an image of its own (its [`IbrViewImage`] left at Bevy's
/// placeholder handle), gives it one at once, of the view's size in its background colour. A
/// hook runs before any observer, so an `On<Add, IbrView>` observer (or the code after
/// `World::spawn`) already finds the handle. Without `Assets<Image>` (no `ImagePlugin`) the
/// first render creates it instead.
fn create_view_image(mut world: DeferredWorld, context: HookContext) {
    let entity = context.entity;
    let Some(view) = world.get::<IbrView>(entity) else {
        return;
    };
    let image = new_view_image(view.width, view.height, view.background);
    let placeholder = world
        .get::<IbrViewImage>(entity)
        .is_some_and(|i| i.0.id() == AssetId::default());
    if !placeholder {
        return;
    }
    let Some(mut images) = world.get_resource_mut::<Assets<Image>>() else {
        return;
    };
    let handle = images.add(image);
    if let Some(mut slot) = world.get_mut::<IbrViewImage>(entity) {
        slot.0 = handle;
    }
}

/// The image a view writes every frame (RGBA8 sRGB, the view's size). Left at its default (Bevy's
/// placeholder handle, which is never written), the plugin gives the view an image of its own
/// when the view is spawned; a handle given by the user is written into (and resized to the view
/// when its size or format differs). Each view needs its own image.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Clone, Debug, Default, PartialEq)]
pub struct IbrViewImage(pub Handle<Image>);

/// What a view's last render did, and its renderer (its buffers are reused from frame to frame).
/// Reflection shows the counts and times; the renderer and the error are not reflected.
#[derive(Component, Debug, Default, Reflect)]
#[reflect(Component, Debug, Default)]
pub struct IbrViewOutput {
    #[reflect(ignore)]
    pub(crate) renderer: EnvironmentRenderer,
    pub(crate) rendered: bool,
    /// The last render reused the frame before it (nothing it depends on changed).
    pub(crate) reused: bool,
    /// Where this frame's render is in [`IbrStats::views`](super::IbrStats::views), until the
    /// upload stage writes it.
    pub(crate) stats_slot: Option<usize>,
    /// Pixel counts of the last render (holes by kind, filled pixels).
    pub stats: ViewStats,
    /// Transfer and fill time of the last render.
    pub render_time: std::time::Duration,
    /// Time spent writing the last render into the image.
    pub upload_time: std::time::Duration,
    /// Why the last render failed (the image then shows the background colour).
    #[reflect(ignore)]
    pub error: Option<Arc<IbrError>>,
}

impl IbrViewOutput {
    /// The last successful render (frame, holes before filling, counts); `None` before the first
    /// one and after a failure.
    pub fn rendered(&self) -> Option<&RenderedView> {
        self.rendered.then(|| self.renderer.output())
    }
}
