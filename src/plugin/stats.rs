//! Timings and counts of the plugin's work, as a resource.

use std::time::Duration;

use bevy::app::{App, Plugin};
use bevy::diagnostic::{Diagnostic, DiagnosticPath, Diagnostics, RegisterDiagnostic};
use bevy::ecs::prelude::*;
use bevy::ecs::reflect::ReflectResource;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::reflect::Reflect;
use bevy::reflect::std_traits::ReflectDefault;

use crate::composite::UpdateReport;
use crate::holes::HoleCounts;
use crate::view::ViewStats;

use super::IbrSystems;

/// Resets the per-frame part of [`IbrStats`] at the start of every frame's IBR work, and
/// publishes the frame's times and hole counts through Bevy's diagnostics
/// ([`DiagnosticsStore`](bevy::diagnostic::DiagnosticsStore)), where `LogDiagnosticsPlugin`, a
/// HUD or any system reads them beside Bevy's own frame time.
pub struct IbrStatsPlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
}

impl IbrStatsPlugin {
    /// Transfer and fill time of all views in a frame, in milliseconds (measured in frames that
    /// render a view).
    pub const RENDER_TIME: DiagnosticPath = DiagnosticPath::const_new("ibr/render_time");
    /// Time the views' results took to be written into their images, in milliseconds (frames
    /// that render a view).
    pub const UPLOAD_TIME: DiagnosticPath = DiagnosticPath::const_new("ibr/upload_time");
    /// Time of a composite rebuild, in milliseconds (measured in frames that rebuild).
    pub const REBUILD_TIME: DiagnosticPath = DiagnosticPath::const_new("ibr/rebuild_time");
    /// Intralayer hole pixels before filling, over all views (frames that render a view).
    pub const INTRALAYER_HOLES: DiagnosticPath = DiagnosticPath::const_new("ibr/intralayer_holes");
    /// Interlayer hole pixels before filling, over all views (frames that render a view).
    pub const INTERLAYER_HOLES: DiagnosticPath = DiagnosticPath::const_new("ibr/interlayer_holes");
    /// Exterior hole pixels (nothing behind them), over all views (frames that render a view).
    pub const EXTERIOR_HOLES: DiagnosticPath = DiagnosticPath::const_new("ibr/exterior_holes");
}

impl Plugin for IbrStatsPlugin {
    fn build(&self, app: &mut App) {
        super::configure_sets(app, self.schedule);
        app.init_resource::<IbrStats>().add_systems(
            self.schedule,
            (
                begin_frame.in_set(IbrSystems::BeginFrame),
                publish_diagnostics.in_set(IbrSystems::Diagnostics),
            ),
        );
        for path in [Self::RENDER_TIME, Self::UPLOAD_TIME, Self::REBUILD_TIME] {
            app.register_diagnostic(Diagnostic::new(path).with_suffix("ms"));
        }
        for path in [
            Self::INTRALAYER_HOLES,
            Self::INTERLAYER_HOLES,
            Self::EXTERIOR_HOLES,
        ] {
            app.register_diagnostic(Diagnostic::new(path).with_suffix(" px"));
        }
    }
}

/// The last composite rebuild.
#[derive(Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Clone, Debug, Default, PartialEq)]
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
#[derive(Clone, Copy, Debug, PartialEq, Reflect)]
#[reflect(Clone, Debug, PartialEq)]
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
#[derive(Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Clone, Debug, Default, PartialEq)]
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
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Reflect)]
#[reflect(Clone, Debug, Default, PartialEq)]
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
#[derive(Resource, Clone, Debug, Default, Reflect)]
#[reflect(Resource, Clone, Debug, Default)]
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

impl IbrStats {
    /// Adds the image write time of the view recorded at `slot` of [`IbrStats::views`].
    pub(crate) fn record_upload(&mut self, slot: usize, upload: Duration) {
        self.frame.upload += upload;
        if let Some(view) = self.views.get_mut(slot) {
            view.upload = upload;
        }
    }
}

fn begin_frame(mut stats: ResMut<IbrStats>) {
    stats.frames += 1;
    stats.frame = FrameStats::default();
    stats.views.clear();
}

/// Adds this frame's measurements to Bevy's diagnostics: times and holes only in frames that did
/// that work, so a still scene's averages are not pulled down by frames with nothing to do.
fn publish_diagnostics(stats: Res<IbrStats>, mut diagnostics: Diagnostics) {
    let f = &stats.frame;
    let ms = |d: Duration| d.as_secs_f64() * 1000.0;
    if f.rebuild > Duration::ZERO {
        diagnostics.add_measurement(&IbrStatsPlugin::REBUILD_TIME, || ms(f.rebuild));
    }
    if f.views > 0 {
        diagnostics.add_measurement(&IbrStatsPlugin::RENDER_TIME, || ms(f.render));
        diagnostics.add_measurement(&IbrStatsPlugin::UPLOAD_TIME, || ms(f.upload));
        let h = &f.holes;
        diagnostics.add_measurement(&IbrStatsPlugin::INTRALAYER_HOLES, || h.intralayer as f64);
        diagnostics.add_measurement(&IbrStatsPlugin::INTERLAYER_HOLES, || h.interlayer as f64);
        diagnostics.add_measurement(&IbrStatsPlugin::EXTERIOR_HOLES, || h.exterior as f64);
    }
}
