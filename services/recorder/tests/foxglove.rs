//! The Foxglove channels: synthetic messages of every topic are recorded, the file is read
//! back with the mcap crate, and every `/foxglove/...` message is decoded with the protobuf
//! type of its schema (the foxglove crate's types, prost's decoder) and checked for values.

use egoradar_recorder::viz::{VizChannel, POINT_FIELDS, POINT_STRIDE};
use egoradar_recorder::*;
use egoradar_types::msg::*;
use egoradar_types::topics::{self, Topic};
use egoradar_types::RadarConfig;
use foxglove::messages as fg;
use prost::Message;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const S: u64 = 1_000_000_000;

/// One raw message to record.
struct Raw {
    topic: &'static str,
    stamp: u64,
    seq: u64,
    header: Vec<u8>,
    elements: Vec<u8>,
}

fn raw<T: Topic>(mut h: T::Header, e: &[T::Element], stamp: u64, seq: u64) -> Raw {
    let s = h.stream_mut();
    s.seq = seq;
    s.stamp_ns = stamp;
    s.count = e.len() as u32;
    Raw {
        topic: T::NAME,
        stamp,
        seq,
        header: header_bytes::<T>(&h).unwrap().to_vec(),
        elements: element_bytes::<T>(e).unwrap().to_vec(),
    }
}

fn radar() -> RadarConfig {
    let mut r = RadarConfig::preset("wheelchair-79g").unwrap();
    r.mount.x_m = 0.3;
    r.mount.y_m = -0.1;
    r.mount.height_m = 0.7;
    r.mount.yaw_rad = 0.1;
    r
}

fn detection(range: f32, az_deg: f32, v: f32) -> Detection {
    let az = az_deg.to_radians();
    Detection {
        range_m: range,
        azimuth_rad: az,
        radial_velocity_mps: v,
        x_m: range * az.cos(),
        y_m: range * az.sin(),
        z_m: 0.7,
        power_db: -40.0,
        snr_db: 21.5,
        ..Default::default()
    }
}

fn pose(stamp: u64, x: f64, y: f64, yaw: f64) -> PoseStamped {
    PoseStamped {
        stamp_ns: stamp,
        x_m: x,
        y_m: y,
        yaw_rad: yaw,
        ..Default::default()
    }
}

/// The range-azimuth test map: 8 range bins of 0.5 m, 5 azimuth bins from -0.4 rad in steps
/// of 0.2 rad, one strong cell at 3 m (bin 6) and +0.2 rad (bin 3), faint elsewhere.
const MAP_RANGE: usize = 8;
const MAP_AZ: usize = 5;
const PEAK: f32 = 1e-3;
fn range_azimuth_map() -> (RangeAzimuthHeader, Vec<f32>) {
    let h = RangeAzimuthHeader {
        n_range: MAP_RANGE as u32,
        n_azimuth: MAP_AZ as u32,
        range_bin_m: 0.5,
        azimuth_grid: AZIMUTH_GRID_UNIFORM_ANGLE,
        azimuth_first: -0.4,
        azimuth_step: 0.2,
        ..Default::default()
    };
    let mut map = vec![1e-12f32; MAP_RANGE * MAP_AZ];
    map[6 * MAP_AZ + 3] = PEAK;
    map[2 * MAP_AZ] = 1e-5; // 20 dB below the peak, at 1 m, -0.4 rad
    (h, map)
}

/// The range-Doppler test map: 8 range bins of 0.5 m, 6 Doppler bins of 0.25 m/s from
/// -0.75 m/s (zero at column 3), one strong cell at 1 m (bin 2) approaching at 0.5 m/s
/// (column 1), one 20 dB down at 2.5 m (bin 5) receding at 0.25 m/s (column 4).
const RD_RANGE: usize = 8;
const RD_DOPPLER: usize = 6;
fn range_doppler_map() -> (RangeDopplerHeader, Vec<f32>) {
    let h = RangeDopplerHeader {
        n_range: RD_RANGE as u32,
        n_doppler: RD_DOPPLER as u32,
        range_bin_m: 0.5,
        doppler_bin_mps: 0.25,
        doppler_first_mps: -0.75,
        n_channels: 12,
        ..Default::default()
    };
    let mut map = vec![1e-12f32; RD_RANGE * RD_DOPPLER];
    map[2 * RD_DOPPLER + 1] = PEAK;
    map[5 * RD_DOPPLER + 4] = 1e-5;
    (h, map)
}

fn health(stamp: u64, seq: u64, missed: u64) -> Raw {
    let h = HealthHeader {
        process: name32("dsp"),
        pid: 42,
        rss_private_bytes: 10 << 20,
        ..Default::default()
    };
    let e = [
        HealthCounter {
            name: name32("cube.received"),
            value: 10 + seq,
        },
        HealthCounter {
            name: name32("cube.missed"),
            value: missed,
        },
    ];
    raw::<topics::Health>(h, &e, stamp, seq)
}

