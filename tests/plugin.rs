//! The plugin's systems under `MinimalPlugins`, no window: change-driven rebuilds, pixels against
//! the library's own headless render, error isolation, several views, scene assets, photographs
//! layers registered in the background.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use bevy::asset::AssetPlugin;
use bevy::image::ImagePlugin;
use bevy::prelude::*;
use bevy_layered_ibr::composite::Environment;
use bevy_layered_ibr::frame::{Frame, NO_LAYER, ReferenceView};
use bevy_layered_ibr::plugin::*;
use bevy_layered_ibr::prelude::*;
use bevy_layered_ibr::registration::{CacheStatus, Stage};
use bevy_layered_ibr::view::EnvironmentRenderer;
use bevy_layered_ibr::vision;
use glam::{DMat3, DVec2, DVec3};

const W: u32 = 96;
const H: u32 = 64;

fn k() -> Intrinsics {
    Intrinsics::new(80.0, DVec2::new(W as f64 / 2.0, H as f64 / 2.0))
}

/// A textured colour as a function of a world point (so every view of a surface agrees).
fn texture(p: DVec3, seed: f64) -> [u8; 4] {
    let c = |a: f64| (127.5 + 127.0 * a.sin()).round() as u8;
    [
        c(9.0 * p.x + seed),
        c(11.0 * p.y + 2.0 * seed),
        c(5.0 * (p.x + p.y) + 3.0 * seed),
        255,
    ]
}

/// The fronto-parallel plane z = `depth` seen by `camera` (which looks along +z, no rotation).
fn plane_view(camera: vision::Camera, depth: f64, seed: f64) -> ReferenceView {
    let mut f = Frame::new(W, H).unwrap();
    let c = camera.center();
    for y in 0..H {
        for x in 0..W {
            let i = f.index(x, y);
            let z = depth - c.z;
            let world = camera.back_project(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), z);
            f.color[i] = texture(world, seed);
            f.depth[i] = z as f32;
            f.layer[i] = 0;
        }
    }
    ReferenceView::new(camera, f).unwrap()
}

/// The background: a plane at depth 5 seen from the origin and from 0.2 to the right.
fn background() -> LayerSource {
    let right = vision::Camera::new(k(), Pose::new(DMat3::IDENTITY, DVec3::new(-0.2, 0.0, 0.0)));
    LayerSource::views(vec![
        plane_view(vision::Camera::new(k(), Pose::IDENTITY), 5.0, 0.0),
        plane_view(right, 5.0, 0.0),
    ])
}

/// A square card at depth `depth` in front of the middle of the view, in its own frame.
fn card(depth: f64, seed: f64) -> LayerSource {
    let camera = vision::Camera::new(k(), Pose::IDENTITY);
    let mut f = Frame::new(W, H).unwrap();
    for y in 20..44 {
        for x in 36..60 {
            let i = f.index(x, y);
            let world = camera.back_project(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), depth);
            f.color[i] = texture(world, seed);
            f.depth[i] = depth as f32;
            f.layer[i] = 0;
        }
    }
    LayerSource::views(vec![ReferenceView::new(camera, f).unwrap()])
}

fn app() -> App {
    // Bevy's default asset folder: these tests build their layers in code.
    testing::headless_app(AssetPlugin::default().file_path)
}

fn view_settings() -> ViewSettings {
    ViewSettings::default()
}

fn spawn_view(app: &mut App, transform: Transform) -> Entity {
    let view = IbrView::new(k(), W, H).with_settings(view_settings());
    app.world_mut().spawn((view, transform)).id()
}

fn image_bytes(app: &App, view: Entity) -> Vec<u8> {
    let handle = &app.world().get::<IbrViewImage>(view).unwrap().0;
    let images = app.world().resource::<Assets<Image>>();
    images.get(handle).unwrap().data.clone().unwrap()
}

