//! Layer entities: change-driven rebuilds, pixels against the library's own headless render,
//! placements, reference indices, error isolation, background problems.

use super::support::*;

#[test]
fn composite_is_rebuilt_only_for_changed_layers() {
    let mut app = app();
    let bg = app
        .world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background))
        .id();
    let front = app
        .world_mut()
        .spawn((
            Name::new("card"),
            IbrLayer::new(card(2.5, 1.0)),
            Transform::IDENTITY,
        ))
        .id();
    let side = app
        .world_mut()
        .spawn((
            Name::new("side card"),
            IbrLayer::new(card(3.0, 2.0)),
            Transform::from_xyz(-0.6, 0.3, 0.0),
        ))
        .id();
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 1);
    assert_eq!(
        (draws(&app, bg), draws(&app, front), draws(&app, side)),
        (1, 1, 1)
    );

    // Nothing changed: no redraw, no merge.
    for _ in 0..3 {
        app.update();
    }
    assert_eq!(stats(&app).composite_rebuilds, 1);
    assert_eq!(stats(&app).layer_draws, 3);

    // Written but equal: change detection fires, the placement is the same, nothing is drawn.
    app.world_mut()
        .get_mut::<Transform>(front)
        .unwrap()
        .set_changed();
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 1);
    assert_eq!(draws(&app, front), 1);

    // One layer moves: only it is redrawn.
    app.world_mut()
        .get_mut::<Transform>(front)
        .unwrap()
        .translation
        .x = 0.25;
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 2);
    assert_eq!(stats(&app).last_rebuild.redrawn, 1);
    assert_eq!(
        (draws(&app, bg), draws(&app, front), draws(&app, side)),
        (1, 2, 1)
    );

    // A layer is added: only it is drawn.
    let third = app
        .world_mut()
        .spawn((
            Name::new("third"),
            IbrLayer::new(card(4.0, 3.0)),
            Transform::from_xyz(0.5, -0.4, 0.0),
        ))
        .id();
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 3);
    assert_eq!(draws(&app, third), 1);
    assert_eq!(
        (draws(&app, bg), draws(&app, front), draws(&app, side)),
        (1, 2, 1)
    );

    // A layer is removed: the composite is merged again without redrawing anyone.
    let side_id = layer_id(&app, side).unwrap();
    app.world_mut().despawn(side);
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 4);
    assert_eq!(stats(&app).last_rebuild.redrawn, 0);
    let env = ibr_env(&app).environment().unwrap();
    assert!(!env.layer_ids().contains(&side_id));
    assert!(
        env.composite()
            .views
            .iter()
            .all(|v| !v.frame.layer.contains(&side_id))
    );
    assert_eq!(
        (draws(&app, bg), draws(&app, front), draws(&app, third)),
        (1, 2, 1)
    );
    // Removal is seen once: later frames do nothing.
    app.update();
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 4);

    // Removing the component (not the entity) removes the layer too.
    app.world_mut().entity_mut(third).remove::<IbrLayer>();
    app.update();
    assert_eq!(stats(&app).composite_rebuilds, 5);
    assert!(app.world().get::<IbrLayerId>(third).is_none());
    assert_eq!(ibr_env(&app).environment().unwrap().layer_ids().len(), 2);
}

#[test]
fn view_pixels_equal_the_headless_render() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    // Bevy axes: right 0.25, up 0.125, toward the viewer 0.5 (dyadic: exact in f32).
    let card_transform = Transform::from_xyz(0.25, 0.125, 0.5);
    let card_e = app
        .world_mut()
        .spawn((
            Name::new("card"),
            IbrLayer::new(card(2.5, 1.0)),
            card_transform,
        ))
        .id();
    // The view: right 0.0625, up 0.03125, forward 0.25.
    let view = spawn_view(&mut app, Transform::from_xyz(0.0625, 0.03125, -0.25));
    app.update();

    // The same scene built with the library alone, in vision axes (y down, z forward).
    let mut env = Environment::new("plane", background()).unwrap();
    env.add_layer(
        "card",
        card(2.5, 1.0),
        Placement {
            translation: DVec3::new(0.25, -0.125, -0.5),
            ..Placement::IDENTITY
        },
    )
    .unwrap();
    let camera = vision::Camera::new(
        k(),
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.0625, -0.03125, 0.25)),
    );
    let want = headless(&mut env, &camera, &view_settings());
    let got = image_bytes(&app, view);
    assert_eq!(differing_pixels(&got, &want), 0);
    // The render really shows both layers and moved: the card covers pixels, the view is not
    // the reference image.
    let out = app.world().get::<IbrViewOutput>(view).unwrap();
    let frame = &out.rendered().unwrap().frame;
    let card_id = app.world().get::<IbrLayerId>(card_e).unwrap().0;
    assert_eq!(ibr_env(&app).entity(card_id), Some(card_e));
    assert!(frame.layer.iter().filter(|&&l| l == card_id).count() > 300);
    assert!(out.error.is_none());

    // Every frame is rendered again; a moved view changes the image in place.
    let handle = app.world().get::<IbrViewImage>(view).unwrap().0.clone();
    app.world_mut()
        .get_mut::<Transform>(view)
        .unwrap()
        .translation
        .x = -0.125;
    app.update();
    let camera = vision::Camera::new(
        k(),
        Pose::from_center(DMat3::IDENTITY, DVec3::new(-0.125, -0.03125, 0.25)),
    );
    let want = headless(&mut env, &camera, &view_settings());
    assert_eq!(app.world().get::<IbrViewImage>(view).unwrap().0, handle);
    assert_eq!(differing_pixels(&image_bytes(&app, view), &want), 0);
    assert_eq!(stats(&app).frame.views, 1);
}

