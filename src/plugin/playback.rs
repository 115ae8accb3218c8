//! Video layers that play: a [`VideoPlayback`] component advances its layer's
//! [`ReferenceIndex`] with [`Time`] at the clip's frame rate.
//!
//! The index is written only when the frame changes, so the layer (and only it) is redrawn once
//! per clip frame, not once per app frame. Pausing, seeking, looping and the speed are the
//! component's fields ([`Playback`]'s): set `playing`, `time`, `looped` or `rate` and the next
//! update shows the frame at that time.

use std::sync::Arc;

use bevy::app::{App, Plugin};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::reflect::Reflect;
use bevy::time::Time;

use crate::composite::LayerSource;
use crate::error::Result;
use crate::layer::video::{Playback, VideoClip};

use super::IbrSystems;
use super::components::{IbrLayer, ReferenceIndex, SourceProvider};

/// The frames of a clip as a layer's [`SourceProvider`]: reference index `i` is frame `i`,
/// decoded on demand through the clip's cache.
#[derive(Debug, Clone, Reflect)]
#[reflect(opaque, Clone, Debug)]
pub struct VideoFrames(pub Arc<VideoClip>);

impl SourceProvider for VideoFrames {
    fn count(&self) -> usize {
        self.0.frame_count()
    }

    fn source(&self, index: usize) -> Result<LayerSource> {
        LayerSource::video(&self.0, index)
    }
}

/// Plays a video layer: put it on an [`IbrLayer`] entity whose reference index selects the
/// clip's frames (for instance [`VideoPlayback::layer`]). Every update it advances by the
/// frame's [`Time`] delta (when `playing`) and sets the entity's [`ReferenceIndex`] to
/// [`Playback::index`] if that differs.
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Clone, Debug, PartialEq)]
#[require(ReferenceIndex)]
pub struct VideoPlayback(pub Playback);

impl VideoPlayback {
    /// Playback of `clip` from its start, playing and looped at real time.
    pub fn for_clip(clip: &VideoClip) -> Self {
        VideoPlayback(Playback::for_clip(clip))
    }

    /// A layer entity's components for `clip` played by `playback`: its name, the layer (its
    /// frames as a provider), the reference index of the current frame, and the playback.
    pub fn layer(
        name: impl Into<String>,
        clip: Arc<VideoClip>,
        playback: Playback,
    ) -> (Name, IbrLayer, ReferenceIndex, VideoPlayback) {
        let index = ReferenceIndex(playback.index());
        (
            Name::new(name.into()),
            IbrLayer::provided(Arc::new(VideoFrames(clip))),
            index,
            VideoPlayback(playback),
        )
    }
}

impl std::ops::Deref for VideoPlayback {
    type Target = Playback;
    fn deref(&self) -> &Playback {
        &self.0
    }
}

impl std::ops::DerefMut for VideoPlayback {
    fn deref_mut(&mut self) -> &mut Playback {
        &mut self.0
    }
}

/// Adds the playback system to `schedule`, in [`IbrSystems::Playback`] before the layers are
/// synchronised (so a frame change is drawn in the same update). [`IbrScenePlugin`] adds it
/// when it is not there yet.
///
/// [`IbrScenePlugin`]: super::IbrScenePlugin
pub struct VideoPlaybackPlugin {
    /// The schedule of the other IBR systems.
    pub schedule: InternedScheduleLabel,
}

impl Plugin for VideoPlaybackPlugin {
    fn build(&self, app: &mut App) {
        super::configure_sets(app, self.schedule);
        app.add_systems(self.schedule, advance_playback.in_set(IbrSystems::Playback));
    }
}

fn advance_playback(
    time: Res<Time>,
    mut players: Query<(&mut VideoPlayback, &mut ReferenceIndex)>,
) {
    let dt = time.delta_secs_f64();
    for (mut playback, mut index) in &mut players {
        // Advancing the time is not a change anyone reacts to; a new frame index is.
        let playback = playback.bypass_change_detection();
        if playback.playing && dt > 0.0 {
            playback.advance(dt);
        }
        index.set_if_neq(ReferenceIndex(playback.index()));
    }
}
