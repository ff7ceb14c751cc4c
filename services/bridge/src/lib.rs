//! egoradar bridge: selected topics of a pipeline, byte for byte, to Zenoh, so that a remote
//! planner, a fleet dashboard or a ROS 2 system (through zenoh-bridge-ros2dds or rmw_zenoh's
//! router) can take the poses off the machine. No protocol of our own: each message becomes
//! one Zenoh `put`.
//!
//! - **Key expression** `egoradar/<sensor>/<topic>`, the iceoryx2 service name.
//! - **Payload** the message's exact bytes: its `repr(C)` header, then `count` elements, in
//!   the machine's byte order (little endian on every target egoradar runs on).
//! - **Encoding** `application/octet-stream;<header type>;<element type>`, the type names with
//!   their layout version (`egoradar.TrajectoryHeader.v2;egoradar.PoseStamped.v1`).
//! - **Attachment** UTF-8 `key=value` pairs separated by `;`: `header`, `header_size`,
//!   `element`, `element_size`, `count`, `byte_order` — all a reader needs to split the
//!   payload and to refuse a layout it does not know ([`Framing`]).
//!
//! End-of-stream messages (`FLAG_END_OF_STREAM`, no elements) are forwarded like any other,
//! so a remote subscriber learns that the run is over.
//!
//! This crate knows nothing of iceoryx2's ports: the service (`egoradar service bridge`) drains
//! the topics and hands each message's bytes to [`Bridge::publish`]. Everything here runs in
//! tests without a pipeline.

mod config;
mod framing;

pub use config::{BridgeConfig, Mode, DEFAULT_LISTEN, DEFAULT_TOPICS};
pub use framing::{decode, key_expr, Framing, Layout, ENCODING_PREFIX};

use std::time::{Duration, Instant};
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// What can go wrong in the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A configuration value is refused; `field` names it (`bridge.listen[0]`).
    #[error("{field}: {message}")]
    Config { field: String, message: String },
    /// A message's bytes or metadata do not describe a layout the reader knows.
    #[error("{0}")]
    Layout(String),
    /// Zenoh refused or failed an operation.
    #[error("zenoh: {what}: {message}")]
    Zenoh { what: String, message: String },
}

impl BridgeError {
    fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Config {
            field: field.into(),
            message: message.into(),
        }
    }
    fn zenoh(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        Self::Zenoh {
            what: what.into(),
            message: e.to_string(),
        }
    }
}

/// Index of a topic added to a [`Bridge`].
pub type OutletId = usize;

/// One bridged topic: its Zenoh publisher and what went through it.
struct Outlet {
    layout: Layout,
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    sent: u64,
    bytes: u64,
    errors: u64,
    /// Messages refused before they reached Zenoh (a count that does not fit the bytes).
    refused: u64,
}

/// A Zenoh session with one publisher per bridged topic.
pub struct Bridge {
    session: zenoh::Session,
    outlets: Vec<Outlet>,
    /// Reused for every message: header and element bytes side by side.
    scratch: Vec<u8>,
}

impl Bridge {
    /// Open the Zenoh session `config` describes (listening and connecting as it says).
    pub fn open(config: &BridgeConfig) -> Result<Self, BridgeError> {
        let session = zenoh::open(config.zenoh_config()?).wait().map_err(|e| {
            BridgeError::zenoh(format!("opening a session ({})", config.summary()), e)
        })?;
        Ok(Self {
            session,
            outlets: Vec::new(),
            scratch: Vec::new(),
        })
    }

    /// The session, for a caller that also subscribes (tests, tools).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Declare the publisher of one topic, `egoradar/<sensor>/<topic>`. Congestion control
    /// `Drop`: a slow or stalled network peer loses messages, it never blocks the bridge (and
    /// so never the pipeline behind it). Express: a pose goes out at once, not batched.
    pub fn add(&mut self, sensor: &str, layout: Layout) -> Result<OutletId, BridgeError> {
        let key = key_expr(sensor, layout.topic)?;
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .encoding(layout.encoding())
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(|e| BridgeError::zenoh(format!("declaring a publisher on {key}"), e))?;
        self.outlets.push(Outlet {
            layout,
            key,
            publisher,
            sent: 0,
            bytes: 0,
            errors: 0,
            refused: 0,
        });
        Ok(self.outlets.len() - 1)
    }

    /// The key expression of an outlet.
    pub fn key(&self, id: OutletId) -> Option<&str> {
        self.outlets.get(id).map(|o| o.key.as_str())
    }

    /// Put one message: `header` (exactly the header type's size) and `count` elements' bytes.
    /// A message whose bytes do not match its layout is refused and counted, not sent.
    pub fn publish(
        &mut self,
        id: OutletId,
        header: &[u8],
        elements: &[u8],
        count: usize,
    ) -> Result<(), BridgeError> {
        let outlet = self
            .outlets
            .get_mut(id)
            .ok_or_else(|| BridgeError::Layout(format!("no outlet {id}")))?;
        let framing = outlet.layout.framing(count);
        if let Err(e) = framing.check(header.len() + elements.len()) {
            outlet.refused += 1;
            return Err(e);
        }
        if header.len() != outlet.layout.header_size {
            outlet.refused += 1;
            return Err(BridgeError::Layout(format!(
                "{}: header of {} bytes, {} is {}",
                outlet.key,
                header.len(),
                outlet.layout.header_type,
                outlet.layout.header_size
            )));
        }
        self.scratch.clear();
        self.scratch.extend_from_slice(header);
        self.scratch.extend_from_slice(elements);
        let payload = ZBytes::from(self.scratch.as_slice());
        let size = self.scratch.len() as u64;
        match outlet
            .publisher
            .put(payload)
            .attachment(framing.to_string())
            .wait()
        {
            Ok(()) => {
                outlet.sent += 1;
                outlet.bytes += size;
                Ok(())
            }
            Err(e) => {
                outlet.errors += 1;
                Err(BridgeError::zenoh(format!("put on {}", outlet.key), e))
            }
        }
    }

