//! UDP links: `udpin` (bound to a known address, answering whoever last sent a frame the
//! caller accepted) and `udpout` (an ephemeral port sending to a known address, then
//! following its accepted answers). A datagram of noise, forged or unsigned frames does not
//! move the link: the caller confirms a sender with [`MavLink::confirm_sender`].

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

use super::{
    LinkOpenError, LinkOptions, LinkReadError, LinkSendError, LinkUrl, MavLink, Received,
    is_timeout,
};

pub(super) struct UdpLink {
    url: LinkUrl,
    socket: UdpSocket,
    /// Where sends go: the latest sender (or, for `udpout`, the configured address until
    /// someone answers).
    peer: Option<SocketAddr>,
    /// The sender of the latest datagram, until the caller confirms it.
    latest_sender: Option<SocketAddr>,
    options: LinkOptions,
}

impl UdpLink {
    pub(super) fn listen(
        url: &LinkUrl,
        address: SocketAddr,
        options: &LinkOptions,
    ) -> Result<Self, LinkOpenError> {
        let socket =
            UdpSocket::bind(address).map_err(|source| LinkOpenError::Bind { address, source })?;
        if let Ok(local) = socket.local_addr() {
            // Port 0 binds any free port: this line is how a caller learns which.
            tracing::info!(%local, "UDP listening");
        }
        Self::new(url, socket, None, options)
    }

    pub(super) fn send_to(
        url: &LinkUrl,
        address: &str,
        options: &LinkOptions,
    ) -> Result<Self, LinkOpenError> {
        let peer = resolve(address)?;
        let local: SocketAddr = if peer.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        let socket = UdpSocket::bind(local).map_err(|source| LinkOpenError::Bind {
            address: local,
            source,
        })?;
        Self::new(url, socket, Some(peer), options)
    }

    fn new(
        url: &LinkUrl,
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        options: &LinkOptions,
    ) -> Result<Self, LinkOpenError> {
        socket
            .set_read_timeout(Some(options.read_timeout))
            .map_err(|source| LinkOpenError::Socket {
                address: url.to_string(),
                source,
            })?;
        Ok(Self {
            url: url.clone(),
            socket,
            peer,
            latest_sender: None,
            options: *options,
        })
    }
}

/// The first address `HOST:PORT` resolves to.
pub(super) fn resolve(address: &str) -> Result<SocketAddr, LinkOpenError> {
    address
        .to_socket_addrs()
        .map_err(|source| LinkOpenError::Resolve {
            address: address.into(),
            source,
        })?
        .next()
        .ok_or_else(|| LinkOpenError::NoAddress {
            address: address.into(),
        })
}

impl MavLink for UdpLink {
    fn receive(&mut self, buf: &mut [u8]) -> Result<Received, LinkReadError> {
        match self.socket.recv_from(buf) {
            Ok((n, from)) => {
                self.latest_sender = Some(from);
                Ok(Received::Datagram(n))
            }
            Err(e) if is_timeout(&e) => Ok(Received::Nothing),
            Err(source) => {
                // Such errors come straight back (an ICMP answer is queued per send):
                // wait as a read would, or the caller's loop would spin.
                std::thread::sleep(self.options.read_timeout);
                Err(LinkReadError::Datagram {
                    link: self.url.clone(),
                    source,
                })
            }
        }
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), LinkSendError> {
        let Some(peer) = self.peer else {
            return Err(LinkSendError::NoPeer {
                link: self.url.clone(),
            });
        };
        self.socket
            .send_to(frame, peer)
            .map(|_| ())
            .map_err(|source| LinkSendError::Io {
                link: self.url.clone(),
                source,
            })
    }

    fn confirm_sender(&mut self) {
        if let Some(from) = self.latest_sender
            && self.peer != Some(from)
        {
            tracing::info!(%from, "MAVLink peer");
            self.peer = Some(from);
        }
    }

    fn is_connected(&self) -> bool {
        self.peer.is_some()
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    fn url(&self) -> &LinkUrl {
        &self.url
    }
}
