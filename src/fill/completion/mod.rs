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
//! The empty pixels split into holes (4-connected). Each hole is filled in two steps:
//! 1. **Which side is behind.** Every pixel of the hole looks for the nearest covered pixel
//!    along its row and column in the four directions; among those, the ones within
//!    `tolerance · z_max` of the farthest are the side the pixel shows. The nearest depth any
//!    pixel of the hole keeps this way is the hole's *cut*: samples nearer than the cut (beyond
//!    the tolerance) are in front of everything the hole shows (the silhouette beside a
//!    disocclusion) and take no part in its fill.
//! 2. **A 2-D fill from that side** (the `pyramid` module): a pull-push pyramid over the hole's
//!    bounding box widened by [`MARGIN`] pixels, with the box's covered pixels at or beyond the
//!    cut as samples. Pull halves the box level by level, each coarse cell the mean of its
//!    children on the farthest surface among them; push gives each empty cell, coarsest level
//!    first, the bilinear mean of its four nearest coarser cells on the farthest surface among
//!    them. "One surface" at a level whose cells lie `2^k` pixels apart means within
//!    `tolerance · 2^k` (relative): a surface slanted in depth stays one surface at coarse
//!    levels, a depth edge steeper than that stays an edge. A pixel deep in a hole thus gets a
//!    smooth blend of the hole's rim, wider the deeper it lies, in every direction at once: no
//!    streak along rows or columns (the four-direction rule alone repeats one rim pixel along a
//!    whole line), and no mean across a depth edge. Colour and depth are filled alike; a pixel
//!    takes the layer of the cell of largest weight.
//!
//! Each hole is filled from the frame as the other fills left it (never from another hole's
//! completion), so the holes are independent and the result depends neither on their order
//! nor on the number of threads. A frame with no sample at all stays empty: nothing in any
//! direction is known.
//!
//! # Cost
//! Work is proportional to the empty pixels and their neighbourhood: [`CompletionFill::fill`]
//! takes the row-major list of pixels that may be empty (the hole pixels of the classification,
//! a superset of what the fills left), keeps the ones still empty, joins their runs along rows
//! into holes, finds each pixel's four candidates by two sweeps over that list and one walk
//! over its runs, and computes only the pyramid cells the hole's pixels read (a cell of level
//! `k` where the level below is still empty there, with the cells under it): a hole's box is
//! never scanned whole, nor stored whole: a level keeps its cells in pages of 8 x 8 given to
//! the hole only where it touches them, so the scratch kept from frame to frame follows the
//! largest hole's pixels (a thin crack across the frame holds a few MB, not its box's tens).
//! The holes are shared out among the tasks of [`crate::parallel::task_pool`]; a hole of more
//! pixels than a task's share has its pyramid built level by level with each level's cells cut
//! into bands on the pool, the same values as on one thread. The list's filtering (in
//! pieces) and the sweeps up and down (one task each) run on the pool too; the runs'
//! union-find, the numbering of the holes and the write of the values stay serial. No per-frame clearing of a
//! frame-sized buffer: the per-pixel candidate arrays are written before they are read, at
//! empty pixels only.
//! [`complete_reference`] is the plain version (flood fill, walks along the four directions,
//! every level of each pyramid built whole, one thread) the fast one is tested against.

mod pyramid;
mod reference;

use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::parallel::{task_count, task_pool};
use pyramid::{BoxRect, Cell, Pyramid};
pub use reference::complete_reference;

/// The colour the hole picture ([`RenderedView::hole_picture`](crate::view::RenderedView::hole_picture))
/// paints completed pixels with.
pub const COMPLETION_COLOR: [u8; 4] = [0, 200, 90, 255];

/// How many pixels a hole's box reaches beyond the hole on every side: the rim its fill is
/// taken from. A wider rim averages out more of the rim's texture; a narrower one follows the
/// rim more closely.
pub const MARGIN: usize = 2;

/// Below this many listed pixels the list is filtered on the calling thread.
const MIN_PARALLEL_LIST: usize = 1 << 15;

/// No candidate in that direction.
const NONE: u32 = u32::MAX;

