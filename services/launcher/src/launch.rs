//! Launch files: parsing, `--set` overrides, validation and start order.
//!
//! The file is parsed twice on purpose: `toml_edit` keeps byte spans (so every
//! semantic error can name a line) and edits the document in place for `--set`
//! (so the effective launch file written to the run directory keeps its
//! comments); `toml` then gives plain values for validation and for the
//! per-process configuration tables.

use std::ops::Range;
use std::path::Path;
use std::time::Duration;

use toml_edit::{ImDocument, Item, TableLike};

use crate::error::{LaunchError, Location, Origin};

/// Sensor name used when `[launch]` has no `sensor`.
pub const DEFAULT_SENSOR: &str = "radar0";

const LAUNCH_KEYS: &[&str] = &["name", "description", "sensor", "restart"];
const RESTART_KEYS: &[&str] = &[
    "policy",
    "max_restarts",
    "backoff_initial_s",
    "backoff_max_s",
    "stop_timeout_s",
    "heartbeat_timeout_s",
    "finish_timeout_s",
    "drain_timeout_s",
];
const TOP_KEYS: &[&str] = &["launch", "process"];
/// Keys of a process table read by the launcher; all others go to the service.
pub const PROCESS_RESERVED_KEYS: &[&str] = &[
    "service",
    "after",
    "restart",
    "nice",
    "scheduling",
    "enabled",
];
/// Process names that would make `--set` ambiguous (`launch.x=` sets `[launch]`).
const RESERVED_PROCESS_NAMES: &[&str] = &["launch", "process"];
/// Upper bound for every duration in a launch file; also keeps
/// `Duration::from_secs_f64` far from overflow.
const MAX_SECONDS: f64 = 7.0 * 86_400.0;
/// Shortest heartbeat timeout a launch file may ask for: health reports come about once a
/// second but may be 2 s apart (a loop that wakes once a second reports when a second has
/// passed), and a lossless publisher may block 3 s on a stalled subscriber.
pub const MIN_HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(3);

/// When a process is restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartMode {
    /// Never restart; any failure fails the run.
    Never,
    /// Restart after a non-zero exit or death by a signal.
    OnFailure,
    /// Also restart after exit 0, unless the pipeline is draining
    /// (see [`crate::run`]).
    Always,
}

impl RestartMode {
    pub fn as_str(self) -> &'static str {
        match self {
            RestartMode::Never => "never",
            RestartMode::OnFailure => "on-failure",
            RestartMode::Always => "always",
        }
    }

    /// Parses `never`, `on-failure` (or `on_failure`), `always`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "never" => Some(RestartMode::Never),
            "on-failure" | "on_failure" => Some(RestartMode::OnFailure),
            "always" => Some(RestartMode::Always),
            _ => None,
        }
    }
}

/// How a process is restarted and stopped.
#[derive(Debug, Clone, PartialEq)]
pub struct RestartPolicy {
    pub policy: RestartMode,
    /// Restarts allowed over the whole run; one more failure fails the run.
    pub max_restarts: u32,
    /// Delay before the first of a series of consecutive restarts.
    pub backoff_initial: Duration,
    /// Cap of the doubling delay.
    pub backoff_max: Duration,
    /// Time between SIGTERM and SIGKILL when stopping.
    pub stop_timeout: Duration,
    /// A running process whose health reports (heartbeats) stop for this long is hung: it is
    /// killed and then handled like a crash. `None` (`heartbeat_timeout_s = 0`): not watched.
    pub heartbeat_timeout: Option<Duration>,
    /// The same once the pipeline is draining (end of stream is flowing): processes then
    /// finish without reporting (end-of-stream acknowledgements, closing the recording,
    /// metrics and plots). Never shorter than `heartbeat_timeout` in effect (see
    /// [`RestartPolicy::heartbeat_limit`]). `None` (`finish_timeout_s = 0`): no limit while
    /// draining.
    pub finish_timeout: Option<Duration>,
    /// Once the pipeline is draining, a process still running this long after is stuck at
    /// the end (e.g. waiting for an end of stream that will not come): it is stopped like on
    /// Ctrl-C, so it closes its outputs, and the run fails naming it. `None`
    /// (`drain_timeout_s = 0`): it may take as long as it likes.
    pub drain_timeout: Option<Duration>,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        RestartPolicy {
            policy: RestartMode::OnFailure,
            max_restarts: 3,
            backoff_initial: Duration::from_millis(200),
            backoff_max: Duration::from_secs(5),
            stop_timeout: Duration::from_secs(5),
            heartbeat_timeout: Some(Duration::from_secs(5)),
            finish_timeout: Some(Duration::from_secs(60)),
            drain_timeout: Some(Duration::from_secs(120)),
        }
    }
}

