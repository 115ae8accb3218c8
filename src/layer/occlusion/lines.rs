//! The occlusion rule along general epipolar lines (an unrectified pair) in one pass per line.
//!
//! The plain rule ([`super::by_marching`]) marches from every pixel to its two neighbours, so
//! its cost is the gaps' length per pixel, large on a mostly invalid map. Here
//! the image is covered by a family of epipolar lines (through the epipole, or parallel when it
//! is at infinity) spaced under a pixel apart wherever they cross the image, each pixel belongs
//! to the line nearest its centre, and each line that has pixels is walked once through every
//! pixel it crosses: each run of invalid pixels finds its two valid neighbours (and their
//! surfaces' slopes) once for all its pixels, as [`super::by_rows`] does for rows. The cost is
//! the total length of the lines that hold pixels to fill, whatever the gaps; for an epipole
//! far outside the image only the lines that cross it are kept.
//!
//! A pixel's line passes within 0.35 pixels of its centre, turned from the pixel's own
//! epipolar line by under `0.35 / farthest corner distance` radians; a walk visits the digital
//! line (the pixel nearest the line in each column, or row), where the march samples the exact
//! line through the centre once a pixel; so the neighbours it finds are the march's or pixels
//! next to them. The agreement with the march on random maps and epipoles is measured in the
//! module tests.

use glam::DVec2;

use super::{EpipolarLines, Neighbour, SLOPE_SPAN, march, occlusion_rule};

/// Distance between neighbouring lines where they are farthest apart inside the image, in
/// pixels: the line nearest a pixel's centre passes within 0.35 of it, so within half a pixel
/// along the line's minor axis (at most 45 degrees from the normal), and its digital line
/// ([`line_pixels`]) holds the pixel.
const SPACING: f64 = 0.7;

/// The lines of the family: line `j` passes through `origin(j)` with unit direction `dir(j)`.
enum Family {
    /// Parallel lines of direction `d`, offset along the normal by `s0 + j * SPACING`.
    Parallel { d: DVec2, s0: f64, count: usize },
    /// Lines through `e` at angles `j * step` (in `[0, pi)`: a line and its reverse are one).
    Through { e: DVec2, step: f64, count: usize },
    /// Lines through a far epipole `e` at angles `a0 + j * step`, only over the angles under
    /// which the image is seen from `e`: the whole half-turn would need a number of lines that
    /// grows with the epipole's distance (billions for a camera moved almost purely sideways).
    Span {
        e: DVec2,
        a0: f64,
        step: f64,
        count: usize,
    },
}

/// Above this many lines over the half-turn the family keeps only the lines that cross the
/// image ([`Family::Span`]); below it, the half-turn costs little and needs no angle bounds.
const HALF_TURN_LINES: usize = 1 << 20;

