//! One interface over every source of raw frames — the simulator, a DCA1000 capture file, the
//! DCA1000's live UDP stream — so that one publish loop serves them all: it asks for the next
//! frame into the loaned shared memory, holds it to real time if asked, publishes the ground
//! truth beside it, and after a restart asks the source to resume at the frame after the last
//! one published.

use crate::dca1000::{BinError, BinLayout, Dca1000Capture};
use crate::dca1000_udp::{Dca1000UdpReceiver, Frame, Stats as UdpStats, UdpError};
use crate::{SimError, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::frames::TumPose;
use egoradar_types::msg::{ComplexI16, GroundTruthPose, FLAG_SATURATED};
use egoradar_types::msg::{SAMPLE_FORMAT_COMPLEX, SAMPLE_FORMAT_REAL};
use egoradar_types::AdcFormat;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A source failed.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error(transparent)]
    Simulation(#[from] SimError),
    #[error(transparent)]
    Capture(#[from] BinError),
    #[error(transparent)]
    Udp(#[from] UdpError),
    #[error("{0}")]
    Stream(String),
}

/// What one frame was, beside its samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameInfo {
    /// Index in the stream (the simulator's frame, the file's frame, the DCA1000's count).
    pub index: u64,
    pub stamp_ns: u64,
    /// `FLAG_*` of the frame (lost or saturated samples).
    pub flags: u32,
    pub lost_samples: u32,
    pub saturated_samples: u32,
}

/// The answer to "the next frame, please".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    Frame(FrameInfo),
    /// Nothing yet (a live stream between frames): ask again.
    NotYet,
    /// The stream has ended.
    End,
}

/// Where a resumed source goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resumed {
    /// At this frame index.
    At(u64),
    /// A live stream cannot go back: it goes on with whatever the sensor sends now.
    Live,
}

