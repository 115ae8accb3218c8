//! The depth-aware pull-push pyramid over one hole's box (see the parent module for the rule).
//!
//! Level 0 is the frame inside the box (read in place, never copied); level `k + 1` halves
//! level `k` (rounded up). *Pull* gives a coarse cell the mean of its valid children (up to
//! 2x2) on the farthest surface among them; *push*, from the coarsest level down, gives every
//! invalid cell the bilinear mean of its four nearest coarser cells on the farthest surface
//! among them (the weights of the others are dropped and the rest renormalised). A coarse cell
//! therefore never mixes two surfaces, and a pixel never blends a nearer surface into a farther
//! one. Only the cells a hole's pixels read, directly or through the levels above, are
//! computed ([`Pyramid`]), and only they are stored: a level's cells live in pages of
//! [`PAGE`] x [`PAGE`] cells, allocated where the hole lists a cell, so that a thin hole across
//! a large box (a diagonal crack across the frame) holds memory along the hole, not over its
//! box.

use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::parallel::{task_count, task_pool};

/// One cell of a level: the mean colour and depth of the samples it stands for, the layer of
/// its first farthest one, and whether it stands for any sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Cell {
    pub color: [f32; 4],
    pub depth: f32,
    pub layer: LayerId,
    pub valid: bool,
}

impl Cell {
    /// The frame's pixel `i` as a sample, if it holds one at or beyond `floor`.
    #[inline]
    pub fn from_frame(frame: &Frame, i: usize, floor: f32) -> Cell {
        let layer = frame.layer[i];
        let depth = frame.depth[i];
        if layer == NO_LAYER || depth < floor {
            return Cell::default();
        }
        Cell {
            color: frame.color[i].map(f32::from),
            depth,
            layer,
            valid: true,
        }
    }
}

/// A hole's box in the frame: its first pixel and its size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct BoxRect {
    pub x: usize,
    pub y: usize,
    pub w: usize,
    pub h: usize,
}

/// The weighted mean of the valid `items` on the farthest surface among them: those within
/// `tolerance · z_max` of the largest depth. Its layer is the first kept item's of largest
/// weight. Invalid (a cell standing for no sample) when no item is valid. Shared by the pull
/// (weights 1), the push (bilinear weights) and the plain reference.
#[inline]
pub(super) fn farthest_mean(items: &[(Cell, f32)], tolerance: f32) -> Cell {
    let mut z_max = f32::NEG_INFINITY;
    for (c, _) in items {
        if c.valid {
            z_max = z_max.max(c.depth);
        }
    }
    if z_max == f32::NEG_INFINITY {
        return Cell::default();
    }
    let floor = z_max - tolerance * z_max.abs();
    let (mut acc, mut wsum, mut zsum) = ([0.0f32; 4], 0.0f32, 0.0f32);
    let (mut layer, mut best) = (NO_LAYER, f32::NEG_INFINITY);
    for &(c, w) in items {
        if !c.valid || c.depth < floor {
            continue;
        }
        for (a, v) in acc.iter_mut().zip(c.color) {
            *a += w * v;
        }
        wsum += w;
        zsum += w * c.depth;
        if w > best {
            best = w;
            layer = c.layer;
        }
    }
    let inv = 1.0 / wsum;
    Cell {
        color: acc.map(|v| v * inv),
        depth: zsum / wsum,
        layer,
        valid: true,
    }
}

/// The tolerance for comparing cells `2^k` pixels apart: `tolerance` per pixel of distance, so
/// that a surface slanted in depth stays one surface at coarse levels, while an edge whose depth
/// step exceeds the slope the tolerance allows between neighbours is still an edge there.
#[inline]
pub(super) fn level_tolerance(tolerance: f32, k: usize) -> f32 {
    tolerance * (1u64 << k.min(62)) as f32
}

