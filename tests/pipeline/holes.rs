//! Hole classification on constructed frames, and on a real disocclusion between two layers.

use crate::support::PoolTurn;
use bevy_layered_ibr::exact::solid::*;
use bevy_layered_ibr::frame::NO_LAYER;
use bevy_layered_ibr::holes::{HoleKind, HoleMap, classify};
use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
use bevy_layered_ibr::vision::*;
use glam::{DVec2, DVec3};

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
    let (reference, _) = scene.reference(&rc, w, h).unwrap();
    let vc = at(f, w, h, DVec3::new(0.12, 0.0, 0.0));
    let mut r = ViewRenderer::new();
    // Completion off: the holes are checked as the EWA leaves them.
    let no_completion = RenderSettings {
        completion: false,
        ..RenderSettings::default()
    };
    let out = r.render(&[&reference], &vc, w, h, &no_completion).unwrap();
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

/// A plain, pixel-by-pixel, sequential classification (the definitions of the module
/// documentation, searched the way `classify` specifies its distances and anchors), to hold the
/// banded, run-based `classify` to.
mod reference {
    use bevy_layered_ibr::frame::NO_LAYER;
    use bevy_layered_ibr::holes::{HoleKind, crack_ends};
    use bevy_layered_ibr::vision::*;
    use std::collections::VecDeque;

    /// A pixel's class before the components are known.
    #[derive(Clone, Copy, PartialEq, Eq, Debug)]
    pub enum Class {
        Covered,
        Other,
        Crack(LayerId),
        Exterior,
    }

    #[derive(Clone, Debug, PartialEq)]
    pub struct Component {
        pub kind: HoleKind,
        pub crack: bool,
        pub pixels: Vec<u32>,
        pub layers: Vec<LayerId>,
        pub bounds: [u32; 4],
        pub touches_border: bool,
        pub max_distance: u16,
    }

    pub struct Holes {
        pub component: Vec<Option<usize>>,
        pub components: Vec<Component>,
        /// Distance (0: none found) and anchor per pixel.
        pub distance: Vec<u16>,
        pub anchor: Vec<u32>,
    }

    /// The 8-neighbours of `p`, 4-neighbours first (the order the search pushes them in).
    pub fn neighbours(w: u32, h: u32, p: u32) -> Vec<u32> {
        let (x, y) = ((p % w) as i64, (p / w) as i64);
        [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (1, -1),
            (-1, 1),
            (1, 1),
        ]
        .iter()
        .map(|&(dx, dy)| (x + dx, y + dy))
        .filter(|&(qx, qy)| qx >= 0 && qy >= 0 && qx < w as i64 && qy < h as i64)
        .map(|(qx, qy)| (qy * w as i64 + qx) as u32)
        .collect()
    }

    /// The first of the covered neighbours of `p` (of `layer`, if given) with the largest depth.
    fn farthest(f: &Frame, nb: &[u32], layer: Option<LayerId>) -> Option<u32> {
        let mut best: Option<(u32, f32)> = None;
        for &q in nb {
            let l = f.layer[q as usize];
            if l != NO_LAYER && layer.is_none_or(|k| k == l) {
                let d = f.depth[q as usize];
                if best.is_none_or(|(_, b)| d > b) {
                    best = Some((q, d));
                }
            }
        }
        best.map(|(q, _)| q)
    }

