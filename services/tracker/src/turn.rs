//! The platform's turn from one frame to the next, estimated by the tracker itself when it is
//! given no ego-motion (the tracker runs before the matcher, so in a pipeline it never is).
//!
//! Turning by φ about `base_link`'s origin moves every static point by −φ on a circle about
//! that origin: its distance from the origin stays, only its bearing changes. So each pair of
//! a predicted track and a detection at (nearly) the same distance votes for the bearing
//! change between them, and the static world's many tracks agree on one value while wrong
//! pairings spread out. The vote is a kernel density over the bearing change, each track
//! counted once (its best detection) so that one track among many detections cannot outvote
//! the rest; the peak is refined as the mean of the votes near it.
//!
//! The translation part of the motion is what the tracks' constant-velocity prediction
//! already carries (a static point's velocity state is minus the platform's velocity), so the
//! predicted positions differ from the detections by the turn and noise.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::config::{positive_finite, TrackerConfigError};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TurnSearchConfig {
    /// Estimate the turn when no ego-motion is given (needs `ego_rotation`).
    pub enabled: bool,
    /// Largest yaw rate searched, degrees per second. A powered wheelchair turns on the spot at
    /// up to about 120 °/s; a turn beyond the search is found short at its edge, and the tracks
    /// and every step built on them with it (a 85 °/s loop searched to 60 °/s: ATE_yaw 12.3°,
    /// to 120 °/s: 0.75°).
    pub max_yaw_rate_dps: f64,
    /// Largest turn searched between two frames, degrees, whatever the rate: a wider search
    /// finds more false peaks where few tracks vote (the IWR1443 at 5 Hz searched ±24° lost a
    /// sparse S-curve that ±12° tracks).
    pub max_turn_per_frame_deg: f64,
    /// A track and a detection pair up only when their distances from `base_link`'s origin
    /// differ by less than this (a turn keeps them equal; noise and the prediction's error
    /// do not), m.
    pub range_tolerance_m: f64,
    /// Half-width of one pair's vote: about a detection's azimuth noise, degrees.
    pub vote_width_deg: f64,
    /// Tracks and detections nearer the origin than this do not vote (their bearing is too
    /// noisy), m.
    pub min_range_m: f64,
    /// At least this many tracks must support the peak, else no turn is estimated.
    pub min_tracks: u32,
}

impl Default for TurnSearchConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_yaw_rate_dps: 120.0,
            max_turn_per_frame_deg: 13.0,
            range_tolerance_m: 0.25,
            vote_width_deg: 1.0,
            min_range_m: 0.5,
            min_tracks: 3,
        }
    }
}

