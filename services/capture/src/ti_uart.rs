//! The TI mmWave SDK out-of-box demo's UART output: the on-chip point cloud of each frame as a
//! TLV packet, decoded from bytes that come in any chunking (a serial port, a recorded file).
//!
//! # The stream (mmWave SDK 3.x, `mmw` demo, `MmwDemo_transmitProcessedOutput`)
//!
//! Every frame is one packet on the data UART, little-endian throughout:
//!
//! | offset | field (`MmwDemo_output_message_header`) | type |
//! | --- | --- | --- |
//! | 0 | magicWord: 0x0102, 0x0304, 0x0506, 0x0708 | 4 × u16 |
//! | 8 | version (SDK version, `0xMMmmBBbb`: major in the top byte) | u32 |
//! | 12 | totalPacketLen (header + TLVs + padding to a multiple of 32 bytes) | u32 |
//! | 16 | platform (e.g. 0xA1843) | u32 |
//! | 20 | frameNumber | u32 |
//! | 24 | timeCpuCycles | u32 |
//! | 28 | numDetectedObj | u32 |
//! | 32 | numTLVs | u32 |
//! | 36 | subFrameNumber | u32 |
//!
//! then `numTLVs` TLVs, each a `MmwDemo_output_message_tl` (type u32, length u32: the payload
//! bytes after this 8-byte header) and its payload, then padding. This module reads:
//!
//! * type 1, `MMWDEMO_OUTPUT_MSG_DETECTED_POINTS`: `DPIF_PointCloudCartesian` per point, x, y,
//!   z (m) and velocity (m/s, radial, positive away from the radar), four f32;
//! * type 7, `MMWDEMO_OUTPUT_MSG_DETECTED_POINTS_SIDE_INFO`: `DPIF_PointCloudSideInfo` per
//!   point, snr and noise, two i16 in steps of 0.1 dB;
//!
//! and skips every other type (range profile, heat maps, statistics, temperature) by its
//! length. SDK 1.x/2.x packets (version major below 3) carry type 1 in another format
//! (Q-format int16 with a descriptor) and are rejected as [`DecodeError::UnsupportedVersion`].
//!
//! # Robustness
//!
//! The decoder never trusts a length: a packet must fit `max_packet_bytes`, its TLVs must tile
//! it up to at most `max_padding_bytes` of padding (TI pads to 32-byte segments), type 1 must
//! hold exactly `numDetectedObj` points and type 7 one side-info entry per point. The TLV
//! chain is checked as soon as its headers arrive, so a corrupt length is refused without
//! waiting for the bytes it claims. A refused packet is counted ([`DecoderStats`]), returned
//! as an error, and the search for the next magic word starts one byte after the refused one.
//! Bytes lost inside a packet make its length reach into the next packet, whose magic word
//! then lies inside it: such a packet is refused too ([`DecodeError::EmbeddedMagic`]), so the
//! loss costs that frame only. (The protocol has no checksum: fewer than 8 bytes lost, which
//! leave no whole magic word inside, or flipped bits within a point go undetected.) Bytes
//! before a magic word are skipped and counted as a resync. The buffer never holds more than
//! `max_packet_bytes`.
//!
//! # Frames
//!
//! TI's demo reports points in the sensor's frame with x to the right of boresight, y along
//! boresight and z up. [`to_detection`] converts once, at this edge, to the radar frame of
//! the project (REP 103: x along boresight, y left, z up: `x_r = y_ti`, `y_r = −x_ti`,
//! `z_r = z_ti`) and through the radar's mount into `base_link`, as the DSP does.

pub mod source;

use egoradar_types::config::{Mount, RadarConfig};
use egoradar_types::msg::Detection;