/// Messages of every topic over three frames, and one malformed range-azimuth and one
/// malformed range-Doppler map.
fn workload() -> Vec<Raw> {
    let mut out = Vec::new();
    let toml = radar().to_toml();
    out.push(raw::<topics::RadarConfigTopic>(
        ConfigHeader {
            config_id: radar().id(),
            ..Default::default()
        },
        toml.as_bytes(),
        0,
        0,
    ));
    out.push(health(1, 0, 0));
    for f in 0..3u64 {
        let t = f * S / 10;
        // Frame 1's cube is saturated: a warning, then an info when it clears.
        let mut cube = CubeHeader::default();
        if f == 1 {
            cube.stream.flags = FLAG_SATURATED;
        }
        out.push(raw::<topics::Cube>(
            cube,
            &[ComplexI16::new(1, 2); 16],
            t,
            f,
        ));
        let (h, map) = range_azimuth_map();
        out.push(raw::<topics::RangeAzimuth>(h, &map, t, f));
        let (h, map) = range_doppler_map();
        out.push(raw::<topics::RangeDoppler>(h, &map, t, f));
        out.push(raw::<topics::Detections>(
            DetectionsHeader::default(),
            &[detection(5.0, 20.0, -0.25), detection(2.0, -30.0, 0.0)],
            t,
            f,
        ));
        out.push(raw::<topics::Keypoints>(
            DetectionsHeader::default(),
            &[detection(4.0, 10.0, 0.1)],
            t,
            f,
        ));
        out.push(raw::<topics::Descriptor>(
            DescriptorHeader::default(),
            &[0.5f32; 32],
            t,
            f,
        ));
        let mut cov = [0f32; 16];
        cov[0] = 0.04; // σx = 0.2 m
        cov[5] = 0.01; // σy = 0.1 m
        out.push(raw::<topics::Tracks>(
            TracksHeader::default(),
            &[Track {
                id: 7,
                state: TRACK_CONFIRMED,
                hits: 5,
                x_m: 3.0,
                y_m: -1.0,
                vx_mps: -0.5,
                covariance: cov,
                ..Default::default()
            }],
            t,
            f,
        ));
        out.push(raw::<topics::GroundTruth>(
            GroundTruthHeader::default(),
            &[GroundTruthPose {
                stamp_ns: t,
                x_m: 0.03 * f as f64,
                yaw_rad: 0.01 * f as f64,
                ..Default::default()
            }],
            t,
            f,
        ));
        // The odometry of frame 2 is flagged: the constant-velocity fallback.
        let mut oh = OdometryHeader::default();
        if f == 2 {
            oh.stream.flags = FLAG_INVALID | FLAG_FALLBACK;
        }
        out.push(raw::<topics::Odometry>(
            oh,
            &[OdometryStep {
                from_stamp_ns: t.saturating_sub(S / 10),
                to_stamp_ns: t,
                dx_m: 0.03,
                ..Default::default()
            }],
            t,
            f,
        ));
        let th = TrajectoryHeader {
            frame: FRAME_ODOM,
            first_index: f as u32,
            ..Default::default()
        };
        out.push(raw::<topics::Trajectory>(
            th,
            &[pose(t, 0.03 * f as f64, 0.0, 0.3 * f as f64)],
            t,
            f,
        ));
    }
    // Loop closure at frame 2: the map pose of frame 2 differs from its odom pose.
    out.push(raw::<topics::LoopClosures>(
        LoopClosureHeader::default(),
        &[LoopClosure {
            from_seq: 0,
            to_seq: 2,
            from_stamp_ns: 0,
            to_stamp_ns: 2 * S / 10,
            dx_m: 0.06,
            score: 0.93,
            ..Default::default()
        }],
        2 * S / 10,
        0,
    ));
    let th = TrajectoryHeader {
        frame: FRAME_MAP,
        first_index: 0,
        ..Default::default()
    };
    out.push(raw::<topics::Trajectory>(
        th,
        &[
            pose(0, 0.0, 0.0, 0.0),
            pose(S / 10, 0.03, 0.0, 0.3),
            pose(2 * S / 10, 1.0, 2.0, 0.5),
        ],
        2 * S / 10,
        3,
    ));
    out.push(health(S, 1, 3));
    // A map whose header promises more cells than it holds: raw recorded, not converted.
    let (mut h, map) = range_azimuth_map();
    h.n_range = 9;
    out.push(raw::<topics::RangeAzimuth>(h, &map, 3 * S / 10, 3));
    // Likewise a range-Doppler map whose header promises a seventh Doppler bin.
    let (mut h, map) = range_doppler_map();
    h.n_doppler = 7;
    out.push(raw::<topics::RangeDoppler>(h, &map, 3 * S / 10, 3));
    out
}

