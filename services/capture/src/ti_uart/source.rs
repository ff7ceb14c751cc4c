//! Where the demo's UART stream comes from — a recorded file or the serial device the board's
//! data port is — and the frame index and stamp of each decoded frame.
//!
//! Frames are indexed by their `frameNumber` from the first one seen (index 0), so a frame
//! lost on the wire leaves a gap in the indices (counted, and flagged on the frame after it)
//! and the ground truth of a recorded run stays matched to its frames. A frame number that
//! goes back (the board was reset) starts a new epoch after the last index: stamps never run
//! backwards, and neither do they after a restart of the capture on a live stream, which goes
//! on after the checkpointed index ([`TiUartSource::resume_at`]). The stamp of index `k` is
//! `k / frame_rate_hz` of the radar configuration (the `.cfg`'s `frameCfg` period), the
//! simulator's formula.
//!
//! The serial device is drained by a thread into a fixed pool of chunks, so the pipeline
//! being busy for a moment never overflows the driver's buffer; when the pool runs dry the
//! bytes read are dropped and counted (the decoder then resyncs at the next magic word).

use super::{DecodeError, Decoder, DecoderConfig, DecoderStats, Poll, TiFrame};
use crate::source::SourceError;
use egoradar_types::msg::{FLAG_GAP, FLAG_NON_FINITE};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Bytes read from the input at a time.
pub const CHUNK_BYTES: usize = 4096;

/// How a serial device is read.
#[derive(Debug, Clone)]
pub struct SerialConfig {
    pub device: PathBuf,
    pub baud: u32,
    /// After the first byte: no byte for this long ends the stream.
    pub idle_timeout: Duration,
    /// Before the first byte: give up after this long (`None`: wait until stopped).
    pub start_timeout: Option<Duration>,
    /// Chunks of [`CHUNK_BYTES`] that may wait for the decoder; more bytes are dropped.
    pub queue_chunks: usize,
}

/// What the read thread shares.
#[derive(Default)]
struct SerialShared {
    stop: AtomicBool,
    bytes: AtomicU64,
    dropped_bytes: AtomicU64,
    read_errors: AtomicU64,
    /// Chunks sent and not yet taken by the decoder side.
    queued: AtomicUsize,
}

struct SerialInput {
    cfg: SerialConfig,
    chunks: Receiver<Vec<u8>>,
    recycle: SyncSender<Vec<u8>>,
    shared: Arc<SerialShared>,
    thread: Option<std::thread::JoinHandle<Result<(), SourceError>>>,
    started: Instant,
    last_byte: Option<Instant>,
    ended: Option<String>,
}

enum Input {
    File { path: PathBuf, file: std::fs::File },
    Serial(Box<SerialInput>),
}

/// Opens the device raw (8N1, no flow control) at `baud`, exclusively.
fn open_serial(cfg: &SerialConfig) -> Result<serialport::TTYPort, SourceError> {
    let name = cfg.device.to_string_lossy();
    serialport::new(name.as_ref(), cfg.baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(50))
        .open_native()
        .map_err(|e| {
            SourceError::Stream(format!(
                "capture.device {}: cannot open it at {} baud: {e}",
                cfg.device.display(),
                cfg.baud
            ))
        })
}

/// Send a chunk to the decoder side, counted as queued.
fn send(chunks: &SyncSender<Vec<u8>>, shared: &SerialShared, c: Vec<u8>) -> bool {
    shared.queued.fetch_add(1, Relaxed);
    chunks.send(c).is_ok()
}

