//! DCA1000EVM raw ADC captures (`adc_data.bin` from mmWave Studio after its packet reorder
//! and zero fill, or the DCA1000 CLI's `*_Raw_0.bin` without sequence headers): a streaming
//! reader that gives one `[chirp][rx][sample]` cube of [`ComplexI16`] per frame, and a
//! writer that lays simulator cubes out the same way.
//!
//! # The layout (TI SWRA581 "Mmwave Radar Device ADC Raw Data Capture", mmWave Studio's
//! `rawDataReader.m`, DCA1000EVM user guide)
//!
//! The file is a flat little-endian int16 stream with no header; frames follow each other,
//! chirps within a frame in transmission order (`loop * n_tx + tx_slot`). This module
//! describes it in two steps, which is how TI's readers undo it:
//!
//! 1. **LVDS lanes → a stream of complex values.** For complex ADC data with `L` lanes
//!    (`L` = 2 or 4) the int16 words come in groups of `2L`: the first `L` are the I parts
//!    of `L` consecutive complex values, the next `L` their Q parts. Two lanes:
//!    `I0 I1 Q0 Q1 I2 I3 Q2 Q3 ...`; four lanes: `I0 I1 I2 I3 Q0 Q1 Q2 Q3 ...` (SWRA581's
//!    xWR16xx reader: `LVDS(c) = adc(i) + j·adc(i+2); LVDS(c+1) = adc(i+1) + j·adc(i+3)`;
//!    `rawDataReader.m`: `dp_reshape2LaneLVDS` / `dp_reshape4LaneLVDS`). [`IqOrder::QFirst`]
//!    swaps the two halves (mmWave Studio's IQ-swap option). Real ADC data has no groups:
//!    the words are the real values, lanes carrying consecutive samples.
//! 2. **Complex values → channels.** Within each chirp the values of the `S` stored
//!    channels come either **non-interleaved** (`[slot][sample]`: all samples of RX0, then of
//!    RX1, ...; the SDK's `adcbufCfg ChanInterleave = 1` and SWRA581's xWR16xx/18xx reader,
//!    `reshape(LVDS, numADCSamples*numRX, numChirps)` then RX `r` is the `r`-th block of
//!    `numADCSamples`), or **interleaved** (`[sample][slot]`: one value of every channel per
//!    sample; `ChanInterleave = 0`).
//!
//! The xWR14xx streams one RX per LVDS lane, always four lanes, the unused ones zero
//! (SWRA581's xWR14xx reader: `reshape(adc, 8, [])`, RX `r` = row `r` + j·row `r + 4`): in
//! the two-step description that is 4 lanes, interleaved, with `S = 4` stored channels of
//! which the cube takes those channelCfg enables. The xWR16xx/18xx store only the enabled
//! RX (`S = n_rx`), non-interleaved, on 2 lanes (SWRA581: "number of lanes is always 2");
//! the xWR18xx can also stream on 4 lanes ([`BinLayout::with_lanes`]).
//!
//! With 12- or 14-bit ADC words the readers compensate for a missing sign extension: a
//! word above `2^(bits-1) - 1` has `2^bits` subtracted (SWRA581, `l_max`); sign-extended
//! words are unaffected.
//!
//! # Bad files
//!
//! Frames are read one at a time (a [`BufReader`], one frame buffer). Every complete frame
//! is returned first; what follows depends on [`TailPolicy`]: a file that ends inside a
//! frame is an error naming the frame, its byte offset and how many bytes it lacks
//! ([`BinError::Truncated`], which also says when the length is not even a whole number of
//! samples — misaligned data), or, with [`TailPolicy::ZeroFill`], the partial frame is
//! returned zero-filled with its missing samples counted ([`FrameRead::lost_samples`]), for
//! `CubeHeader::lost_samples` and `FLAG_LOST_SAMPLES`. Capture files longer than the
//! configured frame count are read to their end; `.cfg`/file mismatches that change the
//! frame size show up as a tail error on the last frame.

use std::fs::File;
use std::io::{BufReader, BufWriter, ErrorKind, Read, Write};
use std::path::{Path, PathBuf};

