//! Forward pixel transfer from reference views into a novel view.
//!
//! # The transfer
//! A reference pixel `x` (homogeneous, at the pixel centre) with inverse depth `rho = 1 / Z_ref`
//! lands in the target view at
//!
//! ```text
//! x_v ~ B x + rho b4
//! ```
//!
//! For calibrated cameras `B = K_v R K_r^-1` and `b4 = K_v t`, `(R, t)` the pose of the target
//! relative to the reference ([`TransferMap::new`]). The same `[B | b4]` is what the trilinear
//! tensor of the reference pair yields for a virtual camera ([`TransferMap::from_tensor`]), with
//! `rho` the projective depth the pair's correspondence fixes, so depth maps and correspondence
//! maps share one kernel; [`transfer_by_contraction`] is the explicit tensor contraction it is
//! tested against.
//!
//! The kernel multiplies the homogeneous point by the reference depth `Z_ref` (a positive scale,
//! which leaves the image point unchanged): `h = Z_ref (B x) + b4`. Then `h.z` is the target depth
//! itself and one reciprocal per pixel gives both coordinates. Along a reference row `B x` is
//! affine in the column, so the inner loop is three fused multiply-adds for `B x`, three for the
//! parallax term and one reciprocal: no matrix product per pixel. (The row's start and step are
//! computed once a row; each pixel evaluates `start + column * step` rather than accumulating
//! `step`, which costs the same and does not drift.)
//!
//! # Visibility
//! Several reference pixels may land on one target pixel. Two orders decide which one shows
//! ([`TransferOrder`]):
//! - [`TransferOrder::ZBuffer`]: the nearest wins. Rows are splatted in parallel on Bevy's
//!   compute task pool into a visibility buffer of packed `u64` keys (`depth bits << 32 |
//!   source index`) updated with `AtomicU64::fetch_min`; positive `f32` depths order like their
//!   bit patterns, and ties go to the lower source index, so the result does not depend on thread
//!   timing.
//! - [`TransferOrder::OcclusionCompatible`]: McMillan and Bishop's painter order, no depth test:
//!   the last pixel drawn wins. The projection of the target's centre into the reference, the
//!   epipole `e = K_r (R_r C_v + t_r)`, splits the reference image along its row and column into
//!   up to four sheets (epipole inside the image: 4; beside it: 2; diagonal to it: 1). When
//!   `e_w > 0` (target centre in front of the reference camera) each sheet is scanned from the
//!   image border toward the epipole, otherwise from the epipole away. Two reference pixels that
//!   can land on the same target pixel lie on one epipolar ray, in one sheet, and that scan draws
//!   the nearer one last. When the centres coincide (pure rotation) `e = 0`: there is no parallax,
//!   no two pixels of one surface compete in depth order, and any order is right (rows top to
//!   bottom are used). When `e_w = 0` the epipole is at infinity in the direction `(e_x, e_y)`
//!   and every pixel is scanned along that direction.
//!
//! # Resolve
//! After the splat every covered target pixel knows which reference pixel won it and that
//! pixel's exact landing position. With [`Resample::Bilinear`] the target pixel's own centre is
//! carried back into the reference by the local inverse Jacobian of the transfer, and the
//! reference is sampled bilinearly there, using only the taps of the same layer whose depth is
//! continuous with the winner's (renormalised weights). That removes the half-pixel jitter of
//! nearest-pixel splatting. When the reference pixel nearest to that preimage is not on the
//! winner's surface, the target pixel's centre lies beyond the surface's silhouette: the pixel
//! is left uncovered (the hole fill then shows what is behind) instead of fattening the
//! silhouette by up to a pixel. [`Resample::Nearest`] copies the winner's colour.
//!
//! # Several references
//! [`ForwardTransfer::run`] transfers a list of references into one frame in turn. The first one
//! fills the frame; each later one fills what is still empty and replaces a covered pixel only
//! where it is nearer by the relative margin [`TransferSettings::merge_margin`], so the earlier
//! references have priority where both see the same surface. Per target pixel it keeps the
//! reference and the source pixel that won it ([`ForwardTransfer::source`],
//! [`ForwardTransfer::reference`]), which the EWA fill and the interlayer fill use.

use std::sync::atomic::{AtomicU64, Ordering};

use bevy::tasks::{ComputeTaskPool, TaskPool};
use glam::{DMat3, DVec2, DVec3, Vec3};

use crate::camera::Camera;
use crate::error::{IbrError, Result, ensure_finite};
use crate::geometry::trifocal::{Trifocal, perpendicular_line};
use crate::render::frame::{Frame, LayerId, NO_LAYER, ReferenceView};

/// The transfer `x_v ~ B x + rho b4` from one reference view into one target view.
///
/// `B` and `b4` are kept in `f64` for [`TransferMap::apply`] and as `f32` copies for the per-pixel
/// kernel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransferMap {
    b: DMat3,
    b4: DVec3,
    epipole: DVec3,
    kernel: Kernel,
}

/// The `f32` copy of a map that the per-pixel loops use: the three columns of `B` and `b4`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Kernel {
    pub(crate) c0: Vec3,
    pub(crate) c1: Vec3,
    pub(crate) c2: Vec3,
    pub(crate) b4: Vec3,
}

impl Kernel {
    fn new(b: &DMat3, b4: &DVec3) -> Self {
        Kernel {
            c0: b.x_axis.as_vec3(),
            c1: b.y_axis.as_vec3(),
            c2: b.z_axis.as_vec3(),
            b4: b4.as_vec3(),
        }
    }

    /// `B (0, y, 1)`: the start of a reference row whose pixel centres have ordinate `y`.
    #[inline(always)]
    pub(crate) fn row_start(&self, y: f32) -> Vec3 {
        // Plain multiply-adds: `mul_add` is a library call unless the target has FMA.
        Vec3::new(
            self.c1.x * y + self.c2.x,
            self.c1.y * y + self.c2.y,
            self.c1.z * y + self.c2.z,
        )
    }