    pub fn classify(f: &Frame, margin: u16) -> Holes {
        let (w, h) = (f.width(), f.height());
        let n = f.len();
        let mut class = vec![Class::Covered; n];
        let mut distance = vec![u16::MAX; n];
        let mut anchor = vec![0u32; n];
        let mut near = Vec::new();
        // Holes, those next to covered pixels (distance 1, farthest neighbour), cracks.
        for p in 0..n as u32 {
            if f.layer[p as usize] != NO_LAYER {
                continue;
            }
            class[p as usize] = Class::Other;
            distance[p as usize] = 0;
            let nb = neighbours(w, h, p);
            let Some(a) = farthest(f, &nb, None) else {
                continue;
            };
            distance[p as usize] = 1;
            anchor[p as usize] = a;
            near.push(p);
            if let Some(([e, _], _)) = crack_ends(f, p % w, p / w) {
                let cl = f.layer[e];
                class[p as usize] = Class::Crack(cl);
                let layers: Vec<LayerId> = nb
                    .iter()
                    .map(|&q| f.layer[q as usize])
                    .filter(|&l| l != NO_LAYER)
                    .collect();
                if layers.iter().any(|&l| l != layers[0])
                    && let Some(a) = farthest(f, &nb, Some(cl))
                {
                    anchor[p as usize] = a;
                }
            }
        }
        // Breadth-first distances, up to the margin + 1 first.
        let limit = margin.saturating_add(1);
        let mut queue = near;
        let mut head = 0;
        while head < queue.len() {
            let p = queue[head];
            let here = distance[p as usize];
            if here >= limit {
                break;
            }
            head += 1;
            for q in neighbours(w, h, p) {
                if distance[q as usize] == 0 {
                    distance[q as usize] = here + 1;
                    anchor[q as usize] = anchor[p as usize];
                    queue.push(q);
                }
            }
        }
        // The exterior: deep pixels connected to the border, then `margin` rings.
        let deep = |d: u16| d == 0 || d > margin;
        let pending = |c: Class| matches!(c, Class::Other | Class::Crack(_));
        let mut core = VecDeque::new();
        let mut ext = Vec::new();
        for p in 0..n as u32 {
            let (x, y) = (p % w, p / w);
            let on_border = x == 0 || y == 0 || x + 1 == w || y + 1 == h;
            if on_border && pending(class[p as usize]) && deep(distance[p as usize]) {
                class[p as usize] = Class::Exterior;
                core.push_back(p);
            }
        }
        while let Some(p) = core.pop_front() {
            ext.push(p);
            for q in neighbours(w, h, p) {
                if pending(class[q as usize]) && deep(distance[q as usize]) {
                    class[q as usize] = Class::Exterior;
                    core.push_back(q);
                }
            }
        }
        let mut ring = ext;
        for _ in 0..margin {
            let mut next = Vec::new();
            for &p in &ring {
                for q in neighbours(w, h, p) {
                    if pending(class[q as usize]) {
                        class[q as usize] = Class::Exterior;
                        next.push(q);
                    }
                }
            }
            if next.is_empty() {
                break;
            }
            ring = next;
        }
        // The rest of the distances, not through the exterior.
        while head < queue.len() {
            let p = queue[head];
            head += 1;
            if class[p as usize] == Class::Exterior {
                continue;
            }
            let here = distance[p as usize];
            for q in neighbours(w, h, p) {
                if distance[q as usize] == 0 && class[q as usize] != Class::Exterior {
                    distance[q as usize] = here + 1;
                    anchor[q as usize] = anchor[p as usize];
                    queue.push(q);
                }
            }
        }
        // Components: 8-connected pixels of one class, numbered by their first pixel.
        let mut component = vec![None; n];
        let mut components = Vec::new();
        for s in 0..n as u32 {
            let c0 = class[s as usize];
            if c0 == Class::Covered || component[s as usize].is_some() {
                continue;
            }
            let id = components.len();
            component[s as usize] = Some(id);
            let mut pixels = vec![s];
            let mut at = 0;
            while at < pixels.len() {
                let p = pixels[at];
                at += 1;
                for q in neighbours(w, h, p) {
                    if class[q as usize] == c0 && component[q as usize].is_none() {
                        component[q as usize] = Some(id);
                        pixels.push(q);
                    }
                }
            }
            pixels.sort_unstable();
            let mut layers = Vec::new();
            if let Class::Crack(l) = c0 {
                layers.push(l);
            } else {
                for &p in &pixels {
                    for q in neighbours(w, h, p) {
                        let l = match (f.layer[q as usize], class[q as usize]) {
                            (NO_LAYER, Class::Crack(l)) => l,
                            (NO_LAYER, _) => continue,
                            (l, _) => l,
                        };
                        if !layers.contains(&l) {
                            layers.push(l);
                        }
                    }
                }
                layers.sort_unstable();
            }
            let kind = match (c0, layers.len()) {
                (Class::Exterior, _) | (_, 0) => HoleKind::Exterior,
                (_, 1) => HoleKind::Intralayer,
                _ => HoleKind::Interlayer,
            };
            components.push(Component {
                kind,
                crack: matches!(c0, Class::Crack(_)),
                pixels,
                layers,
                bounds: [0; 4],
                touches_border: false,
                max_distance: 0,
            });
        }
        // Tips: crack pixels next to an interlayer component join the first such neighbour.
        let mut moves = Vec::new();
        for c in components.iter().filter(|c| c.crack) {
            for &p in &c.pixels {
                let target = neighbours(w, h, p).into_iter().find_map(|q| {
                    component[q as usize].filter(|&k| components[k].kind == HoleKind::Interlayer)
                });
                if let Some(t) = target {
                    moves.push((p, t));
                }
            }
        }
        for &(p, t) in &moves {
            let from = component[p as usize].unwrap();
            components[from].pixels.retain(|&q| q != p);
            components[t].pixels.push(p);
            component[p as usize] = Some(t);
        }
        let mut renumber = Vec::new();
        let mut kept = Vec::new();
        for c in components {
            renumber.push(kept.len());
            if !c.pixels.is_empty() {
                kept.push(c);
            }
        }
        for c in component.iter_mut().flatten() {
            *c = renumber[*c];
        }
        for c in &mut kept {
            c.pixels.sort_unstable();
            let xs = c.pixels.iter().map(|&p| p % w);
            let ys = c.pixels.iter().map(|&p| p / w);
            c.bounds = [
                xs.clone().min().unwrap(),
                ys.clone().min().unwrap(),
                xs.max().unwrap(),
                ys.max().unwrap(),
            ];
            let [x0, y0, x1, y1] = c.bounds;
            c.touches_border = x0 == 0 || y0 == 0 || x1 + 1 == w || y1 + 1 == h;
            c.max_distance = c
                .pixels
                .iter()
                .map(|&p| match distance[p as usize] {
                    0 => u16::MAX,
                    d => d,
                })
                .max()
                .unwrap();
        }
        Holes {
            component,
            components: kept,
            distance,
            anchor,
        }
    }
}