/// The two coarse cells (index, weight) that bilinear interpolation at fine index `x` reads on
/// an axis of `coarse` cells: the coarse centre of fine pixel `x` is at `x / 2 - 0.25`, so the
/// weights are always 1/4 and 3/4; indices past the edges are clamped.
#[inline]
pub(super) fn taps(x: usize, coarse: usize) -> [(usize, f32); 2] {
    let last = coarse - 1;
    let c = x / 2;
    if x.is_multiple_of(2) {
        [(c.saturating_sub(1).min(last), 0.25), (c.min(last), 0.75)]
    } else {
        [(c.min(last), 0.75), ((c + 1).min(last), 0.25)]
    }
}

/// The push value at fine `(x, y)` from the coarse level `coarse` (`cw` cells a row, `ch`
/// rows), every cell of which is valid.
#[inline]
pub(super) fn interpolate(
    coarse: &[Cell],
    cw: usize,
    ch: usize,
    x: usize,
    y: usize,
    tolerance: f32,
) -> Cell {
    interpolate_with(|cx, cy| coarse[cy * cw + cx], cw, ch, x, y, tolerance)
}

/// [`interpolate`] with the coarse cells read by `cell(x, y)` (the same arithmetic, so the
/// same bits).
#[inline(always)]
fn interpolate_with(
    cell: impl Fn(usize, usize) -> Cell,
    cw: usize,
    ch: usize,
    x: usize,
    y: usize,
    tolerance: f32,
) -> Cell {
    let (ty, tx) = (taps(y, ch), taps(x, cw));
    let mut items = [(Cell::default(), 0.0); 4];
    for (k, &(cy, wy)) in ty.iter().enumerate() {
        for (l, &(cx, wx)) in tx.iter().enumerate() {
            items[k * 2 + l] = (cell(cx, cy), wy * wx);
        }
    }
    farthest_mean(&items, tolerance)
}

/// The pull value of coarse cell `(cx, cy)` from its children, read by `child(x, y)` in a fine
/// level of `fw` x `fh` cells, in row-major order.
#[inline]
pub(super) fn pull_cell(
    child: impl Fn(usize, usize) -> Cell,
    fw: usize,
    fh: usize,
    cx: usize,
    cy: usize,
    tolerance: f32,
) -> Cell {
    let mut items = [(Cell::default(), 1.0); 4];
    for dy in 0..2 {
        for dx in 0..2 {
            let (x, y) = (2 * cx + dx, 2 * cy + dy);
            if x < fw && y < fh {
                items[dy * 2 + dx].0 = child(x, y);
            }
        }
    }
    farthest_mean(&items, tolerance)
}

/// Cells a page of a level holds along each axis (see [`Level`]). The four children of a cell
/// (an aligned 2 x 2 block) always lie in one page.
pub(super) const PAGE: usize = 1 << PAGE_BITS;
const PAGE_BITS: usize = 3;
const PAGE_MASK: usize = PAGE - 1;
/// A page of the level that the current hole has not touched.
const FREE: u32 = u32::MAX;

/// A cell's coordinates in one word, as the lists hold them: `y << 16 | x` (a level is at most
/// `MAX_DIMENSION / 2` cells wide).
#[inline(always)]
fn pack(x: usize, y: usize) -> u32 {
    (y << 16 | x) as u32
}

#[inline(always)]
fn unpack(c: u32) -> (usize, usize) {
    ((c & 0xffff) as usize, (c >> 16) as usize)
}

const _: () = assert!(crate::frame::MAX_DIMENSION as usize <= 1 << 16);