    /// `Z (B (x, y, 1)) + b4`, the target's homogeneous point scaled so that its third
    /// coordinate is the target depth (for metric maps).
    #[inline(always)]
    pub(crate) fn point(&self, row: Vec3, x: f32, depth: f32) -> Vec3 {
        let ax = self.c0.x * x + row.x;
        let ay = self.c0.y * x + row.y;
        let az = self.c0.z * x + row.z;
        Vec3::new(
            ax * depth + self.b4.x,
            ay * depth + self.b4.y,
            az * depth + self.b4.z,
        )
    }
}

impl TransferMap {
    /// The map between two calibrated cameras: `B = K_v R K_r^-1`, `b4 = K_v t`, with `(R, t)`
    /// the pose of `target` relative to `reference`. Target depths are metric.
    pub fn new(reference: &Camera, target: &Camera) -> Result<TransferMap> {
        reference
            .validate()
            .map_err(|e| context("reference camera", e))?;
        target.validate().map_err(|e| context("target camera", e))?;
        let rel = reference.relative_pose(target);
        let kv = target.intrinsics.matrix();
        let b = kv * rel.rotation * reference.intrinsics.inverse_matrix();
        let b4 = kv * rel.translation;
        let epipole =
            reference.intrinsics.matrix() * reference.pose.transform_point(target.center());
        TransferMap::build(b, b4, epipole)
    }

    /// A map from its projective form: reference pixel `x` with projective inverse depth `rho`
    /// goes to `B x + rho b4`.
    ///
    /// The scaling convention is the calibrated one: `rho > 0` for points in front of the
    /// reference and the third coordinate of `B x + rho b4` positive for points in front of the
    /// target; the "depth" the map reports is that coordinate divided by `rho` (metric when `B`
    /// and `b4` come from calibrated cameras, otherwise a projective depth that still orders
    /// points along a ray). Fails for non-finite entries or a singular `B`.
    pub fn from_projective(b: DMat3, b4: DVec3) -> Result<TransferMap> {
        let mut all = b.to_cols_array().to_vec();
        all.extend_from_slice(&b4.to_array());
        ensure_finite("transfer map [B | b4]", &all)?;
        let det = b.determinant();
        let scale = b.to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if !(scale > 0.0) || det.abs() <= 1e-12 * scale * scale * scale {
            return Err(IbrError::Degenerate("transfer map: B is singular".into()));
        }
        // The target centre maps to 0: B X + rho b4 = 0 for (X, rho) = (-B^-1 b4, 1).
        let epipole = -(b.inverse() * b4);
        TransferMap::build(b, b4, epipole)
    }

    /// The map for the third camera of a trilinear tensor.
    ///
    /// The tensor `g` links the reference (camera `[I | 0]` in its pixel coordinates), the second
    /// view (`[A | a4]`, given) and the target (`[B | b4]`, which the tensor encodes:
    /// `G_i^{jk} = a_i^j b4^k - a4^j b_i^k`). [`Trifocal::third_camera`] recovers `[B | b4]` from
    /// `g`, `A` and `a4`; the map then transfers reference pixels whose `rho` is the projective
    /// depth of the pair (`x2 ~ A x + rho a4`, [`projective_depth`](crate::geometry::trifocal::projective_depth)),
    /// exactly as the contraction `x^i l'_j G_i^{jk}` does ([`transfer_by_contraction`]).
    ///
    /// A tensor is known up to scale: the sign is fixed so that `det B > 0` (as for
    /// `K_v R K_r^-1`), which puts points in front of both cameras at positive third
    /// coordinate. The magnitude is the tensor's: depths are metric when the tensor is the
    /// Avidan–Shashua update of a calibrated seed (`A = K R12 K^-1`, `a4 = K t12`), and otherwise
    /// a common multiple of the metric depth, which orders points correctly.
    pub fn from_tensor(g: &Trifocal, a: &DMat3, a4: &DVec3) -> Result<TransferMap> {
        let (b, b4) = g.third_camera(a, a4)?;
        let s = if b.determinant() < 0.0 { -1.0 } else { 1.0 };
        TransferMap::from_projective(b * s, b4 * s)
    }

    fn build(b: DMat3, b4: DVec3, epipole: DVec3) -> Result<TransferMap> {
        let kernel = Kernel::new(&b, &b4);
        let ok = [kernel.c0, kernel.c1, kernel.c2, kernel.b4]
            .iter()
            .all(|c| c.is_finite());
        if !ok {
            return Err(IbrError::NonFinite(
                "transfer map does not fit in f32".into(),
            ));
        }
        Ok(TransferMap {
            b,
            b4,
            epipole,
            kernel,
        })
    }

    /// `B`, the map of reference pixels at infinite depth.
    pub fn b(&self) -> DMat3 {
        self.b
    }

    /// `b4`, the parallax column.
    pub fn b4(&self) -> DVec3 {
        self.b4
    }

    /// The target camera's centre projected into the reference image, homogeneous (`e_w > 0`: in
    /// front of the reference camera; all zero: the centres coincide).
    pub fn epipole(&self) -> DVec3 {
        self.epipole
    }

    pub(crate) fn kernel(&self) -> &Kernel {
        &self.kernel
    }

    /// Transfers one reference pixel (position in pixels, pixel-centre convention) with inverse
    /// depth `inv_depth` (`1 / Z_ref`); returns the target pixel and the target depth, or `None`
    /// if the point is not in front of the target camera. A point at infinity (`inv_depth = 0`)
    /// has infinite depth.
    pub fn apply(&self, pixel: DVec2, inv_depth: f64) -> Option<(DVec2, f64)> {
        let h = self.b * pixel.extend(1.0) + inv_depth * self.b4;
        if !(h.z > 0.0) || !h.is_finite() {
            return None;
        }
        Some((DVec2::new(h.x / h.z, h.y / h.z), h.z / inv_depth))
    }

