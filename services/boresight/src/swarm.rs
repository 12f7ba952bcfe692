//! `boresight swarm init DIR …` and `boresight swarm add NAME …`: the authenticated swarm of
//! docs/TRANSPORT.md ("Authenticated swarm") in one command: one authority, and per node a
//! certificate whose common name is the node's identity, its key, the authority's
//! certificate and a `boresight.toml` with `quic/` endpoints (or `tls/`, `--link`),
//! `[zenoh.tls]` (mutual TLS) and the swarm's one `[zenoh.access]` table.
//!
//! Certificates are made with `rcgen` (X.509 v3 as RFC 5280 profiles it: ECDSA P-256 keys,
//! PKCS#8 PEM, `basicConstraints` CA on the authority only, `extendedKeyUsage` serverAuth and
//! clientAuth on every node: each node listens and connects), so the machine that issues
//! them needs no openssl.
//!
//! Layout of DIR:
//!
//! ```text
//! swarm.toml                       the roster (who is who, router addresses, root)
//! authority/ca.pem, authority/ca.key   the authority; ca.key (0600) stays with the issuer
//! NAME/cert.pem, NAME/key.pem (0600), NAME/ca.pem, NAME/boresight.toml   one per node
//! ```
//!
//! A key is never overwritten: a re-run keeps every key and certificate already there and
//! rewrites the configuration files only (their `[zenoh]` endpoints and access table; other
//! tables an operator added are kept, comments are not).

use std::collections::BTreeMap;
use std::io::Write;
use std::net::IpAddr;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use boresight_transport::access::AccessSettings;
use boresight_transport::names::DEFAULT_ROOT;
use boresight_transport::zconfig::{Mode, TlsSettings, ZenohSettings};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, SanType,
};
use serde::{Deserialize, Serialize};

/// The zenoh port every node listens on unless told otherwise (zenoh's own default).
pub const DEFAULT_PORT: u16 = 7447;

/// Command-line arguments of `boresight swarm`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: SwarmCommand,
}

#[derive(Debug, clap::Subcommand)]
enum SwarmCommand {
    /// Write an authority and every node's certificate, key and boresight.toml into DIR.
    Init(InitArgs),
    /// Issue one more identity in DIR and rewrite every node's access table.
    Add(AddArgs),
}

/// `boresight swarm init`.
#[derive(Debug, clap::Args)]
pub struct InitArgs {
    /// Where the swarm's files go (created).
    pub dir: PathBuf,
    /// Vehicles (certificate name = vehicle id), comma-separated: `uav-1,uav-2`.
    #[arg(long, value_delimiter = ',', value_name = "IDS")]
    pub vehicles: Vec<String>,
    /// Ground stations (`status`, `view`, `point`, `record`), comma-separated.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    pub ground: Vec<String>,
    /// Routers and the address each listens on, comma-separated: `router-a=10.0.0.1` or
    /// `router-a=10.0.0.1:7448`. Every other node connects to them.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "NAME=ADDR[:PORT]",
        required = true
    )]
    pub routers: Vec<String>,
    /// A calibrator host and the vehicles it calibrates: `ground-host=uav-3,uav-4`
    /// (repeatable). Those vehicles get identities of their own too.
    #[arg(long, value_name = "NAME=IDS")]
    pub hosts: Vec<String>,
    /// A producer (replay, simulator, downlink hub) and the vehicles whose GNSS it plays:
    /// `replay=marker-1` (repeatable).
    #[arg(long, value_name = "NAME=IDS")]
    pub producers: Vec<String>,
    /// Root of the keys protected (`[serve] root` of every node).
    #[arg(long, default_value = DEFAULT_ROOT)]
    pub root: String,
    /// The links' protocol: `quic` (mutual TLS 1.3 over QUIC, UDP) or `tls` (over TCP;
    /// zenoh issue 2557 can crash a node under load there: docs/TRANSPORT.md).
    #[arg(long, value_enum, default_value_t = Link::Quic)]
    pub link: Link,
    /// Most messages a second a member may put on each of its keys, `[zenoh.access]
    /// max_rate_hz` (0: no limit). Every node drops what comes faster on a link, so one
    /// member's flood stops at the first honest node.
    #[arg(long, default_value_t = DEFAULT_MAX_RATE_HZ, value_name = "HZ")]
    pub max_rate_hz: f64,
    /// Address the peers and routers listen on.
    #[arg(long, default_value = "0.0.0.0")]
    pub bind: IpAddr,
    /// Port the peers listen on, and the routers unless their address names one (0: any
    /// free port, for peers on one machine).
    #[arg(long, default_value_t = DEFAULT_PORT)]
    pub port: u16,
    /// Where each node's files will be on the node, e.g. `/etc/boresight` (default: where
    /// they are written, DIR/NAME).
    #[arg(long, value_name = "PATH")]
    pub install_dir: Option<PathBuf>,
    /// `[serve] state_dir` of every node (default: the calibrator's own default).
    #[arg(long, value_name = "PATH")]
    pub state_dir: Option<PathBuf>,
    /// How long each node's certificate is valid, days.
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=3650))]
    pub days: u32,
    /// How long the authority's certificate is valid, days.
    #[arg(long, default_value_t = 3650, value_parser = clap::value_parser!(u32).range(1..=36500))]
    pub ca_days: u32,
    /// The authority's common name (default: `boresight swarm authority` and the first
    /// bytes of its key's SHA-256, so that two swarms' authorities never share a name).
    #[arg(long)]
    pub authority_name: Option<String>,
}

