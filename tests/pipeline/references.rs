//! N reference views: the selection of the nearest references per view, the merge of three or
//! more by depth, the angular weighting, and the cached composite of a background with more
//! than two views, against exact ray-cast renders.

use bevy_layered_ibr::exact::{Card, ExactScene, PixelClasses, Plane, Texture};
use bevy_layered_ibr::metrics::psnr;
use bevy_layered_ibr::references::{ReferenceMerge, ReferenceSettings};
use bevy_layered_ibr::view::{EnvironmentRenderer, ViewRenderer, ViewSettings};
use bevy_layered_ibr::vision::*;
use glam::{DMat3, DQuat, DVec2, DVec3};

const W: u32 = 160;
const H: u32 = 120;

fn camera_at(focal: f64, centre: DVec3) -> Camera {
    Camera::new(
        Intrinsics::new(focal, DVec2::new(W as f64 / 2.0, H as f64 / 2.0)),
        Pose::from_center(DMat3::IDENTITY, centre),
    )
}

/// A slanted textured plane and two cards in front of it.
fn scene() -> ExactScene {
    let tex = |period: f64, phase: [f64; 3], base: [f64; 3]| Texture {
        period,
        phase,
        base,
    };
    let card = |w: u32, h: u32, round: bool, depth: f64, t: Texture, at: DVec3| Card {
        width: w,
        height: h,
        round,
        depth,
        focal: 200.0,
        texture: t,
        placement: Placement::new(DQuat::IDENTITY, at, 1.0),
    };
    ExactScene {
        background: Plane {
            z0: 6.0,
            slope: 0.1,
            texture: tex(1.3, [0.0, 2.1, 4.2], [150.0, 120.0, 100.0]),
            step: None,
        },
        cards: vec![
            card(
                50,
                40,
                true,
                3.5,
                tex(9.0, [1.0, 0.3, 2.5], [70.0, 170.0, 90.0]),
                DVec3::new(-0.4, 0.1, 0.0),
            ),
            card(
                36,
                36,
                false,
                4.5,
                tex(7.0, [2.0, 4.0, 0.5], [80.0, 100.0, 190.0]),
                DVec3::new(0.7, -0.5, 0.0),
            ),
        ],
    }
}

/// Four references around the view: left, right, above, below, all looking down +Z.
fn surrounding() -> Vec<Camera> {
    [
        DVec3::new(-0.6, 0.0, 0.0),
        DVec3::new(0.6, 0.0, 0.0),
        DVec3::new(0.0, -0.45, 0.0),
        DVec3::new(0.0, 0.45, 0.0),
    ]
    .map(|c| camera_at(200.0, c))
    .to_vec()
}

fn with_references(count: usize, merge: ReferenceMerge) -> ViewSettings {
    let mut s = ViewSettings::default();
    s.render.references = ReferenceSettings { count, merge };
    s
}

#[test]
fn more_references_complete_a_view_no_pair_sees_and_score_higher() {
    let scene = scene();
    let cameras = surrounding();
    let refs: Vec<ReferenceView> = cameras
        .iter()
        .map(|c| scene.flat_view(c, W, H).unwrap())
        .collect();
    // Wider than every reference, between them: each pair leaves part of it outside.
    let view = camera_at(150.0, DVec3::new(0.05, 0.02, 0.0));
    let truth = scene.cast(&view, W, H, |_| true).unwrap();
    let outside = |refs: &[ReferenceView]| {
        PixelClasses::count(&PixelClasses::new(&truth, &view, refs).outside)
    };
    let all_four = outside(&refs);
    for a in 0..4 {
        for b in a + 1..4 {
            let pair = [refs[a].clone(), refs[b].clone()];
            assert!(
                outside(&pair) > all_four + 500,
                "pair {a},{b} leaves {} outside, all four {all_four}",
                outside(&pair)
            );
        }
    }
    let env = scene.flat_environment(&cameras, W, H).unwrap();
    assert_eq!(env.composite().views.len(), 4);
    let mut r = EnvironmentRenderer::new();
    let two = with_references(2, ReferenceMerge::ZTest);
    let out = r.render(&env, &view, W, H, &two).unwrap();
    let (covered2, frame2) = (out.stats.covered, out.frame.color.clone());
    assert_eq!(out.stats.references, 2);
    // The nearest two: above (0.47 away) and below (0.43), not left (0.65) or right (0.55).
    let four = with_references(4, ReferenceMerge::ZTest);
    let out = r.render(&env, &view, W, H, &four).unwrap();
    assert_eq!(out.stats.references, 4);
    let (covered4, frame4) = (out.stats.covered, out.frame.color.clone());
    assert!(
        covered4 > covered2 + 1000,
        "covered by the transfer: 4 references {covered4}, 2 {covered2}"
    );
    let p2 = psnr(&frame2, &truth.color, None).unwrap();
    let p4 = psnr(&frame4, &truth.color, None).unwrap();
    assert!(
        p4 > p2 + 1.0,
        "whole frame: 4 references {p4:.2} dB, 2 {p2:.2} dB"
    );
}

