//! The viewer's keyboard (and mouse) controls, headless: the systems of [`add_viewer`] under
//! `MinimalPlugins` with the bundled multilayer scene. Keys are set on `ButtonInput<KeyCode>`
//! between updates the way Bevy's input system does (a key held over several frames is
//! "just pressed" in the first only), and every frame lasts exactly [`DT`], so each binding has
//! an exact expected effect: a distance, an angle, a scale, a setting, a path frame.

use bevy::asset::AssetPlugin;
use bevy::ecs::change_detection::Tick;
use bevy::image::ImagePlugin;
use bevy::time::TimeUpdateStrategy;
use bevy_layered_ibr::scene::SceneDescription;
use bevy_layered_ibr::view::ViewSettings;
use bevy_layered_ibr::vision;
use glam::DVec3;

use super::*;

/// The length of every frame.
const DT: Duration = Duration::from_millis(100);
/// A small view: the tests are about where the camera and the layers go, not the pixels.
const SIZE: (u32, u32) = (120, 80);
/// The camera path frame the view starts at (`--frame`), away from 0 so that Home shows.
const START_FRAME: u32 = 5;
/// Translations and angles are f32 through Bevy's `Transform`.
const EPS: f32 = 1e-5;

/// A headless viewer with the scene loaded, its view spawned and rendered once.
struct Viewer {
    app: App,
}

impl Viewer {
    fn new() -> Viewer {
        Viewer::with_hud(true)
    }

    fn with_hud(hud: bool) -> Viewer {
        let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
        Viewer::open(&assets, "multilayer.ron", hud)
    }

    /// The viewer on the scene `scene_file` of the asset folder `assets`, updated until its view
    /// has rendered.
    fn open(assets: &Path, scene_file: &str, hud: bool) -> Viewer {
        let assets = assets.to_path_buf();
        let scene = assets.join(scene_file);
        assert!(scene.is_file(), "the tests need {}", scene.display());
        let mut app = App::new();
        app.add_plugins((
            MinimalPlugins,
            AssetPlugin {
                file_path: assets.to_string_lossy().into_owned(),
                ..Default::default()
            },
            ImagePlugin::default(),
        ))
        .add_plugins(LayeredIbrPlugin {
            asset_root: Some(assets),
            ..Default::default()
        })
        // What InputPlugin would add; without it nothing clears the inputs behind the test's back.
        .init_resource::<ButtonInput<KeyCode>>()
        .init_resource::<ButtonInput<MouseButton>>()
        .init_resource::<AccumulatedMouseMotion>()
        .init_resource::<AccumulatedMouseScroll>()
        .insert_resource(TimeUpdateStrategy::ManualDuration(DT));
        let args = Args {
            scene: scene.clone(),
            size: Some(SIZE),
            frame: START_FRAME,
            hud,
            screenshot: None,
            exit_after: None,
        };
        add_viewer(&mut app, args, scene_file.into());
        let mut viewer = Viewer { app };
        // Loading runs on Bevy's task pools: update until the view has rendered.
        let start = std::time::Instant::now();
        while viewer.output().and_then(IbrViewOutput::rendered).is_none() {
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "the viewer's scene did not load and render within 120 s"
            );
            viewer.app.update();
            std::thread::sleep(Duration::from_millis(2));
        }
        // The whole composite is built: nothing waits for a rebuild.
        assert!(!viewer.environment().is_dirty());
        viewer
    }

    /// One frame with exactly `down` held: keys newly down are just pressed, keys no longer
    /// down are released.
    fn frame(&mut self, down: &[KeyCode]) {
        let mut keys = self.app.world_mut().resource_mut::<ButtonInput<KeyCode>>();
        let up: Vec<KeyCode> = keys
            .get_pressed()
            .filter(|k| !down.contains(k))
            .copied()
            .collect();
        for k in up {
            keys.release(k);
        }
        for &k in down {
            keys.press(k);
        }
        self.app.update();
        self.app
            .world_mut()
            .resource_mut::<ButtonInput<KeyCode>>()
            .clear();
        let dt = self.dt();
        assert!(
            (dt - DT.as_secs_f32()).abs() < 1e-6,
            "a frame lasted {dt} s, not {DT:?}"
        );
    }

    /// The last frame's delta time, as the systems saw it.
    fn dt(&self) -> f32 {
        self.app.world().resource::<Time>().delta_secs()
    }

    fn control(&self) -> &Control {
        self.app.world().resource::<Control>()
    }

    fn view_entity(&self) -> Entity {
        self.control().view.expect("the view is spawned")
    }

    fn view_transform(&self) -> Transform {
        *self
            .app
            .world()
            .get::<Transform>(self.view_entity())
            .unwrap()
    }

    fn view(&self) -> &IbrView {
        self.app.world().get::<IbrView>(self.view_entity()).unwrap()
    }

    /// The vision camera the plugin renders for the view.
    fn camera(&self) -> vision::Camera {
        self.view().camera(&self.view_transform()).unwrap()
    }

    fn output(&self) -> Option<&IbrViewOutput> {
        let view = self.control().view?;
        self.app.world().get::<IbrViewOutput>(view)
    }

    fn scene(&self) -> &IbrSceneAsset {
        let handle = &self.control().scene;
        self.app
            .world()
            .resource::<Assets<IbrSceneAsset>>()
            .get(handle)
            .expect("the scene is loaded")
    }

    /// The view's `Transform` at frame `frame` of the scene's camera path.
    fn path_transform(&self, frame: u32) -> Transform {
        transform_from_camera_pose(&self.scene().path_pose(frame))
    }

    fn name(&self, layer: Entity) -> &str {
        self.app.world().get::<Name>(layer).unwrap().as_str()
    }

    /// The scene's environment (the scene entity is it).
    fn environment(&self) -> &IbrEnvironment {
        let scene = self.control().scene_entity.expect("the scene is spawned");
        self.app.world().get::<IbrEnvironment>(scene).unwrap()
    }

    fn selected(&self) -> Option<&str> {
        self.control().selected.map(|(e, _)| self.name(e))
    }

    /// The layers Tab can select (all but the background), in the order of their ids.
    fn selectable(&self) -> Vec<Entity> {
        let env = self.environment();
        let mut layers: Vec<(u16, Entity)> = env
            .environment()
            .unwrap()
            .layer_ids()
            .into_iter()
            .filter_map(|id| env.entity(id).map(|e| (id, e)))
            .filter(|&(_, e)| Some(e) != env.background())
            .collect();
        layers.sort();
        layers.into_iter().map(|(_, e)| e).collect()
    }

    /// Presses Tab until the layer called `name` is selected; returns it and its pivot.
    fn select(&mut self, name: &str) -> (Entity, Vec3) {
        for _ in 0..=self.selectable().len() {
            if self.selected() == Some(name) {
                return self.control().selected.unwrap();
            }
            self.frame(&[KeyCode::Tab]);
            self.frame(&[]);
        }
        panic!("Tab never selects the layer {name:?}");
    }

    fn layer_transform(&self, layer: Entity) -> Transform {
        *self.app.world().get::<Transform>(layer).unwrap()
    }

    fn stats(&self) -> &IbrStats {
        self.app.world().resource::<IbrStats>()
    }

    /// How many times each selectable layer has been drawn into the composite.
    fn draws(&self) -> Vec<u64> {
        let e = self.environment().environment().unwrap();
        self.selectable()
            .into_iter()
            .map(|l| e.draw_count(self.app.world().get::<IbrLayerId>(l).unwrap().0))
            .collect()
    }

    fn hud_visibility(&mut self) -> Visibility {
        let world = self.app.world_mut();
        let mut q = world.query_filtered::<&Visibility, With<Hud>>();
        *q.single(world).unwrap()
    }

    fn hud_text(&mut self) -> String {
        let world = self.app.world_mut();
        let mut q = world.query_filtered::<&Text, With<Hud>>();
        q.single(world).unwrap().0.clone()
    }

    /// When the view's `IbrView` was last written.
    fn view_changed(&self) -> Tick {
        let view = self.view_entity();
        self.app
            .world()
            .entity(view)
            .get_ref::<IbrView>()
            .unwrap()
            .last_changed()
    }
}

