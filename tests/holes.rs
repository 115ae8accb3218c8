//! Hole classification on constructed frames, and on a real disocclusion between two layers.

mod ibr_scenes;

use bevy_layered_ibr::prelude::*;
use bevy_layered_ibr::render::holes::{HoleKind, HoleMap, classify};
use bevy_layered_ibr::render::view::{RenderSettings, ViewRenderer};
use glam::{DVec2, DVec3};
use ibr_scenes::*;

/// A frame covered by `layer_of(x, y)` (`None`: a hole).
fn frame(w: u32, h: u32, layer_of: impl Fn(u32, u32) -> Option<LayerId>) -> Frame {
    let mut f = Frame::new(w, h).unwrap();
    for y in 0..h {
        for x in 0..w {
            let i = f.index(x, y);
            if let Some(l) = layer_of(x, y) {
                f.layer[i] = l;
                f.depth[i] = 1.0 + l as f32;
                f.color[i] = [10 * l as u8, 100, 200, 255];
            }
        }
    }
    f
}

fn in_rect(x: u32, y: u32, x0: u32, y0: u32, x1: u32, y1: u32) -> bool {
    (x0..x1).contains(&x) && (y0..y1).contains(&y)
}

#[test]
fn a_hole_inside_one_layer_is_intralayer() {
    let f = frame(20, 16, |x, y| (!in_rect(x, y, 5, 6, 9, 9)).then_some(3));
    let mut m = HoleMap::new();
    classify(&f, &mut m);
    assert_eq!(m.components().len(), 1);
    let c = &m.components()[0];
    assert_eq!(
        (c.kind, c.pixel_count, c.touches_border),
        (HoleKind::Intralayer, 12, false)
    );
    assert_eq!(c.bounds, [5, 6, 8, 8]);
    assert_eq!(m.border_layers(c), &[3]);
    assert_eq!(m.counts().intralayer, 12);
    assert_eq!(m.kind_at(6, 7), Some(HoleKind::Intralayer));
    assert_eq!(m.kind_at(4, 7), None);
    // Anchors are covered pixels at the chessboard distance.
    let (a, d) = m.anchor(f.index(6, 7)).unwrap();
    assert!(f.is_covered(a));
    assert_eq!(d, 2);
    let (ax, ay) = ((a % 20) as i32, (a / 20) as i32);
    assert_eq!((ax - 6).abs().max((ay - 7).abs()), 2);
}

#[test]
fn a_hole_between_two_layers_is_interlayer_and_names_both() {
    // Layer 0 left, layer 7 right, a hole across the seam, and a second hole inside layer 7.
    let f = frame(24, 12, |x, y| {
        if in_rect(x, y, 9, 3, 14, 8) || in_rect(x, y, 18, 2, 20, 4) {
            None
        } else {
            Some(if x < 12 { 0 } else { 7 })
        }
    });
    let mut m = HoleMap::new();
    classify(&f, &mut m);
    assert_eq!(m.components().len(), 2);
    let inter = m
        .components()
        .iter()
        .find(|c| c.kind == HoleKind::Interlayer)
        .unwrap();
    assert_eq!(m.border_layers(inter), &[0, 7]);
    assert_eq!(inter.pixel_count, 25);
    let intra = m
        .components()
        .iter()
        .find(|c| c.kind == HoleKind::Intralayer)
        .unwrap();
    assert_eq!(m.border_layers(intra), &[7]);
    let counts = m.counts();
    assert_eq!(
        (counts.interlayer, counts.intralayer, counts.exterior),
        (25, 4, 0)
    );
    assert_eq!(counts.components, [1, 1, 0]);
    // Component pixels partition the holes.
    let mut all: Vec<u32> = m
        .components()
        .iter()
        .flat_map(|c| m.component_pixels(c).to_vec())
        .collect();
    all.sort_unstable();
    let holes: Vec<u32> = (0..f.len() as u32)
        .filter(|&i| !f.is_covered(i as usize))
        .collect();
    assert_eq!(all, holes);
    assert_eq!(m.pixels_of_kind(HoleKind::Interlayer).count(), 25);
}

