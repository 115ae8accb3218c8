//! Views: several at once, the hole overlay, the image at spawn, diagnostics, reflection, user
//! images, providers, inactive and unchanged views.

use super::support::*;

#[test]
fn two_views_render_at_once() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    app.world_mut().spawn((
        Name::new("card"),
        IbrLayer::new(card(2.5, 1.0)),
        Transform::IDENTITY,
    ));
    // A stereo pair 6.25 cm apart; the right one fills interlayer holes by inverse mapping and
    // the left one by the direct method.
    let left = spawn_view(&mut app, Transform::from_xyz(-0.03125, 0.0, 0.0));
    let right = app
        .world_mut()
        .spawn((
            IbrView::new(k(), W, H).with_settings(ViewSettings {
                interlayer: InterlayerFill::Inverse,
                ..view_settings()
            }),
            Transform::from_xyz(0.03125, 0.0, 0.0),
        ))
        .id();
    let direct = app
        .world_mut()
        .spawn((
            IbrView::new(k(), W, H).with_settings(ViewSettings {
                method: RenderMethod::Direct,
                ..view_settings()
            }),
            Transform::from_xyz(-0.03125, 0.0, 0.0),
        ))
        .id();
    app.update();

    let mut env = Environment::new("plane", background()).unwrap();
    env.add_layer("card", card(2.5, 1.0), Placement::IDENTITY)
        .unwrap();
    let cam = |x: f64| {
        vision::Camera::new(
            k(),
            Pose::from_center(DMat3::IDENTITY, DVec3::new(x, 0.0, 0.0)),
        )
    };
    let s = |v: Entity| app.world().get::<IbrView>(v).unwrap().settings;
    let want_left = headless(&mut env, &cam(-0.03125), &s(left));
    let want_right = headless(&mut env, &cam(0.03125), &s(right));
    let want_direct = headless(&mut env, &cam(-0.03125), &s(direct));
    assert_eq!(differing_pixels(&image_bytes(&app, left), &want_left), 0);
    assert_eq!(differing_pixels(&image_bytes(&app, right), &want_right), 0);
    assert_eq!(
        differing_pixels(&image_bytes(&app, direct), &want_direct),
        0
    );
    // The two eyes see different pictures (the plane shifts by 1 px, the card by 2).
    assert!(differing_pixels(&want_left, &want_right) > (W * H) as usize / 2);
    let handles: Vec<_> = [left, right, direct]
        .iter()
        .map(|&v| app.world().get::<IbrViewImage>(v).unwrap().0.clone())
        .collect();
    assert!(handles[0] != handles[1] && handles[1] != handles[2] && handles[0] != handles[2]);
    // Bevy's placeholder image (what the default handle shows) is left alone.
    let placeholder = app
        .world()
        .resource::<Assets<Image>>()
        .get(&Handle::default());
    assert!(placeholder.is_none_or(|img| img.width() == 1));
    let st = stats(&app);
    assert_eq!(st.frame.views, 3);
    assert_eq!(st.views.len(), 3);
    assert!(st.views.iter().all(|v| v.ok));
}

#[test]
fn hole_overlay_paints_hole_kinds() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    app.world_mut().spawn((
        Name::new("card"),
        IbrLayer::new(card(1.5, 1.0)),
        Transform::IDENTITY,
    ));
    // Far to the side: the card uncovers the plane (interlayer holes) and the view sees past the
    // references' border (exterior holes).
    let view = app
        .world_mut()
        .spawn((
            IbrView {
                overlay: ViewOverlay::Holes,
                ..IbrView::new(k(), W, H)
            },
            Transform::from_xyz(-0.4, 0.0, 0.0),
        ))
        .id();
    app.update();
    let out = app.world().get::<IbrViewOutput>(view).unwrap();
    let r = out.rendered().unwrap();
    let want = r.holes.to_rgba(&r.frame);
    assert_eq!(image_bytes(&app, view), want);
    let holes = stats(&app).frame.holes;
    assert!(holes.exterior > 0 && holes.interlayer > 0, "{holes:?}");
    assert_eq!(holes, out.stats.render.holes);
}

