//! Completion: a value for every pixel the other fills left empty.
//!
//! After the transfer, the EWA fill of intralayer holes and the interlayer fill, some pixels
//! still hold no sample: the band a view sees beyond every reference's field of view (exterior
//! holes), intralayer holes the EWA could not reach (farther than its radius from a sample, or
//! whose preimage leaves the reference image), and interlayer pixels no layer saw. The paper
//! leaves them at the background colour; a user sees a black band. Completion gives each such
//! pixel a value taken from the *farther* side of the hole, as depth-image-based rendering
//! systems do (a hole next to a silhouette shows what is behind the silhouette, so the near
//! side's colour is the wrong guess).
//!
//! # The rule
//! For an empty pixel, the candidates are the nearest covered pixels along its row and column in
//! the four directions (left, right, up, down). Among them the farthest depth `z_max` decides
//! which surface the hole shows: the candidates within `tolerance · z_max` of it (one surface)
//! are averaged, each weighted by the inverse of its distance in pixels, colour and depth alike;
//! the pixel takes the layer of the nearest of them. The other candidates (a nearer surface) are
//! ignored, so nothing is blended across a depth edge. A pixel with no candidate (in a corner of
//! the frame whose rows and columns both hold no sample) waits for the next pass, in which the
//! pixels filled by the first count as covered: after one pass every row holding a sample is
//! complete, so a second pass reaches every pixel of a frame with at least one sample. A frame
//! with no sample at all stays empty: nothing in any direction is known.
//!
//! # Cost
//! Work is proportional to the empty pixels: [`CompletionFill::fill`] takes the row-major list
//! of pixels that may be empty (the hole pixels of the classification, a superset of what the
//! fills left), keeps the ones still empty, and finds each one's four candidates by two sweeps
//! over that list (the candidate above a pixel is the pixel above if covered, else the pixel
//! above's own candidate; the same from below in reverse order) and one walk over its runs along
//! the rows (a run's left and right ends). No per-frame clearing of a frame-sized buffer: the
//! per-pixel candidate arrays are written before they are read, at empty pixels only.
//! [`complete_reference`] is the plain version (walks along the four directions pixel by pixel)
//! the fast one is tested against.

use crate::frame::{Frame, LayerId, NO_LAYER};

/// The colour the hole picture ([`RenderedView::hole_picture`](crate::view::RenderedView::hole_picture))
/// paints completed pixels with.
pub const COMPLETION_COLOR: [u8; 4] = [0, 200, 90, 255];

/// No candidate in that direction.
const NONE: u32 = u32::MAX;

/// Completion with its scratch, reused from frame to frame.
#[derive(Clone, Debug, Default)]
pub struct CompletionFill {
    /// The empty pixels of the current pass, row-major.
    todo: Vec<u32>,
    /// Per pixel (written at empty pixels only): the nearest covered pixel above / below.
    up: Vec<u32>,
    down: Vec<u32>,
    /// Pixels the current pass gave a value, with it, written after the pass.
    found: Vec<(u32, Sample)>,
    /// Every pixel completed by the last [`CompletionFill::fill`], row-major per pass.
    completed: Vec<u32>,
}

/// One completed pixel's value.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    color: [u8; 4],
    depth: f32,
    layer: LayerId,
}

