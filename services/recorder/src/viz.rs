//! Foxglove-viewable channels: the raw messages of each topic converted to Foxglove's
//! well-known schemas (protobuf, from the `foxglove` crate), written beside the raw channels.
//!
//! Per sensor `<s>`, on `/foxglove/<s>/...` (see [`VizChannel`]):
//! detections and keypoints as `foxglove.PointCloud` in `base_link`; tracks as a
//! `foxglove.SceneUpdate` (one entity per track: 2σ position ellipse, velocity arrow, id); the
//! range-azimuth map P(R, θ) as a `foxglove.RawImage` (polar, B-scope) and as a `foxglove.Grid`
//! (resampled onto Cartesian cells in the radar frame); the range-Doppler map as a
//! `foxglove.RawImage` drawn like the range-azimuth one (range up, negative velocity on the
//! left; it has no spatial axis for a grid); the trajectory as `foxglove.PoseInFrame`
//! and a decimated `foxglove.PosesInFrame` path in `odom` and in `map`; the ground truth
//! likewise in `odom`; `foxglove.FrameTransform`s `odom → base_link` (each odometry pose),
//! `map → odom` (each map pose whose odom pose is known) and `base_link → <s>` (the radar
//! mount from the configuration); and `foxglove.Log` messages for what the pipeline reports:
//! the configuration, flagged messages, invalid odometry steps, loop closures, health counters
//! that signal loss, process restarts, and the recorder's own conversion failures.
//!
//! Conversion is pure (no I/O); the writer calls it after the raw message is written, so a
//! failure here never touches the raw channel.

use crate::channel::decode_message;
use egoradar_types::msg::*;
use egoradar_types::topics::{self, Topic};
use egoradar_types::RadarConfig;
use foxglove::messages as fg;
use foxglove::{Encode, Schema};
use std::collections::BTreeMap;

/// Parent of the platform pose (REP 105).
pub const ODOM_FRAME: &str = "odom";
/// Parent of `odom` once loop closure corrects the drift.
pub const MAP_FRAME: &str = "map";
/// The platform body (REP 103: x forward, y left, z up).
pub const BASE_FRAME: &str = "base_link";
/// A path is re-sent at most this often (sensor time), and at most this many poses long.
pub const PATH_INTERVAL_NS: u64 = 1_000_000_000;
pub const PATH_MAX_POSES: usize = 2000;
/// The range-azimuth grid is resampled onto at most this many Cartesian cells.
pub const GRID_MAX_CELLS: usize = 32_768;
/// Dynamic range of the range-azimuth and range-Doppler images: 255 is the frame's peak, 0 is
/// this far below.
pub const IMAGE_DYNAMIC_RANGE_DB: f32 = 60.0;
/// Largest range-azimuth or range-Doppler map converted (cells), so a corrupt header cannot
/// ask for gigabytes.
const MAX_MAP_CELLS: usize = 1 << 24;

/// One Foxglove channel of a sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum VizChannel {
    Detections,
    Keypoints,
    Tracks,
    RangeAzimuthImage,
    RangeAzimuthGrid,
    RangeDopplerImage,
    PoseOdom,
    PoseMap,
    PathOdom,
    PathMap,
    GroundTruthPose,
    GroundTruthPath,
    Transforms,
    Log,
}

impl VizChannel {
    pub const ALL: [VizChannel; 14] = [
        VizChannel::Detections,
        VizChannel::Keypoints,
        VizChannel::Tracks,
        VizChannel::RangeAzimuthImage,
        VizChannel::RangeAzimuthGrid,
        VizChannel::RangeDopplerImage,
        VizChannel::PoseOdom,
        VizChannel::PoseMap,
        VizChannel::PathOdom,
        VizChannel::PathMap,
        VizChannel::GroundTruthPose,
        VizChannel::GroundTruthPath,
        VizChannel::Transforms,
        VizChannel::Log,
    ];

