//! The DCA1000EVM's raw ADC data stream over UDP (data port 4098): packet parser, frame
//! reassembler and a small blocking receiver.
//!
//! # Packets
//!
//! Each datagram is a 10-byte header and the payload (DCA1000 user guide, "raw mode"):
//!
//! | bytes | field |
//! | --- | --- |
//! | 0..4 | sequence number, u32 little-endian, +1 per packet (the DCA1000 starts at 1) |
//! | 4..10 | byte count, u48 little-endian: payload bytes sent before this packet |
//! | 10.. | payload, 1 to [`MAX_PAYLOAD`] bytes of the capture's byte stream |
//!
//! The payload bytes are the `.bin` file's bytes ([`crate::dca1000`]): concatenated, they
//! are the capture, frame after frame, so frame `k` is the byte range `[k·F, (k+1)·F)` of
//! the stream for a frame of `F` bytes ([`crate::dca1000::BinLayout::frame_bytes`]).
//!
//! # Reassembly
//!
//! [`Reassembler`] places every payload by its byte count, so order does not matter within
//! the window of [`ReassemblerConfig::window_frames`] frames being assembled at once. A
//! frame is emitted as soon as all its bytes have arrived and every earlier frame has been
//! emitted; when a packet arrives for a frame beyond the window, the oldest frame is emitted
//! as it is: its missing bytes zero-filled and listed ([`Frame::lost`]), so
//! [`Frame::decode`] can count the cube samples they touch (for `CubeHeader::lost_samples`
//! and `FLAG_LOST_SAMPLES`). Frames of which not one byte arrived are not emitted (a
//! stream of zero cubes helps nobody); they are counted in [`Stats::frames_missing`] and
//! show as a gap in [`Frame::index`].
//!
//! Lost packets are also counted from gaps in the sequence numbers
//! ([`Stats::packets_lost`]); a packet whose sequence number is below the highest seen and
//! not among the missing ones is a duplicate and is dropped, as is a packet whose bytes all
//! belong to frames already emitted ([`Stats::late`]). Datagrams shorter than the header,
//! with an empty or oversized payload, of a size other than the configured
//! [`ReassemblerConfig::packet_payload`] (a truncated packet), or whose byte count jumps
//! more than [`ReassemblerConfig::max_jump_frames`] ahead, are rejected and counted in
//! [`Stats::malformed`]; their bytes become holes like lost ones. Nothing here panics on any
//! input.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::io::ErrorKind;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::ops::Range;
use std::time::{Duration, Instant};

use egoradar_types::msg::{ComplexI16, FLAG_LOST_SAMPLES};

use crate::dca1000::{BinError, BinLayout};

/// The DCA1000's raw data UDP port.
pub const DATA_PORT: u16 = 4098;
/// Sequence number (4) and byte count (6).
pub const HEADER_BYTES: usize = 10;
/// Largest payload of a DCA1000 data packet.
pub const MAX_PAYLOAD: usize = 1456;

/// One parsed data packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<'a> {
    pub seq: u32,
    pub byte_count: u64,
    pub payload: &'a [u8],
}

/// A datagram refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("datagram of {len} bytes is shorter than the {HEADER_BYTES}-byte header")]
    Short { len: usize },
    #[error("packet {seq} carries no payload")]
    Empty { seq: u32 },
    #[error("packet {seq}: payload of {len} bytes exceeds the maximum of {max}")]
    TooLong { seq: u32, len: usize, max: usize },
    #[error("packet {seq}: payload of {len} bytes, expected {expected} (truncated?)")]
    WrongSize {
        seq: u32,
        len: usize,
        expected: usize,
    },
    #[error("packet {seq}: byte count {byte_count} jumps {frames} frames past frame {next}")]
    Jump {
        seq: u32,
        byte_count: u64,
        frames: u64,
        next: u64,
    },
}

