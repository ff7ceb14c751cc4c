//! The DCA1000 `.bin` reader against literal ports of TI's documented MATLAB readers
//! (SWRA581's `readDCA1000` for the xWR14xx and for the xWR16xx/18xx, and the 2-/4-lane
//! reshapes of mmWave Studio's `rawDataReader.m`), on simulator captures; and bad files.

use std::path::Path;

use egoradar_capture::dca1000::{
    open_capture, BinError, BinLayout, CaptureOptions, ChannelOrder, Dca1000Reader, Dca1000Writer,
    IqOrder, TailPolicy,
};
use egoradar_capture::ti_cfg::{parse_cfg, write_cfg, CfgOptions, Device};
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::{AdcFormat, RadarConfig};
use egoradar_types::msg::{ComplexI16, FLAG_LOST_SAMPLES};

/// A complex value as MATLAB's `double` complex.
type C = (f64, f64);

/// MATLAB's `fread(fid, 'int16')` followed by SWRA581's 12/14-bit sign compensation.
fn fread_int16(bytes: &[u8], num_adc_bits: u32) -> Vec<f64> {
    let mut adc: Vec<f64> = bytes
        .chunks_exact(2)
        .map(|b| i16::from_le_bytes([b[0], b[1]]) as f64)
        .collect();
    if num_adc_bits != 16 {
        let l_max = 2f64.powi(num_adc_bits as i32 - 1) - 1.0;
        for v in adc.iter_mut() {
            if *v > l_max {
                *v -= 2f64.powi(num_adc_bits as i32);
            }
        }
    }
    adc
}

/// A column-major MATLAB matrix.
struct Mat<T> {
    rows: usize,
    cols: usize,
    data: Vec<T>,
}

impl<T: Copy> Mat<T> {
    /// `reshape(v, rows, [])`.
    fn reshape(v: &[T], rows: usize) -> Self {
        assert_eq!(v.len() % rows, 0);
        Self {
            rows,
            cols: v.len() / rows,
            data: v.to_vec(),
        }
    }
    /// 1-based `M(r, c)`.
    fn at(&self, r: usize, c: usize) -> T {
        self.data[(c - 1) * self.rows + (r - 1)]
    }
}

/// SWRA581 `readDCA1000` for the xWR16xx/xWR18xx/xWR68xx (2 lanes): returns `retVal`,
/// `numRX` rows of `numChirps * numADCSamples` values. The loop stays literal
/// (`for i=1:4:fileSize-1`).
#[allow(clippy::int_plus_one)]
fn swra581_xwr16xx(
    bytes: &[u8],
    num_adc_samples: usize,
    num_adc_bits: u32,
    num_rx: usize,
    is_real: bool,
) -> Vec<Vec<C>> {
    let adc_data = fread_int16(bytes, num_adc_bits);
    let file_size = adc_data.len();
    let (num_chirps, lvds_t): (usize, Box<dyn Fn(usize, usize) -> C>);
    if is_real {
        num_chirps = file_size / num_adc_samples / num_rx;
        // LVDS = reshape(adcData, numADCSamples*numRX, numChirps); LVDS = LVDS.';
        let m = Mat::reshape(&adc_data, num_adc_samples * num_rx);
        lvds_t = Box::new(move |i, j| (m.at(j, i), 0.0));
    } else {
        num_chirps = file_size / 2 / num_adc_samples / num_rx;
        let mut lvds = vec![(0.0, 0.0); file_size / 2];
        // read in file: 2I is followed by 2Q
        let mut counter = 1;
        let mut i = 1;
        while i <= file_size - 1 {
            lvds[counter - 1] = (adc_data[i - 1], adc_data[i + 2 - 1]);
            lvds[counter + 1 - 1] = (adc_data[i + 1 - 1], adc_data[i + 3 - 1]);
            counter += 2;
            i += 4;
        }
        let m = Mat::reshape(&lvds, num_adc_samples * num_rx);
        lvds_t = Box::new(move |i, j| m.at(j, i));
    }
    // organize data per RX
    let mut out = vec![vec![(0.0, 0.0); num_chirps * num_adc_samples]; num_rx];
    for row in 1..=num_rx {
        for i in 1..=num_chirps {
            for k in 0..num_adc_samples {
                // adcData(row, (i-1)*N+1 : i*N) = LVDS(i, (row-1)*N+1 : row*N)
                out[row - 1][(i - 1) * num_adc_samples + k] =
                    lvds_t(i, (row - 1) * num_adc_samples + 1 + k);
            }
        }
    }
    out
}