/// The magic word as it appears on the wire: the u16s 0x0102, 0x0304, 0x0506, 0x0708, LE.
pub const MAGIC: [u8; 8] = [0x02, 0x01, 0x04, 0x03, 0x06, 0x05, 0x08, 0x07];
/// `sizeof(MmwDemo_output_message_header)` in SDK 3.x.
pub const HEADER_BYTES: usize = 40;
/// `sizeof(MmwDemo_output_message_tl)`.
pub const TLV_HEADER_BYTES: usize = 8;
/// `MMWDEMO_OUTPUT_MSG_SEGMENT_LEN`: the demo pads each packet to a multiple of this.
pub const SEGMENT_BYTES: usize = 32;
/// `MMWDEMO_OUTPUT_MSG_DETECTED_POINTS`.
pub const TLV_DETECTED_POINTS: u32 = 1;
/// `MMWDEMO_OUTPUT_MSG_RANGE_PROFILE` (skipped).
pub const TLV_RANGE_PROFILE: u32 = 2;
/// `MMWDEMO_OUTPUT_MSG_STATS` (skipped).
pub const TLV_STATS: u32 = 6;
/// `MMWDEMO_OUTPUT_MSG_DETECTED_POINTS_SIDE_INFO`.
pub const TLV_SIDE_INFO: u32 = 7;
/// `sizeof(DPIF_PointCloudCartesian)`.
pub const POINT_BYTES: usize = 16;
/// `sizeof(DPIF_PointCloudSideInfo)`.
pub const SIDE_INFO_BYTES: usize = 4;
/// The oldest SDK whose packets this decoder reads (the version field's top byte).
pub const MIN_SDK_MAJOR: u32 = 3;

/// One detected point as the demo reports it: TI's sensor frame, SI units, dB.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TiPoint {
    /// Right of boresight, m.
    pub x: f32,
    /// Along boresight, m.
    pub y: f32,
    /// Up, m.
    pub z: f32,
    /// Radial velocity, positive away from the radar, m/s.
    pub velocity: f32,
    /// From the side-info TLV, dB (0.1 dB steps); NaN when the frame had none.
    pub snr_db: f32,
    /// Noise of the CFAR cell, dB; NaN when the frame had no side info.
    pub noise_db: f32,
}

/// The header fields of one packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameHeader {
    pub version: u32,
    pub total_packet_len: u32,
    pub platform: u32,
    pub frame_number: u32,
    pub time_cpu_cycles: u32,
    pub num_detected_obj: u32,
    pub num_tlvs: u32,
    pub sub_frame_number: u32,
}

/// One decoded frame. Reused from frame to frame: [`Decoder::poll`] overwrites it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TiFrame {
    pub header: FrameHeader,
    /// Finite points, in the packet's order.
    pub points: Vec<TiPoint>,
    /// Whether a side-info TLV gave each point its SNR and noise.
    pub side_info: bool,
    /// Points dropped for a NaN or infinite coordinate or velocity.
    pub non_finite_points: u32,
    /// TLVs of other types, skipped.
    pub skipped_tlvs: u32,
    /// Bytes were skipped or packets refused since the previous frame: frames may be missing.
    pub gap_before: bool,
}

/// Decoder limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecoderConfig {
    /// Longest packet accepted; also the most the decoder ever buffers.
    pub max_packet_bytes: usize,
    /// Most bytes allowed between the end of the last TLV and `totalPacketLen`.
    pub max_padding_bytes: usize,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        Self {
            // The demo's largest optional TLVs (heat maps) stay well below this at 921600 baud.
            max_packet_bytes: 256 << 10,
            max_padding_bytes: SEGMENT_BYTES - 1,
        }
    }
}

