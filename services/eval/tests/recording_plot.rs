//! The figure of a recorded run, from synthetic decoded data: PNG size, where a range-azimuth
//! cell lands and in what colour, detections mapped into the world, and bad input.

use egoradar_eval::recording_plot::{
    db_colour, place_scans, power_db, ramp_colour, select_frame, AzimuthGrid, EstimateFrame,
    RadarPoint, RangeAzimuthFrame, RangeAzimuthMap, Scan,
};
use egoradar_eval::{
    plot_recording, RecordingData, RecordingPlotError, RecordingPlotOptions, TextMode,
};
use egoradar_types::TumPose;
use std::path::Path;

const DT_NS: u64 = 100_000_000;

fn pose(k: u64, x: f64, y: f64, yaw: f64) -> TumPose {
    TumPose {
        stamp_ns: k * DT_NS,
        x,
        y,
        z: 0.0,
        yaw,
    }
}

/// A 0.1 m × 1° map, -60°..60°, 64 range bins, flat at 1e-4 with one cell at 5 m / 20°
/// 40 dB above it.
fn map_with_one_cell(stamp_ns: u64) -> RangeAzimuthMap {
    let (n_range, n_azimuth) = (64, 121);
    let mut power = vec![1e-4f32; n_range * n_azimuth];
    power[50 * n_azimuth + 80] = 1.0;
    RangeAzimuthMap {
        stamp_ns,
        n_range,
        n_azimuth,
        range_bin_m: 0.1,
        grid: AzimuthGrid::Angle {
            first_rad: (-60.0f64).to_radians(),
            step_rad: 1.0f64.to_radians(),
        },
        power,
    }
}

/// A straight run along x past a row of pillars at y = ±1.5 m; the estimate 1 cm off.
fn corridor(frames: u64, with_gt: bool) -> RecordingData {
    let pillars: Vec<[f64; 2]> = (0..6)
        .flat_map(|i| [[1.0 + 2.0 * i as f64, 1.5], [2.0 + 2.0 * i as f64, -1.5]])
        .collect();
    let gt: Vec<TumPose> = (0..frames)
        .map(|k| pose(k, 0.05 * k as f64, 0.0, 0.0))
        .collect();
    let est: Vec<TumPose> = gt.iter().map(|p| TumPose { y: 0.01, ..*p }).collect();
    let scans = gt
        .iter()
        .map(|p| Scan {
            stamp_ns: p.stamp_ns,
            points: pillars
                .iter()
                .map(|q| {
                    let (dx, dy) = (q[0] - p.x, q[1] - p.y);
                    RadarPoint::polar(dx.hypot(dy), dy.atan2(dx))
                })
                .filter(|d| d.azimuth_rad.abs() < 1.0)
                .collect(),
        })
        .collect();
    RecordingData {
        ground_truth: if with_gt { gt } else { Vec::new() },
        estimate: est,
        estimate_frame: EstimateFrame::Odom,
        odometry: Vec::new(),
        scans,
        scans_name: "detections".into(),
        range_azimuth: Some(RangeAzimuthFrame {
            index: frames as usize / 2,
            frames: frames as usize,
            map: map_with_one_cell(frames / 2 * DT_NS),
            detections: vec![RadarPoint::polar(5.0, 20f64.to_radians())],
        }),
    }
}

fn rgb(img: &image::RgbImage, (x, y): (i32, i32)) -> [u8; 3] {
    img.get_pixel(x as u32, y as u32).0
}

