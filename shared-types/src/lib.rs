//! egoradar shared types: zero-copy messages, topic names, radar configuration and presets,
//! planar frames. Every process links this one crate, so every peer agrees on every layout.

pub mod config;
pub mod frames;
pub mod msg;
pub mod topics;

pub use config::{AdcFormat, ConfigError, RadarConfig};
pub use frames::{Se2, TumPose};
