//! Byte-stream links (a TCP client, a serial port) that reopen themselves: one code path,
//! so that what the TCP reconnect test shows holds for serial too.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Instant;

use super::{
    LinkOpenError, LinkOptions, LinkReadError, LinkSendError, LinkUrl, MavLink, Received,
    is_timeout, udp::resolve,
};

/// An open byte stream.
pub(super) trait ByteStream: Read + Write + Send {
    /// The local socket address, if it is a socket.
    fn local_addr(&self) -> Option<SocketAddr>;
}

impl ByteStream for TcpStream {
    fn local_addr(&self) -> Option<SocketAddr> {
        TcpStream::local_addr(self).ok()
    }
}

impl ByteStream for serialport::TTYPort {
    fn local_addr(&self) -> Option<SocketAddr> {
        None
    }
}

type Opener<S> = Box<dyn FnMut() -> Result<S, LinkOpenError> + Send>;

/// A byte-stream link and how to open it again.
pub(super) struct ReopeningLink<S> {
    url: LinkUrl,
    stream: Option<S>,
    /// The next open attempt is not before this: the previous one plus the period.
    retry_at: Instant,
    open: Opener<S>,
    options: LinkOptions,
}

/// A TCP client, connected at the first receive (a bridge may start before the SITL or
/// the router it connects to).
pub(super) fn tcp(url: &LinkUrl, address: &str, options: &LinkOptions) -> ReopeningLink<TcpStream> {
    let (address, options_copy) = (address.to_string(), *options);
    ReopeningLink {
        url: url.clone(),
        stream: None,
        retry_at: Instant::now(),
        open: Box::new(move || connect_tcp(&address, &options_copy)),
        options: *options,
    }
}

/// A serial port, opened now: a wrong path or a missing permission (the `dialout`
/// group) stops the caller at once instead of retrying forever.
pub(super) fn serial(
    url: &LinkUrl,
    path: &str,
    baud: u32,
    options: &LinkOptions,
) -> Result<ReopeningLink<serialport::TTYPort>, LinkOpenError> {
    let (path, options_copy) = (path.to_string(), *options);
    let port = open_serial(&path, baud, &options_copy)?;
    tracing::info!(%path, baud, "serial port open");
    Ok(ReopeningLink {
        url: url.clone(),
        stream: Some(port),
        retry_at: Instant::now(),
        open: Box::new(move || open_serial(&path, baud, &options_copy)),
        options: *options,
    })
}

fn connect_tcp(address: &str, options: &LinkOptions) -> Result<TcpStream, LinkOpenError> {
    let addr = resolve(address)?;
    let stream = TcpStream::connect_timeout(&addr, options.connect_timeout).map_err(|source| {
        LinkOpenError::Connect {
            address: address.into(),
            source,
        }
    })?;
    let socket = |source| LinkOpenError::Socket {
        address: address.into(),
        source,
    };
    stream
        .set_read_timeout(Some(options.read_timeout))
        .map_err(socket)?;
    // Frames are small and latency matters (a gimbal command, a TIMESYNC answer).
    stream.set_nodelay(true).map_err(socket)?;
    Ok(stream)
}

fn open_serial(
    path: &str,
    baud: u32,
    options: &LinkOptions,
) -> Result<serialport::TTYPort, LinkOpenError> {
    // 8N1 without flow control: what autopilot telemetry ports and radios use.
    serialport::new(path, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(options.read_timeout)
        .open_native()
        .map_err(|source| LinkOpenError::Serial {
            path: path.into(),
            baud,
            source,
        })
}

impl<S: ByteStream> MavLink for ReopeningLink<S> {
    fn receive(&mut self, buf: &mut [u8]) -> Result<Received, LinkReadError> {
        if self.stream.is_none() {
            let now = Instant::now();
            if now < self.retry_at {
                // Nothing can arrive before the next attempt: wait as a read would.
                std::thread::sleep(self.options.read_timeout.min(self.retry_at - now));
                return Ok(Received::Nothing);
            }
            self.retry_at = now + self.options.reconnect_period;
            match (self.open)() {
                Ok(stream) => {
                    tracing::info!(link = %self.url, "link open");
                    self.stream = Some(stream);
                }
                Err(source) => {
                    return Err(LinkReadError::Reopen {
                        link: self.url.clone(),
                        retry_in: self.options.reconnect_period,
                        source,
                    });
                }
            }
        }
        let Some(stream) = self.stream.as_mut() else {
            return Ok(Received::Nothing);
        };
        match stream.read(buf) {
            // TCP: the other end closed. A tty reads 0 only at a hangup: the device is gone.
            Ok(0) if !buf.is_empty() => {
                self.stream = None;
                Err(LinkReadError::Closed {
                    link: self.url.clone(),
                })
            }
            Ok(n) => Ok(Received::Stream(n)),
            Err(e) if is_timeout(&e) => Ok(Received::Nothing),
            Err(source) => {
                self.stream = None;
                Err(LinkReadError::Lost {
                    link: self.url.clone(),
                    source,
                })
            }
        }
    }

    fn send(&mut self, frame: &[u8]) -> Result<(), LinkSendError> {
        let Some(stream) = self.stream.as_mut() else {
            return Err(LinkSendError::NoPeer {
                link: self.url.clone(),
            });
        };
        // A failed write leaves the stream for the next read to judge: a read sees a
        // closed or failed link for certain, and reopens it.
        stream.write_all(frame).map_err(|source| LinkSendError::Io {
            link: self.url.clone(),
            source,
        })
    }

    fn is_connected(&self) -> bool {
        self.stream.is_some()
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        self.stream.as_ref().and_then(ByteStream::local_addr)
    }

    fn url(&self) -> &LinkUrl {
        &self.url
    }
}
