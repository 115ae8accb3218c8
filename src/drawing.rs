//! The data of the cached composite, read by the interlayer fill and built by
//! [`composite`](crate::composite) (which re-exports it): every layer drawn into the background's
//! reference viewpoints and merged by depth (paper: "we first create cached reference composite images using depth ordering").
//!
//! Each layer keeps its own drawing per reference viewpoint (a [`LayerDrawing`]), so moving one
//! layer redraws only that layer and re-merges; the merge itself only visits each layer's
//! bounding box. Per layer and reference the merge also records the pixels of its drawing that
//! the composite does not expose (hidden behind nearer layers): interlayer filling goes back to
//! them when a novel view disoccludes what they show.

use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::parallel::task_pool;

/// An axis-aligned pixel rectangle, `x0..x1` by `y0..y1` (exclusive ends).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct PixelRect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl PixelRect {
    /// The bounding box of the covered pixels of `frame`, or `None` if nothing is covered.
    pub(crate) fn of_covered(frame: &Frame) -> Option<PixelRect> {
        let w = frame.width() as usize;
        let mut r: Option<PixelRect> = None;
        for (y, row) in frame.layer.chunks_exact(w).enumerate() {
            let Some(first) = row.iter().position(|&l| l != NO_LAYER) else {
                continue;
            };
            let last = row.iter().rposition(|&l| l != NO_LAYER).unwrap_or(first);
            let (y, first, last) = (y as u32, first as u32, last as u32);
            r = Some(match r {
                None => PixelRect {
                    x0: first,
                    y0: y,
                    x1: last + 1,
                    y1: y + 1,
                },
                Some(r) => PixelRect {
                    x0: r.x0.min(first),
                    y0: r.y0,
                    x1: r.x1.max(last + 1),
                    y1: y + 1,
                },
            });
        }
        r
    }

    /// Number of pixels inside.
    pub fn area(&self) -> usize {
        (self.x1 - self.x0) as usize * (self.y1 - self.y0) as usize
    }
}

/// One layer drawn into one reference viewpoint of the background.
///
/// A layer usually covers a small part of the reference view, so its drawing is kept only over
/// the rectangle it was drawn in: `frame` holds the pixels from reference pixel `origin` on
/// (`frame.width() x frame.height()` of them). A drawing made over the whole reference view has
/// origin `(0, 0)` and the reference's size.
#[derive(Clone, Debug)]
pub struct LayerDrawing {
    /// The layer's pixels as the reference camera sees them, over the drawn rectangle (only this
    /// layer's id is covered).
    pub frame: Frame,
    /// Where the bounds are measured from: the reference pixel of `frame`'s pixel `(0, 0)`.
    pub origin: (u32, u32),
    /// Where the drawing covers anything, in reference pixels.
    pub bounds: Option<PixelRect>,
    /// Nearest and farthest depth of the covered pixels.
    pub depth_range: Option<(f32, f32)>,
}

impl LayerDrawing {
    /// Wraps a drawing over the whole reference view, computing its bounds.
    pub fn new(frame: Frame) -> Self {
        LayerDrawing::with_origin(frame, (0, 0))
    }

    /// Wraps a drawing of the rectangle that starts at reference pixel `origin`.
    pub(crate) fn with_origin(frame: Frame, origin: (u32, u32)) -> Self {
        let bounds = PixelRect::of_covered(&frame).map(|r| PixelRect {
            x0: r.x0 + origin.0,
            y0: r.y0 + origin.1,
            x1: r.x1 + origin.0,
            y1: r.y1 + origin.1,
        });
        let depth_range = frame
            .depth
            .iter()
            .zip(&frame.layer)
            .filter(|&(_, &l)| l != NO_LAYER)
            .fold(None, |r: Option<(f32, f32)>, (&d, _)| {
                Some(r.map_or((d, d), |(lo, hi)| (lo.min(d), hi.max(d))))
            });
        LayerDrawing {
            frame,
            origin,
            bounds,
            depth_range,
        }
    }