impl RestartPolicy {
    /// Delay before the `consecutive`-th consecutive restart (1-based):
    /// `backoff_initial * 2^(consecutive-1)`, capped at `backoff_max`.
    pub fn backoff(&self, consecutive: u32) -> Duration {
        let doublings = consecutive.saturating_sub(1).min(30);
        self.backoff_initial
            .saturating_mul(1u32 << doublings)
            .min(self.backoff_max)
    }

    /// How long the process may go without a health report before it counts as hung, while
    /// the pipeline runs or (`draining`) once end of stream is flowing; `None`: not watched.
    pub fn heartbeat_limit(&self, draining: bool) -> Option<Duration> {
        let running = self.heartbeat_timeout?;
        if draining {
            self.finish_timeout.map(|f| f.max(running))
        } else {
            Some(running)
        }
    }
}

/// One process of a launch file.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    /// The key of its `[process.<name>]` table.
    pub name: String,
    /// The service it runs (`egoradar service <service>`).
    pub service: String,
    /// Processes that must be ready before this one starts.
    pub after: Vec<String>,
    pub restart: RestartPolicy,
    /// Scheduling niceness (`nice`, -20..=19; 0 = the launcher's): a sink off the pose
    /// path (the recorder, the evaluator) at 10 yields the cores to the stages a pose waits
    /// for, where two cores are all there is.
    pub nice: i32,
    /// The Linux scheduling policy (`scheduling`).
    pub scheduling: Scheduling,
    /// The service's own configuration: the process table without
    /// `service`, `after`, `restart`, `nice` and `scheduling`.
    pub config: toml::Table,
}

/// A process's scheduling policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scheduling {
    /// `"normal"` (SCHED_OTHER), the default, at its `nice`.
    #[default]
    Normal,
    /// `"idle"` (SCHED_IDLE): runs on what the other processes leave, for a sink no pose
    /// waits for (the recorder). At `nice = 10` its compression of each cube still stretched
    /// the DSP's tail on two cores; at idle it does not. Under a load that keeps every core
    /// busy it gets almost nothing and falls behind (live: its buffers overflow and it
    /// counts what it dropped).
    Idle,
}

/// A validated launch file.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchFile {
    pub name: String,
    pub description: String,
    pub sensor: String,
    /// In a valid start order: topological by `after`, ties in file order.
    pub processes: Vec<ProcessSpec>,
    /// The effective launch file (after `--set`), as TOML text.
    pub source_text: String,
    /// The file name errors and logs refer to.
    pub origin: String,
}

impl LaunchFile {
    pub fn process(&self, name: &str) -> Option<&ProcessSpec> {
        self.processes.iter().find(|p| p.name == name)
    }
}

