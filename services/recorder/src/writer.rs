//! The synchronous recorder: one MCAP file at a time, chunked, flushed and rotated.

use crate::channel::{ChannelSpec, RAW_ENCODING};
use crate::config::{Compression, RecorderConfig};
use crate::naming;
use crate::viz::{Converter, VizChannel, VizMessage};
use crate::RecorderError;
use egoradar_types::topics::{parse_service_name, ALL_TOPICS};
use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Name of the run-metadata record the caller's key/value pairs go into.
pub const RUN_METADATA_NAME: &str = "egoradar";
/// Name of the metadata record describing the file itself (index, compression, library).
pub const FILE_METADATA_NAME: &str = "egoradar.recorder";

/// Bytes a Message record adds around its data (opcode, length, channel, sequence, 2 times).
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// A channel handle, valid for the whole recording (across file rotation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(pub(crate) u32);

impl ChannelId {
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// What has been recorded so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Messages written.
    pub messages: u64,
    /// Message payload bytes (header + elements) written.
    pub bytes: u64,
    /// Messages dropped because the writer thread's queue was full (`RecorderThread` only).
    pub queue_full_drops: u64,
    /// Messages written to the Foxglove channels (not counted in `messages`).
    pub foxglove_messages: u64,
    /// Raw messages that could not be converted for Foxglove (each raw message was written,
    /// and the failure is a `Log` on the Foxglove log channel).
    pub foxglove_errors: u64,
    /// Raw messages not converted because the writer thread was backlogged (live writes of a
    /// `RecorderThread` only): the raw recording comes first.
    pub foxglove_shed: u64,
}

/// Counts the bytes that reach the file and answers `stream_position` without a syscall
/// (a `BufWriter<File>` would flush on every position query).
struct CountingFile {
    inner: BufWriter<File>,
    pos: u64,
    len: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.len.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(pos)?;
        Ok(self.pos)
    }
    fn stream_position(&mut self) -> std::io::Result<u64> {
        Ok(self.pos)
    }
}

struct OpenFile {
    path: PathBuf,
    writer: Writer<CountingFile>,
    /// Bytes on disk (or in the write buffer) so far.
    len: Arc<AtomicU64>,
    /// MCAP channel id of each `ChannelId` in this file.
    channel_ids: Vec<u16>,
    /// MCAP channel id of each Foxglove channel, once defined in this file.
    viz_ids: Vec<Option<u16>>,
    /// Uncompressed bytes in the open chunk.
    chunk_bytes: u64,
    first_log_time: Option<u64>,
    messages: u64,
}

/// Synchronous MCAP writer. Dropping it without [`Recorder::finish`] still closes the file
/// properly (the mcap writer finishes on drop), but errors are then lost.
pub struct Recorder {
    dir: PathBuf,
    cfg: RecorderConfig,
    metadata: BTreeMap<String, String>,
    specs: Vec<ChannelSpec>,
    current: Option<OpenFile>,
    files: Vec<PathBuf>,
    last_flush: Instant,
    scratch: Vec<u8>,
    stats: RecorderStats,
    /// The Foxglove channels, when `cfg.foxglove` is on.
    viz: Option<Viz>,
}

/// Where a record goes.
#[derive(Debug, Clone, Copy)]
enum Target {
    Raw(ChannelId),
    /// Index into `Viz::channels`.
    Viz(usize),
}

/// State of the Foxglove channels: one converter per sensor, the channels defined so far.
struct Viz {
    converters: Vec<Converter>,
    /// (converter, topic name) of each raw channel, by `ChannelId`; `None` for a topic that is
    /// not `/egoradar/<sensor>/<known topic>`.
    sources: Vec<Option<(usize, &'static str)>>,
    /// (converter, kind) of each Foxglove channel, in definition order.
    channels: Vec<(usize, VizChannel)>,
    /// Next MCAP sequence number of each Foxglove channel.
    sequence: Vec<u32>,
    scratch: Vec<VizMessage>,
    #[cfg(feature = "live")]
    live: Option<crate::live::LiveServer>,
}

impl Viz {
    fn source_of(&mut self, topic: &str) -> Option<(usize, &'static str)> {
        let (sensor, name) = parse_service_name(topic.strip_prefix('/')?)?;
        let name = *ALL_TOPICS.iter().find(|t| **t == name)?;
        let ci = match self
            .converters
            .iter()
            .position(|c| c.radar_frame() == sensor)
        {
            Some(i) => i,
            None => {
                self.converters.push(Converter::new(sensor));
                self.converters.len() - 1
            }
        };
        Some((ci, name))
    }

