//! Exact analytic scenes: textured planes ray-cast from any camera, for tests and the quality
//! benchmark (`examples/evaluate.rs`).
//!
//! A scene is a background plane `Z = z0 + slope X` (world), textured in world `(X, Y)`,
//! optionally with a raised [`Step`] of the same layer, and flat cards (a masked image at a depth
//! in its own camera, placed by a [`Placement`], so turned cards are slanted in depth), textured in
//! their own pixel coordinates. Surfaces are textured by a [`Pattern`]: a smooth colour
//! [`Texture`], or a [`ChannelTexture`] in one colour channel, with which a pixel that blends two
//! surfaces of different channels shows two channels and is caught. [`ExactScene::cast`] gives
//! the exact view from a camera: per pixel the colour of the nearest surface hit at the ray
//! through the pixel centre, its camera-space Z and the surface's id (0 the background, `k + 1`
//! card `k`). The scene gives the renderer's two kinds of input: *flat*
//! ([`ExactScene::flat_environment`]: each reference view as one depth image of everything) and
//! *layered* ([`ExactScene::layered_environment`]: the background alone plus one cut-out per
//! card, placed exactly).
//!
//! [`solid`] holds the other kind of exact scene: planes of any orientation, rectangles and
//! boxes with solid (world-position) textures, which the single-view pipeline tests use.
//!
//! [`PixelClasses`] sorts the pixels of a virtual view by what the references know of them
//! (seen, disoccluded, outside every reference, silhouette band), from the exact geometry only;
//! [`oracle`] is the resampling ceiling on the seen pixels. The definitions are those of the
//! repository's evaluation guide (`docs/evaluation.md`).

use std::sync::Arc;

use glam::{DVec2, DVec3};

use crate::camera::Camera;
use crate::composite::{Environment, LayerSource};
use crate::error::Result;
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::layer::cutout::CutOut;
use crate::placement::Placement;

pub mod solid;

/// A colour as a function of surface coordinates: what textures the surfaces of an
/// [`ExactScene`].
pub trait Pattern: Copy {
    /// The colour at `(u, v)`.
    fn color(&self, u: f64, v: f64) -> [u8; 4];
}

/// A smooth colour texture: around a base colour, two octaves of sines (period `period` and
/// `period / 4`) per channel, each channel with its own phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Texture {
    /// Period of the coarse octave, in the coordinates the texture is evaluated at.
    pub period: f64,
    /// Phase per channel (radians).
    pub phase: [f64; 3],
    /// The mean colour (RGB, 0..255).
    pub base: [f64; 3],
}

impl Pattern for Texture {
    fn color(&self, u: f64, v: f64) -> [u8; 4] {
        let w = std::f64::consts::TAU / self.period;
        let mut c = [0u8, 0, 0, 255];
        for (k, ch) in c.iter_mut().take(3).enumerate() {
            let p = self.phase[k];
            let coarse = (w * u + p).sin() * (0.8 * w * v + 0.4 + p).cos();
            let fine = (4.0 * w * (u + 0.6 * v) + 2.0 * p).sin();
            *ch = (self.base[k] + 60.0 * coarse + 25.0 * fine)
                .round()
                .clamp(0.0, 255.0) as u8;
        }
        c
    }
}

/// A smooth texture in one colour channel, the others 0: `128 + 90 (sin(a) cos(b) + 0.3
/// sin(c))` with `a`, `b`, `c` linear in `(u, v)` at period `period`, clamped to `1..=255` so
/// that a covered pixel is never black in its channel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChannelTexture {
    /// The channel: 0 red, 1 green, 2 blue (a larger number is blue).
    pub channel: usize,
    /// Period, in the coordinates the texture is evaluated at.
    pub period: f64,
}

impl Pattern for ChannelTexture {
    fn color(&self, u: f64, v: f64) -> [u8; 4] {
        let w = std::f64::consts::TAU / self.period;
        let s = (w * u).sin() * (0.8 * w * v + 0.4).cos() + 0.3 * (0.6 * w * (u + v)).sin();
        let mut c = [0u8, 0, 0, 255];
        c[self.channel.min(2)] = (128.0 + 90.0 * s).round().clamp(1.0, 255.0) as u8;
        c
    }
}

/// A raised fronto-parallel rectangle of the background layer: world `X` in `min.x..max.x`,
/// `Y` in `min.y..max.y`, at world depth `Z = z` (a step inside one layer, nearer than the plane
/// where it is in front of it), textured like the plane in world `(X, Y)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The corner of least `X` and `Y`.
    pub min: DVec2,
    /// The corner of greatest `X` and `Y` (not included).
    pub max: DVec2,
    /// Its world depth.
    pub z: f64,
}