/// A run of empty pixels along a row.
#[derive(Clone, Copy, Debug)]
struct Run {
    /// Its first pixel's position in the list of empty pixels.
    first: u32,
    len: u32,
    y: u32,
    x0: u32,
}

/// One hole: its bounding box (inclusive-exclusive), its cut and its pixel count.
#[derive(Clone, Copy, Debug)]
struct Hole {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    cut: f32,
    pixels: u32,
    /// Whether its box held a sample, so that its pixels got a value.
    filled: bool,
}

/// Completion with its scratch, reused from frame to frame.
#[derive(Clone, Debug, Default)]
pub struct CompletionFill {
    /// The empty pixels, row-major.
    todo: Vec<u32>,
    /// Per pixel (written at empty pixels only): the nearest covered pixel above / below.
    up: Vec<u32>,
    down: Vec<u32>,
    /// The runs of `todo` along rows, row-major.
    runs: Vec<Run>,
    /// Union-find over runs, then each run's hole.
    parent: Vec<u32>,
    /// Each run's nearest kept depth (see [`CompletionFill::cut_holes`]).
    run_cut: Vec<f32>,
    holes: Vec<Hole>,
    /// Runs grouped by hole: `by_hole[start[h]..start[h + 1]]`.
    by_hole: Vec<u32>,
    start: Vec<u32>,
    /// One pyramid and one result list per task.
    tasks: Vec<Task>,
    /// The pyramids of the holes too large for one task, shared by all for the sampling.
    bigs: Vec<Pyramid>,
    /// The holes whose box held a sample.
    holes_filled: Vec<u32>,
    /// Every pixel completed by the last [`CompletionFill::fill`], row-major.
    completed: Vec<u32>,
}

/// A task's scratch: its pyramid and the values it found (pixel index, value).
#[derive(Clone, Debug, Default)]
struct Task {
    pyramid: Pyramid,
    /// Its piece of the pixels still empty ([`CompletionFill::fill`]'s first step).
    kept: Vec<u32>,
    found: Vec<(u32, Sample)>,
    /// The holes it filled.
    filled: Vec<u32>,
}

/// What the tasks read of the holes.
struct Holes<'a> {
    holes: &'a [Hole],
    runs: &'a [Run],
    by_hole: &'a [u32],
    start: &'a [u32],
    w: usize,
    h: usize,
    tolerance: f32,
}

impl Holes<'_> {
    /// The runs of hole `hole`.
    fn runs_of(&self, hole: usize) -> &[u32] {
        &self.by_hole[self.start[hole] as usize..self.start[hole + 1] as usize]
    }

    /// Builds hole `hole`'s pyramid, on the calling thread or (`parallel`, outside any task
    /// of the pool) level by level on the pool; false when its box holds no sample.
    fn build(&self, frame: &Frame, hole: usize, pyramid: &mut Pyramid, parallel: bool) -> bool {
        let rect = box_of(&self.holes[hole], self.w, self.h);
        let floor = floor_of(self.holes[hole].cut, self.tolerance);
        let runs = self.runs_of(hole).iter().map(|&r| {
            let run = self.runs[r as usize];
            let (y, x0) = (run.y as usize - rect.y, run.x0 as usize - rect.x);
            (y, x0, x0 + run.len as usize)
        });
        if parallel {
            pyramid.build_parallel(frame, rect, floor, self.tolerance, runs)
        } else {
            pyramid.build(frame, rect, floor, self.tolerance, runs)
        }
    }

    /// The values of the pixels of `runs` (runs of hole `hole`, whose pyramid is built).
    fn sample(&self, hole: usize, runs: &[u32], pyramid: &Pyramid, out: &mut Vec<(u32, Sample)>) {
        let rect = box_of(&self.holes[hole], self.w, self.h);
        for &r in runs {
            let run = self.runs[r as usize];
            let (y, x0) = (run.y as usize - rect.y, run.x0 as usize - rect.x);
            for k in 0..run.len as usize {
                let cell = pyramid.sample(x0 + k, y, self.tolerance);
                let i = run.y as usize * self.w + run.x0 as usize + k;
                out.push((i as u32, Sample::from_cell(cell)));
            }
        }
    }
}