/// Parse a datagram: header fields and payload (1..=`max_payload` bytes).
pub fn parse_packet(datagram: &[u8], max_payload: usize) -> Result<Packet<'_>, PacketError> {
    if datagram.len() < HEADER_BYTES {
        return Err(PacketError::Short {
            len: datagram.len(),
        });
    }
    let seq = u32::from_le_bytes([datagram[0], datagram[1], datagram[2], datagram[3]]);
    let mut bc = [0u8; 8];
    bc[..6].copy_from_slice(&datagram[4..10]);
    let byte_count = u64::from_le_bytes(bc);
    let payload = &datagram[HEADER_BYTES..];
    if payload.is_empty() {
        return Err(PacketError::Empty { seq });
    }
    if payload.len() > max_payload {
        return Err(PacketError::TooLong {
            seq,
            len: payload.len(),
            max: max_payload,
        });
    }
    Ok(Packet {
        seq,
        byte_count,
        payload,
    })
}

/// Append a datagram (header and payload) to `out`.
pub fn encode_packet(seq: u32, byte_count: u64, payload: &[u8], out: &mut Vec<u8>) {
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&byte_count.to_le_bytes()[..6]);
    out.extend_from_slice(payload);
}

/// Split a byte stream into DCA1000 datagrams of `payload` bytes, sequence numbers from 1.
pub fn packetize(stream: &[u8], payload: usize) -> Vec<Vec<u8>> {
    let payload = payload.clamp(1, MAX_PAYLOAD);
    stream
        .chunks(payload)
        .enumerate()
        .map(|(i, chunk)| {
            let mut d = Vec::with_capacity(HEADER_BYTES + chunk.len());
            encode_packet(i as u32 + 1, (i * payload) as u64, chunk, &mut d);
            d
        })
        .collect()
}

/// Reassembly parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReassemblerConfig {
    /// Bytes per frame (`BinLayout::frame_bytes`).
    pub frame_bytes: usize,
    /// Frames assembled at once; a packet for a later frame forces the oldest out.
    pub window_frames: usize,
    pub max_payload: usize,
    /// If set, packets of any other payload size are rejected as truncated.
    pub packet_payload: Option<usize>,
    /// Byte counts further ahead than this many frames are rejected as corrupt.
    pub max_jump_frames: u64,
    /// Missing sequence numbers remembered for late arrivals.
    pub seq_window: u64,
}

impl ReassemblerConfig {
    pub fn new(frame_bytes: usize) -> Self {
        Self {
            frame_bytes,
            window_frames: 2,
            max_payload: MAX_PAYLOAD,
            packet_payload: None,
            max_jump_frames: 64,
            seq_window: 1 << 16,
        }
    }
}

/// Counters of a reassembler.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Datagrams accepted (including duplicates and late ones).
    pub packets: u64,
    pub payload_bytes: u64,
    /// Datagrams rejected (short, empty, oversized, wrong size, implausible byte count).
    pub malformed: u64,
    pub duplicates: u64,
    /// Packets that arrived out of sequence order and were used.
    pub reordered: u64,
    /// Packets whose frames had already been emitted.
    pub late: u64,
    /// Sequence numbers never seen (final once out of the window or after `finish`).
    pub packets_lost: u64,
    pub frames_complete: u64,
    /// Frames emitted with zero-filled holes.
    pub frames_incomplete: u64,
    /// Frames of which nothing arrived (not emitted).
    pub frames_missing: u64,
    /// Bytes zero-filled in emitted frames.
    pub bytes_lost: u64,
}

/// A reassembled frame of the byte stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Frame number in the stream (byte count / frame bytes).
    pub index: u64,
    /// `frame_bytes` bytes, holes zero-filled.
    pub data: Vec<u8>,
    /// Byte ranges (within the frame) that never arrived, ascending.
    pub lost: Vec<Range<usize>>,
}