fn read(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

#[test]
fn renders_the_requested_size_with_and_without_text() {
    let dir = tempfile::tempdir().unwrap();
    let data = corridor(100, true);
    for (text, (w, h)) in [(TextMode::Auto, (1200, 800)), (TextMode::Off, (640, 480))] {
        let path = dir.path().join(format!("{w}.png"));
        let info = plot_recording(
            &path,
            &data,
            &RecordingPlotOptions {
                width: w,
                height: h,
                text,
                title: "synthetic corridor".into(),
                ..Default::default()
            },
        )
        .unwrap();
        let img = read(&path);
        assert_eq!(img.dimensions(), (w, h));
        assert_eq!(info.evaluated_frames, 100);
        // Every pillar seen in every frame it is in view, all placed in the world.
        let seen: usize = data.scans.iter().map(|s| s.points.len()).sum();
        assert_eq!(info.map_points, seen);
        assert!(info.heatmap.is_some());
        if text == TextMode::Off {
            assert!(!info.text_rendered);
        }
    }
}

#[test]
fn a_cell_at_5_m_and_20_deg_lands_where_it_should_in_the_top_colour() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = corridor(40, true);
    data.range_azimuth.as_mut().unwrap().detections.clear();
    let path = dir.path().join("ra.png");
    let opts = RecordingPlotOptions {
        db_range: 30.0,
        text: TextMode::Off,
        ..Default::default()
    };
    let info = plot_recording(&path, &data, &opts).unwrap();
    let g = info.heatmap.unwrap();
    assert_eq!((g.db_low, g.db_high), (-30.0, 0.0));
    assert!((g.azimuth_left_deg - 60.5).abs() < 1e-9, "{g:?}");
    assert!((g.azimuth_right_deg + 60.5).abs() < 1e-9, "{g:?}");
    let img = read(&path);
    let top = ramp_colour(1.0);
    let bottom = ramp_colour(0.0);
    let cell = g.pixel_of(5.0, 20f64.to_radians());
    assert_eq!(rgb(&img, cell), [top.0, top.1, top.2], "cell at {cell:?}");
    // Positive azimuth (left of the radar) is on the left half of the heatmap; range grows up.
    let centre = g.pixel_of(5.0, 0.0);
    assert!(cell.0 < centre.0 - 50, "{cell:?} {centre:?}");
    assert!(g.pixel_of(6.0, 0.0).1 < centre.1);
    // Its mirror image, a neighbour cell and the background are 40 dB down: the first colour.
    for (r, a) in [(5.0, -20.0), (5.2, 20.0), (5.0, 22.0), (1.0, 0.0)] {
        let p = g.pixel_of(r, f64::to_radians(a));
        assert_eq!(
            rgb(&img, p),
            [bottom.0, bottom.1, bottom.2],
            "{r} m {a} deg at {p:?}"
        );
    }
    // The cell is about 1° × 0.1 m: the top colour covers its middle only.
    let (l, r) = (
        g.pixel_of(5.0, 20.3f64.to_radians()),
        g.pixel_of(5.0, 19.7f64.to_radians()),
    );
    assert_eq!(rgb(&img, l), [top.0, top.1, top.2]);
    assert_eq!(rgb(&img, r), [top.0, top.1, top.2]);
    let outside = g.pixel_of(5.0, 21.0f64.to_radians());
    assert_ne!(rgb(&img, outside), [top.0, top.1, top.2]);
}

#[test]
fn the_colour_scale_runs_from_the_floor_to_the_peak() {
    let (lo, hi) = (-40.0, 0.0);
    let first = ramp_colour(0.0);
    let last = ramp_colour(1.0);
    assert_eq!(db_colour(-80.0, lo, hi), first);
    assert_eq!(db_colour(-40.0, lo, hi), first);
    assert_eq!(db_colour(0.0, lo, hi), last);
    assert_eq!(db_colour(12.0, lo, hi), last);
    assert_eq!(db_colour(f64::NAN, lo, hi), first);
    assert_eq!(db_colour(f64::NEG_INFINITY, lo, hi), first);
    // Brightness grows with power.
    let luma =
        |c: plotters::style::RGBColor| 0.3 * c.0 as f64 + 0.59 * c.1 as f64 + 0.11 * c.2 as f64;
    let mut prev = -1.0;
    for k in 0..=40 {
        let l = luma(db_colour(-40.0 + k as f64, lo, hi));
        assert!(l >= prev - 0.5, "{k}: {l} after {prev}");
        prev = l;
    }
    assert_eq!(power_db(100.0), 20.0);
    assert_eq!(power_db(0.0), f64::NEG_INFINITY);
    assert_eq!(power_db(f32::NAN), f64::NEG_INFINITY);
}

#[test]
fn sine_grids_have_their_cells_at_the_arcsine() {
    let g = AzimuthGrid::Sine {
        first: -0.5,
        step: 0.25,
    };
    let (a, b) = g.edges_rad(2);
    assert!((a - (-0.125f64).asin()).abs() < 1e-12 && (b - 0.125f64.asin()).abs() < 1e-12);
    // Edges beyond ±1 are clamped, not NaN.
    let g = AzimuthGrid::Sine {
        first: -1.0,
        step: 0.5,
    };
    let (a, _) = g.edges_rad(0);
    assert_eq!(a, -std::f64::consts::FRAC_PI_2);
    assert!(AzimuthGrid::from_header(7, 0.0, 0.1).is_err());
}

#[test]
fn scans_are_placed_by_the_pose_of_their_frame() {
    let est = [
        pose(0, 0.0, 0.0, 0.0),
        pose(1, 2.0, 3.0, std::f64::consts::FRAC_PI_2),
    ];
    let scans = [
        Scan {
            stamp_ns: DT_NS,
            points: vec![RadarPoint::polar(1.0, 0.0)],
        },
        // No pose within the tolerance: left out.
        Scan {
            stamp_ns: 5 * DT_NS,
            points: vec![RadarPoint::polar(1.0, 0.0)],
        },
        Scan {
            stamp_ns: 0,
            points: vec![RadarPoint::polar(2.0, std::f64::consts::FRAC_PI_2)],
        },
    ];
    let w = place_scans(&est, &scans, 10_000_000, None);
    assert_eq!(w.len(), 2);
    let near = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]) < 1e-9;
    assert!(w.iter().any(|&p| near(p, [2.0, 4.0])), "{w:?}");
    assert!(w.iter().any(|&p| near(p, [0.0, 2.0])), "{w:?}");
}