impl TurnSearchConfig {
    pub fn validate(&self) -> Result<(), TrackerConfigError> {
        let positive = positive_finite;
        positive("turn_search.max_yaw_rate_dps", self.max_yaw_rate_dps)?;
        positive(
            "turn_search.max_turn_per_frame_deg",
            self.max_turn_per_frame_deg,
        )?;
        positive("turn_search.range_tolerance_m", self.range_tolerance_m)?;
        positive("turn_search.vote_width_deg", self.vote_width_deg)?;
        // The scan steps a quarter of the width over the searched turn.
        if self.vote_width_deg < 0.01 {
            return Err(TrackerConfigError {
                field: "turn_search.vote_width_deg",
                reason: format!("must be at least 0.01°, got {}", self.vote_width_deg),
            });
        }
        if !(self.min_range_m.is_finite() && self.min_range_m >= 0.0) {
            return Err(TrackerConfigError {
                field: "turn_search.min_range_m",
                reason: format!("must be finite and not negative, got {}", self.min_range_m),
            });
        }
        if self.min_tracks == 0 {
            return Err(TrackerConfigError {
                field: "turn_search.min_tracks",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Buffers reused from frame to frame.
#[derive(Debug, Default, Clone)]
pub struct TurnScratch {
    /// (track, bearing change) of every candidate pair, grouped by track.
    votes: Vec<(u32, f64)>,
    /// Each track's range of `votes`.
    groups: Vec<(usize, usize)>,
}

/// The estimated turn of the static world: the rotation φ (rad, counter-clockwise, at most
/// `max_turn_rad` either way) that carries the `predicted` track positions onto the
/// `detections` about the origin, and how many tracks support it. `None` when fewer than
/// `min_tracks` do. The platform turned by −φ.
pub fn estimate_turn(
    cfg: &TurnSearchConfig,
    predicted: &[Vector2<f64>],
    detections: &[Vector2<f64>],
    max_turn_rad: f64,
    scratch: &mut TurnScratch,
) -> Option<(f64, u32)> {
    if !(max_turn_rad.is_finite() && max_turn_rad > 0.0) {
        return None;
    }
    let width = cfg.vote_width_deg.to_radians();
    let reach = max_turn_rad + width;
    let usable = |p: &Vector2<f64>| {
        let r = p.norm();
        (r.is_finite() && r >= cfg.min_range_m).then_some(r)
    };
    let TurnScratch { votes, groups } = scratch;
    votes.clear();
    for (ti, p) in predicted.iter().enumerate() {
        let Some(rp) = usable(p) else { continue };
        let bp = p.y.atan2(p.x);
        for d in detections {
            let Some(rd) = usable(d) else { continue };
            if (rd - rp).abs() > cfg.range_tolerance_m {
                continue;
            }
            let phi = wrap(d.y.atan2(d.x) - bp);
            if phi.abs() <= reach {
                votes.push((ti as u32, phi));
            }
        }
    }
    if votes.is_empty() {
        return None;
    }
    // The votes are grouped by track (pushed track by track above).
    groups.clear();
    let mut first = 0;
    for chunk in votes.chunk_by(|a, b| a.0 == b.0) {
        groups.push((first, first + chunk.len()));
        first += chunk.len();
    }
    // Scan the bearing change in steps of a quarter of the vote width; each track adds its
    // best-placed vote (Epanechnikov kernel) to each step.
    let step = width / 4.0;
    let n_steps = (2.0 * max_turn_rad / step).ceil() as usize + 1;
    let mut best = (f64::NEG_INFINITY, 0.0f64, 0u32);
    for k in 0..n_steps {
        let phi = -max_turn_rad + k as f64 * step;
        let (mut score, mut support) = (0.0, 0u32);
        for &(a, b) in groups.iter() {
            let kernel = votes[a..b]
                .iter()
                .map(|v| {
                    let u = (v.1 - phi) / width;
                    1.0 - u * u
                })
                .fold(0.0f64, f64::max);
            if kernel > 0.0 {
                score += kernel;
                support += 1;
            }
        }
        // Ties go to the smaller turn.
        if score > best.0 || (score == best.0 && phi.abs() < best.1.abs()) {
            best = (score, phi, support);
        }
    }
    let (_, peak, support) = best;
    if support < cfg.min_tracks {
        return None;
    }
    // Refine: each supporting track's vote nearest the peak, averaged.
    let (mut sum, mut n) = (0.0, 0u32);
    for &(a, b) in groups.iter() {
        let nearest = votes[a..b]
            .iter()
            .map(|v| v.1)
            .filter(|phi| (phi - peak).abs() < width)
            .min_by(|x, y| (x - peak).abs().total_cmp(&(y - peak).abs()));
        if let Some(phi) = nearest {
            sum += phi;
            n += 1;
        }
    }
    let phi = if n > 0 { sum / n as f64 } else { peak };
    Some((phi.clamp(-max_turn_rad, max_turn_rad), support))
}

fn wrap(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    a - two_pi * ((a + std::f64::consts::PI) / two_pi).floor()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rotate(p: &Vector2<f64>, a: f64) -> Vector2<f64> {
        let (s, c) = a.sin_cos();
        Vector2::new(c * p.x - s * p.y, s * p.x + c * p.y)
    }

    /// Posts 2–12 m ahead within ±60°, and the same posts turned by `phi` with azimuth noise
    /// of `noise_deg`.
    fn scene(
        n: usize,
        phi: f64,
        noise_deg: f64,
        seed: u64,
    ) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let tracks: Vec<Vector2<f64>> = (0..n)
            .map(|_| {
                let (r, b) = (rng.gen_range(2.0..12.0), rng.gen_range(-1.0..1.0f64));
                Vector2::new(r * b.cos(), r * b.sin())
            })
            .collect();
        let dets = tracks
            .iter()
            .map(|p| rotate(p, phi + rng.gen_range(-1.0..1.0) * noise_deg.to_radians()))
            .collect();
        (tracks, dets)
    }

    #[test]
    fn posts_turned_by_five_degrees_vote_for_five_degrees() {
        let cfg = TurnSearchConfig::default();
        let mut s = TurnScratch::default();
        for (phi_deg, seed) in [(5.0, 1), (-5.0, 2), (0.0, 3), (11.5, 4)] {
            let (tracks, dets) = scene(20, f64::to_radians(phi_deg), 0.0, seed);
            let (phi, support) =
                estimate_turn(&cfg, &tracks, &dets, 12f64.to_radians(), &mut s).unwrap();
            assert!(
                (phi.to_degrees() - phi_deg).abs() < 1e-6,
                "{phi_deg}°: got {}°",
                phi.to_degrees()
            );
            assert_eq!(support, 20);
        }
    }

    #[test]
    fn azimuth_noise_and_clutter_leave_the_turn_as_precise_as_the_posts_mean() {
        let cfg = TurnSearchConfig::default();
        let mut s = TurnScratch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (mut worst, mut sq) = (0.0f64, 0.0);
        for seed in 0..20 {
            let truth = rng.gen_range(-10.0..10.0f64);
            let (tracks, mut dets) = scene(30, truth.to_radians(), 0.5, 100 + seed);
            // As many detections again that belong to no track.
            for _ in 0..30 {
                let (r, b) = (rng.gen_range(1.0..12.0), rng.gen_range(-1.0..1.0f64));
                dets.push(Vector2::new(r * b.cos(), r * b.sin()));
            }
            let (phi, _) = estimate_turn(&cfg, &tracks, &dets, 12f64.to_radians(), &mut s).unwrap();
            let e = phi.to_degrees() - truth;
            worst = worst.max(e.abs());
            sq += e * e;
        }
        // Uniform ±0.5° azimuth noise on 30 posts: the mean of their turns has a sigma of
        // 0.053°, which is what the clutter-free average would reach.
        let rms = (sq / 20.0).sqrt();
        assert!(rms < 0.08 && worst < 0.2, "rms {rms}°, worst {worst}°");
    }

    #[test]
    fn too_few_tracks_or_none_in_reach_give_no_turn() {
        let cfg = TurnSearchConfig::default();
        let mut s = TurnScratch::default();
        let (tracks, dets) = scene(2, 0.05, 0.0, 5);
        assert!(estimate_turn(&cfg, &tracks, &dets, 0.2, &mut s).is_none());
        assert!(estimate_turn(&cfg, &[], &dets, 0.2, &mut s).is_none());
        // A turn beyond the searched rate is not found.
        let (tracks, dets) = scene(20, 20f64.to_radians(), 0.0, 6);
        assert!(
            estimate_turn(&cfg, &tracks, &dets, 5f64.to_radians(), &mut s)
                .is_none_or(|(phi, n)| phi.to_degrees().abs() <= 5.0 && n < 20)
        );
        // Non-finite input does not vote, and no turn is searched without room for one.
        let nan = [Vector2::new(f64::NAN, 1.0); 5];
        assert!(estimate_turn(&cfg, &nan, &dets, 0.2, &mut s).is_none());
        let inf = [Vector2::new(f64::INFINITY, 1.0); 5];
        assert!(estimate_turn(&cfg, &inf, &inf, 0.2, &mut s).is_none());
        let (tracks, dets) = scene(20, 0.0, 0.0, 7);
        for max in [0.0, -0.1, f64::NAN] {
            assert!(estimate_turn(&cfg, &tracks, &dets, max, &mut s).is_none());
        }
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (cfg, field) in [
            (
                TurnSearchConfig {
                    max_yaw_rate_dps: 0.0,
                    ..TurnSearchConfig::default()
                },
                "turn_search.max_yaw_rate_dps",
            ),
            (
                TurnSearchConfig {
                    max_turn_per_frame_deg: -1.0,
                    ..TurnSearchConfig::default()
                },
                "turn_search.max_turn_per_frame_deg",
            ),
            (
                TurnSearchConfig {
                    vote_width_deg: f64::NAN,
                    ..TurnSearchConfig::default()
                },
                "turn_search.vote_width_deg",
            ),
            (
                TurnSearchConfig {
                    vote_width_deg: 1e-9,
                    ..TurnSearchConfig::default()
                },
                "turn_search.vote_width_deg",
            ),
            (
                TurnSearchConfig {
                    min_tracks: 0,
                    ..TurnSearchConfig::default()
                },
                "turn_search.min_tracks",
            ),
        ] {
            assert_eq!(cfg.validate().unwrap_err().field, field);
        }
    }
}
