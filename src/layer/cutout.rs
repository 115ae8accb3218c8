//! Cut-out layers: one masked image with a user depth profile (paper, "Other features of
//! implementation": "a single masked image with user-specified depths ... flat, the same depth
//! variation as the background layer, or having a global bump").
//!
//! The cut-out is seen by its own camera at the layer origin, looking along +Z, with the focal
//! length the user gives (by default the background's) and the principal point at the image
//! centre. At the identity placement it therefore covers the middle of the background's first
//! reference view at its native pixel size; the layer's [`Placement`](crate::placement::Placement)
//! moves, turns and scales it from there.
//!
//! Its alpha is coverage ([`MatteMode::Soft`], the default): the pixels the cut-out covers only
//! partly, and the opaque ones within [`EDGE_RING`] pixels of them, are its *edge*
//! ([`CutOut::reference_view_and_edge`]); the rest of the opaque pixels are its reference view,
//! drawn into the composite like any layer, and the edge is composited over each novel view
//! ([`crate::layer::matte`]). A matte with no partly covered pixel has no edge and is drawn as
//! the paper's hard threshold ([`MatteMode::Hard`]) draws it.

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::{Frame, LayerId, ReferenceView, check_size};

/// How a cut-out's depth varies over its mask.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub enum DepthProfile {
    /// Constant depth.
    #[default]
    Flat,
    /// The depth variation of the background beneath the cut-out (the background's depth at the
    /// pixel each cut-out pixel covers at the identity placement), scaled by
    /// [`CutOut::depth_scale`] and moved by [`CutOut::depth`]'s offset from the background mean.
    Background,
    /// A global bump: the middle bulges toward the viewer. The height above the base depth grows
    /// with the distance to the mask boundary (a spherical cap over the normalised Euclidean
    /// distance transform), reaching [`CutOut::depth_scale`] at the point farthest from the
    /// boundary.
    Bump,
}

/// How a cut-out's alpha decides what it covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum MatteMode {
    /// The paper's: a pixel belongs to the cut-out, wholly, where its alpha is at least
    /// [`CutOut::alpha_threshold`]; the rest is not drawn.
    Hard,
    /// Alpha is the fraction of the pixel the cut-out covers: partly covered pixels keep their
    /// coverage through to the novel view, composited over what the view sees behind them (see
    /// [`crate::layer::matte`]). [`CutOut::alpha_threshold`] still shapes the depth profile.
    #[default]
    Soft,
}

/// How far (pixels, in the chessboard metric) from a partly covered pixel an opaque pixel still
/// belongs to a soft cut-out's edge rather than to its drawn interior. The interior is resampled
/// twice on its way to a novel view (drawn into the composite, then transferred), each time by
/// nearest sample, so its outline can move by up to about a pixel; kept this far inside, it never
/// reaches a pixel the cut-out covers only partly, and the edge, composited by coverage, decides
/// every pixel the silhouette crosses.
pub const EDGE_RING: usize = 2;

/// One pixel of a cut-out's edge: its index in the cut-out image and its depth along the
/// cut-out camera's axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeSample {
    /// Row-major index of the pixel in the cut-out image.
    pub index: u32,
    /// Depth of the pixel's centre along the cut-out camera's axis (positive).
    pub depth: f32,
}

/// A masked image with a depth profile.
#[derive(Clone, Debug, PartialEq)]
pub struct CutOut {
    /// Width of the image.
    pub width: u32,
    /// Height of the image.
    pub height: u32,
    /// Straight RGBA8 pixels; alpha >= [`CutOut::alpha_threshold`] is inside the mask (the
    /// depth profile's shape); under [`MatteMode::Soft`] alpha is also the pixel's coverage.
    pub pixels: Vec<[u8; 4]>,
    /// The profile.
    pub profile: DepthProfile,
    /// Base depth of the cut-out along its camera's axis (the flat depth, the bump's rim depth).
    pub depth: f64,
    /// Relief of the profile: the bump's height, or the factor on the background's variation.
    pub depth_scale: f64,
    /// Focal length of the cut-out's camera in pixels.
    pub focal: f64,
    /// Alpha from which a pixel belongs to the cut-out (under [`MatteMode::Hard`]) and to the
    /// depth profile's mask.
    pub alpha_threshold: u8,
    /// Hard threshold or soft coverage.
    pub matte: MatteMode,
}

