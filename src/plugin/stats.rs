//! Timings and counts of the plugin's work, as a resource.

use std::time::Duration;

use bevy::app::{App, Plugin};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;

use crate::composite::UpdateReport;
use crate::holes::HoleCounts;
use crate::view::ViewStats;

use super::IbrSystems;

/// Resets the per-frame part of [`IbrStats`] at the start of every frame's IBR work.
pub struct IbrStatsPlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
}

impl Plugin for IbrStatsPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<IbrStats>().add_systems(
            self.schedule,
            begin_frame
                .in_set(IbrSystems::SyncLayers)
                .before(super::layers::sync_layers),
        );
    }
}

/// The last composite rebuild.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RebuildStats {
    /// Time of the redraw of the changed layers and the merge.
    pub duration: Duration,
    /// Layers redrawn.
    pub redrawn: usize,
    /// Layers that failed.
    pub failed: usize,
    /// Whether the composite was merged again.
    pub merged: bool,
}

/// One view's work in the current frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewFrameStats {
    /// The view entity.
    pub entity: Entity,
    /// Transfer, hole classification and filling.
    pub render: Duration,
    /// Writing the result into the view's image (the CPU side of the upload).
    pub upload: Duration,
    /// Pixel counts (holes by kind before filling, pixels filled).
    pub stats: ViewStats,
    /// Whether the render succeeded.
    pub ok: bool,
}

/// The current frame's work, summed over the views.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Composite rebuild time (zero in frames where no layer changed).
    pub rebuild: Duration,
    /// Transfer and fill time of all views.
    pub render: Duration,
    /// Image write time of all views.
    pub upload: Duration,
    /// Hole pixels by kind, before filling, of all views.
    pub holes: HoleCounts,
    /// Views rendered.
    pub views: usize,
}

/// Registrations of photographs layers so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RegistrationCounts {
    /// Registrations started (a changed description starts another).
    pub started: u64,
    /// Finished with a layer.
    pub finished: u64,
    /// Of the finished ones, read from the cache beside the photographs.
    pub cache_hits: u64,
    /// Failed.
    pub failed: u64,
}

/// Per-stage timings, hole counts and rebuild counts.
#[derive(Resource, Clone, Debug, Default)]
pub struct IbrStats {
    /// Frames in which the plugin's systems ran.
    pub frames: u64,
    /// How many times the composite was merged again (after layers were added, changed or
    /// removed).
    pub composite_rebuilds: u64,
    /// Layer draws into the reference viewpoints, over all rebuilds.
    pub layer_draws: u64,
    /// The last rebuild.
    pub last_rebuild: RebuildStats,
    /// This frame.
    pub frame: FrameStats,
    /// This frame, per view (in the order they were rendered).
    pub views: Vec<ViewFrameStats>,
    /// Registrations of photographs layers, over the app's life.
    pub registrations: RegistrationCounts,
}

impl IbrStats {
    pub(crate) fn record_rebuild(&mut self, duration: Duration, report: &UpdateReport) {
        let drawn = report.redrawn.len() + report.failed.iter().filter(|(id, _)| *id != 0).count();
        self.layer_draws += drawn as u64;
        if report.merged {
            self.composite_rebuilds += 1;
        }
        self.last_rebuild = RebuildStats {
            duration,
            redrawn: report.redrawn.len(),
            failed: report.failed.len(),
            merged: report.merged,
        };
        self.frame.rebuild += duration;
    }

    pub(crate) fn record_view(&mut self, view: ViewFrameStats) {
        let f = &mut self.frame;
        f.render += view.render;
        f.upload += view.upload;
        f.views += 1;
        let h = &view.stats.render.holes;
        f.holes.intralayer += h.intralayer;
        f.holes.interlayer += h.interlayer;
        f.holes.exterior += h.exterior;
        for (sum, n) in f.holes.components.iter_mut().zip(h.components) {
            *sum += n;
        }
        // Capacity is kept from frame to frame: no allocation once the view count is stable.
        self.views.push(view);
    }
}

fn begin_frame(mut stats: ResMut<IbrStats>) {
    stats.frames += 1;
    stats.frame = FrameStats::default();
    stats.views.clear();
}