/// One completed pixel's value.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    color: [u8; 4],
    depth: f32,
    layer: LayerId,
}

impl Sample {
    /// A pixel's value from a pushed cell.
    fn from_cell(c: Cell) -> Sample {
        Sample {
            // Rounded half away from zero, as `f32::round` on these non-negative values.
            color: c.color.map(|v| (v.clamp(0.0, 255.0) + 0.5) as u8),
            depth: c.depth,
            layer: c.layer,
        }
    }
}

/// The depth below which samples take no part in a hole's fill, from the hole's cut.
#[inline]
fn floor_of(cut: f32, tolerance: f32) -> f32 {
    cut - tolerance * cut.abs()
}

/// The nearest depth among `cands` (pixel index or [`NONE`]) that lies on the farthest surface
/// among them; `+inf` without a candidate.
#[inline]
fn kept_nearest(frame: &Frame, cands: [u32; 4], tolerance: f32) -> f32 {
    let mut z_max = f32::NEG_INFINITY;
    for &c in &cands {
        if c != NONE {
            z_max = z_max.max(frame.depth[c as usize]);
        }
    }
    let floor = z_max - tolerance * z_max.abs();
    let mut z_min = f32::INFINITY;
    for &c in &cands {
        if c != NONE {
            let z = frame.depth[c as usize];
            if z >= floor {
                z_min = z_min.min(z);
            }
        }
    }
    z_min
}

/// The box a hole's fill reads: its bounding box widened by [`MARGIN`], clipped to the frame.
fn box_of(hole: &Hole, w: usize, h: usize) -> BoxRect {
    let x = (hole.x0 as usize).saturating_sub(MARGIN);
    let y = (hole.y0 as usize).saturating_sub(MARGIN);
    let x1 = (hole.x1 as usize + MARGIN).min(w);
    let y1 = (hole.y1 as usize + MARGIN).min(h);
    BoxRect {
        x,
        y,
        w: x1 - x,
        h: y1 - y,
    }
}

impl CompletionFill {
    /// Empty scratch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Gives every empty pixel of `frame` a value (see the module documentation) and returns
    /// how many it filled. `maybe_empty` lists every pixel that may be empty, best in row-major
    /// order (the hole pixels of the frame's classification,
    /// [`HoleMap::hole_pixels_by_row`](crate::holes::HoleMap::hole_pixels_by_row), serve); a
    /// list in another order, or with repeats, is sorted first. An empty pixel not in the list
    /// is never written and holds no sample: the holes end at it, as at the frame border.
    /// `tolerance` is the relative depth difference within which two neighbouring samples
    /// count as one surface. Indices out of the frame are skipped.
    pub fn fill(&mut self, frame: &mut Frame, maybe_empty: &[u32], tolerance: f32) -> usize {
        let n = frame.len();
        self.completed.clear();
        let pieces = task_pool().thread_num().max(1) * 2;
        if self.tasks.len() < pieces {
            self.tasks.resize_with(pieces, Task::default);
        }
        self.keep_empty(frame, maybe_empty, pieces);
        // The runs, the sweeps and the candidates' walk below read the list in row-major order
        // with each pixel once.
        if !self.todo.is_sorted_by(|a, b| a < b) {
            self.todo.sort_unstable();
            self.todo.dedup();
        }
        // A frame with no sample has nothing to extend.
        if self.todo.is_empty() || self.todo.len() == n {
            return 0;
        }
        if self.up.len() < n {
            self.up.resize(n, NONE);
            self.down.resize(n, NONE);
        }
        let tolerance = tolerance.max(0.0);
        self.find_runs(frame.width() as usize);
        self.join_runs();
        self.cut_holes(frame, tolerance);
        self.fill_holes(frame, tolerance);
        // Written after every hole is done: no hole reads another's completion. One pass on
        // the calling thread: split into a task per array, each task reads every value, which
        // costs more than it saves on a loaded machine (perf_alternate at load 10-12).
        for t in &self.tasks {
            for &(i, s) in &t.found {
                let i = i as usize;
                frame.color[i] = s.color;
                frame.depth[i] = s.depth;
                frame.layer[i] = s.layer;
            }
        }
        // Row-major: the runs in order, those of the holes that had a sample to fill from.
        for (r, run) in self.runs.iter().enumerate() {
            if self.holes[self.parent[r] as usize].filled {
                let k = run.first as usize;
                self.completed
                    .extend_from_slice(&self.todo[k..k + run.len as usize]);
            }
        }
        self.completed.len()
    }