impl CutOut {
    /// A flat cut-out at `depth` seen with focal length `focal`.
    pub fn new(
        width: u32,
        height: u32,
        pixels: Vec<[u8; 4]>,
        depth: f64,
        focal: f64,
    ) -> Result<Self> {
        let c = CutOut {
            width,
            height,
            pixels,
            profile: DepthProfile::Flat,
            depth,
            depth_scale: 0.0,
            focal,
            alpha_threshold: 128,
            matte: MatteMode::default(),
        };
        c.validate()?;
        Ok(c)
    }

    /// Fails on a bad size, an empty mask, a non-positive depth or focal length, or NaNs.
    pub fn validate(&self) -> Result<()> {
        check_size(self.width, self.height)?;
        if self.pixels.len() != self.width as usize * self.height as usize {
            return Err(IbrError::Invalid(format!(
                "cut-out has {} pixels, expected {}x{}",
                self.pixels.len(),
                self.width,
                self.height
            )));
        }
        ensure_finite("cut-out depth", &[self.depth, self.depth_scale, self.focal])?;
        if self.depth <= 0.0 || self.focal <= 0.0 {
            return Err(IbrError::Invalid(format!(
                "cut-out depth ({}) and focal length ({}) must be positive",
                self.depth, self.focal
            )));
        }
        if !self.pixels.iter().any(|p| p[3] >= self.alpha_threshold) {
            return Err(IbrError::Invalid(
                "cut-out mask is empty (no pixel has alpha)".into(),
            ));
        }
        Ok(())
    }

    /// The cut-out's own camera (layer frame).
    pub fn camera(&self) -> Camera {
        let principal = DVec2::new(self.width as f64 * 0.5, self.height as f64 * 0.5);
        Camera::new(Intrinsics::new(self.focal, principal), Pose::IDENTITY)
    }

    /// Whether pixel `i` is inside the mask.
    pub fn inside(&self, i: usize) -> bool {
        self.pixels[i][3] >= self.alpha_threshold
    }

    /// The cut-out as a reference view of layer `layer`. `background` is the background's first
    /// reference view, needed by [`DepthProfile::Background`] (ignored otherwise), which then
    /// samples the background beneath the cut-out as it sits at the identity placement (its
    /// camera at the background camera's centre); see [`CutOut::reference_view_placed`].
    pub fn reference_view(
        &self,
        layer: LayerId,
        background: Option<&ReferenceView>,
    ) -> Result<ReferenceView> {
        self.reference_view_placed(layer, background, None)
    }

    /// [`CutOut::reference_view`] for a cut-out whose camera, once the layer is placed, is
    /// `placed` (world coordinates, depths scaled by `scale`): the
    /// [`DepthProfile::Background`] profile then follows the background beneath the cut-out
    /// where it is placed. The returned view is still in the cut-out's own frame.
    pub fn reference_view_placed(
        &self,
        layer: LayerId,
        background: Option<&ReferenceView>,
        placed: Option<(&Camera, f64)>,
    ) -> Result<ReferenceView> {
        Ok(self.reference_view_and_edge(layer, background, placed)?.0)
    }

    /// [`CutOut::reference_view_placed`] and the cut-out's edge (see [`MatteMode::Soft`]): the
    /// reference view holds the interior only, the edge samples (in increasing index order) are
    /// every pixel with some coverage within [`EDGE_RING`] pixels of a partly covered one, each
    /// with its depth (the profile's where the profile's mask has it, else taken from the
    /// nearest pixels that have one, else the base depth). The edge is empty under
    /// [`MatteMode::Hard`], for a matte without partly covered pixels, and for one whose interior
    /// would be empty (a cut-out translucent everywhere is drawn by the hard threshold).
    pub fn reference_view_and_edge(
        &self,
        layer: LayerId,
        background: Option<&ReferenceView>,
        placed: Option<(&Camera, f64)>,
    ) -> Result<(ReferenceView, Vec<EdgeSample>)> {
        self.drawn(layer, background, placed, self.matte)
    }

    /// The cut-out as the background layer: nothing lies behind it to composite an edge over,
    /// so it is drawn by the hard threshold whatever its [`CutOut::matte`].
    pub fn background_view(&self) -> Result<ReferenceView> {
        Ok(self.drawn(0, None, None, MatteMode::Hard)?.0)
    }