impl Frame {
    pub fn lost_bytes(&self) -> usize {
        self.lost.iter().map(|r| r.len()).sum()
    }

    pub fn is_complete(&self) -> bool {
        self.lost.is_empty()
    }

    /// Decode into a `[chirp][rx][sample]` cube; returns the samples zero-filled.
    pub fn decode(&self, layout: &BinLayout, out: &mut [ComplexI16]) -> Result<u32, BinError> {
        layout.decode(&self.data, out)?;
        Ok(layout.lost_samples(&self.lost))
    }

    /// `FLAG_LOST_SAMPLES` if bytes were lost.
    pub fn flags(&self) -> u32 {
        if self.lost.is_empty() {
            0
        } else {
            FLAG_LOST_SAMPLES
        }
    }
}

/// Disjoint, sorted, merged byte ranges.
#[derive(Debug, Default, Clone)]
struct Intervals(Vec<(usize, usize)>);

impl Intervals {
    /// Add `[a, b)`; returns the bytes not covered before.
    fn insert(&mut self, a: usize, b: usize) -> usize {
        if a >= b {
            return 0;
        }
        let v = &mut self.0;
        let i = v.partition_point(|&(_, e)| e < a);
        let mut j = i;
        let (mut na, mut nb) = (a, b);
        let mut new = b - a;
        while j < v.len() && v[j].0 <= b {
            let (s, e) = v[j];
            new -= b.min(e).saturating_sub(a.max(s));
            na = na.min(s);
            nb = nb.max(e);
            j += 1;
        }
        v.splice(i..j, [(na, nb)]);
        new
    }

    fn gaps(&self, len: usize) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut at = 0;
        for &(s, e) in &self.0 {
            if s > at {
                out.push(at..s);
            }
            at = e;
        }
        if at < len {
            out.push(at..len);
        }
        out
    }
}

struct Pending {
    data: Vec<u8>,
    filled: Intervals,
    filled_bytes: usize,
}

/// Frames from DCA1000 packets in any order (within a window), with loss accounting.
pub struct Reassembler {
    cfg: ReassemblerConfig,
    pending: BTreeMap<u64, Pending>,
    /// Lowest frame not yet emitted; `None` before the first packet.
    next_frame: Option<u64>,
    ready: VecDeque<Frame>,
    stats: Stats,
    first_seq: Option<u64>,
    expected_seq: u64,
    missing: BTreeSet<u64>,
    pool: Vec<Vec<u8>>,
}

impl std::fmt::Debug for Reassembler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reassembler")
            .field("cfg", &self.cfg)
            .field("next_frame", &self.next_frame)
            .field("pending", &self.pending.keys().collect::<Vec<_>>())
            .field("stats", &self.stats)
            .finish()
    }
}

impl Reassembler {
    /// A reassembler; a zero frame size or window is raised to 1.
    pub fn new(mut cfg: ReassemblerConfig) -> Self {
        cfg.frame_bytes = cfg.frame_bytes.max(1);
        cfg.window_frames = cfg.window_frames.max(1);
        cfg.max_payload = cfg.max_payload.max(1);
        // A packet must fit the window, or its first frames would be forced out by itself.
        cfg.window_frames = cfg
            .window_frames
            .max(cfg.max_payload.div_ceil(cfg.frame_bytes) + 1);
        Self {
            cfg,
            pending: BTreeMap::new(),
            next_frame: None,
            ready: VecDeque::new(),
            stats: Stats::default(),
            first_seq: None,
            expected_seq: 0,
            missing: BTreeSet::new(),
            pool: Vec::new(),
        }
    }

    pub fn config(&self) -> &ReassemblerConfig {
        &self.cfg
    }

    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Sequence numbers missing so far that may still arrive.
    pub fn packets_outstanding(&self) -> usize {
        self.missing.len()
    }

    /// Whether a frame is being assembled.
    pub fn has_pending(&self) -> bool {
        !self.pending.is_empty()
    }

