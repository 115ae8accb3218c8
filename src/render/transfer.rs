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
//! itself and one reciprocal gives both coordinates. Along a reference row `B x` is affine in
//! the column: the row's start and step are computed once a row and each pixel evaluates
//! `start + column * step` (the incremental form without accumulated rounding), so a pixel costs
//! six multiply-adds and one reciprocal, no matrix product. A row is transferred as a structure
//! of arrays with no branches, so the compiler vectorises it.
//!
//! # Resampling
//! With [`Resample::Bilinear`] (the default) each reference sample also carries the colour the
//! target pixel it lands on should get: that pixel's centre is taken back into the reference by
//! the local inverse Jacobian of the transfer (exact to first order: `u = x + J^-1 (p - m)`, `m`
//! the landing point), and the reference is sampled bilinearly at `u`, using only taps of the
//! sample's layer whose depth is continuous with its own (renormalised weights; the common
//! case, a cell wholly on the sample's surface, is tested without branches next to the sample).
//! That removes the half-pixel jitter of nearest-pixel splatting: on a smooth surface the result
//! is within a fraction of a dB of exact geometry with bilinear resampling. When the tap nearest
//! to `u` is not on the sample's surface, the pixel centre lies beyond the surface's silhouette
//! and the sample does not cover the pixel (the hole fill then shows what is behind, instead of
//! the silhouette growing by up to a pixel). [`Resample::Nearest`] copies the sample's colour.
//!
//! # Visibility
//! Several reference pixels may land on one target pixel. Two orders decide which one shows
//! ([`TransferOrder`]):
//! - [`TransferOrder::ZBuffer`]: the nearest wins. The target rows are split into two bands per
//!   thread of Bevy's compute task pool, and each band's task owns that band's visibility slots
//!   and target pixels (disjoint slices, no atomics, no lock): it transfers every reference row
//!   that can land in the band (a conservative bound from the row's depth range) and keeps, per
//!   target pixel, the key of the nearest sample so far (`depth bits << 32 | source position`;
//!   positive `f32` depths order like their bit patterns), writing that sample's colour, depth
//!   and layer straight into the target: there is no resolve pass over the frame, and a band's
//!   buffers stay in its core's cache. Ties go to the lower source position, so the result does
//!   not depend on thread timing. (A single buffer updated with `AtomicU64::fetch_min` gives the same keys, but cannot
//!   keep a colour with its key, and its locked operations cost more than the rows two bands
//!   both transfer.)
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
//!   and every pixel is scanned along that direction. The painter is sequential.
//!
//! Where the view magnifies a surface, the samples land apart and leave cracks between them. With
//! [`TransferSettings::splat_cells`] (the default) the z-buffer transfer of the first reference
//! closes most of them itself: a reference cell (a pixel's square to the next column and row)
//! whose four corners lie on one surface is drawn over every target pixel centre its image
//! covers, with the bilinear colour at that centre's preimage, which is the colour the EWA's tent
//! would give the crack (`tests/transfer.rs`: within a level of the bilinear interpolation at
//! the exact preimage, and as close to the exact render as the hole-filled view, 2 dB closer
//! beside silhouettes). Cells across a silhouette are not drawn, and their holes are classified
//! and filled as the paper has it.
//!
//! After the splat, far samples seen through one- or two-pixel cracks of a nearer magnified
//! surface are removed ([`TransferSettings::see_through_margin`]) so that the hole fill completes
//! the near surface.
//!
//! # Several references
//! [`ForwardTransfer::run`] transfers a list of references into one frame in turn. The first one
//! fills the frame; each later one fills what is still empty and replaces a covered pixel only
//! where it is nearer by the relative margin [`TransferSettings::merge_margin`], so the earlier
//! references have priority where both see the same surface. A later reference is splatted into
//! a second set of slots, and its band merged right after (that merge empties those slots again).
//! Per target pixel the key of the winning sample stays, with the reference that won it, and
//! [`ForwardTransfer::sample`] gives them back to the EWA fill.

use bevy::tasks::{ComputeTaskPool, TaskPool};
use glam::{DMat3, DVec2, DVec3, Vec3};