    /// [`CutOut::reference_view_and_edge`] under `matte`.
    fn drawn(
        &self,
        layer: LayerId,
        background: Option<&ReferenceView>,
        placed: Option<(&Camera, f64)>,
        matte: MatteMode,
    ) -> Result<(ReferenceView, Vec<EdgeSample>)> {
        self.validate()?;
        let mut frame = Frame::new(self.width, self.height)?;
        let mut depth = self.depth_map(background, placed)?;
        let edge = match matte {
            MatteMode::Hard => None,
            MatteMode::Soft => self.edge_mask(),
        };
        for i in 0..frame.len() {
            let drawn = match &edge {
                Some(e) => self.pixels[i][3] == 255 && !e[i],
                None => self.inside(i),
            };
            if drawn && depth[i] > 0.0 {
                let p = self.pixels[i];
                frame.color[i] = [p[0], p[1], p[2], 255];
                frame.depth[i] = depth[i];
                frame.layer[i] = layer;
            }
        }
        if frame.covered_count() == 0 {
            return Err(IbrError::Degenerate(
                "cut-out depth profile leaves no pixel in front of its camera".into(),
            ));
        }
        let samples = match edge {
            Some(e) => self.edge_samples(&e, &mut depth),
            None => Vec::new(),
        };
        Ok((ReferenceView::new(self.camera(), frame)?, samples))
    }

    /// Under [`MatteMode::Soft`], which pixels are edge: covered at all and within
    /// [`EDGE_RING`] pixels of a partly covered one. `None` when no pixel is partly covered or
    /// no opaque pixel is left for the interior.
    fn edge_mask(&self) -> Option<Vec<bool>> {
        let (w, h) = (self.width as usize, self.height as usize);
        let partial: Vec<bool> = self.pixels.iter().map(|p| p[3] > 0 && p[3] < 255).collect();
        if !partial.contains(&true) {
            return None;
        }
        // Separable dilation by a (2 EDGE_RING + 1)-square: rows, then columns.
        let r = EDGE_RING;
        let mut rows = vec![false; w * h];
        for y in 0..h {
            let row = &partial[y * w..(y + 1) * w];
            for x in 0..w {
                rows[y * w + x] = row[x.saturating_sub(r)..(x + r + 1).min(w)].contains(&true);
            }
        }
        let mut edge = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if self.pixels[i][3] == 0 {
                    continue;
                }
                edge[i] = (y.saturating_sub(r)..(y + r + 1).min(h)).any(|yy| rows[yy * w + x]);
            }
        }
        let interior = (0..w * h).any(|i| self.pixels[i][3] == 255 && !edge[i]);
        interior.then_some(edge)
    }

    /// The edge pixels of `edge` with their depths. `depth` is the profile's (0 outside its
    /// mask); edge pixels without one take the mean of their 8 neighbours' that have one, ring
    /// by ring outward, and the base depth where none is connected to a depth. Pixels whose
    /// depth is not in front of the camera are left out.
    fn edge_samples(&self, edge: &[bool], depth: &mut [f32]) -> Vec<EdgeSample> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut missing: Vec<usize> = (0..w * h)
            .filter(|&i| edge[i] && !(depth[i] > 0.0) && !self.inside(i))
            .collect();
        let mut found: Vec<(usize, f32)> = Vec::new();
        while !missing.is_empty() {
            found.clear();
            missing.retain(|&i| {
                let (x, y) = (i % w, i / w);
                let (mut sum, mut n) = (0.0f32, 0u32);
                for yy in y.saturating_sub(1)..(y + 2).min(h) {
                    for xx in x.saturating_sub(1)..(x + 2).min(w) {
                        let d = depth[yy * w + xx];
                        if d > 0.0 {
                            sum += d;
                            n += 1;
                        }
                    }
                }
                if n > 0 {
                    found.push((i, sum / n as f32));
                }
                n == 0
            });
            if found.is_empty() {
                break;
            }
            for &(i, d) in &found {
                depth[i] = d;
            }
        }
        for &i in &missing {
            depth[i] = self.depth as f32;
        }
        (0..w * h)
            .filter(|&i| edge[i] && depth[i] > 0.0)
            .map(|i| EdgeSample {
                index: i as u32,
                depth: depth[i],
            })
            .collect()
    }

    /// Depth per pixel (0 outside the mask).
    fn depth_map(
        &self,
        background: Option<&ReferenceView>,
        placed: Option<(&Camera, f64)>,
    ) -> Result<Vec<f32>> {
        let n = self.pixels.len();
        let mut out = vec![0.0f32; n];
        match self.profile {
            DepthProfile::Flat => {
                for (i, d) in out.iter_mut().enumerate() {
                    if self.inside(i) {
                        *d = self.depth as f32;
                    }
                }
            }
            DepthProfile::Bump => {
                let mask: Vec<bool> = (0..n).map(|i| self.inside(i)).collect();
                let dist = distance_to_boundary(&mask, self.width as usize, self.height as usize);
                let max = dist.iter().copied().fold(0.0f32, f32::max).max(1e-6);
                for i in 0..n {
                    if mask[i] {
                        // Spherical cap: u = 1 at the rim, 0 at the deepest interior point.
                        let u = 1.0 - dist[i] / max;
                        let height = (1.0 - u * u).max(0.0).sqrt() as f64 * self.depth_scale;
                        out[i] = (self.depth - height) as f32;
                    }
                }
            }
            DepthProfile::Background => {
                let bg = background.ok_or_else(|| {
                    IbrError::Invalid(
                        "a cut-out with the Background profile needs the background layer".into(),
                    )
                })?;
                self.background_depth(bg, placed, &mut out)?;
            }
        }
        Ok(out)
    }

    /// Samples the background's depth under the cut-out and maps its variation about its mean
    /// onto the cut-out's base depth. Each cut-out pixel at the base depth is projected into the
    /// background's view: from `placed` (the cut-out's placed camera and the placement's scale),
    /// else from the cut-out's own camera put at the background camera's centre.
    fn background_depth(
        &self,
        bg: &ReferenceView,
        placed: Option<(&Camera, f64)>,
        out: &mut [f32],
    ) -> Result<()> {
        let (bw, bh) = (bg.frame.width() as i64, bg.frame.height() as i64);
        let own = Camera::new(self.camera().intrinsics, bg.camera.pose);
        let (camera, scale) = placed.unwrap_or((&own, 1.0));
        let w = self.width as usize;
        let mut samples = vec![f32::NAN; out.len()];
        let (mut sum, mut count) = (0.0f64, 0usize);
        for (i, s) in samples.iter_mut().enumerate() {
            if !self.inside(i) {
                continue;
            }
            let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let world = camera.back_project(px, self.depth * scale);
            let Some(q) = bg.camera.project(world) else {
                continue;
            };
            let (bx, by) = (q.x.floor(), q.y.floor());
            if !(bx >= 0.0 && by >= 0.0 && bx < bw as f64 && by < bh as f64) {
                continue;
            }
            let j = by as usize * bw as usize + bx as usize;
            if bg.frame.is_covered(j) {
                *s = bg.frame.depth[j];
                sum += *s as f64;
                count += 1;
            }
        }
        if count == 0 {
            return Err(IbrError::Degenerate(
                "no background depth beneath the cut-out for its Background profile".into(),
            ));
        }
        let mean = sum / count as f64;
        for (i, o) in out.iter_mut().enumerate() {
            if self.inside(i) {
                // Pixels where the background has no depth keep the base depth.
                let rel = if samples[i].is_nan() {
                    0.0
                } else {
                    samples[i] as f64 - mean
                };
                // The background's variation is in its units; the cut-out's depths are divided
                // by the placement's scale when it is placed.
                *o = (self.depth + self.depth_scale * rel / scale) as f32;
            }
        }
        Ok(())
    }
}