/// Reads, overrides and validates a launch file.
///
/// `overrides` are `--set key=value` arguments (see [`parse_launch`]);
/// `known_services` lists the services the `egoradar` binary provides (an empty
/// slice skips that check, for tools that only inspect a file).
pub fn load_launch(
    path: &Path,
    overrides: &[String],
    known_services: &[&str],
) -> Result<LaunchFile, LaunchError> {
    let text = std::fs::read_to_string(path).map_err(|source| LaunchError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_launch(
        &text,
        &path.display().to_string(),
        overrides,
        known_services,
    )
}

/// Parses launch-file text; `origin_name` is the file name used in errors.
///
/// An override is `<process>.<key>[.<key>...]=<value>` or
/// `launch.<key>[...]=<value>` (`process.<process>.<key>=` also works). The value
/// is read as a TOML value (`6`, `6.5`, `true`, `"x"`, `[1, 2]`) and, if it is not
/// one, taken as a plain string (`capture.file=/tmp/x.bin`).
pub fn parse_launch(
    text: &str,
    origin_name: &str,
    overrides: &[String],
    known_services: &[&str],
) -> Result<LaunchFile, LaunchError> {
    let original = ImDocument::parse(text.to_owned()).map_err(|e| LaunchError::Syntax {
        at: Location {
            file: origin_name.into(),
            origin: e
                .span()
                .map(|s| file_origin(text, s.start))
                .unwrap_or(Origin::Unknown),
        },
        message: e.message().trim().to_owned(),
    })?;

    let overrides = overrides
        .iter()
        .map(|arg| Override::parse(arg))
        .collect::<Result<Vec<_>, _>>()?;

    let source_text = if overrides.is_empty() {
        text.to_owned()
    } else {
        let mut doc = original.clone().into_mut();
        for o in &overrides {
            o.apply(&mut doc, origin_name)?;
        }
        doc.to_string()
    };
    // File order of the processes; the `toml` table may be sorted.
    let process_order: Vec<String> = match source_text.parse::<toml_edit::DocumentMut>() {
        Ok(doc) => doc
            .get("process")
            .and_then(Item::as_table_like)
            .map(|t| t.iter().map(|(k, _)| k.to_owned()).collect())
            .unwrap_or_default(),
        Err(e) => return Err(effective_syntax_error(origin_name, &overrides, e)),
    };
    let table: toml::Table = source_text.parse().map_err(|e: toml::de::Error| {
        effective_syntax_error(origin_name, &overrides, e.message().trim())
    })?;

    let loc = Locator {
        file: origin_name,
        text,
        doc: &original,
        overrides: &overrides,
    };
    validate(&table, &process_order, known_services, &loc, source_text)
}

fn effective_syntax_error(
    file: &str,
    overrides: &[Override],
    e: impl std::fmt::Display,
) -> LaunchError {
    // Only overrides can make the edited text differ from the (valid) file.
    LaunchError::Syntax {
        at: Location {
            file: file.into(),
            origin: overrides
                .last()
                .map(|o| Origin::Override(o.arg.as_str().into()))
                .unwrap_or(Origin::Unknown),
        },
        message: e.to_string(),
    }
}

// ---------------------------------------------------------------- overrides

#[derive(Debug, Clone)]
struct Override {
    /// The argument as given, for error messages.
    arg: String,
    /// Full path from the document root: `["process", "capture", "speed_kmh"]`.
    path: Vec<String>,
    value: toml_edit::Value,
}

impl Override {
    fn parse(arg: &str) -> Result<Self, LaunchError> {
        let bad = |message: &str| LaunchError::BadOverride {
            arg: arg.to_owned(),
            message: message.to_owned(),
        };
        let Some((key, value)) = arg.split_once('=') else {
            return Err(bad("expected key=value, e.g. capture.speed_kmh=6"));
        };
        let key = key.trim();
        if key.is_empty() {
            return Err(bad("the key before `=` is empty"));
        }
        let keys = toml_edit::Key::parse(key).map_err(|e| {
            bad(&format!(
                "`{key}` is not a dotted TOML key: {}",
                e.message()
            ))
        })?;
        let mut path: Vec<String> = keys.iter().map(|k| k.get().to_owned()).collect();
        if path.first().map(String::as_str) != Some("launch")
            && path.first().map(String::as_str) != Some("process")
        {
            path.insert(0, "process".to_owned());
        }
        let min = if path[0] == "launch" { 2 } else { 3 };
        if path.len() < min {
            return Err(bad(
                "the key needs a table and a field: <process>.<key>=value or launch.<key>=value",
            ));
        }
        let value = value.trim();
        // A TOML value if it is one, otherwise the text itself (paths, names).
        let mut value = value
            .parse::<toml_edit::Value>()
            .unwrap_or_else(|_| toml_edit::Value::from(value));
        value.decor_mut().clear();
        Ok(Override {
            arg: arg.to_owned(),
            path,
            value,
        })
    }

    fn apply(&self, doc: &mut toml_edit::DocumentMut, file: &str) -> Result<(), LaunchError> {
        if self.path[0] == "process" {
            let exists = doc
                .get("process")
                .and_then(Item::as_table_like)
                .and_then(|t| t.get(&self.path[1]))
                .is_some_and(|p| p.is_table_like());
            if !exists {
                let known = doc
                    .get("process")
                    .and_then(Item::as_table_like)
                    .map(|t| t.iter().map(|(k, _)| k.to_owned()).collect())
                    .unwrap_or_default();
                return Err(LaunchError::OverrideUnknownProcess {
                    arg: self.arg.clone(),
                    file: file.to_owned(),
                    process: self.path[1].clone(),
                    known,
                });
            }
        }
        let Some((last, parents)) = self.path.split_last() else {
            return Err(LaunchError::BadOverride {
                arg: self.arg.clone(),
                message: "empty key".to_owned(),
            });
        };
        let mut cur: &mut dyn TableLike = doc.as_table_mut();
        for (depth, seg) in parents.iter().enumerate() {
            if cur.get(seg).is_none() {
                cur.insert(
                    seg,
                    Item::Value(toml_edit::Value::InlineTable(Default::default())),
                );
            }
            match cur.get_mut(seg).and_then(Item::as_table_like_mut) {
                Some(t) => cur = t,
                None => {
                    return Err(LaunchError::BadOverride {
                        arg: self.arg.clone(),
                        message: format!(
                            "`{}` is not a table in {file}",
                            self.path[..=depth].join(".")
                        ),
                    })
                }
            }
        }
        let mut value = self.value.clone();
        // Keep the comment that followed the value being replaced.
        if let Some(old) = cur.get(last).and_then(Item::as_value) {
            // `speed_kmh=6` over `speed_kmh = 1.0` stays a float.
            if let (toml_edit::Value::Float(_), toml_edit::Value::Integer(i)) = (old, &value) {
                value = toml_edit::Value::from(*i.value() as f64);
            }
            *value.decor_mut() = old.decor().clone();
        }
        cur.insert(last, Item::Value(value));
        Ok(())
    }
}

// ----------------------------------------------------------------- location

#[derive(Clone, Copy, Debug)]
enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}
use Seg::{Index as I, Key as K};

