//! A lenient MCAP reader for tests, replay and tools. It streams the file record by record,
//! decodes each chunk whole and keeps its messages only if the whole chunk is sound, so a
//! recording cut off by a SIGKILL reads up to its last complete chunk. Damage inside an
//! intact record frame (a bad chunk CRC) skips that chunk; damage to the framing itself
//! stops the read there. Memory is bounded by the largest record, never by the file: every
//! length a record declares is checked against the bytes it holds before it is parsed.

use crate::RecorderError;
use mcap::records::{ChunkHeader, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::MAGIC;
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;
use std::sync::Arc;

/// Largest decompressed chunk accepted; a larger claim is treated as damage rather than
/// allocated (the recorder's chunks are a few MiB).
const MAX_CHUNK_UNCOMPRESSED: u64 = 1 << 30;

/// One message, with its channel's description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    pub topic: String,
    pub schema_name: String,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
    pub channel_metadata: BTreeMap<String, String>,
}

/// What a read found.
#[derive(Debug, Clone, Default)]
pub struct ReadReport {
    /// Every message kept, in file order (empty from [`read_recording_with`]).
    pub messages: Vec<RecordedMessage>,
    /// Messages kept (also counted by [`read_recording_with`]).
    pub message_count: usize,
    /// Metadata records (name, key/values) in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The file ended with its footer and magic, and nothing was skipped.
    pub complete: bool,
    /// Where reading stopped early: byte offset of the end of the last whole record (the
    /// file is sound up to there), and why.
    pub stopped_at: Option<(u64, String)>,
    /// Chunks whose frame was intact but whose content was not (offset, why); their
    /// messages are left out.
    pub skipped_chunks: Vec<(u64, String)>,
    /// Messages on a channel that was never defined (left out).
    pub orphan_messages: usize,
}

impl ReadReport {
    /// The metadata record named `name` (the first, if several).
    pub fn metadata_named(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}

/// Read a whole recording into memory.
pub fn read_recording(path: &Path) -> Result<ReadReport, RecorderError> {
    let mut messages = Vec::new();
    let mut report = read_recording_with(path, |m| messages.push(m))?;
    report.messages = messages;
    Ok(report)
}

/// Per-topic message counts.
pub fn count_by_topic<'a>(
    messages: impl IntoIterator<Item = &'a RecordedMessage>,
) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for m in messages {
        *counts.entry(m.topic.clone()).or_insert(0) += 1;
    }
    counts
}

struct ChannelInfo {
    topic: String,
    schema_name: String,
    metadata: BTreeMap<String, String>,
}

#[derive(Default)]
struct State {
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
}

impl State {
    /// Apply one record from the data section (top level or from a sound chunk).
    fn apply(
        &mut self,
        record: Record<'_>,
        report: &mut ReadReport,
        on_message: &mut impl FnMut(RecordedMessage),
    ) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema_name = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                self.channels.insert(
                    c.id,
                    Arc::new(ChannelInfo {
                        topic: c.topic,
                        schema_name,
                        metadata: c.metadata,
                    }),
                );
            }
            Record::Message { header, data } => match self.channels.get(&header.channel_id) {
                Some(ch) => {
                    report.message_count += 1;
                    on_message(RecordedMessage {
                        topic: ch.topic.clone(),
                        schema_name: ch.schema_name.clone(),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                        channel_metadata: ch.metadata.clone(),
                    });
                }
                None => report.orphan_messages += 1,
            },
            Record::Metadata(m) => report.metadata.push((m.name, m.metadata)),
            _ => {}
        }
    }
}

/// Decode a chunk whole: its records' bytes, each of which parses; `Err` if any part of it
/// is unsound. The chunk is decompressed and its CRC checked before any record length inside
/// it is trusted (the mcap crate's `ChunkReader` sizes buffers from those lengths first, so a
/// flipped bit could ask for exabytes). Its records are parsed here to check them and again
/// by the caller to apply them, not kept: a parsed 9-byte record takes over 100 bytes.
fn decode_chunk<'a>(header: &ChunkHeader, data: &'a [u8]) -> Result<Cow<'a, [u8]>, String> {
    let size = header.uncompressed_size;
    if size > MAX_CHUNK_UNCOMPRESSED {
        return Err(format!("implausible uncompressed size {size}"));
    }
    let plain: Cow<'_, [u8]> = match header.compression.as_str() {
        "" => Cow::Borrowed(data),
        "zstd" => Cow::Owned(inflate(
            zstd::stream::read::Decoder::new(data).map_err(|e| format!("zstd: {e}"))?,
            size,
        )?),
        "lz4" => Cow::Owned(inflate(
            lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?,
            size,
        )?),
        other => return Err(format!("unsupported compression {other:?}")),
    };
    if plain.len() as u64 != size {
        return Err(format!(
            "chunk holds {} bytes, its header says {size}",
            plain.len()
        ));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&plain);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "chunk CRC {crc:#010x}, header says {:#010x}",
                header.uncompressed_crc
            ));
        }
    }
    for record in chunk_records(&plain) {
        record?;
    }
    Ok(plain)
}