/// `swarm init`'s limit on each member's rate per key: above what a vehicle puts (GNSS at
/// 5–50 Hz, a target fix per tracked frame at ≤ 60 Hz, a calibration and a status at
/// 1–10 Hz, a replay at a few times real time), far below a flood.
pub const DEFAULT_MAX_RATE_HZ: f64 = 200.0;

/// `boresight swarm add`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("role").required(true)))]
pub struct AddArgs {
    /// The identity (certificate common name).
    pub name: String,
    /// The swarm's directory (written by `swarm init`).
    #[arg(long, default_value = ".")]
    pub dir: PathBuf,
    /// A vehicle.
    #[arg(long, group = "role")]
    pub vehicle: bool,
    /// A ground station.
    #[arg(long, group = "role")]
    pub ground: bool,
    /// A router listening at this address (`10.0.0.2` or `10.0.0.2:7448`).
    #[arg(long, group = "role", value_name = "ADDR[:PORT]")]
    pub router: Option<String>,
    /// A calibrator host of these vehicles, comma-separated.
    #[arg(long, group = "role", value_delimiter = ',', value_name = "IDS")]
    pub host: Option<Vec<String>>,
    /// A producer of these vehicles' GNSS, comma-separated.
    #[arg(long, group = "role", value_delimiter = ',', value_name = "IDS")]
    pub producer: Option<Vec<String>>,
}

/// The protocol of a swarm's links. Both carry mutual TLS and the certificate's common
/// name to access control.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Link {
    /// `quic/`: QUIC (quinn over UDP), TLS 1.3 with mutual authentication.
    Quic,
    /// `tls/`: TLS over TCP.
    Tls,
}

impl Link {
    /// The endpoint scheme, `quic` or `tls`.
    pub fn scheme(self) -> &'static str {
        match self {
            Link::Quic => "quic",
            Link::Tls => "tls",
        }
    }

    /// What a roster written before the choice existed used.
    fn before_the_choice() -> Self {
        Link::Tls
    }
}

/// The roster, `DIR/swarm.toml`: what `swarm add` and a re-run start from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Roster {
    /// Root of the keys protected.
    pub root: String,
    /// The links' protocol.
    #[serde(default = "Link::before_the_choice")]
    pub link: Link,
    /// Address peers and routers listen on.
    pub bind: IpAddr,
    /// Port peers listen on.
    pub port: u16,
    /// Where each node's files are on the node (unset: DIR/NAME).
    pub install_dir: Option<PathBuf>,
    /// `[serve] state_dir` of every node.
    pub state_dir: Option<PathBuf>,
    /// Node certificate validity, days.
    pub days: u32,
    /// Router name → `ADDR:PORT`.
    pub routers: BTreeMap<String, String>,
    /// Who is who (its `routers` are the keys of `routers`).
    pub access: AccessSettings,
}

/// The role of one identity, as the roster gives it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// A vehicle: a peer.
    Vehicle,
    /// A calibrator host: a peer.
    Host,
    /// A producer: a client of the routers.
    Producer,
    /// A ground station: a client of the routers.
    Ground,
    /// A router.
    Router,
}

