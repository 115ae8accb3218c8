//! The Bevy plugin: layers as entities, a change-driven cached composite, and views rendered
//! every frame into dynamic images.
//!
//! ```text
//! layer entities                       environment entity: IbrEnvironment
//!   IbrLayer + Transform + Name ─sync─▶   Environment: one slot per layer, placement, source
//!   + ReferenceIndex (+ Background)        │ only changed layers are redrawn
//!   + LayerOf(environment)                 ▼ RebuildComposite (only when something changed)
//!                                        cached composite
//! view entities                            │ every frame, every view
//!   IbrView + Transform         ◀─render─  transfer, classify, fill (rows over ComputeTaskPool)
//!   + ViewOf(environment)                  │ RenderViews
//!   IbrViewImage (Handle<Image>) ◀─write─  bytes copied into the existing image (Upload)
//! ```
//!
//! An app may have several environments, each an entity (see [`environment`]); a layer or view
//! that names none joins the default one, so a one-scene app names nothing. With several
//! environments, name one for every layer and view: an unattached one joins the app's only
//! environment while there is one, and a separate default environment once there are two
//! (see [`environment`] for the rule).
//!
//! Everything runs in [`PostUpdate`] by default (see [`LayeredIbrPlugin::schedule`]) in the
//! chained sets of [`IbrSystems`] (scenes spawn, registrations advance, videos play, layers
//! synchronise, composites are rebuilt, views render, images are written), so game systems in `Update` that move layers or views are seen in
//! the same frame. Errors stay in the ECS: a layer that fails gets a [`LayerError`] component and a
//! log line, a view that fails keeps its error in [`IbrViewOutput::error`] (and gets a
//! [`ViewFailed`] event when the error is new) and shows its background colour; the other layers
//! and views keep rendering.
//!
//! A layer made of two photographs ([`IbrSource::Photographs`], or a scene's `Photographs`
//! layer) is registered on Bevy's `AsyncComputeTaskPool` while everything else renders: its
//! entity shows the stage and share done in an [`IbrRegistration`], a [`RegistrationFinished`]
//! message reports the result (or the error, also the layer's [`LayerError`]), and the layer
//! joins the composite when it is done; [`IbrStats::registrations`] counts them and the cache hits.
//!
//! Scene files are read by Bevy's asset source before the scene loader runs; with Bevy's own
//! file reader a scene path that is a FIFO blocks its load forever. Registered as the default
//! source before `AssetPlugin`, [`regular_file_source`] opens only regular files, within the
//! byte cap and inside the asset folder, so such a scene fails with an error naming it (see
//! the `asset_source` module's [`RegularFileReader`]).
//!
//! # Threads
//! The transfer, the hole classification and the fill run in parallel on Bevy's
//! `ComputeTaskPool`, from the system that renders the views, which itself runs on that pool:
//! they get as many threads as the pool has. Bevy's default `TaskPoolPlugin` gives the compute
//! pool what is left after the IO and async-compute pools, which on a 2-core machine is one
//! thread, so the views render on one core. [`ibr_task_pool_options`] gives the compute pool a
//! thread per core (`benches/app.rs` measures a whole app frame both ways:
//! `IBR_BENCH_DEFAULT_POOLS=1` runs it with Bevy's default pools):
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_layered_ibr::plugin::*;
//!
//! App::new()
//!     .add_plugins(DefaultPlugins.set(TaskPoolPlugin {
//!         task_pool_options: ibr_task_pool_options(),
//!     }))
//!     .add_plugins(LayeredIbrPlugin::default())
//!     .run();
//! ```
//!
//! The plugin logs once, at build, when the compute pool has fewer threads than the machine has
//! cores.
//!
//! The plugin needs Bevy's `AssetPlugin` and `Assets<Image>` (`ImagePlugin`); it works headless
//! with `MinimalPlugins`:
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_layered_ibr::plugin::*;
//!
//! App::new()
//!     .add_plugins((MinimalPlugins, AssetPlugin::default(), bevy::image::ImagePlugin::default()))
//!     .add_plugins(LayeredIbrPlugin::default())
//!     .add_systems(Startup, |mut commands: Commands, server: Res<AssetServer>| {
//!         commands.spawn(IbrScene(server.load("motorcycle.ron")));
//!     })
//!     .run();
//! ```

