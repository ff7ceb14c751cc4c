//! Platform trajectories: the planar pose of `base_link` in `odom` as a function of time.
//!
//! The signal model evaluates the pose at every chirp, so a trajectory must be cheap to
//! evaluate and defined for every `t` (before the start and after the end the platform
//! rests at the first / last pose with zero velocity).

use egoradar_types::frames::{wrap_angle, Se2};

use crate::SimError;

/// Velocity of `base_link` expressed in `base_link`, and the yaw rate.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BodyVelocity {
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_rps: f64,
}

/// A platform trajectory.
pub trait Trajectory: Send + Sync + std::fmt::Debug {
    /// Pose of `base_link` in `odom` at time `t` (s).
    fn pose(&self, t: f64) -> Se2;
    /// Velocity in `base_link` and yaw rate at time `t`.
    fn velocity(&self, t: f64) -> BodyVelocity;
    /// Time at which the motion ends (s); afterwards the platform rests.
    fn duration(&self) -> f64;
}

/// A platform that does not move.
#[derive(Debug, Clone, Copy, Default)]
pub struct Stationary {
    pub pose: Se2,
}

impl Stationary {
    pub fn new(pose: Se2) -> Self {
        Self { pose }
    }
}

impl Trajectory for Stationary {
    fn pose(&self, _t: f64) -> Se2 {
        self.pose
    }
    fn velocity(&self, _t: f64) -> BodyVelocity {
        BodyVelocity::default()
    }
    fn duration(&self) -> f64 {
        0.0
    }
}

/// Constant body velocity at constant yaw from `start`, for `duration_s` seconds.
#[derive(Debug, Clone, Copy)]
pub struct StraightLine {
    start: Se2,
    vx_mps: f64,
    vy_mps: f64,
    duration_s: f64,
}

impl StraightLine {
    /// Refuses non-finite values and a negative duration.
    pub fn new(start: Se2, vx_mps: f64, vy_mps: f64, duration_s: f64) -> Result<Self, SimError> {
        for (field, v) in [
            ("start", start.x + start.y + start.yaw),
            ("vx_mps", vx_mps),
            ("vy_mps", vy_mps),
        ] {
            if !v.is_finite() {
                return Err(SimError::invalid(field, format!("must be finite, got {v}")));
            }
        }
        if !(duration_s.is_finite() && duration_s >= 0.0) {
            return Err(SimError::invalid(
                "duration_s",
                format!("must be finite and not negative, got {duration_s}"),
            ));
        }
        Ok(Self {
            start,
            vx_mps,
            vy_mps,
            duration_s,
        })
    }

    /// Speed (m/s).
    pub fn speed_mps(&self) -> f64 {
        self.vx_mps.hypot(self.vy_mps)
    }
}

impl Trajectory for StraightLine {
    fn pose(&self, t: f64) -> Se2 {
        let t = t.clamp(0.0, self.duration_s);
        self.start
            .compose(&Se2::new(self.vx_mps * t, self.vy_mps * t, 0.0))
    }
    fn velocity(&self, t: f64) -> BodyVelocity {
        if (0.0..=self.duration_s).contains(&t) && self.duration_s > 0.0 {
            BodyVelocity {
                vx_mps: self.vx_mps,
                vy_mps: self.vy_mps,
                yaw_rate_rps: 0.0,
            }
        } else {
            BodyVelocity::default()
        }
    }
    fn duration(&self) -> f64 {
        self.duration_s
    }
}

#[derive(Debug, Clone, Copy)]
enum Segment {
    Line {
        start: [f64; 2],
        heading: f64,
        length: f64,
    },
    /// `turn` is +1 for a left (counter-clockwise) turn, -1 for a right turn.
    Arc {
        centre: [f64; 2],
        radius: f64,
        heading0: f64,
        turn: f64,
        length: f64,
    },
}

impl Segment {
    fn length(&self) -> f64 {
        match *self {
            Segment::Line { length, .. } | Segment::Arc { length, .. } => length,
        }
    }

    /// Position, (unwrapped) heading and curvature at arc length `s` into the segment.
    fn at(&self, s: f64) -> ([f64; 2], f64, f64) {
        match *self {
            Segment::Line { start, heading, .. } => {
                let (sn, cs) = heading.sin_cos();
                ([start[0] + cs * s, start[1] + sn * s], heading, 0.0)
            }
            Segment::Arc {
                centre,
                radius,
                heading0,
                turn,
                ..
            } => {
                let heading = heading0 + turn * s / radius;
                // The centre lies to the side the path turns to: the position is the centre
                // minus `radius` times the normal on that side of the current heading.
                let (sn, cs) = heading.sin_cos();
                let normal = [-sn * turn, cs * turn];
                (
                    [
                        centre[0] - radius * normal[0],
                        centre[1] - radius * normal[1],
                    ],
                    heading,
                    turn / radius,
                )
            }
        }
    }
}