/// The library's own render of `env` from `camera`, as the plugin writes it.
fn headless(env: &mut Environment, camera: &vision::Camera, settings: &ViewSettings) -> Vec<u8> {
    env.update();
    let mut r = EnvironmentRenderer::new();
    let out = r.render(env, camera, W, H, settings).unwrap();
    out.frame.to_rgba8([0, 0, 0, 255])
}

fn ibr_env(app: &App) -> &IbrEnvironment {
    testing::only_environment(app.world()).expect("the app has one environment")
}

fn layer_id(app: &App, layer: Entity) -> Option<u16> {
    app.world().get::<IbrLayerId>(layer).map(|id| id.0)
}

fn stats(app: &App) -> &IbrStats {
    app.world().resource::<IbrStats>()
}

fn draws(app: &App, layer: Entity) -> u64 {
    let id = layer_id(app, layer).expect("layer is in the environment");
    ibr_env(app).environment().unwrap().draw_count(id)
}

fn differing_pixels(a: &[u8], b: &[u8]) -> usize {
    assert_eq!(a.len(), b.len());
    a.chunks_exact(4)
        .zip(b.chunks_exact(4))
        .filter(|(p, q)| p != q)
        .count()
}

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

/// Loads a scene asset headless, waiting (bounded) for the asset task pool.
fn load_scene(app: &mut App, path: &str) -> (Entity, Handle<IbrSceneAsset>) {
    let spawned = testing::spawn_scene(app, path, Duration::from_secs(20)).unwrap();
    let scene = spawned.entity;
    // The event came with the layers in place: the scene entity's children, in order, or none
    // and the entity's error when the asset failed.
    let failed = app.world().get::<LayerError>(scene).is_some();
    assert_eq!(spawned.error.is_some(), failed);
    let children = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .map(|c| c.to_vec());
    assert_eq!(spawned.layers, children.unwrap_or_default());
    assert!(app.world().get::<IbrSceneSpawned>(scene).is_some());
    let handle = app.world().get::<IbrScene>(scene).unwrap().0.clone();
    (scene, handle)
}

fn scene_app() -> App {
    testing::headless_app(concat!(env!("CARGO_MANIFEST_DIR"), "/assets"))
}

/// A scene loaded as an asset and spawned renders exactly what the library builds from the file.
fn scene_matches_the_library(file: &str, size: (u32, u32), frame: u32) {
    let mut app = scene_app();
    let (scene, handle) = load_scene(&mut app, file);
    let asset = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .unwrap();
    let (view, transform) = asset.view(Some(size), frame).unwrap();
    let camera = asset.camera(Some(size), frame).unwrap();
    let settings = view.settings;
    let v = app.world_mut().spawn((view, transform)).id();
    app.update();

    // Loading and spawning drew every layer once, in one rebuild.
    let n = asset_layers(&app, &handle);
    assert_eq!(stats(&app).composite_rebuilds, 1);
    assert_eq!(stats(&app).layer_draws, n as u64);

    let path = format!("{}/assets/{file}", env!("CARGO_MANIFEST_DIR"));
    let desc = SceneDescription::load(&path).unwrap();
    let built = desc.build_environment().unwrap();
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    assert_eq!(children.len(), desc.layers.len());
    for (i, &child) in children.iter().enumerate() {
        let failed = built.failures.iter().any(|f| f.index == i);
        assert_eq!(
            app.world().get::<LayerError>(child).is_some(),
            failed,
            "layer {i}"
        );
        assert_eq!(layer_id(&app, child), built.layer_ids[i], "layer {i}");
    }
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(&built.environment, &camera, size.0, size.1, &settings)
        .unwrap();
    let want = out.frame.to_rgba8(desc.output_settings().background);
    // Layer poses pass through f32 `Transform`s: a few silhouette pixels may round the other way.
    let n = differing_pixels(&image_bytes(&app, v), &want);
    assert!(n <= (size.0 * size.1) as usize / 2000, "{n} pixels differ");
    // A real picture: most pixels covered.
    let covered = out.frame.layer.iter().filter(|&&l| l != NO_LAYER).count();
    assert!(covered > (size.0 * size.1) as usize * 9 / 10);
}

