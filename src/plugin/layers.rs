//! Layer entities to their environment's [`Environment`]: which layers exist, where they are,
//! what they show; and the change-driven rebuild of each environment's cached composite.
//!
//! Which layers an environment holds is Bevy's [`EnvironmentLayers`] list; leaving is handled
//! by the observers in [`environment`](super::environment). The sync looks at the layers of an
//! environment only, so two environments never touch each other's composite.

use std::sync::Arc;
use std::time::Instant;

use bevy::app::{App, Plugin};
use bevy::asset::{AssetEvent, AssetId, AssetServer, Assets, LoadState, UntypedAssetId};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::image::Image;
use bevy::log::{error, warn};
use bevy::transform::components::Transform;

use crate::composite::{Environment, LayerSource};
use crate::error::{IbrError, Result};
use crate::frame::LayerId;
use crate::placement::Placement;

use super::IbrSystems;
use super::components::{Background, IbrLayer, IbrLayerId, IbrSource, LayerError, ReferenceIndex};
use super::convert::placement_from_transform;
use super::environment::{
    EnvironmentLayers, IbrEnvironment, LayerOf, LayerSync, attach_to_default, background_removed,
    check_layer_targets, layer_left, layer_removed,
};
use super::registration::IbrRegistration;
use super::scene_asset::{IbrScene, IbrSceneAsset, IbrSceneSpawned};
use super::stats::IbrStats;

/// Keeps every [`IbrEnvironment`] in step with its layer entities ([`IbrSystems::SyncLayers`])
/// and redraws changed layers ([`IbrSystems::RebuildComposite`]).
pub struct IbrLayersPlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
}

impl Plugin for IbrLayersPlugin {
    fn build(&self, app: &mut App) {
        super::configure_sets(app, self.schedule);
        app.init_resource::<IbrStats>()
            .add_observer(layer_left)
            .add_observer(layer_removed)
            .add_observer(background_removed)
            .add_systems(
                self.schedule,
                (
                    // Its commands (the relationships) are applied before the sync runs.
                    attach_to_default.in_set(IbrSystems::SyncLayers),
                    check_layer_targets
                        .after(attach_to_default)
                        .in_set(IbrSystems::SyncLayers),
                    sync_layers
                        .run_if(layers_need_sync)
                        .after(attach_to_default)
                        .in_set(IbrSystems::SyncLayers),
                    rebuild_composite
                        .run_if(|envs: Query<&IbrEnvironment>| envs.iter().any(|e| e.dirty))
                        .in_set(IbrSystems::RebuildComposite),
                ),
            );
    }
}

/// True when a layer was added, changed, or moved, an environment lost a layer or its
/// background, or an asset a layer may wait for changed.
#[allow(clippy::type_complexity)]
fn layers_need_sync(
    environments: Query<&IbrEnvironment>,
    changed: Query<
        (),
        (
            With<IbrLayer>,
            Or<(
                Changed<IbrLayer>,
                Changed<Transform>,
                Changed<ReferenceIndex>,
                Changed<LayerOf>,
                Added<Background>,
            )>,
        ),
    >,
    mut scene_events: MessageReader<AssetEvent<IbrSceneAsset>>,
) -> bool {
    // The reader must advance, so nothing is short-circuited before it.
    let events = scene_events.read().count();
    events > 0 || !changed.is_empty() || environments.iter().any(|e| e.pending || e.needs_sync)
}

/// One layer entity as the sync sees it this run.
struct Row<'a> {
    entity: Entity,
    name: Option<&'a Name>,
    layer: &'a IbrLayer,
    transform: &'a Transform,
    index: usize,
    is_background: bool,
    registration: Option<&'a IbrRegistration>,
    /// Its [`IbrLayerId`] component, as the last sync left it.
    shown_id: Option<LayerId>,
    source_changed: bool,
    pose_changed: bool,
}

impl Row<'_> {
    /// The layer's name in the environment's messages: its `Name`, else the entity.
    fn display_name(&self) -> String {
        self.name
            .map_or_else(|| self.entity.to_string(), |n| n.as_str().to_owned())
    }
}

/// What resolving a layer's source gave.
enum Resolved {
    Ready(LayerSource),
    Pending,
}

/// The layer entities' components the sync reads.
type LayerQuery<'w, 's> = Query<
    'w,
    's,
    (
        Ref<'static, IbrLayer>,
        Ref<'static, Transform>,
        Ref<'static, ReferenceIndex>,
        Has<Background>,
        Option<Ref<'static, IbrRegistration>>,
        Option<&'static Name>,
        Option<&'static IbrLayerId>,
    ),
