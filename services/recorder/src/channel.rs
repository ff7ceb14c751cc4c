//! Raw-fidelity channels: one MCAP channel per topic, carrying the exact bytes of the
//! `repr(C)` header and elements, with the layout in the schema and channel metadata.

use crate::RecorderError;
use core::mem::{align_of, size_of, size_of_val};
use egoradar_types::topics::{service_name, visit_topic, Topic, TopicVisitor};
use std::collections::BTreeMap;

/// Message and schema encoding of raw channels (a custom, profile-free encoding).
pub const RAW_ENCODING: &str = "egoradar.raw";

/// Native byte order, recorded so a reader on another machine can tell.
pub const BYTE_ORDER: &str = if cfg!(target_endian = "little") {
    "little"
} else {
    "big"
};

/// Everything the recorder needs to know about one topic's channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    /// MCAP topic: the iceoryx2 service name with a leading slash, `/egoradar/<sensor>/<topic>`.
    pub topic: String,
    pub header_type: String,
    pub header_size: usize,
    pub header_align: usize,
    pub element_type: String,
    pub element_size: usize,
    pub element_align: usize,
    /// The `vN` of the header type name (0 if it has none).
    pub layout_version: u32,
}

impl ChannelSpec {
    /// The spec of topic `T` published by `sensor`.
    pub fn for_topic<T: Topic>(sensor: &str) -> Self {
        let header_type = T::header_type_name();
        Self {
            topic: format!("/{}", service_name(sensor, T::NAME)),
            header_type: header_type.to_owned(),
            header_size: size_of::<T::Header>(),
            header_align: align_of::<T::Header>(),
            element_type: T::element_type_name().to_owned(),
            element_size: size_of::<T::Element>(),
            element_align: align_of::<T::Element>(),
            layout_version: layout_version(header_type),
        }
    }