impl CompletionFill {
    /// Empty scratch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Gives every empty pixel of `frame` a value (see the module documentation) and returns
    /// how many it filled. `maybe_empty` lists, in row-major order, every pixel that may be empty
    /// (pixels not in it are taken as covered and never written; the hole pixels of the frame's
    /// classification, [`HoleMap::hole_pixels_by_row`](crate::holes::HoleMap::hole_pixels_by_row),
    /// serve). `tolerance` is the relative depth difference within which two candidates count
    /// as one surface. Indices out of the frame are skipped.
    pub fn fill(&mut self, frame: &mut Frame, maybe_empty: &[u32], tolerance: f32) -> usize {
        let n = frame.len();
        self.completed.clear();
        self.todo.clear();
        self.todo.extend(
            maybe_empty
                .iter()
                .copied()
                .filter(|&p| (p as usize) < n && frame.layer[p as usize] == NO_LAYER),
        );
        // A frame with no sample has nothing to extend.
        if self.todo.is_empty() || self.todo.len() == n {
            return 0;
        }
        if self.up.len() < n {
            self.up.resize(n, NONE);
            self.down.resize(n, NONE);
        }
        let tolerance = tolerance.max(0.0);
        loop {
            let before = self.todo.len();
            self.pass(frame, tolerance);
            if self.todo.is_empty() || self.todo.len() == before {
                break;
            }
        }
        self.completed.len()
    }

    /// Forgets the last fill's list of completed pixels.
    pub fn clear(&mut self) {
        self.completed.clear();
    }

    /// The pixels the last [`CompletionFill::fill`] completed.
    pub fn completed(&self) -> &[u32] {
        &self.completed
    }

    /// One pass: every pixel of `todo` with a candidate is filled from the pixels covered at
    /// the start of the pass; `todo` keeps the others.
    fn pass(&mut self, frame: &mut Frame, tolerance: f32) {
        let w = frame.width() as usize;
        let h = frame.height() as usize;
        let layer = &frame.layer;
        // Above: row-major order, so the pixel above an empty pixel was visited first.
        for &p in &self.todo {
            let i = p as usize;
            self.up[i] = if i < w {
                NONE
            } else if layer[i - w] != NO_LAYER {
                (i - w) as u32
            } else {
                self.up[i - w]
            };
        }
        for &p in self.todo.iter().rev() {
            let i = p as usize;
            self.down[i] = if i / w + 1 >= h {
                NONE
            } else if layer[i + w] != NO_LAYER {
                (i + w) as u32
            } else {
                self.down[i + w]
            };
        }
        self.found.clear();
        let mut keep = 0;
        let mut k = 0;
        while k < self.todo.len() {
            // The run of empty pixels along the row from todo[k].
            let start = self.todo[k] as usize;
            let y = start / w;
            let mut end = k + 1;
            while end < self.todo.len()
                && self.todo[end] as usize == self.todo[end - 1] as usize + 1
                && self.todo[end] as usize / w == y
            {
                end += 1;
            }
            let x0 = start - y * w;
            let x1 = x0 + (end - k);
            let left = if x0 > 0 { (start - 1) as u32 } else { NONE };
            let right = if x1 < w { (y * w + x1) as u32 } else { NONE };
            for j in k..end {
                let i = self.todo[j] as usize;
                let x = i - y * w;
                let cands = [
                    (left, x - x0 + 1),
                    (right, x1 - x),
                    (self.up[i], distance_along_column(self.up[i], i, w)),
                    (self.down[i], distance_along_column(self.down[i], i, w)),
                ];
                match choose(frame, cands, tolerance) {
                    Some(s) => self.found.push((i as u32, s)),
                    None => {
                        self.todo[keep] = i as u32;
                        keep += 1;
                    }
                }
            }
            k = end;
        }
        self.todo.truncate(keep);
        for &(p, s) in &self.found {
            let i = p as usize;
            frame.color[i] = s.color;
            frame.depth[i] = s.depth;
            frame.layer[i] = s.layer;
            self.completed.push(p);
        }
    }
}

/// Rows between pixel `i` and the candidate `c` in its column (0 when there is none).
#[inline]
fn distance_along_column(c: u32, i: usize, w: usize) -> usize {
    if c == NONE {
        0
    } else {
        (c as usize).abs_diff(i) / w
    }
}

