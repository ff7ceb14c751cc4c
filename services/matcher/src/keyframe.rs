//! Matching against a keyframe: the pose relative to the keyframe as a small Kalman filter,
//! shared by the ICP and the grid-search drivers (predicted with
//! [`crate::odometry::compose_with_covariance`]).
//!
//! Chaining frame-to-frame steps adds each step's error as a random walk over every frame.
//! Measuring each pose against a keyframe accumulates the measurement error only once per
//! keyframe. The relative pose is predicted by the frame-to-frame step (precise from one
//! frame to the next, but a random walk) and updated by the keyframe match (noisier per
//! frame, but it does not accumulate); a keyframe match that disagrees with the prediction
//! beyond a gate is not used and the keyframe is replaced.

use crate::odometry::{compose_with_covariance, positive_finite};
use egoradar_types::Se2;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use egoradar_types::frames::wrap_angle;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyframeConfig {
    pub enabled: bool,
    /// A new keyframe after this many frames at most.
    pub max_frames: u32,
    /// A new keyframe when less than this fraction of the current frame is shared with the
    /// keyframe: for ICP, the current frame's points that are tracks the keyframe also holds;
    /// for the grid search, the keyframe's ROI samples that fall inside the current scan.
    pub min_shared_fraction: f64,
    /// The keyframe match must agree with the prediction within this many sigmas (of their
    /// combined covariance), else the frame-to-frame step is used and the keyframe replaced.
    pub max_disagreement_sigma: f64,
    /// A new keyframe once a match finds the pose turned more than this from it, degrees
    /// (that match is still used, so the last one spans up to this plus one step). The wider
    /// the rotation, the more of the keyframe's overlap lies near the edge of the field of
    /// view, where azimuths are least precise.
    pub max_rotation_deg: f64,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_frames: 100,
            min_shared_fraction: 0.4,
            max_disagreement_sigma: 5.0,
            max_rotation_deg: 180.0,
        }
    }
}

impl KeyframeConfig {
    /// The offending field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.max_frames == 0 {
            return Err(("max_frames", "must be at least 1".into()));
        }
        if !(0.0..=1.0).contains(&self.min_shared_fraction) {
            return Err((
                "min_shared_fraction",
                format!("must be in [0, 1], got {}", self.min_shared_fraction),
            ));
        }
        positive_finite("max_disagreement_sigma", self.max_disagreement_sigma)?;
        positive_finite("max_rotation_deg", self.max_rotation_deg)
    }
}

impl KeyframeConfig {
    /// Whether the keyframe stays after a match that agreed: `rel` is the pose relative to
    /// it, `shared_fraction` how much of the scene the two still share.
    pub fn keeps(&self, rel: &Se2, shared_fraction: f64) -> bool {
        shared_fraction >= self.min_shared_fraction
            && rel.yaw.abs() <= self.max_rotation_deg.to_radians()
    }
}

/// The Kalman update of the relative pose `predicted` (covariance `predicted_cov`) by a
/// direct measurement of it. `None` when the two disagree beyond `max_sigma` (Mahalanobis,
/// combined covariance), the combined covariance is singular, or the result is not finite.
pub fn fuse_measurement(
    predicted: Se2,
    predicted_cov: &Matrix3<f64>,
    measured: Se2,
    measured_cov: &Matrix3<f64>,
    max_sigma: f64,
) -> Option<(Se2, Matrix3<f64>)> {
    let d = Vector3::new(
        measured.x - predicted.x,
        measured.y - predicted.y,
        wrap_angle(measured.yaw - predicted.yaw),
    );
    let si = (predicted_cov + measured_cov).try_inverse()?;
    let m2 = (d.transpose() * si * d)[0];
    // NaN (a degenerate covariance) is a disagreement too.
    if m2.is_nan() || m2 > max_sigma * max_sigma {
        tracing::debug!(
            ?measured,
            ?predicted,
            sigma = m2.sqrt(),
            "keyframe match disagrees with the frame-to-frame steps"
        );
        return None;
    }
    let k = predicted_cov * si;
    let dx = k * d;
    let rel = Se2::new(
        predicted.x + dx[0],
        predicted.y + dx[1],
        wrap_angle(predicted.yaw + dx[2]),
    );
    let p = (Matrix3::identity() - k) * predicted_cov;
    let p = (p + p.transpose()) * 0.5;
    (rel.x.is_finite()
        && rel.y.is_finite()
        && rel.yaw.is_finite()
        && p.iter().all(|v| v.is_finite()))
    .then_some((rel, p))
}