/// One level (1 and up) of the pyramid, reused from hole to hole. Only the cells a hole needs
/// are computed, and only the pages of [`PAGE`]² cells holding them are given storage for the
/// hole; `pulled` and `needed` hold the number of the hole a cell was last computed or listed
/// for, so nothing is cleared between holes but the page table's used entries.
#[derive(Clone, Debug, Default)]
struct Level {
    w: usize,
    h: usize,
    /// Pages per row of the level.
    pw: usize,
    /// Per page of the level, its slot (`FREE` while the current hole has none): slot `s`
    /// holds the page's cells at `s * PAGE² ..`, row-major within the page.
    table: Vec<u32>,
    /// Per slot in use, the page it holds (freed at the next hole).
    owner: Vec<u32>,
    cells: Vec<Cell>,
    pulled: Vec<u32>,
    needed: Vec<u32>,
    /// The cells the push needs at this level (listed once each, [`pack`]ed).
    list: Vec<u32>,
    /// [`Pyramid::build_parallel`]'s cells to pull at this level in the current step.
    todo: Vec<u32>,
}

impl Level {
    /// Frees the last hole's pages and sizes the page table for `w` x `h` cells.
    fn reset(&mut self, w: usize, h: usize) {
        for &p in &self.owner {
            self.table[p as usize] = FREE;
        }
        self.owner.clear();
        (self.w, self.h) = (w, h);
        self.pw = w.div_ceil(PAGE);
        let pages = self.pw * h.div_ceil(PAGE);
        if self.table.len() < pages {
            self.table.resize(pages, FREE);
        }
        self.list.clear();
    }

    /// Where cell `(x, y)` is stored; its page must have a slot ([`Level::alloc`]).
    #[inline(always)]
    fn at(&self, x: usize, y: usize) -> usize {
        let slot = self.table[(y >> PAGE_BITS) * self.pw + (x >> PAGE_BITS)] as usize;
        slot << (2 * PAGE_BITS) | (y & PAGE_MASK) << PAGE_BITS | (x & PAGE_MASK)
    }

    /// [`Level::at`], giving the cell's page a slot first if it has none. A slot's old stamps
    /// are of earlier holes, so they match nothing.
    #[inline(always)]
    fn alloc(&mut self, x: usize, y: usize) -> usize {
        let page = (y >> PAGE_BITS) * self.pw + (x >> PAGE_BITS);
        let mut slot = self.table[page];
        if slot == FREE {
            slot = self.new_page(page);
        }
        (slot as usize) << (2 * PAGE_BITS) | (y & PAGE_MASK) << PAGE_BITS | (x & PAGE_MASK)
    }

    /// Gives `page` the next slot (a hole's first touch of a page: rare next to the cells).
    #[cold]
    #[inline(never)]
    fn new_page(&mut self, page: usize) -> u32 {
        let slot = self.owner.len();
        self.owner.push(page as u32);
        self.table[page] = slot as u32;
        let end = (slot + 1) << (2 * PAGE_BITS);
        if self.cells.len() < end {
            self.cells.resize(end, Cell::default());
            self.pulled.resize(end, 0);
            self.needed.resize(end, 0);
        }
        slot as u32
    }

    /// The stored cell `(x, y)`.
    #[inline(always)]
    fn cell(&self, x: usize, y: usize) -> Cell {
        self.cells[self.at(x, y)]
    }

    /// Bytes this level holds.
    #[cfg(test)]
    fn footprint(&self) -> usize {
        use std::mem::size_of;
        self.cells.capacity() * size_of::<Cell>()
            + (self.table.capacity()
                + self.owner.capacity()
                + self.pulled.capacity()
                + self.needed.capacity()
                + self.list.capacity()
                + self.todo.capacity())
                * size_of::<u32>()
    }
}

/// The pyramid of one hole's box, computed only where the hole needs it.
///
/// A pixel of the hole reads four cells of level 1; an invalid cell of level `k` reads four of
/// level `k + 1`. Those cells (and, for their pull, the cells under them) are all the fill
/// computes and stores: cells far from the hole, or under a level already valid there, are
/// never touched, and a page of a level gets storage only where the hole touches it, so the
/// memory follows the hole's pixels, not its box ([`Pyramid::footprint`]). The values are
/// those of the whole pyramid ([`super::complete_reference`] builds it whole).
#[derive(Clone, Debug, Default)]
pub(super) struct Pyramid {
    /// `levels[j]` is level `j + 1`.
    levels: Vec<Level>,
    /// How many levels the current box has.
    used: usize,
    /// The number of the current hole (never 0, so fresh stamps never match).
    epoch: u32,
    /// [`Pyramid::build_parallel`]'s values of one level's `todo` or `list`, in their order.
    vals: Vec<Cell>,
}

