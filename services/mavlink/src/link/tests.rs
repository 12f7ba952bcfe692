//! The links over real sockets on 127.0.0.1 (port 0) and real pseudo-terminals.

use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};

use super::*;
use crate::frame::encode_frame_v2;

fn heartbeat(system_id: u8) -> Vec<u8> {
    encode_frame_v2(
        system_id,
        1,
        0,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    )
}

/// What `receive` gave, for the tests' conditions.
#[derive(Debug)]
enum Event {
    Frames(Vec<Frame>),
    Error(LinkReadError),
}

/// Receives until `done` accepts an event, for at most `limit`.
fn receive_until(
    link: &mut dyn MavLink,
    limit: Duration,
    mut done: impl FnMut(&dyn MavLink, &Event) -> bool,
) -> Event {
    let (mut decoder, mut buf) = (StreamDecoder::new(), vec![0u8; 65536]);
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        let event = match link.receive(&mut buf) {
            Ok(r) => {
                let frames = r.decode(&buf, &mut decoder);
                // As the bridge does: a sender that brought a frame becomes the peer.
                if !frames.is_empty() {
                    link.confirm_sender();
                }
                Event::Frames(frames)
            }
            Err(e) => Event::Error(e),
        };
        if done(link, &event) {
            return event;
        }
    }
    panic!("not within {limit:?}");
}

fn frames_from(system_id: u8) -> impl FnMut(&dyn MavLink, &Event) -> bool {
    move |_, e| matches!(e, Event::Frames(f) if f.iter().any(|f| f.system_id == system_id))
}

#[test]
fn a_missing_serial_port_fails_at_open_naming_path_and_baud() {
    let url = "serial:/nonexistent/ttyUSB9:57600".parse().unwrap();
    let e = open(&url).err().unwrap();
    assert!(
        matches!(e, LinkOpenError::Serial { baud: 57600, .. }),
        "{e:?}"
    );
    let text = e.to_string();
    assert!(
        text.contains("/nonexistent/ttyUSB9") && text.contains("57600"),
        "{text}"
    );
    // The cause is kept for the log's error chain.
    assert!(std::error::Error::source(&e).is_some());
}

#[test]
fn a_udp_port_in_use_fails_at_open() {
    let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
    let url = LinkUrl::UdpIn(taken.local_addr().unwrap());
    let e = open(&url).err().unwrap();
    assert!(
        matches!(&e, LinkOpenError::Bind { address, .. } if *address == taken.local_addr().unwrap()),
        "{e:?}"
    );
}

#[test]
fn udpin_answers_whoever_last_sent_an_accepted_frame() {
    let mut link = open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
    let port = link.local_addr().unwrap().port();
    assert_ne!(port, 0);

    // Nobody to answer yet: nothing is sent, and it says so.
    assert!(!link.is_connected());
    assert!(matches!(
        link.send(&heartbeat(9)),
        Err(LinkSendError::NoPeer { .. })
    ));

    let (a, b) = (
        UdpSocket::bind("127.0.0.1:0").unwrap(),
        UdpSocket::bind("127.0.0.1:0").unwrap(),
    );
    for s in [&a, &b] {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    }
    let mut reply = [0u8; 512];

    a.send_to(&heartbeat(1), ("127.0.0.1", port)).unwrap();
    receive_until(link.as_mut(), Duration::from_secs(5), frames_from(1));
    link.send(&heartbeat(9)).unwrap();
    let n = a.recv(&mut reply).unwrap();
    assert_eq!(&reply[..n], heartbeat(9).as_slice());

    // Another sender (a ground station restarted on a new port): the replies follow it.
    b.send_to(&heartbeat(2), ("127.0.0.1", port)).unwrap();
    receive_until(link.as_mut(), Duration::from_secs(5), frames_from(2));
    link.send(&heartbeat(8)).unwrap();
    let n = b.recv(&mut reply).unwrap();
    assert_eq!(&reply[..n], heartbeat(8).as_slice());
    a.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    assert!(
        a.recv(&mut reply).is_err(),
        "the old peer got the reply too"
    );

    // Noise from the old address (no frame in it) does not take the replies back.
    a.send_to(&[0x55; 40], ("127.0.0.1", port)).unwrap();
    let (mut buf, until) = (vec![0u8; 65536], Instant::now() + Duration::from_secs(5));
    while !matches!(link.receive(&mut buf), Ok(Received::Datagram(_))) {
        assert!(Instant::now() < until, "the noise datagram never came");
    }
    link.send(&heartbeat(7)).unwrap();
    let n = b.recv(&mut reply).unwrap();
    assert_eq!(&reply[..n], heartbeat(7).as_slice());
    assert!(a.recv(&mut reply).is_err(), "noise moved the link's peer");
}