fn close(a: Vec3, b: Vec3) -> bool {
    (a - b).length() < EPS
}

/// The angle (radians) between two rotations. (Through the sine: glam's `angle_between` goes
/// through an f32 `acos` of a dot product near 1, which cannot resolve less than about 1e-3.)
fn angle_between(a: Quat, b: Quat) -> f32 {
    let d = a.inverse() * b;
    2.0 * d.xyz().length().atan2(d.w.abs())
}

fn assert_transform_eq(a: &Transform, b: &Transform, what: &str) {
    assert!(
        close(a.translation, b.translation)
            && angle_between(a.rotation, b.rotation) < EPS
            && close(a.scale, b.scale),
        "{what}: {a:?} is not {b:?}"
    );
}

/// A world point `depth` ahead of `camera` on its optical axis, in the vision frame.
fn ahead(camera: &vision::Camera, depth: f64) -> DVec3 {
    camera
        .pose
        .inverse()
        .transform_point(DVec3::new(0.0, 0.0, depth))
}

#[test]
fn wasd_rf_move_the_camera_along_its_own_axes() {
    let mut v = Viewer::new();
    assert_eq!(v.control().selected, None, "the keys start on the camera");
    let rebuilds = v.stats().composite_rebuilds;
    let dt = DT.as_secs_f32();
    for (key, local) in [
        (KeyCode::KeyW, Vec3::NEG_Z),
        (KeyCode::KeyS, Vec3::Z),
        (KeyCode::KeyA, Vec3::NEG_X),
        (KeyCode::KeyD, Vec3::X),
        (KeyCode::KeyR, Vec3::Y),
        (KeyCode::KeyF, Vec3::NEG_Y),
    ] {
        let before = v.view_transform();
        v.frame(&[key]);
        let after = v.view_transform();
        // 0.3 m/s along the camera's own axis (Bevy: -Z forward, +Y up, +X right).
        let expected = before.translation + before.rotation * local * 0.3 * dt;
        assert!(
            close(after.translation, expected),
            "{key:?}: the camera went to {} instead of {expected}",
            after.translation
        );
        assert!(angle_between(after.rotation, before.rotation) < EPS);
        // Released: the camera stays.
        v.frame(&[]);
        assert_transform_eq(&v.view_transform(), &after, "no key held");
    }

    // W moves the rendered camera forward: a point ahead on its optical axis comes nearer by
    // exactly the distance moved, and stays on the axis.
    let camera = v.camera();
    let p = ahead(&camera, 2.0);
    v.frame(&[KeyCode::KeyW]);
    let seen = v.camera().pose.transform_point(p);
    assert!(
        (seen.z - (2.0 - 0.3 * dt as f64)).abs() < 1e-5
            && seen.x.abs() < 1e-5
            && seen.y.abs() < 1e-5,
        "a point 2 m ahead is at {seen} in the camera after W"
    );

    // Held for three frames: three steps. With Shift: four times as fast.
    let before = v.view_transform();
    for _ in 0..3 {
        v.frame(&[KeyCode::KeyD]);
    }
    let moved = v.view_transform().translation - before.translation;
    assert!(close(moved, before.right() * 0.9 * dt), "D for 3 frames");
    for shift in [KeyCode::ShiftLeft, KeyCode::ShiftRight] {
        let before = v.view_transform();
        v.frame(&[shift, KeyCode::KeyS]);
        let moved = v.view_transform().translation - before.translation;
        assert!(close(moved, before.back() * 1.2 * dt), "{shift:?}+S");
    }
    // Opposite keys cancel.
    let before = v.view_transform();
    v.frame(&[KeyCode::KeyA, KeyCode::KeyD]);
    assert_transform_eq(&v.view_transform(), &before, "A+D");

    // Moving the camera re-renders the view but never redraws a layer.
    assert_eq!(v.stats().composite_rebuilds, rebuilds);
}

