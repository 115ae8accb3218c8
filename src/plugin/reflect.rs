//! Reflection of the plugin's components, resources and settings, so inspectors, Bevy's remote
//! protocol and reflection-based tools see them.
//!
//! The core types a component carries (intrinsics, view settings, a video playback, pixel
//! counts) are reflected here as *opaque* values: whole, through their `Clone`, `Debug`,
//! `PartialEq` and, where they have them, serde impls. The numeric core stays free of Bevy
//! attributes, and a field added to a core settings type needs no reflection code of its own.

use bevy::app::App;
use bevy::reflect::std_traits::ReflectDefault;
use bevy::reflect::{ReflectDeserialize, ReflectSerialize, impl_reflect_opaque};

use crate::camera::Intrinsics;
use crate::holes::HoleCounts;
use crate::layer::video::Playback;
use crate::registration::Stage;
use crate::view::{RenderSettings, ViewSettings, ViewStats};

impl_reflect_opaque!((in bevy_layered_ibr::camera as Intrinsics) Intrinsics(
    Clone,
    Debug,
    PartialEq,
    Serialize,
    Deserialize
));
impl_reflect_opaque!((in bevy_layered_ibr::view as ViewSettings) ViewSettings(
    Clone,
    Debug,
    Default,
    PartialEq,
    Serialize,
    Deserialize
));
impl_reflect_opaque!((in bevy_layered_ibr::view as RenderSettings) RenderSettings(
    Clone,
    Debug,
    Default,
    PartialEq,
    Serialize,
    Deserialize
));
impl_reflect_opaque!((in bevy_layered_ibr::view as ViewStats) ViewStats(
    Clone,
    Debug,
    Default,
    PartialEq
));
impl_reflect_opaque!((in bevy_layered_ibr::holes as HoleCounts) HoleCounts(
    Clone,
    Debug,
    Default,
    PartialEq
));
impl_reflect_opaque!((in bevy_layered_ibr::layer::video as Playback) Playback(
    Clone,
    Debug,
    PartialEq
));
impl_reflect_opaque!((in bevy_layered_ibr::registration as Stage) Stage(
    Clone,
    Debug,
    PartialEq
));

/// Registers every reflected type of the plugin.
pub(super) fn register_types(app: &mut App) {
    use super::*;
    app.register_type::<IbrLayer>()
        .register_type::<IbrSource>()
        .register_type::<ReferenceIndex>()
        .register_type::<Background>()
        .register_type::<LayerError>()
        .register_type::<IbrLayerId>()
        .register_type::<IbrEnvironment>()
        .register_type::<LayerOf>()
        .register_type::<EnvironmentLayers>()
        .register_type::<ViewOf>()
        .register_type::<EnvironmentViews>()
        .register_type::<DefaultEnvironment>()
        .register_type::<environment::LayerSync>()
        .register_type::<environment::NotAnEnvironment>()
        .register_type::<ViewOverlay>()
        .register_type::<IbrView>()
        .register_type::<IbrViewImage>()
        .register_type::<IbrViewOutput>()
        .register_type::<IbrRegistration>()
        .register_type::<RegistrationStatus>()
        .register_type::<IbrScene>()
        .register_type::<IbrSceneSpawned>()
        .register_type::<VideoPlayback>()
        .register_type::<VideoFrames>()
        .register_type::<IbrStats>()
        .register_type::<FrameStats>()
        .register_type::<RebuildStats>()
        .register_type::<ViewFrameStats>()
        .register_type::<RegistrationCounts>()
        .register_type::<Intrinsics>()
        .register_type::<ViewSettings>()
        .register_type::<RenderSettings>()
        .register_type::<ViewStats>()
        .register_type::<HoleCounts>()
        .register_type::<Playback>()
        .register_type::<Stage>();
}