use egoradar_types::config::{AdcFormat, RadarConfig};
use egoradar_types::msg::{
    ComplexI16, FLAG_LOST_SAMPLES, SAMPLE_FORMAT_COMPLEX, SAMPLE_FORMAT_REAL,
};

use crate::ti_cfg::{self, CfgError, CfgOptions, Device, TiCfg};

/// Order of the channels' values within a chirp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelOrder {
    /// `[slot][sample]`: each RX's samples in one block (`ChanInterleave = 1`).
    NonInterleaved,
    /// `[sample][slot]`: all RX of one sample together (`ChanInterleave = 0`).
    Interleaved,
}

/// Which half of each LVDS lane group comes first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IqOrder {
    IFirst,
    QFirst,
}

/// How a frame is laid out in a DCA1000 capture.
#[derive(Debug, Clone, PartialEq)]
pub struct BinLayout {
    pub format: AdcFormat,
    pub adc_bits: u32,
    /// LVDS lanes: 2 or 4.
    pub lanes: usize,
    pub channel_order: ChannelOrder,
    pub iq_order: IqOrder,
    pub n_samples: usize,
    /// Chirps per frame (loops × TX).
    pub n_chirps: usize,
    /// Channels stored per chirp (4 on the xWR14xx, the enabled RX otherwise).
    pub slots: usize,
    /// For each cube RX, its stored channel.
    pub rx_slots: Vec<usize>,
}

/// A layout or a capture refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BinError {
    #[error("DCA1000 layout: {0}")]
    Layout(String),
    #[error("{file}: read error at byte offset {offset}: {reason}")]
    Io {
        file: String,
        offset: u64,
        reason: String,
    },
    #[error(
        "{file}: truncated: frame {frame} starts at byte offset {offset} but only {have} of its \
         {need} bytes follow{misaligned}",
        misaligned = if *.have % *.sample_bytes != 0 {
            format!(" (the file ends inside a sample: misaligned by {} bytes of a {}-byte sample)", .have % .sample_bytes, .sample_bytes)
        } else {
            String::new()
        }
    )]
    Truncated {
        file: String,
        frame: u64,
        offset: u64,
        have: usize,
        need: usize,
        sample_bytes: usize,
    },
    #[error("{file}: holds no complete frame: {len} bytes, a frame is {need} bytes")]
    NoFrame { file: String, len: u64, need: usize },
    #[error("cube buffer holds {got} samples, the layout needs {expected}")]
    Buffer { expected: usize, got: usize },
    #[error("frame bytes: got {got}, the layout needs {expected}")]
    FrameBytes { expected: usize, got: usize },
    #[error(transparent)]
    Cfg(#[from] CfgError),
}

impl BinLayout {
    /// The documented default layout of `device` for `radar` (RX assumed to be the physical
    /// RX `0..n_rx`; [`BinLayout::from_cfg`] uses channelCfg's mask instead).
    pub fn for_device(device: Device, radar: &RadarConfig) -> Result<Self, BinError> {
        let rx: Vec<usize> = (0..radar.n_rx()).collect();
        Self::build(device, radar, &rx, None)
    }

    /// The layout of a capture made with `cfg`: the device default, channel interleaving
    /// from adcbufCfg when present, the enabled RX of channelCfg.
    pub fn from_cfg(cfg: &TiCfg, device: Device, radar: &RadarConfig) -> Result<Self, BinError> {
        let order = cfg.adcbuf.as_ref().map(|b| {
            if b.interleaved {
                ChannelOrder::Interleaved
            } else {
                ChannelOrder::NonInterleaved
            }
        });
        Self::build(device, radar, &cfg.rx_indices(), order)
    }

    fn build(
        device: Device,
        radar: &RadarConfig,
        physical_rx: &[usize],
        order: Option<ChannelOrder>,
    ) -> Result<Self, BinError> {
        if physical_rx.len() != radar.n_rx() {
            return Err(BinError::Layout(format!(
                "{} enabled RX but the radar configuration has {}",
                physical_rx.len(),
                radar.n_rx()
            )));
        }
        let (lanes, slots, rx_slots, default_order) = match device {
            Device::Xwr14xx => (4, 4, physical_rx.to_vec(), ChannelOrder::Interleaved),
            Device::Xwr16xx | Device::Xwr18xx => (
                2,
                radar.n_rx(),
                (0..radar.n_rx()).collect(),
                ChannelOrder::NonInterleaved,
            ),
        };
        let layout = Self {
            format: radar.adc_format,
            adc_bits: radar.adc_bits,
            lanes,
            channel_order: order.unwrap_or(default_order),
            iq_order: IqOrder::IFirst,
            n_samples: radar.adc_samples,
            n_chirps: radar.chirps_per_frame(),
            slots,
            rx_slots,
        };
        layout.check()?;
        Ok(layout)
    }

