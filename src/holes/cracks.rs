//! Magnification cracks: the band scan of hole pixels and the crack runs across them.

use crate::frame::{Frame, LayerId, NO_LAYER};

use super::*;

/// The directions a crack is looked across: the row and the column.
pub(super) const ACROSS: [(i32, i32); 2] = [(1, 0), (0, 1)];

/// The diagonals, looked across only at a crossing of cracks (all four 4-neighbours holes):
/// across a diagonal every corner of a hole is a short run.
pub(super) const DIAGONALS: [(i32, i32); 2] = [(1, 1), (1, -1)];

/// Largest relative depth difference between the two ends of a crack (see
/// [`crack_ends`]): across a wider step the two ends are two surfaces of the layer, and the hole
/// between them is a disocclusion inside it.
pub const CRACK_DEPTH_TOLERANCE: f32 = 0.05;

/// The two covered pixels that end the crack through hole pixel `(x, y)` of `frame`, with their
/// distances from it, if the pixel is a crack pixel: along the row or the column, the run of hole
/// pixels through it is at most [`CRACK_WIDTH`] long and ends at both sides in pixels of one
/// layer whose depths differ by at most [`CRACK_DEPTH_TOLERANCE`] (relative); the shorter run is
/// taken, the row on a tie. At a crossing of cracks (the four 4-neighbours are holes, so neither
/// the row nor the column is short) the diagonals are tried the same way. `None` for covered
/// pixels, pixels outside the frame and holes that are no crack.
pub fn crack_ends(frame: &Frame, x: u32, y: u32) -> Option<([usize; 2], [u32; 2])> {
    let (w, h) = (frame.width(), frame.height());
    let (layer, depth) = (&frame.layer[..], &frame.depth[..]);
    let at = |x: u32, y: u32| y as usize * w as usize + x as usize;
    if x >= w || y >= h || layer.get(at(x, y)) != Some(&NO_LAYER) {
        return None;
    }
    // The first covered pixel within CRACK_WIDTH along (dx, dy): its index and distance.
    let side = |dx: i32, dy: i32| -> Option<(usize, u32)> {
        for k in 1..=CRACK_WIDTH as i32 {
            let (qx, qy) = (x as i32 + k * dx, y as i32 + k * dy);
            if qx < 0 || qy < 0 || qx as u32 >= w || qy as u32 >= h {
                return None;
            }
            let q = at(qx as u32, qy as u32);
            if *layer.get(q)? != NO_LAYER {
                return Some((q, k as u32));
            }
        }
        None
    };
    // The shortest run along `dirs` ended by one layer at continuous depth, the first on a tie.
    let shortest = |dirs: &[(i32, i32)]| {
        let mut best: Option<([usize; 2], [u32; 2])> = None;
        for &(dx, dy) in dirs {
            let (Some((a, ka)), Some((b, kb))) = (side(-dx, -dy), side(dx, dy)) else {
                continue;
            };
            // The run between them is ka + kb - 1 pixels long.
            let span = ka + kb;
            let (za, zb) = (depth[a], depth[b]);
            if layer[a] == layer[b]
                && span <= CRACK_WIDTH + 1
                && (za - zb).abs() <= CRACK_DEPTH_TOLERANCE * za.max(zb)
                && best.is_none_or(|(_, k)| span < k[0] + k[1])
            {
                best = Some(([a, b], [ka, kb]));
            }
        }
        best
    };
    const _: () = assert!(CRACK_WIDTH == 2);
    if x >= 2 && y >= 2 && x + 2 < w && y + 2 < h {
        // Away from the border: fixed offsets. `a1`, `b1` the neighbours on either side, `a2`,
        // `b2` the pixels beyond them.
        let p = at(x, y);
        let ends = |a1: usize, b1: usize, a2: usize, b2: usize| {
            let (a, b, k) = match (layer[a1] != NO_LAYER, layer[b1] != NO_LAYER) {
                (true, true) => (a1, b1, [1, 1]),
                (true, false) => (a1, b2, [1, 2]),
                (false, true) => (a2, b1, [2, 1]),
                (false, false) => return None,
            };
            let (za, zb) = (depth[a], depth[b]);
            (layer[a] == layer[b] && (za - zb).abs() <= CRACK_DEPTH_TOLERANCE * za.max(zb))
                .then_some(([a, b], k))
        };
        let wu = w as usize;
        let row = ends(p - 1, p + 1, p - 2, p + 2);
        if let Some((_, [1, 1])) = row {
            return row;
        }
        let column = ends(p - wu, p + wu, p - 2 * wu, p + 2 * wu);
        let straight = match (row, column) {
            (Some(r), Some(c)) if c.1[0] + c.1[1] < r.1[0] + r.1[1] => Some(c),
            (Some(r), _) => Some(r),
            (None, c) => c,
        };
        if straight.is_some() {
            return straight;
        }
        let crossing = [p - 1, p + 1, p - wu, p + wu]
            .iter()
            .all(|&q| layer[q] == NO_LAYER);
        if !crossing {
            return None;
        }
        return shortest(&DIAGONALS);
    }
    if let Some(found) = shortest(&ACROSS) {
        return Some(found);
    }
    // A crossing of cracks: its four 4-neighbours are holes.
    let crossing = [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().all(|&(dx, dy)| {
        let (qx, qy) = (x as i32 + dx, y as i32 + dy);
        qx >= 0
            && qy >= 0
            && (qx as u32) < w
            && (qy as u32) < h
            && layer[at(qx as u32, qy as u32)] == NO_LAYER
    });
    if crossing { shortest(&DIAGONALS) } else { None }
}

crate::cpu::dispatch! {
    /// Finds the hole pixels of rows `y0..` of `frame` whose labels, distances and anchors are the
    /// slices given (the band's rows), and examines those next to a covered pixel: their distance
    /// 1, anchor, and whether they are crack pixels.
    pub(super) fn scan_band / scan_band_wide = scan_band_body(
        frame: &Frame,
        g: Grid,
        y0: u32,
        label: &mut [u32],
        distance: &mut [u16],
        anchor: &mut [u32],
        band: &mut Band,
    )
}

/// Columns a word of [`row_bits`] holds: the scan goes through a row 32 pixels at a time.
pub(super) const WORD: usize = 32;

/// The hole bits of row `y` of `layer` (`w x h`) into `out`: bit `k` of word `c + 1` for column
/// `32 c + k`, with a word either side. Columns past the frame's and rows outside it read as
/// holes, which to every test of the scan (is a pixel around covered?) they are.
#[inline(always)]
pub(super) fn row_bits(layer: &[LayerId], w: usize, h: usize, y: i64, out: &mut Vec<u32>) {
    let words = w.div_ceil(WORD);
    out.clear();
    out.resize(words + 2, u32::MAX);
    if y < 0 || y >= h as i64 {
        return;
    }
    let start = y as usize * w;
    let mut chunks = layer[start..start + w].chunks_exact(WORD);
    for (slot, chunk) in out[1..].iter_mut().zip(chunks.by_ref()) {
        *slot = hole_bits(chunk, 0);
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        out[words] = hole_bits(rest, u32::MAX << rest.len());
    }
}

/// `bits` with bit `k` set where `chunk[k]` is a hole.
#[inline(always)]
pub(super) fn hole_bits(chunk: &[LayerId], bits: u32) -> u32 {
    chunk
        .iter()
        .enumerate()
        .fold(bits, |m, (k, &l)| m | (((l == NO_LAYER) as u32) << k))
}

/// Columns `32 c - 2 ..= 32 c + 33` of a row of [`row_bits`], bit 0 the first.
#[inline(always)]
pub(super) fn window(bits: &[u32], c: usize) -> u64 {
    (bits[c] >> 30) as u64 | (bits[c + 1] as u64) << 2 | (bits[c + 2] as u64) << 34
}

/// Pushes `p0 + k` for every set bit `k` of `bits`, in order.
#[inline(always)]
pub(super) fn push_bits(list: &mut Vec<u32>, p0: u32, mut bits: u32) {
    if bits == u32::MAX {
        list.extend(p0..p0 + 32);
        return;
    }
    while bits != 0 {
        let k = bits.trailing_zeros();
        bits &= bits - 1;
        list.push(p0 + k);
    }
}

#[inline(always)]
pub(super) fn scan_band_body(
    frame: &Frame,
    g: Grid,
    y0: u32,
    label: &mut [u32],
    distance: &mut [u16],
    anchor: &mut [u32],
    band: &mut Band,
) {
    let Band {
        holes,
        near,
        far,
        rim,
        bits,
        ..
    } = band;
    holes.clear();
    near.clear();
    far.clear();
    rim.clear();
    // Covered pixels read as visited to the breadth-first search (one memset, no test there).
    distance.fill(u16::MAX);
    let (w, h) = (g.w as usize, g.h as usize);
    let base = y0 as usize * w;
    let layer = &frame.layer[..];
    let words = w.div_ceil(WORD);
    let last = match w % WORD {
        0 => u32::MAX,
        k => !(u32::MAX << k),
    };
    for (k, b) in bits.iter_mut().enumerate() {
        row_bits(layer, w, h, y0 as i64 + k as i64 - 2, b);
    }
    for r in 0..label.len() / w {
        let y = y0 as usize + r;
        if r > 0 {
            bits.rotate_left(1);
            row_bits(layer, w, h, y as i64 + 2, &mut bits[4]);
        }
        let inner_row = y >= 2 && y + 2 < h;
        for c in 0..words {
            let valid = if c + 1 == words { last } else { u32::MAX };
            let hole = bits[2][c + 1] & valid;
            // Most of a frame is covered: whole words of covered pixels are passed over.
            if hole == 0 {
                continue;
            }
            // Rows y - 2..=y + 2, columns x0 - 2..=x0 + 33: holes around, bit-parallel.
            let win: [u64; 5] = std::array::from_fn(|k| window(&bits[k], c));
            let v3 = win[1] & win[2] & win[3];
            let v5 = v3 & win[0] & win[4];
            let none_around = ((v3 >> 1) & (v3 >> 2) & (v3 >> 3)) as u32;
            let none_two_away = (v5 & (v5 >> 1) & (v5 >> 2) & (v5 >> 3) & (v5 >> 4)) as u32;
            let far_bits = hole & none_around;
            let near_bits = hole & !far_bits;
            let x0 = c * WORD;
            let at = r * w + x0;
            let p0 = (base + at) as u32;
            push_bits(holes, p0, hole);
            push_bits(far, p0, far_bits);
            push_bits(rim, p0, far_bits & !none_two_away);
            let n = (w - x0).min(WORD);
            for (k, (l, d)) in label[at..at + n]
                .iter_mut()
                .zip(&mut distance[at..at + n])
                .enumerate()
            {
                let is_hole = (hole >> k) & 1 != 0;
                *l = if is_hole { OTHER } else { COVERED };
                *d = if is_hole {
                    ((near_bits >> k) & 1) as u16
                } else {
                    u16::MAX
                };
            }
            if inner_row && x0 >= 2 && x0 + WORD + 2 <= w && near_bits.count_ones() >= DENSE {
                near_dense(
                    frame,
                    base + at,
                    w,
                    &win,
                    near_bits,
                    &mut label[at..at + WORD],
                    &mut anchor[at..at + WORD],
                );
                push_bits(near, p0, near_bits);
                continue;
            }
            let mut m = near_bits;
            while m != 0 {
                let k = m.trailing_zeros();
                m &= m - 1;
                let (x, i) = (x0 + k as usize, at + k as usize);
                let p = base + i;
                let (a, l) = if inner_row && x >= 2 && x + 2 < w {
                    // The 5 x 5 pixels around: bit b of word r covered for column x - 2 + b
                    // of row y - 2 + r.
                    let around = win.map(|v| !(v >> k) as u32 & 31);
                    near_interior(frame, p, w, &around)
                } else {
                    near_border(frame, g, p as u32, x as u32, y as u32)
                };
                anchor[i] = a;
                label[i] = l;
                near.push(p as u32);
            }
        }
    }
}

/// The anchor and class of hole pixel `p` next to a covered pixel, at least two pixels from the
/// frame border, whose 5 x 5 neighbourhood's covered pixels are `around` (see [`scan_band`]).
#[inline(always)]
pub(super) fn near_interior(frame: &Frame, p: usize, w: usize, around: &[u32; 5]) -> (u32, u32) {
    let (layer, depth) = (&frame.layer[..], &frame.depth[..]);
    let crack = crack_layer(layer, depth, p, w, around);
    // The farthest covered neighbour, the first of equals, of the crack's layer for a crack
    // pixel (selects, not branches: which neighbours are covered is unpredictable). One end of
    // a crack is a neighbour, so there is one; where all covered neighbours are of one layer,
    // that is the crack's.
    let (target, other) = match crack {
        Some(l) => (l, false),
        None => (NO_LAYER, true),
    };
    let (mut a, mut best) = (usize::MAX, 0.0f32);
    for j in [
        p - 1,
        p + 1,
        p - w,
        p + w,
        p - w - 1,
        p - w + 1,
        p + w - 1,
        p + w + 1,
    ] {
        let d = depth[j];
        let take = ((layer[j] == target) != other) && (a == usize::MAX || d > best);
        a = if take { j } else { a };
        best = if take { d } else { best };
    }
    let class = match crack {
        Some(l) => CRACK + l as u32,
        None => OTHER,
    };
    (a as u32, class)
}

/// From this many pixels next to a covered one in a word on, [`near_dense`] takes it.
pub(super) const DENSE: u32 = 8;

/// [`near_interior`] for the pixels `near` of the word from pixel `p0` on (at least two pixels
/// from the frame border, `around` as in [`scan_band`]), the farthest neighbours searched for
/// the whole word at once, one direction at a time; `label` and `anchor` are the word's (the
/// anchors of the word's other pixels are left undefined: the search sets those it reaches).
#[inline(always)]
pub(super) fn near_dense(
    frame: &Frame,
    p0: usize,
    w: usize,
    win: &[u64; 5],
    near: u32,
    label: &mut [u32],
    anchor: &mut [u32],
) {
    let (layer, depth) = (&frame.layer[..], &frame.depth[..]);
    // Per pixel, the layer of its crack and whether it is none (any covered pixel counts).
    let mut target = [NO_LAYER; WORD];
    let mut any = [true; WORD];
    let mut m = near;
    while m != 0 {
        let k = m.trailing_zeros();
        m &= m - 1;
        let around = win.map(|v| !(v >> k) as u32 & 31);
        if let Some(l) = crack_layer(layer, depth, p0 + k as usize, w, &around) {
            target[k as usize] = l;
            any[k as usize] = false;
            label[k as usize] = CRACK + l as u32;
        }
    }
    let w = w as isize;
    let (mut best, mut none, mut from) = ([0.0f32; WORD], [true; WORD], [0isize; WORD]);
    // The order of `Grid::neighbours`: ties in depth go to the earlier.
    for step in [-1, 1, -w, w, -w - 1, -w + 1, w - 1, w + 1] {
        let s = (p0 as isize + step) as usize;
        let (ls, ds) = (&layer[s..s + WORD], &depth[s..s + WORD]);
        for k in 0..WORD {
            let take = ((ls[k] == target[k]) != any[k]) & (none[k] | (ds[k] > best[k]));
            best[k] = if take { ds[k] } else { best[k] };
            from[k] = if take { step } else { from[k] };
            none[k] &= !take;
        }
    }
    for (k, a) in anchor.iter_mut().enumerate() {
        *a = (p0 as isize + k as isize + from[k]) as u32;
    }
}

/// Whether covered pixels `a` and `b` can end one crack: one layer, depths within
/// [`CRACK_DEPTH_TOLERANCE`].
#[inline(always)]
pub(super) fn joins(layer: &[LayerId], depth: &[f32], a: usize, b: usize) -> bool {
    let (za, zb) = (depth[a], depth[b]);
    layer[a] == layer[b] && (za - zb).abs() <= CRACK_DEPTH_TOLERANCE * za.max(zb)
}

/// A crack run along one direction through a hole pixel, between `a[0]` or `a[1]` beyond it on
/// one side and `b[0]` or `b[1]` on the other (`near`, `far`: whether they are covered): the end
/// next to the pixel, and the run's length + 1.
#[inline(always)]
pub(super) fn run_ends(
    layer: &[LayerId],
    depth: &[f32],
    near: [bool; 2],
    far: [bool; 2],
    a: [usize; 2],
    b: [usize; 2],
) -> Option<(usize, u32)> {
    match (near[0], near[1]) {
        (true, true) => joins(layer, depth, a[0], b[0]).then_some((a[0], 2)),
        (true, false) => (far[1] && joins(layer, depth, a[0], b[1])).then_some((a[0], 3)),
        (false, true) => (far[0] && joins(layer, depth, a[1], b[0])).then_some((b[0], 3)),
        (false, false) => None,
    }
}

/// The layer of the crack through hole pixel `p` if it is a crack pixel: [`crack_ends`] for a
/// pixel at least two from the frame border, whose 5 x 5 neighbourhood's covered pixels are
/// `around` (bit `b` of word `r` for column `x - 2 + b` of row `y - 2 + r`), so that only the
/// ends of a run are read.
#[inline(always)]
pub(super) fn crack_layer(
    layer: &[LayerId],
    depth: &[f32],
    p: usize,
    w: usize,
    around: &[u32; 5],
) -> Option<LayerId> {
    const _: () = assert!(CRACK_WIDTH == 2);
    let on = |r: usize, b: u32| (around[r] >> b) & 1 != 0;
    let (left, right, up, down) = (on(2, 1), on(2, 3), on(1, 2), on(3, 2));
    // The shorter of the row and the column, the row on a tie.
    let row = run_ends(
        layer,
        depth,
        [left, right],
        [on(2, 0), on(2, 4)],
        [p - 1, p - 2],
        [p + 1, p + 2],
    );
    if let Some((e, 2)) = row {
        return Some(layer[e]);
    }
    let column = run_ends(
        layer,
        depth,
        [up, down],
        [on(0, 2), on(4, 2)],
        [p - w, p - 2 * w],
        [p + w, p + 2 * w],
    );
    match (row, column) {
        (_, Some((e, 2))) | (Some((e, _)), _) | (None, Some((e, _))) => return Some(layer[e]),
        (None, None) => {}
    }
    // A crossing of cracks (the four 4-neighbours holes): the diagonals the same way.
    if left || right || up || down {
        return None;
    }
    let first = run_ends(
        layer,
        depth,
        [on(1, 1), on(3, 3)],
        [on(0, 0), on(4, 4)],
        [p - w - 1, p - 2 * w - 2],
        [p + w + 1, p + 2 * w + 2],
    );
    if let Some((e, 2)) = first {
        return Some(layer[e]);
    }
    let second = run_ends(
        layer,
        depth,
        [on(3, 1), on(1, 3)],
        [on(4, 0), on(0, 4)],
        [p + w - 1, p + 2 * w - 2],
        [p - w + 1, p - 2 * w + 2],
    );
    match (first, second) {
        (_, Some((e, 2))) | (Some((e, _)), _) | (None, Some((e, _))) => Some(layer[e]),
        (None, None) => None,
    }
}

/// [`near_interior`] for a pixel within two of the frame border: the neighbours that exist,
/// and [`crack_ends`].
#[cold]
pub(super) fn near_border(frame: &Frame, g: Grid, p: u32, x: u32, y: u32) -> (u32, u32) {
    let (layer, depth) = (&frame.layer[..], &frame.depth[..]);
    let crack = crack_ends(frame, x, y).map(|([e, _], _)| layer[e]);
    let (nb, n) = g.neighbours(p, x, y);
    let mut far: Option<(u32, f32)> = None;
    for &q in &nb[..n] {
        let l = layer[q as usize];
        let eligible = match crack {
            Some(cl) => l == cl,
            None => l != NO_LAYER,
        };
        let d = depth[q as usize];
        if eligible && far.is_none_or(|(_, fd)| d > fd) {
            far = Some((q, d));
        }
    }
    let a = far.map_or(0, |(q, _)| q);
    let class = match crack {
        Some(l) => CRACK + l as u32,
        None => OTHER,
    };
    (a, class)
}