#[test]
fn udpout_sends_first_and_reads_the_answers() {
    let autopilot = UdpSocket::bind("127.0.0.1:0").unwrap();
    autopilot
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let url = format!("udpout:{}", autopilot.local_addr().unwrap())
        .parse()
        .unwrap();
    let mut link = open(&url).unwrap();
    assert!(link.is_connected(), "udpout knows its peer from the start");

    link.send(&heartbeat(7)).unwrap();
    let mut got = [0u8; 512];
    let (n, from) = autopilot.recv_from(&mut got).unwrap();
    assert_eq!(&got[..n], heartbeat(7).as_slice());

    // The answer comes back to the ephemeral port the link sent from.
    autopilot.send_to(&heartbeat(1), from).unwrap();
    let event = receive_until(link.as_mut(), Duration::from_secs(5), frames_from(1));
    assert!(matches!(event, Event::Frames(f) if f.len() == 1));
}

#[test]
fn a_tcp_link_that_drops_is_reconnected() {
    let server = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("tcp:{}", server.local_addr().unwrap())
        .parse()
        .unwrap();
    let mut link = open(&url).unwrap();
    // Not connected before the first receive: a bridge may start before its server.
    assert!(!link.is_connected());
    assert!(matches!(
        link.send(&heartbeat(9)),
        Err(LinkSendError::NoPeer { .. })
    ));

    // Connected at the first receive; the frame the autopilot sends arrives, ours leaves.
    receive_until(link.as_mut(), Duration::from_secs(5), |l, _| {
        l.is_connected()
    });
    let (mut first, _) = server.accept().unwrap();
    first.write_all(&heartbeat(1)).unwrap();
    receive_until(link.as_mut(), Duration::from_secs(5), frames_from(1));
    link.send(&heartbeat(9)).unwrap();
    let mut got = vec![0u8; heartbeat(9).len()];
    first
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    first.read_exact(&mut got).unwrap();
    assert_eq!(got, heartbeat(9));

    // The autopilot end closes (a reboot): the link says so once and lets go.
    drop(first);
    let event = receive_until(link.as_mut(), Duration::from_secs(5), |_, e| {
        matches!(e, Event::Error(_))
    });
    assert!(
        matches!(&event, Event::Error(e @ LinkReadError::Closed { .. }) if e.link_down()),
        "{event:?}"
    );
    assert!(!link.is_connected());

    // Reconnected within one reconnect period, and frames flow again.
    let dropped = Instant::now();
    receive_until(link.as_mut(), Duration::from_secs(5), |l, _| {
        l.is_connected()
    });
    assert!(
        dropped.elapsed() <= LinkOptions::default().reconnect_period + Duration::from_millis(500)
    );
    let (mut second, _) = server.accept().unwrap();
    second.write_all(&heartbeat(2)).unwrap();
    receive_until(link.as_mut(), Duration::from_secs(5), frames_from(2));
}