    /// The same layout on `lanes` LVDS lanes.
    pub fn with_lanes(mut self, lanes: usize) -> Result<Self, BinError> {
        self.lanes = lanes;
        self.check()?;
        Ok(self)
    }

    pub fn with_channel_order(mut self, order: ChannelOrder) -> Self {
        self.channel_order = order;
        self
    }

    pub fn with_iq_order(mut self, order: IqOrder) -> Self {
        self.iq_order = order;
        self
    }

    /// Refuse layouts that cannot be read frame by frame.
    pub fn check(&self) -> Result<(), BinError> {
        let e = |s: String| Err(BinError::Layout(s));
        if self.lanes != 2 && self.lanes != 4 {
            return e(format!(
                "{} LVDS lanes: the DCA1000 takes 2 or 4",
                self.lanes
            ));
        }
        if !(2..=16).contains(&self.adc_bits) {
            return e(format!("adc_bits = {}", self.adc_bits));
        }
        if self.n_samples == 0 || self.n_chirps == 0 || self.slots == 0 || self.rx_slots.is_empty()
        {
            return e("empty frame".into());
        }
        if let Some(&bad) = self.rx_slots.iter().find(|&&s| s >= self.slots) {
            return e(format!(
                "RX slot {bad} outside the {} stored channels",
                self.slots
            ));
        }
        let values = self
            .n_chirps
            .checked_mul(self.slots)
            .and_then(|v| v.checked_mul(self.n_samples))
            .filter(|&v| v <= (1 << 30));
        let Some(values) = values else {
            return e("frame larger than 1 Gi values".into());
        };
        if self.format == AdcFormat::Complex && values % self.lanes != 0 {
            return e(format!(
                "a frame of {values} complex values is not a whole number of {}-lane groups",
                self.lanes
            ));
        }
        Ok(())
    }

    /// Bytes per stored sample: 4 complex, 2 real.
    pub fn sample_bytes(&self) -> usize {
        match self.format {
            AdcFormat::Complex => 4,
            AdcFormat::Real => 2,
        }
    }

    /// Bytes per frame in the file.
    pub fn frame_bytes(&self) -> usize {
        self.n_chirps * self.slots * self.n_samples * self.sample_bytes()
    }

    /// Samples per cube (`n_chirps × n_rx × n_samples`).
    pub fn cube_len(&self) -> usize {
        self.n_chirps * self.rx_slots.len() * self.n_samples
    }

    pub fn n_rx(&self) -> usize {
        self.rx_slots.len()
    }

    /// `CubeHeader::sample_format` of the cubes.
    pub fn sample_format(&self) -> u32 {
        match self.format {
            AdcFormat::Complex => SAMPLE_FORMAT_COMPLEX,
            AdcFormat::Real => SAMPLE_FORMAT_REAL,
        }
    }

    /// Int16 word indices within a frame of cube sample (chirp, rx, sample): (re, im); `im`
    /// is `None` for real data.
    #[inline]
    pub fn word_indices(&self, chirp: usize, rx: usize, sample: usize) -> (usize, Option<usize>) {
        let slot = self.rx_slots[rx];
        let within = match self.channel_order {
            ChannelOrder::NonInterleaved => slot * self.n_samples + sample,
            ChannelOrder::Interleaved => sample * self.slots + slot,
        };
        let p = chirp * self.slots * self.n_samples + within;
        match self.format {
            AdcFormat::Real => (p, None),
            AdcFormat::Complex => {
                let l = self.lanes;
                let first = (p / l) * 2 * l + p % l;
                match self.iq_order {
                    IqOrder::IFirst => (first, Some(first + l)),
                    IqOrder::QFirst => (first + l, Some(first)),
                }
            }
        }
    }

