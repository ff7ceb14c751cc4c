//! `egoradar plot RUN.mcap --out FIG.png [--frame N] [--size WxH]`: one figure of a recorded
//! run (trajectory over ground truth with the detections mapped into the world, a
//! range-azimuth map, the position error), drawn by `egoradar_eval::recording_plot` from the
//! raw channels of the recording.

use anyhow::{anyhow, bail, Context, Result};
use egoradar_eval::recording_plot::{
    select_frame, AzimuthGrid, EstimateFrame, RadarPoint, RangeAzimuthFrame, RangeAzimuthMap, Scan,
};
use egoradar_eval::{plot_recording, RecordingData, RecordingPlotOptions, TextMode};
use egoradar_recorder::{read_recording_with, Decoded, RecordedMessage, TypedReader};
use egoradar_types::msg::{HasStream, FLAG_INVALID, FRAME_MAP, TRACK_CONFIRMED};
use egoradar_types::topics::{
    parse_service_name, Detections, GroundTruth, Keypoints, Odometry, RangeAzimuth, Topic, Tracks,
    Trajectory,
};
use egoradar_types::TumPose;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Which points are mapped into the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Points {
    /// Peaks of P(R, θ) (topic `detections`).
    Detections,
    /// OS-CFAR keypoints of the range-Doppler map (topic `keypoints`).
    Keypoints,
    /// Confirmed Kalman tracks (topic `tracks`).
    Tracks,
}

impl Points {
    fn topic(self) -> &'static str {
        match self {
            Points::Detections => Detections::NAME,
            Points::Keypoints => Keypoints::NAME,
            Points::Tracks => Tracks::NAME,
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The recording: MCAP files, or a run directory (its recording*.mcap in name order)
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The PNG to write
    #[arg(long, short)]
    pub out: PathBuf,
    /// Range-azimuth frame to show: index in recording order, negative from the end
    /// (-1 is the last); default the middle frame
    #[arg(long, allow_negative_numbers = true)]
    pub frame: Option<i64>,
    /// Figure size in pixels, WIDTHxHEIGHT
    #[arg(long, default_value = "1600x1000", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Points mapped into the world by the estimated poses
    #[arg(long, value_enum, default_value_t = Points::Detections)]
    pub points: Points,
    /// Dynamic range of the range-azimuth heatmap below its strongest cell, dB
    #[arg(long, default_value_t = 40.0)]
    pub db_range: f64,
    /// Leave out detections and keypoints weaker than this, dB (sidelobes, noise)
    #[arg(long)]
    pub min_snr: Option<f64>,
    /// Largest range shown in the range-azimuth heatmap, m (default: the whole map)
    #[arg(long)]
    pub max_range: Option<f64>,
    /// Sensor to plot (default: the only one in the recording)
    #[arg(long)]
    pub sensor: Option<String>,
    /// Figure title (default: the launch name of the run directory, or its name)
    #[arg(long)]
    pub title: Option<String>,
    /// Draw no text (no font needed)
    #[arg(long)]
    pub no_text: bool,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1600x1000"))?;
    let n = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("`{s}`: `{v}` is not a whole number of pixels"))
    };
    Ok((n(w)?, n(h)?))
}

/// Typed reads of the raw channels: a channel of another layout (a recording from an older
/// build) is left out of the figure with a warning, the rest is drawn.
#[derive(Default)]
struct RawDecoder(TypedReader);

impl RawDecoder {
    fn decode<T: Topic>(&mut self, m: &RecordedMessage) -> Result<Option<Decoded<T>>> {
        self.0.decode::<T>(m).map_err(anyhow::Error::msg)
    }
}