>;

#[allow(clippy::too_many_arguments)]
fn sync_layers(
    commands: Commands,
    mut environments: Query<(Entity, &mut IbrEnvironment, Option<&EnvironmentLayers>)>,
    layers: LayerQuery,
    syncs: Query<&'static mut LayerSync>,
    scenes: Res<Assets<IbrSceneAsset>>,
    loading_scenes: Query<(), (With<IbrScene>, Without<IbrSceneSpawned>)>,
    images: Option<Res<Assets<Image>>>,
    asset_server: Option<Res<AssetServer>>,
    mut scene_events: MessageReader<AssetEvent<IbrSceneAsset>>,
) {
    let changed_scenes: Vec<AssetId<IbrSceneAsset>> = scene_events
        .read()
        .filter_map(|e| match e {
            // A reloaded or edited scene redraws its layers. A scene that arrives is picked up
            // by the layers waiting for it (they are pending), so arrival events are not changes.
            AssetEvent::Modified { id } | AssetEvent::Removed { id } => Some(*id),
            AssetEvent::Added { .. }
            | AssetEvent::LoadedWithDependencies { .. }
            | AssetEvent::Unused { .. } => None,
        })
        .collect();
    let resolver = Resolver {
        scenes: &scenes,
        images: images.as_deref(),
        server: asset_server.as_deref(),
        background_focal: None,
    };
    let mut cx = SyncContext {
        commands,
        syncs,
        resolver,
        scenes_loading: !loading_scenes.is_empty(),
    };
    for (env_entity, mut state, members) in &mut environments {
        let members = members.map_or(&[][..], |m| &**m);
        let rows = rows_of(env_entity, members, &layers, &cx.syncs, &changed_scenes);
        let state = &mut *state;
        state.needs_sync = false;
        sync_environment(env_entity, state, &rows, &mut cx);
    }
}

/// What the sync of every environment shares.
struct SyncContext<'w, 's, 'r> {
    commands: Commands<'w, 's>,
    syncs: Query<'w, 's, &'static mut LayerSync>,
    resolver: Resolver<'r>,
    /// Some scene entity waits for its asset (its layers are not spawned yet).
    scenes_loading: bool,
}

/// The layers of one environment, new ones in a stable order: a scene's layers in the order of
/// its description (so they get the ids the library gives them), then the others by entity.
fn rows_of<'a>(
    env_entity: Entity,
    members: &[Entity],
    layers: &'a LayerQuery,
    syncs: &Query<&mut LayerSync>,
    changed_scenes: &[AssetId<IbrSceneAsset>],
) -> Vec<Row<'a>> {
    let mut rows: Vec<Row> = Vec::with_capacity(members.len());
    for &entity in members {
        let Ok((layer, transform, index, is_background, registration, name, shown_id)) =
            layers.get(entity)
        else {
            // Not (or no longer) a layer.
            continue;
        };
        let Ok(sync) = syncs.get(entity) else {
            continue;
        };
        let is_new = sync.env != Some(env_entity);
        let scene_changed = match &layer.source {
            IbrSource::Scene { scene, .. } => changed_scenes.contains(&scene.id()),
            _ => false,
        };
        let registration_changed = registration.as_ref().is_some_and(|r| r.is_changed());
        rows.push(Row {
            entity,
            name,
            source_changed: is_new
                || layer.is_changed()
                || index.is_changed()
                || scene_changed
                || registration_changed
                || sync.pending,
            pose_changed: is_new || transform.is_changed(),
            layer: layer.into_inner(),
            transform: transform.into_inner(),
            index: index.0,
            is_background,
            registration: registration.map(|r| r.into_inner()),
            shown_id: shown_id.map(|i| i.0),
        });
    }
    rows.sort_by_key(|r| {
        let scene_index = match &r.layer.source {
            IbrSource::Scene { layer, .. } => *layer,
            _ => usize::MAX,
        };
        (scene_index, r.entity)
    });
    rows
}