    /// Runs the per-pixel kernel over one reference row, as the splat does: for each pixel of
    /// `depth` (row `y`, columns from 0) the target position and depth, or `None` for a pixel
    /// with no valid depth or one that is not in front of the target camera. For tests and tools;
    /// the renderer uses the same arithmetic inline.
    pub fn transfer_row(&self, y: u32, depth: &[f32], out: &mut Vec<Option<(glam::Vec2, f32)>>) {
        out.clear();
        let row = self.kernel.row_start(y as f32 + 0.5);
        for (x, &d) in depth.iter().enumerate() {
            out.push(if valid_depth(d) {
                let h = self.kernel.point(row, x as f32 + 0.5, d);
                (h.z > 0.0).then(|| {
                    let inv = 1.0 / h.z;
                    (glam::Vec2::new(h.x * inv, h.y * inv), h.z)
                })
            } else {
                None
            });
        }
    }
}

fn context(what: &str, e: IbrError) -> IbrError {
    match e {
        IbrError::NonFinite(m) => IbrError::NonFinite(format!("{what}: {m}")),
        IbrError::Invalid(m) => IbrError::Invalid(format!("{what}: {m}")),
        other => other,
    }
}

/// The scalar reference path of the tensor transfer: the explicit contraction
/// `x3^k = x^i l'_j G_i^{jk}` for one reference pixel `x` with projective depth `rho`.
///
/// The second view's point is `x2 = A x + rho a4`; `l'` is the line through `x2` perpendicular
/// to its epipolar line `a4 x (A x)`, the well-conditioned choice (the epipolar line itself gives
/// 0). Returns the target pixel, or `None` where the contraction is degenerate (`x` at the
/// epipole, or a result at infinity).
pub fn transfer_by_contraction(
    g: &Trifocal,
    a: &DMat3,
    a4: &DVec3,
    pixel: DVec2,
    rho: f64,
) -> Option<DVec2> {
    let ax = *a * pixel.extend(1.0);
    let x2 = ax + rho * *a4;
    if !(x2.z.abs() > 1e-300) {
        return None;
    }
    let l = perpendicular_line(a4.cross(ax), DVec2::new(x2.x / x2.z, x2.y / x2.z))?;
    let x3 = g.transfer_with_line(pixel, l);
    (x3.z.abs() > 1e-300 && x3.is_finite()).then(|| DVec2::new(x3.x / x3.z, x3.y / x3.z))
}

#[inline(always)]
fn valid_depth(d: f32) -> bool {
    d > 0.0 && d < f32::INFINITY
}

/// Which reference pixel shows where several land on one target pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum TransferOrder {
    /// McMillan and Bishop's occlusion-compatible painter order (sequential, no depth test).
    OcclusionCompatible,
    /// Nearest depth wins; parallel over rows.
    #[default]
    ZBuffer,
}

/// How a covered target pixel takes its colour from the reference.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Resample {
    /// The colour of the reference pixel that landed there.
    Nearest,
    /// The reference sampled bilinearly at the exact preimage of the target pixel centre (same
    /// layer, depth-continuous taps only).
    #[default]
    Bilinear,
}

/// Parameters of the forward transfer.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TransferSettings {
    /// Visibility order.
    pub order: TransferOrder,
    /// Colour resampling of covered pixels.
    pub resample: Resample,
    /// Relative depth difference below which two reference pixels count as one surface (for the
    /// bilinear taps).
    pub depth_tolerance: f32,
    /// A later reference replaces a pixel an earlier one covered only where it is nearer by this
    /// fraction of the depth.
    pub merge_margin: f32,
    /// A covered pixel inside a gap of at most two pixels in a nearer surface (nearer samples of
    /// one layer on both sides along a row, column or diagonal, nearer by more than this
    /// fraction of its depth) is a far sample seen through a crack of the magnified near
    /// surface; it is uncovered so that the hole fill completes the near surface. 0 turns the
    /// test off.
    pub see_through_margin: f32,
}

impl Default for TransferSettings {
    fn default() -> Self {
        TransferSettings {
            order: TransferOrder::default(),
            resample: Resample::default(),
            depth_tolerance: 0.05,
            merge_margin: 0.02,
            see_through_margin: 0.1,
        }
    }
}

impl TransferSettings {
    /// Fails for negative or non-finite tolerances.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("depth_tolerance", self.depth_tolerance),
            ("merge_margin", self.merge_margin),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(IbrError::Invalid(format!(
                    "transfer setting {name} = {v} is outside [0, 1)"
                )));
            }
        }
        Ok(())
    }
}

const EMPTY: u64 = u64::MAX;

/// Most visibility slots per target pixel (one per splat task).
const MAX_SLOTS: usize = 4;

/// The largest number of references one [`ForwardTransfer::run`] merges.
pub const MAX_REFERENCES: usize = u16::MAX as usize;

/// Forward transfer into one target frame, with its reusable buffers.
///
/// Allocated once per view; [`ForwardTransfer::run`] reuses the buffers while the target size is
/// unchanged.
#[derive(Debug, Default)]
pub struct ForwardTransfer {
    /// Packed `depth bits << 32 | source index` per target pixel; all [`EMPTY`] between runs.
    vis: Vec<AtomicU64>,
    source: Vec<u32>,
    reference: Vec<u16>,
    maps: Vec<TransferMap>,
    flags: Vec<bool>,
    scratch: Vec<RowScratch>,
    splat_scratch: Vec<SplatScratch>,
}

impl ForwardTransfer {
    /// Empty buffers; they grow on the first run.
    pub fn new() -> Self {
        Self::default()
    }