/// SWRA581 `readDCA1000` for the xWR14xx (4 lanes, one RX each, unused lanes zero): returns
/// 4 rows (lanes) of the samples of every chirp in time order.
fn swra581_xwr14xx(bytes: &[u8], num_adc_bits: u32, is_real: bool) -> Vec<Vec<C>> {
    let num_lanes = 4;
    let adc_data = fread_int16(bytes, num_adc_bits);
    if is_real {
        let m = Mat::reshape(&adc_data, num_lanes);
        (1..=num_lanes)
            .map(|r| (1..=m.cols).map(|c| (m.at(r, c), 0.0)).collect())
            .collect()
    } else {
        // adcData = reshape(adcData, numLanes*2, []); rows 1..4 + j*rows 5..8
        let m = Mat::reshape(&adc_data, num_lanes * 2);
        (1..=num_lanes)
            .map(|r| (1..=m.cols).map(|c| (m.at(r, c), m.at(r + 4, c))).collect())
            .collect()
    }
}

/// mmWave Studio `rawDataReader.m`: `dp_reshape4LaneLVDS` / `dp_reshape2LaneLVDS` and the
/// non-interleaved branch of `dp_generateFrameData`; returns `frameComplex(chirp, rx, sample)`
/// as `[chirp][rx][sample]`.
fn raw_data_reader_frame(
    bytes: &[u8],
    lanes: usize,
    num_chirps: usize,
    num_rx: usize,
    num_adc_samples: usize,
) -> Vec<C> {
    let raw = fread_int16(bytes, 16);
    let m = Mat::reshape(&raw, 2 * lanes);
    // rawDataI = reshape(rawData4(1:L,:), [], 1)  (column-major: down the rows, then across)
    let mut frame_cplx = Vec::with_capacity(raw.len() / 2);
    for c in 1..=m.cols {
        for r in 1..=lanes {
            frame_cplx.push((m.at(r, c), m.at(r + lanes, c)));
        }
    }
    // temp = reshape(frameCplx, [N * numRx, numChirps]).'
    let temp = Mat::reshape(&frame_cplx, num_adc_samples * num_rx);
    let mut out = vec![(0.0, 0.0); num_chirps * num_rx * num_adc_samples];
    for chirp in 1..=num_chirps {
        // frameComplex(chirp,:,:) = reshape(temp(chirp,:), [N, numRx]).'
        let row: Vec<C> = (1..=temp.rows).map(|j| temp.at(j, chirp)).collect();
        let per = Mat::reshape(&row, num_adc_samples);
        for rx in 1..=num_rx {
            for s in 1..=num_adc_samples {
                out[((chirp - 1) * num_rx + (rx - 1)) * num_adc_samples + (s - 1)] = per.at(s, rx);
            }
        }
    }
    out
}

/// A small radar of `device` through its `.cfg`, and simulator frames of it.
fn capture(
    device: Device,
    rx_mask: u32,
    format: AdcFormat,
    frames: usize,
) -> (String, RadarConfig, Vec<Vec<ComplexI16>>) {
    let mut r = RadarConfig::preset("iwr1443").unwrap();
    r.chirp_loops = 4;
    r.adc_samples = 64;
    r.bandwidth_hz = 1.92e9 / 4.0;
    r.adc_format = format;
    if format == AdcFormat::Real {
        r.max_range_m = 9.0;
    }
    r.rx = (0..4)
        .filter(|k| rx_mask & (1 << k) != 0)
        .map(|k| device.rx_position(k).unwrap())
        .collect();
    if device == Device::Xwr16xx {
        r.tx = vec![
            device.tx_position(0).unwrap(),
            device.tx_position(1).unwrap(),
        ];
        r.tx_order = vec![1, 0];
    }
    r.validate().unwrap();
    let text = write_cfg(&r, device).unwrap();
    let radar = parse_cfg(&text, "sim.cfg")
        .unwrap()
        .to_radar_config(&CfgOptions {
            max_range_m: Some(r.max_range_m),
            mount: r.mount,
            ..Default::default()
        })
        .unwrap();
    let sim = Simulator::new(radar.clone(), &SimulationConfig::warehouse(1)).unwrap();
    let cubes = (0..frames)
        .map(|k| {
            let mut c = vec![ComplexI16::default(); radar.samples_per_frame()];
            sim.render_frame(k, &mut c).unwrap();
            c
        })
        .collect::<Vec<Vec<ComplexI16>>>();
    // Noise and echoes everywhere: a layout mix-up cannot hide behind zeros.
    let zeros = cubes[0].iter().filter(|v| v.re == 0 && v.im == 0).count();
    assert!(zeros < cubes[0].len() / 20, "{zeros} zero samples");
    (text, radar, cubes)
}