fn record(dir: &Path, cfg: RecorderConfig, msgs: &[Raw]) -> (Vec<PathBuf>, RecorderStats) {
    let mut r = Recorder::create(dir, cfg, BTreeMap::new()).unwrap();
    let mut ids = BTreeMap::new();
    for m in msgs {
        let spec = ChannelSpec::for_topic_name("radar0", m.topic).unwrap();
        let id = r.add_channel(&spec).unwrap();
        ids.insert(m.topic, id);
    }
    for (i, m) in msgs.iter().enumerate() {
        r.write(
            ids[m.topic],
            m.seq,
            m.stamp,
            1_700_000_000 * S + i as u64,
            &m.header,
            &m.elements,
        )
        .unwrap();
    }
    let stats = r.stats();
    (r.finish().unwrap(), stats)
}

/// Every decoded Foxglove message of a file, by topic, in file order.
#[derive(Debug, Default)]
struct Decoded {
    clouds: BTreeMap<String, Vec<fg::PointCloud>>,
    scenes: Vec<fg::SceneUpdate>,
    images: BTreeMap<String, Vec<fg::RawImage>>,
    grids: Vec<fg::Grid>,
    poses: BTreeMap<String, Vec<fg::PoseInFrame>>,
    paths: BTreeMap<String, Vec<fg::PosesInFrame>>,
    transforms: Vec<fg::FrameTransform>,
    logs: Vec<fg::Log>,
    /// (topic, publish_time) of every Foxglove message.
    times: Vec<(String, u64)>,
    /// The `source` metadata of each Foxglove channel, by topic.
    sources: BTreeMap<String, String>,
}

/// The schema must be the FileDescriptorSet of the type it names.
fn check_schema(schema: &mcap::Schema) {
    assert_eq!(schema.encoding, "protobuf", "{}", schema.name);
    let set = prost_types::FileDescriptorSet::decode(&schema.data[..]).unwrap();
    let (package, name) = schema.name.split_once('.').unwrap();
    assert_eq!(package, "foxglove");
    assert!(
        set.file
            .iter()
            .any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == name)),
        "{} is not in its FileDescriptorSet",
        schema.name
    );
}

fn decode_file(path: &Path) -> Decoded {
    let bytes = std::fs::read(path).unwrap();
    let mut d = Decoded::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        if !topic.starts_with("/foxglove/") {
            assert!(topic.starts_with("/egoradar/"), "{topic}");
            continue;
        }
        assert_eq!(m.channel.message_encoding, "protobuf", "{topic}");
        let schema = m.channel.schema.as_ref().expect("a schema");
        check_schema(schema);
        let source = m.channel.metadata.get("source").expect("a source");
        d.sources.insert(topic.clone(), source.clone());
        d.times.push((topic.clone(), m.publish_time));
        let data = &m.data[..];
        // Decode by the schema's name: the type Foxglove will use.
        match schema.name.as_str() {
            "foxglove.PointCloud" => d
                .clouds
                .entry(topic)
                .or_default()
                .push(fg::PointCloud::decode(data).unwrap()),
            "foxglove.SceneUpdate" => d.scenes.push(fg::SceneUpdate::decode(data).unwrap()),
            "foxglove.RawImage" => d
                .images
                .entry(topic)
                .or_default()
                .push(fg::RawImage::decode(data).unwrap()),
            "foxglove.Grid" => d.grids.push(fg::Grid::decode(data).unwrap()),
            "foxglove.PoseInFrame" => d
                .poses
                .entry(topic)
                .or_default()
                .push(fg::PoseInFrame::decode(data).unwrap()),
            "foxglove.PosesInFrame" => d
                .paths
                .entry(topic)
                .or_default()
                .push(fg::PosesInFrame::decode(data).unwrap()),
            "foxglove.FrameTransform" => {
                d.transforms.push(fg::FrameTransform::decode(data).unwrap())
            }
            "foxglove.Log" => d.logs.push(fg::Log::decode(data).unwrap()),
            other => panic!("{topic}: unexpected schema {other}"),
        }
    }
    d
}

fn f32_at(data: &[u8], offset: usize) -> f32 {
    f32::from_le_bytes(data[offset..offset + 4].try_into().unwrap())
}

fn yaw_of(q: &fg::Quaternion) -> f64 {
    assert!(
        q.x.abs() < 1e-12 && q.y.abs() < 1e-12,
        "rotation about z only: {q:?}"
    );
    assert!(
        (q.z * q.z + q.w * q.w - 1.0).abs() < 1e-9,
        "unit quaternion: {q:?}"
    );
    2.0 * q.z.atan2(q.w)
}

