//! Finding and classifying the holes a forward transfer leaves.
//!
//! The paper: "Intralayer holes are identified by those that are surrounded by pixels from the
//! same layer. Interlayer holes are surrounded by pixels from different layers." [`classify`]
//! finds the 8-connected components of uncovered pixels (breadth-first with an explicit queue:
//! linear time, no recursion), collects the layer ids of the covered pixels 8-adjacent to each
//! component, and names the component:
//!
//! - [`HoleKind::Exterior`]: no reference sample surrounds it. These are the hole pixels
//!   farther than [`HoleMap::exterior_margin`] (chessboard distance) from every covered pixel
//!   that connect to the frame border through such pixels (the band a view sees beyond the
//!   references' field of view), together with the rim of at most that margin between them and
//!   the covered pixels; and every component that no covered pixel borders. A thin gap between
//!   the last samples and the frame edge (a magnified surface whose sample grid ends a pixel or
//!   two short of the border) is within the margin and keeps the kind of its border, and a crack
//!   that runs into the exterior band is cut off where it comes within the margin of the band's
//!   core, so that the crack is still filled.
//! - [`HoleKind::Intralayer`]: every covered pixel around it belongs to one layer (magnification
//!   cracks, or a disocclusion inside one layer): filled by EWA from that layer.
//! - [`HoleKind::Interlayer`]: two or more layers border it (a disocclusion between layers):
//!   filled from the original layers, never by blending across them.
//!
//! Exterior components keep their border layers too, so a filler that can reach beyond the
//! references (a 3-D model layer) may still try them.
//!
//! Exterior pixels are found first (from a multi-source breadth-first search of the distance to
//! the nearest covered pixel), then the components are labelled with exterior and other pixels
//! kept apart, so every component has one kind. [`classify`] also records for every hole pixel
//! its nearest covered pixel (its *anchor*) and the distance to it: the EWA fill starts from the
//! anchor. The anchor of a pixel next to the covered ones is its farthest covered neighbour (at
//! a silhouette or a disocclusion the hole shows what is behind); the others inherit the anchor
//! of the pixel the search reached them from.

use crate::render::frame::{Frame, LayerId, NO_LAYER};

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
    /// covered pixel can be reached from it).
    pub max_distance: u16,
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

const COVERED: u32 = u32::MAX;
const UNSEEN: u32 = u32::MAX - 1;
const EXTERIOR_UNSEEN: u32 = u32::MAX - 2;

/// The default [`HoleMap::exterior_margin`].
pub const DEFAULT_EXTERIOR_MARGIN: u16 = 4;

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
    scan: Vec<u32>,
    stamp: Vec<u32>,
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
            scan: Vec::new(),
            stamp: Vec::new(),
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
    pub fn component_of(&self, i: usize) -> Option<usize> {
        match self.label.get(i) {
            Some(&l) if l < EXTERIOR_UNSEEN => Some(l as usize),
            _ => None,
        }
    }

    /// The hole kind of pixel `i`, or `None` if it is covered.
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

    /// The pixel indices of a component (breadth-first order from its first pixel).
    pub fn component_pixels(&self, c: &HoleComponent) -> &[u32] {
        self.pixels
            .get(c.pixels.0 as usize..c.pixels.1 as usize)
            .unwrap_or(&[])
    }

    /// The layers bordering a component, sorted.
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
    /// and the chessboard distance to it; `None` for covered pixels and for holes no covered
    /// pixel borders.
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

/// The 8-neighbours of pixel `p` in a `w x h` frame (4-neighbours first), and how many there
/// are. Interior pixels take the fixed offsets.
#[inline(always)]
fn neighbours(p: usize, w: usize, h: usize) -> ([usize; 8], usize) {
    let (x, y) = (p % w, p / w);
    if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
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
    const STEPS: [(isize, isize); 8] = [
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
        let (qx, qy) = (x as isize + dx, y as isize + dy);
        if qx >= 0 && qy >= 0 && (qx as usize) < w && (qy as usize) < h {
            out[k] = qy as usize * w + qx as usize;
            k += 1;
        }
    }
    (out, k)
}