    /// The part of the MCAP topic after `/foxglove/<sensor>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            VizChannel::Detections => "detections",
            VizChannel::Keypoints => "keypoints",
            VizChannel::Tracks => "tracks",
            VizChannel::RangeAzimuthImage => "range_azimuth/image",
            VizChannel::RangeAzimuthGrid => "range_azimuth/grid",
            VizChannel::RangeDopplerImage => "range_doppler/image",
            VizChannel::PoseOdom => "pose/odom",
            VizChannel::PoseMap => "pose/map",
            VizChannel::PathOdom => "path/odom",
            VizChannel::PathMap => "path/map",
            VizChannel::GroundTruthPose => "ground_truth/pose",
            VizChannel::GroundTruthPath => "ground_truth/path",
            VizChannel::Transforms => "tf",
            VizChannel::Log => "log",
        }
    }

    /// `/foxglove/<sensor>/<suffix>`.
    pub fn topic(self, sensor: &str) -> String {
        format!("/foxglove/{sensor}/{}", self.suffix())
    }

    /// The Foxglove well-known schema (protobuf `FileDescriptorSet`) of this channel.
    pub fn schema(self) -> Option<Schema> {
        match self {
            VizChannel::Detections | VizChannel::Keypoints => fg::PointCloud::get_schema(),
            VizChannel::Tracks => fg::SceneUpdate::get_schema(),
            VizChannel::RangeAzimuthImage | VizChannel::RangeDopplerImage => {
                fg::RawImage::get_schema()
            }
            VizChannel::RangeAzimuthGrid => fg::Grid::get_schema(),
            VizChannel::PoseOdom | VizChannel::PoseMap | VizChannel::GroundTruthPose => {
                fg::PoseInFrame::get_schema()
            }
            VizChannel::PathOdom | VizChannel::PathMap | VizChannel::GroundTruthPath => {
                fg::PosesInFrame::get_schema()
            }
            VizChannel::Transforms => fg::FrameTransform::get_schema(),
            VizChannel::Log => fg::Log::get_schema(),
        }
    }

    /// Channel metadata: where the data comes from and how to read it.
    pub fn metadata(self, sensor: &str) -> BTreeMap<String, String> {
        let raw = |t: &str| format!("/egoradar/{sensor}/{t}");
        let (source, note): (String, String) = match self {
            VizChannel::Detections | VizChannel::Keypoints => (
                raw(if self == VizChannel::Detections {
                    "detections"
                } else {
                    "keypoints"
                }),
                format!(
                    "points in {BASE_FRAME} (radar mount applied); fields x y z (m), range (m), \
                     azimuth (rad, +left), radial_velocity (m/s, approaching < 0), power_db, \
                     snr_db; all float32"
                ),
            ),
            VizChannel::Tracks => (
                raw("tracks"),
                format!(
                    "one entity `track/<id>` per track in {BASE_FRAME}: cylinder = 2-sigma \
                     position ellipse (at least 1 cm), arrow = velocity relative to the \
                     platform over 1 s, text = id; colour by state (green confirmed, yellow \
                     tentative, grey coasting); each update replaces all entities"
                ),
            ),
            VizChannel::RangeAzimuthImage => (
                raw("range_azimuth"),
                format!(
                    "mono8 B-scope in frame {sensor}: width = azimuth bins, leftmost column = \
                     most positive azimuth (left of the radar); height = range bins, top row = \
                     farthest; 255 = the frame's peak, 0 = {IMAGE_DYNAMIC_RANGE_DB} dB below it \
                     or less"
                ),
            ),
            VizChannel::RangeAzimuthGrid => (
                raw("range_azimuth"),
                format!(
                    "P(R, theta) resampled (nearest bin) onto square Cartesian cells in frame \
                     {sensor} (x boresight, y left); field power_db = 10 log10(linear power), \
                     float32, NaN outside the field of view and range; cell size = range bin, \
                     enlarged to keep at most {GRID_MAX_CELLS} cells"
                ),
            ),
            VizChannel::RangeDopplerImage => (
                raw("range_doppler"),
                format!(
                    "mono8 image in frame {sensor}: width = Doppler bins, leftmost column = most \
                     negative radial velocity (approaching), zero velocity at column \
                     floor(width / 2), velocity of each column in the raw header \
                     (doppler_first_mps + column * doppler_bin_mps); height = range bins, top \
                     row = farthest; power summed over the virtual channels; 255 = the frame's \
                     peak, 0 = {IMAGE_DYNAMIC_RANGE_DB} dB below it or less"
                ),
            ),
            VizChannel::PoseOdom | VizChannel::PoseMap => (
                raw("trajectory"),
                "the latest pose of each trajectory message (SE(2): z = 0, yaw about z)".into(),
            ),
            VizChannel::PathOdom | VizChannel::PathMap => (
                raw("trajectory"),
                format!(
                    "the trajectory so far, sent at most every {} s of sensor time and after \
                     each full replacement (loop closure); decimated to at most {PATH_MAX_POSES} \
                     poses (the last always kept)",
                    PATH_INTERVAL_NS as f64 * 1e-9
                ),
            ),
            VizChannel::GroundTruthPose => (
                raw("ground_truth"),
                format!("simulated ground truth of {BASE_FRAME} in {ODOM_FRAME}"),
            ),
            VizChannel::GroundTruthPath => (
                raw("ground_truth"),
                format!("simulated ground truth path in {ODOM_FRAME}, decimated like the estimate"),
            ),
            VizChannel::Transforms => (
                format!("{}, {}", raw("trajectory"), raw("config")),
                format!(
                    "{ODOM_FRAME} -> {BASE_FRAME} from each odom pose, {MAP_FRAME} -> \
                     {ODOM_FRAME} from each map pose, {BASE_FRAME} -> {sensor} (radar mount) \
                     from the configuration"
                ),
            ),
            VizChannel::Log => (
                format!("/egoradar/{sensor}/*"),
                "configuration, flagged messages, invalid odometry steps, loop closures, \
                 health counters that signal loss, restarts, conversion failures"
                    .into(),
            ),
        };
        BTreeMap::from([
            ("source".to_string(), source),
            ("description".to_string(), note),
        ])
    }
}

/// One converted message, ready to write.
#[derive(Debug, Clone, PartialEq)]
pub struct VizMessage {
    pub channel: VizChannel,
    /// Sensor time of the data (MCAP `publish_time`), ns.
    pub stamp_ns: u64,
    /// The protobuf encoding of the channel's schema.
    pub data: Vec<u8>,
}

/// A planar pose with its time.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose2 {
    stamp_ns: u64,
    x: f64,
    y: f64,
    yaw: f64,
}

/// The trajectory in one frame, as the topic builds it (`first_index` onwards replaced).
#[derive(Debug, Default)]
struct PathState {
    poses: Vec<Pose2>,
    last_sent: Option<u64>,
}

impl PathState {
    /// Apply a message; returns whether the path is due to be sent.
    fn update(&mut self, first_index: usize, poses: &[Pose2]) -> bool {
        let replaced = first_index < self.poses.len();
        self.poses.truncate(first_index.min(self.poses.len()));
        self.poses.extend_from_slice(poses);
        let Some(last) = self.poses.last() else {
            return false;
        };
        let due = match self.last_sent {
            None => true,
            // A replacement of more than the newest pose (loop closure), a clock that went
            // backwards (a new run), or the interval passed.
            Some(t) => {
                (replaced && poses.len() > 1)
                    || last.stamp_ns < t
                    || last.stamp_ns - t >= PATH_INTERVAL_NS
            }
        };
        if due {
            self.last_sent = Some(last.stamp_ns);
        }
        due
    }

    /// At most `PATH_MAX_POSES` poses, evenly strided, the last one always included.
    fn decimated(&self) -> Vec<Pose2> {
        let n = self.poses.len();
        if n <= PATH_MAX_POSES {
            return self.poses.clone();
        }
        let stride = n.div_ceil(PATH_MAX_POSES - 1);
        let mut out: Vec<Pose2> = self.poses.iter().step_by(stride).copied().collect();
        if out.last() != self.poses.last() {
            out.extend(self.poses.last().copied());
        }
        out
    }

    /// The pose at exactly `stamp_ns`, if this path has one.
    fn at(&self, stamp_ns: u64) -> Option<Pose2> {
        // Stamps increase along a path; fall back to a scan if one does not.
        match self.poses.binary_search_by_key(&stamp_ns, |p| p.stamp_ns) {
            Ok(i) => Some(self.poses[i]),
            Err(_) => self
                .poses
                .iter()
                .rev()
                .find(|p| p.stamp_ns == stamp_ns)
                .copied(),
        }
    }
}

/// The last health report of one process.
#[derive(Debug, Default)]
struct ProcessHealth {
    pid: u32,
    counters: BTreeMap<String, u64>,
}

/// Geometry of a range-azimuth map, the key of the resampling table.
#[derive(Debug, Clone, Copy, PartialEq)]
struct MapGeometry {
    n_range: usize,
    n_azimuth: usize,
    range_bin_m: f32,
    azimuth_grid: u32,
    azimuth_first: f32,
    azimuth_step: f32,
}

impl MapGeometry {
    fn azimuth_at(&self, bin: f64) -> f64 {
        let v = self.azimuth_first as f64 + bin * self.azimuth_step as f64;
        if self.azimuth_grid == AZIMUTH_GRID_UNIFORM_SINE {
            v.clamp(-1.0, 1.0).asin()
        } else {
            v
        }
    }
    /// Fractional azimuth bin of an angle, `None` where the grid cannot represent it.
    fn azimuth_bin(&self, theta: f64) -> Option<f64> {
        let v = if self.azimuth_grid == AZIMUTH_GRID_UNIFORM_SINE {
            if theta.cos() < 0.0 {
                return None; // sin(θ) does not tell front from back
            }
            theta.sin()
        } else {
            theta
        };
        Some((v - self.azimuth_first as f64) / self.azimuth_step as f64)
    }
}

