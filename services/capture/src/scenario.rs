//! The scenario suite (`scene = "scenario"`): rooms and paths beyond the two seed scenes, made
//! from the run's `seed`, so that every seed is another room and another path, not only another
//! noise draw.
//!
//! A scenario is a [`Layout`] (what stands around the path) and a [`PathShape`] (where the
//! platform goes), at a speed, with a length and a corner radius:
//!
//! * Paths, all starting at the origin heading +x (the `odom` convention), flown at constant
//!   speed with the yaw along the tangent, so the yaw rate is `speed / corner_radius` in the
//!   corners and zero on the legs:
//!   * `straight`: one leg of `distance_m`.
//!   * `s_curve`: a full sine wave of straight legs and rounded corners, heading
//!     0 → +θ → −θ → +θ → 0 (θ 35–50° and the side of the first bend from the seed).
//!   * `loop`: a rounded rectangle that ends where it started, at the start pose (aspect 1.2–2.0
//!     and the turning direction from the seed).
//!   * `figure_eight`: a bow tie of four 135° corners through the start, ending at the start
//!     pose (which lobe comes first from the seed).
//! * Layouts, generated around the path with clearance for the platform:
//!   * `sparse`: a few pillars beside the path (one every 2–4 m, 1–3 m off it, either side)
//!     and a few further away; no walls.
//!   * `dense`: a room (walls 2–4 m from the path, fittings on them), shelving racks wherever
//!     they fit (opaque, reflecting faces with uprights and stored goods), and clutter.
//!   * `corridor`: walls 1.0–1.6 m either side of the path, following it, with nothing on them
//!     but a rough surface (many weak scatterers, 5 cm apart on average, all alike): no
//!     landmark, so motion along the axis is unobservable from the geometry (degenerate).
//!   * `ghosts`: metal walls (reflection −0.9) on one or both sides 1–2 m off the path, strong
//!     fittings on them, pillars, and a reflecting floor: strong multipath ghosts everywhere.
//!
//! Everything random comes from one ChaCha stream seeded by the run's seed (salted, so the room
//! does not share draws with the noise): the same seed gives the same room and path, another
//! seed another room and path.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal};

use egoradar_types::frames::wrap_angle;

use crate::scene::{Scatterer, Scene, Wall};
use crate::trajectory::{Trajectory, WaypointPath};
use crate::SimError;

/// What stands around the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    Sparse,
    Dense,
    Corridor,
    Ghosts,
}

impl Layout {
    pub const ALL: [Layout; 4] = [
        Layout::Sparse,
        Layout::Dense,
        Layout::Corridor,
        Layout::Ghosts,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Layout::Sparse => "sparse",
            Layout::Dense => "dense",
            Layout::Corridor => "corridor",
            Layout::Ghosts => "ghosts",
        }
    }
}

/// Where the platform goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PathShape {
    Straight,
    SCurve,
    Loop,
    FigureEight,
}

impl PathShape {
    pub const ALL: [PathShape; 4] = [
        PathShape::Straight,
        PathShape::SCurve,
        PathShape::Loop,
        PathShape::FigureEight,
    ];
    pub fn name(self) -> &'static str {
        match self {
            PathShape::Straight => "straight",
            PathShape::SCurve => "s_curve",
            PathShape::Loop => "loop",
            PathShape::FigureEight => "figure_eight",
        }
    }
    /// Path length when `distance_m` is not given, m.
    pub fn default_distance_m(self) -> f64 {
        match self {
            PathShape::Straight | PathShape::SCurve => 12.0,
            PathShape::Loop => 30.0,
            PathShape::FigureEight => 20.0,
        }
    }
    /// Corner radius when `corner_radius_m` is not given, m (None: the path has no corners).
    pub fn default_corner_radius_m(self) -> Option<f64> {
        match self {
            PathShape::Straight => None,
            PathShape::SCurve | PathShape::Loop | PathShape::FigureEight => Some(1.0),
        }
    }
    /// Whether the path ends at its start pose.
    pub fn is_closed(self) -> bool {
        matches!(self, PathShape::Loop | PathShape::FigureEight)
    }
}

/// Default scenario speed, km/h.
pub const DEFAULT_SCENARIO_SPEED_KMH: f64 = 3.0;
/// Scenario speeds accepted, km/h.
pub const SCENARIO_SPEED_KMH: [f64; 2] = [0.1, 20.0];
/// Scenario path lengths accepted, m.
pub const SCENARIO_DISTANCE_M: [f64; 2] = [1.0, 500.0];
/// Corner radii accepted, m.
pub const SCENARIO_CORNER_RADIUS_M: [f64; 2] = [0.3, 20.0];
/// The fastest turn a scenario may ask for (speed / corner radius), deg/s.
pub const MAX_YAW_RATE_DPS: f64 = 120.0;
/// Nothing stands closer to the path than this, m (the platform's half width and some).
pub const PATH_CLEARANCE_M: f64 = 0.7;

/// The salt that keeps the room's random stream apart from the noise's.
const LAYOUT_SALT: u64 = 0x5ce7_a210_0000_0001;
/// Path sampling for clearance tests, m.
const SAMPLE_STEP_M: f64 = 0.1;

/// One scenario's parameters, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScenarioSpec {
    pub layout: Layout,
    pub path: PathShape,
    pub speed_mps: f64,
    pub distance_m: f64,
    /// None for a straight path.
    pub corner_radius_m: Option<f64>,
    /// Height of the radar above the floor, m (objects are placed around it).
    pub radar_height_m: f64,
    pub seed: u64,
}

/// A scenario made: its scene and its path.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub scene: Scene,
    pub path: WaypointPath,
    /// The path's waypoints (its corners before rounding), in `odom`.
    pub waypoints: Vec<[f64; 2]>,
    pub spec: ScenarioSpec,
}

impl Scenario {
    /// The largest yaw rate on the path, rad/s (0 on a straight path).
    pub fn max_yaw_rate_rps(&self) -> f64 {
        match self.spec.corner_radius_m {
            Some(_) => self.path.max_yaw_rate_rps(),
            None => 0.0,
        }
    }
}