    fn channel(&mut self, ci: usize, kind: VizChannel) -> usize {
        match self.channels.iter().position(|c| *c == (ci, kind)) {
            Some(i) => i,
            None => {
                self.channels.push((ci, kind));
                self.sequence.push(0);
                self.channels.len() - 1
            }
        }
    }
}

impl Recorder {
    /// Validate `cfg` and open the first file in `dir` (created if missing).
    pub fn create(
        dir: &Path,
        cfg: RecorderConfig,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, RecorderError> {
        cfg.validate()?;
        let mut r = Self {
            dir: dir.to_owned(),
            cfg,
            metadata,
            specs: Vec::new(),
            current: None,
            files: Vec::new(),
            last_flush: Instant::now(),
            scratch: Vec::new(),
            stats: RecorderStats::default(),
            viz: None,
        };
        if r.cfg.foxglove {
            r.viz = Some(Viz {
                converters: Vec::new(),
                sources: Vec::new(),
                channels: Vec::new(),
                sequence: Vec::new(),
                scratch: Vec::new(),
                #[cfg(feature = "live")]
                live: match &r.cfg.foxglove_live {
                    Some(addr) => Some(crate::live::LiveServer::start(addr).map_err(|reason| {
                        RecorderError::Config {
                            field: "foxglove_live",
                            reason,
                        }
                    })?),
                    None => None,
                },
            });
        }
        r.open_next()?;
        Ok(r)
    }

    /// Add a channel (to this file and to every file after a rotation). Adding the same spec
    /// twice returns the same id; the same topic with another layout is refused.
    pub fn add_channel(&mut self, spec: &ChannelSpec) -> Result<ChannelId, RecorderError> {
        if let Some(i) = self.specs.iter().position(|s| s.topic == spec.topic) {
            if self.specs[i] == *spec {
                return Ok(ChannelId(i as u32));
            }
            return Err(RecorderError::BadChannel {
                path: self.current_path(),
                topic: spec.topic.clone(),
                reason: format!(
                    "already recorded as {} with another layout",
                    self.specs[i].schema_name()
                ),
            });
        }
        if self.specs.len() >= u16::MAX as usize - 1 {
            return Err(RecorderError::BadChannel {
                path: self.current_path(),
                topic: spec.topic.clone(),
                reason: "too many channels".into(),
            });
        }
        let file = self
            .current
            .as_mut()
            .ok_or_else(|| RecorderError::WriterStopped {
                path: self.dir.clone(),
                reason: "no open file".into(),
            })?;
        let id = define_channel(file, spec)?;
        file.channel_ids.push(id);
        // Put the definition on disk now, so a crash cannot strand later chunks without it.
        flush_file(file)?;
        self.specs.push(spec.clone());
        if let Some(viz) = self.viz.as_mut() {
            let source = viz.source_of(&spec.topic);
            viz.sources.push(source);
        }
        Ok(ChannelId((self.specs.len() - 1) as u32))
    }

    /// Write one message: `sequence` = `seq` truncated to u32, `publish_time` = sensor time,
    /// `log_time` = receive time. Closes the chunk when it is full or the flush interval has
    /// passed, and rotates the file first when this message would pass a split limit.
    pub fn write(
        &mut self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        header: &[u8],
        elements: &[u8],
    ) -> Result<(), RecorderError> {
        self.check(ch, header, elements)?;
        let mut data = std::mem::take(&mut self.scratch);
        data.clear();
        data.extend_from_slice(header);
        data.extend_from_slice(elements);
        let r = self.write_checked(
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            &data,
            header.len(),
            true,
        );
        self.scratch = data;
        r
    }

    /// `write` for a body that already holds header then elements (`header_len` bytes of
    /// header); spares the copy when the caller has one buffer.
    pub fn write_joined(
        &mut self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        data: &[u8],
        header_len: usize,
    ) -> Result<(), RecorderError> {
        self.write_joined_with(
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            data,
            header_len,
            true,
        )
    }

    /// `write_joined`, converting for Foxglove only if `convert` (the writer thread sheds
    /// conversions when it falls behind, so the raw recording keeps up).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn write_joined_with(
        &mut self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        data: &[u8],
        header_len: usize,
        convert: bool,
    ) -> Result<(), RecorderError> {
        let (header, elements) = data.split_at(header_len.min(data.len()));
        self.check(ch, header, elements)?;
        self.write_checked(
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            data,
            header.len(),
            convert,
        )
    }