fn asset_layers(app: &App, handle: &Handle<IbrSceneAsset>) -> usize {
    let assets = app.world().resource::<Assets<IbrSceneAsset>>();
    assets.get(handle).unwrap().layers.len()
}

#[test]
fn motorcycle_scene_asset_renders_like_the_scene_file() {
    scene_matches_the_library("motorcycle.ron", (320, 240), 30);
}

#[test]
fn multilayer_scene_asset_renders_like_the_scene_file() {
    scene_matches_the_library("multilayer.ron", (400, 300), 13);
}

#[test]
fn a_scene_with_a_missing_file_keeps_its_other_layers() {
    let dir = std::env::temp_dir().join(format!("ibr-plugin-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/motorcycle");
    let text = format!(
        r#"(
    layers: [
        (
            name: "motorcycle",
            source: DepthImage(
                color: "{assets}/left.png",
                depth: (path: "{assets}/disp_left.pfm", kind: Disparity(baseline: 0.193001, doffs: 31.086)),
                intrinsics: (focal: 994.978, principal: (311.193, 254.877)),
            ),
        ),
        (
            name: "ghost",
            source: DepthImage(
                color: "does_not_exist.png",
                depth: (path: "neither.pfm"),
                intrinsics: (focal: 500.0, principal: (10.0, 10.0)),
            ),
            pose: (translation: (0.0, 0.0, -0.5)),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    );
    std::fs::write(dir.join("broken.ibr.ron"), text).unwrap();
    let mut app = App::new();
    // The background's absolute paths are allowed by naming their folder.
    let limits = bevy_layered_ibr::limits::Limits {
        files: bevy_layered_ibr::limits::FileAccess {
            roots: vec![assets.into()],
            absolute: false,
        },
        ..Default::default()
    };
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: dir.to_string_lossy().into_owned(),
            ..Default::default()
        },
        ImagePlugin::default(),
    ))
    .add_plugins(LayeredIbrPlugin {
        limits,
        ..Default::default()
    });
    app.update();
    let (scene, handle) = load_scene(&mut app, "broken.ibr.ron");
    let (view, transform) = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .unwrap()
        .view(Some((160, 120)), 0)
        .unwrap();
    let v = app.world_mut().spawn((view, transform)).id();
    app.update();
    app.update();
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    assert_eq!(children.len(), 2);
    assert!(app.world().get::<LayerError>(children[0]).is_none());
    let e = app
        .world()
        .get::<LayerError>(children[1])
        .unwrap()
        .to_string();
    assert!(e.contains("does_not_exist.png"), "{e}");
    let out = app.world().get::<IbrViewOutput>(v).unwrap();
    assert!(out.error.is_none());
    assert!(out.rendered().unwrap().frame.covered_count() > 160 * 120 / 2);
    // The scene is the environment: despawning it despawns its layers and its view.
    app.world_mut().despawn(scene);
    app.update();
    assert!(testing::only_environment(app.world()).is_none());
    for e in children.iter().chain([&v]) {
        assert!(app.world().get_entity(*e).is_err(), "{e} is despawned");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn image_assets_become_cut_out_layers() {
    use bevy::image::{CompressedImageFormats, ImageLoader};
    use bevy_layered_ibr::io::load_color;
    use bevy_layered_ibr::layer::cutout::CutOut;

    let mut app = scene_app();
    app.register_asset_loader(ImageLoader::new(CompressedImageFormats::empty()));
    let (_, scene) = load_scene(&mut app, "motorcycle.ron");
    let logo: Handle<Image> = app
        .world()
        .resource::<AssetServer>()
        .load("cutouts/logo.png");
    let layer = app
        .world_mut()
        .spawn((
            Name::new("logo"),
            IbrLayer::from_image(ImageCutOut::new(logo.clone(), 3.0)),
            Transform::from_xyz(0.25, 0.0, 0.0),
        ))
        .id();
    let (view, transform) = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&scene)
        .unwrap()
        .view(Some((320, 240)), 0)
        .unwrap();
    let settings = view.settings;
    let camera = view.camera(&transform).unwrap();
    let v = app.world_mut().spawn((view, transform)).id();
    // The image loads on the asset pool: the layer waits without an error, then appears.
    for _ in 0..2000 {
        app.update();
        if layer_id(&app, layer).is_some() {
            break;
        }
        assert!(app.world().get::<LayerError>(layer).is_none());
        std::thread::sleep(Duration::from_millis(10));
    }
    app.update();
    assert!(app.world().get::<LayerError>(layer).is_none());

    // The library with the same picture read from the file.
    let desc = SceneDescription::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/motorcycle.ron"
    ))
    .unwrap();
    let mut built = desc.build_environment().unwrap();
    let img = load_color(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/cutouts/logo.png"
    ))
    .unwrap();
    let focal = built.environment.reference_cameras()[0].intrinsics.focal;
    let mut cutout = CutOut::new(img.width, img.height, img.pixels, 3.0, focal).unwrap();
    cutout
        .pixels
        .iter_mut()
        .filter(|p| p[3] < 128)
        .for_each(|p| *p = [0; 4]);
    let id = built
        .environment
        .add_layer(
            "logo",
            LayerSource::CutOut(Arc::new(cutout)),
            Placement {
                translation: DVec3::new(0.25, 0.0, 0.0),
                ..Placement::IDENTITY
            },
        )
        .unwrap();
    built.environment.update();
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(&built.environment, &camera, 320, 240, &settings)
        .unwrap();
    assert!(out.frame.layer.iter().filter(|&&l| l == id).count() > 500);
    let want = out.frame.to_rgba8(desc.output_settings().background);
    assert_eq!(differing_pixels(&image_bytes(&app, v), &want), 0);

    // A handle to an image nobody loads is an error, not an endless wait.
    let orphan = app
        .world_mut()
        .spawn((
            Name::new("orphan"),
            IbrLayer::from_image(ImageCutOut::new(Handle::default(), 3.0)),
        ))
        .id();
    app.update();
    assert!(app.world().get::<LayerError>(orphan).is_some());
}