/// Every output of `classify` into `m` equals the reference's for `f`.
fn assert_like_reference(f: &Frame, m: &mut HoleMap, margin: u16, what: &str) {
    m.set_exterior_margin(margin);
    classify(f, m);
    let r = reference::classify(f, margin);
    let n = f.len();
    assert_eq!((m.width(), m.height()), (f.width(), f.height()), "{what}");
    assert_eq!(
        m.components().len(),
        r.components.len(),
        "{what}: components"
    );
    let mut grouped = Vec::new();
    for (k, (c, rc)) in m.components().iter().zip(&r.components).enumerate() {
        let pixels = m.component_pixels(c);
        assert_eq!(pixels, &rc.pixels[..], "{what}: pixels of component {k}");
        assert_eq!(
            (c.kind, c.pixel_count as usize, c.bounds, c.touches_border),
            (rc.kind, rc.pixels.len(), rc.bounds, rc.touches_border),
            "{what}: component {k}"
        );
        assert_eq!(c.max_distance, rc.max_distance, "{what}: component {k}");
        assert_eq!(m.border_layers(c), &rc.layers[..], "{what}: component {k}");
        assert_eq!(
            m.is_crack(pixels[0] as usize),
            rc.crack,
            "{what}: component {k}"
        );
        grouped.extend_from_slice(pixels);
    }
    assert_eq!(m.hole_pixels(), &grouped[..], "{what}");
    let by_row: Vec<u32> = (0..n as u32)
        .filter(|&p| !f.is_covered(p as usize))
        .collect();
    assert_eq!(m.hole_pixels_by_row(), &by_row[..], "{what}");
    let mut counts = [0usize; 3];
    let mut components = [0usize; 3];
    for c in &r.components {
        let k = match c.kind {
            HoleKind::Intralayer => 0,
            HoleKind::Interlayer => 1,
            HoleKind::Exterior => 2,
        };
        counts[k] += c.pixels.len();
        components[k] += 1;
    }
    let got = m.counts();
    assert_eq!(
        (
            [got.intralayer, got.interlayer, got.exterior],
            got.components
        ),
        (counts, components),
        "{what}: counts"
    );
    for p in 0..n {
        assert_eq!(m.component_of(p), r.component[p], "{what}: pixel {p}");
        let want = r.component[p].and_then(|_| {
            let d = r.distance[p];
            (d > 0).then_some((r.anchor[p] as usize, d))
        });
        assert_eq!(m.anchor(p), want, "{what}: anchor of pixel {p}");
    }
    assert_eq!(
        m.crack_count(),
        r.components
            .iter()
            .filter(|c| c.crack)
            .map(|c| c.pixels.len())
            .sum::<usize>(),
        "{what}"
    );
}

/// A small deterministic generator (xorshift) for the random frames.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: u32) -> u32 {
        (self.next() % n.max(1) as u64) as u32
    }
}