struct Locator<'a> {
    file: &'a str,
    text: &'a str,
    doc: &'a ImDocument<String>,
    overrides: &'a [Override],
}

impl Locator<'_> {
    /// Where the thing at `path` was written: the `--set` that wrote it (or a
    /// table containing it), else its key in the file, else an override that
    /// wrote inside it.
    fn at(&self, path: &[Seg]) -> Location {
        let origin = if let Some(o) = self
            .overrides
            .iter()
            .rev()
            .find(|o| keys_prefix(&o.path, path))
        {
            Origin::Override(o.arg.as_str().into())
        } else if let Some(span) = span_of(self.doc, path) {
            file_origin(self.text, span.start)
        } else if let Some(o) = self
            .overrides
            .iter()
            .rev()
            .find(|o| path_prefix_of(path, &o.path))
        {
            Origin::Override(o.arg.as_str().into())
        } else {
            Origin::Unknown
        };
        Location {
            file: self.file.into(),
            origin,
        }
    }

    fn whole_file(&self) -> Location {
        Location {
            file: self.file.into(),
            origin: Origin::Unknown,
        }
    }
}

/// Is the override path `prefix` a prefix of (or equal to) `path`?
fn keys_prefix(prefix: &[String], path: &[Seg]) -> bool {
    prefix.len() <= path.len()
        && prefix
            .iter()
            .zip(path)
            .all(|(p, s)| matches!(s, Seg::Key(k) if *k == p))
}

/// Is `path` a strict prefix of the override path `longer`?
fn path_prefix_of(path: &[Seg], longer: &[String]) -> bool {
    path.len() < longer.len()
        && path
            .iter()
            .zip(longer)
            .all(|(s, l)| matches!(s, Seg::Key(k) if *k == l))
}

/// Span of the deepest element of `path` found in the document: the key for
/// table entries, the value for array elements.
fn span_of(doc: &ImDocument<String>, path: &[Seg]) -> Option<Range<usize>> {
    enum Node<'d> {
        Item(&'d Item),
        Value(&'d toml_edit::Value),
    }
    let mut node = Node::Item(doc.as_item());
    let mut span = None;
    for seg in path {
        match *seg {
            Seg::Key(k) => {
                let table: Option<&dyn TableLike> = match node {
                    Node::Item(i) => i.as_table_like(),
                    Node::Value(v) => v.as_inline_table().map(|t| t as &dyn TableLike),
                };
                let Some((key, item)) = table.and_then(|t| t.get_key_value(k)) else {
                    break;
                };
                span = key.span().or_else(|| item.span()).or(span);
                node = Node::Item(item);
            }
            Seg::Index(i) => {
                let array = match node {
                    Node::Item(it) => it.as_array(),
                    Node::Value(v) => v.as_array(),
                };
                let Some(v) = array.and_then(|a| a.get(i)) else {
                    break;
                };
                span = v.span().or(span);
                node = Node::Value(v);
            }
        }
    }
    span
}

fn file_origin(text: &str, offset: usize) -> Origin {
    let (line, column) = line_col(text, offset);
    Origin::File { line, column }
}

/// 1-based line and column (in characters) of a byte offset.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut off = offset.min(text.len());
    while !text.is_char_boundary(off) {
        off -= 1;
    }
    let before = &text[..off];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().unwrap_or("").chars().count() + 1;
    (line, column)
}