#[test]
fn arrows_and_right_drag_turn_the_camera_and_the_wheel_moves_it() {
    let mut v = Viewer::new();
    let a = 0.4 * DT.as_secs_f32();
    // Up/down turn about the camera's own right axis, left/right about the world's vertical
    // (so a camera looking up turns without tilting the horizon). Looking up first makes the
    // two kinds of axis differ.
    let cases: [(KeyCode, fn(&Transform, f32) -> Quat); 4] = [
        (KeyCode::ArrowUp, |t, a| {
            t.rotation * Quat::from_rotation_x(a)
        }),
        (KeyCode::ArrowLeft, |t, a| {
            Quat::from_rotation_y(a) * t.rotation
        }),
        (KeyCode::ArrowRight, |t, a| {
            Quat::from_rotation_y(-a) * t.rotation
        }),
        (KeyCode::ArrowDown, |t, a| {
            t.rotation * Quat::from_rotation_x(-a)
        }),
    ];
    for (key, expected) in cases {
        let repeat = if key == KeyCode::ArrowUp { 5 } else { 1 };
        for _ in 0..repeat {
            let before = v.view_transform();
            v.frame(&[key]);
            let after = v.view_transform();
            assert!(
                angle_between(after.rotation, expected(&before, a)) < EPS,
                "{key:?}: rotation {:?}, expected {:?}",
                after.rotation,
                expected(&before, a)
            );
            assert!(
                close(after.translation, before.translation),
                "{key:?} moved"
            );
            // The turn is toward the named side: the new forward leans that way.
            let toward = match key {
                KeyCode::ArrowLeft => before.left(),
                KeyCode::ArrowRight => before.right(),
                KeyCode::ArrowUp => before.up(),
                _ => before.down(),
            };
            let lean = after.forward().dot(*toward);
            assert!(
                lean > 0.9 * a.sin() && lean < a.sin() + EPS,
                "{key:?}: forward leans {lean} toward the side, turning by {a}"
            );
            if matches!(key, KeyCode::ArrowLeft | KeyCode::ArrowRight) {
                assert!(
                    (after.right().y - before.right().y).abs() < EPS,
                    "{key:?} tilted the horizon"
                );
            }
        }
    }
    // Looking up by 0.2 rad really pitched the camera (so the turns above were tested off level).
    assert!(v.view_transform().forward().y > 0.15);

    // Shift turns four times as fast.
    let before = v.view_transform();
    v.frame(&[KeyCode::ShiftLeft, KeyCode::ArrowLeft]);
    let expected = Quat::from_rotation_y(4.0 * a) * before.rotation;
    assert!(angle_between(v.view_transform().rotation, expected) < EPS);

    // Dragging with the right button: 0.002 rad per pixel, to the right turns right.
    let before = v.view_transform();
    v.app
        .world_mut()
        .resource_mut::<ButtonInput<MouseButton>>()
        .press(MouseButton::Right);
    v.app
        .world_mut()
        .resource_mut::<AccumulatedMouseMotion>()
        .delta = Vec2::new(50.0, 0.0);
    v.frame(&[]);
    let expected = Quat::from_rotation_y(-0.1) * before.rotation;
    assert!(
        angle_between(v.view_transform().rotation, expected) < EPS,
        "right-drag by 50 px"
    );
    // The same motion without the button: no turn.
    v.app
        .world_mut()
        .resource_mut::<ButtonInput<MouseButton>>()
        .release(MouseButton::Right);
    let before = v.view_transform();
    v.frame(&[]);
    assert_transform_eq(&v.view_transform(), &before, "motion without the button");
    v.app
        .world_mut()
        .resource_mut::<AccumulatedMouseMotion>()
        .delta = Vec2::ZERO;

    // The wheel: 5 cm forward per line, 2 mm per pixel.
    for (unit, delta, metres) in [
        (MouseScrollUnit::Line, 2.0, 0.1),
        (MouseScrollUnit::Pixel, -25.0, -0.05),
    ] {
        let before = v.view_transform();
        *v.app.world_mut().resource_mut::<AccumulatedMouseScroll>() = AccumulatedMouseScroll {
            unit,
            delta: Vec2::new(0.0, delta),
        };
        v.frame(&[]);
        let moved = v.view_transform().translation - before.translation;
        assert!(
            close(moved, before.forward() * metres),
            "wheel {unit:?} {delta}"
        );
    }
    *v.app.world_mut().resource_mut::<AccumulatedMouseScroll>() = Default::default();
}