    /// Transfers `views` into `frame` (which keeps its size), `maps[i]` carrying `views[i]` into
    /// the target. Every pixel of `frame` is rewritten: covered ones get colour, target depth
    /// and layer id, the others are cleared.
    pub fn run(
        &mut self,
        frame: &mut Frame,
        views: &[&ReferenceView],
        maps: &[TransferMap],
        settings: &TransferSettings,
    ) -> Result<()> {
        settings.validate()?;
        if views.len() != maps.len() {
            return Err(IbrError::Invalid(format!(
                "{} reference views and {} transfer maps",
                views.len(),
                maps.len()
            )));
        }
        let sources = views;
        if sources.len() > MAX_REFERENCES {
            return Err(IbrError::Invalid(format!(
                "{} reference views given, at most {MAX_REFERENCES} can be merged",
                sources.len()
            )));
        }
        for (r, view) in views.iter().enumerate() {
            let f = &view.frame;
            let n = f.width() as usize * f.height() as usize;
            if f.color.len() != n || f.depth.len() != n || f.layer.len() != n {
                return Err(IbrError::Invalid(format!(
                    "reference view {r}: buffers do not match its {}x{} size",
                    f.width(),
                    f.height()
                )));
            }
        }
        let n = frame.len();
        if frame.depth.len() != n || frame.layer.len() != n {
            return Err(IbrError::Invalid(
                "target frame buffers do not match its size".into(),
            ));
        }
        let slots = task_pool().thread_num().clamp(1, MAX_SLOTS);
        if self.vis.len() != n * slots {
            self.vis.clear();
            self.vis.resize_with(n * slots, || AtomicU64::new(EMPTY));
        }
        if self.splat_scratch.len() < slots {
            self.splat_scratch.resize_with(slots, SplatScratch::default);
        }
        self.source.resize(n, 0);
        self.reference.resize(n, 0);
        self.maps.clear();
        self.maps.extend_from_slice(maps);
        if sources.is_empty() {
            frame.clear();
            return Ok(());
        }
        for (r, (view, map)) in views.iter().zip(maps).enumerate() {
            let target = Target {
                width: frame.width(),
                height: frame.height(),
            };
            match settings.order {
                TransferOrder::ZBuffer => splat_zbuffer(
                    view,
                    map.kernel(),
                    target,
                    &self.vis,
                    slots,
                    &mut self.splat_scratch,
                ),
                TransferOrder::OcclusionCompatible => splat_painter(
                    view,
                    map,
                    target,
                    &mut self.vis,
                    slots,
                    &mut self.splat_scratch[0],
                ),
            }
            let job = Resolve {
                view,
                kernel: *map.kernel(),
                target,
                reference: r as u16,
                first: r == 0,
                settings: *settings,
            };
            job.run(
                frame,
                slots,
                &mut self.vis,
                &mut self.source,
                &mut self.reference,
                &mut self.scratch,
            );
        }
        if settings.see_through_margin > 0.0 {
            self.remove_see_through(frame, settings.see_through_margin);
        }
        Ok(())
    }

    /// Uncovers far samples seen through cracks of a nearer surface (see
    /// [`TransferSettings::see_through_margin`]). Decisions are taken on the frame as the
    /// transfer left it, then applied.
    fn remove_see_through(&mut self, frame: &mut Frame, margin: f32) {
        let w = frame.width() as usize;
        let h = frame.height() as usize;
        let n = w * h;
        if frame.depth.len() != n || frame.layer.len() != n {
            return;
        }
        self.flags.clear();
        self.flags.resize(n, false);
        let tasks = task_count(h);
        let per = h.div_ceil(tasks);
        let (depth, layer) = (&frame.depth, &frame.layer);
        let keep = 1.0 - margin;
        task_pool().scope(|scope| {
            for (band, flags) in self.flags.chunks_mut(per * w).enumerate() {
                scope.spawn(async move {
                    for (r, flags) in flags.chunks_exact_mut(w).enumerate() {
                        let y = band * per + r;
                        let interior_row = y >= 2 && y + 2 < h;
                        for (x, flag) in flags.iter_mut().enumerate() {
                            let i = y * w + x;
                            *flag = if interior_row && x >= 2 && x + 2 < w {
                                see_through_interior(depth, layer, w, i, keep)
                            } else {
                                see_through(depth, layer, w, h, i, keep)
                            };
                        }
                    }
                });
            }
        });
        for ((&f, l), (c, d)) in self
            .flags
            .iter()
            .zip(frame.layer.iter_mut())
            .zip(frame.color.iter_mut().zip(frame.depth.iter_mut()))
        {
            if f {
                *l = NO_LAYER;
                *c = [0; 4];
                *d = 0.0;
            }
        }
    }

    /// Per target pixel, the index (in its reference's buffers) of the reference pixel that
    /// covers it; meaningful only where the transferred frame is covered.
    pub fn source(&self) -> &[u32] {
        &self.source
    }

    /// Per target pixel, which of the references given to [`ForwardTransfer::run`] covers it;
    /// meaningful only where the transferred frame is covered.
    pub fn reference(&self) -> &[u16] {
        &self.reference
    }

    /// The maps of the last run, in the order of its references.
    pub fn maps(&self) -> &[TransferMap] {
        &self.maps
    }
}

#[derive(Clone, Copy)]
struct Target {
    width: u32,
    height: u32,
}

/// Bevy's compute pool, created with default settings when no Bevy app made it.
pub(crate) fn task_pool() -> &'static TaskPool {
    ComputeTaskPool::get_or_init(TaskPool::default)
}

/// How many pieces to cut `rows` rows into for the pool: a few per thread, for balance.
pub(crate) fn task_count(rows: usize) -> usize {
    (task_pool().thread_num().max(1) * 4).clamp(1, rows.max(1))
}

/// Bits of the column in a packed source position (`y << SOURCE_X_BITS | x`).
const SOURCE_X_BITS: u32 = 14;
const _: () = assert!(crate::render::frame::MAX_DIMENSION <= 1 << SOURCE_X_BITS);
/// Bits of each coordinate of the sub-pixel landing offset.
const SUBPIXEL_BITS: u32 = 6;
const SUBPIXEL: f32 = (1 << SUBPIXEL_BITS) as f32;

/// The visibility key of a sample: from the high bits down, the target depth (the upper 24
/// bits of its `f32` pattern: positive floats order like their bits, and 15 mantissa bits are a
/// relative 3e-5), the packed source position (28 bits) and the sample's landing point inside
/// the target pixel (6 bits a coordinate), which the resolve needs and so does not recompute.
#[inline(always)]
fn pack_key(z: f32, src: u32, fx: f32, fy: f32) -> u64 {
    // Rounded, so that the pixel centre (0.5) is exact; the last step is 63/64.
    let q = |v: f32| ((v * SUBPIXEL + 0.5) as u32).min((1 << SUBPIXEL_BITS) - 1);
    let low = ((src as u64) << 12) | ((q(fx) << SUBPIXEL_BITS) | q(fy)) as u64;
    ((z.to_bits() as u64 >> 8) << 40) | low
}