/// The value of an empty pixel from its candidates (pixel index, distance in pixels; index
/// [`NONE`] where a direction has none), in the order left, right, up, down: the inverse-distance
/// mean of those on the farthest surface. `None` without any candidate.
#[inline]
fn choose(frame: &Frame, cands: [(u32, usize); 4], tolerance: f32) -> Option<Sample> {
    let mut z_max = f32::NEG_INFINITY;
    for &(c, _) in &cands {
        if c != NONE {
            z_max = z_max.max(frame.depth[c as usize]);
        }
    }
    if z_max == f32::NEG_INFINITY {
        return None;
    }
    let floor = z_max - tolerance * z_max.abs();
    let (mut acc, mut wsum, mut zsum) = ([0.0f32; 4], 0.0f32, 0.0f32);
    let (mut nearest, mut best) = (NO_LAYER, usize::MAX);
    for &(c, d) in &cands {
        if c == NONE {
            continue;
        }
        let c = c as usize;
        let z = frame.depth[c];
        if z < floor {
            continue;
        }
        let wt = 1.0 / d.max(1) as f32;
        let col = frame.color[c];
        for ch in 0..4 {
            acc[ch] += wt * col[ch] as f32;
        }
        wsum += wt;
        zsum += wt * z;
        if d < best {
            best = d;
            nearest = frame.layer[c];
        }
    }
    Some(Sample {
        color: acc.map(|v| (v / wsum).round().clamp(0.0, 255.0) as u8),
        depth: zsum / wsum,
        layer: nearest,
    })
}

