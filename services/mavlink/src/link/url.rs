//! `udpin:IP:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT`, `serial:PATH:BAUD`: where the
//! autopilot is, as MAVProxy and the ground stations write it.

use std::fmt;
use std::net::{AddrParseError, SocketAddr};
use std::num::ParseIntError;
use std::str::FromStr;

/// Where the autopilot is. Parsed from and printed as the URL forms of the module docs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkUrl {
    /// Listen on a UDP address; replies go to the last sender (`udpin:127.0.0.1:14550`;
    /// port 0 takes any free port).
    UdpIn(SocketAddr),
    /// Send to a UDP address from an ephemeral port and read the replies there
    /// (`udpout:HOST:PORT`, also `udp:`).
    UdpOut(String),
    /// Connect to a TCP server (`tcp:HOST:PORT`, also `tcpout:`), reconnecting when it
    /// drops.
    Tcp(String),
    /// A serial port (`serial:/dev/ttyUSB0:57600`, 8N1, no flow control), reopened when
    /// it fails (a USB adapter unplugged and plugged back in).
    Serial {
        /// Device path (may itself contain `:`; the baud rate is after the last one).
        path: String,
        /// Baud rate, > 0.
        baud: u32,
    },
}

/// Why a link URL does not parse. Each message quotes the URL.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LinkUrlError {
    /// No `SCHEME:` prefix.
    #[error("{url:?}: expected SCHEME:ADDRESS (udpin, udpout, tcp, serial)")]
    NoScheme {
        /// The URL given.
        url: String,
    },
    /// A scheme this crate does not know.
    #[error("{url:?}: unknown link scheme {scheme:?} (udpin, udpout, tcp, serial)")]
    UnknownScheme {
        /// The URL given.
        url: String,
        /// Its scheme.
        scheme: String,
    },
    /// `udpin` needs a literal address to bind (no host name: which interface would it be?).
    #[error("{url:?}: udpin needs IP:PORT")]
    UdpInAddress {
        /// The URL given.
        url: String,
        /// What the address parser said.
        #[source]
        source: AddrParseError,
    },
    /// `udpout` and `tcp` need a non-empty host and a port in 0..=65535.
    #[error("{url:?}: expected HOST:PORT")]
    HostPort {
        /// The URL given.
        url: String,
    },
    /// `serial` needs a non-empty path and a baud rate.
    #[error("{url:?}: serial needs PATH:BAUD")]
    SerialPath {
        /// The URL given.
        url: String,
    },
    /// The baud rate is not a positive integer.
    #[error("{url:?}: bad baud rate")]
    BadBaud {
        /// The URL given.
        url: String,
        /// What the integer parser said (none for a zero).
        #[source]
        source: Option<ParseIntError>,
    },
}

impl FromStr for LinkUrl {
    type Err = LinkUrlError;

    fn from_str(s: &str) -> Result<Self, LinkUrlError> {
        let url = || s.to_string();
        let (scheme, rest) = s
            .split_once(':')
            .ok_or_else(|| LinkUrlError::NoScheme { url: url() })?;
        match scheme {
            "udpin" => rest
                .parse()
                .map(Self::UdpIn)
                .map_err(|source| LinkUrlError::UdpInAddress { url: url(), source }),
            "udpout" | "udp" => host_port(s, rest).map(Self::UdpOut),
            "tcp" | "tcpout" => host_port(s, rest).map(Self::Tcp),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .filter(|(path, _)| !path.is_empty())
                    .ok_or_else(|| LinkUrlError::SerialPath { url: url() })?;
                let baud: u32 = baud.parse().map_err(|e| LinkUrlError::BadBaud {
                    url: url(),
                    source: Some(e),
                })?;
                if baud == 0 {
                    return Err(LinkUrlError::BadBaud {
                        url: url(),
                        source: None,
                    });
                }
                Ok(Self::Serial {
                    path: path.into(),
                    baud,
                })
            }
            other => Err(LinkUrlError::UnknownScheme {
                url: url(),
                scheme: other.into(),
            }),
        }
    }
}

