//! g2o reading, writing and the CLI entry point.

use egoradar_optimiser::synth::{manhattan, ManhattanConfig};
use egoradar_optimiser::{
    format_g2o, optimize_g2o, parse_g2o, read_g2o, InitMethod, OptimiserError, SolverOptions,
};

const SMALL: &str = "\
# a triangle
VERTEX_SE2 0 0 0 0
VERTEX_SE2 1 1.1 0.05 0.02
VERTEX_SE2 2 1.0 1.0 1.6
FIX 0
EDGE_SE2 0 1 1 0 0 500 0 0 500 0 5000
EDGE_SE2 1 2 0 1 1.5707963267948966 500 0 0 500 0 5000
EDGE_SE2 2 0 -1 1 1.5707963267948966 100 0 0 100 0 1000 # loop
";

#[test]
fn reads_the_small_file() {
    let (g, warnings) = parse_g2o(SMALL).unwrap();
    assert!(warnings.is_empty());
    assert_eq!((g.vertices.len(), g.edges.len()), (3, 3));
    assert!(g.vertices[0].fixed && !g.vertices[1].fixed);
    assert_eq!(g.edges[2].information[2][2], 1000.0);
    assert_eq!(g.edges[1].information[0][1], 0.0);
}

#[test]
fn round_trip_is_lossless() {
    let s = manhattan(&ManhattanConfig {
        poses: 200,
        loop_edges: 150,
        seed: 5,
        ..ManhattanConfig::default()
    });
    let mut g = s.graph.clone();
    // An information matrix with off-diagonal terms survives as its upper triangle.
    g.edges[3].information = [[4.0, 0.5, -0.25], [0.5, 3.0, 0.125], [-0.25, 0.125, 9.0]];
    let text = format_g2o(&g);
    let (back, w) = parse_g2o(&text).unwrap();
    assert!(w.is_empty());
    assert_eq!(back.vertices, g.vertices);
    assert_eq!(back.edges, g.edges);
    assert_eq!(format_g2o(&back), text);
}

#[test]
fn unknown_tags_warn_and_comments_are_skipped() {
    let text = format!("{SMALL}VERTEX_XY 7 1 2\nEDGE_SE2_XY 1 7 0.5 0.5 1 0 1\nVERTEX_XY 8 1 2\n\n   # indented comment\n");
    let (g, warnings) = parse_g2o(&text).unwrap();
    assert_eq!(g.vertices.len(), 3);
    assert_eq!(warnings.len(), 2, "{warnings:?}");
    assert!(
        warnings[1].contains("VERTEX_XY") && warnings[1].contains("2 line"),
        "{warnings:?}"
    );
}

#[test]
fn vertices_after_edges_are_accepted() {
    let text = "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nFIX 0\nVERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n";
    let (g, _) = parse_g2o(text).unwrap();
    assert_eq!(g.edges.len(), 1);
    assert!(g.vertices[0].fixed);
}

#[test]
fn bad_lines_name_the_line() {
    let cases = [
        ("VERTEX_SE2 0 0 0\n", 1, "needs 3 values"),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 x 0 0 0\n",
            2,
            "not an integer",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 1 0 0\n",
            2,
            "duplicate vertex 0",
        ),
        ("VERTEX_SE2 0 0 0 nan\n", 1, "non-finite"),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\n\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n",
            4,
            "needs 9 values",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 1 1 0 0 -1 0 0 1 0 1\n",
            3,
            "positive semi-definite",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 0 1 0 0 1 0 0 1 0 1\n",
            2,
            "to itself",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 1 1 zero 0 1 0 0 1 0 1\n",
            3,
            "not a number",
        ),
        ("VERTEX_SE2 0 0 0 0\nFIX 3\n", 2, "FIX of unknown vertex 3"),
        ("FIX\n", 1, "at least one"),
    ];
    for (text, line, needle) in cases {
        let e = parse_g2o(text).unwrap_err();
        assert_eq!(e.line, line, "{text:?}: {e}");
        assert!(e.to_string().contains(needle), "{text:?}: {e}");
        assert!(
            e.to_string().starts_with(&format!("g2o line {line}:")),
            "{e}"
        );
    }
}

#[test]
fn optimize_g2o_writes_the_result_and_reports_json() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.g2o");
    let output = dir.path().join("out.g2o");
    let s = manhattan(&ManhattanConfig {
        poses: 300,
        loop_edges: 300,
        seed: 2,
        ..ManhattanConfig::default()
    });
    std::fs::write(
        &input,
        format!("{}UNKNOWN_TAG 1 2 3\n", format_g2o(&s.graph)),
    )
    .unwrap();
    let report = optimize_g2o(
        &input,
        &output,
        &SolverOptions::default(),
        InitMethod::default(),
    )
    .unwrap()
    .solve;
    assert!(report.converged && report.final_chi2 < report.initial_chi2);
    assert_eq!(report.warnings.len(), 1);
    let json: serde_json::Value = serde_json::to_value(&report).unwrap();
    for key in [
        "initial_chi2",
        "final_chi2",
        "iterations",
        "converged",
        "reason",
    ] {
        assert!(json.get(key).is_some(), "{key} missing in {json}");
    }
    let (out, _) = read_g2o(&output).unwrap();
    assert_eq!(out.vertices.len(), 300);
    assert!((out.chi2() - report.final_chi2).abs() <= 1e-6 * report.final_chi2);
    // Optimising the optimum changes nothing much.
    let again = optimize_g2o(
        &output,
        &output,
        &SolverOptions::default(),
        InitMethod::None,
    )
    .unwrap()
    .solve;
    assert!(again.initial_chi2 <= report.final_chi2 * (1.0 + 1e-9));
}

#[test]
fn missing_and_bad_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.g2o");
    let e = optimize_g2o(
        &missing,
        &dir.path().join("o.g2o"),
        &SolverOptions::default(),
        InitMethod::default(),
    )
    .unwrap_err();
    assert!(
        matches!(e, OptimiserError::Io { .. }) && e.to_string().contains("missing.g2o"),
        "{e}"
    );
    let bad = dir.path().join("bad.g2o");
    std::fs::write(
        &bad,
        "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 9 1 0 0 -1 0 0 1 0 1\n",
    )
    .unwrap();
    let e = optimize_g2o(
        &bad,
        &dir.path().join("o.g2o"),
        &SolverOptions::default(),
        InitMethod::default(),
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("bad.g2o") && msg.contains("line 2"), "{msg}");
    assert!(!dir.path().join("o.g2o").exists());
}