/// The background plane `Z = z0 + slope X` (world), textured in world `(X, Y)`, with an optional
/// [`Step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane<T: Pattern = Texture> {
    /// Depth at `X = 0`.
    pub z0: f64,
    /// `dZ / dX`.
    pub slope: f64,
    /// Its texture, in world units.
    pub texture: T,
    /// A raised rectangle of the same layer, if any.
    pub step: Option<Step>,
}

/// A flat card: a `width x height` image with an elliptic (`round`) or square mask, at `depth`
/// in its own camera (focal `focal`, principal point at the image centre), placed by
/// `placement`; textured in its pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Card<T: Pattern = Texture> {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Elliptic mask (else a square one, 2 pixels in from the border).
    pub round: bool,
    /// Depth in its own camera.
    pub depth: f64,
    /// Focal length of its own camera.
    pub focal: f64,
    /// Its texture, in its pixel coordinates.
    pub texture: T,
    /// Where it sits in the world.
    pub placement: Placement,
}

impl<T: Pattern> Card<T> {
    /// Whether card pixel coordinates `(u, v)` fall on the card (decided per pixel, at its
    /// centre, as the cut-out's mask is).
    pub fn inside(&self, u: f64, v: f64) -> bool {
        let (iu, iv) = (u.floor(), v.floor());
        if iu < 0.0 || iv < 0.0 || iu >= self.width as f64 || iv >= self.height as f64 {
            return false;
        }
        let (cu, cv) = (iu + 0.5, iv + 0.5);
        let (w, h) = (self.width as f64, self.height as f64);
        if self.round {
            let (a, b) = (w / 2.0 - 0.5, h / 2.0 - 0.5);
            let (x, y) = ((cu - w / 2.0) / a, (cv - h / 2.0) / b);
            x * x + y * y <= 1.0
        } else {
            cu >= 2.0 && cv >= 2.0 && cu <= w - 2.0 && cv <= h - 2.0
        }
    }

    /// The card as a cut-out layer: its texture, alpha 0 outside the mask.
    pub fn cutout(&self) -> Result<CutOut> {
        self.cutout_masking(None)
    }

    /// The card as a cut-out layer whose pixels outside the mask are `outside` with alpha 0:
    /// give a colour the scene never shows (white where every texture is one channel), and a
    /// renderer that lets a masked pixel through is caught by its colour.
    pub fn cutout_with_outside(&self, outside: [u8; 4]) -> Result<CutOut> {
        self.cutout_masking(Some([outside[0], outside[1], outside[2], 0]))
    }

    fn cutout_masking(&self, outside: Option<[u8; 4]>) -> Result<CutOut> {
        let mut px = Vec::with_capacity((self.width * self.height) as usize);
        for j in 0..self.height {
            for i in 0..self.width {
                let (u, v) = (i as f64 + 0.5, j as f64 + 0.5);
                let mut c = self.texture.color(u, v);
                if self.inside(u, v) {
                    c[3] = 255;
                } else {
                    c = outside.unwrap_or([c[0], c[1], c[2], 0]);
                }
                px.push(c);
            }
        }
        CutOut::new(self.width, self.height, px, self.depth, self.focal)
    }

    /// Where the world ray `o + s d` meets the card: `(s, u, v)` with `s > 0`.
    pub fn hit(&self, o: DVec3, d: DVec3) -> Option<(f64, f64, f64)> {
        let p = &self.placement;
        let rt = p.rotation.transpose();
        let ol = rt * (o - p.translation) / p.scale;
        let dl = rt * d / p.scale;
        if dl.z.abs() < 1e-12 {
            return None;
        }
        let s = (self.depth - ol.z) / dl.z;
        if s.is_nan() || s <= 1e-9 {
            return None;
        }
        let x = ol + dl * s;
        let u = self.focal * x.x / x.z + self.width as f64 / 2.0;
        let v = self.focal * x.y / x.z + self.height as f64 / 2.0;
        self.inside(u, v).then_some((s, u, v))
    }
}

/// A background plane and cards in front of it.
#[derive(Clone, Debug, PartialEq)]
pub struct ExactScene<T: Pattern = Texture> {
    /// The background (surface 0).
    pub background: Plane<T>,
    /// The cards (card `k` is surface `k + 1`).
    pub cards: Vec<Card<T>>,
}