use crate::camera::Camera;
use crate::error::{IbrError, Result, ensure_finite};
use crate::geometry::trifocal::{Trifocal, perpendicular_line};
use crate::render::cpu;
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

    /// The transfer's Jacobian at fixed depth where a sample lands at `(mx, my)`, with
    /// `zs = Z / h_z` (its depth over the third coordinate of [`Kernel::point`]):
    /// `(Z / h_z) (c_j,xy - m c_j,z)` for reference axis `j`, as `[a00, a10, a01, a11]` (column
    /// `j` is the image of a step along reference axis `j`).
    #[inline(always)]
    pub(crate) fn jacobian(&self, mx: f32, my: f32, zs: f32) -> [f32; 4] {
        [
            (self.c0.x - mx * self.c0.z) * zs,
            (self.c0.y - my * self.c0.z) * zs,
            (self.c1.x - mx * self.c1.z) * zs,
            (self.c1.y - my * self.c1.z) * zs,
        ]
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

    /// The map of `reference` into `target` through the trilinear tensor, as the paper renders
    /// a novel view: `partner` is the other view of the reference pair. The pair's `<1, 2, 2>`
    /// seed ([`Trifocal::seed`] of `P2 = [A | a4] = [K2 R12 K1^-1 | K2 t12]` in the reference's
    /// pixel frame) is updated for the target by [`Trifocal::avidan_shashua`] with the target's
    /// motion from the partner (`R' = K_v R_v2 K2^-1`, `t' = K_v t_v2`), and the map is read
    /// from that tensor ([`TransferMap::from_tensor`]). It equals [`TransferMap::new`] up to
    /// rounding (tested to 1e-6 px); depths are metric.
    ///
    /// Fails like [`TransferMap::new`] for invalid cameras, and with
    /// [`IbrError::Degenerate`] when the partner shares the reference's centre (no baseline:
    /// the tensor does not determine the target).
    pub fn by_tensor(reference: &Camera, partner: &Camera, target: &Camera) -> Result<TransferMap> {
        reference
            .validate()
            .map_err(|e| context("reference camera", e))?;
        partner
            .validate()
            .map_err(|e| context("partner camera", e))?;
        target.validate().map_err(|e| context("target camera", e))?;
        let k1_inv = reference.intrinsics.inverse_matrix();
        let k2 = partner.intrinsics.matrix();
        let r12 = reference.relative_pose(partner);
        let a = k2 * r12.rotation * k1_inv;
        let a4 = k2 * r12.translation;
        let rv2 = partner.relative_pose(target);
        let kv = target.intrinsics.matrix();
        let r_prime = kv * rv2.rotation * partner.intrinsics.inverse_matrix();
        let t_prime = kv * rv2.translation;
        let g = Trifocal::seed(a, a4).avidan_shashua(&a, &r_prime, &t_prime);
        TransferMap::from_tensor(&g, &a, &a4)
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
#[serde(default)]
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
    /// On by default. Where the view magnifies the first reference (a reference cell covers more than
    /// [`CELL_MIN_AREA`] target pixels), splat each reference cell whose four corners lie on one
    /// surface over the target pixels it covers, each with the bilinear colour at its exact
    /// preimage, instead of the one pixel its sample lands in (z-buffer order, bilinear
    /// resampling). The magnification cracks the EWA would fill are then not left at all; the
    /// colour is the one the EWA's tent gives them (see
    /// [`EwaSettings::bilinear_when_magnified`](crate::render::ewa::EwaSettings)), at a fraction
    /// of the cost. Cells across a silhouette are not splatted; their holes go to the
    /// classification and the fills as before.
    pub splat_cells: bool,
}

/// The least area (target pixels) of a reference cell's image for [`TransferSettings::splat_cells`]
/// to splat it: below it the cracks are sparse and the EWA fills them.
pub const CELL_MIN_AREA: f32 = 1.25;

/// The largest entry of the transfer's Jacobian (target pixels per reference pixel) for which a
/// cell is splatted; beyond it (a magnification of more than this) the hole fill takes over.
const CELL_MAX_STRETCH: f32 = 4.0;

impl Default for TransferSettings {
    fn default() -> Self {
        TransferSettings {
            order: TransferOrder::default(),
            resample: Resample::default(),
            depth_tolerance: 0.05,
            merge_margin: 0.02,
            see_through_margin: 0.1,
            splat_cells: true,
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

/// Most bands (tasks) of the z-buffer splat.
const MAX_TASKS: usize = 8;

/// The largest number of references one [`ForwardTransfer::run`] merges.
pub const MAX_REFERENCES: usize = u16::MAX as usize;

/// Forward transfer into one target frame, with its reusable buffers.
///
/// Allocated once per view; [`ForwardTransfer::run`] reuses the buffers while the target size is
/// unchanged.
#[derive(Debug, Default)]
pub struct ForwardTransfer {
    /// Per target pixel, the key of the sample that holds it after a run ([`pack_key`],
    /// [`EMPTY`] for none): its depth and where it came from, for [`ForwardTransfer::sample`].
    vis: Vec<Slot>,
    /// The visibility slots of a later reference's pass; empty between passes.
    next: Vec<Slot>,
    /// Per target pixel, which reference holds it (kept only when a run merges several).
    reference: Vec<u16>,
    /// The width of each reference of the last run, to turn a key into a pixel index.
    widths: Vec<u32>,
    maps: Vec<TransferMap>,
    /// Per band of [`ForwardTransfer::remove_see_through`], its rows and the pixels it uncovers.
    see_through: Vec<SeeThroughScratch>,
    /// [`row_bounds`] of each reference (z-buffer only).
    bounds: Vec<Vec<[f32; 2]>>,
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
        if views.len() > MAX_REFERENCES {
            return Err(IbrError::Invalid(format!(
                "{} reference views given, at most {MAX_REFERENCES} can be merged",
                views.len()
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
        let several = views.len() > 1;
        self.vis.resize(n, EMPTY);
        if several {
            // `next` is empty between passes; a size change refills it.
            if self.next.len() != n {
                self.next.clear();
                self.next.resize(n, EMPTY);
            }
            self.reference.resize(n, 0);
        }
        self.maps.clear();
        self.maps.extend_from_slice(maps);
        self.widths.clear();
        self.widths.extend(views.iter().map(|v| v.frame.width()));
        if views.is_empty() {
            frame.clear();
            self.vis.fill(EMPTY);
            return Ok(());
        }
        let target = Target {
            width: frame.width(),
            height: frame.height(),
        };
        let pass = Pass {
            views,
            maps,
            settings: *settings,
            target,
        };
        match settings.order {
            TransferOrder::ZBuffer => {
                self.bounds.resize_with(views.len(), Vec::new);
                for (view, bounds) in views.iter().zip(&mut self.bounds) {
                    row_bounds(view, bounds);
                }
                // A few bands a thread, so that a thread slowed by other work is made up for; not many
                // more, since reference rows near a band border are transferred for both bands.
                let bands = (2 * task_pool().thread_num().max(1))
                    .min(MAX_TASKS)
                    .min(target.height as usize);
                if self.splat_scratch.len() != bands {
                    self.splat_scratch.resize_with(bands, SplatScratch::default);
                }
                let out = TargetBuffers::new(
                    &mut self.vis,
                    &mut self.next,
                    &mut self.reference,
                    several,
                    frame,
                );
                splat_zbuffer(&pass, &self.bounds, out, &mut self.splat_scratch);
            }
            TransferOrder::OcclusionCompatible => {
                if self.splat_scratch.is_empty() {
                    self.splat_scratch.push(SplatScratch::default());
                }
                self.vis.fill(EMPTY);
                for r in 0..views.len() {
                    let out = TargetBuffers::new(
                        &mut self.vis,
                        &mut self.next,
                        &mut self.reference,
                        several,
                        frame,
                    );
                    pass.painter(r, out, &mut self.splat_scratch[0]);
                }
            }
        }
        if settings.see_through_margin > 0.0 {
            self.remove_see_through(frame, settings.see_through_margin);
        }
        Ok(())
    }

    /// Uncovers far samples seen through cracks of a nearer surface (see
    /// [`TransferSettings::see_through_margin`]). Decisions are taken on the frame as the
    /// transfer left it (each band lists its pixels), then applied: one read of the frame and
    /// a write of the few pixels found.
    fn remove_see_through(&mut self, frame: &mut Frame, margin: f32) {
        let w = frame.width() as usize;
        let h = frame.height() as usize;
        let n = w * h;
        if frame.depth.len() != n || frame.layer.len() != n || w < 3 || h < 3 {
            return;
        }
        let tasks = task_count(h);
        let per = h.div_ceil(tasks);
        if self.see_through.len() != tasks {
            self.see_through
                .resize_with(tasks, SeeThroughScratch::default);
        }
        let (depth, layer) = (&frame.depth, &frame.layer);
        let keep = 1.0 - margin;
        task_pool().scope(|scope| {
            for (band, scratch) in self.see_through.iter_mut().enumerate() {
                let rows = (band * per).min(h)..((band + 1) * per).min(h);
                scope.spawn(async move { scratch.band(rows, depth, layer, w, keep) });
            }
        });
        for &i in self.see_through.iter().flat_map(|s| &s.found) {
            let i = i as usize;
            if let (Some(l), Some(c), Some(d)) = (
                frame.layer.get_mut(i),
                frame.color.get_mut(i),
                frame.depth.get_mut(i),
            ) {
                *l = NO_LAYER;
                *c = [0; 4];
                *d = 0.0;
            }
        }
    }

    /// The reference sample that target pixel `i` shows after the last run: which of the
    /// references given to [`ForwardTransfer::run`] it came from, and its pixel index in that
    /// reference's buffers. `None` where no sample landed; meaningful only where the
    /// transferred frame is covered (the see-through removal uncovers a few pixels that a
    /// sample had reached).
    #[inline]
    pub fn sample(&self, i: usize) -> Option<(usize, usize)> {
        let (r, x, y) = self.sample_xy(i)?;
        let w = *self.widths.get(r)? as usize;
        Some((r, y as usize * w + x as usize))
    }

    /// [`ForwardTransfer::sample`] with the reference pixel as its column and row.
    #[inline]
    pub(crate) fn sample_xy(&self, i: usize) -> Option<(usize, u32, u32)> {
        let key = *self.vis.get(i)?;
        if key == EMPTY {
            return None;
        }
        let r = if self.widths.len() > 1 {
            *self.reference.get(i)? as usize
        } else {
            0
        };
        let (_, x, y) = unpack_key(key);
        Some((r, x, y))
    }

    /// The number of target pixels of the last run.
    pub fn target_len(&self) -> usize {
        self.vis.len()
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

/// The visibility key of a sample: the target depth's `f32` bits (positive floats order like
/// their bits) above the packed source position, so that the smallest key is the nearest
/// sample, and ties go to the lower source position.
#[inline(always)]
fn pack_key(z: f32, x: u32, y: u32) -> u64 {
    ((z.to_bits() as u64) << 32) | ((y << SOURCE_X_BITS) | x) as u64
}

/// `(depth, source x, source y)` of a key.
#[inline(always)]
fn unpack_key(key: u64) -> (f32, u32, u32) {
    let src = key as u32;
    (
        f32::from_bits((key >> 32) as u32),
        src & ((1 << SOURCE_X_BITS) - 1),
        src >> SOURCE_X_BITS,
    )
}

/// The visibility slots hold, per target pixel, the key of the sample that holds it
/// ([`pack_key`]; [`EMPTY`] for none); the sample's colour goes straight into the target frame
/// (a later reference's sample is only stored where the merge will take it, see [`Prior`]).
/// Each splat task owns the slots and pixels of its band of target rows; 8 bytes a pixel, where
/// a slot that also carried the colour took 12.
type Slot = u64;

/// Per-task row buffers of the splat: where each pixel of a reference row lands (target pixel
/// index, depth) and, for the bilinear resampling, the reference cell and weights (`wx | wy <<
/// 16`, in 1/256) of the preimage of that target pixel's centre (structure of arrays, so that
/// the arithmetic vectorises); for the first reference also the colour each pixel gives, where
/// [`SplatJob::row_colors`] could take it on the fast path.
#[derive(Clone, Debug, Default)]
pub(crate) struct SplatScratch {
    ti: Vec<u32>,
    z: Vec<f32>,
    /// Where the pixel lands (target pixel coordinates), for [`SplatJob::splat_cell`].
    tx: Vec<f32>,
    ty: Vec<f32>,
    x0: Vec<i32>,
    y0: Vec<i32>,
    wxy: Vec<u32>,
    color: Vec<u32>,
    /// Whether `color` holds the pixel's colour (1) or [`SplatJob::color`] must compute it (0).
    fast: Vec<u32>,
}

impl SplatScratch {
    fn resize(&mut self, w: usize) {
        self.ti.resize(w, u32::MAX);
        self.z.resize(w, 0.0);
        self.tx.resize(w, 0.0);
        self.ty.resize(w, 0.0);
        self.x0.resize(w, 0);
        self.y0.resize(w, 0);
        self.wxy.resize(w, 0);
        self.color.resize(w, 0);
        self.fast.resize(w, 0);
    }
}

/// `round(v)` for `|v| < 2^22` by the float's own rounding (adding 1.5 * 2^23 leaves the
/// integer in the mantissa): a bit cast instead of a saturating conversion, so that the row
/// loops vectorise cheaply. Out of that range the result is meaningless but defined.
#[inline(always)]
fn round_small(v: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    ((v + MAGIC).to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32)
}

/// What the splat of one reference needs to read.
#[derive(Clone, Copy)]
struct SplatJob<'a> {
    frame: &'a Frame,
    kernel: Kernel,
    target: Target,
    bilinear: bool,
    /// [`TransferSettings::splat_cells`], for this reference.
    cells: bool,
    tolerance: f32,
    /// [`row_bounds`] of the reference (z-buffer only).
    bounds: &'a [[f32; 2]],
    /// For a later reference, what the earlier ones left in the target.
    prior: Option<Prior<'a>>,
}

/// The target as the earlier references left it (the rows the splat writes, indexed like its
/// slots): a later reference's sample can only take a pixel that is empty or farther by the
/// merge margin (the rule of [`merge`]), so the splat skips the others before computing their
/// colour.
#[derive(Clone, Copy)]
struct Prior<'a> {
    depth: &'a [f32],
    layer: &'a [LayerId],
    keep: f32,
}

impl Prior<'_> {
    /// Whether a sample at target depth `z` can take target pixel `t`.
    #[inline(always)]
    fn admits(&self, t: usize, z: f32) -> bool {
        match (self.layer.get(t), self.depth.get(t)) {
            (Some(&l), Some(&d)) => l == NO_LAYER || z < d * self.keep,
            _ => false,
        }
    }
}

impl SplatJob<'_> {
    cpu::dispatch! {
        /// Transfers reference row `y` into `s` (see `SplatJob::row_body`).
        fn row / row_wide = row_body(&self, y: u32, s: &mut SplatScratch)
    }

    /// Transfers reference row `y` into `s` (branch-free over the row, so that it vectorises):
    /// the index of the target pixel each pixel lands in (`u32::MAX`: no valid depth, or it does
    /// not land in the target), its target depth, and for bilinear resampling the preimage of
    /// that target pixel's centre, `u = x + J^-1 (p - m)`, as a reference cell `(x0, y0)` with
    /// weights `(wx, wy)` in 1/256. `J` is the Jacobian of the transfer at the landing point `m` at the
    /// pixel's depth: d(h / h_z)/dx with h = Z (B x) + b4 and Z held fixed is
    /// (Z / h_z) (c - m c_z), h_z the target depth; the inverse-depth gradient adds a term of
    /// the order of the parallax times the surface slope, negligible over the sub-pixel
    /// distance corrected here.
    // `max(..).min(..)` rather than `clamp`, which is not always inlined in this loop.
    #[allow(clippy::manual_clamp)]
    #[inline(always)]
    fn row_body(&self, y: u32, s: &mut SplatScratch) {
        let f = self.frame;
        let w = f.width() as usize;
        let base = y as usize * w;
        let (Some(depth), Some(layer)) = (f.depth.get(base..base + w), f.layer.get(base..base + w))
        else {
            return;
        };
        let k = &self.kernel;
        let row = k.row_start(y as f32 + 0.5);
        let (tw, th) = (self.target.width as f32, self.target.height as f32);
        let twi = self.target.width;
        let (tis, zs, x0s, y0s, wxys) = (
            &mut s.ti[..w],
            &mut s.z[..w],
            &mut s.x0[..w],
            &mut s.y0[..w],
            &mut s.wxy[..w],
        );
        let (txs, tys) = (&mut s.tx[..w], &mut s.ty[..w]);
        let (c0, c1) = (k.c0, k.c1);
        let cells = self.cells;
        for x in 0..w {
            let d = depth[x];
            let h = k.point(row, x as f32 + 0.5, d);
            let inv = 1.0 / h.z;
            let tx = h.x * inv;
            let ty = h.y * inv;
            // `&`, not `&&`: no branches. Written so that NaN fails every test.
            let ok = (layer[x] != NO_LAYER)
                & (d > 0.0)
                & (d < f32::INFINITY)
                & (h.z > 0.0)
                & (tx >= 0.0)
                & (ty >= 0.0)
                & (tx < tw)
                & (ty < th);
            // floor(tx) for 0 <= tx < tw (rounding tx - 1/2; exact pixel edges may go either way).
            let ix = round_small((tx - 0.5).min(tw - 1.0));
            let iy = round_small((ty - 0.5).min(th - 1.0));
            tis[x] = if ok {
                iy as u32 * twi + ix as u32
            } else {
                u32::MAX
            };
            zs[x] = h.z;
            txs[x] = tx;
            tys[x] = ty;
            let j00 = c0.x - tx * c0.z;
            let j10 = c0.y - ty * c0.z;
            let j01 = c1.x - tx * c1.z;
            let j11 = c1.y - ty * c1.z;
            let det = (j00 * j11 - j01 * j10) * d;
            let scale = if det.abs() > 1e-8 * h.z {
                h.z / det
            } else {
                0.0
            };
            let dx = ix as f32 + 0.5 - tx;
            let dy = iy as f32 + 0.5 - ty;
            let du = ((j11 * dx - j01 * dy) * scale).max(-1.0).min(1.0);
            let dv = ((j00 * dy - j10 * dx) * scale).max(-1.0).min(1.0);
            // u = (x + 1/2 + du, y + 1/2 + dv): its cell is (x + floor(du), y + floor(dv)).
            let fu = (du >= 1.0) as i32 - (du < 0.0) as i32;
            let fv = (dv >= 1.0) as i32 - (dv < 0.0) as i32;
            x0s[x] = x as i32 + fu;
            y0s[x] = y as i32 + fv;
            let wx = round_small((du - fu as f32) * 256.0) as u32;
            let wy = round_small((dv - fv as f32) * 256.0) as u32;
            // The cell's image covers `det J = det Z / h_z^2` target pixels (J at fixed depth).
            let big = cells & (det * d > CELL_MIN_AREA * h.z * h.z);
            wxys[x] = wx | (wy << 16) | ((big as u32) << 31);
        }
    }

    cpu::dispatch! {
        /// The colours of the pixels of reference row `y` (see `SplatJob::row_colors_body`).
        fn row_colors / row_colors_wide = row_colors_body(&self, y: u32, s: &mut SplatScratch)
    }

    /// The colours of the pixels of reference row `y` after [`SplatJob::row`], where they come
    /// from the fast path of [`SplatJob::color`] (every tap on the sample's surface), in one
    /// branch-free pass that vectorises: the nine pixels around each one are plain loads, and
    /// the taps are chosen among them by the cell `(x0, y0)`. `s.fast` marks those pixels;
    /// the others (beside a silhouette, at the image border) are left to [`SplatJob::color`].
    /// The same arithmetic as [`SplatJob::color`] in the same order, so both give the same bits.
    #[inline(always)]
    fn row_colors_body(&self, y: u32, s: &mut SplatScratch) {
        let f = self.frame;
        let (w, h) = (f.width() as usize, f.height() as usize);
        let y = y as usize;
        let fast = &mut s.fast[..w];
        if y == 0 || y + 1 >= h || w < 3 {
            fast.fill(0);
            return;
        }
        // The loop below sets every other pixel's flag.
        fast[0] = 0;
        fast[w - 1] = 0;
        let (Some((cu, cmd)), Some(dd), Some(ll)) = (
            f.color.get((y - 1) * w..(y + 2) * w).map(|r| r.split_at(w)),
            f.depth.get((y - 1) * w..(y + 2) * w),
            f.layer.get((y - 1) * w..(y + 2) * w),
        ) else {
            s.fast.fill(0);
            return;
        };
        let (cm, cd) = cmd.split_at(w);
        let (d_u, dmd) = dd.split_at(w);
        let (dm, dn) = dmd.split_at(w);
        let (lu, lmd) = ll.split_at(w);
        let (lm, ln) = lmd.split_at(w);
        // Pixel k of these stands for column k + 1, `l`/`c`/`r` for the columns left of it, its
        // own and right of it, `u`/`m`/`n` for the rows above, its own and below. Every slice
        // has length n, so the indexing below needs no checks and the loop vectorises.
        let n = w - 2;
        // `o + n <= w`, the length of each row slice.
        macro_rules! at {
            ($r:expr, $o:literal) => {
                &$r[$o..$o + n]
            };
        }
        let (dul, duc, dur) = (at!(d_u, 0), at!(d_u, 1), at!(d_u, 2));
        let (dml, dmc, dmr) = (at!(dm, 0), at!(dm, 1), at!(dm, 2));
        let (dnl, dnc, dnr) = (at!(dn, 0), at!(dn, 1), at!(dn, 2));
        let (lul, luc, lur) = (at!(lu, 0), at!(lu, 1), at!(lu, 2));
        let (lml, lmc, lmr) = (at!(lm, 0), at!(lm, 1), at!(lm, 2));
        let (lnl, lnc, lnr) = (at!(ln, 0), at!(ln, 1), at!(ln, 2));
        let (cul, cuc, cur) = (at!(cu, 0), at!(cu, 1), at!(cu, 2));
        let (cml, cmc, cmr) = (at!(cm, 0), at!(cm, 1), at!(cm, 2));
        let (cnl, cnc, cnr) = (at!(cd, 0), at!(cd, 1), at!(cd, 2));
        let (x0s, y0s, wxys) = (at!(&s.x0, 1), at!(&s.y0, 1), at!(&s.wxy, 1));
        let (colors, fast) = (&mut s.color[1..n + 1], &mut fast[1..n + 1]);
        let tolerance = self.tolerance;
        let c32 = u32::from_le_bytes;
        let y = y as i32;
        for k in 0..n {
            // The cell starts one column (row) before the pixel or at it; one after it (a
            // preimage a whole pixel away) is left to the per-sample path.
            let (fu, fv) = (x0s[k] - (k as i32 + 1), y0s[k] - y);
            // Branch-free choices (a mask, not `if`, so that every load is unconditional and
            // the loop stays vectorised).
            let (left, up) = (
                ((fu < 0) as u32).wrapping_neg(),
                ((fv < 0) as u32).wrapping_neg(),
            );
            let ok = (fu <= 0) & (fv <= 0);
            let pick = |m: u32, a: u32, b: u32| (a & m) | (b & !m);
            let (depth, layer) = (dmc[k], lmc[k]);
            let tol = tolerance * depth;
            let fb = f32::to_bits;
            // The cell's rows above, at and below the pixel, each as its left and right tap.
            let dt0 = pick(left, fb(dul[k]), fb(duc[k]));
            let dt1 = pick(left, fb(duc[k]), fb(dur[k]));
            let dm0 = pick(left, fb(dml[k]), fb(dmc[k]));
            let dm1 = pick(left, fb(dmc[k]), fb(dmr[k]));
            let db0 = pick(left, fb(dnl[k]), fb(dnc[k]));
            let db1 = pick(left, fb(dnc[k]), fb(dnr[k]));
            let lt0 = pick(left, lul[k] as u32, luc[k] as u32);
            let lt1 = pick(left, luc[k] as u32, lur[k] as u32);
            let lm0 = pick(left, lml[k] as u32, lmc[k] as u32);
            let lm1 = pick(left, lmc[k] as u32, lmr[k] as u32);
            let lb0 = pick(left, lnl[k] as u32, lnc[k] as u32);
            let lb1 = pick(left, lnc[k] as u32, lnr[k] as u32);
            let ct0 = pick(left, c32(cul[k]), c32(cuc[k]));
            let ct1 = pick(left, c32(cuc[k]), c32(cur[k]));
            let cm0 = pick(left, c32(cml[k]), c32(cmc[k]));
            let cm1 = pick(left, c32(cmc[k]), c32(cmr[k]));
            let cb0 = pick(left, c32(cnl[k]), c32(cnc[k]));
            let cb1 = pick(left, c32(cnc[k]), c32(cnr[k]));
            let d = [
                pick(up, dt0, dm0),
                pick(up, dt1, dm1),
                pick(up, dm0, db0),
                pick(up, dm1, db1),
            ]
            .map(f32::from_bits);
            let l = [
                pick(up, lt0, lm0),
                pick(up, lt1, lm1),
                pick(up, lm0, lb0),
                pick(up, lm1, lb1),
            ];
            let c = [
                pick(up, ct0, cm0),
                pick(up, ct1, cm1),
                pick(up, cm0, cb0),
                pick(up, cm1, cb1),
            ];
            let layer = layer as u32;
            // The test and the blend of `SplatJob::color`'s fast path.
            let same = (l[0] == layer) & (l[1] == layer) & (l[2] == layer) & (l[3] == layer);
            let near = ((d[0] - depth).abs() <= tol)
                & ((d[1] - depth).abs() <= tol)
                & ((d[2] - depth).abs() <= tol)
                & ((d[3] - depth).abs() <= tol);
            fast[k] = (ok & same & near) as u32;
            let wxy = wxys[k];
            colors[k] = blend(c, wxy & 0xffff, (wxy >> 16) & 0x7fff);
        }
    }

    /// The colour that reference pixel `i` (depth `depth`, layer `layer`) gives the target pixel
    /// it lands on, from the last [`SplatJob::row`]'s cell `(x0, y0)` and weights `wxy`; `None`
    /// (bilinear only) where that target pixel's centre lies beyond the surface's silhouette.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn color(
        &self,
        i: usize,
        depth: f32,
        layer: LayerId,
        x0: i32,
        y0: i32,
        wxy: u32,
    ) -> Option<u32> {
        let f = self.frame;
        let w = f.width() as usize;
        if !self.bilinear {
            return f.color.get(i).map(|c| u32::from_le_bytes(*c));
        }
        let (wx, wy) = (wxy & 0xffff, (wxy >> 16) & 0x7fff);
        let tol = self.tolerance * depth;
        // `0 <= x0 < w - 1` and `0 <= y0 < h - 1` in one comparison each (negative values wrap).
        let inner = ((x0 as u32) < f.width() - 1) & ((y0 as u32) < f.height() - 1);
        if inner {
            let tl = y0 as usize * w + x0 as usize;
            // The common case: all four taps on the sample's surface, tested without branches
            // (the cell is next to the sample itself, so these loads hit the cache). One slice
            // per buffer spans the cell's two rows, so each is bounds-checked once.
            if let (Some(l), Some(d), Some(c)) = (
                f.layer.get(tl..tl + w + 2),
                f.depth.get(tl..tl + w + 2),
                f.color.get(tl..tl + w + 2),
            ) && cell_on_surface(l, d, w, layer, depth, tol)
            {
                return Some(blend(
                    [c[0], c[1], c[w], c[w + 1]].map(u32::from_le_bytes),
                    wx,
                    wy,
                ));
            }
        }
        bilinear_taps(f, layer, depth, tol, x0, y0, wx, wy)
    }

    /// Splats the cell of reference pixel `(x, y)` (its square to the next column and row, see
    /// [`TransferSettings::splat_cells`]) into the band's pixels: every target pixel centre `p`
    /// whose preimage `u = (x, y) + 1/2 + J^-1 (p - m)` lies in the cell gets the cell's bilinear
    /// colour at `u`, where the sample's key wins the depth test (all four corners on the
    /// sample's surface, else nothing is splatted). `J` is the transfer's Jacobian at the sample
    /// at its depth, as for the sample's own pixel.
    #[inline(never)]
    fn splat_cell(&self, x: usize, y: usize, [mx, my, hz]: [f32; 3], out: BandPixels<'_>) {
        let f = self.frame;
        let (w, h) = (f.width() as usize, f.height() as usize);
        if x + 1 >= w || y + 1 >= h {
            return;
        }
        let i = y * w + x;
        let (Some(l), Some(d), Some(c)) = (
            f.layer.get(i..i + w + 2),
            f.depth.get(i..i + w + 2),
            f.color.get(i..i + w + 2),
        ) else {
            return;
        };
        let (layer, depth) = (l[0], d[0]);
        let tol = self.tolerance * depth;
        if !cell_on_surface(l, d, w, layer, depth, tol) || !(hz > 0.0) {
            return;
        }
        let k = &self.kernel;
        // J at fixed depth where the row pass found the sample lands.
        let [a00, a10, a01, a11] = k.jacobian(mx, my, depth / hz);
        let det = a00 * a11 - a01 * a10;
        // Plain comparisons: no NaN can reach here but `f32::min` would still test for it.
        let lo = |a: f32, b: f32| if a < b { a } else { b };
        let hi = |a: f32, b: f32| if a > b { a } else { b };
        let stretch = hi(hi(a00.abs(), a01.abs()), hi(a10.abs(), a11.abs()));
        if !(det > 0.0) || !(stretch <= CELL_MAX_STRETCH) {
            return;
        }
        let idet = 1.0 / det;
        let (k00, k01, k10, k11) = (a11 * idet, -a01 * idet, -a10 * idet, a00 * idet);
        // The target pixels whose centres the cell's image (a parallelogram from m) can hold.
        let (x_lo, x_hi) = (
            mx + lo(a00, 0.0) + lo(a01, 0.0),
            mx + hi(a00, 0.0) + hi(a01, 0.0),
        );
        let (y_lo, y_hi) = (
            my + lo(a10, 0.0) + lo(a11, 0.0),
            my + hi(a10, 0.0) + hi(a11, 0.0),
        );
        let tw = self.target.width as i32;
        let px0 = ceil_i32(x_lo - 0.5).max(0);
        let px1 = ceil_i32(x_hi - 0.5).min(tw);
        let py0 = ceil_i32(y_lo - 0.5).max(out.rows.start as i32);
        let py1 = ceil_i32(y_hi - 0.5).min(out.rows.end as i32);
        let key = pack_key(hz, x as u32, y as u32);
        let c32 = u32::from_le_bytes;
        let taps = [c32(c[0]), c32(c[1]), c32(c[w]), c32(c[w + 1])];
        let lo = out.rows.start * tw as usize;
        let n = out
            .vis
            .len()
            .min(out.colors.len())
            .min(out.depth.len())
            .min(out.layer.len());
        let (vis, colors) = (&mut out.vis[..n], &mut out.colors[..n]);
        let (depths, layers) = (&mut out.depth[..n], &mut out.layer[..n]);
        // The preimage's cell coordinates (a, b) step by K's first column along a target row.
        let mut qy = py0 as f32 + 0.5 - my;
        let qx = px0 as f32 + 0.5 - mx;
        for py in py0..py1 {
            let row = (py as usize * tw as usize).wrapping_sub(lo);
            let (mut a, mut b) = (k00 * qx + k01 * qy, k10 * qx + k11 * qy);
            for px in px0..px1 {
                let t = row.wrapping_add(px as usize);
                let inside = (0.0..1.0).contains(&a) && (0.0..1.0).contains(&b);
                if inside && t < n && (layers[t] == NO_LAYER || key < vis[t]) {
                    let (wx, wy) = (round_small(a * 256.0) as u32, round_small(b * 256.0) as u32);
                    vis[t] = key;
                    colors[t] = blend(taps, wx, wy).to_le_bytes();
                    depths[t] = hz;
                    layers[t] = layer;
                }
                a += k00;
                b += k10;
            }
            qy += 1.0;
        }
    }

    /// [`SplatJob::color`] out of line, for the few samples the vector colour pass leaves
    /// (silhouettes, the image border): the splat loop stays small.
    #[inline(never)]
    #[cold]
    #[allow(clippy::too_many_arguments)]
    fn color_apart(
        &self,
        i: usize,
        depth: f32,
        layer: LayerId,
        x0: i32,
        y0: i32,
        wxy: u32,
    ) -> Option<u32> {
        self.color(i, depth, layer, x0, y0, wxy)
    }

    /// Whether any pixel of reference row `y` can land in target rows `lo..hi` (conservative).
    /// Over the row's columns and the range of its depths the target ordinate is a
    /// linear-fractional function of `(x * Z, Z)` on a convex region, so its extremes are at the
    /// four corners; a corner behind the target camera makes the answer yes.
    fn row_may_land(&self, y: u32, [dmin, dmax]: [f32; 2], w: usize, lo: f32, hi: f32) -> bool {
        if !(dmin <= dmax) {
            return false;
        }
        let k = &self.kernel;
        let row = k.row_start(y as f32 + 0.5);
        let (mut ymin, mut ymax) = (f32::INFINITY, f32::NEG_INFINITY);
        for x in [0.5, w as f32 - 0.5] {
            for d in [dmin, dmax] {
                let h = k.point(row, x, d);
                if !(h.z > 0.0) {
                    return true;
                }
                let ty = h.y / h.z;
                ymin = ymin.min(ty);
                ymax = ymax.max(ty);
            }
        }
        ymax >= lo - 1.0 && ymin <= hi + 1.0
    }

    /// The z-buffer splat into target rows `band` (which this task owns, `vis` and `colors`
    /// being its slots and colours): every reference row that can land there is transferred,
    /// and the nearest sample of each pixel kept. For the first reference (`FIRST`) the
    /// sample's depth and layer go straight into the band's `depth` and `layer` too; a later
    /// one leaves them to [`merge`] (and they are the [`Prior`] it is tested against).
    #[allow(clippy::too_many_arguments)]
    fn zbuffer<const FIRST: bool>(
        &self,
        band: std::ops::Range<usize>,
        vis: &mut [Slot],
        colors: &mut [[u8; 4]],
        depth_out: &mut [f32],
        layer_out: &mut [LayerId],
        s: &mut SplatScratch,
    ) {
        let f = self.frame;
        let w = f.width() as usize;
        let tw = self.target.width as usize;
        // The buffers are the band's own (target pixels `lo..hi`).
        let (lo, hi) = (band.start * tw, band.end * tw);
        let n = hi - lo;
        if vis.len() != n
            || colors.len() != n
            || (FIRST && (depth_out.len() != n || layer_out.len() != n))
        {
            return;
        }
        let (vis, colors) = (&mut vis[..n], &mut colors[..n]);
        let (depth_out, layer_out) = if FIRST {
            (&mut depth_out[..n], &mut layer_out[..n])
        } else {
            (&mut [][..], &mut [][..])
        };
        s.resize(w);
        // The colour pass computes every pixel's colour, wanted or not: it pays where it
        // vectorises 8 wide, and for the first reference, whose samples mostly win.
        let vector_colors = FIRST && self.bilinear && cpu::wide();
        let cells = FIRST && self.cells;
        for y in 0..f.height() as usize {
            let base = y * w;
            let (Some(depth), Some(layer)) =
                (f.depth.get(base..base + w), f.layer.get(base..base + w))
            else {
                continue;
            };
            let bounds = self.bounds.get(y).copied().unwrap_or([0.0, f32::INFINITY]);
            // A splatted cell reaches from its sample's landing point by its two sides, each at
            // most the largest stretch long.
            let reach = if cells { 2.0 * CELL_MAX_STRETCH } else { 0.0 };
            let (top, bottom) = (band.start as f32 - reach, band.end as f32 + reach);
            if !self.row_may_land(y as u32, bounds, w, top, bottom) {
                continue;
            }
            self.row(y as u32, s);
            if vector_colors {
                self.row_colors(y as u32, s);
            }
            let (ti, z) = (&s.ti[..w], &s.z[..w]);
            let (x0, y0, wxy) = (&s.x0[..w], &s.y0[..w], &s.wxy[..w]);
            let (row_colors, fast) = (&s.color[..w], &s.fast[..w]);
            for x in 0..w {
                if cells && wxy[x] >> 31 != 0 && ti[x] != u32::MAX {
                    let out = BandPixels {
                        rows: band.clone(),
                        vis: &mut *vis,
                        colors: &mut *colors,
                        depth: &mut *depth_out,
                        layer: &mut *layer_out,
                    };
                    self.splat_cell(x, y, [s.tx[x], s.ty[x], z[x]], out);
                }
                // One unsigned comparison for `lo <= t < hi` (and `u32::MAX`, no landing).
                let t = (ti[x] as usize).wrapping_sub(lo);
                if t >= n {
                    continue;
                }
                if !FIRST
                    && let Some(p) = &self.prior
                    && !p.admits(t, z[x])
                {
                    continue;
                }
                let key = pack_key(z[x], x as u32, y as u32);
                // For the first reference a slot is empty where the layer is (see
                // `Pass::zbuffer_band`); later passes start from empty slots.
                if (!FIRST || layer_out[t] != NO_LAYER) && key >= vis[t] {
                    continue;
                }
                let color = if vector_colors {
                    if fast[x] != 0 {
                        Some(row_colors[x])
                    } else {
                        self.color_apart(base + x, depth[x], layer[x], x0[x], y0[x], wxy[x])
                    }
                } else {
                    self.color(base + x, depth[x], layer[x], x0[x], y0[x], wxy[x])
                };
                let Some(color) = color else {
                    continue;
                };
                vis[t] = key;
                colors[t] = color.to_le_bytes();
                if FIRST {
                    depth_out[t] = z[x];
                    layer_out[t] = layer[x];
                }
            }
        }
    }
}

/// Whether the four taps of the reference cell whose top-left pixel starts `l` and `d` (rows
/// `w` apart) are all of layer `layer` at depths within `tol` of `depth`: the cell lies on that
/// surface. Without branches (`&`), since the answer is unpredictable at silhouettes.
#[inline(always)]
fn cell_on_surface(
    l: &[LayerId],
    d: &[f32],
    w: usize,
    layer: LayerId,
    depth: f32,
    tol: f32,
) -> bool {
    let (Some(l), Some(d)) = (l.get(..w + 2), d.get(..w + 2)) else {
        return false;
    };
    let same = (l[0] == layer) & (l[1] == layer) & (l[w] == layer) & (l[w + 1] == layer);
    let near = ((d[0] - depth).abs() <= tol)
        & ((d[1] - depth).abs() <= tol)
        & ((d[w] - depth).abs() <= tol)
        & ((d[w + 1] - depth).abs() <= tol);
    same & near
}

/// The four bilinear weights in 1/256 for fractions `wx`, `wy` in 1/256: split by rows
/// exactly, then each row's weight split by columns rounded to nearest, so each weight is
/// within half a unit of the exact product and they sum to exactly 256 (the blend of 8-bit
/// values then stays within 16 bits).
#[inline(always)]
fn bilinear_weights(wx: u32, wy: u32) -> [u32; 4] {
    let (wx, wy) = (wx.min(256), wy.min(256));
    let (top, bottom) = (256 - wy, wy);
    let w00 = ((256 - wx) * top + 128) >> 8;
    let w01 = ((256 - wx) * bottom + 128) >> 8;
    [w00, top - w00, w01, bottom - w01]
}

/// Bilinear blend of four RGBA8 colours (as little-endian `u32`: top-left, top-right,
/// bottom-left, bottom-right) with weights `wx`, `wy` in 1/256, rounded to nearest. Fixed point, two channels at a time in the 16-bit lanes of a
/// `u32` (red and blue, green and alpha): with weights summing to 256 a lane holds at most
/// 255 * 256 + 128, so nothing carries into the next.
#[inline(always)]
fn blend(p: [u32; 4], wx: u32, wy: u32) -> u32 {
    const LANES: u32 = 0x00ff_00ff;
    let [w00, w10, w01, w11] = bilinear_weights(wx, wy);
    let rb =
        w00 * (p[0] & LANES) + w10 * (p[1] & LANES) + w01 * (p[2] & LANES) + w11 * (p[3] & LANES);
    let ga = w00 * ((p[0] >> 8) & LANES)
        + w10 * ((p[1] >> 8) & LANES)
        + w01 * ((p[2] >> 8) & LANES)
        + w11 * ((p[3] >> 8) & LANES);
    (((rb + 0x0080_0080) >> 8) & LANES) | ((ga + 0x0080_0080) & !LANES)
}

/// The bilinear colour of reference cell `(x0, y0)` (weights `wx`, `wy` in 1/256) from the taps
/// on the surface of layer `layer` at depth `depth` (within `tol`), renormalised; `None` when
/// the tap nearest to the point is not on it: the point is then beyond the surface's
/// silhouette, and the surface does not cover it.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn bilinear_taps(
    f: &Frame,
    layer: LayerId,
    depth: f32,
    tol: f32,
    x0: i32,
    y0: i32,
    wx: u32,
    wy: u32,
) -> Option<u32> {
    let (rw, rh) = (f.width() as i32, f.height() as i32);
    let nearest = (wx >= 128) as usize + 2 * (wy >= 128) as usize;
    let (mut lo, mut hi, mut total) = (0u64, 0u64, 0u32);
    for k in 0..4 {
        let (x, y) = (x0 + (k & 1) as i32, y0 + (k >> 1) as i32);
        let wt =
            (if k & 1 == 1 { wx } else { 256 - wx }) * (if k >> 1 == 1 { wy } else { 256 - wy });
        let inside = x >= 0 && y >= 0 && x < rw && y < rh;
        let t = if inside {
            y as usize * rw as usize + x as usize
        } else {
            usize::MAX
        };
        let ok = matches!((f.layer.get(t), f.depth.get(t)), (Some(&l), Some(&d)) if l == layer && (d - depth).abs() <= tol);
        let color = f.color.get(t);
        match (ok, color) {
            (true, Some(c)) => {
                let c = u32::from_le_bytes(*c) as u64;
                lo += wt as u64 * ((c & 0xff) | ((c & 0xff_0000) << 16));
                hi += wt as u64 * (((c >> 8) & 0xff) | ((c & 0xff00_0000) << 8));
                total += wt;
            }
            _ if k == nearest => return None,
            _ => {}
        }
    }
    let t = total.max(1) as u64;
    let r = |v: u64, sh: u32| ((((v >> sh) & 0xffff_ffff) + (t >> 1)) / t).min(255) as u32;
    Some(r(lo, 0) | (r(hi, 0) << 8) | (r(lo, 32) << 16) | (r(hi, 32) << 24))
}

/// The smallest and largest valid depth of every row of a reference (`[INF, 0]` for a row with
/// none), in parallel over rows: the z-buffer's bands use them to skip rows that cannot land in
/// them.
fn row_bounds(view: &ReferenceView, bounds: &mut Vec<[f32; 2]>) {
    let f = &view.frame;
    let (w, h) = (f.width() as usize, f.height() as usize);
    bounds.clear();
    bounds.resize(h, [f32::INFINITY, 0.0]);
    if w == 0 || f.depth.len() < w * h || f.layer.len() < w * h {
        return;
    }
    let per = h.div_ceil(task_count(h));
    task_pool().scope(|scope| {
        let bands = bounds
            .chunks_mut(per)
            .zip(f.depth.chunks(per * w).zip(f.layer.chunks(per * w)));
        for (out, (depth, layer)) in bands {
            scope.spawn(async move { bounds_of_rows(depth, layer, w, out) });
        }
    });
}

cpu::dispatch! {
    /// [`row_bounds`] of the rows of `depth` and `layer` (`w` pixels each) into `out`.
    fn bounds_of_rows / bounds_of_rows_wide = bounds_of_rows_body(
        depth: &[f32],
        layer: &[LayerId],
        w: usize,
        out: &mut [[f32; 2]],
    )
}

#[inline(always)]
fn bounds_of_rows_body(depth: &[f32], layer: &[LayerId], w: usize, out: &mut [[f32; 2]]) {
    // On the bit patterns (positive floats order like integers, and the infinity and NaN
    // patterns are above every finite one), eight lanes of running extremes so that it
    // vectorises.
    #[inline(always)]
    fn take(lo: &mut i32, hi: &mut i32, d: f32, l: LayerId) {
        let bits = d.to_bits() as i32;
        let ok = (l != NO_LAYER) & (bits > 0) & (bits < 0x7f80_0000);
        *lo = (*lo).min(if ok { bits } else { i32::MAX });
        *hi = (*hi).max(if ok { bits } else { 0 });
    }
    for ((b, depth), layer) in out.iter_mut().zip(depth.chunks(w)).zip(layer.chunks(w)) {
        let (mut lo, mut hi) = ([i32::MAX; 8], [0i32; 8]);
        let (dc, lc) = (depth.chunks_exact(8), layer.chunks_exact(8));
        let (dr, lr) = (dc.remainder(), lc.remainder());
        for (d8, l8) in dc.zip(lc) {
            for k in 0..8 {
                take(&mut lo[k], &mut hi[k], d8[k], l8[k]);
            }
        }
        for (&d, &l) in dr.iter().zip(lr) {
            take(&mut lo[0], &mut hi[0], d, l);
        }
        let lo = lo.into_iter().fold(i32::MAX, i32::min);
        let hi = hi.into_iter().fold(0, i32::max);
        *b = if lo == i32::MAX {
            [f32::INFINITY, 0.0]
        } else {
            [f32::from_bits(lo as u32), f32::from_bits(hi as u32)]
        };
    }
}

/// One run's inputs, shared by its tasks.
struct Pass<'a> {
    views: &'a [&'a ReferenceView],
    maps: &'a [TransferMap],
    settings: TransferSettings,
    target: Target,
}

/// The target's per-pixel buffers, or one band of rows of them.
struct TargetBuffers<'a> {
    /// The key of the sample each pixel shows (see [`ForwardTransfer::sample`]).
    vis: &'a mut [Slot],
    /// The slots of a later reference's pass (empty slice when the run has one reference).
    next: &'a mut [Slot],
    /// Which reference each pixel shows (empty slice when the run has one reference).
    reference: &'a mut [u16],
    color: &'a mut [[u8; 4]],
    depth: &'a mut [f32],
    layer: &'a mut [LayerId],
}