impl Role {
    fn word(self) -> &'static str {
        match self {
            Role::Vehicle => "vehicle",
            Role::Host => "calibrator host",
            Role::Producer => "producer",
            Role::Ground => "ground station",
            Role::Router => "router",
        }
    }
}

impl Roster {
    /// Every identity with its role, in a stable order (routers first).
    pub fn identities(&self) -> Vec<(String, Role)> {
        let a = &self.access;
        let mut out: Vec<(String, Role)> = Vec::new();
        out.extend(self.routers.keys().map(|n| (n.clone(), Role::Router)));
        out.extend(a.vehicles.iter().map(|n| (n.clone(), Role::Vehicle)));
        out.extend(a.calibrators.keys().map(|n| (n.clone(), Role::Host)));
        out.extend(a.producers.keys().map(|n| (n.clone(), Role::Producer)));
        out.extend(a.ground_stations.iter().map(|n| (n.clone(), Role::Ground)));
        out
    }

    /// Refuses a name given twice, a bad router address, and what the access table
    /// refuses (bad vehicle ids, empty names).
    pub fn check(&self) -> anyhow::Result<()> {
        let mut seen = BTreeMap::new();
        for (name, role) in self.identities() {
            if let Some(first) = seen.insert(name.clone(), role) {
                bail!(
                    "{name:?} is named as a {} and as a {}: one identity, one role",
                    first.word(),
                    role.word()
                );
            }
            // A certificate's DNS name: letters, digits, '-' and '.' (RFC 1123).
            if name.is_empty()
                || !name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.')
            {
                bail!(
                    "identity {name:?}: use letters, digits, '-' and '.' only (it is the certificate's name)"
                );
            }
        }
        for (name, addr) in &self.routers {
            parse_addr(addr, self.port)
                .with_context(|| format!("router {name}: address {addr:?}"))?;
        }
        self.access
            .to_acl()
            .context("the access table of the swarm")?;
        Ok(())
    }

    /// The `[zenoh]` table of `name`, whose files are in `files`.
    fn zenoh(&self, name: &str, role: Role, files: &Path) -> anyhow::Result<ZenohSettings> {
        let router_endpoints: Vec<(String, String)> = self
            .routers
            .iter()
            .map(|(n, a)| {
                let (ip, port) = parse_addr(a, self.port)?;
                Ok((
                    n.clone(),
                    format!("{}/{}", self.link.scheme(), endpoint(ip, port)),
                ))
            })
            .collect::<anyhow::Result<_>>()?;
        let cert = files.join("cert.pem");
        let key = files.join("key.pem");
        let tls = TlsSettings {
            root_ca_certificate: Some(files.join("ca.pem")),
            listen_certificate: Some(cert.clone()),
            listen_private_key: Some(key.clone()),
            connect_certificate: Some(cert),
            connect_private_key: Some(key),
            enable_mtls: Some(true),
            // Routers are dialled at the address their certificate names; peers are dialled
            // wherever gossip saw them, which their certificates cannot name: there the
            // authority and the common name (the access table) decide.
            verify_name_on_connect: (role != Role::Router).then_some(false),
        };
        let mut z = ZenohSettings {
            multicast_scouting: Some(false),
            tls: Some(tls),
            access: Some(self.access.clone()),
            ..ZenohSettings::default()
        };
        match role {
            Role::Router => {
                let (_, port) = parse_addr(&self.routers[name], self.port)?;
                z.listen = Some(vec![format!(
                    "{}/{}",
                    self.link.scheme(),
                    endpoint(self.bind, port)
                )]);
                // One link per pair of routers: each dials those before it.
                z.connect = Some(
                    router_endpoints
                        .iter()
                        .take_while(|(n, _)| n != name)
                        .map(|(_, e)| e.clone())
                        .collect(),
                );
                // A zenoh 1.10 router does not relay between the peers linked to it (it
                // expects them meshed): its gossip is how they learn each other's
                // locators and link directly. Routers do not dial what gossip names
                // (zenoh's default autoconnect), so they still link only where told to.
                z.gossip_scouting = Some(true);
            }
            Role::Vehicle | Role::Host => {
                z.mode = Some(Mode::Peer);
                z.listen = Some(vec![format!(
                    "{}/{}",
                    self.link.scheme(),
                    endpoint(self.bind, self.port)
                )]);
                z.connect = Some(router_endpoints.into_iter().map(|(_, e)| e).collect());
                z.gossip_scouting = Some(true);
            }
            Role::Producer | Role::Ground => {
                z.mode = Some(Mode::Client);
                z.connect = Some(router_endpoints.into_iter().map(|(_, e)| e).collect());
            }
        }
        Ok(z)
    }
}

