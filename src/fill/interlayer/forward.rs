//! The forward mapping of the interlayer fill: every unexposed sample of every layer carried
//! into the view, its footprint written where it is nearest (see [`fill_forward`]).

use glam::DVec2;

use super::{
    Candidate, InterlayerStats, MAX_FOOTPRINT, ceiling, check_mask, footprint, spread,
    transfer_pixel,
};
use crate::camera::Camera;
use crate::drawing::{CachedComposite, LayerDrawing};
use crate::error::Result;
use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::parallel::{task_count, task_pool};
use crate::transfer::TransferMap;

/// Reusable buffers for interlayer filling.
#[derive(Clone, Debug, Default)]
pub struct InterlayerScratch {
    best: Vec<Candidate>,
    /// Every unexposed sample transferred, in the order of the lists.
    landed: Vec<Landed>,
    /// The interlayer hole pixels, increasing.
    holes: Vec<u32>,
    /// Per reference view, its transfer into the view.
    maps: Vec<TransferMap>,
    /// The `(reference, layer)` of each non-empty list, in order.
    jobs: Vec<(usize, usize)>,
    /// Per tile of the view, whether it holds a hole pixel (see [`HoleTiles`]).
    tiles: Vec<bool>,
}

/// Side of the square view tiles of [`HoleTiles`], as a shift.
const HOLE_TILE_SHIFT: u32 = 3;

/// Which `1 << HOLE_TILE_SHIFT` square tiles of the view hold a hole pixel: a sample whose
/// footprint can reach none of them is not spread (it would write nothing).
struct HoleTiles<'a> {
    tiles: &'a [bool],
    columns: i64,
    rows: i64,
}

impl<'a> HoleTiles<'a> {
    fn new(tiles: &'a mut Vec<bool>, holes: &[u32], width: u32, height: u32) -> Self {
        let columns = (width as usize).div_ceil(1 << HOLE_TILE_SHIFT);
        let rows = (height as usize).div_ceil(1 << HOLE_TILE_SHIFT);
        tiles.clear();
        tiles.resize(columns * rows, false);
        let w = width.max(1);
        for &t in holes {
            let (x, y) = ((t % w) as usize, (t / w) as usize);
            tiles[(y >> HOLE_TILE_SHIFT) * columns + (x >> HOLE_TILE_SHIFT)] = true;
        }
        HoleTiles {
            tiles,
            columns: columns as i64,
            rows: rows as i64,
        }
    }

    /// Whether a sample landing at `p` may cover a hole pixel: its footprint (half extents
    /// below `MAX_FOOTPRINT / 2 + 0.05`, rounded outward) stays within [`FOOTPRINT_REACH`]
    /// pixels of `p`'s pixel.
    #[inline]
    fn reachable(&self, p: DVec2) -> bool {
        let r = FOOTPRINT_REACH;
        // Far outside (or NaN): the clamps below would wrongly pull it to the border tiles.
        if !(p.x > -r - 1.0
            && p.y > -r - 1.0
            && p.x < ((self.columns << HOLE_TILE_SHIFT) as f64) + r
            && p.y < ((self.rows << HOLE_TILE_SHIFT) as f64) + r)
        {
            return false;
        }
        // Truncation instead of `floor` (a library call on baseline x86-64): the pixel is the
        // truncated value or the one before, so one more pixel each side covers both.
        let (x, y) = (p.x as i64, p.y as i64);
        let reach = r as i64 + 1;
        let tile = |v: i64, n: i64| (v.max(0) >> HOLE_TILE_SHIFT).min(n - 1);
        let (tx0, tx1) = (tile(x - reach, self.columns), tile(x + reach, self.columns));
        let (ty0, ty1) = (tile(y - reach, self.rows), tile(y + reach, self.rows));
        (ty0..=ty1).any(|ty| (tx0..=tx1).any(|tx| self.tiles[(ty * self.columns + tx) as usize]))
    }
}

