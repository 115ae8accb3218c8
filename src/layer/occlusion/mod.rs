//! The stereo occlusion rule: a depth for the pixels of a reference view that have colour but no
//! depth, taken from the farther neighbour along the epipolar line.
//!
//! A pixel of one view of a stereo pair that the other view does not see (beside a foreground
//! object, or in the strip beyond the other view's field of view) is occluded there by something
//! nearer, so what it shows belongs to the farther of the two surfaces next to it along the
//! epipolar line: the surface the occluder covers in the other view. The rule gives it that
//! surface's depth, extended along the line. The same rule fills the invalid pixels of a measured
//! map (a stereo matcher's or a ground truth's unknown disparities are mostly such occlusions),
//! so the colour of every pixel reaches the renderer. A pixel with no colour (alpha 0) is never
//! given a depth: the layer does not exist there.
//!
//! Along the line the depth is extended linearly in `1/Z` (exact for a plane: `1/Z` is linear
//! in the image along any line), with the slope of the neighbour's own surface measured over the
//! next few pixels behind it. Where both neighbours lie on one surface (their extensions agree at
//! the pixel within the mesh's depth ratio) the gap is bridged by linear interpolation of `1/Z`
//! between them instead; otherwise the farther extension wins. An extension that comes nearer
//! than the nearer neighbour (it would pass in front of the occluder) or leaves `1/Z > 0` falls
//! back to the neighbour's own depth.
//!
//! Filled pixels are marked [`Confidence::Inferred`] so that users and statistics can tell them
//! from measured ones.

use glam::{DVec2, DVec3};

use crate::camera::Camera;

mod lines;

/// How a reference pixel's depth was obtained, from least to most trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Confidence {
    /// No depth: the pixel is uncovered (no colour, or no neighbour to take a depth from).
    None,
    /// Given by the stereo occlusion rule from a neighbour along the epipolar line.
    Inferred,
    /// Forward-mapped from another view's depth (where both views see the surface).
    Carried,
    /// Read from the view's own depth map.
    Measured,
}

/// How many pixels of a view have each [`Confidence`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConfidenceCounts {
    /// Depth from the view's own map.
    pub measured: usize,
    /// Depth forward-mapped from another view.
    pub carried: usize,
    /// Depth by the occlusion rule.
    pub inferred: usize,
    /// No depth (uncovered).
    pub none: usize,
}

impl ConfidenceCounts {
    /// Counts the values of a confidence map.
    pub fn of(confidence: &[Confidence]) -> Self {
        let mut c = ConfidenceCounts::default();
        for v in confidence {
            match v {
                Confidence::Measured => c.measured += 1,
                Confidence::Carried => c.carried += 1,
                Confidence::Inferred => c.inferred += 1,
                Confidence::None => c.none += 1,
            }
        }
        c
    }
}

/// The epipolar lines of a view: the lines through the epipole (the other camera's centre seen
/// by this view), all parallel when the epipole is at infinity (a rectified pair: the rows).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EpipolarLines {
    /// Every line has this unit direction (the epipole at infinity).
    Parallel(DVec2),
    /// Every line passes through this point of the image plane.
    Through(DVec2),
}

impl EpipolarLines {
    /// The rows of the image (the epipolar lines of a rectified pair).
    pub const ROWS: EpipolarLines = EpipolarLines::Parallel(DVec2::X);

    /// The epipolar lines that `other`'s centre gives in the image of `view`. An epipole much
    /// farther out than the image is treated as at infinity (the lines are parallel to pixel
    /// precision); `None` when the two centres coincide.
    pub fn between(view: &Camera, other: &Camera, width: u32, height: u32) -> Option<Self> {
        let e: DVec3 = view.project_homogeneous(other.center());
        if !e.is_finite() || e.length() == 0.0 {
            return None;
        }
        let size = width.max(height).max(1) as f64;
        // Beyond 1e6 image sizes the lines through the epipole turn by under a micro-radian
        // across the image: parallel in every pixel.
        if e.z.abs() * 1e6 * size <= DVec2::new(e.x, e.y).length() {
            let d = DVec2::new(e.x, e.y).normalize();
            return d.is_finite().then_some(EpipolarLines::Parallel(d));
        }
        Some(EpipolarLines::Through(DVec2::new(e.x / e.z, e.y / e.z)))
    }