#[test]
fn the_renderer_transfers_only_the_selected_references() {
    let scene = scene();
    let cameras = surrounding();
    let refs: Vec<ReferenceView> = cameras
        .iter()
        .map(|c| scene.flat_view(c, W, H).unwrap())
        .collect();
    let all: Vec<&ReferenceView> = refs.iter().collect();
    let mut r = ViewRenderer::new();
    let s = |count| RenderSettings {
        references: ReferenceSettings {
            count,
            ..Default::default()
        },
        ..RenderSettings::default()
    };
    // Next to the right camera, a little below: right and below are nearest.
    let view = camera_at(200.0, DVec3::new(0.5, 0.1, 0.0));
    r.render(&all, &view, W, H, &s(2)).unwrap();
    assert_eq!(r.selected(), &[1, 3]);
    // The same two given alone render the same frame, bit for bit.
    let frame = r.output().frame.clone();
    let mut alone = ViewRenderer::new();
    alone
        .render(&[&refs[1], &refs[3]], &view, W, H, &s(2))
        .unwrap();
    assert_eq!(alone.output().frame.color, frame.color);
    assert_eq!(alone.output().frame.depth, frame.depth);
    r.render(&all, &view, W, H, &s(1)).unwrap();
    assert_eq!(r.selected(), &[1]);
    r.render(&all, &view, W, H, &s(9)).unwrap();
    assert_eq!(r.selected(), &[0, 1, 2, 3]);
    // Given maps, every reference is used, whatever the count.
    let maps: Vec<TransferMap> = refs
        .iter()
        .map(|x| TransferMap::new(&x.camera, &view).unwrap())
        .collect();
    let out = r.render_with_maps(&all, &maps, W, H, &s(1)).unwrap();
    assert_eq!(out.stats.references, 4);
    assert_eq!(r.selected(), &[0, 1, 2, 3]);
    let e = r.render(&all, &view, W, H, &s(0)).unwrap_err();
    assert!(e.to_string().contains("references.count"), "{e}");
}

/// A `W x H` reference from `camera` of a fronto-parallel plane at depth `z`, in one colour,
/// covered where `inside(x, y)`.
fn flat(
    camera: Camera,
    z: f32,
    color: [u8; 4],
    inside: impl Fn(u32, u32) -> bool,
) -> ReferenceView {
    let mut f = Frame::new(W, H).unwrap();
    for y in 0..H {
        for x in 0..W {
            if inside(x, y) {
                let i = f.index(x, y);
                f.color[i] = color;
                f.depth[i] = z;
                f.layer[i] = 0;
            }
        }
    }
    ReferenceView::new(camera, f).unwrap()
}

