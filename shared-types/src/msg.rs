//! Zero-copy message types. Every topic is an iceoryx2 user header (a `repr(C)` struct that
//! starts with a [`StreamHeader`]) plus a slice of `repr(C)` elements. The type names carry a
//! layout version: change a layout, bump the `vN`.

use iceoryx2::prelude::ZeroCopySend;

/// Header flag: the last message of a finite stream. Carries no elements.
pub const FLAG_END_OF_STREAM: u32 = 1 << 0;
/// Header flag: the content is not trustworthy (bad input, degenerate geometry).
pub const FLAG_INVALID: u32 = 1 << 1;
/// Header flag: some input samples were lost and zero-filled.
pub const FLAG_LOST_SAMPLES: u32 = 1 << 2;
/// Header flag: some input samples were at ADC full scale.
pub const FLAG_SATURATED: u32 = 1 << 3;
/// Header flag: the input held NaN or infinite values.
pub const FLAG_NON_FINITE: u32 = 1 << 4;
/// Header flag: the value is a fallback (e.g. constant velocity), not a measurement.
pub const FLAG_FALLBACK: u32 = 1 << 5;
/// Header flag: frames before this one are missing (a process of the pipeline restarted or
/// stalled); the value spans the gap.
pub const FLAG_GAP: u32 = 1 << 6;

/// Names of the header flags, for logs and `topics echo`.
pub fn flag_names(flags: u32) -> Vec<&'static str> {
    [
        (FLAG_END_OF_STREAM, "end_of_stream"),
        (FLAG_INVALID, "invalid"),
        (FLAG_LOST_SAMPLES, "lost_samples"),
        (FLAG_SATURATED, "saturated"),
        (FLAG_NON_FINITE, "non_finite"),
        (FLAG_FALLBACK, "fallback"),
        (FLAG_GAP, "gap"),
    ]
    .into_iter()
    .filter(|(bit, _)| flags & bit != 0)
    .map(|(_, name)| name)
    .collect()
}

/// The common prefix of every user header.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.StreamHeader.v2")]
pub struct StreamHeader {
    /// Per-publisher sequence number, starting at 0, +1 per message; gaps are misses.
    pub seq: u64,
    /// Sensor time of the data (start of the frame), ns.
    pub stamp_ns: u64,
    /// Wall-clock time (ns since the Unix epoch) at which the capture had this frame, carried
    /// unchanged through every stage: a message's age on arrival is `now - capture_ns`. The
    /// node kit fills it (0 = unknown, e.g. an end of stream before any frame).
    pub capture_ns: u64,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Number of valid elements in the payload slice.
    pub count: u32,
}

impl StreamHeader {
    pub fn is_end_of_stream(&self) -> bool {
        self.flags & FLAG_END_OF_STREAM != 0
    }
}

/// Access to the common prefix of a user header.
pub trait HasStream {
    fn stream(&self) -> &StreamHeader;
    fn stream_mut(&mut self) -> &mut StreamHeader;
}

macro_rules! has_stream {
    ($($t:ty),* $(,)?) => {$(
        impl HasStream for $t {
            fn stream(&self) -> &StreamHeader { &self.stream }
            fn stream_mut(&mut self) -> &mut StreamHeader { &mut self.stream }
        }
    )*};
}

/// Sample format of a cube.
pub const SAMPLE_FORMAT_COMPLEX: u32 = 0;
/// Real ADC: `im` is zero.
pub const SAMPLE_FORMAT_REAL: u32 = 1;

/// Raw ADC cube of one frame. Layout of the elements: `[chirp][rx][sample]`, chirp =
/// `loop * n_tx + tx_slot` (TDM order of the configuration), the order TI's DCA1000 delivers.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.CubeHeader.v2")]
pub struct CubeHeader {
    pub stream: StreamHeader,
    /// `RadarConfig::id()` of the configuration that shaped this cube.
    pub config_id: u64,
    pub n_samples: u32,
    pub n_loops: u32,
    pub n_tx: u32,
    pub n_rx: u32,
    pub sample_format: u32,
    /// Samples zero-filled because their packets were lost.
    pub lost_samples: u32,
    /// Samples at ADC full scale.
    pub saturated_samples: u32,
    pub _reserved: u32,
}

