//! `[recorder]` section of a launch file (without `topics`, which the service strips).

use crate::RecorderError;
use serde::Deserialize;

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    #[default]
    Zstd,
    Lz4,
    None,
}

impl Compression {
    /// The chunk `compression` string the MCAP spec uses.
    pub fn mcap_name(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    pub compression: Compression,
    /// zstd level, 1..=19 (higher levels cannot keep up with cubes on one core).
    pub zstd_level: u32,
    /// A chunk is closed once this many uncompressed bytes are in it.
    pub chunk_size_bytes: u64,
    /// The open chunk is closed and handed to the OS at least this often, so a SIGKILL loses
    /// at most about this much (no fsync: a power cut can lose more; `finish` syncs). 0 writes
    /// every message as its own chunk.
    pub flush_interval_s: f64,
    /// Hold a frame's messages back from compression until that frame's pose has been
    /// recorded, for at most this long (ms; 0 never holds): compressing a cube while the DSP
    /// works on it delays the pose on a two-core machine. No message waits until the first
    /// pose is seen, so a recording without `trajectory` is never held.
    pub hold_for_pose_ms: f64,
    /// Start a new file before one would grow past this many bytes.
    pub split_size_bytes: Option<u64>,
    /// Start a new file once its messages span this much receive time (`log_time`).
    pub split_duration_s: Option<f64>,
    /// File stem: `<base_name>.mcap` or `<base_name>_NNN.mcap`.
    pub base_name: String,
    /// Write Foxglove-viewable channels (`/foxglove/<sensor>/...`, Foxglove's well-known
    /// protobuf schemas) beside the raw ones.
    pub foxglove: bool,
    /// Serve the Foxglove channels live to the Foxglove app over WebSocket at this
    /// `host:port`, which must be a loopback address (e.g. `127.0.0.1:8765`). Off unless set;
    /// needs the recorder's `live` cargo feature.
    pub foxglove_live: Option<String>,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            zstd_level: 3,
            chunk_size_bytes: 4 * 1024 * 1024,
            flush_interval_s: 1.0,
            hold_for_pose_ms: 50.0,
            split_size_bytes: None,
            split_duration_s: None,
            base_name: "recording".into(),
            foxglove: true,
            foxglove_live: None,
        }
    }
}

impl RecorderConfig {
    /// Whether files rotate (which selects the numbered naming from the first file on).
    pub fn splits(&self) -> bool {
        self.split_size_bytes.is_some() || self.split_duration_s.is_some()
    }

    /// Refuse values that cannot work, naming the field.
    pub fn validate(&self) -> Result<(), RecorderError> {
        let bad =
            |field: &'static str, reason: String| Err(RecorderError::Config { field, reason });
        if self.compression == Compression::Zstd && !(1..=19).contains(&self.zstd_level) {
            return bad(
                "zstd_level",
                format!("{} is not in 1..=19", self.zstd_level),
            );
        }
        if self.chunk_size_bytes == 0 || self.chunk_size_bytes > 1 << 30 {
            return bad(
                "chunk_size_bytes",
                format!("{} is not in 1..=1 GiB", self.chunk_size_bytes),
            );
        }
        if !self.flush_interval_s.is_finite() || !(0.0..=3600.0).contains(&self.flush_interval_s) {
            return bad(
                "flush_interval_s",
                format!("{} is not in 0..=3600 s", self.flush_interval_s),
            );
        }
        if !self.hold_for_pose_ms.is_finite() || !(0.0..=1000.0).contains(&self.hold_for_pose_ms) {
            return bad(
                "hold_for_pose_ms",
                format!("{} is not in 0..=1000 ms", self.hold_for_pose_ms),
            );
        }
        if self.split_size_bytes == Some(0) {
            return bad("split_size_bytes", "must be > 0".into());
        }
        if let Some(d) = self.split_duration_s {
            if !d.is_finite() || d <= 0.0 {
                return bad(
                    "split_duration_s",
                    format!("{d} is not a positive duration"),
                );
            }
        }
        let b = &self.base_name;
        if b.is_empty()
            || b == "."
            || b == ".."
            || b.contains(['/', '\\', '\0'])
            || b.ends_with(".mcap")
        {
            return bad(
                "base_name",
                format!("{b:?} must be a plain file stem (no separators, no .mcap)"),
            );
        }
        if let Some(addr) = &self.foxglove_live {
            if !self.foxglove {
                return bad("foxglove_live", "needs `foxglove = true`".into());
            }
            let sock: std::net::SocketAddr = addr.parse().map_err(|_| RecorderError::Config {
                field: "foxglove_live",
                reason: format!("{addr:?} is not an address like 127.0.0.1:8765"),
            })?;
            if !sock.ip().is_loopback() {
                return bad(
                    "foxglove_live",
                    format!(
                        "{addr} is not a loopback address: the live server only binds to loopback"
                    ),
                );
            }
            if !cfg!(feature = "live") {
                return bad(
                    "foxglove_live",
                    "this build has no live server (build egoradar with `--features live`)".into(),
                );
            }
        }
        Ok(())
    }