/// A packet the decoder refused. The stream goes on at the next magic word.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("frame {frame}: totalPacketLen {total} is outside {HEADER_BYTES}..={max} bytes")]
    PacketLength { frame: u32, total: u32, max: usize },
    #[error("frame {frame}: numTLVs {tlvs} cannot fit in a packet of {total} bytes")]
    TlvCount { frame: u32, tlvs: u32, total: u32 },
    #[error(
        "frame {frame}: TLV {index} (type {tlv_type}, length {length}) runs past the packet's \
         {total} bytes"
    )]
    TlvOverrun {
        frame: u32,
        index: u32,
        tlv_type: u32,
        length: u32,
        total: u32,
    },
    #[error(
        "frame {frame}: the TLVs end at byte {end} of a packet of {total} bytes (at most \
         {max_padding} bytes of padding)"
    )]
    Padding {
        frame: u32,
        end: usize,
        total: u32,
        max_padding: usize,
    },
    #[error(
        "frame {frame}: TLV type {tlv_type} holds {length} bytes, not {expected} for \
         numDetectedObj = {points}"
    )]
    PointsLength {
        frame: u32,
        tlv_type: u32,
        length: u32,
        expected: u64,
        points: u32,
    },
    #[error(
        "frame {frame}: a magic word at byte {at} of the packet: it ran into the next frame \
         (bytes were lost)"
    )]
    EmbeddedMagic { frame: u32, at: usize },
    #[error("frame {frame}: more than one TLV of type {tlv_type}")]
    DuplicateTlv { frame: u32, tlv_type: u32 },
    #[error("frame {frame}: numDetectedObj = {points} but no detected-points TLV")]
    MissingPoints { frame: u32, points: u32 },
    #[error(
        "frame {frame}: SDK version {version:#010x} (major {}) is not read; the points of \
         SDK {MIN_SDK_MAJOR}.x and later are",
        version >> 24
    )]
    UnsupportedVersion { frame: u32, version: u32 },
    #[error("the stream ended inside a packet ({bytes} bytes of it received)")]
    Truncated { bytes: usize },
}

/// Counters over the decoder's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    pub bytes: u64,
    pub frames: u64,
    pub points: u64,
    /// Runs of bytes skipped to find a magic word.
    pub resyncs: u64,
    pub skipped_bytes: u64,
    /// Packets refused for an inconsistent length or structure.
    pub corrupt: u64,
    /// Packets of an SDK whose format is not read.
    pub unsupported: u64,
    /// A packet cut off by the end of the stream.
    pub truncated: u64,
    pub skipped_tlvs: u64,
    pub non_finite_points: u64,
}

/// What [`Decoder::poll`] has.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Poll {
    /// A frame was written into the caller's [`TiFrame`].
    Frame,
    /// A packet was refused (already counted); poll again.
    Rejected(DecodeError),
    /// Push more bytes.
    NeedMore,
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(b, at))
}

fn i16_at(b: &[u8], at: usize) -> i16 {
    i16::from_le_bytes([b[at], b[at + 1]])
}

/// Where the first magic word starts in `b`, or `None`.
fn find_magic(b: &[u8]) -> Option<usize> {
    let mut from = 0;
    while let Some(i) = b[from..].iter().position(|&x| x == MAGIC[0]) {
        let at = from + i;
        if b.len() - at < MAGIC.len() {
            return None;
        }
        if b[at..at + MAGIC.len()] == MAGIC {
            return Some(at);
        }
        from = at + 1;
    }
    None
}

/// Bytes at the end of `b` that could be the start of a magic word cut by the chunking.
fn magic_prefix_len(b: &[u8]) -> usize {
    (1..MAGIC.len())
        .rev()
        .find(|&n| b.len() >= n && b[b.len() - n..] == MAGIC[..n])
        .unwrap_or(0)
}

impl FrameHeader {
    /// The header at the start of `b` (at least [`HEADER_BYTES`] long, magic included).
    pub fn parse(b: &[u8]) -> Self {
        Self {
            version: u32_at(b, 8),
            total_packet_len: u32_at(b, 12),
            platform: u32_at(b, 16),
            frame_number: u32_at(b, 20),
            time_cpu_cycles: u32_at(b, 24),
            num_detected_obj: u32_at(b, 28),
            num_tlvs: u32_at(b, 32),
            sub_frame_number: u32_at(b, 36),
        }
    }
}

