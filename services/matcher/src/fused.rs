//! The one odometry driver, and the fused default it runs: what each measurement of a step is
//! good at, in one recipe per frame, over the registrations of [`crate::registration`].
//!
//! 1. **Predict**: the step the Doppler ego-velocity ([`crate::doppler`]) and the tracker's
//!    turn measure by themselves, with their covariance; the constant-velocity prediction
//!    for what they do not measure.
//! 2. **Register**: ICP on the tracked static points (seed 000; precise) and the grid search
//!    on the range-azimuth maps (seed 001; survives turns and few tracks), both started from
//!    the prediction, so a fast turn does not throw either off. In the order they are
//!    trusted: once one's step agrees with a measured prediction it is taken at once, and the
//!    rest match that frame after the pose is out ([`FusedOdometry::catch_up`]), off the
//!    latency path. Each keeps its own keyframe.
//! 3. **Fuse**: of the registrations that agree with the prediction, the more trusted where
//!    they agree (or their information mean, `icp_first = false`); into it what none of them
//!    took in: the turn into a grid-only step, the Doppler translation into an ICP-only one
//!    (`doppler_into_icp`). With no registration left, the prediction itself, when Doppler
//!    and the turn measured it.
//! 4. **Integrate** the step into `odom`; a step nothing measured is the flagged
//!    constant-velocity fallback.
//!
//! [`FusedOdometry::single`] runs one registration alone instead, as a seed's method: its own
//! prediction, keyframes and integrator, nothing fused.

use crate::doppler::{
    doppler_translation, doppler_velocity, fuse_doppler, DopplerConfig, RadarVelocity,
};
use crate::grid_search::{GridError, GridOdometry, GridOdometryConfig};
use crate::icp_odometry::{IcpOdometry, MatcherConfig, MatcherError, MeasuredTurn};
use crate::odometry::{positive_finite, Odometry, OdometryConfig, OdometryOutput, StepEstimate};
use crate::registration::{RadarFrame, Registration};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::{OdometryStep, FLAG_INVALID, ODOMETRY_FUSED};
use egoradar_types::Se2;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusedConfig {
    /// ICP on the tracks (`[icp]`, `[keyframe]`, ... of the `icp` method).
    pub icp: MatcherConfig,
    /// Run the grid search on the maps too (without: ICP, Doppler and the turn).
    pub grid_search: bool,
    /// The grid search (`[grid]`, `[keyframe]`, ... of the `grid` method).
    pub grid: GridOdometryConfig,
    /// The Doppler ego-velocity, from the detections' radial velocities.
    pub doppler: DopplerConfig,
    pub odometry: OdometryConfig,
    /// A registration whose step differs from the prediction by more than this many sigmas
    /// (of both) is not taken.
    pub max_prior_disagreement_sigma: f64,
    /// ICP's yaw sigma grows by this fraction of the step's turn: the tracks are Kalman
    /// states that lag a turn, so ICP on them measures turns short (×0.96 over the corners
    /// of a 64 °/s loop), while the grid search on the raw maps does not.
    pub icp_turn_sigma_fraction: f64,
    /// The grid search's covariance is taken this many times larger: its step errors are
    /// larger than the curvature of its score says (the fine grid's cell, speckle).
    pub grid_covariance_scale: f64,
    /// Take ICP's step alone when it agrees with the prediction (the grid search only where
    /// ICP has none), instead of the information mean of both.
    pub icp_first: bool,
    /// Fuse the Doppler translation into an ICP step (its position; the yaw is left). Off:
    /// on the wheelchair's pillar corridor it moved the position off by 0.4 % of the distance
    /// (ATE 0.0051 m → 0.039 m), a scale error of the Doppler velocity; the prediction still
    /// uses it.
    pub doppler_into_icp: bool,
    /// Start ICP from the prediction's translation too (else from constant velocity; the
    /// turn is its start either way).
    pub icp_from_doppler: bool,
    /// With `icp_first`: when ICP's step agrees with a measured prediction (Doppler and the
    /// turn), take it without waiting for the grid search, which then matches the frame in
    /// [`FusedOdometry::catch_up`] (after the pose is out) to keep its scans and keyframes.
    /// Off: the grid search can still overrule such an ICP step when it lies nearer the
    /// prediction, at the cost of its whole search on the pose's latency path.
    pub grid_off_latency_path: bool,
}

