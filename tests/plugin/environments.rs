//! Environments as entities: two in one app, layers leaving and moving, despawning an
//! environment, the default environment.

use super::support::*;

/// The library's render of a plane (texture `seed`) with a card at `card_x` (Bevy axes, the
/// card's own texture `card_seed`), seen by a view at the background's first camera.
fn headless_card_scene(seed: f64, card_x: f32, card_seed: f64) -> Vec<u8> {
    let bg = {
        let right =
            vision::Camera::new(k(), Pose::new(DMat3::IDENTITY, DVec3::new(-0.2, 0.0, 0.0)));
        LayerSource::views(vec![
            plane_view(vision::Camera::new(k(), Pose::IDENTITY), 5.0, seed),
            plane_view(right, 5.0, seed),
        ])
    };
    let mut env = Environment::new("plane", bg).unwrap();
    let placement =
        bevy_layered_ibr::plugin::placement_from_transform(&Transform::from_xyz(card_x, 0.0, 0.0))
            .unwrap();
    env.add_layer("card", card(2.5, card_seed), placement)
        .unwrap();
    let camera = vision::Camera::new(k(), Pose::IDENTITY);
    headless(&mut env, &camera, &view_settings())
}

/// An environment entity with a plane of texture `seed`, a card of texture `card_seed` and a
/// view at the first reference camera: (environment, card, view).
fn spawn_environment(app: &mut App, seed: f64, card_seed: f64) -> (Entity, Entity, Entity) {
    let world = app.world_mut();
    let env = world
        .spawn((Name::new("environment"), IbrEnvironment::default()))
        .id();
    let right = vision::Camera::new(k(), Pose::new(DMat3::IDENTITY, DVec3::new(-0.2, 0.0, 0.0)));
    let bg = LayerSource::views(vec![
        plane_view(vision::Camera::new(k(), Pose::IDENTITY), 5.0, seed),
        plane_view(right, 5.0, seed),
    ]);
    world.spawn((
        Name::new("plane"),
        IbrLayer::new(bg),
        Background,
        LayerOf(env),
    ));
    let card_e = world
        .spawn((
            Name::new("card"),
            IbrLayer::new(card(2.5, card_seed)),
            LayerOf(env),
        ))
        .id();
    let view = world
        .spawn((
            IbrView::new(k(), W, H).with_settings(view_settings()),
            ViewOf(env),
        ))
        .id();
    (env, card_e, view)
}

fn generation(app: &App, env: Entity) -> u64 {
    app.world().get::<IbrEnvironment>(env).unwrap().generation()
}

#[test]
fn two_environments_in_one_app_render_independently() {
    let mut app = app();
    let (env_a, card_a, view_a) = spawn_environment(&mut app, 0.0, 1.0);
    let (env_b, card_b, view_b) = spawn_environment(&mut app, 2.0, 3.0);
    app.update();
    // Each view shows its own environment exactly, and the two differ.
    let a = image_bytes(&app, view_a);
    let b = image_bytes(&app, view_b);
    assert_eq!(differing_pixels(&a, &headless_card_scene(0.0, 0.0, 1.0)), 0);
    assert_eq!(differing_pixels(&b, &headless_card_scene(2.0, 0.0, 3.0)), 0);
    assert!(differing_pixels(&a, &b) > (W * H / 2) as usize);
    // Both use layer ids from 0 in their own composite.
    assert_eq!(layer_id(&app, card_a), Some(1));
    assert_eq!(layer_id(&app, card_b), Some(1));
    let env_of = |app: &App, e| testing::environment_of(app.world(), e).map(|s| s as *const _);
    assert_eq!(env_of(&app, card_a), env_of(&app, env_a));
    assert_eq!(env_of(&app, view_b), env_of(&app, env_b));

    // Moving A's card redraws A only: B's composite is not merged, its card not drawn, its
    // image not touched.
    let (gen_a, gen_b) = (generation(&app, env_a), generation(&app, env_b));
    let draws_b = {
        let s = app.world().get::<IbrEnvironment>(env_b).unwrap();
        s.environment().unwrap().draw_count(1)
    };
    app.world_mut()
        .get_mut::<Transform>(card_a)
        .unwrap()
        .translation
        .x = 0.25;
    app.update();
    assert_eq!(generation(&app, env_a), gen_a + 1);
    assert_eq!(generation(&app, env_b), gen_b);
    let s = app.world().get::<IbrEnvironment>(env_b).unwrap();
    assert_eq!(s.environment().unwrap().draw_count(1), draws_b);
    assert_eq!(stats(&app).last_rebuild.redrawn, 1);
    let moved = image_bytes(&app, view_a);
    assert_eq!(
        differing_pixels(&moved, &headless_card_scene(0.0, 0.25, 1.0)),
        0
    );
    assert!(differing_pixels(&moved, &a) > 100);
    assert_eq!(image_bytes(&app, view_b), b);
}