/// Below this many cells a level's step of [`Pyramid::build_parallel`] runs on the calling
/// thread: a scope's start costs more than the cells.
const MIN_PARALLEL_CELLS: usize = 2048;

/// `vals[t] = value(items[t])` for every `t` (the item's cell coordinates), cut into bands on
/// the task pool when `items` is long enough. Each value depends on its item alone, so the cut
/// changes no bit.
fn compute(items: &[u32], vals: &mut Vec<Cell>, value: impl Fn(usize, usize) -> Cell + Sync) {
    vals.clear();
    vals.resize(items.len(), Cell::default());
    if items.len() < MIN_PARALLEL_CELLS {
        for (v, &c) in vals.iter_mut().zip(items) {
            let (x, y) = unpack(c);
            *v = value(x, y);
        }
        return;
    }
    let per = items.len().div_ceil(task_count(items.len()));
    let value = &value;
    task_pool().scope(|scope| {
        for (part, out) in items.chunks(per).zip(vals.chunks_mut(per)) {
            scope.spawn(async move {
                for (v, &c) in out.iter_mut().zip(part) {
                    let (x, y) = unpack(c);
                    *v = value(x, y);
                }
            });
        }
    });
}

/// What a pull reads: the frame's box and the depth below which samples are left out.
#[derive(Clone, Copy)]
struct Source<'a> {
    frame: &'a Frame,
    rect: BoxRect,
    floor: f32,
    tolerance: f32,
}

impl Pyramid {
    /// Computes, for the pixels of the box `rect` of `frame` given as runs `(y, x0, x1)` along
    /// rows (box coordinates, `x0..x1`), every cell their fill reads, samples nearer than
    /// `floor` left out. Returns false when the box
    /// holds no sample (nothing to fill from); then [`Pyramid::sample`] must not be called.
    pub fn build(
        &mut self,
        frame: &Frame,
        rect: BoxRect,
        floor: f32,
        tolerance: f32,
        runs: impl Iterator<Item = (usize, usize, usize)>,
    ) -> bool {
        if !self.start(rect, runs) {
            return false;
        }
        let epoch = self.epoch;
        let src = Source {
            frame,
            rect,
            floor,
            tolerance,
        };
        // Up: pull every listed cell; the invalid ones list the cells they read one level up.
        let mut j = 0;
        loop {
            let mut any_invalid = false;
            for t in 0..self.levels[j].list.len() {
                let (x, y) = unpack(self.levels[j].list[t]);
                let cell = pull(&mut self.levels[..=j], j, x, y, &src, epoch);
                if !cell.valid {
                    if j + 1 >= self.used {
                        // The top cell is empty: no sample in the whole box.
                        return false;
                    }
                    any_invalid = true;
                    need_taps(&mut self.levels[j + 1], epoch, x, y);
                }
            }
            if !any_invalid {
                break;
            }
            j += 1;
        }
        // Down: every listed invalid cell from the level above, coarsest first; the cells it
        // reads there are listed, so already final.
        for k in (0..j).rev() {
            let (fine, coarse) = self.levels.split_at_mut(k + 1);
            let (fine, coarse) = (&mut fine[k], &coarse[0]);
            // Level k + 1 from level k + 2, whose cells lie 2^(k + 2) pixels apart.
            let tol = level_tolerance(tolerance, k + 2);
            for t in 0..fine.list.len() {
                let (x, y) = unpack(fine.list[t]);
                let i = fine.at(x, y);
                if !fine.cells[i].valid {
                    fine.cells[i] = interpolate_with(
                        |cx, cy| coarse.cell(cx, cy),
                        coarse.w,
                        coarse.h,
                        x,
                        y,
                        tol,
                    );
                }
            }
        }
        true
    }

