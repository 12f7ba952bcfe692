//! `boresight convert [ID=]PATH... [--to jsonl] [-o OUT]`: any inputs `calibrate` reads
//! (a PX4 ULog, a DataFlash log, a ROS 2 bag, GPX/NMEA tracks, a tlog through the bridge,
//! a recording, log format v1), merged in GNSS-time order, written as log format v1 — the
//! translator users can script, and the input of `replay` and of plotting tools.
//! `--to mcap -o OUT.mcap`: the same as an MCAP recording, every message on its
//! `boresight.Message` channel and every fix as a `foxglove.LocationFix`, viewable in
//! Foxglove. Messages are written as they are read.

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
    /// The inputs (any format `calibrate` reads), merged in GNSS-time order.
    #[command(flatten)]
    pub input: crate::sources::InputArgs,
    /// Output format.
    #[arg(long, value_enum, default_value = "jsonl")]
    pub to: Format,
    /// TOML configuration (`[vehicles.<id>]`: what the files do not carry).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output file (default stdout).
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
}

/// Runs the subcommand.
pub fn execute(args: Args) -> anyhow::Result<()> {
    run(&args).map(|_| ())
}

/// Where the messages go.
enum Sink {
    Jsonl(Box<dyn Write>),
    Mcap(Box<boresight_record::Recorder>),
}

impl Sink {
    fn write(&mut self, message: &boresight_schemas::Message) -> anyhow::Result<()> {
        match self {
            Self::Jsonl(out) => {
                let line = to_line(message).context("cannot render a message")?;
                writeln!(out, "{line}").context("cannot write the output")
            }
            Self::Mcap(recorder) => {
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
                Ok(())
            }
        }
    }
}

/// Runs the command: every message written as it is read. Bad records are reported on
/// stderr; the count is returned. Nothing usable in the inputs is an error.
pub fn run(args: &Args) -> anyhow::Result<usize> {
    let config = crate::config::Config::load_or_default(args.config.as_deref())?;
    let inputs = args.input.open()?;
    let mut sink = match args.to {
        Format::Mcap => {
            let path = args
                .output
                .as_deref()
                .context("--to mcap writes a file: give -o OUT.mcap")?;
            let source = std::collections::BTreeMap::from([(
                "converted_from".to_string(),
                inputs.describe(),
            )]);
            Sink::Mcap(Box::new(
                boresight_record::Recorder::create(path, source)
                    .with_context(|| format!("cannot create {}", path.display()))?,
            ))
        }
        Format::Jsonl => Sink::Jsonl(match &args.output {
            Some(path) => Box::new(std::io::BufWriter::new(
                std::fs::File::create(path)
                    .with_context(|| format!("cannot create {}", path.display()))?,
            )),
            None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
        }),
    };
    let mut written: anyhow::Result<()> = Ok(());
    let read = inputs.stream(&config, |message| {
        if written.is_ok() {
            written = sink.write(message);
        }
    })?;
    for line in &read.report {
        eprintln!("{line}");
    }
    written?;
    match sink {
        Sink::Jsonl(mut out) => out.flush().context("cannot write the output")?,
        Sink::Mcap(recorder) => {
            recorder
                .finish_file()
                .context("cannot finish the recording")?;
        }
    }
    if read.messages == 0 {
        anyhow::bail!(
            "nothing usable in {} ({} bad records): is it one of the formats of \
             docs/INPUTS.md? --format ID=FORMAT names one",
            inputs.describe(),
            read.bad
        );
    }
    Ok(read.bad)
}