/// A `w x h` frame of up to three layers (with depth steps inside them, so that some short runs
/// are no cracks), holes cut as rectangles, one- and two-pixel cracks along rows, columns and
/// diagonals, a lattice of cracks like a magnified layer's, single pixels, and empty bands
/// along the border.
fn random_frame(w: u32, h: u32, seed: u64) -> Frame {
    let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut f = Frame::new(w, h).unwrap();
    let layers = 1 + rng.below(3) as u16;
    let (sx, sy) = (rng.below(w.max(1)), rng.below(h.max(1)));
    let step = rng.below(w.max(1));
    for y in 0..h {
        for x in 0..w {
            let i = f.index(x, y);
            let l = ((x > sx) as u16 + (y > sy) as u16).min(layers - 1);
            f.layer[i] = l;
            let jump = if x > step && (y / 7) % 2 == 0 {
                0.4
            } else {
                0.0
            };
            f.depth[i] = 2.0 + l as f32 + 0.01 * x as f32 + jump;
        }
    }
    let cut = |f: &mut Frame, x: i64, y: i64| {
        if x >= 0 && y >= 0 && x < w as i64 && y < h as i64 {
            let i = f.index(x as u32, y as u32);
            f.layer[i] = NO_LAYER;
            f.depth[i] = 0.0;
        }
    };
    let area = (w * h) as u64;
    let features = 1 + (area / 900).min(60) as u32;
    for _ in 0..rng.below(features) {
        let (x0, y0) = (rng.below(w) as i64, rng.below(h) as i64);
        let (rw, rh) = (1 + rng.below(30) as i64, 1 + rng.below(30) as i64);
        for y in y0..y0 + rh {
            for x in x0..x0 + rw {
                cut(&mut f, x, y);
            }
        }
    }
    for _ in 0..rng.below(2 * features) {
        let (x0, y0) = (rng.below(w) as i64, rng.below(h) as i64);
        let len = rng.below(w.max(h)) as i64;
        let thick = 1 + rng.below(2) as i64;
        let (dx, dy) = [(1, 0), (0, 1), (1, 1), (1, -1)][rng.below(4) as usize];
        for k in 0..len {
            for t in 0..thick {
                let (ox, oy) = if dx == 0 { (t, 0) } else { (0, t) };
                cut(&mut f, x0 + k * dx + ox, y0 + k * dy + oy);
            }
        }
    }
    if rng.below(3) == 0 {
        let k = 2 + rng.below(3);
        let (ox, oy) = (rng.below(k), rng.below(k));
        for y in 0..h {
            for x in 0..w {
                if x % k == ox || y % k == oy {
                    cut(&mut f, x as i64, y as i64);
                }
            }
        }
    }
    for _ in 0..rng.below(features * 4) {
        let (x, y) = (rng.below(w) as i64, rng.below(h) as i64);
        cut(&mut f, x, y);
    }
    let (top, right) = (rng.below(12) * rng.below(2), rng.below(14) * rng.below(2));
    for y in 0..h {
        for x in 0..w {
            if y < top || x + right >= w {
                cut(&mut f, x as i64, y as i64);
            }
        }
    }
    f
}