/// Whether the transfer may magnify a reference cell to [`CELL_MIN_AREA`] target pixels
/// anywhere (a generous estimate: the Jacobian's determinant on a 5x5 grid of the image at the
/// nearest and farthest depth of `bounds`, against 90 % of the threshold). Where it says no, the
/// z-buffer bands need not reach beyond their rows for cells, and no cell is splatted: a view
/// that magnifies less than the estimate missed leaves its cracks to the hole fill.
fn may_magnify(f: &Frame, k: &Kernel, bounds: &[[f32; 2]]) -> bool {
    let (lo, hi) = bounds.iter().fold((f32::INFINITY, 0.0f32), |(lo, hi), b| {
        (lo.min(b[0]), hi.max(b[1]))
    });
    if !(lo <= hi) {
        return false;
    }
    let (w, h) = (f.width() as f32, f.height() as f32);
    (0..5).any(|i| {
        (0..5).any(|j| {
            let (x, y) = (w * i as f32 / 4.0, h * j as f32 / 4.0);
            [lo, hi].into_iter().any(|d| {
                let p = k.point(k.row_start(y), x, d);
                if !(p.z > 0.0) {
                    return false;
                }
                let [a00, a10, a01, a11] = k.jacobian(p.x / p.z, p.y / p.z, d / p.z);
                a00 * a11 - a01 * a10 >= 0.9 * CELL_MIN_AREA
            })
        })
    })
}