/// The Cartesian grid of a map geometry: for each cell, the index into the map or `u32::MAX`.
#[derive(Debug)]
struct GridTable {
    geometry: MapGeometry,
    origin: [f64; 2],
    cell_m: f64,
    columns: usize,
    rows: usize,
    index: Vec<u32>,
}

impl GridTable {
    fn new(g: MapGeometry) -> Self {
        let r_max = (g.n_range as f64 - 0.5) * g.range_bin_m as f64;
        let (a, b) = (g.azimuth_at(-0.5), g.azimuth_at(g.n_azimuth as f64 - 0.5));
        let (lo, hi) = (a.min(b), a.max(b));
        // Corners of the sector's bounding box: the apex, both edges, and any axis inside.
        let mut pts = vec![[0.0, 0.0], polar(r_max, lo), polar(r_max, hi)];
        for axis in [
            0.0,
            std::f64::consts::FRAC_PI_2,
            -std::f64::consts::FRAC_PI_2,
            std::f64::consts::PI,
            -std::f64::consts::PI,
        ] {
            if (lo..=hi).contains(&axis) {
                pts.push(polar(r_max, axis));
            }
        }
        let fold =
            |f: fn(f64, f64) -> f64, k: usize, init: f64| pts.iter().map(|p| p[k]).fold(init, f);
        let (x0, x1) = (fold(f64::min, 0, 0.0), fold(f64::max, 0, 0.0));
        let (y0, y1) = (fold(f64::min, 1, 0.0), fold(f64::max, 1, 0.0));
        let (w, h) = ((x1 - x0).max(1e-9), (y1 - y0).max(1e-9));
        let mut cell = (g.range_bin_m as f64).max((w * h / GRID_MAX_CELLS as f64).sqrt());
        let (mut columns, mut rows) = ((w / cell).ceil() as usize, (h / cell).ceil() as usize);
        while columns * rows > GRID_MAX_CELLS {
            cell *= 1.01;
            (columns, rows) = ((w / cell).ceil() as usize, (h / cell).ceil() as usize);
        }
        let mut index = Vec::with_capacity(columns * rows);
        for j in 0..rows {
            for i in 0..columns {
                let (x, y) = (x0 + (i as f64 + 0.5) * cell, y0 + (j as f64 + 0.5) * cell);
                let r_bin = (x.hypot(y) / g.range_bin_m as f64).round();
                let a_bin = g.azimuth_bin(y.atan2(x)).map(f64::round);
                index.push(match a_bin {
                    Some(a) if r_bin < g.n_range as f64 && a >= 0.0 && a < g.n_azimuth as f64 => {
                        (r_bin as usize * g.n_azimuth + a as usize) as u32
                    }
                    _ => u32::MAX,
                });
            }
        }
        Self {
            geometry: g,
            origin: [x0, y0],
            cell_m: cell,
            columns,
            rows,
            index,
        }
    }
}

fn polar(r: f64, theta: f64) -> [f64; 2] {
    [r * theta.cos(), r * theta.sin()]
}

/// Converts one sensor's raw messages to Foxglove messages; keeps what it needs across
/// messages (paths, last flags, health counters, the grid table).
#[derive(Debug)]
pub struct Converter {
    sensor: String,
    odom: PathState,
    map: PathState,
    ground_truth: PathState,
    /// Last flags seen per topic (only changes are logged).
    flags: BTreeMap<&'static str, u32>,
    health: BTreeMap<String, ProcessHealth>,
    grid: Option<GridTable>,
    /// The dB values of the last range-azimuth or range-Doppler map (reused, so a frame
    /// allocates no dB map).
    db_scratch: Vec<f32>,
    /// Messages a new split file must repeat to stand alone (the radar mount transform).
    latched: Vec<VizMessage>,
}

impl Converter {
    pub fn new(sensor: &str) -> Self {
        Self {
            sensor: sensor.to_owned(),
            odom: PathState::default(),
            map: PathState::default(),
            ground_truth: PathState::default(),
            flags: BTreeMap::new(),
            health: BTreeMap::new(),
            grid: None,
            db_scratch: Vec::new(),
            latched: Vec::new(),
        }
    }

    /// The radar's frame id: the sensor name.
    pub fn radar_frame(&self) -> &str {
        &self.sensor
    }

    /// What a new split file must start with (the latest radar mount transform).
    pub fn latched(&self) -> &[VizMessage] {
        &self.latched
    }

    /// Convert one raw message of `topic` (its header and element bytes). Appends to `out`
    /// only when the whole message converted; an error says why, and `out` is unchanged.
    pub fn convert(
        &mut self,
        topic: &str,
        header: &[u8],
        elements: &[u8],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let start = out.len();
        let r = self.dispatch(topic, header, elements, out);
        if r.is_err() {
            out.truncate(start);
        }
        r
    }

