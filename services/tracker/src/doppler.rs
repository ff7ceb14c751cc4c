//! The sensor's velocity from one frame's Doppler: every static point satisfies
//! v_r = −v·u (u the unit line of sight), so two detections at different azimuths fix v.
//! A deterministic RANSAC over pairs, then least squares on the inliers, keeps movers and
//! ghosts out. Yaw rate is not observable from one radar's Doppler alone.

use crate::config::TrackerConfig;
use crate::noise::detection_noise;
use crate::tracker::in_field_of_view;
use egoradar_types::msg::Detection;

/// A Doppler-only velocity estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DopplerVelocity {
    pub vx_mps: f64,
    pub vy_mps: f64,
    /// Covariance of (vx, vy): (Aᵀ W A)⁻¹ over the inliers, W = 1/σ_d² per detection. Large across the lines of
    /// sight when they span a narrow sector.
    pub covariance: [[f64; 2]; 2],
    pub inliers: usize,
    pub candidates: usize,
}

/// Hypotheses tried; enough for 50 % outliers with near certainty, bounded for the budget.
const HYPOTHESES: usize = 48;

/// Robust estimate, or `None` if too few detections agree.
pub fn estimate_sensor_velocity(
    cfg: &TrackerConfig,
    dets: &[Detection],
) -> Option<DopplerVelocity> {
    // (line of sight, radial velocity, its sigma from the detection's SNR)
    let rows: Vec<([f64; 2], f64, f64)> = dets
        .iter()
        .filter(|d| in_field_of_view(cfg, d))
        .filter_map(|d| {
            let (dx, dy) = (d.x_m as f64 - cfg.sensor_x_m, d.y_m as f64 - cfg.sensor_y_m);
            let rho = dx.hypot(dy);
            let vr = d.radial_velocity_mps as f64;
            let sv = detection_noise(cfg, d).radial_velocity_mps;
            (rho.is_finite() && rho > 1e-3 && vr.is_finite())
                .then(|| ([dx / rho, dy / rho], vr, sv))
        })
        .collect();
    let n = rows.len();
    if n < 3 {
        return None;
    }
    let gates = cfg.doppler.gate_sigmas;
    let vmax = cfg.doppler.unambiguous_velocity_mps;
    let residual = |v: [f64; 2], (u, vr, _): &([f64; 2], f64, f64)| {
        let mut r = vr + u[0] * v[0] + u[1] * v[1];
        if vmax > 0.0 {
            r = (r + vmax).rem_euclid(2.0 * vmax) - vmax;
        }
        r
    };
    let inlier = |v: [f64; 2], row: &([f64; 2], f64, f64)| residual(v, row).abs() <= gates * row.2;
    let count = |v: [f64; 2]| rows.iter().filter(|row| inlier(v, row)).count();

    // xorshift: the same detections always give the same answer.
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15 ^ n as u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n as u64) as usize
    };
    let mut best: Option<([f64; 2], usize)> = None;
    for _ in 0..HYPOTHESES.min(n * (n - 1) / 2) {
        let (a, b) = (next(), next());
        let ((ua, ra, _), (ub, rb, _)) = (rows[a], rows[b]);
        // [ua; ub] v = −[ra; rb]
        let det = ua[0] * ub[1] - ua[1] * ub[0];
        if det.abs() < 0.05 {
            continue; // lines of sight too close in angle
        }
        let v = [
            (-ra * ub[1] + rb * ua[1]) / det,
            (-rb * ua[0] + ra * ub[0]) / det,
        ];
        let c = count(v);
        if best.is_none_or(|(_, bc)| c > bc) {
            best = Some((v, c));
        }
    }
    let (mut v, _) = best?;
    // Two weighted least-squares refits (w = 1/σ²) on the inliers of the current estimate.
    for _ in 0..2 {
        let (mut a, mut b) = ([[0.0; 2]; 2], [0.0; 2]);
        for row in rows.iter().filter(|row| inlier(v, row)) {
            let (u, _, sv) = row;
            let w = 1.0 / (sv * sv);
            // Unwrapped target consistent with the current estimate.
            let target = -(u[0] * v[0] + u[1] * v[1]) + residual(v, row);
            for i in 0..2 {
                for j in 0..2 {
                    a[i][j] += w * u[i] * u[j];
                }
                b[i] -= w * u[i] * target;
            }
        }
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        if det.abs() < 1e-9 {
            break;
        }
        v = [
            (b[0] * a[1][1] - b[1] * a[0][1]) / det,
            (b[1] * a[0][0] - b[0] * a[1][0]) / det,
        ];
    }
    let inliers = count(v);
    let needed = ((cfg.doppler.min_inlier_fraction * n as f64).ceil() as usize).max(3);
    // Covariance (Aᵀ W A)⁻¹ over the inliers.
    let mut a = [[0.0; 2]; 2];
    let mut unweighted = [[0.0; 2]; 2];
    for (u, _, sv) in rows.iter().filter(|row| inlier(v, row)) {
        let w = 1.0 / (sv * sv);
        for i in 0..2 {
            for j in 0..2 {
                a[i][j] += w * u[i] * u[j];
                unweighted[i][j] += u[i] * u[j];
            }
        }
    }
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    // Geometry check on the unweighted normal matrix (lines of sight spanning a sector).
    let det_geometry = unweighted[0][0] * unweighted[1][1] - unweighted[0][1] * unweighted[1][0];
    if det.is_nan() || det <= 0.0 || det_geometry.is_nan() || det_geometry <= 1e-12 {
        return None;
    }
    let covariance = [
        [a[1][1] / det, -a[0][1] / det],
        [-a[1][0] / det, a[0][0] / det],
    ];
    (inliers >= needed && v[0].is_finite() && v[1].is_finite()).then_some(DopplerVelocity {
        vx_mps: v[0],
        vy_mps: v[1],
        covariance,
        inliers,
        candidates: n,
    })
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