impl ScenarioSpec {
    /// Check the values, naming the field that is wrong.
    pub fn validate(&self) -> Result<(), SimError> {
        let kmh = self.speed_mps * 3.6;
        if !(kmh.is_finite() && (SCENARIO_SPEED_KMH[0]..=SCENARIO_SPEED_KMH[1]).contains(&kmh)) {
            return Err(SimError::invalid(
                "speed_kmh",
                format!(
                    "a scenario runs at {} to {} km/h, got {kmh}",
                    SCENARIO_SPEED_KMH[0], SCENARIO_SPEED_KMH[1]
                ),
            ));
        }
        let d = self.distance_m;
        if !(d.is_finite() && (SCENARIO_DISTANCE_M[0]..=SCENARIO_DISTANCE_M[1]).contains(&d)) {
            return Err(SimError::invalid(
                "distance_m",
                format!(
                    "a scenario path is {} to {} m long, got {d}",
                    SCENARIO_DISTANCE_M[0], SCENARIO_DISTANCE_M[1]
                ),
            ));
        }
        match (self.path, self.corner_radius_m) {
            (PathShape::Straight, Some(_)) => {
                return Err(SimError::invalid(
                    "corner_radius_m",
                    "a straight path has no corners",
                ))
            }
            (PathShape::Straight, None) => {}
            (shape, None) => {
                return Err(SimError::invalid(
                    "corner_radius_m",
                    format!("the {} path needs a corner radius", shape.name()),
                ))
            }
            (_, Some(r)) => {
                if !(r.is_finite()
                    && (SCENARIO_CORNER_RADIUS_M[0]..=SCENARIO_CORNER_RADIUS_M[1]).contains(&r))
                {
                    return Err(SimError::invalid(
                        "corner_radius_m",
                        format!(
                            "must be {} to {} m, got {r}",
                            SCENARIO_CORNER_RADIUS_M[0], SCENARIO_CORNER_RADIUS_M[1]
                        ),
                    ));
                }
                let rate = (self.speed_mps / r).to_degrees();
                if rate > MAX_YAW_RATE_DPS {
                    return Err(SimError::invalid(
                        "corner_radius_m",
                        format!(
                            "{r} m corners at {kmh:.2} km/h turn at {rate:.1} deg/s, more than \
                             the {MAX_YAW_RATE_DPS} deg/s a scenario may ask for"
                        ),
                    ));
                }
            }
        }
        if self.layout == Layout::Corridor && self.path == PathShape::FigureEight {
            return Err(SimError::invalid(
                "path",
                "a corridor follows a straight, S-curve or loop path; a figure eight crosses \
                 itself (take the sparse, dense or ghosts layout)",
            ));
        }
        let h = self.radar_height_m;
        if !(h.is_finite() && (0.05..=10.0).contains(&h)) {
            return Err(SimError::invalid(
                "mount_height_m",
                format!("the radar must be 0.05 to 10 m above the floor, got {h}"),
            ));
        }
        Ok(())
    }

    /// Make the scenario: the path, then the room around it.
    pub fn build(&self) -> Result<Scenario, SimError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ LAYOUT_SALT);
        let (path, waypoints) = build_path(self, &mut rng)?;
        let geometry = PathGeometry::new(&path, &waypoints, self.path.is_closed());
        let scene = build_scene(self, &path, &geometry, &mut rng)?;
        Ok(Scenario {
            scene,
            path,
            waypoints,
            spec: *self,
        })
    }
}

// ------------------------------------------------------------------------------------- paths

fn rotate(p: [f64; 2], angle: f64) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

/// The shape's waypoints at unit scale (the first at the origin, heading +x).
fn unit_waypoints(shape: PathShape, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    match shape {
        PathShape::Straight => vec![[0.0, 0.0], [1.0, 0.0]],
        PathShape::SCurve => {
            // Legs a, b, 2b, b, a at headings 0, +θ, −θ, +θ, 0: a full sine wave.
            let theta = rng.gen_range(35.0f64..50.0).to_radians();
            let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let a = rng.gen_range(0.6..1.2);
            let legs = [
                (a, 0.0),
                (1.0, side * theta),
                (2.0, -side * theta),
                (1.0, side * theta),
                (a, 0.0),
            ];
            let mut w = vec![[0.0, 0.0]];
            for (len, heading) in legs {
                let last = w[w.len() - 1];
                w.push([
                    last[0] + len * f64::cos(heading),
                    last[1] + len * f64::sin(heading),
                ]);
            }
            w
        }
        PathShape::Loop => {
            // Start in the middle of the bottom side, heading +x; turn left (or right).
            let aspect = rng.gen_range(1.2..2.0);
            let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let (hw, h) = (0.5 * aspect, side);
            vec![
                [0.0, 0.0],
                [hw, 0.0],
                [hw, h],
                [-hw, h],
                [-hw, 0.0],
                [0.0, 0.0],
            ]
        }
        PathShape::FigureEight => {
            // A bow tie through the origin: (0,0) → (1,1) → (1,-1) → (0,0) → (-1,1) → (-1,-1)
            // → (0,0), rotated so that it starts heading +x; mirrored for a right-hand first lobe.
            let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let bow: [[f64; 2]; 7] = [
                [0.0, 0.0],
                [1.0, 1.0],
                [1.0, -1.0],
                [0.0, 0.0],
                [-1.0, 1.0],
                [-1.0, -1.0],
                [0.0, 0.0],
            ];
            bow.iter()
                .map(|&p| {
                    let q = rotate(p, -std::f64::consts::FRAC_PI_4);
                    [q[0], side * q[1]]
                })
                .collect()
        }
    }
}

fn polyline_length(w: &[[f64; 2]]) -> f64 {
    w.windows(2)
        .map(|p| (p[1][0] - p[0][0]).hypot(p[1][1] - p[0][1]))
        .sum()
}

/// How much shorter the rounded path is than its polyline: per corner of turn φ,
/// `2 r tan(φ/2) − r φ`.
fn corner_shortening(w: &[[f64; 2]], r: f64) -> f64 {
    let mut c = 0.0;
    for i in 1..w.len().saturating_sub(1) {
        let a = [w[i][0] - w[i - 1][0], w[i][1] - w[i - 1][1]];
        let b = [w[i + 1][0] - w[i][0], w[i + 1][1] - w[i][1]];
        let phi = (a[0] * b[1] - a[1] * b[0])
            .atan2(a[0] * b[0] + a[1] * b[1])
            .abs();
        c += 2.0 * r * (0.5 * phi).tan() - r * phi;
    }
    c
}

