//! Constant-velocity Kalman filter on (x, y, vx, vy) with discrete white-noise acceleration
//! and a linear position measurement.

use nalgebra::{
    Matrix2, Matrix3, Matrix3x4, Matrix4, Matrix4x2, Matrix4x3, Vector2, Vector3, Vector4,
};

/// One track's filter.
#[derive(Debug, Clone)]
pub struct Cv {
    x: Vector4<f64>,
    p: Matrix4<f64>,
}

impl Cv {
    /// Start at measurement `z` (covariance `r`) with velocity `v0` of sigma `sv`.
    pub fn new(z: &Vector2<f64>, r: &Matrix2<f64>, v0: [f64; 2], sv: f64) -> Self {
        let mut p = Matrix4::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        p[(2, 2)] = sv * sv;
        p[(3, 3)] = sv * sv;
        Self {
            x: Vector4::new(z.x, z.y, v0[0], v0[1]),
            p,
        }
    }

    pub fn state(&self) -> &Vector4<f64> {
        &self.x
    }

    pub fn covariance(&self) -> &Matrix4<f64> {
        &self.p
    }

    /// Predicted position and its covariance (H x, H P Hᵀ).
    pub fn position(&self) -> (Vector2<f64>, Matrix2<f64>) {
        (
            Vector2::new(self.x[0], self.x[1]),
            self.p.fixed_view::<2, 2>(0, 0).into_owned(),
        )
    }

    /// x ← F x, P ← F P Fᵀ + Q, with Q = σa² G Gᵀ per axis, G = (dt²/2, dt).
    pub fn predict(&mut self, dt: f64, accel_sigma: f64) {
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        self.x = f * self.x;
        let q = accel_sigma * accel_sigma;
        let (a, b, c) = (0.25 * dt.powi(4) * q, 0.5 * dt.powi(3) * q, dt * dt * q);
        let mut qm = Matrix4::zeros();
        qm[(0, 0)] = a;
        qm[(1, 1)] = a;
        qm[(0, 2)] = b;
        qm[(2, 0)] = b;
        qm[(1, 3)] = b;
        qm[(3, 1)] = b;
        qm[(2, 2)] = c;
        qm[(3, 3)] = c;
        self.p = f * self.p * f.transpose() + qm;
    }

    /// Rotate the position (and its covariance) by `angle` about the origin: the frame the
    /// track lives in turned by `-angle`. The velocity is left as it is: for a static point it
    /// is minus the platform's own velocity in `base_link`, which the turn does not change.
    pub fn rotate_position(&mut self, angle: f64) {
        let (s, c) = angle.sin_cos();
        let mut t = Matrix4::identity();
        t[(0, 0)] = c;
        t[(0, 1)] = -s;
        t[(1, 0)] = s;
        t[(1, 1)] = c;
        self.x = t * self.x;
        self.p = t * self.p * t.transpose();
    }

    /// Measurement update with position `z` of covariance `r` (Joseph form, so P stays
    /// symmetric positive). Returns false, leaving the state untouched, if S is singular
    /// or the result is not finite.
    pub fn update(&mut self, z: &Vector2<f64>, r: &Matrix2<f64>) -> bool {
        let (zp, pp) = self.position();
        let s = pp + r;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        // P Hᵀ is the first two columns of P.
        let pht: Matrix4x2<f64> = self.p.fixed_view::<4, 2>(0, 0).into_owned();
        let k = pht * s_inv;
        let x = self.x + k * (z - zp);
        let mut ikh = Matrix4::identity();
        ikh.fixed_view_mut::<4, 2>(0, 0).copy_from(&(-k));
        ikh[(0, 0)] += 1.0;
        ikh[(1, 1)] += 1.0;
        let mut p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        p = 0.5 * (p + p.transpose());
        if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            self.x = x;
            self.p = p;
            true
        } else {
            false
        }
    }
}

/// A radial-velocity (range-rate) measurement of a track: the Doppler of its detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeRate {
    /// Measured range rate seen from `sensor`, m/s (approaching is negative).
    pub value_mps: f64,
    pub variance: f64,
    /// Sensor position in the track's frame (lines of sight start here), m.
    pub sensor: [f64; 2],
    /// Half the Doppler ambiguity interval; the innovation is wrapped into ±this (0: none).
    pub unambiguous_mps: f64,
}

