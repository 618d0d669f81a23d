//! One robot's track of sightings: the small dense algebra of its marginalised offset
//! (covariance `C_i` over its exposures, its inverse `Q_i`, and the conditional mean of its
//! current offset; `super` module docs for the model).

use super::Track;

/// `C_i` of a track (module docs), row-major.
fn covariance(t: &Track, vb: f64) -> Vec<f64> {
    let m = t.obs.len();
    let mut c = vec![0.0; m * m];
    for (o, a) in t.obs.iter().enumerate() {
        for (p, b) in t.obs.iter().enumerate() {
            c[o * m + p] = vb + moved_var(t, a.moves.min(b.moves));
        }
        c[o * m + o] += a.sigma2;
    }
    c
}

/// `C_i^-1` (row-major), by Gauss-Jordan on the small symmetric positive-definite block.
pub(super) fn precision(t: &Track, vb: f64) -> Vec<f64> {
    invert(covariance(t, vb), t.obs.len())
}

/// Inverse of the `m x m` row-major matrix `a` by Gauss-Jordan without pivoting (for the
/// small symmetric positive-definite blocks of this estimator); a zero pivot leaves its row.
pub(super) fn invert(mut a: Vec<f64>, m: usize) -> Vec<f64> {
    let mut inv = vec![0.0; m * m];
    for i in 0..m {
        inv[i * m + i] = 1.0;
    }
    for c in 0..m {
        let piv = a[c * m + c];
        if piv.abs() < 1e-300 {
            continue;
        }
        for k in 0..m {
            a[c * m + k] /= piv;
            inv[c * m + k] /= piv;
        }
        for r in 0..m {
            if r == c {
                continue;
            }
            let f = a[r * m + c];
            if f == 0.0 {
                continue;
            }
            for k in 0..m {
                a[r * m + k] -= f * a[c * m + k];
                inv[r * m + k] -= f * inv[c * m + k];
            }
        }
    }
    inv
}

/// Conditional mean and variance (per axis) of the robot's current offset `d + e_now` given
/// its residuals `z`, with `q` its precision ([`precision`]).
pub(super) fn conditional_offset(t: &Track, q: &[f64], z: &[[f64; 2]], vb: f64) -> ([f64; 2], f64) {
    let m = t.obs.len();
    let now = t.obs.last().map_or(0, |o| o.moves);
    // Cov(offset now, y_o) = vb + the variance of the moves before y_o (all made before now).
    let c: Vec<f64> = t
        .obs
        .iter()
        .map(|o| vb + moved_var(t, o.moves.min(now)))
        .collect();
    let mut u = [0.0; 2];
    let mut cqc = 0.0;
    for o in 0..m {
        let mut qc = 0.0;
        for p in 0..m {
            qc += q[o * m + p] * c[p];
            u[0] += c[o] * q[o * m + p] * z[p][0];
            u[1] += c[o] * q[o * m + p] * z[p][1];
        }
        cqc += c[o] * qc;
    }
    (u, vb + moved_var(t, now) - cqc)
}

/// The track's chi-square `sum z_o' Q_op z_p` over both axes.
pub(super) fn chi2(q: &[f64], z: &[[f64; 2]]) -> f64 {
    let m = z.len();
    let mut chi2 = 0.0;
    for (o, zo) in z.iter().enumerate() {
        for (p, zp) in z.iter().enumerate() {
            chi2 += q[o * m + p] * (zo[0] * zp[0] + zo[1] * zp[1]);
        }
    }
    chi2
}

/// Summed variance of the track's first `m` moves, mm^2.
fn moved_var(t: &Track, m: u32) -> f64 {
    t.move_var.get(m as usize).copied().unwrap_or(0.0)
}