#[test]
fn an_edited_scene_asset_redraws_its_layers() {
    let mut app = scene_app();
    let (scene, handle) = load_scene(&mut app, "multilayer.ron");
    let n = asset_layers(&app, &handle) as u64;
    app.update();
    assert_eq!(stats(&app).layer_draws, n);
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    let id1 = layer_id(&app, children[1]).unwrap();
    let before = ibr_env(&app).environment().unwrap().drawings(id1)[0]
        .frame
        .clone();
    // Replace layer 1's source by layer 2's: only the edited asset's layers are redrawn (all of
    // them: the plugin does not know which one changed), and layer 1 now shows the other picture.
    {
        let mut assets = app.world_mut().resource_mut::<Assets<IbrSceneAsset>>();
        let mut asset = assets.get_mut(&handle).unwrap();
        let second = asset.layers[2].source.clone();
        asset.layers[1].source = second;
    }
    // Asset events are sent late in a frame: the layers see them by the next one.
    app.update();
    app.update();
    assert_eq!(stats(&app).layer_draws, 2 * n);
    assert_eq!(stats(&app).composite_rebuilds, 2);
    let env = ibr_env(&app).environment().unwrap();
    let after = env.drawings(id1)[0].frame.clone();
    assert_ne!(before, after, "layer 1 still shows its old picture");
    // Nothing more happens without a change.
    app.update();
    assert_eq!(stats(&app).layer_draws, 2 * n);
}

/// The `RegistrationFinished` messages an app has sent.
#[derive(Resource, Default)]
struct Finished(Vec<RegistrationFinished>);

fn collect_finished(mut messages: MessageReader<RegistrationFinished>, mut all: ResMut<Finished>) {
    all.0.extend(messages.read().cloned());
}

/// The `RegistrationFinished` entity events an app's observer saw: the layer entity, whether it
/// succeeded, and whether its `IbrRegistration` had ended when the observer ran.
#[derive(Resource, Default)]
struct Observed(Vec<(Entity, bool, bool)>);