fn build_path(
    spec: &ScenarioSpec,
    rng: &mut ChaCha8Rng,
) -> Result<(WaypointPath, Vec<[f64; 2]>), SimError> {
    let unit = unit_waypoints(spec.path, rng);
    // The rounded path's length is (scale · polyline) − (corner shortening), the latter
    // independent of the scale: solve for the scale that gives `distance_m`.
    let r = spec.corner_radius_m.unwrap_or(1.0);
    let shortening = if spec.corner_radius_m.is_some() {
        corner_shortening(&unit, r)
    } else {
        0.0
    };
    let scale = (spec.distance_m + shortening) / polyline_length(&unit);
    let waypoints: Vec<[f64; 2]> = unit.iter().map(|p| [p[0] * scale, p[1] * scale]).collect();
    let path = WaypointPath::new(&waypoints, r, spec.speed_mps).map_err(|e| match e {
        SimError::Invalid {
            field: "corner_radius",
            ..
        } => SimError::invalid(
            "distance_m",
            format!(
                "a {} path of {} m has no room for {r} m corners: make distance_m longer or \
                 corner_radius_m smaller",
                spec.path.name(),
                spec.distance_m
            ),
        ),
        other => other,
    })?;
    Ok((path, waypoints))
}

// ---------------------------------------------------------------------------------- geometry

/// The path as points every 10 cm, for clearance tests, and the polyline it rounds.
struct PathGeometry {
    samples: Vec<[f64; 2]>,
    waypoints: Vec<[f64; 2]>,
    closed: bool,
    /// The pose at the end (where an open path's surroundings continue).
    end: [f64; 3],
    /// x_min, x_max, y_min, y_max of the samples.
    bbox: [f64; 4],
    length: f64,
}

