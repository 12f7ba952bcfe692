//! zenoh session configuration: the few keys a deployment sets, plus a pass-through
//! zenoh JSON5 file for everything else.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::access::{AccessError, AccessSettings};

/// How a calibrator joins the swarm's zenoh network. Every field is optional: unset means
/// "leave zenoh's value" (from `config_file` if given, else zenoh's default: peer mode,
/// multicast scouting on, listening on all interfaces).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSettings {
    /// A zenoh JSON5 configuration file, applied first.
    pub config_file: Option<PathBuf>,
    /// `"peer"` (vehicles on one network) or `"client"` (through zenohd routers).
    pub mode: Option<Mode>,
    /// Endpoints to listen on, e.g. `["tcp/0.0.0.0:7447"]` or `["tls/0.0.0.0:7447"]`.
    pub listen: Option<Vec<String>>,
    /// Endpoints to connect to: peers, or the routers of a multi-site deployment.
    pub connect: Option<Vec<String>>,
    /// Multicast scouting (zenoh's default: on).
    pub multicast_scouting: Option<bool>,
    /// Gossip scouting: peers tell each other their locators (zenoh's default: on).
    pub gossip_scouting: Option<bool>,
    /// Run open without a warning: listening or connecting beyond loopback without mutual
    /// TLS and an access table is then deliberate (a lab network). Default false: such a
    /// node logs once, at start-up, what anyone on its network could do.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub allow_insecure: bool,
    /// TLS files for `tls/` endpoints.
    pub tls: Option<TlsSettings>,
    /// zenoh access control generated from the swarm's identities (certificate common
    /// names, `crate::access`). Unset: none, or the `access_control` of `config_file`.
    pub access: Option<AccessSettings>,
}

/// zenoh session mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Talks to other peers directly.
    Peer,
    /// Talks through a router.
    Client,
}

/// TLS certificate files (PEM).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsSettings {
    /// CA that signs the other side's certificate.
    pub root_ca_certificate: Option<PathBuf>,
    /// This side's certificate, for listening.
    pub listen_certificate: Option<PathBuf>,
    /// Its private key.
    pub listen_private_key: Option<PathBuf>,
    /// This side's certificate, for connecting (mutual TLS).
    pub connect_certificate: Option<PathBuf>,
    /// Its private key.
    pub connect_private_key: Option<PathBuf>,
    /// Require client certificates.
    pub enable_mtls: Option<bool>,
    /// Check that the certificate of the side connected to names the host of the
    /// endpoint (zenoh's default: yes). Off, any certificate of the CA is accepted
    /// wherever it answers: for vehicles whose addresses change.
    pub verify_name_on_connect: Option<bool>,
}

/// Why a zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ZenohConfigError {
    /// The JSON5 pass-through file could not be loaded.
    #[error("zenoh config file {path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// zenoh's message.
        message: String,
    },
    /// The access-control table could not be generated.
    #[error(transparent)]
    Access(#[from] AccessError),
    /// A key was refused by zenoh (bad endpoint, bad value).
    #[error("zenoh config key {key}: {message}")]
    Key {
        /// The key path.
        key: &'static str,
        /// zenoh's message.
        message: String,
    },
}

impl ZenohSettings {
    /// Settings for tests and single-machine demos: peer mode, listening on a free
    /// loopback port, multicast scouting off, gossip on (so peers that connect to one
    /// seed find each other and form a mesh), connecting to `connect`.
    pub fn loopback(connect: Vec<String>) -> Self {
        Self {
            mode: Some(Mode::Peer),
            listen: Some(vec!["tcp/127.0.0.1:0".into()]),
            connect: Some(connect),
            multicast_scouting: Some(false),
            gossip_scouting: Some(true),
            ..Self::default()
        }
    }

