//! What a bridged message says about itself: key expression, encoding and the attachment that
//! frames the payload. Type names and sizes come from the Rust types (their `ZeroCopySend`
//! type names carry the layout version), never from literals here.

use crate::BridgeError;
use egoradar_types::topics::Topic;
use std::fmt;

/// The Zenoh encoding every bridged message has, before `;<header type>;<element type>`.
pub const ENCODING_PREFIX: &str = "application/octet-stream";

/// The byte order of the payload: the machine's (the types are `repr(C)`, sent as they lie in
/// memory).
const BYTE_ORDER: &str = if cfg!(target_endian = "little") {
    "little"
} else {
    "big"
};

/// A topic's message layout: its name, header and element types (with version) and sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub topic: &'static str,
    pub header_type: &'static str,
    pub header_size: usize,
    pub element_type: &'static str,
    pub element_size: usize,
}

impl Layout {
    pub fn of<T: Topic>() -> Self {
        Self {
            topic: T::NAME,
            header_type: T::header_type_name(),
            header_size: size_of::<T::Header>(),
            element_type: T::element_type_name(),
            element_size: size_of::<T::Element>(),
        }
    }

    /// `application/octet-stream;egoradar.TrajectoryHeader.v2;egoradar.PoseStamped.v1`.
    pub fn encoding(&self) -> String {
        format!(
            "{ENCODING_PREFIX};{};{}",
            self.header_type, self.element_type
        )
    }

    /// The framing of one message of this layout with `count` elements.
    pub fn framing(&self, count: usize) -> Framing {
        Framing {
            header_type: self.header_type.to_string(),
            header_size: self.header_size,
            element_type: self.element_type.to_string(),
            element_size: self.element_size,
            count,
            byte_order: BYTE_ORDER.to_string(),
        }
    }
}

/// The attachment of one bridged message: how to split its payload and what the parts are.
/// Written as `header=egoradar.TrajectoryHeader.v2;header_size=40;element=egoradar.PoseStamped.v1;element_size=104;count=1;byte_order=little`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Framing {
    pub header_type: String,
    pub header_size: usize,
    pub element_type: String,
    pub element_size: usize,
    pub count: usize,
    pub byte_order: String,
}

impl fmt::Display for Framing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "header={};header_size={};element={};element_size={};count={};byte_order={}",
            self.header_type,
            self.header_size,
            self.element_type,
            self.element_size,
            self.count,
            self.byte_order
        )
    }
}

impl Framing {
    /// Parse an attachment. Unknown keys are ignored (a later version may add some); a missing
    /// or malformed one is an error naming it.
    pub fn parse(text: &str) -> Result<Self, BridgeError> {
        let mut fields = std::collections::HashMap::new();
        for part in text.split(';').filter(|p| !p.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| {
                BridgeError::Layout(format!("attachment: `{part}` is not key=value"))
            })?;
            fields.insert(k.trim(), v.trim());
        }
        let text_of = |key: &str| {
            fields
                .get(key)
                .map(|v| v.to_string())
                .ok_or_else(|| BridgeError::Layout(format!("attachment: no `{key}`")))
        };
        let number = |key: &str| -> Result<usize, BridgeError> {
            text_of(key)?
                .parse()
                .map_err(|e| BridgeError::Layout(format!("attachment: `{key}`: {e}")))
        };
        Ok(Self {
            header_type: text_of("header")?,
            header_size: number("header_size")?,
            element_type: text_of("element")?,
            element_size: number("element_size")?,
            count: number("count")?,
            byte_order: text_of("byte_order")?,
        })
    }

    /// The payload size this framing describes.
    pub fn payload_size(&self) -> Option<usize> {
        self.element_size
            .checked_mul(self.count)?
            .checked_add(self.header_size)
    }

    /// Refuse a payload of `len` bytes that is not exactly header + count elements.
    pub fn check(&self, len: usize) -> Result<(), BridgeError> {
        match self.payload_size() {
            Some(n) if n == len => Ok(()),
            _ => Err(BridgeError::Layout(format!(
                "payload of {len} bytes, but {} is {} bytes plus {} × {} of {} bytes",
                self.header_type,
                self.header_size,
                self.count,
                self.element_type,
                self.element_size
            ))),
        }
    }

    /// Split a payload into its header and element bytes.
    pub fn split<'a>(&self, payload: &'a [u8]) -> Result<(&'a [u8], &'a [u8]), BridgeError> {
        self.check(payload.len())?;
        Ok(payload.split_at(self.header_size))
    }

    /// Refuse a framing that is not `layout`'s (another type, version, size or byte order).
    pub fn expect(&self, layout: &Layout) -> Result<(), BridgeError> {
        let want = layout.framing(self.count);
        if *self != want {
            return Err(BridgeError::Layout(format!(
                "the message is `{self}`, this reader knows `{want}`"
            )));
        }
        Ok(())
    }
}

/// `egoradar/<sensor>/<topic>`, refused if it is not a plain Zenoh key expression (no
/// wildcards or empty chunks: a sensor name is one chunk).
pub fn key_expr(sensor: &str, topic: &str) -> Result<String, BridgeError> {
    for (what, part) in [("sensor", sensor), ("topic", topic)] {
        if part.is_empty() || part.contains(['/', '*', '$', '?', '#']) {
            return Err(BridgeError::config(
                what,
                format!("`{part}` cannot be one chunk of a Zenoh key expression"),
            ));
        }
    }
    let key = egoradar_types::topics::service_name(sensor, topic);
    zenoh::key_expr::KeyExpr::try_from(key.clone())
        .map_err(|e| BridgeError::config("sensor", format!("key expression `{key}`: {e}")))?;
    Ok(key)
}