#[test]
fn despawned_and_moved_layers_leave_their_composite() {
    let mut app = app();
    let (env_a, card_a, view_a) = spawn_environment(&mut app, 0.0, 1.0);
    let (env_b, card_b, view_b) = spawn_environment(&mut app, 2.0, 3.0);
    app.update();
    let plane_only = |app: &App, env: Entity| {
        let s = app.world().get::<IbrEnvironment>(env).unwrap();
        s.environment().unwrap().layer_ids()
    };
    // Despawned: its id is freed at once (an observer), the composite merged without it.
    let gen_b = generation(&app, env_b);
    app.world_mut().despawn(card_b);
    assert_eq!(
        app.world().get::<IbrEnvironment>(env_b).unwrap().entity(1),
        None
    );
    app.update();
    assert_eq!(plane_only(&app, env_b), vec![0]);
    assert_eq!(generation(&app, env_b), gen_b + 1);
    let bg_b = headless_card_scene(2.0, 0.0, 3.0);
    let plane_b = image_bytes(&app, view_b);
    assert!(differing_pixels(&plane_b, &bg_b) > 300, "the card is gone");
    // Only the plane is left: the view shows no pixel of layer 1.
    let out = app.world().get::<IbrViewOutput>(view_b).unwrap();
    assert!(out.rendered().unwrap().frame.layer.iter().all(|&l| l != 1));

    // Moved to B by a new LayerOf: it leaves A and joins B, drawn there with B's frame.
    app.world_mut().entity_mut(card_a).insert(LayerOf(env_b));
    app.update();
    assert_eq!(plane_only(&app, env_a), vec![0]);
    assert_eq!(plane_only(&app, env_b), vec![0, 1]);
    let a_alone = image_bytes(&app, view_a);
    let out = app.world().get::<IbrViewOutput>(view_a).unwrap();
    assert!(out.rendered().unwrap().frame.layer.iter().all(|&l| l != 1));
    assert!(differing_pixels(&a_alone, &headless_card_scene(0.0, 0.0, 1.0)) > 300);
    assert_eq!(
        differing_pixels(
            &image_bytes(&app, view_b),
            &headless_card_scene(2.0, 0.0, 1.0)
        ),
        0
    );
    assert_eq!(
        app.world().get::<IbrEnvironment>(env_b).unwrap().entity(1),
        Some(card_a)
    );

    // Despawning an environment despawns its layers and views; the other keeps rendering.
    let gen_b = generation(&app, env_b);
    let b_before = image_bytes(&app, view_b);
    app.world_mut().despawn(env_a);
    app.update();
    assert!(app.world().get_entity(view_a).is_err());
    assert_eq!(generation(&app, env_b), gen_b);
    assert_eq!(image_bytes(&app, view_b), b_before);
    assert_eq!(stats(&app).frame.views, 1);
}

#[test]
fn unattached_layers_and_views_join_one_default_environment() {
    let mut app = app();
    let plane = app
        .world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background))
        .id();
    let view = spawn_view(&mut app, Transform::IDENTITY);
    app.update();
    let env = app.world().get::<LayerOf>(plane).unwrap().0;
    assert_eq!(app.world().get::<ViewOf>(view).unwrap().0, env);
    assert!(app.world().get::<DefaultEnvironment>(env).is_some());
    // A second scene-less layer joins the same default environment, even beside another
    // environment.
    let (_other, _, _) = spawn_environment(&mut app, 2.0, 3.0);
    let card_e = app
        .world_mut()
        .spawn((Name::new("card"), IbrLayer::new(card(2.5, 1.0))))
        .id();
    app.update();
    assert_eq!(app.world().get::<LayerOf>(card_e).unwrap().0, env);
    assert_eq!(
        differing_pixels(
            &image_bytes(&app, view),
            &headless_card_scene(0.0, 0.0, 1.0)
        ),
        0
    );
}

