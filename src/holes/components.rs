//! Hole components and the layers bordering each (intralayer or interlayer).

use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::parallel::task_pool;

use super::*;

/// Union-find root of run `r`, halving the path on the way.
#[inline]
pub(super) fn find(parent: &mut [u32], mut r: u32) -> u32 {
    while parent[r as usize] != r {
        let up = parent[parent[r as usize] as usize];
        parent[r as usize] = up;
        r = up;
    }
    r
}

/// Up to two distinct layers, and whether there were more.
#[derive(Clone, Copy, Debug)]
pub(super) struct LayerPair {
    pub(super) layers: [LayerId; 2],
    pub(super) more: bool,
}

impl LayerPair {
    pub(super) const EMPTY: LayerPair = LayerPair {
        layers: [NO_LAYER; 2],
        more: false,
    };

    #[inline(always)]
    pub(super) fn add(&mut self, l: LayerId) {
        if l == self.layers[0] || l == self.layers[1] {
        } else if self.layers[0] == NO_LAYER {
            self.layers[0] = l;
        } else if self.layers[1] == NO_LAYER {
            self.layers[1] = l;
        } else {
            self.more = true;
        }
    }

    pub(super) fn merge(&mut self, other: &LayerPair) {
        self.more |= other.more;
        for &l in &other.layers {
            if l != NO_LAYER {
                self.add(l);
            }
        }
    }
}

/// Calls `f` with the layer each pixel 8-adjacent to `run` gives its component's border: a
/// covered pixel's layer, a crack pixel's (from its class in `label`).
#[inline(always)]
pub(super) fn each_border_layer(
    layer: &[LayerId],
    label: &[u32],
    g: Grid,
    run: &Run,
    mut f: impl FnMut(LayerId),
) {
    let (w, h) = (g.w as usize, g.h as usize);
    let (y, x0, x1) = (run.y as usize, run.x0 as usize, run.x1 as usize);
    let mut offer = |q: usize| match layer[q] {
        NO_LAYER if is_crack(label[q]) => f((label[q] - CRACK) as LayerId),
        NO_LAYER => {}
        l => f(l),
    };
    if x0 > 0 {
        offer(y * w + x0 - 1);
    }
    if x1 < w {
        offer(y * w + x1);
    }
    let (lo, hi) = (x0.saturating_sub(1), (x1 + 1).min(w));
    for yy in [y.wrapping_sub(1), y + 1] {
        if yy >= h {
            continue;
        }
        let (a, b) = (yy * w + lo, yy * w + hi);
        // Most rows beside a run are covered by one layer, or all holes: one vectorised test.
        let seg = &layer[a..b];
        let (mn, mx) = seg
            .iter()
            .fold((NO_LAYER, 0), |(mn, mx), &l| (mn.min(l), mx.max(l)));
        if mn == mx && mn != NO_LAYER {
            offer(a);
        } else if mn == NO_LAYER && mx == NO_LAYER && !label[a..b].iter().any(|&c| is_crack(c)) {
        } else {
            (a..b).for_each(&mut offer);
        }
    }
}

/// Step 4a of [`classify`], for one band: the runs of equal class of the band's hole pixels
/// (`holes`, row-major), with the largest distance among their pixels and the layers bordering
/// them. Only reads the classes, so the bands run at once.
pub(super) fn band_runs(
    frame: &Frame,
    g: Grid,
    label: &[u32],
    distance: &[u16],
    holes: &[u32],
    runs: &mut Vec<Run>,
) {
    runs.clear();
    let mut next = u32::MAX;
    for &p in holes {
        let class = label[p as usize];
        if p == next
            && let Some(r) = runs.last_mut()
            && r.class == class
        {
            r.x1 += 1;
            next = if r.x1 < g.w { p + 1 } else { u32::MAX };
            continue;
        }
        let (x, y) = g.xy(p);
        next = if x + 1 < g.w { p + 1 } else { u32::MAX };
        runs.push(Run::new(x, y, class));
    }
    let w = g.w as usize;
    let layer = &frame.layer[..];
    for run in runs.iter_mut() {
        let start = run.y as usize * w;
        // 0 (no covered pixel found) counts as the largest: `d - 1` wraps to it.
        let top = distance[start + run.x0 as usize..start + run.x1 as usize]
            .iter()
            .fold(0u16, |m, &d| m.max(d.wrapping_sub(1)));
        run.max_d = if top == u16::MAX { top } else { top + 1 };
        if !is_crack(run.class) {
            let mut pair = LayerPair::EMPTY;
            each_border_layer(layer, label, g, run, |l| pair.add(l));
            run.border = pair;
        }
    }
}