fn endpoint(ip: IpAddr, port: u16) -> String {
    match ip {
        IpAddr::V4(v4) => format!("{v4}:{port}"),
        IpAddr::V6(v6) => format!("[{v6}]:{port}"),
    }
}

/// `10.0.0.1`, `10.0.0.1:7448`, `[fd00::1]:7448` → address and port.
fn parse_addr(text: &str, default_port: u16) -> anyhow::Result<(IpAddr, u16)> {
    if let Ok(ip) = text.parse::<IpAddr>() {
        return Ok((ip, default_port));
    }
    let socket: std::net::SocketAddr = text
        .parse()
        .context("expected an IP address, optionally with :PORT")?;
    Ok((socket.ip(), socket.port()))
}

/// `NAME=a,b` → (NAME, [a, b]).
fn parse_assignment(flag: &str, text: &str) -> anyhow::Result<(String, Vec<String>)> {
    let Some((name, list)) = text.split_once('=') else {
        bail!("{flag} {text:?}: expected NAME=ID,ID,…");
    };
    let list: Vec<String> = list
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect();
    if list.is_empty() {
        bail!("{flag} {text:?}: no vehicle after '='");
    }
    Ok((name.trim().to_string(), list))
}

/// Runs `boresight swarm …`.
pub fn execute(args: Args) -> anyhow::Result<()> {
    match args.command {
        SwarmCommand::Init(a) => init(&a),
        SwarmCommand::Add(a) => add(&a),
    }
}

/// `swarm init`: the roster from the arguments, then every file it calls for.
pub fn init(args: &InitArgs) -> anyhow::Result<()> {
    if !args.max_rate_hz.is_finite() || args.max_rate_hz < 0.0 {
        bail!(
            "--max-rate-hz {}: give messages a second (0 for no limit)",
            args.max_rate_hz
        );
    }
    let mut access = AccessSettings {
        root: Some(args.root.clone()),
        vehicles: args.vehicles.clone(),
        ground_stations: args.ground.clone(),
        max_rate_hz: (args.max_rate_hz > 0.0).then_some(args.max_rate_hz),
        ..AccessSettings::default()
    };
    let mut routers = BTreeMap::new();
    for r in &args.routers {
        let Some((name, addr)) = r.split_once('=') else {
            bail!("--routers {r:?}: expected NAME=ADDR[:PORT]");
        };
        let (ip, port) = parse_addr(addr, args.port).with_context(|| format!("--routers {r:?}"))?;
        if port == 0 {
            bail!("--routers {r:?}: a router needs a port the others can dial (not 0)");
        }
        routers.insert(name.to_string(), endpoint(ip, port));
    }
    for h in &args.hosts {
        let (name, list) = parse_assignment("--hosts", h)?;
        // The vehicles a host calibrates still run bridges of their own: they are members.
        for v in &list {
            if !access.vehicles.contains(v) {
                access.vehicles.push(v.clone());
            }
        }
        access.calibrators.insert(name, list);
    }
    for p in &args.producers {
        let (name, list) = parse_assignment("--producers", p)?;
        access.producers.insert(name, list);
    }
    access.routers = routers.keys().cloned().collect();
    let roster = Roster {
        root: args.root.clone(),
        link: args.link,
        bind: args.bind,
        port: args.port,
        install_dir: args.install_dir.clone(),
        state_dir: args.state_dir.clone(),
        days: args.days,
        routers,
        access,
    };
    roster.check()?;
    std::fs::create_dir_all(&args.dir)
        .with_context(|| format!("cannot create {}", args.dir.display()))?;
    let authority =
        Authority::open_or_create(&args.dir, args.authority_name.as_deref(), args.ca_days)?;
    write_roster(&args.dir, &roster)?;
    write_nodes(&args.dir, &roster, &authority)
}