/// Finds and classifies the holes of `frame` into `map` (see the module documentation).
pub fn classify(frame: &Frame, map: &mut HoleMap) {
    let w = frame.width() as usize;
    let h = frame.height() as usize;
    let n = w * h;
    map.width = frame.width();
    map.height = frame.height();
    map.label.resize(n, COVERED);
    map.distance.resize(n, 0);
    map.anchor.resize(n, 0);
    map.components.clear();
    map.pixels.clear();
    map.layers.clear();
    map.frontier.clear();
    map.scan.clear();
    map.counts = HoleCounts::default();
    if map.stamp.len() != NO_LAYER as usize {
        map.stamp.clear();
        map.stamp.resize(NO_LAYER as usize, u32::MAX);
    }
    if frame.layer.len() < n || frame.depth.len() < n || n == 0 {
        return;
    }
    for (i, (label, &l)) in map.label.iter_mut().zip(&frame.layer[..n]).enumerate() {
        *label = if l == NO_LAYER { UNSEEN } else { COVERED };
        if l == NO_LAYER {
            map.scan.push(i as u32);
        }
    }
    for &p in &map.scan {
        map.distance[p as usize] = 0;
    }

    // 1. Distance to, and nearest, covered pixel: multi-source breadth-first search from the
    // hole pixels next to covered ones. Their anchor is their farthest covered neighbour: at a
    // silhouette a hole shows what is behind.
    for &p in &map.scan {
        let p = p as usize;
        let (nb, k) = neighbours(p, w, h);
        let mut far: Option<(usize, f32)> = None;
        for &q in &nb[..k] {
            if map.label[q] == COVERED {
                let d = frame.depth[q];
                if far.is_none_or(|(_, fd)| d > fd) {
                    far = Some((q, d));
                }
            }
        }
        if let Some((q, _)) = far {
            map.distance[p] = 1;
            map.anchor[p] = q as u32;
            map.frontier.push(p as u32);
        }
    }
    let mut head = 0;
    while let Some(&p) = map.frontier.get(head) {
        head += 1;
        let p = p as usize;
        let d = map.distance[p].saturating_add(1);
        let a = map.anchor[p];
        let (nb, k) = neighbours(p, w, h);
        for &q in &nb[..k] {
            if map.label[q] == UNSEEN && map.distance[q] == 0 {
                map.distance[q] = d;
                map.anchor[q] = a;
                map.frontier.push(q as u32);
            }
        }
    }

    // 2. The exterior: hole pixels farther than the margin from every sample that connect to the
    // frame border through such pixels, grown by the margin so that the rim between them and
    // the samples goes with them.
    let margin = map.exterior_margin;
    let deep = |d: u16| d == 0 || d > margin;
    map.frontier.clear();
    let border = (0..w)
        .flat_map(|x| [x, (h - 1) * w + x])
        .chain((0..h).flat_map(|y| [y * w, y * w + w - 1]));
    for p in border {
        if map.label[p] == UNSEEN && deep(map.distance[p]) {
            map.label[p] = EXTERIOR_UNSEEN;
            map.frontier.push(p as u32);
        }
    }
    let mut head = 0;
    while let Some(&p) = map.frontier.get(head) {
        head += 1;
        let (nb, k) = neighbours(p as usize, w, h);
        for &q in &nb[..k] {
            if map.label[q] == UNSEEN && deep(map.distance[q]) {
                map.label[q] = EXTERIOR_UNSEEN;
                map.frontier.push(q as u32);
            }
        }
    }
    // Grow ring by ring; `frontier[ring_start..]` is the last ring.
    let mut ring_start = 0;
    for _ in 0..margin {
        let ring_end = map.frontier.len();
        if ring_start == ring_end {
            break;
        }
        for r in ring_start..ring_end {
            let (nb, k) = neighbours(map.frontier[r] as usize, w, h);
            for &q in &nb[..k] {
                if map.label[q] == UNSEEN {
                    map.label[q] = EXTERIOR_UNSEEN;
                    map.frontier.push(q as u32);
                }
            }
        }
        ring_start = ring_end;
    }

    // 3. Components: 8-connected, exterior and other pixels kept apart.
    let mut counts = HoleCounts::default();
    for s in 0..map.scan.len() {
        let start = map.scan[s] as usize;
        let class = map.label[start];
        if class != UNSEEN && class != EXTERIOR_UNSEEN {
            continue;
        }
        let c = map.components.len() as u32;
        let first_pixel = map.pixels.len();
        let first_layer = map.layers.len();
        map.label[start] = c;
        map.pixels.push(start as u32);
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0u32, 0u32);
        let mut max_distance = 0u16;
        let mut head = first_pixel;
        while let Some(&p) = map.pixels.get(head) {
            head += 1;
            let p = p as usize;
            let (px, py) = ((p % w) as u32, (p / w) as u32);
            x0 = x0.min(px);
            y0 = y0.min(py);
            x1 = x1.max(px);
            y1 = y1.max(py);
            max_distance = max_distance.max(match map.distance[p] {
                0 => u16::MAX,
                d => d,
            });
            let (nb, k) = neighbours(p, w, h);
            for &q in &nb[..k] {
                let lq = map.label[q];
                if lq == class {
                    map.label[q] = c;
                    map.pixels.push(q as u32);
                } else if lq == COVERED {
                    let l = frame.layer[q];
                    if let Some(s) = map.stamp.get_mut(l as usize)
                        && *s != c
                    {
                        *s = c;
                        map.layers.push(l);
                    }
                }
            }
        }
        let layers = &mut map.layers[first_layer..];
        layers.sort_unstable();
        let kind = match (class == EXTERIOR_UNSEEN, layers.len()) {
            (true, _) | (_, 0) => HoleKind::Exterior,
            (false, 1) => HoleKind::Intralayer,
            _ => HoleKind::Interlayer,
        };
        let pixel_count = (map.pixels.len() - first_pixel) as u32;
        counts.components[kind.index()] += 1;
        match kind {
            HoleKind::Intralayer => counts.intralayer += pixel_count as usize,
            HoleKind::Interlayer => counts.interlayer += pixel_count as usize,
            HoleKind::Exterior => counts.exterior += pixel_count as usize,
        }
        map.components.push(HoleComponent {
            kind,
            pixel_count,
            touches_border: x0 == 0 || y0 == 0 || x1 as usize == w - 1 || y1 as usize == h - 1,
            bounds: [x0, y0, x1, y1],
            max_distance,
            pixels: (first_pixel as u32, map.pixels.len() as u32),
            layers: (first_layer as u32, map.layers.len() as u32),
        });
    }
    // A stamp equal to a later frame's component index must not survive: reset the used ones.
    for &l in &map.layers {
        if let Some(s) = map.stamp.get_mut(l as usize) {
            *s = u32::MAX;
        }
    }
    map.counts = counts;
}
