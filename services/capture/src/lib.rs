//! egoradar capture: a physically grounded TDM-MIMO FMCW radar simulator that writes raw
//! ADC cubes (`[chirp][rx][sample]` of [`ComplexI16`]), the two seed scenes with their
//! trajectories, and ground truth.
//!
//! * [`signal`]: the signal model, its sign conventions and the formulas for the range,
//!   Doppler and angle bins the DSP must expect.
//! * [`scene`]: point scatterers and reflecting, occluding walls; multipath by the image
//!   method.
//! * [`trajectory`]: [`Trajectory`] with [`Stationary`], [`StraightLine`], [`WaypointPath`].
//! * [`scenes`]: the `pillars` corridor (seed 000) and the `warehouse` flights (seed 001).
//! * [`scenario`]: the scenario suite (`scene = "scenario"`): sparse, dense, corridor and
//!   ghost layouts around straight, S-curve, loop and figure-eight paths, a room per seed.
//!
//! * [`ti_cfg`]: TI mmWave SDK `.cfg` files into a [`RadarConfig`].
//! * [`dca1000`]: DCA1000 raw `.bin` captures (xWR14xx/16xx/18xx layouts), reader and writer.
//! * [`dca1000_udp`]: the DCA1000's raw UDP data stream: packet parser, frame reassembler,
//!   blocking receiver.
//! * [`dca1000_export`]: a simulated run written as a TI capture (`adc_data.bin`, the
//!   mmWave SDK `.cfg`, `radar.toml`, `groundtruth.tum`).
//!
//! [`Simulator`] ties a radar, a scene and a trajectory together; it renders any frame
//! independently of the others (deterministic per seed and frame), so frames can be made
//! in any order or in parallel. No IPC here.

pub mod dca1000;
pub mod dca1000_export;
pub mod dca1000_udp;
pub mod phasor;
pub mod scenario;
pub mod scene;
pub mod scenes;
pub mod signal;
pub mod source;
pub mod ti_cfg;
pub mod ti_uart;
pub mod trajectory;

#[cfg(test)]
mod tests;

use egoradar_types::config::{ConfigError, RadarConfig};
use egoradar_types::frames::TumPose;
use egoradar_types::msg::{ComplexI16, GroundTruthPose};

pub use scenario::{Layout, PathShape, Scenario, ScenarioSpec};
pub use scene::{Floor, PathKind, Scatterer, Scene, Wall};
pub use signal::{FrameStats, RenderOptions};
pub use trajectory::{BodyVelocity, Stationary, StraightLine, Trajectory, WaypointPath};

use signal::SignalModel;

/// A refused configuration or request, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("simulation field `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error(transparent)]
    Radar(#[from] ConfigError),
    #[error("frame {frame} is outside the run of {frames} frames")]
    FrameOutOfRange { frame: usize, frames: usize },
    #[error("output buffer `out` holds {got} samples, the cube needs {expected}")]
    BufferSize { expected: usize, got: usize },
}

impl SimError {
    pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> Self {
        SimError::Invalid {
            field,
            reason: reason.into(),
        }
    }
}

/// Which scene to simulate: a seed scene, or one of the scenario suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    Pillars,
    Warehouse,
    /// The scenario suite ([`scenario`]): `layout`, `path`, `speed_kmh`, `distance_m`,
    /// `corner_radius_m`; the room and the path follow `seed`.
    Scenario,
}

fn default_true() -> bool {
    true
}

/// One `[capture]` section of a launch file, minus `source`, `radar` and `pacing`, which the
/// service strips first.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    /// `"pillars"`, `"warehouse"` or `"scenario"`.
    pub scene: SceneKind,
    /// Pillars: wheelchair speed, km/h (default 1). Scenario: platform speed (default 3).
    #[serde(default)]
    pub speed_kmh: Option<f64>,
    /// Pillars: length of the straight drive, m (default 10). Scenario: path length (default
    /// 12 m straight and S-curve, 30 m loop, 20 m figure eight).
    #[serde(default)]
    pub distance_m: Option<f64>,
    /// Warehouse: flight 1, 2 or 3 (default 1).
    #[serde(default)]
    pub flight: Option<u32>,
    /// Scenario: `sparse`, `dense` (default), `corridor` or `ghosts`.
    #[serde(default)]
    pub layout: Option<scenario::Layout>,
    /// Scenario: `straight` (default), `s_curve`, `loop` or `figure_eight`.
    #[serde(default)]
    pub path: Option<scenario::PathShape>,
    /// Scenario: radius of the path's corners, m (default 1; none on a straight path). The
    /// fastest turn is `speed / corner_radius`.
    #[serde(default)]
    pub corner_radius_m: Option<f64>,
    /// Any scene: the radar's height above the floor, m, instead of the preset's mount height
    /// (e.g. an IWR1443 on a ground platform at 0.5 m instead of a drone at 1.5 m).
    #[serde(default)]
    pub mount_height_m: Option<f64>,
    #[serde(default = "default_true")]
    pub ghosts: bool,
    #[serde(default = "default_true")]
    pub noise: bool,
    #[serde(default)]
    pub seed: u64,
    /// Cut the run short (tests).
    #[serde(default)]
    pub max_frames: Option<usize>,
}