fn host_port(url: &str, rest: &str) -> Result<String, LinkUrlError> {
    let ok = rest
        .rsplit_once(':')
        .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
    if ok {
        Ok(rest.to_string())
    } else {
        Err(LinkUrlError::HostPort { url: url.into() })
    }
}

impl fmt::Display for LinkUrl {
    /// The canonical form, which parses back to the same value.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(address) => write!(f, "udpin:{address}"),
            Self::UdpOut(address) => write!(f, "udpout:{address}"),
            Self::Tcp(address) => write!(f, "tcp:{address}"),
            Self::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_print_back_and_say_why_not() {
        let cases = [
            (
                "udpin:127.0.0.1:14550",
                LinkUrl::UdpIn("127.0.0.1:14550".parse().unwrap()),
            ),
            ("udpin:[::1]:0", LinkUrl::UdpIn("[::1]:0".parse().unwrap())),
            (
                "udpout:localhost:14550",
                LinkUrl::UdpOut("localhost:14550".into()),
            ),
            ("tcp:127.0.0.1:5760", LinkUrl::Tcp("127.0.0.1:5760".into())),
            (
                "serial:/dev/ttyUSB0:57600",
                LinkUrl::Serial {
                    path: "/dev/ttyUSB0".into(),
                    baud: 57600,
                },
            ),
            // The baud rate is after the last colon: a by-id path may hold colons.
            (
                "serial:/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:921600",
                LinkUrl::Serial {
                    path: "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0".into(),
                    baud: 921_600,
                },
            ),
        ];
        for (text, url) in cases {
            assert_eq!(text.parse::<LinkUrl>().unwrap(), url, "{text}");
            assert_eq!(url.to_string().parse::<LinkUrl>().unwrap(), url, "{text}");
        }
        // The aliases MAVProxy users type.
        assert_eq!(
            "udp:10.0.0.2:14550".parse::<LinkUrl>().unwrap(),
            LinkUrl::UdpOut("10.0.0.2:14550".into())
        );
        assert_eq!(
            "tcpout:sitl:5760".parse::<LinkUrl>().unwrap(),
            LinkUrl::Tcp("sitl:5760".into())
        );

        let refused = |s: &str| s.parse::<LinkUrl>().unwrap_err();
        assert!(matches!(refused(""), LinkUrlError::NoScheme { .. }));
        assert!(matches!(
            refused("http://x"),
            LinkUrlError::UnknownScheme { scheme, .. } if scheme == "http"
        ));
        assert!(matches!(
            refused("udpin:nope"),
            LinkUrlError::UdpInAddress { .. }
        ));
        assert!(matches!(
            refused("udpin:1.2.3.4:99999"),
            LinkUrlError::UdpInAddress { .. }
        ));
        assert!(matches!(refused("tcp:5760"), LinkUrlError::HostPort { .. }));
        assert!(matches!(
            refused("tcp::5760"),
            LinkUrlError::HostPort { .. }
        ));
        assert!(matches!(
            refused("udpout:host:70000"),
            LinkUrlError::HostPort { .. }
        ));
        assert!(matches!(
            refused("serial:/dev/ttyS0"),
            LinkUrlError::SerialPath { .. }
        ));
        assert!(matches!(
            refused("serial:/dev/ttyS0:fast"),
            LinkUrlError::BadBaud {
                source: Some(_),
                ..
            }
        ));
        assert!(matches!(
            refused("serial::57600"),
            LinkUrlError::SerialPath { .. }
        ));
        assert!(matches!(
            refused("serial:/dev/ttyS0:0"),
            LinkUrlError::BadBaud { source: None, .. }
        ));
        // The message quotes what was typed.
        assert!(refused("tcp:5760").to_string().contains("\"tcp:5760\""));
    }
}
