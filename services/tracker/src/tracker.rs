//! The multi-target tracker: per frame, predict every track with the constant-velocity model,
//! screen detections (finite values, Doppler consistency with a static world), gate with the
//! chi-square test, associate, update, manage tracks (M-of-N confirmation, deletion after
//! misses) and report the confirmed ones.

use crate::assoc::{global_nearest_neighbour, nearest_neighbour, Gated};
use crate::config::{Association, TrackerConfig, TrackerConfigError};
use crate::doppler::estimate_sensor_velocity;
use crate::kalman::{self, Cv, RangeRate};
use crate::noise::detection_noise;
use crate::turn::{estimate_turn, TurnScratch};
use egoradar_types::msg::{Detection, Track, TRACK_COASTING, TRACK_CONFIRMED, TRACK_TENTATIVE};
use nalgebra::{Matrix2, Vector2};

/// The platform's motion in its own `base_link`: velocity and yaw rate. The tracker uses it
/// to predict the radial velocity of static points (ghost test) and to start new tracks
/// with the velocity a static point would have.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct EgoMotion {
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_rps: f64,
}

impl EgoMotion {
    fn is_finite(&self) -> bool {
        self.vx_mps.is_finite() && self.vy_mps.is_finite() && self.yaw_rate_rps.is_finite()
    }

    /// Velocity, in `base_link`, of a static point at `p` seen from the moving platform.
    pub fn static_point_velocity(&self, p: [f64; 2]) -> [f64; 2] {
        [
            -self.vx_mps + self.yaw_rate_rps * p[1],
            -self.vy_mps - self.yaw_rate_rps * p[0],
        ]
    }
}

/// Errors of one update. Bad detections are never errors: they are skipped and counted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackerError {
    #[error("frame time went backwards: {now_ns} ns after {last_ns} ns")]
    TimeWentBackwards { last_ns: u64, now_ns: u64 },
    #[error(transparent)]
    Config(#[from] TrackerConfigError),
}

/// What happened in one update.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct FrameStats {
    pub detections: u32,
    /// Skipped: NaN or infinite position.
    pub non_finite: u32,
    /// Skipped: outside the field of view (`max_abs_azimuth_rad`).
    pub outside_fov: u32,
    /// Skipped: radial velocity inconsistent with a static world (ghosts, movers).
    pub doppler_rejected: u32,
    /// Unassigned but too weak to start a track.
    pub weak_not_born: u32,
    pub associated: u32,
    pub born: u32,
    pub deleted: u32,
    pub confirmed: u32,
    pub tentative: u32,
    /// The frame followed a gap longer than `max_gap_s`: all tracks were dropped.
    pub reset: bool,
    /// No ego-velocity was given; the Doppler estimate of this frame stood in.
    pub ego_from_doppler: bool,
    /// No turn was given; it was estimated from the tracks ([`Tracker::last_turn_rad`]).
    pub turn_estimated: bool,
}

/// A frame's turn as the tracker measured it from its tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatedTurn {
    /// Stamp of the frame the turn is from, ns (the turn is up to the latest frame).
    pub since_stamp_ns: u64,
    /// The platform's yaw change, counter-clockwise positive, rad.
    pub yaw_rad: f64,
    /// Tracks whose bearing change voted for it.
    pub support: u32,
}

#[derive(Debug, Clone)]
struct TrackState {
    id: u32,
    kf: Cv,
    hits: u32,
    /// Hit history of the last `confirm_window` frames, newest in bit 0.
    window: u32,
    /// Frames since birth, saturating.
    age: u32,
    misses: u32,
    confirmed: bool,
    power_db: f64,
}

/// A screened detection ready for gating.
#[derive(Debug, Clone, Copy)]
struct Meas {
    z: Vector2<f64>,
    r: Matrix2<f64>,
    power_db: f64,
    /// Radial velocity and its variance, if usable.
    range_rate: Option<(f64, f64)>,
}

