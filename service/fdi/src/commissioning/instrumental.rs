//! Least squares with instruments, for the learner's fits.
//!
//! A block's regressors (its own means of ω and I) carry the noise of the
//! very samples its innovations are computed from: q₁₇ holds each
//! sample's current noise times Rm/Lm. Ordinary least squares fits that
//! shared noise as a parameter. On a steady operating point, where Ī and ω̄
//! hardly move but for their noise, it gives δRm ≈ −Rm with a small
//! standard error, and δkw makes up for it. Instrumental variables remove
//! this: each observation also carries instruments z (the same regressors
//! taken from an earlier block, independent of its noise), and
//!
//! ```text
//! θ = (ZᵀX)⁻¹ Zᵀy,   Cov θ = σ² (ZᵀX)⁻¹ ZᵀZ (XᵀZ)⁻¹,   σ² = |y − Xθ|² / (n − P)
//! ```
//!
//! With z = x it is ordinary least squares.

/// A symmetric N×N matrix by its upper triangle, row by row: T = N(N+1)/2
/// entries (ZᵀZ and XᵀX are symmetric bit for bit: z_i z_j = z_j z_i).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Symmetric<const N: usize, const T: usize>([f64; T]);

impl<const N: usize, const T: usize> Symmetric<N, T> {
    /// Where entry (i, j) is kept.
    #[inline]
    fn index(i: usize, j: usize) -> usize {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        i * N - i * i.saturating_sub(1) / 2 + (j - i)
    }

    #[inline]
    fn get(&self, i: usize, j: usize) -> f64 {
        self.0[Self::index(i, j)]
    }
}

/// Sums of N regressors x, their instruments z and the observation y,
/// with forgetting; T = N(N+1)/2 (the packed ZᵀZ and XᵀX).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Moments<const N: usize, const T: usize> {
    /// ZᵀX (not symmetric), ZᵀZ, XᵀX.
    zx: [[f64; N]; N],
    zz: Symmetric<N, T>,
    xx: Symmetric<N, T>,
    /// Zᵀy, Xᵀy, yᵀy.
    zy: [f64; N],
    xy: [f64; N],
    yy: f64,
    /// Observations (discounted).
    pub n: f64,
}

impl<const N: usize, const T: usize> Default for Moments<N, T> {
    fn default() -> Self {
        const { assert!(T == N * (N + 1) / 2, "T is N(N+1)/2") };
        Self {
            zx: [[0.0; N]; N],
            zz: Symmetric([0.0; T]),
            xx: Symmetric([0.0; T]),
            zy: [0.0; N],
            xy: [0.0; N],
            yy: 0.0,
            n: 0.0,
        }
    }
}

impl<const N: usize, const T: usize> Moments<N, T> {
    /// Adds one observation y of regressors x with instruments z, the sums
    /// so far weighted by `keep`.
    pub fn add(&mut self, z: [f64; N], x: [f64; N], y: f64, keep: f64) {
        for i in 0..N {
            for (sum, &xj) in self.zx[i].iter_mut().zip(&x) {
                *sum = keep * *sum + z[i] * xj;
            }
            for j in i..N {
                let k = Symmetric::<N, T>::index(i, j);
                self.zz.0[k] = keep * self.zz.0[k] + z[i] * z[j];
                self.xx.0[k] = keep * self.xx.0[k] + x[i] * x[j];
            }
            self.zy[i] = keep * self.zy[i] + z[i] * y;
            self.xy[i] = keep * self.xy[i] + x[i] * y;
        }
        self.yy = keep * self.yy + y * y;
        self.n = keep * self.n + 1.0;
    }
}

/// A fit: coefficients and standard errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Fit<const P: usize> {
    pub theta: [f64; P],
    pub se: [f64; P],
    /// Cov θ / σ² of the fitted regressors, and the residual variance σ².
    scaled_cov: [[f64; P]; P],
    sigma2: f64,
}

impl<const P: usize> Fit<P> {
    /// The prediction of a new observation with regressors `x` (the fitted
    /// ones) and its variance σ²(1 + xᵀ(Cov θ/σ²)x).
    pub fn predict(&self, x: [f64; P]) -> (f64, f64) {
        let mut quadratic = 0.0;
        for p in 0..P {
            for q in 0..P {
                quadratic += x[p] * self.scaled_cov[p][q] * x[q];
            }
        }
        let value = (0..P).map(|p| self.theta[p] * x[p]).sum();
        (value, self.sigma2 * (1.0 + quadratic))
    }
}

impl Fit<2> {
    /// As a fit of three regressors whose third is held at 0 (exactly
    /// known, so with no error of its own).
    pub fn with_third_held(&self) -> Fit<3> {
        let mut scaled_cov = [[0.0; 3]; 3];
        for (row, from) in scaled_cov.iter_mut().zip(&self.scaled_cov) {
            row[..2].copy_from_slice(from);
        }
        Fit {
            theta: [self.theta[0], self.theta[1], 0.0],
            se: [self.se[0], self.se[1], 0.0],
            scaled_cov,
            sigma2: self.sigma2,
        }
    }
}

