//! `boresight router`: a zenoh router for one site, built on the router mode of the zenoh
//! crate the calibrators already link (no separate `zenohd` to build, pin and ship; the
//! routing is zenoh's own, nothing here relays data). Calibrators, bridges and ground
//! tools of the site connect to it as clients; the routers of the other sites connect to
//! each other (docs/TRANSPORT.md, "Deployment across sites (tested)").
//!
//! It runs until SIGINT or SIGTERM, logging the locators it listens on and every session
//! that opens or closes (router, peer or client), so that an operator (or a test) can see
//! the sites link, drop and relink.

use std::path::{Path, PathBuf};

use boresight_transport::zconfig::ZenohSettings;
use zenoh::sample::SampleKind;

use crate::config::Config;

/// Command-line arguments of `boresight router`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct Args {
    /// Endpoint to listen on, e.g. `tcp/0.0.0.0:7447` or `tls/0.0.0.0:7447` (repeatable;
    /// replaces the config's list; default: zenoh's router default, `tcp/[::]:7447`).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint of another site's router to link to, e.g. `tcp/10.0.0.2:7447`
    /// (repeatable; replaces the config's list). zenoh redials it whenever the link drops.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A zenoh JSON5 configuration (`.json5`/`.json`), or a boresight TOML whose `[zenoh]`
    /// section is used (listen, connect, scouting, TLS; its `mode` is ignored).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Run open without the start-up warning (listening or connecting beyond loopback
    /// without mutual TLS or an access table is deliberate); also `[zenoh] allow_insecure`.
    #[arg(long)]
    pub insecure: bool,
}

/// The zenoh settings of a router from its arguments: the file first, then the command
/// line's endpoints.
pub fn settings(args: &Args) -> anyhow::Result<ZenohSettings> {
    let mut settings = match &args.config {
        None => ZenohSettings::default(),
        Some(path) if is_zenoh_file(path) => ZenohSettings {
            config_file: Some(path.clone()),
            ..ZenohSettings::default()
        },
        Some(path) => {
            let config = Config::load(path)?;
            if let Some(mode) = config.zenoh.mode {
                // A site may share one boresight.toml between its calibrators (clients)
                // and its router: the router's mode is not the file's to choose.
                tracing::info!(
                    ?mode,
                    file = %path.display(),
                    "ignoring [zenoh] mode: a router runs in router mode"
                );
            }
            config.zenoh
        }
    };
    settings.mode = None;
    if !args.listen.is_empty() {
        settings.listen = Some(args.listen.clone());
    }
    if !args.connect.is_empty() {
        settings.connect = Some(args.connect.clone());
    }
    Ok(settings)
}

/// The zenoh configuration of a router: `settings` in router mode.
pub fn zenoh_config(settings: &ZenohSettings) -> anyhow::Result<zenoh::Config> {
    let mut config = settings.to_zenoh()?;
    config
        .insert_json5("mode", r#""router""#)
        .map_err(|e| anyhow::anyhow!("zenoh config key mode: {e}"))?;
    Ok(config)
}

/// Runs the router until SIGINT or SIGTERM. Needs a multi-threaded tokio runtime.
pub async fn execute(args: Args) -> anyhow::Result<()> {
    let settings = settings(&args)?;
    let root = settings
        .access
        .as_ref()
        .and_then(|a| a.root.clone())
        .unwrap_or_else(|| boresight_transport::names::DEFAULT_ROOT.to_string());
    settings.warn_if_open(&root, args.insecure, Some("router"));
    let config = zenoh_config(&settings)?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot start the zenoh router: {e}"))?;
    let zid = session.info().zid().await;
    let locators: Vec<String> = session
        .info()
        .locators()
        .await
        .iter()
        .map(ToString::to_string)
        .collect();
    tracing::info!(
        %zid,
        ?locators,
        listen = ?settings.listen,
        connect = ?settings.connect,
        mutual_tls = settings
            .tls
            .as_ref()
            .is_some_and(|t| t.enable_mtls == Some(true)),
        access_control = settings.access.is_some(),
        "router listening"
    );
    let events = session
        .info()
        .transport_events_listener()
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("transport events listener: {e}"))?;
    let stop = terminated();
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            event = events.recv_async() => {
                let Ok(event) = event else { break };
                let t = event.transport();
                let whatami = t.whatami().to_str();
                let remote = t.zid().to_string();
                match event.kind() {
                    SampleKind::Put => tracing::info!(whatami, zid = %remote, "session opened"),
                    SampleKind::Delete => tracing::info!(whatami, zid = %remote, "session closed"),
                }
            }
        }
    }
    tracing::info!("router stopping");
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the zenoh router session: {e}"))?;
    Ok(())
}