impl<'a> TargetBuffers<'a> {
    /// The whole target: `frame`'s buffers and the slots; `next` and `reference` only when the
    /// run merges `several` references.
    fn new(
        vis: &'a mut [Slot],
        next: &'a mut [Slot],
        reference: &'a mut [u16],
        several: bool,
        frame: &'a mut Frame,
    ) -> Self {
        TargetBuffers {
            vis,
            next: if several { next } else { &mut [] },
            reference: if several { reference } else { &mut [] },
            color: &mut frame.color,
            depth: &mut frame.depth,
            layer: &mut frame.layer,
        }
    }
}

/// The first reference's outputs in one z-buffer band (target rows `rows`), for
/// [`SplatJob::splat_cell`].
struct BandPixels<'a> {
    rows: std::ops::Range<usize>,
    vis: &'a mut [Slot],
    colors: &'a mut [[u8; 4]],
    depth: &'a mut [f32],
    layer: &'a mut [LayerId],
}

/// The first `len` items of `rest` (fewer if it is shorter), leaving the others in `rest`.
fn take_front<'a, T>(rest: &mut &'a mut [T], len: usize) -> &'a mut [T] {
    let all = std::mem::take(rest);
    let (front, back) = all.split_at_mut(len.min(all.len()));
    *rest = back;
    front
}

