//! `egoradar`: the one user-facing executable. Runs launch files, hosts every service as a
//! subcommand (`egoradar service <name>`, each its own process), and the topic tools.

mod eval_cmd;
mod export_cmd;
mod export_ti_cmd;
mod launch_cmd;
mod plot_cmd;
mod posegraph_cmd;
mod services;
mod topics_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "egoradar",
    version,
    about = "Radar-only ego-motion estimation daemon"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Start the processes of a launch file, supervise them, stop them cleanly.
    Launch {
        /// Launch file (TOML), e.g. launch/wheelchair-1kmh.toml
        file: PathBuf,
        /// Run directory (default recordings/<launch-name>-<UTC time>/)
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// Override a value of the file: `process.key=value`, e.g. capture.speed_kmh=6
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// iceoryx2 domain (prefix) of this run; default one of its own
        #[arg(long)]
        domain: Option<String>,
    },
    /// Run one service in this process (the launcher starts these).
    Service {
        /// capture | recorder
        name: String,
        /// The service's configuration section as TOML
        #[arg(long)]
        config: PathBuf,
    },
    /// Trajectory metrics with evo's definitions (ATE, yaw ATE, RPE, drift) and plots.
    Eval {
        /// Reference trajectory (TUM)
        #[arg(long)]
        gt: PathBuf,
        /// Estimated trajectory (TUM)
        #[arg(long)]
        est: PathBuf,
        /// Print metrics.json to stdout
        #[arg(long)]
        json: bool,
        /// Write metrics.json, trajectory.png and errors.png into this directory
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Largest time difference of associated poses, s (evo's --t_max_diff)
        #[arg(long, default_value_t = 0.01)]
        t_max_diff: f64,
    },
    /// Republish a recording's topics into a running pipeline's domain.
    Replay {
        /// The MCAP recording
        file: PathBuf,
        /// Recorded pace times this (default 1)
        #[arg(long, conflicts_with = "max")]
        speed: Option<f64>,
        /// As fast as the slowest subscriber allows, dropping nothing
        #[arg(long)]
        max: bool,
        /// Topics to replay (default: all but health), e.g. --topics cube,config
        #[arg(long, value_delimiter = ',')]
        topics: Vec<String>,
        /// Rename a topic or service: FROM=TO, e.g. cube=cube_replayed
        #[arg(long, value_name = "FROM=TO")]
        remap: Vec<String>,
        /// iceoryx2 domain to publish into (default: the default domain)
        #[arg(long)]
        domain: Option<String>,
    },
    /// One figure of a recorded run: trajectory and radar map, a range-azimuth map, the error.
    Plot(plot_cmd::PlotArgs),
    /// Write a simulated run of a launch file as a TI DCA1000 capture (adc_data.bin, the
    /// mmWave SDK .cfg, radar.toml, groundtruth.tum) for launch/dca1000-file.toml.
    ExportDca1000(export_cmd::ExportArgs),
    /// Write a simulated run of a launch file as the TI mmWave SDK demo's UART point-cloud
    /// stream (stream.bin, radar.toml, groundtruth.tum) for launch/ti-demo-uart.toml.
    ExportTiUart(export_ti_cmd::ExportTiArgs),
    /// SE(2) pose graphs in g2o format.
    Posegraph {
        #[command(subcommand)]
        command: PosegraphCommand,
    },
    /// Inspect the topics of running pipelines.
    Topics {
        #[command(subcommand)]
        command: TopicsCommand,
    },
}

#[derive(Subcommand)]
enum PosegraphCommand {
    /// Read VERTEX_SE2/EDGE_SE2 (or TORO's VERTEX2/EDGE2; vertices may be missing), build the
    /// initial guess, optimise (LM, DCS after the least-squares solution), write the result;
    /// print initial_chi2, final_chi2, iterations, converged and the reason for stopping
    /// (chi2 = sum of e'Ωe, as g2o).
    Optimize {
        input: PathBuf,
        output: PathBuf,
        /// Print the whole report as JSON
        #[arg(long)]
        json: bool,
        /// Gauss-Newton instead of Levenberg-Marquardt
        #[arg(long)]
        gauss_newton: bool,
        /// No robust kernel (plain least squares, as g2o without -robustKernel); same as
        /// --kernel none
        #[arg(long, conflicts_with = "kernel")]
        no_kernel: bool,
        /// Robust kernel: none, huber, cauchy, dcs (default dcs)
        #[arg(long, value_parser = parse_kernel)]
        kernel: Option<egoradar_optimiser::RobustKernel>,
        /// Kernel width: Φ for dcs (default 10), δ for huber and cauchy (against √χ²)
        #[arg(long)]
        kernel_width: Option<f64>,
        /// Apply the kernel from the first iteration instead of after the least-squares
        /// solution (can freeze a poor initial guess)
        #[arg(long)]
        kernel_from_start: bool,
        /// Initial guess: none (the file's poses; missing vertices by spanning tree),
        /// spanning-tree, chordal
        #[arg(long, default_value = "chordal")]
        init: egoradar_optimiser::InitMethod,
        /// Iterations over the whole solve (default 100)
        #[arg(long)]
        max_iterations: Option<usize>,
    },
}