mod asset_source;
mod components;
mod convert;
pub mod environment;
mod layers;
mod playback;
mod reflect;
mod registration;
mod scene_asset;
mod stats;
pub mod testing;
mod views;

use std::path::PathBuf;

use bevy::app::{App, Plugin, PostUpdate, TaskPoolOptions};
use bevy::ecs::schedule::{InternedScheduleLabel, IntoScheduleConfigs, ScheduleLabel, SystemSet};

pub use asset_source::{RegularFileReader, regular_file_source};
pub use components::{
    Background, IbrLayer, IbrLayerId, IbrSource, IbrView, IbrViewImage, IbrViewOutput, ImageCutOut,
    LayerError, ReferenceIndex, SourceProvider, VIEW_IMAGE_FORMAT, ViewOverlay, new_view_image,
};
pub use convert::{
    camera_pose_from_transform, placement_from_transform, transform_from_camera_pose,
    transform_from_placement,
};
pub use environment::{
    DefaultEnvironment, EnvironmentLayers, EnvironmentViews, IbrEnvironment, LayerOf, ViewOf,
};
pub use layers::IbrLayersPlugin;
pub use playback::{VideoFrames, VideoPlayback, VideoPlaybackPlugin};
pub use registration::{
    IbrRegistration, IbrRegistrationPlugin, RegistrationFinished, RegistrationLimits,
    RegistrationStatus,
};
pub use scene_asset::{
    IbrScene, IbrSceneAsset, IbrSceneLoader, IbrScenePlugin, IbrSceneSpawned, SceneLayer,
    SceneSpawned,
};
pub use stats::{
    FrameStats, IbrStats, IbrStatsPlugin, RebuildStats, RegistrationCounts, ViewFrameStats,
};
pub use views::{IbrViewsPlugin, ViewFailed};

/// The plugin's system sets, one a stage, in the order they run (chained) in
/// [`LayeredIbrPlugin::schedule`]. The sub-plugins order themselves through these sets only; a
/// game system that must see a stage's result runs `.after` its set.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum IbrSystems {
    /// The per-frame part of [`IbrStats`] is reset.
    BeginFrame,
    /// Loaded [`IbrScene`]s spawn their layer entities.
    SpawnScenes,
    /// Registrations of photographs layers are started and polled; a finished one's layer is
    /// synchronised in the same update.
    Registration,
    /// [`VideoPlayback`] advances the reference index of video layers, so a frame change is
    /// drawn in the same update.
    Playback,
    /// Layers and views that name no environment join the default one; added, changed and
    /// moved layer entities are handed to their environment. The sync runs only when a layer
    /// changed (or an asset a layer waits for did).
    SyncLayers,
    /// The changed layers are redrawn into their background's reference views and the
    /// composite merged again, per environment. Runs only when something changed.
    RebuildComposite,
    /// Every active view is rendered (transfer and hole filling) from its environment.
    RenderViews,
    /// Every view rendered this frame is written into its image (a view whose render reused its
    /// last frame is not written again). A system that post-processes the image's bytes runs
    /// after this set; one that must see the rendered frame before it is written runs between
    /// `RenderViews` and this set (through [`IbrViewOutput::rendered`]).
    Upload,
    /// The frame's times and hole counts are published to Bevy's diagnostics (see
    /// [`IbrStatsPlugin`]).
    Diagnostics,
}

/// Chains the [`IbrSystems`] in `schedule`. Every sub-plugin calls it, so the stages keep their
/// order when an app adds sub-plugins on their own; configuring the same chain again adds
/// nothing.
fn configure_sets(app: &mut App, schedule: InternedScheduleLabel) {
    app.configure_sets(
        schedule,
        (
            IbrSystems::BeginFrame,
            IbrSystems::SpawnScenes,
            IbrSystems::Registration,
            IbrSystems::Playback,
            IbrSystems::SyncLayers,
            IbrSystems::RebuildComposite,
            IbrSystems::RenderViews,
            IbrSystems::Upload,
            IbrSystems::Diagnostics,
        )
            .chain(),
    );
}