/// Decode one bridged message of topic `T` from its encoding, attachment and payload: the
/// reader's side, for Rust subscribers and the tests.
pub fn decode<T: Topic>(
    encoding: &str,
    attachment: &str,
    payload: &[u8],
) -> Result<(T::Header, Vec<T::Element>), BridgeError> {
    let layout = Layout::of::<T>();
    if encoding != layout.encoding() {
        return Err(BridgeError::Layout(format!(
            "encoding `{encoding}`, this reader knows `{}`",
            layout.encoding()
        )));
    }
    let framing = Framing::parse(attachment)?;
    framing.expect(&layout)?;
    framing.check(payload.len())?;
    egoradar_recorder::decode_message_body::<T>(payload).map_err(BridgeError::Layout)
}

#[cfg(test)]
mod tests {
    use super::*;
    use egoradar_types::msg::{OdometryHeader, OdometryStep, PoseStamped, TrajectoryHeader};
    use egoradar_types::topics::{Odometry, Trajectory, ALL_TOPICS};

    #[test]
    fn key_expressions_are_the_service_names() {
        assert_eq!(
            key_expr("radar0", "trajectory").unwrap(),
            "egoradar/radar0/trajectory"
        );
        for bad in ["", "a/b", "*", "radar$", "x?y", "#"] {
            let e = key_expr(bad, "trajectory").unwrap_err();
            assert!(e.to_string().starts_with("sensor:"), "{bad}: {e}");
        }
        for t in ALL_TOPICS {
            key_expr("radar0", t).unwrap();
        }
    }

    #[test]
    fn the_encoding_names_both_types_with_their_versions() {
        let l = Layout::of::<Trajectory>();
        assert_eq!(l.header_size, size_of::<TrajectoryHeader>());
        assert_eq!(l.element_size, size_of::<PoseStamped>());
        let enc = l.encoding();
        let parts: Vec<_> = enc.split(';').collect();
        assert_eq!(parts.len(), 3, "{enc}");
        assert_eq!(parts[0], "application/octet-stream");
        assert_eq!(parts[1], Trajectory::header_type_name());
        assert_eq!(parts[2], Trajectory::element_type_name());
        for p in &parts[1..] {
            assert!(p.starts_with("egoradar.") && p.contains(".v"), "{p}");
        }
        // Zenoh keeps it verbatim: a known id and the rest as its schema.
        let z = zenoh::bytes::Encoding::from(enc.as_str());
        assert_eq!(z.to_string(), enc);
    }

    #[test]
    fn an_attachment_round_trips_and_frames_the_payload() {
        let l = Layout::of::<Odometry>();
        let f = l.framing(3);
        let text = f.to_string();
        assert!(text.starts_with(&format!(
            "header={};header_size={};",
            Odometry::header_type_name(),
            size_of::<OdometryHeader>()
        )));
        let back = Framing::parse(&text).unwrap();
        assert_eq!(back, f);
        back.expect(&l).unwrap();
        let n = size_of::<OdometryHeader>() + 3 * size_of::<OdometryStep>();
        assert_eq!(back.payload_size(), Some(n));
        let payload = vec![0u8; n];
        let (h, e) = back.split(&payload).unwrap();
        assert_eq!((h.len(), e.len()), (l.header_size, n - l.header_size));
        assert!(back.split(&payload[1..]).is_err());
        // Unknown keys are tolerated, missing or malformed ones named.
        Framing::parse(&format!("{text};future=1")).unwrap();
        let e = Framing::parse("header=x;header_size=1").unwrap_err();
        assert!(e.to_string().contains("`element`"), "{e}");
        let e = Framing::parse(&text.replace("count=3", "count=three")).unwrap_err();
        assert!(e.to_string().contains("`count`"), "{e}");
        assert!(Framing::parse("nonsense").is_err());
        // A huge count cannot overflow the size check.
        let mut huge = f.clone();
        huge.count = usize::MAX;
        assert!(huge.check(0).is_err());
    }

    #[test]
    fn another_version_or_type_is_refused_by_name() {
        let l = Layout::of::<Trajectory>();
        let mut f = l.framing(1);
        f.element_type = f.element_type.replace(".v", ".v9");
        let e = f.expect(&l).unwrap_err();
        assert!(e.to_string().contains(".v9"), "{e}");
        let payload = vec![0u8; l.header_size + l.element_size];
        let e = decode::<Trajectory>(
            &Layout::of::<Odometry>().encoding(),
            &l.framing(1).to_string(),
            &payload,
        )
        .unwrap_err();
        assert!(e.to_string().contains("encoding"), "{e}");
        let e = decode::<Trajectory>(&l.encoding(), &f.to_string(), &payload).unwrap_err();
        assert!(e.to_string().contains("this reader knows"), "{e}");
        let (h, poses) =
            decode::<Trajectory>(&l.encoding(), &l.framing(1).to_string(), &payload).unwrap();
        assert_eq!(h, TrajectoryHeader::default());
        assert_eq!(poses, [PoseStamped::default()]);
    }
}