    /// The index into `frame`'s buffers of reference pixel `(x, y)`, or `None` outside the drawn
    /// rectangle.
    #[inline]
    pub fn local_index(&self, x: u32, y: u32) -> Option<usize> {
        let (lx, ly) = (x.checked_sub(self.origin.0)?, y.checked_sub(self.origin.1)?);
        (lx < self.frame.width() && ly < self.frame.height())
            .then(|| ly as usize * self.frame.width() as usize + lx as usize)
    }

    /// Whether the drawing covers reference pixel `(x, y)`.
    #[inline]
    pub fn covers(&self, x: u32, y: u32) -> bool {
        self.local_index(x, y)
            .is_some_and(|i| self.frame.layer[i] != NO_LAYER)
    }

    /// Whether the drawing spans the whole `w x h` reference view.
    fn is_full(&self, w: u32, h: u32) -> bool {
        self.origin == (0, 0) && self.frame.width() == w && self.frame.height() == h
    }
}

/// The composite pair (or single view, for a one-image background) and what it hides.
#[derive(Clone, Debug, Default)]
pub struct CachedComposite {
    /// The merged reference views, one per background reference viewpoint.
    pub views: Vec<ReferenceView>,
    /// `unexposed[layer][reference]`: indices (into that reference's pixels, row-major and
    /// increasing) of the layer's drawn pixels that the composite does not show. Empty for
    /// layers not drawn.
    pub unexposed: Vec<Vec<Vec<u32>>>,
    /// Number of merges so far.
    pub merges: u64,
}

impl CachedComposite {
    /// Merges the drawings by depth into `self.views`, reusing their buffers.
    ///
    /// `drawings[layer]` is `None` for an absent or failed layer, else one drawing per reference
    /// camera (in the order of `cameras`). Nearer depth wins; on equal depth the lower layer id
    /// wins so the result does not depend on iteration order. A first drawing that spans the
    /// whole view (the background's own reference view) is copied wholesale; every other
    /// drawing is visited only over its bounds.
    pub fn merge(
        &mut self,
        cameras: &[crate::camera::Camera],
        size: (u32, u32),
        drawings: &[Option<&[LayerDrawing]>],
    ) -> crate::error::Result<()> {
        let (w, h) = size;
        self.views.truncate(cameras.len());
        while self.views.len() < cameras.len() {
            let camera = cameras[self.views.len()];
            self.views.push(ReferenceView {
                camera,
                frame: Frame::new(w, h)?,
            });
        }
        for (k, view) in self.views.iter_mut().enumerate() {
            view.camera = cameras[k];
            if view.frame.width() != w || view.frame.height() != h {
                view.frame.resize(w, h)?;
            }
        }
        self.unexposed.resize_with(drawings.len(), Vec::new);
        self.unexposed.truncate(drawings.len());
        // Per reference, the lists of every layer: the references are merged in parallel.
        let mut per_view: Vec<Vec<Vec<u32>>> = (0..cameras.len())
            .map(|k| {
                self.unexposed
                    .iter_mut()
                    .map(|lists| {
                        lists.resize_with(cameras.len(), Vec::new);
                        std::mem::take(&mut lists[k])
                    })
                    .collect()
            })
            .collect();
        task_pool().scope(|scope| {
            for (k, (view, lists)) in self.views.iter_mut().zip(&mut per_view).enumerate() {
                scope.spawn(async move {
                    merge_view(k, &mut view.frame, drawings, lists);
                });
            }
        });
        for (k, lists) in per_view.into_iter().enumerate() {
            for (layer, list) in lists.into_iter().enumerate() {
                self.unexposed[layer][k] = list;
            }
        }
        for lists in &mut self.unexposed {
            lists.truncate(cameras.len());
        }
        self.merges += 1;
        Ok(())
    }