/// One complex int16 ADC sample.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.ComplexI16.v1")]
pub struct ComplexI16 {
    pub re: i16,
    pub im: i16,
}

/// The radar configuration as TOML text (the elements are its UTF-8 bytes), published with
/// history so that late-joining subscribers get it.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.ConfigHeader.v2")]
pub struct ConfigHeader {
    pub stream: StreamHeader,
    pub config_id: u64,
}

/// Azimuth grid kinds of a range-azimuth map.
pub const AZIMUTH_GRID_UNIFORM_ANGLE: u32 = 0;
/// Uniform in sin(azimuth), as an FFT beamformer gives.
pub const AZIMUTH_GRID_UNIFORM_SINE: u32 = 1;

/// Range-azimuth power spectrum P(R, θ), elements `[range][azimuth]` linear power (f32).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.RangeAzimuthHeader.v2")]
pub struct RangeAzimuthHeader {
    pub stream: StreamHeader,
    pub n_range: u32,
    pub n_azimuth: u32,
    pub range_bin_m: f32,
    pub azimuth_grid: u32,
    /// First grid value (angle in rad, or sine), and step.
    pub azimuth_first: f32,
    pub azimuth_step: f32,
}

/// Range-Doppler power map of one frame, elements `[range][doppler]` linear power (f32).
///
/// Each cell is `Σ_v |X_v(r, d)|²` over the `n_channels` virtual channels, where `X_v` is the
/// windowed range FFT followed by the windowed Doppler FFT over the chirp loops of one TX slot
/// (ADC counts², not normalised by the FFT lengths or the windows; the map the DSP's OS-CFAR
/// keypoints are found on). TDM-MIMO compensation only rotates phases, so it does not change
/// these powers; static clutter removal, when the DSP has it on, has already emptied the
/// zero-Doppler column.
///
/// Range bin `r` is at `r · range_bin_m` (the beat frequency's range; the range-Doppler
/// coupling `2 v_r f0 / c` is not removed). The Doppler axis is fftshifted, ordered from
/// negative (approaching) to positive (receding) radial velocity: column `j` is at
/// `doppler_first_mps + j · doppler_bin_mps`, with `doppler_first_mps = −⌊n_doppler / 2⌋ ·
/// doppler_bin_mps`, so zero velocity is column `⌊n_doppler / 2⌋` (for an even `n_doppler`
/// column 0 is `−v_max`, and `+v_max` is not represented: it aliases onto `−v_max`).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.RangeDopplerHeader.v2")]
pub struct RangeDopplerHeader {
    pub stream: StreamHeader,
    pub n_range: u32,
    /// Doppler bins: the chirp loops of the frame.
    pub n_doppler: u32,
    pub range_bin_m: f32,
    /// Radial velocity per Doppler bin, m/s.
    pub doppler_bin_mps: f32,
    /// Radial velocity of column 0, m/s (negative: approaching).
    pub doppler_first_mps: f32,
    /// Virtual channels whose powers each cell sums (divide by it for the per-channel mean).
    pub n_channels: u32,
}