impl SimulationConfig {
    /// The pillar corridor at `speed_kmh`, default everything else.
    pub fn pillars(speed_kmh: f64) -> Self {
        Self {
            scene: SceneKind::Pillars,
            speed_kmh: Some(speed_kmh),
            distance_m: None,
            flight: None,
            layout: None,
            path: None,
            corner_radius_m: None,
            mount_height_m: None,
            ghosts: true,
            noise: true,
            seed: 0,
            max_frames: None,
        }
    }

    /// Warehouse flight `flight`, default everything else.
    pub fn warehouse(flight: u32) -> Self {
        Self {
            scene: SceneKind::Warehouse,
            flight: Some(flight),
            speed_kmh: None,
            distance_m: None,
            layout: None,
            path: None,
            corner_radius_m: None,
            mount_height_m: None,
            ghosts: true,
            noise: true,
            seed: 0,
            max_frames: None,
        }
    }

    /// A scenario of the suite with its default speed, length and corners.
    pub fn scenario(layout: scenario::Layout, path: scenario::PathShape, seed: u64) -> Self {
        Self {
            scene: SceneKind::Scenario,
            speed_kmh: None,
            distance_m: None,
            flight: None,
            layout: Some(layout),
            path: Some(path),
            corner_radius_m: None,
            mount_height_m: None,
            ghosts: true,
            noise: true,
            seed,
            max_frames: None,
        }
    }
}

/// Default wheelchair speed, km/h (seed 000's slow run).
pub const DEFAULT_SPEED_KMH: f64 = 1.0;
/// Default wheelchair drive, m.
pub const DEFAULT_DISTANCE_M: f64 = 10.0;
/// Longest wheelchair drive accepted, m.
pub const MAX_DISTANCE_M: f64 = 1000.0;
/// Scatterers a scenario's radar must see in its first frame.
pub const MIN_VISIBLE_SCENARIO: usize = 3;

/// A radar, a scene and a trajectory: renders frames and gives ground truth.
#[derive(Debug)]
pub struct Simulator {
    radar: RadarConfig,
    model: SignalModel,
    scene: Scene,
    trajectory: Box<dyn Trajectory>,
    options: RenderOptions,
    frame_count: usize,
}