/// The streaming decoder: [`Decoder::push`] bytes in any chunking, [`Decoder::poll`] frames
/// out.
#[derive(Debug)]
pub struct Decoder {
    cfg: DecoderConfig,
    buf: Vec<u8>,
    /// Consumed bytes at the front of `buf`.
    start: usize,
    stats: DecoderStats,
    /// Inside a run of skipped bytes (one resync per run).
    skipping: bool,
    gap: bool,
}

impl Decoder {
    pub fn new(cfg: DecoderConfig) -> Self {
        let cfg = DecoderConfig {
            max_packet_bytes: cfg.max_packet_bytes.max(HEADER_BYTES),
            ..cfg
        };
        Self {
            buf: Vec::with_capacity(cfg.max_packet_bytes),
            cfg,
            start: 0,
            stats: DecoderStats::default(),
            skipping: false,
            gap: false,
        }
    }

    pub fn config(&self) -> &DecoderConfig {
        &self.cfg
    }

    pub fn stats(&self) -> &DecoderStats {
        &self.stats
    }

    /// Bytes held, not yet decoded.
    pub fn buffered(&self) -> usize {
        self.buf.len() - self.start
    }

    /// Take as many bytes of `data` as the buffer has room for; returns how many. Poll until
    /// [`Poll::NeedMore`] before pushing the rest: a full buffer always holds a frame or a
    /// packet to refuse.
    pub fn push(&mut self, data: &[u8]) -> usize {
        if self.start > 0 && (self.buf.len() + data.len() > self.cfg.max_packet_bytes) {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        let n = data.len().min(self.cfg.max_packet_bytes - self.buf.len());
        self.buf.extend_from_slice(&data[..n]);
        self.stats.bytes += n as u64;
        n
    }

    /// The end of the stream: a partial packet still held is counted and dropped; returns the
    /// error for it, if there was one.
    pub fn finish(&mut self) -> Option<DecodeError> {
        let held = self.buffered();
        self.buf.clear();
        self.start = 0;
        if held == 0 {
            return None;
        }
        self.gap = true;
        self.stats.truncated += 1;
        Some(DecodeError::Truncated { bytes: held })
    }

    fn skip(&mut self, n: usize) {
        if n == 0 {
            return;
        }
        if !self.skipping {
            self.skipping = true;
            self.stats.resyncs += 1;
        }
        self.gap = true;
        self.stats.skipped_bytes += n as u64;
        self.start += n;
    }

    fn reject(&mut self, e: DecodeError) -> Poll {
        self.stats.corrupt += 1;
        self.gap = true;
        // The length is not trusted: look for the next magic word from the next byte on.
        self.skipping = false;
        self.skip(1);
        self.skipping = true;
        Poll::Rejected(e)
    }

    /// Decode the next frame into `out` if the bytes pushed so far hold one.
    pub fn poll(&mut self, out: &mut TiFrame) -> Poll {
        // Find the magic word.
        let held = &self.buf[self.start..];
        match find_magic(held) {
            Some(i) => self.skip(i),
            None => {
                let keep = magic_prefix_len(held);
                self.skip(held.len() - keep);
                return Poll::NeedMore;
            }
        }
        let b = &self.buf[self.start..];
        if b.len() < HEADER_BYTES {
            return Poll::NeedMore;
        }
        let h = FrameHeader::parse(b);
        let frame = h.frame_number;
        let total = h.total_packet_len as usize;
        if total < HEADER_BYTES || total > self.cfg.max_packet_bytes {
            return self.reject(DecodeError::PacketLength {
                frame,
                total: h.total_packet_len,
                max: self.cfg.max_packet_bytes,
            });
        }
        if h.num_tlvs as usize > (total - HEADER_BYTES) / TLV_HEADER_BYTES {
            return self.reject(DecodeError::TlvCount {
                frame,
                tlvs: h.num_tlvs,
                total: h.total_packet_len,
            });
        }
        // The TLV chain, as far as its headers have arrived.
        let mut at = HEADER_BYTES;
        for index in 0..h.num_tlvs {
            if at + TLV_HEADER_BYTES > total {
                // Even this TLV's header runs past the packet.
                return self.reject(DecodeError::TlvOverrun {
                    frame,
                    index,
                    tlv_type: 0,
                    length: 0,
                    total: h.total_packet_len,
                });
            }
            if b.len() < at + TLV_HEADER_BYTES {
                return Poll::NeedMore;
            }
            let (tlv_type, length) = (u32_at(b, at), u32_at(b, at + 4));
            let end = (at + TLV_HEADER_BYTES) as u64 + u64::from(length);
            if end > total as u64 {
                return self.reject(DecodeError::TlvOverrun {
                    frame,
                    index,
                    tlv_type,
                    length,
                    total: h.total_packet_len,
                });
            }
            at = end as usize;
        }
        if total - at > self.cfg.max_padding_bytes {
            return self.reject(DecodeError::Padding {
                frame,
                end: at,
                total: h.total_packet_len,
                max_padding: self.cfg.max_padding_bytes,
            });
        }
        if b.len() < total {
            return Poll::NeedMore;
        }
        // Bytes lost inside a packet make its length reach into the next one: the next magic
        // word then lies inside (the demo's protocol has no checksum to tell otherwise).
        if let Some(i) = find_magic(&b[1..total]) {
            return self.reject(DecodeError::EmbeddedMagic { frame, at: i + 1 });
        }
        if h.version >> 24 < MIN_SDK_MAJOR {
            // Structurally sound: skip it whole, no resync needed.
            self.stats.unsupported += 1;
            self.gap = true;
            self.start += total;
            return Poll::Rejected(DecodeError::UnsupportedVersion {
                frame,
                version: h.version,
            });
        }
        match parse_payloads(&b[..total], &h, out) {
            Ok(()) => {
                self.skipping = false;
                out.gap_before = std::mem::take(&mut self.gap);
                self.start += total;
                self.stats.frames += 1;
                self.stats.points += out.points.len() as u64;
                self.stats.skipped_tlvs += u64::from(out.skipped_tlvs);
                self.stats.non_finite_points += u64::from(out.non_finite_points);
                if self.start == self.buf.len() {
                    self.buf.clear();
                    self.start = 0;
                }
                Poll::Frame
            }
            Err(e) => self.reject(e),
        }
    }
}

/// The TLV payloads of a packet whose chain is known to tile it.
fn parse_payloads(p: &[u8], h: &FrameHeader, out: &mut TiFrame) -> Result<(), DecodeError> {
    let frame = h.frame_number;
    let n = h.num_detected_obj;
    out.header = *h;
    out.points.clear();
    out.side_info = false;
    out.non_finite_points = 0;
    out.skipped_tlvs = 0;
    let mut points_at = None;
    let mut side_at = None;
    let mut at = HEADER_BYTES;
    for _ in 0..h.num_tlvs {
        let (tlv_type, length) = (u32_at(p, at), u32_at(p, at + 4));
        let payload = at + TLV_HEADER_BYTES;
        let check = |per: usize| {
            let expected = u64::from(n) * per as u64;
            if u64::from(length) == expected {
                Ok(())
            } else {
                Err(DecodeError::PointsLength {
                    frame,
                    tlv_type,
                    length,
                    expected,
                    points: n,
                })
            }
        };
        let slot = match tlv_type {
            TLV_DETECTED_POINTS => {
                check(POINT_BYTES)?;
                Some(&mut points_at)
            }
            TLV_SIDE_INFO => {
                check(SIDE_INFO_BYTES)?;
                Some(&mut side_at)
            }
            _ => {
                out.skipped_tlvs += 1;
                None
            }
        };
        if let Some(slot) = slot {
            if slot.replace(payload).is_some() {
                return Err(DecodeError::DuplicateTlv { frame, tlv_type });
            }
        }
        at = payload + length as usize;
    }
    let Some(points_at) = points_at else {
        return if n == 0 {
            Ok(())
        } else {
            Err(DecodeError::MissingPoints { frame, points: n })
        };
    };
    out.side_info = side_at.is_some();
    for i in 0..n as usize {
        let q = points_at + i * POINT_BYTES;
        let (x, y, z, velocity) = (
            f32_at(p, q),
            f32_at(p, q + 4),
            f32_at(p, q + 8),
            f32_at(p, q + 12),
        );
        if !(x.is_finite() && y.is_finite() && z.is_finite() && velocity.is_finite()) {
            out.non_finite_points += 1;
            continue;
        }
        let (snr_db, noise_db) = match side_at {
            Some(s) => {
                let q = s + i * SIDE_INFO_BYTES;
                (
                    f32::from(i16_at(p, q)) * 0.1,
                    f32::from(i16_at(p, q + 2)) * 0.1,
                )
            }
            None => (f32::NAN, f32::NAN),
        };
        out.points.push(TiPoint {
            x,
            y,
            z,
            velocity,
            snr_db,
            noise_db,
        });
    }
    Ok(())
}

/// What [`encode_frame`] writes into a header (the lengths and counts it computes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EncodeHeader {
    pub version: u32,
    pub platform: u32,
    pub frame_number: u32,
    pub time_cpu_cycles: u32,
    pub sub_frame_number: u32,
}

