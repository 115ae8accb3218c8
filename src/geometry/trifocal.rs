//! The trilinear (trifocal) tensor: from three cameras, from point triplets, for two reference
//! views with the third replicated and its update for a moved camera (Avidan & Shashua), point
//! transfer, and the factorisation back into the third camera.
//!
//! Index convention (Hartley & Zisserman): with cameras `P1 = [I | 0]`, `P2 = [A | a4]`,
//! `P3 = [B | b4]`, `T_i^{jk} = a_i^j b4^k - a4^j b_i^k`, where `a_i^j` is the entry of `A` in row
//! `j`, column `i` (`a_i` is the i-th column of `A`). `t[i][j][k]` stores `T_i^{jk}`. A point
//! `x1` and any line `l2` through its match in image 2 transfer to
//! `x3^k = x1^i l2_j T_i^{jk}`, which expands to `(l2 . A x1) b4 - (l2 . a4) B x1`.

use glam::{DMat3, DVec2, DVec3};

use super::linalg::{at, from_rows, is_finite_mat, least_squares, null_vector, skew};
use super::normalize::{apply_normalization, hartley_normalization};
use crate::error::{IbrError, Result};

/// A trifocal tensor `T_i^{jk}`, stored as `t[i][j][k]` (see the module documentation). It is
/// defined up to a scale factor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trifocal {
    /// `t[i][j][k] = T_i^{jk}`.
    pub t: [[[f64; 3]; 3]; 3],
}

/// A point triplet: the same scene point in images 1, 2 and 3 (pixels).
pub type Triplet = (DVec2, DVec2, DVec2);

/// Below this ratio of the 26th to the 1st singular value the triplets leave a solution space of
/// two or more dimensions (too few distinct points, collinear or coplanar configurations).
const NULL_SPACE_TOL: f64 = 1e-9;

/// The line through `x2` perpendicular to the epipolar line `l_epi` (any scale), i.e.
/// `(l2, -l1, -x l2 + y l1)` normalised to a unit normal: the well-conditioned choice of line for
/// point transfer (Hartley & Zisserman 15.3; the epipolar line itself would give 0). `None` when
/// the epipolar line is undefined (its normal vanishes: `x1` is the epipole of image 1).
pub fn perpendicular_line(l_epi: DVec3, x2: DVec2) -> Option<DVec3> {
    let n = (l_epi.x * l_epi.x + l_epi.y * l_epi.y).sqrt();
    if !(n > 1e-300) || !n.is_finite() || !x2.is_finite() {
        return None;
    }
    let (a, b) = (l_epi.x / n, l_epi.y / n);
    Some(DVec3::new(b, -a, -x2.x * b + x2.y * a))
}

/// The projective depth `rho` with `x2 ~ A x1 + rho a4` for the second camera `[A | a4]` (first
/// camera `[I | 0]`), from the match `x1 -> x2`.
///
/// With `l'` the line through `x2` perpendicular to the epipolar line `a4 x (A x1)`, `l' . x2 = 0`
/// gives `rho = -(l' . A x1) / (l' . a4)`. Sign convention: exactly the `rho` of
/// `x2 ~ A x1 + rho a4` with `x1 = (x, y, 1)`; for calibrated cameras (`A = K2 R K1^-1`,
/// `a4 = K2 t`) it is the inverse depth `1 / Z1` of the point in camera 1, in the units of `t`.
/// The tensor transfer is then `x3 ~ B x1 + rho b4` (see [`Trifocal::third_camera`]).
///
/// `None` when it is ill-conditioned: `x1` maps to the epipole (no epipolar line), `x2` is at the
/// epipole (`l' . a4 = 0`), or any input is not finite.
pub fn projective_depth(a: &DMat3, a4: &DVec3, x1: DVec2, x2: DVec2) -> Option<f64> {
    if !is_finite_mat(a) || !a4.is_finite() || !x1.is_finite() {
        return None;
    }
    let ax = *a * x1.extend(1.0);
    let l_epi = a4.cross(ax);
    if l_epi.truncate().length() <= 1e-12 * a4.length() * ax.length() {
        return None;
    }
    let l = perpendicular_line(l_epi, x2)?;
    let d = l.dot(*a4);
    if d.abs() <= 1e-12 * a4.length() * (1.0 + x2.length()) {
        return None;
    }
    let rho = -l.dot(ax) / d;
    rho.is_finite().then_some(rho)
}

impl Trifocal {
    /// The zero tensor.
    pub const ZERO: Trifocal = Trifocal {
        t: [[[0.0; 3]; 3]; 3],
    };

