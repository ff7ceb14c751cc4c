//! Loop-candidate verification: a descriptor match only says two frames look alike; this
//! matches their keypoints (ICP, from the relative pose the estimate gives) and accepts the
//! loop edge only when the match is good, precise and agrees with the estimate.

use egoradar_matcher::icp::{icp, IcpConfig, IcpInput};
use egoradar_matcher::odometry::platform_step_from_point_transform;
use egoradar_types::Se2;
use serde::Deserialize;

/// How a loop candidate is verified.
///
/// A descriptor match only says two frames look alike. In aisles of shelving the views
/// repeat: the same aisle flown the other way, or the neighbouring aisle, look like a revisit
/// and ICP between the two keypoint sets happily reports a small offset for them. What tells
/// them apart is the estimate itself: dead reckoning plus the loops closed so far put the two
/// frames 180° or an aisle pitch apart, far beyond what the odometry can have drifted. So ICP
/// starts from the estimated relative pose, and the match is accepted only when it agrees
/// with the estimate within the drift the odometry can have accumulated.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Verification {
    pub icp: IcpConfig,
    /// Fewest matched keypoints for a loop edge.
    pub min_points: u32,
    /// Largest RMS keypoint distance after matching, m.
    pub max_residual_m: f64,
    /// A revisit is a nearby place: a verified offset larger than this is rejected, m.
    pub max_offset_m: f64,
    /// Start ICP from the two frames' relative pose in the current estimate (odometry and
    /// the loops closed so far) instead of the identity.
    pub initial_from_estimate: bool,
    /// A candidate whose estimated heading change exceeds this is not matched: the radar's
    /// field of view (±60° of useful gain on the IWR1443) cannot overlap much beyond it, deg.
    pub max_estimated_heading_change_deg: f64,
    /// Largest disagreement of the verified pose with the estimated one, in yaw (deg) and in
    /// translation (m): the odometry's drift between the two frames. The default allows ~3σ
    /// of the grid search's yaw random walk over a few hundred frames (0.25°/frame) and a
    /// translation drift below half the pitch at which shelving aisles repeat (3.5 m).
    pub max_yaw_disagreement_deg: f64,
    pub max_translation_disagreement_m: f64,
    /// Loop edge covariance: the ICP covariance times this factor (ICP's covariance assumes
    /// independent, correctly paired points; CFAR keypoints are neither) ...
    pub covariance_scale: f64,
    /// ... floored at these standard deviations, m and deg.
    pub min_sigma_m: f64,
    pub min_sigma_deg: f64,
    /// A match less precise than this (the loop edge's standard deviations, after scaling)
    /// is rejected, m and deg. The neighbouring aisle seen from the same heading pairs a few
    /// keypoints loosely: on warehouse flight 3 (seed 2) such a match, 1.4 m and 9° from the
    /// truth, had σ (0.21 m, 0.48 m, 4.8°), where every true revisit on flight 1 has at most
    /// (0.10 m, 0.18 m, 1.06°).
    pub max_sigma_m: f64,
    pub max_sigma_deg: f64,
}

impl Default for Verification {
    fn default() -> Self {
        Self {
            icp: IcpConfig {
                max_correspondence_distance_m: 0.6,
                ..IcpConfig::default()
            },
            min_points: 12,
            max_residual_m: 0.25,
            max_offset_m: 2.0,
            initial_from_estimate: true,
            max_estimated_heading_change_deg: 60.0,
            max_yaw_disagreement_deg: 15.0,
            max_translation_disagreement_m: 1.5,
            covariance_scale: 10.0,
            min_sigma_m: 0.05,
            min_sigma_deg: 0.5,
            max_sigma_m: 0.3,
            max_sigma_deg: 2.5,
        }
    }
}

impl Verification {
    /// The offending field and why.
    pub fn validate(&self) -> Result<(), String> {
        let checks = [
            (
                "max_sigma_m",
                self.max_sigma_m,
                "min_sigma_m",
                self.min_sigma_m,
            ),
            (
                "max_sigma_deg",
                self.max_sigma_deg,
                "min_sigma_deg",
                self.min_sigma_deg,
            ),
        ];
        for (field, max, min_field, min) in checks {
            if !(max.is_finite() && max > 0.0) {
                return Err(format!(
                    "verification.{field} must be positive and finite, got {max}"
                ));
            }
            if !(min.is_finite() && min >= 0.0 && min <= max) {
                return Err(format!(
                    "verification.{field} ({max}) must be at least its floor {min_field} ({min})"
                ));
            }
        }
        self.icp.validate().map_err(|e| e.to_string())
    }
}

