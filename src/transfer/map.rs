//! The transfer map `x_v ~ B x + rho b4` of one reference into one view, from cameras or from the trilinear tensor.

use glam::{DMat3, DVec2, DVec3, Vec3};

use crate::camera::Camera;
use crate::error::{IbrError, Result, ensure_finite};
use crate::geometry::trifocal::{Trifocal, perpendicular_line};

/// The transfer `x_v ~ B x + rho b4` from one reference view into one target view.
///
/// `B` and `b4` are kept in `f64` for [`TransferMap::apply`] and as `f32` copies for the per-pixel
/// kernel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransferMap {
    pub(super) b: DMat3,
    pub(super) b4: DVec3,
    pub(super) epipole: DVec3,
    pub(super) kernel: Kernel,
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
    pub(super) fn new(b: &DMat3, b4: &DVec3) -> Self {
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

    pub(super) fn build(b: DMat3, b4: DVec3, epipole: DVec3) -> Result<TransferMap> {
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

pub(super) fn context(what: &str, e: IbrError) -> IbrError {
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
pub(super) fn valid_depth(d: f32) -> bool {
    d > 0.0 && d < f32::INFINITY
}