    /// As [`Pyramid::build`], with each level's cells cut into bands on the task pool: the
    /// same cells get the same values (each is a function of the cells under it alone), for a
    /// hole large enough that one thread building its pyramid would leave the others idle.
    /// Call it outside any task of the pool.
    pub fn build_parallel(
        &mut self,
        frame: &Frame,
        rect: BoxRect,
        floor: f32,
        tolerance: f32,
        runs: impl Iterator<Item = (usize, usize, usize)>,
    ) -> bool {
        if !self.start(rect, runs) {
            return false;
        }
        let epoch = self.epoch;
        // Up, level by level as in `build`; but where `build` pulls the cells under a listed
        // cell by recursion, here they are first listed, level by level down (`todo`), then
        // pulled bottom up, each level's at once.
        let mut j = 0;
        loop {
            for l in &mut self.levels[..j] {
                l.todo.clear();
            }
            let top = &mut self.levels[j];
            top.todo.clear();
            for t in 0..top.list.len() {
                let c = top.list[t];
                let (x, y) = unpack(c);
                let i = top.at(x, y);
                if top.pulled[i] != epoch {
                    top.pulled[i] = epoch;
                    top.todo.push(c);
                }
            }
            for i in (1..=j).rev() {
                let (below, here) = self.levels.split_at_mut(i);
                let (below, here) = (&mut below[i - 1], &here[0]);
                for &c in &here.todo {
                    let (x, y) = unpack(c);
                    for cy in 2 * y..(2 * y + 2).min(below.h) {
                        for cx in 2 * x..(2 * x + 2).min(below.w) {
                            let b = below.alloc(cx, cy);
                            if below.pulled[b] != epoch {
                                below.pulled[b] = epoch;
                                below.todo.push(pack(cx, cy));
                            }
                        }
                    }
                }
            }
            for i in 0..=j {
                let (below, here) = self.levels.split_at_mut(i);
                let here = &mut here[0];
                // Level i + 1 from level i, whose cells lie 2^i pixels apart.
                let tol = level_tolerance(tolerance, i);
                if i == 0 {
                    let fw = frame.width() as usize;
                    compute(&here.todo, &mut self.vals, |x, y| {
                        pull_cell(
                            |x, y| Cell::from_frame(frame, (rect.y + y) * fw + rect.x + x, floor),
                            rect.w,
                            rect.h,
                            x,
                            y,
                            tol,
                        )
                    });
                } else {
                    let b = &below[i - 1];
                    compute(&here.todo, &mut self.vals, |x, y| {
                        pull_cell(|x, y| b.cell(x, y), b.w, b.h, x, y, tol)
                    });
                }
                for (&c, &v) in here.todo.iter().zip(&self.vals) {
                    let (x, y) = unpack(c);
                    let at = here.at(x, y);
                    here.cells[at] = v;
                }
            }
            let mut any_invalid = false;
            for t in 0..self.levels[j].list.len() {
                let (x, y) = unpack(self.levels[j].list[t]);
                if !self.levels[j].cell(x, y).valid {
                    if j + 1 >= self.used {
                        // The top cell is empty: no sample in the whole box.
                        return false;
                    }
                    any_invalid = true;
                    need_taps(&mut self.levels[j + 1], epoch, x, y);
                }
            }
            if !any_invalid {
                break;
            }
            j += 1;
        }
        // Down, as in `build`, each level's listed cells at once.
        for k in (0..j).rev() {
            let (fine, coarse) = self.levels.split_at_mut(k + 1);
            let (fine, coarse) = (&mut fine[k], &coarse[0]);
            let tol = level_tolerance(tolerance, k + 2);
            let view = &*fine;
            compute(&view.list, &mut self.vals, |x, y| {
                let c = view.cell(x, y);
                if c.valid {
                    c
                } else {
                    interpolate_with(|cx, cy| coarse.cell(cx, cy), coarse.w, coarse.h, x, y, tol)
                }
            });
            for t in 0..fine.list.len() {
                let (x, y) = unpack(fine.list[t]);
                let at = fine.at(x, y);
                fine.cells[at] = self.vals[t];
            }
        }
        true
    }