#[test]
fn holes_open_onto_the_frame_border_are_exterior_unless_thin() {
    let margin = HoleMap::new().exterior_margin() as u32;
    // A band wider than the margin on the right: exterior. A thin one at the top: it keeps its
    // border's kind (a magnified grid ending short of the edge).
    let (w, h) = (40u32, 30u32);
    let f = frame(w, h, |x, y| {
        (x < w - (margin + 4) && y >= margin - 2).then_some(1)
    });
    let mut m = HoleMap::new();
    classify(&f, &mut m);
    assert_eq!(m.kind_at(w - 1, 15), Some(HoleKind::Exterior));
    assert_eq!(
        m.kind_at(w - margin - 4, 15),
        Some(HoleKind::Exterior),
        "the rim goes with the band"
    );
    assert_eq!(m.kind_at(5, 0), Some(HoleKind::Intralayer));
    assert_eq!(
        m.counts().exterior + m.counts().intralayer,
        f.len() - f.covered_count()
    );
    // A one-pixel crack running into the band: cut off within the margin of the band's core,
    // intralayer elsewhere.
    let f = frame(w, h, |x, y| (x < w - 12 && y != 10).then_some(1));
    classify(&f, &mut m);
    assert_eq!(m.kind_at(w - 1, 10), Some(HoleKind::Exterior));
    assert_eq!(m.kind_at(3, 10), Some(HoleKind::Intralayer));
    assert_eq!(
        m.kind_at(w - 12 - margin - 1, 10),
        Some(HoleKind::Intralayer)
    );
    // Nothing covered at all: one exterior hole, no anchors.
    let f = frame(8, 6, |_, _| None);
    classify(&f, &mut m);
    assert_eq!(m.components().len(), 1);
    assert_eq!(m.components()[0].kind, HoleKind::Exterior);
    assert_eq!(m.anchor(3), None);
    assert!(m.border_layers(&m.components()[0]).is_empty());
    // Margin 0: any hole touching the border is exterior.
    let f = frame(10, 10, |x, y| (x != 0 || y != 5).then_some(2));
    m.set_exterior_margin(0);
    classify(&f, &mut m);
    assert_eq!(m.kind_at(0, 5), Some(HoleKind::Exterior));
    m.set_exterior_margin(4);
    classify(&f, &mut m);
    assert_eq!(m.kind_at(0, 5), Some(HoleKind::Intralayer));
}

#[test]
fn components_are_eight_connected_and_maps_are_reusable() {
    // Two diagonal hole pixels are one component; a map reused at another size forgets the
    // previous frame.
    let f = frame(6, 6, |x, y| {
        (!((x, y) == (2, 2) || (x, y) == (3, 3))).then_some(0)
    });
    let mut m = HoleMap::new();
    let big = frame(50, 40, |x, y| {
        (!in_rect(x, y, 10, 10, 30, 20)).then_some(if x < 20 { 4 } else { 5 })
    });
    classify(&big, &mut m);
    assert_eq!(m.counts().interlayer, 200);
    classify(&f, &mut m);
    assert_eq!((m.width(), m.height()), (6, 6));
    assert_eq!(m.components().len(), 1);
    assert_eq!(m.components()[0].pixel_count, 2);
    assert_eq!(m.border_layers(&m.components()[0]), &[0]);
    assert_eq!(m.counts().interlayer, 0);
}

#[test]
fn the_hole_picture_colours_kinds_and_dims_covered_pixels() {
    let f = frame(30, 20, |x, y| {
        if in_rect(x, y, 20, 0, 30, 20) || in_rect(x, y, 4, 4, 6, 6) || in_rect(x, y, 9, 8, 12, 11)
        {
            None
        } else {
            Some(if x < 10 { 0 } else { 1 })
        }
    });
    let mut m = HoleMap::new();
    classify(&f, &mut m);
    let rgba = m.to_rgba(&f);
    assert_eq!(rgba.len(), 30 * 20 * 4);
    let px = |x: usize, y: usize| -> [u8; 4] {
        rgba[(y * 30 + x) * 4..(y * 30 + x) * 4 + 4]
            .try_into()
            .unwrap()
    };
    assert_eq!(px(4, 4), HoleKind::Intralayer.color());
    assert_eq!(px(10, 9), HoleKind::Interlayer.color());
    assert_eq!(px(25, 10), HoleKind::Exterior.color());
    let colours = [
        HoleKind::Intralayer.color(),
        HoleKind::Interlayer.color(),
        HoleKind::Exterior.color(),
    ];
    assert!(colours[0] != colours[1] && colours[1] != colours[2] && colours[0] != colours[2]);
    let g = px(0, 0);
    assert!(
        g[0] == g[1] && g[1] == g[2] && g[0] < 160,
        "covered pixels are a dim grey: {g:?}"
    );
}