fn xy(p: &fg::Pose) -> (f64, f64, f64) {
    let v = p.position.as_ref().unwrap();
    (v.x, v.y, yaw_of(p.orientation.as_ref().unwrap()))
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn every_foxglove_channel_decodes_with_its_schema_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload();
    let (files, stats) = record(dir.path(), RecorderConfig::default(), &sent);
    assert_eq!(files.len(), 1);
    assert_eq!(stats.messages, sent.len() as u64);
    assert_eq!(stats.foxglove_errors, 2, "the malformed maps: {stats:?}");
    let d = decode_file(&files[0]);

    // The raw channels are exactly what was sent, Foxglove channels or not.
    let rep = read_recording(&files[0]).unwrap();
    assert!(rep.complete);
    let raw: Vec<&RecordedMessage> = rep
        .messages
        .iter()
        .filter(|m| m.topic.starts_with("/egoradar/"))
        .collect();
    assert_eq!(raw.len(), sent.len());
    for (g, s) in raw.iter().zip(&sent) {
        assert_eq!(g.topic, format!("/egoradar/radar0/{}", s.topic));
        assert_eq!(g.data, [&s.header[..], &s.elements[..]].concat());
    }
    assert_eq!(
        rep.messages.len() - raw.len(),
        stats.foxglove_messages as usize
    );

    // Every channel kind appears, on its topic, with the documented frame ids.
    let topics: std::collections::BTreeSet<&str> =
        d.times.iter().map(|(t, _)| t.as_str()).collect();
    for c in VizChannel::ALL {
        assert!(
            topics.contains(c.topic("radar0").as_str()),
            "{} missing: {topics:?}",
            c.topic("radar0")
        );
    }

    // Detections: the 5 m / 20° detection at x = 5 cos 20°, y = 5 sin 20° in base_link.
    let clouds = &d.clouds["/foxglove/radar0/detections"];
    assert_eq!(clouds.len(), 3);
    let c = &clouds[0];
    assert_eq!(c.frame_id, "base_link");
    assert_eq!(c.point_stride as usize, POINT_STRIDE);
    let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, POINT_FIELDS);
    for f in &c.fields {
        assert_eq!(
            f.r#type,
            fg::packed_element_field::NumericType::Float32 as i32
        );
    }
    assert_eq!(c.data.len(), 2 * POINT_STRIDE);
    let off = |name: &str| c.fields.iter().find(|f| f.name == name).unwrap().offset as usize;
    assert!(close(
        f32_at(&c.data, off("x")) as f64,
        5.0 * 20f64.to_radians().cos(),
        1e-5
    ));
    assert!(close(
        f32_at(&c.data, off("y")) as f64,
        5.0 * 20f64.to_radians().sin(),
        1e-5
    ));
    assert!(close(f32_at(&c.data, off("range")) as f64, 5.0, 1e-6));
    assert!(close(
        f32_at(&c.data, off("radial_velocity")) as f64,
        -0.25,
        1e-6
    ));
    assert!(close(
        f32_at(&c.data, POINT_STRIDE + off("y")) as f64,
        2.0 * (-30f64).to_radians().sin(),
        1e-5
    ));
    assert_eq!(c.timestamp.unwrap().sec(), 0);
    assert_eq!(clouds[1].timestamp.unwrap().nsec(), 100_000_000);
    let k = &d.clouds["/foxglove/radar0/keypoints"][0];
    assert!(close(
        f32_at(&k.data, 0) as f64,
        4.0 * 10f64.to_radians().cos(),
        1e-5
    ));

    // Tracks: one entity per track, replacing the previous update.
    assert_eq!(d.scenes.len(), 3);
    let s = &d.scenes[0];
    assert_eq!(s.deletions.len(), 1);
    assert_eq!(
        s.deletions[0].r#type,
        fg::scene_entity_deletion::Type::All as i32
    );
    assert_eq!(s.entities.len(), 1);
    let e = &s.entities[0];
    assert_eq!(
        (e.id.as_str(), e.frame_id.as_str()),
        ("track/7", "base_link")
    );
    let cyl = &e.cylinders[0];
    let (x, y, _) = xy(cyl.pose.as_ref().unwrap());
    assert!(close(x, 3.0, 1e-6) && close(y, -1.0, 1e-6));
    let size = cyl.size.as_ref().unwrap();
    // 2σ ellipse: diameters 4σ along x (σ 0.2 m) and y (σ 0.1 m).
    assert!(
        close(size.x, 0.8, 1e-6) && close(size.y, 0.4, 1e-6),
        "{size:?}"
    );
    let arrow = &e.arrows[0];
    assert!(close(arrow.shaft_length, 0.5, 1e-6));
    let (_, _, heading) = xy(arrow.pose.as_ref().unwrap());
    assert!(
        close(heading.abs(), std::f64::consts::PI, 1e-6),
        "moving towards -x: {heading}"
    );
    assert_eq!(e.texts[0].text, "7");
    assert!(e
        .metadata
        .iter()
        .any(|kv| kv.key == "state" && kv.value == "confirmed"));

    // Range-azimuth image: the peak (bin 6 = 3 m, +0.2 rad) is 255 at row 8-1-6, column
    // 5-1-3 (farthest range on top, left of the radar on the left); 20 dB down is 170.
    let images = &d.images["/foxglove/radar0/range_azimuth/image"];
    assert_eq!(images.len(), 3);
    let img = &images[0];
    assert_eq!(
        (img.width, img.height, img.step),
        (MAP_AZ as u32, MAP_RANGE as u32, MAP_AZ as u32)
    );
    assert_eq!(
        (img.encoding.as_str(), img.frame_id.as_str()),
        ("mono8", "radar0")
    );
    let px = |row: usize, col: usize| img.data[row * MAP_AZ + col];
    assert_eq!(px(1, 1), 255);
    assert_eq!(px(MAP_RANGE - 1 - 2, MAP_AZ - 1), 170);
    assert_eq!(px(0, 0), 0);
    let bright = img.data.iter().filter(|&&v| v > 0).count();
    assert_eq!(bright, 2);

    // Range-Doppler image: columns in message order (negative velocity on the left), farthest
    // range on top. The peak (1 m, -0.5 m/s: range bin 2, column 1) is 255 at row 8-1-2; the
    // cell 20 dB down (2.5 m, +0.25 m/s: bin 5, column 4) is 170 at row 8-1-5.
    let rd_topic = "/foxglove/radar0/range_doppler/image";
    assert_eq!(d.sources[rd_topic], "/egoradar/radar0/range_doppler");
    let images = &d.images[rd_topic];
    assert_eq!(images.len(), 3, "the malformed map is not converted");
    let img = &images[0];
    assert_eq!(
        (img.width, img.height, img.step),
        (RD_DOPPLER as u32, RD_RANGE as u32, RD_DOPPLER as u32)
    );
    assert_eq!(
        (img.encoding.as_str(), img.frame_id.as_str()),
        ("mono8", "radar0")
    );
    assert_eq!(img.data.len(), RD_RANGE * RD_DOPPLER);
    let px = |row: usize, col: usize| img.data[row * RD_DOPPLER + col];
    assert_eq!(px(RD_RANGE - 1 - 2, 1), 255);
    assert_eq!(px(RD_RANGE - 1 - 5, 4), 170);
    assert_eq!(img.data.iter().filter(|&&v| v > 0).count(), 2);
    assert_eq!(img.timestamp.unwrap().sec(), 0);
    assert_eq!(images[2].timestamp.unwrap().nsec(), 200_000_000);

    // Range-azimuth grid: the cell at 3 m, +0.2 rad in the radar frame holds the peak in dB;
    // cells beyond the field of view are NaN.
    assert_eq!(d.grids.len(), 3);
    let g = &d.grids[0];
    assert_eq!(g.frame_id, "radar0");
    assert_eq!(g.fields.len(), 1);
    assert_eq!(g.fields[0].name, "power_db");
    assert_eq!(g.cell_stride, 4);
    assert_eq!(g.row_stride, g.column_count * 4);
    let cell = g.cell_size.unwrap();
    assert!(
        close(cell.x, 0.5, 1e-9) && close(cell.y, 0.5, 1e-9),
        "{cell:?}"
    );
    let origin = g.pose.as_ref().unwrap().position.as_ref().unwrap();
    let value_at = |x: f64, y: f64| {
        let i = ((x - origin.x) / cell.x).floor() as usize;
        let j = ((y - origin.y) / cell.y).floor() as usize;
        f32_at(&g.data, j * g.row_stride as usize + i * 4)
    };
    let peak_db = 10.0 * PEAK.log10();
    let v = value_at(3.0 * 0.2f64.cos(), 3.0 * 0.2f64.sin());
    assert!((v - peak_db).abs() < 1e-3, "{v} vs {peak_db}");
    let rows = g.data.len() / g.row_stride as usize;
    assert!(rows * g.column_count as usize <= egoradar_recorder::viz::GRID_MAX_CELLS);
    let nan = (0..g.data.len() / 4)
        .filter(|i| f32_at(&g.data, i * 4).is_nan())
        .count();
    assert!(nan > 0, "cells outside the ±0.5 rad sector are NaN");

    // Trajectory: each odom pose as a PoseInFrame whose quaternion encodes the yaw, and an
    // odom -> base_link transform.
    let odom = &d.poses["/foxglove/radar0/pose/odom"];
    assert_eq!(odom.len(), 3);
    for (f, p) in odom.iter().enumerate() {
        assert_eq!(p.frame_id, "odom");
        let (x, _, yaw) = xy(p.pose.as_ref().unwrap());
        assert!(close(x, 0.03 * f as f64, 1e-12));
        assert!(close(yaw, 0.3 * f as f64, 1e-12), "frame {f}: yaw {yaw}");
        let q = p.pose.as_ref().unwrap().orientation.unwrap();
        assert!(
            close(q.z, (0.15 * f as f64).sin(), 1e-12)
                && close(q.w, (0.15 * f as f64).cos(), 1e-12)
        );
    }
    let tf = |parent: &str, child: &str| -> Vec<&fg::FrameTransform> {
        d.transforms
            .iter()
            .filter(|t| t.parent_frame_id == parent && t.child_frame_id == child)
            .collect()
    };
    let ob = tf("odom", "base_link");
    assert_eq!(ob.len(), 3);
    assert!(close(yaw_of(ob[2].rotation.as_ref().unwrap()), 0.6, 1e-12));
    assert!(close(ob[2].translation.unwrap().x, 0.06, 1e-12));

    // Map: the latest pose, and map -> odom = T_map_base ∘ T_odom_base⁻¹ at the same instant:
    // map (1, 2, 0.5), odom (0.06, 0, 0.6).
    let map = &d.poses["/foxglove/radar0/pose/map"];
    assert_eq!(map.len(), 1);
    assert_eq!(map[0].frame_id, "map");
    let (x, y, yaw) = xy(map[0].pose.as_ref().unwrap());
    assert!(close(x, 1.0, 1e-12) && close(y, 2.0, 1e-12) && close(yaw, 0.5, 1e-12));
    let mo = tf("map", "odom");
    assert_eq!(mo.len(), 1);
    let t = mo[0].translation.unwrap();
    let myaw = yaw_of(mo[0].rotation.as_ref().unwrap());
    // Applying map -> odom to the odom pose gives the map pose.
    let (s_, c_) = myaw.sin_cos();
    let (ox, oy, oyaw) = (0.06, 0.0, 0.6);
    assert!(close(t.x + c_ * ox - s_ * oy, 1.0, 1e-9));
    assert!(close(t.y + s_ * ox + c_ * oy, 2.0, 1e-9));
    assert!(close(myaw + oyaw, 0.5, 1e-9));
    // The map path is sent at once (a full replacement), the odom path on its first pose.
    let mp = &d.paths["/foxglove/radar0/path/map"];
    assert_eq!(mp.len(), 1);
    assert_eq!(mp[0].poses.len(), 3);
    assert_eq!(mp[0].frame_id, "map");
    let op = &d.paths["/foxglove/radar0/path/odom"];
    assert_eq!(op[0].poses.len(), 1);

    // Ground truth in odom, and its path.
    let gt = &d.poses["/foxglove/radar0/ground_truth/pose"];
    assert_eq!(gt.len(), 3);
    assert!(close(xy(gt[2].pose.as_ref().unwrap()).2, 0.02, 1e-12));
    assert!(d.paths.contains_key("/foxglove/radar0/ground_truth/path"));

    // The radar mount from the configuration: base_link -> radar0.
    let mount = tf("base_link", "radar0");
    assert_eq!(mount.len(), 1);
    let m = mount[0].translation.unwrap();
    assert!(close(m.x, 0.3, 1e-12) && close(m.y, -0.1, 1e-12) && close(m.z, 0.7, 1e-12));
    assert!(close(
        yaw_of(mount[0].rotation.as_ref().unwrap()),
        0.1,
        1e-12
    ));

    // Logs: configuration, the flagged odometry step (and the flag change), the loop closure,
    // the health counter that grew, the conversion failure.
    use fg::log::Level;
    let has = |level: Level, name: &str, text: &str| {
        d.logs
            .iter()
            .any(|l| l.level == level as i32 && l.name == name && l.message.contains(text))
    };
    assert!(
        has(Level::Info, "egoradar.config", "wheelchair-79g"),
        "{:#?}",
        d.logs
    );
    assert!(has(Level::Warning, "egoradar.odometry", "invalid+fallback"));
    assert!(has(Level::Warning, "egoradar.odometry", "message 2"));
    assert!(has(
        Level::Info,
        "egoradar.optimiser",
        "loop closure: frame 0"
    ));
    assert!(has(Level::Info, "egoradar.dsp", "reporting 2 counters"));
    assert!(has(
        Level::Warning,
        "egoradar.dsp",
        "cube.missed +3 (total 3)"
    ));
    assert!(has(
        Level::Error,
        "egoradar.recorder.foxglove",
        "/egoradar/radar0/range_azimuth message 3"
    ));
    assert!(has(
        Level::Error,
        "egoradar.recorder.foxglove",
        "/egoradar/radar0/range_doppler message 3"
    ));
    assert!(!d.logs.iter().any(|l| l.message.contains("cube.received")));
    assert!(has(
        Level::Warning,
        "egoradar.cube",
        "message 1 (t = 0.100000000 s) flagged saturated"
    ));
    assert!(has(
        Level::Info,
        "egoradar.cube",
        "flags saturated cleared at message 2"
    ));
    assert!(d.logs.iter().all(|l| l.timestamp.is_some()));

    // Foxglove messages carry the sensor time of their source as publish time.
    let detections_times: Vec<u64> = d
        .times
        .iter()
        .filter(|(t, _)| t == "/foxglove/radar0/detections")
        .map(|(_, p)| *p)
        .collect();
    assert_eq!(detections_times, [0, S / 10, 2 * S / 10]);
}