impl Default for FusedConfig {
    fn default() -> Self {
        Self {
            icp: MatcherConfig::default(),
            grid_search: true,
            grid: GridOdometryConfig::default(),
            doppler: DopplerConfig::default(),
            odometry: OdometryConfig::default(),
            max_prior_disagreement_sigma: 8.0,
            icp_turn_sigma_fraction: 0.05,
            grid_covariance_scale: 1.0,
            icp_first: true,
            doppler_into_icp: false,
            icp_from_doppler: true,
            grid_off_latency_path: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusedError {
    #[error(transparent)]
    Icp(#[from] MatcherError),
    #[error(transparent)]
    Grid(#[from] GridError),
    #[error("fused configuration field `{0}`: {1}")]
    Config(&'static str, String),
    #[error("frame time went backwards: {now_ns} ns after {last_ns} ns")]
    TimeWentBackwards { last_ns: u64, now_ns: u64 },
}

/// What measured a step: the registrations (bit `i`: the driver's `i`-th, see
/// [`FusedOdometry::source_names`]), or Doppler and the turn alone (no registration agreed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepSources {
    pub registrations: u32,
    pub prediction: bool,
}

impl StepSources {
    /// Whether the driver's `i`-th registration measured the step.
    pub fn by(&self, i: usize) -> bool {
        self.registrations & (1 << i) != 0
    }
    fn registration(i: usize) -> Self {
        Self {
            registrations: 1 << i,
            prediction: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedOutput {
    pub odometry: OdometryOutput,
    pub sources: StepSources,
}

/// Steps by what measured them.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct FusedCounts {
    /// Indexed by [`StepSources::registrations`].
    pub registered: Vec<u64>,
    pub prediction: u64,
    pub fallback: u64,
    /// Registrations refused for disagreeing with the prediction.
    pub refused: u64,
}

/// The variance of what the prediction did not measure (taken from constant velocity): so
/// large that it never refuses a registration, which is the better guess of a corner's onset.
const UNMEASURED_VARIANCE: f64 = 1e6;

/// The step from the last frame predicted from the Doppler velocity and the turn, and what
/// it was predicted from.
#[derive(Debug, Clone, Copy)]
struct Prediction {
    step: Se2,
    cov: Matrix3<f64>,
    /// Both the translation (Doppler) and the yaw (turn) were measured.
    measured: bool,
    /// The last frame's stamp, ns.
    from_stamp_ns: u64,
    /// The step's interval, s.
    dt: f64,
    /// The constant-velocity step over it.
    constant_velocity: Se2,
    /// The Doppler velocities of the last frame and this one.
    velocities: (Option<RadarVelocity>, Option<RadarVelocity>),
    turn: Option<MeasuredTurn>,
}

#[derive(Debug, Clone, Copy)]
struct Measured {
    step: Se2,
    cov: Matrix3<f64>,
}

/// A registration and how the driver takes its steps.
struct Slot {
    registration: Box<dyn Registration>,
    /// Start it from the prediction's translation too (else constant velocity's, at the
    /// predicted turn).
    start_from_doppler: bool,
    /// Its covariance is taken this many times larger.
    covariance_scale: f64,
    /// Its yaw sigma grows by this fraction of the step's turn.
    turn_sigma_fraction: f64,
}

impl Slot {
    fn start(&self, prediction: Option<&Prediction>) -> Option<Se2> {
        prediction.map(|p| match self.start_from_doppler {
            true => p.step,
            false => Se2::new(p.constant_velocity.x, p.constant_velocity.y, p.step.yaw),
        })
    }

    /// Its match of the staged frame, as a measured step from the frame stamped `from`
    /// (covariance adjusted), when valid. A failed match is logged: it fails the step of one
    /// registration, not the frame.
    fn register(&mut self, start: Option<Se2>, from: Option<u64>) -> Option<Measured> {
        let out = match self.registration.register(start) {
            Ok(out) => out?,
            Err(e) => {
                tracing::debug!("{} skipped a frame: {e}", self.registration.name());
                return None;
            }
        };
        let mut m = measured(&out.step, out.flags, from)?;
        m.cov *= self.covariance_scale;
        m.cov[(2, 2)] += (self.turn_sigma_fraction * m.step.yaw).powi(2);
        Some(m)
    }
}

/// The one odometry driver: [`FusedOdometry::new`] the fused recipe (the module's), over the
/// registrations in the order they are trusted (ICP, then the grid search);
/// [`FusedOdometry::single`] one registration alone, as a seed's method runs, its steps and
/// poses its own.
pub struct FusedOdometry {
    cfg: FusedConfig,
    mount: Se2,
    registrations: Vec<Slot>,
    /// Off: [`FusedOdometry::single`].
    fusion: bool,
    odo: Odometry,
    prev_stamp_ns: Option<u64>,
    prev_velocity: Option<RadarVelocity>,
    counts: FusedCounts,
    /// This frame's measured step of each registration (reused).
    steps: Vec<Option<Measured>>,
    /// Registrations with a frame staged whose match waits for [`Self::catch_up`], and the
    /// start of each.
    deferred: Vec<(usize, Option<Se2>)>,
}

impl FusedOdometry {
    /// `mount`: the radar's pose in `base_link` (`RadarConfig::mount`).
    pub fn new(cfg: FusedConfig, mount: Se2) -> Result<Self, FusedError> {
        positive_finite(
            "max_prior_disagreement_sigma",
            cfg.max_prior_disagreement_sigma,
        )
        .and_then(|_| positive_finite("grid_covariance_scale", cfg.grid_covariance_scale))
        .map_err(|(f, r)| FusedError::Config(f, r))?;
        if !(cfg.icp_turn_sigma_fraction >= 0.0 && cfg.icp_turn_sigma_fraction.is_finite()) {
            return Err(FusedError::Config(
                "icp_turn_sigma_fraction",
                format!(
                    "must be finite and not negative, got {}",
                    cfg.icp_turn_sigma_fraction
                ),
            ));
        }
        cfg.odometry
            .validate()
            .and_then(|_| cfg.doppler.validate())
            .map_err(|(f, r)| FusedError::Config(f, r))?;
        let mut registrations = vec![Slot {
            registration: Box::new(IcpOdometry::new(cfg.icp.clone())?),
            start_from_doppler: cfg.icp_from_doppler,
            covariance_scale: 1.0,
            turn_sigma_fraction: cfg.icp_turn_sigma_fraction,
        }];
        if cfg.grid_search {
            registrations.push(Slot {
                registration: Box::new(GridOdometry::new(cfg.grid.clone(), mount)?),
                start_from_doppler: true,
                covariance_scale: cfg.grid_covariance_scale,
                turn_sigma_fraction: 0.0,
            });
        }
        Ok(Self::with(cfg, mount, registrations, true))
    }

    /// One registration alone, its own prediction and integrator: a seed's method.
    pub fn single(registration: Box<dyn Registration>) -> Self {
        let slot = Slot {
            registration,
            start_from_doppler: true,
            covariance_scale: 1.0,
            turn_sigma_fraction: 0.0,
        };
        Self::with(FusedConfig::default(), Se2::IDENTITY, vec![slot], false)
    }

    fn with(cfg: FusedConfig, mount: Se2, registrations: Vec<Slot>, fusion: bool) -> Self {
        let n = registrations.len();
        Self {
            odo: Odometry::new(cfg.odometry.clone()),
            cfg,
            mount,
            registrations,
            fusion,
            prev_stamp_ns: None,
            prev_velocity: None,
            counts: FusedCounts {
                registered: vec![0; 1 << n],
                ..FusedCounts::default()
            },
            steps: vec![None; n],
            deferred: Vec::with_capacity(n),
        }
    }

    /// The odometry whose poses it publishes.
    pub fn odometry(&self) -> &Odometry {
        match self.fusion {
            true => &self.odo,
            false => self.registrations[0].registration.odometry(),
        }
    }
    pub fn twist(&self) -> Option<crate::Twist> {
        self.odometry().twist()
    }
    pub fn counts(&self) -> &FusedCounts {
        &self.counts
    }
    /// A registration by name (`icp`, `grid`).
    pub fn registration(&self, name: &str) -> Option<&dyn Registration> {
        self.registrations
            .iter()
            .map(|s| &*s.registration)
            .find(|r| r.name() == name)
    }
    /// The names of the registrations that measured a step.
    pub fn source_names(&self, sources: StepSources) -> Vec<&'static str> {
        self.registrations
            .iter()
            .enumerate()
            .filter(|(i, _)| sources.by(*i))
            .map(|(_, s)| s.registration.name())
            .collect()
    }
    /// Steps by what measured them (`icp_and_grid`, `icp`, `grid`, `doppler_turn`,
    /// `fallback`), registrations refused, and each registration's own counters.
    pub fn counters(&self) -> Vec<(String, u64)> {
        let mut out = Vec::new();
        if self.fusion {
            for (mask, &n) in self.counts.registered.iter().enumerate().skip(1) {
                let sources = StepSources {
                    registrations: mask as u32,
                    prediction: false,
                };
                out.push((
                    format!("steps_{}", self.source_names(sources).join("_and_")),
                    n,
                ));
            }
            out.push(("steps_doppler_turn".into(), self.counts.prediction));
            out.push(("steps_fallback".into(), self.counts.fallback));
            out.push(("registrations_refused".into(), self.counts.refused));
        }
        for s in &self.registrations {
            for (k, n) in s.registration.counters() {
                out.push((format!("{}.{k}", s.registration.name()), n));
            }
        }
        out
    }
    /// Whether a registration has a frame staged whose match [`Self::catch_up`] will run.
    pub fn behind(&self) -> bool {
        !self.deferred.is_empty()
    }

    /// One frame; `None` for the first. Then [`Self::catch_up`] once its pose is out.
    pub fn process(&mut self, f: &RadarFrame) -> Result<Option<FusedOutput>, FusedError> {
        self.catch_up();
        if let Some(last_ns) = self.prev_stamp_ns.filter(|&p| f.stamp_ns < p) {
            return Err(FusedError::TimeWentBackwards {
                last_ns,
                now_ns: f.stamp_ns,
            });
        }
        if !self.fusion {
            return self.single_step(f);
        }
        let prediction = self.predict(f);
        self.register(f, prediction.as_ref());
        let Some(prediction) = prediction else {
            return Ok(None);
        };
        let (estimate, sources) = self.fuse(&prediction);
        // 4. Integrate: a step nothing measured is the flagged constant-velocity fallback.
        let odometry = self.odo.integrate(&StepEstimate {
            from_stamp_ns: prediction.from_stamp_ns,
            to_stamp_ns: f.stamp_ns,
            step: estimate.map_or(prediction.step, |m| m.step),
            covariance: estimate.map_or(prediction.cov, |m| m.cov),
            points_used: f.tracks.len() as u32,
            residual: 0.0,
            method: ODOMETRY_FUSED,
            valid: estimate.is_some(),
        });
        Ok(Some(FusedOutput { odometry, sources }))
    }

    /// Step 2: register `f`, in the order they are trusted, each from the prediction. Once one
    /// agrees with a measured prediction it is taken, and the rest match their frame after
    /// the pose is out ([`Self::catch_up`]).
    fn register(&mut self, f: &RadarFrame, prediction: Option<&Prediction>) {
        let gate2 = self.cfg.max_prior_disagreement_sigma.powi(2);
        let defer = self.cfg.icp_first && self.cfg.grid_off_latency_path;
        let mut trusted = false;
        for i in 0..self.registrations.len() {
            self.steps[i] = None;
            let slot = &mut self.registrations[i];
            match slot.registration.stage(f) {
                Ok(true) => {}
                Ok(false) => continue,
                Err(e) => {
                    tracing::debug!("{} skipped a frame: {e}", slot.registration.name());
                    continue;
                }
            }
            let start = slot.start(prediction);
            if trusted {
                self.deferred.push((i, start));
                continue;
            }
            let step = slot.register(start, prediction.map(|p| p.from_stamp_ns));
            self.steps[i] = step;
            trusted = defer
                && prediction.is_some_and(|p| {
                    p.measured
                        && step.is_some_and(|m| {
                            self.prior_distance2(&m, p).is_some_and(|d2| d2 <= gate2)
                        })
                });
        }
    }

    /// [`Self::single`]'s step: the registration's own, from its own prediction.
    fn single_step(&mut self, f: &RadarFrame) -> Result<Option<FusedOutput>, FusedError> {
        let registration = &mut self.registrations[0].registration;
        if !registration.stage(f)? {
            return Ok(None);
        }
        self.prev_stamp_ns = Some(f.stamp_ns);
        Ok(registration.register(None)?.map(|odometry| {
            let valid = odometry.flags & FLAG_INVALID == 0;
            FusedOutput {
                odometry,
                sources: if valid {
                    StepSources::registration(0)
                } else {
                    StepSources::default()
                },
            }
        }))
    }

    /// The matches of the frame the registrations staged last and [`Self::process`] took
    /// its step without: keeps their scans and keyframes going. Cheap when nothing waits.
    pub fn catch_up(&mut self) {
        for (i, start) in self.deferred.drain(..) {
            let r = &mut self.registrations[i].registration;
            if let Err(e) = r.register(start) {
                tracing::debug!("{} (after the pose) failed: {e}", r.name());
            }
        }
    }

    /// Squared Mahalanobis distance of a registration from the prediction, the Doppler
    /// translation taken at the registration's own yaw rate: with the radar ahead of
    /// base_link, a turn adds ω × mount to the velocity the radar sees.
    fn prior_distance2(&self, m: &Measured, prediction: &Prediction) -> Option<f64> {
        let (mut pred, mut pred_cov) = (prediction.step, prediction.cov);
        if let (Some(p), Some(c)) = &prediction.velocities {
            let (t, tc) = doppler_translation(&self.mount, p, c, m.step.yaw, prediction.dt);
            (pred.x, pred.y) = (t[0], t[1]);
            pred_cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&tc);
        }
        mahalanobis2(&m.step, &m.cov, &pred, &pred_cov)
    }

    /// Step 1: predict the step to `f` from the Doppler velocities of the last frame and this one
    /// and the tracker's turn; what they leave out from constant velocity, with the
    /// fallback's sigmas. `None` for the first frame.
    fn predict(&mut self, f: &RadarFrame) -> Option<Prediction> {
        let velocity = if self.cfg.doppler.enabled {
            doppler_velocity(f.detections, &self.cfg.doppler)
        } else {
            None
        };
        let prev_v = std::mem::replace(&mut self.prev_velocity, velocity);
        let from = self.prev_stamp_ns.replace(f.stamp_ns)?;
        let turn = f
            .turn
            .filter(|t| t.since_stamp_ns == from && self.cfg.icp.tracker_turn.measured(t));
        let dt = (f.stamp_ns - from) as f64 * 1e-9;
        let cv = self.odo.predict_step(dt);
        let (yaw, yaw_var) = match turn {
            Some(t) => (
                t.yaw_rad,
                self.cfg.icp.tracker_turn.sigma_deg.to_radians().powi(2),
            ),
            None => (cv.yaw, UNMEASURED_VARIANCE),
        };
        let mut cov = Matrix3::from_diagonal(&Vector3::new(
            UNMEASURED_VARIANCE,
            UNMEASURED_VARIANCE,
            yaw_var,
        ));
        let mut step = Se2::new(cv.x, cv.y, yaw);
        let doppler = match (&prev_v, &velocity) {
            (Some(p), Some(c)) if dt > 0.0 => {
                let (t, tc) = doppler_translation(&self.mount, p, c, yaw, dt);
                step.x = t[0];
                step.y = t[1];
                cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&tc);
                true
            }
            _ => false,
        };
        Some(Prediction {
            step,
            cov,
            measured: doppler && turn.is_some(),
            from_stamp_ns: from,
            dt,
            constant_velocity: cv,
            velocities: (prev_v, velocity),
            turn,
        })
    }

    /// Step 3: fuse this frame's registered steps (see the module's recipe). `None`: nothing
    /// measured the step, which is then integrated as the flagged fallback.
    fn fuse(&mut self, prediction: &Prediction) -> (Option<Measured>, StepSources) {
        let gate = self.cfg.max_prior_disagreement_sigma;
        let mut chosen: Option<(Measured, f64, StepSources)> = None;
        for (i, step) in self.steps.iter().enumerate() {
            let Some(b) = step else { continue };
            let Some(db) = self.prior_distance2(b, prediction) else {
                continue;
            };
            if db > gate * gate {
                self.counts.refused += 1;
                continue;
            }
            let ib = StepSources::registration(i);
            chosen = Some(match chosen {
                None => (*b, db, ib),
                // The more trusted where the two agree; where they disagree, the one nearer a
                // measured prediction, else the later (ICP on tracks loses itself in fast
                // turns, the grid search does not).
                Some((a, da, ia)) if self.cfg.icp_first => {
                    let agree = mahalanobis2(&a.step, &a.cov, &b.step, &b.cov)
                        .is_some_and(|d2| d2 <= gate * gate);
                    if agree || (prediction.measured && da <= db) {
                        (a, da, ia)
                    } else {
                        (*b, db, ib)
                    }
                }
                Some((a, da, ia)) => match information_mean(&a, b, gate) {
                    Some(m) => {
                        let both = StepSources {
                            registrations: ia.registrations | ib.registrations,
                            prediction: false,
                        };
                        (m, da.min(db), both)
                    }
                    // The two disagree with each other: the one nearer the prediction.
                    None if da <= db => (a, da, ia),
                    None => (*b, db, ib),
                },
            });
        }
        let (fused, sources) = match chosen {
            Some((mut m, _, sources)) => {
                self.add_what_it_did_not_take(&mut m, sources, prediction);
                (Some(m), sources)
            }
            None if prediction.measured => {
                let m = Measured {
                    step: prediction.step,
                    cov: prediction.cov,
                };
                let sources = StepSources {
                    registrations: 0,
                    prediction: true,
                };
                (Some(m), sources)
            }
            None => (None, StepSources::default()),
        };
        match (sources.registrations, sources.prediction) {
            (0, true) => self.counts.prediction += 1,
            (0, false) => self.counts.fallback += 1,
            (mask, _) => self.counts.registered[mask as usize] += 1,
        }
        (fused, sources)
    }

    /// Into the chosen step what none of its registrations took in: the Doppler translation
    /// (ICP's; with `doppler_into_icp`) and the tracker's turn (the grid search's).
    fn add_what_it_did_not_take(
        &self,
        m: &mut Measured,
        sources: StepSources,
        prediction: &Prediction,
    ) {
        let (mut took_turn, mut took_doppler) = (false, false);
        for (i, s) in self.registrations.iter().enumerate() {
            if sources.by(i) {
                let takes = s.registration.takes();
                took_turn |= takes.turn;
                took_doppler |= takes.doppler;
            }
        }
        if !took_doppler && self.cfg.doppler_into_icp {
            if let (Some(p), Some(c)) = &prediction.velocities {
                // The translation only: through ICP's dy–dyaw correlation Doppler moved the
                // yaw of a loop's corners (ATE_yaw 0.70° → 2.18°).
                for (r, k) in [(0, 2), (1, 2), (2, 0), (2, 1)] {
                    m.cov[(r, k)] = 0.0;
                }
                fuse_doppler(
                    &mut m.step,
                    &mut m.cov,
                    &self.mount,
                    p,
                    c,
                    prediction.dt,
                    &self.cfg.doppler,
                );
            }
        }
        if !took_turn {
            if let Some(t) = prediction.turn {
                if let Some((s, c)) = self.cfg.icp.tracker_turn.fuse(m.step, &m.cov, t.yaw_rad) {
                    (m.step, m.cov) = (s, c);
                }
            }
        }
    }
}

/// A matcher's valid step from the frame stamped `from` (a step over a longer interval, after
/// a frame that matcher missed, does not measure this one).
fn measured(step: &OdometryStep, flags: u32, from: Option<u64>) -> Option<Measured> {
    if flags & FLAG_INVALID != 0 || Some(step.from_stamp_ns) != from {
        return None;
    }
    let cov = Matrix3::from_row_slice(&step.covariance);
    Some(Measured {
        step: Se2::new(step.dx_m, step.dy_m, step.dyaw_rad),
        cov,
    })
}

fn difference(a: &Se2, b: &Se2) -> Vector3<f64> {
    Vector3::new(a.x - b.x, a.y - b.y, wrap_angle(a.yaw - b.yaw))
}

/// Squared Mahalanobis distance of two steps under the sum of their covariances.
fn mahalanobis2(a: &Se2, ca: &Matrix3<f64>, b: &Se2, cb: &Matrix3<f64>) -> Option<f64> {
    let d = difference(a, b);
    let s = (ca + cb).try_inverse()?;
    let d2 = (d.transpose() * s * d)[0];
    d2.is_finite().then_some(d2)
}

/// The information-weighted mean of two measurements of one step, `None` when they disagree
/// beyond `gate` sigmas.
fn information_mean(a: &Measured, b: &Measured, gate: f64) -> Option<Measured> {
    if mahalanobis2(&a.step, &a.cov, &b.step, &b.cov)? > gate * gate {
        return None;
    }
    let ia = a.cov.try_inverse()?;
    let ib = b.cov.try_inverse()?;
    let cov = (ia + ib).try_inverse()?;
    // Around `a`, so the yaw difference is wrapped once.
    let d = cov * ib * difference(&b.step, &a.step);
    let cov = (cov + cov.transpose()) * 0.5;
    (d.iter().all(|x| x.is_finite()) && cov.iter().all(|x| x.is_finite())).then(|| Measured {
        step: Se2::new(
            a.step.x + d[0],
            a.step.y + d[1],
            wrap_angle(a.step.yaw + d[2]),
        ),
        cov,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use egoradar_types::msg::{Detection, RangeAzimuthHeader, Track, TRACK_CONFIRMED};

    /// A platform driving at `v` m/s and turning at `w` rad/s past 14 static pillars: frame
    /// `k`'s confirmed tracks (base_link) and detections (radar at the origin, Doppler of each).
    fn frame_inputs(k: u32, v: f64, w: f64, dt: f64) -> (Vec<Track>, Vec<Detection>) {
        // The pose after k steps along the arc.
        let mut pose = Se2::IDENTITY;
        for _ in 0..k {
            pose = pose.compose(&arc_step(v, w, dt));
        }
        let inv = pose.inverse();
        let mut tracks = Vec::new();
        let mut detections = Vec::new();
        for i in 0..14 {
            let world = [2.0 + 1.3 * i as f64, if i % 2 == 0 { 1.6 } else { -1.9 }];
            let p = inv.transform_point(world);
            let (range, az) = (p[0].hypot(p[1]), p[1].atan2(p[0]));
            let mut cov = [0.0f32; 16];
            (cov[0], cov[5], cov[10], cov[15]) = (1e-4, 1e-4, 1e-2, 1e-2);
            tracks.push(Track {
                id: i,
                state: TRACK_CONFIRMED,
                hits: 10,
                x_m: p[0] as f32,
                y_m: p[1] as f32,
                covariance: cov,
                ..Track::default()
            });
            // A static point's range rate seen from a radar moving at (v, 0) and turning.
            let vel = [-v + w * p[1], -w * p[0]];
            detections.push(Detection {
                range_m: range as f32,
                azimuth_rad: az as f32,
                radial_velocity_mps: ((vel[0] * p[0] + vel[1] * p[1]) / range) as f32,
                x_m: p[0] as f32,
                y_m: p[1] as f32,
                ..Detection::default()
            });
        }
        (tracks, detections)
    }

    /// A frame of tracks and detections, without a map.
    fn without_map<'a>(
        stamp_ns: u64,
        tracks: &'a [Track],
        turn: Option<MeasuredTurn>,
        detections: &'a [Detection],
    ) -> RadarFrame<'a> {
        RadarFrame {
            stamp_ns,
            tracks,
            turn,
            detections,
            map: None,
            keypoints: &[],
        }
    }

    /// The step of `dt` seconds along an arc at speed `v` and yaw rate `w`.
    fn arc_step(v: f64, w: f64, dt: f64) -> Se2 {
        let th = w * dt;
        Se2::new(v / w * th.sin(), v / w * (1.0 - th.cos()), th)
    }

    #[test]
    fn a_turning_drive_past_pillars_is_measured_by_icp_and_without_tracks_by_doppler_and_turn() {
        let (v, w, dt) = (1.0, 0.5, 0.1);
        let cfg = FusedConfig {
            grid_search: false,
            ..FusedConfig::default()
        };
        let mut fused = FusedOdometry::new(cfg, Se2::IDENTITY).unwrap();
        let truth = arc_step(v, w, dt);
        for k in 0..12u32 {
            let (tracks, detections) = frame_inputs(k, v, w, dt);
            let stamp = k as u64 * 100_000_000;
            // From frame 8 on the tracker has lost every track: Doppler and its turn remain.
            let tracks = if k >= 8 { Vec::new() } else { tracks };
            let turn = (k > 0).then(|| MeasuredTurn {
                since_stamp_ns: stamp - 100_000_000,
                yaw_rad: w * dt,
                support: 14,
            });
            let out = fused
                .process(&without_map(stamp, &tracks, turn, &detections))
                .unwrap();
            let Some(out) = out else {
                assert_eq!(k, 0, "only the first frame has no step");
                continue;
            };
            let s = out.odometry.step;
            assert_eq!(out.odometry.flags & FLAG_INVALID, 0, "frame {k}: measured");
            assert!(
                (s.dx_m - truth.x).abs() < 2e-3
                    && (s.dy_m - truth.y).abs() < 2e-3
                    && (s.dyaw_rad - truth.yaw).abs() < 1e-3,
                "frame {k}: {s:?} against {truth:?}"
            );
            let by: &[&str] = if k >= 8 { &[] } else { &["icp"] };
            assert_eq!(fused.source_names(out.sources), by, "frame {k}");
            assert_eq!(out.sources.prediction, k >= 8, "frame {k}");
        }
        let c = fused.counts();
        assert_eq!(
            (c.registered[1], c.prediction, c.fallback),
            (7, 4, 0),
            "{c:?}"
        );
    }

    /// The drive of [`frame_inputs`] with range-azimuth maps of the same pillars rendered for
    /// the grid search, through the fused odometry with the grid search deferred or not: the
    /// same poses (ICP agrees with the measured prediction on every step, so the grid search
    /// does not vote), the pose out before the grid search has matched its frame, and after
    /// `catch_up` the grid search exactly where it is when matched inline.
    #[test]
    fn the_grid_search_matches_off_the_pose_path_when_icp_agrees_and_ends_where_it_would_inline() {
        use crate::grid_search::synthetic::{Blob, Psf, Scene};
        use crate::grid_search::{AzimuthGrid, ScanGeometry};
        use egoradar_types::msg::{StreamHeader, AZIMUTH_GRID_UNIFORM_ANGLE};
        let (v, w, dt) = (1.0, 0.3, 0.1);
        let g = ScanGeometry::new(
            200,
            121,
            0.08,
            AzimuthGrid::UniformAngle {
                first_rad: -60f64.to_radians(),
                step_rad: 1f64.to_radians(),
            },
        )
        .unwrap();
        let scene = Scene {
            blobs: (0..14)
                .map(|i| Blob {
                    x_m: 2.0 + 1.3 * i as f64,
                    y_m: if i % 2 == 0 { 1.6 } else { -1.9 },
                    z_m: 0.0,
                    power: 1e6,
                })
                .collect(),
            psf: Psf {
                range_sigma_m: 0.09,
                azimuth_sigma_rad: 2f64.to_radians(),
            },
            noise_power: 1.0,
        };
        let run = |deferred: bool| {
            let cfg = FusedConfig {
                grid_off_latency_path: deferred,
                ..FusedConfig::default()
            };
            let mut fused = FusedOdometry::new(cfg, Se2::IDENTITY).unwrap();
            let (mut poses, mut behind) = (Vec::new(), Vec::new());
            let mut power = Vec::new();
            for k in 0..10u32 {
                let (tracks, detections) = frame_inputs(k, v, w, dt);
                let stamp = k as u64 * 100_000_000;
                let mut pose = Se2::IDENTITY;
                for _ in 0..k {
                    pose = pose.compose(&arc_step(v, w, dt));
                }
                scene.render(&g, Se2::IDENTITY, pose, k as u64, &mut power);
                let header = RangeAzimuthHeader {
                    stream: StreamHeader {
                        stamp_ns: stamp,
                        count: power.len() as u32,
                        ..StreamHeader::default()
                    },
                    n_range: 200,
                    n_azimuth: 121,
                    range_bin_m: 0.08,
                    azimuth_grid: AZIMUTH_GRID_UNIFORM_ANGLE,
                    azimuth_first: -60f32.to_radians(),
                    azimuth_step: 1f32.to_radians(),
                };
                let keypoints = scene.keypoints(&g, Se2::IDENTITY, pose);
                let out = fused
                    .process(&RadarFrame {
                        stamp_ns: stamp,
                        tracks: &tracks,
                        turn: (k > 0).then(|| MeasuredTurn {
                            since_stamp_ns: stamp - 100_000_000,
                            yaw_rad: w * dt,
                            support: 14,
                        }),
                        detections: &detections,
                        map: Some((&header, &power)),
                        keypoints: &keypoints,
                    })
                    .unwrap();
                behind.push(fused.behind());
                fused.catch_up();
                assert!(!fused.behind());
                if let Some(o) = out {
                    poses.push((o.odometry.pose, fused.source_names(o.sources)));
                }
            }
            (
                poses,
                behind,
                fused.registration("grid").unwrap().odometry().pose(),
            )
        };
        let (inline, inline_behind, inline_grid) = run(false);
        let (deferred, deferred_behind, deferred_grid) = run(true);
        assert_eq!(inline, deferred, "the same poses either way");
        assert!(inline.iter().all(|(_, s)| s == &["icp"]), "{inline:?}");
        assert!(inline_behind.iter().all(|b| !b));
        // Frame 0 has no step (nothing to defer); every later one is ICP's, measured.
        assert!(!deferred_behind[0]);
        assert!(
            deferred_behind[1..].iter().all(|&b| b),
            "{deferred_behind:?}"
        );
        assert_eq!(
            inline_grid, deferred_grid,
            "the grid search where it would be"
        );
        // And it did follow the drive: 9 steps along the arc.
        let truth = (0..9).fold(Se2::IDENTITY, |p, _| p.compose(&arc_step(v, w, dt)));
        assert!(
            (deferred_grid.x - truth.x).hypot(deferred_grid.y - truth.y) < 0.05,
            "{deferred_grid:?} against {truth:?}"
        );
    }

    /// A seed's method through the driver is that registration's own odometry, step for
    /// step: the same poses as [`IcpOdometry::process_tracks`] called directly.
    #[test]
    fn one_registration_alone_is_its_own_odometry() {
        let (v, w, dt) = (1.0, 0.4, 0.1);
        let mut direct = IcpOdometry::new(MatcherConfig::default()).unwrap();
        let mut driver = FusedOdometry::single(Box::new(
            IcpOdometry::new(MatcherConfig::default()).unwrap(),
        ));
        for k in 0..10u32 {
            let (tracks, detections) = frame_inputs(k, v, w, dt);
            let stamp = k as u64 * 100_000_000;
            let turn = (k > 0).then(|| MeasuredTurn {
                since_stamp_ns: stamp - 100_000_000,
                yaw_rad: w * dt,
                support: 14,
            });
            let expected = direct.process_tracks(stamp, &tracks, turn).unwrap();
            let out = driver
                .process(&without_map(stamp, &tracks, turn, &detections))
                .unwrap();
            assert_eq!(
                out.map(|o| o.odometry),
                expected.map(|e| e.odometry),
                "frame {k}"
            );
            if let Some(o) = out {
                assert_eq!(driver.source_names(o.sources), ["icp"]);
            }
        }
        assert_eq!(driver.odometry().pose(), direct.odometry().pose());
        assert!(!driver.behind());
    }

    #[test]
    fn nothing_measured_is_the_flagged_fallback_and_bad_settings_are_refused() {
        let mut fused = FusedOdometry::new(FusedConfig::default(), Se2::IDENTITY).unwrap();
        for k in 0..3u64 {
            let out = fused
                .process(&RadarFrame {
                    stamp_ns: k * 100_000_000,
                    tracks: &[],
                    turn: None,
                    detections: &[],
                    map: None,
                    keypoints: &[],
                })
                .unwrap();
            if let Some(o) = out {
                assert_ne!(o.odometry.flags & FLAG_INVALID, 0);
            }
        }
        assert_eq!(fused.counts().fallback, 2);
        let late = fused.process(&RadarFrame {
            stamp_ns: 1,
            tracks: &[],
            turn: None,
            detections: &[],
            map: None,
            keypoints: &[],
        });
        assert!(matches!(late, Err(FusedError::TimeWentBackwards { .. })));
        for bad in [
            FusedConfig {
                max_prior_disagreement_sigma: 0.0,
                ..FusedConfig::default()
            },
            FusedConfig {
                grid_covariance_scale: f64::NAN,
                ..FusedConfig::default()
            },
            FusedConfig {
                icp_turn_sigma_fraction: -1.0,
                ..FusedConfig::default()
            },
        ] {
            assert!(FusedOdometry::new(bad, Se2::IDENTITY).is_err());
        }
    }

    fn m(x: f64, y: f64, yaw: f64, var: [f64; 3]) -> Measured {
        Measured {
            step: Se2::new(x, y, yaw),
            cov: Matrix3::from_diagonal(&Vector3::from(var)),
        }
    }

    #[test]
    fn two_equal_measurements_halve_the_variance_and_meet_halfway() {
        let a = m(0.10, 0.0, 0.01, [1e-4, 1e-4, 1e-4]);
        let b = m(0.12, 0.0, 0.03, [1e-4, 1e-4, 1e-4]);
        let f = information_mean(&a, &b, 5.0).unwrap();
        assert!((f.step.x - 0.11).abs() < 1e-12 && (f.step.yaw - 0.02).abs() < 1e-12);
        assert!((f.cov[(0, 0)] - 0.5e-4).abs() < 1e-15);
    }

    #[test]
    fn the_precise_measurement_dominates_each_axis_it_measures() {
        // ICP-like: precise along x, a corridor leaves y loose; Doppler-like the other way.
        let a = m(0.10, 0.50, 0.0, [1e-6, 1.0, 1e-6]);
        let b = m(0.20, 0.01, 0.0, [1.0, 1e-6, 1e-6]);
        let f = information_mean(&a, &b, 5.0).unwrap();
        assert!(
            (f.step.x - 0.10).abs() < 1e-4 && (f.step.y - 0.01).abs() < 1e-4,
            "{f:?}"
        );
    }

    #[test]
    fn measurements_that_disagree_are_not_averaged() {
        let a = m(0.10, 0.0, 0.0, [1e-6, 1e-6, 1e-6]);
        let b = m(0.10, 0.0, 0.2, [1e-6, 1e-6, 1e-6]);
        assert!(information_mean(&a, &b, 5.0).is_none());
    }

    #[test]
    fn yaw_is_averaged_across_the_wrap() {
        let a = m(0.0, 0.0, std::f64::consts::PI - 0.01, [1e-4, 1e-4, 1e-4]);
        let b = m(0.0, 0.0, -std::f64::consts::PI + 0.01, [1e-4, 1e-4, 1e-4]);
        let f = information_mean(&a, &b, 5.0).unwrap();
        assert!(
            (f.step.yaw.abs() - std::f64::consts::PI).abs() < 1e-9,
            "{}",
            f.step.yaw
        );
    }
}