    /// Logs one warning when the node these settings configure reaches beyond loopback
    /// without mutual TLS or without an access table, unless `insecure` (the command's
    /// `--insecure`) or `allow_insecure` says that is deliberate. `mode` overrides the
    /// configured one (a router). A configuration zenoh refuses is not judged here: the
    /// session's own opening reports it.
    pub fn warn_if_open(&self, root: &str, insecure: bool, mode: Option<&str>) {
        if let Ok(config) = self.to_zenoh() {
            Exposure::of(&config, mode).warn_if_open(root, insecure || self.allow_insecure);
        }
    }

    /// The zenoh configuration.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, ZenohConfigError> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| ZenohConfigError::File {
                path: path.clone(),
                message: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &'static str, json5: String| {
            config
                .insert_json5(key, &json5)
                .map_err(|e| ZenohConfigError::Key {
                    key,
                    message: e.to_string(),
                })
        };
        if let Some(mode) = self.mode {
            set("mode", json(&mode))?;
        }
        if let Some(listen) = &self.listen {
            set("listen/endpoints", json(listen))?;
        }
        if let Some(connect) = &self.connect {
            set("connect/endpoints", json(connect))?;
        }
        if let Some(on) = self.multicast_scouting {
            set("scouting/multicast/enabled", json(&on))?;
        }
        if let Some(on) = self.gossip_scouting {
            set("scouting/gossip/enabled", json(&on))?;
        }
        if let Some(tls) = &self.tls {
            let files = [
                (
                    "transport/link/tls/root_ca_certificate",
                    &tls.root_ca_certificate,
                ),
                (
                    "transport/link/tls/listen_certificate",
                    &tls.listen_certificate,
                ),
                (
                    "transport/link/tls/listen_private_key",
                    &tls.listen_private_key,
                ),
                (
                    "transport/link/tls/connect_certificate",
                    &tls.connect_certificate,
                ),
                (
                    "transport/link/tls/connect_private_key",
                    &tls.connect_private_key,
                ),
            ];
            for (key, path) in files {
                if let Some(path) = path {
                    set(key, json(&path.display().to_string()))?;
                }
            }
            if let Some(on) = tls.enable_mtls {
                set("transport/link/tls/enable_mtls", json(&on))?;
            }
            if let Some(on) = tls.verify_name_on_connect {
                set("transport/link/tls/verify_name_on_connect", json(&on))?;
            }
        }
        if let Some(access) = &self.access {
            set("access_control", access.to_acl()?.to_string())?;
            if let Some(limits) = access.to_downsampling()? {
                set("downsampling", limits.to_string())?;
            }
            // The table names certificates: a link without TLS has no name and is
            // refused everything. Said once here rather than discovered as silence.
            let plain: Vec<&String> = self
                .listen
                .iter()
                .chain(&self.connect)
                .flatten()
                .filter(|e| !is_tls_endpoint(e))
                .collect();
            if !plain.is_empty() {
                tracing::warn!(
                    endpoints = ?plain,
                    "[zenoh.access] identifies peers by TLS certificate: links on these non-TLS endpoints will be refused everything"
                );
            }
        }
        Ok(config)
    }
}

/// What a node's zenoh configuration leaves open to whoever reaches it, read from the
/// configuration zenoh will run with (so a `config_file`'s settings count too).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Exposure {
    /// The session's mode (`peer`, `client`, `router`).
    pub mode: String,
    /// Endpoints listened on.
    pub listen: Vec<String>,
    /// Endpoints connected to.
    pub connect: Vec<String>,
    /// Multicast scouting: the node announces itself to, and links with, whoever answers on
    /// the local network.
    pub multicast_scouting: bool,
    /// Mutual TLS: the other side must show a certificate of `root_ca_certificate`.
    pub mutual_tls: bool,
    /// An access-control table is enabled.
    pub access_control: bool,
}