    pub(crate) fn check(
        &self,
        ch: ChannelId,
        header: &[u8],
        elements: &[u8],
    ) -> Result<(), RecorderError> {
        let spec = self
            .specs
            .get(ch.index())
            .ok_or_else(|| RecorderError::UnknownChannel {
                path: self.current_path(),
                id: ch.0,
            })?;
        spec.check_message(header, elements)
            .map_err(|reason| RecorderError::BadMessage {
                path: self.current_path(),
                topic: spec.topic.clone(),
                reason,
            })
    }

    #[allow(clippy::too_many_arguments)]
    fn write_checked(
        &mut self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        data: &[u8],
        header_len: usize,
        convert: bool,
    ) -> Result<(), RecorderError> {
        // MCAP sequences are u32: wrap-around after 4 G messages is fine for ordering hints.
        self.put(
            Target::Raw(ch),
            seq as u32,
            publish_time_ns,
            log_time_ns,
            data,
            true,
        )?;
        self.stats.messages += 1;
        self.stats.bytes += data.len() as u64;
        if self.viz.is_some() {
            if convert {
                self.convert(ch, seq, publish_time_ns, log_time_ns, data, header_len)?;
            } else {
                self.stats.foxglove_shed += 1;
            }
        }
        Ok(())
    }

    /// Convert a raw message (already written) for Foxglove and write the result. A message
    /// that does not convert is counted and logged; only a failing file is an error.
    fn convert(
        &mut self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        data: &[u8],
        header_len: usize,
    ) -> Result<(), RecorderError> {
        let Some(viz) = self.viz.as_mut() else {
            return Ok(());
        };
        let Some(&Some((ci, topic))) = viz.sources.get(ch.index()) else {
            return Ok(());
        };
        let mut out = std::mem::take(&mut viz.scratch);
        out.clear();
        let (header, elements) = data.split_at(header_len.min(data.len()));
        let converter = &mut viz.converters[ci];
        if let Err(reason) = converter.convert(topic, header, elements, &mut out) {
            self.stats.foxglove_errors += 1;
            let n = self.stats.foxglove_errors;
            let raw_topic = &self.specs[ch.index()].topic;
            if n <= 10 || n.is_power_of_two() {
                tracing::warn!(
                    "{raw_topic} message {seq} not converted for Foxglove ({reason}); {n} so far"
                );
            }
            if let Ok(m) = converter.failure_log(publish_time_ns, raw_topic, seq, &reason) {
                out.push(m);
            }
        }
        let mut result = Ok(());
        for m in &out {
            let Some(viz) = self.viz.as_mut() else { break };
            let idx = viz.channel(ci, m.channel);
            result = self.put(Target::Viz(idx), 0, m.stamp_ns, log_time_ns, &m.data, true);
            if result.is_err() {
                break;
            }
            self.stats.foxglove_messages += 1;
        }
        if let Some(viz) = self.viz.as_mut() {
            viz.scratch = out;
        }
        result
    }