#[test]
fn rotated_and_scaled_layers_match_the_library() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let t = Transform {
        translation: Vec3::new(0.1, -0.05, 0.3),
        rotation: Quat::from_rotation_y(0.2) * Quat::from_rotation_x(-0.1),
        scale: Vec3::splat(1.2),
    };
    app.world_mut()
        .spawn((Name::new("card"), IbrLayer::new(card(2.5, 1.0)), t));
    let view_t = Transform::from_xyz(0.05, 0.0, 0.0).with_rotation(Quat::from_rotation_y(0.03));
    let view = spawn_view(&mut app, view_t);
    app.update();

    // The axis change is a half turn about x: a Bevy turn about +y is a vision turn about +y by
    // the opposite angle, a turn about +x stays as it is; the translation flips y and z.
    let rotation = DMat3::from_rotation_y(-0.2) * DMat3::from_rotation_x(-0.1);
    let mut env = Environment::new("plane", background()).unwrap();
    env.add_layer(
        "card",
        card(2.5, 1.0),
        Placement {
            rotation,
            translation: DVec3::new(0.1, 0.05, -0.3),
            scale: 1.2,
        },
    )
    .unwrap();
    let camera = vision::Camera::new(
        k(),
        Pose::from_center(DMat3::from_rotation_y(-0.03), DVec3::new(0.05, 0.0, 0.0)),
    );
    let want = headless(&mut env, &camera, &view_settings());
    let got = image_bytes(&app, view);
    // f32 transforms against f64 rotations: a handful of edge pixels may round differently.
    let n = differing_pixels(&got, &want);
    assert!(n <= 6, "{n} pixels differ");
}

#[test]
fn reference_index_selects_the_source() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let frames = vec![card(2.5, 1.0), card(2.0, 5.0), card(3.5, 9.0)];
    let layer = app
        .world_mut()
        .spawn((
            Name::new("video"),
            IbrLayer::indexed(frames.clone()),
            ReferenceIndex(0),
        ))
        .id();
    let view = spawn_view(&mut app, Transform::from_xyz(0.0625, 0.0, 0.0));
    app.update();
    let camera = vision::Camera::new(
        k(),
        Pose::from_center(DMat3::IDENTITY, DVec3::new(0.0625, 0.0, 0.0)),
    );
    let render_with = |i: usize| {
        let mut env = Environment::new("plane", background()).unwrap();
        env.add_layer("video", frames[i].clone(), Placement::IDENTITY)
            .unwrap();
        headless(&mut env, &camera, &view_settings())
    };
    assert_eq!(
        differing_pixels(&image_bytes(&app, view), &render_with(0)),
        0
    );

    app.world_mut().get_mut::<ReferenceIndex>(layer).unwrap().0 = 2;
    app.update();
    assert_eq!(draws(&app, layer), 2);
    assert_eq!(stats(&app).last_rebuild.redrawn, 1);
    assert_eq!(
        differing_pixels(&image_bytes(&app, view), &render_with(2)),
        0
    );

    // Out of range: the layer fails and drops out, the rest renders; back in range it returns.
    app.world_mut().get_mut::<ReferenceIndex>(layer).unwrap().0 = 3;
    app.update();
    let e = &app.world().get::<LayerError>(layer).unwrap().0;
    assert!(
        matches!(**e, IbrError::IndexOutOfRange { index: 3, len, .. } if len == frames.len()),
        "{e}"
    );
    let mut bg_only = Environment::new("plane", background()).unwrap();
    let want = headless(&mut bg_only, &camera, &view_settings());
    assert_eq!(differing_pixels(&image_bytes(&app, view), &want), 0);
    app.world_mut().get_mut::<ReferenceIndex>(layer).unwrap().0 = 1;
    app.update();
    assert!(app.world().get::<LayerError>(layer).is_none());
    assert_eq!(
        differing_pixels(&image_bytes(&app, view), &render_with(1)),
        0
    );
}