/// `(depth, source x, source y, landing offset in the pixel)` of a key.
#[inline(always)]
fn unpack_key(key: u64) -> (f32, u32, u32, glam::Vec2) {
    let z = f32::from_bits(((key >> 40) as u32) << 8);
    let src = (key >> 12) as u32 & ((1 << 28) - 1);
    let mask = (1 << SUBPIXEL_BITS) - 1;
    let fx = ((key >> SUBPIXEL_BITS) & mask) as f32;
    let fy = (key & mask) as f32;
    let off = glam::Vec2::new(fx / SUBPIXEL, fy / SUBPIXEL);
    (
        z,
        src & ((1 << SOURCE_X_BITS) - 1),
        src >> SOURCE_X_BITS,
        off,
    )
}

/// The target pixels and keys of one reference row: `ti[x]` is the target pixel index of
/// pixel `x` (`u32::MAX` when it has no valid depth or does not land in the target) and
/// `key[x]` its visibility key. Branch-free over the row, so that it vectorises.
fn row_keys(
    k: &Kernel,
    y: u32,
    depth: &[f32],
    layer: &[LayerId],
    t: Target,
    ti: &mut [u32],
    key: &mut [u64],
) {
    let row = k.row_start(y as f32 + 0.5);
    let (tw, th) = (t.width as f32, t.height as f32);
    let n = depth.len().min(layer.len()).min(ti.len()).min(key.len());
    let (depth, layer, ti, key) = (&depth[..n], &layer[..n], &mut ti[..n], &mut key[..n]);
    let src_row = y << SOURCE_X_BITS;
    for x in 0..n {
        let d = depth[x];
        let h = k.point(row, x as f32 + 0.5, d);
        let inv = 1.0 / h.z;
        let tx = h.x * inv;
        let ty = h.y * inv;
        // Written so that NaN fails every test.
        let ok = layer[x] != NO_LAYER
            && d > 0.0
            && d < f32::INFINITY
            && h.z > 0.0
            && tx >= 0.0
            && ty >= 0.0
            && tx < tw
            && ty < th;
        let (ix, iy) = (tx as u32, ty as u32);
        ti[x] = if ok { iy * t.width + ix } else { u32::MAX };
        key[x] = pack_key(h.z, x as u32 | src_row, tx - ix as f32, ty - iy as f32);
    }
}

/// Per-task row buffers of the splat.
#[derive(Clone, Debug, Default)]
pub(crate) struct SplatScratch {
    ti: Vec<u32>,
    key: Vec<u64>,
}

impl SplatScratch {
    fn resize(&mut self, w: usize) {
        self.ti.resize(w, u32::MAX);
        self.key.resize(w, EMPTY);
    }
}

/// The z-buffer splat. Each task takes a band of reference rows and owns one slot of every
/// target pixel (`vis[pixel * slots + task]`): it keeps the smallest key that lands there, with
/// plain loads and stores (no read-modify-write, no lock), and the resolve takes the smallest
/// slot. Deterministic, whatever the thread timing.
fn splat_zbuffer(
    view: &ReferenceView,
    k: &Kernel,
    t: Target,
    vis: &[AtomicU64],
    slots: usize,
    scratch: &mut [SplatScratch],
) {
    let f = &view.frame;
    let w = f.width() as usize;
    let rows = f.height() as usize;
    let tasks = slots.min(scratch.len()).max(1);
    let per = rows.div_ceil(tasks);
    let k = *k;
    task_pool().scope(|scope| {
        let bands = f
            .depth
            .chunks(per * w)
            .zip(f.layer.chunks(per * w))
            .zip(scratch.iter_mut());
        for (task, ((depth, layer), s)) in bands.enumerate() {
            scope.spawn(async move {
                s.resize(w);
                for (r, (depth, layer)) in
                    depth.chunks_exact(w).zip(layer.chunks_exact(w)).enumerate()
                {
                    let y = (task * per + r) as u32;
                    row_keys(&k, y, depth, layer, t, &mut s.ti, &mut s.key);
                    for (&ti, &key) in s.ti.iter().zip(&s.key) {
                        if ti == u32::MAX {
                            continue;
                        }
                        if let Some(slot) = vis.get(ti as usize * slots + task)
                            && key < slot.load(Ordering::Relaxed)
                        {
                            slot.store(key, Ordering::Relaxed);
                        }
                    }
                }
            });
        }
    });
}

/// Whether covered pixel `i` lies in a gap of at most two pixels between nearer samples of one
/// layer (depth below `keep` times its own) along a row, column or diagonal.
#[inline]
fn see_through(depth: &[f32], layer: &[LayerId], w: usize, h: usize, i: usize, keep: f32) -> bool {
    let (Some(&z), Some(&l)) = (depth.get(i), layer.get(i)) else {
        return false;
    };
    if l == NO_LAYER {
        return false;
    }
    let limit = z * keep;
    let (x, y) = ((i % w) as isize, (i / w) as isize);
    // The nearer sample's layer at offset k along (dx, dy), if any.
    let nearer = |dx: isize, dy: isize| -> Option<LayerId> {
        let (qx, qy) = (x + dx, y + dy);
        if qx < 0 || qy < 0 || qx as usize >= w || qy as usize >= h {
            return None;
        }
        let q = qy as usize * w + qx as usize;
        let lq = *layer.get(q)?;
        (lq != NO_LAYER && *depth.get(q)? < limit).then_some(lq)
    };
    for (dx, dy) in [(1isize, 0isize), (0, 1), (1, 1), (1, -1)] {
        let Some(a) = nearer(-dx, -dy).or_else(|| nearer(-2 * dx, -2 * dy)) else {
            continue;
        };
        let Some(b) = nearer(dx, dy).or_else(|| nearer(2 * dx, 2 * dy)) else {
            continue;
        };
        if a == b {
            return true;
        }
    }
    false
}