    /// Write one record: rotate first if it would pass a split limit (unless it is a
    /// `latched` repeat at the start of a new file), define a Foxglove channel in this file on
    /// its first message, and close the chunk when it is full or the flush interval passed.
    fn put(
        &mut self,
        target: Target,
        sequence: u32,
        publish_time_ns: u64,
        log_time_ns: u64,
        data: &[u8],
        counts: bool,
    ) -> Result<(), RecorderError> {
        let record = data.len() as u64 + MESSAGE_RECORD_OVERHEAD;
        if counts && self.should_rotate(record, log_time_ns) {
            self.rotate(log_time_ns)?;
        }
        let interval = self.cfg.flush_interval();
        let chunk_size = self.cfg.chunk_size_bytes;
        let file = self
            .current
            .as_mut()
            .ok_or_else(|| RecorderError::WriterStopped {
                path: self.dir.clone(),
                reason: "no open file".into(),
            })?;
        let (channel_id, sequence) = match target {
            Target::Raw(ch) => (file.channel_ids[ch.index()], sequence),
            Target::Viz(idx) => {
                let viz = self
                    .viz
                    .as_mut()
                    .ok_or_else(|| RecorderError::WriterStopped {
                        path: file.path.clone(),
                        reason: "Foxglove channels are off".into(),
                    })?;
                if file.viz_ids.len() <= idx {
                    file.viz_ids.resize(idx + 1, None);
                }
                let (ci, kind) = viz.channels[idx];
                let id = match file.viz_ids[idx] {
                    Some(id) => id,
                    None => {
                        let sensor = viz.converters[ci].radar_frame();
                        let id = define_viz_channel(file, sensor, kind)?;
                        file.viz_ids[idx] = Some(id);
                        id
                    }
                };
                let seq = viz.sequence[idx];
                viz.sequence[idx] = seq.wrapping_add(1);
                #[cfg(feature = "live")]
                if let Some(live) = viz.live.as_mut() {
                    let sensor = viz.converters[ci].radar_frame();
                    live.log(idx, sensor, kind, data, log_time_ns);
                }
                (id, seq)
            }
        };
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        file.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| RecorderError::mcap(&file.path, e))?;
        file.chunk_bytes += record;
        if counts {
            file.messages += 1;
            file.first_log_time.get_or_insert(log_time_ns);
        }
        if file.chunk_bytes >= chunk_size || self.last_flush.elapsed() >= interval {
            flush_file(file)?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// Close the open chunk and push it to the file if the flush interval has passed. Call it
    /// when no message has arrived for a while (e.g. on a wait timeout); returns whether it
    /// flushed.
    pub fn flush_if_due(&mut self) -> Result<bool, RecorderError> {
        let due = self.last_flush.elapsed() >= self.cfg.flush_interval();
        let pending = self.current.as_ref().is_some_and(|f| f.chunk_bytes > 0);
        if due && pending {
            self.flush()?;
        }
        Ok(due && pending)
    }

    /// Close the open chunk and push everything to the file now.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        if let Some(file) = self.current.as_mut() {
            flush_file(file)?;
        }
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Write the summary and index of the open file, close it, and return every file written.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, RecorderError> {
        if let Some(file) = self.current.take() {
            close_file(file)?;
        }
        Ok(std::mem::take(&mut self.files))
    }

    /// Every file created so far, the open one last.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    pub fn stats(&self) -> RecorderStats {
        self.stats
    }

    /// The spec of each channel, indexed by [`ChannelId::index`].
    pub fn channels(&self) -> &[ChannelSpec] {
        &self.specs
    }

    pub(crate) fn current_path(&self) -> PathBuf {
        self.current
            .as_ref()
            .map(|f| f.path.clone())
            .unwrap_or_else(|| self.dir.clone())
    }

    fn should_rotate(&self, record: u64, log_time_ns: u64) -> bool {
        let Some(f) = &self.current else { return false };
        if f.messages == 0 {
            return false; // a message larger than the limit still gets a file of its own
        }
        // Bytes not yet compressed count at full size: files end up at or under the limit.
        let by_size = self
            .cfg
            .split_size_bytes
            .is_some_and(|limit| f.len.load(Ordering::Relaxed) + f.chunk_bytes + record > limit);
        let by_time = match (self.cfg.split_duration_s, f.first_log_time) {
            (Some(d), Some(first)) => log_time_ns.saturating_sub(first) as f64 >= d * 1e9,
            _ => false,
        };
        by_size || by_time
    }

    fn rotate(&mut self, log_time_ns: u64) -> Result<(), RecorderError> {
        // Close first, so the next free number is past the file just closed.
        if let Some(file) = self.current.take() {
            tracing::info!(path = %file.path.display(), messages = file.messages, "closing split file");
            close_file(file)?;
        }
        self.open_next()?;
        // Each file stands alone in Foxglove: repeat what was latched (the radar mount).
        let mut latched = Vec::new();
        if let Some(viz) = self.viz.as_mut() {
            for ci in 0..viz.converters.len() {
                for m in viz.converters[ci].latched().to_vec() {
                    latched.push((viz.channel(ci, m.channel), m));
                }
            }
        }
        for (idx, m) in latched {
            self.put(Target::Viz(idx), 0, m.stamp_ns, log_time_ns, &m.data, false)?;
            self.stats.foxglove_messages += 1;
        }
        Ok(())
    }