fn path_name(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

// --------------------------------------------------------------- validation

fn validate(
    table: &toml::Table,
    process_order: &[String],
    known_services: &[&str],
    loc: &Locator,
    source_text: String,
) -> Result<LaunchFile, LaunchError> {
    for key in table.keys() {
        if !TOP_KEYS.contains(&key.as_str()) {
            return Err(unknown_key(loc, &[K(key)], "the top level", key, TOP_KEYS));
        }
    }

    let Some(launch) = table.get("launch") else {
        return Err(LaunchError::MissingLaunchTable {
            at: loc.whole_file(),
        });
    };
    let launch = as_table(launch, &[K("launch")], loc)?;
    for key in launch.keys() {
        if !LAUNCH_KEYS.contains(&key.as_str()) {
            return Err(unknown_key(
                loc,
                &[K("launch"), K(key)],
                "[launch]",
                key,
                LAUNCH_KEYS,
            ));
        }
    }
    let name = match launch.get("name") {
        Some(v) => {
            let path = [K("launch"), K("name")];
            let name = as_str(v, &path, loc)?;
            check_name(name, &path, loc, true)?;
            name.to_owned()
        }
        None => {
            return Err(LaunchError::MissingField {
                at: loc.at(&[K("launch")]),
                field: "launch.name".to_owned(),
            })
        }
    };
    let description = match launch.get("description") {
        Some(v) => as_str(v, &[K("launch"), K("description")], loc)?.to_owned(),
        None => String::new(),
    };
    let sensor = match launch.get("sensor") {
        Some(v) => {
            let path = [K("launch"), K("sensor")];
            let sensor = as_str(v, &path, loc)?;
            check_name(sensor, &path, loc, false)?;
            sensor.to_owned()
        }
        None => DEFAULT_SENSOR.to_owned(),
    };
    let default_restart = match launch.get("restart") {
        Some(v) => parse_restart(
            v,
            &RestartPolicy::default(),
            &[K("launch"), K("restart")],
            loc,
        )?,
        None => RestartPolicy::default(),
    };

    let processes = match table.get("process") {
        Some(v) => as_table(v, &[K("process")], loc)?,
        None => {
            return Err(LaunchError::NoProcesses {
                at: loc.whole_file(),
            })
        }
    };
    if processes.is_empty() {
        return Err(LaunchError::NoProcesses {
            at: loc.at(&[K("process")]),
        });
    }
    // File order first; anything the edit document did not list goes last.
    let mut names: Vec<&String> = process_order
        .iter()
        .filter(|n| processes.contains_key(n.as_str()))
        .collect();
    for n in processes.keys() {
        if !names.contains(&n) {
            names.push(n);
        }
    }

    let mut specs = Vec::with_capacity(names.len());
    let mut disabled = Vec::new();
    for name in &names {
        let spec = parse_process(
            name,
            &processes[name.as_str()],
            &default_restart,
            known_services,
            loc,
        )?;
        if process_enabled(name, &processes[name.as_str()], loc)? {
            specs.push(spec);
        } else {
            disabled.push(spec.name);
        }
    }
    // A process that is off is not waited for: `after = ["bridge"]` holds only while it is on.
    for spec in &mut specs {
        spec.after.retain(|dep| !disabled.contains(dep));
    }
    if specs.is_empty() {
        return Err(LaunchError::NoProcesses {
            at: loc.at(&[K("process")]),
        });
    }

    let order = start_order(&specs, loc)?;
    let mut slots: Vec<Option<ProcessSpec>> = specs.into_iter().map(Some).collect();
    let processes = order.into_iter().filter_map(|i| slots[i].take()).collect();

    Ok(LaunchFile {
        name,
        description,
        sensor,
        processes,
        source_text,
        origin: loc.file.to_owned(),
    })
}

/// A process's `enabled` key (default `true`): an optional process (the Zenoh bridge) is
/// written into a launch file off and turned on with `--set <name>.enabled=true`.
fn process_enabled(name: &str, value: &toml::Value, loc: &Locator) -> Result<bool, LaunchError> {
    match value.as_table().and_then(|t| t.get("enabled")) {
        None => Ok(true),
        Some(toml::Value::Boolean(b)) => Ok(*b),
        Some(v) => Err(invalid(
            loc,
            &[K("process"), K(name), K("enabled")],
            format!("expected true or false, got {}", describe(v)),
        )),
    }
}

fn parse_process(
    name: &str,
    value: &toml::Value,
    default_restart: &RestartPolicy,
    known_services: &[&str],
    loc: &Locator,
) -> Result<ProcessSpec, LaunchError> {
    let base = [K("process"), K(name)];
    check_name(name, &base, loc, false)?;
    if RESERVED_PROCESS_NAMES.contains(&name) {
        return Err(LaunchError::InvalidValue {
            at: loc.at(&base),
            field: path_name(&base),
            message: format!("`{name}` is reserved and cannot name a process"),
        });
    }
    let table = as_table(value, &base, loc)?;

    let service = match table.get("service") {
        Some(v) => {
            let path = [K("process"), K(name), K("service")];
            as_str(v, &path, loc)?.to_owned()
        }
        None => name.to_owned(),
    };
    if !known_services.is_empty() && !known_services.contains(&service.as_str()) {
        let path = [K("process"), K(name), K("service")];
        // Without a `service` key the key of the table is the service name.
        let at = if table.contains_key("service") {
            loc.at(&path)
        } else {
            loc.at(&base)
        };
        return Err(LaunchError::UnknownService {
            at,
            process: name.to_owned(),
            service,
            known: known_services.iter().map(|s| s.to_string()).collect(),
        });
    }

    let mut after: Vec<String> = Vec::new();
    if let Some(v) = table.get("after") {
        let path = [K("process"), K(name), K("after")];
        let Some(items) = v.as_array() else {
            return Err(invalid(
                loc,
                &path,
                format!("expected an array of process names, got {}", describe(v)),
            ));
        };
        for (i, item) in items.iter().enumerate() {
            let dep = as_str(item, &[K("process"), K(name), K("after"), I(i)], loc)?;
            if !after.iter().any(|a| a == dep) {
                after.push(dep.to_owned());
            }
        }
    }

    let restart = match table.get("restart") {
        Some(v) => parse_restart(
            v,
            default_restart,
            &[K("process"), K(name), K("restart")],
            loc,
        )?,
        None => default_restart.clone(),
    };

    let nice = match table.get("nice") {
        Some(v) => {
            let path = [K("process"), K(name), K("nice")];
            match v.as_integer() {
                Some(n) if (-20..=19).contains(&n) => n as i32,
                _ => {
                    return Err(invalid(
                        loc,
                        &path,
                        format!(
                            "expected a niceness from -20 to 19 (10: off the pose path), got {}",
                            describe(v)
                        ),
                    ))
                }
            }
        }
        None => 0,
    };
    let scheduling = match table.get("scheduling") {
        None => Scheduling::Normal,
        Some(v) => match v.as_str() {
            Some("normal") => Scheduling::Normal,
            Some("idle") => Scheduling::Idle,
            _ => {
                return Err(invalid(
                    loc,
                    &[K("process"), K(name), K("scheduling")],
                    format!(
                        "expected \"normal\" or \"idle\" (SCHED_IDLE: off the pose path), got {}",
                        describe(v)
                    ),
                ))
            }
        },
    };

    let config: toml::Table = table
        .iter()
        .filter(|(k, _)| !PROCESS_RESERVED_KEYS.contains(&k.as_str()))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();

    Ok(ProcessSpec {
        name: name.to_owned(),
        service,
        after,
        restart,
        nice,
        scheduling,
        config,
    })
}

/// A restart table (`[launch.restart]` or a process's `restart = {...}`),
/// merged field by field over `base`. A bare string sets only the policy.
fn parse_restart(
    value: &toml::Value,
    base: &RestartPolicy,
    path: &[Seg],
    loc: &Locator,
) -> Result<RestartPolicy, LaunchError> {
    let mut policy = base.clone();
    let field_path = |key: &'static str| {
        let mut p = path.to_vec();
        p.push(K(key));
        p
    };
    let table = match value {
        toml::Value::String(s) => {
            policy.policy = parse_mode(s, path, loc)?;
            return Ok(policy);
        }
        toml::Value::Table(t) => t,
        other => {
            return Err(invalid(
                loc,
                path,
                format!(
                    "expected a table like {{ policy = \"on-failure\", max_restarts = 3 }}, got {}",
                    describe(other)
                ),
            ))
        }
    };
    for (key, v) in table {
        match key.as_str() {
            "policy" => {
                let p = field_path("policy");
                policy.policy = parse_mode(as_str(v, &p, loc)?, &p, loc)?;
            }
            "max_restarts" => {
                let p = field_path("max_restarts");
                policy.max_restarts = match v.as_integer() {
                    Some(n) if (0..=i64::from(u32::MAX)).contains(&n) => n as u32,
                    _ => {
                        return Err(invalid(
                            loc,
                            &p,
                            format!("expected a non-negative integer, got {}", describe(v)),
                        ))
                    }
                };
            }
            "backoff_initial_s" => {
                policy.backoff_initial = seconds(v, &field_path("backoff_initial_s"), loc)?
            }
            "backoff_max_s" => policy.backoff_max = seconds(v, &field_path("backoff_max_s"), loc)?,
            "stop_timeout_s" => {
                policy.stop_timeout = seconds(v, &field_path("stop_timeout_s"), loc)?
            }
            "heartbeat_timeout_s" => {
                let p = field_path("heartbeat_timeout_s");
                let t = seconds(v, &p, loc)?;
                if !t.is_zero() && t < MIN_HEARTBEAT_TIMEOUT {
                    return Err(invalid(
                        loc,
                        &p,
                        format!(
                            "{} s is too short: use 0 (not watched) or at least {} s (health reports may be 2 s apart, and a lossless publisher may block 3 s on a stalled subscriber)",
                            t.as_secs_f64(),
                            MIN_HEARTBEAT_TIMEOUT.as_secs_f64()
                        ),
                    ));
                }
                policy.heartbeat_timeout = (!t.is_zero()).then_some(t);
            }
            "finish_timeout_s" => {
                let t = seconds(v, &field_path("finish_timeout_s"), loc)?;
                policy.finish_timeout = (!t.is_zero()).then_some(t);
            }
            "drain_timeout_s" => {
                let t = seconds(v, &field_path("drain_timeout_s"), loc)?;
                policy.drain_timeout = (!t.is_zero()).then_some(t);
            }
            other => {
                let mut p = path.to_vec();
                p.push(K(other));
                return Err(unknown_key(
                    loc,
                    &p,
                    &format!("[{}]", path_name(path)),
                    other,
                    RESTART_KEYS,
                ));
            }
        }
    }
    if policy.backoff_max < policy.backoff_initial {
        let p = if table.contains_key("backoff_max_s") {
            field_path("backoff_max_s")
        } else {
            field_path("backoff_initial_s")
        };
        return Err(invalid(
            loc,
            &p,
            format!(
                "backoff_max_s ({} s) is smaller than backoff_initial_s ({} s)",
                policy.backoff_max.as_secs_f64(),
                policy.backoff_initial.as_secs_f64()
            ),
        ));
    }
    Ok(policy)
}