    /// Feed one datagram. A malformed one is counted and returned as the error; the stream
    /// goes on.
    pub fn push(&mut self, datagram: &[u8]) -> Result<(), PacketError> {
        let parsed = parse_packet(datagram, self.cfg.max_payload).and_then(|p| {
            match self.cfg.packet_payload {
                Some(n) if p.payload.len() != n => Err(PacketError::WrongSize {
                    seq: p.seq,
                    len: p.payload.len(),
                    expected: n,
                }),
                _ => Ok(p),
            }
        });
        match parsed {
            Ok(p) => self.push_packet(p),
            Err(e) => {
                self.stats.malformed += 1;
                tracing::debug!(error = %e, "DCA1000 packet rejected");
                Err(e)
            }
        }
    }

    /// Feed one parsed packet.
    pub fn push_packet(&mut self, p: Packet<'_>) -> Result<(), PacketError> {
        let f = self.cfg.frame_bytes as u64;
        if p.payload.is_empty() {
            self.stats.malformed += 1;
            return Err(PacketError::Empty { seq: p.seq });
        }
        if p.payload.len() > self.cfg.max_payload {
            self.stats.malformed += 1;
            return Err(PacketError::TooLong {
                seq: p.seq,
                len: p.payload.len(),
                max: self.cfg.max_payload,
            });
        }
        let start = p.byte_count.min(u64::MAX >> 16);
        let end = start + p.payload.len() as u64;
        let first = start / f;
        let last = (end - 1) / f;
        if let Some(next) = self.next_frame {
            if first > next.saturating_add(self.cfg.max_jump_frames) {
                self.stats.malformed += 1;
                return Err(PacketError::Jump {
                    seq: p.seq,
                    byte_count: p.byte_count,
                    frames: first - next,
                    next,
                });
            }
        }
        self.stats.packets += 1;
        self.stats.payload_bytes += p.payload.len() as u64;
        if !self.track_seq(p.seq as u64) {
            self.stats.duplicates += 1;
            return Ok(());
        }
        let next = *self.next_frame.get_or_insert(first);
        if last < next {
            self.stats.late += 1;
            return Ok(());
        }
        // Make room: the window holds frames next .. next + window - 1.
        while last
            >= self
                .next_frame
                .unwrap_or(0)
                .saturating_add(self.cfg.window_frames as u64)
        {
            self.flush_oldest();
        }
        let next = self.next_frame.unwrap_or(0);
        for k in first.max(next)..=last {
            let frame_start = k * f;
            let a = start.max(frame_start) - frame_start;
            let b = end.min(frame_start + f) - frame_start;
            let src =
                &p.payload[(frame_start + a - start) as usize..(frame_start + b - start) as usize];
            let fb = self.cfg.frame_bytes;
            let pool = &mut self.pool;
            let pend = self.pending.entry(k).or_insert_with(|| Pending {
                data: pool.pop().unwrap_or_else(|| vec![0; fb]),
                filled: Intervals::default(),
                filled_bytes: 0,
            });
            pend.data[a as usize..b as usize].copy_from_slice(src);
            pend.filled_bytes += pend.filled.insert(a as usize, b as usize);
        }
        self.emit_complete();
        Ok(())
    }

    /// Returns false for a duplicate.
    fn track_seq(&mut self, seq: u64) -> bool {
        let Some(first) = self.first_seq else {
            self.first_seq = Some(seq);
            self.expected_seq = seq + 1;
            return true;
        };
        if seq >= self.expected_seq {
            let gap = seq - self.expected_seq;
            if gap > self.cfg.seq_window {
                self.stats.packets_lost += gap + self.missing.len() as u64;
                self.missing.clear();
            } else {
                self.missing.extend(self.expected_seq..seq);
            }
            self.expected_seq = seq + 1;
        } else if seq < first {
            // Arrived before the first one seen: the ones between are missing.
            if first - seq <= self.cfg.seq_window {
                self.missing.extend(seq + 1..first);
            }
            self.first_seq = Some(seq);
            self.stats.reordered += 1;
        } else if self.missing.remove(&seq) {
            self.stats.reordered += 1;
        } else {
            return false;
        }
        let floor = self.expected_seq.saturating_sub(self.cfg.seq_window);
        while let Some(&s) = self.missing.first() {
            if s >= floor {
                break;
            }
            self.missing.pop_first();
            self.stats.packets_lost += 1;
        }
        true
    }

