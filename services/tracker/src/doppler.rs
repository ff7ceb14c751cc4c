//! The sensor's velocity from one frame's Doppler (REVE / Kellner et al. 2013): every static
//! scatterer satisfies v_r = −v·u (u the unit line of sight), so two detections at different
//! azimuths fix v. [`fit_ego_velocity`] is the one estimator the tracker and the matchers
//! share: a deterministic RANSAC over pairs for a start that movers and ghosts cannot pull,
//! then Huber IRLS over every observation, with those beyond the gate left out, and the
//! covariance of the weighted fit. Yaw rate is not observable from one radar's Doppler alone.

use crate::config::TrackerConfig;
use crate::noise::detection_noise;
use crate::tracker::in_field_of_view;
use egoradar_types::msg::Detection;

/// One observation of a static scatterer: the unit line of sight, the radial velocity and
/// its standard deviation, m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadialObservation {
    pub line_of_sight: [f64; 2],
    pub radial_mps: f64,
    pub sigma_mps: f64,
}

/// How [`fit_ego_velocity`] weighs its observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoVelocityFit {
    /// An observation farther than this many (scaled) sigmas from the fit is left out
    /// (`f64::INFINITY`: none is, Huber alone bounds their pull).
    pub gate_sigmas: f64,
    /// Huber threshold, in (scaled) sigmas.
    pub huber_k: f64,
    /// Residuals are wrapped into ± this (the radar's unambiguous speed); 0 does not wrap.
    pub unambiguous_velocity_mps: f64,
    /// Scale the sigmas by the residuals' robust spread (1.4826 · median |r/σ|, at least 1)
    /// when the given sigmas are only a floor; otherwise trust them as they are.
    pub scale_from_residuals: bool,
    /// Reweighted solves after the RANSAC start.
    pub passes: usize,
}

/// A Doppler-only velocity estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DopplerVelocity {
    pub vx_mps: f64,
    pub vy_mps: f64,
    /// Covariance of (vx, vy): s² (Aᵀ W A)⁻¹, W the observations' weights over σ², s the
    /// sigmas' scale. Large across the lines of sight when they span a narrow sector.
    pub covariance: [[f64; 2]; 2],
    /// Observations within the gate, of those given.
    pub inliers: usize,
    pub candidates: usize,
}

/// Hypotheses tried; enough for 50 % outliers with near certainty, bounded for the budget.
const HYPOTHESES: usize = 48;

