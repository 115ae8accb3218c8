//! Layer entities to the [`Environment`]: which layers exist, where they are, what they show;
//! and the change-driven rebuild of the cached composite.

use std::collections::HashMap;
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
use super::registration::IbrRegistration;
use super::scene_asset::{IbrScene, IbrSceneAsset, IbrSceneSpawned};
use super::stats::IbrStats;

/// Keeps the [`IbrEnvironment`] in step with the layer entities
/// ([`IbrSystems::SyncLayers`]) and redraws changed layers ([`IbrSystems::RebuildComposite`]).
pub struct IbrLayersPlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
}

impl Plugin for IbrLayersPlugin {
    fn build(&self, app: &mut App) {
        super::configure_sets(app, self.schedule);
        app.init_resource::<IbrEnvironment>()
            .init_resource::<IbrStats>()
            .add_systems(
                self.schedule,
                (
                    sync_layers
                        .run_if(layers_need_sync)
                        .in_set(IbrSystems::SyncLayers),
                    rebuild_composite
                        .run_if(|env: Res<IbrEnvironment>| env.dirty)
                        .in_set(IbrSystems::RebuildComposite),
                ),
            );
    }
}

/// What the plugin tracks of one layer entity.
#[derive(Debug, Default)]
struct Tracked {
    /// Its id in the environment, while it is part of it.
    id: Option<LayerId>,
    /// Its source is an asset that is still loading.
    pending: bool,
    /// It carries a [`LayerError`] the plugin inserted.
    failed: bool,
    /// Try it again at the next sync even if nothing of it changed (the frame changed).
    retry: bool,
    /// The last error logged for it, so that a layer failing every frame logs once.
    last_error: Option<String>,
}

/// The environment built from the layer entities, and which entity is which layer.
#[derive(Resource, Default)]
pub struct IbrEnvironment {
    env: Option<Environment>,
    background: Option<Entity>,
    tracked: HashMap<Entity, Tracked>,
    /// Layers changed since the last [`Environment::update`].
    dirty: bool,
    /// Some layer waits for an asset: sync again every frame until it arrives.
    pending: bool,
    /// Composite merges so far.
    generation: u64,
    /// Log "no background" only once until one appears.
    warned_no_background: bool,
}

impl IbrEnvironment {
    /// The environment, once a background layer exists and its source loaded.
    pub fn environment(&self) -> Option<&Environment> {
        self.env.as_ref()
    }

    /// The background layer's entity.
    pub fn background(&self) -> Option<Entity> {
        self.background
    }

    /// The environment's id for a layer entity (while it is part of the environment).
    pub fn layer_id(&self, entity: Entity) -> Option<LayerId> {
        self.tracked.get(&entity).and_then(|t| t.id)
    }

    /// The entity of the layer with environment id `id`.
    pub fn entity(&self, id: LayerId) -> Option<Entity> {
        self.tracked
            .iter()
            .find(|(_, t)| t.id == Some(id))
            .map(|(e, _)| *e)
    }

    /// How many times the composite has been merged (it changes whenever any layer was redrawn
    /// or removed).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Whether layer changes wait for the next composite rebuild.
    pub fn is_dirty(&self) -> bool {
        self.dirty
    }
}

/// True when a layer was added, changed, or removed, or an asset a layer may wait for changed.
#[allow(clippy::type_complexity)]
fn layers_need_sync(
    state: Res<IbrEnvironment>,
    changed: Query<
        (),
        (
            With<IbrLayer>,
            Or<(
                Changed<IbrLayer>,
                Changed<Transform>,
                Changed<ReferenceIndex>,
                Added<Background>,
            )>,
        ),
    >,
    mut removed_layers: RemovedComponents<IbrLayer>,
    mut removed_backgrounds: RemovedComponents<Background>,
    mut scene_events: MessageReader<AssetEvent<IbrSceneAsset>>,
) -> bool {
    // Every reader must advance, so nothing is short-circuited.
    let removed = removed_layers.read().count() + removed_backgrounds.read().count();
    let events = scene_events.read().count();
    state.pending || !changed.is_empty() || removed > 0 || events > 0
}

/// One layer entity as the sync sees it this run.
struct Row<'a> {
    entity: Entity,
    layer: &'a IbrLayer,
    transform: &'a Transform,
    index: usize,
    registration: Option<&'a IbrRegistration>,
    source_changed: bool,
    pose_changed: bool,
}

/// What resolving a layer's source gave.
enum Resolved {
    Ready(LayerSource),
    Pending,
}