/// How far (pixels, per axis) from the pixel a sample lands in its footprint may reach: the
/// half extent is below `MAX_FOOTPRINT / 2 + 0.05`, and rounding the edges adds at most a half.
const FOOTPRINT_REACH: f64 = MAX_FOOTPRINT / 2.0 + 0.05 + 1.5;

/// An unexposed sample transferred into the view: the candidate, its colour and the footprint
/// `[x0, x1, y0, y1]` it covers (`cand.layer == NO_LAYER`: it lands nowhere).
#[derive(Clone, Copy, Debug)]
struct Landed {
    cand: Candidate,
    color: [u8; 4],
    rect: [i64; 4],
}

impl Landed {
    const NOWHERE: Landed = Landed {
        cand: Candidate::NONE,
        color: [0; 4],
        rect: [0; 4],
    };
}

/// Unexposed samples below which [`fill_forward`] transfers in one task; above, in about
/// this many per task.
const FORWARD_CHUNK: usize = 1024;

/// Forward mapping. `hole[i]` marks the interlayer hole pixels of `frame`; those that a layer's
/// unexposed sample covers get that sample's colour, depth and layer (nearest wins). A hole
/// pixel already covered keeps its sample unless a nearer one arrives (see [`CEILING_MARGIN`](super::CEILING_MARGIN)).
///
/// `drawings[layer]` are the layer's drawings into the composite's reference views (empty for
/// an absent layer), as [`Environment::drawings`](crate::composite::Environment::drawings) gives them.
///
/// Cost: one transfer per unexposed sample; its two neighbours too (one when the right one is
/// the next sample of the list) only where the sample lands within reach of an 8x8 tile of the
/// view holding a hole pixel, which few do; the lists of all layers and references are
/// transferred together, cut into one range per task of the pool. The footprints are then
/// written in list order, in one pass. The result is the same bits as
/// [`fill_forward_reference`], one plain pass over the lists (`tests/pipeline/environment.rs`).
pub fn fill_forward(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    scratch: &mut InterlayerScratch,
) -> Result<InterlayerStats> {
    let all: Vec<usize> = (0..composite.views.len()).collect();
    fill_forward_from(frame, hole, camera, composite, drawings, &all, scratch)
}