    fn emit_complete(&mut self) {
        while let Some(next) = self.next_frame {
            match self.pending.get(&next) {
                Some(p) if p.filled_bytes >= self.cfg.frame_bytes => self.flush_oldest(),
                _ => break,
            }
        }
    }

    /// Emit frame `next_frame` as it is (or count it missing) and advance.
    fn flush_oldest(&mut self) {
        let Some(next) = self.next_frame else { return };
        if let Some(p) = self.pending.remove(&next) {
            let lost = p.filled.gaps(self.cfg.frame_bytes);
            if lost.is_empty() {
                self.stats.frames_complete += 1;
            } else {
                self.stats.frames_incomplete += 1;
                self.stats.bytes_lost += lost.iter().map(|r| r.len() as u64).sum::<u64>();
                tracing::debug!(
                    frame = next,
                    holes = lost.len(),
                    "frame emitted with lost bytes"
                );
            }
            self.ready.push_back(Frame {
                index: next,
                data: p.data,
                lost,
            });
        } else {
            self.stats.frames_missing += 1;
        }
        self.next_frame = Some(next + 1);
    }

    /// The next reassembled frame, in stream order.
    pub fn pop(&mut self) -> Option<Frame> {
        self.ready.pop_front()
    }

    /// End of stream: emit every pending frame as it is (the last one is usually partial),
    /// count outstanding sequence numbers as lost.
    pub fn finish(&mut self) {
        while let Some(&last) = self.pending.keys().next_back() {
            let Some(next) = self.next_frame else { break };
            if next > last {
                break;
            }
            self.flush_oldest();
        }
        self.stats.packets_lost += self.missing.len() as u64;
        self.missing.clear();
    }

    /// Give a frame's buffer back for reuse.
    pub fn recycle(&mut self, mut frame: Frame) {
        if frame.data.len() == self.cfg.frame_bytes && self.pool.len() < 4 {
            frame.data.fill(0);
            self.pool.push(frame.data);
        }
    }
}

/// A receive failure.
#[derive(Debug, thiserror::Error)]
pub enum UdpError {
    #[error("DCA1000 UDP {addr}: {reason}")]
    Io { addr: String, reason: String },
}

/// Receiver parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UdpReceiverConfig {
    pub reassembler: ReassemblerConfig,
    /// With no packet for this long, pending frames are flushed and
    /// [`Dca1000UdpReceiver::next_frame`] returns `Ok(None)`.
    pub idle_timeout: Duration,
    /// Kernel receive buffer to ask for (the DCA1000 streams tens of MB/s).
    pub recv_buffer_bytes: usize,
    /// Longest a single wait on the socket lasts, so a caller of
    /// [`Dca1000UdpReceiver::try_next_frame`] regains control this often.
    pub poll_interval: Duration,
}

impl UdpReceiverConfig {
    pub fn new(frame_bytes: usize) -> Self {
        Self {
            reassembler: ReassemblerConfig::new(frame_bytes),
            idle_timeout: Duration::from_secs(1),
            recv_buffer_bytes: 8 << 20,
            poll_interval: Duration::from_millis(50),
        }
    }
}

