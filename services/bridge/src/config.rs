//! The bridge's section of a launch file: which topics, and how the Zenoh session meets its
//! peers. Off the launch file's defaults it listens on loopback only and scouts nobody.

use crate::BridgeError;
use egoradar_types::topics::{
    Cube, Detections, Health, LoopClosures, Odometry, Topic, Tracks, Trajectory, ALL_TOPICS,
};
use serde::Deserialize;

/// Topics bridged when the section names none: the poses and what explains them, never the
/// raw cubes or maps (megabytes per frame).
pub const DEFAULT_TOPICS: &[&str] = &[
    Trajectory::NAME,
    Odometry::NAME,
    Tracks::NAME,
    Detections::NAME,
    Health::NAME,
    LoopClosures::NAME,
];

/// Where the bridge listens unless told otherwise: loopback, Zenoh's usual port.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The Zenoh session's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Accepts connections on `listen` and makes those in `connect`.
    Peer,
    /// Only connects (to a router or a peer in `connect`).
    Client,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// `[process.bridge]` without the launcher's keys.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Topic names (`ALL_TOPICS`); default [`DEFAULT_TOPICS`].
    pub topics: Vec<String>,
    pub mode: Mode,
    /// Zenoh endpoints to listen on (`tcp/<address>:<port>`); default loopback only.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (a router, another peer).
    pub connect: Vec<String>,
    /// Zenoh's multicast scouting (finds peers on the LAN by itself); off, so the bridge talks
    /// only to the endpoints named here.
    pub multicast_scouting: bool,
    /// Before the pipeline's sources start (they start after the bridge is ready), wait up to
    /// this long for a remote subscriber to the first topic listed (the trajectory by
    /// default), so that it misses no pose; 0: do not wait.
    pub wait_for_subscribers_s: f64,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            topics: DEFAULT_TOPICS.iter().map(|s| s.to_string()).collect(),
            mode: Mode::Peer,
            listen: vec![DEFAULT_LISTEN.to_string()],
            connect: Vec::new(),
            multicast_scouting: false,
            wait_for_subscribers_s: 0.0,
        }
    }
}

/// The longest wait for subscribers: within the launcher's readiness limit (60 s).
const MAX_WAIT_FOR_SUBSCRIBERS_S: f64 = 50.0;

impl BridgeConfig {
    /// Parse and validate a launch file's section; errors name the field (`bridge.listen[0]`).
    pub fn from_table(table: toml::Table) -> Result<Self, BridgeError> {
        let config: Self = table.try_into().map_err(|e: toml::de::Error| {
            BridgeError::config("bridge", e.message().trim().to_string())
        })?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), BridgeError> {
        if self.topics.is_empty() {
            return Err(BridgeError::config(
                "bridge.topics",
                format!("no topic to bridge (e.g. {})", DEFAULT_TOPICS.join(", ")),
            ));
        }
        for (i, t) in self.topics.iter().enumerate() {
            if !ALL_TOPICS.contains(&t.as_str()) {
                return Err(BridgeError::config(
                    format!("bridge.topics[{i}]"),
                    format!("unknown topic `{t}` (known: {})", ALL_TOPICS.join(", ")),
                ));
            }
            if self.topics[..i].contains(t) {
                return Err(BridgeError::config(
                    format!("bridge.topics[{i}]"),
                    format!("`{t}` is listed twice"),
                ));
            }
        }
        for (field, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for (i, e) in list.iter().enumerate() {
                check_endpoint(e).map_err(|m| {
                    BridgeError::config(format!("bridge.{field}[{i}]"), format!("`{e}`: {m}"))
                })?;
            }
        }
        match self.mode {
            Mode::Client if self.connect.is_empty() && !self.multicast_scouting => {
                return Err(BridgeError::config(
                    "bridge.connect",
                    "client mode needs an endpoint to connect to (a Zenoh router or peer)",
                ))
            }
            Mode::Client if !self.listen.is_empty() => {
                return Err(BridgeError::config(
                    "bridge.listen",
                    "a client does not listen: use mode = \"peer\", or listen = []",
                ))
            }
            Mode::Peer
                if self.listen.is_empty() && self.connect.is_empty() && !self.multicast_scouting =>
            {
                return Err(BridgeError::config(
                    "bridge.listen",
                    "nothing to listen on, nothing to connect to and no scouting: no peer could reach the bridge",
                ))
            }
            _ => {}
        }
        let w = self.wait_for_subscribers_s;
        if !(w.is_finite() && (0.0..=MAX_WAIT_FOR_SUBSCRIBERS_S).contains(&w)) {
            return Err(BridgeError::config(
                "bridge.wait_for_subscribers_s",
                format!("{w}: expected 0 to {MAX_WAIT_FOR_SUBSCRIBERS_S} s"),
            ));
        }
        Ok(())
    }

    /// Whether the raw cubes are bridged (megabytes per frame: only when listed).
    pub fn bridges_cubes(&self) -> bool {
        self.topics.iter().any(|t| t == Cube::NAME)
    }

    /// Endpoints that are not loopback (the bridge is reachable from other machines).
    pub fn non_loopback_listen(&self) -> Vec<&str> {
        self.listen
            .iter()
            .filter(|e| !is_loopback(e))
            .map(String::as_str)
            .collect()
    }

    /// One line for logs and errors.
    pub fn summary(&self) -> String {
        format!(
            "mode {}, listen [{}], connect [{}], multicast scouting {}",
            self.mode.name(),
            self.listen.join(", "),
            self.connect.join(", "),
            if self.multicast_scouting { "on" } else { "off" }
        )
    }