/// Multi-target Kalman tracker in `base_link`.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    tracks: Vec<TrackState>,
    next_id: u32,
    last_stamp_ns: Option<u64>,
    stats: FrameStats,
    // Scratch kept between frames so the hot path does not allocate.
    meas: Vec<Meas>,
    pairs: Vec<Gated>,
    gated_detection: Vec<bool>,
    turn_tracks: Vec<Vector2<f64>>,
    turn_detections: Vec<Vector2<f64>>,
    turn_scratch: TurnScratch,
    last_turn_rad: f64,
    /// The turn the last update estimated and reports.
    last_estimated_turn: Option<EstimatedTurn>,
}

impl Tracker {
    pub fn new(cfg: TrackerConfig) -> Result<Self, TrackerConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            tracks: Vec::new(),
            next_id: 1,
            last_stamp_ns: None,
            stats: FrameStats::default(),
            meas: Vec::new(),
            pairs: Vec::new(),
            gated_detection: Vec::new(),
            turn_tracks: Vec::new(),
            turn_detections: Vec::new(),
            turn_scratch: TurnScratch::default(),
            last_turn_rad: 0.0,
            last_estimated_turn: None,
        })
    }

    /// Estimate the frame's turn from the predicted tracks and the screened detections and
    /// rotate the tracks by it. Only tracks seen in the previous frame vote: a coasting one's
    /// prediction has drifted.
    fn search_turn(&mut self, since_stamp_ns: u64, dt: f64, stats: &mut FrameStats) {
        self.turn_tracks.clear();
        self.turn_tracks.extend(
            self.tracks
                .iter()
                .filter(|t| t.misses == 0 && t.hits >= 2)
                .map(|t| t.kf.position().0),
        );
        self.turn_detections.clear();
        self.turn_detections.extend(self.meas.iter().map(|m| m.z));
        let cfg = &self.cfg.turn_search;
        let max_turn = (cfg.max_yaw_rate_dps.to_radians() * dt)
            .min(cfg.max_turn_per_frame_deg.to_radians())
            .min(std::f64::consts::FRAC_PI_2);
        let Some((phi, support)) = estimate_turn(
            cfg,
            &self.turn_tracks,
            &self.turn_detections,
            max_turn,
            &mut self.turn_scratch,
        ) else {
            return;
        };
        for t in &mut self.tracks {
            t.kf.rotate_position(phi);
        }
        // Static points turned by φ: the platform by −φ. The yaw rate is not put into the
        // Doppler ego-velocity: that is the sensor's velocity, which already holds the turn's
        // lever-arm part, so the range-rate update would count it twice.
        self.last_turn_rad = -phi;
        stats.turn_estimated = true;
        // A turn at the edge of the search may be the edge, not the turn: the tracks are
        // still turned by it (better than not at all), but it is not reported as measured.
        if phi.abs() < max_turn - cfg.vote_width_deg.to_radians() {
            self.last_estimated_turn = Some(EstimatedTurn {
                since_stamp_ns,
                yaw_rad: -phi,
                support,
            });
        }
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// Statistics of the last update.
    pub fn last_stats(&self) -> FrameStats {
        self.stats
    }

    /// The platform's yaw change the last update applied to the tracks (given or estimated;
    /// counter-clockwise positive), rad.
    pub fn last_turn_rad(&self) -> f64 {
        self.last_turn_rad
    }

    /// The turn the last update estimated from the tracks; `None` when it estimated none (a
    /// turn was given, too few tracks agreed, or the turn reached the edge of the search).
    pub fn last_estimated_turn(&self) -> Option<EstimatedTurn> {
        self.last_estimated_turn
    }

    /// Drop every track (ids keep counting, so a consumer never sees an id reused).
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.last_stamp_ns = None;
        self.last_estimated_turn = None;
    }

    /// Every live track, tentative ones included, ordered by id.
    pub fn all_tracks(&self) -> Vec<Track> {
        self.tracks.iter().map(|t| self.to_msg(t)).collect()
    }

    /// One frame: returns the confirmed tracks, and tentative and coasting ones if configured
    /// (`state` tells them apart).
    pub fn update(
        &mut self,
        stamp_ns: u64,
        detections: &[Detection],
        ego: Option<EgoMotion>,
    ) -> Result<Vec<Track>, TrackerError> {
        let mut out = Vec::new();
        self.update_into(stamp_ns, detections, ego, &mut out)?;
        Ok(out)
    }

    /// As [`Tracker::update`], writing into `out` (cleared first) to avoid allocation.
    pub fn update_into(
        &mut self,
        stamp_ns: u64,
        detections: &[Detection],
        ego: Option<EgoMotion>,
        out: &mut Vec<Track>,
    ) -> Result<FrameStats, TrackerError> {
        out.clear();
        let mut stats = FrameStats {
            detections: detections.len() as u32,
            ..FrameStats::default()
        };
        let mut ego = ego.filter(EgoMotion::is_finite);
        let search_turn = ego.is_none() && self.cfg.ego_rotation && self.cfg.turn_search.enabled;
        self.last_turn_rad = 0.0;
        self.last_estimated_turn = None;
        // Extra uncertainty of the ego velocity, (vx, vy) covariance, when it is estimated.
        let mut ego_cov = None;
        if ego.is_none() && self.cfg.doppler.enabled && self.cfg.doppler.estimate_ego_when_unknown {
            // Start-up: no odometry yet, but the Doppler of a static world tells the speed.
            if let Some(v) = estimate_sensor_velocity(&self.cfg, detections) {
                ego = Some(EgoMotion {
                    vx_mps: v.vx_mps,
                    vy_mps: v.vy_mps,
                    yaw_rate_rps: 0.0,
                });
                ego_cov = Some(v.covariance);
                stats.ego_from_doppler = true;
            }
        }

        // Time and prediction.
        let since_stamp_ns = self.last_stamp_ns.unwrap_or(stamp_ns);
        let dt = match self.last_stamp_ns {
            Some(last) if stamp_ns < last => {
                return Err(TrackerError::TimeWentBackwards {
                    last_ns: last,
                    now_ns: stamp_ns,
                })
            }
            Some(last) => (stamp_ns - last) as f64 * 1e-9,
            None => 0.0,
        };
        if dt > self.cfg.max_gap_s {
            tracing::warn!(gap_s = dt, "gap between frames: dropping all tracks");
            self.tracks.clear();
            stats.reset = true;
        }
        self.last_stamp_ns = Some(stamp_ns);
        if dt > 0.0 {
            // The platform moved (the constant-velocity part) and turned by ω·dt: static
            // points turned by −ω·dt about it.
            let turn = match ego {
                Some(e) if self.cfg.ego_rotation => -e.yaw_rate_rps * dt,
                _ => 0.0,
            };
            for t in &mut self.tracks {
                t.kf.predict(dt, self.cfg.accel_sigma_mps2);
                if turn != 0.0 {
                    t.kf.rotate_position(turn);
                }
            }
            self.last_turn_rad = -turn;
        }

        // Screening.
        self.meas.clear();
        for d in detections {
            let (x, y) = (d.x_m as f64, d.y_m as f64);
            if !(x.is_finite() && y.is_finite()) {
                stats.non_finite += 1;
                continue;
            }
            if !in_field_of_view(&self.cfg, d) {
                stats.outside_fov += 1;
                continue;
            }
            if let Some(e) = ego {
                if self.cfg.doppler.enabled && !self.doppler_consistent(d, &e, ego_cov.as_ref()) {
                    stats.doppler_rejected += 1;
                    continue;
                }
            }
            let vr = d.radial_velocity_mps as f64;
            let sv = detection_noise(&self.cfg, d).radial_velocity_mps;
            self.meas.push(Meas {
                z: Vector2::new(x, y),
                r: measurement_covariance(&self.cfg, d),
                range_rate: vr.is_finite().then_some((vr, sv * sv)),
                power_db: if d.power_db.is_finite() {
                    d.power_db as f64
                } else {
                    f64::NEG_INFINITY
                },
            });
        }

        if search_turn && dt > 0.0 {
            self.search_turn(since_stamp_ns, dt, &mut stats);
        }

        // Gating: a cheap bound first (d² ≥ |ν|² / trace S), then the exact test.
        let gate = self.cfg.gate_chi2;
        self.pairs.clear();
        self.gated_detection.clear();
        self.gated_detection.resize(self.meas.len(), false);
        for (ti, t) in self.tracks.iter().enumerate() {
            let (zp, pp) = t.kf.position();
            for (di, m) in self.meas.iter().enumerate() {
                let nu = m.z - zp;
                let s = pp + m.r;
                if nu.norm_squared() > gate * s.trace() {
                    continue;
                }
                if let Some(d2) = kalman::mahalanobis2(&nu, &s) {
                    if d2 <= gate {
                        self.pairs.push(Gated {
                            track: ti,
                            detection: di,
                            cost: d2,
                        });
                        self.gated_detection[di] = true;
                    }
                }
            }
        }

        let assignment = match self.cfg.association {
            Association::NearestNeighbour => {
                nearest_neighbour(self.tracks.len(), self.meas.len(), &self.pairs)
            }
            Association::GlobalNearestNeighbour => {
                global_nearest_neighbour(self.tracks.len(), self.meas.len(), &self.pairs, gate)
            }
        };

        // Update and miss handling.
        let mask = window_mask(self.cfg.confirm_window);
        let mut assigned = vec![false; self.meas.len()];
        for (t, a) in self.tracks.iter_mut().zip(&assignment) {
            t.age = t.age.saturating_add(1);
            match a {
                Some(di) => {
                    let m = self.meas[*di];
                    assigned[*di] = true;
                    // A turn adds (ω y, −ω x) to a static point's relative velocity, which a
                    // translation-only velocity state lacks; seen from a sensor off the
                    // origin it has a line-of-sight part.
                    let rotation_range_rate = match ego {
                        Some(e) if self.cfg.ego_rotation => {
                            let (dx, dy) =
                                (m.z.x - self.cfg.sensor_x_m, m.z.y - self.cfg.sensor_y_m);
                            let rho = dx.hypot(dy);
                            if rho > 1e-3 {
                                e.yaw_rate_rps * (m.z.y * dx - m.z.x * dy) / rho
                            } else {
                                0.0
                            }
                        }
                        _ => 0.0,
                    };
                    let updated = match m.range_rate {
                        Some((vr, var)) if self.cfg.range_rate_update => {
                            t.kf.update_with_range_rate(
                                &m.z,
                                &m.r,
                                &RangeRate {
                                    value_mps: vr - rotation_range_rate,
                                    variance: var,
                                    sensor: [self.cfg.sensor_x_m, self.cfg.sensor_y_m],
                                    unambiguous_mps: self.cfg.doppler.unambiguous_velocity_mps,
                                },
                            )
                        }
                        _ => t.kf.update(&m.z, &m.r),
                    };
                    if updated {
                        stats.associated += 1;
                        t.hits = t.hits.saturating_add(1);
                        t.window = ((t.window << 1) | 1) & mask;
                        t.misses = 0;
                        if m.power_db.is_finite() {
                            let w = self.cfg.power_smoothing;
                            t.power_db = if t.power_db.is_finite() {
                                (1.0 - w) * t.power_db + w * m.power_db
                            } else {
                                m.power_db
                            };
                        }
                    } else {
                        t.window = (t.window << 1) & mask;
                        t.misses += 1;
                    }
                }
                None => {
                    t.window = (t.window << 1) & mask;
                    t.misses += 1;
                }
            }
            if !t.confirmed && t.window.count_ones() >= self.cfg.confirm_hits {
                t.confirmed = true;
            }
        }

        // Deletion: confirmed tracks after too many misses, tentative ones once M-of-N is
        // out of reach.
        let before = self.tracks.len();
        let (m_hits, n_window, max_misses) = (
            self.cfg.confirm_hits,
            self.cfg.confirm_window,
            self.cfg.max_misses,
        );
        self.tracks.retain(|t| {
            if t.confirmed {
                t.misses <= max_misses
            } else {
                let remaining = n_window.saturating_sub(t.age);
                t.window.count_ones() + remaining >= m_hits
            }
        });
        stats.deleted = (before - self.tracks.len()) as u32;

        // Birth from detections outside every gate (inside one they would duplicate a track).
        for (di, m) in self.meas.iter().enumerate() {
            if assigned[di] || self.gated_detection[di] {
                continue;
            }
            if m.power_db < self.cfg.min_birth_power_db {
                stats.weak_not_born += 1;
                continue;
            }
            let (v0, sv) = match ego {
                // With the turn applied explicitly, the velocity state is the translation
                // part only.
                Some(e) if self.cfg.ego_rotation => (
                    [-e.vx_mps, -e.vy_mps],
                    self.cfg.initial_static_velocity_sigma_mps,
                ),
                Some(e) => (
                    e.static_point_velocity([m.z.x, m.z.y]),
                    self.cfg.initial_static_velocity_sigma_mps,
                ),
                None => ([0.0, 0.0], self.cfg.initial_velocity_sigma_mps),
            };
            let id = self.next_id;
            self.next_id = self.next_id.wrapping_add(1).max(1);
            self.tracks.push(TrackState {
                id,
                kf: Cv::new(&m.z, &m.r, v0, sv),
                hits: 1,
                window: 1,
                age: 1,
                misses: 0,
                confirmed: self.cfg.confirm_hits <= 1,
                power_db: m.power_db,
            });
            stats.born += 1;
        }

        for t in &self.tracks {
            if t.confirmed {
                stats.confirmed += 1;
                if t.misses == 0 || self.cfg.report_coasting {
                    out.push(self.to_msg(t));
                }
            } else {
                stats.tentative += 1;
                if self.cfg.report_tentative {
                    out.push(self.to_msg(t));
                }
            }
        }
        out.sort_by_key(|t| t.id);
        self.stats = stats;
        Ok(stats)
    }

    /// Whether a detection's radial velocity is what a static point would show.
    /// `ego_cov`: covariance of an estimated ego velocity, projected on the line of sight
    /// so a poorly conditioned estimate widens the gate instead of rejecting real points.
    fn doppler_consistent(
        &self,
        d: &Detection,
        ego: &EgoMotion,
        ego_cov: Option<&[[f64; 2]; 2]>,
    ) -> bool {
        let Some(res) = doppler_residual(&self.cfg, d, ego) else {
            // No usable Doppler: nothing to test, keep it.
            return true;
        };
        let dc = &self.cfg.doppler;
        let sv = detection_noise(&self.cfg, d).radial_velocity_mps;
        let mut var = sv * sv;
        if ego_cov.is_none() {
            // Given by the caller: its own uncertainty is not known here.
            var += dc.ego_sigma_mps * dc.ego_sigma_mps;
        }
        if let Some(c) = ego_cov {
            let (dx, dy) = (
                d.x_m as f64 - self.cfg.sensor_x_m,
                d.y_m as f64 - self.cfg.sensor_y_m,
            );
            let rho = dx.hypot(dy).max(1e-6);
            let u = [dx / rho, dy / rho];
            var +=
                u[0] * (c[0][0] * u[0] + c[0][1] * u[1]) + u[1] * (c[1][0] * u[0] + c[1][1] * u[1]);
        }
        res.abs() <= dc.gate_sigmas * var.sqrt()
    }

    fn to_msg(&self, t: &TrackState) -> Track {
        let x = t.kf.state();
        let p = t.kf.covariance();
        let mut cov = [0f32; 16];
        for r in 0..4 {
            for c in 0..4 {
                cov[r * 4 + c] = p[(r, c)] as f32;
            }
        }
        Track {
            id: t.id,
            state: if !t.confirmed {
                TRACK_TENTATIVE
            } else if t.misses > 0 {
                TRACK_COASTING
            } else {
                TRACK_CONFIRMED
            },
            hits: t.hits,
            misses: t.misses,
            x_m: x[0] as f32,
            y_m: x[1] as f32,
            vx_mps: x[2] as f32,
            vy_mps: x[3] as f32,
            covariance: cov,
            power_db: if t.power_db.is_finite() {
                t.power_db as f32
            } else {
                0.0
            },
            _reserved: 0,
        }
    }
}

