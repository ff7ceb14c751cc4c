//! Odometry integration: turn a matcher's point-set transform into the platform's step,
//! compose steps into the SE(2) trajectory in `odom` with covariance propagation, and stand
//! in for invalid steps with a constant-velocity fallback. Method-agnostic: ICP and the grid
//! search feed the same integrator.

use egoradar_types::msg::{OdometryStep, FLAG_FALLBACK, FLAG_GAP, FLAG_INVALID};
use egoradar_types::Se2;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// The platform's motion in its own `base_link`.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Twist {
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_rps: f64,
}

/// Static points move by the inverse of the platform. If `T` maps frame-k coordinates of
/// static points to frame-(k+1) coordinates (`q = T p`), then `T = X_{k+1}⁻¹ X_k`, so the
/// platform step `X_k⁻¹ X_{k+1}` is `T⁻¹`. The covariance of (x, y, yaw) goes through the
/// Jacobian of the inverse.
pub fn platform_step_from_point_transform(t: &Se2, cov_t: &Matrix3<f64>) -> (Se2, Matrix3<f64>) {
    let step = t.inverse();
    // inverse(t, θ) = (−Rᵀ t, −θ); ∂/∂t = −Rᵀ, ∂/∂θ = −(dRᵀ/dθ) t.
    let (s, c) = t.yaw.sin_cos();
    let j = Matrix3::new(
        -c,
        -s,
        s * t.x - c * t.y,
        s,
        -c,
        c * t.x + s * t.y,
        0.0,
        0.0,
        -1.0,
    );
    (step, j * cov_t * j.transpose())
}

/// One matcher's estimate of the platform step between two frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepEstimate {
    pub from_stamp_ns: u64,
    pub to_stamp_ns: u64,
    /// The platform's motion from `from` to `to`, in `from`'s `base_link`.
    pub step: Se2,
    /// Covariance of (dx, dy, dyaw).
    pub covariance: Matrix3<f64>,
    pub points_used: u32,
    pub residual: f64,
    /// `ODOMETRY_*` method.
    pub method: u32,
    pub valid: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryConfig {
    /// Velocity sigma of a constant-velocity fallback step, m/s (per axis).
    pub fallback_velocity_sigma_mps: f64,
    /// Yaw-rate sigma of a fallback step, rad/s.
    pub fallback_yaw_rate_sigma_rps: f64,
    /// After this many consecutive invalid steps the fallback assumes standstill rather than
    /// extrapolating an old velocity further.
    pub max_fallback_steps: u32,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self {
            fallback_velocity_sigma_mps: 0.5,
            fallback_yaw_rate_sigma_rps: 0.2,
            max_fallback_steps: 10,
        }
    }
}

impl OdometryConfig {
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        positive_finite(
            "fallback_velocity_sigma_mps",
            self.fallback_velocity_sigma_mps,
        )?;
        positive_finite(
            "fallback_yaw_rate_sigma_rps",
            self.fallback_yaw_rate_sigma_rps,
        )
    }
}

/// `v` must be positive and finite; the error names `field` (the matcher's settings checks).
pub(crate) fn positive_finite(field: &'static str, v: f64) -> Result<(), (&'static str, String)> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((field, format!("must be positive and finite, got {v}")))
    }
}

/// What the integrator made of one estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryOutput {
    /// The message to publish (step, its covariance, pose after it, points used, residual).
    pub step: OdometryStep,
    /// Header flags: `FLAG_INVALID | FLAG_FALLBACK` when the step is the fallback.
    pub flags: u32,
    /// Pose after the step in `odom`, and its covariance.
    pub pose: Se2,
    pub pose_covariance: Matrix3<f64>,
}

/// Composes steps into the trajectory.
#[derive(Debug, Clone)]
pub struct Odometry {
    cfg: OdometryConfig,
    pose: Se2,
    pose_cov: Matrix3<f64>,
    last_twist: Option<Twist>,
    fallback_run: u32,
    steps: u64,
    invalid_steps: u64,
}

impl Odometry {
    pub fn new(cfg: OdometryConfig) -> Self {
        Self::with_initial_pose(cfg, Se2::IDENTITY)
    }

    pub fn with_initial_pose(cfg: OdometryConfig, pose: Se2) -> Self {
        Self {
            cfg,
            pose,
            pose_cov: Matrix3::zeros(),
            last_twist: None,
            fallback_run: 0,
            steps: 0,
            invalid_steps: 0,
        }
    }

