//! Live MAVLink links: UDP (listening or sending), a TCP client and a serial port, behind
//! one trait, [`MavLink`], so that the bridge's loop does not care which it reads.
//!
//! | URL | what [`open`] does | who the replies go to |
//! |---|---|---|
//! | `udpin:IP:PORT` | binds (port 0: any free port, logged as `UDP listening`) | the last sender of an accepted frame; nobody before |
//! | `udpout:HOST:PORT` | resolves HOST, binds an ephemeral port | HOST:PORT, then the last sender of an accepted frame |
//! | `tcp:HOST:PORT` | nothing yet: connects at the first [`MavLink::receive`] | the server |
//! | `serial:PATH:BAUD` | opens the port (8N1, no flow control) at once, so a wrong path or a missing permission fails here | the port |
//!
//! **Peer following (UDP).** Both UDP forms send to the address of the latest datagram
//! that brought a frame the caller accepted ([`MavLink::confirm_sender`], after decoding
//! and, on a signed link, verifying), like MAVProxy's `udpin`: a ground station or router
//! that restarts on another port, or an autopilot answering from a different socket, is
//! followed without a restart, and noise or forged frames from elsewhere do not take the
//! link over. A `udpin` link has nobody to send to until someone speaks;
//! [`MavLink::send`] then says [`LinkSendError::NoPeer`] and nothing is sent.
//!
//! **Reopening (TCP, serial).** A byte-stream link that the other end closes (a rebooted
//! autopilot, a TCP router restarted) or that fails to read (a USB adapter unplugged: a
//! tty hangup) is dropped, reported once ([`LinkReadError::Closed`] or
//! [`LinkReadError::Lost`]), and reopened by a later `receive`, at most once per
//! [`LinkOptions::reconnect_period`]: a refused connection or a missing device costs one
//! attempt a second ([`LinkReadError::Reopen`]), and the link comes back by itself. Meanwhile
//! `send` says [`LinkSendError::NoPeer`].
//!
//! **Timing.** `receive` returns within about [`LinkOptions::read_timeout`] whatever
//! happens (a TCP connect attempt is bounded by [`LinkOptions::connect_timeout`]), so the
//! one thread that owns the link also serves queries and timers. `send` writes the whole
//! frame or fails.
//!
//! The bytes are not decoded here: [`Received::decode`] hands them to a
//! [`StreamDecoder`] as a datagram (whole frames) or as a piece of a stream.
//!
//! # Examples
//!
//! Two UDP ends on the loopback: an autopilot listening, and us sending to it.
//!
//! ```
//! use std::time::{Duration, Instant};
//! use boresight_mavlink::link::{self, MavLink};
//! use boresight_mavlink::mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
//! use boresight_mavlink::{StreamDecoder, encode_frame_v2};
//!
//! let mut autopilot = link::open(&"udpin:127.0.0.1:0".parse()?)?;
//! let port = autopilot.local_addr().expect("bound").port();
//! let mut onboard = link::open(&format!("udpout:127.0.0.1:{port}").parse()?)?;
//!
//! let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
//! onboard.send(&encode_frame_v2(1, 191, 0, &heartbeat))?;
//!
//! let (mut decoder, mut buf) = (StreamDecoder::new(), [0u8; 512]);
//! let deadline = Instant::now() + Duration::from_secs(5);
//! let mut frames = Vec::new();
//! while frames.is_empty() && Instant::now() < deadline {
//!     frames = autopilot.receive(&mut buf)?.decode(&buf, &mut decoder);
//! }
//! assert_eq!((frames[0].system_id, frames[0].component_id), (1, 191));
//! // The frame was good: its sender is whom the autopilot answers.
//! assert!(!autopilot.is_connected());
//! autopilot.confirm_sender();
//! assert!(autopilot.is_connected());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod reopen;
mod udp;
mod url;

use std::io;
use std::net::SocketAddr;
use std::time::Duration;

pub use url::{LinkUrl, LinkUrlError};

use crate::frame::Frame;
use crate::stream::StreamDecoder;