/// [`see_through`] for a pixel at least two pixels from every border: no coordinate checks,
/// and a quick exit when no 8-neighbour is nearer (the common case).
#[inline(always)]
fn see_through_interior(depth: &[f32], layer: &[LayerId], w: usize, i: usize, keep: f32) -> bool {
    let (Some(&z), Some(&l)) = (depth.get(i), layer.get(i)) else {
        return false;
    };
    if l == NO_LAYER {
        return false;
    }
    let limit = z * keep;
    let near = |j: usize| matches!((layer.get(j), depth.get(j)), (Some(&lj), Some(&dj)) if lj != NO_LAYER && dj < limit);
    let any = near(i - 1)
        | near(i + 1)
        | near(i - w)
        | near(i + w)
        | near(i - w - 1)
        | near(i - w + 1)
        | near(i + w - 1)
        | near(i + w + 1);
    if !any {
        return false;
    }
    let side = |a: usize, b: usize| -> Option<LayerId> {
        if near(a) {
            layer.get(a).copied()
        } else if near(b) {
            layer.get(b).copied()
        } else {
            None
        }
    };
    for d in [1, w, w + 1, w - 1] {
        if let (Some(a), Some(b)) = (side(i - d, i - 2 * d), side(i + d, i + 2 * d))
            && a == b
        {
            return true;
        }
    }
    false
}

/// A range of reference rows or columns scanned in one direction.
#[derive(Clone, Copy, Debug)]
struct Span {
    start: u32,
    end: u32,
    forward: bool,
}