impl Pass<'_> {
    fn job<'b>(
        &'b self,
        r: usize,
        bounds: &'b [[f32; 2]],
        prior: Option<Prior<'b>>,
    ) -> Option<SplatJob<'b>> {
        Some(SplatJob {
            frame: &self.views.get(r)?.frame,
            kernel: *self.maps.get(r)?.kernel(),
            target: self.target,
            bilinear: self.settings.resample == Resample::Bilinear,
            cells: self.settings.splat_cells
                && self.settings.resample == Resample::Bilinear
                && r == 0
                && self.settings.order == TransferOrder::ZBuffer
                && may_magnify(
                    &self.views.get(r)?.frame,
                    self.maps.get(r)?.kernel(),
                    bounds,
                ),
            tolerance: self.settings.depth_tolerance,
            bounds,
            prior,
        })
    }

    /// The z-buffer splat of every reference into target rows `band`, whose buffers `out` are:
    /// the first reference's samples go straight into the band (no resolve pass, and the band's
    /// buffers stay in this core's cache); each later one is splatted into `next` and merged.
    fn zbuffer_band(
        &self,
        band: std::ops::Range<usize>,
        bounds: &[Vec<[f32; 2]>],
        out: TargetBuffers<'_>,
        s: &mut SplatScratch,
    ) {
        let TargetBuffers {
            vis,
            next,
            reference,
            color,
            depth,
            layer,
        } = out;
        // Only the layer is cleared before the first splat: an uncovered layer marks a slot
        // as empty to the depth test, so the slots need no clearing, and the colour and depth
        // of the pixels left uncovered are zeroed after.
        layer.fill(NO_LAYER);
        reference.fill(0);
        let keep = 1.0 - self.settings.merge_margin;
        for r in 0..self.views.len() {
            let b = bounds.get(r).map_or(&[][..], |b| &b[..]);
            if r == 0 {
                if let Some(job) = self.job(0, b, None) {
                    job.zbuffer::<true>(band.clone(), vis, color, depth, layer, s);
                }
                clear_uncovered(vis, color, depth, layer);
                continue;
            }
            let prior = Prior { depth, layer, keep };
            if let Some(job) = self.job(r, b, Some(prior)) {
                job.zbuffer::<false>(band.clone(), next, color, &mut [], &mut [], s);
            }
            let f = &self.views[r].frame;
            let out = Merge {
                vis,
                reference,
                depth,
                layer,
            };
            merge(r as u16, f, keep, next, out);
        }
    }

    /// The painter's splat of reference `r` into the whole target `out`, then for a later
    /// reference its merge.
    fn painter(&self, r: usize, out: TargetBuffers<'_>, s: &mut SplatScratch) {
        let TargetBuffers {
            vis,
            next,
            reference,
            color,
            depth,
            layer,
        } = out;
        let (Some(map), Some(view)) = (self.maps.get(r), self.views.get(r)) else {
            return;
        };
        let keep = 1.0 - self.settings.merge_margin;
        if r == 0 {
            color.fill([0; 4]);
            depth.fill(0.0);
            layer.fill(NO_LAYER);
            reference.fill(0);
            if let Some(job) = self.job(0, &[], None) {
                splat_painter(&job, map.epipole(), vis, color, Some((depth, layer)), s);
            }
            return;
        }
        let prior = Prior { depth, layer, keep };
        if let Some(job) = self.job(r, &[], Some(prior)) {
            splat_painter(&job, map.epipole(), next, color, None, s);
        }
        let out = Merge {
            vis,
            reference,
            depth,
            layer,
        };
        merge(r as u16, &view.frame, keep, next, out);
    }
}

