//! `swarm-sim`: run a scenario to a log, stream it, or generate a swarm (the experiments
//! that judge the engine with it are `boresight-eval`'s, in `swarm-sim/eval`).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "swarm-sim",
    version,
    about = "Deterministic UAV / pod / tracker simulator writing boresight log format v1"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a scenario: writes OUT/log.jsonl and OUT/truth.json.
    Run {
        /// Scenario file (TOML, see docs/SIMULATOR.md).
        scenario: PathBuf,
        /// Random seed; the same scenario and seed give byte-identical files.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
    },
    /// Fly a scenario through the streaming simulator (no log held in memory): a summary
    /// on stderr, and with --jsonl every message as a log line on stdout.
    Stream {
        /// Scenario file (TOML), e.g. from `swarm-sim generate`.
        scenario: PathBuf,
        /// Random seed (the same messages as `run` with this seed).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Simulated time per batch, ms (a live flight would advance by its frame time).
        #[arg(long = "step-ms", default_value_t = 10)]
        step_ms: u64,
        /// Write the messages to stdout as log format v1 lines.
        #[arg(long)]
        jsonl: bool,
    },
    /// Generate a swarm scenario of any size (TOML on stdout, or to --out).
    Generate {
        /// Number of UAVs (>= 1).
        #[arg(long)]
        uavs: usize,
        /// Number of ground units (at most 4 per cell of 6 UAVs).
        #[arg(long, default_value_t = 2)]
        ground: usize,
        /// Simulated duration, s (> 0).
        #[arg(
            long = "duration-s",
            default_value_t = 75.0,
            allow_negative_numbers = true
        )]
        duration_s: f64,
        /// Seed of every random draw; the same options give byte-identical TOML.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output file (default: stdout).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// `swarm-sim stream`: advances the flight batch by batch, as a live flight would, but
/// as fast as the machine allows.
fn stream(
    scenario: &swarm_sim::Scenario,
    seed: u64,
    step_ms: u64,
    jsonl: bool,
) -> anyhow::Result<()> {
    use std::io::Write as _;
    if step_ms == 0 {
        anyhow::bail!("--step-ms must be >= 1");
    }
    let started = std::time::Instant::now();
    let mut flight = swarm_sim::stream::FlightStream::new(scenario, seed)?;
    let built_s = started.elapsed().as_secs_f64();
    let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
    let mut batch = Vec::new();
    let mut until = flight.start_ns();
    let (mut messages, mut most_in_batch) = (0u64, 0usize);
    while !flight.is_done() {
        until = until.saturating_add(step_ms * 1_000_000);
        batch.clear();
        flight.advance_to(until, &mut batch);
        messages += batch.len() as u64;
        most_in_batch = most_in_batch.max(batch.len());
        if jsonl {
            for m in &batch {
                stdout.write_all(boresight_schemas::jsonl::to_line(m)?.as_bytes())?;
                stdout.write_all(b"\n")?;
            }
        }
    }
    stdout.flush()?;
    let total_s = started.elapsed().as_secs_f64();
    let pods = flight.truth().vehicles.len();
    let uav_s = pods as f64 * scenario.duration_s;
    tracing::info!(
        vehicles = scenario.vehicles.len(),
        pods,
        messages,
        most_in_batch,
        build_s = format!("{built_s:.3}"),
        total_s = format!("{total_s:.3}"),
        us_per_uav_s = format!("{:.1}", total_s * 1e6 / uav_s.max(1e-9)),
        ns_per_message = format!("{:.0}", total_s * 1e9 / (messages.max(1) as f64)),
        "streamed"
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a pipe or a CI log gets plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            scenario,
            seed,
            out,
        } => {
            let text = std::fs::read_to_string(&scenario)
                .with_context(|| format!("cannot read {}", scenario.display()))?;
            let parsed = swarm_sim::Scenario::from_toml(&text)
                .with_context(|| format!("in {}", scenario.display()))?;
            let output = swarm_sim::simulate(&parsed, seed)?;
            swarm_sim::output::write_run(&output, &out)?;
            for (vehicle, s) in &output.stats {
                tracing::info!(
                    vehicle = %vehicle,
                    frames = s.frames,
                    tracked = s.tracked,
                    dropped = s.dropped,
                    out_of_view = s.out_of_view,
                    wrong_lock = s.wrong_lock,
                    "tracker"
                );
            }
            tracing::info!(messages = output.messages.len(), out = %out.display(), "wrote log.jsonl and truth.json");
        }
        Command::Stream {
            scenario,
            seed,
            step_ms,
            jsonl,
        } => {
            let text = std::fs::read_to_string(&scenario)
                .with_context(|| format!("cannot read {}", scenario.display()))?;
            let parsed = swarm_sim::Scenario::from_toml(&text)
                .with_context(|| format!("in {}", scenario.display()))?;
            stream(&parsed, seed, step_ms, jsonl)?;
        }
        Command::Generate {
            uavs,
            ground,
            duration_s,
            seed,
            out,
        } => {
            let options = swarm_sim::generate::GenerateOptions {
                uavs,
                ground,
                duration_s,
                seed,
            };
            let text = swarm_sim::generate::generate_toml(&options)?;
            match out {
                Some(path) => {
                    std::fs::write(&path, text)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    tracing::info!(uavs, ground, cells = options.cells(), out = %path.display(), "wrote scenario");
                }
                None => {
                    use std::io::Write as _;
                    std::io::stdout()
                        .lock()
                        .write_all(text.as_bytes())
                        .context("cannot write to stdout")?;
                }
            }
        }
    }
    Ok(())
}