impl Span {
    fn iter(self) -> impl Iterator<Item = u32> {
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
fn split_axis(n: u32, p: f64, toward: bool) -> [Span; 2] {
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
/// (rows, columns) span pairs, each scanned row by row.
fn painter_sheets(w: u32, h: u32, e: DVec3) -> Vec<(Span, Span)> {
    let scale = e.length();
    if !(scale > 0.0) || !e.is_finite() {
        // Coincident centres: no parallax, any order.
        return vec![(
            Span {
                start: 0,
                end: h,
                forward: true,
            },
            Span {
                start: 0,
                end: w,
                forward: true,
            },
        )];
    }
    let en = e / scale;
    if en.z.abs() < 1e-12 {
        // Epipole at infinity in direction (e_x, e_y): scan along that direction everywhere.
        let fx = en.x >= 0.0;
        let fy = en.y >= 0.0;
        return vec![(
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
        )];
    }
    let toward = en.z > 0.0;
    let (px, py) = (en.x / en.z, en.y / en.z);
    let cols = split_axis(w, px, toward);
    let rows = split_axis(h, py, toward);
    let mut sheets = Vec::with_capacity(4);
    for r in rows {
        for c in cols {
            if r.start < r.end && c.start < c.end {
                sheets.push((r, c));
            }
        }
    }
    sheets
}

fn splat_painter(
    view: &ReferenceView,
    map: &TransferMap,
    t: Target,
    vis: &mut [AtomicU64],
    slots: usize,
    s: &mut SplatScratch,
) {
    let f = &view.frame;
    let w = f.width();
    let k = map.kernel();
    s.resize(w as usize);
    for (rows, cols) in painter_sheets(w, f.height(), map.epipole()) {
        for y in rows.iter() {
            let base = y as usize * w as usize;
            let (Some(depth), Some(layer)) = (
                f.depth.get(base..base + w as usize),
                f.layer.get(base..base + w as usize),
            ) else {
                continue;
            };
            row_keys(k, y, depth, layer, t, &mut s.ti, &mut s.key);
            for x in cols.iter() {
                let (Some(&ti), Some(&key)) = (s.ti.get(x as usize), s.key.get(x as usize)) else {
                    continue;
                };
                if ti != u32::MAX
                    && let Some(slot) = vis.get_mut(ti as usize * slots)
                {
                    *slot.get_mut() = key;
                }
            }
        }
    }
}

/// One reference's resolve pass into the target frame.
struct Resolve<'a> {
    view: &'a ReferenceView,
    kernel: Kernel,
    target: Target,
    reference: u16,
    first: bool,
    settings: TransferSettings,
}

/// Per-task row buffers of the resolve, as a structure of arrays so that the arithmetic pass
/// vectorises.
#[derive(Clone, Debug, Default)]
pub(crate) struct RowScratch {
    live: Vec<bool>,
    src: Vec<u32>,
    z: Vec<f32>,
    sd: Vec<f32>,
    sl: Vec<LayerId>,
    sc: Vec<[u8; 4]>,
    sx: Vec<f32>,
    sy: Vec<f32>,
    mx: Vec<f32>,
    my: Vec<f32>,
    x0: Vec<i32>,
    y0: Vec<i32>,
    wx: Vec<u32>,
    wy: Vec<u32>,
}

impl RowScratch {
    fn resize(&mut self, w: usize) {
        self.live.resize(w, false);
        self.src.resize(w, 0);
        self.z.resize(w, 0.0);
        self.sd.resize(w, 0.0);
        self.sl.resize(w, NO_LAYER);
        self.sc.resize(w, [0; 4]);
        for v in [&mut self.sx, &mut self.sy, &mut self.mx, &mut self.my] {
            v.resize(w, 0.0);
        }
        self.x0.resize(w, 0);
        self.y0.resize(w, 0);
        self.wx.resize(w, 0);
        self.wy.resize(w, 0);
    }
}

impl Resolve<'_> {
    fn run(
        &self,
        frame: &mut Frame,
        slots: usize,
        vis: &mut [AtomicU64],
        source: &mut [u32],
        reference: &mut [u16],
        scratch: &mut Vec<RowScratch>,
    ) {
        let w = self.target.width as usize;
        let rows = self.target.height as usize;
        let tasks = task_count(rows);
        let per_rows = rows.div_ceil(tasks);
        let chunk = per_rows * w;
        if scratch.len() < tasks {
            scratch.resize_with(tasks, RowScratch::default);
        }
        task_pool().scope(|scope| {
            let parts = frame
                .color
                .chunks_mut(chunk)
                .zip(frame.depth.chunks_mut(chunk))
                .zip(frame.layer.chunks_mut(chunk))
                .zip(vis.chunks_mut(chunk * slots))
                .zip(source.chunks_mut(chunk))
                .zip(reference.chunks_mut(chunk))
                .zip(scratch.iter_mut());
            for (band, ((((((color, depth), layer), vis), source), reference), scratch)) in
                parts.enumerate()
            {
                let y0 = band * per_rows;
                scope.spawn(async move {
                    scratch.resize(w);
                    let rows = color
                        .chunks_exact_mut(w)
                        .zip(depth.chunks_exact_mut(w))
                        .zip(layer.chunks_exact_mut(w))
                        .zip(vis.chunks_exact_mut(w * slots))
                        .zip(source.chunks_exact_mut(w))
                        .zip(reference.chunks_exact_mut(w));
                    for (r, (((((color, depth), layer), vis), source), reference)) in
                        rows.enumerate()
                    {
                        let out = RowOut {
                            color,
                            depth,
                            layer,
                            source,
                            reference,
                        };
                        self.row(y0 + r, slots, vis, out, scratch);
                    }
                });
            }
        });
    }

    /// One target row: decode the winners (scalar gathers), carry every pixel centre back into
    /// the reference (branch-free arithmetic over the row), then sample (scalar gathers).
    fn row(
        &self,
        y: usize,
        slots: usize,
        vis: &mut [AtomicU64],
        out: RowOut<'_>,
        s: &mut RowScratch,
    ) {
        let f = &self.view.frame;
        let rw = f.width() as usize;
        let n = f.depth.len().min(f.layer.len()).min(f.color.len());
        let keep = 1.0 - self.settings.merge_margin;
        let py = y as f32 + 0.5;
        let first = self.first;

        // 1. Decode.
        for (x, cell) in vis.chunks_exact_mut(slots.max(1)).enumerate() {
            let mut key = EMPTY;
            for slot in cell.iter_mut() {
                key = key.min(*slot.get_mut());
                *slot.get_mut() = EMPTY;
            }
            let px = x as f32 + 0.5;
            let mut live = key != EMPTY && n > 0;
            let (z, sx, sy, off) = unpack_key(key);
            if live && !first && out.layer[x] != NO_LAYER && !(z < out.depth[x] * keep) {
                live = false;
            }
            let i = (sy as usize * rw + sx as usize).min(n.saturating_sub(1));
            s.live[x] = live;
            if live {
                s.src[x] = i as u32;
                s.z[x] = z;
                s.sd[x] = f.depth[i];
                s.sl[x] = f.layer[i];
                s.sc[x] = f.color[i];
                s.sx[x] = sx as f32 + 0.5;
                s.sy[x] = sy as f32 + 0.5;
                s.mx[x] = x as f32 + off.x;
                s.my[x] = py - 0.5 + off.y;
            } else {
                // Harmless values for the arithmetic pass.
                s.z[x] = 1.0;
                s.sd[x] = 1.0;
                s.sx[x] = px;
                s.sy[x] = py;
                s.mx[x] = px;
                s.my[x] = py;
            }
        }

        if self.settings.resample == Resample::Bilinear {
            // 2. The preimage of each pixel centre, `u = x_s + J^-1 (p - m)`, with the Jacobian
            // of the transfer at the sample's landing point `m` and depth (d(h / h_z)/dx with
            // h = Z (B x) + b4 and Z held fixed is (Z / h_z) (c - m c_z), h_z the target depth;
            // the inverse-depth gradient adds a term of the order of the parallax times the
            // surface slope, negligible over the sub-pixel distance corrected here); then the
            // bilinear cell and weights (1/256) of `u`.
            let k = &self.kernel;
            let (c0, c1) = (k.c0, k.c1);
            let w = s.live.len();
            let (sx, sy, mx, my, z, sd) = (
                &s.sx[..w],
                &s.sy[..w],
                &s.mx[..w],
                &s.my[..w],
                &s.z[..w],
                &s.sd[..w],
            );
            let (x0s, y0s, wxs, wys) = (
                &mut s.x0[..w],
                &mut s.y0[..w],
                &mut s.wx[..w],
                &mut s.wy[..w],
            );
            for x in 0..w {
                let (mx, my) = (mx[x], my[x]);
                let j00 = c0.x - mx * c0.z;
                let j10 = c0.y - my * c0.z;
                let j01 = c1.x - mx * c1.z;
                let j11 = c1.y - my * c1.z;
                let det = (j00 * j11 - j01 * j10) * sd[x];
                let scale = if det.abs() > 1e-8 * z[x] {
                    z[x] / det
                } else {
                    0.0
                };
                let dx = (x as f32 + 0.5) - mx;
                let dy = py - my;
                let du = ((j11 * dx - j01 * dy) * scale).clamp(-1.0, 1.0);
                let dv = ((j00 * dy - j10 * dx) * scale).clamp(-1.0, 1.0);
                let fx = sx[x] + du - 0.5;
                let fy = sy[x] + dv - 0.5;
                let x0 = floor_i32(fx);
                let y0 = floor_i32(fy);
                x0s[x] = x0;
                y0s[x] = y0;
                wxs[x] = ((fx - x0 as f32) * 256.0) as i32 as u32 & 0x1ff;
                wys[x] = ((fy - y0 as f32) * 256.0) as i32 as u32 & 0x1ff;
            }
        }

        // 3. Sample and write.
        let bilinear = self.settings.resample == Resample::Bilinear;
        let tol = self.settings.depth_tolerance;
        let (rw_i, rh_i) = (rw as i32, f.height() as i32);
        for x in 0..s.live.len() {
            if !s.live[x] {
                if first {
                    out.color[x] = [0; 4];
                    out.depth[x] = 0.0;
                    out.layer[x] = NO_LAYER;
                }
                continue;
            }
            let (sl, sdep) = (s.sl[x], s.sd[x]);
            let c = if bilinear {
                let (x0, y0, wx, wy) = (s.x0[x], s.y0[x], s.wx[x].min(256), s.wy[x].min(256));
                let (in_x0, in_x1) = (x0 >= 0 && x0 < rw_i, x0 + 1 >= 0 && x0 + 1 < rw_i);
                let (in_y0, in_y1) = (y0 >= 0 && y0 < rh_i, y0 + 1 >= 0 && y0 + 1 < rh_i);
                let cx0 = x0.clamp(0, rw_i - 1) as usize;
                let cx1 = (x0 + 1).clamp(0, rw_i - 1) as usize;
                let cy0 = y0.clamp(0, rh_i - 1) as usize * rw;
                let cy1 = (y0 + 1).clamp(0, rh_i - 1) as usize * rw;
                let taps = [
                    (cy0 + cx0, in_x0 & in_y0, (256 - wx) * (256 - wy)),
                    (cy0 + cx1, in_x1 & in_y0, wx * (256 - wy)),
                    (cy1 + cx0, in_x0 & in_y1, (256 - wx) * wy),
                    (cy1 + cx1, in_x1 & in_y1, wx * wy),
                ];
                let nearest = (wx >= 128) as usize + 2 * (wy >= 128) as usize;
                let tol = tol * sdep;
                let (mut lo, mut hi, mut total, mut valid) = (0u64, 0u64, 0u32, 0u32);
                for (k, &(t, inside, wt)) in taps.iter().enumerate() {
                    let t = t.min(n - 1);
                    let ok = inside & (f.layer[t] == sl) & ((f.depth[t] - sdep).abs() <= tol);
                    let wt = if ok { wt } else { 0 };
                    valid |= (ok as u32) << k;
                    let c = u32::from_le_bytes(f.color[t]) as u64;
                    lo += wt as u64 * ((c & 0xff) | ((c & 0xff_0000) << 16));
                    hi += wt as u64 * (((c >> 8) & 0xff) | ((c & 0xff00_0000) << 8));
                    total += wt;
                }
                if valid & (1 << nearest) == 0 {
                    // The pixel centre is beyond the surface's silhouette.
                    if first {
                        out.color[x] = [0; 4];
                        out.depth[x] = 0.0;
                        out.layer[x] = NO_LAYER;
                    }
                    continue;
                }
                let lane = |v: u64, sh: u32| (v >> sh) & 0xffff_ffff;
                if total == 65536 {
                    let r = |v: u64, sh: u32| ((lane(v, sh) + 32768) >> 16) as u8;
                    [r(lo, 0), r(hi, 0), r(lo, 32), r(hi, 32)]
                } else {
                    let t = total.max(1) as u64;
                    let r = |v: u64, sh: u32| ((lane(v, sh) + (t >> 1)) / t).min(255) as u8;
                    [r(lo, 0), r(hi, 0), r(lo, 32), r(hi, 32)]
                }
            } else {
                s.sc[x]
            };
            out.color[x] = c;
            out.depth[x] = s.z[x];
            out.layer[x] = sl;
            out.source[x] = s.src[x];
            out.reference[x] = self.reference;
        }
    }
}

/// One target row of the outputs.
struct RowOut<'a> {
    color: &'a mut [[u8; 4]],
    depth: &'a mut [f32],
    layer: &'a mut [LayerId],
    source: &'a mut [u32],
    reference: &'a mut [u16],
}