/// What the figure needs from one sensor's channels.
#[derive(Default)]
struct Collected {
    ground_truth: BTreeMap<u64, TumPose>,
    /// Newest value of each pose (a `map` trajectory republishes earlier poses after each
    /// loop closure), `odom` (matcher) and `map` (optimiser) apart.
    odom: BTreeMap<u64, TumPose>,
    map: BTreeMap<u64, TumPose>,
    /// Poses after each odometry step, when no trajectory was recorded.
    steps: BTreeMap<u64, TumPose>,
    detections: BTreeMap<u64, Vec<RadarPoint>>,
    /// The mapped points when they are not the detections.
    other_points: BTreeMap<u64, Vec<RadarPoint>>,
    range_azimuth_frames: usize,
    range_azimuth: Option<(usize, RangeAzimuthMap)>,
}

fn pose(stamp_ns: u64, x: f64, y: f64, yaw: f64) -> TumPose {
    TumPose {
        stamp_ns,
        x,
        y,
        z: 0.0,
        yaw,
    }
}

fn detection_points(d: &[egoradar_types::msg::Detection]) -> Vec<RadarPoint> {
    d.iter()
        .map(|d| RadarPoint {
            x_m: d.x_m as f64,
            y_m: d.y_m as f64,
            range_m: d.range_m as f64,
            azimuth_rad: d.azimuth_rad as f64,
            snr_db: Some(d.snr_db as f64),
        })
        .collect()
}

impl Collected {
    /// Take in one message of `topic`; `keep_frame` is the range-azimuth frame to keep.
    fn add(
        &mut self,
        dec: &mut RawDecoder,
        topic: &str,
        m: &RecordedMessage,
        points: Points,
        keep_frame: Option<usize>,
    ) -> Result<()> {
        match topic {
            GroundTruth::NAME => {
                let Some((_, poses)) = dec.decode::<GroundTruth>(m)? else {
                    return Ok(());
                };
                for g in poses {
                    let p = TumPose {
                        z: g.z_m,
                        ..pose(g.stamp_ns, g.x_m, g.y_m, g.yaw_rad)
                    };
                    self.ground_truth.insert(g.stamp_ns, p);
                }
            }
            Trajectory::NAME => {
                let Some((h, poses)) = dec.decode::<Trajectory>(m)? else {
                    return Ok(());
                };
                let out = if h.frame == FRAME_MAP {
                    &mut self.map
                } else {
                    &mut self.odom
                };
                for p in poses {
                    out.insert(p.stamp_ns, pose(p.stamp_ns, p.x_m, p.y_m, p.yaw_rad));
                }
            }
            Odometry::NAME => {
                let Some((_, steps)) = dec.decode::<Odometry>(m)? else {
                    return Ok(());
                };
                for s in steps {
                    let p = pose(s.to_stamp_ns, s.x_m, s.y_m, s.yaw_rad);
                    self.steps.insert(s.to_stamp_ns, p);
                }
            }
            RangeAzimuth::NAME => {
                let Some((h, power)) = dec.decode::<RangeAzimuth>(m)? else {
                    return Ok(());
                };
                if h.stream().is_end_of_stream() {
                    return Ok(());
                }
                let index = self.range_azimuth_frames;
                self.range_azimuth_frames += 1;
                if keep_frame == Some(index) {
                    let grid = AzimuthGrid::from_header(
                        h.azimuth_grid,
                        h.azimuth_first as f64,
                        h.azimuth_step as f64,
                    )?;
                    let map = RangeAzimuthMap {
                        stamp_ns: h.stream.stamp_ns,
                        n_range: h.n_range as usize,
                        n_azimuth: h.n_azimuth as usize,
                        range_bin_m: h.range_bin_m as f64,
                        grid,
                        power,
                    };
                    map.validate()
                        .with_context(|| format!("{} message {}", m.topic, m.sequence))?;
                    self.range_azimuth = Some((index, map));
                }
            }
            Detections::NAME | Keypoints::NAME => {
                let Some((h, d)) = dec.decode::<Detections>(m)? else {
                    return Ok(());
                };
                let s = h.stream();
                if s.is_end_of_stream() || s.flags & FLAG_INVALID != 0 {
                    return Ok(());
                }
                if topic == Detections::NAME {
                    self.detections.insert(s.stamp_ns, detection_points(&d));
                } else if points == Points::Keypoints {
                    self.other_points.insert(s.stamp_ns, detection_points(&d));
                }
            }
            Tracks::NAME if points == Points::Tracks => {
                let Some((h, tracks)) = dec.decode::<Tracks>(m)? else {
                    return Ok(());
                };
                let s = h.stream();
                if s.is_end_of_stream() || s.flags & FLAG_INVALID != 0 {
                    return Ok(());
                }
                let pts = tracks
                    .iter()
                    .filter(|t| t.state == TRACK_CONFIRMED)
                    .map(|t| {
                        let (x, y) = (t.x_m as f64, t.y_m as f64);
                        RadarPoint {
                            x_m: x,
                            y_m: y,
                            range_m: x.hypot(y),
                            azimuth_rad: y.atan2(x),
                            snr_db: None,
                        }
                    })
                    .collect();
                self.other_points.insert(s.stamp_ns, pts);
            }
            _ => {}
        }
        Ok(())
    }
}