#[test]
fn a_failing_layer_gets_an_error_and_the_others_render() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let good = app
        .world_mut()
        .spawn((
            Name::new("card"),
            IbrLayer::new(card(2.5, 1.0)),
            Transform::IDENTITY,
        ))
        .id();
    // Behind the reference cameras: drawing it fails inside the environment.
    let behind = app
        .world_mut()
        .spawn((
            Name::new("behind"),
            IbrLayer::new(card(2.0, 4.0)),
            Transform::from_xyz(0.0, 0.0, 10.0),
        ))
        .id();
    // Not a similarity: rejected before it reaches the environment.
    let squashed = app
        .world_mut()
        .spawn((
            Name::new("squashed"),
            IbrLayer::new(card(3.0, 6.0)),
            Transform::from_scale(Vec3::new(1.0, 0.5, 1.0)),
        ))
        .id();
    // NaN pose.
    let nan = app
        .world_mut()
        .spawn((
            Name::new("nan"),
            IbrLayer::new(card(3.0, 7.0)),
            Transform::from_xyz(f32::NAN, 0.0, 0.0),
        ))
        .id();
    // A source with no view at all.
    let empty = app
        .world_mut()
        .spawn((
            Name::new("empty"),
            IbrLayer::new(LayerSource::views(vec![])),
        ))
        .id();
    let view = spawn_view(&mut app, Transform::IDENTITY);
    app.update();
    for e in [behind, squashed, nan, empty] {
        assert!(
            app.world().get::<LayerError>(e).is_some(),
            "{e} has no error"
        );
    }
    assert!(app.world().get::<LayerError>(good).is_none());
    let e = app.world().get::<LayerError>(behind).unwrap().to_string();
    assert!(e.contains("behind"), "{e}");
    assert!(
        app.world()
            .get::<LayerError>(squashed)
            .unwrap()
            .to_string()
            .contains("uniform")
    );

    let mut env = Environment::new("plane", background()).unwrap();
    env.add_layer("card", card(2.5, 1.0), Placement::IDENTITY)
        .unwrap();
    let camera = vision::Camera::new(k(), Pose::IDENTITY);
    let want = headless(&mut env, &camera, &view_settings());
    assert_eq!(differing_pixels(&image_bytes(&app, view), &want), 0);

    // Repaired layers lose their error and are drawn.
    app.world_mut()
        .get_mut::<Transform>(behind)
        .unwrap()
        .translation = Vec3::new(-0.5, 0.0, 1.0);
    *app.world_mut().get_mut::<Transform>(squashed).unwrap() = Transform::from_xyz(0.5, 0.4, 0.0);
    app.update();
    assert!(app.world().get::<LayerError>(behind).is_none());
    assert!(app.world().get::<LayerError>(squashed).is_none());
    assert!(app.world().get::<LayerError>(nan).is_some());
    assert_eq!(draws(&app, behind), 2);
    assert_eq!(draws(&app, squashed), 1);
}

#[test]
fn background_problems_do_not_panic() {
    let mut app = app();
    let view = spawn_view(&mut app, Transform::IDENTITY);
    // Layers but no background: the view shows its background colour and reports why.
    let card_e = app
        .world_mut()
        .spawn((Name::new("card"), IbrLayer::new(card(2.5, 1.0))))
        .id();
    app.update();
    let bytes = image_bytes(&app, view);
    assert!(bytes.chunks_exact(4).all(|p| p == [0, 0, 0, 255]));
    assert!(
        app.world()
            .get::<IbrViewOutput>(view)
            .unwrap()
            .error
            .is_some()
    );

    // A background arrives: everything is drawn.
    let bg = app
        .world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background))
        .id();
    app.update();
    assert!(
        app.world()
            .get::<IbrViewOutput>(view)
            .unwrap()
            .error
            .is_none()
    );
    assert_eq!(draws(&app, card_e), 1);

    // A second background is refused; the first stays.
    let second = app
        .world_mut()
        .spawn((
            Name::new("plane 2"),
            IbrLayer::new(background()),
            Background,
        ))
        .id();
    app.update();
    let e = &app.world().get::<LayerError>(second).unwrap().0;
    assert!(matches!(**e, IbrError::SecondBackground), "{e}");
    assert_eq!(ibr_env(&app).background(), Some(bg));
    // When it loses the marker it becomes an ordinary layer.
    app.world_mut().entity_mut(second).remove::<Background>();
    app.update();
    assert!(app.world().get::<LayerError>(second).is_none());
    assert!(layer_id(&app, second).is_some());

    // A background whose source is bad: error on it, views show their background colour.
    app.world_mut().get_mut::<IbrLayer>(bg).unwrap().source =
        IbrSource::Single(LayerSource::views(vec![]));
    // `second` must not take over while `bg` still carries the marker.
    app.update();
    assert!(app.world().get::<LayerError>(bg).is_some());
    assert!(ibr_env(&app).environment().is_none());
    let bytes = image_bytes(&app, view);
    assert!(bytes.chunks_exact(4).all(|p| p == [0, 0, 0, 255]));

    // Despawning the background: the layers wait; a new one brings them back.
    app.world_mut().despawn(bg);
    app.update();
    assert!(ibr_env(&app).environment().is_none());
    app.world_mut().entity_mut(second).insert(Background);
    app.update();
    assert_eq!(ibr_env(&app).background(), Some(second));
    assert_eq!(draws(&app, card_e), 1);
    assert!(
        app.world()
            .get::<IbrViewOutput>(view)
            .unwrap()
            .error
            .is_none()
    );
}