    /// Starts a hole: a new epoch, the levels sized for `rect` (the last hole's pages freed),
    /// and level 1's list: the cells the pixels of `runs` read. False when the box is a single
    /// pixel (no level).
    fn start(&mut self, rect: BoxRect, runs: impl Iterator<Item = (usize, usize, usize)>) -> bool {
        self.next_epoch();
        let epoch = self.epoch;
        self.used = 0;
        let (mut w, mut h) = (rect.w, rect.h);
        while w > 1 || h > 1 {
            (w, h) = (w.div_ceil(2), h.div_ceil(2));
            if self.levels.len() <= self.used {
                self.levels.push(Level::default());
            }
            self.levels[self.used].reset(w, h);
            self.used += 1;
        }
        if self.used == 0 {
            return false;
        }
        // The level-1 cells the pixels read: for a run, the cells between its ends' taps on
        // the two rows its row reads.
        let l = &mut self.levels[0];
        for (y, x0, x1) in runs {
            let (c0, c1) = (taps(x0, l.w)[0].0, taps(x1 - 1, l.w)[1].0);
            for (cy, _) in taps(y, l.h) {
                for cx in c0..=c1 {
                    let c = l.alloc(cx, cy);
                    if l.needed[c] != epoch {
                        l.needed[c] = epoch;
                        l.list.push(pack(cx, cy));
                    }
                }
            }
        }
        true
    }

    /// The value of the box's pixel `(x, y)` (box coordinates, one of the pixels given to the
    /// last [`Pyramid::build`], which returned true), from level 1.
    #[inline]
    pub fn sample(&self, x: usize, y: usize, tolerance: f32) -> Cell {
        let l = &self.levels[0];
        interpolate_with(
            |cx, cy| l.cell(cx, cy),
            l.w,
            l.h,
            x,
            y,
            level_tolerance(tolerance, 1),
        )
    }

    /// Bytes the pyramid holds (its levels' pages, page tables and lists): it grows with the
    /// cells the largest hole so far touched, not with its box.
    #[cfg(test)]
    pub fn footprint(&self) -> usize {
        self.levels.iter().map(Level::footprint).sum::<usize>()
            + self.vals.capacity() * std::mem::size_of::<Cell>()
    }

    fn next_epoch(&mut self) {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            // Wrapped: old stamps could match again.
            for l in &mut self.levels {
                l.pulled.fill(0);
                l.needed.fill(0);
            }
            self.epoch = 1;
        }
    }
}

/// Lists, at `level`, the four cells bilinear interpolation at finer `(x, y)` reads.
#[inline]
fn need_taps(level: &mut Level, epoch: u32, x: usize, y: usize) {
    for (cy, _) in taps(y, level.h) {
        for (cx, _) in taps(x, level.w) {
            let c = level.alloc(cx, cy);
            if level.needed[c] != epoch {
                level.needed[c] = epoch;
                level.list.push(pack(cx, cy));
            }
        }
    }
}