impl<T: Pattern> ExactScene<T> {
    /// The exact `w x h` view from `camera` of the surfaces for which `include(id)` holds:
    /// colour, camera-space Z and surface id per pixel (uncovered where no surface is hit).
    /// Fails for a size [`Frame::new`] refuses.
    pub fn cast(
        &self,
        camera: &Camera,
        w: u32,
        h: u32,
        include: impl Fn(LayerId) -> bool,
    ) -> Result<Frame> {
        let mut frame = Frame::new(w, h)?;
        let o = camera.center();
        let kinv = camera.intrinsics.inverse_matrix();
        let rt = camera.pose.rotation.transpose();
        let n = DVec3::new(-self.background.slope, 0.0, 1.0);
        for y in 0..h {
            for x in 0..w {
                let d = rt * (kinv * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0));
                let mut best: Option<(f64, [u8; 4], LayerId)> = None;
                let mut offer = |s: f64, c: [u8; 4], l: LayerId| {
                    if best.is_none_or(|b| s < b.0) {
                        best = Some((s, c, l));
                    }
                };
                if include(0) {
                    let b = &self.background;
                    // n . X = z0 with n = (-slope, 0, 1).
                    let s = (b.z0 - n.dot(o)) / n.dot(d);
                    if s > 0.0 && s.is_finite() {
                        let p = o + d * s;
                        offer(s, b.texture.color(p.x, p.y), 0);
                    }
                    if let Some(step) = b.step {
                        let s = (step.z - o.z) / d.z;
                        let p = o + d * s;
                        if s > 0.0
                            && s.is_finite()
                            && p.x >= step.min.x
                            && p.x < step.max.x
                            && p.y >= step.min.y
                            && p.y < step.max.y
                        {
                            offer(s, b.texture.color(p.x, p.y), 0);
                        }
                    }
                }
                for (k, card) in self.cards.iter().enumerate() {
                    let id = k as LayerId + 1;
                    if include(id)
                        && let Some((s, u, v)) = card.hit(o, d)
                    {
                        offer(s, card.texture.color(u, v), id);
                    }
                }
                if let Some((s, c, l)) = best {
                    let i = frame.index(x, y);
                    frame.color[i] = c;
                    frame.depth[i] = camera.depth_of(o + d * s) as f32;
                    frame.layer[i] = l;
                }
            }
        }
        Ok(frame)
    }

    /// The exact view of every surface from `camera` as one depth image (every covered pixel
    /// tagged layer 0): what a depth camera or a stereo matcher gives.
    pub fn flat_view(&self, camera: &Camera, w: u32, h: u32) -> Result<ReferenceView> {
        let mut frame = self.cast(camera, w, h, |_| true)?;
        frame
            .layer
            .iter_mut()
            .filter(|l| **l != NO_LAYER)
            .for_each(|l| *l = 0);
        ReferenceView::new(*camera, frame)
    }

    /// The flat input: one layer whose reference views are [`ExactScene::flat_view`] from each
    /// of `cameras`. The composite is drawn ([`Environment::update`]).
    pub fn flat_environment(&self, cameras: &[Camera], w: u32, h: u32) -> Result<Environment> {
        let views = cameras
            .iter()
            .map(|c| self.flat_view(c, w, h))
            .collect::<Result<Vec<_>>>()?;
        let mut env = Environment::new("flat", LayerSource::views(views))?;
        env.update();
        Ok(env)
    }

    /// The layered input: the background alone, ray-cast from each of `cameras`, plus one
    /// cut-out per card at its exact placement (layer `k + 1` is card `k`). The composite is
    /// drawn; a layer that fails to draw is an error.
    pub fn layered_environment(&self, cameras: &[Camera], w: u32, h: u32) -> Result<Environment> {
        let views = cameras
            .iter()
            .map(|c| ReferenceView::new(*c, self.cast(c, w, h, |id| id == 0)?))
            .collect::<Result<Vec<_>>>()?;
        let mut env = Environment::new("background", LayerSource::views(views))?;
        for (k, card) in self.cards.iter().enumerate() {
            env.add_layer(
                format!("card {k}"),
                LayerSource::CutOut(Arc::new(card.cutout()?)),
                card.placement,
            )?;
        }
        let report = env.update();
        if let Some((id, e)) = report.failed.into_iter().next() {
            return Err(crate::error::IbrError::Invalid(format!(
                "card {} failed to draw: {e}",
                id as usize - 1
            )));
        }
        Ok(env)
    }
}

/// The pixels of a virtual view sorted by what the references know of them (from the exact
/// geometry; see the module docs). Every mask has one entry per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct PixelClasses {
    /// Some surface covers the pixel.
    pub all: Vec<bool>,
    /// Its surface point projects inside some reference view whose exact depth there agrees
    /// with the point's within 1 %.
    pub seen: Vec<bool>,
    /// Inside some reference's field of view but hidden in every reference.
    pub disoccluded: Vec<bool>,
    /// Outside every reference's field of view.
    pub outside: Vec<bool>,
    /// Within 2 pixels of a boundary between surfaces (or between a surface and nothing).
    pub silhouette: Vec<bool>,
    /// For a seen pixel, the first reference that sees it and the exact projection there.
    pub seen_by: Vec<Option<(usize, DVec2)>>,
}