/// The z-buffer splat: the target rows are split into bands, a few per thread of the pool, and
/// each task owns its band's buffers: it transfers the reference rows that can land there and
/// keeps the nearest sample of each pixel and its colour, with plain loads and stores (no
/// read-modify-write, no lock). Deterministic, whatever the thread timing: within a band the
/// smallest key wins.
fn splat_zbuffer(
    pass: &Pass<'_>,
    bounds: &[Vec<[f32; 2]>],
    out: TargetBuffers<'_>,
    scratch: &mut [SplatScratch],
) {
    let rows = pass.target.height as usize;
    let tw = pass.target.width as usize;
    let tasks = scratch.len().clamp(1, rows.max(1));
    let per = rows.div_ceil(tasks);
    let TargetBuffers {
        mut vis,
        mut next,
        mut reference,
        mut color,
        mut depth,
        mut layer,
    } = out;
    task_pool().scope(|scope| {
        for (task, s) in scratch.iter_mut().enumerate() {
            let band = (task * per).min(rows)..((task + 1) * per).min(rows);
            let len = band.len() * tw;
            let out = TargetBuffers {
                vis: take_front(&mut vis, len),
                next: take_front(&mut next, len),
                reference: take_front(&mut reference, len),
                color: take_front(&mut color, len),
                depth: take_front(&mut depth, len),
                layer: take_front(&mut layer, len),
            };
            if band.is_empty() {
                continue;
            }
            scope.spawn(async move { pass.zbuffer_band(band, bounds, out, s) });
        }
    });
}