/// A source of raw ADC frames, `[chirp][rx][sample]`.
pub trait FrameSource {
    fn radar(&self) -> &RadarConfig;
    /// `SAMPLE_FORMAT_*` of the cubes.
    fn sample_format(&self) -> u32;
    /// The stamp of the next frame, for a source the loop holds to real time (`live` pacing
    /// of a simulation or a file); `None` for a sensor, which keeps its own pace.
    fn next_stamp_ns(&self) -> Option<u64>;
    /// Continue at frame `next` (after a restart: the frame after the last one published).
    fn resume_at(&mut self, next: u64) -> Result<Resumed, SourceError>;
    /// Write the next frame into `out` (`radar().samples_per_frame()` samples).
    fn next_frame(&mut self, out: &mut [ComplexI16]) -> Result<Next, SourceError>;
    /// The ground-truth pose of frame `index`, if the source knows it.
    fn ground_truth(&self, index: u64) -> Option<GroundTruthPose>;
    /// The stamp just after the last frame (the end of stream's).
    fn end_stamp_ns(&self) -> u64;
    /// Counters for the health report.
    fn counters(&self, out: &mut Vec<(&'static str, u64)>);
    /// Release what the source holds (threads, sockets); says why the stream ended.
    fn close(&mut self) -> Result<String, SourceError> {
        Ok("end of the source".into())
    }
}

/// Stamp of frame `k` at the radar's frame rate: the simulator's formula, so a capture
/// exported from a simulated run carries the run's stamps.
pub fn frame_stamp_ns(radar: &RadarConfig, k: u64) -> u64 {
    (k as f64 * 1e9 / radar.frame_rate_hz).round() as u64
}

fn sample_format_of(radar: &RadarConfig) -> u32 {
    match radar.adc_format {
        AdcFormat::Complex => SAMPLE_FORMAT_COMPLEX,
        AdcFormat::Real => SAMPLE_FORMAT_REAL,
    }
}

/// Ground truth given as a TUM file, one pose per frame in order.
pub fn pose_of_frame(
    poses: Option<&[TumPose]>,
    index: u64,
    stamp_ns: u64,
) -> Option<GroundTruthPose> {
    let p = poses?.get(usize::try_from(index).ok()?)?;
    Some(GroundTruthPose {
        stamp_ns,
        x_m: p.x,
        y_m: p.y,
        z_m: p.z,
        yaw_rad: p.yaw,
        ..Default::default()
    })
}

/// The simulator: every frame rendered on demand, deterministic per seed and frame.
pub struct SimulatorSource {
    sim: Simulator,
    next: u64,
    saturated_frames: u64,
}

impl SimulatorSource {
    pub fn new(sim: Simulator) -> Self {
        Self {
            sim,
            next: 0,
            saturated_frames: 0,
        }
    }
    fn frames(&self) -> u64 {
        self.sim.frame_count() as u64
    }
}

impl FrameSource for SimulatorSource {
    fn radar(&self) -> &RadarConfig {
        self.sim.radar()
    }
    fn sample_format(&self) -> u32 {
        sample_format_of(self.sim.radar())
    }
    fn next_stamp_ns(&self) -> Option<u64> {
        Some(self.sim.frame_stamp_ns(self.next as usize))
    }
    fn resume_at(&mut self, next: u64) -> Result<Resumed, SourceError> {
        self.next = next.min(self.frames());
        Ok(Resumed::At(self.next))
    }
    fn next_frame(&mut self, out: &mut [ComplexI16]) -> Result<Next, SourceError> {
        if self.next >= self.frames() {
            return Ok(Next::End);
        }
        let k = self.next as usize;
        let stats = self.sim.render_frame(k, out)?;
        self.next += 1;
        let saturated = stats.saturated_samples > 0;
        self.saturated_frames += u64::from(saturated);
        Ok(Next::Frame(FrameInfo {
            index: k as u64,
            stamp_ns: self.sim.frame_stamp_ns(k),
            flags: if saturated { FLAG_SATURATED } else { 0 },
            lost_samples: 0,
            saturated_samples: stats.saturated_samples,
        }))
    }
    fn ground_truth(&self, index: u64) -> Option<GroundTruthPose> {
        (index < self.frames()).then(|| self.sim.ground_truth(index as usize))
    }
    fn end_stamp_ns(&self) -> u64 {
        self.sim.frame_stamp_ns(self.frames() as usize)
    }
    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.push(("frames", self.next));
        out.push(("frames_saturated", self.saturated_frames));
    }
}

/// A DCA1000 capture file (`adc_data.bin` and its `.cfg`), read frame by frame.
pub struct FileSource {
    capture: Dca1000Capture,
    ground_truth: Option<Vec<TumPose>>,
    next: u64,
}

impl FileSource {
    pub fn new(capture: Dca1000Capture, ground_truth: Option<Vec<TumPose>>) -> Self {
        Self {
            capture,
            ground_truth,
            next: 0,
        }
    }
    pub fn capture(&self) -> &Dca1000Capture {
        &self.capture
    }
}

impl FrameSource for FileSource {
    fn radar(&self) -> &RadarConfig {
        &self.capture.radar
    }
    fn sample_format(&self) -> u32 {
        self.capture.reader.layout().sample_format()
    }
    fn next_stamp_ns(&self) -> Option<u64> {
        Some(frame_stamp_ns(&self.capture.radar, self.next))
    }
    /// Skips to the frame's byte offset.
    fn resume_at(&mut self, next: u64) -> Result<Resumed, SourceError> {
        let skipped = self
            .capture
            .reader
            .skip_frames(next.saturating_sub(self.next))?;
        self.next += skipped;
        Ok(Resumed::At(self.next))
    }
    fn next_frame(&mut self, out: &mut [ComplexI16]) -> Result<Next, SourceError> {
        let Some(frame) = self.capture.reader.read_frame(out)? else {
            return Ok(Next::End);
        };
        self.next = frame.index + 1;
        Ok(Next::Frame(FrameInfo {
            index: frame.index,
            stamp_ns: frame_stamp_ns(&self.capture.radar, frame.index),
            flags: frame.flags(),
            lost_samples: frame.lost_samples,
            saturated_samples: 0,
        }))
    }
    fn ground_truth(&self, index: u64) -> Option<GroundTruthPose> {
        let stamp = frame_stamp_ns(&self.capture.radar, index);
        pose_of_frame(self.ground_truth.as_deref(), index, stamp)
    }
    fn end_stamp_ns(&self) -> u64 {
        frame_stamp_ns(&self.capture.radar, self.next)
    }
    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.push(("frames", self.next));
        out.push(("offset_bytes", self.capture.reader.offset()));
    }
}