/// `swarm add`: one more identity in the roster, its files, every node's table rewritten.
pub fn add(args: &AddArgs) -> anyhow::Result<()> {
    let path = args.dir.join("swarm.toml");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {} (write it with `boresight swarm init`)",
            path.display()
        )
    })?;
    let mut roster: Roster =
        toml::from_str(&text).with_context(|| format!("invalid roster {}", path.display()))?;
    let name = args.name.clone();
    if roster.identities().iter().any(|(n, _)| *n == name) {
        bail!(
            "{name:?} is already in {}: one certificate per identity",
            path.display()
        );
    }
    let a = &mut roster.access;
    if args.vehicle {
        a.vehicles.push(name);
    } else if args.ground {
        a.ground_stations.push(name);
    } else if let Some(addr) = &args.router {
        let (ip, port) =
            parse_addr(addr, roster.port).with_context(|| format!("--router {addr:?}"))?;
        roster.routers.insert(name.clone(), endpoint(ip, port));
        roster.access.routers.push(name);
    } else if let Some(list) = &args.host {
        for v in list {
            if !a.vehicles.contains(v) {
                a.vehicles.push(v.clone());
            }
        }
        a.calibrators.insert(name, list.clone());
    } else if let Some(list) = &args.producer {
        a.producers.insert(name, list.clone());
    }
    roster.check()?;
    let authority = Authority::open(&args.dir)?;
    write_roster(&args.dir, &roster)?;
    write_nodes(&args.dir, &roster, &authority)
}

fn write_roster(dir: &Path, roster: &Roster) -> anyhow::Result<()> {
    let text = format!(
        "# The swarm's roster, written by `boresight swarm init` and `swarm add`; every\n\
         # node's boresight.toml is generated from it.\n{}",
        toml::to_string(roster).context("the roster as TOML")?
    );
    replace_file(&dir.join("swarm.toml"), text.as_bytes())
}

/// Every node's directory: a certificate and key when it has none, the authority's
/// certificate, and its configuration.
fn write_nodes(dir: &Path, roster: &Roster, authority: &Authority) -> anyhow::Result<()> {
    for (name, role) in roster.identities() {
        let node_dir = dir.join(&name);
        std::fs::create_dir_all(&node_dir)
            .with_context(|| format!("cannot create {}", node_dir.display()))?;
        let key_path = node_dir.join("key.pem");
        let cert_path = node_dir.join("cert.pem");
        let issued = if key_path.exists() {
            if !cert_path.exists() {
                bail!(
                    "{} exists without {}: remove the key to issue a new identity",
                    key_path.display(),
                    cert_path.display()
                );
            }
            false
        } else {
            let mut sans = vec![SanType::DnsName(
                name.as_str()
                    .try_into()
                    .with_context(|| format!("{name:?} is not a DNS name"))?,
            )];
            if role == Role::Router {
                let (ip, _) = parse_addr(&roster.routers[&name], roster.port)?;
                sans.push(SanType::IpAddress(ip));
            }
            let (cert, key) = authority.issue(&name, sans, roster.days)?;
            write_new(&key_path, key.as_bytes(), 0o600)?;
            replace_file(&cert_path, cert.as_bytes())?;
            true
        };
        replace_file(&node_dir.join("ca.pem"), authority.ca_pem.as_bytes())?;
        let files = roster
            .install_dir
            .clone()
            .unwrap_or_else(|| absolute(&node_dir));
        write_config(
            &node_dir.join("boresight.toml"),
            roster,
            &name,
            role,
            &files,
        )?;
        println!(
            "{name}: {} ({}){}",
            role.word(),
            node_dir.display(),
            if issued {
                ", certificate issued"
            } else {
                ", key kept"
            }
        );
    }
    Ok(())
}

fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}

