//! Ego-velocity from the Doppler of static scatterers (REVE / Kellner et al. 2013): for a
//! static scatterer at azimuth θ the radar measures ṙ = −(v_x cos θ + v_y sin θ), a linear
//! least-squares problem in the radar's velocity, solved robustly (Huber IRLS) so movers and
//! multipath ghosts do not pull it.
//!
//! Why the matchers use it: registration constrains a lateral shift and a yaw poorly
//! *separately* (turning about the scatterers' centroid a few metres ahead barely changes the
//! picture), so a step's errors in `dy` and `dyaw` are strongly anti-correlated, and along a
//! featureless corridor the step is not constrained at all. Doppler measures the velocity
//! directly and independently of the map: fused into a step (a Kalman update of the 3-vector
//! by the 2-vector translation, through the step covariance's dy–dyaw correlation) it removes
//! most of that coupled error from the yaw too, and with a measured turn it is a whole step
//! by itself when registration has nothing to match.

use egoradar_tracker::doppler::{fit_ego_velocity, EgoVelocityFit, RadialObservation};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::Detection;
use egoradar_types::Se2;
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Rotation2, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DopplerConfig {
    pub enabled: bool,
    /// Fewest points with a finite Doppler for a velocity.
    pub min_keypoints: usize,
    /// Huber threshold, in robust (MAD) sigmas of the Doppler residuals ...
    pub huber_k: f64,
    /// ... and beyond this many a point is left out (a mover, a multipath ghost); none: no
    /// point is, Huber alone bounds their pull.
    pub gate_sigmas: Option<f64>,
    /// Floor on the per-point radial-velocity sigma, m/s (Doppler bin quantisation and
    /// the sub-bin interpolation's bias).
    pub min_radial_sigma_mps: f64,
    /// The Doppler translation must agree with the step's within this many sigmas of their
    /// combined covariance, else it is not fused (a bad Doppler frame must not spoil a step).
    pub max_mahalanobis: f64,
}

impl Default for DopplerConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_keypoints: 8,
            huber_k: 1.5,
            gate_sigmas: None,
            min_radial_sigma_mps: 0.02,
            max_mahalanobis: 5.0,
        }
    }
}

impl DopplerConfig {
    /// The offending field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        for (field, v) in [
            ("doppler.huber_k", self.huber_k),
            ("doppler.min_radial_sigma_mps", self.min_radial_sigma_mps),
            ("doppler.max_mahalanobis", self.max_mahalanobis),
            ("doppler.gate_sigmas", self.gate_sigmas.unwrap_or(1.0)),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err((field, format!("must be positive and finite, got {v}")));
            }
        }
        Ok(())
    }
}

/// The radar's velocity in its own frame (m/s) and its covariance.
pub type RadarVelocity = (Vector2<f64>, Matrix2<f64>);

/// The radar's velocity in its own frame from the points' radial velocities, and its
/// covariance; `None` with too few points or a degenerate azimuth spread. The tracker's
/// estimator ([`fit_ego_velocity`]), with every point's sigma the floor scaled by the
/// residuals' robust spread: keypoints carry no SNR to weigh them by.
pub fn doppler_velocity(points: &[Detection], cfg: &DopplerConfig) -> Option<RadarVelocity> {
    let obs: Vec<RadialObservation> = points
        .iter()
        .filter(|k| k.azimuth_rad.is_finite() && k.radial_velocity_mps.is_finite())
        .map(|k| {
            let th = k.azimuth_rad as f64;
            RadialObservation {
                line_of_sight: [th.cos(), th.sin()],
                radial_mps: k.radial_velocity_mps as f64,
                sigma_mps: cfg.min_radial_sigma_mps,
            }
        })
        .collect();
    if obs.len() < cfg.min_keypoints.max(3) {
        return None;
    }
    let fit = EgoVelocityFit {
        gate_sigmas: cfg.gate_sigmas.unwrap_or(f64::INFINITY),
        huber_k: cfg.huber_k,
        unambiguous_velocity_mps: 0.0,
        scale_from_residuals: true,
        passes: 10,
    };
    let v = fit_ego_velocity(&obs, &fit)?;
    let c = v.covariance;
    Some((
        Vector2::new(v.vx_mps, v.vy_mps),
        Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]),
    ))
}

/// `base_link` velocity of a radar velocity (radar frame) under yaw rate `omega`:
/// v_b = R_m v_r − ω × m.
pub fn base_velocity(mount: &Se2, v: &RadarVelocity, omega: f64) -> RadarVelocity {
    let r = Rotation2::new(mount.yaw).into_inner();
    let vb = r * v.0 - Vector2::new(-omega * mount.y, omega * mount.x);
    (vb, r * v.1 * r.transpose())
}

/// The translation of a step of yaw `yaw` over `dt` seconds from the velocities of its two
/// frames (radar frame, each in its own `base_link`): t = dt/2 (v_prev + R(yaw) v_curr),
/// and its covariance.
pub fn doppler_translation(
    mount: &Se2,
    prev_v: &RadarVelocity,
    curr_v: &RadarVelocity,
    yaw: f64,
    dt: f64,
) -> RadarVelocity {
    let omega = yaw / dt;
    let (vp, cp) = base_velocity(mount, prev_v, omega);
    let (vc, cc) = base_velocity(mount, curr_v, omega);
    let r = Rotation2::new(yaw).into_inner();
    let z = (vp + r * vc) * (0.5 * dt);
    let rz = (cp + r * cc * r.transpose()) * (0.25 * dt * dt);
    (z, rz)
}