#[test]
fn three_references_merge_by_depth_whatever_their_order() {
    // A wall at depth 4 seen by the first, a nearer square at depth 2 seen by the second only,
    // a farther wall at 6 seen by the third: the view shows the square in front of the wall,
    // and the farther wall nowhere the wall is.
    let k = 200.0;
    let a = camera_at(k, DVec3::new(-0.2, 0.0, 0.0));
    let b = camera_at(k, DVec3::new(0.2, 0.0, 0.0));
    let c = camera_at(k, DVec3::new(0.0, 0.2, 0.0));
    let wall = flat(a, 4.0, [200, 0, 0, 255], |_, _| true);
    let square = flat(b, 2.0, [0, 200, 0, 255], |x, y| {
        (60..100).contains(&x) && (40..80).contains(&y)
    });
    let far = flat(c, 6.0, [0, 0, 200, 255], |_, _| true);
    let view = camera_at(k, DVec3::ZERO);
    let s = RenderSettings {
        references: ReferenceSettings {
            count: 3,
            ..Default::default()
        },
        completion: false,
        ..RenderSettings::default()
    };
    for order in [
        [&wall, &square, &far],
        [&far, &square, &wall],
        [&square, &far, &wall],
    ] {
        let mut r = ViewRenderer::new();
        let out = r.render(&order, &view, W, H, &s).unwrap();
        assert_eq!(out.stats.references, 3);
        // The square seen from 0.2 to the left at depth 2 lands 20 px to the right of where b
        // has it: columns 80..120 of the view hold it (checked well inside).
        for y in 45..75 {
            for x in 85..115 {
                let i = out.frame.index(x, y);
                assert_eq!(out.frame.color[i], [0, 200, 0, 255], "({x}, {y})");
                assert!((out.frame.depth[i] - 2.0).abs() < 1e-3);
            }
        }
        // Beside it the wall (`wall` covers columns up to 150 of the view), never the far one.
        for y in (5..115).step_by(7) {
            for x in (20..75).chain(125..148) {
                let i = out.frame.index(x, y);
                assert_eq!(out.frame.color[i], [200, 0, 0, 255], "({x}, {y})");
                assert!((out.frame.depth[i] - 4.0).abs() < 1e-3);
            }
        }
    }
}

#[test]
fn angular_weighting_blends_two_references_that_see_one_surface() {
    // One wall at depth 4, seen red by the reference at x = 0 and blue by the one at x = 1 (a
    // view-dependent surface); the view at x = 0.25.
    let k = 200.0;
    let a = flat(camera_at(k, DVec3::ZERO), 4.0, [200, 0, 0, 255], |_, _| {
        true
    });
    let b = flat(camera_at(k, DVec3::X), 4.0, [0, 0, 200, 255], |_, _| true);
    let view = camera_at(k, DVec3::new(0.25, 0.0, 0.0));
    let s = |merge| RenderSettings {
        references: ReferenceSettings { count: 2, merge },
        completion: false,
        ..RenderSettings::default()
    };
    let mut r = ViewRenderer::new();
    let z = r
        .render(&[&a, &b], &view, W, H, &s(ReferenceMerge::ZTest))
        .unwrap();
    let i = z.frame.index(W / 2, H / 2);
    assert_eq!(
        z.frame.color[i],
        [200, 0, 0, 255],
        "the z-test keeps the first reference"
    );
    assert_eq!(z.stats.blended, 0);
    let out = r
        .render(&[&a, &b], &view, W, H, &s(ReferenceMerge::Angular))
        .unwrap();
    assert!(out.stats.blended > 0);
    // Where both see the wall, the weights are 1 / angle at the wall point between each
    // reference's ray and the view's: for a view a quarter of the way from a to b, about 3 : 1
    // straight ahead.
    let angle = |p: DVec3, c: DVec3| {
        (c - p)
            .cross(view.center() - p)
            .length()
            .atan2((c - p).dot(view.center() - p))
    };
    for x in [45, 60, W / 2, 100, 140] {
        let i = out.frame.index(x, H / 2);
        let p = view.back_project(DVec2::new(x as f64 + 0.5, H as f64 / 2.0 + 0.5), 4.0);
        let (ta, tb) = (angle(p, DVec3::ZERO), angle(p, DVec3::X));
        let wa = (1.0 / ta) / (1.0 / ta + 1.0 / tb);
        let want = [200.0 * wa, 0.0, 200.0 * (1.0 - wa)];
        let got = out.frame.color[i];
        for ch in 0..3 {
            assert!(
                (got[ch] as f64 - want[ch]).abs() <= 1.0,
                "column {x}, channel {ch}: {got:?} against {want:?}"
            );
        }
        if x == W / 2 {
            assert!((wa - 0.75).abs() < 0.01, "{wa}");
        }
    }
    // Toward the left edge only a sees the wall (b's image starts at column 38 of the view):
    // a's colour, unblended.
    let edge = out.frame.index(10, H / 2);
    assert_eq!(out.frame.color[edge], [200, 0, 0, 255]);
}

