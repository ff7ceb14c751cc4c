//! The optional live view: the Foxglove channels served to the Foxglove app over the foxglove
//! crate's WebSocket server, bound to a loopback address only. Messages go to the server as
//! they are written to the file; the server keeps a bounded backlog per client and drops for a
//! slow client, so it never holds up the recording.

use crate::viz::VizChannel;
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, WebSocketServer};
use std::net::SocketAddr;
use std::sync::Arc;

pub(crate) struct LiveServer {
    ctx: Arc<Context>,
    handle: Option<foxglove::WebSocketServerHandle>,
    /// One channel per Foxglove channel index of the writer, created on its first message.
    channels: Vec<Option<Arc<RawChannel>>>,
    failed: bool,
}

impl LiveServer {
    /// Start the server on `addr` (validated as loopback by the config; checked again here).
    pub(crate) fn start(addr: &str) -> Result<Self, String> {
        let sock: SocketAddr = addr
            .parse()
            .map_err(|_| format!("{addr:?} is not an address like 127.0.0.1:8765"))?;
        if !sock.ip().is_loopback() {
            return Err(format!("{addr} is not a loopback address"));
        }
        let ctx = Context::new();
        let handle = WebSocketServer::new()
            .name("egoradar recorder")
            .bind(sock.ip().to_string(), sock.port())
            .context(&ctx)
            .start_blocking()
            .map_err(|e| format!("cannot start the Foxglove WebSocket server on {addr}: {e}"))?;
        tracing::info!(
            "Foxglove live view on ws://{}:{} (open it in the Foxglove app)",
            sock.ip(),
            handle.port()
        );
        Ok(Self {
            ctx,
            handle: Some(handle),
            channels: Vec::new(),
            failed: false,
        })
    }

    /// Send one message of the writer's Foxglove channel `idx`.
    pub(crate) fn log(
        &mut self,
        idx: usize,
        sensor: &str,
        kind: VizChannel,
        data: &[u8],
        log_time_ns: u64,
    ) {
        if self.channels.len() <= idx {
            self.channels.resize(idx + 1, None);
        }
        if self.channels[idx].is_none() {
            let built = ChannelBuilder::new(kind.topic(sensor))
                .schema(kind.schema())
                .message_encoding("protobuf")
                .metadata(kind.metadata(sensor))
                .context(&self.ctx)
                .build_raw();
            match built {
                Ok(ch) => self.channels[idx] = Some(ch),
                Err(e) => {
                    if !self.failed {
                        tracing::warn!("Foxglove live channel {}: {e}", kind.topic(sensor));
                        self.failed = true;
                    }
                    return;
                }
            }
        }
        if let Some(ch) = &self.channels[idx] {
            ch.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time_ns),
                },
            );
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            // Aborts the client tasks; the recording itself is already closed or closing.
            drop(h.stop());
        }
    }
}