#[test]
fn views_have_their_image_at_spawn_and_frame_work_reaches_bevy_diagnostics() {
    let mut app = app();
    // Spawned without an image, before any update: the view already has its own image, of its
    // size, in its background colour.
    let view = app
        .world_mut()
        .spawn((
            IbrView {
                background: [9, 8, 7, 255],
                overlay: ViewOverlay::Holes,
                ..IbrView::new(k(), W, H)
            },
            Transform::from_xyz(-0.4, 0.0, 0.0),
        ))
        .id();
    let handle = app.world().get::<IbrViewImage>(view).unwrap().0.clone();
    assert_ne!(handle.id(), bevy::asset::AssetId::default());
    let img = app
        .world()
        .resource::<Assets<Image>>()
        .get(&handle)
        .unwrap();
    assert_eq!((img.width(), img.height()), (W, H));
    let data = img.data.as_ref().unwrap();
    assert!(data.chunks_exact(4).all(|p| p == [9, 8, 7, 255]));
    let other = spawn_view(&mut app, Transform::IDENTITY);
    assert_ne!(app.world().get::<IbrViewImage>(other).unwrap().0, handle);

    // Far to the side of a card: interlayer and exterior holes.
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    app.world_mut().spawn((
        Name::new("card"),
        IbrLayer::new(card(1.5, 1.0)),
        Transform::IDENTITY,
    ));
    app.update();
    // The first render wrote into that image.
    assert_eq!(app.world().get::<IbrViewImage>(view).unwrap().0, handle);
    let out = app
        .world()
        .get::<IbrViewOutput>(view)
        .unwrap()
        .rendered()
        .unwrap();
    assert_eq!(image_bytes(&app, view), out.holes.to_rgba(&out.frame));

    // Bevy's diagnostics hold this frame's times and hole counts: IbrStats' sums over the views.
    let frame = stats(&app).frame;
    assert!(frame.holes.interlayer > 0 && frame.holes.exterior > 0);
    let ms = |d: Duration| d.as_secs_f64() * 1000.0;
    fn latest(app: &App, path: &bevy::diagnostic::DiagnosticPath) -> (Option<f64>, usize) {
        let store = app.world().resource::<bevy::diagnostic::DiagnosticsStore>();
        let d = store.get(path).unwrap();
        (d.measurement().map(|m| m.value), d.history_len())
    }
    let want = [
        (IbrStatsPlugin::RENDER_TIME, ms(frame.render)),
        (IbrStatsPlugin::UPLOAD_TIME, ms(frame.upload)),
        (IbrStatsPlugin::REBUILD_TIME, ms(frame.rebuild)),
        (
            IbrStatsPlugin::INTRALAYER_HOLES,
            frame.holes.intralayer as f64,
        ),
        (
            IbrStatsPlugin::INTERLAYER_HOLES,
            frame.holes.interlayer as f64,
        ),
        (IbrStatsPlugin::EXTERIOR_HOLES, frame.holes.exterior as f64),
    ];
    for (path, value) in &want {
        assert_eq!(latest(&app, path), (Some(*value), 1), "{path}");
    }
    // A frame that renders but rebuilds nothing adds a render time and no rebuild time.
    app.update();
    assert_eq!(stats(&app).frame.rebuild, Duration::ZERO);
    assert_eq!(latest(&app, &IbrStatsPlugin::RENDER_TIME).1, 2);
    assert_eq!(latest(&app, &IbrStatsPlugin::REBUILD_TIME).1, 1);
}