fn write_bin(path: &Path, layout: &BinLayout, cubes: &[Vec<ComplexI16>]) {
    let mut w = Dca1000Writer::create(path, layout.clone()).unwrap();
    for c in cubes {
        w.write_frame(c).unwrap();
    }
    w.finish().unwrap();
}

fn read_all(path: &Path, layout: &BinLayout) -> Vec<Vec<ComplexI16>> {
    Dca1000Reader::open(path, layout.clone(), TailPolicy::Error)
        .unwrap()
        .frames()
        .map(|f| f.unwrap().1)
        .collect()
}

fn as_c(v: ComplexI16) -> C {
    (v.re as f64, v.im as f64)
}

#[test]
fn xwr16xx_two_lanes_matches_swra581() {
    for format in [AdcFormat::Complex, AdcFormat::Real] {
        let (text, radar, cubes) = capture(Device::Xwr16xx, 0xF, format, 3);
        let cfg = parse_cfg(&text, "sim.cfg").unwrap();
        let layout = BinLayout::from_cfg(&cfg, Device::Xwr16xx, &radar).unwrap();
        assert_eq!(layout.lanes, 2);
        assert_eq!(layout.channel_order, ChannelOrder::NonInterleaved);
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("adc_data.bin");
        write_bin(&bin, &layout, &cubes);
        let bytes = std::fs::read(&bin).unwrap();
        assert_eq!(bytes.len(), 3 * layout.frame_bytes());

        let ti = swra581_xwr16xx(&bytes, radar.adc_samples, 16, 4, format == AdcFormat::Real);
        let ns = radar.adc_samples;
        let chirps = radar.chirps_per_frame();
        for (k, cube) in cubes.iter().enumerate() {
            for c in 0..chirps {
                for rx in 0..4 {
                    for s in 0..ns {
                        let t = (k * chirps + c) * ns + s;
                        assert_eq!(
                            ti[rx][t],
                            as_c(cube[(c * 4 + rx) * ns + s]),
                            "{format:?} frame {k} chirp {c} rx {rx} sample {s}"
                        );
                    }
                }
            }
        }
        assert_eq!(read_all(&bin, &layout), cubes);
    }
}

#[test]
fn xwr14xx_four_lanes_matches_swra581_with_an_rx_off() {
    for format in [AdcFormat::Complex, AdcFormat::Real] {
        // RX2 (physical index 1) disabled: its lane carries zeros.
        let (text, radar, cubes) = capture(Device::Xwr14xx, 0b1101, format, 2);
        let cfg = parse_cfg(&text, "sim.cfg").unwrap();
        let layout = BinLayout::from_cfg(&cfg, Device::Xwr14xx, &radar).unwrap();
        assert_eq!(
            (layout.lanes, layout.slots, layout.rx_slots.clone()),
            (4, 4, vec![0, 2, 3])
        );
        assert_eq!(
            layout.channel_order,
            ChannelOrder::Interleaved,
            "SDK 1.x adcbufCfg ChanInterleave 0"
        );
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("adc_data_Raw_0.bin");
        write_bin(&bin, &layout, &cubes);
        let bytes = std::fs::read(&bin).unwrap();
        let ti = swra581_xwr14xx(&bytes, 16, format == AdcFormat::Real);
        let ns = radar.adc_samples;
        let chirps = radar.chirps_per_frame();
        for (k, cube) in cubes.iter().enumerate() {
            for c in 0..chirps {
                for s in 0..ns {
                    let t = (k * chirps + c) * ns + s;
                    assert_eq!(ti[1][t], (0.0, 0.0), "unused lane is zero");
                    for (rx, lane) in [(0, 0), (1, 2), (2, 3)] {
                        assert_eq!(ti[lane][t], as_c(cube[(c * 3 + rx) * ns + s]));
                    }
                }
            }
        }
        assert_eq!(read_all(&bin, &layout), cubes);
    }
}

