//! One axis of a polynomial Kalman filter: the state is a value and its first `N − 1` time
//! derivatives (value, rate: constant velocity; value, rate, acceleration: constant
//! acceleration), the highest derivative driven by white noise held over each step (Bar-Shalom,
//! Li & Kirubarajan 2001, §6.3: the discrete white noise acceleration model and its
//! constant-acceleration counterpart), and the value measured directly. The object motion
//! filters run one per axis: with a diagonal measurement noise and the same model on every axis,
//! that is exactly the joint filter, whose covariance stays block-diagonal.

use nalgebra::{SMatrix, SVector};

/// The state of one axis and its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanAxis<const N: usize> {
    pub x: SVector<f64, N>,
    pub p: SMatrix<f64, N, N>,
}

impl<const N: usize> KalmanAxis<N> {
    /// The value measured as `z` with variance `r`, the derivatives zero with variances
    /// `derivative_var[k − 1]` for derivative `k` (the first `N − 1` used), all uncorrelated.
    pub fn start(z: f64, r: f64, derivative_var: &[f64]) -> Self {
        let mut x = SVector::zeros();
        x[0] = z;
        let mut p = SMatrix::zeros();
        p[(0, 0)] = r;
        for (k, var) in (1..N).zip(derivative_var) {
            p[(k, k)] = *var;
        }
        Self { x, p }
    }

    /// Predicted over `dt_s`: `x ← F x`, `P ← F P Fᵀ + σ² g gᵀ`, with `F` the Taylor
    /// transition (`F_ij = dtʲ⁻ⁱ/(j − i)!`) and `g_i = dtᴺ⁻ⁱ/(N − i)!` the effect of the top
    /// derivative's noise (standard deviation `sigma`) held over the step.
    pub fn predicted(&self, dt_s: f64, sigma: f64) -> Self {
        self.propagated(&transition::<N>(dt_s), dt_s, sigma)
    }

    /// Predicted by the transition `f` over `dt_s`, with the noise of [`Self::predicted`].
    pub fn propagated(&self, f: &SMatrix<f64, N, N>, dt_s: f64, sigma: f64) -> Self {
        let g = noise_gain::<N>(dt_s);
        Self {
            x: f * self.x,
            p: f * self.p * f.transpose() + g * g.transpose() * (sigma * sigma),
        }
    }

    /// The innovation of a measurement `z` with variance `r`, and its variance.
    pub fn innovation(&self, z: f64, r: f64) -> (f64, f64) {
        (z - self.x[0], self.p[(0, 0)] + r)
    }

    /// Corrected by the innovation `nu` of variance `s` (from [`Self::innovation`], the
    /// measurement's variance `r`); Joseph form, which stays symmetric positive definite in
    /// floating point.
    pub fn corrected(&self, nu: f64, s: f64, r: f64) -> Self {
        let k: SVector<f64, N> = self.p.column(0) / s;
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[0] = 1.0;
        let i_kh = SMatrix::<f64, N, N>::identity() - k * h;
        Self {
            x: self.x + k * nu,
            p: i_kh * self.p * i_kh.transpose() + k * k.transpose() * r,
        }
    }

    /// The value moved to `z` with variance `r`, uncorrelated with the derivatives, which are
    /// kept (a re-detected object: where it is now is known, how it moves is not changed).
    pub fn reset_value(&self, z: f64, r: f64) -> Self {
        let mut next = *self;
        next.x[0] = z;
        for i in 0..N {
            next.p[(0, i)] = 0.0;
            next.p[(i, 0)] = 0.0;
        }
        next.p[(0, 0)] = r;
        next
    }

    /// Derivative `k` (0: the value) extrapolated `dt_s` ahead by the Taylor series of the state.
    pub fn derivative_at(&self, k: usize, dt_s: f64) -> f64 {
        (k..N)
            .map(|j| self.x[j] * dt_s.powi((j - k) as i32) / factorial(j - k))
            .sum()
    }
}

fn factorial(n: usize) -> f64 {
    (1..=n).map(|k| k as f64).product()
}

/// `F_ij = dtʲ⁻ⁱ/(j − i)!` for `j ≥ i`, else 0.
fn transition<const N: usize>(dt_s: f64) -> SMatrix<f64, N, N> {
    SMatrix::from_fn(|i, j| {
        if j >= i {
            dt_s.powi((j - i) as i32) / factorial(j - i)
        } else {
            0.0
        }
    })
}

/// `g_i = dtᴺ⁻ⁱ/(N − i)!`.
fn noise_gain<const N: usize>(dt_s: f64) -> SVector<f64, N> {
    SVector::from_fn(|i, _| dt_s.powi((N - i) as i32) / factorial(N - i))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Matrix3};

    /// The constant-velocity model's matrices are the textbook ones: `F = [[1, dt], [0, 1]]`,
    /// `Q = σ² [[dt⁴/4, dt³/2], [dt³/2, dt²]]`; the constant-acceleration one's `F` adds
    /// `dt²/2` and its `Q` is `σ² g gᵀ` with `g = (dt³/6, dt²/2, dt)`.
    #[test]
    fn the_models_matrices_are_the_textbook_ones() {
        let dt = 0.1;
        let cv = KalmanAxis::<2> {
            x: SVector::zeros(),
            p: SMatrix::zeros(),
        }
        .predicted(dt, 2.0);
        let q = Matrix2::new(
            dt.powi(4) / 4.0,
            dt.powi(3) / 2.0,
            dt.powi(3) / 2.0,
            dt * dt,
        ) * 4.0;
        assert!((cv.p - q).norm() < 1e-15);
        assert_eq!(
            transition::<3>(dt),
            Matrix3::new(1.0, dt, dt * dt / 2.0, 0.0, 1.0, dt, 0.0, 0.0, 1.0)
        );
        let g = noise_gain::<3>(dt);
        assert!((g - nalgebra::Vector3::new(dt.powi(3) / 6.0, dt * dt / 2.0, dt)).norm() < 1e-18);
    }

    /// A scalar measurement update against the textbook gain `K = P Hᵀ / S`, `P⁺ = (I − K H) P`
    /// (equal to the Joseph form for the optimal gain).
    #[test]
    fn the_update_is_the_kalman_update() {
        let a = KalmanAxis::<3> {
            x: nalgebra::Vector3::new(1.0, 0.5, -0.2),
            p: Matrix3::new(0.04, 0.01, 0.002, 0.01, 0.09, 0.01, 0.002, 0.01, 0.25),
        };
        let (nu, s) = a.innovation(1.1, 0.01);
        assert!((nu - 0.1).abs() < 1e-15 && (s - 0.05).abs() < 1e-15);
        let b = a.corrected(nu, s, 0.01);
        let k = a.p.column(0) / s;
        let x = a.x + k * nu;
        let p = a.p - k * a.p.row(0);
        assert!((b.x - x).norm() < 1e-15);
        assert!((b.p - p).norm() < 1e-14, "{} vs {}", b.p, p);
        assert!((b.derivative_at(1, 2.0) - (b.x[1] + 2.0 * b.x[2])).abs() < 1e-15);
    }
}