/// The inverse of a 1×1, 2×2 or 3×3 block (None: singular). `scale`
/// bounds the determinant's size (|ZᵀX|ᵢⱼ ≤ √(ZᵀZᵢᵢ XᵀXⱼⱼ)).
fn invert<const P: usize>(a: &[[f64; P]; P], scale: f64) -> Option<[[f64; P]; P]> {
    let mut m = [[0.0; P]; P];
    match P {
        1 => {
            // An instrument that moves against its regressor is no instrument.
            if a[0][0].is_nan() || a[0][0] <= 0.0 {
                return None;
            }
            m[0][0] = 1.0 / a[0][0];
        }
        2 => {
            let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
            // Relative to its bound below 10⁻⁹: the two regressors are one.
            if det.is_nan() || det.abs() <= 1e-9 * scale {
                return None;
            }
            m[0][0] = a[1][1] / det;
            m[1][1] = a[0][0] / det;
            m[0][1] = -a[0][1] / det;
            m[1][0] = -a[1][0] / det;
        }
        3 => {
            // The adjugate: m = cof(a)ᵀ / det.
            let cof = |i: usize, j: usize| {
                let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
                let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
                a[r0][c0] * a[r1][c1] - a[r0][c1] * a[r1][c0]
            };
            let det: f64 = (0..3).map(|j| a[0][j] * cof(0, j)).sum();
            if det.is_nan() || det.abs() <= 1e-9 * scale {
                return None;
            }
            for (j, row) in m.iter_mut().enumerate() {
                for (i, v) in row.iter_mut().enumerate() {
                    *v = cof(i, j) / det;
                }
            }
        }
        _ => return None,
    }
    Some(m)
}