    /// The unit direction of the line through image point `p`, `None` at the epipole.
    fn direction(&self, p: DVec2) -> Option<DVec2> {
        match *self {
            EpipolarLines::Parallel(d) => Some(d),
            EpipolarLines::Through(e) => {
                let d = p - e;
                let len = d.length();
                (len > 1e-9).then(|| d / len)
            }
        }
    }
}

/// How many valid pixels behind a neighbour its surface's slope is measured over.
const SLOPE_SPAN: usize = 4;

/// A neighbour found along the line: its distance from the pixel (along the line, in pixels),
/// its inverse depth, and the slope of `1/Z` per pixel of distance (0 if unknown).
#[derive(Clone, Copy, Debug)]
struct Neighbour {
    t: f64,
    inv: f64,
    slope: f64,
}

impl Neighbour {
    /// The neighbour's surface extended back to the pixel (at distance 0).
    fn extended(&self) -> f64 {
        self.inv - self.slope * self.t
    }
}

/// Gives every pixel that has colour (`has_color[i]`) but no valid depth (`depth[i]` not finite
/// and positive) a depth by the stereo occlusion rule (see the module docs), from the first
/// pixel with a valid depth in both directions along `lines`: along rows in one pass a row, along
/// other lines in one pass a line of a family covering the image (see `lines.rs`; the
/// neighbours are those of a march from the pixel, or pixels next to them).
/// `max_depth_ratio` (> 1) says when two depths lie on one surface. Only depths valid on entry
/// are used as neighbours, so the result does not depend on the order pixels are visited.
/// Returns the mask of the pixels it filled.
pub fn fill_occluded(
    depth: &mut [f32],
    width: u32,
    height: u32,
    has_color: &[bool],
    lines: EpipolarLines,
    max_depth_ratio: f64,
) -> Vec<bool> {
    let (w, h) = (width as usize, height as usize);
    let n = w * h;
    let mut filled = vec![false; n];
    if depth.len() != n || has_color.len() != n {
        return filled;
    }
    let valid: Vec<bool> = depth.iter().map(|&z| z.is_finite() && z > 0.0).collect();
    let ln_ratio = max_depth_ratio.max(1.0).ln();
    let out = match lines {
        EpipolarLines::Parallel(d) if d == DVec2::X || d == -DVec2::X => {
            by_rows(depth, &valid, w, h, has_color, d.x > 0.0, ln_ratio)
        }
        _ => lines::by_lines(depth, &valid, w, h, has_color, lines, ln_ratio),
    };
    for (i, z) in out {
        if z.is_finite() && z > 0.0 {
            depth[i] = z;
            filled[i] = true;
        }
    }
    filled
}

/// The rule's depths for general lines: a march from every pixel to its neighbours, one pixel
/// a step. Costs the gap's length per pixel, so `O(n * width)` for a map that is mostly invalid;
/// kept as the plain reference [`by_rows`] and [`lines::by_lines`] are tested against.
#[cfg_attr(not(test), allow(dead_code))]
fn by_marching(
    depth: &[f32],
    valid: &[bool],
    w: usize,
    h: usize,
    has_color: &[bool],
    lines: EpipolarLines,
    ln_ratio: f64,
) -> Vec<(usize, f32)> {
    let n = w * h;
    let mut out = Vec::new();
    for i in 0..n {
        if valid[i] || !has_color[i] {
            continue;
        }
        let p = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let Some(d) = lines.direction(p) else {
            continue;
        };
        let a = march(depth, valid, w, h, p, d, ln_ratio);
        let b = march(depth, valid, w, h, p, -d, ln_ratio);
        if let Some(inv) = occlusion_rule(a, b, ln_ratio) {
            out.push((i, (1.0 / inv) as f32));
        }
    }
    out
}