/// A path through waypoints with circular corners, flown at constant speed with the yaw
/// along the path tangent (so the body velocity is `(speed, 0)` and the yaw rate is
/// `speed * curvature`, bounded by `speed / corner_radius`).
#[derive(Debug, Clone)]
pub struct WaypointPath {
    segments: Vec<Segment>,
    /// Arc length at the start of each segment.
    starts: Vec<f64>,
    length: f64,
    speed: f64,
    corner_radius: f64,
}

impl WaypointPath {
    /// Build the path through `waypoints` (in `odom`), with every corner rounded by an arc of
    /// `corner_radius` tangent to both legs. Refuses fewer than two points, repeated
    /// points, U-turns, and corners whose arcs do not fit their legs.
    pub fn new(waypoints: &[[f64; 2]], corner_radius: f64, speed: f64) -> Result<Self, SimError> {
        if waypoints.len() < 2 {
            return Err(SimError::invalid(
                "waypoints",
                "need at least two waypoints",
            ));
        }
        if waypoints.iter().flatten().any(|v| !v.is_finite()) {
            return Err(SimError::invalid("waypoints", "must be finite"));
        }
        if !(corner_radius.is_finite() && corner_radius > 0.0) {
            return Err(SimError::invalid(
                "corner_radius",
                format!("must be positive and finite, got {corner_radius}"),
            ));
        }
        if !(speed.is_finite() && speed > 0.0) {
            return Err(SimError::invalid(
                "speed",
                format!("must be positive and finite, got {speed}"),
            ));
        }
        let n = waypoints.len();
        let mut legs = Vec::with_capacity(n - 1);
        for i in 0..n - 1 {
            let d = [
                waypoints[i + 1][0] - waypoints[i][0],
                waypoints[i + 1][1] - waypoints[i][1],
            ];
            let len = d[0].hypot(d[1]);
            if len < 1e-9 {
                return Err(SimError::invalid(
                    "waypoints",
                    format!("waypoints {i} and {} coincide", i + 1),
                ));
            }
            legs.push(([d[0] / len, d[1] / len], len));
        }
        // Tangent length cut from each end of a leg by the corner arcs at its ends.
        let mut turn = vec![0.0f64; n];
        let mut cut = vec![0.0f64; n];
        for i in 1..n - 1 {
            let (a, b) = (legs[i - 1].0, legs[i].0);
            let angle = (a[0] * b[1] - a[1] * b[0]).atan2(a[0] * b[0] + a[1] * b[1]);
            if angle.abs() > std::f64::consts::PI - 1e-6 {
                return Err(SimError::invalid(
                    "waypoints",
                    format!("waypoint {i} is a U-turn"),
                ));
            }
            turn[i] = angle;
            cut[i] = corner_radius * (0.5 * angle.abs()).tan();
        }
        for i in 0..n - 1 {
            if cut[i] + cut[i + 1] > legs[i].1 + 1e-9 {
                return Err(SimError::invalid(
                    "corner_radius",
                    format!(
                        "{corner_radius} m corners do not fit the {:.3} m leg between waypoints {i} and {}",
                        legs[i].1,
                        i + 1
                    ),
                ));
            }
        }
        let mut segments = Vec::with_capacity(2 * n);
        let mut heading = legs[0].0[1].atan2(legs[0].0[0]);
        for i in 0..n - 1 {
            let (dir, len) = legs[i];
            let start = [
                waypoints[i][0] + dir[0] * cut[i],
                waypoints[i][1] + dir[1] * cut[i],
            ];
            let line_len = len - cut[i] - cut[i + 1];
            if line_len > 1e-12 {
                segments.push(Segment::Line {
                    start,
                    heading,
                    length: line_len,
                });
            }
            let next = i + 1;
            if next < n - 1 && turn[next].abs() > 1e-12 {
                let side = turn[next].signum();
                let arc_start = [
                    waypoints[next][0] - dir[0] * cut[next],
                    waypoints[next][1] - dir[1] * cut[next],
                ];
                let normal = [-dir[1] * side, dir[0] * side];
                segments.push(Segment::Arc {
                    centre: [
                        arc_start[0] + corner_radius * normal[0],
                        arc_start[1] + corner_radius * normal[1],
                    ],
                    radius: corner_radius,
                    heading0: heading,
                    turn: side,
                    length: corner_radius * turn[next].abs(),
                });
                heading += turn[next];
            }
        }
        let mut starts = Vec::with_capacity(segments.len());
        let mut s = 0.0;
        for seg in &segments {
            starts.push(s);
            s += seg.length();
        }
        Ok(Self {
            segments,
            starts,
            length: s,
            speed,
            corner_radius,
        })
    }