    fn word(&self, bytes: &[u8], w: usize) -> i16 {
        let v = i16::from_le_bytes([bytes[2 * w], bytes[2 * w + 1]]);
        if self.adc_bits < 16 {
            let l_max = (1i32 << (self.adc_bits - 1)) - 1;
            if v as i32 > l_max {
                return (v as i32 - (1i32 << self.adc_bits)) as i16;
            }
        }
        v
    }

    /// Decode one frame of file bytes into a cube.
    pub fn decode(&self, bytes: &[u8], out: &mut [ComplexI16]) -> Result<(), BinError> {
        if bytes.len() != self.frame_bytes() {
            return Err(BinError::FrameBytes {
                expected: self.frame_bytes(),
                got: bytes.len(),
            });
        }
        if out.len() != self.cube_len() {
            return Err(BinError::Buffer {
                expected: self.cube_len(),
                got: out.len(),
            });
        }
        let ns = self.n_samples;
        let nrx = self.n_rx();
        for chirp in 0..self.n_chirps {
            for rx in 0..nrx {
                let row = &mut out[(chirp * nrx + rx) * ns..][..ns];
                for (s, o) in row.iter_mut().enumerate() {
                    let (wr, wi) = self.word_indices(chirp, rx, s);
                    *o = ComplexI16 {
                        re: self.word(bytes, wr),
                        im: wi.map_or(0, |w| self.word(bytes, w)),
                    };
                }
            }
        }
        Ok(())
    }

    /// Encode a cube into one frame of file bytes (unused channels zero; `im` dropped for
    /// real data).
    pub fn encode(&self, cube: &[ComplexI16], out: &mut Vec<u8>) -> Result<(), BinError> {
        if cube.len() != self.cube_len() {
            return Err(BinError::Buffer {
                expected: self.cube_len(),
                got: cube.len(),
            });
        }
        out.clear();
        out.resize(self.frame_bytes(), 0);
        let ns = self.n_samples;
        let nrx = self.n_rx();
        let mut put = |w: usize, v: i16| out[2 * w..2 * w + 2].copy_from_slice(&v.to_le_bytes());
        for chirp in 0..self.n_chirps {
            for rx in 0..nrx {
                for s in 0..ns {
                    let v = cube[(chirp * nrx + rx) * ns + s];
                    let (wr, wi) = self.word_indices(chirp, rx, s);
                    put(wr, v.re);
                    if let Some(w) = wi {
                        put(w, v.im);
                    }
                }
            }
        }
        Ok(())
    }

    /// Cube samples touched by the given lost byte ranges of a frame (for
    /// `CubeHeader::lost_samples`).
    pub fn lost_samples(&self, lost: &[std::ops::Range<usize>]) -> u32 {
        if lost.is_empty() {
            return 0;
        }
        let words = self.frame_bytes() / 2;
        let mut mask = vec![false; words];
        for r in lost {
            let a = (r.start / 2).min(words);
            let b = r.end.div_ceil(2).min(words);
            mask[a..b].iter_mut().for_each(|m| *m = true);
        }
        let mut n = 0u32;
        for chirp in 0..self.n_chirps {
            for rx in 0..self.n_rx() {
                for s in 0..self.n_samples {
                    let (wr, wi) = self.word_indices(chirp, rx, s);
                    if mask[wr] || wi.is_some_and(|w| mask[w]) {
                        n += 1;
                    }
                }
            }
        }
        n
    }
}

/// What to do with a file that ends inside a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TailPolicy {
    /// Return every complete frame, then [`BinError::Truncated`].
    #[default]
    Error,
    /// Return the partial frame zero-filled, its missing samples counted, then end.
    ZeroFill,
}

/// One frame read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRead {
    /// 0-based frame index in the file.
    pub index: u64,
    /// Byte offset of the frame in the file.
    pub offset: u64,
    /// Samples zero-filled (only a [`TailPolicy::ZeroFill`] tail frame).
    pub lost_samples: u32,
}