/// How the UDP source is run.
#[derive(Debug, Clone)]
pub struct UdpSourceConfig {
    /// After the first packet: no packet for this long ends the stream.
    pub idle_timeout: Duration,
    /// Before the first packet: give up after this long (`None`: wait until stopped).
    pub start_timeout: Option<Duration>,
    pub max_frames: Option<u64>,
    /// Frames that may wait for the pipeline; more are dropped and counted.
    pub queue_frames: usize,
    /// What the socket is bound to, for messages.
    pub bind: String,
}

/// State the receive thread shares with the publishing side.
#[derive(Default)]
struct UdpShared {
    stop: AtomicBool,
    dropped: AtomicU64,
    /// Datagrams from another sender than the board, dropped.
    foreign: AtomicU64,
    stats: Mutex<UdpStats>,
}

/// Why the receive thread stopped.
enum StreamEnd {
    /// No packet for the idle timeout.
    Idle,
    /// Asked to stop.
    Stopped,
}

/// The DCA1000's live raw UDP stream. A thread drains the socket as fast as packets come (so
/// the kernel buffer never fills because the pipeline is busy) and hands whole frames over
/// through a bounded queue; frames that find the queue full are dropped and counted.
pub struct UdpSource {
    radar: RadarConfig,
    layout: BinLayout,
    cfg: UdpSourceConfig,
    ground_truth: Option<Vec<TumPose>>,
    shared: Arc<UdpShared>,
    frames: Option<Receiver<Frame>>,
    thread: Option<std::thread::JoinHandle<Result<StreamEnd, SourceError>>>,
    published: u64,
    frames_lost_samples: u64,
    lost_samples: u64,
    last_index: Option<u64>,
}

impl UdpSource {
    pub fn start(
        receiver: Dca1000UdpReceiver,
        radar: RadarConfig,
        layout: BinLayout,
        cfg: UdpSourceConfig,
        ground_truth: Option<Vec<TumPose>>,
    ) -> Self {
        let shared = Arc::new(UdpShared::default());
        let (tx, rx) = std::sync::mpsc::sync_channel::<Frame>(cfg.queue_frames);
        let thread = {
            let (shared, cfg) = (Arc::clone(&shared), cfg.clone());
            std::thread::spawn(move || receive_loop(receiver, &cfg, tx, &shared))
        };
        Self {
            radar,
            layout,
            cfg,
            ground_truth,
            shared,
            frames: Some(rx),
            thread: Some(thread),
            published: 0,
            frames_lost_samples: 0,
            lost_samples: 0,
            last_index: None,
        }
    }