/// Step 4 of [`classify`]: the runs of equal class of every band (`band_runs`), joined across
/// consecutive rows, become the components; their pixels, bounds, border layers and kinds. Then
/// the labels, a band at a time.
pub(super) fn label_components(
    frame: &Frame,
    g: Grid,
    map: &mut HoleMap,
    per: usize,
    bands: usize,
) {
    {
        let HoleMap {
            label,
            distance,
            bands: band_list,
            ..
        } = map;
        let (label, distance) = (&label[..], &distance[..]);
        let list = &mut band_list[..bands];
        if bands == 1 {
            for band in list.iter_mut() {
                band_runs(frame, g, label, distance, &band.holes, &mut band.runs);
            }
        } else {
            task_pool().scope(|scope| {
                for band in list.iter_mut() {
                    scope.spawn(async move {
                        band_runs(frame, g, label, distance, &band.holes, &mut band.runs);
                    });
                }
            });
        }
    }
    let HoleMap {
        label,
        components,
        pixels,
        layers,
        scan,
        stamp,
        runs,
        row_first,
        parent,
        order,
        offsets,
        bands: band_list,
        firsts,
        sets,
        ..
    } = map;
    let w = g.w as usize;
    let h = g.h as usize;
    runs.clear();
    for band in &band_list[..bands] {
        runs.extend_from_slice(&band.runs);
    }
    row_first.clear();
    row_first.resize(h + 1, 0);
    let mut row = 0usize;
    for (r, run) in runs.iter().enumerate() {
        while row <= run.y as usize {
            row_first[row] = r as u32;
            row += 1;
        }
    }
    while row <= h {
        row_first[row] = runs.len() as u32;
        row += 1;
    }
    let runs = &runs[..];
    let nruns = runs.len();
    parent.clear();
    parent.extend(0..nruns as u32);
    join_rows(runs, row_first, parent);
    // Component ids in the order of their first run; `order` holds each run's component.
    order.clear();
    order.resize(nruns, 0);
    firsts.clear();
    for r in 0..nruns {
        let root = find(&mut parent[..], r as u32) as usize;
        order[r] = if root == r {
            firsts.push(r as u32);
            firsts.len() as u32 - 1
        } else {
            order[root]
        };
    }
    let ncomp = firsts.len() as u32;
    // Pixel counts, then where each component's pixels go (counting sort, row-major within).
    let nc = ncomp as usize;
    offsets.clear();
    offsets.resize(nc + 1, 0);
    for (r, run) in runs.iter().enumerate() {
        offsets[order[r] as usize + 1] += run.x1 - run.x0;
    }
    for c in 0..nc {
        offsets[c + 1] += offsets[c];
    }
    components.reserve(nc);
    for c in 0..nc {
        components.push(HoleComponent {
            kind: HoleKind::Exterior,
            pixel_count: offsets[c + 1] - offsets[c],
            touches_border: false,
            bounds: [u32::MAX, u32::MAX, 0, 0],
            max_distance: 0,
            crack: false,
            pixels: (offsets[c], offsets[c + 1]),
            layers: (0, 0),
        });
    }
    // Border layers gathered per component: up to two here, more in a second pass below.
    sets.clear();
    sets.resize(nc, LayerPair::EMPTY);
    pixels.clear();
    pixels.resize(scan.len(), 0);
    let mut more = false;
    // `offsets[c]` becomes the next free slot of component c.
    for (r, run) in runs.iter().enumerate() {
        let c = order[r] as usize;
        let comp = &mut components[c];
        let b = &mut comp.bounds;
        b[0] = b[0].min(run.x0);
        b[1] = b[1].min(run.y);
        b[2] = b[2].max(run.x1 - 1);
        b[3] = b[3].max(run.y);
        comp.max_distance = comp.max_distance.max(run.max_d);
        let start = (run.y as usize * w + run.x0 as usize) as u32;
        let at = offsets[c] as usize;
        let len = (run.x1 - run.x0) as usize;
        for (slot, p) in pixels[at..at + len].iter_mut().zip(start..) {
            *slot = p;
        }
        offsets[c] += len as u32;
        let set = &mut sets[c];
        set.merge(&run.border);
        more |= set.more;
    }
    // Components bordered by more than two layers: their runs' neighbours again, while `label`
    // still holds the classes, one component at a time (runs grouped by component).
    let by_comp = offsets;
    let mut grouped = std::mem::take(parent);
    if more {
        by_comp.clear();
        by_comp.resize(nc + 1, 0);
        for r in 0..nruns {
            by_comp[order[r] as usize + 1] += 1;
        }
        for c in 0..nc {
            by_comp[c + 1] += by_comp[c];
        }
        grouped.clear();
        grouped.resize(nruns, 0);
        // `by_comp[c]` is the cursor of component c; afterwards it is where c's runs end.
        for r in 0..nruns {
            let c = order[r] as usize;
            grouped[by_comp[c] as usize] = r as u32;
            by_comp[c] += 1;
        }
    }
    let layer = &frame.layer[..];
    let mut counts = HoleCounts::default();
    for c in 0..nc {
        let first_layer = layers.len();
        let class = runs[firsts[c] as usize].class;
        if is_crack(class) {
            layers.push((class - CRACK) as LayerId);
        } else if sets[c].more {
            let mark = c as u32;
            let start = if c == 0 { 0 } else { by_comp[c - 1] as usize };
            for &r in &grouped[start..by_comp[c] as usize] {
                each_border_layer(layer, label, g, &runs[r as usize], |l| {
                    if let Some(s) = stamp.get_mut(l as usize)
                        && *s != mark
                    {
                        *s = mark;
                        layers.push(l);
                    }
                });
            }
        } else {
            layers.extend(sets[c].layers.iter().filter(|&&l| l != NO_LAYER));
        }
        let mine = &mut layers[first_layer..];
        mine.sort_unstable();
        let kind = match (class, mine.len()) {
            (EXTERIOR, _) | (_, 0) => HoleKind::Exterior,
            (_, 1) => HoleKind::Intralayer,
            _ => HoleKind::Interlayer,
        };
        let comp = &mut components[c];
        comp.kind = kind;
        comp.crack = is_crack(class);
        comp.layers = (first_layer as u32, layers.len() as u32);
        let [x0, y0, x1, y1] = comp.bounds;
        comp.touches_border = x0 == 0 || y0 == 0 || x1 as usize == w - 1 || y1 as usize == h - 1;
        let count = comp.pixel_count as usize;
        counts.components[kind.index()] += 1;
        match kind {
            HoleKind::Intralayer => counts.intralayer += count,
            HoleKind::Interlayer => counts.interlayer += count,
            HoleKind::Exterior => counts.exterior += count,
        }
    }
    *parent = grouped;
    // A stamp equal to a later frame's component index must not survive: reset the used ones.
    for &l in layers.iter() {
        if let Some(s) = stamp.get_mut(l as usize) {
            *s = u32::MAX;
        }
    }
    map.counts = counts;
    // Labels last (the border layers above read the classes), a band at a time.
    let order = &map.order[..];
    let runs = &map.runs[..];
    let mut first = 0;
    let pieces = map
        .label
        .chunks_mut(per * w)
        .zip(map.bands[..bands].iter())
        .enumerate()
        .map(|(b, (rows, band))| {
            let range = first..first + band.runs.len();
            first = range.end;
            (b, rows, range)
        });
    let fill = |b: usize, rows: &mut [u32], range: std::ops::Range<usize>| {
        let y0 = b * per;
        for r in range {
            let run = runs[r];
            let start = (run.y as usize - y0) * w;
            rows[start + run.x0 as usize..start + run.x1 as usize].fill(order[r]);
        }
    };
    if bands == 1 {
        for (b, rows, range) in pieces {
            fill(b, rows, range);
        }
    } else {
        task_pool().scope(|scope| {
            for (b, rows, range) in pieces {
                scope.spawn(async move { fill(b, rows, range) });
            }
        });
    }
}