    /// Re-merges only inside `regions[k]` of each reference `k` (`None`: nothing changed
    /// there), for drawings that differ from those of the last merge only inside those
    /// rectangles (the old and the new bounds of every layer that changed). The result equals a
    /// full [`CachedComposite::merge`] of `drawings`; without a previous merge of the same
    /// cameras and size, that is what it does.
    pub(crate) fn merge_within(
        &mut self,
        cameras: &[crate::camera::Camera],
        size: (u32, u32),
        drawings: &[Option<&[LayerDrawing]>],
        regions: &[Option<PixelRect>],
    ) -> crate::error::Result<()> {
        let same = self.merges > 0
            && self.views.len() == cameras.len()
            && regions.len() == cameras.len()
            && self.unexposed.len() <= drawings.len()
            && self
                .views
                .iter()
                .zip(cameras)
                .all(|(v, c)| v.camera == *c && (v.frame.width(), v.frame.height()) == size);
        if !same {
            return self.merge(cameras, size, drawings);
        }
        self.unexposed.resize_with(drawings.len(), Vec::new);
        for lists in &mut self.unexposed {
            lists.resize_with(cameras.len(), Vec::new);
        }
        let (w, h) = size;
        for (k, region) in regions.iter().enumerate() {
            let Some(r) = region.and_then(|r| clip(r, w, h)) else {
                continue;
            };
            let out = &mut self.views[k].frame;
            merge_region(k, out, drawings, r);
            for (layer, d) in drawings.iter().enumerate() {
                let list = &mut self.unexposed[layer][k];
                match d.and_then(|d| d.get(k)) {
                    // A drawing that covers nothing hides nothing.
                    Some(drawing) if drawing.bounds.is_none() => list.clear(),
                    Some(drawing) if drawing.bounds.and_then(|b| intersect(b, r)).is_some() => {
                        relist(list, out, drawing, r)
                    }
                    // Its pixels are all outside the region: its list stands.
                    Some(_) => {}
                    None => list.clear(),
                }
            }
        }
        self.merges += 1;
        Ok(())
    }

    /// Whether layer `layer`'s drawing into reference `k` covers reference pixel `i` and the
    /// composite does not show it there.
    #[inline]
    pub(crate) fn is_unexposed(&self, k: usize, i: usize, layer: LayerId) -> bool {
        self.views
            .get(k)
            .and_then(|v| v.frame.layer.get(i))
            .is_some_and(|&l| l != layer)
    }

    /// The layer ids present in the composite's first view.
    pub fn exposed_layers(&self) -> Vec<LayerId> {
        let mut seen = vec![];
        if let Some(v) = self.views.first() {
            for &l in &v.frame.layer {
                if l != NO_LAYER && !seen.contains(&l) {
                    seen.push(l);
                }
            }
        }
        seen.sort_unstable();
        seen
    }
}

/// `r` clipped to a `w x h` view, `None` if empty.
fn clip(r: PixelRect, w: u32, h: u32) -> Option<PixelRect> {
    intersect(
        r,
        PixelRect {
            x0: 0,
            y0: 0,
            x1: w,
            y1: h,
        },
    )
}

/// Draws the pixels of `drawing` inside `b` (target pixels, clipped to `out`) into `out` where
/// they are nearer, ties going to the lower layer id, so that the merge does not depend on the
/// order of the drawings.
fn depth_merge(out: &mut Frame, drawing: &LayerDrawing, b: PixelRect) {
    let (wu, hu) = (out.width() as usize, out.height() as usize);
    let src = &drawing.frame;
    let sw = src.width() as usize;
    let (ox, oy) = (drawing.origin.0 as usize, drawing.origin.1 as usize);
    let (x0, x1) = (b.x0 as usize, (b.x1 as usize).min(wu));
    for y in b.y0 as usize..(b.y1 as usize).min(hu) {
        let row = y * wu;
        let srow = (y - oy) * sw;
        for x in x0..x1 {
            let (i, s) = (row + x, srow + x - ox);
            let l = src.layer[s];
            if l == NO_LAYER {
                continue;
            }
            let o = out.layer[i];
            let (ds, dd) = (src.depth[s], out.depth[i]);
            if o == NO_LAYER || ds < dd || (ds == dd && l < o) {
                out.layer[i] = l;
                out.depth[i] = ds;
                out.color[i] = src.color[s];
            }
        }
    }
}