impl Cv {
    /// Extended update with position `z` (covariance `r`) and the range rate
    /// h = (p − s)·v / |p − s| of the same detection. The range rate of a point seen from a
    /// sensor fixed in the frame is the radial part of its velocity in that frame, whatever
    /// the platform does (rotation included), so it pins the radial velocity to the Doppler
    /// precision (mm/s) where positions alone give cm/s. Falls back to [`Cv::update`] when
    /// the line of sight is degenerate.
    pub fn update_with_range_rate(
        &mut self,
        z: &Vector2<f64>,
        r: &Matrix2<f64>,
        rr: &RangeRate,
    ) -> bool {
        let (dx, dy) = (self.x[0] - rr.sensor[0], self.x[1] - rr.sensor[1]);
        let rho = dx.hypot(dy);
        if !(rho > 1e-3 && rr.value_mps.is_finite() && rr.variance.is_finite() && rr.variance > 0.0)
        {
            return self.update(z, r);
        }
        let (vx, vy) = (self.x[2], self.x[3]);
        let h = (dx * vx + dy * vy) / rho;
        let mut hm = Matrix3x4::zeros();
        hm[(0, 0)] = 1.0;
        hm[(1, 1)] = 1.0;
        hm[(2, 0)] = (vx - dx * h / rho) / rho;
        hm[(2, 1)] = (vy - dy * h / rho) / rho;
        hm[(2, 2)] = dx / rho;
        hm[(2, 3)] = dy / rho;
        let mut nu_rr = rr.value_mps - h;
        if rr.unambiguous_mps > 0.0 {
            let v = rr.unambiguous_mps;
            nu_rr = (nu_rr + v).rem_euclid(2.0 * v) - v;
        }
        let nu = Vector3::new(z.x - self.x[0], z.y - self.x[1], nu_rr);
        let mut rm = Matrix3::zeros();
        rm.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        rm[(2, 2)] = rr.variance;
        let pht: Matrix4x3<f64> = self.p * hm.transpose();
        let s = hm * pht + rm;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        let k = pht * s_inv;
        let x = self.x + k * nu;
        let ikh = Matrix4::identity() - k * hm;
        let mut p = ikh * self.p * ikh.transpose() + k * rm * k.transpose();
        p = 0.5 * (p + p.transpose());
        if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            self.x = x;
            self.p = p;
            true
        } else {
            false
        }
    }
}

/// Squared Mahalanobis distance νᵀ S⁻¹ ν, or `None` if S is singular.
pub fn mahalanobis2(nu: &Vector2<f64>, s: &Matrix2<f64>) -> Option<f64> {
    let det = s[(0, 0)] * s[(1, 1)] - s[(0, 1)] * s[(1, 0)];
    if !(det.is_finite() && det > 0.0) {
        return None;
    }
    let d2 = (s[(1, 1)] * nu.x * nu.x - (s[(0, 1)] + s[(1, 0)]) * nu.x * nu.y
        + s[(0, 0)] * nu.y * nu.y)
        / det;
    d2.is_finite().then_some(d2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converges_to_a_constant_velocity_target() {
        let r = Matrix2::identity() * 1e-4;
        let mut kf = Cv::new(&Vector2::new(0.0, 0.0), &r, [0.0, 0.0], 2.0);
        for k in 1..=50 {
            kf.predict(0.1, 0.1);
            let t = k as f64 * 0.1;
            assert!(kf.update(&Vector2::new(1.0 * t, -0.5 * t), &r));
        }
        let x = kf.state();
        assert!(
            (x[2] - 1.0).abs() < 0.02 && (x[3] + 0.5).abs() < 0.02,
            "{x}"
        );
        let p = kf.covariance();
        assert!((p - p.transpose()).norm() < 1e-15);
        assert!(p.symmetric_eigenvalues().iter().all(|&e| e > 0.0));
    }

    #[test]
    fn range_rate_pins_the_radial_velocity() {
        // A static point ahead, the platform moving at 0.28 m/s: positions with 1 cm noise,
        // Doppler with 5 mm/s. The radial (here x) velocity converges far beyond what the
        // positions alone give, whatever the initial guess.
        let r = Matrix2::identity() * 1e-4;
        let v = -0.28;
        let run = |doppler: bool| {
            let mut kf = Cv::new(&Vector2::new(5.0, 0.5), &r, [0.0, 0.0], 0.5);
            let mut rng = 0x2545_f491_4f6c_dd1du64;
            let mut noise = || {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                (rng % 2001) as f64 / 1000.0 - 1.0
            };
            for k in 1..=20 {
                kf.predict(0.1, 0.3);
                let x = 5.0 + v * 0.1 * k as f64;
                let z = Vector2::new(x + 0.017 * noise(), 0.5 + 0.017 * noise());
                let rho = x.hypot(0.5);
                let rr = RangeRate {
                    value_mps: v * x / rho + 0.0087 * noise(),
                    variance: 0.005 * 0.005,
                    sensor: [0.0, 0.0],
                    unambiguous_mps: 2.8,
                };
                assert!(if doppler {
                    kf.update_with_range_rate(&z, &r, &rr)
                } else {
                    kf.update(&z, &r)
                });
            }
            (kf.state()[2] - v).abs()
        };
        let (with, without) = (run(true), run(false));
        assert!(with < 0.01, "{with}");
        assert!(with < 0.5 * without, "{with} vs {without}");
    }

    #[test]
    fn mahalanobis_matches_the_inverse() {
        let s = Matrix2::new(2.0, 0.3, 0.3, 0.5);
        let nu = Vector2::new(0.7, -1.1);
        let direct = (nu.transpose() * s.try_inverse().unwrap() * nu)[0];
        assert!((mahalanobis2(&nu, &s).unwrap() - direct).abs() < 1e-12);
        assert!(mahalanobis2(&nu, &Matrix2::zeros()).is_none());
    }
}