fn parse_mode(s: &str, path: &[Seg], loc: &Locator) -> Result<RestartMode, LaunchError> {
    RestartMode::parse(s).ok_or_else(|| {
        invalid(
            loc,
            path,
            format!(
                "unknown restart policy \"{s}\" (expected \"never\", \"on-failure\" or \"always\")"
            ),
        )
    })
}

fn seconds(v: &toml::Value, path: &[Seg], loc: &Locator) -> Result<Duration, LaunchError> {
    let s = match v {
        toml::Value::Float(f) => *f,
        toml::Value::Integer(i) => *i as f64,
        other => {
            return Err(invalid(
                loc,
                path,
                format!("expected a number of seconds, got {}", describe(other)),
            ))
        }
    };
    if !s.is_finite() || !(0.0..=MAX_SECONDS).contains(&s) {
        return Err(invalid(
            loc,
            path,
            format!("{s} s is out of range (0 to {MAX_SECONDS} s)"),
        ));
    }
    Ok(Duration::from_secs_f64(s))
}

/// Start order: repeatedly the first process in file order whose `after`
/// processes are all placed; a cycle is reported with the processes on it.
fn start_order(specs: &[ProcessSpec], loc: &Locator) -> Result<Vec<usize>, LaunchError> {
    let known: Vec<String> = specs.iter().map(|s| s.name.clone()).collect();
    let mut deps: Vec<Vec<usize>> = Vec::with_capacity(specs.len());
    for s in specs {
        let mut d = Vec::with_capacity(s.after.len());
        for (i, dep) in s.after.iter().enumerate() {
            match known.iter().position(|k| k == dep) {
                Some(j) => d.push(j),
                None => {
                    return Err(LaunchError::UnknownDependency {
                        at: loc.at(&[K("process"), K(&s.name), K("after"), I(i)]),
                        process: s.name.clone(),
                        dependency: dep.clone(),
                        known: known.clone(),
                    })
                }
            }
        }
        deps.push(d);
    }

    let n = specs.len();
    let mut placed = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let next = (0..n).find(|&i| !placed[i] && deps[i].iter().all(|&d| placed[d]));
        match next {
            Some(i) => {
                placed[i] = true;
                order.push(i);
            }
            None => {
                // Every unplaced process waits on another unplaced one: walk
                // those edges until a process repeats.
                let mut walk: Vec<usize> = Vec::new();
                let mut cur = (0..n).find(|&i| !placed[i]).unwrap_or(0);
                loop {
                    if let Some(pos) = walk.iter().position(|&w| w == cur) {
                        let mut cycle: Vec<String> =
                            walk[pos..].iter().map(|&i| known[i].clone()).collect();
                        cycle.push(known[cur].clone());
                        let first = &specs[walk[pos]].name;
                        return Err(LaunchError::DependencyCycle {
                            at: loc.at(&[K("process"), K(first), K("after")]),
                            cycle,
                        });
                    }
                    walk.push(cur);
                    match deps[cur].iter().copied().find(|&d| !placed[d]) {
                        Some(d) => cur = d,
                        // Unreachable by construction; report what we have.
                        None => {
                            return Err(LaunchError::DependencyCycle {
                                at: loc.at(&[K("process"), K(&specs[cur].name), K("after")]),
                                cycle: walk.iter().map(|&i| known[i].clone()).collect(),
                            })
                        }
                    }
                }
            }
        }
    }
    Ok(order)
}