/// The records of a decompressed chunk, in order; the first unsound one ends them.
fn chunk_records(mut rest: &[u8]) -> impl Iterator<Item = Result<Record<'_>, String>> {
    std::iter::from_fn(move || {
        if rest.is_empty() {
            return None;
        }
        let record = next_record(&mut rest);
        if record.is_err() {
            rest = &[];
        }
        Some(record)
    })
}

fn next_record<'a>(rest: &mut &'a [u8]) -> Result<Record<'a>, String> {
    if rest.len() < 9 {
        return Err("chunk ends inside a record header".into());
    }
    let opcode = rest[0];
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&rest[1..9]);
    let len = u64::from_le_bytes(len_bytes);
    let body_len = usize::try_from(len)
        .ok()
        .filter(|&l| l <= rest.len() - 9)
        .ok_or_else(|| format!("record length {len} runs past the chunk"))?;
    let body = &rest[9..9 + body_len];
    *rest = &rest[9 + body_len..];
    parse_record(opcode, body)
}

/// `mcap::parse_record`, once every length the record declares is known to fit in it: the
/// crate reserves a string's declared length before it reads the bytes, so a 30-byte file
/// whose header says its profile is 4 GiB long would otherwise ask for 4 GiB.
fn parse_record(opcode: u8, body: &[u8]) -> Result<Record<'_>, String> {
    check_lengths(opcode, body)?;
    mcap::parse_record(opcode, body).map_err(|e| e.to_string())
}

/// Walk the fields of a record body (the layouts of the MCAP spec) and check that each
/// length-prefixed string, byte array and map fits in what is left of it, and that a map or
/// array is filled exactly by its entries (the crate reads whole entries until it has passed
/// the declared length, so a length between entries would shift every field after it). Records
/// of fixed size, messages (their data is the rest of the body) and unknown opcodes declare
/// none.
fn check_lengths(opcode: u8, body: &[u8]) -> Result<(), String> {
    use mcap::records::op;
    let mut f = Fields(body);
    match opcode {
        op::HEADER => {
            f.string("profile")?;
            f.string("library")?;
        }
        op::SCHEMA => {
            f.fixed(2, "id")?;
            f.string("name")?;
            f.string("encoding")?;
            f.prefixed("data")?;
        }
        op::CHANNEL => {
            f.fixed(2 + 2, "ids")?;
            f.string("topic")?;
            f.string("message encoding")?;
            f.string_map("metadata")?;
        }
        op::CHUNK => {
            f.fixed(8 + 8 + 8 + 4, "times, size and CRC")?;
            f.string("compression")?;
            f.prefixed_u64("records")?;
        }
        op::MESSAGE_INDEX => {
            f.fixed(2, "channel id")?;
            f.entries(8 + 8, "records")?;
        }
        op::CHUNK_INDEX => {
            f.fixed(8 * 4, "times and offsets")?;
            f.entries(2 + 8, "message index offsets")?;
            f.fixed(8, "message index length")?;
            f.string("compression")?;
        }
        op::ATTACHMENT => {
            f.fixed(8 + 8, "times")?;
            f.string("name")?;
            f.string("media type")?;
            f.prefixed_u64("data")?;
            f.fixed(4, "CRC")?;
        }
        op::ATTACHMENT_INDEX => {
            f.fixed(8 * 5, "offsets, times and size")?;
            f.string("name")?;
            f.string("media type")?;
        }
        op::STATISTICS => {
            f.fixed(8 + 2 + 4 * 4 + 8 + 8, "counts and times")?;
            f.entries(2 + 8, "channel message counts")?;
        }
        op::METADATA => {
            f.string("name")?;
            f.string_map("metadata")?;
        }
        op::METADATA_INDEX => {
            f.fixed(8 + 8, "offset and length")?;
            f.string("name")?;
        }
        _ => {}
    }
    Ok(())
}