#[test]
fn space_plays_the_camera_path_and_home_goes_back_to_its_start() {
    let mut v = Viewer::new();
    // The view starts at --frame.
    assert_transform_eq(
        &v.view_transform(),
        &v.path_transform(START_FRAME),
        "the first view",
    );
    let step = 24.0 * DT.as_secs_f32();
    let n = v.scene().description.frame_count();
    assert!(n > 4, "the scene's path has {n} frames");

    // Space starts playing at 24 path frames a second, from the current path time. Holding it
    // does not toggle again.
    let mut time = START_FRAME as f32;
    for keys in [&[KeyCode::Space][..], &[KeyCode::Space], &[]] {
        v.frame(keys);
        time += step;
        assert!(v.control().playing);
        assert!((v.control().path_time - time).abs() < 1e-4);
        assert_transform_eq(
            &v.view_transform(),
            &v.path_transform(time as u32),
            "playing",
        );
    }
    // While playing the path alone places the camera: keys and the wheel do not jolt it.
    *v.app.world_mut().resource_mut::<AccumulatedMouseScroll>() = AccumulatedMouseScroll {
        unit: MouseScrollUnit::Line,
        delta: Vec2::new(0.0, 1.0),
    };
    for keys in [&[KeyCode::KeyW][..], &[KeyCode::ArrowLeft, KeyCode::KeyD]] {
        v.frame(keys);
        time += step;
        assert_transform_eq(
            &v.view_transform(),
            &v.path_transform(time as u32),
            &format!("{keys:?} while playing"),
        );
    }
    *v.app.world_mut().resource_mut::<AccumulatedMouseScroll>() = Default::default();

    // Space again pauses where it is: the camera stays, and moves by the keys again.
    v.frame(&[KeyCode::Space]);
    assert!(!v.control().playing);
    let paused = v.view_transform();
    assert_transform_eq(&paused, &v.path_transform(time as u32), "paused");
    v.frame(&[]);
    assert_transform_eq(&v.view_transform(), &paused, "paused, a frame later");
    v.frame(&[KeyCode::KeyW]);
    assert!(close(
        v.view_transform().translation,
        paused.translation + paused.forward() * 0.3 * DT.as_secs_f32()
    ));

    // Home: back to the path's first frame, and playing starts from there.
    v.frame(&[KeyCode::Home]);
    assert_transform_eq(&v.view_transform(), &v.path_transform(0), "Home");
    assert_eq!(v.control().path_time, 0.0);
    v.frame(&[KeyCode::Space]);
    assert_transform_eq(
        &v.view_transform(),
        &v.path_transform(step as u32),
        "playing after Home",
    );

    // The path loops: past its last frame it starts again.
    let mut time = step;
    let mut wrapped = false;
    for _ in 0..=(n as f32 / step).ceil() as usize {
        v.frame(&[]);
        time += step;
        if time >= n as f32 {
            time -= n as f32;
            wrapped = true;
        }
        assert!((v.control().path_time - time).abs() < 1e-3);
        assert_transform_eq(
            &v.view_transform(),
            &v.path_transform(time as u32),
            "looping",
        );
        if wrapped {
            break;
        }
    }
    assert!(wrapped, "the path did not loop after {n} frames");
    assert!(time < step && v.control().path_time < step);
}