/// A verified loop: the newer frame's pose in the older frame's `base_link`, its covariance,
/// the ICP residual and the points used.
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    pub delta: Se2,
    pub covariance: [f64; 9],
    pub residual_m: f64,
    pub points: u32,
}

/// Match the keypoints of the older frame against the newer one, starting from `estimate`
/// (the newer frame's pose in the older frame's `base_link` as the graph has it now); the
/// verified pose and its covariance, or why not.
pub fn verify(
    older: &[[f64; 2]],
    newer: &[[f64; 2]],
    estimate: Se2,
    v: &Verification,
) -> Result<Verified, String> {
    if estimate.yaw.abs() > v.max_estimated_heading_change_deg.to_radians() {
        return Err(format!(
            "estimated heading change {:.0}°",
            estimate.yaw.to_degrees()
        ));
    }
    let initial = if v.initial_from_estimate {
        // ICP estimates the point transform, the inverse of the platform step.
        estimate.inverse()
    } else {
        Se2::IDENTITY
    };
    let r = icp(&IcpInput::new(older, newer), initial, &v.icp);
    if !r.is_valid() {
        return Err(format!("{:?}", r.status));
    }
    if r.points_used < v.min_points || r.residual_rms_m > v.max_residual_m {
        return Err(format!(
            "{} points, residual {:.3} m",
            r.points_used, r.residual_rms_m
        ));
    }
    let (step, cov) = platform_step_from_point_transform(&r.transform, &r.covariance);
    if step.x.hypot(step.y) > v.max_offset_m {
        return Err(format!("offset {:.2} m", step.x.hypot(step.y)));
    }
    let off = estimate.inverse().compose(&step);
    if off.yaw.abs() > v.max_yaw_disagreement_deg.to_radians()
        || off.x.hypot(off.y) > v.max_translation_disagreement_m
    {
        return Err(format!(
            "disagrees with the estimate by ({:.2} m, {:.1}°)",
            off.x.hypot(off.y),
            off.yaw.to_degrees()
        ));
    }
    let mut c = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            c[3 * i + j] = cov[(i, j)] * v.covariance_scale;
        }
    }
    let floor = [
        v.min_sigma_m.powi(2),
        v.min_sigma_m.powi(2),
        v.min_sigma_deg.to_radians().powi(2),
    ];
    for (i, f) in floor.iter().enumerate() {
        if !(c[4 * i].is_finite() && c[4 * i] >= *f) {
            c[4 * i] = *f;
        }
    }
    if !c.iter().all(|x| x.is_finite()) {
        c = [floor[0], 0.0, 0.0, 0.0, floor[1], 0.0, 0.0, 0.0, floor[2]];
    }
    // The translation's worst direction: the larger eigenvalue of its 2x2 block.
    let (a, b, d) = (c[0], c[1], c[4]);
    let worst_m = (0.5 * (a + d) + (0.25 * (a - d).powi(2) + b * b).sqrt()).sqrt();
    let yaw_deg = c[8].sqrt().to_degrees();
    if worst_m > v.max_sigma_m || yaw_deg > v.max_sigma_deg {
        return Err(format!(
            "imprecise: σ {worst_m:.2} m at worst, {yaw_deg:.2}° (x {:.2} m, y {:.2} m)",
            a.sqrt(),
            d.sqrt()
        ));
    }
    Ok(Verified {
        delta: step,
        covariance: c,
        residual_m: r.residual_rms_m,
        points: r.points_used,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Keypoints of shelving 2–10 m ahead, within ±50°.
    fn shelves(n: usize, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let (r, b) = (rng.gen_range(2.0..10.0), rng.gen_range(-0.9..0.9f64));
                [r * b.cos(), r * b.sin()]
            })
            .collect()
    }

    /// The points `older` sees, as seen from a platform at `delta` in the older frame, with
    /// uniform noise of ±`noise` m on each coordinate.
    fn seen_from(older: &[[f64; 2]], delta: Se2, noise: f64, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let inv = delta.inverse();
        older
            .iter()
            .map(|p| {
                let q = inv.transform_point(*p);
                [
                    q[0] + rng.gen_range(-1.0..=1.0) * noise,
                    q[1] + rng.gen_range(-1.0..=1.0) * noise,
                ]
            })
            .collect()
    }

    #[test]
    fn settings_that_make_no_sense_are_refused() {
        assert!(Verification::default().validate().is_ok());
        for v in [
            Verification {
                max_sigma_m: f64::NAN,
                ..Verification::default()
            },
            Verification {
                max_sigma_deg: 0.0,
                ..Verification::default()
            },
            Verification {
                min_sigma_m: 0.5,
                max_sigma_m: 0.3,
                ..Verification::default()
            },
        ] {
            assert!(v.validate().is_err(), "{v:?}");
        }
    }

    #[test]
    fn a_revisit_is_verified_at_its_true_offset() {
        let older = shelves(40, 1);
        let truth = Se2::new(0.3, -0.2, 2f64.to_radians());
        let newer = seen_from(&older, truth, 0.02, 2);
        // The estimate has drifted by 0.4 m and 3°.
        let estimate = Se2::new(0.6, 0.05, 5f64.to_radians());
        let v = verify(&older, &newer, estimate, &Verification::default()).unwrap();
        assert!(
            (v.delta.x - truth.x).hypot(v.delta.y - truth.y) < 0.03,
            "{:?}",
            v.delta
        );
        assert!(
            (v.delta.yaw - truth.yaw).abs().to_degrees() < 0.3,
            "{:?}",
            v.delta
        );
        assert_eq!(v.points, 40);
    }

    #[test]
    fn the_same_aisle_flown_the_other_way_is_not_matched() {
        let older = shelves(40, 3);
        let newer = seen_from(&older, Se2::new(0.2, 0.0, 0.0), 0.02, 4);
        let estimate = Se2::new(0.2, 0.0, 178f64.to_radians());
        let err = verify(&older, &newer, estimate, &Verification::default()).unwrap_err();
        assert!(err.contains("heading change"), "{err}");
    }

    #[test]
    fn the_neighbouring_aisle_is_rejected_as_disagreeing_with_the_estimate() {
        // Identical shelving one aisle (3.5 m) to the left: the views match at zero offset,
        // but the estimate puts the frames an aisle apart.
        let older = shelves(40, 5);
        let newer = seen_from(&older, Se2::new(0.1, 0.0, 0.0), 0.02, 6);
        let v = Verification {
            initial_from_estimate: false,
            ..Verification::default()
        };
        let estimate = Se2::new(0.1, 3.5, 0.0);
        let err = verify(&older, &newer, estimate, &v).unwrap_err();
        assert!(err.contains("disagrees"), "{err}");
    }

    #[test]
    fn an_imprecise_match_is_rejected() {
        let older = shelves(40, 7);
        let newer = seen_from(&older, Se2::new(0.3, 0.0, 0.0), 0.02, 8);
        let estimate = Se2::new(0.3, 0.0, 0.0);
        let unfloored = Verification {
            min_sigma_m: 0.0,
            min_sigma_deg: 0.0,
            ..Verification::default()
        };
        let v = verify(&older, &newer, estimate, &unfloored).unwrap();
        let sigma = [
            v.covariance[0].sqrt(),
            v.covariance[4].sqrt(),
            v.covariance[8].sqrt(),
        ];
        // The same match, held to a precision finer than it has.
        let strict = Verification {
            max_sigma_m: 0.5 * sigma[0].max(sigma[1]),
            ..unfloored.clone()
        };
        let err = verify(&older, &newer, estimate, &strict).unwrap_err();
        assert!(err.contains("imprecise"), "{err}");
        let strict = Verification {
            max_sigma_deg: 0.5 * sigma[2].to_degrees(),
            ..unfloored.clone()
        };
        let err = verify(&older, &newer, estimate, &strict).unwrap_err();
        assert!(err.contains("imprecise"), "{err}");
        // Few keypoints, loosely paired: 13 points with ±0.25 m of noise.
        let sparse = shelves(13, 9);
        let noisy = seen_from(&sparse, Se2::new(0.3, 0.0, 0.0), 0.25, 10);
        let err = verify(&sparse, &noisy, estimate, &Verification::default()).unwrap_err();
        assert!(
            err.contains("imprecise") || err.contains("residual"),
            "{err}"
        );
    }
}
