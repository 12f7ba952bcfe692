//! `boresight convert FLIGHT.tlog --to jsonl [-o OUT]`: a telemetry log as log format v1,
//! through the same bridge and reader as `calibrate`, for inspection or for the tools that
//! read JSON Lines (`replay`, plotting). `--to mcap -o OUT.mcap`: any input (a log, a
//! tlog, a recording) as an MCAP recording: every message on its `boresight.Message`
//! channel and every fix as a `foxglove.LocationFix` — a vehicle's own log made
//! viewable in Foxglove and readable wherever recordings are.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use boresight_schemas::jsonl::to_line;

/// Output formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Log format v1, JSON Lines.
    Jsonl,
    /// An MCAP recording (needs -o).
    Mcap,
}

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// The .tlog file (or a JSONL log or MCAP recording, which is validated and rewritten).
    pub input: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "jsonl")]
    pub to: Format,
    /// MAVLink bridge configuration (TOML, docs/MAVLINK.md).
    #[arg(long)]
    pub mavlink_config: Option<PathBuf>,
    /// Output file (default stdout).
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
}

/// Runs the subcommand.
pub fn execute(args: Args) -> anyhow::Result<()> {
    run(&args).map(|_| ())
}

/// Runs the command. Bad records are reported on stderr; the count is returned.
pub fn run(args: &Args) -> anyhow::Result<usize> {
    let (_, input) = crate::input::load(&args.input, args.mavlink_config.as_deref())?;
    for line in &input.report {
        eprintln!("{line}");
    }
    if args.to == Format::Mcap {
        let path = args
            .output
            .as_deref()
            .context("--to mcap writes a file: give -o OUT.mcap")?;
        let source = std::collections::BTreeMap::from([(
            "converted_from".to_string(),
            args.input.display().to_string(),
        )]);
        let mut recorder = boresight_record::Recorder::create(path, source)
            .with_context(|| format!("cannot create {}", path.display()))?;
        for message in &input.messages {
            // A log has no receive time: its messages are logged at their own stamps.
            let t = message.stamp_ns();
            recorder
                .message(message, boresight_record::Source::Log, t)
                .context("cannot record a message")?;
            if let boresight_schemas::Message::Geo(g) = message {
                recorder
                    .geo_fix(g, boresight_record::Source::Log, t)
                    .context("cannot record a fix")?;
            }
        }
        recorder
            .finish_file()
            .with_context(|| format!("cannot finish {}", path.display()))?;
        return Ok(input.bad);
    }
    let mut out: Box<dyn Write> = match &args.output {
        Some(path) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
    };
    match args.to {
        Format::Mcap => {}
        Format::Jsonl => {
            for message in &input.messages {
                let line = to_line(message).context("cannot render a message")?;
                writeln!(out, "{line}").context("cannot write the output")?;
            }
        }
    }
    out.flush().context("cannot write the output")?;
    Ok(input.bad)
}
