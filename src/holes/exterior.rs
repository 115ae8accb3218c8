//! The exterior: hole pixels no reference sees, found on runs with a union-find.

use super::*;

/// Joins each run with the runs of the row above that touch it (8-connected: their column
/// ranges overlap once widened by one) and have its class; the earlier run stays the root, so
/// that roots come in row-major order.
pub(super) fn join_rows(runs: &[Run], row_first: &[u32], parent: &mut [u32]) {
    for y in 1..row_first.len().saturating_sub(1) {
        let (a0, a1) = (row_first[y - 1] as usize, row_first[y] as usize);
        let b1 = row_first[y + 1] as usize;
        let mut i = a0;
        for j in a1..b1 {
            let b = runs[j];
            while i < a1 && runs[i].x1 < b.x0 {
                i += 1;
            }
            let mut k = i;
            while k < a1 && runs[k].x0 <= b.x1 {
                if runs[k].class == b.class {
                    let (ra, rb) = (find(parent, k as u32), find(parent, j as u32));
                    if ra != rb {
                        let (lo, hi) = (ra.min(rb), ra.max(rb));
                        parent[hi as usize] = lo;
                    }
                }
                k += 1;
            }
        }
    }
}

/// Step 3 of [`classify`]: the exterior, hole pixels farther than the margin from every sample
/// that connect to the frame border through such pixels (the *core*), grown by the margin so
/// that the rim between them and the samples goes with them.
///
/// Within the margin of a core pixel every pixel is a hole (its breadth-first distance is its
/// chessboard distance to the nearest covered pixel), so the growth through the hole is the
/// plain chessboard dilation of the core: done on runs, rows widened by the margin and merged
/// with the rows within the margin.
pub(super) fn exterior(g: Grid, map: &mut HoleMap) {
    let (w, h) = (g.w, g.h);
    let margin = map.exterior_margin;
    let m = margin as u32;
    let HoleMap {
        label,
        distance,
        far,
        scan,
        runs,
        row_first,
        parent,
        spans,
        span_rows,
        merged,
        ..
    } = map;
    // Runs of deep pixels: with margin 0 every hole, else some of those with no covered
    // neighbour.
    let deep = |d: u16| d == 0 || d > margin;
    let source = if margin == 0 { &scan[..] } else { &far[..] };
    runs.clear();
    row_first.clear();
    row_first.resize(h as usize + 1, 0);
    let mut row = 0usize;
    let mut next = u32::MAX;
    for &p in source {
        if !deep(distance[p as usize]) {
            continue;
        }
        if p == next
            && let Some(r) = runs.last_mut()
        {
            r.x1 += 1;
            next = if r.x1 < w { p + 1 } else { u32::MAX };
            continue;
        }
        let (x, y) = g.xy(p);
        next = if x + 1 < w { p + 1 } else { u32::MAX };
        while row <= y as usize {
            row_first[row] = runs.len() as u32;
            row += 1;
        }
        runs.push(Run::new(x, y, 0));
    }
    if runs.is_empty() {
        return;
    }
    while row <= h as usize {
        row_first[row] = runs.len() as u32;
        row += 1;
    }
    parent.clear();
    parent.extend(0..runs.len() as u32);
    join_rows(runs, row_first, parent);
    // Roots of the deep sets that reach the frame border (`class` marks them).
    for r in 0..runs.len() {
        let run = runs[r];
        if run.y == 0 || run.y + 1 == h || run.x0 == 0 || run.x1 == w {
            let root = find(parent, r as u32) as usize;
            runs[root].class = 1;
        }
    }
    // The core's rows widened by the margin: `spans`, grouped by row in `span_rows`
    // (row, first, end).
    spans.clear();
    span_rows.clear();
    for r in 0..runs.len() {
        let root = find(parent, r as u32) as usize;
        if runs[root].class == 0 {
            continue;
        }
        let run = runs[r];
        let (a, b) = (run.x0.saturating_sub(m), run.x1.saturating_add(m).min(w));
        match span_rows.last_mut() {
            Some(last) if last.0 == run.y => {
                // Runs of a row come left to right, so their widened spans start in order.
                let top = &mut spans[last.2 as usize - 1];
                if a <= top.1 {
                    top.1 = top.1.max(b);
                } else {
                    spans.push((a, b));
                    last.2 += 1;
                }
            }
            _ => {
                spans.push((a, b));
                span_rows.push((run.y, spans.len() as u32 - 1, spans.len() as u32));
            }
        }
    }
    // Each row takes the union of the spans of the core rows within the margin.
    let (mut lo, mut hi) = (0usize, 0usize);
    let first = span_rows.first().map_or(0, |r| r.0.saturating_sub(m));
    let last = span_rows
        .last()
        .map_or(0, |r| r.0.saturating_add(m).min(h - 1));
    for y in first..=last {
        while lo < span_rows.len() && span_rows[lo].0.saturating_add(m) < y {
            lo += 1;
        }
        while hi < span_rows.len() && span_rows[hi].0 <= y.saturating_add(m) {
            hi += 1;
        }
        if lo >= hi {
            continue;
        }
        let at = y as usize * w as usize;
        let mut fill = |(a, b): (u32, u32)| label[at + a as usize..at + b as usize].fill(EXTERIOR);
        if hi - lo == 1 {
            let (_, s0, s1) = span_rows[lo];
            spans[s0 as usize..s1 as usize]
                .iter()
                .copied()
                .for_each(fill);
            continue;
        }
        merged.clear();
        for &(_, s0, s1) in &span_rows[lo..hi] {
            merged.extend_from_slice(&spans[s0 as usize..s1 as usize]);
        }
        merged.sort_unstable();
        let mut cur = merged[0];
        for &(a, b) in &merged[1..] {
            if a <= cur.1 {
                cur.1 = cur.1.max(b);
            } else {
                fill(cur);
                cur = (a, b);
            }
        }
        fill(cur);
    }
}