cpu::dispatch! {
    /// Empties the slot and zeroes the colour and depth of every pixel its layer marks
    /// uncovered (see `clear_uncovered_body`).
    fn clear_uncovered / clear_uncovered_wide = clear_uncovered_body(
        vis: &mut [Slot],
        color: &mut [[u8; 4]],
        depth: &mut [f32],
        layer: &[LayerId],
    )
}

/// Most of a frame is covered: whole chunks of 16 covered pixels are skipped after one
/// vectorised test of their layers (`NO_LAYER` is the largest id).
#[inline(always)]
fn clear_uncovered_body(
    vis: &mut [Slot],
    color: &mut [[u8; 4]],
    depth: &mut [f32],
    layer: &[LayerId],
) {
    const CHUNK: usize = 16;
    let n = vis.len().min(color.len()).min(depth.len()).min(layer.len());
    let mut clear = |i: usize| {
        if let (Some(v), Some(c), Some(d)) = (vis.get_mut(i), color.get_mut(i), depth.get_mut(i)) {
            *v = EMPTY;
            *c = [0; 4];
            *d = 0.0;
        }
    };
    let chunks = layer[..n].chunks_exact(CHUNK);
    let tail = n - chunks.remainder().len();
    for (c, chunk) in chunks.enumerate() {
        let chunk: &[LayerId; CHUNK] = chunk.try_into().unwrap_or(&[0; CHUNK]);
        if chunk.iter().fold(0, |a: LayerId, &b| a.max(b)) != NO_LAYER {
            continue;
        }
        for (k, &l) in chunk.iter().enumerate() {
            if l == NO_LAYER {
                clear(c * CHUNK + k);
            }
        }
    }
    for i in tail..n {
        if layer[i] == NO_LAYER {
            clear(i);
        }
    }
}

/// What [`merge`] writes.
struct Merge<'a> {
    vis: &'a mut [Slot],
    reference: &'a mut [u16],
    depth: &'a mut [f32],
    layer: &'a mut [LayerId],
}

