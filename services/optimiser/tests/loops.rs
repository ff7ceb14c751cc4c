//! Loop detection: a planted revisit is found, a sequence that never revisits yields nothing.

use egoradar_optimiser::loops::{
    cosine_distance, detect_in_matrix, naive_runs, similarity_matrix, LoopDetector,
    LoopDetectorConfig,
};
use egoradar_optimiser::synth::Rng;

fn random_unit(rng: &mut Rng, d: usize) -> Vec<f32> {
    (0..d).map(|_| rng.normal() as f32).collect()
}

/// A place signature drifting slowly along the path (consecutive frames alike), with sensor
/// noise per frame; frames `revisit_at..revisit_at+len` revisit the places seen at
/// `first..first+len`.
fn sequence(n: usize, revisit: Option<(usize, usize, usize)>, seed: u64) -> Vec<Vec<f32>> {
    let d = 32;
    let mut rng = Rng::new(seed);
    let mut place = random_unit(&mut rng, d);
    let mut places = Vec::with_capacity(n);
    for _ in 0..n {
        // A new place every frame, correlated with the previous one.
        let step = random_unit(&mut rng, d);
        for (p, s) in place.iter_mut().zip(&step) {
            *p = 0.8 * *p + 0.6 * s;
        }
        places.push(place.clone());
    }
    if let Some((first, at, len)) = revisit {
        for k in 0..len {
            places[at + k] = places[first + k].clone();
        }
    }
    places
        .into_iter()
        .map(|p| {
            let noise = random_unit(&mut rng, d);
            p.iter().zip(&noise).map(|(a, b)| a + 0.1 * b).collect()
        })
        .collect()
}

fn cfg() -> LoopDetectorConfig {
    LoopDetectorConfig {
        threshold: 0.1,
        ..LoopDetectorConfig::default()
    }
}

#[test]
fn finds_a_planted_revisit_of_60_frames() {
    let descs = sequence(600, Some((100, 400, 60)), 1);
    let mut det = LoopDetector::new(cfg()).unwrap();
    let mut found = Vec::new();
    for (i, d) in descs.iter().enumerate() {
        found.extend(det.push(1_000 + i as u64, d).unwrap());
    }
    assert!(!found.is_empty(), "no loop found");
    for c in &found {
        assert_eq!(c.offset, 300, "{c:?}");
        assert!(
            (400..460).contains(&c.query) && c.matched == c.query - 300,
            "{c:?}"
        );
        assert!(c.run_length >= 50 && c.similarity < 0.1);
        assert_eq!(c.query_stamp_ns, 1_000 + c.query as u64);
    }
    // Once at 50, once more at 75 would need 75 frames: a 60-frame run yields one candidate.
    assert_eq!(found.len(), 1, "{found:?}");
}

#[test]
fn finds_nothing_without_a_revisit() {
    let descs = sequence(800, None, 2);
    let mut det = LoopDetector::new(cfg()).unwrap();
    for (i, d) in descs.iter().enumerate() {
        assert!(
            det.push(i as u64, d).unwrap().is_empty(),
            "false loop at frame {i}"
        );
    }
}

#[test]
fn a_revisit_shorter_than_min_run_is_not_a_loop() {
    let descs = sequence(500, Some((50, 300, 40)), 3);
    let mut det = LoopDetector::new(cfg()).unwrap();
    let n: usize = descs
        .iter()
        .enumerate()
        .map(|(i, d)| det.push(i as u64, d).unwrap().len())
        .sum();
    assert_eq!(n, 0);
}

