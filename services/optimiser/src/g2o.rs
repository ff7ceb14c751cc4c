//! g2o text files: `VERTEX_SE2 id x y θ`, `EDGE_SE2 i j dx dy dθ I11 I12 I13 I22 I23 I33`
//! (information as its upper triangle, row by row) and `FIX id...`, as g2o, GTSAM and the
//! standard pose-graph data sets (M3500, Intel, ...) write them.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use egoradar_types::frames::Se2;

use crate::graph::{check_information, check_measurement, Mat3, PoseGraph};
use crate::solver::{optimise, SolveReport, SolverOptions};
use crate::OptimiserError;

/// A g2o file that could not be read, naming the line (1-based).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("g2o line {line}: {reason}")]
pub struct G2oError {
    pub line: usize,
    pub reason: String,
}

/// What `egoradar posegraph optimize` prints: the solve report (`initial_chi2`,
/// `final_chi2`, `iterations`, ...) with the parser's warnings among its `warnings`.
pub type Report = SolveReport;

fn err(line: usize, reason: impl Into<String>) -> G2oError {
    G2oError {
        line,
        reason: reason.into(),
    }
}

fn numbers<const N: usize>(line: usize, tag: &str, fields: &[&str]) -> Result<[f64; N], G2oError> {
    if fields.len() != N {
        return Err(err(
            line,
            format!(
                "{tag} needs {N} values after the tag, found {}",
                fields.len()
            ),
        ));
    }
    let mut out = [0.0; N];
    for (o, f) in out.iter_mut().zip(fields) {
        *o = f
            .parse::<f64>()
            .map_err(|_| err(line, format!("{tag}: `{f}` is not a number")))?;
        if !o.is_finite() {
            return Err(err(line, format!("{tag}: non-finite value `{f}`")));
        }
    }
    Ok(out)
}

fn id(line: usize, tag: &str, f: &str) -> Result<i64, G2oError> {
    f.parse::<i64>()
        .map_err(|_| err(line, format!("{tag}: `{f}` is not an integer vertex id")))
}

/// Parse g2o text. Comments (`#`) and blank lines are skipped; tags other than
/// `VERTEX_SE2`, `EDGE_SE2` and `FIX` are ignored with a warning (returned, and logged).
/// Vertices may appear after the edges and FIX lines that use them.
pub fn parse_g2o(text: &str) -> Result<(PoseGraph, Vec<String>), G2oError> {
    let mut graph = PoseGraph::new();
    let mut warnings = Vec::new();
    let mut edges: Vec<(usize, i64, i64, Se2, Mat3)> = Vec::new();
    let mut fixes: Vec<(usize, i64)> = Vec::new();
    let mut vertex_line = std::collections::HashMap::new();
    let mut unknown_tags: std::collections::BTreeMap<String, (usize, usize)> = Default::default();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let mut fields = content.split_whitespace();
        let Some(tag) = fields.next() else { continue };
        let rest: Vec<&str> = fields.collect();
        match tag {
            "VERTEX_SE2" => {
                let Some((first, vals)) = rest.split_first() else {
                    return Err(err(line, "VERTEX_SE2 needs an id and x y θ"));
                };
                let vid = id(line, tag, first)?;
                let [x, y, th] = numbers::<3>(line, tag, vals)?;
                if let Some(prev) = vertex_line.insert(vid, line) {
                    return Err(err(
                        line,
                        format!("duplicate vertex {vid} (first on line {prev})"),
                    ));
                }
                graph
                    .add_vertex(vid, Se2::new(x, y, th))
                    .map_err(|e| err(line, e.to_string()))?;
            }
            "EDGE_SE2" => {
                if rest.len() < 2 {
                    return Err(err(
                        line,
                        "EDGE_SE2 needs two vertex ids, a measurement and an information matrix",
                    ));
                }
                let a = id(line, tag, rest[0])?;
                let b = id(line, tag, rest[1])?;
                let v = numbers::<9>(line, tag, &rest[2..])?;
                let z = Se2::new(v[0], v[1], v[2]);
                let info = [[v[3], v[4], v[5]], [v[4], v[6], v[7]], [v[5], v[7], v[8]]];
                if a == b {
                    return Err(err(line, format!("EDGE_SE2 from vertex {a} to itself")));
                }
                check_measurement(&z).map_err(|r| err(line, r))?;
                check_information(&info).map_err(|r| err(line, r))?;
                edges.push((line, a, b, z, info));
            }
            "FIX" => {
                if rest.is_empty() {
                    return Err(err(line, "FIX needs at least one vertex id"));
                }
                for f in rest {
                    fixes.push((line, id(line, tag, f)?));
                }
            }
            other => {
                let entry = unknown_tags.entry(other.to_string()).or_insert((line, 0));
                entry.1 += 1;
            }
        }
    }
    for (tag, (first, count)) in unknown_tags {
        let w =
            format!("ignored {count} line(s) with unsupported tag {tag} (first on line {first})");
        tracing::warn!("{w}");
        warnings.push(w);
    }
    for (line, a, b, z, info) in edges {
        let ia = graph
            .index_of(a)
            .ok_or_else(|| err(line, format!("EDGE_SE2 refers to unknown vertex {a}")))?;
        let ib = graph
            .index_of(b)
            .ok_or_else(|| err(line, format!("EDGE_SE2 refers to unknown vertex {b}")))?;
        graph
            .add_edge(ia, ib, z, info)
            .map_err(|e| err(line, e.to_string()))?;
    }
    for (line, v) in fixes {
        graph
            .fix(v)
            .map_err(|_| err(line, format!("FIX of unknown vertex {v}")))?;
    }
    Ok((graph, warnings))
}