    pub fn pose(&self) -> Se2 {
        self.pose
    }

    pub fn pose_covariance(&self) -> Matrix3<f64> {
        self.pose_cov
    }

    /// Velocity of the last valid step: what the tracker's Doppler test and the next
    /// constant-velocity prediction use. `None` before the first valid step.
    pub fn twist(&self) -> Option<Twist> {
        self.last_twist
    }

    /// (steps integrated, of which invalid).
    pub fn counts(&self) -> (u64, u64) {
        (self.steps, self.invalid_steps)
    }

    /// The constant-velocity prediction of the platform step over `dt` seconds.
    pub fn predict_step(&self, dt: f64) -> Se2 {
        match self.last_twist {
            Some(tw) if self.fallback_run < self.cfg.max_fallback_steps && dt.is_finite() => {
                Se2::new(tw.vx_mps * dt, tw.vy_mps * dt, tw.yaw_rate_rps * dt)
            }
            _ => Se2::IDENTITY,
        }
    }

    /// Compose one estimate (or, if it is invalid or not finite, the constant-velocity
    /// fallback) into the trajectory.
    pub fn integrate(&mut self, est: &StepEstimate) -> OdometryOutput {
        let dt = est.to_stamp_ns.saturating_sub(est.from_stamp_ns) as f64 * 1e-9;
        let finite = est.step.x.is_finite()
            && est.step.y.is_finite()
            && est.step.yaw.is_finite()
            && est.covariance.iter().all(|c| c.is_finite());
        let valid = est.valid && finite;
        let (step, q, flags) = if valid {
            self.fallback_run = 0;
            if dt > 0.0 {
                self.last_twist = Some(Twist {
                    vx_mps: est.step.x / dt,
                    vy_mps: est.step.y / dt,
                    yaw_rate_rps: est.step.yaw / dt,
                });
            }
            (est.step, est.covariance, 0)
        } else {
            let step = self.predict_step(dt);
            self.fallback_run = self.fallback_run.saturating_add(1);
            self.invalid_steps += 1;
            let sv = self.cfg.fallback_velocity_sigma_mps * dt;
            let sw = self.cfg.fallback_yaw_rate_sigma_rps * dt;
            let q = Matrix3::from_diagonal(&nalgebra::Vector3::new(sv * sv, sv * sv, sw * sw));
            (step, q, FLAG_INVALID | FLAG_FALLBACK)
        };
        self.steps += 1;

        // X' = X ∘ U: P' = Fx P Fxᵀ + Fu Q Fuᵀ.
        (self.pose, self.pose_cov) = compose_with_covariance(self.pose, &self.pose_cov, step, &q);

        let mut cov9 = [0.0; 9];
        for r in 0..3 {
            for k in 0..3 {
                cov9[r * 3 + k] = q[(r, k)];
            }
        }
        OdometryOutput {
            step: OdometryStep {
                from_stamp_ns: est.from_stamp_ns,
                to_stamp_ns: est.to_stamp_ns,
                dx_m: step.x,
                dy_m: step.y,
                dyaw_rad: step.yaw,
                covariance: cov9,
                x_m: self.pose.x,
                y_m: self.pose.y,
                yaw_rad: self.pose.yaw,
                points_used: if valid { est.points_used } else { 0 },
                method: est.method,
                residual: if valid && est.residual.is_finite() {
                    est.residual
                } else {
                    0.0
                },
            },
            flags,
            pose: self.pose,
            pose_covariance: self.pose_cov,
        }
    }
}

