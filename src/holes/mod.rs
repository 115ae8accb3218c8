//! Finding and classifying the holes a forward transfer leaves.
//!
//! The paper: "Intralayer holes are identified by those that are surrounded by pixels from the
//! same layer. Interlayer holes are surrounded by pixels from different layers." Read literally
//! on connected components this fails under magnification: the one- or two-pixel cracks that a
//! magnified layer's spread samples leave run to its silhouette and join the disocclusion there,
//! and one component then links the cracks of every layer. [`classify`] therefore names the
//! hole pixels in two stages:
//!
//! 1. **Cracks.** A hole pixel is a *crack pixel of layer `L`* when along its row or its column
//!    the run of hole pixels through it is at most [`CRACK_WIDTH`] pixels long with a pixel of `L`
//!    at both ends, at depths within [`CRACK_DEPTH_TOLERANCE`] of each other (the shorter run
//!    decides, the row on a tie; [`crack_ends`] gives the two ends). Where cracks cross (all
//!    four 4-neighbours are holes) a run along a diagonal counts too; elsewhere not, since across
//!    a diagonal every corner of a hole is a short run. The 8-connected sets of crack pixels of one layer are [`HoleKind::Intralayer`]
//!    components bordered by `L` alone, wherever they lead.
//! 2. **The rest.** The other hole pixels form 8-connected components, named by the layers
//!    8-adjacent to them, a neighbouring crack pixel counting as its layer:
//!    - [`HoleKind::Intralayer`]: one layer borders it (a disocclusion inside one layer);
//!      filled by EWA from that layer.
//!    - [`HoleKind::Interlayer`]: two or more layers border it (a disocclusion between layers):
//!      filled from the original layers, never by blending across them.
//!
//! 3. **Tips.** A crack pixel 8-adjacent to an interlayer component of stage 2 joins it: the
//!    narrow end of a disocclusion between layers looks like a crack of the layer around it, but
//!    belongs to the disocclusion.
//!
//! A crack inside one layer that runs into a disocclusion between layers thus stays intralayer
//! up to the pixel next to the disocclusion, and the disocclusion is interlayer.
//!
//! Before both stages come the [`HoleKind::Exterior`] pixels, where no reference sample
//! surrounds the hole: the hole pixels farther than [`HoleMap::exterior_margin`] (chessboard
//! distance) from every covered pixel that connect to the frame border through such pixels (the
//! band a view sees beyond the references' field of view), together with the rim of at most
//! that margin between them and the covered pixels; their 8-connected sets are exterior
//! components, as is every component of the second stage that nothing borders. A thin gap
//! between the last samples and the frame edge (a magnified surface whose sample grid ends a
//! pixel or two short of the border) is within the margin and keeps the kind of its border, and
//! a crack that runs into the exterior band is cut off where it comes within the margin of the
//! band's core, so that the crack is still filled. Exterior components keep their border layers
//! too, so a filler that can reach beyond the references (a 3-D model layer) may still try them.
//!
//! [`classify`] also records for every hole pixel its nearest covered pixel (its *anchor*) and
//! the distance to it: the EWA fill starts from the anchor. The anchor of a pixel next to the
//! covered ones is its farthest covered neighbour (at a silhouette or a disocclusion the hole
//! shows what is behind), of the crack's layer for a crack pixel; the others inherit the anchor
//! of the pixel a breadth-first search through the hole reached them from.
//!
//! # Cost
//! The frame is scanned for holes, and every hole pixel next to a covered one examined, in
//! bands of rows on the compute task pool, 32 pixels at a time on bit masks of the rows within
//! two (which pixels are holes; which have no covered pixel around, or none two away), so that
//! a word of covered pixels, or of holes inside a hole, costs a few operations; a pixel next to
//! a covered one reads only the ends of the runs it may be a crack of, and where a word holds
//! many such pixels their farthest neighbours are searched for the whole word at once. Only the
//! words with holes are written (the label of the previous frame's holes is reset, not the
//! whole frame). The breadth-first search visits only
//! pixels farther than one from the covered ones: its first ring (distance 2) comes from the
//! shorter of the list of pixels next to covered ones and the scan's list of pixels with a
//! covered one two away (those sorted into the search's order). The exterior is found on runs
//! (union-find of the runs of pixels beyond the margin, then a dilation by the margin on
//! intervals), and components are labelled on runs of equal class along the rows (union-find
//! between the runs of consecutive rows), not pixel by pixel: the runs, with their largest
//! distance and up to two bordering layers, are found a band at a time on the pool, and so are
//! the labels written at the end; what stays serial is the union-find, the numbering and the
//! pixel lists, a few operations a run.

