//! Rasterizing the triangles of one band of rows: spans, depth test, shading, texturing.

use glam::{Vec2, Vec4};

use crate::frame::{LayerId, NO_LAYER};

use super::*;

/// The rows of the frame one task writes.
pub(super) struct Band<'a> {
    pub(super) index: usize,
    pub(super) y0: usize,
    pub(super) width: usize,
    pub(super) color: &'a mut [[u8; 4]],
    pub(super) depth: &'a mut [f32],
    pub(super) layer: &'a mut [LayerId],
    pub(super) mask: Option<&'a [bool]>,
}

impl Band<'_> {
    pub(super) fn run(
        self,
        chunks: &[SetupChunk],
        calls: &[DrawCall<'_>],
        layer: LayerId,
        lut: &[u8; ENCODE_SIZE],
    ) -> usize {
        let Band {
            index,
            y0,
            width,
            color,
            depth,
            layer: ids,
            mask,
        } = self;
        let rows = color.len() / width.max(1);
        let band_y1 = y0 + rows; // exclusive
        let mut written = 0;
        let in_order = chunks.iter().flat_map(|c| {
            c.bins
                .get(index)
                .into_iter()
                .flatten()
                .filter_map(|&t| c.tris.get(t as usize))
        });
        for tri in in_order {
            let Some(call) = calls.get(tri.call as usize) else {
                continue;
            };
            let threshold = call.alpha.threshold();
            let inv = tri.edges.map(|e| {
                if e.step_x != 0 {
                    1.0 / e.step_x as f64
                } else {
                    0.0
                }
            });
            let ty0 = (tri.y0 as usize).max(y0);
            let ty1 = (tri.y1 as usize + 1).min(band_y1);
            for y in ty0..ty1 {
                let (lo, hi) = span(tri, &inv, y as i64);
                if lo > hi {
                    continue;
                }
                let py = y as f32 + 0.5;
                let mut row = [0f32; ATTRS];
                for k in 0..ATTRS {
                    row[k] = tri.base[k] + tri.gy[k] * py;
                }
                let row_start = (y - y0) * width;
                for x in lo as usize..=hi as usize {
                    let i = row_start + x;
                    if let Some(m) = mask
                        && !m.get(i).copied().unwrap_or(false)
                    {
                        continue;
                    }
                    let px = x as f32 + 0.5;
                    let inv_z = row[0] + tri.gx[0] * px;
                    let z = 1.0 / inv_z;
                    if !(z > 0.0 && z.is_finite()) {
                        continue;
                    }
                    let (Some(d), Some(id)) = (depth.get(i), ids.get(i)) else {
                        continue;
                    };
                    if *id != NO_LAYER && !(z < *d) {
                        continue;
                    }
                    let mut a = [0f32; 6];
                    for k in 0..6 {
                        a[k] = (row[k + 1] + tri.gx[k + 1] * px) * z;
                    }
                    let mut c = Vec4::new(a[2], a[3], a[4], a[5]);
                    if let Some(tex) = call.texture {
                        let uv = Vec2::new(a[0], a[1]);
                        c *= if tex.mipmaps {
                            // u = U / W with U and W affine in the image: du/dx = (dU/dx - u
                            // dW/dx) / W, and the same for v and y.
                            let d = |k: usize, g: &[f32; ATTRS]| (g[k] - a[k - 1] * g[0]) * z;
                            let dx = Vec2::new(d(1, &tri.gx), d(2, &tri.gx));
                            let dy = Vec2::new(d(1, &tri.gy), d(2, &tri.gy));
                            tex.sample_lod(uv, tex.lod(dx, dy))
                        } else {
                            tex.sample(uv)
                        };
                    }
                    if let Some(th) = threshold
                        && !(c.w >= th)
                    {
                        continue;
                    }
                    if let (Some(out), Some(d), Some(id)) =
                        (color.get_mut(i), depth.get_mut(i), ids.get_mut(i))
                    {
                        *out = [encode(lut, c.x), encode(lut, c.y), encode(lut, c.z), 255];
                        *d = z;
                        *id = layer;
                        written += 1;
                    }
                }
            }
        }
        written
    }
}

/// The columns of row `y` whose centres all three edge functions put inside (`lo > hi`: none);
/// `inv` holds `1 / step_x` of each edge. Each edge's bound is estimated in floating point and
/// then corrected with the exact integer edge function, so the span is exact without integer
/// divisions (thin triangles have many rows of one or two pixels: the per-row cost matters).
#[inline]
pub(super) fn span(tri: &SetupTri, inv: &[f64; 3], y: i64) -> (i64, i64) {
    let (mut lo, mut hi) = (tri.x0 as i64, tri.x1 as i64);
    for (e, &inv) in tri.edges.iter().zip(inv) {
        let f = e.e00 + e.step_y * y;
        let inside = |x: i64| f + e.step_x * x >= 0;
        // Need f + step_x * x >= 0.
        if e.step_x > 0 {
            // Truncation is within one of the bound; the loops below make it exact.
            let mut x = (-f as f64 * inv) as i64;
            while !inside(x) {
                x += 1;
            }
            while inside(x - 1) {
                x -= 1;
            }
            lo = lo.max(x);
        } else if e.step_x < 0 {
            let mut x = (-f as f64 * inv) as i64;
            while !inside(x) {
                x -= 1;
            }
            while inside(x + 1) {
                x += 1;
            }
            hi = hi.min(x);
        } else if f < 0 {
            return (lo, lo - 1);
        }
    }
    (lo, hi)
}
