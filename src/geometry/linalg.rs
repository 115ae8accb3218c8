//! Small dense linear algebra for the estimators: glam values in and out, a one-sided Jacobi SVD
//! inside.
//!
//! The SVD is written here rather than taken from nalgebra 0.35: its `SVD` with singular
//! vectors requested returns wrong decompositions for some ordinary inputs (a rank-2 3x3
//! fundamental matrix reconstructed with an error of 3 % of its norm in this crate's tests;
//! upstream issue dimforge/nalgebra#1172), and its fixed-size 3x3 path goes through `M^T M`,
//! which squares the condition number and loses exactly the null vectors needed here. One-sided
//! (Hestenes) Jacobi orthogonalises the columns of `A` by plane rotations; it is simple, always
//! converges, and computes small singular values and their vectors to high relative accuracy.

use glam::{DMat3, DVec3};

/// `m[r][c]` (row `r`, column `c`); glam stores columns.
#[inline]
pub(crate) fn at(m: &DMat3, r: usize, c: usize) -> f64 {
    m.col(c)[r]
}

/// A matrix from its rows.
pub(crate) fn from_rows(rows: [[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols_array_2d(&rows).transpose()
}

/// `[v]_x`, the matrix with `[v]_x w = v x w`.
pub(crate) fn skew(v: DVec3) -> DMat3 {
    from_rows([[0.0, -v.z, v.y], [v.z, 0.0, -v.x], [-v.y, v.x, 0.0]])
}

/// Frobenius norm.
pub(crate) fn frobenius(m: &DMat3) -> f64 {
    m.to_cols_array().iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// All nine entries finite.
pub(crate) fn is_finite_mat(m: &DMat3) -> bool {
    m.to_cols_array().iter().all(|v| v.is_finite())
}

/// A thin SVD `A = U diag(s) V^T` of an `m x n` matrix, singular values in descending order.
/// Matrices are column-major. `U` is `m x n` with unit columns where `s > 0` and zero columns
/// where `s = 0`; `V` is `n x n` orthogonal (also when `m < n`: its trailing columns then span the
/// null space).
pub(crate) struct Svd {
    /// Rows of `A`.
    pub m: usize,
    /// Columns of `A`.
    pub n: usize,
    /// Left singular vectors, column-major `m x n`.
    pub u: Vec<f64>,
    /// Singular values, descending.
    pub s: Vec<f64>,
    /// Right singular vectors, column-major `n x n`.
    pub v: Vec<f64>,
}

impl Svd {
    /// Column `j` of `V`.
    pub fn v_col(&self, j: usize) -> &[f64] {
        &self.v[j * self.n..(j + 1) * self.n]
    }

    /// Column `j` of `U`.
    pub fn u_col(&self, j: usize) -> &[f64] {
        &self.u[j * self.m..(j + 1) * self.m]
    }
}

/// One-sided Jacobi SVD of the `m x n` column-major matrix `a`. Returns `None` for non-finite
/// input or (never observed) failure to converge in 80 sweeps.
pub(crate) fn svd(mut a: Vec<f64>, m: usize, n: usize) -> Option<Svd> {
    if a.len() != m * n || !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut v = vec![0.0; n * n];
    for j in 0..n {
        v[j * n + j] = 1.0;
    }
    // Columns at the rounding level of A are numerically zero: their directions are noise that
    // no rotation can make orthogonal to anything, so they are left alone (otherwise exactly
    // rank-deficient matrices, the normal case here, would never converge).
    let total: f64 = a.iter().map(|x| x * x).sum();
    let negligible = (f64::EPSILON * f64::EPSILON) * total;
    let mut converged = false;
    for _sweep in 0..80 {
        let mut rotated = false;
        for p in 0..n {
            for q in p + 1..n {
                let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
                {
                    let cp = &a[p * m..(p + 1) * m];
                    let cq = &a[q * m..(q + 1) * m];
                    for (x, y) in cp.iter().zip(cq) {
                        alpha += x * x;
                        beta += y * y;
                        gamma += x * y;
                    }
                }
                if alpha <= negligible
                    || beta <= negligible
                    || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt()
                {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                rotate(&mut a, m, p, q, c, s);
                rotate(&mut v, n, p, q, c, s);
            }
        }
        if !rotated {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let norms: Vec<f64> = (0..n)
        .map(|j| {
            a[j * m..(j + 1) * m]
                .iter()
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| norms[j].total_cmp(&norms[i]));
    let mut u = vec![0.0; m * n];
    let mut vs = vec![0.0; n * n];
    let mut s = vec![0.0; n];
    for (k, &j) in order.iter().enumerate() {
        s[k] = norms[j];
        if norms[j] > 0.0 {
            for i in 0..m {
                u[k * m + i] = a[j * m + i] / norms[j];
            }
        }
        vs[k * n..(k + 1) * n].copy_from_slice(&v[j * n..(j + 1) * n]);
    }
    Some(Svd { m, n, u, s, v: vs })
}

/// Applies the rotation `(c, s)` to columns `p`, `q` of a column-major matrix with `rows` rows.
fn rotate(a: &mut [f64], rows: usize, p: usize, q: usize, c: f64, s: f64) {
    let (head, tail) = a.split_at_mut(q * rows);
    let cp = &mut head[p * rows..(p + 1) * rows];
    let cq = &mut tail[..rows];
    for (x, y) in cp.iter_mut().zip(cq.iter_mut()) {
        let (xp, yq) = (*x, *y);
        *x = c * xp - s * yq;
        *y = s * xp + c * yq;
    }
}

fn mat_to_colmajor(m: &DMat3) -> Vec<f64> {
    m.to_cols_array().to_vec()
}

fn vec3_of(v: &[f64]) -> DVec3 {
    DVec3::new(v[0], v[1], v[2])
}

/// Full SVD `m = U diag(s) V^T` of a 3x3 matrix, singular values in descending order, `U` and
/// `V` orthogonal (a left singular vector of a zero singular value completes the basis).
/// Returns `None` for non-finite input.
pub(crate) fn svd3(m: &DMat3) -> Option<(DMat3, DVec3, DMat3)> {
    let d = svd(mat_to_colmajor(m), 3, 3)?;
    let v = DMat3::from_cols(
        vec3_of(d.v_col(0)),
        vec3_of(d.v_col(1)),
        vec3_of(d.v_col(2)),
    );
    let s = DVec3::new(d.s[0], d.s[1], d.s[2]);
    let (u1, u2) = (vec3_of(d.u_col(0)), vec3_of(d.u_col(1)));
    // Columns at the rounding level were not orthogonalised (see `svd`): complete the basis.
    let tiny = 1e-300_f64.max(4.0 * f64::EPSILON * s.x);
    let u1 = if s.x > 1e-300 { u1 } else { DVec3::X };
    let u2 = if s.y > tiny {
        u2
    } else {
        u1.any_orthonormal_vector()
    };
    // The left null vector (s3 = 0) is not determined by A V / s: complete the basis. Where s3
    // is not zero the computed column is used, re-orthogonalised against the first two.
    let c = u1.cross(u2);
    let u3 = if s.z > tiny {
        let w = vec3_of(d.u_col(2));
        if w.dot(c) < 0.0 { -c } else { c }
    } else {
        c
    };
    Some((DMat3::from_cols(u1, u2, u3.normalize_or(c)), s, v))
}

/// The unit vector `x` minimising `|A x|` for the `rows x cols` matrix `A` given row by row, with
/// all `cols` singular values of `A` in descending order (exact zeros where `rows < cols`).
pub(crate) fn null_vector(data: &[f64], cols: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    if cols == 0 || !data.len().is_multiple_of(cols) {
        return None;
    }
    let rows = data.len() / cols;
    let mut a = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            a[c * rows + r] = data[r * cols + c];
        }
    }
    let d = svd(a, rows, cols)?;
    let x = d.v_col(cols - 1).to_vec();
    Some((x, d.s))
}

/// Least-squares solution of `A x = b` (`A` given row by row with `cols` columns), by SVD of the
/// column-equilibrated matrix (unknowns that multiply entries of very different sizes, pixels
/// and ones, otherwise cost digits the problem itself does not lose). Returns the solution and
/// the singular values of the equilibrated matrix, or `None` if it is rank deficient (smallest
/// singular value below `rel_tol` times the largest) or the input is not finite.
pub(crate) fn least_squares(
    data: &[f64],
    cols: usize,
    b: &[f64],
    rel_tol: f64,
) -> Option<(Vec<f64>, Vec<f64>)> {
    let rows = b.len();
    if cols == 0 || data.len() != rows * cols || rows < cols {
        return None;
    }
    let mut a = vec![0.0; rows * cols];
    let mut scale = vec![1.0; cols];
    for c in 0..cols {
        let n = (0..rows)
            .map(|r| data[r * cols + c].powi(2))
            .sum::<f64>()
            .sqrt();
        if n > 0.0 {
            scale[c] = 1.0 / n;
        }
        for r in 0..rows {
            a[c * rows + r] = data[r * cols + c] * scale[c];
        }
    }
    if !b.iter().all(|v| v.is_finite()) {
        return None;
    }
    let d = svd(a, rows, cols)?;
    let smax = d.s.first().copied().unwrap_or(0.0);
    let smin = d.s.last().copied().unwrap_or(0.0);
    if !(smax > 0.0) || smin <= rel_tol * smax {
        return None;
    }
    // x = V diag(1 / s) U^T b, then undo the column scaling.
    let mut x = vec![0.0; cols];
    for k in 0..cols {
        let coef = d.u_col(k).iter().zip(b).map(|(u, y)| u * y).sum::<f64>() / d.s[k];
        for (xi, vi) in x.iter_mut().zip(d.v_col(k)) {
            *xi += coef * vi;
        }
    }
    for (xi, sc) in x.iter_mut().zip(&scale) {
        *xi *= sc;
    }
    Some((x, d.s))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_svd3(m: DMat3) {
        let (u, s, v) = svd3(&m).unwrap();
        let back = u * DMat3::from_diagonal(s) * v.transpose();
        let scale = frobenius(&m).max(1e-300);
        assert!(
            frobenius(&(back - m)) < 1e-14 * scale,
            "{m}: {}",
            frobenius(&(back - m))
        );
        assert!(frobenius(&(u.transpose() * u - DMat3::IDENTITY)) < 1e-14);
        assert!(frobenius(&(v.transpose() * v - DMat3::IDENTITY)) < 1e-14);
        assert!(s.x >= s.y && s.y >= s.z && s.z >= 0.0);
    }

    #[test]
    fn rows_and_entries_agree() {
        let m = from_rows([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 10.0]]);
        assert_eq!(at(&m, 0, 2), 3.0);
        assert_eq!(at(&m, 2, 0), 7.0);
        assert_eq!(m.row(1), DVec3::new(4.0, 5.0, 6.0));
        let v = DVec3::new(1.0, -2.0, 0.5);
        let w = DVec3::new(0.3, 0.7, -1.1);
        assert!((skew(v) * w - v.cross(w)).length() < 1e-15);
    }

    #[test]
    fn svd3_reconstructs_and_finds_null_vectors() {
        // Rank 2: third row is the sum of the first two.
        let m = from_rows([[1.0, 2.0, 3.0], [-4.0, 0.5, 6.0], [-3.0, 2.5, 9.0]]);
        check_svd3(m);
        let (u, s, v) = svd3(&m).unwrap();
        assert!(s.z < 1e-14 * s.x);
        assert!((m * v.z_axis).length() < 1e-13);
        assert!((m.transpose() * u.z_axis).length() < 1e-13);
        // A rank-2 fundamental matrix on which nalgebra 0.35's SVD returns a wrong U.
        let g = from_rows([
            [
                0.02119942926453718,
                -0.06750704463360245,
                0.16154021488822504,
            ],
            [
                -0.015930492936244964,
                0.04117531548879484,
                -0.7269309669970125,
            ],
            [-0.1807764633199973, 0.6007387654947391, 0.21202153204079524],
        ]);
        check_svd3(g);
        let (u, _, _) = svd3(&g).unwrap();
        assert!((g.transpose() * u.z_axis).length() < 1e-15);
        // Full rank, rank 1, zero, and badly scaled.
        check_svd3(from_rows([
            [2.0, -1.0, 0.5],
            [0.3, 4.0, 1.0],
            [-1.0, 0.2, 3.0],
        ]));
        check_svd3(from_rows([
            [1.0, 2.0, 3.0],
            [2.0, 4.0, 6.0],
            [-1.0, -2.0, -3.0],
        ]));
        check_svd3(DMat3::ZERO);
        check_svd3(from_rows([
            [1e-6, 2e-6, 3e-3],
            [-4e-6, 5e-7, -7e-3],
            [3e-3, 8e-3, 1.0],
        ]));
        assert!(svd3(&from_rows([[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]])).is_none());
    }

    #[test]
    fn tall_and_wide_svds() {
        // 5 x 3: a tall matrix; singular values against the eigenvalues of A^T A.
        let rows = [
            [1.0, 2.0, 0.5],
            [0.0, -1.0, 3.0],
            [2.0, 2.0, 2.0],
            [-1.0, 0.5, 0.0],
            [4.0, -3.0, 1.0],
        ];
        let a: Vec<f64> = (0..3)
            .flat_map(|c| rows.iter().map(move |r| r[c]))
            .collect();
        let d = svd(a.clone(), 5, 3).unwrap();
        for k in 0..3 {
            // A v_k = s_k u_k.
            for i in 0..5 {
                let av: f64 = (0..3).map(|c| a[c * 5 + i] * d.v_col(k)[c]).sum();
                assert!((av - d.s[k] * d.u_col(k)[i]).abs() < 1e-13);
            }
        }
        // Two equations in three unknowns: x + y = 0 and z = 0 leave (1, -1, 0) / sqrt 2.
        let (x, s) = null_vector(&[1.0, 1.0, 0.0, 0.0, 0.0, 1.0], 3).unwrap();
        assert_eq!(s.len(), 3);
        assert!(s[2] < 1e-15);
        let r = 1.0 / 2f64.sqrt();
        assert!((x[0].abs() - r).abs() < 1e-15 && (x[0] + x[1]).abs() < 1e-15 && x[2] == 0.0);
    }

    #[test]
    fn least_squares_solves_and_rejects_rank_deficiency() {
        let (x, _) =
            least_squares(&[1.0, 0.0, 0.0, 1.0, 1.0, 1.0], 2, &[1.0, 2.0, 3.0], 1e-12).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 2.0).abs() < 1e-12);
        assert!(least_squares(&[1.0, 2.0, 2.0, 4.0], 2, &[1.0, 2.0], 1e-12).is_none());
        // Inconsistent: the mean.
        let (x, _) = least_squares(&[1.0, 1.0, 1.0], 1, &[1.0, 2.0, 6.0], 1e-12).unwrap();
        assert!((x[0] - 3.0).abs() < 1e-14);
    }
}
