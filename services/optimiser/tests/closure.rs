//! Loop closing replayed on a recorded warehouse flight: every accepted edge is a true revisit
//! against ground truth (precision 1.00), reverse-direction revisits are closed, and loop
//! closure does not make the yaw worse.
//!
//! `tests/data/warehouse2_seed1_480.seq`: the optimiser's inputs (keypoints, odometry, DSP
//! descriptors) and the ground truth of the first 480 frames of warehouse flight 2, seed 1,
//! written by `cargo run --release --example loop_closure_offline -- RUN_DIR --export FILE`
//! (keypoints rounded to 1 cm). The flight flies aisle 0 towards +x in frames 0–135 and back
//! towards −x from frame ~440.

use egoradar_optimiser::offline::{parse_sequence, replay, Record};
use egoradar_optimiser::{parse_g2o_graph, ClosureConfig, LoopKind};
use egoradar_types::frames::wrap_angle;
use egoradar_types::Se2;
use std::collections::HashMap;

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
    let gt: HashMap<u64, Se2> = records
        .iter()
        .filter_map(|r| match r {
            Record::GroundTruth(t, p) => Some((*t, *p)),
            _ => None,
        })
        .collect();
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