/// Hands one environment's added and changed layers to its [`Environment`].
fn sync_environment(
    env_entity: Entity,
    state: &mut IbrEnvironment,
    rows: &[Row],
    cx: &mut SyncContext<'_, '_, '_>,
) {
    // Layers seen for the first time join this environment (ids come below).
    for row in rows {
        if let Ok(mut t) = cx.syncs.get_mut(row.entity)
            && t.env != Some(env_entity)
        {
            *t = LayerSync {
                env: Some(env_entity),
                ..LayerSync::default()
            };
        }
    }
    let mut backgrounds: Vec<Entity> = rows
        .iter()
        .filter(|r| r.is_background)
        .map(|r| r.entity)
        .collect();
    backgrounds.sort();

    // The background: the one marked layer (the current one wins when several are marked).
    let background = match state.background {
        Some(b) if backgrounds.contains(&b) => Some(b),
        _ => backgrounds.first().copied(),
    };
    for &extra in backgrounds.iter().filter(|&&b| Some(b) != background) {
        let Ok(mut t) = cx.syncs.get_mut(extra) else {
            continue;
        };
        set_error(&mut cx.commands, extra, &mut t, IbrError::SecondBackground);
        // Tried again as an ordinary layer once it loses the marker.
        t.retry = true;
        remove_from(state, &mut t);
    }
    if background != state.background {
        // A new frame: every layer is drawn again into the new background's views.
        state.env = None;
        state.entities.clear();
        state.background = background;
        for row in rows {
            if let Ok(mut t) = cx.syncs.get_mut(row.entity) {
                t.id = None;
                t.retry = true;
            }
        }
        state.dirty = true;
    }
    let Some(background) = background else {
        // Layers spawned before their scene's background has loaded are expected to wait.
        if !state.warned_no_background && !rows.is_empty() && !cx.scenes_loading {
            warn!(
                "bevy_layered_ibr: environment {env_entity}: no IbrLayer has the Background \
                 marker; nothing is rendered"
            );
            state.warned_no_background = true;
        }
        state.pending = false;
        for row in rows {
            if let Ok(mut t) = cx.syncs.get_mut(row.entity) {
                t.retry = true;
            }
        }
        show_ids(rows, cx);
        return;
    };
    state.warned_no_background = false;
    let mut rebuilt = false;
    if let Some(row) = rows.iter().find(|r| r.entity == background)
        && let Ok(mut t) = cx.syncs.get_mut(background)
        && (row.source_changed || t.retry)
    {
        t.retry = false;
        match cx.resolver.resolve(row.layer, row.index, row.registration) {
            Ok(Resolved::Pending) => t.pending = true,
            Ok(Resolved::Ready(source)) => {
                t.pending = false;
                let replaced = match state.env.as_mut() {
                    Some(env) => env.set_source(0, source.clone()).is_ok(),
                    None => false,
                };
                if replaced {
                    state.dirty = true;
                } else {
                    match Environment::new(row.display_name(), source) {
                        Ok(env) => {
                            state.env = Some(env);
                            state.entities.clear();
                            state.bind(0, background);
                            t.id = Some(0);
                            rebuilt = true;
                            state.dirty = true;
                        }
                        Err(e) => {
                            state.env = None;
                            t.id = None;
                            set_error(&mut cx.commands, background, &mut t, e);
                        }
                    }
                }
            }
            Err(e) => {
                t.pending = false;
                state.env = None;
                t.id = None;
                set_shared_error(&mut cx.commands, background, &mut t, e);
            }
        }
    }
    if rebuilt {
        for row in rows.iter().filter(|r| r.entity != background) {
            if let Ok(mut t) = cx.syncs.get_mut(row.entity) {
                t.id = None;
                t.retry = true;
            }
        }
    }

    cx.resolver.background_focal = state
        .env
        .as_ref()
        .and_then(|e| e.reference_cameras().first())
        .map(|c| c.intrinsics.focal);
    let mut pending = cx.syncs.get(background).is_ok_and(|t| t.pending);
    for row in rows.iter().filter(|r| r.entity != background) {
        if backgrounds.contains(&row.entity) {
            continue;
        }
        let Ok(mut t) = cx.syncs.get_mut(row.entity) else {
            continue;
        };
        if state.env.is_none() {
            // No frame to draw into yet; the layer is added once the background exists.
            t.id = None;
            t.retry = true;
            continue;
        }
        if !(t.retry || row.source_changed || row.pose_changed) {
            continue;
        }
        t.retry = false;
        let placement = match placement_from_transform(row.transform) {
            Ok(p) => p,
            Err(e) => {
                remove_from(state, &mut t);
                set_error(&mut cx.commands, row.entity, &mut t, e);
                continue;
            }
        };
        let source = if t.id.is_none() || row.source_changed {
            match cx.resolver.resolve(row.layer, row.index, row.registration) {
                Ok(Resolved::Ready(s)) => {
                    t.pending = false;
                    Some(s)
                }
                Ok(Resolved::Pending) => {
                    t.pending = true;
                    pending = true;
                    None
                }
                Err(e) => {
                    t.pending = false;
                    remove_from(state, &mut t);
                    set_shared_error(&mut cx.commands, row.entity, &mut t, e);
                    continue;
                }
            }
        } else {
            None
        };
        let Some(env) = state.env.as_mut() else {
            continue;
        };
        match (t.id, source) {
            (Some(id), source) => {
                if let Err(e) = apply_changes(env, id, placement, source, row.pose_changed) {
                    remove_from(state, &mut t);
                    set_error(&mut cx.commands, row.entity, &mut t, e);
                    continue;
                }
                state.dirty = true;
            }
            (None, Some(source)) => match env.add_layer(row.display_name(), source, placement) {
                Ok(id) => {
                    t.id = Some(id);
                    state.bind(id, row.entity);
                    state.dirty = true;
                }
                Err(e) => set_error(&mut cx.commands, row.entity, &mut t, e),
            },
            (None, None) => {}
        }
    }
    state.pending = pending;
    show_ids(rows, cx);
}