#[test]
fn a_half_speed_revisit_is_not_a_sub_diagonal_run() {
    // A revisit at half speed smears over neighbouring offsets: each old frame is seen twice.
    let mut descs = sequence(700, None, 4);
    for k in 0..120 {
        descs[450 + k] = descs[100 + k / 2].clone();
    }
    let c = LoopDetectorConfig {
        min_run: 20,
        threshold: 0.05,
        emit_every: 0,
        suppress_radius: 200,
        ..cfg()
    };
    let mut det = LoopDetector::new(c).unwrap();
    let mut found = Vec::new();
    for (i, d) in descs.iter().enumerate() {
        found.extend(det.push(i as u64, d).unwrap());
    }
    // A half-speed revisit never stays on one sub-diagonal for 20 frames, so nothing fires:
    // runs are "consecutive frames on one sub-diagonal", as in seed 001.
    assert!(found.is_empty(), "{found:?}");
}

#[test]
fn matrix_scan_agrees_with_the_incremental_detector() {
    let descs = sequence(500, Some((60, 300, 80)), 5);
    let m = similarity_matrix(&descs, 1000).unwrap();
    assert!((m[3 * 500 + 7] - cosine_distance(&descs[3], &descs[7])).abs() < 1e-7);
    assert!(m[8 * 500 + 8].abs() < 1e-6);
    let offline = detect_in_matrix(&m, 500, &cfg()).unwrap();
    let mut det = LoopDetector::new(cfg()).unwrap();
    let mut online = Vec::new();
    for (i, d) in descs.iter().enumerate() {
        online.extend(det.push(i as u64, d).unwrap());
    }
    assert_eq!(offline.len(), online.len());
    assert_eq!(offline.len(), 2, "{offline:?}"); // at 50 and at 75 frames
    for (a, b) in offline.iter().zip(&online) {
        assert_eq!(
            (a.query, a.matched, a.run_length),
            (b.query, b.matched, b.run_length)
        );
    }
    // The naive baseline sees the same run at the run's last frame.
    let hist: Vec<Vec<f32>> = descs[..349].to_vec();
    let naive = naive_runs(&hist, &descs[349], &cfg());
    assert_eq!(naive, vec![(240, 50)]);
}

#[test]
fn bad_descriptors_are_errors_but_keep_frames_aligned() {
    let mut det = LoopDetector::new(cfg()).unwrap();
    assert!(det.push(0, &[1.0; 31]).is_err());
    assert!(det.push(1, &[0.0; 32]).is_err());
    let mut nan = vec![1.0f32; 32];
    nan[3] = f32::NAN;
    assert!(det.push(2, &nan).is_err());
    assert!(det.push(3, &[1.0; 32]).unwrap().is_empty());
    assert_eq!(det.len(), 4);
    assert_eq!(det.stamp(3), Some(3));
    assert!(LoopDetector::new(LoopDetectorConfig { dim: 0, ..cfg() }).is_err());
    assert!(LoopDetector::new(LoopDetectorConfig {
        threshold: f32::NAN,
        ..cfg()
    })
    .is_err());
    assert!(LoopDetector::new(LoopDetectorConfig {
        min_gap: 0,
        ..cfg()
    })
    .is_err());
    assert!(similarity_matrix(&vec![vec![1.0; 32]; 20], 10).is_err());
    assert!(detect_in_matrix(&[0.0; 5], 2, &cfg()).is_err());
    assert_eq!(cosine_distance(&[0.0, 0.0], &[1.0, 0.0]), 1.0);
}

#[test]
fn two_threads_give_the_same_answer() {
    let descs = sequence(9000, Some((500, 8000, 70)), 6);
    let mut a = LoopDetector::new(cfg()).unwrap();
    let mut b = LoopDetector::new(LoopDetectorConfig {
        threads: 2,
        ..cfg()
    })
    .unwrap();
    let (mut fa, mut fb) = (Vec::new(), Vec::new());
    for (i, d) in descs.iter().enumerate() {
        fa.extend(a.push(i as u64, d).unwrap());
        fb.extend(b.push(i as u64, d).unwrap());
    }
    assert_eq!(fa, fb);
    assert!(fa.iter().any(|c| c.offset == 7500));
}