/// What is left of a record body, consumed field by field.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn fixed(&mut self, len: usize, what: &str) -> Result<&'a [u8], String> {
        if len > self.0.len() {
            return Err(format!(
                "{what}: {len} bytes needed, {} left in the record",
                self.0.len()
            ));
        }
        let (field, rest) = self.0.split_at(len);
        self.0 = rest;
        Ok(field)
    }

    /// A u32 length, then that many bytes.
    fn prefixed(&mut self, what: &str) -> Result<&'a [u8], String> {
        let len = u32::from_le_bytes(self.fixed(4, what)?.try_into().unwrap());
        self.fixed(len as usize, what)
    }

    /// A u64 length, then that many bytes.
    fn prefixed_u64(&mut self, what: &str) -> Result<&'a [u8], String> {
        let len = u64::from_le_bytes(self.fixed(8, what)?.try_into().unwrap());
        self.fixed(usize::try_from(len).unwrap_or(usize::MAX), what)
    }

    /// A u32 byte length, then entries of `entry` bytes that fill exactly that many bytes.
    fn entries(&mut self, entry: usize, what: &str) -> Result<(), String> {
        let len = self.prefixed(what)?.len();
        if len % entry != 0 {
            return Err(format!(
                "{what}: {len} bytes, not whole {entry}-byte entries"
            ));
        }
        Ok(())
    }

    fn string(&mut self, what: &str) -> Result<(), String> {
        self.prefixed(what).map(|_| ())
    }

    /// A u32 byte length, then key and value strings that fill exactly that many bytes.
    fn string_map(&mut self, what: &str) -> Result<(), String> {
        let mut map = Fields(self.prefixed(what)?);
        while !map.0.is_empty() {
            map.string(what)?;
            map.string(what)?;
        }
        Ok(())
    }
}

/// Decompress at most `size` bytes (one more is read to notice a longer stream). The buffer
/// grows with what the stream holds, never past `size + 1` bytes (`read_to_end` would double
/// it: 2 GiB for 33 kB of zstd that holds a 1 GiB chunk).
fn inflate(decoder: impl Read, size: u64) -> Result<Vec<u8>, String> {
    let limit = usize::try_from(size + 1).map_err(|_| format!("implausible size {size}"))?;
    let mut decoder = decoder.take(limit as u64);
    let mut out = Vec::new();
    let mut filled = 0;
    loop {
        if filled == out.len() {
            let grow = filled.max(64 << 10).min(limit - filled);
            if grow == 0 {
                break;
            }
            out.reserve_exact(grow);
            out.resize(filled + grow, 0);
        }
        match decoder.read(&mut out[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("decompression failed: {e}")),
        }
    }
    out.truncate(filled);
    Ok(out)
}

/// Stream a recording, handing each kept message to `on_message`. The report's `messages`
/// stays empty; `message_count` counts them.
pub fn read_recording_with(
    path: &Path,
    on_message: impl FnMut(RecordedMessage),
) -> Result<ReadReport, RecorderError> {
    read_recording_with_progress(path, on_message, |_, _| {})
}

