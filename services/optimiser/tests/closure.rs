//! Loop closing replayed on a recorded warehouse flight: every accepted edge is a true revisit
//! against ground truth (precision 1.00), reverse-direction revisits are closed, and loop
//! closure does not make the yaw worse.
//!
//! `tests/data/warehouse2_seed1_480.seq`: the optimiser's inputs (keypoints, odometry, DSP
//! descriptors) and the ground truth of the first 480 frames of warehouse flight 2, seed 1,
//! written by `cargo run --release --example loop_closure_offline -- RUN_DIR --export FILE`
//! (keypoints rounded to 1 cm). The flight flies aisle 0 towards +x in frames 0–135 and back
//! towards −x from frame ~440. `tests/data/warehouse2_seed3_575.seq`: the same for the first
//! 575 frames of flight 2, seed 3, where the aisle 0 flown back (frames ~530–570) matches
//! only along the aisle.

use egoradar_optimiser::offline::{ground_truth, parse_sequence, replay, Record};
use egoradar_optimiser::{parse_g2o_graph, ClosureConfig, LoopKind};
use egoradar_types::frames::wrap_angle;
use egoradar_types::Se2;

fn sequence() -> Vec<Record> {
    let text = include_str!("data/warehouse2_seed1_480.seq");
    parse_sequence(text).unwrap()
}

#[test]
fn a_reverse_revisit_closes_with_every_edge_true() {
    let records = sequence();
    let r = replay(&records, &ClosureConfig::default()).unwrap();
    assert_eq!(r.frames, 481);
    assert!(r.score.edges >= 1, "{:?}", r.score);
    assert_eq!(r.score.true_edges, r.score.edges, "{:?}", r.score);
    assert!(
        r.loops.iter().any(|l| l.kind == LoopKind::PlaceReverse),
        "{:?}",
        r.counts
    );
    assert!(
        r.ate_yaw_deg <= r.ate_yaw_odometry_deg,
        "{} > {}",
        r.ate_yaw_deg,
        r.ate_yaw_odometry_deg
    );

    // The same check on the g2o file the optimiser writes: each non-consecutive edge against
    // the ground truth of its two vertices (ids are frame indices, stamps 200 ms apart).
    let gt = ground_truth(&records);
    let g = parse_g2o_graph(&r.g2o).unwrap();
    let mut loops = 0;
    for e in &g.graph.edges {
        let (a, b) = (g.graph.vertices[e.from].id, g.graph.vertices[e.to].id);
        if b.abs_diff(a) == 1 {
            continue;
        }
        loops += 1;
        let stamp = |id: i64| id as u64 * 200_000_000;
        let (ga, gb) = (gt[&stamp(a)], gt[&stamp(b)]);
        let truth = ga.inverse().compose(&gb);
        let err = truth.inverse().compose(&e.measurement);
        assert!(
            err.x.hypot(err.y) < 0.5 && wrap_angle(err.yaw).abs() < 3f64.to_radians(),
            "edge {a} -> {b}: {:?} against the truth {truth:?}",
            e.measurement
        );
    }
    assert_eq!(loops, r.score.edges);
}

#[test]
fn without_the_place_detector_seed_001s_rule_closes_nothing_here() {
    // Flight 2 has no same-direction revisit of 50 frames: the seed's rule alone finds no loop.
    let mut cfg = ClosureConfig::default();
    cfg.place.enabled = false;
    let r = replay(&sequence(), &cfg).unwrap();
    assert_eq!(r.score.edges, 0, "{:?}", r.counts);
    assert!((r.ate_yaw_deg - r.ate_yaw_odometry_deg).abs() < 1e-9);
}

#[test]
fn a_malformed_sequence_is_an_error() {
    assert!(parse_sequence("K 5 1.0").is_err());
    assert!(parse_sequence("O 1 2 3").is_err());
    assert!(parse_sequence("X 1 2").is_err());
    assert!(parse_sequence("G 1 a b c").is_err());
    assert!(parse_sequence("\n\n").unwrap().is_empty());
}

#[test]
fn a_match_ambiguous_along_the_aisle_still_fixes_the_heading_and_the_offset_across_it() {
    let records = parse_sequence(include_str!("data/warehouse2_seed3_575.seq")).unwrap();
    let gt = ground_truth(&records);
    let cfg = ClosureConfig::default();
    let r = replay(&records, &cfg).unwrap();
    // Edges across the aisle carry a covariance long along it (the other edges are round).
    let mut aisle_edges = 0;
    for l in &r.loops {
        let c = &l.closure;
        let cov = c.covariance;
        let (a, b, d) = (cov[0], cov[1], cov[4]);
        let root = (0.25 * (a - d).powi(2) + b * b).sqrt();
        let (big, small) = (0.5 * (a + d) + root, 0.5 * (a + d) - root);
        if big < 4.0 * small {
            continue;
        }
        aisle_edges += 1;
        assert!(
            (big.sqrt() - cfg.place.aisle.sigma_along_m).abs() < 0.01,
            "{cov:?}"
        );
        // The error across the aisle (along the small axis, in the newer frame) and in
        // heading is that of a good match.
        let truth = gt[&c.from_stamp_ns].inverse().compose(&gt[&c.to_stamp_ns]);
        let err = truth
            .inverse()
            .compose(&Se2::new(c.dx_m, c.dy_m, c.dyaw_rad));
        let angle = 0.5 * (2.0 * b).atan2(a - d) + std::f64::consts::FRAC_PI_2;
        let across = err.x * angle.cos() + err.y * angle.sin();
        assert!(across.abs() < 0.3, "across the aisle {across} m: {c:?}");
        assert!(wrap_angle(err.yaw).abs() < 2f64.to_radians(), "{c:?}");
    }
    assert!(aisle_edges >= 1, "{:?}", r.counts);
    assert!(r.ate_yaw_deg <= r.ate_yaw_odometry_deg);

    // Refused as ambiguous without it.
    let mut strict = cfg.clone();
    strict.place.aisle.enabled = false;
    let s = replay(&records, &strict).unwrap();
    assert!(
        s.score.edges < r.score.edges,
        "{:?} vs {:?}",
        s.score,
        r.score
    );
}