    fn dispatch(
        &mut self,
        topic: &str,
        header: &[u8],
        elements: &[u8],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        match topic {
            topics::Detections::NAME => {
                let Some((h, e)) = self.decode::<topics::Detections>(header, elements, out)? else {
                    return Ok(());
                };
                out.push(points(VizChannel::Detections, &h.stream, &e)?);
            }
            topics::Keypoints::NAME => {
                let Some((h, e)) = self.decode::<topics::Keypoints>(header, elements, out)? else {
                    return Ok(());
                };
                out.push(points(VizChannel::Keypoints, &h.stream, &e)?);
            }
            topics::Tracks::NAME => {
                let Some((h, e)) = self.decode::<topics::Tracks>(header, elements, out)? else {
                    return Ok(());
                };
                out.push(tracks(&h.stream, &e)?);
            }
            topics::RangeAzimuth::NAME => {
                let Some((h, e)) = self.decode::<topics::RangeAzimuth>(header, elements, out)?
                else {
                    return Ok(());
                };
                self.range_azimuth(&h, &e, out)?;
            }
            topics::RangeDoppler::NAME => {
                let Some((h, e)) = self.decode::<topics::RangeDoppler>(header, elements, out)?
                else {
                    return Ok(());
                };
                self.range_doppler(&h, &e, out)?;
            }
            topics::Trajectory::NAME => {
                let Some((h, e)) = self.decode::<topics::Trajectory>(header, elements, out)? else {
                    return Ok(());
                };
                self.trajectory(&h, &e, out)?;
            }
            topics::GroundTruth::NAME => {
                let Some((_, e)) = self.decode::<topics::GroundTruth>(header, elements, out)?
                else {
                    return Ok(());
                };
                self.ground_truth(&e, out)?;
            }
            topics::Odometry::NAME => {
                let Some((h, e)) = self.decode::<topics::Odometry>(header, elements, out)? else {
                    return Ok(());
                };
                if h.stream.flags & (FLAG_INVALID | FLAG_FALLBACK) != 0 {
                    for s in &e {
                        let text = format!(
                            "odometry step {} -> {} flagged {}: dx {:.4} m, dy {:.4} m, dyaw \
                             {:.3} deg, {} points, residual {:.4}",
                            fmt_stamp(s.from_stamp_ns),
                            fmt_stamp(s.to_stamp_ns),
                            flag_names(h.stream.flags).join("+"),
                            s.dx_m,
                            s.dy_m,
                            s.dyaw_rad.to_degrees(),
                            s.points_used,
                            s.residual
                        );
                        out.push(log(
                            s.to_stamp_ns,
                            fg::log::Level::Warning,
                            "egoradar.odometry",
                            text,
                        )?);
                    }
                }
            }
            topics::LoopClosures::NAME => {
                let Some((h, e)) = self.decode::<topics::LoopClosures>(header, elements, out)?
                else {
                    return Ok(());
                };
                for l in &e {
                    let text = format!(
                        "loop closure: frame {} ({}) -> frame {} ({}): dx {:.3} m, dy {:.3} m, \
                         dyaw {:.2} deg, score {:.3}",
                        l.from_seq,
                        fmt_stamp(l.from_stamp_ns),
                        l.to_seq,
                        fmt_stamp(l.to_stamp_ns),
                        l.dx_m,
                        l.dy_m,
                        l.dyaw_rad.to_degrees(),
                        l.score
                    );
                    out.push(log(
                        h.stream.stamp_ns,
                        fg::log::Level::Info,
                        "egoradar.optimiser",
                        text,
                    )?);
                }
            }
            topics::RadarConfigTopic::NAME => {
                let Some((h, e)) =
                    self.decode::<topics::RadarConfigTopic>(header, elements, out)?
                else {
                    return Ok(());
                };
                self.config(&h, &e, out)?;
            }
            topics::Health::NAME => {
                let Some((h, e)) = self.decode::<topics::Health>(header, elements, out)? else {
                    return Ok(());
                };
                self.health(&h, &e, out)?;
            }
            // Raw ADC cubes and descriptors have no Foxglove schema that shows them better than
            // their raw channel; only their flags are logged.
            topics::Cube::NAME => self.header_only::<topics::Cube>(header, elements, out)?,
            topics::Descriptor::NAME => {
                self.header_only::<topics::Descriptor>(header, elements, out)?
            }
            other => return Err(format!("unknown topic `{other}`")),
        }
        Ok(())
    }

    /// Decode, check the element count, and log a change of the message's flags. `None` for
    /// an end-of-stream marker (control, not data).
    #[allow(clippy::type_complexity)]
    fn decode<T: Topic>(
        &mut self,
        header: &[u8],
        elements: &[u8],
        out: &mut Vec<VizMessage>,
    ) -> Result<Option<(T::Header, Vec<T::Element>)>, String> {
        let (h, mut e) = decode_message::<T>(header, elements)?;
        let s = *h.stream();
        if s.is_end_of_stream() {
            return Ok(None);
        }
        check_count(&s, e.len())?;
        e.truncate(s.count as usize);
        self.note_flags::<T>(&s, out)?;
        Ok(Some((h, e)))
    }

    /// For topics with nothing to draw: check the header and log its flags, without copying
    /// the elements (a cube is megabytes).
    fn header_only<T: Topic>(
        &mut self,
        header: &[u8],
        elements: &[u8],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let (h, _) = decode_message::<T>(header, &[])?;
        let s = *h.stream();
        let size = core::mem::size_of::<T::Element>();
        if size == 0 || !elements.len().is_multiple_of(size) {
            return Err(format!(
                "{} element bytes are not a whole number of {}",
                elements.len(),
                T::element_type_name()
            ));
        }
        if s.is_end_of_stream() {
            return Ok(());
        }
        check_count(&s, elements.len() / size)?;
        self.note_flags::<T>(&s, out)
    }

    /// Log a change of a topic's flags (set: warning; cleared: info).
    fn note_flags<T: Topic>(
        &mut self,
        s: &StreamHeader,
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let flags = s.flags & !FLAG_END_OF_STREAM;
        let before = self.flags.insert(T::NAME, flags).unwrap_or(0);
        if flags != before {
            let (level, text) = if flags != 0 {
                (
                    fg::log::Level::Warning,
                    format!(
                        "{}: message {} ({}) flagged {}",
                        T::NAME,
                        s.seq,
                        fmt_stamp(s.stamp_ns),
                        flag_names(flags).join("+")
                    ),
                )
            } else {
                (
                    fg::log::Level::Info,
                    format!(
                        "{}: flags {} cleared at message {} ({})",
                        T::NAME,
                        flag_names(before).join("+"),
                        s.seq,
                        fmt_stamp(s.stamp_ns)
                    ),
                )
            };
            out.push(log(
                s.stamp_ns,
                level,
                &format!("egoradar.{}", T::NAME),
                text,
            )?);
        }
        Ok(())
    }

    fn range_azimuth(
        &mut self,
        h: &RangeAzimuthHeader,
        map: &[f32],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let g = MapGeometry {
            n_range: h.n_range as usize,
            n_azimuth: h.n_azimuth as usize,
            range_bin_m: h.range_bin_m,
            azimuth_grid: h.azimuth_grid,
            azimuth_first: h.azimuth_first,
            azimuth_step: h.azimuth_step,
        };
        if g.n_range == 0
            || g.n_azimuth == 0
            || g.n_range.saturating_mul(g.n_azimuth) > MAX_MAP_CELLS
        {
            return Err(format!(
                "range-azimuth map of {} x {} bins",
                g.n_range, g.n_azimuth
            ));
        }
        if map.len() != g.n_range * g.n_azimuth {
            return Err(format!(
                "range-azimuth map holds {} values, {} x {} expected",
                map.len(),
                g.n_range,
                g.n_azimuth
            ));
        }
        if !(g.range_bin_m.is_finite() && g.range_bin_m > 0.0) {
            return Err(format!("range bin of {} m", g.range_bin_m));
        }
        if !(g.azimuth_first.is_finite() && g.azimuth_step.is_finite() && g.azimuth_step != 0.0) {
            return Err(format!(
                "azimuth grid first {} step {}",
                g.azimuth_first, g.azimuth_step
            ));
        }
        if g.azimuth_grid != AZIMUTH_GRID_UNIFORM_ANGLE
            && g.azimuth_grid != AZIMUTH_GRID_UNIFORM_SINE
        {
            return Err(format!("unknown azimuth grid kind {}", g.azimuth_grid));
        }
        let stamp = h.stream.stamp_ns;
        let ts = timestamp(stamp)?;
        // dB once per cell, shared by the image and the grid.
        let mut db = std::mem::take(&mut self.db_scratch);
        fill_db(map, &mut db);
        let r = self.render_map(g, &db, ts, stamp, out);
        self.db_scratch = db;
        r
    }