impl Exposure {
    /// Reads `config` as zenoh will run it, in `mode` when the configuration names none
    /// (a router is a router whatever its file says).
    pub fn of(config: &zenoh::Config, mode: Option<&str>) -> Self {
        let get = |key: &str| -> serde_json::Value {
            config
                .get_json(key)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or(serde_json::Value::Null)
        };
        let mode = mode.map(str::to_string).unwrap_or_else(|| {
            get("mode")
                .as_str()
                .map_or_else(|| "peer".to_string(), str::to_string)
        });
        // A list, or zenoh's per-mode default: {"router": [...], "peer": [...], ...}.
        let endpoints = |v: serde_json::Value| -> Vec<String> {
            let list = match v {
                serde_json::Value::Object(by_mode) => by_mode
                    .get(&mode)
                    .cloned()
                    .unwrap_or(serde_json::Value::Null),
                other => other,
            };
            list.as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|e| e.as_str().map(str::to_string))
                        .collect()
                })
                .unwrap_or_default()
        };
        let flag = |v: serde_json::Value, default: bool| v.as_bool().unwrap_or(default);
        let tls_files = [
            "root_ca_certificate",
            "connect_certificate",
            "listen_certificate",
        ]
        .iter()
        .all(|k| get(&format!("transport/link/tls/{k}")).is_string());
        Self {
            listen: endpoints(get("listen/endpoints")),
            connect: endpoints(get("connect/endpoints")),
            multicast_scouting: flag(get("scouting/multicast/enabled"), true),
            mutual_tls: tls_files && flag(get("transport/link/tls/enable_mtls"), false),
            access_control: flag(get("access_control/enabled"), false),
            mode,
        }
    }

    /// The endpoints that are not mutual-TLS ones (`tls/` or `quic/` with `enable_mtls`).
    pub fn plain_endpoints(&self) -> Vec<&String> {
        self.listen
            .iter()
            .chain(&self.connect)
            .filter(|e| !self.mutual_tls || !is_tls_endpoint(e))
            .collect()
    }

    /// Where the node reaches beyond this machine: endpoints not on loopback, multicast.
    pub fn beyond_loopback(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .listen
            .iter()
            .filter(|e| !is_loopback(e))
            .map(|e| format!("listens on {e}"))
            .chain(
                self.connect
                    .iter()
                    .filter(|e| !is_loopback(e))
                    .map(|e| format!("connects to {e}")),
            )
            .collect();
        if self.multicast_scouting {
            out.push("scouts by multicast (links with whoever answers)".into());
        }
        out
    }

    /// Every setting that leaves the node open, in words (empty: authenticated, or on
    /// loopback only).
    pub fn open_settings(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.beyond_loopback().is_empty() {
            return out;
        }
        if !self.mutual_tls {
            out.push(
                "no mutual TLS ([zenoh.tls] enable_mtls with a CA and this node's certificate): anyone may link"
                    .to_string(),
            );
        }
        let plain = self.plain_endpoints();
        if self.mutual_tls && !plain.is_empty() {
            out.push(format!("endpoints without TLS: {plain:?}"));
        }
        if !self.access_control {
            out.push(
                "no access table ([zenoh.access]): every member may publish any key".to_string(),
            );
        }
        if self.multicast_scouting {
            out.push(
                "multicast scouting on (zenoh's access control does not filter multicast)".into(),
            );
        }
        out
    }

    /// Logs one warning when the node is open beyond loopback, unless `allowed`.
    pub fn warn_if_open(&self, root: &str, allowed: bool) {
        let open = self.open_settings();
        if open.is_empty() || allowed {
            return;
        }
        tracing::warn!(
            reach = ?self.beyond_loopback(),
            open = ?open,
            "this node is open: anyone on that network may publish calibrations, statuses \
             and target positions under {root}/**, read every one, and query {root}/*/point \
             (aim a gimbal). Secure it with `boresight swarm init` (docs/TRANSPORT.md, \
             \"Authenticated swarm\"), or silence this with --insecure or [zenoh] allow_insecure = true"
        );
    }
}

/// Whether an endpoint's link is TLS (`tls/`, or `quic/`, whose TLS 1.3 zenoh configures
/// from the same `transport/link/tls` settings and whose certificate names access control
/// reads alike).
pub fn is_tls_endpoint(endpoint: &str) -> bool {
    endpoint.starts_with("tls/") || endpoint.starts_with("quic/")
}