/// [`fill_forward`] from the composite's reference views `references` only (indices into
/// `composite.views`; others are skipped): the ones the view was transferred from
/// ([`ViewRenderer::selected`](crate::view::ViewRenderer::selected)), so that the fill's cost
/// follows the references used, not all the composite has.
pub fn fill_forward_from(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    references: &[usize],
    scratch: &mut InterlayerScratch,
) -> Result<InterlayerStats> {
    check_mask(frame, hole)?;
    let InterlayerScratch {
        best,
        landed,
        holes,
        maps,
        jobs,
        tiles,
    } = scratch;
    hole_list(hole, holes);
    let tiles = HoleTiles::new(tiles, holes, frame.width(), frame.height());
    let mut stats = InterlayerStats {
        hole_pixels: holes.len(),
        ..Default::default()
    };
    if holes.is_empty() {
        return Ok(stats);
    }
    // Only hole entries are read; the others keep whatever an earlier call left.
    best.resize(frame.len(), Candidate::NONE);
    for &t in holes.iter() {
        best[t as usize] = Candidate {
            depth: ceiling(frame, t as usize),
            ..Candidate::NONE
        };
    }
    maps.clear();
    jobs.clear();
    let mut total = 0usize;
    for (k, reference) in composite.views.iter().enumerate() {
        // Every reference's map, so that `maps[k]` is reference `k`'s (a 3x4 product each).
        maps.push(TransferMap::new(&reference.camera, camera)?);
        if !references.contains(&k) {
            continue;
        }
        for (layer, lists) in composite.unexposed.iter().enumerate() {
            let (Some(list), Some(_)) = (lists.get(k), drawings.get(layer).and_then(|d| d.get(k)))
            else {
                continue;
            };
            if !list.is_empty() {
                jobs.push((k, layer));
                total += list.len();
            }
        }
    }
    stats.work = total;
    // 1. Every sample's footprint into `landed`, in the order of the lists (reference, then
    // layer, then list order): the concatenated lists cut into one range per task (few tasks,
    // each wakes a thread), a range spanning lists where they are short.
    landed.clear();
    landed.resize(total, Landed::NOWHERE);
    {
        let (maps, tiles, jobs) = (&maps[..], &tiles, &jobs[..]);
        let chunk = total
            .div_ceil(task_count(total.div_ceil(FORWARD_CHUNK)))
            .max(1);
        let range = |first: usize, out: &mut [Landed]| {
            // `at`: where job `(k, layer)`'s list starts in the concatenation.
            let mut at = 0;
            let end = first + out.len();
            for &(k, layer) in jobs {
                let (Some(list), Some(drawing), Some(map), Some(view)) = (
                    composite.unexposed[layer].get(k),
                    drawings[layer].get(k),
                    maps.get(k),
                    composite.views.get(k),
                ) else {
                    continue;
                };
                let (a, b) = (first.max(at), end.min(at + list.len()));
                if a < b {
                    let rw = view.frame.width();
                    land(
                        map,
                        drawing,
                        k,
                        rw,
                        &list[a - at..b - at],
                        tiles,
                        &mut out[a - first..b - first],
                    );
                }
                at += list.len();
                if at >= end {
                    break;
                }
            }
        };
        if total <= chunk {
            range(0, landed);
        } else {
            task_pool().scope(|scope| {
                for (i, out) in landed.chunks_mut(chunk).enumerate() {
                    let range = &range;
                    scope.spawn(async move { range(i * chunk, out) });
                }
            });
        }
    }
    // 2. The footprints written where they beat what a hole pixel has, in list order. Few
    // samples reach a hole (the others were left out above): one pass, no task to wake.
    let fw = frame.width() as i64;
    let rows = frame.height() as i64;
    write_band(
        landed,
        fw,
        (0, rows),
        hole,
        (&mut frame.color, &mut frame.depth, &mut frame.layer, best),
    );
    stats.filled = holes
        .iter()
        .filter(|&&t| best[t as usize].layer != NO_LAYER)
        .count();
    Ok(stats)
}

/// The indices of the `true` entries of `hole`, increasing. Words of 32 entries with none
/// cost one comparison (most of a frame is not an interlayer hole).
fn hole_list(hole: &[bool], out: &mut Vec<u32>) {
    out.clear();
    let mut base = 0u32;
    let mut words = hole.chunks_exact(32);
    for w in &mut words {
        if w.iter().fold(false, |a, &h| a | h) {
            out.extend(
                w.iter()
                    .enumerate()
                    .filter(|&(_, &h)| h)
                    .map(|(i, _)| base + i as u32),
            );
        }
        base += 32;
    }
    let tail = words.remainder();
    out.extend(
        tail.iter()
            .enumerate()
            .filter(|&(_, &h)| h)
            .map(|(i, _)| base + i as u32),
    );
}

/// The footprints of the unexposed samples `part` of one layer's `drawing` in reference `k`
/// (`rw` pixels wide), transferred by `map`, into `out`. A sample's right neighbour is the next
/// sample of the list when that is the next pixel of its row: its transfer is computed once.
/// A sample that can reach no tile of `tiles` with a hole is left out (it would write nothing),
/// before its neighbours are transferred.
fn land(
    map: &TransferMap,
    drawing: &LayerDrawing,
    k: usize,
    rw: u32,
    part: &[u32],
    tiles: &HoleTiles<'_>,
    out: &mut [Landed],
) {
    // The transfer of pixel `carried.0`, when it was the right neighbour of the last sample.
    let mut carried: Option<(u32, Option<(DVec2, f64)>)> = None;
    for (&idx, o) in part.iter().zip(out.iter_mut()) {
        let y = idx / rw;
        let x = idx - y * rw;
        let own = match carried {
            Some((i, t)) if i == idx => t,
            _ => transfer_pixel(map, drawing, x, y),
        };
        let Some(own) = own.filter(|o| tiles.reachable(o.0)) else {
            carried = None;
            continue;
        };
        let right = transfer_pixel(map, drawing, x + 1, y);
        carried = (x + 1 < rw).then_some((idx + 1, right));
        let below = transfer_pixel(map, drawing, x, y + 1);
        let (Some((z, rect)), Some(s)) = (spread(own, [right, below]), drawing.local_index(x, y))
        else {
            continue;
        };
        *o = Landed {
            cand: Candidate {
                depth: z,
                reference: k as u16,
                layer: drawing.frame.layer[s],
                pixel: idx,
            },
            color: drawing.frame.color[s],
            rect,
        };
    }
}