impl Simulator {
    /// A seed scenario. Refuses bad values naming the field: a speed above the radar's
    /// unambiguous velocity, an unknown flight, a negative or NaN distance, options of the
    /// other scene, a scene of which the radar sees nothing at the start.
    pub fn new(mut radar: RadarConfig, sim: &SimulationConfig) -> Result<Self, SimError> {
        if let Some(h) = sim.mount_height_m {
            if !(h.is_finite() && (0.05..=10.0).contains(&h)) {
                return Err(SimError::invalid(
                    "mount_height_m",
                    format!("the radar must be 0.05 to 10 m above the floor, got {h}"),
                ));
            }
            radar.mount.height_m = h;
        }
        // Fail early on a radar the signal model refuses.
        SignalModel::new(&radar)?;
        if sim.scene != SceneKind::Scenario {
            for (field, given) in [
                ("layout", sim.layout.is_some()),
                ("path", sim.path.is_some()),
                ("corner_radius_m", sim.corner_radius_m.is_some()),
            ] {
                if given {
                    return Err(SimError::invalid(
                        field,
                        "only scene = \"scenario\" has layouts, paths and corner radii",
                    ));
                }
            }
        }
        let sim_kind = sim.scene;
        let rate = radar.frame_rate_hz;
        let options = RenderOptions {
            ghosts: sim.ghosts,
            noise: sim.noise,
            seed: sim.seed,
        };
        let (scene, trajectory, frames, speed, speed_field): (
            Scene,
            Box<dyn Trajectory>,
            usize,
            f64,
            &'static str,
        ) = match sim.scene {
            SceneKind::Pillars => {
                if sim.flight.is_some() {
                    return Err(SimError::invalid(
                        "flight",
                        "only the warehouse scene has flights",
                    ));
                }
                let speed_kmh = sim.speed_kmh.unwrap_or(DEFAULT_SPEED_KMH);
                if !(speed_kmh.is_finite() && speed_kmh > 0.0) {
                    return Err(SimError::invalid(
                        "speed_kmh",
                        format!("must be positive and finite, got {speed_kmh}"),
                    ));
                }
                let distance = sim.distance_m.unwrap_or(DEFAULT_DISTANCE_M);
                if !(distance.is_finite() && distance > 0.0 && distance <= MAX_DISTANCE_M) {
                    return Err(SimError::invalid(
                        "distance_m",
                        format!("must be in (0, {MAX_DISTANCE_M}] m, got {distance}"),
                    ));
                }
                let speed = speed_kmh / 3.6;
                let duration = distance / speed;
                let frames = (duration * rate).round() as usize;
                if frames == 0 {
                    return Err(SimError::invalid(
                        "distance_m",
                        format!(
                            "{distance} m at {speed_kmh} km/h take {duration:.4} s, less than one frame at {rate} Hz"
                        ),
                    ));
                }
                let line = StraightLine::new(egoradar_types::Se2::IDENTITY, speed, 0.0, duration)?;
                let scene = scenes::pillars_scene(distance, radar.mount.height_m)?;
                (scene, Box::new(line), frames, speed, "speed_kmh")
            }
            SceneKind::Warehouse => {
                if sim.speed_kmh.is_some() {
                    return Err(SimError::invalid(
                        "speed_kmh",
                        "the warehouse flights have their own speed; speed_kmh is for pillars",
                    ));
                }
                if sim.distance_m.is_some() {
                    return Err(SimError::invalid(
                        "distance_m",
                        "the warehouse flights have their own length; distance_m is for pillars",
                    ));
                }
                let flight = sim.flight.unwrap_or(1);
                let path = scenes::warehouse_flight(flight)?;
                let seed_frames = scenes::FLIGHT_FRAMES[(flight - 1) as usize];
                let frames =
                    ((seed_frames as f64 / scenes::FLIGHT_FRAME_RATE_HZ) * rate).round() as usize;
                let speed = path.speed_mps();
                (
                    scenes::warehouse_scene()?,
                    Box::new(path),
                    frames.max(1),
                    speed,
                    "flight",
                )
            }
            SceneKind::Scenario => {
                if sim.flight.is_some() {
                    return Err(SimError::invalid(
                        "flight",
                        "only the warehouse scene has flights",
                    ));
                }
                let shape = sim.path.unwrap_or(scenario::PathShape::Straight);
                let corner_radius_m = match shape {
                    scenario::PathShape::Straight => sim.corner_radius_m,
                    other => sim.corner_radius_m.or(other.default_corner_radius_m()),
                };
                let spec = ScenarioSpec {
                    layout: sim.layout.unwrap_or(scenario::Layout::Dense),
                    path: shape,
                    speed_mps: sim
                        .speed_kmh
                        .unwrap_or(scenario::DEFAULT_SCENARIO_SPEED_KMH)
                        / 3.6,
                    distance_m: sim.distance_m.unwrap_or(shape.default_distance_m()),
                    corner_radius_m,
                    radar_height_m: radar.mount.height_m,
                    seed: sim.seed,
                };
                let made = spec.build()?;
                // The last frame at the end of the path (a loop's back at its start).
                let frames = (made.path.duration() * rate).round() as usize + 1;
                (
                    made.scene,
                    Box::new(made.path),
                    frames,
                    spec.speed_mps,
                    "speed_kmh",
                )
            }
        };
        let v_max = radar.max_velocity_mps();
        if speed > v_max {
            return Err(SimError::invalid(
                speed_field,
                format!(
                    "the platform speed of {speed:.3} m/s ({:.2} km/h) exceeds the radar's unambiguous velocity of ±{v_max:.3} m/s",
                    speed * 3.6
                ),
            ));
        }
        let frames = match sim.max_frames {
            Some(0) => {
                return Err(SimError::invalid(
                    "max_frames",
                    "must be at least 1 when given",
                ))
            }
            Some(m) => m.min(frames),
            None => frames,
        };
        let sim = Self::from_parts(radar, scene, trajectory, frames, options)?;
        let visible = sim
            .model
            .frame_path_count(&sim.scene, sim.trajectory.as_ref(), 0);
        // A scenario is for odometry: it needs a few things in view, not one.
        let needed = if sim_kind == SceneKind::Scenario {
            MIN_VISIBLE_SCENARIO
        } else {
            1
        };
        if visible < needed {
            return Err(SimError::invalid(
                "scene",
                format!(
                    "the radar sees {visible} scatterers of the {:?} scene at the start, fewer than {needed} (field of view, {:.1} m unambiguous range)",
                    sim_kind,
                    sim.radar.max_unambiguous_range_m()
                ),
            ));
        }
        tracing::debug!(
            scatterers = sim.scene.scatterers().len(),
            walls = sim.scene.walls().len(),
            frames = sim.frame_count,
            "simulator ready"
        );
        Ok(sim)
    }