/// SDK 3.5.0.4, as the demo writes it.
pub const SDK_VERSION_3_5: u32 = 0x0305_0004;
/// The `platform` field of an xWR18xx.
pub const PLATFORM_XWR18XX: u32 = 0x000A_1843;

/// 0.1 dB steps, saturated to the i16 range; NaN gives 0.
fn tenth_db(v: f32) -> i16 {
    if v.is_nan() {
        0
    } else {
        (v * 10.0)
            .round()
            .clamp(f32::from(i16::MIN), f32::from(i16::MAX)) as i16
    }
}

/// Append one packet as the demo sends it: header, type 1 (if there are points), type 7 (if
/// `side_info`), the `extra` TLVs (type, payload) in order, zero padding to 32 bytes.
pub fn encode_frame(
    h: &EncodeHeader,
    points: &[TiPoint],
    side_info: bool,
    extra: &[(u32, &[u8])],
    out: &mut Vec<u8>,
) {
    let n = points.len();
    let own = match (n > 0, side_info) {
        (false, _) => 0,
        (true, false) => 1,
        (true, true) => 2,
    };
    let num_tlvs = own + extra.len();
    let mut body = extra
        .iter()
        .map(|(_, p)| TLV_HEADER_BYTES + p.len())
        .sum::<usize>();
    if n > 0 {
        body += TLV_HEADER_BYTES + n * POINT_BYTES;
        if side_info {
            body += TLV_HEADER_BYTES + n * SIDE_INFO_BYTES;
        }
    }
    let total = (HEADER_BYTES + body).div_ceil(SEGMENT_BYTES) * SEGMENT_BYTES;
    let begin = out.len();
    out.extend_from_slice(&MAGIC);
    for v in [
        h.version,
        total as u32,
        h.platform,
        h.frame_number,
        h.time_cpu_cycles,
        n as u32,
        num_tlvs as u32,
        h.sub_frame_number,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let tlv_header = |out: &mut Vec<u8>, t: u32, l: usize| {
        out.extend_from_slice(&t.to_le_bytes());
        out.extend_from_slice(&(l as u32).to_le_bytes());
    };
    if n > 0 {
        tlv_header(out, TLV_DETECTED_POINTS, n * POINT_BYTES);
        for p in points {
            for v in [p.x, p.y, p.z, p.velocity] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        if side_info {
            tlv_header(out, TLV_SIDE_INFO, n * SIDE_INFO_BYTES);
            for p in points {
                out.extend_from_slice(&tenth_db(p.snr_db).to_le_bytes());
                out.extend_from_slice(&tenth_db(p.noise_db).to_le_bytes());
            }
        }
    }
    for (t, payload) in extra {
        tlv_header(out, *t, payload.len());
        out.extend_from_slice(payload);
    }
    out.resize(begin + total, 0);
}

/// The radar-frame quantities of a point: range, the DSP's azimuth and elevation (angles of
/// the direction cosines y/R and z/R), and the point (x_r, y_r, z_r).
fn radar_frame(p: &TiPoint) -> (f64, f64, f64, [f64; 3]) {
    let r = [f64::from(p.y), -f64::from(p.x), f64::from(p.z)];
    let range = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    let (az, el) = if range > 0.0 {
        (
            (r[1] / range).clamp(-1.0, 1.0).asin(),
            (r[2] / range).clamp(-1.0, 1.0).asin(),
        )
    } else {
        (0.0, 0.0)
    };
    (range, az, el, r)
}

/// Bin sizes for the fractional bins of a [`Detection`] (the demo reports none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bins {
    pub range_bin_m: f64,
    pub velocity_bin_mps: f64,
}

impl Bins {
    pub fn of(radar: &RadarConfig) -> Self {
        Self {
            range_bin_m: radar.range_bin_m(),
            velocity_bin_mps: radar.velocity_resolution_mps(),
        }
    }
}

/// A TI point as a project [`Detection`]: TI's axes to the radar frame, then the mount into
/// `base_link` (the DSP's convention). `power_db` is SNR + noise (the demo's dB scale);
/// without side info SNR and power are NaN (unknown: the tracker uses its resolution-limited
/// noise). The azimuth bin is not known: NaN.
pub fn to_detection(p: &TiPoint, mount: &Mount, bins: &Bins) -> Detection {
    let (range, az, el, [xr, yr, zr]) = radar_frame(p);
    let (sy, cy) = mount.yaw_rad.sin_cos();
    let v = f64::from(p.velocity);
    Detection {
        range_m: range as f32,
        azimuth_rad: az as f32,
        elevation_rad: el as f32,
        radial_velocity_mps: p.velocity,
        x_m: (mount.x_m + cy * xr - sy * yr) as f32,
        y_m: (mount.y_m + sy * xr + cy * yr) as f32,
        z_m: (mount.height_m + zr) as f32,
        power_db: p.snr_db + p.noise_db,
        snr_db: p.snr_db,
        range_bin: (range / bins.range_bin_m) as f32,
        doppler_bin: (v / bins.velocity_bin_mps) as f32,
        azimuth_bin: f32::NAN,
    }
}

/// The inverse of [`to_detection`]: a `base_link` detection as the point TI's demo would
/// report (for writing a stream from simulated detections).
pub fn from_detection(d: &Detection, mount: &Mount) -> TiPoint {
    let (sy, cy) = mount.yaw_rad.sin_cos();
    let (dx, dy) = (f64::from(d.x_m) - mount.x_m, f64::from(d.y_m) - mount.y_m);
    let (xr, yr) = (cy * dx + sy * dy, -sy * dx + cy * dy);
    let zr = f64::from(d.z_m) - mount.height_m;
    let snr = if d.snr_db.is_finite() { d.snr_db } else { 0.0 };
    TiPoint {
        x: (-yr) as f32,
        y: xr as f32,
        z: zr as f32,
        velocity: d.radial_velocity_mps,
        snr_db: snr,
        noise_db: if d.power_db.is_finite() {
            d.power_db - snr
        } else {
            0.0
        },
    }
}

#[cfg(test)]
mod tests;