    /// The tensor of `P1 = [I | 0]`, `P2 = [A | a4]`, `P3 = [B | b4]`, each camera given as its left
    /// 3x3 block and last column: `T_i^{jk} = a_i^j b4^k - a4^j b_i^k`.
    pub fn from_cameras(p2: (DMat3, DVec3), p3: (DMat3, DVec3)) -> Trifocal {
        let (a, a4) = p2;
        let (b, b4) = p3;
        let mut t = [[[0.0; 3]; 3]; 3];
        for (i, ti) in t.iter_mut().enumerate() {
            for (j, tij) in ti.iter_mut().enumerate() {
                for (k, v) in tij.iter_mut().enumerate() {
                    *v = at(&a, j, i) * b4[k] - a4[j] * at(&b, k, i);
                }
            }
        }
        Trifocal { t }
    }

    /// The `<1, 2, 2>` tensor of two reference views, the third replicating the second
    /// (`P3 = P2 = [A | a4]`), as in the paper: the seed that [`Trifocal::avidan_shashua`]
    /// updates for a moved camera. It is antisymmetric in `j, k`.
    pub fn seed(a: DMat3, a4: DVec3) -> Trifocal {
        Trifocal::from_cameras((a, a4), (a, a4))
    }

    /// The tensor of views 1, 2 and a camera moved from view 2 by the homography `R' = K R K^-1`
    /// and `t' = K t` (Avidan & Shashua 1997): `G_i^{jk} = R'^k_l T_i^{jl} + t'^k a_i^j`, with
    /// `self` the seed (`<1, 2, 2>`) tensor of `P2 = [A | a4]`. For the seed this is exactly the
    /// tensor of `P3 = [R' A | R' a4 + t']`, so `t` is in the units of `a4` (the reference baseline).
    pub fn avidan_shashua(&self, a: &DMat3, r_prime: &DMat3, t_prime: &DVec3) -> Trifocal {
        let mut g = [[[0.0; 3]; 3]; 3];
        for (i, gi) in g.iter_mut().enumerate() {
            for (j, gij) in gi.iter_mut().enumerate() {
                for (k, v) in gij.iter_mut().enumerate() {
                    let rotated: f64 = (0..3).map(|l| at(r_prime, k, l) * self.t[i][j][l]).sum();
                    *v = rotated + t_prime[k] * at(a, j, i);
                }
            }
        }
        Trifocal { t: g }
    }

    /// The slice `T_i` as a matrix (row `j`, column `k`).
    pub fn slice(&self, i: usize) -> DMat3 {
        from_rows(self.t[i])
    }

    /// Frobenius norm of all 27 entries.
    pub fn norm(&self) -> f64 {
        self.t
            .iter()
            .flatten()
            .flatten()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt()
    }

    /// The same tensor scaled to unit norm (unchanged if it is zero).
    pub fn normalized(&self) -> Trifocal {
        let n = self.norm();
        if n > 0.0 && n.is_finite() {
            self.scaled(1.0 / n)
        } else {
            *self
        }
    }

    /// Every entry multiplied by `s`.
    pub fn scaled(&self, s: f64) -> Trifocal {
        let mut t = self.t;
        t.iter_mut().flatten().flatten().for_each(|v| *v *= s);
        Trifocal { t }
    }

    /// The relative distance of two tensors up to scale and sign:
    /// `min_s |s a - b| / |b|`, 0 for proportional tensors.
    pub fn distance_up_to_scale(&self, other: &Trifocal) -> f64 {
        let a: Vec<f64> = self.t.iter().flatten().flatten().copied().collect();
        let b: Vec<f64> = other.t.iter().flatten().flatten().copied().collect();
        let ab: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        let aa: f64 = a.iter().map(|x| x * x).sum();
        let bb: f64 = b.iter().map(|x| x * x).sum();
        if aa == 0.0 || bb == 0.0 {
            return if aa == bb { 0.0 } else { f64::INFINITY };
        }
        let s = ab / aa;
        let r: f64 = a.iter().zip(&b).map(|(x, y)| (s * x - y).powi(2)).sum();
        (r / bb).sqrt()
    }

    /// All entries finite.
    pub fn is_finite(&self) -> bool {
        self.t.iter().flatten().flatten().all(|v| v.is_finite())
    }