    /// The spec of a topic named at run time (e.g. from the launch file); `None` if unknown.
    pub fn for_topic_name(sensor: &str, topic: &str) -> Option<Self> {
        struct Spec<'a>(&'a str);
        impl TopicVisitor for Spec<'_> {
            type Output = ChannelSpec;
            fn visit<T: Topic>(self) -> ChannelSpec {
                ChannelSpec::for_topic::<T>(self.0)
            }
        }
        visit_topic(topic, Spec(sensor))
    }

    /// Rebuild a spec from a recorded channel's topic and metadata (for replay, which
    /// compares it with `for_topic` before it trusts the bytes).
    pub fn from_channel_metadata(
        topic: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, String> {
        let text = |k: &str| {
            metadata
                .get(k)
                .cloned()
                .ok_or_else(|| format!("channel metadata lacks `{k}`"))
        };
        let num = |k: &str| -> Result<usize, String> {
            text(k)?
                .parse()
                .map_err(|_| format!("channel metadata `{k}` is not a number"))
        };
        Ok(Self {
            topic: topic.to_owned(),
            header_type: text("header_type")?,
            header_size: num("header_size")?,
            header_align: num("header_align")?,
            element_type: text("element_type")?,
            element_size: num("element_size")?,
            element_align: num("element_align")?,
            layout_version: num("layout_version")?
                .try_into()
                .map_err(|_| "layout_version out of range".to_string())?,
        })
    }

    /// Whether this (recorded) channel's messages read as this build's topic `T`: the same
    /// type names, with their layout versions, and sizes. The error says what differs.
    pub fn check_readable_as<T: Topic>(&self) -> Result<(), String> {
        self.check_same_layout(&Self::for_topic::<T>("any"))
    }

    /// Whether this (recorded) channel's messages have the layout of `ours`: the same type
    /// names, with their layout versions, and sizes. The error says what differs.
    pub fn check_same_layout(&self, ours: &Self) -> Result<(), String> {
        let layout = |s: &Self| {
            (
                s.header_type.clone(),
                s.header_size,
                s.element_type.clone(),
                s.element_size,
            )
        };
        if layout(self) == layout(ours) {
            return Ok(());
        }
        Err(format!(
            "{}: recorded as {}({} B)+{}({} B), this build has {}({} B)+{}({} B)",
            self.topic,
            self.header_type,
            self.header_size,
            self.element_type,
            self.element_size,
            ours.header_type,
            ours.header_size,
            ours.element_type,
            ours.element_size
        ))
    }

    /// `<header type>+<element type>`, e.g. `egoradar.CubeHeader.v1+egoradar.ComplexI16.v1`.
    pub fn schema_name(&self) -> String {
        format!("{}+{}", self.header_type, self.element_type)
    }

    /// The schema data: a small JSON text describing the layout.
    pub fn schema_json(&self) -> String {
        format!(
            concat!(
                "{{\"encoding\":\"{enc}\",\"byte_order\":\"{bo}\",",
                "\"header\":{{\"type\":\"{ht}\",\"size\":{hs},\"align\":{ha}}},",
                "\"element\":{{\"type\":\"{et}\",\"size\":{es},\"align\":{ea}}},",
                "\"layout_version\":{lv},",
                "\"message\":\"header bytes, then (len - header.size) / element.size elements; ",
                "the header starts with StreamHeader {{seq: u64, stamp_ns: u64, capture_ns: u64, flags: u32, count: u32}}\"}}"
            ),
            enc = RAW_ENCODING,
            bo = BYTE_ORDER,
            ht = json_escape(&self.header_type),
            hs = self.header_size,
            ha = self.header_align,
            et = json_escape(&self.element_type),
            es = self.element_size,
            ea = self.element_align,
            lv = self.layout_version,
        )
    }

    /// The MCAP channel metadata.
    pub fn channel_metadata(&self) -> BTreeMap<String, String> {
        [
            ("header_type", self.header_type.clone()),
            ("header_size", self.header_size.to_string()),
            ("header_align", self.header_align.to_string()),
            ("element_type", self.element_type.clone()),
            ("element_size", self.element_size.to_string()),
            ("element_align", self.element_align.to_string()),
            ("layout_version", self.layout_version.to_string()),
            ("byte_order", BYTE_ORDER.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// Check a message's sizes against this layout.
    pub(crate) fn check_message(&self, header: &[u8], elements: &[u8]) -> Result<(), String> {
        if header.len() != self.header_size {
            return Err(format!(
                "header is {} bytes, {} is {}",
                header.len(),
                self.header_type,
                self.header_size
            ));
        }
        if self.element_size == 0 || !elements.len().is_multiple_of(self.element_size) {
            return Err(format!(
                "{} element bytes are not a whole number of {} ({} bytes)",
                elements.len(),
                self.element_type,
                self.element_size
            ));
        }
        Ok(())
    }
}

/// The number after the last `.v` of a type name, 0 if none.
fn layout_version(type_name: &str) -> u32 {
    type_name
        .rsplit_once(".v")
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0)
}

fn json_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out
}

/// Types whose layout has no padding bytes, by type name and size. Each entry is checked
/// field by field against the Rust definition in this module's tests; a new message type
/// must be added here (and to that test) before its bytes can be recorded.
const PADDING_FREE: &[(&str, usize)] = &[
    ("egoradar.StreamHeader.v2", 32),
    ("egoradar.CubeHeader.v2", 72),
    ("egoradar.ComplexI16.v1", 4),
    ("egoradar.ConfigHeader.v2", 40),
    ("egoradar.RangeAzimuthHeader.v2", 56),
    ("egoradar.RangeDopplerHeader.v2", 56),
    ("egoradar.Detection.v1", 48),
    ("egoradar.DetectionsHeader.v2", 40),
    ("egoradar.Track.v1", 104),
    ("egoradar.TracksHeader.v3", 56),
    ("egoradar.OdometryStep.v1", 152),
    ("egoradar.OdometryHeader.v2", 32),
    ("egoradar.DescriptorHeader.v2", 40),
    ("egoradar.LoopClosure.v1", 136),
    ("egoradar.LoopClosureHeader.v2", 32),
    ("egoradar.PoseStamped.v1", 104),
    ("egoradar.TrajectoryHeader.v2", 40),
    ("egoradar.GroundTruthPose.v1", 64),
    ("egoradar.GroundTruthHeader.v2", 32),
    ("egoradar.HealthCounter.v1", 40),
    ("egoradar.HealthHeader.v2", 80),
    ("u8", 1),
    ("i8", 1),
    ("u16", 2),
    ("i16", 2),
    ("u32", 4),
    ("i32", 4),
    ("f32", 4),
    ("u64", 8),
    ("i64", 8),
    ("f64", 8),
];

fn verified_bytes<'a, V: Copy>(
    values: &'a [V],
    type_name: &str,
) -> Result<&'a [u8], RecorderError> {
    if !PADDING_FREE.contains(&(type_name, size_of::<V>())) {
        return Err(RecorderError::UnverifiedLayout {
            type_name: type_name.to_owned(),
            size: size_of::<V>(),
        });
    }
    // SAFETY: `V` is a `repr(C)` `ZeroCopySend` type whose name and size are in
    // `PADDING_FREE`: its fields tile it with no padding (checked by `layouts_are_padding_free`)
    // and every field is an integer, float or array of them, so every byte is initialised and
    // any byte value is a valid `u8`. `ZeroCopySend`'s (unsafe) contract is that one type name
    // means one layout, so the name identifies the checked type. The slice borrows `values`, so
    // it cannot outlive them, and `size_of_val` is exactly the length of that memory.
    Ok(unsafe { core::slice::from_raw_parts(values.as_ptr().cast::<u8>(), size_of_val(values)) })
}