    /// Total path length (m).
    pub fn length_m(&self) -> f64 {
        self.length
    }
    pub fn speed_mps(&self) -> f64 {
        self.speed
    }
    /// The largest yaw rate on the path, `speed / corner_radius` (rad/s).
    pub fn max_yaw_rate_rps(&self) -> f64 {
        self.speed / self.corner_radius
    }
    /// Return the same path flown at another speed.
    pub fn with_speed(mut self, speed: f64) -> Result<Self, SimError> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(SimError::invalid(
                "speed",
                format!("must be positive and finite, got {speed}"),
            ));
        }
        self.speed = speed;
        Ok(self)
    }

    /// Position, unwrapped heading and curvature at arc length `s`.
    fn at_length(&self, s: f64) -> ([f64; 2], f64, f64) {
        let s = s.clamp(0.0, self.length);
        // Last segment starting at or before s.
        let i = self.starts.partition_point(|&a| a <= s).saturating_sub(1);
        let seg = &self.segments[i];
        seg.at((s - self.starts[i]).min(seg.length()))
    }
}

impl Trajectory for WaypointPath {
    fn pose(&self, t: f64) -> Se2 {
        let (p, heading, _) = self.at_length(self.speed * t);
        Se2 {
            x: p[0],
            y: p[1],
            yaw: wrap_angle(heading),
        }
    }
    fn velocity(&self, t: f64) -> BodyVelocity {
        let s = self.speed * t;
        if !(0.0..=self.length).contains(&s) {
            return BodyVelocity::default();
        }
        let (_, _, curvature) = self.at_length(s);
        BodyVelocity {
            vx_mps: self.speed,
            vy_mps: 0.0,
            yaw_rate_rps: self.speed * curvature,
        }
    }
    fn duration(&self) -> f64 {
        self.length / self.speed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_moves_in_the_body_frame_and_then_rests() {
        let start = Se2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        let t = StraightLine::new(start, 2.0, 0.0, 3.0).unwrap();
        let p = t.pose(1.0);
        assert!((p.x - 1.0).abs() < 1e-12 && (p.y - 4.0).abs() < 1e-12);
        let end = t.pose(10.0);
        assert!((end.y - 8.0).abs() < 1e-12);
        assert_eq!(t.velocity(10.0), BodyVelocity::default());
        assert!(StraightLine::new(start, f64::NAN, 0.0, 1.0).is_err());
        assert!(StraightLine::new(start, 1.0, 0.0, -1.0).is_err());
    }

    #[test]
    fn rounded_square_corner_has_the_arc_length_and_tangent_yaw() {
        let r = 1.0;
        let path = WaypointPath::new(&[[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]], r, 1.0).unwrap();
        // two legs of 5 m minus 2 r, plus a quarter circle
        let expected = 10.0 - 2.0 * r + 0.5 * std::f64::consts::PI * r;
        assert!((path.length_m() - expected).abs() < 1e-9);
        let end = path.pose(path.duration());
        assert!((end.x - 5.0).abs() < 1e-9 && (end.y - 5.0).abs() < 1e-9);
        assert!((end.yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        // mid-arc: 45 degrees, turning left at speed / r
        let mid = (4.0 + 0.25 * std::f64::consts::PI * r) / 1.0;
        assert!((path.pose(mid).yaw - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
        assert!((path.velocity(mid).yaw_rate_rps - 1.0 / r).abs() < 1e-12);
    }

    #[test]
    fn bad_paths_are_refused() {
        assert!(WaypointPath::new(&[[0.0, 0.0]], 1.0, 1.0).is_err());
        assert!(WaypointPath::new(&[[0.0, 0.0], [0.0, 0.0]], 1.0, 1.0).is_err());
        assert!(WaypointPath::new(&[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], 0.1, 1.0).is_err());
        // 2 m corner on a 1 m leg
        assert!(WaypointPath::new(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 2.0, 1.0).is_err());
        assert!(WaypointPath::new(&[[0.0, 0.0], [1.0, 0.0]], 1.0, f64::NAN).is_err());
    }
}