/// Whether an endpoint (`tcp/127.0.0.1:7447`, `tls/[::1]:0#iface=lo`) stays on this machine.
pub fn is_loopback(endpoint: &str) -> bool {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let address = address.split(['#', '?']).next().unwrap_or(address);
    let host = address.rsplit_once(':').map_or(address, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// How much longer than zenoh's own start-up wait a peer-mode session gets to link to one
/// of its `connect` endpoints before that is said: a TLS handshake with a busy peer can
/// outlast zenoh's `scouting.delay`.
pub const LINK_GRACE: Duration = Duration::from_secs(1);

/// How often the link is looked for within [`LINK_GRACE`].
const LINK_POLL: Duration = Duration::from_millis(50);

/// zenoh's own start-up warning (`net/runtime/orchestrator.rs`, `start_peer`), which
/// [`open`] replaces: a logger drops events whose message is this text.
pub const ZENOH_START_WARNING: &str = "Scouting delay elapsed before start conditions are met.";

/// Opens a zenoh session: the way every boresight session opens.
///
/// In peer mode with `connect` endpoints, zenoh's start-up waits up to `scouting.delay`
/// for those peers to link and send their declarations, then logs
/// [`ZENOH_START_WARNING`] whether a peer answered a few milliseconds late (any busy
/// start) or nobody is there. boresight's logging drops that line; this says what matters
/// instead: when the session has linked to none of its `connect` endpoints within
/// [`LINK_GRACE`], one warning names them and what to check. zenoh keeps retrying them in
/// the background either way.
///
/// # Examples
///
/// ```no_run
/// # async fn f() -> zenoh::Result<()> {
/// use boresight_transport::zconfig::{ZenohSettings, open};
/// let config = ZenohSettings::loopback(vec![])
///     .to_zenoh()
///     .expect("a valid configuration");
/// let session = open(config).await?;
/// # drop(session);
/// # Ok(())
/// # }
/// ```
pub async fn open(config: zenoh::Config) -> Result<zenoh::Session, zenoh::Error> {
    let exposure = Exposure::of(&config, None);
    let session = zenoh::open(config).await?;
    warn_unlinked(&unlinked_connect(&session, &exposure).await);
    Ok(session)
}

/// Like [`open`], blocking.
pub fn open_wait(config: zenoh::Config) -> Result<zenoh::Session, zenoh::Error> {
    let exposure = Exposure::of(&config, None);
    let session = zenoh::open(config).wait()?;
    let unlinked = if awaits_link(&exposure) {
        let deadline = Instant::now() + LINK_GRACE;
        loop {
            if linked(session.info().peers_zid().wait())
                || linked(session.info().routers_zid().wait())
            {
                break Vec::new();
            }
            if Instant::now() >= deadline {
                break exposure.connect.clone();
            }
            std::thread::sleep(LINK_POLL);
        }
    } else {
        Vec::new()
    };
    warn_unlinked(&unlinked);
    Ok(session)
}

/// The `connect` endpoints of a peer-mode `session` that has linked to no peer or router
/// within [`LINK_GRACE`]; empty once linked, or with nothing to connect to (a router, or
/// a client, whose opening fails instead).
pub async fn unlinked_connect(session: &zenoh::Session, exposure: &Exposure) -> Vec<String> {
    if !awaits_link(exposure) {
        return Vec::new();
    }
    let deadline = Instant::now() + LINK_GRACE;
    loop {
        if linked(session.info().peers_zid().await) || linked(session.info().routers_zid().await) {
            return Vec::new();
        }
        if Instant::now() >= deadline {
            return exposure.connect.clone();
        }
        tokio::time::sleep(LINK_POLL).await;
    }
}

fn awaits_link(exposure: &Exposure) -> bool {
    exposure.mode == "peer" && !exposure.connect.is_empty()
}

fn linked(mut zids: impl Iterator) -> bool {
    zids.next().is_some()
}

fn warn_unlinked(unlinked: &[String]) {
    if !unlinked.is_empty() {
        tracing::warn!(
            connect = ?unlinked,
            "zenoh: no answer yet from any endpoint in [zenoh] connect (still trying in the \
             background): check that what they name is running and reachable from here, \
             and that the ports match what it listens on"
        );
    }
}

/// The locators a session listens on (with port 0, the ports the OS picked), so that
/// another session can connect to it.
pub async fn locators(session: &zenoh::Session) -> Vec<String> {
    session
        .info()
        .locators()
        .await
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// Like [`locators`], blocking.
pub fn locators_wait(session: &zenoh::Session) -> Vec<String> {
    session
        .info()
        .locators()
        .wait()
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// A value rendered for `insert_json5` (JSON is valid JSON5). Strings, booleans and
/// lists of strings cannot fail to serialise.
fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_settings_make_a_valid_config() {
        let c = ZenohSettings::loopback(vec!["tcp/127.0.0.1:7447".into()])
            .to_zenoh()
            .unwrap();
        let text = format!("{c}");
        assert!(text.contains("127.0.0.1:0"), "{text}");
    }

    #[test]
    fn a_pass_through_file_is_loaded_then_overridden() {
        let dir = std::env::temp_dir().join(format!("bs-zcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("zenoh.json5");
        std::fs::write(
            &file,
            "{ mode: 'client', connect: { endpoints: ['tcp/10.0.0.1:7447'] } }",
        )
        .unwrap();
        let only_file = ZenohSettings {
            config_file: Some(file.clone()),
            ..Default::default()
        };
        let text = format!("{}", only_file.to_zenoh().unwrap());
        assert!(
            text.contains("10.0.0.1:7447") && text.contains(r#""mode":"client""#),
            "{text}"
        );
        let overridden = ZenohSettings {
            connect: Some(vec!["tcp/127.0.0.1:9".into()]),
            ..only_file
        };
        let text = format!("{}", overridden.to_zenoh().unwrap());
        assert!(
            text.contains("127.0.0.1:9") && !text.contains("10.0.0.1"),
            "{text}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn quic_and_tls_endpoints_are_tls_and_nothing_else_is() {
        assert!(is_tls_endpoint("quic/10.0.0.1:7447") && is_tls_endpoint("tls/[::1]:7447"));
        for plain in [
            "tcp/10.0.0.1:7447",
            "udp/10.0.0.1:7447",
            "quicx/1.2.3.4:1",
            "",
        ] {
            assert!(!is_tls_endpoint(plain), "{plain}");
        }
    }

    #[test]
    fn an_open_default_is_seen_and_loopback_is_not() {
        let open = Exposure::of(&ZenohSettings::default().to_zenoh().unwrap(), None);
        assert_eq!(open.mode, "peer");
        assert!(open.multicast_scouting, "{open:?}");
        assert!(!open.mutual_tls && !open.access_control, "{open:?}");
        assert!(open.open_settings().len() >= 2, "{open:?}");
        let local = Exposure::of(&ZenohSettings::loopback(vec![]).to_zenoh().unwrap(), None);
        assert!(local.open_settings().is_empty(), "{local:?}");
        // A router's default endpoint comes from zenoh's per-mode table.
        let router = Exposure::of(
            &ZenohSettings::default().to_zenoh().unwrap(),
            Some("router"),
        );
        assert!(!router.listen.is_empty(), "{router:?}");
        assert!(is_loopback("tls/[::1]:7447") && is_loopback("tcp/localhost:1"));
        assert!(!is_loopback("tcp/0.0.0.0:7447") && !is_loopback("tcp/[::]:7447"));
    }

    #[test]
    fn bad_files_are_named() {
        let missing = ZenohSettings {
            config_file: Some("/nonexistent.json5".into()),
            ..Default::default()
        };
        assert!(
            missing
                .to_zenoh()
                .unwrap_err()
                .to_string()
                .contains("/nonexistent.json5")
        );
    }
}