/// Gives each layer the [`IbrLayerId`] it has now, or takes it away.
fn show_ids(rows: &[Row], cx: &mut SyncContext<'_, '_, '_>) {
    for row in rows {
        let id = cx.syncs.get(row.entity).ok().and_then(|t| t.id);
        if id == row.shown_id {
            continue;
        }
        if let Ok(mut e) = cx.commands.get_entity(row.entity) {
            match id {
                Some(id) => {
                    e.try_insert(IbrLayerId(id));
                }
                None => {
                    e.try_remove::<IbrLayerId>();
                }
            }
        }
    }
}

fn apply_changes(
    env: &mut Environment,
    id: LayerId,
    placement: Placement,
    source: Option<LayerSource>,
    pose_changed: bool,
) -> Result<()> {
    if pose_changed {
        env.set_placement(id, placement)?;
    }
    if let Some(source) = source {
        env.set_source(id, source)?;
    }
    Ok(())
}

/// Takes the layer out of the composite (it keeps its place in the environment's layers and
/// joins again once it is fixed).
fn remove_from(state: &mut IbrEnvironment, t: &mut LayerSync) {
    if let Some(id) = t.id.take() {
        state.unbind(id);
        if id != 0
            && let Some(env) = state.env.as_mut()
        {
            let _ = env.remove_layer(id);
            state.dirty = true;
        }
    }
}

fn set_error(commands: &mut Commands, entity: Entity, t: &mut LayerSync, e: IbrError) {
    set_shared_error(commands, entity, t, Arc::new(e));
}

fn set_shared_error(commands: &mut Commands, entity: Entity, t: &mut LayerSync, e: Arc<IbrError>) {
    let message = e.to_string();
    if t.last_error.as_deref() != Some(message.as_str()) {
        error!("bevy_layered_ibr: layer {entity}: {message}");
        t.last_error = Some(message);
    }
    t.failed = true;
    commands.entity(entity).try_insert(LayerError(e));
}

/// Looks a layer's source up: in the component, in a provider, or in a loaded scene asset.
struct Resolver<'a> {
    scenes: &'a Assets<IbrSceneAsset>,
    images: Option<&'a Assets<Image>>,
    server: Option<&'a AssetServer>,
    background_focal: Option<f64>,
}