#[test]
fn a_background_with_three_views_redraws_only_the_changed_layer() {
    let scene = scene();
    let cameras = [
        camera_at(200.0, DVec3::new(-0.5, 0.0, 0.0)),
        camera_at(200.0, DVec3::new(0.5, 0.0, 0.0)),
        camera_at(200.0, DVec3::new(0.0, 0.4, 0.0)),
    ];
    let mut env = scene.layered_environment(&cameras, W, H).unwrap();
    assert_eq!(env.composite().views.len(), 3);
    for id in env.layer_ids() {
        assert_eq!(
            env.drawings(id).len(),
            3,
            "layer {id}: one drawing per viewpoint"
        );
        assert_eq!(env.draw_count(id), 1);
    }
    let moved = Placement::new(
        DQuat::IDENTITY,
        scene.cards[1].placement.translation + DVec3::new(0.1, 0.0, 0.0),
        1.0,
    );
    env.set_placement(2, moved).unwrap();
    let report = env.update();
    assert_eq!(report.redrawn, vec![2]);
    assert!(report.merged && report.failed.is_empty());
    assert_eq!(env.draw_count(0), 1);
    assert_eq!(env.draw_count(1), 1);
    assert_eq!(env.draw_count(2), 2);
    // The composite is what a fresh one of the moved scene is.
    let mut moved_scene = scene.clone();
    moved_scene.cards[1].placement = moved;
    let fresh = moved_scene.layered_environment(&cameras, W, H).unwrap();
    for (a, b) in env.composite().views.iter().zip(&fresh.composite().views) {
        assert_eq!(a.frame.color, b.frame.color);
        assert_eq!(a.frame.layer, b.frame.layer);
    }
    // A view renders from it with every reference used.
    let view = camera_at(200.0, DVec3::new(0.1, 0.1, 0.0));
    let mut r = EnvironmentRenderer::new();
    let out = r
        .render(
            &env,
            &view,
            W,
            H,
            &with_references(3, ReferenceMerge::ZTest),
        )
        .unwrap();
    assert_eq!(out.stats.references, 3);
}

#[test]
fn bad_reference_lists_are_refused_naming_the_view() {
    let scene = scene();
    let c = |x: f64| camera_at(200.0, DVec3::new(x, 0.0, 0.0));
    let view = |x: f64| scene.flat_view(&c(x), W, H).unwrap();
    let e = Environment::new("bg", LayerSource::views(vec![])).unwrap_err();
    assert!(e.to_string().contains("no reference view"), "{e}");
    let e = Environment::new(
        "bg",
        LayerSource::views(vec![view(0.0), view(0.5), view(0.0)]),
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains("reference views 1 and 3 are the same camera"),
        "{e}"
    );
    let mut nan = view(0.5);
    nan.camera.pose.translation.y = f64::NAN;
    let e =
        Environment::new("bg", LayerSource::views(vec![view(0.0), view(1.0), nan])).unwrap_err();
    assert!(e.to_string().contains("camera of reference view 3"), "{e}");
    // A layer's own views alike: the layer fails, the others draw.
    let mut env = Environment::new("bg", LayerSource::views(vec![view(0.0), view(1.0)])).unwrap();
    let dup = env
        .add_layer(
            "dup",
            LayerSource::views(vec![view(0.2), view(0.4), view(0.2)]),
            Placement::IDENTITY,
        )
        .unwrap();
    let report = env.update();
    assert_eq!(report.failed.len(), 1);
    assert_eq!(report.failed[0].0, dup);
    let e = env.layer_error(dup).unwrap().to_string();
    assert!(e.contains("reference views 1 and 3"), "{e}");
    assert_eq!(env.drawings(0).len(), 2);
}