/// The pull value of cell `(x, y)` of `levels[j]` (level `j + 1`), computing the cells under it
/// that are not computed yet for this hole.
fn pull(levels: &mut [Level], j: usize, x: usize, y: usize, src: &Source, epoch: u32) -> Cell {
    let c = levels[j].alloc(x, y);
    if levels[j].pulled[c] == epoch {
        return levels[j].cells[c];
    }
    // Level j + 1 from level j, whose cells lie 2^j pixels apart.
    let tol = level_tolerance(src.tolerance, j);
    let cell = if j == 0 {
        let fw = src.frame.width() as usize;
        let r = src.rect;
        pull_cell(
            |x, y| Cell::from_frame(src.frame, (r.y + y) * fw + r.x + x, src.floor),
            r.w,
            r.h,
            x,
            y,
            tol,
        )
    } else {
        let below = &mut levels[..j];
        let (fw, fh) = (below[j - 1].w, below[j - 1].h);
        let mut items = [(Cell::default(), 1.0); 4];
        for dy in 0..2 {
            for dx in 0..2 {
                let (cx, cy) = (2 * x + dx, 2 * y + dy);
                if cx < fw && cy < fh {
                    items[dy * 2 + dx].0 = pull(below, j - 1, cx, cy, src, epoch);
                }
            }
        }
        farthest_mean(&items, tol)
    };
    levels[j].cells[c] = cell;
    levels[j].pulled[c] = epoch;
    cell
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_banded_build_gives_every_cell_the_one_thread_value() {
        // Sparse samples on two surfaces (1 pixel in 40), so the push climbs several levels,
        // in a box large enough that level 1's list is cut into bands.
        let (w, h) = (240usize, 180usize);
        let mut f = Frame::new(w as u32, h as u32).unwrap();
        let mut s = 9u64;
        for i in 0..w * h {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            if s.is_multiple_of(40) {
                let layer = ((s >> 8) % 2) as LayerId;
                f.color[i] = [(s >> 16) as u8, (s >> 24) as u8, (s >> 32) as u8, 255];
                f.depth[i] = 1.0 + 3.0 * layer as f32 + (s >> 40) as f32 / (1u64 << 24) as f32;
                f.layer[i] = layer;
            }
        }
        let rect = BoxRect { x: 0, y: 0, w, h };
        // Every empty pixel, as runs along rows.
        let mut runs = Vec::new();
        for y in 0..h {
            let mut x = 0;
            while x < w {
                if f.layer[y * w + x] != NO_LAYER {
                    x += 1;
                    continue;
                }
                let x0 = x;
                while x < w && f.layer[y * w + x] == NO_LAYER {
                    x += 1;
                }
                runs.push((y, x0, x));
            }
        }
        let (mut one, mut banded) = (Pyramid::default(), Pyramid::default());
        assert!(one.build(&f, rect, 0.0, 0.05, runs.iter().copied()));
        assert!(banded.build_parallel(&f, rect, 0.0, 0.05, runs.iter().copied()));
        assert!(banded.levels[0].list.len() >= MIN_PARALLEL_CELLS);
        assert!(!banded.levels[2].list.is_empty(), "the push reads level 3");
        for &(y, x0, x1) in &runs {
            for x in x0..x1 {
                let (a, b) = (one.sample(x, y, 0.05), banded.sample(x, y, 0.05));
                assert!(a.valid, "({x}, {y}) filled");
                assert_eq!(
                    a.color.map(f32::to_bits),
                    b.color.map(f32::to_bits),
                    "({x}, {y})"
                );
                assert_eq!(a.depth.to_bits(), b.depth.to_bits(), "({x}, {y})");
                assert_eq!(a.layer, b.layer, "({x}, {y})");
            }
        }
    }

    #[test]
    fn taps_interpolate_a_linear_ramp_exactly_inside() {
        // Coarse cell c covers fine pixels 2c and 2c + 1, its centre at 2c + 1: the ramp
        // v(c) = 2c + 1 must give fine pixel x its own centre, x + 0.5.
        for x in 1..15 {
            let t = taps(x, 8);
            let v: f32 = t.iter().map(|&(c, w)| w * (2.0 * c as f32 + 1.0)).sum();
            assert!((v - (x as f32 + 0.5)).abs() < 1e-6, "x {x}: {v}");
        }
        // Clamped at the edges, the weights still sum to 1.
        for x in [0, 15] {
            let s: f32 = taps(x, 8).iter().map(|t| t.1).sum();
            assert_eq!(s, 1.0);
        }
    }
}