/// Format a graph as g2o text. Numbers use Rust's shortest exact representation, so a
/// write–read round trip is lossless.
pub fn format_g2o(graph: &PoseGraph) -> String {
    let mut out = String::with_capacity(64 * graph.vertices.len() + 128 * graph.edges.len());
    for v in &graph.vertices {
        let _ = writeln!(
            out,
            "VERTEX_SE2 {} {} {} {}",
            v.id, v.pose.x, v.pose.y, v.pose.yaw
        );
    }
    let fixed: Vec<String> = graph
        .vertices
        .iter()
        .filter(|v| v.fixed)
        .map(|v| v.id.to_string())
        .collect();
    if !fixed.is_empty() {
        let _ = writeln!(out, "FIX {}", fixed.join(" "));
    }
    for e in &graph.edges {
        let m = &e.information;
        let _ = writeln!(
            out,
            "EDGE_SE2 {} {} {} {} {} {} {} {} {} {} {}",
            graph.vertices[e.from].id,
            graph.vertices[e.to].id,
            e.measurement.x,
            e.measurement.y,
            e.measurement.yaw,
            m[0][0],
            m[0][1],
            m[0][2],
            m[1][1],
            m[1][2],
            m[2][2]
        );
    }
    out
}

/// Read a g2o file.
pub fn read_g2o(path: &Path) -> Result<(PoseGraph, Vec<String>), OptimiserError> {
    let text = std::fs::read_to_string(path).map_err(|source| OptimiserError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_g2o(&text).map_err(|source| OptimiserError::G2oFile {
        path: path.to_path_buf(),
        source,
    })
}

/// Write a g2o file via a temporary beside it, so a crash never leaves half a graph.
pub fn write_g2o(path: &Path, graph: &PoseGraph) -> Result<(), OptimiserError> {
    let io = |source| OptimiserError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp: PathBuf = path.to_path_buf();
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "posegraph.g2o".into());
    tmp.set_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, format_g2o(graph)).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Read `input`, optimise, write the optimised graph to `output`. The report serialises to
/// JSON with `initial_chi2`, `final_chi2`, `iterations` and the rest of [`SolveReport`].
pub fn optimize_g2o(
    input: &Path,
    output: &Path,
    opts: &SolverOptions,
) -> Result<Report, OptimiserError> {
    let (mut graph, parse_warnings) = read_g2o(input)?;
    let mut report = optimise(&mut graph, opts)?;
    write_g2o(output, &graph)?;
    let mut warnings = parse_warnings;
    warnings.append(&mut report.warnings);
    report.warnings = warnings;
    Ok(report)
}
