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
//!
//! Beside the raw channels, each raw message is converted to Foxglove's well-known schemas
//! (protobuf) on `/foxglove/<sensor>/...` channels ([`viz`]), after the raw message is
//! written: a message that does not convert is counted and logged, never lost. Optionally
//! (cargo feature `live`, config `foxglove_live`) the same messages go to a loopback
//! WebSocket server for the Foxglove app.

mod channel;
mod config;
mod error;
mod journal;
#[cfg(feature = "live")]
mod live;
mod naming;
mod reader;
mod thread;
pub mod viz;
mod writer;

pub use channel::{
    decode_message, decode_message_body, element_bytes, header_bytes, message_bytes, ChannelSpec,
    BYTE_ORDER, RAW_ENCODING,
};
pub use config::{Compression, RecorderConfig};
pub use error::RecorderError;
pub use journal::{Journal, JournalRecord};
pub use reader::{
    count_by_topic, read_recording, read_recording_with, read_recording_with_progress, Decoded,
    ReadReport, RecordedMessage, TypedReader,
};
pub use thread::RecorderThread;
pub use writer::{ChannelId, Recorder, RecorderStats, FILE_METADATA_NAME, RUN_METADATA_NAME};