/// `a` wrapped into `(-pi, pi]`.
fn wrap_angle(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

impl Family {
    fn new(lines: EpipolarLines, w: usize, h: usize) -> Self {
        let corners = [
            DVec2::ZERO,
            DVec2::new(w as f64, 0.0),
            DVec2::new(0.0, h as f64),
            DVec2::new(w as f64, h as f64),
        ];
        match lines {
            EpipolarLines::Parallel(d) => {
                let n = d.perp();
                let (lo, hi) = corners.iter().fold((f64::MAX, f64::MIN), |(lo, hi), c| {
                    (lo.min(c.dot(n)), hi.max(c.dot(n)))
                });
                let count = ((hi - lo) / SPACING).ceil() as usize + 1;
                Family::Parallel { d, s0: lo, count }
            }
            EpipolarLines::Through(e) => {
                let far = corners
                    .iter()
                    .map(|c| c.distance(e))
                    .fold(0.0, f64::max)
                    .max(1.0);
                // Angles SPACING / far apart (or closer): at most SPACING apart at the farthest
                // corner, closer everywhere else.
                let half_turn = (std::f64::consts::PI * far / SPACING).ceil();
                if half_turn > HALF_TURN_LINES as f64 {
                    // So far an epipole is outside the image (the image is at most a few
                    // thousand pixels across): the image is seen from it under an angle below
                    // a half-turn, measured from the direction to the image's centre.
                    let centre = DVec2::new(w as f64, h as f64) * 0.5 - e;
                    let mid = centre.y.atan2(centre.x);
                    let (lo, hi) = corners.iter().fold((f64::MAX, f64::MIN), |(lo, hi), c| {
                        let v = *c - e;
                        let a = wrap_angle(v.y.atan2(v.x) - mid);
                        (lo.min(a), hi.max(a))
                    });
                    let step = SPACING / far;
                    let count = (((hi - lo) / step).ceil() as usize).saturating_add(1);
                    return Family::Span {
                        e,
                        a0: mid + lo,
                        step,
                        count,
                    };
                }
                let count = half_turn as usize;
                Family::Through {
                    e,
                    step: std::f64::consts::PI / count as f64,
                    count,
                }
            }
        }
    }

    fn count(&self) -> usize {
        match *self {
            Family::Parallel { count, .. }
            | Family::Through { count, .. }
            | Family::Span { count, .. } => count,
        }
    }

    /// The line nearest point `c` (`None` at the epipole).
    fn nearest(&self, c: DVec2) -> Option<usize> {
        match *self {
            Family::Parallel { d, s0, count } => {
                let j = ((c.dot(d.perp()) - s0) / SPACING).round();
                Some((j.max(0.0) as usize).min(count - 1))
            }
            Family::Through { e, step, count } => {
                let v = c - e;
                if v.length() <= 1e-9 {
                    return None;
                }
                let angle = v.y.atan2(v.x).rem_euclid(std::f64::consts::PI);
                Some((angle / step).round() as usize % count)
            }
            Family::Span { e, a0, step, count } => {
                let v = c - e;
                let j = (wrap_angle(v.y.atan2(v.x) - a0) / step).round();
                Some((j.max(0.0) as usize).min(count - 1))
            }
        }
    }

    /// A point of line `j` and its unit direction.
    fn line(&self, j: usize) -> (DVec2, DVec2) {
        match *self {
            Family::Parallel { d, s0, .. } => (d.perp() * (s0 + j as f64 * SPACING), d),
            Family::Through { e, step, .. } => {
                let a = j as f64 * step;
                (e, DVec2::new(a.cos(), a.sin()))
            }
            Family::Span { e, a0, step, .. } => {
                let a = a0 + j as f64 * step;
                (e, DVec2::new(a.cos(), a.sin()))
            }
        }
    }
}

/// The digital line through `o` with unit direction `d` inside the `w x h` image, in order
/// along `d`: one pixel per column (per row where the line is steeper than 45 degrees), the one
/// whose centre is nearest the line, so every centre is within half a pixel of it along that
/// axis (as Bresenham draws it).
fn line_pixels(o: DVec2, d: DVec2, w: usize, h: usize, out: &mut Vec<usize>) {
    out.clear();
    // Walk the major axis (u) one pixel at a time; v is the other axis.
    let steep = d.y.abs() > d.x.abs();
    let (ou, ov, du, dv, nu, nv) = if steep {
        (o.y, o.x, d.y, d.x, h, w)
    } else {
        (o.x, o.y, d.x, d.y, w, h)
    };
    let slope = dv / du;
    let cell = |u: usize| {
        let v = ov + ((u as f64 + 0.5) - ou) * slope;
        (v >= 0.0 && v < nv as f64).then(|| {
            let v = v as usize;
            if steep { u * w + v } else { v * w + u }
        })
    };
    if du > 0.0 {
        out.extend((0..nu).filter_map(cell));
    } else {
        out.extend((0..nu).rev().filter_map(cell));
    }
}

/// The rule's depths for general lines in one pass per line (see the module docs).
pub(super) fn by_lines(
    depth: &[f32],
    valid: &[bool],
    w: usize,
    h: usize,
    has_color: &[bool],
    lines: EpipolarLines,
    ln_ratio: f64,
) -> Vec<(usize, f32)> {
    let n = w * h;
    let family = Family::new(lines, w, h);
    let centre = |i: usize| DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
    // The pixels the rule gives a depth to, sorted by their line (a counting sort).
    let mut line_of = vec![usize::MAX; n];
    let mut starts = vec![0usize; family.count() + 1];
    for i in 0..n {
        if !valid[i]
            && has_color[i]
            && let Some(j) = family.nearest(centre(i))
        {
            line_of[i] = j;
            starts[j + 1] += 1;
        }
    }
    for j in 0..family.count() {
        starts[j + 1] += starts[j];
    }
    let mut members = vec![0usize; starts[family.count()]];
    let mut fill = starts.clone();
    for (i, &j) in line_of.iter().enumerate() {
        if j != usize::MAX {
            members[fill[j]] = i;
            fill[j] += 1;
        }
    }

    let mut out = Vec::with_capacity(members.len());
    let mut seq = Vec::new();
    let (mut prev, mut next) = (Vec::new(), Vec::new());
    // Where each pixel of the walk sits in it, valid while `stamp` holds the line's number.
    let mut position = vec![0u32; n];
    let mut stamp = vec![u32::MAX; n];
    for j in 0..family.count() {
        let mine = &members[starts[j]..starts[j + 1]];
        if mine.is_empty() {
            continue;
        }
        let (o, d) = family.line(j);
        line_pixels(o, d, w, h, &mut seq);
        for (k, &i) in seq.iter().enumerate() {
            position[i] = k as u32;
            stamp[i] = j as u32;
        }
        // The nearest valid pixel of the walk before and after each position.
        prev.clear();
        let mut last = None;
        for &i in &seq {
            prev.push(last);
            if valid[i] {
                last = Some(prev.len() - 1);
            }
        }
        next.clear();
        next.resize(seq.len(), None);
        let mut last = None;
        for k in (0..seq.len()).rev() {
            next[k] = last;
            if valid[seq[k]] {
                last = Some(k);
            }
        }
        for &i in mine {
            let p = centre(i);
            let Some(own) = lines.direction(p) else {
                continue;
            };
            let inv = if stamp[i] == j as u32 {
                let k = position[i] as usize;
                let walk = Walk {
                    seq: &seq,
                    depth,
                    valid,
                    w,
                    ln_ratio,
                };
                let forward = next[k].map(|m| walk.neighbour(m, true, p, d));
                let backward = prev[k].map(|m| walk.neighbour(m, false, p, -d));
                // The march's first neighbour is along the pixel's own direction.
                let (a, b) = if own.dot(d) >= 0.0 {
                    (forward, backward)
                } else {
                    (backward, forward)
                };
                occlusion_rule(a, b, ln_ratio)
            } else {
                // Not on its line's walk (only at a rounding tie): march from it.
                let a = march(depth, valid, w, h, p, own, ln_ratio);
                let b = march(depth, valid, w, h, p, -own, ln_ratio);
                occlusion_rule(a, b, ln_ratio)
            };
            if let Some(inv) = inv {
                out.push((i, (1.0 / inv) as f32));
            }
        }
    }
    out
}

/// The neighbour at walk position `m` seen from `p` looking along `d` (the walk runs along
/// `d` when `step` is 1, against it when -1): its distance, inverse depth and the slope of its
/// surface over up to [`SLOPE_SPAN`] further valid pixels, as [`march`] measures them.
struct Walk<'a> {
    seq: &'a [usize],
    depth: &'a [f32],
    valid: &'a [bool],
    w: usize,
    ln_ratio: f64,
}