// ---------------------------------------------------------------------------------------------
// The scene format: a `views:` list on a depth-image layer.

/// A fresh folder for one test's files.
fn folder(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ibr-references-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Writes `view.frame` as `{stem}.png` (alpha 0 where uncovered) and `{stem}.pfm` (its depth,
/// +inf where uncovered).
fn write_view(dir: &std::path::Path, stem: &str, view: &ReferenceView) {
    use bevy_layered_ibr::io::{FloatImage, write_pfm, write_png_rgba};
    let f = &view.frame;
    let color: Vec<[u8; 4]> = (0..f.len())
        .map(|i| if f.is_covered(i) { f.color[i] } else { [0; 4] })
        .collect();
    write_png_rgba(
        dir.join(format!("{stem}.png")),
        f.width(),
        f.height(),
        &color,
    )
    .unwrap();
    let depth = FloatImage {
        width: f.width(),
        height: f.height(),
        channels: 1,
        data: (0..f.len())
            .map(|i| {
                if f.is_covered(i) {
                    f.depth[i]
                } else {
                    f32::INFINITY
                }
            })
            .collect(),
    };
    write_pfm(dir.join(format!("{stem}.pfm")), &depth).unwrap();
}

/// A scene whose background is view 1 (`view1.png`, `view1.pfm`) with `views` after it.
fn scene_with_views(views: &str) -> String {
    format!(
        r#"(
    layers: [
        (
            name: "wall",
            source: DepthImage(
                color: "view1.png",
                depth: (path: "view1.pfm"),
                intrinsics: (focal: 200.0, principal: (80.0, 60.0)),
                views: [{views}],
            ),
        ),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0))]),
)"#
    )
}

/// The four surrounding views written to a folder: view 1 is the left camera, so the scene's
/// positions are relative to it.
fn four_views(name: &str) -> (std::path::PathBuf, Vec<ReferenceView>, String) {
    let dir = folder(name);
    let scene = scene();
    let cameras = surrounding();
    let refs: Vec<ReferenceView> = cameras
        .iter()
        .map(|c| scene.flat_view(c, W, H).unwrap())
        .collect();
    for (k, r) in refs.iter().enumerate() {
        write_view(&dir, &format!("view{}", k + 1), r);
    }
    let origin = cameras[0].center();
    let views: Vec<String> = cameras[1..]
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let p = c.center() - origin;
            format!(
                "(color: \"view{n}.png\", camera: (position: ({}, {}, {})), depth: (path: \"view{n}.pfm\"))",
                p.x,
                p.y,
                p.z,
                n = k + 2
            )
        })
        .collect();
    (dir, refs, views.join(", "))
}