#[test]
fn foxglove_off_writes_only_the_raw_channels() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload();
    let cfg = RecorderConfig {
        foxglove: false,
        ..Default::default()
    };
    let (files, stats) = record(dir.path(), cfg, &sent);
    assert_eq!((stats.foxglove_messages, stats.foxglove_errors), (0, 0));
    let rep = read_recording(&files[0]).unwrap();
    assert_eq!(rep.messages.len(), sent.len());
    assert!(rep
        .messages
        .iter()
        .all(|m| m.topic.starts_with("/egoradar/")));
}

#[test]
fn every_split_file_has_the_radar_mount() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload();
    let cfg = RecorderConfig {
        split_size_bytes: Some(8 * 1024),
        chunk_size_bytes: 1024,
        ..Default::default()
    };
    let (files, _) = record(dir.path(), cfg, &sent);
    assert!(files.len() >= 3, "{files:?}");
    let mut raw = 0;
    for f in &files {
        let d = decode_file(f);
        let mounts = d
            .transforms
            .iter()
            .filter(|t| t.parent_frame_id == "base_link" && t.child_frame_id == "radar0")
            .count();
        assert_eq!(mounts, 1, "{}", f.display());
        raw += read_recording(f)
            .unwrap()
            .messages
            .iter()
            .filter(|m| m.topic.starts_with("/egoradar/"))
            .count();
    }
    assert_eq!(raw, sent.len(), "rotation loses no raw message");
}