use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::parallel::{task_count, task_pool};

mod components;
mod cracks;
mod distance;
mod exterior;

use components::*;
use cracks::*;
pub use cracks::{CRACK_DEPTH_TOLERANCE, crack_ends};
use distance::*;
use exterior::*;

/// The type of a hole.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum HoleKind {
    /// Surrounded by pixels of one layer.
    Intralayer,
    /// Bordered by two or more layers.
    Interlayer,
    /// Surrounded by no reference sample (open onto the frame border, or bordered by nothing).
    Exterior,
}

impl HoleKind {
    /// The colour [`HoleMap::to_rgba`] paints this kind with.
    pub fn color(self) -> [u8; 4] {
        match self {
            HoleKind::Intralayer => [255, 210, 0, 255],
            HoleKind::Interlayer => [255, 0, 200, 255],
            HoleKind::Exterior => [0, 120, 255, 255],
        }
    }

    fn index(self) -> usize {
        match self {
            HoleKind::Intralayer => 0,
            HoleKind::Interlayer => 1,
            HoleKind::Exterior => 2,
        }
    }
}

/// One connected set of hole pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct HoleComponent {
    /// Its kind.
    pub kind: HoleKind,
    /// Number of pixels.
    pub pixel_count: u32,
    /// Whether it contains a pixel on the frame border.
    pub touches_border: bool,
    /// Bounding box, inclusive: `[min_x, min_y, max_x, max_y]`.
    pub bounds: [u32; 4],
    /// Largest chessboard distance from a covered pixel among its pixels (`u16::MAX` when no
    /// covered pixel can be reached from it, and for an exterior component reaching farther
    /// than [`HoleMap::exterior_margin`] + 1: the exterior's distances are not searched beyond).
    pub max_distance: u16,
    crack: bool,
    pixels: (u32, u32),
    layers: (u32, u32),
}

/// Pixel and component counts per hole kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HoleCounts {
    /// Intralayer hole pixels.
    pub intralayer: usize,
    /// Interlayer hole pixels.
    pub interlayer: usize,
    /// Exterior hole pixels.
    pub exterior: usize,
    /// Components of each kind: intralayer, interlayer, exterior.
    pub components: [usize; 3],
}

impl HoleCounts {
    /// Hole pixels of all kinds.
    pub fn total(&self) -> usize {
        self.intralayer + self.interlayer + self.exterior
    }

    /// Hole pixels of one kind.
    pub fn pixels(&self, kind: HoleKind) -> usize {
        match kind {
            HoleKind::Intralayer => self.intralayer,
            HoleKind::Interlayer => self.interlayer,
            HoleKind::Exterior => self.exterior,
        }
    }
}

/// The label of a covered pixel.
const COVERED: u32 = u32::MAX;
/// Class labels a hole pixel holds until its component is known: component indices stay below
/// `CRACK` (a frame has at most `MAX_DIMENSION²` = 2^28 pixels).
const OTHER: u32 = u32::MAX - 1;
const EXTERIOR: u32 = u32::MAX - 2;
/// `CRACK + layer`: a crack pixel of that layer.
const CRACK: u32 = 1 << 31;
const _: () = assert!(
    (crate::frame::MAX_DIMENSION as u64).pow(2) <= CRACK as u64
        && CRACK as u64 + NO_LAYER as u64 <= EXTERIOR as u64
);

/// The longest run of hole pixels (along a row or a column) that counts as a crack
/// when the same layer ends it on both sides.
pub const CRACK_WIDTH: u32 = 2;

/// The default [`HoleMap::exterior_margin`].
pub const DEFAULT_EXTERIOR_MARGIN: u16 = 4;