/// The plain version of [`CompletionFill::fill`] over the whole frame: for every empty pixel,
/// walks along its row and column to the nearest covered pixels, pass after pass, the same rule.
/// Returns how many pixels it filled. Slow (a walk per pixel); the reference the fast one is
/// tested against.
pub fn complete_reference(frame: &mut Frame, tolerance: f32) -> usize {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let tolerance = tolerance.max(0.0);
    let mut total = 0;
    loop {
        let mut found = Vec::new();
        for i in 0..frame.len() {
            if frame.layer[i] != NO_LAYER {
                continue;
            }
            let (x, y) = (i % w, i / w);
            let walk = |dx: isize, dy: isize| -> (u32, usize) {
                let (mut qx, mut qy, mut d) = (x as isize, y as isize, 0);
                loop {
                    qx += dx;
                    qy += dy;
                    d += 1;
                    if qx < 0 || qy < 0 || qx >= w as isize || qy >= h as isize {
                        return (NONE, 0);
                    }
                    let q = qy as usize * w + qx as usize;
                    if frame.layer[q] != NO_LAYER {
                        return (q as u32, d);
                    }
                }
            };
            let cands = [walk(-1, 0), walk(1, 0), walk(0, -1), walk(0, 1)];
            if let Some(s) = choose(frame, cands, tolerance) {
                found.push((i, s));
            }
        }
        if found.is_empty() {
            return total;
        }
        total += found.len();
        for (i, s) in found {
            frame.color[i] = s.color;
            frame.depth[i] = s.depth;
            frame.layer[i] = s.layer;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32) -> Frame {
        Frame::new(w, h).unwrap()
    }

    fn set(f: &mut Frame, x: u32, y: u32, c: u8, z: f32, l: LayerId) {
        let i = f.index(x, y);
        f.color[i] = [c, c, c, 255];
        f.depth[i] = z;
        f.layer[i] = l;
    }

    /// Completes `f` with every pixel listed as possibly empty.
    fn complete(c: &mut CompletionFill, f: &mut Frame) -> usize {
        let all: Vec<u32> = (0..f.len() as u32).collect();
        c.fill(f, &all, 0.05)
    }

    #[test]
    fn a_hole_between_two_surfaces_takes_the_farther_one() {
        // Row: near foreground (layer 1, z = 1) | 3 empty | far background (layer 0, z = 5).
        let mut f = frame(6, 1);
        set(&mut f, 0, 0, 200, 1.0, 1);
        set(&mut f, 1, 0, 200, 1.0, 1);
        set(&mut f, 5, 0, 40, 5.0, 0);
        let mut c = CompletionFill::new();
        assert_eq!(complete(&mut c, &mut f), 3);
        for x in 2..5 {
            let i = f.index(x, 0);
            assert_eq!(f.color[i], [40, 40, 40, 255]);
            assert_eq!(f.layer[i], 0);
            assert_eq!(f.depth[i], 5.0);
        }
    }

    #[test]
    fn one_surface_on_both_sides_is_interpolated_by_inverse_distance() {
        let mut f = frame(5, 1);
        set(&mut f, 0, 0, 0, 2.0, 0);
        set(&mut f, 4, 0, 120, 2.0, 0);
        let mut c = CompletionFill::new();
        complete(&mut c, &mut f);
        // x = 1: weights 1 (left, d 1) and 1/3 (right, d 3): 120 / 4 = 30.
        assert_eq!(f.color[1][0], 30);
        assert_eq!(f.color[2][0], 60);
        assert_eq!(f.color[3][0], 90);
    }

    #[test]
    fn every_pixel_of_a_frame_with_one_sample_is_filled() {
        let mut f = frame(7, 5);
        set(&mut f, 3, 2, 77, 3.0, 2);
        let mut c = CompletionFill::new();
        assert_eq!(complete(&mut c, &mut f), 34);
        assert!(f.layer.iter().all(|&l| l == 2));
        assert!(f.color.iter().all(|&c| c == [77, 77, 77, 255]));
        assert_eq!(c.completed().len(), 34);
    }

    #[test]
    fn an_empty_frame_stays_empty_and_covered_pixels_are_never_written() {
        let mut f = frame(4, 4);
        let mut c = CompletionFill::new();
        assert_eq!(complete(&mut c, &mut f), 0);
        assert!(f.layer.iter().all(|&l| l == NO_LAYER));
        set(&mut f, 1, 1, 9, 1.0, 0);
        // A list that omits some empty pixels leaves them alone.
        let list: Vec<u32> = (0..8).collect();
        let n = c.fill(&mut f, &list, 0.05);
        assert_eq!(n, 7);
        assert_eq!(f.covered_count(), 8);
    }

    /// A deterministic pseudo-random frame: surfaces at a few depths, holes in blobs and a
    /// border band.
    fn random_frame(w: u32, h: u32, seed: u64) -> Frame {
        let mut s = seed;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let mut f = frame(w, h);
        for y in 0..h {
            for x in 0..w {
                let r = next();
                let band = x < 3 || y + 2 >= h;
                let blob = ((x / 5 + y / 4) as u64 + (r >> 60)).is_multiple_of(5);
                if band || blob || r.is_multiple_of(7) {
                    continue;
                }
                let layer = ((x / 9 + y / 7) % 3) as LayerId;
                let z = 1.0 + layer as f32 * 2.0 + (r >> 40) as f32 / (1u64 << 24) as f32 * 0.02;
                let i = f.index(x, y);
                f.color[i] = [(r >> 8) as u8, (r >> 16) as u8, (r >> 24) as u8, 255];
                f.depth[i] = z;
                f.layer[i] = layer;
            }
        }
        f
    }

    #[test]
    fn the_fast_fill_matches_the_plain_reference() {
        for (w, h, seed) in [(37, 23, 1), (64, 48, 7), (5, 90, 3), (90, 4, 11)] {
            let base = random_frame(w, h, seed);
            let holes: Vec<u32> = (0..base.len() as u32)
                .filter(|&p| base.layer[p as usize] == NO_LAYER)
                .collect();
            let mut fast = base.clone();
            let mut plain = base.clone();
            let n = CompletionFill::new().fill(&mut fast, &holes, 0.05);
            let m = complete_reference(&mut plain, 0.05);
            assert_eq!(n, m, "{w}x{h}");
            assert_eq!(n, holes.len(), "{w}x{h}: every hole filled");
            assert_eq!(fast, plain, "{w}x{h}");
        }
    }
}