impl FrameRead {
    /// `FLAG_LOST_SAMPLES` when samples were zero-filled.
    pub fn flags(&self) -> u32 {
        if self.lost_samples > 0 {
            FLAG_LOST_SAMPLES
        } else {
            0
        }
    }
}

/// A streaming reader of a DCA1000 capture.
pub struct Dca1000Reader<R: Read = BufReader<File>> {
    reader: R,
    name: String,
    layout: BinLayout,
    policy: TailPolicy,
    buf: Vec<u8>,
    offset: u64,
    next: u64,
    len: Option<u64>,
    done: bool,
}

impl std::fmt::Debug for Dca1000Reader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dca1000Reader")
            .field("name", &self.name)
            .field("layout", &self.layout)
            .field("offset", &self.offset)
            .finish()
    }
}

impl Dca1000Reader<BufReader<File>> {
    /// Open a capture file. Refuses a file without one complete frame (unless
    /// [`TailPolicy::ZeroFill`] and it is not empty); warns about a partial last frame.
    pub fn open(path: &Path, layout: BinLayout, policy: TailPolicy) -> Result<Self, BinError> {
        let name = path.display().to_string();
        let io = |e: std::io::Error| BinError::Io {
            file: name.clone(),
            offset: 0,
            reason: e.to_string(),
        };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let fb = layout.frame_bytes() as u64;
        if len < fb && !(policy == TailPolicy::ZeroFill && len > 0) {
            return Err(BinError::NoFrame {
                file: name,
                len,
                need: layout.frame_bytes(),
            });
        }
        if len % fb != 0 {
            tracing::warn!(
                file = %name,
                frames = len / fb,
                tail_bytes = len % fb,
                frame_bytes = fb,
                "capture ends inside a frame"
            );
        }
        Ok(Self::from_reader(
            BufReader::with_capacity(1 << 20, file),
            name,
            layout,
            policy,
            Some(len),
        ))
    }
}

impl<R: Read> Dca1000Reader<R> {
    /// Read from any byte stream; `name` is used in errors, `len` (if known) for counts.
    pub fn from_reader(
        reader: R,
        name: impl Into<String>,
        layout: BinLayout,
        policy: TailPolicy,
        len: Option<u64>,
    ) -> Self {
        let buf = vec![0; layout.frame_bytes()];
        Self {
            reader,
            name: name.into(),
            layout,
            policy,
            buf,
            offset: 0,
            next: 0,
            len,
            done: false,
        }
    }

    pub fn layout(&self) -> &BinLayout {
        &self.layout
    }

    /// Complete frames in the file, if its length is known.
    pub fn complete_frames(&self) -> Option<u64> {
        self.len.map(|l| l / self.layout.frame_bytes() as u64)
    }

    /// Bytes after the last complete frame, if the length is known.
    pub fn tail_bytes(&self) -> Option<u64> {
        self.len.map(|l| l % self.layout.frame_bytes() as u64)
    }

    /// Byte offset of the next frame.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Read the next frame into `out` (`layout().cube_len()` samples). `Ok(None)` at the end
    /// of the capture.
    pub fn read_frame(&mut self, out: &mut [ComplexI16]) -> Result<Option<FrameRead>, BinError> {
        if out.len() != self.layout.cube_len() {
            return Err(BinError::Buffer {
                expected: self.layout.cube_len(),
                got: out.len(),
            });
        }
        if self.done {
            return Ok(None);
        }
        let need = self.buf.len();
        let mut have = 0;
        while have < need {
            match self.reader.read(&mut self.buf[have..]) {
                Ok(0) => break,
                Ok(n) => have += n,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => {
                    self.done = true;
                    return Err(BinError::Io {
                        file: self.name.clone(),
                        offset: self.offset + have as u64,
                        reason: e.to_string(),
                    });
                }
            }
        }
        let read = FrameRead {
            index: self.next,
            offset: self.offset,
            lost_samples: 0,
        };
        if have == 0 {
            self.done = true;
            return Ok(None);
        }
        if have < need {
            self.done = true;
            return match self.policy {
                TailPolicy::Error => Err(BinError::Truncated {
                    file: self.name.clone(),
                    frame: self.next,
                    offset: self.offset,
                    have,
                    need,
                    sample_bytes: self.layout.sample_bytes(),
                }),
                TailPolicy::ZeroFill => {
                    self.buf[have..].fill(0);
                    let lost = self
                        .layout
                        .lost_samples(std::slice::from_ref(&(have..need)));
                    self.layout.decode(&self.buf, out)?;
                    tracing::warn!(
                        file = %self.name,
                        frame = self.next,
                        offset = self.offset,
                        have,
                        need,
                        lost,
                        "partial last frame zero-filled"
                    );
                    Ok(Some(FrameRead {
                        lost_samples: lost,
                        ..read
                    }))
                }
            };
        }
        self.layout.decode(&self.buf, out)?;
        self.offset += need as u64;
        self.next += 1;
        Ok(Some(read))
    }