/// The node's boresight.toml: `[serve] root` (and `state_dir`) and `[zenoh]` replaced,
/// every other table of an existing file kept.
fn write_config(
    path: &Path,
    roster: &Roster,
    name: &str,
    role: Role,
    files: &Path,
) -> anyhow::Result<()> {
    let mut table: toml::Table = match std::fs::read_to_string(path) {
        Ok(text) => toml::from_str(&text)
            .with_context(|| format!("{} is not TOML: fix or remove it", path.display()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => toml::Table::new(),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let serve = table
        .entry("serve")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let Some(serve) = serve.as_table_mut() else {
        bail!("{}: [serve] is not a table", path.display());
    };
    serve.insert("root".into(), roster.root.clone().into());
    // What this node calibrates, so that `serve --config FILE` (the packaged unit's
    // command) needs no `--vehicle`.
    let calibrates: Vec<String> = match role {
        // A vehicle a host calibrates may not publish its own calibration.
        Role::Vehicle
            if !roster
                .access
                .calibrators
                .values()
                .any(|hosted| hosted.iter().any(|v| v == name)) =>
        {
            vec![name.to_string()]
        }
        Role::Vehicle => Vec::new(),
        Role::Host => roster
            .access
            .calibrators
            .get(name)
            .cloned()
            .unwrap_or_default(),
        Role::Producer | Role::Ground | Role::Router => Vec::new(),
    };
    if !calibrates.is_empty() {
        serve.insert("vehicles".into(), calibrates.into());
    }
    if let Some(state) = &roster.state_dir {
        serve.insert("state_dir".into(), state.display().to_string().into());
    }
    let zenoh = roster.zenoh(name, role, files)?;
    table.insert(
        "zenoh".into(),
        toml::Value::try_from(&zenoh).context("[zenoh] as TOML")?,
    );
    let text = format!(
        "# boresight.toml of {name} ({}), written by `boresight swarm`: mutual TLS with the\n\
         # swarm's authority and the swarm's access table (docs/TRANSPORT.md, \"Authenticated\n\
         # swarm\"). `boresight swarm add` rewrites [zenoh]; other tables are kept.\n{}",
        role.word(),
        toml::to_string(&table).context("the node's config as TOML")?
    );
    replace_file(path, text.as_bytes())
}

/// Writes `bytes` to a new file with `mode`; refuses to replace one.
fn write_new(path: &Path, bytes: &[u8], mode: u32) -> anyhow::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("cannot create {} (never overwritten)", path.display()))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Replaces a public file (certificate, configuration) through a temporary one.
fn replace_file(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The swarm's authority: its certificate (PEM) and the issuer made of it and its key.
struct Authority {
    ca_pem: String,
    issuer: Issuer<'static, KeyPair>,
}

impl Authority {
    fn paths(dir: &Path) -> (PathBuf, PathBuf) {
        let a = dir.join("authority");
        (a.join("ca.pem"), a.join("ca.key"))
    }

    /// The authority of `dir`, made when there is none.
    fn open_or_create(dir: &Path, name: Option<&str>, days: u32) -> anyhow::Result<Self> {
        let (pem_path, key_path) = Self::paths(dir);
        if key_path.exists() || pem_path.exists() {
            return Self::open(dir);
        }
        let key = KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)
            .context("generating the authority's key")?;
        let mut params = CertificateParams::default();
        params.distinguished_name = DistinguishedName::new();
        let name = name.map_or_else(
            || {
                // The key identifier rcgen derives: SHA-256 of the public key.
                let short: String = params.key_identifier(&key)[..4]
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect();
                format!("boresight swarm authority {short}")
            },
            str::to_string,
        );
        params.distinguished_name.push(DnType::CommonName, name);
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let now = time::OffsetDateTime::now_utc();
        params.not_before = now - time::Duration::hours(1);
        params.not_after = now + time::Duration::days(i64::from(days));
        let cert = params
            .self_signed(&key)
            .context("signing the authority's certificate")?;
        let authority_dir = dir.join("authority");
        std::fs::create_dir_all(&authority_dir)
            .and_then(|()| {
                std::fs::set_permissions(&authority_dir, std::fs::Permissions::from_mode(0o700))
            })
            .with_context(|| format!("cannot create {}", authority_dir.display()))?;
        write_new(&key_path, key.serialize_pem().as_bytes(), 0o600)?;
        write_new(&pem_path, cert.pem().as_bytes(), 0o644)?;
        println!("authority: {} (keep ca.key apart)", authority_dir.display());
        Ok(Self {
            ca_pem: cert.pem(),
            issuer: Issuer::new(params, key),
        })
    }

    /// The authority written before.
    fn open(dir: &Path) -> anyhow::Result<Self> {
        let (pem_path, key_path) = Self::paths(dir);
        let ca_pem = std::fs::read_to_string(&pem_path).with_context(|| {
            format!(
                "cannot read the authority's certificate {}",
                pem_path.display()
            )
        })?;
        let key_text = std::fs::read_to_string(&key_path).with_context(|| {
            format!(
                "cannot read the authority's key {}: put it back to issue certificates",
                key_path.display()
            )
        })?;
        let key = KeyPair::from_pem(&key_text)
            .with_context(|| format!("{} is not a PEM private key", key_path.display()))?;
        let issuer = Issuer::from_ca_cert_pem(&ca_pem, key)
            .with_context(|| format!("{} is not a CA certificate", pem_path.display()))?;
        Ok(Self { ca_pem, issuer })
    }

    /// A certificate for `name` (PEM) and its new key (PKCS#8 PEM).
    fn issue(&self, name: &str, sans: Vec<SanType>, days: u32) -> anyhow::Result<(String, String)> {
        let key = KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)
            .with_context(|| format!("generating {name}'s key"))?;
        let mut params = CertificateParams::default();
        params.distinguished_name = DistinguishedName::new();
        params.distinguished_name.push(DnType::CommonName, name);
        params.subject_alt_names = sans;
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.use_authority_key_identifier_extension = true;
        let now = time::OffsetDateTime::now_utc();
        params.not_before = now - time::Duration::hours(1);
        params.not_after = now + time::Duration::days(i64::from(days));
        let cert = params
            .signed_by(&key, &self.issuer)
            .with_context(|| format!("signing {name}'s certificate"))?;
        Ok((cert.pem(), key.serialize_pem()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_and_assignments_parse() {
        assert_eq!(
            parse_addr("10.0.0.1", 7447).unwrap(),
            ("10.0.0.1".parse().unwrap(), 7447)
        );
        assert_eq!(
            parse_addr("10.0.0.1:7448", 7447).unwrap(),
            ("10.0.0.1".parse().unwrap(), 7448)
        );
        assert!(parse_addr("router.local", 7447).is_err());
        assert_eq!(
            parse_assignment("--hosts", "gh=uav-3,uav-4").unwrap(),
            ("gh".to_string(), vec!["uav-3".to_string(), "uav-4".into()])
        );
        assert!(parse_assignment("--hosts", "gh").is_err());
    }

    #[test]
    fn a_name_in_two_roles_is_refused() {
        let roster = Roster {
            root: "r".into(),
            link: Link::Quic,
            bind: "0.0.0.0".parse().unwrap(),
            port: 7447,
            install_dir: None,
            state_dir: None,
            days: 1,
            routers: [("x".to_string(), "10.0.0.1:7447".to_string())].into(),
            access: AccessSettings {
                vehicles: vec!["x".into()],
                routers: vec!["x".into()],
                ..Default::default()
            },
        };
        let e = roster.check().unwrap_err().to_string();
        assert!(e.contains("\"x\""), "{e}");
    }

    /// Each calibrating node's config names what it calibrates: a vehicle itself unless a
    /// host calibrates it, a host its vehicles, nobody else anything.
    #[test]
    fn a_node_config_names_the_vehicles_it_calibrates() {
        let roster = Roster {
            root: "r".into(),
            link: Link::Quic,
            bind: "0.0.0.0".parse().unwrap(),
            port: 7447,
            install_dir: None,
            state_dir: None,
            days: 1,
            routers: [("router".to_string(), "10.0.0.1:7447".to_string())].into(),
            access: AccessSettings {
                vehicles: vec!["uav-1".into(), "uav-2".into()],
                calibrators: [("gh".to_string(), vec!["uav-2".to_string()])].into(),
                ground_stations: vec!["ground".into()],
                routers: vec!["router".into()],
                ..Default::default()
            },
        };
        let dir = tempfile::tempdir().unwrap();
        let vehicles = |name: &str, role: Role| -> Option<toml::Value> {
            let path = dir.path().join(format!("{name}.toml"));
            write_config(&path, &roster, name, role, dir.path()).unwrap();
            let table: toml::Table =
                toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            table["serve"].get("vehicles").cloned()
        };
        let list = |names: &[&str]| {
            Some(toml::Value::from(
                names.iter().map(|n| n.to_string()).collect::<Vec<_>>(),
            ))
        };
        assert_eq!(vehicles("uav-1", Role::Vehicle), list(&["uav-1"]));
        assert_eq!(vehicles("uav-2", Role::Vehicle), None);
        assert_eq!(vehicles("gh", Role::Host), list(&["uav-2"]));
        assert_eq!(vehicles("ground", Role::Ground), None);
        assert_eq!(vehicles("router", Role::Router), None);
    }
}