/// Exact Euclidean distance from each pixel inside `mask` to the nearest pixel outside it (or
/// outside the image), in pixels; 0 outside the mask. Felzenszwalb and Huttenlocher's separable
/// lower-envelope algorithm: linear in the pixel count.
pub fn distance_to_boundary(mask: &[bool], width: usize, height: usize) -> Vec<f32> {
    // Treat the image border as outside: pad by one pixel.
    let (pw, ph) = (width + 2, height + 2);
    let inf = 1e20f64;
    let mut grid = vec![0.0f64; pw * ph];
    for y in 0..height {
        for x in 0..width {
            if mask[y * width + x] {
                grid[(y + 1) * pw + x + 1] = inf;
            }
        }
    }
    let mut f = vec![0.0; pw.max(ph)];
    let mut d = vec![0.0; pw.max(ph)];
    let mut v = vec![0usize; pw.max(ph)];
    let mut z = vec![0.0; pw.max(ph) + 1];
    for x in 0..pw {
        for y in 0..ph {
            f[y] = grid[y * pw + x];
        }
        squared_distance_1d(&f[..ph], &mut d[..ph], &mut v, &mut z);
        for y in 0..ph {
            grid[y * pw + x] = d[y];
        }
    }
    for y in 0..ph {
        f[..pw].copy_from_slice(&grid[y * pw..(y + 1) * pw]);
        squared_distance_1d(&f[..pw], &mut d[..pw], &mut v, &mut z);
        grid[y * pw..(y + 1) * pw].copy_from_slice(&d[..pw]);
    }
    let mut out = vec![0.0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            if mask[y * width + x] {
                out[y * width + x] = grid[(y + 1) * pw + x + 1].sqrt() as f32;
            }
        }
    }
    out
}