// ------------------------------------------------------------------ helpers

fn check_name(name: &str, path: &[Seg], loc: &Locator, allow_dot: bool) -> Result<(), LaunchError> {
    let ok_char =
        |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-' || (allow_dot && c == '.');
    if name.is_empty() || name.len() > 100 || name.starts_with('.') || !name.chars().all(ok_char) {
        let allowed = if allow_dot {
            "letters, digits, '_', '-' and '.' (not first)"
        } else {
            "letters, digits, '_' and '-'"
        };
        return Err(invalid(
            loc,
            path,
            format!("\"{name}\" is not a valid name: use 1 to 100 {allowed}"),
        ));
    }
    Ok(())
}

fn as_table<'v>(
    v: &'v toml::Value,
    path: &[Seg],
    loc: &Locator,
) -> Result<&'v toml::Table, LaunchError> {
    v.as_table()
        .ok_or_else(|| invalid(loc, path, format!("expected a table, got {}", describe(v))))
}

fn as_str<'v>(v: &'v toml::Value, path: &[Seg], loc: &Locator) -> Result<&'v str, LaunchError> {
    v.as_str()
        .ok_or_else(|| invalid(loc, path, format!("expected a string, got {}", describe(v))))
}

fn invalid(loc: &Locator, path: &[Seg], message: String) -> LaunchError {
    LaunchError::InvalidValue {
        at: loc.at(path),
        field: path_name(path),
        message,
    }
}

fn unknown_key(
    loc: &Locator,
    path: &[Seg],
    table: &str,
    key: &str,
    expected: &[&str],
) -> LaunchError {
    LaunchError::UnknownKey {
        at: loc.at(path),
        table: table.to_owned(),
        key: key.to_owned(),
        expected: expected.iter().map(|s| s.to_string()).collect(),
    }
}

fn describe(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("the string \"{s}\""),
        toml::Value::Integer(i) => format!("the integer {i}"),
        toml::Value::Float(f) => format!("the number {f}"),
        toml::Value::Boolean(b) => format!("the boolean {b}"),
        toml::Value::Datetime(d) => format!("the datetime {d}"),
        toml::Value::Array(_) => "an array".to_owned(),
        toml::Value::Table(_) => "a table".to_owned(),
    }
}