fn window_mask(n: u32) -> u32 {
    if n >= 32 {
        u32::MAX
    } else {
        (1u32 << n) - 1
    }
}

/// Whether a detection is inside the tracker's field of view: |azimuth| (radar frame, or
/// the bearing from the sensor position if the azimuth is missing) ≤ `max_abs_azimuth_rad`.
pub fn in_field_of_view(cfg: &TrackerConfig, d: &Detection) -> bool {
    let az = if d.azimuth_rad.is_finite() {
        d.azimuth_rad as f64
    } else {
        (d.y_m as f64 - cfg.sensor_y_m).atan2(d.x_m as f64 - cfg.sensor_x_m)
    };
    az.abs() <= cfg.max_abs_azimuth_rad
}

/// Measured minus expected radial velocity of a detection under the static-world hypothesis
/// (wrapped into the Doppler ambiguity interval), or `None` if it cannot be formed.
pub fn doppler_residual(cfg: &TrackerConfig, d: &Detection, ego: &EgoMotion) -> Option<f64> {
    let vr = d.radial_velocity_mps as f64;
    let (dx, dy) = (d.x_m as f64 - cfg.sensor_x_m, d.y_m as f64 - cfg.sensor_y_m);
    let rho = dx.hypot(dy);
    if !(vr.is_finite() && rho.is_finite() && rho > 1e-6) {
        return None;
    }
    // Sensor velocity = platform velocity + ω × lever arm.
    let vs = [
        ego.vx_mps - ego.yaw_rate_rps * cfg.sensor_y_m,
        ego.vy_mps + ego.yaw_rate_rps * cfg.sensor_x_m,
    ];
    let expected = -(vs[0] * dx + vs[1] * dy) / rho;
    let mut res = vr - expected;
    let vmax = cfg.doppler.unambiguous_velocity_mps;
    if vmax > 0.0 {
        res = (res + vmax).rem_euclid(2.0 * vmax) - vmax;
    }
    res.is_finite().then_some(res)
}