#[test]
fn xwr18xx_two_and_four_lanes_match_raw_data_reader() {
    let (text, radar, cubes) = capture(Device::Xwr18xx, 0xF, AdcFormat::Complex, 2);
    let cfg = parse_cfg(&text, "sim.cfg").unwrap();
    for lanes in [2, 4] {
        let layout = BinLayout::from_cfg(&cfg, Device::Xwr18xx, &radar)
            .unwrap()
            .with_lanes(lanes)
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("adc_data.bin");
        write_bin(&bin, &layout, &cubes);
        let bytes = std::fs::read(&bin).unwrap();
        let fb = layout.frame_bytes();
        for (k, cube) in cubes.iter().enumerate() {
            let ti = raw_data_reader_frame(
                &bytes[k * fb..(k + 1) * fb],
                lanes,
                radar.chirps_per_frame(),
                4,
                radar.adc_samples,
            );
            let ours: Vec<C> = cube.iter().map(|&v| as_c(v)).collect();
            assert_eq!(ti, ours, "{lanes} lanes, frame {k}");
        }
        assert_eq!(read_all(&bin, &layout), cubes);
    }
}

#[test]
fn hand_made_bytes_decode_as_documented() {
    // 16xx, 2 lanes, complex, one chirp of 1 RX x 4 samples: words I0 I1 Q0 Q1 I2 I3 Q2 Q3.
    let mut r = RadarConfig::preset("iwr1443").unwrap();
    r.tx.truncate(1);
    r.tx_order = vec![];
    r.rx.truncate(1);
    r.chirp_loops = 1;
    r.adc_samples = 4;
    r.adc_sample_rate_hz = 0.1e6;
    r.bandwidth_hz = 1e9;
    r.chirp_period_s = 50e-6;
    r.max_range_m = 0.1;
    r.validate().unwrap();
    let layout = BinLayout::for_device(Device::Xwr16xx, &r).unwrap();
    let words: [i16; 8] = [10, 11, -20, -21, 12, 13, -22, -23];
    let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
    let mut out = vec![ComplexI16::default(); 4];
    layout.decode(&bytes, &mut out).unwrap();
    assert_eq!(
        out,
        [
            ComplexI16::new(10, -20),
            ComplexI16::new(11, -21),
            ComplexI16::new(12, -22),
            ComplexI16::new(13, -23)
        ]
    );
    layout
        .clone()
        .with_iq_order(IqOrder::QFirst)
        .decode(&bytes, &mut out)
        .unwrap();
    assert_eq!(out[0], ComplexI16::new(-20, 10));
}

fn small_capture(
    dir: &Path,
    frames: usize,
    extra: &[u8],
) -> (
    std::path::PathBuf,
    std::path::PathBuf,
    BinLayout,
    Vec<Vec<ComplexI16>>,
) {
    let (text, radar, cubes) = capture(Device::Xwr16xx, 0xF, AdcFormat::Complex, frames);
    let cfg_path = dir.join("profile.cfg");
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = parse_cfg(&text, "profile.cfg").unwrap();
    let layout = BinLayout::from_cfg(&cfg, Device::Xwr16xx, &radar).unwrap();
    let bin = dir.join("adc_data.bin");
    write_bin(&bin, &layout, &cubes);
    let mut f = std::fs::OpenOptions::new().append(true).open(&bin).unwrap();
    std::io::Write::write_all(&mut f, extra).unwrap();
    (bin, cfg_path, layout, cubes)
}

#[test]
fn open_capture_reads_frame_by_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (bin, cfg, layout, cubes) = small_capture(dir.path(), 3, &[]);
    let mut cap = open_capture(&bin, &cfg, &CaptureOptions::default()).unwrap();
    assert_eq!(cap.device, Device::Xwr16xx);
    assert_eq!(cap.reader.complete_frames(), Some(3));
    assert_eq!(cap.radar.samples_per_frame(), layout.cube_len());
    let mut cube = vec![ComplexI16::default(); cap.radar.samples_per_frame()];
    for (k, want) in cubes.iter().enumerate() {
        let f = cap.reader.read_frame(&mut cube).unwrap().unwrap();
        assert_eq!(
            (f.index, f.offset, f.lost_samples),
            (k as u64, (k * layout.frame_bytes()) as u64, 0)
        );
        assert_eq!(&cube, want);
    }
    assert_eq!(cap.reader.read_frame(&mut cube).unwrap(), None);
}