    pub(crate) fn flush_interval(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.flush_interval_s)
    }

    pub(crate) fn hold_for_pose(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.hold_for_pose_ms / 1000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_toml() {
        let c: RecorderConfig = toml::from_str("").unwrap();
        assert_eq!(c, RecorderConfig::default());
        c.validate().unwrap();
        let c: RecorderConfig = toml::from_str(
            "compression = \"lz4\"\nsplit_size_bytes = 1000000\nbase_name = \"run\"",
        )
        .unwrap();
        assert_eq!(c.compression, Compression::Lz4);
        assert!(c.splits());
        assert!(toml::from_str::<RecorderConfig>("topics = []").is_err());
        assert!(toml::from_str::<RecorderConfig>("compression = \"gzip\"").is_err());
        assert!(c.foxglove, "Foxglove channels are on by default");
        let c: RecorderConfig = toml::from_str("foxglove = false").unwrap();
        assert!(!c.foxglove);
        assert!(toml::from_str::<RecorderConfig>("foxglove = \"yes\"").is_err());
    }

    #[test]
    fn the_live_server_is_loopback_only() {
        let live = |addr: &str| RecorderConfig {
            foxglove_live: Some(addr.into()),
            ..Default::default()
        };
        for bad in ["0.0.0.0:8765", "192.168.1.5:8765", "localhost", "127.0.0.1"] {
            match live(bad).validate() {
                Err(RecorderError::Config { field, .. }) => assert_eq!(field, "foxglove_live"),
                other => panic!("{bad}: {other:?}"),
            }
        }
        let off = RecorderConfig {
            foxglove: false,
            ..live("127.0.0.1:8765")
        };
        assert!(off.validate().is_err());
        let r = live("127.0.0.1:8765").validate();
        assert_eq!(r.is_ok(), cfg!(feature = "live"), "{r:?}");
        assert_eq!(
            live("[::1]:8765").validate().is_ok(),
            cfg!(feature = "live")
        );
    }

    #[test]
    fn invalid_fields_are_named() {
        let cases: [(&str, RecorderConfig); 6] = [
            (
                "zstd_level",
                RecorderConfig {
                    zstd_level: 40,
                    ..Default::default()
                },
            ),
            (
                "chunk_size_bytes",
                RecorderConfig {
                    chunk_size_bytes: 0,
                    ..Default::default()
                },
            ),
            (
                "flush_interval_s",
                RecorderConfig {
                    flush_interval_s: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "hold_for_pose_ms",
                RecorderConfig {
                    hold_for_pose_ms: -1.0,
                    ..Default::default()
                },
            ),
            (
                "split_duration_s",
                RecorderConfig {
                    split_duration_s: Some(-1.0),
                    ..Default::default()
                },
            ),
            (
                "base_name",
                RecorderConfig {
                    base_name: "../x".into(),
                    ..Default::default()
                },
            ),
        ];
        for (field, c) in cases {
            match c.validate() {
                Err(RecorderError::Config { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