#[inline(always)]
fn is_crack(label: u32) -> bool {
    (CRACK..CRACK + NO_LAYER as u32).contains(&label)
}

/// One run of hole pixels of one class along a row: columns `x0..x1` of row `y`.
#[derive(Clone, Copy, Debug)]
struct Run {
    x0: u32,
    x1: u32,
    y: u32,
    class: u32,
    /// The largest distance among its pixels (`u16::MAX` where one has none).
    max_d: u16,
    /// The layers bordering it (for a run of crack pixels, not searched).
    border: LayerPair,
}

impl Run {
    fn new(x: u32, y: u32, class: u32) -> Self {
        Run {
            x0: x,
            x1: x + 1,
            y,
            class,
            max_d: 0,
            border: LayerPair::EMPTY,
        }
    }
}

/// What one band of rows found, row-major: its hole pixels, those next to a covered pixel, those
/// with no covered neighbour, and of these the ones with a covered pixel two away (chessboard).
#[derive(Clone, Debug, Default)]
struct Band {
    holes: Vec<u32>,
    near: Vec<u32>,
    far: Vec<u32>,
    rim: Vec<u32>,
    runs: Vec<Run>,
    /// Crack pixels that join an interlayer component, found by this band's piece of
    /// [`join_tips`].
    tips: Vec<u64>,
    /// The hole bits of rows `y - 2..=y + 2` around the row being scanned (see [`row_bits`]).
    bits: [Vec<u32>; 5],
}

/// The holes of one frame: a component label per pixel, the components with their kinds and
/// border layers, and per hole pixel its nearest covered pixel. Reuses its buffers from frame to
/// frame.
#[derive(Clone, Debug)]
pub struct HoleMap {
    width: u32,
    height: u32,
    label: Vec<u32>,
    distance: Vec<u16>,
    anchor: Vec<u32>,
    components: Vec<HoleComponent>,
    pixels: Vec<u32>,
    layers: Vec<LayerId>,
    frontier: Vec<u32>,
    far: Vec<u32>,
    rim: Vec<u32>,
    keys: Vec<u64>,
    spans: Vec<(u32, u32)>,
    span_rows: Vec<(u32, u32, u32)>,
    merged: Vec<(u32, u32)>,
    scan: Vec<u32>,
    stamp: Vec<u32>,
    bands: Vec<Band>,
    runs: Vec<Run>,
    row_first: Vec<u32>,
    parent: Vec<u32>,
    order: Vec<u32>,
    firsts: Vec<u32>,
    sets: Vec<LayerPair>,
    offsets: Vec<u32>,
    /// [`join_tips`]' interlayer pixels, new pixel lists (swapped with `pixels`) and changed
    /// components.
    inter: Vec<u32>,
    moved: Vec<u32>,
    changed: Vec<bool>,
    exterior_margin: u16,
    counts: HoleCounts,
}

impl Default for HoleMap {
    fn default() -> Self {
        HoleMap::new()
    }
}

impl HoleMap {
    /// An empty map; [`classify`] sizes it.
    pub fn new() -> Self {
        HoleMap {
            width: 0,
            height: 0,
            label: Vec::new(),
            distance: Vec::new(),
            anchor: Vec::new(),
            components: Vec::new(),
            pixels: Vec::new(),
            layers: Vec::new(),
            frontier: Vec::new(),
            far: Vec::new(),
            rim: Vec::new(),
            keys: Vec::new(),
            spans: Vec::new(),
            span_rows: Vec::new(),
            merged: Vec::new(),
            scan: Vec::new(),
            stamp: Vec::new(),
            bands: Vec::new(),
            runs: Vec::new(),
            row_first: Vec::new(),
            parent: Vec::new(),
            order: Vec::new(),
            firsts: Vec::new(),
            sets: Vec::new(),
            offsets: Vec::new(),
            inter: Vec::new(),
            moved: Vec::new(),
            changed: Vec::new(),
            exterior_margin: DEFAULT_EXTERIOR_MARGIN,
            counts: HoleCounts::default(),
        }
    }