fn read_loop(
    mut port: serialport::TTYPort,
    chunks: SyncSender<Vec<u8>>,
    pool: Receiver<Vec<u8>>,
    shared: &SerialShared,
) -> Result<(), SourceError> {
    let mut spill = vec![0u8; CHUNK_BYTES];
    // The chunk being filled and the bytes in it.
    let mut current: Option<(Vec<u8>, usize)> = None;
    while !shared.stop.load(Relaxed) {
        if current.is_none() {
            // A free chunk, or none: then the spill buffer, whose bytes are dropped.
            current = match pool.try_recv() {
                Ok(mut c) => {
                    c.resize(CHUNK_BYTES, 0);
                    Some((c, 0))
                }
                Err(TryRecvError::Empty) => None,
                Err(TryRecvError::Disconnected) => return Ok(()),
            };
        }
        let buf = match current.as_mut() {
            Some((c, len)) => &mut c[*len..],
            None => &mut spill[..],
        };
        match port.read(buf) {
            Ok(0) => {}
            Ok(n) => {
                shared.bytes.fetch_add(n as u64, Relaxed);
                match current.take() {
                    Some((mut c, len)) => {
                        let len = len + n;
                        // While the decoder side keeps up, every read goes at once (no
                        // latency); while it is behind, reads fill the chunk, so the pool
                        // holds `queue_chunks` × 4 KiB however small the reads are.
                        let behind = shared.queued.load(Relaxed) > 0;
                        if behind && CHUNK_BYTES - len >= 512 {
                            current = Some((c, len));
                        } else {
                            c.truncate(len);
                            if !send(&chunks, shared, c) {
                                return Ok(());
                            }
                        }
                    }
                    None => {
                        if shared.dropped_bytes.fetch_add(n as u64, Relaxed) == 0 {
                            tracing::warn!(
                                "the pipeline fell behind the serial stream: dropping bytes \
                                 (counted in ti_uart.serial_dropped_bytes)"
                            );
                        }
                    }
                }
            }
            Err(e)
                if e.kind() == std::io::ErrorKind::TimedOut
                    || e.kind() == std::io::ErrorKind::Interrupted =>
            {
                // A pause in the stream: what was read goes now.
                if let Some((mut c, len)) = current.take_if(|(_, len)| *len > 0) {
                    c.truncate(len);
                    if !send(&chunks, shared, c) {
                        return Ok(());
                    }
                }
            }
            Err(e) => {
                shared.read_errors.fetch_add(1, Relaxed);
                return Err(SourceError::Stream(format!(
                    "reading the serial device: {e}"
                )));
            }
        }
    }
    Ok(())
}

impl SerialInput {
    fn start(cfg: SerialConfig) -> Result<Self, SourceError> {
        let port = open_serial(&cfg)?;
        let n = cfg.queue_chunks.max(1);
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(n);
        let (recycle, pool) = std::sync::mpsc::sync_channel::<Vec<u8>>(n);
        for _ in 0..n {
            let _ = recycle.try_send(Vec::with_capacity(CHUNK_BYTES));
        }
        let shared = Arc::new(SerialShared::default());
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("ti-uart-serial".into())
                .spawn(move || read_loop(port, tx, pool, &shared))
                .map_err(|e| SourceError::Stream(format!("cannot start the read thread: {e}")))?
        };
        Ok(Self {
            cfg,
            chunks: rx,
            recycle,
            shared,
            thread: Some(thread),
            started: Instant::now(),
            last_byte: None,
            ended: None,
        })
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.shared.stop.store(true, Relaxed);
        match self.thread.take() {
            Some(t) => t
                .join()
                .unwrap_or_else(|_| Err(SourceError::Stream("the read thread panicked".into()))),
            None => Ok(()),
        }
    }
}

impl Drop for SerialInput {
    fn drop(&mut self) {
        self.shared.stop.store(true, Relaxed);
    }
}

/// One frame, as [`TiUartSource::next_frame`] gives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameMeta {
    pub index: u64,
    pub stamp_ns: u64,
    /// `FLAG_GAP` (frames before it were lost or refused), `FLAG_NON_FINITE` (points dropped).
    pub flags: u32,
}

/// The answer to "the next frame, please".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TiNext {
    /// [`TiUartSource::frame`] holds it.
    Frame(FrameMeta),
    /// Nothing yet (a live stream between frames).
    NotYet,
    End,
}