/// The sensor's velocity in the frame of the lines of sight, or `None` with fewer than 3
/// observations, lines of sight that do not span a sector, or no pair that agrees.
pub fn fit_ego_velocity(
    obs: &[RadialObservation],
    fit: &EgoVelocityFit,
) -> Option<DopplerVelocity> {
    let n = obs.len();
    if n < 3 {
        return None;
    }
    let vmax = fit.unambiguous_velocity_mps;
    let residual = |v: [f64; 2], o: &RadialObservation| {
        let u = o.line_of_sight;
        let mut r = o.radial_mps + u[0] * v[0] + u[1] * v[1];
        if vmax > 0.0 {
            r = (r + vmax).rem_euclid(2.0 * vmax) - vmax;
        }
        r
    };
    let within = |v: [f64; 2], o: &RadialObservation, scale: f64| {
        residual(v, o).abs() <= fit.gate_sigmas * scale * o.sigma_mps
    };

    // RANSAC over pairs; xorshift, so the same observations always give the same answer.
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15 ^ n as u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n as u64) as usize
    };
    let mut best: Option<([f64; 2], usize)> = None;
    for _ in 0..HYPOTHESES.min(n * (n - 1) / 2) {
        let (a, b) = (&obs[next()], &obs[next()]);
        let (ua, ub) = (a.line_of_sight, b.line_of_sight);
        // [ua; ub] v = −[ra; rb]
        let det = ua[0] * ub[1] - ua[1] * ub[0];
        if det.abs() < 0.05 {
            continue; // lines of sight too close in angle
        }
        let v = [
            (-a.radial_mps * ub[1] + b.radial_mps * ua[1]) / det,
            (-b.radial_mps * ua[0] + a.radial_mps * ub[0]) / det,
        ];
        let c = obs.iter().filter(|o| within(v, o, 1.0)).count();
        if best.is_none_or(|(_, bc)| c > bc) {
            best = Some((v, c));
        }
    }
    let (mut v, _) = best?;

    // Huber IRLS from there.
    let mut scale = 1.0;
    let mut z = vec![0.0f64; n];
    let mut normal = [[0.0; 2]; 2];
    for pass in 0..=fit.passes {
        for (zi, o) in z.iter_mut().zip(obs) {
            *zi = (residual(v, o) / o.sigma_mps).abs();
        }
        if fit.scale_from_residuals {
            let mut sorted: Vec<f64> = z.iter().copied().filter(|x| x.is_finite()).collect();
            if sorted.is_empty() {
                return None;
            }
            sorted.sort_by(f64::total_cmp);
            scale = (1.4826 * sorted[sorted.len() / 2]).max(1.0);
        }
        let (mut a, mut b) = ([[0.0; 2]; 2], [0.0; 2]);
        for (o, &zi) in obs.iter().zip(&z) {
            if !within(v, o, scale) {
                continue;
            }
            let t = zi / scale;
            let huber = if t <= fit.huber_k {
                1.0
            } else {
                fit.huber_k / t
            };
            let w = huber / (o.sigma_mps * o.sigma_mps);
            let u = o.line_of_sight;
            // The radial velocity unwrapped to agree with the current estimate.
            let target = -(u[0] * v[0] + u[1] * v[1]) + residual(v, o);
            for i in 0..2 {
                for j in 0..2 {
                    a[i][j] += w * u[i] * u[j];
                }
                b[i] -= w * u[i] * target;
            }
        }
        normal = a;
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        // The last pass only weighs the estimate (its normal matrix is the covariance's).
        if pass == fit.passes || det.is_nan() || det.abs() < 1e-9 {
            break;
        }
        v = [
            (b[0] * a[1][1] - b[1] * a[0][1]) / det,
            (b[1] * a[0][0] - b[0] * a[1][0]) / det,
        ];
    }
    // Geometry: the unweighted normal matrix of the inliers (lines of sight spanning a sector).
    let mut geometry = [[0.0; 2]; 2];
    let mut inliers = 0;
    for o in obs.iter().filter(|o| within(v, o, scale)) {
        inliers += 1;
        let u = o.line_of_sight;
        for i in 0..2 {
            for j in 0..2 {
                geometry[i][j] += u[i] * u[j];
            }
        }
    }
    let det_geometry = geometry[0][0] * geometry[1][1] - geometry[0][1] * geometry[1][0];
    let det = normal[0][0] * normal[1][1] - normal[0][1] * normal[1][0];
    if !(det > 0.0 && det_geometry > 1e-12) {
        return None;
    }
    let s2 = scale * scale;
    let covariance = [
        [s2 * normal[1][1] / det, -s2 * normal[0][1] / det],
        [-s2 * normal[1][0] / det, s2 * normal[0][0] / det],
    ];
    (v.iter()
        .chain(covariance.iter().flatten())
        .all(|x| x.is_finite()))
    .then_some(DopplerVelocity {
        vx_mps: v[0],
        vy_mps: v[1],
        covariance,
        inliers,
        candidates: n,
    })
}