/// A blocking receiver of the DCA1000 data stream on a UDP socket.
#[derive(Debug)]
pub struct Dca1000UdpReceiver {
    socket: UdpSocket,
    addr: String,
    reassembler: Reassembler,
    buf: Vec<u8>,
    idle_timeout: Duration,
    poll_interval: Duration,
    /// When the last datagram with new data arrived.
    last_datagram: Option<Instant>,
    /// Where the first datagram came from (the DCA1000 sends from 192.168.33.180).
    peer: Option<SocketAddr>,
    foreign_datagrams: u64,
}

impl Dca1000UdpReceiver {
    /// Bind (e.g. `"192.168.33.30:4098"`, the host address the DCA1000 sends to).
    pub fn bind(addr: impl ToSocketAddrs, cfg: UdpReceiverConfig) -> Result<Self, UdpError> {
        let socket = UdpSocket::bind(addr).map_err(|e| UdpError::Io {
            addr: "bind".into(),
            reason: e.to_string(),
        })?;
        Self::from_socket(socket, cfg)
    }

    pub fn from_socket(socket: UdpSocket, cfg: UdpReceiverConfig) -> Result<Self, UdpError> {
        let addr = socket
            .local_addr()
            .map(|a| a.to_string())
            .unwrap_or_else(|_| "?".into());
        let io = |e: std::io::Error| UdpError::Io {
            addr: addr.clone(),
            reason: e.to_string(),
        };
        let poll_interval = cfg
            .poll_interval
            .min(cfg.idle_timeout)
            .max(Duration::from_millis(1));
        socket.set_read_timeout(Some(poll_interval)).map_err(io)?;
        let sock = socket2::SockRef::from(&socket);
        if let Err(e) = sock.set_recv_buffer_size(cfg.recv_buffer_bytes) {
            tracing::warn!(%addr, error = %e, "could not enlarge the UDP receive buffer");
        }
        let got = sock.recv_buffer_size().unwrap_or(0);
        if got < cfg.recv_buffer_bytes / 2 {
            tracing::warn!(
                %addr,
                asked = cfg.recv_buffer_bytes,
                got,
                "UDP receive buffer smaller than asked (raise net.core.rmem_max): expect packet loss at full rate"
            );
        }
        Ok(Self {
            socket,
            addr,
            reassembler: Reassembler::new(cfg.reassembler),
            buf: vec![0; 65536],
            idle_timeout: cfg.idle_timeout,
            poll_interval,
            last_datagram: None,
            peer: None,
            foreign_datagrams: 0,
        })
    }

    /// How long since the last datagram arrived; `None` before the first.
    pub fn idle_for(&self) -> Option<Duration> {
        self.last_datagram.map(|t| t.elapsed())
    }

    /// The sender of the first datagram: the board; datagrams from anyone else are dropped.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// Datagrams dropped because they came from another sender than the board.
    pub fn foreign_datagrams(&self) -> u64 {
        self.foreign_datagrams
    }

    /// End of stream: emit every frame still being assembled ([`Reassembler::finish`]);
    /// [`Dca1000UdpReceiver::try_next_frame`] then returns them.
    pub fn finish(&mut self) {
        self.reassembler.finish();
    }

