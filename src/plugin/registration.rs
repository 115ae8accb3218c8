//! Photographs layers ([`IbrSource::Photographs`]) registered in the background: the
//! registration pipeline runs on Bevy's [`AsyncComputeTaskPool`] while every other layer keeps
//! rendering, its progress shows in an [`IbrRegistration`] component, and a
//! [`RegistrationFinished`] message says how it ended. Once it is done the layer's source is
//! ready and the next sync adds it to the composite.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_layered_ibr::plugin::*;
//!
//! fn show_progress(layers: Query<(&Name, &IbrRegistration)>) {
//!     for (name, r) in &layers {
//!         if r.is_running() {
//!             println!("{name}: {:?} {:.0} %", r.stage, 100.0 * r.fraction);
//!         }
//!     }
//! }
//!
//! fn on_finished(mut done: MessageReader<RegistrationFinished>) {
//!     for m in done.read() {
//!         match &m.result {
//!             Ok(report) => println!("{}: {report}", m.name),
//!             Err(e) => println!("{} failed: {e}", m.name),
//!         }
//!     }
//! }
//! # let _ = (show_progress, on_finished);
//! ```

use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex};

use bevy::app::{App, Plugin};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::log::info;
use bevy::reflect::Reflect;
use bevy::tasks::futures::check_ready;
use bevy::tasks::{AsyncComputeTaskPool, Task, TaskPool};

use crate::composite::LayerSource;
use crate::error::{IbrError, Result};
use crate::frame::ReferenceView;
use crate::limits::Limits;
use crate::registration::{Progress, Stage};
use crate::scene::{PhotographsDescription, RegistrationReport};

use super::IbrSystems;
use super::components::{IbrLayer, IbrSource};
use super::stats::IbrStats;

/// Starts and polls the registrations of photographs layers, in [`IbrSystems::Registration`]
/// before the layers are synchronised (a finished layer is added in the same update).
pub struct IbrRegistrationPlugin {
    /// The schedule of the other IBR systems.
    pub schedule: InternedScheduleLabel,
    /// What a registration reads: the photographs' file sizes and pixel counts (kept in the
    /// [`RegistrationLimits`] resource).
    pub limits: Limits,
}

/// The [`Limits`] photographs layers are registered under (from
/// [`LayeredIbrPlugin::limits`](super::LayeredIbrPlugin::limits)); a registration started
/// after a change reads under the new ones.
#[derive(Resource, Clone, Debug, Default)]
pub struct RegistrationLimits(pub Limits);

impl Plugin for IbrRegistrationPlugin {
    fn build(&self, app: &mut App) {
        super::configure_sets(app, self.schedule);
        app.insert_resource(RegistrationLimits(self.limits.clone()))
            .init_resource::<IbrStats>()
            .add_message::<RegistrationFinished>()
            .add_systems(
                self.schedule,
                drive_registrations.in_set(IbrSystems::Registration),
            );
    }
}

/// How a photographs layer's registration stands.
#[derive(Clone, Debug, Reflect)]
#[reflect(opaque, Clone, Debug)]
pub enum RegistrationStatus {
    /// It runs on the async compute pool.
    Running,
    /// It is done (the layer joins the composite); what it found.
    Finished(Arc<RegistrationReport>),
    /// It failed; the layer also carries this error as its [`LayerError`](super::LayerError).
    Failed(Arc<IbrError>),
}

/// The registration of a photographs layer, inserted by the plugin on its entity: the last
/// stage finished, the share of the work done and how it ended.
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Clone, Debug, from_reflect = false)]
pub struct IbrRegistration {
    /// The stage last finished (`None` until the first pyramid level is done; a cache hit goes
    /// straight to [`Stage::Done`]).
    pub stage: Option<Stage>,
    /// Estimated share of the registration done, `0..=1`.
    pub fraction: f32,
    /// Running, finished or failed.
    pub status: RegistrationStatus,
    /// What is registered: a changed description starts again.
    #[reflect(ignore)]
    description: PhotographsDescription,
    /// The layer's source once finished.
    #[reflect(ignore)]
    source: Option<LayerSource>,
}

impl IbrRegistration {
    fn running(description: PhotographsDescription) -> Self {
        IbrRegistration {
            stage: None,
            fraction: 0.0,
            status: RegistrationStatus::Running,
            description,
            source: None,
        }
    }

    /// Whether it still runs.
    pub fn is_running(&self) -> bool {
        matches!(self.status, RegistrationStatus::Running)
    }

    /// What the registration found, once finished.
    pub fn report(&self) -> Option<&RegistrationReport> {
        match &self.status {
            RegistrationStatus::Finished(r) => Some(r),
            _ => None,
        }
    }

    /// Why it failed.
    pub fn error(&self) -> Option<&Arc<IbrError>> {
        match &self.status {
            RegistrationStatus::Failed(e) => Some(e),
            _ => None,
        }
    }

    /// The layer's reference views, once finished.
    pub fn source(&self) -> Option<&LayerSource> {
        self.source.as_ref()
    }