    /// `x3^k = x1^i l2_j T_i^{jk}` for the point `x1` of image 1 and a line `l2` of image 2 through
    /// its match (homogeneous result, not normalised).
    pub fn transfer_with_line(&self, x1: DVec2, l2: DVec3) -> DVec3 {
        let x = x1.extend(1.0);
        let mut out = DVec3::ZERO;
        for i in 0..3 {
            for j in 0..3 {
                let w = x[i] * l2[j];
                for k in 0..3 {
                    out[k] += w * self.t[i][j][k];
                }
            }
        }
        out
    }

    /// Transfers the match `x1 -> x2` into image 3 through the line through `x2` perpendicular to
    /// its epipolar line `f12 x1` (`f12` is F of images 1 and 2, `x2^T F x1 = 0`; its accuracy only
    /// affects conditioning, as any line through `x2` but the epipolar one gives the same point).
    ///
    /// Errors: [`IbrError::NonFinite`] for NaN/inf input; [`IbrError::Degenerate`] when `x1` is the
    /// epipole (no epipolar line) or the transferred point is at infinity or undefined.
    pub fn transfer(&self, x1: DVec2, x2: DVec2, f12: &DMat3) -> Result<DVec2> {
        if !x1.is_finite() || !x2.is_finite() || !is_finite_mat(f12) || !self.is_finite() {
            return Err(IbrError::NonFinite(format!("transfer of ({x1}) -> ({x2})")));
        }
        let l_epi = *f12 * x1.extend(1.0);
        let no_line = || {
            IbrError::Degenerate(format!(
                "({x1}) is the epipole of image 1: no epipolar line"
            ))
        };
        let f_norm = f12
            .to_cols_array()
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        if l_epi.truncate().length() <= 1e-12 * f_norm * x1.extend(1.0).length() {
            return Err(no_line());
        }
        let line = perpendicular_line(l_epi, x2).ok_or_else(no_line)?;
        let h = self.transfer_with_line(x1, line);
        let scale = h.length();
        if !(h.z.abs() > 1e-12 * scale) {
            return Err(IbrError::Degenerate(format!(
                "({x1}) -> ({x2}) transfers to a point at infinity (or nowhere) in image 3"
            )));
        }
        Ok(DVec2::new(h.x / h.z, h.y / h.z))
    }

    /// The epipoles `(e', e'')` of camera 1 in images 2 and 3 (homogeneous, unit length): the
    /// common perpendiculars of the left and right null vectors of the slices `T_i`.
    pub fn epipoles(&self) -> Result<(DVec3, DVec3)> {
        if !self.is_finite() {
            return Err(IbrError::NonFinite("trifocal tensor".into()));
        }
        let mut left = Vec::with_capacity(9);
        let mut right = Vec::with_capacity(9);
        for i in 0..3 {
            let ti = self.slice(i);
            let (u, s, v) = super::linalg::svd3(&ti)
                .ok_or_else(|| IbrError::Degenerate("SVD of a tensor slice failed".into()))?;
            if !(s.x > 0.0) {
                return Err(IbrError::Degenerate(format!("tensor slice T_{i} vanishes")));
            }
            left.extend_from_slice(&u.z_axis.to_array());
            right.extend_from_slice(&v.z_axis.to_array());
        }
        let solve = |rows: &[f64]| -> Result<DVec3> {
            let (x, s) = null_vector(rows, 3)
                .ok_or_else(|| IbrError::Degenerate("epipole SVD failed".into()))?;
            if s[1] <= 1e-9 * s[0] {
                return Err(IbrError::Degenerate("tensor epipole is not unique".into()));
            }
            let e = DVec3::new(x[0], x[1], x[2]);
            Ok(if e.z < 0.0 { -e } else { e })
        };
        Ok((solve(&left)?, solve(&right)?))
    }

    /// The fundamental matrix of images 1 and 2 implied by the tensor,
    /// `F = [e']_x [T_1, T_2, T_3] e''` (column `i` is `e' x (T_i e'')`), unit Frobenius norm,
    /// `x2^T F x1 = 0`.
    pub fn fundamental_12(&self) -> Result<DMat3> {
        let (e2, e3) = self.epipoles()?;
        let cols: Vec<DVec3> = (0..3).map(|i| e2.cross(self.slice(i) * e3)).collect();
        let f = DMat3::from_cols(cols[0], cols[1], cols[2]);
        super::fundamental::normalize_f(f)
            .ok_or_else(|| IbrError::Degenerate("tensor gives a vanishing F".into()))
    }