impl Walk<'_> {
    /// The neighbour at walk position `m`, seen from `p` looking along `d` (the walk runs
    /// along `d` when `forward`, against it otherwise): its distance, inverse depth and the
    /// slope of its surface over up to [`SLOPE_SPAN`] further valid pixels of the walk, as
    /// [`march`] measures them.
    fn neighbour(&self, m: usize, forward: bool, p: DVec2, d: DVec2) -> Neighbour {
        let w = self.w;
        let distance = |i: usize| {
            let c = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            (c - p).dot(d)
        };
        let first = self.seq[m];
        let t = distance(first);
        let inv = 1.0 / self.depth[first] as f64;
        let (mut slope, mut last_inv) = (0.0, inv);
        for k in 1..=SLOPE_SPAN {
            let Some(&i) = (if forward {
                self.seq.get(m + k)
            } else {
                m.checked_sub(k).and_then(|q| self.seq.get(q))
            }) else {
                break;
            };
            if !self.valid[i] {
                break;
            }
            let inv_i = 1.0 / self.depth[i] as f64;
            // Neighbouring pixels of one surface, as the mesh joins them.
            if (inv_i / last_inv).ln().abs() > self.ln_ratio {
                break;
            }
            let ti = distance(i);
            if ti - t > 0.5 {
                slope = (inv_i - inv) / (ti - t);
            }
            last_inv = inv_i;
        }
        Neighbour { t, inv, slope }
    }
}

