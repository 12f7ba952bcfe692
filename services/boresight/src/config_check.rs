//! `boresight config check FILE`: parses and validates a configuration, then says in words
//! what the node it configures may do in the swarm: who it is (the common name of its
//! certificate), what it may publish and query under the access table, which endpoints it
//! listens on and connects to (with or without mutual TLS), and every setting that leaves
//! it open. Exits non-zero when the file is invalid or names a certificate that is
//! missing, expired, not of the configured authority, or not in the access table.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use boresight_transport::zconfig::{Exposure, is_tls_endpoint};

use crate::config::Config;

/// Command-line arguments of `boresight config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: ConfigCommand,
}

#[derive(Debug, clap::Subcommand)]
enum ConfigCommand {
    /// Parse and validate FILE, and print what the node may do and what leaves it open.
    Check {
        /// A boresight TOML configuration.
        file: PathBuf,
    },
}

/// Runs `boresight config …`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    match args.command {
        ConfigCommand::Check { file } => {
            let (text, problems) = check(&file)?;
            print!("{text}");
            if problems > 0 {
                bail!("{}: {problems} problem(s) above", file.display());
            }
            Ok(())
        }
    }
}

/// A certificate's common name and validity, read from its PEM file and checked against
/// the authority's certificate.
struct CertificateFacts {
    common_name: Option<String>,
    expired: bool,
    signed_by_ca: Option<bool>,
}

fn read_pem_der(path: &Path) -> anyhow::Result<Vec<u8>> {
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(&text)
        .map_err(|e| anyhow::anyhow!("{} is not a PEM certificate: {e}", path.display()))?;
    Ok(pem.contents)
}

fn certificate_facts(cert: &Path, ca: Option<&Path>) -> anyhow::Result<CertificateFacts> {
    let der = read_pem_der(cert)?;
    let (_, x509) = x509_parser::parse_x509_certificate(&der)
        .map_err(|e| anyhow::anyhow!("{} is not an X.509 certificate: {e}", cert.display()))?;
    let common_name = x509
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .map(str::to_string);
    let expired = !x509.validity().is_valid();
    let signed_by_ca = match ca {
        None => None,
        Some(ca) => {
            let ca_der = read_pem_der(ca)?;
            let (_, ca_x509) = x509_parser::parse_x509_certificate(&ca_der).map_err(|e| {
                anyhow::anyhow!("{} is not an X.509 certificate: {e}", ca.display())
            })?;
            Some(
                x509.issuer().to_string() == ca_x509.subject().to_string()
                    && x509.verify_signature(Some(ca_x509.public_key())).is_ok(),
            )
        }
    };
    Ok(CertificateFacts {
        common_name,
        expired,
        signed_by_ca,
    })
}

