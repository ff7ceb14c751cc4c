//! The recorder behind a bounded queue and one writer thread, so that a subscriber's receive
//! loop never waits on compression or the disk.

use crate::channel::ChannelSpec;
use crate::config::RecorderConfig;
use crate::writer::{ChannelId, Recorder, RecorderStats};
use crate::RecorderError;
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

type Reply<T> = SyncSender<Result<T, RecorderError>>;

enum Cmd {
    Write {
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        header_len: usize,
        data: Vec<u8>,
        /// Convert for Foxglove (false: shed, the queue was backlogged).
        convert: bool,
    },
    AddChannel(ChannelSpec, Reply<ChannelId>),
    Flush(Reply<()>),
}

#[derive(Default)]
struct Shared {
    messages: AtomicU64,
    bytes: AtomicU64,
    queue_full_drops: AtomicU64,
    foxglove_messages: AtomicU64,
    foxglove_errors: AtomicU64,
    foxglove_shed: AtomicU64,
    /// Write commands queued and not yet taken by the writer.
    pending: AtomicUsize,
    /// Capture stamp of the newest frame whose pose was recorded (0: none yet).
    pose_stamp_ns: AtomicU64,
    /// Why the writer stopped, if it failed.
    error: Mutex<Option<String>>,
    /// Emptied message buffers, reused so steady-state recording does not allocate.
    pool: Mutex<Vec<Vec<u8>>>,
}

/// A [`Recorder`] on its own thread. `write` copies the message into a pooled buffer and
/// enqueues it; when the queue is full the message is dropped and counted, never waited for.
pub struct RecorderThread {
    tx: Option<SyncSender<Cmd>>,
    handle: Option<JoinHandle<Result<Vec<PathBuf>, RecorderError>>>,
    shared: Arc<Shared>,
    specs: Vec<ChannelSpec>,
    dir: PathBuf,
    pool_limit: usize,
    /// A live write converts for Foxglove only while fewer than this many writes are queued.
    shed_above: usize,
}

