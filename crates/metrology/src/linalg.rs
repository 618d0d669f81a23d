//! Small dense linear algebra for the fits: Cholesky factorisation of symmetric positive
//! definite matrices (row-major, `n x n`), used by the Levenberg-Marquardt centroid fit
//! (5 to ~14 parameters) and the fiducial transform (up to ~60 terms).
//!
//! Kept in-crate rather than pulling a matrix library: the matrices are tiny and the
//! operations are three loops each.

/// In-place Cholesky factorisation `A = L L^T` of a row-major `n x n` SPD matrix; the lower
/// triangle of `a` receives `L`. Returns `None` if `A` is not (numerically) positive definite.
pub(crate) fn cholesky_in_place(a: &mut [f64], n: usize) -> Option<()> {
    if a.len() < n * n {
        return None;
    }
    // Relative pivot floor: a pivot below this fraction of the largest diagonal entry means the
    // system does not constrain that direction (degenerate fiducials, a spot without signal).
    let max_diag = (0..n).map(|i| a[i * n + i].abs()).fold(0.0_f64, f64::max);
    let floor = max_diag * 1e-13;
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d.partial_cmp(&floor) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in (j + 1)..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    Some(())
}

/// Solve `L L^T x = b` in place given the factor from [`cholesky_in_place`].
pub(crate) fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// Diagonal (Jacobi) scaling `d_i = 1/sqrt(A_ii)`: the fits mix parameters of very different
/// units (pixels, electrons), and the scaled matrix has a unit diagonal, so the pivot test in
/// [`cholesky_in_place`] becomes a test on the correlation matrix.
fn jacobi_scale(a: &[f64], n: usize) -> Option<Vec<f64>> {
    (0..n)
        .map(|i| {
            let d = a[i * n + i];
            (d > 0.0 && d.is_finite()).then(|| 1.0 / d.sqrt())
        })
        .collect()
}

/// Solve the SPD system `A x = b`; `a` is overwritten. `None` if singular.
pub(crate) fn solve_spd(a: &mut [f64], n: usize, b: &mut [f64]) -> Option<()> {
    let d = jacobi_scale(a, n)?;
    for i in 0..n {
        for j in 0..n {
            a[i * n + j] *= d[i] * d[j];
        }
        b[i] *= d[i];
    }
    cholesky_in_place(a, n)?;
    cholesky_solve(a, n, b);
    for i in 0..n {
        b[i] *= d[i];
    }
    Some(())
}

/// Inverse of an SPD matrix (row-major). `None` if singular.
pub(crate) fn invert_spd(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let d = jacobi_scale(a, n)?;
    let mut l = a.to_vec();
    for i in 0..n {
        for j in 0..n {
            l[i * n + j] *= d[i] * d[j];
        }
    }
    cholesky_in_place(&mut l, n)?;
    let mut inv = vec![0.0; n * n];
    let mut col = vec![0.0; n];
    for j in 0..n {
        col.iter_mut().for_each(|c| *c = 0.0);
        col[j] = 1.0;
        cholesky_solve(&l, n, &mut col);
        for i in 0..n {
            inv[i * n + j] = col[i] * d[i] * d[j];
        }
    }
    Some(inv)
}

/// `[x' M x, y' M y]` for the columns of `v` (`v[i] = [x_i, y_i]`), in one pass over `M`
/// (the transform's per-robot uncertainty: both axes share the coefficient covariance).
pub(crate) fn quadratic_forms_2(m: &[f64], n: usize, v: &[[f64; 2]]) -> [f64; 2] {
    let mut s = [0.0; 2];
    for (i, vi) in v.iter().enumerate().take(n) {
        let Some(row) = m.get(i * n..(i + 1) * n) else {
            break;
        };
        let mut r = [0.0; 2];
        for (mij, vj) in row.iter().zip(v) {
            r[0] += mij * vj[0];
            r[1] += mij * vj[1];
        }
        s[0] += vi[0] * r[0];
        s[1] += vi[1] * r[1];
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_quadratic_forms_in_one_pass() {
        // M = [[2, 1], [1, 3]]: x = (1, 2) -> 2 + 4 + 12 = 18; y = (-1, 1) -> 2 - 2 + 3 = 3.
        let m = [2.0, 1.0, 1.0, 3.0];
        let v = [[1.0, -1.0], [2.0, 1.0]];
        assert_eq!(quadratic_forms_2(&m, 2, &v), [18.0, 3.0]);
    }

    #[test]
    fn solves_a_known_system() {
        // A = [[4,2],[2,3]], x = [1,-2] -> b = [0,-4]
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        let mut b = vec![0.0, -4.0];
        solve_spd(&mut a, 2, &mut b).unwrap();
        assert!((b[0] - 1.0).abs() < 1e-12 && (b[1] + 2.0).abs() < 1e-12);
    }

    #[test]
    fn inverse_times_matrix_is_identity() {
        let a = vec![5.0, 1.0, 0.5, 1.0, 4.0, 0.2, 0.5, 0.2, 3.0];
        let inv = invert_spd(&a, 3).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn singular_matrix_is_refused() {
        let mut a = vec![1.0, 2.0, 2.0, 4.0];
        let mut b = vec![1.0, 1.0];
        assert!(solve_spd(&mut a, 2, &mut b).is_none());
    }
}