/// A scene in a fresh temporary folder (so the registration cache never lands in the
/// checkout): the Motorcycle ground truth as background, the same two photographs registered as
/// a second layer (made smaller and moved left, so it stands in front), a photographs layer whose
/// second image has another size, and a cut-out.
fn photographs_scene_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-plugin-photos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("motorcycle")).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    for f in ["left.png", "right.png", "disp_left.pfm"] {
        std::fs::copy(
            assets.join("motorcycle").join(f),
            dir.join("motorcycle").join(f),
        )
        .unwrap();
    }
    std::fs::copy(assets.join("cutouts/logo.png"), dir.join("logo.png")).unwrap();
    let small = vec![[200, 10, 10, 255]; 64 * 64];
    bevy_layered_ibr::io::write_png_rgba(dir.join("small.png"), 64, 64, &small).unwrap();
    let text = r#"(
    layers: [
        (
            name: "motorcycle",
            source: DepthImage(
                color: "motorcycle/left.png",
                depth: (path: "motorcycle/disp_left.pfm", kind: Disparity(baseline: 0.193001, doffs: 31.086)),
                intrinsics: (focal: 994.978, principal: (311.193, 254.877)),
                second_view: (color: "motorcycle/right.png"),
            ),
        ),
        (
            name: "photos",
            source: Photographs((
                image1: "motorcycle/left.png",
                image2: "motorcycle/right.png",
                baseline: 0.193001,
                intrinsics1: (focal: 994.978, principal: (311.193, 254.877)),
                intrinsics2: (focal: 994.978, principal: (342.279, 254.877)),
            )),
            pose: (translation: (-0.375, 0.0, 0.0), scale: 0.625),
        ),
        (
            name: "broken photos",
            source: Photographs((image1: "motorcycle/left.png", image2: "small.png")),
        ),
        (
            name: "logo",
            source: CutOut((image: "logo.png", depth: 3.0)),
            pose: (translation: (0.5, -0.25, 0.0)),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#;
    std::fs::write(dir.join("photos.ibr.ron"), text).unwrap();
    dir
}

fn photographs_app(dir: &Path) -> App {
    let mut app = testing::headless_app(dir);
    app.init_resource::<Finished>()
        .init_resource::<Observed>()
        .add_systems(Update, collect_finished)
        .add_observer(
            |done: On<RegistrationFinished>,
             registrations: Query<&IbrRegistration>,
             mut seen: ResMut<Observed>| {
                let ended = registrations
                    .get(done.entity)
                    .is_ok_and(|r| !r.is_running());
                seen.0.push((done.entity, done.result.is_ok(), ended));
            },
        );
    app
}

/// Runs `app` until no registration runs any more (bounded), recording the progress of
/// `layer` and whether every view rendered in every frame meanwhile.
fn run_registrations(app: &mut App, layer: Entity, view: Entity) -> (Vec<f32>, usize) {
    let mut fractions = vec![];
    let mut frames_rendered_meanwhile = 0;
    for _ in 0..6000 {
        app.update();
        let Some(r) = app.world().get::<IbrRegistration>(layer) else {
            continue;
        };
        if !r.is_running() {
            return (fractions, frames_rendered_meanwhile);
        }
        fractions.push(r.fraction);
        // Meanwhile the layer waits without an error and the others render.
        assert!(app.world().get::<LayerError>(layer).is_none());
        assert!(app.world().get::<IbrLayerId>(layer).is_none());
        let out = app.world().get::<IbrViewOutput>(view).unwrap();
        if let Some(r) = out.rendered() {
            assert!(out.error.is_none());
            assert!(r.frame.covered_count() > r.frame.len() * 3 / 4);
            frames_rendered_meanwhile += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("the registration did not finish in time");
}

#[test]
fn photographs_layers_register_in_the_background_and_join_the_composite() {
    let dir = photographs_scene_dir();
    let size = (320, 240);
    let mut app = photographs_app(&dir);
    let (scene, handle) = load_scene(&mut app, "photos.ibr.ron");
    let asset = app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle)
        .unwrap();
    let (view, transform) = asset.view(Some(size), 0).unwrap();
    let camera = asset.camera(Some(size), 0).unwrap();
    let settings = view.settings;
    let v = app.world_mut().spawn((view, transform)).id();
    let children: Vec<Entity> = app
        .world()
        .get::<EnvironmentLayers>(scene)
        .unwrap()
        .to_vec();
    let (photos, broken, logo) = (children[1], children[2], children[3]);

    let (fractions, rendered) = run_registrations(&mut app, photos, v);
    let mut steps = fractions.clone();
    steps.dedup();
    println!(
        "{} frames during the registration, {rendered} rendered; progress {steps:?}",
        fractions.len()
    );
    // Progress advanced through the pyramid levels, never backwards, while the background and
    // the cut-out rendered every frame.
    assert!(fractions.windows(2).all(|w| w[0] <= w[1]), "{fractions:?}");
    assert!(
        fractions.iter().any(|&f| f > 0.0 && f < 1.0),
        "{fractions:?}"
    );
    assert!(
        rendered > 10,
        "{rendered} frames rendered during the registration"
    );
    let r = app.world().get::<IbrRegistration>(photos).unwrap();
    assert_eq!((r.stage, r.fraction), (Some(Stage::Done), 1.0));
    let report = r.report().unwrap().clone();
    assert!(
        matches!(report.cache, CacheStatus::Written(_)),
        "{:?}",
        report.cache
    );

    // The broken pair failed with an error naming the odd file; the other layers stayed.
    app.update();
    app.update();
    let e = app.world().get::<LayerError>(broken).unwrap().to_string();
    assert!(e.contains("small.png"), "{e}");
    assert!(
        app.world()
            .get::<IbrRegistration>(broken)
            .unwrap()
            .error()
            .is_some()
    );
    let finished = &app.world().resource::<Finished>().0;
    assert_eq!(finished.len(), 2);
    for m in finished {
        assert_eq!(m.result.is_ok(), m.entity == photos, "{}", m.name);
    }
    // The same two endings reached an observer, each with its registration already ended.
    let mut observed = app.world().resource::<Observed>().0.clone();
    observed.sort();
    let mut want: Vec<_> = finished
        .iter()
        .map(|m| (m.entity, m.result.is_ok(), true))
        .collect();
    want.sort();
    assert_eq!(observed, want);
    let counts = stats(&app).registrations;
    assert_eq!(
        (
            counts.started,
            counts.finished,
            counts.failed,
            counts.cache_hits
        ),
        (2, 1, 1, 0)
    );
    assert!(app.world().get::<LayerError>(photos).is_none());
    assert!(app.world().get::<LayerError>(logo).is_none());

    // The layer joined the composite: the view equals the library's own build of the scene
    // file (which reads the registration from the cache the plugin wrote).
    let desc = SceneDescription::load(dir.join("photos.ibr.ron")).unwrap();
    let built = desc.build_environment().unwrap();
    assert_eq!(built.registrations.len(), 1);
    assert_eq!(built.registrations[0].index, 1);
    assert!(built.registrations[0].report.from_cache());
    assert_eq!(built.registrations[0].report.geometry, report.geometry);
    assert_eq!(
        built.failures.iter().map(|f| f.index).collect::<Vec<_>>(),
        vec![2]
    );
    // The same layers are in both; the registered one joined last in the plugin, so ids may
    // differ (they do not change the picture).
    let plugin_env = ibr_env(&app).environment().unwrap();
    let name =
        |env: &Environment, id: Option<u16>| id.and_then(|id| env.layer_name(id).map(String::from));
    for (i, &child) in children.iter().enumerate() {
        assert_eq!(
            name(plugin_env, layer_id(&app, child)),
            name(&built.environment, built.layer_ids[i]),
            "layer {i}"
        );
    }
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(&built.environment, &camera, size.0, size.1, &settings)
        .unwrap();
    let want = out.frame.to_rgba8(desc.output_settings().background);
    let got = image_bytes(&app, v);
    let n = differing_pixels(&got, &want);
    println!("{n} pixels differ from the library's render");
    assert!(n <= (size.0 * size.1) as usize / 2000, "{n} pixels differ");
    let photos_id = built.layer_ids[1].unwrap();
    let shown = out.frame.layer.iter().filter(|&&l| l == photos_id).count();
    assert!(shown > (size.0 * size.1) as usize / 5, "{shown}");

    // A second app with the same files starts from the cache and shows the same picture.
    drop(app);
    let mut again = photographs_app(&dir);
    let (scene2, _) = load_scene(&mut again, "photos.ibr.ron");
    let children2: Vec<Entity> = again
        .world()
        .get::<EnvironmentLayers>(scene2)
        .unwrap()
        .to_vec();
    let (view, transform) = again
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .iter()
        .next()
        .unwrap()
        .1
        .view(Some(size), 0)
        .unwrap();
    let v2 = again.world_mut().spawn((view, transform)).id();
    run_registrations(&mut again, children2[1], v2);
    again.update();
    let r = again.world().get::<IbrRegistration>(children2[1]).unwrap();
    assert!(r.report().unwrap().from_cache());
    let counts = stats(&again).registrations;
    assert_eq!((counts.finished, counts.cache_hits), (1, 1));
    assert_eq!(differing_pixels(&image_bytes(&again, v2), &got), 0);
    drop(again);

    // The photographs as the background (registered, here from the cache): the cut-out waits
    // for it without an error, then the scene renders from the registered cameras.
    let text = r#"(
    layers: [
        (
            name: "photos",
            source: Photographs((
                image1: "motorcycle/left.png",
                image2: "motorcycle/right.png",
                baseline: 0.193001,
                intrinsics1: (focal: 994.978, principal: (311.193, 254.877)),
                intrinsics2: (focal: 994.978, principal: (342.279, 254.877)),
            )),
        ),
        (name: "logo", source: CutOut((image: "logo.png", depth: 3.0)), pose: (translation: (0.5, -0.25, 0.0))),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#;
    std::fs::write(dir.join("photos_background.ibr.ron"), text).unwrap();
    let mut bg_app = photographs_app(&dir);
    let (scene3, handle3) = load_scene(&mut bg_app, "photos_background.ibr.ron");
    let children3: Vec<Entity> = bg_app
        .world()
        .get::<EnvironmentLayers>(scene3)
        .unwrap()
        .to_vec();
    let asset = bg_app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle3)
        .unwrap();
    assert!(asset.view(Some(size), 0).is_none());
    for _ in 0..2000 {
        bg_app.update();
        assert!(bg_app.world().get::<LayerError>(children3[1]).is_none());
        if layer_id(&bg_app, children3[1]).is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let env = ibr_env(&bg_app).environment().unwrap();
    let asset = bg_app
        .world()
        .resource::<Assets<IbrSceneAsset>>()
        .get(&handle3)
        .unwrap();
    let (view, transform) = asset.view_in(env, Some(size), 0).unwrap();
    let camera = view.camera(&transform).unwrap();
    let settings = view.settings;
    let v3 = bg_app.world_mut().spawn((view, transform)).id();
    bg_app.update();
    let desc = SceneDescription::load(dir.join("photos_background.ibr.ron")).unwrap();
    let built = desc.build_environment().unwrap();
    assert!(built.failures.is_empty());
    assert!(built.registrations[0].report.from_cache());
    let out = EnvironmentRenderer::new()
        .render(&built.environment, &camera, size.0, size.1, &settings)
        .unwrap()
        .frame
        .to_rgba8(desc.output_settings().background);
    let n = differing_pixels(&image_bytes(&bg_app, v3), &out);
    assert!(n <= (size.0 * size.1) as usize / 2000, "{n} pixels differ");
    assert_eq!(stats(&bg_app).registrations.cache_hits, 1);
    let _ = std::fs::remove_dir_all(&dir);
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
