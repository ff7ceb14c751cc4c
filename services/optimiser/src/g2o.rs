//! g2o text files: `VERTEX_SE2 id x y θ`, `EDGE_SE2 i j dx dy dθ I11 I12 I13 I22 I23 I33`
//! (information as its upper triangle, row by row) and `FIX id...`, as g2o, GTSAM and the
//! standard pose-graph data sets (M3500, Intel, ...) write them; also TORO's `VERTEX2` and
//! `EDGE2 i j dx dy dθ I11 I12 I22 I33 I13 I23` (the noisy M3500a/b/c). Edges may name vertices
//! that have no vertex line (SE-Sync's files hold edges only): those are created, and listed so
//! that the caller can initialise them (see [`crate::init`]).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use egoradar_types::frames::Se2;

use serde::{Deserialize, Serialize};

use crate::graph::{check_information, check_measurement, Mat3, PoseGraph};
use crate::init::{initialise, InitMethod, InitReport};
use crate::solver::{optimise, SolveReport, SolverOptions};
use crate::OptimiserError;

/// A g2o file that could not be read, naming the line (1-based).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("g2o line {line}: {reason}")]
pub struct G2oError {
    pub line: usize,
    pub reason: String,
}

/// What `egoradar posegraph optimize` prints: the solve report (`initial_chi2` of the
/// initial guess, `final_chi2`, `iterations`, `converged`, `reason`, ...; the parser's and the
/// initialisation's warnings among its `warnings`), the initialisation and the times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    #[serde(flatten)]
    pub solve: SolveReport,
    pub init: InitReport,
    /// Reading and parsing the input.
    pub read_s: f64,
    /// Formatting and writing the output.
    pub write_s: f64,
}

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

/// A parsed g2o file.
#[derive(Debug, Clone, Default)]
pub struct G2oGraph {
    pub graph: PoseGraph,
    /// Things the caller should know (ignored tags, created vertices), also logged.
    pub warnings: Vec<String>,
    /// Indices of the vertices that had no vertex line: created at the origin, their pose
    /// still to be initialised from the edges.
    pub missing: Vec<usize>,
}

/// Parse g2o text. Comments (`#`) and blank lines are skipped; tags other than
/// `VERTEX_SE2`, `EDGE_SE2`, `VERTEX2`, `EDGE2` and `FIX` are ignored with a warning
/// (returned, and logged). Vertices may appear after the edges and FIX lines that use them.
/// Vertices named only by edges are created at the origin (see [`parse_g2o_graph`] for which).
pub fn parse_g2o(text: &str) -> Result<(PoseGraph, Vec<String>), G2oError> {
    let g = parse_g2o_graph(text)?;
    Ok((g.graph, g.warnings))
}

/// [`parse_g2o`], also telling which vertices had no vertex line.
pub fn parse_g2o_graph(text: &str) -> Result<G2oGraph, G2oError> {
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
            "VERTEX_SE2" | "VERTEX2" => {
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
            "EDGE_SE2" | "EDGE2" => {
                if rest.len() < 2 {
                    return Err(err(
                        line,
                        format!(
                            "{tag} needs two vertex ids, a measurement and an information matrix"
                        ),
                    ));
                }
                let a = id(line, tag, rest[0])?;
                let b = id(line, tag, rest[1])?;
                let v = numbers::<9>(line, tag, &rest[2..])?;
                let z = Se2::new(v[0], v[1], v[2]);
                let info = if tag == "EDGE2" {
                    // TORO: I11 I12 I22 I33 I13 I23.
                    [[v[3], v[4], v[7]], [v[4], v[5], v[8]], [v[7], v[8], v[6]]]
                } else {
                    [[v[3], v[4], v[5]], [v[4], v[6], v[7]], [v[5], v[7], v[8]]]
                };
                if a == b {
                    return Err(err(line, format!("{tag} from vertex {a} to itself")));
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
    // Vertices named only by edges, created in id order so that the smallest holds the gauge
    // when nothing is fixed (vertex 0 in SE-Sync's files).
    let mut unknown: Vec<i64> = edges
        .iter()
        .flat_map(|&(_, a, b, _, _)| [a, b])
        .filter(|v| graph.index_of(*v).is_none())
        .collect();
    unknown.sort_unstable();
    unknown.dedup();
    let mut missing = Vec::with_capacity(unknown.len());
    for &v in &unknown {
        missing.push(
            graph
                .add_vertex(v, Se2::IDENTITY)
                .map_err(|e| err(0, e.to_string()))?,
        );
    }
    if !unknown.is_empty() {
        let shown: Vec<String> = unknown.iter().take(5).map(|i| i.to_string()).collect();
        let w = format!(
            "{} vertices have no vertex line (ids {}{}): created, to be initialised from the edges",
            unknown.len(),
            shown.join(", "),
            if unknown.len() > 5 { ", ..." } else { "" }
        );
        tracing::warn!("{w}");
        warnings.push(w);
    }
    for (line, a, b, z, info) in edges {
        let (Some(ia), Some(ib)) = (graph.index_of(a), graph.index_of(b)) else {
            return Err(err(line, "an edge's vertex was not created"));
        };
        graph
            .add_edge(ia, ib, z, info)
            .map_err(|e| err(line, e.to_string()))?;
    }
    for (line, v) in fixes {
        graph
            .fix(v)
            .map_err(|_| err(line, format!("FIX of unknown vertex {v}")))?;
    }
    Ok(G2oGraph {
        graph,
        warnings,
        missing,
    })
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
    read_g2o_graph(path).map(|g| (g.graph, g.warnings))
}

/// Read a g2o file, also telling which vertices had no vertex line.
pub fn read_g2o_graph(path: &Path) -> Result<G2oGraph, OptimiserError> {
    let text = std::fs::read_to_string(path).map_err(|source| OptimiserError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_g2o_graph(&text).map_err(|source| OptimiserError::G2oFile {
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

/// Read `input`, build the initial guess by `init`, optimise, write the optimised graph to
/// `output`. The report serialises to JSON with `initial_chi2`, `final_chi2`, `iterations`,
/// `converged`, `reason` and the rest of [`SolveReport`], and `init`.
pub fn optimize_g2o(
    input: &Path,
    output: &Path,
    opts: &SolverOptions,
    init: InitMethod,
) -> Result<Report, OptimiserError> {
    let t0 = std::time::Instant::now();
    let G2oGraph {
        mut graph,
        warnings: parse_warnings,
        missing,
    } = read_g2o_graph(input)?;
    let read_s = t0.elapsed().as_secs_f64();
    let init = initialise(&mut graph, init, &missing);
    let mut solve = optimise(&mut graph, opts)?;
    let t1 = std::time::Instant::now();
    write_g2o(output, &graph)?;
    let write_s = t1.elapsed().as_secs_f64();
    let mut warnings = parse_warnings;
    warnings.extend(init.warnings.iter().cloned());
    warnings.append(&mut solve.warnings);
    solve.warnings = warnings;
    Ok(Report {
        solve,
        init,
        read_s,
        write_s,
    })
}