    /// `todo`: the pixels of `maybe_empty` in the frame and empty, in pieces on the pool for a
    /// long list (each piece's into its task's `kept`, then joined in order).
    fn keep_empty(&mut self, frame: &Frame, maybe_empty: &[u32], pieces: usize) {
        let n = frame.len();
        let layer = &frame.layer[..];
        let keep = move |p: &u32| (*p as usize) < n && layer[*p as usize] == NO_LAYER;
        self.todo.clear();
        if maybe_empty.len() < MIN_PARALLEL_LIST {
            self.todo.extend(maybe_empty.iter().filter(|p| keep(p)));
            return;
        }
        let per = maybe_empty.len().div_ceil(pieces);
        task_pool().scope(|scope| {
            for (part, task) in maybe_empty.chunks(per).zip(self.tasks.iter_mut()) {
                scope.spawn(async move {
                    task.kept.clear();
                    task.kept.extend(part.iter().filter(|p| keep(p)));
                });
            }
        });
        for task in &self.tasks[..maybe_empty.len().div_ceil(per)] {
            self.todo.extend_from_slice(&task.kept);
        }
    }

    /// Forgets the last fill's list of completed pixels.
    pub fn clear(&mut self) {
        self.completed.clear();
    }

    /// The pixels the last [`CompletionFill::fill`] completed.
    pub fn completed(&self) -> &[u32] {
        &self.completed
    }

    /// Bytes the pyramids hold, for the memory bound's test.
    #[cfg(test)]
    fn pyramid_bytes(&self) -> usize {
        self.tasks
            .iter()
            .map(|t| t.pyramid.footprint())
            .sum::<usize>()
            + self.bigs.iter().map(Pyramid::footprint).sum::<usize>()
    }

    /// Fills the holes on the task pool; each task's values go to its own list.
    fn fill_holes(&mut self, frame: &Frame, tolerance: f32) {
        let pieces = task_pool().thread_num().max(1) * 2;
        for t in &mut self.tasks {
            t.found.clear();
            t.filled.clear();
        }
        self.holes_filled.clear();
        // A hole larger than a task's share is built on its own and sampled by every task;
        // the others are shared out whole, in consecutive groups of about a share each.
        let share = self.todo.len().div_ceil(pieces).max(1);
        let (mut small, mut big) = (Vec::new(), Vec::new());
        for (h, hole) in self.holes.iter().enumerate() {
            if hole.pixels as usize > share {
                big.push(h);
            } else {
                small.push(h);
            }
        }
        let mut groups: Vec<&[usize]> = Vec::with_capacity(pieces);
        let (mut first, mut acc) = (0, 0usize);
        for (k, &h) in small.iter().enumerate() {
            acc += self.holes[h].pixels as usize;
            if acc >= share && groups.len() + 1 < pieces {
                groups.push(&small[first..k + 1]);
                (first, acc) = (k + 1, 0);
            }
        }
        groups.push(&small[first..]);
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let ctx = Holes {
            holes: &self.holes,
            runs: &self.runs,
            by_hole: &self.by_hole,
            start: &self.start,
            w,
            h,
            tolerance,
        };
        let ctx = &ctx;
        if self.bigs.len() < big.len() {
            self.bigs.resize_with(big.len(), Pyramid::default);
        }
        // The small holes, a group per task; then each large hole's pyramid, level by level
        // on the pool (one thread building it alone was most of the fill's time), and its
        // pixels, its runs shared among all tasks.
        task_pool().scope(|scope| {
            for (group, task) in groups.into_iter().zip(self.tasks.iter_mut()) {
                scope.spawn(async move {
                    for &hole in group {
                        if ctx.build(frame, hole, &mut task.pyramid, false) {
                            ctx.sample(hole, ctx.runs_of(hole), &task.pyramid, &mut task.found);
                            task.filled.push(hole as u32);
                        }
                    }
                });
            }
        });
        for (&hole, pyramid) in big.iter().zip(self.bigs.iter_mut()) {
            if !ctx.build(frame, hole, pyramid, true) {
                continue;
            }
            let pyramid = &*pyramid;
            let mine = ctx.runs_of(hole);
            let per = mine.len().div_ceil(pieces).max(1);
            task_pool().scope(|scope| {
                for (part, task) in mine.chunks(per).zip(self.tasks.iter_mut()) {
                    scope.spawn(async move { ctx.sample(hole, part, pyramid, &mut task.found) });
                }
            });
            self.holes_filled.push(hole as u32);
        }
        for t in &self.tasks {
            self.holes_filled.extend_from_slice(&t.filled);
        }
        for &hole in &self.holes_filled {
            self.holes[hole as usize].filled = true;
        }
    }