impl Resolver<'_> {
    /// `registration`: the layer entity's, for a photographs layer.
    fn resolve(
        &self,
        layer: &IbrLayer,
        index: usize,
        registration: Option<&IbrRegistration>,
    ) -> std::result::Result<Resolved, Arc<IbrError>> {
        if let IbrSource::Photographs(photographs) = &layer.source {
            if index != 0 {
                return Err(Arc::new(IbrError::IndexOutOfRange {
                    what: "reference index".into(),
                    index,
                    len: 1,
                }));
            }
            // The registration plugin starts it; until it ends the layer waits.
            return match registration.and_then(|r| r.outcome(photographs)) {
                Some(Ok(source)) => Ok(Resolved::Ready(source)),
                Some(Err(e)) => Err(e),
                None => Ok(Resolved::Pending),
            };
        }
        self.resolve_source(layer, index).map_err(Arc::new)
    }

    fn resolve_source(&self, layer: &IbrLayer, index: usize) -> Result<Resolved> {
        let out_of_range = |len: usize| IbrError::IndexOutOfRange {
            what: "reference index".into(),
            index,
            len,
        };
        match &layer.source {
            IbrSource::Single(s) => {
                if index == 0 {
                    Ok(Resolved::Ready(s.clone()))
                } else {
                    Err(out_of_range(1))
                }
            }
            IbrSource::Indexed(all) => all
                .get(index)
                .cloned()
                .map(Resolved::Ready)
                .ok_or_else(|| out_of_range(all.len())),
            IbrSource::Provider(p) => {
                if index < p.count() {
                    p.source(index).map(Resolved::Ready)
                } else {
                    Err(out_of_range(p.count()))
                }
            }
            IbrSource::Scene { scene, layer: i } => {
                if let Some(asset) = self.scenes.get(scene) {
                    let l = asset
                        .layers
                        .get(*i)
                        .ok_or_else(|| IbrError::IndexOutOfRange {
                            what: "scene layer".into(),
                            index: *i,
                            len: asset.layers.len(),
                        })?;
                    if index != 0 {
                        return Err(out_of_range(1));
                    }
                    return match &l.source {
                        Ok(s) => Ok(Resolved::Ready(s.clone())),
                        Err(e) => Err(IbrError::Invalid(format!("{e}"))),
                    };
                }
                self.waiting(scene.id().untyped(), scene.path().is_some(), "scene")
            }
            IbrSource::Image(c) if c.image.id() == AssetId::default() => Err(IbrError::Invalid(
                "the image cut-out has the default (placeholder) image handle".into(),
            )),
            IbrSource::Image(c) => match self.images.and_then(|a| a.get(&c.image)) {
                Some(image) => Ok(Resolved::Ready(LayerSource::CutOut(Arc::new(
                    c.cutout(image, self.background_focal)?,
                )))),
                None => self.waiting(c.image.id().untyped(), c.image.path().is_some(), "image"),
            },
            // Resolved by `resolve` from the entity's registration.
            IbrSource::Photographs(_) => Ok(Resolved::Pending),
        }
    }
}

impl Resolver<'_> {
    /// A source asset that is not there: still loading (wait), failed, or never loaded.
    fn waiting(&self, id: UntypedAssetId, has_path: bool, what: &str) -> Result<Resolved> {
        match self.server.map(|s| s.load_state(id)) {
            Some(LoadState::Failed(e)) => Err(IbrError::AssetFailed {
                what: what.to_string(),
                path: self
                    .server
                    .and_then(|s| s.get_path(id))
                    .map_or_else(|| format!("{id:?}"), |p| p.to_string()),
                reason: e.to_string(),
            }),
            // A handle nobody loads (and no server) would wait forever: say so.
            None | Some(LoadState::NotLoaded) if !has_path => Err(IbrError::Invalid(format!(
                "the layer's {what} handle refers to no loaded or loading asset"
            ))),
            _ => Ok(Resolved::Pending),
        }
    }
}

/// Redraws the changed layers of every changed environment and re-merges its composite;
/// failures become [`LayerError`]s.
fn rebuild_composite(
    mut commands: Commands,
    mut environments: Query<&mut IbrEnvironment>,
    mut syncs: Query<&mut LayerSync>,
    mut stats: ResMut<IbrStats>,
) {
    for mut state in &mut environments {
        if !state.dirty {
            continue;
        }
        let state = &mut *state;
        state.dirty = false;
        let Some(env) = state.env.as_mut() else {
            continue;
        };
        let start = Instant::now();
        let report = env.update();
        let elapsed = start.elapsed();
        for &id in &report.redrawn {
            if let Some(entity) = state.entity(id)
                && let Ok(mut t) = syncs.get_mut(entity)
                && t.failed
            {
                t.failed = false;
                t.last_error = None;
                if let Ok(mut e) = commands.get_entity(entity) {
                    e.try_remove::<LayerError>();
                }
            }
        }
        for (id, e) in &report.failed {
            if let Some(entity) = state.entity(*id)
                && let Ok(mut t) = syncs.get_mut(entity)
            {
                set_shared_error(&mut commands, entity, &mut t, e.clone());
            }
        }
        if report.merged {
            state.generation += 1;
        }
        stats.record_rebuild(elapsed, &report);
    }
}