/// Frame numbers to indices (see the module's documentation).
#[derive(Debug, Clone, Default)]
struct FrameClock {
    /// (first frame number of the epoch, index it has)
    epoch: Option<(u32, u64)>,
    last: Option<(u32, u64)>,
    missing: u64,
    restarts: u64,
}

impl FrameClock {
    /// Go on after index `last`, whose frame number was `frame_number` (unknown: any frame
    /// that comes next is taken as a board restart, index `last + 1`).
    fn resume(&mut self, last: u64, frame_number: Option<u32>) {
        let n = frame_number.unwrap_or(u32::MAX);
        self.epoch = Some((n, last));
        self.last = Some((n, last));
    }

    /// The index of `frame_number`, and whether frames are missing before it.
    fn index(&mut self, frame_number: u32) -> (u64, bool) {
        let (index, gap) = match (self.epoch, self.last) {
            (Some((first, base)), Some((last_fn, last_k))) if frame_number > last_fn => {
                let k = base + u64::from(frame_number - first);
                let missed = k - last_k - 1;
                self.missing += missed;
                (k, missed > 0)
            }
            (_, Some((_, last_k))) => {
                // Back or repeated: the board restarted; go on after the last index.
                self.restarts += 1;
                self.epoch = Some((frame_number, last_k + 1));
                (last_k + 1, true)
            }
            _ => {
                self.epoch = Some((frame_number, 0));
                (0, false)
            }
        };
        self.last = Some((frame_number, index));
        (index, gap)
    }
}

/// The demo's UART stream as frames.
pub struct TiUartSource {
    input: Input,
    decoder: Decoder,
    frame: TiFrame,
    chunk: Vec<u8>,
    /// Bytes of `chunk` not yet given to the decoder.
    pending: std::ops::Range<usize>,
    clock: FrameClock,
    frame_rate_hz: f64,
    /// Frames below this index are decoded and skipped (a resumed file).
    skip_below: u64,
    max_frames: Option<u64>,
    published: u64,
    last_index: Option<u64>,
    /// A refusal since the last frame returned (its flag goes on that frame).
    refused: bool,
    logged_errors: u64,
}

/// Refusals logged as warnings; later ones at debug level (all are counted).
const LOGGED_ERRORS: u64 = 20;

impl TiUartSource {
    fn new(input: Input, decoder: DecoderConfig, frame_rate_hz: f64) -> Self {
        Self {
            input,
            decoder: Decoder::new(decoder),
            frame: TiFrame::default(),
            chunk: vec![0; CHUNK_BYTES * 16],
            pending: 0..0,
            clock: FrameClock::default(),
            frame_rate_hz,
            skip_below: 0,
            max_frames: None,
            published: 0,
            last_index: None,
            refused: false,
            logged_errors: 0,
        }
    }

    /// A recorded stream.
    pub fn open_file(
        path: &Path,
        decoder: DecoderConfig,
        frame_rate_hz: f64,
    ) -> Result<Self, SourceError> {
        let file = std::fs::File::open(path)
            .map_err(|e| SourceError::Stream(format!("capture.file {}: {e}", path.display())))?;
        Ok(Self::new(
            Input::File {
                path: path.to_path_buf(),
                file,
            },
            decoder,
            frame_rate_hz,
        ))
    }

    /// The board's data port.
    pub fn open_serial(
        cfg: SerialConfig,
        decoder: DecoderConfig,
        frame_rate_hz: f64,
    ) -> Result<Self, SourceError> {
        let input = Input::Serial(Box::new(SerialInput::start(cfg)?));
        Ok(Self::new(input, decoder, frame_rate_hz))
    }

    pub fn with_max_frames(mut self, max_frames: Option<u64>) -> Self {
        self.max_frames = max_frames;
        self
    }

    pub fn is_live(&self) -> bool {
        matches!(self.input, Input::Serial(_))
    }