/// The tracker's use of it: the sensor's velocity in `base_link` from the detections in its
/// field of view, each with its sigma from its SNR; `None` unless at least
/// `doppler.min_inlier_fraction` of them agree.
pub fn estimate_sensor_velocity(
    cfg: &TrackerConfig,
    dets: &[Detection],
) -> Option<DopplerVelocity> {
    let obs: Vec<RadialObservation> = dets
        .iter()
        .filter(|d| in_field_of_view(cfg, d))
        .filter_map(|d| {
            let (dx, dy) = (d.x_m as f64 - cfg.sensor_x_m, d.y_m as f64 - cfg.sensor_y_m);
            let rho = dx.hypot(dy);
            let vr = d.radial_velocity_mps as f64;
            (rho.is_finite() && rho > 1e-3 && vr.is_finite()).then(|| RadialObservation {
                line_of_sight: [dx / rho, dy / rho],
                radial_mps: vr,
                sigma_mps: detection_noise(cfg, d).radial_velocity_mps,
            })
        })
        .collect();
    // The detections' sigmas are their own (from SNR): every one within the gate counts in
    // full (a Huber threshold at the gate), as in the tracker's Doppler gating.
    let fit = EgoVelocityFit {
        gate_sigmas: cfg.doppler.gate_sigmas,
        huber_k: cfg.doppler.gate_sigmas,
        unambiguous_velocity_mps: cfg.doppler.unambiguous_velocity_mps,
        scale_from_residuals: false,
        passes: 2,
    };
    let v = fit_ego_velocity(&obs, &fit)?;
    let needed = ((cfg.doppler.min_inlier_fraction * obs.len() as f64).ceil() as usize).max(3);
    (v.inliers >= needed).then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(az: f64, r: f64, vr: f64) -> Detection {
        Detection {
            range_m: r as f32,
            azimuth_rad: az as f32,
            radial_velocity_mps: vr as f32,
            x_m: (r * az.cos()) as f32,
            y_m: (r * az.sin()) as f32,
            ..Default::default()
        }
    }

    #[test]
    fn recovers_the_velocity_despite_movers() {
        let (vx, vy) = (1.6, -0.2);
        let mut dets: Vec<Detection> = (0..20)
            .map(|k| {
                let az = -1.0 + 0.1 * k as f64;
                det(az, 5.0 + k as f64 * 0.3, -(vx * az.cos() + vy * az.sin()))
            })
            .collect();
        // Six movers and ghosts with unrelated Doppler.
        for k in 0..6 {
            dets.push(det(-0.5 + 0.2 * k as f64, 7.0, 0.9 - 0.4 * k as f64));
        }
        let e = estimate_sensor_velocity(&TrackerConfig::default(), &dets).unwrap();
        assert!(
            (e.vx_mps - vx).abs() < 1e-4 && (e.vy_mps - vy).abs() < 1e-4,
            "{e:?}"
        );
        assert_eq!(e.inliers, 20);
    }

    /// Lines of sight from −60° to +60°, each seeing a static world from a radar at `v`.
    fn fan(v: [f64; 2], n: usize, sigma: f64) -> Vec<RadialObservation> {
        (0..n)
            .map(|k| {
                let az = (-60.0 + 120.0 * k as f64 / (n - 1) as f64).to_radians();
                let u = [az.cos(), az.sin()];
                RadialObservation {
                    line_of_sight: u,
                    radial_mps: -(u[0] * v[0] + u[1] * v[1]),
                    sigma_mps: sigma,
                }
            })
            .collect()
    }

    const TRUSTED: EgoVelocityFit = EgoVelocityFit {
        gate_sigmas: 4.0,
        huber_k: 1.5,
        unambiguous_velocity_mps: 0.0,
        scale_from_residuals: false,
        passes: 10,
    };

    #[test]
    fn an_exact_fan_gives_the_velocity_and_the_least_squares_covariance() {
        let obs = fan([1.2, 0.4], 9, 0.05);
        let e = fit_ego_velocity(&obs, &TRUSTED).unwrap();
        assert!(
            (e.vx_mps - 1.2).abs() < 1e-12 && (e.vy_mps - 0.4).abs() < 1e-12,
            "{e:?}"
        );
        assert_eq!((e.inliers, e.candidates), (9, 9));
        // σ² (AᵀA)⁻¹ of the fan, A the lines of sight.
        let (mut a, mut b, mut d) = (0.0, 0.0, 0.0);
        for o in &obs {
            let u = o.line_of_sight;
            a += u[0] * u[0];
            b += u[0] * u[1];
            d += u[1] * u[1];
        }
        let det = a * d - b * b;
        let s2 = 0.05f64.powi(2);
        assert!((e.covariance[0][0] - s2 * d / det).abs() < 1e-15);
        assert!((e.covariance[1][1] - s2 * a / det).abs() < 1e-15);
        assert!((e.covariance[0][1] + s2 * b / det).abs() < 1e-15);
    }

    #[test]
    fn an_aliased_radial_velocity_still_agrees_once_wrapped() {
        let mut obs = fan([2.0, 0.0], 9, 0.05);
        // The radar measures ±2.5 m/s: −2.0 m/s ahead reads as +3.0.
        obs[4].radial_mps += 5.0;
        let fit = EgoVelocityFit {
            unambiguous_velocity_mps: 2.5,
            ..TRUSTED
        };
        let e = fit_ego_velocity(&obs, &fit).unwrap();
        assert_eq!(e.inliers, 9);
        assert!(
            (e.vx_mps - 2.0).abs() < 1e-9 && e.vy_mps.abs() < 1e-9,
            "{e:?}"
        );
        // Without wrapping it is an outlier, left out.
        let e = fit_ego_velocity(&obs, &TRUSTED).unwrap();
        assert_eq!(e.inliers, 8);
    }

    #[test]
    fn a_sector_too_narrow_is_refused() {
        let obs: Vec<RadialObservation> = (0..6)
            .map(|_| RadialObservation {
                line_of_sight: [1.0, 0.0],
                radial_mps: -1.0,
                sigma_mps: 0.05,
            })
            .collect();
        assert!(fit_ego_velocity(&obs, &TRUSTED).is_none());
    }

    proptest::proptest! {
        /// Turning every line of sight by φ turns the velocity by φ (the estimate does not
        /// depend on the frame it is written in), movers included.
        #[test]
        fn the_fit_turns_with_the_lines_of_sight(
            vx in -3.0..3.0f64, vy in -1.0..1.0f64, phi in -3.1..3.1f64, mover in -2.0..2.0f64
        ) {
            let mut obs = fan([vx, vy], 15, 0.05);
            obs[3].radial_mps += 0.5 + mover.abs();
            let a = fit_ego_velocity(&obs, &TRUSTED).unwrap();
            let (s, c) = phi.sin_cos();
            let turned: Vec<RadialObservation> = obs
                .iter()
                .map(|o| {
                    let u = o.line_of_sight;
                    RadialObservation { line_of_sight: [c * u[0] - s * u[1], s * u[0] + c * u[1]], ..*o }
                })
                .collect();
            let b = fit_ego_velocity(&turned, &TRUSTED).unwrap();
            let (ex, ey) = (c * a.vx_mps - s * a.vy_mps, s * a.vx_mps + c * a.vy_mps);
            proptest::prop_assert!((b.vx_mps - ex).abs() < 1e-6 && (b.vy_mps - ey).abs() < 1e-6);
            proptest::prop_assert!((a.vx_mps - vx).abs() < 1e-6 && (a.vy_mps - vy).abs() < 1e-6);
        }
    }

    #[test]
    fn refuses_when_nothing_agrees_or_too_little_input() {
        let cfg = TrackerConfig::default();
        assert!(estimate_sensor_velocity(&cfg, &[det(0.0, 3.0, 0.0)]).is_none());
        let chaos: Vec<Detection> = (0..10)
            .map(|k| {
                det(
                    -0.9 + 0.2 * k as f64,
                    5.0,
                    if k % 2 == 0 { 3.0 } else { -2.0 } * k as f64,
                )
            })
            .collect();
        assert!(estimate_sensor_velocity(&cfg, &chaos).is_none());
    }
}