/// Cartesian measurement covariance of one detection: J diag(σ_R², σ_θ²) Jᵀ, with J the
/// Jacobian of (R cos φ, R sin φ), σ_R and σ_θ from the detection's SNR (see
/// [`crate::noise`]) and σ_θ widened off boresight as 1/cos θ.
pub fn measurement_covariance(cfg: &TrackerConfig, d: &Detection) -> Matrix2<f64> {
    let noise = detection_noise(cfg, d);
    let (dx, dy) = (d.x_m as f64 - cfg.sensor_x_m, d.y_m as f64 - cfg.sensor_y_m);
    let rho = dx.hypot(dy);
    let phi = dy.atan2(dx);
    let theta = if d.azimuth_rad.is_finite() {
        d.azimuth_rad as f64
    } else {
        phi
    };
    let s_theta = noise.azimuth_rad / theta.cos().abs().max(cfg.azimuth_cos_floor);
    let (s, c) = phi.sin_cos();
    let j = Matrix2::new(c, -rho * s, s, rho * c);
    let d2 = Matrix2::new(noise.range_m.powi(2), 0.0, 0.0, s_theta * s_theta);
    let mut r = j * d2 * j.transpose();
    let floor = cfg.min_position_sigma_m * cfg.min_position_sigma_m;
    r[(0, 0)] += floor;
    r[(1, 1)] += floor;
    r
}