/// A keyframe's match of the current frame: the current pose relative to the keyframe, its
/// covariance, and the fraction of the scene the two still share (see
/// [`KeyframeConfig::min_shared_fraction`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeMeasurement {
    pub rel: Se2,
    pub cov: Matrix3<f64>,
    pub shared_fraction: f64,
}

/// A frame's data `S` (points, a scan) kept for later frames to be matched against, and the
/// current frame's pose relative to it with its covariance.
#[derive(Debug, Clone)]
struct Keyframe<S> {
    data: S,
    rel: Se2,
    rel_cov: Matrix3<f64>,
    /// Frames matched against it so far.
    age: u32,
}

/// The predict → match → fuse → keep-or-replace cycle both odometry drivers run against
/// their keyframe; what a keyframe holds and how it is matched is theirs (`S` and the
/// closures of [`KeyframeChain::step`]).
#[derive(Debug, Clone)]
pub struct KeyframeChain<S> {
    current: Option<Keyframe<S>>,
    taken: u64,
}

impl<S> Default for KeyframeChain<S> {
    fn default() -> Self {
        Self {
            current: None,
            taken: 0,
        }
    }
}

impl<S> KeyframeChain<S> {
    /// Keyframes taken so far.
    pub fn taken(&self) -> u64 {
        self.taken
    }

    /// Drop the keyframe: after a failed frame-to-frame step nothing links it to the next
    /// frame, which becomes the next keyframe.
    pub fn reset(&mut self) {
        self.current = None;
    }