/// What one [`MavLink::receive`] brought.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[must_use]
pub enum Received {
    /// Nothing within the read timeout (or the link is waiting to reopen).
    Nothing,
    /// One UDP datagram of this many bytes at the start of the buffer: whole frames.
    Datagram(usize),
    /// This many bytes of a byte stream at the start of the buffer: frames may be cut
    /// anywhere.
    Stream(usize),
}

impl Received {
    /// Decodes what was received into `buf` (the buffer given to `receive`).
    pub fn decode(self, buf: &[u8], decoder: &mut StreamDecoder) -> Vec<Frame> {
        match self {
            Self::Nothing => Vec::new(),
            Self::Datagram(n) => decoder.push_datagram(&buf[..n.min(buf.len())]),
            Self::Stream(n) => decoder.push_stream(&buf[..n.min(buf.len())]),
        }
    }
}

/// Timing of a link. The defaults are those of `boresight mavlink`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkOptions {
    /// How long a receive waits for bytes (10 ms): short, because the thread that reads
    /// also answers queries and sends held gimbal commands at 10 Hz.
    pub read_timeout: Duration,
    /// The least time between two attempts to (re)open a TCP or serial link (1 s).
    pub reconnect_period: Duration,
    /// How long one TCP connect attempt may take (2 s).
    pub connect_timeout: Duration,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self {
            read_timeout: Duration::from_millis(10),
            reconnect_period: Duration::from_secs(1),
            connect_timeout: Duration::from_secs(2),
        }
    }
}

/// One live MAVLink link. See the module docs for what each kind does.
pub trait MavLink: Send {
    /// Waits at most about the read timeout for bytes and puts them at the start of
    /// `buf` (64 KiB holds any datagram). A TCP or serial link that is down is reopened
    /// here when its reconnect period has passed. Errors are never fatal: the link stays
    /// usable and the next call goes on (reopening if need be).
    fn receive(&mut self, buf: &mut [u8]) -> Result<Received, LinkReadError>;

    /// Sends bytes (whole frames) to the peer.
    fn send(&mut self, frame: &[u8]) -> Result<(), LinkSendError>;

    /// The last datagram held a frame the caller accepted (decoded and, on a signed link,
    /// verified): its sender becomes the peer replies go to. Without this a UDP link would
    /// follow anyone who sends it a byte. Byte-stream links have one peer: nothing to do.
    fn confirm_sender(&mut self) {}

    /// Whether there is someone to send to: a UDP link knows a peer, a byte-stream link
    /// is open.
    fn is_connected(&self) -> bool;

    /// The local address of a socket link (how a `udpin:…:0` link tells its port);
    /// `None` for serial and for a TCP link that is down.
    fn local_addr(&self) -> Option<SocketAddr>;

    /// What the link was opened from.
    fn url(&self) -> &LinkUrl;
}

/// Opens a link with the default [`LinkOptions`].
pub fn open(url: &LinkUrl) -> Result<Box<dyn MavLink>, LinkOpenError> {
    open_with(url, &LinkOptions::default())
}

/// Opens a link (see the module docs for what "open" means for each kind).
pub fn open_with(url: &LinkUrl, options: &LinkOptions) -> Result<Box<dyn MavLink>, LinkOpenError> {
    // A zero timeout means "block forever" to the socket API and is refused by it.
    let options = LinkOptions {
        read_timeout: options.read_timeout.max(Duration::from_millis(1)),
        connect_timeout: options.connect_timeout.max(Duration::from_millis(1)),
        ..*options
    };
    Ok(match url {
        LinkUrl::UdpIn(address) => Box::new(udp::UdpLink::listen(url, *address, &options)?),
        LinkUrl::UdpOut(address) => Box::new(udp::UdpLink::send_to(url, address, &options)?),
        LinkUrl::Tcp(address) => Box::new(reopen::tcp(url, address, &options)),
        LinkUrl::Serial { path, baud } => Box::new(reopen::serial(url, path, *baud, &options)?),
    })
}

