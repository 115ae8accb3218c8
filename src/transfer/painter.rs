//! McMillan and Bishop's occlusion-compatible painter order.

use glam::DVec3;

use crate::frame::LayerId;

use super::*;

/// A range of reference rows or columns scanned in one direction.
#[derive(Clone, Copy, Debug)]
pub(super) struct Span {
    pub(super) start: u32,
    pub(super) end: u32,
    pub(super) forward: bool,
}

impl Span {
    pub(super) fn iter(self) -> impl Iterator<Item = u32> {
        let (s, e, f) = (self.start, self.end, self.forward);
        let (a, b) = if f {
            (Some(s..e), None)
        } else {
            (None, Some((s..e).rev()))
        };
        a.into_iter().flatten().chain(b.into_iter().flatten())
    }
}

/// Splits `0..n` at the epipole's coordinate `p` (pixel units) into the part before it (scanned
/// increasing when `toward`) and the part after it (scanned decreasing when `toward`).
pub(super) fn split_axis(n: u32, p: f64, toward: bool) -> [Span; 2] {
    // Pixels whose centre lies before the epipole: i + 0.5 < p.
    let c = if p.is_nan() {
        0
    } else {
        (p - 0.5).ceil().clamp(0.0, n as f64) as u32
    };
    [
        Span {
            start: 0,
            end: c,
            forward: toward,
        },
        Span {
            start: c,
            end: n,
            forward: !toward,
        },
    ]
}

/// The sheets of McMillan and Bishop's order for a `w x h` reference image and epipole `e`, as
/// (rows, columns) span pairs, each scanned row by row (at most four; no allocation).
pub(super) fn painter_sheets(w: u32, h: u32, e: DVec3) -> impl Iterator<Item = (Span, Span)> {
    let all = |fy: bool, fx: bool| {
        (
            Span {
                start: 0,
                end: h,
                forward: fy,
            },
            Span {
                start: 0,
                end: w,
                forward: fx,
            },
        )
    };
    let empty = (
        Span {
            start: 0,
            end: 0,
            forward: true,
        },
        Span {
            start: 0,
            end: 0,
            forward: true,
        },
    );
    let mut sheets = [empty; 4];
    let scale = e.length();
    if !(scale > 0.0) || !e.is_finite() {
        // Coincident centres: no parallax, any order.
        sheets[0] = all(true, true);
    } else if (e.z / scale).abs() < 1e-12 {
        // Epipole at infinity in direction (e_x, e_y): scan along that direction everywhere.
        sheets[0] = all(e.y >= 0.0, e.x >= 0.0);
    } else {
        let toward = e.z > 0.0;
        let (px, py) = (e.x / e.z, e.y / e.z);
        let cols = split_axis(w, px, toward);
        let rows = split_axis(h, py, toward);
        for (k, (r, c)) in rows
            .iter()
            .flat_map(|r| cols.iter().map(move |c| (*r, *c)))
            .enumerate()
        {
            sheets[k] = (r, c);
        }
    }
    sheets
        .into_iter()
        .filter(|(r, c)| r.start < r.end && c.start < c.end)
}

/// McMillan and Bishop's painter: every sample overwrites the slot of its target pixel, in the
/// occlusion-compatible order (with `direct`, its depth and layer too).
pub(super) fn splat_painter(
    job: &SplatJob<'_>,
    epipole: DVec3,
    vis: &mut [Slot],
    colors: &mut [[u8; 4]],
    mut direct: Option<(&mut [f32], &mut [LayerId])>,
    s: &mut SplatScratch,
) {
    let f = job.frame;
    let (w, h) = (f.width(), f.height());
    s.resize(w as usize);
    for (rows, cols) in painter_sheets(w, h, epipole) {
        for y in rows.iter() {
            let base = y as usize * w as usize;
            let (Some(depth), Some(layer)) = (
                f.depth.get(base..base + w as usize),
                f.layer.get(base..base + w as usize),
            ) else {
                continue;
            };
            job.row(y, s);
            for x in cols.iter() {
                let x = x as usize;
                let (Some(&ti), Some(&z), Some(&x0), Some(&y0), Some(&wxy)) = (
                    s.ti.get(x),
                    s.z.get(x),
                    s.x0.get(x),
                    s.y0.get(x),
                    s.wxy.get(x),
                ) else {
                    continue;
                };
                if ti == u32::MAX {
                    continue;
                }
                let (Some(&d), Some(&l)) = (depth.get(x), layer.get(x)) else {
                    continue;
                };
                let t = ti as usize;
                if let Some(p) = &job.prior
                    && !p.admits(t, z)
                {
                    continue;
                }
                if let Some(color) = job.color(base + x, d, l, x0, y0, wxy)
                    && let (Some(v), Some(c)) = (vis.get_mut(t), colors.get_mut(t))
                {
                    *v = pack_key(z, x as u32, y);
                    *c = color.to_le_bytes();
                    if let Some((ds, ls)) = &mut direct
                        && let (Some(dt), Some(lt)) = (ds.get_mut(t), ls.get_mut(t))
                    {
                        *dt = z;
                        *lt = l;
                    }
                }
            }
        }
    }
}