    fn open_next(&mut self) -> Result<(), RecorderError> {
        let (path, file) = naming::create_next(&self.dir, &self.cfg.base_name, self.cfg.splits())
            .map_err(|e| RecorderError::io(&self.dir, e))?;
        let len = Arc::new(AtomicU64::new(0));
        let sink = CountingFile {
            inner: BufWriter::with_capacity(1 << 20, file),
            pos: 0,
            len: len.clone(),
        };
        let mut opts = WriteOptions::new()
            .compression(match self.cfg.compression {
                Compression::Zstd => Some(mcap::Compression::Zstd),
                Compression::Lz4 => Some(mcap::Compression::Lz4),
                Compression::None => None,
            })
            .profile("")
            .library(concat!(
                "egoradar-recorder/",
                env!("CARGO_PKG_VERSION"),
                " (mcap-rust/0.26)"
            ))
            // The recorder closes chunks itself (size and flush interval).
            .chunk_size(None)
            // Build each chunk in memory and append it whole: the file then only ever holds
            // complete chunks (or a torn last write), never a placeholder header.
            .disable_seeking(true)
            // Compress on the calling (writer) thread only.
            .compression_threads(0);
        opts = match self.cfg.compression {
            Compression::Zstd => opts.compression_level(self.cfg.zstd_level),
            _ => opts.compression_level(0),
        };
        let writer = opts
            .create(sink)
            .map_err(|e| RecorderError::mcap(&path, e))?;
        let mut file = OpenFile {
            path: path.clone(),
            writer,
            len,
            channel_ids: Vec::with_capacity(self.specs.len()),
            viz_ids: Vec::new(),
            chunk_bytes: 0,
            first_log_time: None,
            messages: 0,
        };
        let index = self.files.len();
        self.files.push(path.clone());
        let file_md: BTreeMap<String, String> = [
            ("file_index", index.to_string()),
            (
                "compression",
                format!("{:?}", self.cfg.compression).to_lowercase(),
            ),
            (
                "library",
                concat!("egoradar-recorder/", env!("CARGO_PKG_VERSION")).to_string(),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        for (name, md) in [
            (RUN_METADATA_NAME, &self.metadata),
            (FILE_METADATA_NAME, &file_md),
        ] {
            file.writer
                .write_metadata(&Metadata {
                    name: name.into(),
                    metadata: md.clone(),
                })
                .map_err(|e| RecorderError::mcap(&path, e))?;
        }
        for spec in &self.specs {
            let id = define_channel(&mut file, spec)?;
            file.channel_ids.push(id);
        }
        flush_file(&mut file)?;
        self.last_flush = Instant::now();
        tracing::info!(path = %path.display(), "recording to");
        self.current = Some(file);
        Ok(())
    }
}

fn define_channel(file: &mut OpenFile, spec: &ChannelSpec) -> Result<u16, RecorderError> {
    let err = |e| RecorderError::mcap(&file.path, e);
    let schema = file
        .writer
        .add_schema(
            &spec.schema_name(),
            RAW_ENCODING,
            spec.schema_json().as_bytes(),
        )
        .map_err(err)?;
    file.writer
        .add_channel(schema, &spec.topic, RAW_ENCODING, &spec.channel_metadata())
        .map_err(|e| RecorderError::mcap(&file.path, e))
}

/// Define a Foxglove channel (its well-known protobuf schema) in `file`.
fn define_viz_channel(
    file: &mut OpenFile,
    sensor: &str,
    kind: VizChannel,
) -> Result<u16, RecorderError> {
    let topic = kind.topic(sensor);
    let schema = kind.schema().ok_or_else(|| RecorderError::BadChannel {
        path: file.path.clone(),
        topic: topic.clone(),
        reason: "the foxglove crate has no schema for it".into(),
    })?;
    let err = |e| RecorderError::mcap(&file.path, e);
    let schema_id = file
        .writer
        .add_schema(&schema.name, &schema.encoding, &schema.data)
        .map_err(err)?;
    file.writer
        .add_channel(schema_id, &topic, "protobuf", &kind.metadata(sensor))
        .map_err(|e| RecorderError::mcap(&file.path, e))
}

fn flush_file(file: &mut OpenFile) -> Result<(), RecorderError> {
    file.writer
        .flush()
        .map_err(|e| RecorderError::mcap(&file.path, e))?;
    file.chunk_bytes = 0;
    Ok(())
}

fn close_file(mut file: OpenFile) -> Result<(), RecorderError> {
    file.writer
        .finish()
        .map_err(|e| RecorderError::mcap(&file.path, e))?;
    let sink = file.writer.into_inner();
    let f = sink
        .inner
        .into_inner()
        .map_err(|e| RecorderError::io(&file.path, e.into_error()))?;
    // A closed recording should survive a power cut, not only a crash.
    f.sync_all().map_err(|e| RecorderError::io(&file.path, e))
}
