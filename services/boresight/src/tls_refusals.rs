//! A refused TLS link, said in plain words.
//!
//! zenoh's TLS and QUIC listeners log a failed handshake as rustls' error followed by
//! "Hint: increase the system open file limit." (zenoh-link-tls, `accept_task`): for a
//! certificate of another authority that reads `invalid peer certificate: UnknownIssuer`, or
//! `received fatal alert: UnknownCA` on the side whose certificate the other refused. This
//! layer watches zenoh's warnings and adds one of boresight's own, naming what happened and
//! what to check, keeping zenoh's text as a field.

use std::fmt::Debug;

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};

/// The layer (installed by `init_logging`).
pub struct TlsRefusals;

/// The text of an event's `message` field.
#[derive(Default)]
struct MessageText(String);

impl Visit for MessageText {
    fn record_debug(&mut self, field: &Field, value: &dyn Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0 = value.to_string();
        }
    }
}

/// What a rustls error in one of zenoh's messages means for a swarm, if it is one of a
/// refused certificate.
pub fn plain_words(zenoh_message: &str) -> Option<&'static str> {
    let m = zenoh_message;
    // DecryptError: the other side's certificate names this node's authority but is not
    // signed by its key (another authority of the same name).
    if m.contains("UnknownIssuer")
        || m.contains("UnknownCA")
        || m.contains("BadSignature")
        || m.contains("DecryptError")
    {
        Some(
            "a TLS link was refused: a certificate is not signed by the authority this node \
             trusts (root_ca_certificate): an impostor, or a node given another swarm's ca.pem",
        )
    } else if m.contains("Expired") || m.contains("CertificateExpired") {
        Some(
            "a TLS link was refused: a certificate has expired or is not yet valid (or a \
             clock is wrong): issue a new one with `boresight swarm init`",
        )
    } else if m.contains("NotValidForName") {
        Some(
            "a TLS link was refused: the certificate of the side dialled does not name the \
             address dialled: issue it with that address, or set [zenoh.tls] \
             verify_name_on_connect = false",
        )
    } else if m.contains("CertificateRequired") || m.contains("NoCertificatesPresented") {
        Some(
            "a TLS link was refused: the other side showed no certificate (mutual TLS is on \
             here, enable_mtls, and not there)",
        )
    } else {
        None
    }
}

impl<S: Subscriber> Layer<S> for TlsRefusals {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        if !meta.target().starts_with("zenoh") || *meta.level() > Level::WARN {
            return;
        }
        let mut text = MessageText::default();
        event.record(&mut text);
        if let Some(plain) = plain_words(&text.0) {
            tracing::warn!(target: "boresight::tls", zenoh = %text.0, "{plain}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_named_and_other_warnings_are_not() {
        let unknown =
            "invalid peer certificate: UnknownIssuer. Hint: increase the system open file limit.";
        assert!(plain_words(unknown).is_some_and(|p| p.contains("not signed by the authority")));
        assert!(
            plain_words(
                "received fatal alert: UnknownCA. Hint: increase the system open file limit."
            )
            .is_some()
        );
        assert!(
            plain_words("invalid peer certificate: Expired").is_some_and(|p| p.contains("expired"))
        );
        assert_eq!(plain_words("Too many open files"), None);
    }
}