    /// A hand-made scenario (tests, studies): any scene, any trajectory, `frame_count` frames.
    pub fn from_parts(
        radar: RadarConfig,
        scene: Scene,
        trajectory: Box<dyn Trajectory>,
        frame_count: usize,
        options: RenderOptions,
    ) -> Result<Self, SimError> {
        let model = SignalModel::new(&radar)?;
        if frame_count == 0 {
            return Err(SimError::invalid("frame_count", "must be at least 1"));
        }
        Ok(Self {
            radar,
            model,
            scene,
            trajectory,
            options,
            frame_count,
        })
    }

    pub fn radar(&self) -> &RadarConfig {
        &self.radar
    }
    pub fn frame_count(&self) -> usize {
        self.frame_count
    }
    pub fn options(&self) -> &RenderOptions {
        &self.options
    }
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    pub fn trajectory(&self) -> &dyn Trajectory {
        self.trajectory.as_ref()
    }
    /// The world-frame scatterers (for plots and tests).
    pub fn scatterers(&self) -> &[Scatterer] {
        self.scene.scatterers()
    }

    /// Start time of frame `k`, s.
    pub fn frame_time_s(&self, k: usize) -> f64 {
        k as f64 / self.radar.frame_rate_hz
    }

    /// Start stamp of frame `k`: `round(k · 1e9 / frame_rate)` ns.
    pub fn frame_stamp_ns(&self, k: usize) -> u64 {
        (k as f64 * 1e9 / self.radar.frame_rate_hz).round() as u64
    }

    /// Ground truth of `base_link` in `odom` at the start stamp of frame `k` (REP 105: `odom`
    /// starts at the platform's first pose, so `z_m` is 0 for the wheelchair and for the drone
    /// flying at constant height; the radar's height is in the `base_link` -> radar mount).
    pub fn ground_truth(&self, k: usize) -> GroundTruthPose {
        let t = self.frame_time_s(k);
        let pose = self.trajectory.pose(t);
        let v = self.trajectory.velocity(t);
        GroundTruthPose {
            stamp_ns: self.frame_stamp_ns(k),
            x_m: pose.x,
            y_m: pose.y,
            z_m: 0.0,
            yaw_rad: pose.yaw,
            vx_mps: v.vx_mps,
            vy_mps: v.vy_mps,
            yaw_rate_rps: v.yaw_rate_rps,
        }
    }

    /// Ground truth of every frame as TUM poses (write with `frames::format_tum`).
    pub fn ground_truth_tum(&self) -> Vec<TumPose> {
        (0..self.frame_count)
            .map(|k| {
                let g = self.ground_truth(k);
                TumPose {
                    stamp_ns: g.stamp_ns,
                    x: g.x_m,
                    y: g.y_m,
                    z: g.z_m,
                    yaw: g.yaw_rad,
                }
            })
            .collect()
    }

    /// Render frame `k` into `out` (`samples_per_frame()` samples, `[chirp][rx][sample]`).
    pub fn render_frame(&self, k: usize, out: &mut [ComplexI16]) -> Result<FrameStats, SimError> {
        self.check_request(k, out.len())?;
        Ok(self.model.render(
            &self.scene,
            self.trajectory.as_ref(),
            k,
            &self.options,
            false,
            out,
        ))
    }

    /// The same frame by direct evaluation (f64 sin/cos of every sample's phase, no
    /// recurrence): slow, for validating [`Simulator::render_frame`] and as its speed
    /// baseline. Agrees with it to within a count or two (f32 rounding of the fast sums).
    pub fn render_frame_reference(
        &self,
        k: usize,
        out: &mut [ComplexI16],
    ) -> Result<FrameStats, SimError> {
        self.check_request(k, out.len())?;
        Ok(self.model.render(
            &self.scene,
            self.trajectory.as_ref(),
            k,
            &self.options,
            true,
            out,
        ))
    }

    fn check_request(&self, k: usize, len: usize) -> Result<(), SimError> {
        if k >= self.frame_count {
            return Err(SimError::FrameOutOfRange {
                frame: k,
                frames: self.frame_count,
            });
        }
        let expected = self.radar.samples_per_frame();
        if len != expected {
            return Err(SimError::BufferSize { expected, got: len });
        }
        Ok(())
    }

    /// Thermal noise standard deviation per ADC rail, counts (0 when noise is off).
    pub fn noise_rms_counts(&self) -> f64 {
        if self.options.noise {
            self.model.noise_rail_counts()
        } else {
            0.0
        }
    }
}
