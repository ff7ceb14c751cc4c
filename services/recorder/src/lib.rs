//! egoradar recorder library: topics to MCAP with raw-fidelity channels.
//!
//! Each topic becomes one MCAP channel `/egoradar/<sensor>/<topic>` whose messages are the
//! exact bytes of the `repr(C)` header followed by the exact bytes of the element slice
//! (encoding [`RAW_ENCODING`]), with the layout in the schema (JSON) and channel metadata.
//! Chunks are closed by size and at least every `flush_interval_s`, so a killed recorder
//! loses about that much; files rotate by size or duration. [`Recorder`] writes
//! synchronously; [`RecorderThread`] puts it behind a bounded queue on its own thread.
//! [`read_recording`] reads clean and cut-off recordings alike. No IPC here: the service
//! subscribes and calls this.

mod channel;
mod config;
mod error;
mod naming;
mod reader;
mod thread;
mod writer;

pub use channel::{
    element_bytes, header_bytes, message_bytes, ChannelSpec, BYTE_ORDER, RAW_ENCODING,
};
pub use config::{Compression, RecorderConfig};
pub use error::RecorderError;
pub use reader::{
    count_by_topic, read_recording, read_recording_with, ReadReport, RecordedMessage,
};
pub use thread::RecorderThread;
pub use writer::{ChannelId, Recorder, RecorderStats, FILE_METADATA_NAME, RUN_METADATA_NAME};