#[test]
fn tab_cycles_the_layers_and_esc_goes_back_to_the_camera() {
    let mut v = Viewer::new();
    let layers = v.selectable();
    let mut names: Vec<&str> = layers.iter().map(|&e| v.name(e)).collect();
    names.sort();
    // Every layer of the scene but the background.
    assert_eq!(
        names,
        ["chelsea", "coin", "floor coin", "hidden coin", "logo"]
    );
    assert_eq!(v.hud_text().lines().nth(4), Some("[Tab] camera "));

    // Tab walks through them in id order, then back to the camera, then round again.
    for round in 0..2 {
        for &layer in &layers {
            v.frame(&[KeyCode::Tab]);
            assert_eq!(
                v.control().selected.map(|s| s.0),
                Some(layer),
                "round {round}"
            );
            // Holding Tab does not skip on.
            v.frame(&[KeyCode::Tab]);
            assert_eq!(v.control().selected.map(|s| s.0), Some(layer));
            v.frame(&[]);
            let line = format!("[Tab] layer \"{}\" ", v.name(layer));
            assert_eq!(v.hud_text().lines().nth(4), Some(line.as_str()));
        }
        v.frame(&[KeyCode::Tab]);
        assert_eq!(v.control().selected, None, "after the last layer");
        v.frame(&[]);
    }

    // Esc goes back to the camera from any layer; the next Tab starts at the first again.
    for _ in 0..2 {
        v.frame(&[KeyCode::Tab]);
        v.frame(&[]);
    }
    assert_eq!(v.control().selected.map(|s| s.0), Some(layers[1]));
    v.frame(&[KeyCode::Escape]);
    assert_eq!(v.control().selected, None);
    assert_eq!(v.hud_text().lines().nth(4), Some("[Tab] camera "));
    v.frame(&[KeyCode::Tab]);
    assert_eq!(v.control().selected.map(|s| s.0), Some(layers[0]));
}

/// What a key did to the selected layer: checks the camera stayed, and that the composite was
/// rebuilt once, redrawing that layer alone.
fn layer_step(v: &mut Viewer, layer: Entity, keys: &[KeyCode]) -> (Transform, Transform) {
    let camera = v.view_transform();
    let rebuilds = v.stats().composite_rebuilds;
    let draws = v.draws();
    let index = v.selectable().iter().position(|&e| e == layer).unwrap();
    let before = v.layer_transform(layer);
    v.frame(keys);
    let after = v.layer_transform(layer);
    assert_transform_eq(&v.view_transform(), &camera, "the camera, a layer selected");
    assert_eq!(
        v.stats().composite_rebuilds,
        rebuilds + 1,
        "{keys:?}: one rebuild"
    );
    assert_eq!(
        v.stats().last_rebuild.redrawn,
        1,
        "{keys:?}: one layer redrawn"
    );
    let mut expected = draws;
    expected[index] += 1;
    assert_eq!(
        v.draws(),
        expected,
        "{keys:?}: only the selected layer is redrawn"
    );
    (before, after)
}

#[test]
fn wasd_rf_move_the_selected_layer_in_the_views_axes() {
    let mut v = Viewer::new();
    let (layer, _) = v.select("chelsea");
    let dt = DT.as_secs_f32();
    for (key, local) in [
        (KeyCode::KeyW, Vec3::NEG_Z),
        (KeyCode::KeyS, Vec3::Z),
        (KeyCode::KeyA, Vec3::NEG_X),
        (KeyCode::KeyD, Vec3::X),
        (KeyCode::KeyR, Vec3::Y),
        (KeyCode::KeyF, Vec3::NEG_Y),
    ] {
        let view = v.view_transform();
        let (before, after) = layer_step(&mut v, layer, &[key]);
        let expected = before.translation + view.rotation * local * 0.3 * dt;
        assert!(
            close(after.translation, expected),
            "{key:?}: the layer went to {}, expected {expected}",
            after.translation
        );
        assert!(angle_between(after.rotation, before.rotation) < EPS);
        assert_eq!(after.scale, before.scale);
    }
    // W takes the layer away from the viewer: a layer point ahead of the camera gets deeper.
    let (_, pivot) = v.control().selected.unwrap();
    let depth = |v: &Viewer| {
        let world = v.layer_transform(layer).transform_point(pivot);
        v.camera().pose.transform_point(bevy_to_vision(world)).z
    };
    let d0 = depth(&v);
    layer_step(&mut v, layer, &[KeyCode::ShiftLeft, KeyCode::KeyW]);
    let d1 = depth(&v);
    assert!(
        (d1 - d0 - 1.2 * dt as f64).abs() < 1e-5,
        "Shift+W took the layer from {d0} to {d1} m"
    );
    // With no key, nothing moves and nothing is redrawn.
    let rebuilds = v.stats().composite_rebuilds;
    v.frame(&[]);
    assert_eq!(v.stats().composite_rebuilds, rebuilds);
}

/// A Bevy world point in the vision world frame (y and z flipped), as the plugin converts.
fn bevy_to_vision(p: Vec3) -> DVec3 {
    placement_from_transform(&Transform::from_translation(p))
        .unwrap()
        .translation
}