    fn range_doppler(
        &mut self,
        h: &RangeDopplerHeader,
        map: &[f32],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let (n_range, n_doppler) = (h.n_range as usize, h.n_doppler as usize);
        if n_range == 0 || n_doppler == 0 || n_range.saturating_mul(n_doppler) > MAX_MAP_CELLS {
            return Err(format!("range-Doppler map of {n_range} x {n_doppler} bins"));
        }
        if map.len() != n_range * n_doppler {
            return Err(format!(
                "range-Doppler map holds {} values, {n_range} x {n_doppler} expected",
                map.len()
            ));
        }
        if !(h.range_bin_m.is_finite() && h.range_bin_m > 0.0) {
            return Err(format!("range bin of {} m", h.range_bin_m));
        }
        if !(h.doppler_bin_mps.is_finite()
            && h.doppler_bin_mps > 0.0
            && h.doppler_first_mps.is_finite())
        {
            return Err(format!(
                "Doppler axis first {} m/s step {} m/s",
                h.doppler_first_mps, h.doppler_bin_mps
            ));
        }
        let stamp = h.stream.stamp_ns;
        let ts = timestamp(stamp)?;
        let mut db = std::mem::take(&mut self.db_scratch);
        fill_db(map, &mut db);
        // Columns in message order: the message's Doppler axis already runs from negative to
        // positive velocity, left to right.
        let pixels = b_scope(&db, n_doppler, n_range, false);
        self.db_scratch = db;
        let image = self.mono8(ts, n_doppler, n_range, pixels);
        out.push(message(VizChannel::RangeDopplerImage, stamp, &image)?);
        Ok(())
    }

    /// A `width × height` 8-bit grey image in the radar's frame, rows packed.
    fn mono8(
        &self,
        ts: fg::Timestamp,
        width: usize,
        height: usize,
        pixels: Vec<u8>,
    ) -> fg::RawImage {
        fg::RawImage {
            timestamp: Some(ts),
            frame_id: self.sensor.clone(),
            width: width as u32,
            height: height as u32,
            encoding: "mono8".into(),
            step: width as u32,
            data: pixels.into(),
        }
    }

    fn render_map(
        &mut self,
        g: MapGeometry,
        db: &[f32],
        ts: fg::Timestamp,
        stamp: u64,
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        // B-scope image: top row the farthest range, leftmost column the leftmost azimuth.
        let (w, hgt) = (g.n_azimuth, g.n_range);
        let pixels = b_scope(db, w, hgt, g.azimuth_step > 0.0);
        let image = self.mono8(ts, w, hgt, pixels);
        out.push(message(VizChannel::RangeAzimuthImage, stamp, &image)?);

        // Cartesian grid in the radar frame.
        if self.grid.as_ref().is_none_or(|t| t.geometry != g) {
            self.grid = Some(GridTable::new(g));
        }
        let Some(t) = self.grid.as_ref() else {
            return Ok(());
        };
        let mut data = Vec::with_capacity(t.index.len() * 4);
        for &i in &t.index {
            let v = if i == u32::MAX {
                f32::NAN
            } else {
                db[i as usize]
            };
            data.extend_from_slice(&v.to_le_bytes());
        }
        let grid = fg::Grid {
            timestamp: Some(ts),
            frame_id: self.sensor.clone(),
            pose: Some(pose3(t.origin[0], t.origin[1], 0.0, 0.0)),
            column_count: t.columns as u32,
            cell_size: Some(fg::Vector2 {
                x: t.cell_m,
                y: t.cell_m,
            }),
            row_stride: (t.columns * 4) as u32,
            cell_stride: 4,
            fields: vec![field("power_db", 0)],
            data: data.into(),
        };
        debug_assert_eq!(grid.data.len(), t.rows * t.columns * 4);
        out.push(message(VizChannel::RangeAzimuthGrid, stamp, &grid)?);
        Ok(())
    }