    /// After a restart: go on at frame index `next` (a file: its frames before `next` are
    /// read and skipped). A live stream cannot go back: it goes on with what the board sends
    /// now, indexed after `next − 1`, the last index published, whose frame number was
    /// `frame_number` (if the checkpoint has it), so that stamps go on forward and the frames
    /// lost meanwhile are counted and flagged. Returns whether the source went back.
    pub fn resume_at(&mut self, next: u64, frame_number: Option<u32>) -> bool {
        match self.input {
            Input::File { .. } => {
                self.skip_below = next;
                true
            }
            Input::Serial(_) => {
                self.clock.resume(next.saturating_sub(1), frame_number);
                self.last_index = Some(next.saturating_sub(1));
                false
            }
        }
    }

    /// The frame number of the last frame returned.
    pub fn last_frame_number(&self) -> Option<u32> {
        self.clock.last.map(|(n, _)| n)
    }

    /// The frame of the last [`TiNext::Frame`].
    pub fn frame(&self) -> &TiFrame {
        &self.frame
    }

    pub fn stats(&self) -> &DecoderStats {
        self.decoder.stats()
    }

    /// The stamp of frame index `k`.
    pub fn stamp_ns(&self, k: u64) -> u64 {
        (k as f64 * 1e9 / self.frame_rate_hz).round() as u64
    }

    /// The stamp just after the last frame.
    pub fn end_stamp_ns(&self) -> u64 {
        self.last_index.map_or(0, |k| self.stamp_ns(k + 1))
    }

    fn refusal(&mut self, e: &DecodeError) {
        self.refused = true;
        self.logged_errors += 1;
        if self.logged_errors <= LOGGED_ERRORS {
            tracing::warn!("TI UART stream: {e} (counted; the stream goes on at the next frame)");
            if self.logged_errors == LOGGED_ERRORS {
                tracing::warn!("further refusals are logged at debug level only");
            }
        } else {
            tracing::debug!("TI UART stream: {e}");
        }
    }

