//! zenoh session configuration: the few keys a deployment sets, plus a pass-through
//! zenoh JSON5 file for everything else.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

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
            // The table names certificates: a link without TLS has no name and is
            // refused everything. Said once here rather than discovered as silence.
            let plain: Vec<&String> = self
                .listen
                .iter()
                .chain(&self.connect)
                .flatten()
                .filter(|e| !e.starts_with("tls/"))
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