/// One dimension of the distance transform: `d[q] = min_p (q - p)^2 + f[p]`.
fn squared_distance_1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s =
                ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates everywhere so far.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *dq = (q as f64 - p as f64).powi(2) + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(w: u32, h: u32, r: f64) -> Vec<[u8; 4]> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (
                    (i % w) as f64 + 0.5 - w as f64 / 2.0,
                    (i / w) as f64 + 0.5 - h as f64 / 2.0,
                );
                if x * x + y * y <= r * r {
                    [200, 100, 50, 255]
                } else {
                    [0, 0, 0, 0]
                }
            })
            .collect()
    }

    #[test]
    fn distance_transform_matches_brute_force() {
        let (w, h) = (23usize, 17usize);
        let mask: Vec<bool> = (0..w * h).map(|i| ((i * 7919) % 13) > 2).collect();
        let fast = distance_to_boundary(&mask, w, h);
        for y in 0..h {
            for x in 0..w {
                if !mask[y * w + x] {
                    assert_eq!(fast[y * w + x], 0.0);
                    continue;
                }
                // Nearest outside pixel, including the virtual ring around the image.
                let mut best = f64::INFINITY;
                for yy in -1..=h as i64 {
                    for xx in -1..=w as i64 {
                        let outside = xx < 0
                            || yy < 0
                            || xx >= w as i64
                            || yy >= h as i64
                            || !mask[yy as usize * w + xx as usize];
                        if outside {
                            let d = ((xx - x as i64).pow(2) + (yy - y as i64).pow(2)) as f64;
                            best = best.min(d);
                        }
                    }
                }
                assert!(
                    (fast[y * w + x] as f64 - best.sqrt()).abs() < 1e-5,
                    "({x},{y})"
                );
            }
        }
    }

    #[test]
    fn bump_bulges_toward_the_viewer_in_the_middle() {
        let mut c = CutOut::new(41, 41, disc(41, 41, 18.0), 10.0, 300.0).unwrap();
        c.profile = DepthProfile::Bump;
        c.depth_scale = 2.0;
        let v = c.reference_view(3, None).unwrap();
        let mid = v.frame.depth[v.frame.index(20, 20)];
        let rim = v.frame.depth[v.frame.index(20, 3)];
        assert!((mid - 8.0).abs() < 0.05, "middle depth {mid}");
        assert!(rim > 9.0 && rim <= 10.0, "rim depth {rim}");
        assert_eq!(v.frame.layer[v.frame.index(20, 20)], 3);
        assert!(!v.frame.is_covered(v.frame.index(0, 0)));
    }

    #[test]
    fn background_profile_copies_the_variation_beneath() {
        // Background: a 40x40 view whose depth is 5 + x / 10 (a slanted plane).
        let bg_cam = Camera::new(
            Intrinsics::new(300.0, DVec2::new(20.0, 20.0)),
            Pose::IDENTITY,
        );
        let mut f = Frame::new(40, 40).unwrap();
        for i in 0..f.len() {
            f.depth[i] = 5.0 + (i % 40) as f32 / 10.0;
            f.layer[i] = 0;
        }
        let bg = ReferenceView::new(bg_cam, f).unwrap();
        let mut c = CutOut::new(10, 10, vec![[9, 9, 9, 255]; 100], 3.0, 300.0).unwrap();
        c.profile = DepthProfile::Background;
        c.depth_scale = 1.0;
        let v = c.reference_view(1, Some(&bg)).unwrap();
        // The cut-out's columns 0..10 sit over background columns 15..25: slope 0.1 per pixel
        // about the base depth 3.
        let d0 = v.frame.depth[v.frame.index(0, 5)];
        let d9 = v.frame.depth[v.frame.index(9, 5)];
        assert!(((d9 - d0) - 0.9).abs() < 1e-5);
        assert!(((d0 + d9) / 2.0 - 3.0).abs() < 1e-5);
    }

    #[test]
    fn empty_masks_and_bad_depths_are_errors() {
        assert!(CutOut::new(4, 4, vec![[1, 2, 3, 0]; 16], 1.0, 100.0).is_err());
        assert!(CutOut::new(4, 4, vec![[1, 2, 3, 255]; 16], -1.0, 100.0).is_err());
        assert!(CutOut::new(4, 4, vec![[1, 2, 3, 255]; 16], f64::NAN, 100.0).is_err());
        assert!(CutOut::new(4, 4, vec![[1, 2, 3, 255]; 15], 1.0, 100.0).is_err());
        let mut c = CutOut::new(4, 4, vec![[1, 2, 3, 255]; 16], 1.0, 100.0).unwrap();
        c.profile = DepthProfile::Background;
        assert!(c.reference_view(0, None).is_err());
    }
}