impl PixelClasses {
    /// Classifies the pixels of `truth` (an exact view from `camera`, as
    /// [`ExactScene::cast`] gives) against the exact views of every surface from the reference
    /// cameras (`references`, as [`ExactScene::flat_view`] gives).
    pub fn new(truth: &Frame, camera: &Camera, references: &[ReferenceView]) -> Self {
        let n = truth.len();
        let w = truth.width() as usize;
        let mut c = PixelClasses {
            all: vec![false; n],
            seen: vec![false; n],
            disoccluded: vec![false; n],
            outside: vec![false; n],
            silhouette: vec![false; n],
            seen_by: vec![None; n],
        };
        for i in 0..n {
            if !truth.is_covered(i) {
                continue;
            }
            c.all[i] = true;
            let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let point = camera.back_project(px, truth.depth[i] as f64);
            let mut inside_any = false;
            for (r, reference) in references.iter().enumerate() {
                let Some(q) = reference.camera.project(point) else {
                    continue;
                };
                let f = &reference.frame;
                let (x, y) = (q.x.floor(), q.y.floor());
                if x < 0.0 || y < 0.0 || x >= f.width() as f64 || y >= f.height() as f64 {
                    continue;
                }
                inside_any = true;
                let j = f.index(x as u32, y as u32);
                let z = reference.camera.depth_of(point);
                if f.is_covered(j) && (f.depth[j] as f64 / z - 1.0).abs() <= 0.01 {
                    c.seen[i] = true;
                    c.seen_by[i] = Some((r, q));
                    break;
                }
            }
            if !c.seen[i] {
                if inside_any {
                    c.disoccluded[i] = true;
                } else {
                    c.outside[i] = true;
                }
            }
        }
        // A boundary pixel has a 4-neighbour of another surface; the band is within 2 px of one.
        let h = truth.height() as usize;
        let boundary: Vec<bool> = (0..n)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let l = truth.layer[i];
                (x > 0 && truth.layer[i - 1] != l)
                    || (x + 1 < w && truth.layer[i + 1] != l)
                    || (y > 0 && truth.layer[i - w] != l)
                    || (y + 1 < h && truth.layer[i + w] != l)
            })
            .collect();
        for (i, s) in c.silhouette.iter_mut().enumerate() {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            *s = c.all[i]
                && (-2..=2i64).any(|dy| {
                    (-2..=2i64).any(|dx| {
                        let (xx, yy) = (x + dx, y + dy);
                        dx * dx + dy * dy <= 4
                            && xx >= 0
                            && yy >= 0
                            && (xx as usize) < w
                            && (yy as usize) < h
                            && boundary[yy as usize * w + xx as usize]
                    })
                });
        }
        c
    }

    /// Number of pixels in a mask.
    pub fn count(mask: &[bool]) -> usize {
        mask.iter().filter(|&&m| m).count()
    }
}

/// The resampling ceiling: for each seen pixel, the bilinear sample of the first reference that
/// sees it at the exact projection of its surface point (pixel centres at `+0.5`, the border
/// clamped); black elsewhere.
pub fn oracle(classes: &PixelClasses, references: &[ReferenceView]) -> Vec<[u8; 4]> {
    classes
        .seen_by
        .iter()
        .map(|s| match s {
            Some((r, q)) => bilinear(&references[*r].frame, *q),
            None => [0, 0, 0, 255],
        })
        .collect()
}

/// Bilinear sample of a frame's colour at image point `q` (pixel centres at `+0.5`, clamped to
/// the border).
fn bilinear(f: &Frame, q: DVec2) -> [u8; 4] {
    bilinear_rgba(&f.color, f.width(), f.height(), q)
}