#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn sync_layers(
    mut commands: Commands,
    mut state: ResMut<IbrEnvironment>,
    layers: Query<(
        Entity,
        Ref<IbrLayer>,
        Ref<Transform>,
        Ref<ReferenceIndex>,
        Has<Background>,
        Option<Ref<IbrRegistration>>,
    )>,
    scenes: Res<Assets<IbrSceneAsset>>,
    loading_scenes: Query<(), (With<IbrScene>, Without<IbrSceneSpawned>)>,
    images: Option<Res<Assets<Image>>>,
    asset_server: Option<Res<AssetServer>>,
    mut scene_events: MessageReader<AssetEvent<IbrSceneAsset>>,
) {
    let state = &mut *state;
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
    let mut resolver = Resolver {
        scenes: &scenes,
        images: images.as_deref(),
        server: asset_server.as_deref(),
        background_focal: None,
    };

    let mut rows: Vec<Row> = Vec::new();
    let mut backgrounds: Vec<Entity> = Vec::new();
    for (entity, layer, transform, index, is_background, registration) in &layers {
        let is_new = !state.tracked.contains_key(&entity);
        let scene_changed = match &layer.source {
            IbrSource::Scene { scene, .. } => changed_scenes.contains(&scene.id()),
            _ => false,
        };
        let pending = state.tracked.get(&entity).is_some_and(|t| t.pending);
        let registration_changed = registration.as_ref().is_some_and(|r| r.is_changed());
        rows.push(Row {
            entity,
            layer: layer.into_inner(),
            transform: transform.into_inner(),
            index: index.0,
            registration: registration.map(|r| r.into_inner()),
            source_changed: is_new
                || layer.is_changed()
                || index.is_changed()
                || scene_changed
                || registration_changed
                || pending,
            pose_changed: is_new || transform.is_changed(),
        });
        if is_background {
            backgrounds.push(entity);
        }
    }
    // New layers take ids in a stable order: a scene's layers in the order of its description
    // (so they get the ids the library gives them), then the others by entity.
    rows.sort_by_key(|r| {
        let scene_index = match &r.layer.source {
            IbrSource::Scene { layer, .. } => *layer,
            _ => usize::MAX,
        };
        (scene_index, r.entity)
    });
    backgrounds.sort();

    // Layers that are gone.
    let mut present: Vec<Entity> = rows.iter().map(|r| r.entity).collect();
    present.sort_unstable();
    let gone: Vec<Entity> = state
        .tracked
        .keys()
        .filter(|e| present.binary_search(e).is_err())
        .copied()
        .collect();
    for entity in gone {
        if let Some(t) = state.tracked.remove(&entity) {
            if let (Some(id), Some(env)) = (t.id, state.env.as_mut())
                && id != 0
            {
                // The id exists (it came from this environment), so this cannot fail.
                let _ = env.remove_layer(id);
                state.dirty = true;
            }
            if let Ok(mut e) = commands.get_entity(entity) {
                e.try_remove_if::<(IbrLayerId, LayerError)>(|| true);
            }
        }
    }

    // The background: the one marked layer (the current one wins when several are marked).
    let background = match state.background {
        Some(b) if backgrounds.contains(&b) => Some(b),
        _ => backgrounds.first().copied(),
    };
    for &extra in backgrounds.iter().filter(|&&b| Some(b) != background) {
        let e = IbrError::SecondBackground;
        let t = state.tracked.entry(extra).or_default();
        set_error(&mut commands, extra, t, e);
        // Tried again as an ordinary layer once it loses the marker.
        t.retry = true;
        if let (Some(id), Some(env)) = (t.id.take(), state.env.as_mut()) {
            let _ = env.remove_layer(id);
            state.dirty = true;
        }
    }
    let mut rebuilt = false;
    if background != state.background {
        // A new frame: every layer is drawn again into the new background's views.
        state.env = None;
        state.background = background;
        for t in state.tracked.values_mut() {
            t.id = None;
            t.retry = true;
        }
        state.dirty = true;
    }
    let Some(background) = background else {
        // Layers spawned before their scene's background has loaded are expected to wait.
        if !state.warned_no_background && !rows.is_empty() && loading_scenes.is_empty() {
            warn!("bevy_layered_ibr: no IbrLayer has the Background marker; nothing is rendered");
            state.warned_no_background = true;
        }
        state.pending = false;
        for row in &rows {
            state.tracked.entry(row.entity).or_default().retry = true;
        }
        return;
    };
    state.warned_no_background = false;
    if let Some(row) = rows.iter().find(|r| r.entity == background) {
        let t = state.tracked.entry(background).or_default();
        if row.source_changed || t.retry {
            t.retry = false;
            match resolver.resolve(row.layer, row.index, row.registration) {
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
                        match Environment::new(row.layer.name.clone(), source) {
                            Ok(env) => {
                                state.env = Some(env);
                                t.id = Some(0);
                                rebuilt = true;
                                state.dirty = true;
                                commands.entity(background).try_insert(IbrLayerId(0));
                            }
                            Err(e) => {
                                state.env = None;
                                t.id = None;
                                set_error(&mut commands, background, t, e);
                            }
                        }
                    }
                }
                Err(e) => {
                    t.pending = false;
                    state.env = None;
                    t.id = None;
                    set_shared_error(&mut commands, background, t, e);
                }
            }
        }
        if rebuilt {
            for (e, t) in state.tracked.iter_mut() {
                if *e != background {
                    t.id = None;
                    t.retry = true;
                }
            }
        }
    }

    resolver.background_focal = state
        .env
        .as_ref()
        .and_then(|e| e.reference_cameras().first())
        .map(|c| c.intrinsics.focal);
    let mut pending = state.tracked.get(&background).is_some_and(|t| t.pending);
    for row in rows.iter().filter(|r| r.entity != background) {
        if backgrounds.contains(&row.entity) {
            continue;
        }
        let t = state.tracked.entry(row.entity).or_default();
        let Some(env) = state.env.as_mut() else {
            // No frame to draw into yet; the layer is added once the background exists.
            t.id = None;
            t.retry = true;
            continue;
        };
        if !(t.retry || row.source_changed || row.pose_changed) {
            continue;
        }
        t.retry = false;
        let placement = match placement_from_transform(row.transform) {
            Ok(p) => p,
            Err(e) => {
                remove_from(env, t, &mut state.dirty);
                set_error(&mut commands, row.entity, t, e);
                continue;
            }
        };
        let source = if t.id.is_none() || row.source_changed {
            match resolver.resolve(row.layer, row.index, row.registration) {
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
                    remove_from(env, t, &mut state.dirty);
                    set_shared_error(&mut commands, row.entity, t, e);
                    continue;
                }
            }
        } else {
            None
        };
        match (t.id, source) {
            (Some(id), source) => {
                if let Err(e) = apply_changes(env, id, placement, source, row.pose_changed) {
                    remove_from(env, t, &mut state.dirty);
                    set_error(&mut commands, row.entity, t, e);
                    continue;
                }
                state.dirty = true;
            }
            (None, Some(source)) => {
                match env.add_layer(row.layer.name.clone(), source, placement) {
                    Ok(id) => {
                        t.id = Some(id);
                        state.dirty = true;
                        commands.entity(row.entity).try_insert(IbrLayerId(id));
                    }
                    Err(e) => set_error(&mut commands, row.entity, t, e),
                }
            }
            (None, None) => {}
        }
    }
    state.pending = pending;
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