#[test]
fn arrows_and_z_x_turn_the_selected_layer_about_its_middle() {
    let mut v = Viewer::new();
    let (layer, pivot) = v.select("logo");
    // The pivot is the middle of the flat logo card, which the scene puts 3 m in front of its
    // own camera: in its Bevy frame, z = -3.
    assert!(
        (pivot.z + 3.0).abs() < 1e-3 && pivot.x.abs() < 0.5 && pivot.y.abs() < 0.5,
        "the logo's pivot is {pivot}"
    );
    // 0.6 rad/s about the view's axes: Z rolls the layer counter-clockwise as the viewer sees
    // it, ArrowUp tips its top away from the viewer, ArrowLeft swings its right edge away.
    let a = 0.6 * DT.as_secs_f32();
    let view = v.view_transform();
    for (keys, axis, angle) in [
        (&[KeyCode::KeyZ][..], view.back(), a),
        (&[KeyCode::KeyX], view.back(), -a),
        (&[KeyCode::ArrowLeft], view.up(), a),
        (&[KeyCode::ArrowRight], view.up(), -a),
        (&[KeyCode::ArrowUp], view.right(), -a),
        (&[KeyCode::ArrowDown], view.right(), a),
        (&[KeyCode::ShiftRight, KeyCode::KeyZ], view.back(), 4.0 * a),
    ] {
        let (before, after) = layer_step(&mut v, layer, keys);
        let expected = Quat::from_axis_angle(*axis, angle) * before.rotation;
        assert!(
            angle_between(after.rotation, expected) < EPS,
            "{keys:?}: rotation {:?}, expected {expected:?}",
            after.rotation
        );
        // About its middle: the pivot stays where it was.
        assert!(
            close(after.transform_point(pivot), before.transform_point(pivot)),
            "{keys:?}: the pivot moved from {} to {}",
            before.transform_point(pivot),
            after.transform_point(pivot)
        );
        assert!(close(after.scale, before.scale));
    }
    // Z then X: back where it was.
    let before = v.layer_transform(layer);
    v.frame(&[KeyCode::KeyZ]);
    v.frame(&[KeyCode::KeyX]);
    assert_transform_eq(&v.layer_transform(layer), &before, "Z then X");
}

#[test]
fn plus_minus_and_the_wheel_scale_the_selected_layer_about_its_middle() {
    let mut v = Viewer::new();
    let (layer, pivot) = v.select("coin");
    let dt = DT.as_secs_f32();
    for (keys, factor) in [
        (&[KeyCode::Equal][..], 1.0 + dt),
        (&[KeyCode::NumpadAdd], 1.0 + dt),
        (&[KeyCode::Minus], 1.0 - dt),
        (&[KeyCode::NumpadSubtract], 1.0 - dt),
        (&[KeyCode::ShiftLeft, KeyCode::Equal], 1.0 + 4.0 * dt),
        (&[KeyCode::Equal, KeyCode::Minus], 1.0),
    ] {
        let camera = v.view_transform();
        let before = v.layer_transform(layer);
        if factor == 1.0 {
            // + and - together cancel: nothing to redraw.
            v.frame(keys);
        } else {
            layer_step(&mut v, layer, keys);
        }
        let after = v.layer_transform(layer);
        assert!(
            close(after.scale, before.scale * factor),
            "{keys:?}: scale {} from {}, expected x{factor}",
            after.scale,
            before.scale
        );
        assert!(close(
            after.transform_point(pivot),
            before.transform_point(pivot)
        ));
        assert!(angle_between(after.rotation, before.rotation) < EPS);
        assert_transform_eq(&v.view_transform(), &camera, "the camera");
    }
    // The wheel scales the layer (5 % a line), not the camera.
    *v.app.world_mut().resource_mut::<AccumulatedMouseScroll>() = AccumulatedMouseScroll {
        unit: MouseScrollUnit::Line,
        delta: Vec2::new(0.0, 1.0),
    };
    let (before, after) = layer_step(&mut v, layer, &[]);
    assert!(close(after.scale, before.scale * 1.05));
    *v.app.world_mut().resource_mut::<AccumulatedMouseScroll>() = Default::default();
    // One frame's growth is clamped to [0.5, 2]: a long frame cannot flip or explode the layer.
    v.app
        .world_mut()
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(
            200,
        )));
    let before = v.layer_transform(layer);
    v.app
        .world_mut()
        .resource_mut::<ButtonInput<KeyCode>>()
        .press(KeyCode::ShiftLeft);
    v.app
        .world_mut()
        .resource_mut::<ButtonInput<KeyCode>>()
        .press(KeyCode::Minus);
    v.app.update();
    assert!((v.dt() - 0.2).abs() < 1e-6);
    // 1 - 4 * 0.2 = 0.2, clamped to 0.5.
    assert!(close(v.layer_transform(layer).scale, before.scale * 0.5));
}

