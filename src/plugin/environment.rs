//! Environments as entities: an [`IbrEnvironment`] owns one cached composite; layers join it with
//! [`LayerOf`] and views render it with [`ViewOf`].
//!
//! An app may hold several environments (two IBR scenes in one game, say): each has its own
//! layers, background, composite and rebuilds, and a change in one never redraws another. An
//! [`IbrScene`](super::IbrScene) entity is an environment itself (it requires the component):
//! its layers are spawned with `LayerOf(scene)`.
//!
//! For the one-scene case nothing needs naming: a layer or view spawned without a [`LayerOf`] /
//! [`ViewOf`] joins the *default environment* when the [`IbrSystems::SyncLayers`](super::IbrSystems)
//! stage runs. That is the environment the plugin spawned for unattached entities earlier, else
//! the app's only environment, else a new one the plugin spawns (with a `Name` and the
//! [`DefaultEnvironment`] marker).
//!
//! The choice is made when an entity is attached and not revisited, which matters once an app
//! has several environments: while it has one, an unattached layer joins that one; spawned after
//! a second environment exists, the next unattached layer joins a new default environment
//! instead of either (which shows nothing until it has a [`Background`] layer). The plugin never
//! moves a layer that has a [`LayerOf`]. So an app with more than one environment should give
//! every layer and view its [`LayerOf`] / [`ViewOf`]; `tests/plugin/environments.rs`
//! (`an_unattached_layer_joins_the_only_environment_else_a_default_one_not_a_named_one`) shows
//! both cases.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_layered_ibr::prelude::*;
//!
//! fn two_scenes(mut commands: Commands, server: Res<AssetServer>) {
//!     let street = commands.spawn(IbrScene(server.load("motorcycle.ron"))).id();
//!     let room = commands.spawn(IbrScene(server.load("multilayer.ron"))).id();
//!     // A view of each; their images exist from here on.
//!     let k = Intrinsics::new(500.0, bevy::math::DVec2::new(320.0, 240.0));
//!     commands.spawn((IbrView::new(k, 640, 480), ViewOf(street)));
//!     commands.spawn((IbrView::new(k, 640, 480), ViewOf(room)));
//! }
//! # let _ = two_scenes;
//! ```
//!
//! Despawning an environment despawns its layers and views (the relationships are linked, like
//! `Children`); a layer that is despawned, loses its [`IbrLayer`] or moves to another
//! environment (a new `LayerOf`) leaves its composite at once, through observers, and the
//! composite is merged again at the next rebuild.

use bevy::ecs::prelude::*;
use bevy::ecs::reflect::ReflectComponent;
use bevy::ecs::relationship::Relationship;
use bevy::reflect::Reflect;
use bevy::reflect::std_traits::ReflectDefault;

use crate::composite::Environment;
use crate::frame::LayerId;

use super::components::{Background, IbrLayer, IbrLayerId, IbrView};

/// One image-based environment: the [`Environment`] (layers, reference viewpoints, cached
/// composite) built from the layer entities related to it by [`LayerOf`].
#[derive(Component, Default, Reflect)]
#[reflect(Component, Default)]
pub struct IbrEnvironment {
    #[reflect(ignore)]
    pub(crate) env: Option<Environment>,
    pub(crate) background: Option<Entity>,
    /// The entity of each layer id (`None`: the id is free). Ids are small and reused by the
    /// environment, so this is a short vector.
    #[reflect(ignore)]
    pub(crate) entities: Vec<Option<Entity>>,
    /// Layers changed since the last [`Environment::update`].
    pub(crate) dirty: bool,
    /// Some layer waits for an asset: sync again every frame until it arrives.
    pub(crate) pending: bool,
    /// A layer left or lost its background marker: sync even if no layer changed.
    pub(crate) needs_sync: bool,
    /// Composite merges so far.
    pub(crate) generation: u64,
    /// Log "no background" only once until one appears.
    pub(crate) warned_no_background: bool,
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