impl RecorderThread {
    /// Open the first file (errors come back here) and start the writer thread. The queue
    /// holds at most `queue_capacity` messages: size it by memory (e.g. 16 cubes ≈ 24 MiB).
    pub fn spawn(
        dir: &Path,
        cfg: RecorderConfig,
        metadata: BTreeMap<String, String>,
        queue_capacity: usize,
    ) -> Result<Self, RecorderError> {
        let interval = cfg.flush_interval();
        let hold = cfg.hold_for_pose();
        let recorder = Recorder::create(dir, cfg, metadata)?;
        let capacity = queue_capacity.max(1);
        let (tx, rx) = mpsc::sync_channel::<Cmd>(capacity);
        let shared = Arc::new(Shared::default());
        let pool_limit = capacity + 2;
        let worker_shared = shared.clone();
        let handle = std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || {
                let timing = WriterTiming { interval, hold };
                writer_loop(recorder, rx, &worker_shared, timing, pool_limit)
            })
            .map_err(|e| RecorderError::io(dir, e))?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            shared,
            specs: Vec::new(),
            dir: dir.to_owned(),
            pool_limit,
            shed_above: capacity.div_ceil(2),
        })
    }

    /// Add a channel; waits for the writer thread to define it.
    pub fn add_channel(&mut self, spec: &ChannelSpec) -> Result<ChannelId, RecorderError> {
        let (reply, answer) = mpsc::sync_channel(1);
        self.send_blocking(Cmd::AddChannel(spec.clone(), reply))?;
        let id = self.await_reply(answer)?;
        if id.index() == self.specs.len() {
            self.specs.push(spec.clone());
        }
        Ok(id)
    }

    /// Enqueue a message without waiting: if the queue is full the message is dropped,
    /// counted in `queue_full_drops`, and `RecorderError::QueueFull` returned.
    pub fn write(
        &self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        header: &[u8],
        elements: &[u8],
    ) -> Result<(), RecorderError> {
        // Behind by half the queue: write the raw message, skip its Foxglove conversion.
        let convert = self.shared.pending.load(Ordering::Relaxed) < self.shed_above;
        let cmd = self.prepare(
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            header,
            elements,
            convert,
        )?;
        let tx = self.sender()?;
        self.shared.pending.fetch_add(1, Ordering::Relaxed);
        match tx.try_send(cmd) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(cmd)) => {
                self.shared.pending.fetch_sub(1, Ordering::Relaxed);
                self.shared.queue_full_drops.fetch_add(1, Ordering::Relaxed);
                self.recycle(cmd);
                Err(RecorderError::QueueFull {
                    path: self.dir.clone(),
                })
            }
            Err(TrySendError::Disconnected(_)) => {
                self.shared.pending.fetch_sub(1, Ordering::Relaxed);
                Err(self.stopped())
            }
        }
    }

    /// The pose of the frame captured at `stamp_ns` is being recorded: that frame's messages
    /// need not wait any longer (`hold_for_pose_ms`). Call it before writing the pose.
    pub fn pose_recorded(&self, stamp_ns: u64) {
        self.shared
            .pose_stamp_ns
            .fetch_max(stamp_ns, Ordering::Relaxed);
    }

    /// Enqueue a message, waiting for room: lossless, for offline runs and replay.
    /// Grow the buffer pool to its limit, each buffer holding at least `message_bytes`, so
    /// that memory reaches its bound at once instead of creeping up to it (call it when the
    /// largest message size becomes known, e.g. with the first cube).
    pub fn reserve_buffers(&self, message_bytes: usize) {
        if let Ok(mut pool) = self.shared.pool.lock() {
            for buffer in pool.iter_mut() {
                buffer.reserve(message_bytes.saturating_sub(buffer.len()));
            }
            while pool.len() < self.pool_limit {
                pool.push(Vec::with_capacity(message_bytes));
            }
        }
    }

    pub fn write_blocking(
        &self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        header: &[u8],
        elements: &[u8],
    ) -> Result<(), RecorderError> {
        let cmd = self.prepare(
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            header,
            elements,
            true,
        )?;
        self.shared.pending.fetch_add(1, Ordering::Relaxed);
        let r = self.send_blocking(cmd);
        if r.is_err() {
            self.shared.pending.fetch_sub(1, Ordering::Relaxed);
        }
        r
    }

    /// Wait until everything queued so far is written and flushed to the file.
    pub fn flush(&self) -> Result<(), RecorderError> {
        let (reply, answer) = mpsc::sync_channel(1);
        self.send_blocking(Cmd::Flush(reply))?;
        self.await_reply(answer)
    }

    /// Messages and bytes written by the writer thread, and messages dropped at the queue.
    pub fn stats(&self) -> RecorderStats {
        RecorderStats {
            messages: self.shared.messages.load(Ordering::Relaxed),
            bytes: self.shared.bytes.load(Ordering::Relaxed),
            queue_full_drops: self.shared.queue_full_drops.load(Ordering::Relaxed),
            foxglove_messages: self.shared.foxglove_messages.load(Ordering::Relaxed),
            foxglove_errors: self.shared.foxglove_errors.load(Ordering::Relaxed),
            foxglove_shed: self.shared.foxglove_shed.load(Ordering::Relaxed),
        }
    }

    /// Write what is queued, close the files, and return them.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, RecorderError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<Vec<PathBuf>, RecorderError> {
        self.tx = None; // disconnects the queue: the writer drains it, then finishes
        match self.handle.take() {
            Some(h) => h.join().map_err(|_| RecorderError::WriterStopped {
                path: self.dir.clone(),
                reason: "writer thread panicked".into(),
            })?,
            None => Ok(Vec::new()),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn prepare(
        &self,
        ch: ChannelId,
        seq: u64,
        publish_time_ns: u64,
        log_time_ns: u64,
        header: &[u8],
        elements: &[u8],
        convert: bool,
    ) -> Result<Cmd, RecorderError> {
        // Checked here too, so the caller gets the error rather than the writer thread.
        let spec = self
            .specs
            .get(ch.index())
            .ok_or_else(|| RecorderError::UnknownChannel {
                path: self.dir.clone(),
                id: ch.0,
            })?;
        spec.check_message(header, elements)
            .map_err(|reason| RecorderError::BadMessage {
                path: self.dir.clone(),
                topic: spec.topic.clone(),
                reason,
            })?;
        let mut data = self
            .shared
            .pool
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_default();
        data.clear();
        data.extend_from_slice(header);
        data.extend_from_slice(elements);
        Ok(Cmd::Write {
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            header_len: header.len(),
            data,
            convert,
        })
    }

    fn recycle(&self, cmd: Cmd) {
        if let Cmd::Write { data, .. } = cmd {
            give_back(&self.shared, data, self.pool_limit);
        }
    }

    fn sender(&self) -> Result<&SyncSender<Cmd>, RecorderError> {
        self.tx.as_ref().ok_or_else(|| self.stopped())
    }

    fn send_blocking(&self, cmd: Cmd) -> Result<(), RecorderError> {
        self.sender()?.send(cmd).map_err(|_| self.stopped())
    }

    fn await_reply<T>(
        &self,
        answer: mpsc::Receiver<Result<T, RecorderError>>,
    ) -> Result<T, RecorderError> {
        answer.recv().map_err(|_| self.stopped())?
    }

    fn stopped(&self) -> RecorderError {
        let reason = self
            .shared
            .error
            .lock()
            .ok()
            .and_then(|e| e.clone())
            .unwrap_or_else(|| "finished".into());
        RecorderError::WriterStopped {
            path: self.dir.clone(),
            reason,
        }
    }
}