/// Why a link could not be opened (or reopened).
#[derive(Debug, thiserror::Error)]
pub enum LinkOpenError {
    /// The UDP address cannot be bound (in use, not an address of this host).
    #[error("cannot bind UDP {address}")]
    Bind {
        /// The address.
        address: SocketAddr,
        /// What the socket said.
        #[source]
        source: io::Error,
    },
    /// The host name does not resolve.
    #[error("cannot resolve {address}")]
    Resolve {
        /// `HOST:PORT`.
        address: String,
        /// What the resolver said.
        #[source]
        source: io::Error,
    },
    /// The host name resolves to no address.
    #[error("{address} resolves to no address")]
    NoAddress {
        /// `HOST:PORT`.
        address: String,
    },
    /// The TCP connection was refused or timed out.
    #[error("TCP connect to {address}")]
    Connect {
        /// `HOST:PORT`.
        address: String,
        /// What the socket said.
        #[source]
        source: io::Error,
    },
    /// A socket option (timeout, no-delay) could not be set.
    #[error("cannot set up the socket of {address}")]
    Socket {
        /// The link's address.
        address: String,
        /// What the socket said.
        #[source]
        source: io::Error,
    },
    /// The serial port cannot be opened: a wrong path, a missing permission (the
    /// `dialout` group), a device in use, or a baud rate it refuses.
    #[error("cannot open serial port {path} at {baud} Bd")]
    Serial {
        /// Device path.
        path: String,
        /// Baud rate.
        baud: u32,
        /// What the port said.
        #[source]
        source: serialport::Error,
    },
}

/// Why a receive brought nothing. None of these is fatal (see [`MavLink::receive`]).
#[derive(Debug, thiserror::Error)]
pub enum LinkReadError {
    /// The other end closed the stream (TCP), or the tty hung up (it reads 0 only then):
    /// the link is down and will be reopened.
    #[error("{link}: closed by the other end, reopening")]
    Closed {
        /// The link.
        link: LinkUrl,
    },
    /// Reading the stream failed (a serial adapter unplugged, a TCP reset): the link is
    /// down and will be reopened.
    #[error("{link}: read failed, reopening")]
    Lost {
        /// The link.
        link: LinkUrl,
        /// What the read said.
        #[source]
        source: io::Error,
    },
    /// An attempt to reopen a link that is down failed; the next is one reconnect
    /// period later.
    #[error("{link}: still down, retrying in {retry_in:?}")]
    Reopen {
        /// The link.
        link: LinkUrl,
        /// Until the next attempt.
        retry_in: Duration,
        /// Why this attempt failed.
        #[source]
        source: LinkOpenError,
    },
    /// A UDP receive failed (typically the ICMP "port unreachable" an earlier send to a
    /// peer that is gone brought back). The socket is fine and stays.
    #[error("{link}: UDP receive failed")]
    Datagram {
        /// The link.
        link: LinkUrl,
        /// What the socket said.
        #[source]
        source: io::Error,
    },
}

impl LinkReadError {
    /// Whether the link went down (or stayed down) with this error, as opposed to a
    /// passing datagram error: what deserves a warning in a log.
    pub fn link_down(&self) -> bool {
        !matches!(self, Self::Datagram { .. })
    }
}

/// Why a send did not go out.
#[derive(Debug, thiserror::Error)]
pub enum LinkSendError {
    /// There is nobody to send to yet: a `udpin` link before the first datagram, or a
    /// TCP or serial link that is down. Nothing was sent; this is not a fault.
    #[error("{link}: no peer to send to yet")]
    NoPeer {
        /// The link.
        link: LinkUrl,
    },
    /// The write failed (the frame may be partly sent; the receiver's decoder resyncs).
    #[error("{link}: send failed")]
    Io {
        /// The link.
        link: LinkUrl,
        /// What the socket or port said.
        #[source]
        source: io::Error,
    },
}

/// Whether an I/O error only means "nothing arrived within the timeout".
fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

#[cfg(test)]
mod tests;