fn parse_kernel(s: &str) -> Result<egoradar_optimiser::RobustKernel, String> {
    use egoradar_optimiser::RobustKernel;
    match s {
        "none" => Ok(RobustKernel::None),
        "huber" => Ok(RobustKernel::Huber),
        "cauchy" => Ok(RobustKernel::Cauchy),
        "dcs" => Ok(RobustKernel::Dcs),
        other => Err(format!(
            "unknown kernel `{other}` (none, huber, cauchy, dcs)"
        )),
    }
}

/// Which topic of which pipeline: what `topics hz`, `delay` and `echo` share.
#[derive(clap::Args)]
struct TopicArgs {
    /// `trajectory` or `egoradar/radar0/trajectory`
    topic: String,
    /// The pipeline's domain (default: the one running pipeline that has the topic)
    #[arg(long)]
    domain: Option<String>,
    /// The sensor of a topic named without its `egoradar/<sensor>/` prefix
    #[arg(long, default_value = "radar0")]
    sensor: String,
}

impl TopicArgs {
    fn watch(&self, mode: topics_cmd::Mode) -> anyhow::Result<()> {
        topics_cmd::watch(&self.topic, self.domain.as_deref(), &self.sensor, mode)
    }
}

#[derive(Subcommand)]
enum TopicsCommand {
    /// Every topic of every running pipeline.
    List {
        #[arg(long)]
        domain: Option<String>,
    },
    /// Message rate of a topic.
    Hz {
        #[command(flatten)]
        which: TopicArgs,
        /// Messages in the averaging window
        #[arg(long, default_value_t = 100)]
        window: usize,
        /// Stop after this many seconds
        #[arg(long)]
        duration: Option<f64>,
    },
    /// Age of each message of a topic as it arrives (now minus its frame's capture time),
    /// like `ros2 topic delay`, with a summary every second.
    Delay {
        #[command(flatten)]
        which: TopicArgs,
        /// Messages in the summary's window
        #[arg(long, default_value_t = 100)]
        window: usize,
        /// Stop after this many messages
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds
        #[arg(long)]
        duration: Option<f64>,
        /// Only the summaries, not a line per message
        #[arg(long)]
        quiet: bool,
    },
    /// Print messages of a topic.
    Echo {
        #[command(flatten)]
        which: TopicArgs,
        /// Stop after this many messages
        #[arg(long)]
        count: Option<u64>,
        /// Elements printed per message
        #[arg(long, default_value_t = 3)]
        elements: usize,
    },
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("egoradar: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Launch {
            file,
            run_dir,
            set,
            domain,
        } => launch_cmd::launch(&file, run_dir, &set, domain),
        Command::Service { name, config } => services::run(&name, &config),
        Command::Replay {
            file,
            speed,
            max,
            topics,
            remap,
            domain,
        } => services::replay::run_cli(file, speed, max, topics, &remap, domain),
        Command::Eval {
            gt,
            est,
            json,
            plots,
            t_max_diff,
        } => eval_cmd::eval(&gt, &est, json, plots.as_deref(), t_max_diff),
        Command::Plot(args) => plot_cmd::plot(&args),
        Command::ExportDca1000(args) => export_cmd::export(&args),
        Command::ExportTiUart(args) => export_ti_cmd::export(&args),
        Command::Posegraph {
            command:
                PosegraphCommand::Optimize {
                    input,
                    output,
                    json,
                    gauss_newton,
                    no_kernel,
                    kernel,
                    kernel_width,
                    kernel_from_start,
                    init,
                    max_iterations,
                },
        } => posegraph_cmd::optimize(&posegraph_cmd::OptimizeArgs {
            input,
            output,
            json,
            gauss_newton,
            kernel: if no_kernel {
                Some(egoradar_optimiser::RobustKernel::None)
            } else {
                kernel
            },
            kernel_width,
            kernel_from_start,
            init,
            max_iterations,
        }),
        Command::Topics { command } => match command {
            TopicsCommand::List { domain } => topics_cmd::list(domain.as_deref()),
            TopicsCommand::Hz {
                which,
                window,
                duration,
            } => which.watch(topics_cmd::Mode::Hz {
                window,
                duration: duration.map(Duration::from_secs_f64),
            }),
            TopicsCommand::Delay {
                which,
                window,
                count,
                duration,
                quiet,
            } => which.watch(topics_cmd::Mode::Delay {
                window,
                count,
                duration: duration.map(Duration::from_secs_f64),
                quiet,
            }),
            TopicsCommand::Echo {
                which,
                count,
                elements,
            } => which.watch(topics_cmd::Mode::Echo { count, elements }),
        },
    }
}