    fn trajectory(
        &mut self,
        h: &TrajectoryHeader,
        poses: &[PoseStamped],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let (frame, pose_ch, path_ch) = match h.frame {
            FRAME_ODOM => (ODOM_FRAME, VizChannel::PoseOdom, VizChannel::PathOdom),
            FRAME_MAP => (MAP_FRAME, VizChannel::PoseMap, VizChannel::PathMap),
            other => return Err(format!("trajectory in unknown frame {other}")),
        };
        let poses: Vec<Pose2> = poses
            .iter()
            .map(|p| Pose2 {
                stamp_ns: p.stamp_ns,
                x: p.x_m,
                y: p.y_m,
                yaw: p.yaw_rad,
            })
            .collect();
        if let Some(bad) = poses
            .iter()
            .find(|p| !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()))
        {
            return Err(format!(
                "non-finite pose ({}, {}, {}) at {}",
                bad.x,
                bad.y,
                bad.yaw,
                fmt_stamp(bad.stamp_ns)
            ));
        }
        let Some(&last) = poses.last() else {
            return Ok(());
        };
        let ts = timestamp(last.stamp_ns)?;
        out.push(message(
            pose_ch,
            last.stamp_ns,
            &fg::PoseInFrame {
                timestamp: Some(ts),
                frame_id: frame.into(),
                pose: Some(pose3(last.x, last.y, 0.0, last.yaw)),
            },
        )?);
        let transform = if h.frame == FRAME_ODOM {
            Some((ODOM_FRAME, BASE_FRAME, last.x, last.y, last.yaw))
        } else {
            // map -> odom = (map -> base_link) ∘ (odom -> base_link)⁻¹, at the same instant.
            self.odom.at(last.stamp_ns).map(|o| {
                let t = compose([last.x, last.y, last.yaw], inverse([o.x, o.y, o.yaw]));
                (MAP_FRAME, ODOM_FRAME, t[0], t[1], t[2])
            })
        };
        if let Some((parent, child, x, y, yaw)) = transform {
            out.push(frame_transform(
                last.stamp_ns,
                parent,
                child,
                x,
                y,
                0.0,
                yaw,
            )?);
        }
        let path = if h.frame == FRAME_ODOM {
            &mut self.odom
        } else {
            &mut self.map
        };
        if path.update(h.first_index as usize, &poses) {
            out.push(path_message(path_ch, frame, path, ts, last.stamp_ns)?);
        }
        Ok(())
    }

    fn ground_truth(
        &mut self,
        poses: &[GroundTruthPose],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        for p in poses {
            if !(p.x_m.is_finite()
                && p.y_m.is_finite()
                && p.z_m.is_finite()
                && p.yaw_rad.is_finite())
            {
                return Err(format!(
                    "non-finite ground truth at {}",
                    fmt_stamp(p.stamp_ns)
                ));
            }
            out.push(message(
                VizChannel::GroundTruthPose,
                p.stamp_ns,
                &fg::PoseInFrame {
                    timestamp: Some(timestamp(p.stamp_ns)?),
                    frame_id: ODOM_FRAME.into(),
                    pose: Some(pose3(p.x_m, p.y_m, p.z_m, p.yaw_rad)),
                },
            )?);
        }
        let Some(last) = poses.last() else {
            return Ok(());
        };
        let added: Vec<Pose2> = poses
            .iter()
            .map(|p| Pose2 {
                stamp_ns: p.stamp_ns,
                x: p.x_m,
                y: p.y_m,
                yaw: p.yaw_rad,
            })
            .collect();
        let n = self.ground_truth.poses.len();
        if self.ground_truth.update(n, &added) {
            out.push(path_message(
                VizChannel::GroundTruthPath,
                ODOM_FRAME,
                &self.ground_truth,
                timestamp(last.stamp_ns)?,
                last.stamp_ns,
            )?);
        }
        Ok(())
    }

    fn config(
        &mut self,
        h: &ConfigHeader,
        text: &[u8],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let text =
            std::str::from_utf8(text).map_err(|e| format!("configuration is not UTF-8: {e}"))?;
        let radar = RadarConfig::from_toml(text).map_err(|e| e.to_string())?;
        let stamp = h.stream.stamp_ns;
        let m = radar.mount;
        let tf = frame_transform(
            stamp,
            BASE_FRAME,
            &self.sensor,
            m.x_m,
            m.y_m,
            m.height_m,
            m.yaw_rad,
        )?;
        self.latched = vec![tf.clone()];
        out.push(tf);
        let summary = format!(
            "radar configuration {:016x} `{}`: {} TX x {} RX, {} samples, range bin {:.4} m, \
             max unambiguous range {:.2} m, velocity resolution {:.4} m/s (max {:.3} m/s), {:.1} \
             Hz; mounted at ({}, {}, {}) m, yaw {:.2} deg in {BASE_FRAME} (frame `{}`)",
            h.config_id,
            radar.name,
            radar.n_tx(),
            radar.n_rx(),
            radar.adc_samples,
            radar.range_bin_m(),
            radar.max_unambiguous_range_m(),
            radar.velocity_resolution_mps(),
            radar.max_velocity_mps(),
            radar.frame_rate_hz,
            m.x_m,
            m.y_m,
            m.height_m,
            m.yaw_rad.to_degrees(),
            self.sensor
        );
        out.push(log(
            stamp,
            fg::log::Level::Info,
            "egoradar.config",
            summary,
        )?);
        Ok(())
    }

    fn health(
        &mut self,
        h: &HealthHeader,
        counters: &[HealthCounter],
        out: &mut Vec<VizMessage>,
    ) -> Result<(), String> {
        let process = name32_str(&h.process).to_string();
        let stamp = h.stream.stamp_ns;
        let name = format!("egoradar.{process}");
        let now: BTreeMap<String, u64> = counters
            .iter()
            .map(|c| (name32_str(&c.name).to_string(), c.value))
            .collect();
        let mut lines = Vec::new();
        let prev = self.health.get(&process);
        match prev {
            None => lines.push((
                fg::log::Level::Info,
                format!(
                    "{process} (pid {}) reporting {} counters, {:.1} MiB private memory",
                    h.pid,
                    now.len(),
                    h.rss_private_bytes as f64 / (1024.0 * 1024.0)
                ),
            )),
            Some(p) if p.pid != h.pid => lines.push((
                fg::log::Level::Warning,
                format!("{process} restarted: pid {} -> {}", p.pid, h.pid),
            )),
            _ => {}
        }
        // A restarted process counts from zero again.
        let restarted = prev.is_some_and(|p| p.pid != h.pid);
        for (counter, &value) in &now {
            if !signals_loss(counter) {
                continue;
            }
            let before = match prev {
                Some(p) if !restarted => p.counters.get(counter).copied().unwrap_or(0),
                _ => 0,
            };
            if value > before {
                lines.push((
                    fg::log::Level::Warning,
                    format!("{process}: {counter} +{} (total {value})", value - before),
                ));
            }
        }
        for (level, text) in lines {
            out.push(log(stamp, level, &name, text)?);
        }
        self.health.insert(
            process,
            ProcessHealth {
                pid: h.pid,
                counters: now,
            },
        );
        Ok(())
    }

    /// A `Log` saying a message could not be converted (the raw message was written).
    pub fn failure_log(
        &self,
        stamp_ns: u64,
        topic: &str,
        seq: u64,
        reason: &str,
    ) -> Result<VizMessage, String> {
        log(
            stamp_ns,
            fg::log::Level::Error,
            // Not `egoradar.recorder`: that is the recorder process's own health.
            "egoradar.recorder.foxglove",
            format!(
                "{topic} message {seq}: not converted for Foxglove ({reason}); the raw message \
                 is recorded"
            ),
        )
    }
}

/// `10 log10` of each cell of a linear power map into `db` (reused), NaN where there is no
/// power.
fn fill_db(map: &[f32], db: &mut Vec<f32>) {
    db.clear();
    db.extend(map.iter().map(|&p| {
        if p > 0.0 && p.is_finite() {
            10.0 * p.log10()
        } else {
            f32::NAN
        }
    }));
}

/// A mono8 B-scope of a `[range][column]` dB map: top row the farthest range; columns in map
/// order, or reversed if `reverse_columns`; 255 the map's peak, 0 `IMAGE_DYNAMIC_RANGE_DB`
/// below it or less.
fn b_scope(db: &[f32], columns: usize, rows: usize, reverse_columns: bool) -> Vec<u8> {
    let peak = db.iter().copied().fold(f32::NAN, f32::max);
    let floor = peak - IMAGE_DYNAMIC_RANGE_DB;
    let mut pixels = vec![0u8; columns * rows];
    for (row, line) in pixels.chunks_exact_mut(columns).enumerate() {
        let r = rows - 1 - row;
        for (col, px) in line.iter_mut().enumerate() {
            let c = if reverse_columns {
                columns - 1 - col
            } else {
                col
            };
            let v = (db[r * columns + c] - floor) / IMAGE_DYNAMIC_RANGE_DB * 255.0;
            // NaN (no power, or no peak at all) stays 0.
            *px = if v.is_nan() {
                0
            } else {
                v.clamp(0.0, 255.0).round() as u8
            };
        }
    }
    pixels
}

fn check_count(s: &StreamHeader, held: usize) -> Result<(), String> {
    if s.count as usize > held {
        return Err(format!(
            "header counts {} elements, the message holds {held}",
            s.count
        ));
    }
    Ok(())
}