/// [`read_recording_with`], also telling `on_progress(bytes_read, file_bytes)` after each
/// record (for a progress bar).
pub fn read_recording_with_progress(
    path: &Path,
    mut on_message: impl FnMut(RecordedMessage),
    mut on_progress: impl FnMut(u64, u64),
) -> Result<ReadReport, RecorderError> {
    let io_err = |e| RecorderError::io(path, e);
    let file = File::open(path).map_err(io_err)?;
    let file_len = file.metadata().map_err(io_err)?.len();
    // The reader asks for a record header, then its body: buffer to avoid tiny reads.
    let mut file = BufReader::with_capacity(256 * 1024, file);
    let mut report = ReadReport::default();

    let mut magic = [0u8; 8];
    let got = read_full(&mut file, &mut magic).map_err(io_err)?;
    if magic[..got] != MAGIC[..got] {
        return Err(RecorderError::NotMcap {
            path: path.into(),
            reason: "the file does not start with the MCAP magic".into(),
        });
    }
    if got < MAGIC.len() {
        report.stopped_at = Some((
            0,
            format!("file ends after {got} bytes, inside the MCAP magic"),
        ));
        return Ok(report);
    }

    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_emit_chunks(true)
            // A garbage length can never make us allocate more than the file holds.
            .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX)),
    );
    let mut fed = MAGIC.len() as u64; // bytes handed to the reader
    let mut sound = fed; // end of the last whole record
    let mut state = State::default();
    let mut seen_header = false;
    let mut clean_end = false;

    loop {
        let event = match reader.next_event() {
            None => {
                clean_end = true;
                break;
            }
            Some(Err(e)) => {
                let why = if fed >= file_len {
                    format!("file ends mid-record ({e})")
                } else {
                    format!("damaged record: {e}")
                };
                report.stopped_at = Some((sound, why));
                break;
            }
            Some(Ok(ev)) => ev,
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let left = file_len - fed;
                if left == 0 {
                    reader.notify_read(0);
                    continue;
                }
                if need as u64 > left {
                    // The reader asks for exactly what the next record lacks.
                    report.stopped_at = Some((
                        sound,
                        format!("file ends mid-record: {need} more bytes needed, {left} left"),
                    ));
                    break;
                }
                let buf = reader.insert(need);
                let n = read_full(&mut file, buf).map_err(io_err)?;
                reader.notify_read(n);
                fed += n as u64;
            }
            LinearReadEvent::Record { opcode, data } => {
                let at = sound;
                sound += 9 + data.len() as u64;
                on_progress(sound, file_len);
                let record = match parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) if !seen_header => {
                        return Err(RecorderError::NotMcap {
                            path: path.into(),
                            reason: format!("no valid header record: {e}"),
                        })
                    }
                    Err(e) => {
                        let why = format!("bad record (opcode {opcode:#04x}) at {at}: {e}");
                        if opcode == mcap::records::op::CHUNK {
                            report.skipped_chunks.push((at, why));
                        } else {
                            tracing::warn!("{}: {why}", path.display());
                        }
                        continue;
                    }
                };
                if !seen_header {
                    if !matches!(record, Record::Header(_)) {
                        return Err(RecorderError::NotMcap {
                            path: path.into(),
                            reason: format!("first record has opcode {opcode:#04x}, not a header"),
                        });
                    }
                    seen_header = true;
                    continue;
                }
                match record {
                    Record::Chunk { header, data } => match decode_chunk(&header, &data) {
                        Ok(plain) => {
                            for r in chunk_records(&plain).flatten() {
                                state.apply(r, &mut report, &mut on_message);
                            }
                        }
                        Err(why) => report.skipped_chunks.push((at, why)),
                    },
                    Record::DataEnd(_) | Record::Footer(_) => {}
                    other => state.apply(other, &mut report, &mut on_message),
                }
            }
        }
    }
    if !seen_header && report.stopped_at.is_none() {
        report.stopped_at = Some((sound, "no header record".into()));
    }
    report.complete =
        clean_end && seen_header && report.skipped_chunks.is_empty() && report.orphan_messages == 0;
    Ok(report)
}

/// Read until `buf` is full or the file ends.
fn read_full(file: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// One decoded message of topic `T`: its header and elements.
pub type Decoded<T> = (
    <T as egoradar_types::topics::Topic>::Header,
    Vec<<T as egoradar_types::topics::Topic>::Element>,
);

/// Typed reads of raw channels (`/egoradar/<sensor>/<topic>`: the exact bytes of the
/// `repr(C)` header, then of the elements). Each channel's recorded layout (type names and
/// sizes in its metadata) is checked against this build's once, before any of its bytes are
/// trusted; a channel of another layout (a recording from an older build) is left out with a
/// warning: its messages read as `None`.
#[derive(Debug, Default)]
pub struct TypedReader {
    checked: std::collections::HashSet<String>,
    unreadable: std::collections::HashSet<String>,
}

impl TypedReader {
    pub fn decode<T: egoradar_types::topics::Topic>(
        &mut self,
        m: &RecordedMessage,
    ) -> Result<Option<Decoded<T>>, String> {
        if self.unreadable.contains(&m.topic) {
            return Ok(None);
        }
        if !self.checked.contains(&m.topic) {
            let spec = crate::ChannelSpec::from_channel_metadata(&m.topic, &m.channel_metadata)
                .map_err(|e| format!("{}: {e}", m.topic))?;
            if let Err(why) = spec.check_readable_as::<T>() {
                tracing::warn!("{why}: left out");
                self.unreadable.insert(m.topic.clone());
                return Ok(None);
            }
            self.checked.insert(m.topic.clone());
        }
        crate::decode_message_body::<T>(&m.data)
            .map(Some)
            .map_err(|e| format!("{} message {}: {e}", m.topic, m.sequence))
    }
}