    /// Normalised linear estimate from at least seven point triplets (Hartley & Zisserman
    /// algorithm 16.1 without the algebraic refinement): each image's points are normalised
    /// (Hartley), each triplet contributes the nine equations
    /// `[x2]_x (x1^i T_i) [x3]_x = 0`, the least singular vector is the normalised tensor, and
    /// `T_i^{jk} = H1^r_i (H2^-1)^j_s (H3^-1)^k_t T^_r^{st}` undoes the normalisation.
    /// The result has unit norm.
    ///
    /// Errors: [`IbrError::NonFinite`] for NaN/inf; [`IbrError::Degenerate`] for fewer than seven
    /// triplets or configurations that do not determine the tensor.
    pub fn from_triplets(triplets: &[Triplet]) -> Result<Trifocal> {
        if triplets.len() < 7 {
            return Err(IbrError::Degenerate(format!(
                "the trifocal tensor needs at least 7 point triplets, got {}",
                triplets.len()
            )));
        }
        if let Some(i) = triplets
            .iter()
            .position(|(a, b, c)| !a.is_finite() || !b.is_finite() || !c.is_finite())
        {
            return Err(IbrError::NonFinite(format!("point triplet {i}")));
        }
        let p1: Vec<DVec2> = triplets.iter().map(|t| t.0).collect();
        let p2: Vec<DVec2> = triplets.iter().map(|t| t.1).collect();
        let p3: Vec<DVec2> = triplets.iter().map(|t| t.2).collect();
        let h1 = hartley_normalization(&p1)?;
        let h2 = hartley_normalization(&p2)?;
        let h3 = hartley_normalization(&p3)?;
        let mut rows = Vec::with_capacity(triplets.len() * 9 * 27);
        for (a, b, c) in triplets {
            let x = apply_normalization(&h1, *a).extend(1.0);
            let s2 = skew(apply_normalization(&h2, *b).extend(1.0));
            let s3 = skew(apply_normalization(&h3, *c).extend(1.0));
            for s in 0..3 {
                for t in 0..3 {
                    for i in 0..3 {
                        for q in 0..3 {
                            for r in 0..3 {
                                rows.push(x[i] * at(&s2, s, q) * at(&s3, r, t));
                            }
                        }
                    }
                }
            }
        }
        let (v, sv) = null_vector(&rows, 27).ok_or_else(|| {
            IbrError::Degenerate(format!("tensor SVD failed on {} triplets", triplets.len()))
        })?;
        if sv[25] <= NULL_SPACE_TOL * sv[0] {
            return Err(IbrError::Degenerate(format!(
                "{} point triplets do not determine the trifocal tensor (collinear, coplanar or \
                 repeated points)",
                triplets.len()
            )));
        }
        let mut hat = [[[0.0; 3]; 3]; 3];
        for (i, hi) in hat.iter_mut().enumerate() {
            for (j, hij) in hi.iter_mut().enumerate() {
                for (k, val) in hij.iter_mut().enumerate() {
                    *val = v[i * 9 + j * 3 + k];
                }
            }
        }
        let h2i = h2.inverse();
        let h3i = h3.inverse();
        let mut t = [[[0.0; 3]; 3]; 3];
        for (i, ti) in t.iter_mut().enumerate() {
            for (j, tij) in ti.iter_mut().enumerate() {
                for (k, out) in tij.iter_mut().enumerate() {
                    let mut acc = 0.0;
                    for (r, hr) in hat.iter().enumerate() {
                        let w1 = at(&h1, r, i);
                        if w1 == 0.0 {
                            continue;
                        }
                        for (s, hrs) in hr.iter().enumerate() {
                            let w2 = w1 * at(&h2i, j, s);
                            for (tt, v) in hrs.iter().enumerate() {
                                acc += w2 * at(&h3i, k, tt) * v;
                            }
                        }
                    }
                    *out = acc;
                }
            }
        }
        Ok(Trifocal { t }.normalized())
    }