    /// Read more bytes into `chunk`; `Ok(false)` at the end of the input (or between bytes of
    /// a live one: `pending` stays empty).
    fn fill(&mut self) -> Result<Option<bool>, SourceError> {
        match &mut self.input {
            Input::File { path, file } => loop {
                match file.read(&mut self.chunk) {
                    Ok(n) => {
                        self.pending = 0..n;
                        return Ok(Some(n > 0));
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => {
                        return Err(SourceError::Stream(format!(
                            "reading {}: {e}",
                            path.display()
                        )))
                    }
                }
            },
            Input::Serial(s) => {
                if s.ended.is_some() {
                    return Ok(Some(false));
                }
                match s.chunks.recv_timeout(Duration::from_millis(100)) {
                    Ok(c) => {
                        s.shared.queued.fetch_sub(1, Relaxed);
                        s.last_byte = Some(Instant::now());
                        let n = c.len().min(self.chunk.len());
                        self.chunk[..n].copy_from_slice(&c[..n]);
                        self.pending = 0..n;
                        let _ = s.recycle.try_send(c);
                        Ok(Some(true))
                    }
                    Err(RecvTimeoutError::Timeout) => match s.last_byte {
                        Some(t) if t.elapsed() >= s.cfg.idle_timeout => {
                            s.ended = Some(format!(
                                "no byte for {} s",
                                s.cfg.idle_timeout.as_secs_f64()
                            ));
                            Ok(Some(false))
                        }
                        None if s
                            .cfg
                            .start_timeout
                            .is_some_and(|t| s.started.elapsed() >= t) =>
                        {
                            Err(SourceError::Stream(format!(
                                "no byte from {} within capture.start_timeout_s = {} s (is \
                                 the demo running, sensorStart sent on the CLI port, and this \
                                 the data port at the .cfg's baud rate?)",
                                s.cfg.device.display(),
                                s.cfg.start_timeout.unwrap_or_default().as_secs_f64()
                            )))
                        }
                        _ => Ok(None),
                    },
                    Err(RecvTimeoutError::Disconnected) => {
                        let why = match s.stop() {
                            Ok(()) => "the read thread stopped".to_string(),
                            Err(e) => return Err(e),
                        };
                        s.ended = Some(why);
                        Ok(Some(false))
                    }
                }
            }
        }
    }

    /// The next frame ([`TiUartSource::frame`] holds its points).
    pub fn next_frame(&mut self) -> Result<TiNext, SourceError> {
        if self.max_frames.is_some_and(|m| self.published >= m) {
            return Ok(TiNext::End);
        }
        loop {
            match self.decoder.poll(&mut self.frame) {
                Poll::Frame => {
                    let (index, missing) = self.clock.index(self.frame.header.frame_number);
                    let refused = std::mem::take(&mut self.refused);
                    let gap = missing || self.frame.gap_before || refused;
                    if index < self.skip_below {
                        continue;
                    }
                    let mut flags = 0;
                    if gap && self.last_index.is_some() {
                        flags |= FLAG_GAP;
                    }
                    if self.frame.non_finite_points > 0 {
                        flags |= FLAG_NON_FINITE;
                    }
                    self.published += 1;
                    self.last_index = Some(index);
                    return Ok(TiNext::Frame(FrameMeta {
                        index,
                        stamp_ns: self.stamp_ns(index),
                        flags,
                    }));
                }
                Poll::Rejected(e) => {
                    self.refusal(&e);
                    continue;
                }
                Poll::NeedMore => {}
            }
            if !self.pending.is_empty() {
                let n = self.decoder.push(&self.chunk[self.pending.clone()]);
                self.pending.start += n;
                continue;
            }
            match self.fill()? {
                Some(true) => {}
                Some(false) => {
                    if let Some(e) = self.decoder.finish() {
                        self.refusal(&e);
                    }
                    return Ok(TiNext::End);
                }
                None => return Ok(TiNext::NotYet),
            }
        }
    }

    /// Counters for the health report.
    pub fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        let s = self.decoder.stats();
        out.extend([
            ("frames", self.published),
            ("ti_uart.bytes", s.bytes),
            ("ti_uart.frames_decoded", s.frames),
            ("ti_uart.points", s.points),
            ("ti_uart.resyncs", s.resyncs),
            ("ti_uart.skipped_bytes", s.skipped_bytes),
            ("ti_uart.corrupt", s.corrupt),
            ("ti_uart.unsupported", s.unsupported),
            ("ti_uart.truncated", s.truncated),
            ("ti_uart.skipped_tlvs", s.skipped_tlvs),
            ("ti_uart.non_finite_points", s.non_finite_points),
            ("ti_uart.frames_missing", self.clock.missing),
            ("ti_uart.sensor_restarts", self.clock.restarts),
        ]);
        if let Input::Serial(s) = &self.input {
            out.extend([
                ("ti_uart.serial_bytes", s.shared.bytes.load(Relaxed)),
                (
                    "ti_uart.serial_dropped_bytes",
                    s.shared.dropped_bytes.load(Relaxed),
                ),
                (
                    "ti_uart.serial_read_errors",
                    s.shared.read_errors.load(Relaxed),
                ),
            ]);
        }
    }