    /// Whether a remote subscriber matches an outlet now.
    pub fn has_subscribers(&self, id: OutletId) -> bool {
        self.outlets.get(id).is_some_and(|o| {
            o.publisher
                .matching_status()
                .wait()
                .map(|s| s.matching())
                .unwrap_or(false)
        })
    }

    /// Wait up to `timeout` for a remote subscriber to match an outlet (a consumer that must
    /// not miss the first poses). Returns whether one did.
    pub fn wait_for_subscribers(&self, id: OutletId, timeout: Duration) -> bool {
        let start = Instant::now();
        loop {
            if self.has_subscribers(id) {
                return true;
            }
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Per-topic counters for the health report: `<topic>.zenoh_sent`, `.zenoh_bytes`,
    /// `.zenoh_errors`, `.zenoh_refused`.
    pub fn counters(&self, out: &mut Vec<(String, u64)>) {
        for o in &self.outlets {
            let t = o.layout.topic;
            out.push((format!("{t}.zenoh_sent"), o.sent));
            out.push((format!("{t}.zenoh_bytes"), o.bytes));
            out.push((format!("{t}.zenoh_errors"), o.errors));
            out.push((format!("{t}.zenoh_refused"), o.refused));
        }
    }

    /// Close the session: the transports send what they hold, then the peers are told.
    pub fn close(self) -> Result<(), BridgeError> {
        drop(self.outlets);
        self.session
            .close()
            .wait()
            .map_err(|e| BridgeError::zenoh("closing the session", e))
    }

    /// Messages put on an outlet so far.
    pub fn sent(&self, id: OutletId) -> u64 {
        self.outlets.get(id).map_or(0, |o| o.sent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use egoradar_types::msg::{PoseStamped, TrajectoryHeader, FRAME_ODOM};
    use egoradar_types::topics::{Topic, Trajectory};

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    }

    /// The bridge's bytes reach a Zenoh subscriber on loopback and decode back to the message.
    #[test]
    fn a_pose_goes_through_zenoh_on_loopback_and_decodes_back() {
        let port = free_port();
        let mut table = toml::Table::new();
        table.insert(
            "listen".into(),
            toml::Value::Array(vec![format!("tcp/127.0.0.1:{port}").into()]),
        );
        let config = BridgeConfig::from_table(table).unwrap();
        let mut bridge = Bridge::open(&config).unwrap();
        let id = bridge.add("radar7", Layout::of::<Trajectory>()).unwrap();
        assert_eq!(bridge.key(id), Some("egoradar/radar7/trajectory"));

        let mut sub_table = toml::Table::new();
        sub_table.insert("listen".into(), toml::Value::Array(vec![]));
        sub_table.insert(
            "connect".into(),
            toml::Value::Array(vec![format!("tcp/127.0.0.1:{port}").into()]),
        );
        let remote = zenoh::open(
            BridgeConfig::from_table(sub_table)
                .unwrap()
                .zenoh_config()
                .unwrap(),
        )
        .wait()
        .unwrap();
        let sub = remote
            .declare_subscriber("egoradar/radar7/*")
            .wait()
            .unwrap();
        assert!(!bridge.has_subscribers(id + 1));
        assert!(bridge.wait_for_subscribers(id, Duration::from_secs(10)));

        let mut header = TrajectoryHeader::default();
        header.stream.seq = 3;
        header.stream.stamp_ns = 1_500_000_000;
        header.stream.count = 1;
        header.frame = FRAME_ODOM;
        header.first_index = 3;
        let pose = PoseStamped {
            stamp_ns: 1_500_000_000,
            x_m: 0.25,
            y_m: -1.5,
            yaw_rad: 0.125,
            covariance: [0.5; 9],
        };
        let h = egoradar_recorder::header_bytes::<Trajectory>(&header).unwrap();
        let poses = [pose];
        let e = egoradar_recorder::element_bytes::<Trajectory>(&poses).unwrap();
        bridge.publish(id, h, e, 1).unwrap();

        let sample = sub.recv_timeout(Duration::from_secs(10)).unwrap().unwrap();
        assert_eq!(sample.key_expr().as_str(), "egoradar/radar7/trajectory");
        let encoding = sample.encoding().to_string();
        assert_eq!(
            encoding,
            format!(
                "application/octet-stream;{};{}",
                Trajectory::header_type_name(),
                Trajectory::element_type_name()
            )
        );
        let attachment = sample
            .attachment()
            .map(|a| a.try_to_string().unwrap().into_owned())
            .unwrap();
        let (h2, back) =
            decode::<Trajectory>(&encoding, &attachment, &sample.payload().to_bytes()).unwrap();
        assert_eq!(h2, header);
        assert_eq!(back, [pose]);
        assert_eq!(bridge.sent(id), 1);
        let mut counters = Vec::new();
        bridge.counters(&mut counters);
        assert!(counters.contains(&("trajectory.zenoh_sent".into(), 1)));

        // Bytes that do not fit the layout are refused before Zenoh, and counted.
        assert!(bridge.publish(id, &h[..8], e, 1).is_err());
        assert!(bridge.publish(id, h, e, 2).is_err());
        counters.clear();
        bridge.counters(&mut counters);
        assert!(counters.contains(&("trajectory.zenoh_refused".into(), 2)));
    }
}
