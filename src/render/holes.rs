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

use crate::render::frame::{Frame, LayerId, NO_LAYER};
use crate::render::transfer::{task_count, task_pool};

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
    (crate::render::frame::MAX_DIMENSION as u64).pow(2) <= CRACK as u64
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

/// The directions a crack is looked across: the row and the column.
const ACROSS: [(i32, i32); 2] = [(1, 0), (0, 1)];

/// The diagonals, looked across only at a crossing of cracks (all four 4-neighbours holes):
/// across a diagonal every corner of a hole is a short run.
const DIAGONALS: [(i32, i32); 2] = [(1, 1), (1, -1)];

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

crate::render::cpu::dispatch! {
    /// Finds the hole pixels of rows `y0..` of `frame` whose labels, distances and anchors are the
    /// slices given (the band's rows), and examines those next to a covered pixel: their distance
    /// 1, anchor, and whether they are crack pixels.
    fn scan_band / scan_band_wide = scan_band_body(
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
const WORD: usize = 32;

/// The hole bits of row `y` of `layer` (`w x h`) into `out`: bit `k` of word `c + 1` for column
/// `32 c + k`, with a word either side. Columns past the frame's and rows outside it read as
/// holes, which to every test of the scan (is a pixel around covered?) they are.
#[inline(always)]
fn row_bits(layer: &[LayerId], w: usize, h: usize, y: i64, out: &mut Vec<u32>) {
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
fn hole_bits(chunk: &[LayerId], bits: u32) -> u32 {
    chunk
        .iter()
        .enumerate()
        .fold(bits, |m, (k, &l)| m | (((l == NO_LAYER) as u32) << k))
}

/// Columns `32 c - 2 ..= 32 c + 33` of a row of [`row_bits`], bit 0 the first.
#[inline(always)]
fn window(bits: &[u32], c: usize) -> u64 {
    (bits[c] >> 30) as u64 | (bits[c + 1] as u64) << 2 | (bits[c + 2] as u64) << 34
}

/// Pushes `p0 + k` for every set bit `k` of `bits`, in order.
#[inline(always)]
fn push_bits(list: &mut Vec<u32>, p0: u32, mut bits: u32) {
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
fn scan_band_body(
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
fn near_interior(frame: &Frame, p: usize, w: usize, around: &[u32; 5]) -> (u32, u32) {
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
const DENSE: u32 = 8;

/// [`near_interior`] for the pixels `near` of the word from pixel `p0` on (at least two pixels
/// from the frame border, `around` as in [`scan_band`]), the farthest neighbours searched for
/// the whole word at once, one direction at a time; `label` and `anchor` are the word's (the
/// anchors of the word's other pixels are left undefined: the search sets those it reaches).
#[inline(always)]
fn near_dense(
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
fn joins(layer: &[LayerId], depth: &[f32], a: usize, b: usize) -> bool {
    let (za, zb) = (depth[a], depth[b]);
    layer[a] == layer[b] && (za - zb).abs() <= CRACK_DEPTH_TOLERANCE * za.max(zb)
}

/// A crack run along one direction through a hole pixel, between `a[0]` or `a[1]` beyond it on
/// one side and `b[0]` or `b[1]` on the other (`near`, `far`: whether they are covered): the end
/// next to the pixel, and the run's length + 1.
#[inline(always)]
fn run_ends(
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
fn crack_layer(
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
fn near_border(frame: &Frame, g: Grid, p: u32, x: u32, y: u32) -> (u32, u32) {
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
    join_tips(g, map);
}

/// Step 2 of [`classify`]: distance to, and nearest, covered pixel for the hole pixels not next
/// to one: breadth-first from those next to covered ones (in `order`, from `head` on), through
/// the hole; up to `limit` (returning where the search stopped), or for the rest of the pixels
/// that are not exterior.
fn distances(g: Grid, map: &mut HoleMap, mut head: usize, limit: Option<u16>) -> usize {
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
fn level_two(g: Grid, map: &mut HoleMap, exclude: bool) {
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

/// Joins each run with the runs of the row above that touch it (8-connected: their column
/// ranges overlap once widened by one) and have its class; the earlier run stays the root, so
/// that roots come in row-major order.
fn join_rows(runs: &[Run], row_first: &[u32], parent: &mut [u32]) {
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
fn exterior(g: Grid, map: &mut HoleMap) {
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
fn join_tips(g: Grid, map: &mut HoleMap) {
    if map.counts.interlayer == 0 {
        return;
    }
    let HoleMap {
        label,
        distance,
        components,
        pixels,
        runs,
        frontier: tips,
        parent: into,
        offsets: remap,
        counts,
        ..
    } = map;
    tips.clear();
    into.clear();
    for c in components.iter().filter(|c| c.crack) {
        for &p in &pixels[c.pixels.0 as usize..c.pixels.1 as usize] {
            let mut target = None;
            g.each_neighbour(p, |q| {
                let l = label[q];
                if target.is_none()
                    && l < CRACK
                    && components[l as usize].kind == HoleKind::Interlayer
                {
                    target = Some(l);
                }
            });
            if let Some(t) = target {
                tips.push(p);
                into.push(t);
            }
        }
    }
    if tips.is_empty() {
        return;
    }
    for (&p, &t) in tips.iter().zip(into.iter()) {
        let from = label[p as usize] as usize;
        label[p as usize] = t;
        components[from].pixel_count -= 1;
        components[t as usize].pixel_count += 1;
    }
    counts.intralayer -= tips.len();
    counts.interlayer += tips.len();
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
    let mut at = 0u32;
    let mut slot = 0;
    for k in 0..components.len() {
        if components[k].pixel_count == 0 {
            continue;
        }
        let mut c = components[k].clone();
        c.pixels = (at, at);
        c.bounds = [u32::MAX, u32::MAX, 0, 0];
        c.max_distance = 0;
        at += c.pixel_count;
        components[slot] = c;
        slot += 1;
    }
    components.truncate(slot);
    // The pixel lists again, row-major within each component, with bounds and distances.
    let (w, h) = (g.w, g.h);
    // The runs of the labelling cover the hole pixels in row-major order.
    for run in runs.iter() {
        let y = run.y;
        for x in run.x0..run.x1 {
            let p = y * w + x;
            let l = &mut label[p as usize];
            *l = remap[*l as usize];
            let c = &mut components[*l as usize];
            pixels[c.pixels.1 as usize] = p;
            c.pixels.1 += 1;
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
    }
    for c in components.iter_mut() {
        let [x0, y0, x1, y1] = c.bounds;
        c.touches_border = x0 == 0 || y0 == 0 || x1 == w - 1 || y1 == h - 1;
    }
}

/// Union-find root of run `r`, halving the path on the way.
#[inline]
fn find(parent: &mut [u32], mut r: u32) -> u32 {
    while parent[r as usize] != r {
        let up = parent[parent[r as usize] as usize];
        parent[r as usize] = up;
        r = up;
    }
    r
}

/// Up to two distinct layers, and whether there were more.
#[derive(Clone, Copy, Debug)]
struct LayerPair {
    layers: [LayerId; 2],
    more: bool,
}

impl LayerPair {
    const EMPTY: LayerPair = LayerPair {
        layers: [NO_LAYER; 2],
        more: false,
    };

    #[inline(always)]
    fn add(&mut self, l: LayerId) {
        if l == self.layers[0] || l == self.layers[1] {
        } else if self.layers[0] == NO_LAYER {
            self.layers[0] = l;
        } else if self.layers[1] == NO_LAYER {
            self.layers[1] = l;
        } else {
            self.more = true;
        }
    }

    fn merge(&mut self, other: &LayerPair) {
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
fn each_border_layer(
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
fn band_runs(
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
fn label_components(frame: &Frame, g: Grid, map: &mut HoleMap, per: usize, bands: usize) {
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