/// One detection (or keypoint) in `base_link`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.Detection.v1")]
pub struct Detection {
    pub range_m: f32,
    pub azimuth_rad: f32,
    pub elevation_rad: f32,
    /// Range rate; approaching is negative.
    pub radial_velocity_mps: f32,
    pub x_m: f32,
    pub y_m: f32,
    pub z_m: f32,
    pub power_db: f32,
    pub snr_db: f32,
    /// Fractional bins after sub-bin refinement.
    pub range_bin: f32,
    pub doppler_bin: f32,
    pub azimuth_bin: f32,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.DetectionsHeader.v2")]
pub struct DetectionsHeader {
    pub stream: StreamHeader,
    /// Detections before the cap on their number.
    pub candidates: u32,
    pub _reserved: u32,
}

/// Track states.
pub const TRACK_TENTATIVE: u32 = 0;
pub const TRACK_CONFIRMED: u32 = 1;
pub const TRACK_COASTING: u32 = 2;

/// A Kalman track in `base_link`: state (x, y, vx, vy) and its covariance.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.Track.v1")]
pub struct Track {
    pub id: u32,
    pub state: u32,
    pub hits: u32,
    pub misses: u32,
    pub x_m: f32,
    pub y_m: f32,
    pub vx_mps: f32,
    pub vy_mps: f32,
    /// Row-major 4x4 covariance of (x, y, vx, vy).
    pub covariance: [f32; 16],
    pub power_db: f32,
    pub _reserved: u32,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.TracksHeader.v3")]
pub struct TracksHeader {
    pub stream: StreamHeader,
    /// The platform's turn from the frame stamped `turn_since_stamp_ns` to this one, as the
    /// tracker measured it from its tracks before associating (counter-clockwise positive),
    /// rad; 0 when it measured none.
    pub turn_rad: f64,
    pub turn_since_stamp_ns: u64,
    /// Tracks whose bearing change voted for `turn_rad`; 0: no turn was measured.
    pub turn_support: u32,
    pub _reserved: u32,
}

impl TracksHeader {
    /// The tracker's measured turn, if it measured one: (since which frame's stamp, rad).
    pub fn measured_turn(&self) -> Option<(u64, f64)> {
        (self.turn_support > 0 && self.turn_rad.is_finite())
            .then_some((self.turn_since_stamp_ns, self.turn_rad))
    }
}

/// Odometry methods.
pub const ODOMETRY_ICP: u32 = 0;
pub const ODOMETRY_GRID_SEARCH: u32 = 1;
/// The fused matcher (registrations and the Doppler and turn measurements combined).
pub const ODOMETRY_FUSED: u32 = 2;

/// One SE(2) step of the platform between two frames, in the earlier frame's `base_link`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.OdometryStep.v1")]
pub struct OdometryStep {
    pub from_stamp_ns: u64,
    pub to_stamp_ns: u64,
    pub dx_m: f64,
    pub dy_m: f64,
    pub dyaw_rad: f64,
    /// Row-major 3x3 covariance of (dx, dy, dyaw).
    pub covariance: [f64; 9],
    /// Pose after this step in `odom` (x, y, yaw).
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub points_used: u32,
    pub method: u32,
    pub residual: f64,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.OdometryHeader.v2")]
pub struct OdometryHeader {
    pub stream: StreamHeader,
}

/// Descriptor kinds.
pub const DESCRIPTOR_RANGE_HISTOGRAM: u32 = 0;

/// A compact per-frame descriptor for loop detection (elements f32).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.DescriptorHeader.v2")]
pub struct DescriptorHeader {
    pub stream: StreamHeader,
    pub kind: u32,
    pub _reserved: u32,
}

/// A loop-closure edge between two frames: the pose of `to` in the `base_link` of `from`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.LoopClosure.v1")]
pub struct LoopClosure {
    pub from_seq: u64,
    pub to_seq: u64,
    pub from_stamp_ns: u64,
    pub to_stamp_ns: u64,
    pub dx_m: f64,
    pub dy_m: f64,
    pub dyaw_rad: f64,
    pub covariance: [f64; 9],
    /// Match score (e.g. Pearson correlation) of the two scans.
    pub score: f64,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.LoopClosureHeader.v2")]
pub struct LoopClosureHeader {
    pub stream: StreamHeader,
}

/// Reference frames of a pose.
pub const FRAME_ODOM: u32 = 0;
pub const FRAME_MAP: u32 = 1;

/// A stamped planar pose with covariance of (x, y, yaw).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.PoseStamped.v1")]
pub struct PoseStamped {
    pub stamp_ns: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub covariance: [f64; 9],
}

/// The trajectory so far (or a window of it) in `odom` or `map`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.TrajectoryHeader.v2")]
pub struct TrajectoryHeader {
    pub stream: StreamHeader,
    pub frame: u32,
    /// Index of the first pose in the whole trajectory.
    pub first_index: u32,
}

/// Simulated ground truth of the platform (`base_link` in `odom`).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("egoradar.GroundTruthPose.v1")]
pub struct GroundTruthPose {
    pub stamp_ns: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub yaw_rad: f64,
    /// Velocity in `base_link`, and yaw rate.
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_rps: f64,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.GroundTruthHeader.v2")]
pub struct GroundTruthHeader {
    pub stream: StreamHeader,
}

/// Fixed-size, NUL-padded UTF-8 name.
pub type Name32 = [u8; 32];

/// Write `s` into a [`Name32`], truncated at a char boundary.
pub fn name32(s: &str) -> Name32 {
    let mut out = [0u8; 32];
    let mut end = s.len().min(32);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&s.as_bytes()[..end]);
    out
}

/// Read a [`Name32`] back.
pub fn name32_str(n: &Name32) -> &str {
    let end = n.iter().position(|&b| b == 0).unwrap_or(32);
    core::str::from_utf8(&n[..end]).unwrap_or("?")
}

/// One named counter of a process's health report.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.HealthCounter.v1")]
pub struct HealthCounter {
    /// `<topic>.<counter>`, e.g. `cube.missed` or `cube.dropped`.
    pub name: Name32,
    pub value: u64,
}

/// A process's periodic health report; elements are its counters.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("egoradar.HealthHeader.v2")]
pub struct HealthHeader {
    pub stream: StreamHeader,
    pub process: Name32,
    pub pid: u32,
    pub _reserved: u32,
    /// Resident memory excluding shared mappings, bytes.
    pub rss_private_bytes: u64,
}

has_stream!(
    CubeHeader,
    ConfigHeader,
    RangeAzimuthHeader,
    RangeDopplerHeader,
    DetectionsHeader,
    TracksHeader,
    OdometryHeader,
    DescriptorHeader,
    LoopClosureHeader,
    TrajectoryHeader,
    GroundTruthHeader,
    HealthHeader,
);

impl ComplexI16 {
    pub fn new(re: i16, im: i16) -> Self {
        Self { re, im }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, size_of};