/// Copy values of a padding-free type back out of bytes (the inverse of `verified_bytes`); the
/// bytes need not be aligned. Refuses types not in `PADDING_FREE` and lengths that are not a
/// whole number of values.
fn values_from_bytes<V: Copy>(bytes: &[u8], type_name: &str) -> Result<Vec<V>, String> {
    let size = size_of::<V>();
    if size == 0 || !PADDING_FREE.contains(&(type_name, size)) {
        return Err(format!(
            "type `{type_name}` ({size} bytes) has no verified padding-free layout"
        ));
    }
    if !bytes.len().is_multiple_of(size) {
        return Err(format!(
            "{} bytes are not a whole number of {type_name} ({size} bytes)",
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(size)
        // SAFETY: `V` is a type of `PADDING_FREE` (by its `ZeroCopySend` name and size, as in
        // `verified_bytes`): only integers, floats and arrays of them, so every bit pattern is
        // a valid `V`. Each chunk holds exactly `size_of::<V>()` readable bytes, and
        // `read_unaligned` has no alignment requirement.
        .map(|c| unsafe { core::ptr::read_unaligned(c.as_ptr().cast::<V>()) })
        .collect())
}

/// Decode one raw message of topic `T` (header bytes, element bytes) back into its values.
pub fn decode_message<T: Topic>(
    header: &[u8],
    elements: &[u8],
) -> Result<(T::Header, Vec<T::Element>), String> {
    if header.len() != size_of::<T::Header>() {
        return Err(format!(
            "header is {} bytes, {} is {}",
            header.len(),
            T::header_type_name(),
            size_of::<T::Header>()
        ));
    }
    let h = values_from_bytes::<T::Header>(header, T::header_type_name())?;
    let e = values_from_bytes::<T::Element>(elements, T::element_type_name())?;
    Ok((h[0], e))
}

/// Decode one recorded raw message body (the header's bytes, then the elements') of topic
/// `T`.
pub fn decode_message_body<T: Topic>(body: &[u8]) -> Result<(T::Header, Vec<T::Element>), String> {
    let h = size_of::<T::Header>();
    if body.len() < h {
        return Err(format!(
            "{} bytes do not hold a {} header ({h} bytes)",
            body.len(),
            T::header_type_name()
        ));
    }
    let (header, elements) = body.split_at(h);
    decode_message::<T>(header, elements)
}

/// The exact bytes of a topic's header.
pub fn header_bytes<T: Topic>(header: &T::Header) -> Result<&[u8], RecorderError> {
    verified_bytes(core::slice::from_ref(header), T::header_type_name())
}

/// The exact bytes of a topic's element slice.
pub fn element_bytes<T: Topic>(elements: &[T::Element]) -> Result<&[u8], RecorderError> {
    verified_bytes(elements, T::element_type_name())
}

/// Header bytes followed by element bytes, as one owned message body.
pub fn message_bytes<T: Topic>(
    header: &T::Header,
    elements: &[T::Element],
) -> Result<Vec<u8>, RecorderError> {
    let (h, e) = (header_bytes::<T>(header)?, element_bytes::<T>(elements)?);
    let mut out = Vec::with_capacity(h.len() + e.len());
    out.extend_from_slice(h);
    out.extend_from_slice(e);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::offset_of;
    use egoradar_types::msg::*;
    use egoradar_types::topics::{self, ALL_TOPICS};
    use iceoryx2::prelude::ZeroCopySend;

    /// Fields in declaration order must tile the struct: each starts where the previous ends
    /// and the last ends at `size_of`. A field added to the type but not listed here makes the
    /// sum fall short, so the test fails rather than passing silently.
    macro_rules! assert_tiles {
        ($t:ty { $($f:ident),* $(,)? }) => {{
            let v = <$t>::default();
            let mut end = 0usize;
            $(
                assert_eq!(offset_of!($t, $f), end, "{}: padding before `{}`", stringify!($t), stringify!($f));
                end += size_of_val(&v.$f);
            )*
            assert_eq!(end, size_of::<$t>(), "{}: padding at the end or unlisted fields", stringify!($t));
            // SAFETY: returns the derive's literal name.
            let name = unsafe { <$t as ZeroCopySend>::type_name() };
            assert!(PADDING_FREE.contains(&(name, size_of::<$t>())), "{name} missing from PADDING_FREE");
        }};
    }

    #[test]
    fn layouts_are_padding_free() {
        // Nested `stream` fields are StreamHeader, itself checked first.
        assert_tiles!(StreamHeader {
            seq,
            stamp_ns,
            capture_ns,
            flags,
            count
        });
        assert_tiles!(CubeHeader {
            stream,
            config_id,
            n_samples,
            n_loops,
            n_tx,
            n_rx,
            sample_format,
            lost_samples,
            saturated_samples,
            _reserved
        });
        assert_tiles!(ComplexI16 { re, im });
        assert_tiles!(ConfigHeader { stream, config_id });
        assert_tiles!(RangeAzimuthHeader {
            stream,
            n_range,
            n_azimuth,
            range_bin_m,
            azimuth_grid,
            azimuth_first,
            azimuth_step
        });
        assert_tiles!(RangeDopplerHeader {
            stream,
            n_range,
            n_doppler,
            range_bin_m,
            doppler_bin_mps,
            doppler_first_mps,
            n_channels
        });
        assert_tiles!(Detection {
            range_m,
            azimuth_rad,
            elevation_rad,
            radial_velocity_mps,
            x_m,
            y_m,
            z_m,
            power_db,
            snr_db,
            range_bin,
            doppler_bin,
            azimuth_bin
        });
        assert_tiles!(DetectionsHeader {
            stream,
            candidates,
            _reserved
        });
        assert_tiles!(Track {
            id,
            state,
            hits,
            misses,
            x_m,
            y_m,
            vx_mps,
            vy_mps,
            covariance,
            power_db,
            _reserved
        });
        assert_tiles!(TracksHeader {
            stream,
            turn_rad,
            turn_since_stamp_ns,
            turn_support,
            _reserved
        });
        assert_tiles!(OdometryStep {
            from_stamp_ns,
            to_stamp_ns,
            dx_m,
            dy_m,
            dyaw_rad,
            covariance,
            x_m,
            y_m,
            yaw_rad,
            points_used,
            method,
            residual
        });
        assert_tiles!(OdometryHeader { stream });
        assert_tiles!(DescriptorHeader {
            stream,
            kind,
            _reserved
        });
        assert_tiles!(LoopClosure {
            from_seq,
            to_seq,
            from_stamp_ns,
            to_stamp_ns,
            dx_m,
            dy_m,
            dyaw_rad,
            covariance,
            score
        });
        assert_tiles!(LoopClosureHeader { stream });
        assert_tiles!(PoseStamped {
            stamp_ns,
            x_m,
            y_m,
            yaw_rad,
            covariance
        });
        assert_tiles!(TrajectoryHeader {
            stream,
            frame,
            first_index
        });
        assert_tiles!(GroundTruthPose {
            stamp_ns,
            x_m,
            y_m,
            z_m,
            yaw_rad,
            vx_mps,
            vy_mps,
            yaw_rate_rps
        });
        assert_tiles!(GroundTruthHeader { stream });
        assert_tiles!(HealthCounter { name, value });
        assert_tiles!(HealthHeader {
            stream,
            process,
            pid,
            _reserved,
            rss_private_bytes
        });
    }

    struct CanTakeBytes;
    impl TopicVisitor for CanTakeBytes {
        type Output = Result<(), RecorderError>;
        fn visit<T: Topic>(self) -> Self::Output {
            let h = T::Header::default();
            let e = [T::Element::default(); 3];
            assert_eq!(header_bytes::<T>(&h)?.len(), size_of::<T::Header>());
            assert_eq!(element_bytes::<T>(&e)?.len(), 3 * size_of::<T::Element>());
            Ok(())
        }
    }

    #[test]
    fn every_topic_can_be_recorded() {
        for &t in ALL_TOPICS {
            visit_topic(t, CanTakeBytes)
                .unwrap()
                .unwrap_or_else(|e| panic!("{t}: {e}"));
            assert!(ChannelSpec::for_topic_name("radar0", t).is_some());
        }
        assert!(ChannelSpec::for_topic_name("radar0", "nope").is_none());
    }

    #[test]
    fn bytes_are_exact() {
        let mut h = CubeHeader::default();
        h.stream.seq = 0x0102_0304_0506_0708;
        h.n_rx = 4;
        let e = [ComplexI16::new(1, -2), ComplexI16::new(0x1234, 7)];
        let b = message_bytes::<topics::Cube>(&h, &e).unwrap();
        let hs = size_of::<CubeHeader>();
        assert_eq!(b.len(), hs + 8);
        assert_eq!(&b[0..8], &h.stream.seq.to_ne_bytes());
        assert_eq!(&b[offset_of!(CubeHeader, n_rx)..][..4], &4u32.to_ne_bytes());
        assert_eq!(&b[hs..hs + 2], &1i16.to_ne_bytes());
        assert_eq!(&b[hs + 2..hs + 4], &(-2i16).to_ne_bytes());
        assert_eq!(&b[hs + 4..hs + 6], &0x1234i16.to_ne_bytes());
    }

    #[test]
    fn decode_inverts_the_bytes() {
        let mut h = DetectionsHeader::default();
        h.stream.seq = 7;
        h.stream.count = 2;
        let e = [
            Detection {
                range_m: 5.0,
                azimuth_rad: 0.3,
                ..Default::default()
            },
            Detection {
                snr_db: f32::INFINITY,
                ..Default::default()
            },
        ];
        let b = message_bytes::<topics::Detections>(&h, &e).unwrap();
        // Unaligned on purpose: the reader hands out bytes at any offset.
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&b);
        let hs = size_of::<DetectionsHeader>();
        let (h2, e2) =
            decode_message::<topics::Detections>(&shifted[1..hs + 1], &shifted[hs + 1..]).unwrap();
        assert_eq!(h2, h);
        assert_eq!(e2, e);
        assert!(decode_message::<topics::Detections>(&b[..hs - 1], &b[hs..]).is_err());
        assert!(decode_message::<topics::Detections>(&b[..hs], &b[hs..hs + 8]).is_err());
        // A whole recorded body, split at the header.
        let (h3, e3) = decode_message_body::<topics::Detections>(&shifted[1..]).unwrap();
        assert_eq!((h3, e3.as_slice()), (h, &e[..]));
        assert!(decode_message_body::<topics::Detections>(&b[..20]).is_err());
    }

    #[test]
    fn a_channel_reads_as_its_own_topic_and_no_other_layout() {
        let recorded = ChannelSpec::for_topic::<topics::Detections>("radar0");
        assert_eq!(recorded.check_readable_as::<topics::Detections>(), Ok(()));
        let err = recorded.check_readable_as::<topics::Tracks>().unwrap_err();
        assert!(
            err.contains("recorded as egoradar.DetectionsHeader"),
            "{err}"
        );
        let mut older = recorded.clone();
        older.element_type = older.element_type.replace(".v", ".v0");
        assert!(older.check_readable_as::<topics::Detections>().is_err());
        let mut bigger = recorded;
        bigger.element_size += 4;
        assert!(bigger.check_readable_as::<topics::Detections>().is_err());
    }

    #[test]
    fn spec_of_cube() {
        let s = ChannelSpec::for_topic::<topics::Cube>("radar0");
        assert_eq!(s.topic, "/egoradar/radar0/cube");
        assert_eq!(
            s.schema_name(),
            "egoradar.CubeHeader.v2+egoradar.ComplexI16.v1"
        );
        assert_eq!(
            (
                s.header_size,
                s.header_align,
                s.element_size,
                s.element_align
            ),
            (72, 8, 4, 2)
        );
        assert_eq!(s.layout_version, 2);
        let md = s.channel_metadata();
        assert_eq!(md["header_size"], "72");
        assert_eq!(
            ChannelSpec::from_channel_metadata(&s.topic, &md).unwrap(),
            s
        );
        assert!(s
            .schema_json()
            .contains("\"type\":\"egoradar.CubeHeader.v2\""));
        let cfg = ChannelSpec::for_topic::<topics::RadarConfigTopic>("radar0");
        assert_eq!(cfg.schema_name(), "egoradar.ConfigHeader.v2+u8");
        assert!(s.check_message(&[0; 72], &[0; 6]).is_err());
        assert!(s.check_message(&[0; 71], &[0; 8]).is_err());
        s.check_message(&[0; 72], &[0; 8]).unwrap();
    }
}
