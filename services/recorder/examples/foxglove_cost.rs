//! What the Foxglove channels cost: the conversion time of each topic's message (one
//! wheelchair-size frame: a 256 x 181 range-azimuth map, 100 detections, 30 tracks, a pose),
//! and the recorder's wall time and file size for 100 whole frames (with a 1.5 MiB cube each)
//! with the Foxglove channels on, against off in the same run.
//!
//! cargo run --release -p egoradar-recorder --example foxglove_cost [-- DIR]

use egoradar_recorder::viz::Converter;
use egoradar_recorder::*;
use egoradar_types::msg::*;
use egoradar_types::topics::{self, Topic};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

const FRAMES: u64 = 100;
const CUBE_SAMPLES: usize = 1536 * 1024 / 4;

struct Msg {
    topic: &'static str,
    header: Vec<u8>,
    elements: Vec<u8>,
    stamp: u64,
    seq: u64,
}

fn msg<T: Topic>(mut h: T::Header, e: &[T::Element], stamp: u64, seq: u64) -> Msg {
    let s = h.stream_mut();
    (s.seq, s.stamp_ns, s.count) = (seq, stamp, e.len() as u32);
    Msg {
        topic: T::NAME,
        header: header_bytes::<T>(&h).unwrap().to_vec(),
        elements: element_bytes::<T>(e).unwrap().to_vec(),
        stamp,
        seq,
    }
}

struct Lcg(u64);
impl Lcg {
    fn unit(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn frame(f: u64, rng: &mut Lcg) -> Vec<Msg> {
    let t = f * 100_000_000;
    let cube: Vec<ComplexI16> = (0..CUBE_SAMPLES)
        .map(|_| {
            let v = (rng.unit() * 400.0 - 200.0) as i16;
            ComplexI16::new(v, v / 3)
        })
        .collect();
    let ra_h = RangeAzimuthHeader {
        n_range: 256,
        n_azimuth: 181,
        range_bin_m: 0.044,
        azimuth_grid: AZIMUTH_GRID_UNIFORM_ANGLE,
        azimuth_first: -90f32.to_radians(),
        azimuth_step: 1f32.to_radians(),
        ..Default::default()
    };
    let map: Vec<f32> = (0..256 * 181).map(|_| 1e-9 + rng.unit() * 1e-6).collect();
    let dets: Vec<Detection> = (0..100)
        .map(|i| {
            let (r, a) = (1.0 + 0.08 * i as f32, -1.0 + 0.02 * i as f32);
            Detection {
                range_m: r,
                azimuth_rad: a,
                x_m: r * a.cos(),
                y_m: r * a.sin(),
                ..Default::default()
            }
        })
        .collect();
    let tracks: Vec<Track> = (0..30)
        .map(|i| {
            let mut c = [0f32; 16];
            (c[0], c[5], c[10], c[15]) = (0.01, 0.02, 0.1, 0.1);
            Track {
                id: i,
                state: TRACK_CONFIRMED,
                x_m: i as f32 * 0.2,
                y_m: 1.0,
                vx_mps: -0.28,
                covariance: c,
                ..Default::default()
            }
        })
        .collect();
    let th = TrajectoryHeader {
        frame: FRAME_ODOM,
        first_index: f as u32,
        ..Default::default()
    };
    let pose = PoseStamped {
        stamp_ns: t,
        x_m: 0.028 * f as f64,
        ..Default::default()
    };
    vec![
        msg::<topics::Cube>(CubeHeader::default(), &cube, t, f),
        msg::<topics::RangeAzimuth>(ra_h, &map, t, f),
        msg::<topics::Detections>(DetectionsHeader::default(), &dets, t, f),
        msg::<topics::Tracks>(TracksHeader::default(), &tracks, t, f),
        msg::<topics::Trajectory>(th, &[pose], t, f),
    ]
}

fn median_us(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2] * 1e6
}

fn record(
    dir: &Path,
    foxglove: bool,
    frames: &[Vec<Msg>],
) -> Result<(f64, u64, RecorderStats), RecorderError> {
    let cfg = RecorderConfig {
        foxglove,
        zstd_level: 1,
        ..Default::default()
    };
    let mut r = Recorder::create(dir, cfg, BTreeMap::new())?;
    let mut ids = BTreeMap::new();
    for m in &frames[0] {
        let spec = ChannelSpec::for_topic_name("radar0", m.topic).unwrap();
        ids.insert(m.topic, r.add_channel(&spec)?);
    }
    let start = Instant::now();
    for f in frames {
        for m in f {
            r.write(
                ids[m.topic],
                m.seq,
                m.stamp,
                m.stamp,
                &m.header,
                &m.elements,
            )?;
        }
    }
    let stats = r.stats();
    let files = r.finish()?;
    let wall = start.elapsed().as_secs_f64();
    let size = files
        .iter()
        .map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0))
        .sum();
    Ok((wall, size, stats))
}

fn main() -> Result<(), RecorderError> {
    let mut rng = Lcg(7);
    let frames: Vec<Vec<Msg>> = (0..FRAMES).map(|f| frame(f, &mut rng)).collect();

    println!("conversion per message (median of {FRAMES}), one wheelchair-size frame:");
    let mut conv = Converter::new("radar0");
    let mut out = Vec::new();
    for k in 0..frames[0].len() {
        let mut times = Vec::new();
        let mut bytes = 0;
        for f in &frames {
            let m = &f[k];
            out.clear();
            let t = Instant::now();
            conv.convert(m.topic, &m.header, &m.elements, &mut out)
                .map_err(|reason| RecorderError::BadMessage {
                    path: "-".into(),
                    topic: m.topic.into(),
                    reason,
                })?;
            times.push(t.elapsed().as_secs_f64());
            bytes = out.iter().map(|o| o.data.len()).sum::<usize>();
        }
        let m = &frames[0][k];
        println!(
            "  {:<14} raw {:>8} B -> Foxglove {:>7} B in {:>3} message(s): {:>8.1} us",
            m.topic,
            m.header.len() + m.elements.len(),
            bytes,
            out.len(),
            median_us(times)
        );
    }

    let base = std::env::args()
        .nth(1)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir)
        .join(format!("egoradar-foxglove-cost-{}", std::process::id()));
    let (off_s, off_b, off_stats) = record(&base.join("off"), false, &frames)?;
    let (on_s, on_b, on_stats) = record(&base.join("on"), true, &frames)?;
    let _ = std::fs::remove_dir_all(&base);
    let mb = |b: u64| b as f64 / 1e6;
    println!("recorder, {FRAMES} frames (cube + range_azimuth + detections + tracks + trajectory), zstd 1:");
    println!(
        "  Foxglove off: {:.3} s ({:.1} ms/frame), {:.1} MB, {} messages",
        off_s,
        off_s * 1e3 / FRAMES as f64,
        mb(off_b),
        off_stats.messages
    );
    println!(
        "  Foxglove on:  {:.3} s ({:.1} ms/frame), {:.1} MB, {} raw + {} Foxglove messages, {} errors",
        on_s,
        on_s * 1e3 / FRAMES as f64,
        mb(on_b),
        on_stats.messages,
        on_stats.foxglove_messages,
        on_stats.foxglove_errors
    );
    println!(
        "  on / off: time {:.3}x, size {:.3}x",
        on_s / off_s,
        on_b as f64 / off_b as f64
    );
    Ok(())
}