impl PathGeometry {
    fn new(path: &WaypointPath, waypoints: &[[f64; 2]], closed: bool) -> Self {
        let length = path.length_m();
        let n = (length / SAMPLE_STEP_M).ceil() as usize;
        let speed = path.speed_mps();
        let samples: Vec<[f64; 2]> = (0..=n)
            .map(|i| {
                let s = (i as f64 * SAMPLE_STEP_M).min(length);
                let p = path.pose(s / speed);
                [p.x, p.y]
            })
            .collect();
        let mut bbox = [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for p in &samples {
            bbox[0] = bbox[0].min(p[0]);
            bbox[1] = bbox[1].max(p[0]);
            bbox[2] = bbox[2].min(p[1]);
            bbox[3] = bbox[3].max(p[1]);
        }
        let e = path.pose(path.duration());
        Self {
            samples,
            waypoints: waypoints.to_vec(),
            closed,
            end: [e.x, e.y, e.yaw],
            bbox,
            length,
        }
    }

    /// Distance from `p` to the path.
    fn clearance(&self, p: [f64; 2]) -> f64 {
        let mut best = f64::INFINITY;
        for q in &self.samples {
            let d = (p[0] - q[0]).hypot(p[1] - q[1]);
            best = best.min(d);
        }
        // The samples are 10 cm apart: the path itself may pass up to 5 cm closer.
        (best - 0.5 * SAMPLE_STEP_M).max(0.0)
    }

    /// Distance from the segment a-b to the path.
    fn segment_clearance(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (len / SAMPLE_STEP_M).ceil().max(1.0) as usize;
        (0..=n)
            .map(|i| {
                let t = i as f64 / n as f64;
                self.clearance([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])])
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// A point `s` metres along the path and `lateral` to its left, with the heading there;
    /// past the end of an open path it goes on straight ahead.
    fn beside(&self, path: &WaypointPath, s: f64, lateral: f64) -> [f64; 2] {
        let (x, y, yaw) = if s <= self.length {
            let p = path.pose(s / path.speed_mps());
            (p.x, p.y, p.yaw)
        } else {
            let extra = s - self.length;
            (
                self.end[0] + extra * self.end[2].cos(),
                self.end[1] + extra * self.end[2].sin(),
                self.end[2],
            )
        };
        [x - lateral * yaw.sin(), y + lateral * yaw.cos()]
    }

    /// The polyline offset by `d` to its left (negative: right) with mitred corners; an open
    /// path's offset is extended `behind` before the start and `ahead` past the end.
    fn offset_polyline(&self, d: f64, behind: f64, ahead: f64) -> Vec<[f64; 2]> {
        let w = &self.waypoints;
        let dirs: Vec<[f64; 2]> = w
            .windows(2)
            .map(|p| {
                let v = [p[1][0] - p[0][0], p[1][1] - p[0][1]];
                let l = v[0].hypot(v[1]);
                [v[0] / l, v[1] / l]
            })
            .collect();
        let normal = |u: [f64; 2]| [-u[1], u[0]];
        let mut out = Vec::with_capacity(w.len());
        let (first, last) = (dirs[0], dirs[dirs.len() - 1]);
        if self.closed {
            // The start is mid-leg (loop) or a straight crossing (figure eight): no corner.
            out.push([
                w[0][0] + d * normal(first)[0],
                w[0][1] + d * normal(first)[1],
            ]);
        } else {
            out.push([
                w[0][0] + d * normal(first)[0] - behind * first[0],
                w[0][1] + d * normal(first)[1] - behind * first[1],
            ]);
        }
        for i in 1..w.len() - 1 {
            let (n0, n1) = (normal(dirs[i - 1]), normal(dirs[i]));
            let denom = 1.0 + n0[0] * n1[0] + n0[1] * n1[1];
            // Mitre, limited to 3 d for sharp corners.
            let m = [(n0[0] + n1[0]) / denom, (n0[1] + n1[1]) / denom];
            let ml = m[0].hypot(m[1]);
            let k = if ml > 3.0 { 3.0 / ml } else { 1.0 };
            out.push([w[i][0] + d * k * m[0], w[i][1] + d * k * m[1]]);
        }
        let wn = w[w.len() - 1];
        if self.closed {
            out.push([wn[0] + d * normal(last)[0], wn[1] + d * normal(last)[1]]);
        } else {
            out.push([
                wn[0] + d * normal(last)[0] + ahead * last[0],
                wn[1] + d * normal(last)[1] + ahead * last[1],
            ]);
        }
        out
    }

    /// The pieces of the polyline that stay at least `min_clearance` from the path (a corridor
    /// wall's offset crosses the path inside tight corners and at a figure eight's crossing),
    /// as maximal straight segments.
    fn clear_segments(&self, line: &[[f64; 2]], min_clearance: f64) -> Vec<([f64; 2], [f64; 2])> {
        const PIECE_M: f64 = 0.2;
        let mut out = Vec::new();
        for p in line.windows(2) {
            let (a, b) = (p[0], p[1]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            if len < 1e-9 {
                continue;
            }
            let n = (len / PIECE_M).ceil() as usize;
            let at = |i: usize| {
                let t = i as f64 / n as f64;
                [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
            };
            let mut run: Option<usize> = None;
            for i in 0..n {
                let ok = self.segment_clearance(at(i), at(i + 1)) >= min_clearance;
                match (ok, run) {
                    (true, None) => run = Some(i),
                    (false, Some(start)) => {
                        out.push((at(start), at(i)));
                        run = None;
                    }
                    _ => {}
                }
            }
            if let Some(start) = run {
                out.push((at(start), at(n)));
            }
        }
        out
    }
}

// ------------------------------------------------------------------------------------ scenes

fn lognormal(median: f64, sigma_ln: f64) -> LogNormal<f64> {
    // Parameters are constants of this module: finite and positive.
    LogNormal::new(median.ln(), sigma_ln).unwrap_or_else(|_| unreachable!())
}

fn side(rng: &mut ChaCha8Rng) -> f64 {
    if rng.gen_bool(0.5) {
        1.0
    } else {
        -1.0
    }
}

/// An axis-aligned rectangle: x_min, x_max, y_min, y_max.
type Rect = [f64; 4];

fn inside(r: &Rect, p: [f64; 2], margin: f64) -> bool {
    p[0] >= r[0] - margin && p[0] <= r[1] + margin && p[1] >= r[2] - margin && p[1] <= r[3] + margin
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    geometry: &'a PathGeometry,
    h: f64,
    scatterers: Vec<Scatterer>,
    walls: Vec<Wall>,
    /// Footprints of the racks, kept clear by later objects.
    racks: Vec<Rect>,
    pillars: Vec<[f64; 2]>,
}

impl Builder<'_> {
    fn wall(&mut self, a: [f64; 2], b: [f64; 2], z_max: f64, reflection: f64) {
        self.walls.push(Wall {
            a,
            b,
            z_min: 0.0,
            z_max,
            reflection,
            opaque: true,
        });
    }

    /// A pillar: two scatterers, about the radar's height and above it.
    fn pillar(&mut self, p: [f64; 2], median_rcs: f64) {
        let rcs = lognormal(median_rcs, 0.35);
        for (lo, hi) in [(-0.3, 0.1), (0.3, 0.9)] {
            let z = (self.h + self.rng.gen_range(lo..hi)).clamp(0.1, 3.0);
            let sigma = rcs.sample(self.rng).clamp(0.3, 10.0);
            self.scatterers.push(Scatterer::new([p[0], p[1], z], sigma));
        }
        self.pillars.push(p);
    }

    /// Whether the segment p-q crosses a wall made so far (or ends within 0.3 m of one).
    fn crosses_wall(&self, p: [f64; 2], q: [f64; 2]) -> bool {
        let cross = |a: [f64; 2], b: [f64; 2]| a[0] * b[1] - a[1] * b[0];
        let d = [q[0] - p[0], q[1] - p[1]];
        self.walls.iter().any(|w| {
            let e = [w.b[0] - w.a[0], w.b[1] - w.a[1]];
            let denom = cross(d, e);
            let ap = [w.a[0] - p[0], w.a[1] - p[1]];
            let near_end = {
                let len2 = e[0] * e[0] + e[1] * e[1];
                let t = (((q[0] - w.a[0]) * e[0] + (q[1] - w.a[1]) * e[1]) / len2).clamp(0.0, 1.0);
                (q[0] - w.a[0] - t * e[0]).hypot(q[1] - w.a[1] - t * e[1]) < 0.3
            };
            if near_end {
                return true;
            }
            if denom.abs() < 1e-12 {
                return false;
            }
            let t = cross(ap, e) / denom;
            let u = cross(ap, d) / denom;
            (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u)
        })
    }

    fn far_from_pillars(&self, p: [f64; 2], min: f64) -> bool {
        self.pillars
            .iter()
            .all(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= min)
    }

    /// Pillars beside the path, one every 2–4 m (on for 10 m past an open path's end), `lateral` (min, max) off it, either side
    /// (`max_left` / `max_right` cap the offset on a side, e.g. inside a wall).
    fn pillars_along(
        &mut self,
        path: &WaypointPath,
        lateral: (f64, f64),
        max_left: f64,
        max_right: f64,
        median_rcs: f64,
    ) {
        let g = self.geometry;
        let end = g.length + if g.closed { 0.0 } else { 10.0 };
        let mut s = self.rng.gen_range(2.0..3.5);
        while s < end {
            let first = side(self.rng);
            let off = self.rng.gen_range(lateral.0..lateral.1);
            for sd in [first, -first] {
                let cap = if sd > 0.0 { max_left } else { max_right };
                let off = off.min(cap);
                if off < lateral.0 {
                    continue;
                }
                let p = g.beside(path, s, sd * off);
                if g.clearance(p) >= PATH_CLEARANCE_M + 0.1 && self.far_from_pillars(p, 1.0) {
                    self.pillar(p, median_rcs);
                    break;
                }
            }
            s += self.rng.gen_range(2.0..4.0);
        }
    }

    /// Wherever fewer than two pillars stand within 8 m and 50° of the heading (a corner that
    /// looks out of the room, the end of the path), add one 3–6 m ahead, within `bounds`.
    fn keep_pillars_in_view(&mut self, path: &WaypointPath, bounds: Option<Rect>, median_rcs: f64) {
        let g = self.geometry;
        let mut s = 0.0;
        while s <= g.length {
            let pose = path.pose(s / path.speed_mps());
            let in_view = |pillars: &[[f64; 2]]| {
                pillars
                    .iter()
                    .filter(|p| {
                        let (dx, dy) = (p[0] - pose.x, p[1] - pose.y);
                        let bearing = wrap_angle(dy.atan2(dx) - pose.yaw);
                        dx.hypot(dy) <= 8.0 && bearing.abs() <= 50f64.to_radians()
                    })
                    .count()
            };
            for _ in 0..40 {
                if in_view(&self.pillars) >= 2 {
                    break;
                }
                let r = self.rng.gen_range(3.0..6.0);
                let b = pose.yaw + self.rng.gen_range(-40f64..40.0).to_radians();
                let p = [pose.x + r * b.cos(), pose.y + r * b.sin()];
                let inside_bounds = bounds.is_none_or(|room| inside(&room, p, -0.5));
                if inside_bounds
                    && !self.crosses_wall([pose.x, pose.y], p)
                    && g.clearance(p) >= PATH_CLEARANCE_M + 0.1
                    && self.far_from_pillars(p, 1.0)
                {
                    self.pillar(p, median_rcs);
                }
            }
            s += 1.0;
        }
    }

    /// Weak fittings (door frames, signs, pipes) just in front of the wall a-b, on its `inward`
    /// side, every `spacing` m.
    fn fittings(
        &mut self,
        a: [f64; 2],
        b: [f64; 2],
        spacing: (f64, f64),
        median_rcs: f64,
        inward: f64,
    ) {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let n = [-u[1] * inward, u[0] * inward];
        let rcs = lognormal(median_rcs, 0.5);
        let mut s = self.rng.gen_range(0.2..spacing.1);
        while s < len {
            let p = [a[0] + u[0] * s + n[0] * 0.02, a[1] + u[1] * s + n[1] * 0.02];
            if self.geometry.clearance(p) >= PATH_CLEARANCE_M {
                let z = (self.h + self.rng.gen_range(-0.5..0.9)).clamp(0.1, 2.8);
                let sigma = rcs.sample(self.rng).clamp(0.03, 8.0);
                self.scatterers.push(Scatterer::new([p[0], p[1], z], sigma));
            }
            s += self.rng.gen_range(spacing.0..spacing.1);
        }
    }

    /// Walls following the path `offset` to its left (negative: right), cut back wherever they
    /// would come closer than `0.9 |offset|`; returns the segments made.
    fn walls_along(
        &mut self,
        offset: f64,
        reflection: f64,
        behind: f64,
        ahead: f64,
    ) -> Vec<([f64; 2], [f64; 2])> {
        let line = self.geometry.offset_polyline(offset, behind, ahead);
        let segments = self
            .geometry
            .clear_segments(&line, (0.9 * offset.abs()).max(PATH_CLEARANCE_M));
        for &(a, b) in &segments {
            if (b[0] - a[0]).hypot(b[1] - a[1]) > 0.05 {
                self.wall(a, b, 3.0, reflection);
            }
        }
        segments
    }

    /// A shelving rack on the footprint `r` (long axis along x when `along_x`), `height` tall.
    fn rack(&mut self, r: Rect, along_x: bool, height: f64) {
        let (x0, x1, y0, y1) = (r[0], r[1], r[2], r[3]);
        let corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
        for i in 0..4 {
            self.wall(corners[i], corners[(i + 1) % 4], height, -0.3);
        }
        let upright_rcs = lognormal(0.8, 0.4);
        let goods_rcs = lognormal(1.0, 0.6);
        // The two long faces: (start, end, outward normal).
        let faces: [([f64; 2], [f64; 2], [f64; 2]); 2] = if along_x {
            [
                ([x0, y0], [x1, y0], [0.0, -1.0]),
                ([x0, y1], [x1, y1], [0.0, 1.0]),
            ]
        } else {
            [
                ([x0, y0], [x0, y1], [-1.0, 0.0]),
                ([x1, y0], [x1, y1], [1.0, 0.0]),
            ]
        };
        let levels: Vec<f64> = [0.3, 0.9, 1.5, 2.1, 2.7]
            .into_iter()
            .filter(|z| *z < height)
            .collect();
        for (a, b, n) in faces {
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
            let bays = (len / 1.3).ceil().max(1.0) as usize;
            let bay = len / bays as f64;
            for k in 0..=bays {
                let s = k as f64 * bay;
                let p = [a[0] + u[0] * s + n[0] * 0.01, a[1] + u[1] * s + n[1] * 0.01];
                for &z in &levels {
                    let sigma = upright_rcs.sample(self.rng).clamp(0.1, 5.0);
                    self.scatterers.push(Scatterer::new([p[0], p[1], z], sigma));
                }
            }
            for k in 0..bays {
                for pair in levels.windows(2) {
                    if self.rng.gen_bool(0.4) {
                        continue; // an empty shelf
                    }
                    for _ in 0..self.rng.gen_range(1..=2) {
                        let s = k as f64 * bay + self.rng.gen_range(0.15..bay - 0.15);
                        let out = self.rng.gen_range(0.02..0.12);
                        let z = self.rng.gen_range(pair[0] + 0.1..pair[1] - 0.05);
                        let sigma = goods_rcs.sample(self.rng).clamp(0.05, 10.0);
                        self.scatterers.push(Scatterer::new(
                            [
                                a[0] + u[0] * s + n[0] * out,
                                a[1] + u[1] * s + n[1] * out,
                                z,
                            ],
                            sigma,
                        ));
                    }
                }
            }
        }
        self.racks.push(r);
    }

    fn clear_of_racks(&self, p: [f64; 2], margin: f64) -> bool {
        self.racks.iter().all(|r| !inside(r, p, margin))
    }

    /// A rectangle's clearance from the path, and whether the path runs through it.
    fn rect_clear(&self, r: &Rect, min: f64) -> bool {
        let g = self.geometry;
        let c = [[r[0], r[2]], [r[1], r[2]], [r[1], r[3]], [r[0], r[3]]];
        (0..4).all(|i| g.segment_clearance(c[i], c[(i + 1) % 4]) >= min)
            && g.samples.iter().all(|p| !inside(r, *p, 0.0))
    }
}

fn build_scene(
    spec: &ScenarioSpec,
    path: &WaypointPath,
    geometry: &PathGeometry,
    rng: &mut ChaCha8Rng,
) -> Result<Scene, SimError> {
    let mut b = Builder {
        rng,
        geometry,
        h: spec.radar_height_m,
        scatterers: Vec::new(),
        walls: Vec::new(),
        racks: Vec::new(),
        pillars: Vec::new(),
    };
    let mut floor = None;
    let mut room_bounds: Option<Rect> = None;
    match spec.layout {
        Layout::Sparse => {
            b.pillars_along(path, (1.0, 3.0), f64::INFINITY, f64::INFINITY, 2.0);
            // A few further away.
            let [x0, x1, y0, y1] = geometry.bbox;
            let extra = b.rng.gen_range(2..=4);
            let mut placed = 0;
            for _ in 0..100 {
                if placed >= extra {
                    break;
                }
                let p = [
                    b.rng.gen_range(x0 - 4.0..x1 + 6.0),
                    b.rng.gen_range(y0 - 4.0..y1 + 4.0),
                ];
                if geometry.clearance(p) >= 2.0 && b.far_from_pillars(p, 1.5) {
                    b.pillar(p, 2.0);
                    placed += 1;
                }
            }
            b.keep_pillars_in_view(path, None, 2.0);
        }
        Layout::Dense => {
            let [x0, x1, y0, y1] = geometry.bbox;
            let ahead = if geometry.closed { 2.0 } else { 3.0 };
            let room: Rect = [
                x0 - b.rng.gen_range(2.0..4.0),
                x1 + b.rng.gen_range(ahead..ahead + 4.0),
                y0 - b.rng.gen_range(2.0..4.0),
                y1 + b.rng.gen_range(2.0..4.0),
            ];
            let c = [
                [room[0], room[2]],
                [room[1], room[2]],
                [room[1], room[3]],
                [room[0], room[3]],
            ];
            for i in 0..4 {
                let (p, q) = (c[i], c[(i + 1) % 4]);
                b.wall(p, q, 3.0, -0.5);
                // The corners run counter-clockwise: inward is to the left.
                b.fittings(p, q, (1.2, 3.0), 0.6, 1.0);
            }
            let area = (room[1] - room[0]) * (room[3] - room[2]);
            let target = ((area / 14.0).round() as usize).clamp(1, 12);
            for _ in 0..300 {
                if b.racks.len() >= target {
                    break;
                }
                let along_x = b.rng.gen_bool(0.5);
                let len = b.rng.gen_range(2.0..5.0);
                let depth = b.rng.gen_range(0.6..1.0);
                let (hx, hy) = if along_x {
                    (0.5 * len, 0.5 * depth)
                } else {
                    (0.5 * depth, 0.5 * len)
                };
                let (lo_x, hi_x) = (room[0] + hx + 0.4, room[1] - hx - 0.4);
                let (lo_y, hi_y) = (room[2] + hy + 0.4, room[3] - hy - 0.4);
                if lo_x >= hi_x || lo_y >= hi_y {
                    continue;
                }
                let cx = b.rng.gen_range(lo_x..hi_x);
                let cy = b.rng.gen_range(lo_y..hi_y);
                let r: Rect = [cx - hx, cx + hx, cy - hy, cy + hy];
                let apart = b.racks.iter().all(|o| {
                    r[0] > o[1] + 1.0 || r[1] < o[0] - 1.0 || r[2] > o[3] + 1.0 || r[3] < o[2] - 1.0
                });
                if apart && b.rect_clear(&r, 1.0) {
                    let height = b.rng.gen_range(1.8..3.0);
                    b.rack(r, along_x, height);
                }
            }
            // Clutter: boxes, bins, chairs.
            let objects = ((area * 0.08).round() as usize).clamp(4, 40);
            let rcs = lognormal(0.5, 0.7);
            let mut placed = 0;
            for _ in 0..20 * objects {
                if placed >= objects {
                    break;
                }
                let p = [
                    b.rng.gen_range(room[0] + 0.3..room[1] - 0.3),
                    b.rng.gen_range(room[2] + 0.3..room[3] - 0.3),
                ];
                if geometry.clearance(p) < PATH_CLEARANCE_M + 0.3 || !b.clear_of_racks(p, 0.3) {
                    continue;
                }
                for _ in 0..b.rng.gen_range(1..=3) {
                    let q = [
                        p[0] + b.rng.gen_range(-0.25..0.25),
                        p[1] + b.rng.gen_range(-0.25..0.25),
                    ];
                    let z = b.rng.gen_range(0.1..1.2);
                    let sigma = rcs.sample(b.rng).clamp(0.02, 5.0);
                    b.scatterers.push(Scatterer::new([q[0], q[1], z], sigma));
                }
                placed += 1;
            }
        }
        Layout::Corridor => {
            let left = b.rng.gen_range(1.0..1.6);
            let right = b.rng.gen_range(1.0..1.6);
            // Open paths: the corridor goes on 22 m past the end, beyond both radars' range, so
            // its end is no landmark either.
            for (offset, inward) in [(left, -1.0), (-right, 1.0)] {
                let segments = b.walls_along(offset, -0.5, 2.0, 22.0);
                // A rough surface: weak scatterers all alike, on average 5 cm apart.
                for (p, q) in segments {
                    let len = (q[0] - p[0]).hypot(q[1] - p[1]);
                    let u = [(q[0] - p[0]) / len, (q[1] - p[1]) / len];
                    // Inward: towards the path (left walls face right).
                    let n = [-u[1] * inward, u[0] * inward];
                    let count = (len / 0.05).round() as usize;
                    for _ in 0..count {
                        let s = b.rng.gen_range(0.0..len);
                        let z = (b.h + b.rng.gen_range(-0.5..0.5)).max(0.05);
                        b.scatterers.push(Scatterer::new(
                            [
                                p[0] + u[0] * s + n[0] * 0.02,
                                p[1] + u[1] * s + n[1] * 0.02,
                                z,
                            ],
                            0.005,
                        ));
                    }
                }
            }
        }
        Layout::Ghosts => {
            let mut caps = [f64::INFINITY, f64::INFINITY];
            if geometry.closed {
                // A metal room 1.2-2.2 m around the path (a figure eight's offset would cross
                // itself), fittings on its walls.
                let [x0, x1, y0, y1] = geometry.bbox;
                let room: Rect = [
                    x0 - b.rng.gen_range(1.2..2.2),
                    x1 + b.rng.gen_range(1.2..2.2),
                    y0 - b.rng.gen_range(1.2..2.2),
                    y1 + b.rng.gen_range(1.2..2.2),
                ];
                let c = [
                    [room[0], room[2]],
                    [room[1], room[2]],
                    [room[1], room[3]],
                    [room[0], room[3]],
                ];
                for i in 0..4 {
                    let (p, q) = (c[i], c[(i + 1) % 4]);
                    b.wall(p, q, 3.0, -0.9);
                    b.fittings(p, q, (1.5, 3.0), 1.2, 1.0);
                }
                room_bounds = Some(room);
            } else {
                let both = b.rng.gen_bool(0.6);
                let first = side(b.rng);
                for (k, sd) in [first, -first].into_iter().enumerate() {
                    if k == 1 && !both {
                        break;
                    }
                    let offset = b.rng.gen_range(1.2..2.2);
                    let segments = b.walls_along(sd * offset, -0.9, 3.0, 8.0);
                    for (p, q) in segments {
                        b.fittings(p, q, (1.5, 3.0), 1.2, -sd);
                    }
                    caps[usize::from(sd < 0.0)] = offset - 0.45;
                }
                // A metal wall across the way, a few metres past the end.
                let e = geometry.end;
                let d = geometry.length + b.rng.gen_range(3.0..6.0);
                let c = geometry.beside(path, d, 0.0);
                let n = [-e[2].sin(), e[2].cos()];
                let half = 3.0;
                b.wall(
                    [c[0] - half * n[0], c[1] - half * n[1]],
                    [c[0] + half * n[0], c[1] + half * n[1]],
                    3.0,
                    -0.9,
                );
            }
            b.pillars_along(path, (1.0, 3.0), caps[0], caps[1], 3.0);
            if let Some(room) = room_bounds {
                b.pillars.retain(|p| inside(&room, *p, -0.5));
                // Inside the metal room only.
                b.scatterers
                    .retain(|p| inside(&room, [p.position[0], p.position[1]], -0.01));
            }
            b.keep_pillars_in_view(path, room_bounds, 3.0);
            floor = Some(-0.6);
        }
    }
    let scene = Scene::new(b.scatterers, b.walls)?;
    match floor {
        Some(r) => scene.with_floor(0.0, r),
        None => Ok(scene),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use egoradar_types::frames::wrap_angle;

    fn spec(layout: Layout, path: PathShape, seed: u64) -> ScenarioSpec {
        ScenarioSpec {
            layout,
            path,
            speed_mps: 1.0,
            distance_m: path.default_distance_m(),
            corner_radius_m: path.default_corner_radius_m(),
            radar_height_m: 0.7,
            seed,
        }
    }

    #[test]
    fn every_path_has_its_length_and_starts_at_the_origin_heading_x() {
        for shape in PathShape::ALL {
            for seed in 1..=6 {
                let s = spec(Layout::Sparse, shape, seed).build().unwrap();
                assert!(
                    (s.path.length_m() - shape.default_distance_m()).abs() < 1e-6,
                    "{shape:?} seed {seed}: {} m",
                    s.path.length_m()
                );
                let p = s.path.pose(0.0);
                assert!(p.x.abs() < 1e-12 && p.y.abs() < 1e-12 && p.yaw.abs() < 1e-12);
            }
        }
    }

    #[test]
    fn loops_and_figure_eights_return_to_the_start_pose() {
        for shape in [PathShape::Loop, PathShape::FigureEight] {
            for seed in 1..=6 {
                let s = spec(Layout::Dense, shape, seed).build().unwrap();
                let end = s.path.pose(s.path.duration());
                assert!(
                    end.x.hypot(end.y) < 1e-9 && wrap_angle(end.yaw).abs() < 1e-9,
                    "{shape:?} seed {seed} ends at {end:?}"
                );
                // It did go somewhere: half-way it is metres from the start.
                let mid = s.path.pose(0.5 * s.path.duration());
                assert!(mid.x.hypot(mid.y) > 1.0 || shape == PathShape::FigureEight);
            }
        }
        // An open path does not.
        let s = spec(Layout::Dense, PathShape::SCurve, 1).build().unwrap();
        let end = s.path.pose(s.path.duration());
        assert!(end.x > 8.0);
    }

    #[test]
    fn the_largest_yaw_rate_is_speed_over_corner_radius_and_the_turns_add_up() {
        // 4 km/h with 1 m corners: 63.7 deg/s.
        let mut sp = spec(Layout::Dense, PathShape::Loop, 3);
        sp.speed_mps = 4.0 / 3.6;
        let s = sp.build().unwrap();
        let expected = (4.0 / 3.6f64).to_degrees();
        assert!((s.max_yaw_rate_rps().to_degrees() - expected).abs() < 1e-9);
        let dt = 0.01;
        let n = (s.path.duration() / dt) as usize;
        let rates: Vec<f64> = (0..n)
            .map(|i| s.path.velocity(i as f64 * dt).yaw_rate_rps)
            .collect();
        let max = rates.iter().fold(0.0f64, |m, r| m.max(r.abs()));
        assert!((max.to_degrees() - expected).abs() < 1e-6, "{max}");
        // Integrated over the loop, the yaw rate makes one full turn.
        let total: f64 = rates.iter().sum::<f64>() * dt;
        assert!(
            (total.abs() - std::f64::consts::TAU).abs() < 0.05,
            "{total}"
        );
        // A straight path never turns.
        let st = spec(Layout::Dense, PathShape::Straight, 3).build().unwrap();
        assert_eq!(st.max_yaw_rate_rps(), 0.0);
        assert_eq!(st.path.velocity(1.0).yaw_rate_rps, 0.0);
    }

    #[test]
    fn seeds_make_other_rooms_and_paths_and_the_same_seed_the_same() {
        for layout in Layout::ALL {
            let a = spec(layout, PathShape::Loop, 1).build().unwrap();
            let a2 = spec(layout, PathShape::Loop, 1).build().unwrap();
            let b = spec(layout, PathShape::Loop, 2).build().unwrap();
            assert_eq!(a.scene.scatterers(), a2.scene.scatterers());
            assert_eq!(a.waypoints, a2.waypoints);
            assert_ne!(a.scene.scatterers(), b.scene.scatterers(), "{layout:?}");
        }
        // Paths vary too: six seeds give at least four different loops and S-curves.
        for shape in [PathShape::Loop, PathShape::SCurve] {
            let mut corners: Vec<[f64; 2]> = (1..=6)
                .map(|seed| spec(Layout::Sparse, shape, seed).build().unwrap().waypoints[2])
                .collect();
            corners.sort_by(|p, q| p[0].total_cmp(&q[0]).then(p[1].total_cmp(&q[1])));
            corners.dedup_by(|p, q| (p[0] - q[0]).hypot(p[1] - q[1]) < 1e-3);
            assert!(corners.len() >= 4, "{shape:?}: {corners:?}");
        }
    }

    #[test]
    fn nothing_stands_on_the_path_and_a_corridor_is_empty_in_the_middle() {
        for layout in Layout::ALL {
            for shape in PathShape::ALL {
                if (layout, shape) == (Layout::Corridor, PathShape::FigureEight) {
                    continue; // refused
                }
                for seed in 1..=3 {
                    let sp = spec(layout, shape, seed);
                    let s = sp.build().unwrap();
                    let g = PathGeometry::new(&s.path, &s.waypoints, shape.is_closed());
                    let nearest = s
                        .scene
                        .scatterers()
                        .iter()
                        .map(|p| g.clearance([p.position[0], p.position[1]]))
                        .fold(f64::INFINITY, f64::min);
                    let min = if layout == Layout::Corridor {
                        0.85
                    } else {
                        PATH_CLEARANCE_M
                    };
                    assert!(
                        nearest >= min - 1e-9,
                        "{layout:?} {shape:?} {seed}: {nearest}"
                    );
                    for w in s.scene.walls() {
                        let c = g.segment_clearance(w.a, w.b);
                        assert!(
                            c >= PATH_CLEARANCE_M - 1e-9,
                            "{layout:?} {shape:?}: wall {w:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_corridor_has_no_landmark_only_walls_alike_along_it() {
        let s = spec(Layout::Corridor, PathShape::Straight, 4)
            .build()
            .unwrap();
        let sc = s.scene.scatterers();
        assert!(sc.len() > 1000);
        // All alike, all on the two walls (|y| 1.0..1.6 m, 2 cm inside), none in between.
        assert!(sc.iter().all(|p| p.rcs_m2 == sc[0].rcs_m2));
        assert!(sc
            .iter()
            .all(|p| (0.95..1.6).contains(&p.position[1].abs())));
        let left = sc.iter().filter(|p| p.position[1] > 0.0).count();
        assert!(left > 300 && sc.len() - left > 300);
        // Evenly spread along the axis: every metre of the first 30 m of the left wall holds
        // about 20 of them.
        for m in 0..30 {
            let x = -2.0 + m as f64;
            let n = sc
                .iter()
                .filter(|p| p.position[1] > 0.0 && (x..x + 1.0).contains(&p.position[0]))
                .count();
            assert!((6..=36).contains(&n), "{n} at x = {x}");
        }
        // Two long straight walls, and no wall across the way.
        assert_eq!(s.scene.walls().len(), 2);
        assert!(s
            .scene
            .walls()
            .iter()
            .all(|w| (w.a[1] - w.b[1]).abs() < 1e-9));
    }

    #[test]
    fn ghost_walls_are_metal_and_the_floor_reflects() {
        for seed in 1..=4 {
            let s = spec(Layout::Ghosts, PathShape::Straight, seed)
                .build()
                .unwrap();
            assert!(s.scene.walls().len() >= 2);
            assert!(s.scene.walls().iter().all(|w| w.reflection <= -0.85));
            assert!(s.scene.floor().is_some_and(|f| f.reflection <= -0.5));
            // Nothing stands behind a side wall (y = ±offset along the straight).
            for w in s
                .scene
                .walls()
                .iter()
                .filter(|w| (w.a[1] - w.b[1]).abs() < 1e-9)
            {
                let y = w.a[1];
                assert!(s
                    .scene
                    .scatterers()
                    .iter()
                    .filter(|p| p.position[1] * y > 0.0)
                    .all(|p| p.position[1].abs() <= y.abs()));
            }
        }
    }

    #[test]
    fn dense_rooms_have_racks_and_clutter_and_sparse_ones_a_few_pillars() {
        for seed in 1..=6 {
            let d = spec(Layout::Dense, PathShape::Loop, seed).build().unwrap();
            assert!(
                d.scene.walls().len() >= 8,
                "seed {seed}: {} walls",
                d.scene.walls().len()
            );
            assert!(d.scene.scatterers().len() > 150);
            let s = spec(Layout::Sparse, PathShape::Straight, seed)
                .build()
                .unwrap();
            assert!(s.scene.walls().is_empty());
            let n = s.scene.scatterers().len();
            assert!((6..=30).contains(&n), "seed {seed}: {n} scatterers");
        }
    }

    #[test]
    fn bad_values_are_refused_by_field() {
        let field = |sp: ScenarioSpec| match sp.build() {
            Err(SimError::Invalid { field, .. }) => field,
            other => panic!("expected a refusal, got {other:?}"),
        };
        let base = spec(Layout::Dense, PathShape::Loop, 1);
        assert_eq!(
            field(ScenarioSpec {
                speed_mps: f64::NAN,
                ..base
            }),
            "speed_kmh"
        );
        assert_eq!(
            field(ScenarioSpec {
                distance_m: -3.0,
                ..base
            }),
            "distance_m"
        );
        assert_eq!(
            field(ScenarioSpec {
                corner_radius_m: None,
                ..base
            }),
            "corner_radius_m"
        );
        assert_eq!(
            field(ScenarioSpec {
                corner_radius_m: Some(0.0),
                ..base
            }),
            "corner_radius_m"
        );
        // 8 km/h on 0.5 m corners: 127 deg/s.
        assert_eq!(
            field(ScenarioSpec {
                speed_mps: 8.0 / 3.6,
                corner_radius_m: Some(0.5),
                ..base
            }),
            "corner_radius_m"
        );
        // A 5 m loop has no room for 2 m corners.
        assert_eq!(
            field(ScenarioSpec {
                distance_m: 5.0,
                corner_radius_m: Some(2.0),
                ..base
            }),
            "distance_m"
        );
        let straight = spec(Layout::Dense, PathShape::Straight, 1);
        assert_eq!(
            field(ScenarioSpec {
                corner_radius_m: Some(1.0),
                ..straight
            }),
            "corner_radius_m"
        );
        assert_eq!(
            field(ScenarioSpec {
                radar_height_m: -1.0,
                ..base
            }),
            "mount_height_m"
        );
        let eight = spec(Layout::Corridor, PathShape::FigureEight, 1);
        assert_eq!(field(eight), "path");
    }
}