/// The intersection of two rectangles, `None` if empty.
fn intersect(a: PixelRect, b: PixelRect) -> Option<PixelRect> {
    let r = PixelRect {
        x0: a.x0.max(b.x0),
        y0: a.y0.max(b.y0),
        x1: a.x1.min(b.x1),
        y1: a.y1.min(b.y1),
    };
    (r.x0 < r.x1 && r.y0 < r.y1).then_some(r)
}

/// Merges reference `k` of every drawing into `out` inside `r` (within the view) only: the
/// rectangle is reset to the first drawing (or cleared), then every other drawing is merged
/// over its part of it, as [`merge_view`] does over the whole view.
fn merge_region(k: usize, out: &mut Frame, drawings: &[Option<&[LayerDrawing]>], r: PixelRect) {
    let (w, h) = (out.width(), out.height());
    let wu = w as usize;
    let mut rest = drawings.iter();
    let first = drawings
        .first()
        .and_then(|d| d.and_then(|d| d.get(k)))
        .filter(|d| d.is_full(w, h));
    for y in r.y0 as usize..r.y1 as usize {
        let row = y * wu + r.x0 as usize..y * wu + r.x1 as usize;
        match first {
            Some(f) => {
                out.color[row.clone()].copy_from_slice(&f.frame.color[row.clone()]);
                out.depth[row.clone()].copy_from_slice(&f.frame.depth[row.clone()]);
                out.layer[row.clone()].copy_from_slice(&f.frame.layer[row]);
            }
            None => {
                out.color[row.clone()].fill([0; 4]);
                out.depth[row.clone()].fill(0.0);
                out.layer[row].fill(NO_LAYER);
            }
        }
    }
    if first.is_some() {
        rest.next();
    }
    for d in rest {
        let Some(drawing) = d.and_then(|d| d.get(k)) else {
            continue;
        };
        let Some(b) = drawing.bounds.and_then(|b| intersect(b, r)) else {
            continue;
        };
        depth_merge(out, drawing, b);
    }
}

/// Replaces the entries of `list` (a layer's unexposed pixels, increasing) inside `r` with those
/// the composite `out` now hides of `drawing` there; the others stay.
fn relist(list: &mut Vec<u32>, out: &Frame, drawing: &LayerDrawing, r: PixelRect) {
    let old = std::mem::take(list);
    let w = out.width() as usize;
    let src = &drawing.frame;
    let sw = src.width() as usize;
    let (ox, oy) = (drawing.origin.0 as usize, drawing.origin.1 as usize);
    let b = drawing.bounds.and_then(|b| intersect(b, r));
    let mut next = 0;
    list.reserve(old.len());
    for y in r.y0 as usize..r.y1 as usize {
        let (start, end) = (y * w + r.x0 as usize, y * w + r.x1 as usize);
        while next < old.len() && (old[next] as usize) < start {
            list.push(old[next]);
            next += 1;
        }
        while next < old.len() && (old[next] as usize) < end {
            next += 1;
        }
        if let Some(b) = b.filter(|b| (b.y0 as usize..b.y1 as usize).contains(&y)) {
            let srow = (y - oy) * sw;
            for x in b.x0 as usize..b.x1 as usize {
                let l = src.layer[srow + x - ox];
                if l != NO_LAYER && out.layer[y * w + x] != l {
                    list.push((y * w + x) as u32);
                }
            }
        }
    }
    list.extend_from_slice(&old[next..]);
}