#[test]
fn truncated_file_returns_complete_frames_then_names_the_offset() {
    let dir = tempfile::tempdir().unwrap();
    let (bin, cfg, layout, cubes) =
        small_capture(dir.path(), 2, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    let fb = layout.frame_bytes();
    let mut cap = open_capture(&bin, &cfg, &CaptureOptions::default()).unwrap();
    assert_eq!(cap.reader.tail_bytes(), Some(12));
    let mut cube = vec![ComplexI16::default(); layout.cube_len()];
    for want in &cubes {
        cap.reader.read_frame(&mut cube).unwrap().unwrap();
        assert_eq!(&cube, want);
    }
    let e = cap.reader.read_frame(&mut cube).unwrap_err();
    match &e {
        BinError::Truncated {
            frame,
            offset,
            have,
            need,
            ..
        } => {
            assert_eq!((*frame, *offset, *have, *need), (2, 2 * fb as u64, 12, fb));
        }
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("adc_data.bin") && msg.contains(&format!("byte offset {}", 2 * fb)),
        "{msg}"
    );
    assert_eq!(
        cap.reader.read_frame(&mut cube).unwrap(),
        None,
        "ends after the error"
    );

    // Misaligned: the file ends inside a sample.
    let dir2 = tempfile::tempdir().unwrap();
    let (bin, cfg, _, _) = small_capture(dir2.path(), 1, &[1, 2, 3]);
    let cap = open_capture(&bin, &cfg, &CaptureOptions::default()).unwrap();
    let last = cap.reader.frames().last().unwrap().unwrap_err().to_string();
    assert!(
        last.contains("misaligned by 3 bytes of a 4-byte sample"),
        "{last}"
    );

    // Zero-fill policy: the partial frame comes back flagged.
    let opts = CaptureOptions {
        tail: TailPolicy::ZeroFill,
        ..Default::default()
    };
    let (bin, cfg, _, _) = small_capture(dir.path(), 2, &[0; 400]);
    let frames: Vec<_> = open_capture(&bin, &cfg, &opts)
        .unwrap()
        .reader
        .frames()
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(frames.len(), 3);
    let tail = frames[2].0;
    // 400 bytes = 100 complex samples of chirp 0 / RX 0 (64 samples) and RX 1 (36)
    assert_eq!(tail.lost_samples as usize, layout.cube_len() - 100);
    assert_eq!(tail.flags(), FLAG_LOST_SAMPLES);
}

#[test]
fn too_short_and_wrong_cfg() {
    let dir = tempfile::tempdir().unwrap();
    let (bin, cfg, layout, _) = small_capture(dir.path(), 1, &[]);
    // cut to less than one frame
    let bytes = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &bytes[..1000]).unwrap();
    let e = open_capture(&bin, &cfg, &CaptureOptions::default()).unwrap_err();
    assert!(
        matches!(e, BinError::NoFrame { len: 1000, need, .. } if need == layout.frame_bytes()),
        "{e}"
    );
    // an empty file
    std::fs::write(&bin, b"").unwrap();
    assert!(open_capture(&bin, &cfg, &CaptureOptions::default()).is_err());
    // a bad cfg comes through with its line
    std::fs::write(&cfg, "channelCfg 15 3 0\nadcCfg 2 1\nprofileCfg 0 77\n").unwrap();
    let e = open_capture(&bin, &cfg, &CaptureOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("profile.cfg:3: `profileCfg`: expects 14 arguments"),
        "{e}"
    );
    // a missing file
    let e = open_capture(
        &dir.path().join("none.bin"),
        &cfg,
        &CaptureOptions::default(),
    );
    assert!(e.is_err());
    // lanes the DCA1000 does not have
    let opts = CaptureOptions {
        lanes: Some(3),
        ..Default::default()
    };
    let (bin, cfg, _, _) = small_capture(dir.path(), 1, &[]);
    let e = open_capture(&bin, &cfg, &opts).unwrap_err().to_string();
    assert!(e.contains("3 LVDS lanes"), "{e}");
}