#[test]
fn bad_input_is_counted_never_a_panic() {
    use egoradar_recorder::viz::Converter;
    let mut c = Converter::new("radar0");
    let mut out = Vec::new();
    let (h, map) = range_azimuth_map();
    let good = raw::<topics::RangeAzimuth>(h, &map, 0, 0);
    let (h, map) = range_doppler_map();
    let rd = raw::<topics::RangeDoppler>(h, &map, 0, 0);
    let rd_zero_step = raw::<topics::RangeDoppler>(
        RangeDopplerHeader {
            doppler_bin_mps: 0.0,
            ..h
        },
        &map,
        0,
        0,
    );
    let rd_nan_first = raw::<topics::RangeDoppler>(
        RangeDopplerHeader {
            doppler_first_mps: f32::NAN,
            ..h
        },
        &map,
        0,
        0,
    );
    let rd_huge = raw::<topics::RangeDoppler>(
        RangeDopplerHeader {
            n_range: u32::MAX,
            n_doppler: u32::MAX,
            ..h
        },
        &map,
        0,
        0,
    );
    let cases: Vec<(&str, Vec<u8>, Vec<u8>)> = vec![
        (
            "range_azimuth",
            good.header[..10].to_vec(),
            good.elements.clone(),
        ),
        (
            "range_azimuth",
            good.header.clone(),
            good.elements[..7].to_vec(),
        ),
        ("range_azimuth", good.header.clone(), Vec::new()),
        (
            "range_doppler",
            rd.header[..10].to_vec(),
            rd.elements.clone(),
        ),
        (
            "range_doppler",
            rd.header.clone(),
            rd.elements[..7].to_vec(),
        ),
        ("range_doppler", rd.header.clone(), Vec::new()),
        ("range_doppler", rd_zero_step.header, rd_zero_step.elements),
        ("range_doppler", rd_nan_first.header, rd_nan_first.elements),
        ("range_doppler", rd_huge.header, rd_huge.elements),
        ("detections", vec![0xfe; 32], vec![0xfe; 48 * 3]),
        (
            "config",
            raw::<topics::RadarConfigTopic>(ConfigHeader::default(), b"[not a radar", 0, 0).header,
            b"[not a radar".to_vec(),
        ),
        (
            "config",
            raw::<topics::RadarConfigTopic>(ConfigHeader::default(), &[0xff, 0xfe], 0, 0).header,
            vec![0xff, 0xfe],
        ),
        ("nope", Vec::new(), Vec::new()),
    ];
    for (topic, h, e) in &cases {
        assert!(c.convert(topic, h, e, &mut out).is_err(), "{topic}");
        assert!(out.is_empty(), "nothing half-converted for {topic}");
    }
    // A trajectory in an unknown frame, a NaN pose, a timestamp past 2106.
    let th = TrajectoryHeader {
        frame: 9,
        ..Default::default()
    };
    let m = raw::<topics::Trajectory>(th, &[pose(0, 0.0, 0.0, 0.0)], 0, 0);
    assert!(c
        .convert("trajectory", &m.header, &m.elements, &mut out)
        .is_err());
    let m = raw::<topics::Trajectory>(
        TrajectoryHeader::default(),
        &[pose(0, f64::NAN, 0.0, 0.0)],
        0,
        0,
    );
    assert!(c
        .convert("trajectory", &m.header, &m.elements, &mut out)
        .is_err());
    let m = raw::<topics::Detections>(
        DetectionsHeader::default(),
        &[detection(1.0, 0.0, 0.0)],
        u64::MAX,
        0,
    );
    assert!(c
        .convert("detections", &m.header, &m.elements, &mut out)
        .is_err());
    assert!(out.is_empty());
    // The well-formed range-Doppler map the bad ones were made from does convert.
    c.convert("range_doppler", &rd.header, &rd.elements, &mut out)
        .unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].channel, VizChannel::RangeDopplerImage);
    out.clear();
    // Random bytes of the right sizes for every topic: an answer, never a panic.
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut byte = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x as u8
    };
    for &t in topics::ALL_TOPICS {
        let spec = ChannelSpec::for_topic_name("radar0", t).unwrap();
        for n in [0usize, 1, 5] {
            let h: Vec<u8> = (0..spec.header_size).map(|_| byte()).collect();
            let e: Vec<u8> = (0..n * spec.element_size).map(|_| byte()).collect();
            let _ = c.convert(t, &h, &e, &mut out);
        }
    }
}