/// Merges reference `k` of every drawing into `out` (already sized) and lists, per layer, the
/// pixels of its drawing that the result does not show.
fn merge_view(
    k: usize,
    out: &mut Frame,
    drawings: &[Option<&[LayerDrawing]>],
    unexposed: &mut [Vec<u32>],
) {
    let (w, h) = (out.width(), out.height());
    let (wu, hu) = (w as usize, h as usize);
    let mut rest = drawings.iter();
    match drawings.first().and_then(|d| d.and_then(|d| d.get(k))) {
        Some(first) if first.is_full(w, h) => {
            out.color.copy_from_slice(&first.frame.color);
            out.depth.copy_from_slice(&first.frame.depth);
            out.layer.copy_from_slice(&first.frame.layer);
            rest.next();
        }
        _ => out.clear(),
    }
    for d in rest {
        let Some(drawing) = d.and_then(|d| d.get(k)) else {
            continue;
        };
        let Some(b) = drawing.bounds else { continue };
        depth_merge(out, drawing, b);
    }
    // What each layer's drawing has that the composite does not show.
    for (list, d) in unexposed.iter_mut().zip(drawings) {
        list.clear();
        let Some(drawing) = d.and_then(|d| d.get(k)) else {
            continue;
        };
        let Some(b) = drawing.bounds else { continue };
        let src = &drawing.frame;
        let sw = src.width() as usize;
        let (ox, oy) = (drawing.origin.0 as usize, drawing.origin.1 as usize);
        for y in b.y0 as usize..(b.y1 as usize).min(hu) {
            let row = y * wu;
            let srow = (y - oy) * sw;
            for x in b.x0 as usize..(b.x1 as usize).min(wu) {
                let l = src.layer[srow + x - ox];
                if l != NO_LAYER && out.layer[row + x] != l {
                    list.push((row + x) as u32);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Camera, Intrinsics, Pose};
    use glam::DVec2;

    fn drawing(w: u32, h: u32, layer: LayerId, depth: f32, rect: PixelRect) -> LayerDrawing {
        let mut f = Frame::new(w, h).unwrap();
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                let i = f.index(x, y);
                f.layer[i] = layer;
                f.depth[i] = depth;
                f.color[i] = [layer as u8 * 50, 0, 0, 255];
            }
        }
        LayerDrawing::new(f)
    }

    #[test]
    fn nearest_layer_wins_and_hidden_pixels_are_listed() {
        let cam = Camera::new(Intrinsics::new(10.0, DVec2::new(4.0, 4.0)), Pose::IDENTITY);
        let bg = vec![drawing(
            8,
            8,
            0,
            10.0,
            PixelRect {
                x0: 0,
                y0: 0,
                x1: 8,
                y1: 8,
            },
        )];
        let fg = vec![drawing(
            8,
            8,
            1,
            2.0,
            PixelRect {
                x0: 2,
                y0: 2,
                x1: 5,
                y1: 5,
            },
        )];
        // A layer behind the background is hidden entirely.
        let behind = vec![drawing(
            8,
            8,
            2,
            20.0,
            PixelRect {
                x0: 6,
                y0: 6,
                x1: 8,
                y1: 8,
            },
        )];
        let mut c = CachedComposite::default();
        c.merge(&[cam], (8, 8), &[Some(&bg), Some(&fg), Some(&behind)])
            .unwrap();
        let f = &c.views[0].frame;
        assert_eq!(f.layer[f.index(3, 3)], 1);
        assert_eq!(f.layer[f.index(0, 0)], 0);
        assert_eq!(f.layer[f.index(7, 7)], 0);
        assert_eq!(
            c.unexposed[0][0].len(),
            9,
            "background pixels behind the foreground"
        );
        assert_eq!(c.unexposed[1][0].len(), 0);
        assert_eq!(c.unexposed[2][0].len(), 4);
        assert_eq!(c.exposed_layers(), vec![0, 1]);
        assert_eq!(
            bg[0].bounds,
            Some(PixelRect {
                x0: 0,
                y0: 0,
                x1: 8,
                y1: 8
            })
        );
    }
}