    /// The step to the current frame: the frame-to-frame `step` (covariance `cov`), fused
    /// with `measure(keyframe, predicted)`, the match of the current frame against the
    /// keyframe started from the pose relative to it that the steps predict (`None`: the
    /// match failed). Replaces the keyframe by the current frame (`load` refills the old
    /// one's data in place, or makes it when there is none) when it is too old, too little
    /// is shared, the pose has turned too far from it, or its match failed or disagreed.
    ///
    /// A keyframe one frame old is the previous frame, whose match is the step itself:
    /// it is not matched again, which would count the same measurement twice.
    pub fn step(
        &mut self,
        cfg: &KeyframeConfig,
        step: Se2,
        cov: &Matrix3<f64>,
        measure: impl FnOnce(&S, Se2) -> Option<KeyframeMeasurement>,
        load: impl FnOnce(Option<S>) -> S,
    ) -> Se2 {
        let mut chosen = step;
        let mut keep = false;
        if let Some(kf) = self.current.as_mut().filter(|kf| kf.age < cfg.max_frames) {
            let (predicted, predicted_cov) =
                compose_with_covariance(kf.rel, &kf.rel_cov, step, cov);
            let (mut rel, mut rel_cov) = (predicted, predicted_cov);
            if kf.age == 0 {
                keep = true;
            } else if let Some(m) = measure(&kf.data, predicted) {
                if let Some(fused) = fuse_measurement(
                    predicted,
                    &predicted_cov,
                    m.rel,
                    &m.cov,
                    cfg.max_disagreement_sigma,
                ) {
                    (rel, rel_cov) = fused;
                    keep = cfg.keeps(&rel, m.shared_fraction);
                }
            }
            if rel.x.is_finite() && rel.y.is_finite() && rel.yaw.is_finite() {
                chosen = kf.rel.between(&rel);
            }
            if keep {
                kf.rel = rel;
                kf.rel_cov = rel_cov;
                kf.age += 1;
            }
        }
        if !keep {
            let data = load(self.current.take().map(|kf| kf.data));
            self.current = Some(Keyframe {
                data,
                rel: Se2::IDENTITY,
                rel_cov: Matrix3::zeros(),
                age: 0,
            });
            self.taken += 1;
        }
        chosen
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_keyframe_is_kept_while_enough_is_shared_and_the_turn_from_it_is_small() {
        let cfg = KeyframeConfig {
            min_shared_fraction: 0.5,
            max_rotation_deg: 4.0,
            ..KeyframeConfig::default()
        };
        let turned = |deg: f64| Se2::new(1.0, 0.0, deg.to_radians());
        assert!(cfg.keeps(&turned(3.9), 0.5));
        assert!(cfg.keeps(&turned(-3.9), 0.9));
        assert!(!cfg.keeps(&turned(4.1), 0.9));
        assert!(!cfg.keeps(&turned(-4.1), 0.9));
        assert!(!cfg.keeps(&turned(0.0), 0.49));
        assert!(!cfg.keeps(&turned(f64::NAN), 0.9));
        assert!(KeyframeConfig {
            max_rotation_deg: 0.0,
            ..cfg.clone()
        }
        .validate()
        .is_err());
    }

    /// The chain over a platform driving 0.1 m per frame with a perfect keyframe match:
    /// which frames it measures, keeps and replaces.
    #[test]
    fn the_chain_measures_from_the_second_frame_on_and_replaces_an_old_or_failed_keyframe() {
        let cfg = KeyframeConfig {
            max_frames: 3,
            ..KeyframeConfig::default()
        };
        let step = Se2::new(0.1, 0.0, 0.0);
        let cov = Matrix3::identity() * 1e-4;
        let mut chain = KeyframeChain::<u32>::default();
        let mut measured = Vec::new();
        let mut run = |chain: &mut KeyframeChain<u32>, frame: u32, ok: bool| {
            chain.step(
                &cfg,
                step,
                &cov,
                |&kf, predicted| {
                    measured.push((kf, frame));
                    ok.then_some(KeyframeMeasurement {
                        // The truth: 0.1 m per frame since the keyframe.
                        rel: Se2::new(0.1 * (frame - kf) as f64, 0.0, 0.0),
                        cov: Matrix3::identity() * 1e-6,
                        shared_fraction: 1.0,
                    })
                    .filter(|_| (predicted.x - 0.1 * (frame - kf) as f64).abs() < 1e-9)
                },
                |_| frame,
            )
        };
        // Frame 0 becomes the keyframe; frame 1 is its neighbour and is not measured again.
        for frame in 0..2 {
            assert_eq!(run(&mut chain, frame, true), step);
        }
        assert_eq!(chain.taken(), 1);
        // Frames 2 and 3 are matched to frame 0; at age 3 the keyframe is replaced by frame 4.
        for frame in 2..5 {
            let chosen = run(&mut chain, frame, true);
            assert!((chosen.x - 0.1).abs() < 1e-9 && chosen.y.abs() < 1e-9);
        }
        assert_eq!(chain.taken(), 2);
        // Frame 5 is frame 4's neighbour; frame 6's match fails, so frame 6 is the keyframe.
        run(&mut chain, 5, true);
        assert_eq!(run(&mut chain, 6, false), step);
        assert_eq!(chain.taken(), 3);
        chain.reset();
        run(&mut chain, 7, true);
        assert_eq!(chain.taken(), 4);
        assert_eq!(measured, vec![(0, 2), (0, 3), (4, 6)]);
    }

    #[test]
    fn equal_covariances_meet_halfway_and_halve_the_variance() {
        let cov = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.001));
        let (rel, p) = fuse_measurement(
            Se2::new(1.0, 0.0, 0.0),
            &cov,
            Se2::new(1.1, -0.1, 0.02),
            &cov,
            5.0,
        )
        .unwrap();
        assert!((rel.x - 1.05).abs() < 1e-12 && (rel.y + 0.05).abs() < 1e-12);
        assert!((rel.yaw - 0.01).abs() < 1e-12);
        assert!((p - cov * 0.5).norm() < 1e-12);
    }

    #[test]
    fn a_measurement_beyond_the_gate_is_refused() {
        let cov = Matrix3::identity() * 1e-4;
        // 0.1 m apart with sigma sqrt(2e-4) = 0.014 m: 7 sigma.
        assert!(fuse_measurement(
            Se2::new(0.0, 0.0, 0.0),
            &cov,
            Se2::new(0.1, 0.0, 0.0),
            &cov,
            5.0
        )
        .is_none());
        assert!(fuse_measurement(
            Se2::new(0.0, 0.0, 0.0),
            &cov,
            Se2::new(0.1, 0.0, 0.0),
            &cov,
            8.0
        )
        .is_some());
    }

    #[test]
    fn the_yaw_difference_is_wrapped() {
        let cov = Matrix3::identity() * 1e-2;
        let (rel, _) = fuse_measurement(
            Se2::new(0.0, 0.0, std::f64::consts::PI - 0.01),
            &cov,
            Se2::new(0.0, 0.0, -std::f64::consts::PI + 0.01),
            &cov,
            5.0,
        )
        .unwrap();
        assert!(
            (rel.yaw.abs() - std::f64::consts::PI).abs() < 1e-9,
            "{rel:?}"
        );
    }

    #[test]
    fn a_perfect_measurement_overrides_the_prediction() {
        let (rel, p) = fuse_measurement(
            Se2::new(0.0, 0.0, 0.0),
            &Matrix3::identity(),
            Se2::new(0.2, 0.1, 0.05),
            &Matrix3::zeros(),
            5.0,
        )
        .unwrap();
        assert!((rel.x - 0.2).abs() < 1e-12 && (rel.y - 0.1).abs() < 1e-12);
        assert!(p.norm() < 1e-12);
    }
}