/// The MCAP files named by `inputs` (a directory stands for its `recording*.mcap`).
fn recording_files(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(input)
                .with_context(|| format!("reading {}", input.display()))?
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.extension().is_some_and(|e| e == "mcap")
                        && p.file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with("recording"))
                })
                .collect();
            if found.is_empty() {
                bail!("{} holds no recording*.mcap", input.display());
            }
            found.sort();
            files.extend(found);
        } else {
            files.push(input.clone());
        }
    }
    Ok(files)
}

/// Read every file, handing each message on an egoradar topic of the chosen sensor to `f`
/// with its sensor and topic names.
fn read_all(
    files: &[PathBuf],
    sensor: Option<&str>,
    mut f: impl FnMut(&str, &str, &RecordedMessage) -> Result<()>,
) -> Result<()> {
    for file in files {
        let mut failure = None;
        let report = read_recording_with(file, |m| {
            if failure.is_some() {
                return;
            }
            let Some((s, topic)) = parse_service_name(m.topic.trim_start_matches('/')) else {
                return;
            };
            if sensor.is_some_and(|want| want != s) {
                return;
            }
            if let Err(e) = f(s, topic, &m) {
                failure = Some(e);
            }
        })
        .with_context(|| format!("reading {}", file.display()))?;
        if let Some(e) = failure {
            return Err(e.context(format!("decoding {}", file.display())));
        }
        if let Some((offset, why)) = &report.stopped_at {
            tracing::warn!(
                "{} is cut short: read up to byte {offset} ({why})",
                file.display()
            );
        }
        for (offset, why) in &report.skipped_chunks {
            tracing::warn!(
                "{}: skipped a damaged chunk at {offset}: {why}",
                file.display()
            );
        }
    }
    Ok(())
}

/// The default title: the `[launch] name` of the run directory the recording is in, else
/// that directory's name.
fn default_title(files: &[PathBuf]) -> String {
    let Some(dir) = files.first().and_then(|f| f.parent()) else {
        return String::new();
    };
    let launch_name = std::fs::read_to_string(dir.join("launch.toml"))
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| {
            t.get("launch")?
                .get("name")?
                .as_str()
                .map(|s| s.to_string())
        });
    launch_name.unwrap_or_else(|| {
        dir.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    })
}