#[test]
fn a_layer_of_an_entity_that_is_no_environment_has_an_error_until_fixed() {
    let mut app = app();
    let (env, _, view) = spawn_environment(&mut app, 0.0, 1.0);
    let nothing = app.world_mut().spawn(Name::new("not an environment")).id();
    let stray = app
        .world_mut()
        .spawn((
            Name::new("stray"),
            IbrLayer::new(card(2.0, 5.0)),
            LayerOf(nothing),
        ))
        .id();
    app.update();
    let e = app
        .world()
        .get::<LayerError>(stray)
        .expect("an error")
        .to_string();
    assert!(
        e.contains(&nothing.to_string()) && e.contains("IbrEnvironment"),
        "{e}"
    );
    // The environment renders without it.
    let alone = image_bytes(&app, view);
    assert_eq!(
        differing_pixels(&alone, &headless_card_scene(0.0, 0.0, 1.0)),
        0
    );
    // Pointed at the environment, it joins it and the error is gone.
    app.world_mut().entity_mut(stray).insert(LayerOf(env));
    app.update();
    assert!(app.world().get::<LayerError>(stray).is_none());
    assert!(layer_id(&app, stray).is_some());
    assert!(differing_pixels(&image_bytes(&app, view), &alone) > 100);
}

#[test]
fn an_unattached_layer_joins_the_only_environment_else_a_default_one_not_a_named_one() {
    let mut app = app();
    let (env_a, _, view_a) = spawn_environment(&mut app, 0.0, 1.0);
    app.update();
    // With one environment in the app, an unattached layer joins it.
    let early = app
        .world_mut()
        .spawn((Name::new("early"), IbrLayer::new(card(2.0, 5.0))))
        .id();
    app.update();
    assert_eq!(app.world().get::<LayerOf>(early).unwrap().0, env_a);
    assert!(app.world().get::<DefaultEnvironment>(env_a).is_none());

    // Beside two environments, neither is the default: an unattached layer and view join a new
    // default environment, and neither named one sees them.
    let (env_b, _, view_b) = spawn_environment(&mut app, 2.0, 3.0);
    app.update();
    let before = |app: &App| {
        [(env_a, view_a), (env_b, view_b)]
            .map(|(env, view)| (generation(app, env), image_bytes(app, view)))
    };
    let named = before(&app);
    let stray = app
        .world_mut()
        .spawn((Name::new("stray"), IbrLayer::new(card(2.0, 7.0))))
        .id();
    let stray_view = app
        .world_mut()
        .spawn(IbrView::new(k(), W, H).with_settings(view_settings()))
        .id();
    app.update();
    let default = app.world().get::<LayerOf>(stray).unwrap().0;
    assert!(default != env_a && default != env_b);
    assert!(app.world().get::<DefaultEnvironment>(default).is_some());
    assert!(app.world().get::<IbrEnvironment>(default).is_some());
    assert_eq!(app.world().get::<ViewOf>(stray_view).unwrap().0, default);
    assert_eq!(
        app.world()
            .get::<EnvironmentLayers>(default)
            .unwrap()
            .to_vec(),
        vec![stray]
    );
    for env in [env_a, env_b] {
        let layers = app.world().get::<EnvironmentLayers>(env).unwrap();
        assert!(!layers.contains(&stray));
        let views = app.world().get::<EnvironmentViews>(env).unwrap();
        assert!(!views.contains(&stray_view));
    }
    // The named environments are untouched: no rebuild, the same pixels.
    assert_eq!(before(&app), named);
    // The layer that joined the only environment stays there.
    assert_eq!(app.world().get::<LayerOf>(early).unwrap().0, env_a);
}