#[test]
fn plugin_types_are_registered_for_reflection() {
    use bevy::ecs::reflect::{ReflectComponent, ReflectResource};
    use bevy::reflect::{GetPath, ReflectSerialize};
    use std::any::TypeId;

    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let view = spawn_view(&mut app, Transform::IDENTITY);
    app.update();
    assert_eq!(stats(&app).frame.views, 1);
    let registry = app.world().resource::<AppTypeRegistry>().clone();
    let registry = registry.read();
    for (id, name) in [
        (TypeId::of::<IbrLayer>(), "IbrLayer"),
        (TypeId::of::<ReferenceIndex>(), "ReferenceIndex"),
        (TypeId::of::<Background>(), "Background"),
        (TypeId::of::<LayerError>(), "LayerError"),
        (TypeId::of::<IbrLayerId>(), "IbrLayerId"),
        (TypeId::of::<IbrView>(), "IbrView"),
        (TypeId::of::<IbrViewImage>(), "IbrViewImage"),
        (TypeId::of::<IbrViewOutput>(), "IbrViewOutput"),
        (TypeId::of::<IbrRegistration>(), "IbrRegistration"),
        (TypeId::of::<IbrScene>(), "IbrScene"),
        (TypeId::of::<IbrSceneSpawned>(), "IbrSceneSpawned"),
        (TypeId::of::<VideoPlayback>(), "VideoPlayback"),
        (TypeId::of::<IbrEnvironment>(), "IbrEnvironment"),
        (TypeId::of::<LayerOf>(), "LayerOf"),
        (TypeId::of::<EnvironmentLayers>(), "EnvironmentLayers"),
        (TypeId::of::<ViewOf>(), "ViewOf"),
        (TypeId::of::<EnvironmentViews>(), "EnvironmentViews"),
        (TypeId::of::<DefaultEnvironment>(), "DefaultEnvironment"),
    ] {
        assert!(
            registry.get_type_data::<ReflectComponent>(id).is_some(),
            "{name}"
        );
    }
    assert!(
        registry
            .get_type_data::<ReflectResource>(TypeId::of::<IbrStats>())
            .is_some()
    );
    // The core settings a view carries reflect as values that serialize.
    for id in [TypeId::of::<ViewSettings>(), TypeId::of::<Intrinsics>()] {
        assert!(registry.get_type_data::<ReflectSerialize>(id).is_some());
    }

    // A view read and edited through reflection, as an inspector does: the plugin sees the edit.
    let reflect_view = registry
        .get_type_data::<ReflectComponent>(TypeId::of::<IbrView>())
        .unwrap()
        .clone();
    drop(registry);
    let width = reflect_view
        .reflect(app.world().entity(view))
        .unwrap()
        .reflect_path("width")
        .unwrap()
        .try_downcast_ref::<u32>()
        .copied();
    assert_eq!(width, Some(W));
    {
        let mut entity = app.world_mut().entity_mut(view);
        let mut v = reflect_view.reflect_mut(&mut entity).unwrap();
        *v.reflect_path_mut("active")
            .unwrap()
            .try_downcast_mut::<bool>()
            .unwrap() = false;
    }
    assert!(!app.world().get::<IbrView>(view).unwrap().active);
    app.update();
    assert_eq!(stats(&app).frame.views, 0);
}

#[test]
fn user_images_are_written_in_place_and_resized() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let handle = app
        .world_mut()
        .resource_mut::<Assets<Image>>()
        .add(new_view_image(8, 8, [1, 2, 3, 4]));
    let view = app
        .world_mut()
        .spawn((
            IbrView::new(k(), W, H),
            Transform::IDENTITY,
            IbrViewImage(handle.clone()),
        ))
        .id();
    app.update();
    assert_eq!(app.world().get::<IbrViewImage>(view).unwrap().0, handle);
    let images = app.world().resource::<Assets<Image>>();
    let img = images.get(&handle).unwrap();
    assert_eq!((img.width(), img.height()), (W, H));
    let ptr = img.data.as_ref().unwrap().as_ptr();
    // The identity view is the background's first reference view.
    let mut env = Environment::new("plane", background()).unwrap();
    let want = headless(
        &mut env,
        &vision::Camera::new(k(), Pose::IDENTITY),
        &view_settings(),
    );
    assert_eq!(differing_pixels(img.data.as_ref().unwrap(), &want), 0);
    // Later frames write into the same buffer.
    app.world_mut()
        .get_mut::<Transform>(view)
        .unwrap()
        .translation
        .y = 0.01;
    app.update();
    let images = app.world().resource::<Assets<Image>>();
    assert_eq!(
        images.get(&handle).unwrap().data.as_ref().unwrap().as_ptr(),
        ptr
    );
}