#[test]
fn f1_toggles_the_hud() {
    let mut v = Viewer::new();
    assert_eq!(v.hud_visibility(), Visibility::Visible);
    let shown = v.hud_text();
    assert!(shown.contains("[Tab] camera"), "the HUD says {shown:?}");
    v.frame(&[KeyCode::F1]);
    assert_eq!(v.hud_visibility(), Visibility::Hidden);
    assert!(!v.control().hud_visible);
    // Held, it does not flicker.
    v.frame(&[KeyCode::F1]);
    assert_eq!(v.hud_visibility(), Visibility::Hidden);
    // Hidden, the HUD is not rewritten.
    v.frame(&[KeyCode::Tab]);
    assert_eq!(v.hud_text(), shown);
    v.frame(&[KeyCode::F1]);
    assert_eq!(v.hud_visibility(), Visibility::Visible);
    let name = v.selected().unwrap().to_owned();
    assert!(v.hud_text().contains(&format!("[Tab] layer \"{name}\"")));

    // --no-hud starts hidden; F1 shows it.
    let mut v = Viewer::with_hud(false);
    assert_eq!(v.hud_visibility(), Visibility::Hidden);
    v.frame(&[KeyCode::F1]);
    assert_eq!(v.hud_visibility(), Visibility::Visible);
    assert!(v.hud_text().contains("[Tab] camera"));
}

#[test]
fn o_i_l_m_h_switch_the_view_settings() {
    let mut v = Viewer::new();
    let start = v.view().settings;
    assert_eq!(start, v.scene().view(Some(SIZE), 0).unwrap().0.settings);
    assert_eq!(v.view().overlay, ViewOverlay::Off);

    // No key: the view is not even written (its change tick stays), so nothing re-renders
    // because of the settings.
    let tick = v.view_changed();
    v.frame(&[KeyCode::KeyW]);
    v.frame(&[]);
    assert_eq!(v.view_changed(), tick);

    // Each key changes its own setting and nothing else; held, it switches once.
    let press = |v: &mut Viewer, key| {
        let tick = v.view_changed();
        v.frame(&[key]);
        assert_ne!(v.view_changed(), tick, "{key:?} did not write the view");
        let once = (v.view().settings, v.view().overlay);
        v.frame(&[key]);
        assert_eq!((v.view().settings, v.view().overlay), once, "{key:?} held");
        v.frame(&[]);
        once
    };
    let with = |f: &dyn Fn(&mut ViewSettings)| {
        let mut s = start;
        f(&mut s);
        s
    };

    let other = match start.render.order {
        TransferOrder::ZBuffer => TransferOrder::OcclusionCompatible,
        TransferOrder::OcclusionCompatible => TransferOrder::ZBuffer,
    };
    let flipped = with(&|s| s.render.order = other);
    assert_eq!(press(&mut v, KeyCode::KeyO), (flipped, ViewOverlay::Off));
    assert_eq!(press(&mut v, KeyCode::KeyO), (start, ViewOverlay::Off));

    // I switches the EWA fill, and the renderer follows: with it off no intralayer hole is
    // filled, with it on some are (the view has intralayer holes).
    let fill = start.render.intralayer_fill;
    let switched = with(&|s| s.render.intralayer_fill = !fill);
    for expected in [switched, start] {
        assert_eq!(press(&mut v, KeyCode::KeyI), (expected, ViewOverlay::Off));
        let out = v.output().unwrap().stats.render;
        assert!(out.holes.intralayer > 0, "the view has intralayer holes");
        if expected.render.intralayer_fill {
            assert!(out.filled + out.extrapolated > 0, "fill on: {out:?}");
        } else {
            assert_eq!((out.filled, out.extrapolated), (0, 0), "fill off: {out:?}");
        }
    }

    // L cycles the interlayer fill forward -> inverse -> inverse into the layers' own views ->
    // off -> forward.
    let next = |f| match f {
        InterlayerFill::Forward => InterlayerFill::Inverse,
        InterlayerFill::Inverse => InterlayerFill::InverseLayers,
        InterlayerFill::InverseLayers => InterlayerFill::Off,
        InterlayerFill::Off => InterlayerFill::Forward,
    };
    let mut fill = start.interlayer;
    for _ in 0..4 {
        fill = next(fill);
        let expected = with(&|s| s.interlayer = fill);
        assert_eq!(press(&mut v, KeyCode::KeyL), (expected, ViewOverlay::Off));
        let out = v.output().unwrap().stats.interlayer;
        if fill == InterlayerFill::Off {
            assert_eq!(out.filled, 0, "interlayer fill off: {out:?}");
        } else {
            assert!(out.filled > 0, "interlayer fill {fill:?}: {out:?}");
        }
    }
    assert_eq!(fill, start.interlayer);

    let method = match start.method {
        RenderMethod::Cached => RenderMethod::Direct,
        RenderMethod::Direct => RenderMethod::Cached,
    };
    let direct = with(&|s| s.method = method);
    assert_eq!(press(&mut v, KeyCode::KeyM), (direct, ViewOverlay::Off));
    assert_eq!(press(&mut v, KeyCode::KeyM), (start, ViewOverlay::Off));

    // H shows the holes: the view's image is the hole map, not the picture.
    let picture = view_bytes(&v);
    assert_eq!(press(&mut v, KeyCode::KeyH), (start, ViewOverlay::Holes));
    let holes = view_bytes(&v);
    let differ = picture
        .chunks_exact(4)
        .zip(holes.chunks_exact(4))
        .filter(|(a, b)| a != b)
        .count();
    assert!(differ > picture.len() / 8, "only {differ} pixels changed");
    assert_eq!(press(&mut v, KeyCode::KeyH), (start, ViewOverlay::Off));
    assert_eq!(view_bytes(&v), picture);
}