    /// The receive side's counters so far.
    pub fn stats(&self) -> UdpStats {
        *self.shared.stats.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn receive_loop(
    mut receiver: Dca1000UdpReceiver,
    cfg: &UdpSourceConfig,
    queue: SyncSender<Frame>,
    shared: &UdpShared,
) -> Result<StreamEnd, SourceError> {
    let started = Instant::now();
    let poll = Duration::from_millis(50);
    let publish_stats = |receiver: &Dca1000UdpReceiver| {
        *shared.stats.lock().unwrap_or_else(|e| e.into_inner()) = receiver.stats();
        shared.foreign.store(receiver.foreign_datagrams(), Relaxed);
    };
    loop {
        if shared.stop.load(Relaxed) {
            return Ok(StreamEnd::Stopped);
        }
        let frame = receiver.try_next_frame(poll)?;
        publish_stats(&receiver);
        match frame {
            Some(f) => match queue.try_send(f) {
                Ok(()) => {}
                Err(TrySendError::Full(f)) => {
                    let n = shared.dropped.fetch_add(1, Relaxed) + 1;
                    if n == 1 {
                        tracing::warn!(
                            frame = f.index,
                            queue = cfg.queue_frames,
                            "the pipeline fell {} frames behind the DCA1000: dropping frames \
                             (counted in udp.frames_dropped)",
                            cfg.queue_frames
                        );
                    }
                    receiver.recycle(f);
                }
                Err(TrySendError::Disconnected(_)) => return Ok(StreamEnd::Stopped),
            },
            None => match receiver.idle_for() {
                None => {
                    if let Some(t) = cfg.start_timeout.filter(|t| started.elapsed() >= *t) {
                        return Err(SourceError::Stream(format!(
                            "no DCA1000 packet on {} within capture.start_timeout_s = {} s (is \
                             the DCA1000 streaming to this address? TI's host default is \
                             192.168.33.30:4098)",
                            cfg.bind,
                            t.as_secs_f64()
                        )));
                    }
                }
                Some(idle) if idle >= cfg.idle_timeout => {
                    receiver.finish();
                    while let Some(f) = receiver.try_next_frame(Duration::ZERO)? {
                        if queue.send(f).is_err() {
                            break;
                        }
                    }
                    publish_stats(&receiver);
                    return Ok(StreamEnd::Idle);
                }
                Some(_) => {}
            },
        }
    }
}

impl FrameSource for UdpSource {
    fn radar(&self) -> &RadarConfig {
        &self.radar
    }
    fn sample_format(&self) -> u32 {
        self.layout.sample_format()
    }
    fn next_stamp_ns(&self) -> Option<u64> {
        None
    }
    fn resume_at(&mut self, _next: u64) -> Result<Resumed, SourceError> {
        Ok(Resumed::Live)
    }
    fn next_frame(&mut self, out: &mut [ComplexI16]) -> Result<Next, SourceError> {
        if self.cfg.max_frames.is_some_and(|m| self.published >= m) {
            tracing::info!("capture.max_frames = {} reached", self.published);
            return Ok(Next::End);
        }
        let Some(frames) = &self.frames else {
            return Ok(Next::End);
        };
        let frame = match frames.recv_timeout(Duration::from_millis(100)) {
            Ok(f) => f,
            Err(RecvTimeoutError::Timeout) => return Ok(Next::NotYet),
            Err(RecvTimeoutError::Disconnected) => return Ok(Next::End),
        };
        let lost = frame.decode(&self.layout, out)?;
        self.published += 1;
        self.lost_samples += u64::from(lost);
        if lost > 0 {
            self.frames_lost_samples += 1;
            tracing::warn!(
                frame = frame.index,
                lost_samples = lost,
                lost_bytes = frame.lost_bytes(),
                "frame published with zero-filled samples (flag lost_samples)"
            );
        }
        self.last_index = Some(frame.index);
        Ok(Next::Frame(FrameInfo {
            index: frame.index,
            stamp_ns: frame_stamp_ns(&self.radar, frame.index),
            flags: frame.flags(),
            lost_samples: lost,
            saturated_samples: 0,
        }))
    }
    fn ground_truth(&self, index: u64) -> Option<GroundTruthPose> {
        let stamp = frame_stamp_ns(&self.radar, index);
        pose_of_frame(self.ground_truth.as_deref(), index, stamp)
    }
    fn end_stamp_ns(&self) -> u64 {
        self.last_index
            .map_or(0, |k| frame_stamp_ns(&self.radar, k + 1))
    }
    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        let s = self.stats();
        out.extend([
            ("frames", self.published),
            ("frames_lost_samples", self.frames_lost_samples),
            ("lost_samples", self.lost_samples),
            ("udp.packets", s.packets),
            ("udp.packets_lost", s.packets_lost),
            ("udp.duplicates", s.duplicates),
            ("udp.reordered", s.reordered),
            ("udp.late", s.late),
            ("udp.malformed", s.malformed),
            ("udp.bytes_lost", s.bytes_lost),
            ("udp.frames_complete", s.frames_complete),
            ("udp.frames_incomplete", s.frames_incomplete),
            ("udp.frames_missing", s.frames_missing),
            ("udp.frames_dropped", self.shared.dropped.load(Relaxed)),
            ("udp.foreign_datagrams", self.shared.foreign.load(Relaxed)),
        ]);
    }
    fn close(&mut self) -> Result<String, SourceError> {
        self.shared.stop.store(true, Relaxed);
        self.frames = None;
        let end = match self.thread.take() {
            Some(t) => t
                .join()
                .unwrap_or_else(|_| Err(SourceError::Stream("the receive thread panicked".into()))),
            None => Ok(StreamEnd::Stopped),
        };
        let why = match end? {
            StreamEnd::Idle => format!("no packet for {} s", self.cfg.idle_timeout.as_secs_f64()),
            StreamEnd::Stopped => "stopped".into(),
        };
        let s = self.stats();
        tracing::info!(
            "DCA1000 UDP stream ended ({why}): {} frames published ({} complete, {} with lost \
             samples, {} lost entirely, {} dropped behind the pipeline); packets: {} received, \
             {} lost, {} duplicate, {} reordered, {} late, {} malformed; {} bytes zero-filled",
            self.published,
            s.frames_complete,
            s.frames_incomplete,
            s.frames_missing,
            self.shared.dropped.load(Relaxed),
            s.packets,
            s.packets_lost,
            s.duplicates,
            s.reordered,
            s.late,
            s.malformed,
            s.bytes_lost
        );
        Ok(why)
    }
}

impl Drop for UdpSource {
    fn drop(&mut self) {
        self.shared.stop.store(true, Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SimulationConfig;

    fn simulator(frames: usize) -> Simulator {
        let radar = RadarConfig::preset("wheelchair-79g").unwrap();
        let cfg: SimulationConfig = toml::from_str(&format!(
            "scene = \"pillars\"\nspeed_kmh = 1.0\nmax_frames = {frames}\nnoise = false"
        ))
        .unwrap();
        Simulator::new(radar, &cfg).unwrap()
    }

    #[test]
    fn a_resumed_simulation_renders_the_frames_a_fresh_one_renders_after_that_point() {
        let mut fresh = SimulatorSource::new(simulator(6));
        let n = fresh.radar().samples_per_frame();
        let (mut a, mut b) = (
            vec![ComplexI16::default(); n],
            vec![ComplexI16::default(); n],
        );
        for _ in 0..4 {
            assert!(matches!(fresh.next_frame(&mut a).unwrap(), Next::Frame(_)));
        }
        let mut resumed = SimulatorSource::new(simulator(6));
        assert_eq!(resumed.resume_at(3).unwrap(), Resumed::At(3));
        // Frame 4 from both: same index, stamp and samples.
        let (Next::Frame(fa), Next::Frame(fb)) = (fresh.next_frame(&mut a).unwrap(), {
            resumed.next_frame(&mut b).unwrap();
            resumed.next_frame(&mut b).unwrap()
        }) else {
            panic!("frames expected");
        };
        assert_eq!((fa.index, fa.stamp_ns), (fb.index, fb.stamp_ns));
        assert_eq!(fa.index, 4);
        assert!(a == b);
        resumed.next_frame(&mut b).unwrap();
        assert_eq!(resumed.next_frame(&mut b).unwrap(), Next::End);
        // Past the end is the end, not an error.
        assert_eq!(resumed.resume_at(99).unwrap(), Resumed::At(6));
    }
}