#[test]
fn classify_equals_the_plain_reference_on_built_frames() {
    let mut m = HoleMap::new();
    // Nothing covered, in one piece and in bands; one row, one column, one pixel.
    for (w, h) in [(1280, 720), (600, 450), (7, 5), (700, 1), (1, 500), (1, 1)] {
        let f = Frame::new(w, h).unwrap();
        for margin in [4, 0] {
            assert_like_reference(
                &f,
                &mut m,
                margin,
                &format!("empty {w}x{h} margin {margin}"),
            );
        }
    }
    for (w, h) in [(700, 1), (1, 500)] {
        for seed in 0..6 {
            let f = random_frame(w, h, seed);
            assert_like_reference(&f, &mut m, 2, &format!("{w}x{h} seed {seed}"));
        }
    }
    // Just below and at the size from which the frame is cut into bands (2^18 pixels): cracks
    // and holes crossing every band border, components and an exterior spanning all bands,
    // interlayer disocclusions with crack tips.
    for (w, h) in [(513, 511), (512, 512), (1280, 720)] {
        let f = frame(w, h, |x, y| {
            let crack = x % 37 == 5 || (x % 53 == 9 && y % 40 < 30) || (x + y) % 97 == 0;
            let row_crack = y % 64 == 63 || y % 64 == 0 || y % 29 == 3;
            let hole = in_rect(x, y, 100, 40, 140, 300) || in_rect(x, y, 200, 60, 203, h);
            let edge = x + 10 >= w || y < 3;
            (!(crack || row_crack || hole || edge)).then_some(if x < 120 { 1 } else { 2 })
        });
        for margin in [4, 1, 0, 9] {
            assert_like_reference(
                &f,
                &mut m,
                margin,
                &format!("built {w}x{h} margin {margin}"),
            );
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    #[test]
    fn classify_equals_the_plain_reference_on_random_frames(
        w in 1u32..90, h in 1u32..70, seed in 0u64..u64::MAX, margin in 0u16..7,
    ) {
        let mut m = HoleMap::new();
        let f = random_frame(w, h, seed);
        assert_like_reference(&f, &mut m, margin, &format!("{w}x{h} seed {seed}"));
        // The map reused for another frame of the same size.
        let f = random_frame(w, h, seed ^ 0x55);
        assert_like_reference(&f, &mut m, margin, &format!("{w}x{h} seed {seed} again"));
    }

    #[test]
    fn classify_equals_the_plain_reference_on_random_banded_frames(
        w in 520u32..700, h in 505u32..560, seed in 0u64..u64::MAX, margin in 0u16..6,
    ) {
        let mut m = HoleMap::new();
        let f = random_frame(w, h, seed);
        assert_like_reference(&f, &mut m, margin, &format!("{w}x{h} seed {seed}"));
    }
}

/// A magnified layer's crack lattice: one- and two-pixel cracks along rows and columns every
/// `period` pixels (crossings where they meet), two layers meeting on a slanted seam, a depth step
/// inside one (so that some short runs are no cracks), whole words of holes around a single
/// covered pixel and beside one two away, and an empty band along the right border.
fn lattice(w: u32, h: u32, period: u32, offset: u32) -> Frame {
    let mut f = Frame::new(w, h).unwrap();
    for y in 0..h {
        for x in 0..w {
            let crack = x % period == offset
                || (period >= 4 && x % period == offset + 1)
                || y % (period + 1) == offset;
            let block = in_rect(x, y, 40, 20, 104, 30) && (x, y) != (70, 25);
            let bulk = in_rect(x, y, 128, 8, 192, 16);
            if crack || block || bulk || x + 3 >= w {
                continue;
            }
            let i = f.index(x, y);
            let l = if x + y / 3 < w / 2 { 1 } else { 4 };
            let step = if y > h / 2 && x % 64 < 32 { 0.3 } else { 0.0 };
            f.layer[i] = l;
            f.depth[i] = 2.0 + l as f32 + step + 0.001 * x as f32;
        }
    }
    if w > 127 && h > 12 {
        let i = f.index(126, 12);
        f.layer[i] = 1;
        f.depth[i] = 3.0;
    }
    f
}

#[test]
fn classify_equals_the_plain_reference_on_crack_lattices() {
    let mut m = HoleMap::new();
    // In bands and in one piece; widths a multiple of the scan's 32-pixel words and not.
    for (w, h) in [(640, 420), (601, 437), (197, 61)] {
        for (period, offset) in [(2, 0), (3, 1), (4, 2), (5, 0), (7, 3)] {
            let f = lattice(w, h, period, offset);
            for margin in [4, 1] {
                assert_like_reference(
                    &f,
                    &mut m,
                    margin,
                    &format!("lattice {w}x{h} period {period} offset {offset} margin {margin}"),
                );
            }
        }
    }
}

/// Every pixel drawn at random: a hole with probability `holes` / 8, else one of four layers at
/// one of three depths (two of them within the crack tolerance): runs of every shape, ended by
/// different layers along the row, the column and the diagonals, so that every tie between them
/// is met.
fn mosaic(w: u32, h: u32, holes: u32, seed: u64) -> Frame {
    let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let mut f = Frame::new(w, h).unwrap();
    for i in 0..f.len() {
        if rng.below(8) < holes {
            continue;
        }
        f.layer[i] = rng.below(4) as LayerId;
        f.depth[i] = [2.0, 2.05, 3.0][rng.below(3) as usize];
    }
    f
}

#[test]
fn classify_equals_the_plain_reference_on_mosaics() {
    let mut m = HoleMap::new();
    for (w, h) in [(600, 450), (131, 77)] {
        for holes in [3, 5, 6, 7] {
            let f = mosaic(w, h, holes, (w + holes) as u64);
            assert_like_reference(&f, &mut m, 2, &format!("mosaic {w}x{h} holes {holes}/8"));
        }
    }
}

/// [`assert_like_reference`] with the bands on the compute pool, then on the calling thread
/// alone: the bands of the scan and of the labelling join the same way on either.
fn assert_like_reference_both_ways(f: &Frame, m: &mut HoleMap, margin: u16, what: &str) {
    let turn = PoolTurn::take();
    for serial in [false, true] {
        turn.set_serial(serial);
        assert_like_reference(f, m, margin, &format!("{what}, serial {serial}"));
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(16))]
    #[test]
    fn classify_equals_the_plain_reference_on_one_thread_and_on_the_pool(
        w in 520u32..700, h in 505u32..560, seed in 0u64..u64::MAX, margin in 0u16..6,
    ) {
        let mut m = HoleMap::new();
        let f = random_frame(w, h, seed);
        assert_like_reference_both_ways(&f, &mut m, margin, &format!("{w}x{h} seed {seed}"));
    }
}

/// A frame the bundled scenes' transfer leaves along their camera paths at 1280x720 (every
/// fill off, so the frame is the classification's input), path frames first, middle and last:
/// real cracks of magnified layers, disocclusions between twelve cut-outs and the exterior
/// beyond the references. With each, what it is, its exterior margin, the counts of the
/// renderer's own classification and the scene's depth tolerance (completion's).
type SceneFrame = (String, Frame, u16, bevy_layered_ibr::holes::HoleCounts, f32);

/// See [`SceneFrame`].
fn scenes_frames() -> Vec<SceneFrame> {
    use bevy_layered_ibr::scene::SceneDescription;
    use bevy_layered_ibr::view::{EnvironmentRenderer, InterlayerFill};
    let (w, h) = (1280, 720);
    let mut out = Vec::new();
    for name in ["twelve_layers.ron", "motorcycle.ron"] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("assets")
            .join(name);
        let desc = SceneDescription::load(&path).unwrap();
        let env = desc.build_environment().unwrap().environment;
        let mut settings = desc.output_settings().view_settings();
        settings.render.intralayer_fill = false;
        settings.render.crack_fill = false;
        settings.render.completion = false;
        settings.interlayer = InterlayerFill::Off;
        settings.extend_unseen = false;
        let margin = settings.render.exterior_margin;
        let bg = env.reference_cameras()[0];
        let k = desc
            .camera_path
            .intrinsics_for((w, h), &bg.intrinsics, env.reference_size());
        let count = desc.frame_count().max(1);
        let mut renderer = EnvironmentRenderer::new();
        for frame in [0, count / 2, count - 1] {
            let cam = Camera::new(k, desc.camera_path.pose_at(frame).compose(&bg.pose));
            let out_view = renderer.render(&env, &cam, w, h, &settings).unwrap();
            // The renderer classified this very frame: the test sees real holes.
            assert!(out_view.holes.counts().total() > 0, "{name} frame {frame}");
            out.push((
                format!("{name} frame {frame}"),
                out_view.frame.clone(),
                margin,
                out_view.holes.counts(),
                settings.render.depth_tolerance,
            ));
        }
    }
    out
}