/// The report on `file` and the number of problems in it (an invalid file is an error).
pub fn check(file: &Path) -> anyhow::Result<(String, usize)> {
    let config = Config::load(file)?;
    let mut out = String::new();
    let mut problems = 0;
    let z = &config.zenoh;
    let root = config.serve.root.clone();
    let _ = writeln!(out, "{}: valid (root {root})", file.display());

    // Who this node is: the common name of its certificate.
    let tls = z.tls.as_ref();
    let cert = tls.and_then(|t| {
        t.connect_certificate
            .as_ref()
            .or(t.listen_certificate.as_ref())
    });
    let ca = tls.and_then(|t| t.root_ca_certificate.as_deref());
    let mut identity = None;
    match cert {
        None => {
            let _ = writeln!(out, "identity: none (no TLS certificate)");
        }
        Some(cert) => match certificate_facts(cert, ca) {
            Err(e) => {
                problems += 1;
                let _ = writeln!(out, "PROBLEM: {e:#}");
            }
            Ok(facts) => {
                let name = facts.common_name.clone().unwrap_or_default();
                let _ = writeln!(
                    out,
                    "identity: {name:?} (common name of {})",
                    cert.display()
                );
                if facts.expired {
                    problems += 1;
                    let _ = writeln!(
                        out,
                        "PROBLEM: {} has expired or is not yet valid",
                        cert.display()
                    );
                }
                if facts.signed_by_ca == Some(false) {
                    problems += 1;
                    let _ = writeln!(
                        out,
                        "PROBLEM: {} is not signed by the authority {}: every link will be refused",
                        cert.display(),
                        ca.map(|p| p.display().to_string()).unwrap_or_default()
                    );
                }
                identity = facts.common_name;
            }
        },
    }

    // What it may do under the access table.
    let mut mode = z.mode.map(|m| format!("{m:?}").to_lowercase());
    match (&z.access, &identity) {
        (None, _) => {
            let _ = writeln!(
                out,
                "access table: none: this node accepts any key from anyone who links to it"
            );
        }
        (Some(_), None) => {
            let _ = writeln!(
                out,
                "access table: set, but this node has no certificate: its links have no name and are refused everything"
            );
            problems += 1;
        }
        (Some(access), Some(name)) => match access.permissions(name)? {
            None => {
                problems += 1;
                let _ = writeln!(
                    out,
                    "PROBLEM: {name:?} is not in [zenoh.access]: the other members refuse everything it sends"
                );
            }
            Some(p) => {
                if p.roles.contains(&"router") {
                    mode = Some("router".into());
                }
                let list = |keys: &[String]| {
                    if keys.is_empty() {
                        "nothing".to_string()
                    } else {
                        keys.join(", ")
                    }
                };
                let _ = writeln!(out, "role: {}", p.roles.join(", "));
                let _ = writeln!(out, "may publish: {}", list(&p.publish));
                if !p.denied.is_empty() {
                    let _ = writeln!(out, "may not publish: {}", list(&p.denied));
                }
                let _ = writeln!(out, "may query: {}", list(&p.query));
                let _ = writeln!(out, "may subscribe to: {}", list(&p.subscribe));
                let _ = match access.max_rate_hz.filter(|r| *r > 0.0) {
                    Some(rate) => writeln!(
                        out,
                        "rate limit: at most {rate} messages/s per member on each key it \
                         publishes (more, on one link, is dropped on arrival)"
                    ),
                    None => writeln!(
                        out,
                        "rate limit: none: a member may flood its own keys at any rate"
                    ),
                };
            }
        },
    }

    // Its endpoints and what leaves it open, as zenoh will run it.
    let zenoh_config = z
        .to_zenoh()
        .with_context(|| format!("{}: the [zenoh] table", file.display()))?;
    let exposure = Exposure::of(&zenoh_config, mode.as_deref());
    let secured = |e: &String| {
        if exposure.mutual_tls && is_tls_endpoint(e) {
            "mutual TLS"
        } else if is_tls_endpoint(e) {
            "TLS without client certificates"
        } else {
            "no TLS"
        }
    };
    let _ = writeln!(out, "mode: {}", exposure.mode);
    for e in &exposure.listen {
        let _ = writeln!(out, "listens on {e} ({})", secured(e));
    }
    if exposure.listen.is_empty() {
        let _ = writeln!(out, "listens on nothing");
    }
    for e in &exposure.connect {
        let _ = writeln!(out, "connects to {e} ({})", secured(e));
    }
    let _ = writeln!(
        out,
        "multicast scouting: {}",
        if exposure.multicast_scouting {
            "on"
        } else {
            "off"
        }
    );
    let open = exposure.open_settings();
    if open.is_empty() {
        let _ = writeln!(
            out,
            "open settings: none{}",
            if exposure.beyond_loopback().is_empty() {
                " (loopback only)"
            } else {
                ""
            }
        );
    } else {
        for o in &open {
            let _ = writeln!(out, "OPEN: {o}");
        }
        if z.allow_insecure {
            let _ = writeln!(
                out,
                "(allow_insecure = true: the start-up warning is silenced)"
            );
        }
    }
    Ok((out, problems))
}