    /// How far (chessboard distance, pixels) from every covered pixel a frame-border pixel of a
    /// component must be for the component to count as exterior.
    pub fn exterior_margin(&self) -> u16 {
        self.exterior_margin
    }

    /// Sets [`HoleMap::exterior_margin`] for the next [`classify`].
    pub fn set_exterior_margin(&mut self, margin: u16) {
        self.exterior_margin = margin;
    }

    /// Width of the classified frame.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height of the classified frame.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Counts per kind.
    pub fn counts(&self) -> HoleCounts {
        self.counts
    }

    /// All components, in the order of their first pixel in row-major order.
    pub fn components(&self) -> &[HoleComponent] {
        &self.components
    }

    /// Prefetches what [`HoleMap::anchor`] reads of pixel `i` (see [`crate::cpu::prefetch`]).
    #[inline(always)]
    pub(crate) fn prefetch_anchor(&self, i: usize) {
        crate::cpu::prefetch(&self.label, i);
        crate::cpu::prefetch(&self.distance, i);
        crate::cpu::prefetch(&self.anchor, i);
    }

    /// The anchor stored for pixel `i`, without the checks of [`HoleMap::anchor`]
    /// (meaningful only where that gives one): for prefetching.
    #[inline(always)]
    pub(crate) fn stored_anchor(&self, i: usize) -> Option<usize> {
        self.anchor.get(i).map(|&a| a as usize)
    }

    /// The component pixel `i` belongs to, or `None` if it is covered (or out of range).
    #[inline]
    pub fn component_of(&self, i: usize) -> Option<usize> {
        match self.label.get(i) {
            Some(&l) if l < CRACK => Some(l as usize),
            _ => None,
        }
    }

    /// The hole kind of pixel `i`, or `None` if it is covered.
    #[inline]
    pub fn kind(&self, i: usize) -> Option<HoleKind> {
        self.component_of(i)
            .and_then(|c| self.components.get(c))
            .map(|c| c.kind)
    }

    /// The hole kind of pixel `(x, y)`, or `None` if it is covered or outside the frame.
    pub fn kind_at(&self, x: u32, y: u32) -> Option<HoleKind> {
        if x >= self.width || y >= self.height {
            return None;
        }
        self.kind(y as usize * self.width as usize + x as usize)
    }

    /// Whether pixel `i` is a crack pixel (see the module documentation): an intralayer hole
    /// pixel between two pixels of one layer at most [`CRACK_WIDTH`] apart.
    pub fn is_crack(&self, i: usize) -> bool {
        self.component_of(i)
            .and_then(|c| self.components.get(c))
            .is_some_and(|c| c.crack)
    }

    /// How many hole pixels are crack pixels.
    pub fn crack_count(&self) -> usize {
        self.components
            .iter()
            .filter(|c| c.crack)
            .map(|c| c.pixel_count as usize)
            .sum()
    }

    /// Gives the components of crack pixels the kind `kind` (they are
    /// [`HoleKind::Intralayer`] after [`classify`]): a filler that has closed the cracks itself
    /// hides them from the EWA fill this way, and restores them after. [`HoleMap::counts`] is
    /// left as classified.
    pub(crate) fn set_crack_kind(&mut self, kind: HoleKind) {
        for c in self.components.iter_mut().filter(|c| c.crack) {
            c.kind = kind;
        }
    }

    /// The pixel indices of a component, in row-major order.
    pub fn component_pixels(&self, c: &HoleComponent) -> &[u32] {
        self.pixels
            .get(c.pixels.0 as usize..c.pixels.1 as usize)
            .unwrap_or(&[])
    }

    /// The layers bordering a component, sorted (for a set of crack pixels, the crack's layer).
    pub fn border_layers(&self, c: &HoleComponent) -> &[LayerId] {
        self.layers
            .get(c.layers.0 as usize..c.layers.1 as usize)
            .unwrap_or(&[])
    }

    /// Every hole pixel, grouped by component.
    pub fn hole_pixels(&self) -> &[u32] {
        &self.pixels
    }

    /// Every hole pixel, in row-major order (the order with the best memory locality).
    pub fn hole_pixels_by_row(&self) -> &[u32] {
        &self.scan
    }