#[test]
fn providers_and_inactive_views() {
    #[derive(Debug)]
    struct Depths;
    impl SourceProvider for Depths {
        fn count(&self) -> usize {
            4
        }
        fn source(&self, index: usize) -> bevy_layered_ibr::error::Result<LayerSource> {
            if index == 3 {
                return Err(bevy_layered_ibr::error::IbrError::Invalid(
                    "frame 3 is corrupt".into(),
                ));
            }
            Ok(card(2.0 + index as f64, index as f64))
        }
    }
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let layer = app
        .world_mut()
        .spawn((
            Name::new("provided"),
            IbrLayer::provided(Arc::new(Depths)),
            ReferenceIndex(1),
        ))
        .id();
    let view = spawn_view(&mut app, Transform::IDENTITY);
    app.update();
    let mut env = Environment::new("plane", background()).unwrap();
    env.add_layer("provided", card(3.0, 1.0), Placement::IDENTITY)
        .unwrap();
    let want = headless(
        &mut env,
        &vision::Camera::new(k(), Pose::IDENTITY),
        &view_settings(),
    );
    assert_eq!(differing_pixels(&image_bytes(&app, view), &want), 0);
    app.world_mut().get_mut::<ReferenceIndex>(layer).unwrap().0 = 3;
    app.update();
    let e = app.world().get::<LayerError>(layer).unwrap().to_string();
    assert!(e.contains("corrupt"), "{e}");

    // An inactive view keeps its last image and is not counted.
    app.world_mut().get_mut::<IbrView>(view).unwrap().active = false;
    let before = image_bytes(&app, view);
    app.world_mut()
        .get_mut::<Transform>(view)
        .unwrap()
        .translation
        .x = 0.3;
    app.update();
    assert_eq!(image_bytes(&app, view), before);
    assert_eq!(stats(&app).frame.views, 0);
}

#[test]
fn an_unchanged_view_is_neither_rendered_nor_written_again() {
    let mut app = app();
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let view = spawn_view(&mut app, Transform::from_xyz(0.0625, 0.03125, -0.25));
    app.update();
    let rendered = image_bytes(&app, view);
    let out = app.world().get::<IbrViewOutput>(view).unwrap();
    assert!(!out.stats.reused);

    // Paint over the image behind the plugin's back: a frame that changed nothing leaves it
    // alone (no render, no write, so no upload), which this marker shows.
    let handle = app.world().get::<IbrViewImage>(view).unwrap().0.clone();
    let marker = vec![7u8; rendered.len()];
    app.world_mut()
        .resource_mut::<Assets<Image>>()
        .get_mut(&handle)
        .unwrap()
        .data = Some(marker.clone());
    app.update();
    assert!(app.world().get::<IbrViewOutput>(view).unwrap().stats.reused);
    assert_eq!(image_bytes(&app, view), marker);

    // A change to the view (here its overlay, which the renderer does not see) writes it again.
    app.world_mut().get_mut::<IbrView>(view).unwrap().overlay = ViewOverlay::Off;
    app.update();
    assert_eq!(image_bytes(&app, view), rendered);

    // So does a moved camera, which renders again.
    app.world_mut()
        .resource_mut::<Assets<Image>>()
        .get_mut(&handle)
        .unwrap()
        .data = Some(marker.clone());
    app.world_mut()
        .get_mut::<Transform>(view)
        .unwrap()
        .translation
        .x = -0.125;
    app.update();
    assert!(!app.world().get::<IbrViewOutput>(view).unwrap().stats.reused);
    let moved = image_bytes(&app, view);
    assert_ne!(moved, marker);
    assert_ne!(moved, rendered);
}

/// What a system between `RenderViews` and `Upload` saw: whether the view had rendered, and
/// whether its image already held that render.
#[derive(Resource, Default)]
struct BetweenStages(Vec<(bool, bool)>);