impl Drop for RecorderThread {
    fn drop(&mut self) {
        if self.handle.is_some() {
            if let Err(e) = self.shutdown() {
                tracing::error!("recorder: {e}");
            }
        }
    }
}

fn give_back(shared: &Shared, data: Vec<u8>, limit: usize) {
    if let Ok(mut pool) = shared.pool.lock() {
        if pool.len() < limit {
            pool.push(data);
        }
    }
}

struct WriterTiming {
    /// Flush a chunk that stopped growing this often.
    interval: Duration,
    /// Hold a message back until its frame's pose is recorded, at most this long.
    hold: Duration,
}

/// Whether a queued command may be written now: a message of a frame newer than the last
/// recorded pose waits (from the first pose on) until its deadline.
fn due(cmd: &Cmd, queued: Instant, shared: &Shared, hold: Duration, now: Instant) -> bool {
    let Cmd::Write {
        publish_time_ns, ..
    } = cmd
    else {
        return true;
    };
    let pose = shared.pose_stamp_ns.load(Ordering::Relaxed);
    pose == 0 || *publish_time_ns <= pose || now.duration_since(queued) >= hold
}

fn writer_loop(
    mut rec: Recorder,
    rx: mpsc::Receiver<Cmd>,
    shared: &Shared,
    timing: WriterTiming,
    pool_limit: usize,
) -> Result<Vec<PathBuf>, RecorderError> {
    // Wake at least this often to flush a chunk that stopped growing.
    let tick = timing
        .interval
        .clamp(Duration::from_millis(5), Duration::from_secs(1));
    // While a message is held, look for its pose (and take new commands) this often.
    let poll = Duration::from_millis(1);
    let fail = |e: RecorderError| {
        tracing::error!("recorder writer stopped: {e}");
        if let Ok(mut slot) = shared.error.lock() {
            *slot = Some(e.to_string());
        }
        e
    };
    // Taken from the queue (so that it never fills while a frame is held), in order.
    let mut held: VecDeque<(Instant, Cmd)> = VecDeque::new();
    let mut open = true;
    while open || !held.is_empty() {
        let wait = if held.is_empty() { tick } else { poll };
        let mut take = |cmd: Cmd| {
            if matches!(cmd, Cmd::Write { .. }) {
                // Taken, so no longer a backlog (which sheds Foxglove conversions).
                shared.pending.fetch_sub(1, Ordering::Relaxed);
            }
            held.push_back((Instant::now(), cmd));
        };
        match rx.recv_timeout(wait) {
            Ok(cmd) => take(cmd),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => open = false,
        }
        while let Ok(cmd) = rx.try_recv() {
            take(cmd);
        }
        let now = Instant::now();
        // Closing: nothing waits any more.
        while let Some((queued, cmd)) = held.front() {
            if open && !due(cmd, *queued, shared, timing.hold, now) {
                break;
            }
            let (_, cmd) = held.pop_front().expect("front exists");
            execute(&mut rec, cmd, shared, pool_limit).map_err(fail)?;
        }
        if held.is_empty() {
            rec.flush_if_due().map_err(fail)?;
        }
    }
    rec.finish().map_err(fail)
}

fn execute(
    rec: &mut Recorder,
    cmd: Cmd,
    shared: &Shared,
    pool_limit: usize,
) -> Result<(), RecorderError> {
    match cmd {
        Cmd::Write {
            ch,
            seq,
            publish_time_ns,
            log_time_ns,
            header_len,
            data,
            convert,
        } => {
            let r = rec.write_joined_with(
                ch,
                seq,
                publish_time_ns,
                log_time_ns,
                &data,
                header_len,
                convert,
            );
            let len = data.len() as u64;
            give_back(shared, data, pool_limit);
            let stats = rec.stats();
            shared
                .foxglove_messages
                .store(stats.foxglove_messages, Ordering::Relaxed);
            shared
                .foxglove_errors
                .store(stats.foxglove_errors, Ordering::Relaxed);
            shared
                .foxglove_shed
                .store(stats.foxglove_shed, Ordering::Relaxed);
            // Messages were checked before queueing; what fails here is the file.
            r?;
            shared.messages.fetch_add(1, Ordering::Relaxed);
            shared.bytes.fetch_add(len, Ordering::Relaxed);
        }
        Cmd::AddChannel(spec, reply) => {
            let _ = reply.send(rec.add_channel(&spec));
        }
        Cmd::Flush(reply) => {
            let _ = reply.send(rec.flush());
        }
    }
    Ok(())
}