/// The rule's depths when the lines are the rows (a rectified pair, or a layer with one view):
/// each run of invalid pixels finds its two neighbours once, so the cost is one pass over the
/// map whatever the gaps' lengths. The same values as [`by_marching`] (`+X` when `rightward`,
/// else `-X`, is the direction whose neighbour comes first), tested bit for bit.
fn by_rows(
    depth: &[f32],
    valid: &[bool],
    w: usize,
    h: usize,
    has_color: &[bool],
    rightward: bool,
    ln_ratio: f64,
) -> Vec<(usize, f32)> {
    let mut out = Vec::new();
    for y in 0..h {
        let row = y * w;
        let mut x = 0;
        while x < w {
            if valid[row + x] {
                x += 1;
                continue;
            }
            let start = x;
            while x < w && !valid[row + x] {
                x += 1;
            }
            // The run start..x: its neighbours at start - 1 and x, with their surfaces' slopes.
            let left =
                (start > 0).then(|| row_surface(depth, valid, row, w, start - 1, -1, ln_ratio));
            let right = (x < w).then(|| row_surface(depth, valid, row, w, x, 1, ln_ratio));
            for px in start..x {
                if !has_color[row + px] {
                    continue;
                }
                let l = left.map(|(inv, slope)| Neighbour {
                    t: (px - (start - 1)) as f64,
                    inv,
                    slope,
                });
                let r = right.map(|(inv, slope)| Neighbour {
                    t: (x - px) as f64,
                    inv,
                    slope,
                });
                let (a, b) = if rightward { (r, l) } else { (l, r) };
                if let Some(inv) = occlusion_rule(a, b, ln_ratio) {
                    out.push((row + px, (1.0 / inv) as f32));
                }
            }
        }
    }
    out
}

/// A valid pixel's inverse depth and the slope of its surface's `1/Z` per pixel, measured over
/// up to [`SLOPE_SPAN`] further valid pixels of the same surface in direction `step` along the
/// row, as [`march`] measures it.
fn row_surface(
    depth: &[f32],
    valid: &[bool],
    row: usize,
    w: usize,
    first: usize,
    step: isize,
    ln_ratio: f64,
) -> (f64, f64) {
    let inv = 1.0 / depth[row + first] as f64;
    let (mut slope, mut last_inv) = (0.0, inv);
    let mut x = first as isize;
    for k in 1..=SLOPE_SPAN {
        x += step;
        if x < 0 || x >= w as isize || !valid[row + x as usize] {
            break;
        }
        let inv_i = 1.0 / depth[row + x as usize] as f64;
        if (inv_i / last_inv).ln().abs() > ln_ratio {
            break;
        }
        slope = (inv_i - inv) / k as f64;
        last_inv = inv_i;
    }
    (inv, slope)
}

/// The inverse depth the rule gives a pixel with neighbours `a` and `b` (either may be missing).
fn occlusion_rule(a: Option<Neighbour>, b: Option<Neighbour>, ln_ratio: f64) -> Option<f64> {
    // The extension of one neighbour, falling back to its own depth where it would leave the
    // positive depths or pass in front of `nearer_inv` (the occluder beside the gap).
    let extend = |n: Neighbour, nearer_inv: f64| {
        let e = n.extended();
        if e > 0.0 && e.is_finite() && e <= nearer_inv {
            e
        } else {
            n.inv
        }
    };
    match (a, b) {
        (None, None) => None,
        (Some(n), None) | (None, Some(n)) => Some(extend(n, f64::INFINITY)),
        (Some(a), Some(b)) => {
            let (ea, eb) = (extend(a, f64::INFINITY), extend(b, f64::INFINITY));
            if (ea / eb).ln().abs() <= ln_ratio {
                // One surface across the gap: interpolate 1/Z between the two ends.
                let s = a.t / (a.t + b.t);
                Some(a.inv + (b.inv - a.inv) * s)
            } else {
                // Two surfaces: the pixel shows the farther one (smaller 1/Z), which must stay
                // behind the nearer.
                let (far, near) = if a.inv <= b.inv { (a, b) } else { (b, a) };
                Some(extend(far, near.inv))
            }
        }
    }
}