/// Health counters that count loss or trouble (each increase is logged).
fn signals_loss(counter: &str) -> bool {
    [
        ".missed",
        ".dropped",
        "queue_full",
        "error",
        "errors",
        "invalid",
        "flagged",
    ]
    .iter()
    .any(|s| counter.ends_with(s))
}

fn fmt_stamp(ns: u64) -> String {
    format!("t = {}.{:09} s", ns / 1_000_000_000, ns % 1_000_000_000)
}

fn timestamp(ns: u64) -> Result<fg::Timestamp, String> {
    u32::try_from(ns / 1_000_000_000)
        .ok()
        .and_then(|s| fg::Timestamp::new_checked(s, (ns % 1_000_000_000) as u32))
        .ok_or_else(|| format!("time {ns} ns does not fit a Foxglove timestamp"))
}

fn encode<M: Encode>(m: &M) -> Result<Vec<u8>, String> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(256));
    m.encode(&mut buf).map_err(|e| e.to_string())?;
    Ok(buf)
}

fn message<M: Encode>(channel: VizChannel, stamp_ns: u64, m: &M) -> Result<VizMessage, String> {
    Ok(VizMessage {
        channel,
        stamp_ns,
        data: encode(m)?,
    })
}

fn log(
    stamp_ns: u64,
    level: fg::log::Level,
    name: &str,
    text: String,
) -> Result<VizMessage, String> {
    message(
        VizChannel::Log,
        stamp_ns,
        &fg::Log {
            timestamp: Some(timestamp(stamp_ns)?),
            level: level as i32,
            message: text,
            name: name.into(),
            file: String::new(),
            line: 0,
        },
    )
}

/// Rotation about z by `yaw` as a unit quaternion.
fn yaw_quaternion(yaw: f64) -> fg::Quaternion {
    let (s, c) = (0.5 * yaw).sin_cos();
    fg::Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

fn pose3(x: f64, y: f64, z: f64, yaw: f64) -> fg::Pose {
    fg::Pose {
        position: Some(fg::Vector3 { x, y, z }),
        orientation: Some(yaw_quaternion(yaw)),
    }
}

fn compose(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    let (s, c) = a[2].sin_cos();
    [
        a[0] + c * b[0] - s * b[1],
        a[1] + s * b[0] + c * b[1],
        a[2] + b[2],
    ]
}

fn inverse(a: [f64; 3]) -> [f64; 3] {
    let (s, c) = a[2].sin_cos();
    [-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]]
}

fn frame_transform(
    stamp_ns: u64,
    parent: &str,
    child: &str,
    x: f64,
    y: f64,
    z: f64,
    yaw: f64,
) -> Result<VizMessage, String> {
    message(
        VizChannel::Transforms,
        stamp_ns,
        &fg::FrameTransform {
            timestamp: Some(timestamp(stamp_ns)?),
            parent_frame_id: parent.into(),
            child_frame_id: child.into(),
            translation: Some(fg::Vector3 { x, y, z }),
            rotation: Some(yaw_quaternion(yaw)),
        },
    )
}

fn path_message(
    channel: VizChannel,
    frame: &str,
    path: &PathState,
    ts: fg::Timestamp,
    stamp_ns: u64,
) -> Result<VizMessage, String> {
    message(
        channel,
        stamp_ns,
        &fg::PosesInFrame {
            timestamp: Some(ts),
            frame_id: frame.into(),
            poses: path
                .decimated()
                .iter()
                .map(|p| pose3(p.x, p.y, 0.0, p.yaw))
                .collect(),
        },
    )
}

fn field(name: &str, offset: u32) -> fg::PackedElementField {
    fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: fg::packed_element_field::NumericType::Float32 as i32,
    }
}

/// Bytes per point of the detection clouds: eight float32 fields.
pub const POINT_STRIDE: usize = 32;
/// Field names of the detection clouds, in byte order.
pub const POINT_FIELDS: [&str; 8] = [
    "x",
    "y",
    "z",
    "range",
    "azimuth",
    "radial_velocity",
    "power_db",
    "snr_db",
];