/// Stage 3 of the classification: every crack pixel 8-adjacent to an interlayer component
/// joins it (the first such neighbour's, decided on the labelling before any pixel moves);
/// crack components left empty go, and the pixel lists, bounds and counts follow.
///
/// Cost: the tips are found from the interlayer pixels (8-adjacency is symmetric, so the crack
/// pixels next to one are all there is to look at), in pieces on the pool, reading only the
/// labels: what a pixel joins does not depend on the others. Then only the components that
/// lost or gained a pixel are listed again (their pixels filtered and merged with the tips they
/// gain, bounds and largest distance recomputed); the others' lists are copied, and relabelled
/// where an emptied component before them shifts their index.
pub(super) fn join_tips(g: Grid, map: &mut HoleMap, bands: usize) {
    if map.counts.interlayer == 0 {
        return;
    }
    {
        let HoleMap {
            label,
            components,
            pixels,
            inter,
            bands: band_list,
            ..
        } = map;
        inter.clear();
        for c in components.iter().filter(|c| c.kind == HoleKind::Interlayer) {
            inter.extend_from_slice(&pixels[c.pixels.0 as usize..c.pixels.1 as usize]);
        }
        let (label, components) = (&label[..], &components[..]);
        let list = &mut band_list[..bands];
        let per = inter.len().div_ceil(bands).max(1);
        if bands == 1 || inter.len() < MIN_PARALLEL_TIPS {
            for (k, band) in list.iter_mut().enumerate() {
                let part = if k == 0 { &inter[..] } else { &[] };
                tips_beside(g, label, components, part, &mut band.tips);
            }
        } else {
            let mut parts = inter.chunks(per);
            task_pool().scope(|scope| {
                for band in list.iter_mut() {
                    let part = parts.next().unwrap_or(&[]);
                    scope.spawn(
                        async move { tips_beside(g, label, components, part, &mut band.tips) },
                    );
                }
            });
        }
    }
    let HoleMap {
        label,
        distance,
        components,
        pixels,
        keys,
        moved,
        changed,
        offsets: remap,
        counts,
        bands: band_list,
        ..
    } = map;
    // The tips by joining component, then pixel (row-major), for the merges below.
    keys.clear();
    for band in &band_list[..bands] {
        keys.extend_from_slice(&band.tips);
    }
    if keys.is_empty() {
        return;
    }
    // A crack pixel beside several interlayer pixels was found by each.
    keys.sort_unstable();
    keys.dedup();
    changed.clear();
    changed.resize(components.len(), false);
    for &key in keys.iter() {
        let (t, p) = ((key >> 32) as u32, key as u32);
        let from = label[p as usize] as usize;
        label[p as usize] = t;
        components[from].pixel_count -= 1;
        components[t as usize].pixel_count += 1;
        changed[from] = true;
        changed[t as usize] = true;
    }
    counts.intralayer -= keys.len();
    counts.interlayer += keys.len();
    // New component indices, without the emptied ones.
    remap.clear();
    let mut kept = 0u32;
    for c in components.iter() {
        remap.push(kept);
        if c.pixel_count > 0 {
            kept += 1;
        } else {
            counts.components[c.kind.index()] -= 1;
        }
    }
    // The pixel lists again, row-major within each component, into `moved`.
    moved.clear();
    let mut gained = keys.iter().peekable();
    let mut slot = 0;
    for k in 0..components.len() {
        let old = components[k].pixels;
        let list = &pixels[old.0 as usize..old.1 as usize];
        if components[k].pixel_count == 0 {
            continue;
        }
        let start = moved.len() as u32;
        let mut c = components[k].clone();
        if changed[k] {
            // Its own pixels that stayed, merged with the tips it gains (both row-major).
            let kk = k as u32;
            let mut tips_in = std::iter::from_fn(|| {
                gained
                    .next_if(|&&key| (key >> 32) as u32 == kk)
                    .map(|&key| key as u32)
            })
            .peekable();
            for &p in list.iter().filter(|&&p| label[p as usize] == kk) {
                while let Some(t) = tips_in.next_if(|&t| t < p) {
                    moved.push(t);
                }
                moved.push(p);
            }
            moved.extend(tips_in);
            c.bounds = [u32::MAX, u32::MAX, 0, 0];
            c.max_distance = 0;
            for &p in &moved[start as usize..] {
                let (x, y) = g.xy(p);
                let b = &mut c.bounds;
                b[0] = b[0].min(x);
                b[1] = b[1].min(y);
                b[2] = b[2].max(x);
                b[3] = b[3].max(y);
                c.max_distance = c.max_distance.max(match distance[p as usize] {
                    0 => u16::MAX,
                    d => d,
                });
            }
            let [x0, y0, x1, y1] = c.bounds;
            c.touches_border = x0 == 0 || y0 == 0 || x1 == g.w - 1 || y1 == g.h - 1;
        } else {
            moved.extend_from_slice(list);
        }
        c.pixels = (start, moved.len() as u32);
        let new = remap[k];
        // Where the index stays, its gained tips hold it already.
        if new != k as u32 {
            for &p in &moved[start as usize..] {
                label[p as usize] = new;
            }
        }
        components[slot] = c;
        slot += 1;
    }
    components.truncate(slot);
    std::mem::swap(pixels, moved);
}

/// Below this many interlayer pixels [`join_tips`] looks for the tips on the calling thread.
const MIN_PARALLEL_TIPS: usize = 4096;

/// [`join_tips`] for some interlayer pixels (`inter`): the crack pixels among their
/// 8-neighbours, each with the interlayer component it joins (the first in
/// [`Grid::each_neighbour`] order among its own neighbours), as `(component << 32) | pixel`
/// in `tips` (a pixel once per interlayer pixel beside it).
fn tips_beside(
    g: Grid,
    label: &[u32],
    components: &[HoleComponent],
    inter: &[u32],
    tips: &mut Vec<u64>,
) {
    tips.clear();
    for &q in inter {
        g.each_neighbour(q, |p| {
            let own = label[p];
            if !components.get(own as usize).is_some_and(|c| c.crack) {
                return;
            }
            let mut target = None;
            g.each_neighbour(p as u32, |r| {
                let l = label[r];
                if target.is_none()
                    && l != own
                    && l < CRACK
                    && components[l as usize].kind == HoleKind::Interlayer
                {
                    target = Some(l);
                }
            });
            // `q` itself is one, so there is a target.
            if let Some(t) = target {
                tips.push((t as u64) << 32 | p as u64);
            }
        });
    }
}