    /// Recovers the third camera `[B | b4]` from the tensor and the second camera `[A | a4]`
    /// (first camera `[I | 0]`) by linear least squares on the 27 equations
    /// `G_i^{jk} = a_i^j b4^k - a4^j b_i^k` in the 12 unknowns. The result carries the tensor's
    /// scale, so with `rho` from [`projective_depth`] for the same `(A, a4)`,
    /// `B x1 + rho b4` is proportional to the tensor transfer of `x1`: the renderer's factored form.
    /// A tensor that is not of this form for the given `(A, a4)` gets the least-squares fit.
    ///
    /// Errors: [`IbrError::NonFinite`] for NaN/inf; [`IbrError::Degenerate`] when `(A, a4)` does
    /// not determine the factorisation (e.g. `a4 = 0`).
    pub fn third_camera(&self, a: &DMat3, a4: &DVec3) -> Result<(DMat3, DVec3)> {
        if !self.is_finite() || !is_finite_mat(a) || !a4.is_finite() {
            return Err(IbrError::NonFinite("tensor or second camera".into()));
        }
        // Unknowns: B row-major (index 3 k + i for B[k][i]), then b4 (9 + k).
        let mut rows = vec![0.0; 27 * 12];
        let mut rhs = vec![0.0; 27];
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    let e = i * 9 + j * 3 + k;
                    rows[e * 12 + 9 + k] = at(a, j, i);
                    rows[e * 12 + 3 * k + i] = -a4[j];
                    rhs[e] = self.t[i][j][k];
                }
            }
        }
        let (x, _) = least_squares(&rows, 12, &rhs, 1e-12).ok_or_else(|| {
            IbrError::Degenerate(
                "the second camera does not determine the third from the tensor (a4 = 0 or A \
                 degenerate)"
                    .into(),
            )
        })?;
        let b = from_rows([[x[0], x[1], x[2]], [x[3], x[4], x[5]], [x[6], x[7], x[8]]]);
        Ok((b, DVec3::new(x[9], x[10], x[11])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cams() -> ((DMat3, DVec3), (DMat3, DVec3)) {
        let a = from_rows([[1.02, 0.03, 4.0], [-0.02, 0.99, -3.0], [1e-4, -2e-4, 1.0]]);
        let b = from_rows([[0.97, -0.05, -6.0], [0.04, 1.01, 2.0], [-1e-4, 1e-4, 1.0]]);
        (
            (a, DVec3::new(300.0, 10.0, 0.05)),
            (b, DVec3::new(-200.0, 40.0, -0.1)),
        )
    }

    fn project(p: &(DMat3, DVec3), x: DVec3) -> DVec2 {
        let h = p.0 * x + p.1;
        DVec2::new(h.x / h.z, h.y / h.z)
    }

    #[test]
    fn transfer_with_any_line_through_x2_gives_the_projection() {
        let (p2, p3) = cams();
        let t = Trifocal::from_cameras(p2, p3);
        // A point in P1 = [I|0] coordinates (pixel-like, depth 5).
        let x = DVec3::new(120.0, 80.0, 1.0) * 5.0;
        let x1 = DVec2::new(120.0, 80.0);
        let x2 = project(&p2, x);
        let want = project(&p3, x);
        let line = DVec3::new(0.3, 1.0, -(0.3 * x2.x + x2.y));
        let h = t.transfer_with_line(x1, line);
        assert!((DVec2::new(h.x / h.z, h.y / h.z) - want).length() < 1e-9);
        let f = skew(p2.1) * p2.0;
        assert!((t.transfer(x1, x2, &f).unwrap() - want).length() < 1e-9);
    }

    #[test]
    fn projective_depth_is_inverse_depth_and_factors_the_transfer() {
        let (p2, p3) = cams();
        let t = Trifocal::from_cameras(p2, p3).scaled(-3.7);
        let (b, b4) = t.third_camera(&p2.0, &p2.1).unwrap();
        let depth = 5.0;
        let x1 = DVec2::new(120.0, 80.0);
        let x = x1.extend(1.0) * depth;
        let x2 = project(&p2, x);
        let rho = projective_depth(&p2.0, &p2.1, x1, x2).unwrap();
        assert!((rho - 1.0 / depth).abs() < 1e-12, "{rho}");
        let h = b * x1.extend(1.0) + rho * b4;
        assert!((DVec2::new(h.x / h.z, h.y / h.z) - project(&p3, x)).length() < 1e-9);
        // The tensor's scale reaches the camera: B = -3.7 B_true.
        assert!(
            (b + p3.0 * 3.7)
                .to_cols_array()
                .iter()
                .all(|e| e.abs() < 1e-9)
        );
    }

    #[test]
    fn tensor_epipoles_and_fundamental() {
        let (p2, p3) = cams();
        let t = Trifocal::from_cameras(p2, p3);
        let (e2, e3) = t.epipoles().unwrap();
        assert!(e2.cross(p2.1.normalize()).length() < 1e-12);
        assert!(e3.cross(p3.1.normalize()).length() < 1e-12);
        let f = t.fundamental_12().unwrap();
        let want = super::super::fundamental::normalize_f(skew(p2.1) * p2.0).unwrap();
        let d = (f - want)
            .to_cols_array()
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        let d2 = (f + want)
            .to_cols_array()
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        assert!(d.min(d2) < 1e-12);
    }
}