/// A `.json5` or `.json` file is a zenoh configuration; anything else a boresight TOML.
fn is_zenoh_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("json5") || e.eq_ignore_ascii_case("json"))
}

/// Resolves when SIGINT or SIGTERM arrives (SIGINT only where there is no SIGTERM).
async fn terminated() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!("no SIGTERM handler ({e}); stopping on SIGINT only");
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    let _ = tokio::signal::ctrl_c().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_file(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("bs-router-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn command_line_endpoints_replace_the_files() {
        let toml = temp_file(
            "site.toml",
            "[zenoh]\nmode = \"client\"\nlisten = [\"tcp/127.0.0.1:1\"]\nconnect = [\"tcp/10.9.0.1:7447\"]\nmulticast_scouting = false\n",
        );
        let from_file = settings(&Args {
            config: Some(toml.clone()),
            ..Args::default()
        })
        .unwrap();
        assert_eq!(from_file.mode, None);
        assert_eq!(from_file.multicast_scouting, Some(false));
        assert_eq!(from_file.connect, Some(vec!["tcp/10.9.0.1:7447".into()]));
        let overridden = settings(&Args {
            listen: vec!["tcp/127.0.0.1:2".into()],
            connect: vec!["tcp/10.9.0.2:7447".into(), "tcp/10.9.0.3:7447".into()],
            config: Some(toml),
            ..Args::default()
        })
        .unwrap();
        assert_eq!(overridden.listen, Some(vec!["tcp/127.0.0.1:2".into()]));
        assert_eq!(overridden.connect.as_ref().map(Vec::len), Some(2));
        assert_eq!(overridden.multicast_scouting, Some(false));
        let text = format!("{}", zenoh_config(&overridden).unwrap());
        assert!(text.contains(r#""mode":"router""#), "{text}");
        assert!(text.contains("10.9.0.3:7447"), "{text}");
    }

    #[test]
    fn a_json5_file_is_passed_to_zenoh_and_forced_to_router_mode() {
        let json5 = temp_file(
            "zenoh.json5",
            "{ mode: 'peer', connect: { endpoints: ['tcp/10.9.0.4:7447'] } }",
        );
        let s = settings(&Args {
            config: Some(json5.clone()),
            ..Args::default()
        })
        .unwrap();
        assert_eq!(s.config_file, Some(json5));
        let text = format!("{}", zenoh_config(&s).unwrap());
        assert!(
            text.contains(r#""mode":"router""#) && text.contains("10.9.0.4:7447"),
            "{text}"
        );
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let bad_toml = temp_file("bad.toml", "[zenoh]\nlisten = 3\n");
        assert!(
            settings(&Args {
                config: Some(bad_toml),
                ..Args::default()
            })
            .is_err()
        );
        let missing = settings(&Args {
            config: Some("/nonexistent/site.json5".into()),
            ..Args::default()
        })
        .unwrap();
        let err = zenoh_config(&missing).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/site.json5"), "{err}");
        let bad_endpoint = settings(&Args {
            listen: vec!["not an endpoint".into()],
            ..Args::default()
        })
        .unwrap();
        assert!(zenoh_config(&bad_endpoint).is_err());
    }

    #[test]
    fn a_router_and_a_client_exchange_data() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let args = Args {
                listen: vec!["tcp/127.0.0.1:0".into()],
                ..Args::default()
            };
            let mut s = settings(&args).unwrap();
            s.multicast_scouting = Some(false);
            let router = zenoh::open(zenoh_config(&s).unwrap()).await.unwrap();
            let locator = boresight_transport::zconfig::locators(&router).await;
            let client_settings = ZenohSettings {
                mode: Some(boresight_transport::zconfig::Mode::Client),
                connect: Some(locator),
                multicast_scouting: Some(false),
                ..ZenohSettings::default()
            };
            let a = zenoh::open(client_settings.to_zenoh().unwrap())
                .await
                .unwrap();
            let b = zenoh::open(client_settings.to_zenoh().unwrap())
                .await
                .unwrap();
            let sub = b.declare_subscriber("bs-router-test/x").await.unwrap();
            let mut got = None;
            for _ in 0..50 {
                a.put("bs-router-test/x", "hello").await.unwrap();
                if let Ok(Ok(s)) =
                    tokio::time::timeout(std::time::Duration::from_millis(100), sub.recv_async())
                        .await
                {
                    got = Some(s.payload().to_bytes().to_vec());
                    break;
                }
            }
            assert_eq!(got.as_deref(), Some(&b"hello"[..]));
        });
    }
}