fn remove_from(env: &mut Environment, t: &mut Tracked, dirty: &mut bool) {
    if let Some(id) = t.id.take()
        && id != 0
    {
        let _ = env.remove_layer(id);
        *dirty = true;
    }
}

fn set_error(commands: &mut Commands, entity: Entity, t: &mut Tracked, e: IbrError) {
    set_shared_error(commands, entity, t, Arc::new(e));
}

fn set_shared_error(commands: &mut Commands, entity: Entity, t: &mut Tracked, e: Arc<IbrError>) {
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

/// Redraws the changed layers and re-merges the composite; failures become [`LayerError`]s.
fn rebuild_composite(
    mut commands: Commands,
    mut state: ResMut<IbrEnvironment>,
    mut stats: ResMut<IbrStats>,
) {
    let state = &mut *state;
    state.dirty = false;
    let Some(env) = state.env.as_mut() else {
        return;
    };
    let start = Instant::now();
    let report = env.update();
    let elapsed = start.elapsed();
    let entity_of = |tracked: &HashMap<Entity, Tracked>, id: LayerId| {
        tracked
            .iter()
            .find(|(_, t)| t.id == Some(id))
            .map(|(e, _)| *e)
    };
    for &id in &report.redrawn {
        if let Some(entity) = entity_of(&state.tracked, id)
            && let Some(t) = state.tracked.get_mut(&entity)
            && t.failed
        {
            t.failed = false;
            t.last_error = None;
            if let Ok(mut e) = commands.get_entity(entity) {
                e.try_remove_if::<LayerError>(|| true);
            }
        }
    }
    for (id, e) in &report.failed {
        if let Some(entity) = entity_of(&state.tracked, *id)
            && let Some(t) = state.tracked.get_mut(&entity)
        {
            set_shared_error(&mut commands, entity, t, e.clone());
        }
    }
    if report.merged {
        state.generation += 1;
    }
    stats.record_rebuild(elapsed, &report);
}