/// Multi-layered image-based rendering for Bevy. Adds [`IbrLayersPlugin`],
/// [`IbrRegistrationPlugin`], [`IbrViewsPlugin`], [`IbrStatsPlugin`] and [`IbrScenePlugin`] with
/// these settings.
#[derive(Clone, Debug)]
pub struct LayeredIbrPlugin {
    /// Where the systems run (default [`PostUpdate`]).
    pub schedule: InternedScheduleLabel,
    /// Register the scene asset and its loader (needs `AssetPlugin`).
    pub scene_loader: bool,
    /// Filesystem directory of the default asset source (what `AssetPlugin::file_path` points
    /// at), for what scene layers open from the filesystem: video clips, a glTF's external
    /// files, and the photographs of a photographs layer (whose registration cache is written
    /// beside them). Default: the `file_path` of the app's `AssetPlugin` when it was added
    /// before this plugin, else Bevy's default asset folder.
    pub asset_root: Option<PathBuf>,
    /// What the scene loader and the registration of photographs layers read: sizes, budgets
    /// and where files may come from ([`Limits`](crate::limits::Limits); default
    /// [`Limits::default`](crate::limits::Limits::default)).
    pub limits: crate::limits::Limits,
}

impl Default for LayeredIbrPlugin {
    fn default() -> Self {
        LayeredIbrPlugin {
            schedule: PostUpdate.intern(),
            scene_loader: true,
            asset_root: None,
            limits: crate::limits::Limits::default(),
        }
    }
}

impl LayeredIbrPlugin {
    /// The plugin with its systems in `schedule`.
    pub fn in_schedule(schedule: impl ScheduleLabel) -> Self {
        LayeredIbrPlugin {
            schedule: schedule.intern(),
            ..Default::default()
        }
    }
}

/// Task pool sizes for an app whose main CPU work is rendering image-based views: Bevy's
/// defaults for the IO and async-compute pools, and a compute-pool thread for every core (see
/// the module's "Threads"). Give it to `TaskPoolPlugin`.
pub fn ibr_task_pool_options() -> TaskPoolOptions {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut options = TaskPoolOptions::default();
    options.compute.min_threads = cores;
    options.compute.max_threads = cores;
    options
}

impl Plugin for LayeredIbrPlugin {
    fn build(&self, app: &mut App) {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(pool) = bevy::tasks::ComputeTaskPool::try_get()
            && pool.thread_num() < cores
        {
            bevy::log::info!(
                "bevy_layered_ibr: the compute task pool has {} of {cores} cores; views render \
                 faster with TaskPoolPlugin {{ task_pool_options: ibr_task_pool_options() }}",
                pool.thread_num()
            );
        }
        let schedule = self.schedule;
        configure_sets(app, schedule);
        reflect::register_types(app);
        app.add_plugins((
            IbrStatsPlugin { schedule },
            IbrLayersPlugin { schedule },
            IbrRegistrationPlugin {
                schedule,
                limits: self.limits.clone(),
            },
            IbrViewsPlugin { schedule },
        ));
        if self.scene_loader {
            let asset_root = self.asset_root.clone().or_else(|| {
                // The folder the app's AssetPlugin reads, when it is added first.
                let file_path = app
                    .get_added_plugins::<bevy::asset::AssetPlugin>()
                    .first()
                    .map(|p| p.file_path.clone());
                default_asset_root(file_path.as_deref())
            });
            app.add_plugins(IbrScenePlugin {
                schedule,
                asset_root,
                limits: self.limits.clone(),
            });
        } else {
            // The layer systems read scene assets; keep the asset type registered.
            bevy::asset::AssetApp::init_asset::<IbrSceneAsset>(app);
        }
    }
}

/// Bevy's asset folder: `file_path` (default `assets`) under `BEVY_ASSET_ROOT`,
/// `CARGO_MANIFEST_DIR` or the executable's directory, as Bevy's file reader finds it.
fn default_asset_root(file_path: Option<&str>) -> Option<PathBuf> {
    let base = std::env::var_os("BEVY_ASSET_ROOT")
        .or_else(|| std::env::var_os("CARGO_MANIFEST_DIR"))
        .map(PathBuf::from)
        .or_else(|| {
            std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(PathBuf::from))
        })?;
    Some(base.join(file_path.unwrap_or("assets")))
}