    /// The next reassembled frame if one is ready or becomes ready within about `wait`
    /// (waits on the socket last at most the poll interval each); `Ok(None)` otherwise.
    /// Never flushes a partial frame: that is [`Dca1000UdpReceiver::finish`]'s job, or a
    /// later frame's, when it pushes the frame out of the window.
    pub fn try_next_frame(&mut self, wait: Duration) -> Result<Option<Frame>, UdpError> {
        let deadline = Instant::now() + wait;
        loop {
            if let Some(f) = self.reassembler.pop() {
                return Ok(Some(f));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    match self.peer {
                        None => {
                            tracing::info!(%from, local = %self.addr, "first DCA1000 datagram");
                            self.peer = Some(from);
                        }
                        // One board per stream: anything else on the port is not its data.
                        Some(p) if p != from => {
                            self.foreign_datagrams += 1;
                            if self.foreign_datagrams == 1 {
                                tracing::warn!(%from, board = %p, "datagrams from a second sender are dropped");
                            }
                            continue;
                        }
                        Some(_) => {}
                    }
                    let before = self.reassembler.stats();
                    let accepted = self.reassembler.push(&self.buf[..n]).is_ok() && {
                        let after = self.reassembler.stats();
                        after.late == before.late && after.duplicates == before.duplicates
                    };
                    // Only new data keeps the stream alive: a board re-armed mid-run (its byte
                    // count back at 0) sends nothing but late packets, and the stream must
                    // then end on the idle timeout rather than wait for ever.
                    if accepted {
                        self.last_datagram = Some(Instant::now());
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                // ICMP port unreachable from an earlier send on a connected socket.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => {}
                Err(e) => {
                    return Err(UdpError::Io {
                        addr: self.addr.clone(),
                        reason: e.to_string(),
                    })
                }
            }
        }
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    pub fn stats(&self) -> Stats {
        self.reassembler.stats()
    }

    pub fn reassembler(&mut self) -> &mut Reassembler {
        &mut self.reassembler
    }

    /// Block until the next frame is reassembled. `Ok(None)` when no packet came for the
    /// idle timeout and no frame is left (the stream stopped; call again to keep waiting).
    pub fn next_frame(&mut self) -> Result<Option<Frame>, UdpError> {
        let start = Instant::now();
        loop {
            if let Some(f) = self.try_next_frame(self.poll_interval)? {
                return Ok(Some(f));
            }
            let quiet_since = self.last_datagram.map_or(start, |t| t.max(start));
            if quiet_since.elapsed() >= self.idle_timeout {
                if self.reassembler.has_pending() {
                    self.reassembler.finish();
                    continue;
                }
                return Ok(None);
            }
        }
    }

    /// Give a frame's buffer back.
    pub fn recycle(&mut self, frame: Frame) {
        self.reassembler.recycle(frame);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_merge_and_count_new_bytes() {
        let mut iv = Intervals::default();
        assert_eq!(iv.insert(10, 20), 10);
        assert_eq!(iv.insert(30, 40), 10);
        assert_eq!(iv.insert(15, 35), 10);
        assert_eq!(iv.0, vec![(10, 40)]);
        assert_eq!(iv.insert(0, 10), 10);
        assert_eq!(iv.insert(5, 25), 0);
        assert_eq!(iv.gaps(50), vec![40..50]);
        assert_eq!(iv.insert(7, 7), 0);
    }

    #[test]
    fn header_round_trip() {
        let mut d = Vec::new();
        encode_packet(7, 0x0000_1234_5678_9abc, &[1, 2, 3], &mut d);
        let p = parse_packet(&d, MAX_PAYLOAD).unwrap();
        assert_eq!(
            (p.seq, p.byte_count, p.payload),
            (7, 0x1234_5678_9abc, &[1u8, 2, 3][..])
        );
        assert_eq!(
            parse_packet(&d[..9], MAX_PAYLOAD),
            Err(PacketError::Short { len: 9 })
        );
        assert_eq!(
            parse_packet(&d[..10], MAX_PAYLOAD),
            Err(PacketError::Empty { seq: 7 })
        );
    }

    #[test]
    fn in_order_stream_gives_complete_frames() {
        let stream: Vec<u8> = (0..3000u32).map(|i| i as u8).collect();
        let mut r = Reassembler::new(ReassemblerConfig::new(1000));
        for d in packetize(&stream, 128) {
            r.push(&d).unwrap();
        }
        r.finish();
        for k in 0..3 {
            let f = r.pop().unwrap();
            assert_eq!(f.index, k);
            assert!(f.is_complete());
            assert_eq!(f.data, stream[k as usize * 1000..][..1000]);
        }
        assert!(r.pop().is_none());
        assert_eq!(r.stats().frames_complete, 3);
    }
}