    /// Release the device; says why the stream ended.
    pub fn close(&mut self) -> Result<String, SourceError> {
        match &mut self.input {
            Input::File { path, .. } => Ok(format!("end of {}", path.display())),
            Input::Serial(s) => {
                s.stop()?;
                Ok(s.ended.clone().unwrap_or_else(|| "stopped".into()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{encode_frame, EncodeHeader, TiPoint, SDK_VERSION_3_5};
    use super::*;

    fn frame(number: u32, points: usize) -> Vec<u8> {
        let pts: Vec<TiPoint> = (0..points)
            .map(|i| TiPoint {
                x: i as f32,
                y: 3.0,
                z: 0.0,
                velocity: -0.1,
                snr_db: 20.0,
                noise_db: 50.0,
            })
            .collect();
        let mut out = Vec::new();
        encode_frame(
            &EncodeHeader {
                version: SDK_VERSION_3_5,
                frame_number: number,
                ..Default::default()
            },
            &pts,
            true,
            &[],
            &mut out,
        );
        out
    }

    fn file_source(bytes: &[u8]) -> (tempfile::TempDir, TiUartSource) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stream.bin");
        std::fs::write(&path, bytes).unwrap();
        let s = TiUartSource::open_file(&path, DecoderConfig::default(), 10.0).unwrap();
        (dir, s)
    }

    fn all(s: &mut TiUartSource) -> Vec<FrameMeta> {
        let mut out = Vec::new();
        loop {
            match s.next_frame().unwrap() {
                TiNext::Frame(m) => out.push(m),
                TiNext::NotYet => {}
                TiNext::End => return out,
            }
        }
    }

    #[test]
    fn frames_are_indexed_and_stamped_by_frame_number_with_gaps_flagged() {
        // Frames 5, 6, 8 (7 lost), a corrupt 9, 10, then a board reset at 1, 2.
        let mut bytes = Vec::new();
        for n in [5, 6, 8] {
            bytes.extend(frame(n, 2));
        }
        let mut bad = frame(9, 2);
        bad[12] = 0xFF; // totalPacketLen
        bytes.extend(bad);
        for n in [10, 1, 2] {
            bytes.extend(frame(n, 1));
        }
        let (_dir, mut s) = file_source(&bytes);
        let got = all(&mut s);
        let idx: Vec<u64> = got.iter().map(|m| m.index).collect();
        assert_eq!(idx, [0, 1, 3, 5, 6, 7]);
        let gaps: Vec<bool> = got.iter().map(|m| m.flags & FLAG_GAP != 0).collect();
        assert_eq!(gaps, [false, false, true, true, true, false]);
        assert_eq!(got[2].stamp_ns, 300_000_000);
        assert_eq!(s.end_stamp_ns(), 800_000_000);
        let mut c = Vec::new();
        s.counters(&mut c);
        let get = |k: &str| c.iter().find(|(n, _)| *n == k).unwrap().1;
        assert_eq!(get("frames"), 6);
        assert_eq!(get("ti_uart.corrupt"), 1);
        assert_eq!(get("ti_uart.frames_missing"), 2);
        assert_eq!(get("ti_uart.sensor_restarts"), 1);
        assert_eq!(get("ti_uart.resyncs"), 1);
        assert_eq!(
            s.close().unwrap(),
            format!("end of {}", _dir.path().join("stream.bin").display())
        );
    }

    #[test]
    fn a_resumed_file_goes_on_at_the_frame_after_the_checkpoint() {
        let bytes: Vec<u8> = (1..=6).flat_map(|n| frame(n, 3)).collect();
        let (_d, mut s) = file_source(&bytes);
        assert!(s.resume_at(4, Some(5)));
        let got = all(&mut s);
        assert_eq!(got.iter().map(|m| m.index).collect::<Vec<_>>(), [4, 5]);
        assert_eq!(got[0].flags, 0);
        assert_eq!(s.frame().points.len(), 3);
        let (_d, s) = file_source(&bytes);
        let mut s = s.with_max_frames(Some(2));
        assert_eq!(all(&mut s).len(), 2);
    }

    #[test]
    fn a_resumed_live_stream_goes_on_forward_from_its_checkpoint() {
        // Published up to index 41 (frame number 142); the board went on meanwhile.
        let mut c = FrameClock::default();
        c.resume(41, Some(142));
        assert_eq!(c.index(150), (49, true));
        assert_eq!(c.missing, 7);
        assert_eq!(c.index(151), (50, false));
        // The board was reset meanwhile: its frame numbers start again, the index goes on.
        let mut c = FrameClock::default();
        c.resume(41, Some(142));
        assert_eq!(c.index(3), (42, true));
        assert_eq!((c.restarts, c.index(4)), (1, (43, false)));
        // A checkpoint without the frame number: whatever comes is next.
        let mut c = FrameClock::default();
        c.resume(41, None);
        assert_eq!(c.index(7), (42, true));
        assert_eq!(c.index(8), (43, false));
    }

    #[test]
    fn small_reads_fill_the_chunks_while_the_decoder_is_behind() {
        use std::io::Write;
        let (mut master, slave) = serialport::TTYPort::pair().unwrap();
        let name = serialport::SerialPort::name(&slave).unwrap();
        drop(slave);
        // Two chunks only; 5 frames of 672 bytes in writes of 100 bytes while nobody decodes.
        let mut s = TiUartSource::open_serial(
            SerialConfig {
                device: name.into(),
                baud: 921_600,
                idle_timeout: Duration::from_millis(400),
                start_timeout: Some(Duration::from_secs(10)),
                queue_chunks: 2,
            },
            DecoderConfig::default(),
            10.0,
        )
        .unwrap();
        let bytes: Vec<u8> = (1..=5).flat_map(|n| frame(n, 30)).collect();
        assert_eq!(bytes.len(), 5 * 672);
        for piece in bytes.chunks(100) {
            master.write_all(piece).unwrap();
            master.flush().unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(500));
        let got = all(&mut s);
        let mut c = Vec::new();
        s.counters(&mut c);
        let get = |k: &str| c.iter().find(|(n, _)| *n == k).unwrap().1;
        assert_eq!(get("ti_uart.serial_dropped_bytes"), 0);
        assert_eq!(got.len(), 5);
        assert_eq!(get("ti_uart.serial_bytes"), bytes.len() as u64);
        s.close().unwrap();
        drop(master);
    }

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let err = TiUartSource::open_serial(
            SerialConfig {
                device: "/dev/egoradar-no-such-tty".into(),
                baud: 921_600,
                idle_timeout: Duration::from_secs(1),
                start_timeout: None,
                queue_chunks: 4,
            },
            DecoderConfig::default(),
            10.0,
        )
        .err()
        .unwrap();
        let msg = err.to_string();
        assert!(
            msg.contains("/dev/egoradar-no-such-tty") && msg.contains("921600"),
            "{msg}"
        );
    }

    #[test]
    fn a_pseudo_terminal_streams_frames_until_it_goes_idle() {
        use serialport::SerialPort;
        use std::io::Write;
        let (mut master, slave) = serialport::TTYPort::pair().unwrap();
        let name = slave.name().unwrap();
        // Its lock would keep the capture from opening the device exclusively.
        drop(slave);
        let mut s = TiUartSource::open_serial(
            SerialConfig {
                device: name.into(),
                baud: 921_600,
                idle_timeout: Duration::from_millis(400),
                start_timeout: Some(Duration::from_secs(10)),
                queue_chunks: 8,
            },
            DecoderConfig::default(),
            10.0,
        )
        .unwrap();
        let writer = std::thread::spawn(move || {
            for n in 1..=5u32 {
                let f = frame(n, n as usize);
                // Split across writes, as a UART delivers it.
                let (a, b) = f.split_at(f.len() / 3);
                master.write_all(a).unwrap();
                master.flush().unwrap();
                std::thread::sleep(Duration::from_millis(20));
                master.write_all(b).unwrap();
                master.flush().unwrap();
            }
            std::thread::sleep(Duration::from_secs(2));
            drop(master);
        });
        let mut points = Vec::new();
        let mut metas = Vec::new();
        loop {
            match s.next_frame().unwrap() {
                TiNext::Frame(m) => {
                    metas.push(m.index);
                    points.push(s.frame().points.len());
                }
                TiNext::NotYet => {}
                TiNext::End => break,
            }
        }
        assert_eq!(metas, [0, 1, 2, 3, 4]);
        assert_eq!(points, [1, 2, 3, 4, 5]);
        let why = s.close().unwrap();
        assert!(why.contains("no byte for 0.4 s"), "{why}");
        let mut c = Vec::new();
        s.counters(&mut c);
        let get = |k: &str| c.iter().find(|(n, _)| *n == k).unwrap().1;
        assert!(get("ti_uart.serial_bytes") > 0);
        assert_eq!(get("ti_uart.serial_dropped_bytes"), 0);
        writer.join().unwrap();
    }
}