    /// Skip the next `n` frames unread (a restarted capture resuming at its next frame).
    /// Returns how many whole frames there were to skip; at the end of the capture, fewer.
    pub fn skip_frames(&mut self, n: u64) -> Result<u64, BinError> {
        let fb = self.layout.frame_bytes() as u64;
        let want = n * fb;
        let skipped = std::io::copy(&mut (&mut self.reader).take(want), &mut std::io::sink())
            .map_err(|e| BinError::Io {
                file: self.name.clone(),
                offset: self.offset,
                reason: e.to_string(),
            })?;
        let frames = skipped / fb;
        self.offset += skipped;
        self.next += frames;
        if skipped < want {
            self.done = true;
        }
        Ok(frames)
    }

    /// Iterate frames as owned cubes.
    pub fn frames(self) -> Frames<R> {
        Frames { reader: self }
    }
}

/// Iterator over the frames of a [`Dca1000Reader`]; an error ends it.
pub struct Frames<R: Read> {
    reader: Dca1000Reader<R>,
}

impl<R: Read> Iterator for Frames<R> {
    type Item = Result<(FrameRead, Vec<ComplexI16>), BinError>;
    fn next(&mut self) -> Option<Self::Item> {
        let mut cube = vec![ComplexI16::default(); self.reader.layout.cube_len()];
        match self.reader.read_frame(&mut cube) {
            Ok(Some(f)) => Some(Ok((f, cube))),
            Ok(None) => None,
            Err(e) => Some(Err(e)),
        }
    }
}

/// Writes cubes in the DCA1000 layout (test captures).
pub struct Dca1000Writer<W: Write> {
    writer: W,
    layout: BinLayout,
    buf: Vec<u8>,
    frames: u64,
}

impl Dca1000Writer<BufWriter<File>> {
    pub fn create(path: &Path, layout: BinLayout) -> Result<Self, BinError> {
        let f = File::create(path).map_err(|e| BinError::Io {
            file: path.display().to_string(),
            offset: 0,
            reason: e.to_string(),
        })?;
        Ok(Self::new(BufWriter::with_capacity(1 << 20, f), layout))
    }
}

impl<W: Write> Dca1000Writer<W> {
    pub fn new(writer: W, layout: BinLayout) -> Self {
        Self {
            writer,
            layout,
            buf: Vec::new(),
            frames: 0,
        }
    }

    pub fn write_frame(&mut self, cube: &[ComplexI16]) -> Result<(), BinError> {
        self.layout.encode(cube, &mut self.buf)?;
        let offset = self.frames * self.buf.len() as u64;
        self.writer.write_all(&self.buf).map_err(|e| BinError::Io {
            file: "<writer>".into(),
            offset,
            reason: e.to_string(),
        })?;
        self.frames += 1;
        Ok(())
    }

    pub fn frames_written(&self) -> u64 {
        self.frames
    }

    /// Flush and return the inner writer.
    pub fn finish(mut self) -> Result<W, BinError> {
        self.writer.flush().map_err(|e| BinError::Io {
            file: "<writer>".into(),
            offset: self.frames * self.layout.frame_bytes() as u64,
            reason: e.to_string(),
        })?;
        Ok(self.writer)
    }
}

/// How to read a capture beside its `.cfg`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CaptureOptions {
    pub cfg: CfgOptions,
    /// LVDS lanes, if not the device default.
    pub lanes: Option<usize>,
    /// Channel order, if not adcbufCfg's (or the device default).
    pub channel_order: Option<ChannelOrder>,
    pub iq_order: Option<IqOrder>,
    pub tail: TailPolicy,
}