/// `a ∘ b` and its covariance to first order, for independent `a` and `b`.
pub fn compose_with_covariance(
    a: Se2,
    cov_a: &Matrix3<f64>,
    b: Se2,
    cov_b: &Matrix3<f64>,
) -> (Se2, Matrix3<f64>) {
    let (s, c) = a.yaw.sin_cos();
    let fa = Matrix3::new(
        1.0,
        0.0,
        -s * b.x - c * b.y,
        0.0,
        1.0,
        c * b.x - s * b.y,
        0.0,
        0.0,
        1.0,
    );
    let fb = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
    (
        a.compose(&b),
        fa * cov_a * fa.transpose() + fb * cov_b * fb.transpose(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use egoradar_types::frames::wrap_angle;
    use egoradar_types::msg::ODOMETRY_ICP;
    use proptest::prelude::*;

    fn close(a: &Se2, b: &Se2, tol: f64) -> bool {
        (a.x - b.x).abs() < tol && (a.y - b.y).abs() < tol && wrap_angle(a.yaw - b.yaw).abs() < tol
    }

    fn est(step: Se2, k: u64, valid: bool) -> StepEstimate {
        StepEstimate {
            from_stamp_ns: k * 100_000_000,
            to_stamp_ns: (k + 1) * 100_000_000,
            step,
            covariance: Matrix3::identity() * 1e-6,
            points_used: 10,
            residual: 0.01,
            method: ODOMETRY_ICP,
            valid,
        }
    }

    #[test]
    fn platform_step_is_the_inverse_of_the_static_point_motion() {
        // Driving 1 m forward: a pillar 5 m ahead appears 4 m ahead.
        let step = Se2::new(1.0, 0.0, 0.0);
        let pillar_odom = [5.0, 0.0];
        let before = Se2::IDENTITY.inverse().transform_point(pillar_odom);
        let after = step.inverse().transform_point(pillar_odom);
        let t = kabsch_like(before, after);
        let (recovered, _) = platform_step_from_point_transform(&t, &Matrix3::zeros());
        assert!(close(&recovered, &step, 1e-12));
        assert!((after[0] - 4.0).abs() < 1e-12);
    }

    fn kabsch_like(before: [f64; 2], after: [f64; 2]) -> Se2 {
        // A pure translation maps `before` to `after`.
        Se2::new(after[0] - before[0], after[1] - before[1], 0.0)
    }

    #[test]
    fn inverse_covariance_matches_finite_differences() {
        let t = Se2::new(0.3, -0.2, 0.4);
        let cov = Matrix3::new(1e-4, 2e-5, 0.0, 2e-5, 2e-4, 1e-5, 0.0, 1e-5, 3e-5);
        let (_, c) = platform_step_from_point_transform(&t, &cov);
        // Numerical Jacobian of the inverse.
        let f = |v: [f64; 3]| {
            let s = Se2 {
                x: v[0],
                y: v[1],
                yaw: v[2],
            }
            .inverse();
            [s.x, s.y, s.yaw]
        };
        let mut j = Matrix3::zeros();
        let h = 1e-7;
        for k in 0..3 {
            let mut a = [t.x, t.y, t.yaw];
            let mut b = a;
            a[k] += h;
            b[k] -= h;
            let (fa, fb) = (f(a), f(b));
            for r in 0..3 {
                j[(r, k)] = (fa[r] - fb[r]) / (2.0 * h);
            }
        }
        let expected = j * cov * j.transpose();
        assert!((c - expected).norm() < 1e-10, "{c} vs {expected}");
    }

    #[test]
    fn invalid_steps_fall_back_to_constant_velocity() {
        let mut odo = Odometry::new(OdometryConfig::default());
        let s = Se2::new(0.05, 0.0, 0.01);
        odo.integrate(&est(s, 0, true));
        let mut bad = est(Se2::new(f64::NAN, 0.0, 0.0), 1, true);
        bad.covariance[(0, 0)] = f64::NAN;
        let out = odo.integrate(&bad);
        assert_eq!(out.flags, FLAG_INVALID | FLAG_FALLBACK);
        assert!((out.step.dx_m - 0.05).abs() < 1e-12 && (out.step.dyaw_rad - 0.01).abs() < 1e-12);
        assert!(out.step.covariance.iter().all(|c| c.is_finite()));
        assert!(close(&out.pose, &s.compose(&s), 1e-12));
        assert_eq!(odo.counts(), (2, 1));
        // With no valid step ever, the fallback is standstill.
        let mut fresh = Odometry::new(OdometryConfig::default());
        let out = fresh.integrate(&est(s, 0, false));
        assert!(close(&out.pose, &Se2::IDENTITY, 1e-15));
        assert!(out.pose_covariance[(0, 0)] > 0.0);
    }

    proptest! {
        #[test]
        fn composed_steps_equal_the_transform_between_end_poses(
            steps in prop::collection::vec(prop::array::uniform3(-1.0..1.0f64), 1..30),
            start in prop::array::uniform3(-10.0..10.0f64),
            i in 0usize..30, j in 0usize..30,
        ) {
            let start = Se2::new(start[0], start[1], start[2]);
            let mut odo = Odometry::with_initial_pose(OdometryConfig::default(), start);
            let steps: Vec<Se2> = steps.iter().map(|s| Se2::new(s[0], s[1], s[2])).collect();
            let mut poses = vec![start];
            for (k, s) in steps.iter().enumerate() {
                poses.push(odo.integrate(&est(*s, k as u64, true)).pose);
            }
            let (i, j) = (i.min(steps.len()), j.min(steps.len()));
            let (i, j) = (i.min(j), i.max(j));
            let composed = steps[i..j].iter().fold(Se2::IDENTITY, |acc, s| acc.compose(s));
            let between = poses[i].between(&poses[j]);
            prop_assert!(close(&composed, &between, 1e-9), "{composed:?} vs {between:?}");
            prop_assert!(odo.pose_covariance().iter().all(|c| c.is_finite()));
        }
    }
}

/// What a matcher needs to continue its trajectory after a restart: the last pose it
/// published, with its covariance and the platform's velocity then.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseCheckpoint {
    pub stamp_ns: u64,
    /// (x, y, yaw) in `odom`.
    pub pose: [f64; 3],
    /// Row-major covariance of the pose.
    pub covariance: [f64; 9],
    /// (vx, vy, yaw rate) in `base_link`, if a valid step had measured it.
    pub twist: Option<[f64; 3]>,
    /// Poses published so far (the next pose's index in the trajectory).
    pub poses: u64,
}

/// Places a (possibly restarted) matcher's poses in one continuous `odom`. A fresh matcher's
/// poses pass through unchanged. A resumed one bridges the frames it missed with a
/// constant-velocity step from the checkpoint (flagged invalid, fallback and gap), and its new
/// odometry, which starts again at the identity, is composed after that bridged pose.
#[derive(Debug, Clone)]
pub struct Continuation {
    origin: Se2,
    origin_cov: Matrix3<f64>,
    /// Until the first frame after a restart: the integrator that bridges the gap.
    bridge: Option<(Odometry, u64)>,
}

impl Continuation {
    pub fn fresh() -> Self {
        Self {
            origin: Se2::IDENTITY,
            origin_cov: Matrix3::zeros(),
            bridge: None,
        }
    }

    pub fn resume(cfg: &OdometryConfig, cp: &PoseCheckpoint) -> Self {
        let [x, y, yaw] = cp.pose;
        let mut odo = Odometry::with_initial_pose(cfg.clone(), Se2::new(x, y, yaw));
        odo.pose_cov = Matrix3::from_row_slice(&cp.covariance);
        odo.last_twist = cp.twist.map(|[vx_mps, vy_mps, yaw_rate_rps]| Twist {
            vx_mps,
            vy_mps,
            yaw_rate_rps,
        });
        Self {
            bridge: Some((odo, cp.stamp_ns)),
            ..Self::fresh()
        }
    }

    /// The pose of a frame the matcher could not match (its first): the origin of `odom` for
    /// a fresh matcher (`None`); for a resumed one, the checkpoint's own frame (taken back from
    /// the history: `None`, nothing new, and the poses go on from it without a gap) or the
    /// bridged step across the gap to a later one.
    pub fn first_frame(&mut self, stamp_ns: u64) -> Option<OdometryOutput> {
        let (mut odo, from_stamp_ns) = self.bridge.take()?;
        if stamp_ns <= from_stamp_ns {
            self.origin = odo.pose();
            self.origin_cov = odo.pose_covariance();
            return None;
        }
        let mut out = odo.integrate(&StepEstimate {
            from_stamp_ns,
            to_stamp_ns: stamp_ns,
            step: Se2::IDENTITY,
            covariance: Matrix3::zeros(),
            points_used: 0,
            residual: 0.0,
            method: 0,
            valid: false,
        });
        out.flags |= FLAG_GAP;
        self.origin = out.pose;
        self.origin_cov = out.pose_covariance;
        Some(out)
    }

    /// A matched step of the current instance, placed after the origin.
    pub fn place(&self, out: &OdometryOutput) -> OdometryOutput {
        let (pose, pose_covariance) = compose_with_covariance(
            self.origin,
            &self.origin_cov,
            out.pose,
            &out.pose_covariance,
        );
        let mut placed = *out;
        placed.pose = pose;
        placed.pose_covariance = pose_covariance;
        placed.step.x_m = pose.x;
        placed.step.y_m = pose.y;
        placed.step.yaw_rad = pose.yaw;
        placed
    }
}

#[cfg(test)]
mod continuation_tests {
    use super::*;

    fn step(from: u64, to: u64, x: f64, yaw: f64) -> StepEstimate {
        StepEstimate {
            from_stamp_ns: from,
            to_stamp_ns: to,
            step: Se2::new(x, 0.0, yaw),
            covariance: Matrix3::from_diagonal_element(1e-6),
            points_used: 10,
            residual: 0.0,
            method: 0,
            valid: true,
        }
    }

    #[test]
    fn a_resumed_matcher_bridges_the_gap_at_constant_velocity_and_continues_from_there() {
        // Before the crash: 0.1 m and 0.01 rad per 100 ms frame, last pose at 1 s.
        let mut before = Odometry::new(OdometryConfig::default());
        let mut last = None;
        for k in 0..10u64 {
            last = Some(before.integrate(&step(k * 100_000_000, (k + 1) * 100_000_000, 0.1, 0.01)));
        }
        let last = last.unwrap();
        let tw = before.twist().unwrap();
        let cov = last.pose_covariance;
        let cp = PoseCheckpoint {
            stamp_ns: 1_000_000_000,
            pose: [last.pose.x, last.pose.y, last.pose.yaw],
            covariance: std::array::from_fn(|i| cov[(i / 3, i % 3)]),
            twist: Some([tw.vx_mps, tw.vy_mps, tw.yaw_rate_rps]),
            poses: 11,
        };
        // Three frames lost: the new instance's first frame is at 1.4 s.
        let mut cont = Continuation::resume(&OdometryConfig::default(), &cp);
        let bridged = cont.first_frame(1_400_000_000).unwrap();
        assert_eq!(bridged.flags, FLAG_INVALID | FLAG_FALLBACK | FLAG_GAP);
        let expected = last.pose.compose(&Se2::new(0.4, 0.0, 0.04));
        assert!((bridged.pose.x - expected.x).abs() < 1e-9);
        assert!((bridged.pose.y - expected.y).abs() < 1e-9);
        assert!((bridged.pose.yaw - expected.yaw).abs() < 1e-9);
        // The gap costs uncertainty.
        assert!(bridged.pose_covariance[(0, 0)] > cov[(0, 0)]);
        // The new odometry starts at the identity; its poses are placed after the bridge.
        let mut after = Odometry::new(OdometryConfig::default());
        let o = cont.place(&after.integrate(&step(1_400_000_000, 1_500_000_000, 0.1, 0.01)));
        let expected = bridged.pose.compose(&Se2::new(0.1, 0.0, 0.01));
        assert!((o.pose.x - expected.x).abs() < 1e-9 && (o.pose.y - expected.y).abs() < 1e-9);
        assert_eq!((o.step.x_m, o.step.y_m), (o.pose.x, o.pose.y));
        assert_eq!(o.step.dx_m, 0.1);
        // Only the first frame is bridged.
        assert!(cont.first_frame(1_600_000_000).is_none());
    }

    #[test]
    fn a_resumed_matcher_that_takes_its_last_frame_back_goes_on_without_a_gap() {
        let cp = PoseCheckpoint {
            stamp_ns: 1_000_000_000,
            pose: [2.0, 1.0, 0.5],
            covariance: [0.0; 9],
            twist: Some([1.0, 0.0, 0.1]),
            poses: 11,
        };
        let mut cont = Continuation::resume(&OdometryConfig::default(), &cp);
        // The checkpoint's frame, from the history: nothing new to publish.
        assert!(cont.first_frame(1_000_000_000).is_none());
        let mut odo = Odometry::new(OdometryConfig::default());
        let o = cont.place(&odo.integrate(&step(1_000_000_000, 1_100_000_000, 0.1, 0.0)));
        let expected = Se2::new(2.0, 1.0, 0.5).compose(&Se2::new(0.1, 0.0, 0.0));
        assert!((o.pose.x - expected.x).abs() < 1e-12 && (o.pose.y - expected.y).abs() < 1e-12);
        assert_eq!(o.flags, 0, "a measured step, not a bridge");
    }

    #[test]
    fn a_fresh_matcher_starts_at_the_origin_and_passes_its_poses_through() {
        let mut cont = Continuation::fresh();
        assert!(cont.first_frame(0).is_none());
        let mut odo = Odometry::new(OdometryConfig::default());
        let out = odo.integrate(&step(0, 100_000_000, 0.1, 0.0));
        assert_eq!(cont.place(&out).pose, out.pose);
    }
}
