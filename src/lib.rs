//! # bevy_layered_ibr
//!
//! Multi-layered image-based rendering (S. B. Kang and H. Q. Dinh, "Multi-layered Image-Based
//! Rendering") for Bevy and for plain Rust.
//!
//! A scene is made of independent *layers*: a photo pair of a static scene with dense
//! correspondence, a cut-out image with a depth profile, a frame-indexable matted video, or a 3-D
//! model. The first layer is the *background*; its reference viewpoints (two for an image pair, or
//! any number of views with depth) are where every layer is drawn into a *cached composite*. Novel views come from that composite by pixel transfer with
//! the trilinear tensor; the holes left behind are classified as *intralayer* (filled by Elliptical
//! Weighted Average interpolation) or *interlayer* (filled from the original layers).
//!
//! The numerical core ([`camera`], [`geometry`], [`layer`], [`transfer`], [`holes`], [`fill`], [`composite`], [`references`], [`view`]) knows nothing of Bevy's
//! ECS and can be used on its own; [`vision`] glob-imports it. A Bevy app imports [`prelude`]
//! beside Bevy's own. The `plugin` feature (on by default) is the Bevy plugin and the prelude;
//! without it the crate is the core alone, on Bevy's task pools (`bevy_tasks`) only.
//!
//! ```
//! use bevy_layered_ibr::vision::*;
//! use glam::{DVec2, DVec3};
//!
//! // A fronto-parallel plane at depth 4 seen by a 64x48 camera...
//! let k = Intrinsics::new(60.0, DVec2::new(32.0, 24.0));
//! let reference = Camera::new(k, Pose::IDENTITY);
//! let mut pixels = Frame::new(64, 48).unwrap();
//! for i in 0..pixels.len() {
//!     pixels.color[i] = [(i % 64 * 4) as u8, (i / 64 * 5) as u8, 128, 255];
//!     pixels.depth[i] = 4.0;
//!     pixels.layer[i] = 0;
//! }
//! let view = ReferenceView::new(reference, pixels).unwrap();
//! // ...and the camera moved 10 cm to the right: the plane shifts left by f * t / Z = 1.5 px.
//! let moved = Camera::new(k, Pose::new(glam::DMat3::IDENTITY, DVec3::new(-0.1, 0.0, 0.0)));
//! let map = TransferMap::new(&view.camera, &moved).unwrap();
//! let (x, _depth) = map.apply(DVec2::new(10.5, 10.5), 1.0 / 4.0).unwrap();
//! assert!((x.x - 9.0).abs() < 1e-9);
//! ```
#![warn(missing_docs)]
// Pixel loops index several parallel buffers by one index; iterator chains would hide that.
#![allow(clippy::needless_range_loop)]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

// Listed in pipeline order: a module imports only from modules above it.
pub mod camera;
pub mod composite;
pub mod cpu;
pub(crate) mod drawing;
pub mod error;
pub mod exact;
pub mod fill;
pub mod frame;
pub mod geometry;
pub mod holes;
pub mod io;
pub mod layer;
pub mod limits;
pub mod metrics;
pub mod parallel;
pub mod placement;
#[cfg(feature = "plugin")]
pub mod plugin;
pub mod raster;
pub mod references;
pub mod registration;
pub mod scene;
pub(crate) mod single_view;
pub mod transfer;
pub mod view;

/// What a Bevy app needs, made to be glob-imported beside `use bevy::prelude::*;`: the plugin,
/// its components, resources, messages and sets, and the core types they carry (intrinsics, a
/// pose, a placement, a layer source, the render settings, the error).
///
/// It exports no `Camera` and no `Result`, which Bevy's prelude has too; the vision core's are
/// [`camera::Camera`] and [`error::Result`], and [`vision`] glob-imports the whole core for
/// programs without the ECS.
///
/// ```
/// use bevy::prelude::*;
/// use bevy_layered_ibr::prelude::*;
///
/// let mut app = App::new();
/// app.add_plugins((MinimalPlugins, AssetPlugin::default(), bevy::image::ImagePlugin::default()))
///     .add_plugins(LayeredIbrPlugin::default());
/// // Bevy's `Camera` and `Result` stay Bevy's.
/// let _: Option<&Camera> = None;
/// let _: Result<()> = Ok(());
/// // The core's are one path away.
/// let _: bevy_layered_ibr::error::Result<()> = Err(IbrError::SecondBackground);
/// ```
#[cfg(feature = "plugin")]
pub mod prelude {
    pub use crate::camera::{Intrinsics, Pose};
    pub use crate::composite::LayerSource;
    pub use crate::error::IbrError;
    pub use crate::holes::HoleKind;
    pub use crate::placement::Placement;
    pub use crate::plugin::{
        Background, DefaultEnvironment, EnvironmentLayers, EnvironmentViews, IbrEnvironment,
        IbrLayer, IbrLayerId, IbrRegistration, IbrScene, IbrSceneAsset, IbrSceneSpawned, IbrSource,
        IbrStats, IbrStatsPlugin, IbrSystems, IbrView, IbrViewImage, IbrViewOutput, ImageCutOut,
        LayerError, LayerOf, LayeredIbrPlugin, ReferenceIndex, RegistrationFinished, SceneSpawned,
        SourceProvider, ViewFailed, ViewOf, ViewOverlay, ibr_task_pool_options, new_view_image,
    };
    pub use crate::scene::{PhotographsDescription, SceneDescription};
    pub use crate::view::{InterlayerFill, RenderMethod, RenderSettings, ViewSettings};
}

/// The vision core in one glob import, for programs without Bevy's ECS:
/// `use bevy_layered_ibr::vision::*;` gives the camera model, the frame buffers, the
/// environment and its renderers, the transfer map and the crate's [`Result`](error::Result).
/// Every item also lives under its own module ([`camera`], [`frame`], [`composite`], ...).
pub mod vision {
    pub use crate::camera::{Camera, Intrinsics, Pose};
    pub use crate::composite::{Environment, LayerSource};
    pub use crate::error::{IbrError, Result};
    pub use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
    pub use crate::holes::HoleKind;
    pub use crate::placement::Placement;
    pub use crate::scene::{PhotographsDescription, RegistrationReport, SceneDescription};
    pub use crate::transfer::{TransferMap, TransferOrder};
    pub use crate::view::{EnvironmentRenderer, InterlayerFill, RenderMethod, ViewSettings};
    pub use crate::view::{MapSource, RenderSettings};
}

// The README's Rust example is compiled as a doc test so it cannot drift from the API.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