    #[test]
    fn layouts_are_stable() {
        // Peers in other languages match these sizes; a change needs a new `vN`.
        assert_eq!(size_of::<StreamHeader>(), 32);
        assert_eq!(size_of::<CubeHeader>(), 72);
        assert_eq!(size_of::<RangeAzimuthHeader>(), 56);
        assert_eq!(size_of::<RangeDopplerHeader>(), 56);
        assert_eq!(size_of::<ComplexI16>(), 4);
        assert_eq!(size_of::<Detection>(), 48);
        assert_eq!(size_of::<Track>(), 104);
        assert_eq!(size_of::<OdometryStep>(), 152);
        assert_eq!(size_of::<PoseStamped>(), 104);
        assert_eq!(size_of::<GroundTruthPose>(), 64);
        assert_eq!(size_of::<HealthCounter>(), 40);
        assert_eq!(size_of::<HealthHeader>(), 80);
        assert_eq!(align_of::<CubeHeader>(), 8);
    }

    #[test]
    fn type_names_carry_a_version() {
        use iceoryx2::prelude::ZeroCopySend as Z;
        let names = unsafe {
            [
                <CubeHeader as Z>::type_name(),
                <RangeDopplerHeader as Z>::type_name(),
                <ComplexI16 as Z>::type_name(),
                <Detection as Z>::type_name(),
                <HealthHeader as Z>::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("egoradar.") && n.contains(".v"), "{n}");
        }
    }

    #[test]
    fn names_round_trip_and_truncate() {
        assert_eq!(name32_str(&name32("dsp")), "dsp");
        let long = "é".repeat(40);
        let n = name32(&long);
        assert!(name32_str(&n).len() <= 32);
        assert!(name32_str(&n).chars().all(|c| c == 'é'));
        assert_eq!(
            flag_names(FLAG_END_OF_STREAM | FLAG_INVALID),
            ["end_of_stream", "invalid"]
        );
    }
}