/// [`scenes_frames`] classified on the pool and on one thread like the plain reference.
#[test]
fn classify_equals_the_plain_reference_on_the_scenes_frames() {
    let mut m = HoleMap::new();
    for (what, f, margin, counts, _) in scenes_frames() {
        assert_like_reference_both_ways(&f, &mut m, margin, &what);
        assert_eq!(m.counts(), counts, "{what}");
    }
}

/// [`scenes_frames`] completed from their classification's hole pixels (as the view does) on
/// the pool and on one thread, bit for bit like the plain completion (flood fill, walks,
/// whole pyramids); one scratch for all frames, so that what a frame leaves in it cannot leak
/// into the next.
#[test]
fn completion_equals_the_plain_reference_on_the_scenes_frames() {
    use bevy_layered_ibr::fill::completion::{CompletionFill, complete_reference};
    let (mut m, mut fill) = (HoleMap::new(), CompletionFill::new());
    for (what, f, margin, _, tolerance) in scenes_frames() {
        m.set_exterior_margin(margin);
        classify(&f, &mut m);
        let mut plain = f.clone();
        let n = complete_reference(&mut plain, tolerance);
        assert!(n > 0, "{what}");
        let turn = PoolTurn::take();
        for serial in [false, true] {
            turn.set_serial(serial);
            let mut fast = f.clone();
            assert_eq!(
                fill.fill(&mut fast, m.hole_pixels_by_row(), tolerance),
                n,
                "{what}, serial {serial}"
            );
            assert!(
                fast == plain,
                "{what}, serial {serial}: differs from the plain one"
            );
        }
    }
}