#[test]
fn a_real_sensor_run_without_ground_truth_or_maps_still_plots() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = corridor(30, false);
    let path = dir.path().join("nogt.png");
    let info = plot_recording(&path, &data, &RecordingPlotOptions::default()).unwrap();
    assert_eq!(info.evaluated_frames, 0);
    assert!(info.heatmap.is_some());
    data.range_azimuth = None;
    let info = plot_recording(&path, &data, &RecordingPlotOptions::default()).unwrap();
    assert!(info.heatmap.is_none());
    assert_eq!(read(&path).dimensions(), (1600, 1000));
    // A square flight gets the side-by-side layout.
    let mut square = corridor(30, true);
    for (k, p) in square.estimate.iter_mut().enumerate() {
        let a = k as f64 * 0.2;
        (p.x, p.y) = (5.0 * a.cos(), 5.0 * a.sin());
    }
    square.estimate_frame = EstimateFrame::Map;
    square.odometry = square.ground_truth.clone();
    plot_recording(&path, &square, &RecordingPlotOptions::default()).unwrap();
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.png");
    let opts = RecordingPlotOptions::default();
    let empty = RecordingData {
        ground_truth: Vec::new(),
        estimate: Vec::new(),
        estimate_frame: EstimateFrame::Odom,
        odometry: Vec::new(),
        scans: Vec::new(),
        scans_name: "detections".into(),
        range_azimuth: None,
    };
    let e = plot_recording(&path, &empty, &opts).unwrap_err();
    assert!(matches!(e, RecordingPlotError::Empty), "{e}");
    assert!(e.to_string().contains("nothing to plot"));
    assert!(!path.exists());

    let data = corridor(20, true);
    let small = RecordingPlotOptions {
        width: 100,
        height: 50,
        ..RecordingPlotOptions::default()
    };
    let e = plot_recording(&path, &data, &small).unwrap_err();
    assert!(e.to_string().contains("100x50 px is outside"), "{e}");
    let huge = RecordingPlotOptions {
        width: 100_000,
        ..RecordingPlotOptions::default()
    };
    assert!(matches!(
        plot_recording(&path, &data, &huge),
        Err(RecordingPlotError::BadSize { .. })
    ));
    // Poses that are all NaN are no trajectory at all.
    let mut nan = empty.clone();
    nan.estimate = vec![pose(0, f64::NAN, 0.0, 0.0)];
    assert!(matches!(
        plot_recording(&path, &nan, &opts),
        Err(RecordingPlotError::Empty)
    ));
    for bad in [0.0, -3.0, f64::NAN] {
        let o = RecordingPlotOptions {
            db_range: bad,
            ..RecordingPlotOptions::default()
        };
        assert!(matches!(
            plot_recording(&path, &data, &o),
            Err(RecordingPlotError::Option("db_range", _))
        ));
    }

    let mut broken = data.clone();
    broken.range_azimuth.as_mut().unwrap().map.power.pop();
    let e = plot_recording(&path, &broken, &opts).unwrap_err();
    assert!(
        e.to_string().contains("7743 values for 64 x 121 cells"),
        "{e}"
    );
    let mut broken = data.clone();
    broken.range_azimuth.as_mut().unwrap().map.range_bin_m = 0.0;
    assert!(matches!(
        plot_recording(&path, &broken, &opts),
        Err(RecordingPlotError::BadMap(_))
    ));

    // Non-finite poses and points are not drawn and do not break the bounds.
    let mut odd = data.clone();
    odd.estimate[3].x = f64::NAN;
    odd.scans[2]
        .points
        .push(RadarPoint::polar(f64::INFINITY, 0.0));
    plot_recording(&path, &odd, &opts).unwrap();

    // Frame selection: the middle by default, negative from the end, out of range refused.
    assert_eq!(select_frame(None, 9).unwrap(), 4);
    assert_eq!(select_frame(Some(0), 9).unwrap(), 0);
    assert_eq!(select_frame(Some(-1), 9).unwrap(), 8);
    assert_eq!(select_frame(Some(-9), 9).unwrap(), 0);
    for (r, n) in [(Some(9), 9), (Some(-10), 9), (Some(1000), 1)] {
        let e = select_frame(r, n).unwrap_err();
        assert!(
            matches!(e, RecordingPlotError::FrameOutOfRange { .. }),
            "{e}"
        );
        assert!(e.to_string().contains(&format!("has {n}")), "{e}");
    }
    let e = select_frame(Some(0), 0).unwrap_err();
    assert!(e.to_string().contains("no range-azimuth maps"), "{e}");
    assert!(select_frame(None, 0).is_err());
}