#[test]
fn a_disocclusion_between_two_layers_is_interlayer_and_not_blended() {
    // A board (layer 1) in front of a wall (layer 0); moving sideways uncovers wall that the
    // reference does not see, next to the board.
    let (w, h, f) = (160u32, 120u32, 140.0);
    let board = Shape::Rect {
        center: DVec3::new(0.0, 0.0, 2.0),
        u: DVec3::X,
        v: DVec3::Y,
        half: DVec2::new(0.35, 0.3),
    };
    let scene = Scene::default()
        .with(wall(5.0), 0, SMOOTH)
        .with(board, 1, BOX);
    let rc = at(f, w, h, DVec3::ZERO);
    let (reference, _) = scene.reference(&rc, w, h);
    let vc = at(f, w, h, DVec3::new(0.12, 0.0, 0.0));
    let mut r = ViewRenderer::new();
    let out = r
        .render(&[&reference], &vc, w, h, &RenderSettings::default())
        .unwrap();
    let inter: Vec<_> = out
        .holes
        .components()
        .iter()
        .filter(|c| c.kind == HoleKind::Interlayer)
        .collect();
    assert!(!inter.is_empty(), "{:?}", out.stats);
    // The disocclusion: a band about f t (1/Z_board - 1/Z_wall) = 5 px wide beside the board.
    let big = inter.iter().max_by_key(|c| c.pixel_count).unwrap();
    assert_eq!(out.holes.border_layers(big), &[0, 1]);
    let width = big.bounds[2] - big.bounds[0] + 1;
    assert!(
        (4..=7).contains(&width),
        "disocclusion {width} px wide: {big:?}"
    );
    // EWA fills intralayer holes only: the interlayer ones stay empty.
    assert_eq!(
        out.remaining(HoleKind::Interlayer),
        out.stats.holes.interlayer
    );
    // The intralayer holes left are the thin strip on the right that the reference never saw
    // (within the exterior margin of the frame edge, so not exterior, but with no preimage).
    let margin = out.holes.exterior_margin() as u32;
    let left: Vec<u32> = out
        .holes
        .pixels_of_kind(HoleKind::Intralayer)
        .filter(|&p| !out.frame.is_covered(p as usize))
        .collect();
    assert_eq!(left.len(), out.stats.unfilled);
    assert!(
        left.iter().all(|&p| p % w >= w - margin),
        "unfilled intralayer pixels away from the edge"
    );
}

#[test]
fn a_crack_that_runs_into_a_disocclusion_between_layers_stays_intralayer() {
    // Layer 1 on the left, layer 2 on the right, a band of holes 3 px wide between them (a
    // disocclusion between layers), and a one-pixel crack inside layer 1 (row 10) and a
    // two-pixel one inside layer 2 (rows 4 and 5) that both run into the band.
    let f = frame(40, 20, |x, y| {
        let band = (15..18).contains(&x);
        let crack1 = y == 10 && (3..15).contains(&x);
        let crack2 = (4..6).contains(&y) && (18..35).contains(&x);
        (!(band || crack1 || crack2)).then_some(if x < 15 { 1 } else { 2 })
    });
    let mut m = HoleMap::new();
    classify(&f, &mut m);
    for x in 3..14 {
        assert_eq!(m.kind_at(x, 10), Some(HoleKind::Intralayer), "({x}, 10)");
        assert!(m.is_crack(f.index(x, 10)));
    }
    for x in 19..35 {
        for y in 4..6 {
            assert_eq!(m.kind_at(x, y), Some(HoleKind::Intralayer), "({x}, {y})");
        }
    }
    // The crack pixels next to the band go with it (a disocclusion's narrow end looks like a
    // crack).
    assert_eq!(m.kind_at(14, 10), Some(HoleKind::Interlayer));
    for y in 0..20 {
        for x in 15..18 {
            assert_eq!(m.kind_at(x, y), Some(HoleKind::Interlayer), "({x}, {y})");
        }
    }
    let band = m.components()[m.component_of(f.index(16, 0)).unwrap()].clone();
    assert_eq!(m.border_layers(&band), &[1, 2]);
    assert_eq!(band.pixel_count, 60 + 1 + 2);
    let crack = &m.components()[m.component_of(f.index(5, 10)).unwrap()];
    assert_eq!(m.border_layers(crack), &[1]);
    assert_eq!(crack.pixel_count, 11);
    assert_eq!(
        m.counts().interlayer + m.counts().intralayer,
        f.len() - f.covered_count()
    );
    // A crack pixel's anchor is a neighbour of its layer.
    let (a, d) = m.anchor(f.index(20, 4)).unwrap();
    assert_eq!((f.layer[a], d), (2, 1));
}