/// Walks from `p` along unit direction `d` to the first pixel with a valid depth; measures the
/// slope of `1/Z` over up to [`SLOPE_SPAN`] further valid pixels of the same surface.
fn march(
    depth: &[f32],
    valid: &[bool],
    w: usize,
    h: usize,
    p: DVec2,
    d: DVec2,
    ln_ratio: f64,
) -> Option<Neighbour> {
    // Longest walk that can stay inside the image.
    let max_steps = (w + h) * 2;
    let pixel_at = |t: f64| {
        let q = p + d * t;
        (q.x >= 0.0 && q.y >= 0.0 && q.x < w as f64 && q.y < h as f64)
            .then(|| q.y as usize * w + q.x as usize)
    };
    let distance = |i: usize| {
        let c = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        (c - p).dot(d)
    };
    let mut step = 1;
    let first = loop {
        if step > max_steps {
            return None;
        }
        let i = pixel_at(step as f64)?;
        step += 1;
        if valid[i] {
            break i;
        }
    };
    let t = distance(first);
    let inv = 1.0 / depth[first] as f64;
    let mut slope = 0.0;
    let (mut last, mut last_inv) = (first, inv);
    for _ in 0..SLOPE_SPAN {
        let Some(i) = pixel_at(step as f64) else {
            break;
        };
        step += 1;
        if i == last {
            continue;
        }
        if !valid[i] {
            break;
        }
        let inv_i = 1.0 / depth[i] as f64;
        // Neighbouring pixels of one surface, as the mesh joins them.
        if (inv_i / last_inv).ln().abs() > ln_ratio {
            break;
        }
        let ti = distance(i);
        if ti - t > 0.5 {
            slope = (inv_i - inv) / (ti - t);
        }
        (last, last_inv) = (i, inv_i);
    }
    Some(Neighbour { t, inv, slope })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use glam::DMat3;

    #[test]
    fn a_gap_inside_a_slanted_plane_gets_the_plane_back() {
        // 1/Z linear in x and y: a plane. A 9x3 block and a 1-pixel column are invalid.
        let (w, h) = (40u32, 12u32);
        let inv = |x: f64, y: f64| 0.2 + 0.004 * x + 0.002 * y;
        let mut depth: Vec<f32> = (0..w * h)
            .map(|i| (1.0 / inv((i % w) as f64 + 0.5, (i / w) as f64 + 0.5)) as f32)
            .collect();
        let truth = depth.clone();
        for y in 4..7 {
            for x in 10..19 {
                depth[(y * w + x) as usize] = f32::INFINITY;
            }
        }
        depth[(2 * w + 30) as usize] = f32::NAN;
        let color = vec![true; (w * h) as usize];
        let filled = fill_occluded(&mut depth, w, h, &color, EpipolarLines::ROWS, 1.05);
        assert_eq!(filled.iter().filter(|&&f| f).count(), 28);
        for (z, t) in depth.iter().zip(&truth) {
            assert!((z / t - 1.0).abs() < 1e-5, "{z} vs {t}");
        }
    }

    #[test]
    fn the_row_pass_equals_the_march_bit_for_bit() {
        // Random maps: surfaces at several depths and slopes, gaps of every length, pixels
        // without colour, in both row directions.
        let (w, h) = (97usize, 23usize);
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for round in 0..40 {
            let mut depth = vec![0.0f32; w * h];
            let mut z = 2.0f32;
            let mut slope = 0.0f32;
            for (i, d) in depth.iter_mut().enumerate() {
                let r = next();
                if i % w == 0 || r % 23 == 0 {
                    z = 1.0 + (next() % 1000) as f32 / 100.0;
                    slope = ((next() % 200) as f32 - 100.0) / 5000.0;
                }
                z = (z + slope).max(0.5);
                let gap = (round % 4 + 2) as u64;
                *d = match r % (7 * gap) {
                    0 => f32::NAN,
                    1..=3 => f32::INFINITY,
                    4 => -1.0,
                    _ => z,
                };
            }
            // Long gaps too.
            let y = round % h;
            for x in 10..(10 + round * 2).min(w) {
                depth[y * w + x] = f32::INFINITY;
            }
            let has_color: Vec<bool> = (0..w * h).map(|_| next() % 11 != 0).collect();
            let valid: Vec<bool> = depth.iter().map(|&z| z.is_finite() && z > 0.0).collect();
            for (rightward, lines) in [
                (true, EpipolarLines::ROWS),
                (false, EpipolarLines::Parallel(-DVec2::X)),
            ] {
                let fast = by_rows(&depth, &valid, w, h, &has_color, rightward, 1.05f64.ln());
                let plain = by_marching(&depth, &valid, w, h, &has_color, lines, 1.05f64.ln());
                assert_eq!(fast.len(), plain.len(), "round {round}");
                for (f, p) in fast.iter().zip(&plain) {
                    assert_eq!(f.0, p.0, "round {round}");
                    assert_eq!(f.1.to_bits(), p.1.to_bits(), "round {round} pixel {}", f.0);
                }
            }
        }
    }

    #[test]
    fn an_occluded_gap_takes_the_farther_side_extended() {
        // Row: a slanted far plane (x < 20), a gap (20..30), a near card (30..).
        let (w, h) = (50u32, 1u32);
        let far = |x: f64| 0.1 + 0.001 * x;
        let mut depth: Vec<f32> = (0..w)
            .map(|x| {
                let xc = x as f64 + 0.5;
                match x {
                    0..20 => (1.0 / far(xc)) as f32,
                    20..30 => f32::INFINITY,
                    _ => 2.0,
                }
            })
            .collect();
        let mut color = vec![true; w as usize];
        color[25] = false;
        let filled = fill_occluded(&mut depth, w, h, &color, EpipolarLines::ROWS, 1.05);
        for x in 20..30usize {
            if x == 25 {
                // No colour: no depth.
                assert!(!filled[x] && depth[x].is_infinite());
                continue;
            }
            let want = 1.0 / far(x as f64 + 0.5);
            assert!(filled[x], "{x}");
            assert!((depth[x] as f64 / want - 1.0).abs() < 1e-5, "{x}");
        }
    }

    #[test]
    fn an_extension_never_passes_in_front_of_the_occluder() {
        // The far side rises steeply toward the camera: extended across the gap it would come
        // nearer than the card, so it keeps its own depth.
        let (w, h) = (40u32, 1u32);
        let mut depth: Vec<f32> = (0..w)
            .map(|x| match x {
                0..10 => 1.0 / (0.1 + 0.05 * x as f32),
                10..30 => f32::INFINITY,
                _ => 1.5,
            })
            .collect();
        let edge = depth[9];
        let color = vec![true; w as usize];
        fill_occluded(&mut depth, w, h, &color, EpipolarLines::ROWS, 1.05);
        for &z in &depth[10..30] {
            assert!(z >= 1.5, "{z}");
        }
        assert_eq!(depth[29], edge);
    }

    #[test]
    fn epipolar_lines_of_a_rectified_pair_are_rows_and_of_a_forward_move_radial() {
        let k = Intrinsics::new(100.0, DVec2::new(50.0, 40.0));
        let left = Camera::new(k, Pose::IDENTITY);
        let right = Camera::new(
            k,
            Pose::from_center(DMat3::IDENTITY, DVec3::new(0.3, 0.0, 0.0)),
        );
        let Some(EpipolarLines::Parallel(d)) = EpipolarLines::between(&left, &right, 100, 80)
        else {
            panic!("rows expected");
        };
        assert!((d.abs() - DVec2::X).length() < 1e-12);
        let ahead = Camera::new(
            k,
            Pose::from_center(DMat3::IDENTITY, DVec3::new(0.0, 0.0, 1.0)),
        );
        let Some(EpipolarLines::Through(e)) = EpipolarLines::between(&left, &ahead, 100, 80) else {
            panic!("an epipole expected");
        };
        assert!((e - DVec2::new(50.0, 40.0)).length() < 1e-9);
        assert!(EpipolarLines::between(&left, &left, 100, 80).is_none());
    }

    #[test]
    fn the_fill_follows_a_slanted_epipolar_line() {
        // Lines through an epipole left of the image; depth constant along each line but
        // different between lines is filled from that line only.
        let (w, h) = (30u32, 30u32);
        let e = DVec2::new(-100.0, 15.0);
        let angle = |x: f64, y: f64| ((y - e.y) / (x - e.x)).atan();
        let mut depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                (3.0 + 10.0 * angle(x, y)) as f32
            })
            .collect();
        let truth = depth.clone();
        for y in 5..25 {
            for x in 12..16 {
                depth[(y * w + x) as usize] = f32::INFINITY;
            }
        }
        let color = vec![true; (w * h) as usize];
        fill_occluded(&mut depth, w, h, &color, EpipolarLines::Through(e), 1.05);
        for y in 5..25 {
            for x in 12..16 {
                let i = (y * w + x) as usize;
                // The pixels a line passes are up to a pixel off it: within the depth change
                // of one pixel across the lines (10 / distance to the epipole).
                let tol = 10.0 / (x as f64 + 100.0);
                assert!(
                    (depth[i] - truth[i]).abs() as f64 <= tol,
                    "({x},{y}) {} {} {tol}",
                    depth[i],
                    truth[i]
                );
            }
        }
    }
}