/// Bilinear sample of a `width x height` row-major RGBA image at image point `q`: pixel centres
/// at `+0.5`, `q` clamped to the border pixels' centres, RGB interpolated and rounded, alpha 255.
/// The resampling the [`oracle`] and the quality benchmark's oracles use. An empty image gives
/// black.
pub fn bilinear_rgba(pixels: &[[u8; 4]], width: u32, height: u32, q: DVec2) -> [u8; 4] {
    let (wu, hu) = (width as usize, height as usize);
    if wu == 0 || hu == 0 || pixels.len() < wu * hu {
        return [0, 0, 0, 255];
    }
    let (w, h) = (width as f64, height as f64);
    let x = (q.x - 0.5).clamp(0.0, w - 1.0);
    let y = (q.y - 0.5).clamp(0.0, h - 1.0);
    let (x0, y0) = (x.floor(), y.floor());
    let (x1, y1) = ((x0 + 1.0).min(w - 1.0), (y0 + 1.0).min(h - 1.0));
    let (tx, ty) = (x - x0, y - y0);
    let at = |x: f64, y: f64| pixels[y as usize * wu + x as usize];
    let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
    let mut out = [0u8, 0, 0, 255];
    for k in 0..3 {
        let top = a[k] as f64 * (1.0 - tx) + b[k] as f64 * tx;
        let bottom = c[k] as f64 * (1.0 - tx) + d[k] as f64 * tx;
        out[k] = (top * (1.0 - ty) + bottom * ty).round() as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use glam::{DMat3, DQuat};

    fn scene() -> ExactScene {
        let tex = Texture {
            period: 1.0,
            phase: [0.0, 1.0, 2.0],
            base: [128.0; 3],
        };
        ExactScene {
            background: Plane {
                z0: 10.0,
                slope: 0.0,
                texture: tex,
                step: None,
            },
            cards: vec![Card {
                width: 20,
                height: 20,
                round: false,
                depth: 5.0,
                focal: 50.0,
                texture: tex,
                placement: Placement::new(DQuat::IDENTITY, DVec3::ZERO, 1.0),
            }],
        }
    }

    fn camera(x: f64) -> Camera {
        Camera::new(
            Intrinsics::new(50.0, DVec2::new(20.0, 15.0)),
            Pose::from_center(DMat3::IDENTITY, DVec3::new(x, 0.0, 0.0)),
        )
    }

    #[test]
    fn a_view_hits_the_nearest_surface_at_its_exact_depth() {
        let s = scene();
        let f = s.cast(&camera(0.0), 40, 30, |_| true).unwrap();
        // The card covers 20 x 20 px (less its 2 px border) around the principal point.
        let centre = f.index(20, 15);
        assert_eq!((f.layer[centre], f.depth[centre]), (1, 5.0));
        let corner = f.index(1, 1);
        assert_eq!((f.layer[corner], f.depth[corner]), (0, 10.0));
        // Without the card, the plane everywhere.
        let bg = s.cast(&camera(0.0), 40, 30, |id| id == 0).unwrap();
        assert!(bg.layer.iter().all(|&l| l == 0));
        assert!(bg.depth.iter().all(|&z| z == 10.0));
    }

    #[test]
    fn classes_follow_the_geometry() {
        let s = scene();
        let refs = [
            s.flat_view(&camera(0.0), 40, 30).unwrap(),
            s.flat_view(&camera(1.0), 40, 30).unwrap(),
        ];
        // A reference camera itself: every pixel seen, by itself, at its own pixel centre.
        let truth = s.cast(&camera(0.0), 40, 30, |_| true).unwrap();
        let c = PixelClasses::new(&truth, &camera(0.0), &refs);
        assert_eq!(PixelClasses::count(&c.seen), 40 * 30);
        assert_eq!(oracle(&c, &refs), truth.color);
        // The band: 2 px either side of the card's edge (card pixels 12..28), not its middle.
        assert!(c.silhouette[truth.index(11, 15)] && c.silhouette[truth.index(13, 15)]);
        assert!(!c.silhouette[truth.index(20, 15)] && !c.silhouette[truth.index(5, 15)]);
        // Far to the left: the plane beyond both references is outside; what is disoccluded is
        // the plane, and wherever it projects into a reference the card is there instead.
        let left = camera(-3.0);
        let truth = s.cast(&left, 40, 30, |_| true).unwrap();
        let c = PixelClasses::new(&truth, &left, &refs);
        assert!(c.outside[truth.index(0, 15)]);
        assert!(PixelClasses::count(&c.disoccluded) > 0);
        for i in (0..truth.len()).filter(|&i| c.disoccluded[i]) {
            assert_eq!(truth.layer[i], 0);
            let px = DVec2::new((i % 40) as f64 + 0.5, (i / 40) as f64 + 0.5);
            let p = left.back_project(px, truth.depth[i] as f64);
            for r in &refs {
                let q = r.camera.project(p).unwrap();
                if q.x >= 0.0 && q.y >= 0.0 && q.x < 40.0 && q.y < 30.0 {
                    let j = r.frame.index(q.x as u32, q.y as u32);
                    assert_eq!(r.frame.depth[j], 5.0);
                }
            }
        }
    }
}