/// Solves the 1- or 2-parameter problem on regressors `idx` of `sums`,
/// the others' coefficients held at `held` (0 unless given).
pub(super) fn solve<const N: usize, const T: usize, const P: usize>(
    sums: &Moments<N, T>,
    idx: [usize; P],
    held: &[(usize, f64)],
) -> Option<Fit<P>> {
    // y' = y − Σ c x_h: Zᵀy' = Zᵀy − Σ c ZᵀX[., h], likewise Xᵀy', and
    // y'ᵀy' = yᵀy − 2Σ c Xᵀy_h + Σ c c' XᵀX_hh'.
    let minus_held = |row: &[f64; N], i: usize, m: &dyn Fn(usize, usize) -> f64| {
        row[i] - held.iter().map(|&(h, c)| c * m(i, h)).sum::<f64>()
    };
    let mut zy = [0.0; P];
    let mut xy = [0.0; P];
    let (mut zx, mut zz, mut xx) = ([[0.0; P]; P], [[0.0; P]; P], [[0.0; P]; P]);
    for (p, &i) in idx.iter().enumerate() {
        zy[p] = minus_held(&sums.zy, i, &|i, h| sums.zx[i][h]);
        xy[p] = minus_held(&sums.xy, i, &|i, h| sums.xx.get(i, h));
        for (q, &j) in idx.iter().enumerate() {
            zx[p][q] = sums.zx[i][j];
            zz[p][q] = sums.zz.get(i, j);
            xx[p][q] = sums.xx.get(i, j);
        }
    }
    let mut yy = sums.yy;
    for &(h, c) in held {
        yy -= 2.0 * c * sums.xy[h];
        for &(h2, c2) in held {
            yy += c * c2 * sums.xx.get(h, h2);
        }
    }
    let scale = (0..P).map(|p| zz[p][p] * xx[p][p]).product::<f64>().sqrt();
    let inv = invert(&zx, scale)?;
    let mut theta = [0.0; P];
    for p in 0..P {
        theta[p] = (0..P).map(|q| inv[p][q] * zy[q]).sum();
    }
    let dof = sums.n - P as f64;
    if dof < 1.0 {
        return None;
    }
    // |y − Xθ|² = yᵀy − 2θᵀXᵀy + θᵀXᵀXθ.
    let mut residual = yy;
    for p in 0..P {
        residual -= 2.0 * theta[p] * xy[p];
        for q in 0..P {
            residual += theta[p] * xx[p][q] * theta[q];
        }
    }
    // A negative sum beyond rounding is an ill-conditioned solve.
    if residual.is_nan() || residual < -1e-9 * yy {
        return None;
    }
    let sigma2 = residual.max(0.0) / dof;
    // (ZᵀX)⁻¹ ZᵀZ (ZᵀX)⁻ᵀ.
    let mut scaled_cov = [[0.0; P]; P];
    for p in 0..P {
        for q in 0..P {
            let mut s = 0.0;
            for r in 0..P {
                for t in 0..P {
                    s += inv[p][r] * zz[r][t] * inv[q][t];
                }
            }
            scaled_cov[p][q] = s;
        }
    }
    let mut se = [0.0; P];
    for p in 0..P {
        se[p] = (sigma2 * scaled_cov[p][p]).max(0.0).sqrt();
    }
    Some(Fit {
        theta,
        se,
        scaled_cov,
        sigma2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A steady operating point measured with noise: two nearly collinear
    /// regressors whose only independent movement is the noise that is also
    /// in y, as in q₁₇ (y = Rm·noise + a level the parameters explain, x = −I).
    fn steady(instrumented: bool) -> Option<Fit<2>> {
        let mut sums = Moments::<2, 3>::default();
        let mut rng = 0x2545_f491_4f6c_dd1d_u64;
        let mut noise = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let (rm, current, speed) = (1.1, 2.0, 100.0);
        let (d_rm, d_kw) = (0.05, 0.0);
        for _ in 0..5000 {
            let own = current + 0.01 * noise();
            // The neighbours' mean: the same current, its own noise.
            let instrument = current + 0.007 * noise();
            let x = [-own, -speed];
            let y = -(d_rm * current + d_kw * speed) + rm * (own - current);
            let z = if instrumented {
                [-instrument, -speed]
            } else {
                x
            };
            sums.add(z, x, y, 1.0);
        }
        solve(&sums, [0, 1], &[])
    }

    #[test]
    fn ordinary_least_squares_fits_the_shared_noise_and_instruments_do_not() {
        let ols = steady(false).expect("ols");
        assert!((ols.theta[0] + 1.1).abs() < 0.05, "{ols:?}");
        assert!(ols.se[0] < 0.05, "{ols:?}");
        // The instrument's movement is independent of y's: δRm is not
        // determined on a steady point, and it says so.
        let iv = steady(true);
        assert!(iv.is_none_or(|f| f.se[0] > 1.0), "{iv:?}");
    }

    #[test]
    fn the_packed_triangle_holds_every_entry_once() {
        let mut seen = [0; 10];
        for i in 0..4 {
            for j in 0..4 {
                let k = Symmetric::<4, 10>::index(i, j);
                assert_eq!(k, Symmetric::<4, 10>::index(j, i));
                if i <= j {
                    seen[k] += 1;
                }
            }
        }
        assert_eq!(seen, [1; 10]);
        assert_eq!(Symmetric::<3, 6>::index(2, 2), 5);
        // ZᵀX in full, the two triangles, Zᵀy, Xᵀy, yᵀy and n.
        let words = 16 + 10 + 10 + 4 + 4 + 1 + 1;
        assert_eq!(std::mem::size_of::<Moments<4, 10>>(), 8 * words);
    }

    #[test]
    fn three_regressors_recover_their_coefficients() {
        let mut sums = Moments::<3, 6>::default();
        let theta = [0.3, -1.2, 2.5];
        for k in 0..50 {
            let t = k as f64;
            let x = [1.0 + 0.1 * t, (0.3 * t).sin(), (0.7 * t).cos() * 0.5];
            let y: f64 = x.iter().zip(theta).map(|(x, c)| x * c).sum();
            sums.add(x, x, y, 1.0);
        }
        let fit = solve(&sums, [0, 1, 2], &[]).expect("fit");
        for (got, want) in fit.theta.iter().zip(theta) {
            assert!((got - want).abs() < 1e-9, "{fit:?}");
        }
        let two = solve(&sums, [0, 2], &[(1, theta[1])]).expect("held");
        assert!((two.theta[0] - theta[0]).abs() < 1e-9, "{two:?}");
        assert!((two.theta[1] - theta[2]).abs() < 1e-9, "{two:?}");
    }

    #[test]
    fn with_the_regressors_as_instruments_it_is_ordinary_least_squares() {
        let mut sums = Moments::<2, 3>::default();
        let data = [
            (1.0, 2.0, 3.1),
            (2.0, 1.0, 3.9),
            (3.0, 5.0, 8.2),
            (4.0, 3.0, 7.1),
        ];
        for (a, b, y) in data {
            sums.add([a, b], [a, b], y, 1.0);
        }
        let fit = solve(&sums, [0, 1], &[]).expect("fit");
        // The normal equations XᵀX θ = Xᵀy, solved by Cramer's rule.
        let sum = |f: &dyn Fn(f64, f64, f64) -> f64| {
            data.iter().map(|&(a, b, y)| f(a, b, y)).sum::<f64>()
        };
        let (aa, ab, bb) = (
            sum(&|a, _, _| a * a),
            sum(&|a, b, _| a * b),
            sum(&|_, b, _| b * b),
        );
        let (ay, by) = (sum(&|a, _, y| a * y), sum(&|_, b, y| b * y));
        let det = aa * bb - ab * ab;
        let theta = [(bb * ay - ab * by) / det, (aa * by - ab * ay) / det];
        for (got, want) in fit.theta.iter().zip(theta) {
            assert!((got - want).abs() < 1e-12, "{fit:?}");
        }
        let held = solve(&sums, [0], &[(1, theta[1])]).expect("held");
        assert!((held.theta[0] - theta[0]).abs() < 1e-12, "{held:?}");
    }
}