cpu::dispatch! {
    /// Merges the pass of later reference `r` (frame `f`, its slots `next`, emptied on the
    /// way) into the target (see `merge_body`).
    fn merge / merge_wide = merge_body(r: u16, f: &Frame, keep: f32, next: &mut [Slot], out: Merge<'_>)
}

/// A later reference's sample takes a pixel that is empty or farther by the merge margin
/// (`keep` = 1 - margin); [`Prior`] let only those write their colour, so here the depth,
/// layer, key and reference follow.
#[inline(always)]
fn merge_body(r: u16, f: &Frame, keep: f32, next: &mut [Slot], out: Merge<'_>) {
    let rw = f.width() as usize;
    let pixels = next
        .iter_mut()
        .zip(out.vis.iter_mut())
        .zip(out.reference.iter_mut())
        .zip(out.depth.iter_mut().zip(out.layer.iter_mut()));
    for (((slot, v), reference), (depth, layer)) in pixels {
        let key = std::mem::replace(slot, EMPTY);
        if key == EMPTY {
            continue;
        }
        let (z, sx, sy) = unpack_key(key);
        if !(*layer == NO_LAYER || z < *depth * keep) {
            continue;
        }
        if let Some(&l) = f.layer.get(sy as usize * rw + sx as usize) {
            *depth = z;
            *layer = l;
            *v = key;
            *reference = r;
        }
    }
}

/// One band's buffers of the see-through removal.
#[derive(Debug, Default)]
struct SeeThroughScratch {
    /// Three rows of depth with uncovered pixels at infinity (row `r` in slot `r % 3`).
    eff: Vec<f32>,
    /// Per column, the nearer of the rows above and below.
    vmin: Vec<f32>,
    /// Per column, whether some 8-neighbour is nearer by the margin (1) or not (0).
    candidate: Vec<u8>,
    /// The pixels to uncover.
    found: Vec<u32>,
}

impl SeeThroughScratch {
    cpu::dispatch! {
        /// Lists the see-through pixels of target rows `rows`: a branch-free screen (some
        /// 8-neighbour nearer by the margin, which vectorises) and the exact test on the few
        /// candidates.
        fn band / band_wide = band_body(&mut self, rows: std::ops::Range<usize>, depth: &[f32], layer: &[LayerId], w: usize, keep: f32)
    }

    #[inline(always)]
    fn band_body(
        &mut self,
        rows: std::ops::Range<usize>,
        depth: &[f32],
        layer: &[LayerId],
        w: usize,
        keep: f32,
    ) {
        let h = depth.len() / w.max(1);
        self.found.clear();
        self.eff.resize(3 * w, 0.0);
        self.vmin.resize(w, 0.0);
        self.candidate.resize(w, 0);
        let mut next = 0;
        for y in rows {
            if y == 0 || y + 1 == h {
                self.found.extend(
                    (y * w..y * w + w)
                        .filter(|&i| see_through(depth, layer, w, h, i, keep))
                        .map(|i| i as u32),
                );
                continue;
            }
            // Rows are filled in increasing order; filling row y + 1 overwrites row y - 2,
            // which is no longer needed.
            for r in y - 1..=y + 1 {
                if next <= r {
                    let out = &mut self.eff[(r % 3) * w..(r % 3) * w + w];
                    let (d, l) = (&depth[r * w..r * w + w], &layer[r * w..r * w + w]);
                    for ((e, &d), &l) in out.iter_mut().zip(d).zip(l) {
                        *e = if l == NO_LAYER { f32::INFINITY } else { d };
                    }
                    next = r + 1;
                }
            }
            let row = |r: usize| &self.eff[(r % 3) * w..(r % 3) * w + w];
            let (up, mid, down) = (row(y - 1), row(y), row(y + 1));
            // `fmin`, not `f32::min`: no NaN here, and the plain comparison vectorises.
            let fmin = |a: f32, b: f32| if a < b { a } else { b };
            for ((v, &a), &b) in self.vmin.iter_mut().zip(up).zip(down) {
                *v = fmin(a, b);
            }
            // Column k + 1 of the row, from slices of one length (no bounds tests, so that the
            // loop vectorises).
            let n = w - 2;
            let (vl, vc, vr) = (&self.vmin[..n], &self.vmin[1..n + 1], &self.vmin[2..n + 2]);
            let (ml, mc, mr) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
            let cand = &mut self.candidate[1..n + 1];
            for k in 0..n {
                let m = fmin(fmin(vl[k], vc[k]), fmin(vr[k], fmin(ml[k], mr[k])));
                cand[k] = (m < mc[k] * keep) as u8;
            }
            self.candidate[0] = 1;
            self.candidate[w - 1] = 1;
            // Candidates are rare: whole chunks without one are skipped after one vectorised
            // test.
            for (c, chunk) in self.candidate.chunks(32).enumerate() {
                if chunk.iter().fold(0, |a, &b| a | b) == 0 {
                    continue;
                }
                for (k, _) in chunk.iter().enumerate().filter(|(_, c)| **c != 0) {
                    let i = y * w + c * 32 + k;
                    if see_through(depth, layer, w, h, i, keep) {
                        self.found.push(i as u32);
                    }
                }
            }
        }
    }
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
/// (rows, columns) span pairs, each scanned row by row (at most four; no allocation).
fn painter_sheets(w: u32, h: u32, e: DVec3) -> impl Iterator<Item = (Span, Span)> {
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
fn splat_painter(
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
    fn blend_is_the_bilinear_interpolation_to_a_level() {
        // A small linear congruential generator: weight pairs on a grid and random colours,
        // against the real-valued bilinear interpolation (weights in 1/256, each within half
        // a unit, plus the final rounding: at most 1.5 levels).
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        for wx in (0..=256).step_by(8) {
            for wy in (0..=256).step_by(8) {
                let c = [0; 4].map(|_: u8| next().to_le_bytes());
                let got = blend(c.map(u32::from_le_bytes), wx, wy).to_le_bytes();
                let (fx, fy) = (wx as f64 / 256.0, wy as f64 / 256.0);
                for ch in 0..4 {
                    let v = |k: usize| c[k][ch] as f64;
                    let want = (1.0 - fx) * (1.0 - fy) * v(0)
                        + fx * (1.0 - fy) * v(1)
                        + (1.0 - fx) * fy * v(2)
                        + fx * fy * v(3);
                    assert!((got[ch] as f64 - want).abs() <= 1.5, "{c:?} {wx} {wy} {ch}");
                }
            }
        }
        // The weights sum to exactly 256: white stays white for every fraction (the rounding
        // used to overflow a lane there).
        let white = [[255u8; 4]; 4];
        for wx in 0..=256 {
            for wy in [0, 1, 85, 128, 171, 255, 256] {
                assert_eq!(
                    blend(white.map(u32::from_le_bytes), wx, wy),
                    u32::MAX,
                    "{wx} {wy}"
                );
            }
        }
        let c = [
            [10, 20, 30, 40],
            [50, 60, 70, 80],
            [90, 100, 110, 120],
            [130, 140, 150, 160],
        ];
        let c32 = c.map(u32::from_le_bytes);
        assert_eq!(blend(c32, 0, 0), u32::from_le_bytes(c[0]));
        assert_eq!(blend(c32, 256, 0), u32::from_le_bytes(c[1]));
        assert_eq!(blend(c32, 0, 256), u32::from_le_bytes(c[2]));
        assert_eq!(blend(c32, 256, 256), u32::from_le_bytes(c[3]));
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
        let count = |ex: f64, ey: f64| painter_sheets(10, 8, DVec3::new(ex, ey, 1.0)).count();
        assert_eq!(count(5.0, 4.0), 4);
        assert_eq!(count(5.0, -3.0), 2);
        assert_eq!(count(-3.0, 4.0), 2);
        assert_eq!(count(20.0, 20.0), 1);
        assert_eq!(painter_sheets(10, 8, DVec3::ZERO).count(), 1);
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

    /// The z-buffer takes its colours from the vectorised row pass (on CPUs with AVX2), the
    /// painter from the per-sample path: wherever both keep the same sample, the colours must
    /// be the same bits. The scene has a silhouette, a crease and a second layer, so the slow
    /// path (taps off the surface) runs too.
    #[test]
    fn vector_colour_pass_equals_the_per_sample_path() {
        let (w, h) = (96u32, 72u32);
        let k = crate::camera::Intrinsics::new(80.0, DVec2::new(48.0, 36.0));
        let mut frame = Frame::new(w, h).unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = frame.index(x, y);
                let in_box = (30..60).contains(&x) && (20..50).contains(&y);
                let hole = (70..74).contains(&x) && (10..60).contains(&y);
                // Below the box, steps of 6 % every 3 columns: just past the depth tolerance.
                let steps = y >= 50 && x < 60;
                frame.depth[i] = if in_box {
                    2.0
                } else if steps {
                    3.0 * 1.06f32.powi((x / 3) as i32)
                } else {
                    3.0 + 0.01 * x as f32
                };
                frame.layer[i] = if hole {
                    NO_LAYER
                } else if in_box {
                    1
                } else {
                    0
                };
                let v = (x * 37 + y * 91) as u8;
                frame.color[i] = [v, v.wrapping_mul(3), (x * 5) as u8, 255 - y as u8];
            }
        }
        let view =
            ReferenceView::new(Camera::new(k, crate::camera::Pose::IDENTITY), frame).unwrap();
        let mut colour_sets = 0;
        for (i, c) in [
            DVec3::new(0.05, 0.02, 0.0),
            DVec3::new(-0.04, 0.03, -0.1),
            DVec3::new(0.02, -0.05, 0.15),
        ]
        .into_iter()
        .enumerate()
        {
            let r = crate::camera::rotation(DVec3::new(0.2, 1.0, 0.1), 0.01 * i as f64);
            let cam = Camera::new(k, crate::camera::Pose::from_center(r, c));
            let map = TransferMap::new(&view.camera, &cam).unwrap();
            let mut out = [Frame::new(w, h).unwrap(), Frame::new(w, h).unwrap()];
            let mut transfers = [ForwardTransfer::new(), ForwardTransfer::new()];
            for (k, order) in [TransferOrder::ZBuffer, TransferOrder::OcclusionCompatible]
                .into_iter()
                .enumerate()
            {
                let settings = TransferSettings {
                    order,
                    ..TransferSettings::default()
                };
                transfers[k]
                    .run(&mut out[k], &[&view], &[map], &settings)
                    .unwrap();
            }
            let (mut shared, mut covered) = (0, 0);
            for p in 0..out[0].len() {
                if out[0].layer[p] == NO_LAYER {
                    continue;
                }
                covered += 1;
                if out[1].layer[p] != NO_LAYER && transfers[0].sample(p) == transfers[1].sample(p) {
                    shared += 1;
                    assert_eq!(out[0].color[p], out[1].color[p], "pixel {p}, camera {i}");
                }
            }
            assert!(shared * 10 > covered * 9, "{shared} of {covered}");
            colour_sets += shared;
        }
        assert!(colour_sets > 10_000);
    }
}