/// Fuse the Doppler translation of a step into the step (`step`, covariance `cov`, in the
/// earlier frame's `base_link`): a Kalman update of (dx, dy, dyaw) by the measurement of
/// [`doppler_translation`]. Returns whether it was fused; a translation that disagrees beyond
/// `cfg.max_mahalanobis` leaves the step as it was.
pub fn fuse_doppler(
    step: &mut Se2,
    cov: &mut Matrix3<f64>,
    mount: &Se2,
    prev_v: &RadarVelocity,
    curr_v: &RadarVelocity,
    dt: f64,
    cfg: &DopplerConfig,
) -> bool {
    if dt.is_nan() || dt <= 0.0 {
        return false;
    }
    let (z, rz) = doppler_translation(mount, prev_v, curr_v, step.yaw, dt);
    let h = Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    let p = *cov;
    let s: Matrix2<f64> = h * p * h.transpose() + rz;
    let Some(si) = s.try_inverse() else {
        return false;
    };
    let innov = z - Vector2::new(step.x, step.y);
    let d2 = (innov.transpose() * si * innov)[0];
    if !(d2.is_finite() && d2 <= cfg.max_mahalanobis * cfg.max_mahalanobis) {
        return false;
    }
    let k = p * h.transpose() * si;
    let dxv = k * innov;
    let np = (Matrix3::identity() - k * h) * p;
    let np = (np + np.transpose()) * 0.5;
    if !(dxv.iter().all(|x| x.is_finite()) && np.iter().all(|x| x.is_finite())) {
        return false;
    }
    *step = Se2 {
        x: step.x + dxv[0],
        y: step.y + dxv[1],
        yaw: wrap_angle(step.yaw + dxv[2]),
    };
    *cov = np;
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Static scatterers seen by a radar moving at `v` (radar frame): ṙ = −v·u(θ).
    fn scene(v: [f64; 2]) -> Vec<Detection> {
        (0..15)
            .map(|i| {
                let az = (-60.0 + 8.0 * i as f64).to_radians();
                Detection {
                    range_m: 5.0,
                    azimuth_rad: az as f32,
                    radial_velocity_mps: (-(v[0] * az.cos() + v[1] * az.sin())) as f32,
                    ..Detection::default()
                }
            })
            .collect()
    }

    #[test]
    fn velocity_of_static_scatterers_is_recovered_and_a_mover_is_ignored() {
        let mut pts = scene([1.1, -0.3]);
        pts[7].radial_velocity_mps += 3.0; // a walker
        let (v, cov) = doppler_velocity(&pts, &DopplerConfig::default()).unwrap();
        // Huber keeps a sliver of the walker's pull (least squares would be 0.2 m/s off) ...
        assert!(
            (v[0] - 1.1).abs() < 5e-3 && (v[1] + 0.3).abs() < 5e-3,
            "{v}"
        );
        // ... which a gate removes.
        let gated = DopplerConfig {
            gate_sigmas: Some(5.0),
            ..DopplerConfig::default()
        };
        let (g, _) = doppler_velocity(&pts, &gated).unwrap();
        assert!(
            (g[0] - 1.1).abs() < 1e-6 && (g[1] + 0.3).abs() < 1e-6,
            "{g}"
        );
        assert!(cov[(0, 0)] > 0.0 && cov[(1, 1)] > 0.0);
        assert!(doppler_velocity(&pts[..5], &DopplerConfig::default()).is_none());
    }

    #[test]
    fn translation_of_a_straight_step_is_velocity_times_dt() {
        let v = (Vector2::new(1.0, 0.0), Matrix2::identity() * 1e-4);
        let (t, c) = doppler_translation(&Se2::IDENTITY, &v, &v, 0.0, 0.1);
        assert!((t[0] - 0.1).abs() < 1e-12 && t[1].abs() < 1e-12);
        assert!((c[(0, 0)] - 0.5e-6).abs() < 1e-15);
    }

    #[test]
    fn fusion_pulls_a_poorly_measured_translation_and_refuses_an_outlier() {
        let v = (Vector2::new(1.0, 0.0), Matrix2::identity() * 1e-6);
        let mut step = Se2::new(0.12, 0.01, 0.0);
        let mut cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-4, 1e-4, 1e-6));
        let cfg = DopplerConfig::default();
        assert!(fuse_doppler(
            &mut step,
            &mut cov,
            &Se2::IDENTITY,
            &v,
            &v,
            0.1,
            &cfg
        ));
        assert!(
            (step.x - 0.1).abs() < 1e-3 && step.y.abs() < 1e-3,
            "{step:?}"
        );
        assert!(cov[(0, 0)] < 1e-5);
        let mut far = Se2::new(0.5, 0.0, 0.0);
        let mut cov = Matrix3::identity() * 1e-6;
        assert!(!fuse_doppler(
            &mut far,
            &mut cov,
            &Se2::IDENTITY,
            &v,
            &v,
            0.1,
            &cfg
        ));
        assert_eq!(far, Se2::new(0.5, 0.0, 0.0));
    }
}
