//! Topic names and their message types. A service is `egoradar/<sensor>/<topic>`; its
//! publish-subscribe and event services share that name.

use crate::msg::*;
use core::fmt::Debug;
use iceoryx2::prelude::ZeroCopySend;

/// Delivery policy of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Big, periodic data (cubes, maps): bounded buffers, the oldest is overwritten when a
    /// subscriber falls behind live data; offline runs switch to lossless.
    Stream,
    /// Low-rate state that late joiners need (configuration): history of the last message.
    Latched,
}

/// A topic: its name, header and element types, and how it is delivered.
pub trait Topic: 'static {
    /// The `<topic>` part of the service name.
    const NAME: &'static str;
    const DELIVERY: Delivery;
    type Header: Debug + Copy + Default + ZeroCopySend + HasStream + Send + 'static;
    type Element: Debug + Copy + Default + ZeroCopySend + Send + 'static;
    /// Type name (with layout version) of the header, for MCAP schemas and foreign peers.
    fn header_type_name() -> &'static str {
        // SAFETY: the derive returns a `'static` literal; no invariant is involved.
        unsafe { <Self::Header as ZeroCopySend>::type_name() }
    }
    fn element_type_name() -> &'static str {
        // SAFETY: as above.
        unsafe { <Self::Element as ZeroCopySend>::type_name() }
    }
}

/// `egoradar/<sensor>/<topic>`.
pub fn service_name(sensor: &str, topic: &str) -> String {
    format!("egoradar/{sensor}/{topic}")
}

/// Split a service name back into (sensor, topic).
pub fn parse_service_name(name: &str) -> Option<(&str, &str)> {
    let rest = name.strip_prefix("egoradar/")?;
    let (sensor, topic) = rest.split_once('/')?;
    (!sensor.is_empty() && !topic.is_empty()).then_some((sensor, topic))
}

macro_rules! topic {
    ($marker:ident, $name:literal, $delivery:ident, $header:ty, $element:ty, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Clone, Copy)]
        pub struct $marker;
        impl Topic for $marker {
            const NAME: &'static str = $name;
            const DELIVERY: Delivery = Delivery::$delivery;
            type Header = $header;
            type Element = $element;
        }
    };
}

topic!(
    Cube,
    "cube",
    Stream,
    CubeHeader,
    ComplexI16,
    "Raw ADC cube per frame."
);
topic!(
    RadarConfigTopic,
    "config",
    Latched,
    ConfigHeader,
    u8,
    "Radar configuration TOML."
);
topic!(
    RangeAzimuth,
    "range_azimuth",
    Stream,
    RangeAzimuthHeader,
    f32,
    "P(R, θ) per frame."
);
topic!(
    RangeDoppler,
    "range_doppler",
    Stream,
    RangeDopplerHeader,
    f32,
    "Range-Doppler power per frame, Doppler fftshifted (negative velocity first)."
);
topic!(
    Detections,
    "detections",
    Stream,
    DetectionsHeader,
    Detection,
    "Peaks of P(R, θ)."
);
topic!(
    Keypoints,
    "keypoints",
    Stream,
    DetectionsHeader,
    Detection,
    "OS-CFAR keypoints of the range-Doppler map."
);
topic!(
    Tracks,
    "tracks",
    Stream,
    TracksHeader,
    Track,
    "Confirmed Kalman tracks."
);
topic!(
    Odometry,
    "odometry",
    Stream,
    OdometryHeader,
    OdometryStep,
    "Frame-to-frame SE(2) steps."
);
topic!(
    Descriptor,
    "descriptor",
    Stream,
    DescriptorHeader,
    f32,
    "Per-frame loop-closure descriptor."
);
topic!(
    LoopClosures,
    "loop_closure",
    Stream,
    LoopClosureHeader,
    LoopClosure,
    "Verified loop edges."
);
topic!(
    Trajectory,
    "trajectory",
    Stream,
    TrajectoryHeader,
    PoseStamped,
    "Trajectory in odom or map."
);
topic!(
    GroundTruth,
    "ground_truth",
    Stream,
    GroundTruthHeader,
    GroundTruthPose,
    "Simulated ground truth."
);
topic!(
    Health,
    "health",
    Stream,
    HealthHeader,
    HealthCounter,
    "Process health counters."
);

/// Every topic name, in pipeline order.
pub const ALL_TOPICS: &[&str] = &[
    Cube::NAME,
    RadarConfigTopic::NAME,
    RangeAzimuth::NAME,
    RangeDoppler::NAME,
    Detections::NAME,
    Keypoints::NAME,
    Tracks::NAME,
    Odometry::NAME,
    Descriptor::NAME,
    LoopClosures::NAME,
    Trajectory::NAME,
    GroundTruth::NAME,
    Health::NAME,
];

/// A generic operation over a topic chosen at run time.
pub trait TopicVisitor {
    type Output;
    fn visit<T: Topic>(self) -> Self::Output;
}

/// Run `visitor` with the topic type named `name`; `None` for an unknown name.
pub fn visit_topic<V: TopicVisitor>(name: &str, visitor: V) -> Option<V::Output> {
    Some(match name {
        Cube::NAME => visitor.visit::<Cube>(),
        RadarConfigTopic::NAME => visitor.visit::<RadarConfigTopic>(),
        RangeAzimuth::NAME => visitor.visit::<RangeAzimuth>(),
        RangeDoppler::NAME => visitor.visit::<RangeDoppler>(),
        Detections::NAME => visitor.visit::<Detections>(),
        Keypoints::NAME => visitor.visit::<Keypoints>(),
        Tracks::NAME => visitor.visit::<Tracks>(),
        Odometry::NAME => visitor.visit::<Odometry>(),
        Descriptor::NAME => visitor.visit::<Descriptor>(),
        LoopClosures::NAME => visitor.visit::<LoopClosures>(),
        Trajectory::NAME => visitor.visit::<Trajectory>(),
        GroundTruth::NAME => visitor.visit::<GroundTruth>(),
        Health::NAME => visitor.visit::<Health>(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct NameOf;
    impl TopicVisitor for NameOf {
        type Output = &'static str;
        fn visit<T: Topic>(self) -> &'static str {
            T::NAME
        }
    }

    #[test]
    fn every_listed_topic_dispatches_to_itself() {
        for &t in ALL_TOPICS {
            assert_eq!(visit_topic(t, NameOf), Some(t));
        }
        assert_eq!(visit_topic("nope", NameOf), None);
    }

    #[test]
    fn service_names_round_trip() {
        let s = service_name("radar0", Cube::NAME);
        assert_eq!(s, "egoradar/radar0/cube");
        assert_eq!(parse_service_name(&s), Some(("radar0", "cube")));
        assert_eq!(parse_service_name("other/radar0/cube"), None);
        assert_eq!(Cube::header_type_name(), "egoradar.CubeHeader.v2");
    }
}