#[cfg(test)]
mod tests {
    use super::super::by_marching;
    use super::*;

    fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        }
    }

    /// A random map: runs of surfaces at several depths and slopes, a share `keep` of valid
    /// pixels (the rest NaN, infinite, zero or negative), and the colour mask.
    fn random_map(
        w: usize,
        h: usize,
        keep: f64,
        next: &mut impl FnMut() -> u64,
    ) -> (Vec<f32>, Vec<bool>) {
        let mut depth = vec![0.0f32; w * h];
        let (mut z, mut slope) = (2.0f32, 0.0f32);
        for (i, d) in depth.iter_mut().enumerate() {
            if i % w == 0 || next().is_multiple_of(23) {
                z = 1.0 + (next() % 1000) as f32 / 100.0;
                slope = ((next() % 200) as f32 - 100.0) / 5000.0;
            }
            z = (z + slope).max(0.5);
            let r = (next() % 1_000_000) as f64 / 1e6;
            *d = if r < keep {
                z
            } else {
                [f32::NAN, f32::INFINITY, -1.0, 0.0][(next() % 4) as usize]
            };
        }
        let has_color = (0..w * h).map(|_| !next().is_multiple_of(11)).collect();
        (depth, has_color)
    }

    const EPIPOLES: [EpipolarLines; 6] = [
        EpipolarLines::Through(DVec2::new(40.3, 30.7)),
        EpipolarLines::Through(DVec2::new(-35.0, 12.0)),
        EpipolarLines::Through(DVec2::new(90.0, 70.0)),
        EpipolarLines::Through(DVec2::new(41.5, -4000.0)),
        EpipolarLines::Parallel(DVec2::new(0.8, 0.6)),
        EpipolarLines::Parallel(DVec2::new(-0.28, 0.96)),
    ];

    #[test]
    fn the_walk_is_the_pixel_nearest_the_line_in_each_column_or_row() {
        let (w, h) = (37usize, 23usize);
        for (o, d) in [
            (DVec2::new(-3.0, 2.2), DVec2::new(0.8, 0.6)),
            (DVec2::new(10.5, 30.0), DVec2::new(0.28, -0.96)),
            (DVec2::new(0.0, 7.5), DVec2::new(-1.0, 0.0)),
            (DVec2::new(12.25, 0.0), DVec2::new(0.0, 1.0)),
            (DVec2::new(50.0, -9.0), DVec2::new(-0.6, 0.8)),
        ] {
            let mut seq = Vec::new();
            line_pixels(o, d, w, h, &mut seq);
            assert!(!seq.is_empty());
            let steep = d.y.abs() > d.x.abs();
            let centre = |i: usize| DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            // Every column (row) the line crosses inside the image, each once, in order along d,
            // at the pixel whose centre is nearest the line along the other axis.
            let along: Vec<f64> = seq.iter().map(|&i| (centre(i) - o).dot(d)).collect();
            assert!(along.windows(2).all(|p| p[0] < p[1]), "{o} {d}");
            for &i in &seq {
                let c = centre(i);
                let off = (c - o).perp_dot(d).abs();
                let minor = if steep { d.y.abs() } else { d.x.abs() };
                assert!(off / minor <= 0.5 + 1e-12, "{o} {d}: pixel {i} {off}");
            }
            let major = if steep { h } else { w };
            let inside = (0..major)
                .filter(|&u| {
                    let u = u as f64 + 0.5;
                    let v = if steep {
                        o.x + (u - o.y) * d.x / d.y
                    } else {
                        o.y + (u - o.x) * d.y / d.x
                    };
                    v >= 0.0 && v < if steep { w } else { h } as f64
                })
                .count();
            assert_eq!(seq.len(), inside, "{o} {d}");
        }
    }

    #[test]
    fn a_gap_in_a_slanted_plane_gets_the_plane_back_along_unrectified_lines() {
        // 1/Z linear in the image is a plane: a block of invalid pixels gets it back, within
        // what the neighbours' centres being up to a pixel off the line allow (the plane's
        // change of 1/Z over a pixel).
        let (w, h) = (60usize, 45usize);
        let (gx, gy) = (0.004, 0.002);
        let inv = |c: DVec2| 0.2 + gx * c.x + gy * c.y;
        let truth: Vec<f32> = (0..w * h)
            .map(|i| (1.0 / inv(DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5))) as f32)
            .collect();
        let mut depth = truth.clone();
        for y in 15..30 {
            for x in 20..34 {
                depth[y * w + x] = f32::INFINITY;
            }
        }
        let valid: Vec<bool> = depth.iter().map(|&z| z.is_finite()).collect();
        let color = vec![true; w * h];
        for lines in EPIPOLES {
            let out = by_lines(&depth, &valid, w, h, &color, lines, 1.05f64.ln());
            assert_eq!(out.len(), 15 * 14, "{lines:?}");
            for (i, z) in out {
                let rel = (1.0 / z as f64) / (1.0 / truth[i] as f64) - 1.0;
                let tol = (gx + gy) / 0.2;
                assert!(rel.abs() <= tol, "{lines:?} pixel {i}: {z} vs {}", truth[i]);
            }
        }
    }

    /// What the line pass gives against the march, summed over three random maps of a share
    /// `keep` of valid pixels drawn from `seed`, each under every epipole of `epipoles`.
    #[derive(Clone, Copy, Debug, Default)]
    struct Agreement {
        /// Pixels the march fills.
        pixels: usize,
        /// Of those, the ones the line pass fills too, to the same bits, within 5 %.
        filled: usize,
        same_bits: usize,
        close: usize,
        /// Pixels the line pass fills that the march does not.
        extra: usize,
    }

    impl Agreement {
        fn of(seed: u64, keep: f64, epipoles: &[EpipolarLines]) -> Agreement {
            let (w, h) = (83usize, 61usize);
            let mut next = xorshift(seed);
            let mut a = Agreement::default();
            for _ in 0..3 {
                let (depth, has_color) = random_map(w, h, keep, &mut next);
                let valid: Vec<bool> = depth.iter().map(|&z| z.is_finite() && z > 0.0).collect();
                for &lines in epipoles {
                    let ln = 1.05f64.ln();
                    let fast = by_lines(&depth, &valid, w, h, &has_color, lines, ln);
                    let plain = by_marching(&depth, &valid, w, h, &has_color, lines, ln);
                    let mut reference = vec![None; w * h];
                    for &(i, z) in &plain {
                        reference[i] = Some(z);
                    }
                    a.pixels += plain.len();
                    for (i, f) in fast {
                        let Some(z) = reference[i] else {
                            a.extra += 1;
                            continue;
                        };
                        a.filled += 1;
                        a.same_bits += usize::from(f.to_bits() == z.to_bits());
                        a.close += usize::from((f / z - 1.0).abs() < 0.05);
                    }
                }
            }
            a
        }

        /// The shares filled, same bits, within 5 % and extra, of the march's pixels.
        fn shares(&self) -> [f64; 4] {
            let share = |k: usize| k as f64 / self.pixels.max(1) as f64;
            [
                share(self.filled),
                share(self.same_bits),
                share(self.close),
                share(self.extra),
            ]
        }
    }

    /// Floors of the shares filled, same bits and within 5 %, and a ceiling of the extra share,
    /// one row per share of valid pixels, for [`EPIPOLES`] on 83x61 maps. Set from the spread
    /// over seeds 1 to 200 (`every_seed_of_the_spread_meets_the_floors`, which prints it):
    /// each floor a little below the lowest seed's share, each ceiling a little above the
    /// highest.
    const FLOORS: [(f64, [f64; 4]); 5] = [
        // Lowest over the 200 seeds: [0.9999, 0.6476, 0.8741], highest extra 0.0001.
        (0.9, [0.999, 0.64, 0.87, 0.0005]),
        // [0.9996, 0.6508, 0.8102], 0.0002.
        (0.5, [0.999, 0.645, 0.805, 0.0005]),
        // [0.9925, 0.7039, 0.7726], 0.0028.
        (0.1, [0.99, 0.70, 0.77, 0.004]),
        // [0.8698, 0.7765, 0.8018], 0.0781.
        (0.01, [0.86, 0.77, 0.795, 0.09]),
        // [0.8008, 0.7963, 0.7965], 0.1153.
        (0.002, [0.79, 0.79, 0.79, 0.13]),
    ];

    /// The epipoles a billion pixels away of the far-epipole test, and its floors (filled,
    /// within 5 %) and ceiling (extra), set like [`FLOORS`].
    const FAR: [EpipolarLines; 3] = [
        EpipolarLines::Through(DVec2::new(41.5, -1e9)),
        EpipolarLines::Through(DVec2::new(3e8, 2e8)),
        EpipolarLines::Through(DVec2::new(-5e8, 30.0)),
    ];
    const FAR_FLOORS: [(f64, [f64; 3]); 2] = [
        // Lowest over the 200 seeds: filled 0.9993, within 5 % 0.8799; highest extra 0.0003.
        (0.5, [0.998, 0.875, 0.001]),
        // 0.9931, 0.8698; 0.0025.
        (0.1, [0.99, 0.865, 0.004]),
    ];

    /// The march's pixel count and the shares of [`Agreement::shares`], for one share of valid
    /// pixels.
    type Row = (usize, [f64; 4]);

    /// The rows of seed `seed`, one for each row of [`FLOORS`], then of [`FAR_FLOORS`].
    fn seed_rows(seed: u64) -> Vec<Row> {
        let near = FLOORS.iter().map(|f| (f.0, &EPIPOLES[..]));
        let far = FAR_FLOORS.iter().map(|f| (f.0, &FAR[..]));
        near.chain(far)
            .map(|(keep, epipoles)| {
                let a = Agreement::of(seed, keep, epipoles);
                (a.pixels, a.shares())
            })
            .collect()
    }

    /// Fails unless the rows of seed `seed` meet every floor and ceiling.
    fn check_seed(seed: u64, rows: &[Row]) {
        for (&(keep, [filled, bits, close, extra]), &(pixels, got)) in FLOORS.iter().zip(rows) {
            // Enough of the march's pixels for the shares to mean something (the fewest over
            // the 200 seeds: printed by the spread test).
            assert!(pixels > 2_000, "seed {seed} keep {keep}: {pixels} pixels");
            assert!(
                got[0] >= filled && got[1] >= bits && got[2] >= close && got[3] <= extra,
                "seed {seed} keep {keep}: {got:?}"
            );
        }
        let far = FAR_FLOORS.iter().zip(&rows[FLOORS.len()..]);
        for (&(keep, [filled, close, extra]), &(pixels, got)) in far {
            assert!(pixels > 0, "seed {seed} far keep {keep}");
            assert!(
                got[0] >= filled && got[2] >= close && got[3] <= extra,
                "seed {seed} far keep {keep}: {got:?}"
            );
        }
    }

    #[test]
    fn a_far_epipole_keeps_only_the_lines_that_cross_the_image() {
        // An epipole a billion pixels away (a camera moved almost purely sideways) would need
        // billions of lines over the half-turn; the family keeps the ones that cross the image
        // (about its diagonal over the spacing). That the pass still agrees with the march
        // there is checked with the other epipoles' agreement (`FAR_FLOORS`).
        let (w, h) = (83usize, 61usize);
        for lines in FAR {
            let family = Family::new(lines, w, h);
            assert!(matches!(family, Family::Span { .. }), "{lines:?}");
            let diagonal = ((w * w + h * h) as f64).sqrt();
            assert!(
                family.count() as f64 <= diagonal / SPACING + 2.0,
                "{lines:?}: {} lines",
                family.count()
            );
        }
    }

    #[test]
    fn the_line_pass_agrees_with_the_march_on_random_maps_and_unrectified_epipoles() {
        // The march is the plain reference. On random maps from dense to nearly empty, with
        // epipoles inside, beside and far from the image and at infinity in slanted directions:
        // the line pass fills hardly a pixel the march leaves; on maps with at least one valid
        // pixel in ten it fills the pixels the march fills and gives most of them the march's
        // depth to the bit. The rest find a neighbour one pixel beside the march's (the digital
        // line against the march's samples), or, on nearly empty maps, none where the march's
        // samples happen to land on a rare valid pixel the digital line passes beside. Each of
        // several seeds must meet the floors (set from 200 seeds' spread).
        for seed in [
            0x2545_f491_4f6c_dd1d,
            0x9e37_79b9_7f4a_7c15,
            3,
            17,
            101,
            7919,
        ] {
            check_seed(seed, &seed_rows(seed));
        }
        let (w, h) = (83usize, 61usize);
        // An empty map: nothing for either.
        let none = vec![f32::NAN; w * h];
        let valid = vec![false; w * h];
        for lines in EPIPOLES {
            assert!(by_lines(&none, &valid, w, h, &vec![true; w * h], lines, 0.05).is_empty());
        }
    }

    #[test]
    #[ignore = "about a minute idle, 3 here: the spread the floors were set from (run with --ignored)"]
    fn every_seed_of_the_spread_meets_the_floors() {
        let seeds: Vec<(u64, Vec<Row>)> = (1..=200).map(|seed| (seed, seed_rows(seed))).collect();
        let keeps = FLOORS
            .iter()
            .map(|f| f.0)
            .chain(FAR_FLOORS.iter().map(|f| f.0));
        for (r, keep) in keeps.enumerate() {
            let (mut lo, mut hi) = ([f64::INFINITY; 4], [0.0f64; 4]);
            for (_, rows) in &seeds {
                for k in 0..4 {
                    lo[k] = lo[k].min(rows[r].1[k]);
                    hi[k] = hi[k].max(rows[r].1[k]);
                }
            }
            let fewest = seeds.iter().map(|(_, rows)| rows[r].0).min().unwrap_or(0);
            let far = if r >= FLOORS.len() { "far " } else { "" };
            eprintln!(
                "{far}keep {keep}: lowest {lo:.4?}, highest {hi:.4?}, fewest pixels {fewest}"
            );
        }
        for (seed, rows) in &seeds {
            check_seed(*seed, rows);
        }
    }
}