/// A path out and back along the same line: frames 0..40 at x = 0..39 m, frames 40..80 retrace
/// x = 0..39 m. Descriptors are the place's signature (plus noise), so every true revisit
/// matches and nothing else does, except where the test plants false matches.
#[test]
fn descriptor_precision_and_recall_count_true_revisits_from_ground_truth() {
    use egoradar_optimiser::revisit_precision_recall;
    let mut rng = Rng::new(7);
    let places: Vec<Vec<f32>> = (0..40).map(|_| random_unit(&mut rng, 32)).collect();
    let mut descriptors = Vec::new();
    let mut poses = Vec::new();
    for k in 0..80 {
        let place = &places[k % 40];
        descriptors.push(
            place
                .iter()
                .map(|v| v + 0.01 * rng.normal() as f32)
                .collect::<Vec<_>>(),
        );
        poses.push([(k % 40) as f64, 0.0, 0.0]);
    }
    let refs: Vec<&[f32]> = descriptors.iter().map(|d| d.as_slice()).collect();
    // 0.5 m radius: only the same place is a revisit; 40 true pairs (k, k + 40).
    let s = revisit_precision_recall(&refs, &poses, 0.1, 20, 0.5, 0.35).unwrap();
    assert_eq!(s.revisits, 40);
    assert_eq!((s.matches, s.true_matches), (40, 40));
    assert_eq!(
        (s.precision, s.recall, s.average_precision),
        (1.0, 1.0, 1.0)
    );

    // The same place facing the other way is not a revisit (yaw beyond 20°): recall stays 1,
    // precision drops to the share of true pairs among the matches.
    for p in poses.iter_mut().skip(60) {
        p[2] = std::f64::consts::PI;
    }
    let s = revisit_precision_recall(&refs, &poses, 0.1, 20, 0.5, 0.35).unwrap();
    assert_eq!((s.revisits, s.matches, s.true_matches), (20, 40, 20));
    assert!((s.precision - 0.5).abs() < 1e-12 && (s.recall - 1.0).abs() < 1e-12);
    assert!(
        s.average_precision < 1.0 && s.average_precision > 0.25,
        "{}",
        s.average_precision
    );

    // A threshold nothing passes: no matches, precision by convention 1, recall 0.
    let s = revisit_precision_recall(&refs, &poses, 1e-9, 20, 0.5, 0.35).unwrap();
    assert_eq!((s.matches, s.precision, s.recall), (0, 1.0, 0.0));

    // Mismatched inputs are an error, not a panic.
    assert!(revisit_precision_recall(&refs[..10], &poses, 0.1, 20, 0.5, 0.35).is_err());
}

#[test]
fn a_reverse_revisit_runs_along_an_anti_diagonal() {
    // Frames 400..430 pass the places of frames 150..120 again, in the reverse order.
    let mut descs = sequence(600, None, 8);
    for k in 0..30 {
        descs[400 + k] = descs[150 - k].clone();
    }
    let c = LoopDetectorConfig {
        min_run: 10,
        emit_every: 0,
        reverse: true,
        ..cfg()
    };
    let mut det = LoopDetector::new(c).unwrap();
    let mut found = Vec::new();
    for (i, d) in descs.iter().enumerate() {
        found.extend(det.push(i as u64, d).unwrap());
    }
    assert!(!found.is_empty(), "no loop found");
    for f in &found {
        assert!(f.reverse, "{f:?}");
        assert_eq!(f.query + f.matched, 550, "{f:?}");
        assert!((400..430).contains(&f.query), "{f:?}");
        assert_eq!(f.run_length, 10);
    }
    assert_eq!(found.len(), 1, "{found:?}");
    // Without `reverse` the same sequence yields nothing: no sub-diagonal run.
    let mut det = LoopDetector::new(LoopDetectorConfig {
        reverse: false,
        ..c
    })
    .unwrap();
    let n: usize = descs
        .iter()
        .enumerate()
        .map(|(i, d)| det.push(i as u64, d).unwrap().len())
        .sum();
    assert_eq!(n, 0);
}
