//! Small dense linear-algebra helpers shared by the estimators: glam values in, nalgebra
//! decompositions inside.
//!
//! nalgebra's fixed-size 3x3 SVD goes through the eigenvectors of `M^T M`, which squares the
//! condition number and loses the null vectors this module is mostly about, so every SVD here uses
//! the dynamic (Golub–Kahan) path.

use glam::{DMat3, DVec3};
use nalgebra::DMatrix;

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

fn to_na(m: &DMat3) -> DMatrix<f64> {
    DMatrix::from_fn(3, 3, |r, c| at(m, r, c))
}

fn col3(m: &DMatrix<f64>, c: usize) -> DVec3 {
    DVec3::new(m[(0, c)], m[(1, c)], m[(2, c)])
}

/// Full SVD `m = U diag(s) V^T` of a 3x3 matrix, singular values in descending order.
/// Returns `None` if the iteration did not converge (non-finite input).
pub(crate) fn svd3(m: &DMat3) -> Option<(DMat3, DVec3, DMat3)> {
    if !is_finite_mat(m) {
        return None;
    }
    let svd = nalgebra::SVD::try_new(to_na(m), true, true, f64::EPSILON, 0)?;
    let u = svd.u?;
    let v_t = svd.v_t?;
    let s = &svd.singular_values;
    let u = DMat3::from_cols(col3(&u, 0), col3(&u, 1), col3(&u, 2));
    let vt = v_t.transpose();
    let v = DMat3::from_cols(col3(&vt, 0), col3(&vt, 1), col3(&vt, 2));
    Some((u, DVec3::new(s[0], s[1], s[2]), v))
}

/// The unit vector `x` minimising `|A x|` for the `rows x cols` matrix `A` given row by row, with
/// all singular values of `A` in descending order (`cols` of them: systems with fewer rows than
/// columns are padded with zero rows, so the missing ones are exact zeros).
pub(crate) fn null_vector(data: &[f64], cols: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    if cols == 0 || data.len() % cols != 0 || !data.iter().all(|v| v.is_finite()) {
        return None;
    }
    let rows = data.len() / cols;
    let padded = rows.max(cols);
    let mut a = DMatrix::<f64>::zeros(padded, cols);
    for r in 0..rows {
        for c in 0..cols {
            a[(r, c)] = data[r * cols + c];
        }
    }
    let svd = nalgebra::SVD::try_new(a, false, true, f64::EPSILON, 0)?;
    let v_t = svd.v_t?;
    let s: Vec<f64> = svd.singular_values.iter().copied().collect();
    let last = v_t.nrows().checked_sub(1)?;
    let x: Vec<f64> = (0..cols).map(|c| v_t[(last, c)]).collect();
    Some((x, s))
}

/// Least-squares solution of `A x = b` (`A` given row by row with `cols` columns), by SVD.
/// Returns the solution and the singular values of `A` with unit columns, or `None` if that
/// matrix is rank deficient (smallest singular value below `rel_tol` times the largest).
pub(crate) fn least_squares(
    data: &[f64],
    cols: usize,
    b: &[f64],
    rel_tol: f64,
) -> Option<(Vec<f64>, Vec<f64>)> {
    if cols == 0 || data.len() != b.len() * cols || b.len() < cols {
        return None;
    }
    if !data.iter().chain(b).all(|v| v.is_finite()) {
        return None;
    }
    let mut a = DMatrix::from_row_slice(b.len(), cols, data);
    // Equilibrate the columns: unknowns multiplying entries of very different sizes (pixels and
    // ones) otherwise cost digits the problem itself does not lose.
    let mut col_scale = vec![1.0; cols];
    for (c, sc) in col_scale.iter_mut().enumerate() {
        let n = a.column(c).norm();
        if n > 0.0 {
            *sc = 1.0 / n;
            a.column_mut(c).scale_mut(*sc);
        }
    }
    let rhs = DMatrix::from_column_slice(b.len(), 1, b);
    let svd = nalgebra::SVD::try_new(a, true, true, f64::EPSILON, 0)?;
    let s: Vec<f64> = svd.singular_values.iter().copied().collect();
    let smax = s.first().copied().unwrap_or(0.0);
    let smin = s.last().copied().unwrap_or(0.0);
    if smax <= 0.0 || smin <= rel_tol * smax {
        return None;
    }
    let x = svd.solve(&rhs, 0.0).ok()?;
    Some((x.iter().zip(&col_scale).map(|(v, sc)| v * sc).collect(), s))
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn svd3_reconstructs_and_finds_the_null_vector() {
        // Rank 2: third row is the sum of the first two.
        let m = from_rows([[1.0, 2.0, 3.0], [-4.0, 0.5, 6.0], [-3.0, 2.5, 9.0]]);
        let (u, s, v) = svd3(&m).unwrap();
        let back = u * DMat3::from_diagonal(s) * v.transpose();
        assert!(frobenius(&(back - m)) < 1e-12);
        assert!(s.z < 1e-14 * s.x && s.x >= s.y && s.y >= s.z);
        assert!((m * v.z_axis).length() < 1e-13);
        assert!((m.transpose() * u.z_axis).length() < 1e-13);
    }

    #[test]
    fn null_vector_pads_short_systems() {
        // Two equations in three unknowns: x + y = 0 and z = 0 leave (1, -1, 0).
        let (x, s) = null_vector(&[1.0, 1.0, 0.0, 0.0, 0.0, 1.0], 3).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[2], 0.0);
        let r = 1.0 / 2f64.sqrt();
        assert!((x[0].abs() - r).abs() < 1e-15 && (x[0] + x[1]).abs() < 1e-15 && x[2] == 0.0);
    }

    #[test]
    fn least_squares_solves_and_rejects_rank_deficiency() {
        let (x, _) =
            least_squares(&[1.0, 0.0, 0.0, 1.0, 1.0, 1.0], 2, &[1.0, 2.0, 3.0], 1e-12).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 2.0).abs() < 1e-12);
        assert!(least_squares(&[1.0, 2.0, 2.0, 4.0], 2, &[1.0, 2.0], 1e-12).is_none());
    }
}