    /// Cuts `todo` into runs along rows.
    fn find_runs(&mut self, w: usize) {
        self.runs.clear();
        let todo = &self.todo[..];
        let mut k = 0;
        while k < todo.len() {
            let start = todo[k] as usize;
            let y = start / w;
            // One division a run: the run ends at a gap or at the row's end.
            let row_end = ((y + 1) * w) as u32;
            let mut end = k + 1;
            while end < todo.len() && todo[end] == todo[end - 1] + 1 && todo[end] < row_end {
                end += 1;
            }
            self.runs.push(Run {
                first: k as u32,
                len: (end - k) as u32,
                y: y as u32,
                x0: (start - y * w) as u32,
            });
            k = end;
        }
    }

    /// Joins runs that touch across consecutive rows into holes (union-find, the smaller run
    /// index the root), then numbers the holes in the order of their first run, records their
    /// bounding boxes and groups their runs.
    fn join_runs(&mut self) {
        let m = self.runs.len();
        self.parent.clear();
        self.parent.extend(0..m as u32);
        let mut prev = 0..0;
        let mut r = 0;
        while r < m {
            let y = self.runs[r].y;
            let mut e = r;
            while e < m && self.runs[e].y == y {
                e += 1;
            }
            if prev.end > prev.start && self.runs[prev.start].y + 1 == y {
                let (mut i, mut j) = (prev.start, r);
                while i < prev.end && j < e {
                    let (a, b) = (self.runs[i], self.runs[j]);
                    let (a1, b1) = (a.x0 + a.len, b.x0 + b.len);
                    if a.x0 < b1 && b.x0 < a1 {
                        union(&mut self.parent, i as u32, j as u32);
                    }
                    if a1 <= b1 {
                        i += 1;
                    } else {
                        j += 1;
                    }
                }
            }
            prev = r..e;
            r = e;
        }
        // Every run points at its root (never later than itself)...
        for r in 0..m {
            self.parent[r] = find(&mut self.parent, r as u32);
        }
        // ... then at its hole, numbered in order: a root is numbered before the runs under it.
        self.holes.clear();
        for r in 0..m {
            let root = self.parent[r] as usize;
            let hole = if root == r {
                self.holes.push(Hole {
                    x0: u32::MAX,
                    y0: u32::MAX,
                    x1: 0,
                    y1: 0,
                    cut: f32::INFINITY,
                    pixels: 0,
                    filled: false,
                });
                (self.holes.len() - 1) as u32
            } else {
                self.parent[root]
            };
            self.parent[r] = hole;
            let run = self.runs[r];
            let b = &mut self.holes[hole as usize];
            b.x0 = b.x0.min(run.x0);
            b.x1 = b.x1.max(run.x0 + run.len);
            b.y0 = b.y0.min(run.y);
            b.y1 = b.y1.max(run.y + 1);
            b.pixels += run.len;
        }
        // Group runs by hole (counting sort, run order kept).
        self.start.clear();
        self.start.resize(self.holes.len() + 1, 0);
        for r in 0..m {
            self.start[self.parent[r] as usize + 1] += 1;
        }
        for h in 0..self.holes.len() {
            self.start[h + 1] += self.start[h];
        }
        self.by_hole.clear();
        self.by_hole.resize(m, 0);
        let mut next: Vec<u32> = self.start[..self.holes.len()].to_vec();
        for r in 0..m {
            let h = self.parent[r] as usize;
            self.by_hole[next[h] as usize] = r as u32;
            next[h] += 1;
        }
    }