fn view_bytes(v: &Viewer) -> Vec<u8> {
    let handle = &v
        .app
        .world()
        .get::<IbrViewImage>(v.view_entity())
        .unwrap()
        .0;
    let images = v.app.world().resource::<Assets<Image>>();
    images.get(handle).unwrap().data.clone().unwrap()
}

#[test]
fn f2_saves_the_scene_with_the_moved_layer_and_keeps_the_others_as_written() {
    let mut v = Viewer::new();
    let dir = std::env::temp_dir().join(format!("ibr-viewer-save-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let target = dir.join("edited.ron");
    std::fs::write(&target, "the previous file").unwrap();
    v.app.world_mut().resource_mut::<Args>().scene = target.clone();
    let (layer, _) = v.select("chelsea");
    layer_step(&mut v, layer, &[KeyCode::KeyD]);
    layer_step(&mut v, layer, &[KeyCode::KeyZ]);
    let moved = v.layer_transform(layer);
    v.frame(&[KeyCode::F2]);
    let saved = v.control().saved.clone().unwrap();
    assert!(saved.starts_with("saved "), "{saved}");
    assert!(v.hud_text().ends_with(&saved), "the HUD shows {saved:?}");

    let original = v.scene().description.clone();
    let text = std::fs::read_to_string(&target).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let back = SceneDescription::parse(&text, &target, assets).unwrap();
    assert_eq!(back.layers.len(), original.layers.len());
    for (a, b) in back.layers.iter().zip(&original.layers) {
        if a.name == "chelsea" {
            let want = placement_from_transform(&moved).unwrap();
            let got = a.placement().unwrap();
            assert!(got.rotation.abs_diff_eq(want.rotation, 1e-9));
            assert!(got.translation.abs_diff_eq(want.translation, 1e-9));
            assert!((got.scale - want.scale).abs() < 1e-9);
            assert_eq!(a.pivot, b.pivot, "the pivot is kept");
            assert_ne!(a.pose, b.pose);
        } else {
            assert_eq!(a, b, "layer {:?} is saved as written", a.name);
        }
    }
    assert_eq!(back.camera_path, original.camera_path);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A photographs background: its cameras are known only once it is registered, so the viewer's
/// `SceneSpawned` observer spawns no view and its `RegistrationFinished` observer does, from the
/// registered source; the view's sprite shows the image the plugin made at spawn, and that image
/// holds the rendered frame.
#[test]
fn a_photographs_background_gets_its_view_when_its_registration_finishes() {
    // A fresh folder, so that the registration cache never lands in the checkout.
    let dir = std::env::temp_dir().join(format!("ibr-viewer-photos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("motorcycle")).unwrap();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    for f in ["left.png", "right.png"] {
        std::fs::copy(
            assets.join("motorcycle").join(f),
            dir.join("motorcycle").join(f),
        )
        .unwrap();
    }
    std::fs::copy(
        assets.join("motorcycle_photos.ron"),
        dir.join("motorcycle_photos.ron"),
    )
    .unwrap();
    let v = Viewer::open(&dir, "motorcycle_photos.ron", false);

    let asset = v.scene();
    assert!(
        asset.view(Some(SIZE), START_FRAME).is_none(),
        "a photographs background has no view before it is registered"
    );
    let world = v.app.world();
    let scene = v.control().scene_entity.unwrap();
    let background = v.environment().background().expect("the background joined");
    assert!(world.get::<Background>(background).is_some());
    let registration = world.get::<IbrRegistration>(background).unwrap();
    assert!(!registration.is_running());
    assert!(registration.error().is_none());
    let source = registration
        .source()
        .expect("the registration made a source");

    // The view is the one the registered cameras give, attached to the scene.
    let view = v.view_entity();
    assert_eq!(world.get::<ViewOf>(view).map(|o| o.0), Some(scene));
    let (want, transform) = asset.view_with(source, Some(SIZE), START_FRAME).unwrap();
    assert_eq!((v.view().width, v.view().height), SIZE);
    assert_eq!(v.view().intrinsics, want.intrinsics);
    assert_transform_eq(&v.view_transform(), &transform, "the view");
    assert_eq!(v.control().path_time, START_FRAME as f32);

    // One sprite shows the view's image, and the image holds the frame the plugin rendered.
    let image = world.get::<IbrViewImage>(view).unwrap().0.clone();
    let mut sprites = v
        .app
        .world()
        .try_query_filtered::<&Sprite, With<ViewSprite>>()
        .unwrap();
    let shown: Vec<_> = sprites.iter(world).map(|s| s.image.clone()).collect();
    assert_eq!(shown, vec![image]);
    let rendered = v.output().and_then(IbrViewOutput::rendered).unwrap();
    assert!(rendered.frame.covered_count() > rendered.frame.len() / 2);
    let background_colour = asset.description.output_settings().background;
    assert_eq!(view_bytes(&v), rendered.frame.to_rgba8(background_colour));
    std::fs::remove_dir_all(&dir).unwrap();
}