    /// The photographs this registration is of.
    pub fn description(&self) -> &PhotographsDescription {
        &self.description
    }

    /// What the layer resolver makes of it for a layer showing `description`: `None` while it
    /// runs (or is of other photographs), else the source or the error.
    pub(crate) fn outcome(
        &self,
        description: &PhotographsDescription,
    ) -> Option<std::result::Result<LayerSource, Arc<IbrError>>> {
        if self.description != *description {
            return None;
        }
        match (&self.status, &self.source) {
            (RegistrationStatus::Finished(_), Some(source)) => Some(Ok(source.clone())),
            (RegistrationStatus::Failed(e), _) => Some(Err(e.clone())),
            _ => None,
        }
    }
}

/// Sent once when a photographs layer's registration ends, as a message and as an entity event
/// on the layer entity, so an observer (on the entity or the app) reacts to it without polling.
#[derive(Message, EntityEvent, Clone, Debug)]
pub struct RegistrationFinished {
    /// The layer entity.
    pub entity: Entity,
    /// Its name.
    pub name: String,
    /// What the registration found, or why it failed.
    pub result: std::result::Result<Arc<RegistrationReport>, Arc<IbrError>>,
}

type Outcome = Result<(Vec<ReferenceView>, RegistrationReport)>;

/// The running task (dropping it cancels the registration) and where it reports progress.
#[derive(Component)]
struct RegistrationTask {
    task: Task<Outcome>,
    progress: Arc<Mutex<Option<Progress>>>,
}

fn start(description: &PhotographsDescription, limits: &Limits) -> RegistrationTask {
    let progress = Arc::new(Mutex::new(None));
    let shared = progress.clone();
    let job = description.clone();
    let limits = limits.clone();
    let pool = AsyncComputeTaskPool::get_or_init(TaskPool::default);
    let task = pool.spawn(async move {
        let report = |p: Progress| {
            if let Ok(mut slot) = shared.lock() {
                *slot = Some(p);
            }
        };
        // Nothing in the registration should panic; if it does, the layer gets an error
        // instead of a task that never finishes.
        std::panic::catch_unwind(AssertUnwindSafe(|| job.register_with(0, &limits, &report)))
            .unwrap_or_else(|_| {
                Err(IbrError::Invalid(format!(
                    "the registration of {} and {} panicked",
                    job.image1.display(),
                    job.image2.display()
                )))
            })
    });
    RegistrationTask { task, progress }
}

#[allow(clippy::type_complexity)]
fn drive_registrations(
    mut commands: Commands,
    mut layers: Query<(
        Entity,
        &IbrLayer,
        Option<&Name>,
        Option<&mut IbrRegistration>,
        Option<&mut RegistrationTask>,
    )>,
    mut finished: MessageWriter<RegistrationFinished>,
    mut stats: ResMut<IbrStats>,
    limits: Res<RegistrationLimits>,
) {
    for (entity, layer, name, registration, task) in &mut layers {
        let name = || name.map_or_else(|| entity.to_string(), |n| n.as_str().to_owned());
        let IbrSource::Photographs(description) = &layer.source else {
            if registration.is_some() || task.is_some() {
                // No longer a photographs layer: forget (and cancel) its registration.
                commands
                    .entity(entity)
                    .try_remove::<(IbrRegistration, RegistrationTask)>();
            }
            continue;
        };
        if registration
            .as_ref()
            .is_none_or(|r| r.description != **description)
        {
            // New, or other photographs: (re)start; the old task is dropped, which cancels it.
            commands.entity(entity).try_insert((
                IbrRegistration::running((**description).clone()),
                start(description, &limits.0),
            ));
            stats.registrations.started += 1;
            continue;
        }
        let (Some(mut registration), Some(mut task)) = (registration, task) else {
            continue;
        };
        let progress = task.progress.lock().ok().and_then(|p| *p);
        if let Some(p) = progress
            && (registration.stage != Some(p.stage) || registration.fraction != p.fraction)
        {
            registration.stage = Some(p.stage);
            registration.fraction = p.fraction;
        }
        let Some(outcome) = check_ready(&mut task.task) else {
            continue;
        };
        commands.entity(entity).try_remove::<RegistrationTask>();
        let result = match outcome {
            Ok((views, report)) => {
                info!("bevy_layered_ibr: layer {:?}: {report}", name());
                stats.registrations.finished += 1;
                if report.from_cache() {
                    stats.registrations.cache_hits += 1;
                }
                let report = Arc::new(report);
                registration.stage = Some(Stage::Done);
                registration.fraction = 1.0;
                registration.source = Some(LayerSource::views(views));
                registration.status = RegistrationStatus::Finished(report.clone());
                Ok(report)
            }
            Err(e) => {
                // The layer sync logs it with the layer's LayerError.
                stats.registrations.failed += 1;
                let e = Arc::new(e);
                registration.status = RegistrationStatus::Failed(e.clone());
                Err(e)
            }
        };
        let event = RegistrationFinished {
            entity,
            name: name(),
            result,
        };
        finished.write(event.clone());
        commands.trigger(event);
    }
}
