//! Distances of hole pixels to the covered pixels around them, ring by ring.

use super::*;

/// Step 2 of [`classify`]: distance to, and nearest, covered pixel for the hole pixels not next
/// to one: breadth-first from those next to covered ones (in `order`, from `head` on), through
/// the hole; up to `limit` (returning where the search stopped), or for the rest of the pixels
/// that are not exterior.
pub(super) fn distances(g: Grid, map: &mut HoleMap, mut head: usize, limit: Option<u16>) -> usize {
    // Local slices and queue (`order`, free until the labelling): the compiler keeps them in
    // registers across the pushes.
    let mut queue = std::mem::take(&mut map.order);
    let (label, distance, anchor) = (&map.label[..], &mut map.distance[..], &mut map.anchor[..]);
    while let Some(&p) = queue.get(head) {
        let here = distance[p as usize];
        if limit.is_some_and(|l| here >= l) {
            break;
        }
        head += 1;
        // Past the limit, the exterior is known: it is not searched through.
        if limit.is_none() && label[p as usize] == EXTERIOR {
            continue;
        }
        let d = here.saturating_add(1);
        let a = anchor[p as usize];
        g.each_neighbour(p, |q| {
            // 0 only at hole pixels not reached yet (covered ones hold u16::MAX, pixels next to
            // covered ones 1).
            if distance[q] == 0 && (limit.is_some() || label[q] != EXTERIOR) {
                distance[q] = d;
                anchor[q] = a;
                queue.push(q as u32);
            }
        });
    }
    map.order = queue;
    head
}

/// Step 2a of [`classify`]: the hole pixels at distance 2, with the anchors of the pixels next
/// to covered ones that reach them, queued in `order` as the breadth-first search from those
/// pixels (row-major, each pushing its neighbours in [`Grid::each_neighbour`] order) queues
/// them. From whichever list is shorter: the pixels next to covered ones, searched as that
/// search does; or those with no covered neighbour but one two away, each finding the first
/// (row-major) of its neighbours next to a covered pixel, sorted by that neighbour and the
/// direction from it.
/// With `exclude`, exterior pixels neither reach nor are reached.
pub(super) fn level_two(g: Grid, map: &mut HoleMap, exclude: bool) {
    let HoleMap {
        label,
        distance,
        anchor,
        frontier: near,
        rim,
        keys,
        order: queue,
        ..
    } = map;
    queue.clear();
    let blocked = |label: &[u32], p: usize| exclude && label[p] == EXTERIOR;
    if near.len() <= rim.len() {
        for &p in near.iter() {
            if blocked(label, p as usize) {
                continue;
            }
            let a = anchor[p as usize];
            g.each_neighbour(p, |q| {
                if distance[q] == 0 && !blocked(label, q) {
                    distance[q] = 2;
                    anchor[q] = a;
                    queue.push(q as u32);
                }
            });
        }
        return;
    }
    let (w, h) = (g.w as usize, g.h as usize);
    // Neighbours in row-major order: (dx, dy), and the index of the way back from them to the
    // pixel in `Grid::each_neighbour` order.
    const FIRST: [(i32, i32, u64); 8] = [
        (-1, -1, 7),
        (0, -1, 3),
        (1, -1, 6),
        (-1, 0, 1),
        (1, 0, 0),
        (-1, 1, 5),
        (0, 1, 2),
        (1, 1, 4),
    ];
    keys.clear();
    for &q in rim.iter() {
        let qi = q as usize;
        if blocked(label, qi) {
            continue;
        }
        let (x, y) = g.xy(q);
        let (x, y) = (x as usize, y as usize);
        if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
            for (dx, dy, back) in FIRST {
                let p = (qi as isize + dy as isize * w as isize + dx as isize) as usize;
                if distance[p] == 1 && !blocked(label, p) {
                    keys.push((p as u64) << 3 | back);
                    break;
                }
            }
        } else {
            for (dx, dy, back) in FIRST {
                let (px, py) = (x as isize + dx as isize, y as isize + dy as isize);
                if px < 0 || py < 0 || px as usize >= w || py as usize >= h {
                    continue;
                }
                let p = py as usize * w + px as usize;
                if distance[p] == 1 && !blocked(label, p) {
                    keys.push((p as u64) << 3 | back);
                    break;
                }
            }
        }
    }
    keys.sort_unstable();
    let w = w as isize;
    let step = [-1, 1, -w, w, -w - 1, -w + 1, w - 1, w + 1];
    for &k in keys.iter() {
        let p = (k >> 3) as usize;
        let q = (p as isize + step[(k & 7) as usize]) as usize;
        distance[q] = 2;
        anchor[q] = anchor[p];
        queue.push(q as u32);
    }
}