fn points(channel: VizChannel, s: &StreamHeader, d: &[Detection]) -> Result<VizMessage, String> {
    let mut data = Vec::with_capacity(d.len() * POINT_STRIDE);
    for p in d {
        for v in [
            p.x_m,
            p.y_m,
            p.z_m,
            p.range_m,
            p.azimuth_rad,
            p.radial_velocity_mps,
            p.power_db,
            p.snr_db,
        ] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let cloud = fg::PointCloud {
        timestamp: Some(timestamp(s.stamp_ns)?),
        frame_id: BASE_FRAME.into(),
        pose: Some(pose3(0.0, 0.0, 0.0, 0.0)),
        point_stride: POINT_STRIDE as u32,
        fields: POINT_FIELDS
            .iter()
            .enumerate()
            .map(|(i, n)| field(n, 4 * i as u32))
            .collect(),
        data: data.into(),
    };
    message(channel, s.stamp_ns, &cloud)
}

fn colour(r: f64, g: f64, b: f64, a: f64) -> Option<fg::Color> {
    Some(fg::Color { r, g, b, a })
}

fn tracks(s: &StreamHeader, tracks: &[Track]) -> Result<VizMessage, String> {
    let ts = timestamp(s.stamp_ns)?;
    let mut entities = Vec::with_capacity(tracks.len());
    for t in tracks {
        let (x, y) = (t.x_m as f64, t.y_m as f64);
        let (vx, vy) = (t.vx_mps as f64, t.vy_mps as f64);
        if !(x.is_finite() && y.is_finite() && vx.is_finite() && vy.is_finite()) {
            return Err(format!("track {} has a non-finite state", t.id));
        }
        let (state, c) = match t.state {
            TRACK_CONFIRMED => ("confirmed", colour(0.2, 0.85, 0.2, 0.8)),
            TRACK_TENTATIVE => ("tentative", colour(0.95, 0.8, 0.1, 0.8)),
            TRACK_COASTING => ("coasting", colour(0.6, 0.6, 0.6, 0.8)),
            _ => ("unknown", colour(0.9, 0.2, 0.9, 0.8)),
        };
        // 2σ ellipse of the position covariance: eigen-decomposition of the 2 x 2 block.
        let (a, b, d) = (
            t.covariance[0] as f64,
            t.covariance[1] as f64,
            t.covariance[5] as f64,
        );
        let mean = 0.5 * (a + d);
        let rad = (0.25 * (a - d) * (a - d) + b * b).sqrt();
        let (l1, l2) = ((mean + rad).max(0.0), (mean - rad).max(0.0));
        let angle = 0.5 * (2.0 * b).atan2(a - d);
        let mut cylinders = Vec::new();
        if l1.is_finite() && l2.is_finite() && angle.is_finite() {
            cylinders.push(fg::CylinderPrimitive {
                pose: Some(pose3(x, y, 0.0, angle)),
                size: Some(fg::Vector3 {
                    x: (4.0 * l1.sqrt()).max(0.01),
                    y: (4.0 * l2.sqrt()).max(0.01),
                    z: 0.02,
                }),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: c,
            });
        }
        let speed = vx.hypot(vy);
        let arrows = if speed > 1e-3 {
            vec![fg::ArrowPrimitive {
                pose: Some(pose3(x, y, 0.0, vy.atan2(vx))),
                shaft_length: speed,
                shaft_diameter: 0.01,
                head_length: 0.04,
                head_diameter: 0.03,
                color: c,
            }]
        } else {
            Vec::new()
        };
        let kv = |k: &str, v: String| fg::KeyValuePair {
            key: k.into(),
            value: v,
        };
        entities.push(fg::SceneEntity {
            timestamp: Some(ts),
            frame_id: BASE_FRAME.into(),
            id: format!("track/{}", t.id),
            lifetime: None,
            frame_locked: false,
            metadata: vec![
                kv("state", state.into()),
                kv("hits", t.hits.to_string()),
                kv("misses", t.misses.to_string()),
                kv("vx_mps", format!("{vx:.4}")),
                kv("vy_mps", format!("{vy:.4}")),
                kv("power_db", format!("{:.2}", t.power_db)),
            ],
            arrows,
            cylinders,
            texts: vec![fg::TextPrimitive {
                pose: Some(pose3(x, y, 0.1, 0.0)),
                billboard: true,
                font_size: 12.0,
                scale_invariant: true,
                color: colour(1.0, 1.0, 1.0, 1.0),
                text: t.id.to_string(),
            }],
            ..Default::default()
        });
    }
    let update = fg::SceneUpdate {
        deletions: vec![fg::SceneEntityDeletion {
            timestamp: Some(ts),
            r#type: fg::scene_entity_deletion::Type::All as i32,
            id: String::new(),
        }],
        entities,
    };
    message(VizChannel::Tracks, s.stamp_ns, &update)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_has_a_well_known_protobuf_schema() {
        for c in VizChannel::ALL {
            let s = c.schema().unwrap();
            assert!(s.name.starts_with("foxglove."), "{}", s.name);
            assert_eq!(s.encoding, "protobuf");
            assert!(!s.data.is_empty());
            assert!(c.topic("radar0").starts_with("/foxglove/radar0/"));
        }
    }

    #[test]
    fn paths_are_decimated_and_keep_the_last_pose() {
        let mut p = PathState::default();
        let poses: Vec<Pose2> = (0..5000u64)
            .map(|i| Pose2 {
                stamp_ns: i * 100_000_000,
                x: i as f64,
                y: 0.0,
                yaw: 0.0,
            })
            .collect();
        assert!(p.update(0, &poses[..1]));
        // 0.1 s later: not due; 1 s after the last send: due.
        assert!(!p.update(1, &poses[1..2]));
        for (i, pose) in poses.iter().enumerate().skip(2) {
            p.update(i, std::slice::from_ref(pose));
        }
        let d = p.decimated();
        assert!(d.len() <= PATH_MAX_POSES, "{}", d.len());
        assert_eq!(d.last(), poses.last());
        assert_eq!(d[0], poses[0]);
        // A full replacement (loop closure) is due at once and replaces the poses.
        let moved: Vec<Pose2> = poses.iter().map(|q| Pose2 { y: 1.0, ..*q }).collect();
        assert!(p.update(0, &moved));
        assert_eq!(p.poses.len(), 5000);
        assert!(p.poses.iter().all(|q| q.y == 1.0));
        assert_eq!(p.at(poses[77].stamp_ns).unwrap().x, 77.0);
        assert!(p.at(1).is_none());
    }

    #[test]
    fn the_grid_table_maps_cells_to_the_right_bins() {
        let g = MapGeometry {
            n_range: 100,
            n_azimuth: 61,
            range_bin_m: 0.1,
            azimuth_grid: AZIMUTH_GRID_UNIFORM_ANGLE,
            azimuth_first: -60f32.to_radians(),
            azimuth_step: 2f32.to_radians(),
        };
        let t = GridTable::new(g);
        assert!(t.columns * t.rows <= GRID_MAX_CELLS);
        assert!((t.cell_m - 0.1).abs() < 1e-6, "{}", t.cell_m);
        // The cell whose centre is nearest to 5 m at +20° holds range bin 50, azimuth bin 40.
        let (x, y) = (
            5.0 * 20f64.to_radians().cos(),
            5.0 * 20f64.to_radians().sin(),
        );
        let i = ((x - t.origin[0]) / t.cell_m) as usize;
        let j = ((y - t.origin[1]) / t.cell_m) as usize;
        let idx = t.index[j * t.columns + i];
        assert_ne!(idx, u32::MAX);
        let (r, a) = (idx as usize / 61, idx as usize % 61);
        assert!((r as i64 - 50).abs() <= 1, "range bin {r}");
        assert!((a as i64 - 40).abs() <= 1, "azimuth bin {a}");
        // The grid starts at the radar (nothing behind it), and beyond ±61° nothing is mapped.
        assert!(t.origin[0].abs() < 1e-9);
        let (x, y) = (
            2.0 * 80f64.to_radians().cos(),
            2.0 * 80f64.to_radians().sin(),
        );
        let i = ((x - t.origin[0]) / t.cell_m) as usize;
        let j = ((y - t.origin[1]) / t.cell_m) as usize;
        assert_eq!(t.index[j * t.columns + i], u32::MAX);
    }

    #[test]
    fn health_logs_loss_and_restarts_only() {
        let mut c = Converter::new("radar0");
        let report = |pid: u32, missed: u64, received: u64| {
            let h = HealthHeader {
                stream: StreamHeader {
                    seq: 0,
                    stamp_ns: 5,
                    capture_ns: 0,
                    flags: 0,
                    count: 2,
                },
                process: name32("dsp"),
                pid,
                ..Default::default()
            };
            let e = [
                HealthCounter {
                    name: name32("cube.missed"),
                    value: missed,
                },
                HealthCounter {
                    name: name32("cube.received"),
                    value: received,
                },
            ];
            (h, e)
        };
        let mut out = Vec::new();
        let (h, e) = report(10, 0, 5);
        c.health(&h, &e, &mut out).unwrap();
        assert_eq!(out.len(), 1); // first report
        let (h, e) = report(10, 0, 9);
        c.health(&h, &e, &mut out).unwrap();
        assert_eq!(out.len(), 1); // received grew: nothing to say
        let (h, e) = report(10, 3, 12);
        c.health(&h, &e, &mut out).unwrap();
        assert_eq!(out.len(), 2); // missed +3
        let (h, e) = report(11, 1, 1);
        c.health(&h, &e, &mut out).unwrap();
        assert_eq!(out.len(), 4); // restart, and missed +1 counted from zero
    }
}