    /// The hole pixels of one kind.
    pub fn pixels_of_kind(&self, kind: HoleKind) -> impl Iterator<Item = u32> + '_ {
        self.components
            .iter()
            .filter(move |c| c.kind == kind)
            .flat_map(|c| self.component_pixels(c).iter().copied())
    }

    /// For hole pixel `i`, its nearest covered pixel (by breadth-first search through the hole)
    /// and the chessboard distance to it; `None` for covered pixels, for holes no covered pixel
    /// borders, and for exterior pixels farther than [`HoleMap::exterior_margin`] + 1 from every
    /// covered pixel (nothing fills the exterior from a sample).
    #[inline]
    pub fn anchor(&self, i: usize) -> Option<(usize, u16)> {
        self.component_of(i)?;
        match (self.distance.get(i), self.anchor.get(i)) {
            (Some(&d), Some(&a)) if d > 0 => Some((a as usize, d)),
            _ => None,
        }
    }

    /// The map as an RGBA picture (`4 * width * height` bytes): hole pixels in their kind's
    /// [`HoleKind::color`], covered pixels as a dimmed grey of `frame`'s colour.
    pub fn to_rgba(&self, frame: &Frame) -> Vec<u8> {
        let mut out = vec![0u8; self.label.len() * 4];
        self.write_rgba(frame, &mut out);
        out
    }

    /// [`HoleMap::to_rgba`] into an existing buffer; pixels beyond the shorter of `out` and the
    /// map are left alone.
    pub fn write_rgba(&self, frame: &Frame, out: &mut [u8]) {
        for (i, dst) in out.chunks_exact_mut(4).enumerate().take(self.label.len()) {
            let c = match self.kind(i) {
                Some(k) => k.color(),
                None => {
                    let [r, g, b, _] = frame.color.get(i).copied().unwrap_or([0; 4]);
                    let luma = (54 * r as u32 + 183 * g as u32 + 19 * b as u32) >> 8;
                    let v = (40 + luma * 2 / 5) as u8;
                    [v, v, v, 255]
                }
            };
            dst.copy_from_slice(&c);
        }
    }
}

/// A `w x h` pixel grid: pixel index to coordinates without a division.
#[derive(Clone, Copy, Debug)]
struct Grid {
    w: u32,
    h: u32,
    /// `floor(2^42 / w) + 1`: `(p * inv) >> 42 = p / w` exactly for `p < 2^28` and
    /// `w <= 2^14` (the error `p (inv w - 2^42) / (w 2^42)` stays below `1 / w`).
    inv: u64,
}

impl Grid {
    fn new(w: u32, h: u32) -> Self {
        Grid {
            w,
            h,
            inv: (1u64 << 42) / w.max(1) as u64 + 1,
        }
    }

    #[inline(always)]
    fn xy(&self, p: u32) -> (u32, u32) {
        let y = ((p as u64 * self.inv) >> 42) as u32;
        (p - y * self.w, y)
    }

    /// Calls `f` with each 8-neighbour of pixel `p` (4-neighbours first).
    #[inline(always)]
    fn each_neighbour(&self, p: u32, mut f: impl FnMut(usize)) {
        let (x, y) = self.xy(p);
        if x > 0 && y > 0 && x + 1 < self.w && y + 1 < self.h {
            let (p, w) = (p as usize, self.w as usize);
            for q in [
                p - 1,
                p + 1,
                p - w,
                p + w,
                p - w - 1,
                p - w + 1,
                p + w - 1,
                p + w + 1,
            ] {
                f(q);
            }
        } else {
            let (nb, k) = self.neighbours(p, x, y);
            for &q in &nb[..k] {
                f(q as usize);
            }
        }
    }