#[test]
fn a_refused_tcp_connection_is_retried_once_per_period() {
    // A port that was free a moment ago: nobody listens there.
    let address = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let options = LinkOptions {
        reconnect_period: Duration::from_millis(300),
        ..LinkOptions::default()
    };
    // From before the opening: each attempt's error is reported when the next receive
    // runs, which a slow machine (an emulator) delays; attempt k cannot come before k
    // periods after the first.
    let start = Instant::now();
    let mut link = open_with(&LinkUrl::Tcp(address.to_string()), &options).unwrap();
    let (mut buf, mut attempts) = (vec![0u8; 1024], Vec::new());
    while start.elapsed() < Duration::from_millis(1000) {
        match link.receive(&mut buf) {
            Ok(Received::Nothing) => {}
            Err(LinkReadError::Reopen {
                source: LinkOpenError::Connect { .. },
                retry_in,
                ..
            }) => {
                assert_eq!(retry_in, options.reconnect_period);
                attempts.push(start.elapsed());
            }
            other => panic!("{other:?}"),
        }
    }
    // At 0, 300, 600 and 900 ms: one attempt per period, not one per receive (~100).
    assert!((3..=4).contains(&attempts.len()), "{attempts:?}");
    for (k, at) in attempts.iter().enumerate() {
        let periods = u32::try_from(k).unwrap();
        assert!(*at >= options.reconnect_period * periods, "{attempts:?}");
    }
}

/// A pseudo-terminal: the master end plays the autopilot, the link opens the slave by a
/// path (a symlink, as udev's `/dev/serial/by-id/…` names are).
struct Pty {
    master: serialport::TTYPort,
    // The pair's own handle on the slave; the link opens it again by name.
    _slave: serialport::TTYPort,
    slave_path: String,
}

fn pty() -> Pty {
    let (mut master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal");
    use serialport::SerialPort;
    master.set_timeout(Duration::from_secs(5)).unwrap();
    let slave_path = slave.name().expect("the slave's path");
    Pty {
        master,
        _slave: slave,
        slave_path,
    }
}

#[test]
fn a_serial_line_carries_frames_both_ways_and_is_reopened_after_a_hangup() {
    let dir = std::env::temp_dir().join(format!("boresight-link-pty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let by_id = dir.join("ttyAutopilot");
    let mut first = pty();
    std::os::unix::fs::symlink(&first.slave_path, &by_id).unwrap();

    let url = format!("serial:{}:57600", by_id.display()).parse().unwrap();
    let mut link = open(&url).unwrap();
    assert!(link.is_connected(), "a serial link is opened at once");
    assert_eq!(link.local_addr(), None);

    // Frames cut anywhere in the stream: written in two pieces.
    let frame = heartbeat(1);
    let (head, tail) = frame.split_at(5);
    first.master.write_all(head).unwrap();
    first.master.flush().unwrap();
    std::thread::sleep(Duration::from_millis(30));
    first.master.write_all(tail).unwrap();
    receive_until(link.as_mut(), Duration::from_secs(5), frames_from(1));

    link.send(&heartbeat(9)).unwrap();
    let mut got = vec![0u8; heartbeat(9).len()];
    first.master.read_exact(&mut got).unwrap();
    assert_eq!(got, heartbeat(9));

    // The adapter is unplugged (the master closes: the tty hangs up) and comes back as
    // another device behind the same name.
    let second = pty();
    std::fs::remove_file(&by_id).unwrap();
    std::os::unix::fs::symlink(&second.slave_path, &by_id).unwrap();
    drop(first);
    let event = receive_until(link.as_mut(), Duration::from_secs(5), |_, e| {
        matches!(e, Event::Error(_))
    });
    assert!(
        matches!(
            &event,
            Event::Error(LinkReadError::Lost { .. } | LinkReadError::Closed { .. })
        ),
        "{event:?}"
    );

    let dropped = Instant::now();
    receive_until(link.as_mut(), Duration::from_secs(5), |l, _| {
        l.is_connected()
    });
    assert!(
        dropped.elapsed() <= LinkOptions::default().reconnect_period + Duration::from_millis(500)
    );
    let mut second = second;
    second.master.write_all(&heartbeat(2)).unwrap();
    receive_until(link.as_mut(), Duration::from_secs(5), frames_from(2));
    let _ = std::fs::remove_dir_all(&dir);
}