fn between_render_and_upload(
    views: Query<(&IbrViewOutput, &IbrViewImage)>,
    images: Res<Assets<Image>>,
    mut seen: ResMut<BetweenStages>,
) {
    for (output, image) in &views {
        let rendered = output.rendered();
        let written = match (rendered, images.get(&image.0).and_then(|i| i.data.as_ref())) {
            (Some(r), Some(bytes)) => r.frame.to_rgba8([0, 0, 0, 255]) == *bytes,
            _ => false,
        };
        seen.0.push((rendered.is_some(), written));
    }
}

#[test]
fn a_system_between_render_and_upload_sees_the_frame_before_the_image_has_it() {
    let mut app = app();
    app.init_resource::<BetweenStages>().add_systems(
        PostUpdate,
        between_render_and_upload
            .after(IbrSystems::RenderViews)
            .before(IbrSystems::Upload),
    );
    app.world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background));
    let view = spawn_view(&mut app, Transform::from_xyz(0.0625, 0.0, 0.0));
    app.update();
    // The frame is rendered, and the image still shows the background colour it got at spawn.
    assert_eq!(
        app.world().resource::<BetweenStages>().0,
        vec![(true, false)]
    );
    // After the upload stage the image holds exactly that frame.
    let out = app.world().get::<IbrViewOutput>(view).unwrap();
    let want = out.rendered().unwrap().frame.to_rgba8([0, 0, 0, 255]);
    assert_eq!(differing_pixels(&image_bytes(&app, view), &want), 0);
    assert!(stats(&app).views[0].upload > Duration::ZERO);
}

/// The `ViewFailed` events an observer saw: the view and the error's text.
#[derive(Resource, Default)]
struct Failures(Vec<(Entity, String)>);

#[test]
fn a_failing_view_triggers_view_failed_once_per_new_error() {
    let mut app = app();
    app.init_resource::<Failures>().add_observer(
        |failed: On<ViewFailed>, mut seen: ResMut<Failures>| {
            seen.0.push((failed.entity, failed.error.to_string()));
        },
    );
    let failures = |app: &App| app.world().resource::<Failures>().0.clone();
    let error = |app: &App, view: Entity| {
        let output = app.world().get::<IbrViewOutput>(view).unwrap();
        output.error.as_ref().map(|e| e.to_string())
    };
    // A view of an entity that is no environment fails in every frame, with the same error: one
    // event, carrying the error the view keeps.
    let nothing = app.world_mut().spawn(Name::new("not an environment")).id();
    let view = app
        .world_mut()
        .spawn((
            IbrView::new(k(), W, H).with_settings(view_settings()),
            ViewOf(nothing),
        ))
        .id();
    for _ in 0..3 {
        app.update();
    }
    let first = error(&app, view).expect("the view fails");
    assert!(first.contains("IbrEnvironment"), "{first}");
    assert_eq!(failures(&app), vec![(view, first.clone())]);

    // Pointed at an environment with a background, it renders: no error, no event.
    let plane = app
        .world_mut()
        .spawn((Name::new("plane"), IbrLayer::new(background()), Background))
        .id();
    app.update();
    let env = app.world().get::<LayerOf>(plane).unwrap().0;
    app.world_mut().entity_mut(view).insert(ViewOf(env));
    app.update();
    app.update();
    assert_eq!(error(&app, view), None);
    let output = app.world().get::<IbrViewOutput>(view).unwrap();
    assert!(output.rendered().is_some());
    assert_eq!(failures(&app).len(), 1);

    // A camera it cannot place (a NaN position) is a new error: one more event, with it.
    app.world_mut()
        .get_mut::<Transform>(view)
        .unwrap()
        .translation
        .x = f32::NAN;
    for _ in 0..3 {
        app.update();
    }
    let second = error(&app, view).expect("the view fails again");
    assert_ne!(second, first);
    assert_eq!(failures(&app), vec![(view, first), (view, second)]);
}