    /// The Zenoh session configuration: Zenoh's defaults with these endpoints, this mode and
    /// scouting, and nothing else (no admin space, no timestamping).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, BridgeError> {
        let mut c = zenoh::Config::default();
        let json = |v: serde_json::Value| v.to_string();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(|e| {
                BridgeError::config(format!("bridge ({key})"), format!("{value}: {e}"))
            })
        };
        set(&mut c, "mode", json(self.mode.name().into()))?;
        set(&mut c, "listen/endpoints", json(self.listen.clone().into()))?;
        set(
            &mut c,
            "connect/endpoints",
            json(self.connect.clone().into()),
        )?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            json(self.multicast_scouting.into()),
        )?;
        Ok(c)
    }
}

/// A Zenoh endpoint of a transport this build has: `tcp/<host>:<port>`.
fn check_endpoint(e: &str) -> Result<(), String> {
    let endpoint: zenoh::config::EndPoint = e.parse().map_err(|err| format!("{err}"))?;
    let protocol = endpoint.protocol();
    if protocol.as_str() != "tcp" {
        return Err(format!(
            "protocol `{}`: this build of egoradar has Zenoh's TCP transport only (tcp/<host>:<port>)",
            protocol.as_str()
        ));
    }
    let address = endpoint.address();
    let addr = address.as_str();
    let port = addr.rsplit_once(':').map(|(_, p)| p);
    if port.is_none_or(|p| p.parse::<u16>().is_err()) {
        return Err("expected tcp/<host>:<port>".to_string());
    }
    Ok(())
}

fn is_loopback(endpoint: &str) -> bool {
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return false;
    };
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<BridgeConfig, BridgeError> {
        BridgeConfig::from_table(toml::from_str(text).unwrap())
    }

    #[test]
    fn defaults_bridge_the_poses_on_loopback_without_scouting() {
        let c = parse("").unwrap();
        assert_eq!(
            c.topics,
            [
                "trajectory",
                "odometry",
                "tracks",
                "detections",
                "health",
                "loop_closure"
            ]
        );
        assert!(!c.bridges_cubes());
        assert_eq!(c.mode, Mode::Peer);
        assert_eq!(c.listen, ["tcp/127.0.0.1:7447"]);
        assert!(c.connect.is_empty());
        assert!(!c.multicast_scouting);
        assert!(c.non_loopback_listen().is_empty());
        let z = c.zenoh_config().unwrap();
        let text = format!("{z}");
        assert!(text.contains("127.0.0.1:7447"), "{text}");
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(z.get_json("mode").unwrap(), "\"peer\"");
    }

    #[test]
    fn every_default_topic_exists() {
        for t in DEFAULT_TOPICS {
            assert!(ALL_TOPICS.contains(t), "{t}");
        }
    }

    #[test]
    fn cubes_only_when_listed() {
        let c = parse(r#"topics = ["trajectory", "cube"]"#).unwrap();
        assert!(c.bridges_cubes());
    }

    #[test]
    fn bad_values_are_refused_naming_the_field() {
        for (text, field) in [
            (r#"topics = []"#, "bridge.topics:"),
            (r#"topics = ["trajectory", "poses"]"#, "bridge.topics[1]:"),
            (
                r#"topics = ["trajectory", "trajectory"]"#,
                "bridge.topics[1]:",
            ),
            (r#"listen = ["udp/127.0.0.1:7447"]"#, "bridge.listen[0]:"),
            (r#"listen = ["tcp/127.0.0.1"]"#, "bridge.listen[0]:"),
            (r#"listen = ["127.0.0.1:7447"]"#, "bridge.listen[0]:"),
            (
                r#"connect = ["tcp/127.0.0.1:7447", "quic/x:1"]"#,
                "bridge.connect[1]:",
            ),
            (r#"mode = "client""#, "bridge.connect:"),
            (r#"mode = "router""#, "bridge:"),
            (
                r#"mode = "client"
connect = ["tcp/127.0.0.1:7447"]"#,
                "bridge.listen:",
            ),
            (r#"listen = []"#, "bridge.listen:"),
            (
                r#"wait_for_subscribers_s = -1.0"#,
                "bridge.wait_for_subscribers_s:",
            ),
            (
                r#"wait_for_subscribers_s = nan"#,
                "bridge.wait_for_subscribers_s:",
            ),
            (r#"listn = []"#, "bridge:"),
            (r#"topics = "trajectory""#, "bridge:"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.starts_with(field), "{text}: {e}");
        }
        let e = parse(r#"listn = []"#).unwrap_err().to_string();
        assert!(e.contains("listn"), "{e}");
    }

    #[test]
    fn other_addresses_only_when_told() {
        let c = parse(
            r#"listen = ["tcp/0.0.0.0:7447", "tcp/[::1]:7448", "tcp/localhost:7449"]
connect = ["tcp/192.0.2.1:7447"]"#,
        )
        .unwrap();
        assert_eq!(c.non_loopback_listen(), ["tcp/0.0.0.0:7447"]);
        let c = parse(
            r#"mode = "client"
listen = []
connect = ["tcp/127.0.0.1:7447"]"#,
        )
        .unwrap();
        assert_eq!(
            c.zenoh_config().unwrap().get_json("mode").unwrap(),
            "\"client\""
        );
    }
}