/// One band's rows of the frame's colour, depth and layer, and of the winners so far.
type BandRows<'a> = (
    &'a mut [[u8; 4]],
    &'a mut [f32],
    &'a mut [LayerId],
    &'a mut [Candidate],
);

/// Writes the landed samples' footprints into the rows `y0..y1` of the view (`fw` pixels
/// wide); `hole` and the buffers hold those rows only.
fn write_band(
    landed: &[Landed],
    fw: i64,
    (y0, y1): (i64, i64),
    hole: &[bool],
    (color, depth, layer, best): BandRows<'_>,
) {
    for l in landed {
        let cand = l.cand;
        if cand.layer == NO_LAYER {
            continue;
        }
        let [x0, x1, ry0, ry1] = l.rect;
        for ty in ry0.max(y0)..ry1.min(y1) {
            let row = ((ty - y0) * fw) as usize;
            for tx in x0.max(0)..x1.min(fw) {
                let t = row + tx as usize;
                if hole[t] && cand.beats(&best[t]) {
                    best[t] = cand;
                    color[t] = l.color;
                    depth[t] = cand.depth;
                    layer[t] = cand.layer;
                }
            }
        }
    }
}

/// [`fill_forward`] as one plain pass: each list in turn, each sample transferred with its two
/// neighbours and written at once. The reference the fast path is tested against.
#[doc(hidden)]
pub fn fill_forward_reference(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
) -> Result<InterlayerStats> {
    check_mask(frame, hole)?;
    let mut stats = InterlayerStats {
        hole_pixels: hole.iter().filter(|&&h| h).count(),
        ..Default::default()
    };
    if stats.hole_pixels == 0 {
        return Ok(stats);
    }
    let mut best: Vec<Candidate> = (0..frame.len())
        .map(|t| Candidate {
            depth: ceiling(frame, t),
            ..Candidate::NONE
        })
        .collect();
    let (fw, fh) = (frame.width() as i64, frame.height() as i64);
    for (k, reference) in composite.views.iter().enumerate() {
        let map = TransferMap::new(&reference.camera, camera)?;
        let rw = reference.frame.width();
        for (layer, lists) in composite.unexposed.iter().enumerate() {
            let (Some(list), Some(drawing)) =
                (lists.get(k), drawings.get(layer).and_then(|d| d.get(k)))
            else {
                continue;
            };
            stats.work += list.len();
            for &idx in list {
                let (x, y) = (idx % rw, idx / rw);
                let (Some((z, [x0, x1, y0, y1])), Some(s)) =
                    (footprint(&map, drawing, x, y), drawing.local_index(x, y))
                else {
                    continue;
                };
                let cand = Candidate {
                    depth: z,
                    reference: k as u16,
                    layer: drawing.frame.layer[s],
                    pixel: idx,
                };
                for ty in y0.max(0)..y1.min(fh) {
                    for tx in x0.max(0)..x1.min(fw) {
                        let t = (ty * fw + tx) as usize;
                        if hole[t] && cand.beats(&best[t]) {
                            best[t] = cand;
                            frame.color[t] = drawing.frame.color[s];
                            frame.depth[t] = z;
                            frame.layer[t] = cand.layer;
                        }
                    }
                }
            }
        }
    }
    stats.filled = (0..frame.len())
        .filter(|&t| hole[t] && best[t].layer != NO_LAYER)
        .count();
    Ok(stats)
}