/// A DCA1000 capture opened with the `.cfg` that made it.
#[derive(Debug)]
pub struct Dca1000Capture {
    pub bin: PathBuf,
    pub cfg: TiCfg,
    pub device: Device,
    pub radar: RadarConfig,
    pub reader: Dca1000Reader,
}

/// Open `bin` with the radar configuration of `cfg` (a TI mmWave SDK `.cfg`): the entry point
/// of the `dca1000` capture source. Iterate with `capture.reader.read_frame(&mut cube)`.
pub fn open_capture(
    bin: &Path,
    cfg: &Path,
    options: &CaptureOptions,
) -> Result<Dca1000Capture, BinError> {
    let (parsed, radar) = ti_cfg::load_cfg(cfg, &options.cfg)?;
    let device = parsed.device(options.cfg.device);
    let mut layout = BinLayout::from_cfg(&parsed, device, &radar)?;
    if let Some(l) = options.lanes {
        layout = layout.with_lanes(l)?;
    }
    if let Some(o) = options.channel_order {
        layout = layout.with_channel_order(o);
    }
    if let Some(o) = options.iq_order {
        layout = layout.with_iq_order(o);
    }
    let reader = Dca1000Reader::open(bin, layout, options.tail)?;
    tracing::info!(
        bin = %bin.display(),
        cfg = %cfg.display(),
        %device,
        frames = reader.complete_frames().unwrap_or(0),
        frame_bytes = reader.layout().frame_bytes(),
        "DCA1000 capture opened"
    );
    Ok(Dca1000Capture {
        bin: bin.to_path_buf(),
        cfg: parsed,
        device,
        radar,
        reader,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(device: Device) -> RadarConfig {
        let mut r = RadarConfig::preset("iwr1443").unwrap();
        r.adc_samples = 8;
        r.adc_sample_rate_hz = 0.5e6;
        r.bandwidth_hz = 8.0 / 0.5e6 * 37.5e12;
        r.max_range_m = 1.0;
        r.chirp_loops = 2;
        if device == Device::Xwr16xx {
            r.tx.truncate(2);
            r.tx[1] = Device::Xwr16xx.tx_position(1).unwrap();
            r.tx_order = vec![0, 1];
        }
        r.validate().unwrap();
        r
    }

    #[test]
    fn the_16xx_two_lane_word_order_is_i0_i1_q0_q1() {
        let r = small(Device::Xwr16xx);
        let l = BinLayout::for_device(Device::Xwr16xx, &r).unwrap();
        assert_eq!(l.word_indices(0, 0, 0), (0, Some(2)));
        assert_eq!(l.word_indices(0, 0, 1), (1, Some(3)));
        assert_eq!(l.word_indices(0, 0, 2), (4, Some(6)));
        // RX1 starts after the 8 samples of RX0 (16 words)
        assert_eq!(l.word_indices(0, 1, 0), (16, Some(18)));
    }

    #[test]
    fn the_14xx_word_order_is_four_i_then_four_q_per_sample() {
        let r = small(Device::Xwr14xx);
        let l = BinLayout::for_device(Device::Xwr14xx, &r).unwrap();
        for rx in 0..4 {
            assert_eq!(l.word_indices(0, rx, 0), (rx, Some(rx + 4)));
            assert_eq!(l.word_indices(0, rx, 1), (8 + rx, Some(12 + rx)));
        }
    }

    #[test]
    fn sign_compensation_for_12_bit_words() {
        let mut r = small(Device::Xwr16xx);
        r.adc_bits = 12;
        let l = BinLayout::for_device(Device::Xwr16xx, &r).unwrap();
        let mut bytes = vec![0u8; l.frame_bytes()];
        bytes[0..2].copy_from_slice(&4095i16.to_le_bytes()); // unsigned 12-bit -1
        bytes[4..6].copy_from_slice(&(-5i16).to_le_bytes()); // already sign-extended
        let mut out = vec![ComplexI16::default(); l.cube_len()];
        l.decode(&bytes, &mut out).unwrap();
        assert_eq!(out[0], ComplexI16::new(-1, -5));
    }
}