/// Decode the recording into the figure's data.
pub fn load(args: &PlotArgs) -> Result<RecordingData> {
    let files = recording_files(&args.inputs)?;
    let keep = args.frame.filter(|&f| f >= 0).map(|f| f as usize);
    let mut dec = RawDecoder::default();
    let mut sensors: BTreeMap<String, Collected> = BTreeMap::new();
    read_all(&files, args.sensor.as_deref(), |sensor, topic, m| {
        if !sensors.contains_key(sensor) {
            sensors.insert(sensor.to_string(), Collected::default());
        }
        let c = sensors.get_mut(sensor).expect("inserted above");
        c.add(&mut dec, topic, m, args.points, keep)
    })?;
    let names: Vec<&String> = sensors.keys().collect();
    let (sensor, mut c) = match names.len() {
        0 => {
            return Err(match &args.sensor {
                Some(s) => anyhow!("the recording has no channels of sensor `{s}`"),
                None => anyhow!("the recording holds no messages on egoradar channels"),
            })
        }
        1 => sensors.pop_first().expect("one sensor"),
        _ => bail!(
            "the recording holds several sensors ({}): choose one with --sensor",
            names
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };

    // The range-azimuth frame: known only now when it was asked from the end or by default.
    let frame = match (args.frame, c.range_azimuth_frames) {
        (None, 0) => {
            tracing::warn!("the recording has no range-azimuth maps: that panel is left out");
            None
        }
        (f, n) => Some(select_frame(f, n)?),
    };
    if let Some(i) = frame {
        if c.range_azimuth.as_ref().map(|(k, _)| *k) != Some(i) {
            tracing::info!(
                "reading range-azimuth frame {i} of {}",
                c.range_azimuth_frames
            );
            c.range_azimuth_frames = 0;
            read_all(&files, Some(&sensor), |_, topic, m| {
                if topic == RangeAzimuth::NAME {
                    c.add(&mut dec, topic, m, args.points, Some(i))?;
                }
                Ok(())
            })?;
        }
    }
    let range_azimuth = c
        .range_azimuth
        .take()
        .map(|(index, map)| RangeAzimuthFrame {
            index,
            frames: c.range_azimuth_frames,
            detections: c.detections.get(&map.stamp_ns).cloned().unwrap_or_default(),
            map,
        });

    let (estimate, estimate_frame, odometry) = if !c.map.is_empty() {
        let odo = if c.odom.is_empty() { c.steps } else { c.odom };
        (c.map, EstimateFrame::Map, odo)
    } else if !c.odom.is_empty() {
        (c.odom, EstimateFrame::Odom, BTreeMap::new())
    } else {
        (c.steps, EstimateFrame::Odom, BTreeMap::new())
    };
    let points = if args.points == Points::Detections {
        c.detections
    } else {
        c.other_points
    };
    let scans = points
        .into_iter()
        .map(|(stamp_ns, points)| Scan { stamp_ns, points })
        .collect();
    Ok(RecordingData {
        ground_truth: c.ground_truth.into_values().collect(),
        estimate: estimate.into_values().collect(),
        estimate_frame,
        odometry: odometry.into_values().collect(),
        scans,
        scans_name: args.points.topic().to_string(),
        range_azimuth,
    })
}

pub fn plot(args: &PlotArgs) -> Result<()> {
    let files = recording_files(&args.inputs)?;
    let data = load(args)?;
    let opts = RecordingPlotOptions {
        width: args.size.0,
        height: args.size.1,
        text: if args.no_text {
            TextMode::Off
        } else {
            TextMode::Auto
        },
        title: args.title.clone().unwrap_or_else(|| default_title(&files)),
        db_range: args.db_range,
        max_range_m: args.max_range,
        min_snr_db: args.min_snr,
        ..RecordingPlotOptions::default()
    };
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let info = plot_recording(&args.out, &data, &opts)
        .with_context(|| format!("plotting {}", args.out.display()))?;
    let frame = data
        .range_azimuth
        .as_ref()
        .map(|r| format!(", range-azimuth frame {} of {}", r.index, r.frames))
        .unwrap_or_default();
    println!(
        "wrote {} ({} poses, {} ground-truth poses, {} map points{frame})",
        args.out.display(),
        data.estimate.len(),
        data.ground_truth.len(),
        info.map_points
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use egoradar_recorder::{element_bytes, header_bytes, ChannelSpec, Recorder, RecorderConfig};
    use egoradar_types::msg::*;
    use std::path::Path;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: PlotArgs,
    }

    fn args(v: &[&str]) -> PlotArgs {
        Cli::try_parse_from(std::iter::once("plot").chain(v.iter().copied()))
            .unwrap()
            .args
    }

    fn write<T: Topic>(
        rec: &mut Recorder,
        ch: egoradar_recorder::ChannelId,
        h: &T::Header,
        e: &[T::Element],
    ) {
        let s = *h.stream();
        rec.write(
            ch,
            s.seq,
            s.stamp_ns,
            s.stamp_ns,
            header_bytes::<T>(h).unwrap(),
            element_bytes::<T>(e).unwrap(),
        )
        .unwrap();
    }

    fn stream(seq: u64, count: usize) -> StreamHeader {
        StreamHeader {
            seq,
            stamp_ns: 1_000_000_000 + seq * 100_000_000,
            capture_ns: 0,
            flags: 0,
            count: count as u32,
        }
    }

    /// A recording of a straight 2 m run past two pillars: ground truth, an `odom`
    /// trajectory 2 cm off, detections of the pillars, range-azimuth maps with the pillars.
    fn small_recording(dir: &Path, frames: u64) -> PathBuf {
        let mut rec = Recorder::create(dir, RecorderConfig::default(), BTreeMap::new()).unwrap();
        let ch = |rec: &mut Recorder, t: &str| {
            rec.add_channel(&ChannelSpec::for_topic_name("radar0", t).unwrap())
                .unwrap()
        };
        let (gt_ch, traj_ch, det_ch, ra_ch) = (
            ch(&mut rec, GroundTruth::NAME),
            ch(&mut rec, Trajectory::NAME),
            ch(&mut rec, Detections::NAME),
            ch(&mut rec, RangeAzimuth::NAME),
        );
        let mut old_tracks = ChannelSpec::for_topic_name("radar0", Tracks::NAME).unwrap();
        old_tracks.header_type = "egoradar.TracksHeader.v1".into();
        old_tracks.header_size = 24;
        old_tracks.layout_version = 1;
        let old_tracks_ch = rec.add_channel(&old_tracks).unwrap();
        let pillars = [[3.0, 1.0], [4.0, -1.0]];
        let (n_range, n_az) = (64usize, 61usize);
        for k in 0..frames {
            let s = stream(k, 1);
            let x = 0.1 * k as f64;
            let gt = GroundTruthPose {
                stamp_ns: s.stamp_ns,
                x_m: x,
                ..Default::default()
            };
            write::<GroundTruth>(&mut rec, gt_ch, &GroundTruthHeader { stream: s }, &[gt]);
            let est = PoseStamped {
                stamp_ns: s.stamp_ns,
                x_m: x,
                y_m: 0.02,
                ..Default::default()
            };
            let th = TrajectoryHeader {
                stream: s,
                frame: FRAME_ODOM,
                first_index: k as u32,
            };
            write::<Trajectory>(&mut rec, traj_ch, &th, &[est]);
            let dets: Vec<Detection> = pillars
                .iter()
                .map(|p| {
                    let (dx, dy) = (p[0] - x, p[1]);
                    Detection {
                        range_m: dx.hypot(dy) as f32,
                        azimuth_rad: dy.atan2(dx) as f32,
                        x_m: dx as f32,
                        y_m: dy as f32,
                        ..Default::default()
                    }
                })
                .collect();
            let dh = DetectionsHeader {
                stream: stream(k, dets.len()),
                ..Default::default()
            };
            write::<Detections>(&mut rec, det_ch, &dh, &dets);
            let mut power = vec![1e-3f32; n_range * n_az];
            for d in &dets {
                let i = (d.range_m / 0.1).round() as usize;
                let j = ((d.azimuth_rad.to_degrees() + 60.0) / 2.0).round() as usize;
                power[i * n_az + j] = 10.0;
            }
            let rh = RangeAzimuthHeader {
                stream: stream(k, power.len()),
                n_range: n_range as u32,
                n_azimuth: n_az as u32,
                range_bin_m: 0.1,
                azimuth_grid: AZIMUTH_GRID_UNIFORM_ANGLE,
                azimuth_first: (-60.0f32).to_radians(),
                azimuth_step: 2.0f32.to_radians(),
            };
            write::<RangeAzimuth>(&mut rec, ra_ch, &rh, &power);
            // Tracks as an older build recorded them (a 24-byte v1 header): left out, with
            // a warning, not a reason to draw nothing.
            let s = stream(k, 1);
            let mut header = Vec::new();
            for v in [s.seq, s.stamp_ns] {
                header.extend_from_slice(&v.to_ne_bytes());
            }
            header.extend_from_slice(&s.flags.to_ne_bytes());
            header.extend_from_slice(&s.count.to_ne_bytes());
            let track = [Track::default()];
            let track = element_bytes::<Tracks>(&track).unwrap();
            rec.write(old_tracks_ch, k, s.stamp_ns, s.stamp_ns, &header, track)
                .unwrap();
        }
        rec.finish().unwrap().remove(0)
    }

    /// Width and height from a PNG's IHDR.
    fn png_size(path: &Path) -> (u32, u32) {
        let b = std::fs::read(path).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n");
        let be = |o: usize| u32::from_be_bytes(b[o..o + 4].try_into().unwrap());
        (be(16), be(20))
    }

    #[test]
    fn plots_a_recording_made_by_the_recorder() {
        let dir = tempfile::tempdir().unwrap();
        let mcap = small_recording(dir.path(), 20);
        let out = dir.path().join("fig/run.png");
        let a = args(&[
            mcap.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--size",
            "900x600",
        ]);
        let data = load(&a).unwrap();
        assert_eq!(data.ground_truth.len(), 20);
        assert_eq!(data.estimate.len(), 20);
        assert_eq!(data.estimate_frame, EstimateFrame::Odom);
        assert_eq!(data.scans.len(), 20);
        let ra = data.range_azimuth.as_ref().unwrap();
        assert_eq!((ra.index, ra.frames), (10, 20));
        assert_eq!(ra.detections.len(), 2);
        assert_eq!(ra.map.stamp_ns, 2_000_000_000);
        plot(&a).unwrap();
        assert_eq!(png_size(&out), (900, 600));

        // A frame from the end, and the run directory instead of the file.
        let a = args(&[
            dir.path().to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--frame",
            "-1",
        ]);
        let ra = load(&a).unwrap().range_azimuth.unwrap();
        assert_eq!(ra.index, 19);
        plot(&a).unwrap();
        assert_eq!(png_size(&out), (1600, 1000));
    }

    #[test]
    fn bad_input_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let mcap = small_recording(dir.path(), 5);
        let out = dir.path().join("x.png");
        let m = mcap.to_str().unwrap();
        let o = out.to_str().unwrap();
        let err = |v: &[&str]| format!("{:#}", plot(&args(v)).unwrap_err());

        let e = err(&[m, "-o", o, "--frame", "5"]);
        assert!(
            e.contains("frame 5 does not exist") && e.contains("has 5"),
            "{e}"
        );
        let e = err(&[m, "-o", o, "--frame", "-6"]);
        assert!(e.contains("frame -6 does not exist"), "{e}");
        let e = err(&[m, "-o", o, "--size", "100x100"]);
        assert!(e.contains("100x100 px is outside"), "{e}");
        let e = err(&[m, "-o", o, "--sensor", "radar9"]);
        assert!(e.contains("no channels of sensor `radar9`"), "{e}");
        assert!(Cli::try_parse_from(["plot", m, "-o", o, "--size", "big"]).is_err());

        // A recording with channels but no messages.
        let empty_dir = dir.path().join("empty");
        let mut rec =
            Recorder::create(&empty_dir, RecorderConfig::default(), BTreeMap::new()).unwrap();
        rec.add_channel(&ChannelSpec::for_topic_name("radar0", Trajectory::NAME).unwrap())
            .unwrap();
        let empty = rec.finish().unwrap().remove(0);
        let e = err(&[empty.to_str().unwrap(), "-o", o]);
        assert!(e.contains("no messages on egoradar channels"), "{e}");

        // Not an MCAP file at all.
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"not a recording").unwrap();
        let e = err(&[junk.to_str().unwrap(), "-o", o]);
        assert!(e.contains("junk.mcap"), "{e}");
        assert!(!out.exists());
    }
}