/// `floor(x)` as an integer, for `|x|` well inside the `i32` range (no library call on targets
/// without SSE4.1).
#[inline(always)]
pub(crate) fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    i - ((i as f32) > x) as i32
}

/// `ceil(x)` as an integer (see [`floor_i32`]).
#[inline(always)]
pub(crate) fn ceil_i32(x: f32) -> i32 {
    let i = x as i32;
    i + ((i as f32) < x) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spans(n: u32, p: f64, toward: bool) -> Vec<Vec<u32>> {
        split_axis(n, p, toward)
            .iter()
            .map(|s| s.iter().collect())
            .collect()
    }

    #[test]
    fn axis_split_scans_toward_and_away_from_the_epipole() {
        assert_eq!(spans(5, 2.2, true), vec![vec![0, 1], vec![4, 3, 2]]);
        assert_eq!(spans(5, 2.2, false), vec![vec![1, 0], vec![2, 3, 4]]);
        // Epipole left of the image: everything is after it.
        assert_eq!(spans(3, -4.0, true), vec![vec![], vec![2, 1, 0]]);
        // Right of the image: everything before it.
        assert_eq!(spans(3, 10.0, true), vec![vec![0, 1, 2], vec![]]);
    }

    #[test]
    fn sheet_counts_follow_the_epipole_placement() {
        let count = |ex: f64, ey: f64| painter_sheets(10, 8, DVec3::new(ex, ey, 1.0)).len();
        assert_eq!(count(5.0, 4.0), 4);
        assert_eq!(count(5.0, -3.0), 2);
        assert_eq!(count(-3.0, 4.0), 2);
        assert_eq!(count(20.0, 20.0), 1);
        assert_eq!(painter_sheets(10, 8, DVec3::ZERO).len(), 1);
    }

    #[test]
    fn projective_map_matches_calibrated_map() {
        let k = crate::camera::Intrinsics::new(300.0, DVec2::new(160.0, 120.0));
        let a = Camera::new(k, crate::camera::Pose::IDENTITY);
        let pose = crate::camera::Pose::new(
            crate::camera::rotation(DVec3::Y, 0.1),
            DVec3::new(0.3, 0.1, -0.2),
        );
        let b = Camera::new(k, pose);
        let m = TransferMap::new(&a, &b).unwrap();
        let p = TransferMap::from_projective(m.b(), m.b4()).unwrap();
        let e = p.epipole() / p.epipole().z - m.epipole() / m.epipole().z;
        assert!(e.length() < 1e-9, "{e}");
        assert!(m.epipole().z * p.epipole().z > 0.0);
        assert!(TransferMap::from_projective(DMat3::ZERO, DVec3::X).is_err());
    }
}