#[test]
fn a_scene_lists_any_number_of_views_and_round_trips() {
    let (dir, refs, views) = four_views("round-trip");
    let text = scene_with_views(&views);
    let scene = SceneDescription::parse(&text, "four.ron", &dir).unwrap();
    let again = SceneDescription::parse(&scene.to_ron().unwrap(), "four.ron", &dir).unwrap();
    assert_eq!(again, scene);
    assert!(scene.to_ron().unwrap().contains("views:"));
    let built = scene.build_environment().unwrap();
    let env = &built.environment;
    assert_eq!(env.reference_cameras().len(), 4);
    // The views are the ray-cast ones, moved into view 1's frame.
    let origin = refs[0].camera.center();
    for (got, want) in env.composite().views.iter().zip(&refs) {
        assert!((got.camera.center() - (want.camera.center() - origin)).length() < 1e-12);
        assert_eq!(got.frame.color, want.frame.color);
        assert_eq!(got.frame.depth, want.frame.depth);
    }
    // Rendered with every view, it is the in-memory environment's render.
    let view_at = |c: DVec3| camera_at(150.0, c);
    let memory = scene_environment_in_memory(&refs, origin);
    let (mut a, mut b) = (EnvironmentRenderer::new(), EnvironmentRenderer::new());
    let s = with_references(4, ReferenceMerge::ZTest);
    let v = view_at(DVec3::new(0.65, 0.02, 0.0));
    let from_file = a.render(env, &v, W, H, &s).unwrap().frame.color.clone();
    let in_memory = b.render(&memory, &v, W, H, &s).unwrap().frame.color.clone();
    assert_eq!(from_file, in_memory);
    // A scene without views writes none (the 2-view shorthand stays as it was).
    let plain = SceneDescription::parse(&scene_with_views(""), "one.ron", &dir).unwrap();
    assert!(!plain.to_ron().unwrap().contains("views:"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_layer_with_more_views_than_the_limit_is_refused_before_any_file_is_read() {
    // Every pair of a layer's views is compared for coincident cameras and each is a whole
    // image: a scene listing thousands of views must stop at the limit, naming it.
    let (dir, _, views) = four_views("view-limit");
    let text = scene_with_views(&views);
    let limits = bevy_layered_ibr::limits::Limits {
        layer_views: 3,
        ..Default::default()
    };
    let e = SceneDescription::parse_with(&text, "many.ron", &dir, &limits)
        .and_then(|s| s.validate())
        .expect_err("4 views over a limit of 3")
        .to_string();
    assert!(
        e.contains("layer_views") && e.contains("reference views") && e.contains("many.ron"),
        "{e}"
    );
    // At the limit it loads.
    let limits = bevy_layered_ibr::limits::Limits {
        layer_views: 4,
        ..Default::default()
    };
    let scene = SceneDescription::parse_with(&text, "many.ron", &dir, &limits).unwrap();
    assert_eq!(
        scene
            .build_environment()
            .unwrap()
            .environment
            .reference_cameras()
            .len(),
        4
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The flat environment of `refs` with every camera moved so that `origin` is the world origin.
fn scene_environment_in_memory(refs: &[ReferenceView], origin: DVec3) -> Environment {
    let moved: Vec<ReferenceView> = refs
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.camera.pose = Pose::from_center(DMat3::IDENTITY, r.camera.center() - origin);
            r
        })
        .collect();
    let mut env = Environment::new("wall", LayerSource::views(moved)).unwrap();
    env.update();
    env
}

/// The error of building the scene `views` gives, as text.
fn build_error(dir: &std::path::Path, views: &str) -> String {
    match SceneDescription::parse(&scene_with_views(views), "bad.ron", dir)
        .and_then(|s| s.build_environment().map(|_| ()))
    {
        Err(e) => e.to_string(),
        Ok(()) => panic!("{views}: built"),
    }
}

#[test]
fn bad_view_lists_in_a_scene_name_the_layer_the_view_and_the_file() {
    let (dir, refs, _) = four_views("bad");
    let layer = "layer 0 (background \"wall\")";
    let v = |n: usize, pos: &str| {
        format!(
            "(color: \"view{n}.png\", camera: (position: {pos}), depth: (path: \"view{n}.pfm\"))"
        )
    };
    // Two views with the same camera.
    let e = build_error(
        &dir,
        &format!("{}, {}", v(2, "(1.2, 0.0, 0.0)"), v(3, "(1.2, 0.0, 0.0)")),
    );
    assert!(e.contains(layer), "{e}");
    assert!(e.contains("view3.png"), "{e}");
    assert!(
        e.contains("reference views 2 and 3 are the same camera"),
        "{e}"
    );
    // A third view at view 1's centre, turned.
    let turned = "(color: \"view3.png\", camera: (position: (0.0, 0.0, 0.0), rotation_deg: (0.0, 10.0, 0.0)))";
    let e = build_error(&dir, &format!("{}, {turned}", v(2, "(1.2, 0.0, 0.0)")));
    assert!(e.contains(layer) && e.contains("view3.png"), "{e}");
    assert!(
        e.contains("reference views 1 and 3 have the same centre"),
        "{e}"
    );
    // A depth map of another size than its image.
    let small = Frame::new(W / 2, H / 2).unwrap();
    write_view(
        &dir,
        "small",
        &ReferenceView::new(refs[0].camera, small).unwrap(),
    );
    let e = build_error(
        &dir,
        &format!(
            "{}, (color: \"view3.png\", camera: (position: (0.6, -0.45, 0.0)), depth: (path: \"small.pfm\"))",
            v(2, "(1.2, 0.0, 0.0)")
        ),
    );
    assert!(e.contains(layer), "{e}");
    assert!(
        e.contains("small.pfm of view 3 (for colour image") && e.contains("view3.png"),
        "{e}"
    );
    assert!(e.contains("is 80x60, expected 160x120"), "{e}");
    // NaN in a camera.
    let e = build_error(
        &dir,
        &format!("{}, {}", v(2, "(1.2, 0.0, 0.0)"), v(3, "(NaN, 0.0, 0.0)")),
    );
    assert!(
        e.contains("wall") && e.contains("view 3") && e.contains("view3.png"),
        "{e}"
    );
    assert!(e.contains("non-finite"), "{e}");
    // A third view without a camera.
    let e = build_error(
        &dir,
        &format!("{}, (color: \"view3.png\")", v(2, "(1.2, 0.0, 0.0)")),
    );
    assert!(
        e.contains("wall") && e.contains("view 3") && e.contains("view3.png"),
        "{e}"
    );
    assert!(e.contains("a camera is needed"), "{e}");
    // Both forms at once.
    let both = scene_with_views(&v(2, "(1.2, 0.0, 0.0)")).replace(
        "views: [",
        "second_view: (color: \"view2.png\", camera: (position: (1.2, 0.0, 0.0))),\n                views: [",
    );
    let e = SceneDescription::parse(&both, "bad.ron", &dir)
        .and_then(|s| s.build_environment().map(|_| ()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("wall") && e.contains("both second_view and views"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_interlayer_fill_reads_only_the_selected_references() {
    // The layered input (the background's views and two cut-outs) from four references around
    // the view, the first at the origin (the cut-outs are placed relative to it); the view is
    // nearest to the first (left) and the last (below).
    let scene = scene();
    let shift = DVec3::new(0.6, 0.0, 0.0);
    let cameras: Vec<Camera> = surrounding()
        .iter()
        .map(|c| camera_at(200.0, c.center() + shift))
        .collect();
    let view = camera_at(200.0, DVec3::new(0.15, 0.3, -0.2));
    let two = with_references(2, ReferenceMerge::ZTest);
    let env = scene.layered_environment(&cameras, W, H).unwrap();
    let mut r = EnvironmentRenderer::new();
    let out = r.render(&env, &view, W, H, &two).unwrap();
    let frame = out.frame.clone();
    assert_eq!(r.selected(), &[0, 3]);
    let stats = r.stats().interlayer;
    assert!(stats.hole_pixels > 0 && stats.filled > 0, "{stats:?}");
    // The forward fill transfers the hidden samples of the two selected references only.
    let hidden = |k: usize| -> usize {
        env.composite()
            .unexposed
            .iter()
            .map(|lists| lists.get(k).map_or(0, Vec::len))
            .sum()
    };
    assert!(hidden(1) + hidden(2) > 0);
    assert_eq!(stats.work, hidden(0) + hidden(3));
    // So the view is the one the environment of those two references alone gives, bit for bit.
    let pair = scene
        .layered_environment(&[cameras[0], cameras[3]], W, H)
        .unwrap();
    let mut alone = EnvironmentRenderer::new();
    let out = alone.render(&pair, &view, W, H, &two).unwrap();
    assert_eq!(out.frame.color, frame.color);
    assert_eq!(out.frame.depth, frame.depth);
    assert_eq!(alone.stats().interlayer, stats);
    // Inverse mapping likewise.
    let mut inverse = two;
    inverse.interlayer = bevy_layered_ibr::view::InterlayerFill::Inverse;
    let a = r.render(&env, &view, W, H, &inverse).unwrap().frame.clone();
    let b = alone.render(&pair, &view, W, H, &inverse).unwrap();
    assert_eq!(a.color, b.frame.color);
    assert_eq!(a.depth, b.frame.depth);
}
