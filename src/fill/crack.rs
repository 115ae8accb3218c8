//! Filling magnification cracks across the crack.
//!
//! Where the transfer magnifies a surface, its samples land a little apart and leave cracks of
//! one or two pixels between them: intralayer holes that [`classify`](crate::holes::classify)
//! marks as cracks ([`HoleMap::is_crack`]: a short run of hole pixels along a row, column or,
//! where cracks cross, a diagonal, with one layer at both ends at continuous depth). The surface
//! continues across such a crack, so the crack fill interpolates each crack pixel linearly
//! between the two pixels that end it ([`crack_ends`]), the nearer weighing more: a few
//! operations where the EWA kernel costs a resampling of the reference. The other intralayer
//! holes (disocclusions inside a layer, wider gaps) are left to the EWA fill.

use crate::frame::{Frame, LayerId};
use crate::holes::{HoleMap, crack_ends};
use crate::parallel::{task_count, task_pool};

/// A crack pixel's estimate: pixel index, colour, depth, layer.
type Estimate = (u32, [u8; 4], f32, LayerId);

/// The crack filler with its reusable buffers.
#[derive(Clone, Debug, Default)]
pub(crate) struct CrackFill {
    /// One list of estimates per band of hole pixels.
    bands: Vec<Vec<Estimate>>,
}

impl CrackFill {
    /// Empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Fills the crack pixels of `holes` in `frame` (which `holes` classified). Decisions are
    /// taken on the frame as the transfer left it (the hole pixels are examined in parallel on
    /// the compute task pool), then written; returns the number of pixels filled.
    pub fn fill(&mut self, frame: &mut Frame, holes: &HoleMap) -> usize {
        if holes.crack_count() == 0
            || holes.width() != frame.width()
            || holes.height() != frame.height()
        {
            return 0;
        }
        let pixels = holes.hole_pixels_by_row();
        let tasks = task_count(pixels.len().div_ceil(4096));
        let per = pixels.len().div_ceil(tasks).max(1);
        let band_count = pixels.chunks(per).len();
        if self.bands.len() < band_count {
            self.bands.resize_with(band_count, Vec::new);
        }
        let f: &Frame = frame;
        let w = f.width() as usize;
        task_pool().scope(|scope| {
            for (chunk, out) in pixels.chunks(per).zip(self.bands.iter_mut()) {
                scope.spawn(async move {
                    out.clear();
                    for &p in chunk {
                        let t = p as usize;
                        if !holes.is_crack(t) {
                            continue;
                        }
                        let Some(([a, b], [ka, kb])) =
                            crack_ends(f, (t % w) as u32, (t / w) as u32)
                        else {
                            continue;
                        };
                        let (Some(&ca), Some(&cb), Some(&za), Some(&zb), Some(&la)) = (
                            f.color.get(a),
                            f.color.get(b),
                            f.depth.get(a),
                            f.depth.get(b),
                            f.layer.get(a),
                        ) else {
                            continue;
                        };
                        let wa = kb as f32 / (ka + kb) as f32;
                        let c = std::array::from_fn(|ch| {
                            (ca[ch] as f32 * wa + cb[ch] as f32 * (1.0 - wa)).round() as u8
                        });
                        out.push((p, c, za * wa + zb * (1.0 - wa), la));
                    }
                });
            }
        });
        let mut filled = 0;
        for band in self.bands.iter().take(band_count) {
            for &(t, c, z, l) in band {
                let t = t as usize;
                if let (Some(dc), Some(dz), Some(dl)) = (
                    frame.color.get_mut(t),
                    frame.depth.get_mut(t),
                    frame.layer.get_mut(t),
                ) {
                    *dc = c;
                    *dz = z;
                    *dl = l;
                    filled += 1;
                }
            }
        }
        filled
    }
}