    /// The entity of the layer with environment id `id` (the layer's [`IbrLayerId`] is the
    /// other direction).
    pub fn entity(&self, id: LayerId) -> Option<Entity> {
        self.entities.get(id as usize).copied().flatten()
    }

    /// How many times the composite has been merged (it changes whenever any of its layers was
    /// redrawn or removed).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Whether layer changes wait for the next composite rebuild.
    pub fn is_dirty(&self) -> bool {
        self.dirty
    }

    pub(crate) fn bind(&mut self, id: LayerId, entity: Entity) {
        let i = id as usize;
        if self.entities.len() <= i {
            self.entities.resize(i + 1, None);
        }
        self.entities[i] = Some(entity);
    }

    pub(crate) fn unbind(&mut self, id: LayerId) {
        if let Some(slot) = self.entities.get_mut(id as usize) {
            *slot = None;
        }
    }
}

/// Puts a layer entity in an environment (the entity holding an [`IbrEnvironment`]).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Reflect)]
#[reflect(Component, Clone, Debug, PartialEq)]
#[relationship(relationship_target = EnvironmentLayers)]
pub struct LayerOf(pub Entity);

/// The layer entities of an environment, in the order they joined (kept by Bevy from their
/// [`LayerOf`]). Despawning the environment despawns them.
#[derive(Component, Debug, Default, Reflect)]
#[reflect(Component, Debug, Default)]
#[relationship_target(relationship = LayerOf, linked_spawn)]
pub struct EnvironmentLayers(Vec<Entity>);

impl std::ops::Deref for EnvironmentLayers {
    type Target = [Entity];
    fn deref(&self) -> &[Entity] {
        &self.0
    }
}

/// Makes a view entity render an environment.
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Reflect)]
#[reflect(Component, Clone, Debug, PartialEq)]
#[relationship(relationship_target = EnvironmentViews)]
pub struct ViewOf(pub Entity);

/// The view entities of an environment (kept by Bevy from their [`ViewOf`]). Despawning the
/// environment despawns them.
#[derive(Component, Debug, Default, Reflect)]
#[reflect(Component, Debug, Default)]
#[relationship_target(relationship = ViewOf, linked_spawn)]
pub struct EnvironmentViews(Vec<Entity>);

impl std::ops::Deref for EnvironmentViews {
    type Target = [Entity];
    fn deref(&self) -> &[Entity] {
        &self.0
    }
}

/// Marks the environment the plugin spawned for layers and views that name none.
#[derive(Component, Clone, Copy, Debug, Default, Reflect)]
#[reflect(Component, Clone, Debug, Default)]
pub struct DefaultEnvironment;

/// The plugin's bookkeeping of one layer entity (which environment holds it, its id there).
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Clone, Debug, Default)]
pub(crate) struct LayerSync {
    /// The environment that holds it.
    pub(crate) env: Option<Entity>,
    /// Its id in that environment's composite, while it is part of it.
    pub(crate) id: Option<LayerId>,
    /// Its source is an asset that is still loading.
    pub(crate) pending: bool,
    /// It carries a [`LayerError`](super::LayerError) the plugin inserted.
    pub(crate) failed: bool,
    /// Try it again at the next sync even if nothing of it changed (the frame changed).
    pub(crate) retry: bool,
    /// The last error logged for it, so that a layer failing every frame logs once.
    pub(crate) last_error: Option<String>,
}

/// Gives layers and views that name no environment the default one (see the module docs).
pub(crate) fn attach_to_default(
    mut commands: Commands,
    layers: Query<Entity, (With<IbrLayer>, Without<LayerOf>)>,
    views: Query<Entity, (With<IbrView>, Without<ViewOf>)>,
    environments: Query<Entity, With<IbrEnvironment>>,
    defaults: Query<Entity, With<DefaultEnvironment>>,
) {
    if layers.is_empty() && views.is_empty() {
        return;
    }
    let target = match (defaults.iter().next(), environments.single()) {
        (Some(default), _) => default,
        (None, Ok(only)) => only,
        (None, Err(_)) => commands
            .spawn((
                IbrEnvironment::default(),
                DefaultEnvironment,
                Name::new("IBR environment"),
            ))
            .id(),
    };
    for layer in &layers {
        commands.entity(layer).insert(LayerOf(target));
    }
    for view in &views {
        commands.entity(view).insert(ViewOf(target));
    }
}