    /// Each hole's cut: the nearest depth a pixel of it keeps among its four candidates.
    fn cut_holes(&mut self, frame: &Frame, tolerance: f32) {
        let w = frame.width() as usize;
        let h = frame.height() as usize;
        // The sweeps up and down are independent: one task each.
        let (todo, layer) = (&self.todo[..], &frame.layer[..]);
        let (up, down) = (&mut self.up[..], &mut self.down[..]);
        task_pool().scope(|scope| {
            scope.spawn(async move { sweep_up(todo, layer, w, up) });
            scope.spawn(async move { sweep_down(todo, layer, w, h, down) });
        });
        // Each run's nearest kept depth, runs shared among the tasks; then each hole's.
        self.run_cut.clear();
        self.run_cut.resize(self.runs.len(), f32::INFINITY);
        let (up, down) = (&self.up[..], &self.down[..]);
        let per = self.runs.len().div_ceil(task_count(self.runs.len())).max(1);
        task_pool().scope(|scope| {
            for (runs, cuts) in self.runs.chunks(per).zip(self.run_cut.chunks_mut(per)) {
                scope.spawn(async move {
                    for (run, cut) in runs.iter().zip(cuts) {
                        let (y, x0) = (run.y as usize, run.x0 as usize);
                        let x1 = x0 + run.len as usize;
                        // A run ends at a covered pixel, the frame border or an unlisted
                        // empty pixel (no candidate).
                        let side = |q: usize| if layer[q] != NO_LAYER { q as u32 } else { NONE };
                        let left = if x0 > 0 { side(y * w + x0 - 1) } else { NONE };
                        let right = if x1 < w { side(y * w + x1) } else { NONE };
                        for i in y * w + x0..y * w + x1 {
                            let z = kept_nearest(frame, [left, right, up[i], down[i]], tolerance);
                            *cut = cut.min(z);
                        }
                    }
                });
            }
        });
        for (r, &cut) in self.run_cut.iter().enumerate() {
            let hole = &mut self.holes[self.parent[r] as usize];
            hole.cut = hole.cut.min(cut);
        }
    }
}

/// `up[i]` for every listed empty pixel `i` (`todo`, sorted): the nearest covered pixel above
/// it through listed empty pixels, or [`NONE`]. Row-major, so the pixel above was visited
/// first; an empty pixel above that is not listed (a cursor into the list tells) has no
/// candidate of its own, and the walk ends there.
fn sweep_up(todo: &[u32], layer: &[LayerId], w: usize, up: &mut [u32]) {
    let mut k = 0;
    for &p in todo {
        let i = p as usize;
        up[i] = if i < w {
            NONE
        } else if layer[i - w] != NO_LAYER {
            (i - w) as u32
        } else {
            let q = (i - w) as u32;
            while todo[k] < q {
                k += 1;
            }
            if todo[k] == q { up[i - w] } else { NONE }
        };
    }
}

/// [`sweep_up`] downwards: `down[i]`, the nearest covered pixel below, in reverse order.
fn sweep_down(todo: &[u32], layer: &[LayerId], w: usize, h: usize, down: &mut [u32]) {
    let last_row = (h - 1) * w;
    let Some(mut k) = todo.len().checked_sub(1) else {
        return;
    };
    for &p in todo.iter().rev() {
        let i = p as usize;
        down[i] = if i >= last_row {
            NONE
        } else if layer[i + w] != NO_LAYER {
            (i + w) as u32
        } else {
            let q = (i + w) as u32;
            while todo[k] > q {
                k -= 1;
            }
            if todo[k] == q { down[i + w] } else { NONE }
        };
    }
}

/// The root of `x`, halving the path on the way.
fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let g = parent[parent[x as usize] as usize];
        parent[x as usize] = g;
        x = g;
    }
    x
}

/// Joins the sets of `a` and `b`, the smaller root becoming the root.
fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    let (lo, hi) = (ra.min(rb), ra.max(rb));
    parent[hi as usize] = lo;
}

#[cfg(test)]
mod tests;
