//! The plain version of the completion rule, the one [`super::CompletionFill`] is tested
//! against: holes by flood fill, candidates by walking along the four directions, every level of
//! each hole's pyramid stored whole, one thread. It shares only the per-cell arithmetic
//! ([`farthest_mean`], [`interpolate`]) with the fast one, not its indexing.

use super::pyramid::{Cell, farthest_mean, interpolate, level_tolerance};
use super::{MARGIN, Sample, floor_of};
use crate::frame::{Frame, NO_LAYER};

/// Completes every empty pixel of `frame` by the rule of [`crate::fill::completion`] and returns
/// how many it filled. Slow (a walk per pixel, a flood fill, whole levels); the reference the
/// fast [`super::CompletionFill::fill`] is tested against.
pub fn complete_reference(frame: &mut Frame, tolerance: f32) -> usize {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let n = frame.len();
    let tolerance = tolerance.max(0.0);
    let empty: Vec<bool> = frame.layer.iter().map(|&l| l == NO_LAYER).collect();
    let count = empty.iter().filter(|&&e| e).count();
    if count == 0 || count == n {
        return 0;
    }
    // Holes: 4-connected empty pixels, each list sorted row-major.
    let mut seen = vec![false; n];
    let mut holes: Vec<Vec<usize>> = Vec::new();
    for s in 0..n {
        if !empty[s] || seen[s] {
            continue;
        }
        let (mut stack, mut pixels) = (vec![s], Vec::new());
        seen[s] = true;
        while let Some(i) = stack.pop() {
            pixels.push(i);
            let (x, y) = (i % w, i / w);
            let mut next = Vec::new();
            if x > 0 {
                next.push(i - 1);
            }
            if x + 1 < w {
                next.push(i + 1);
            }
            if y > 0 {
                next.push(i - w);
            }
            if y + 1 < h {
                next.push(i + w);
            }
            for j in next {
                if empty[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        pixels.sort_unstable();
        holes.push(pixels);
    }
    let mut found = Vec::new();
    for pixels in &holes {
        // The cut: the nearest depth a pixel keeps among its four candidates.
        let mut cut = f32::INFINITY;
        for &i in pixels {
            let (x, y) = (i % w, i / w);
            let mut depths = Vec::new();
            for (dx, dy) in [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)] {
                let (mut qx, mut qy) = (x as isize, y as isize);
                loop {
                    qx += dx;
                    qy += dy;
                    if qx < 0 || qy < 0 || qx >= w as isize || qy >= h as isize {
                        break;
                    }
                    let q = qy as usize * w + qx as usize;
                    if !empty[q] {
                        depths.push(frame.depth[q]);
                        break;
                    }
                }
            }
            let z_max = depths.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let keep = z_max - tolerance * z_max.abs();
            for z in depths {
                if z >= keep {
                    cut = cut.min(z);
                }
            }
        }
        // The box: the bounding box widened by the margin, clipped to the frame.
        let xs = pixels.iter().map(|&i| i % w);
        let ys = pixels.iter().map(|&i| i / w);
        let bx = xs.clone().min().unwrap_or(0).saturating_sub(MARGIN);
        let bx1 = (xs.max().unwrap_or(0) + 1 + MARGIN).min(w);
        let by = ys.clone().min().unwrap_or(0).saturating_sub(MARGIN);
        let by1 = (ys.max().unwrap_or(0) + 1 + MARGIN).min(h);
        let floor = floor_of(cut, tolerance);
        // Level 0: the box's samples at or beyond the floor.
        let (bw, bh) = (bx1 - bx, by1 - by);
        let mut level0 = Vec::with_capacity(bw * bh);
        for y in by..by1 {
            for x in bx..bx1 {
                let i = y * w + x;
                level0.push(if !empty[i] && frame.depth[i] >= floor {
                    Cell {
                        color: frame.color[i].map(f32::from),
                        depth: frame.depth[i],
                        layer: frame.layer[i],
                        valid: true,
                    }
                } else {
                    Cell::default()
                });
            }
        }
        let mut levels = vec![(bw, bh, level0)];
        // Pull until one cell is left.
        loop {
            let (fw, fh, fine) = {
                let top = &levels[levels.len() - 1];
                (top.0, top.1, &top.2)
            };
            if fw == 1 && fh == 1 {
                break;
            }
            let (cw, ch) = (fw.div_ceil(2), fh.div_ceil(2));
            // The children of level L lie 2^(L - 1) pixels apart.
            let tol = level_tolerance(tolerance, levels.len() - 1);
            let mut coarse = Vec::with_capacity(cw * ch);
            for cy in 0..ch {
                for cx in 0..cw {
                    let mut items = Vec::new();
                    for y in 2 * cy..(2 * cy + 2).min(fh) {
                        for x in 2 * cx..(2 * cx + 2).min(fw) {
                            items.push((fine[y * fw + x], 1.0));
                        }
                    }
                    coarse.push(farthest_mean(&items, tol));
                }
            }
            levels.push((cw, ch, coarse));
        }
        if levels.len() < 2 || !levels[levels.len() - 1].2[0].valid {
            continue;
        }
        // Push: every invalid cell from the level above, down to the pixels.
        for k in (0..levels.len() - 1).rev() {
            let (finer, coarser) = levels.split_at_mut(k + 1);
            let (cw, ch, coarse) = (coarser[0].0, coarser[0].1, &coarser[0].2);
            let fw = finer[k].0;
            let tol = level_tolerance(tolerance, k + 1);
            for (j, cell) in finer[k].2.iter_mut().enumerate() {
                if !cell.valid {
                    *cell = interpolate(coarse, cw, ch, j % fw, j / fw, tol);
                }
            }
        }
        for &i in pixels {
            let (x, y) = (i % w - bx, i / w - by);
            found.push((i, Sample::from_cell(levels[0].2[y * bw + x])));
        }
    }
    for &(i, s) in &found {
        frame.color[i] = s.color;
        frame.depth[i] = s.depth;
        frame.layer[i] = s.layer;
    }
    found.len()
}