/// Marks a layer whose [`LayerOf`] names an entity without an [`IbrEnvironment`] (it then
/// carries a [`LayerError`](super::LayerError) saying so).
#[derive(Component, Clone, Copy, Debug, Default, Reflect)]
#[reflect(Component, Clone, Debug, Default)]
pub(crate) struct NotAnEnvironment;

/// Layers whose `LayerOf` was set or changed since the last check.
type NewlyRelated<'w, 's> = Query<
    'w,
    's,
    (Entity, &'static LayerOf, Has<NotAnEnvironment>),
    (With<IbrLayer>, Changed<LayerOf>),
>;

/// A layer whose `LayerOf` names no environment is an error on the layer (it would otherwise
/// wait without a word); fixing the relationship takes the error away.
pub(crate) fn check_layer_targets(
    mut commands: Commands,
    layers: NewlyRelated,
    environments: Query<(), With<IbrEnvironment>>,
) {
    for (layer, of, marked) in &layers {
        let valid = environments.contains(of.0);
        if valid && marked {
            commands
                .entity(layer)
                .try_remove::<(NotAnEnvironment, super::LayerError)>();
        } else if !valid {
            let e = crate::error::IbrError::Invalid(format!(
                "the layer's LayerOf names entity {}, which has no IbrEnvironment",
                of.0
            ));
            bevy::log::error!("bevy_layered_ibr: layer {layer}: {e}");
            commands
                .entity(layer)
                .try_insert((NotAnEnvironment, super::LayerError(std::sync::Arc::new(e))));
        }
    }
}

/// Takes a layer out of the environment that holds it: its id is freed and the composite
/// re-merged at the next rebuild.
fn detach(
    entity: Entity,
    commands: &mut Commands,
    syncs: &mut Query<&mut LayerSync>,
    environments: &mut Query<&mut IbrEnvironment>,
) {
    let Ok(mut sync) = syncs.get_mut(entity) else {
        return;
    };
    let Some(env_entity) = sync.env else {
        return;
    };
    let id = sync.id;
    *sync = LayerSync::default();
    if let Ok(mut e) = commands.get_entity(entity) {
        e.try_remove::<(IbrLayerId, super::LayerError)>();
    }
    let Ok(mut state) = environments.get_mut(env_entity) else {
        return;
    };
    state.needs_sync = true;
    let Some(id) = id else {
        return;
    };
    state.unbind(id);
    if id != 0
        && let Some(env) = state.env.as_mut()
    {
        // The id came from this environment, so this cannot fail.
        let _ = env.remove_layer(id);
        state.dirty = true;
    }
}

/// A layer's `LayerOf` is removed or replaced (it is despawned, or moves to another
/// environment).
pub(crate) fn layer_left(
    left: On<Discard, LayerOf>,
    mut commands: Commands,
    mut syncs: Query<&mut LayerSync>,
    mut environments: Query<&mut IbrEnvironment>,
) {
    detach(left.entity, &mut commands, &mut syncs, &mut environments);
}

/// An entity stops being a layer.
pub(crate) fn layer_removed(
    removed: On<Remove, IbrLayer>,
    mut commands: Commands,
    mut syncs: Query<&mut LayerSync>,
    mut environments: Query<&mut IbrEnvironment>,
) {
    detach(removed.entity, &mut commands, &mut syncs, &mut environments);
}

/// A layer loses its background marker: its environment elects a background again.
pub(crate) fn background_removed(
    removed: On<Remove, Background>,
    layers: Query<&LayerOf>,
    mut environments: Query<&mut IbrEnvironment>,
) {
    if let Ok(of) = layers.get(removed.entity)
        && let Ok(mut state) = environments.get_mut(of.get())
    {
        state.needs_sync = true;
    }
}