    /// The 8-neighbours of pixel `p` at `(x, y)` (4-neighbours first), and how many there are.
    /// Interior pixels take the fixed offsets.
    #[inline(always)]
    fn neighbours(&self, p: u32, x: u32, y: u32) -> ([u32; 8], usize) {
        let w = self.w;
        if x > 0 && y > 0 && x + 1 < w && y + 1 < self.h {
            return (
                [
                    p - 1,
                    p + 1,
                    p - w,
                    p + w,
                    p - w - 1,
                    p - w + 1,
                    p + w - 1,
                    p + w + 1,
                ],
                8,
            );
        }
        const STEPS: [(i32, i32); 8] = [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (1, -1),
            (-1, 1),
            (1, 1),
        ];
        let mut out = [0; 8];
        let mut k = 0;
        for (dx, dy) in STEPS {
            let (qx, qy) = (x as i32 + dx, y as i32 + dy);
            if qx >= 0 && qy >= 0 && (qx as u32) < w && (qy as u32) < self.h {
                out[k] = qy as u32 * w + qx as u32;
                k += 1;
            }
        }
        (out, k)
    }
}

/// Frames below this many pixels are scanned in one piece: the pool's start-up would cost more
/// than it saves.
const PARALLEL_PIXELS: usize = 1 << 18;

/// Finds and classifies the holes of `frame` into `map` (see the module documentation).
pub fn classify(frame: &Frame, map: &mut HoleMap) {
    let w = frame.width() as usize;
    let h = frame.height() as usize;
    let n = w * h;
    // Only the previous frame's hole pixels need their label reset.
    if map.label.len() == n {
        for &p in &map.scan {
            map.label[p as usize] = COVERED;
        }
    } else {
        map.label.clear();
        map.label.resize(n, COVERED);
        map.distance.resize(n, 0);
        map.anchor.resize(n, 0);
    }
    map.width = frame.width();
    map.height = frame.height();
    map.components.clear();
    map.pixels.clear();
    map.layers.clear();
    map.frontier.clear();
    map.far.clear();
    map.rim.clear();
    map.scan.clear();
    map.counts = HoleCounts::default();
    if map.stamp.len() != NO_LAYER as usize {
        map.stamp.clear();
        map.stamp.resize(NO_LAYER as usize, u32::MAX);
    }
    if frame.layer.len() < n || frame.depth.len() < n || n == 0 {
        return;
    }
    let g = Grid::new(frame.width(), frame.height());

    // 1. Hole pixels, and those next to a covered pixel: distance 1, their anchor, cracks.
    let tasks = if n < PARALLEL_PIXELS {
        1
    } else {
        task_count(h)
    };
    let per = h.div_ceil(tasks).max(1);
    let bands = n.div_ceil(per * w);
    if map.bands.len() < bands {
        map.bands.resize_with(bands, Band::default);
    }
    {
        let rows = map
            .label
            .chunks_mut(per * w)
            .zip(map.distance.chunks_mut(per * w))
            .zip(map.anchor.chunks_mut(per * w))
            .zip(map.bands.iter_mut())
            .enumerate();
        if bands == 1 {
            for (b, (((l, d), a), band)) in rows {
                scan_band(frame, g, (b * per) as u32, l, d, a, band);
            }
        } else {
            task_pool().scope(|scope| {
                for (b, (((l, d), a), band)) in rows {
                    scope.spawn(async move {
                        scan_band(frame, g, (b * per) as u32, l, d, a, band);
                    });
                }
            });
        }
    }
    for band in &map.bands[..bands] {
        map.scan.extend_from_slice(&band.holes);
        map.frontier.extend_from_slice(&band.near);
        map.far.extend_from_slice(&band.far);
        map.rim.extend_from_slice(&band.rim);
    }

    // Distances up to just past the margin decide the exterior; beyond it only the pixels
    // that are not exterior need them (nothing fills the exterior from a sample).
    // The search starts at distance 2 (see `level_two`); with margin 0 it waits for the
    // exterior, which it must not enter.
    let limit = map.exterior_margin.saturating_add(1);
    let head = if limit >= 2 {
        level_two(g, map, false);
        distances(g, map, 0, Some(limit))
    } else {
        0
    };
    exterior(g, map);
    if limit < 2 {
        level_two(g, map, true);
    }
    distances(g, map, head, None);

    // 4. Components: 8-connected pixels of one class (exterior, the cracks of one layer, the
    // rest), labelled on runs; then the crack pixels next to interlayer components join them.
    label_components(frame, g, map, per, bands);
    join_tips(g, map, bands);
}