#[test]
fn the_writer_thread_converts_lossless_writes_and_accounts_for_shed_ones() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ChannelSpec::for_topic::<topics::Detections>("radar0");
    // Lossless: every message converted.
    let mut t = RecorderThread::spawn(
        &dir.path().join("a"),
        RecorderConfig::default(),
        BTreeMap::new(),
        2,
    )
    .unwrap();
    let ch = t.add_channel(&spec).unwrap();
    let msgs: Vec<Raw> = (0..50)
        .map(|i| {
            raw::<topics::Detections>(
                DetectionsHeader::default(),
                &[detection(5.0, 20.0, 0.0)],
                i * S / 10,
                i,
            )
        })
        .collect();
    for m in &msgs {
        t.write_blocking(ch, m.seq, m.stamp, m.stamp, &m.header, &m.elements)
            .unwrap();
    }
    t.flush().unwrap();
    let s = t.stats();
    assert_eq!(
        (s.messages, s.foxglove_messages, s.foxglove_shed),
        (50, 50, 0)
    );
    t.finish().unwrap();

    // Live writes into a one-slot queue: what is written is either converted or shed.
    let mut t = RecorderThread::spawn(
        &dir.path().join("b"),
        RecorderConfig::default(),
        BTreeMap::new(),
        1,
    )
    .unwrap();
    let ch = t.add_channel(&spec).unwrap();
    for m in &msgs {
        let _ = t.write(ch, m.seq, m.stamp, m.stamp, &m.header, &m.elements);
    }
    t.flush().unwrap();
    let s = t.stats();
    assert_eq!(s.messages + s.queue_full_drops, 50);
    assert_eq!(s.foxglove_messages + s.foxglove_shed, s.messages, "{s:?}");
    let files = t.finish().unwrap();
    let fox = read_recording(&files[0])
        .unwrap()
        .messages
        .iter()
        .filter(|m| m.topic == "/foxglove/radar0/detections")
        .count();
    assert_eq!(fox as u64, s.foxglove_messages);
}

/// With the `live` feature: the recorder serves the Foxglove channels on a loopback port while
/// it records, and the file is the same as without the server.
#[cfg(feature = "live")]
#[test]
fn the_live_server_runs_beside_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload();
    let cfg = RecorderConfig {
        foxglove_live: Some("127.0.0.1:0".into()),
        ..Default::default()
    };
    let (files, stats) = record(&dir.path().join("live"), cfg, &sent);
    let (plain, plain_stats) = record(&dir.path().join("plain"), RecorderConfig::default(), &sent);
    assert_eq!(stats.foxglove_messages, plain_stats.foxglove_messages);
    let a = read_recording(&files[0]).unwrap().messages;
    let b = read_recording(&plain[0]).unwrap().messages;
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((&x.topic, &x.data), (&y.topic, &y.data));
    }
    let remote = RecorderConfig {
        foxglove_live: Some("0.0.0.0:8765".into()),
        ..Default::default()
    };
    assert!(Recorder::create(&dir.path().join("no"), remote, BTreeMap::new()).is_err());
}
