//! Tests of the zenoh link with both ends in this process, over TCP on loopback, and of
//! the broker listening on shared memory and zenoh at once.

use super::*;
use crate::dual::DualBroker;
use crate::ipc::{IpcAgent, IpcBroker, IpcSettings};

/// Settings on a free loopback port under a prefix of this test alone.
fn isolated(tag: &str) -> ZenohSettings {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    ZenohSettings {
        endpoints: vec![format!("tcp/127.0.0.1:{port}")],
        prefix: format!("fnt/{}/{tag}", std::process::id()),
        connect_timeout: Duration::from_secs(5),
        ..ZenohSettings::default()
    }
}

/// A receive call of either end: wait up to a timeout, hand each message to a callback.
type Receive<'a> = dyn FnMut(Duration, &mut dyn FnMut(&[u8])) + 'a;

/// Messages received within `within`, until `n` have come.
fn collect(n: usize, within: Duration, recv: &mut Receive<'_>) -> Vec<Vec<u8>> {
    let end = Instant::now() + within;
    let mut got = Vec::new();
    while got.len() < n && Instant::now() < end {
        recv(Duration::from_millis(50), &mut |m| got.push(m.to_vec()));
    }
    got
}

/// Wait until the agent's keyframe publisher sees the broker's subscription (declarations
/// travel asynchronously), sending `first` once it does.
fn send_when_matched(agent: &mut ZenohAgent, first: &[u8]) {
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        match agent.send_keyframe(first.len(), &mut |out| out.copy_from_slice(first)) {
            Ok(()) => return,
            Err(LinkError::NoReceiver(_)) if Instant::now() < end => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => panic!("keyframe not sent: {e}"),
        }
    }
}

/// Keyframes reach the broker over TCP whole and in order, the broker's reply reaches the
/// agent, and both ends count what they carried.
#[test]
fn keyframes_and_reply_round_trip_over_tcp() {
    let s = isolated("rt");
    let mut broker = ZenohBroker::listen(&s).unwrap();
    let mut agent = ZenohAgent::connect(7, &s).unwrap();
    let msgs: Vec<Vec<u8>> = (0..50u32).map(|k| (0..1000 + k).map(|i| ((i * 31 + k) % 251) as u8).collect()).collect();
    send_when_matched(&mut agent, &msgs[0]);
    for m in &msgs[1..] {
        agent.send_keyframe(m.len(), &mut |out| out.copy_from_slice(m)).unwrap();
    }
    let got = collect(msgs.len(), Duration::from_secs(10), &mut |t, f| {
        broker.receive_keyframes(t, f).unwrap();
    });
    assert_eq!(got, msgs, "every keyframe whole and in order");
    let end = Instant::now() + Duration::from_secs(5);
    while let Err(LinkError::NoReceiver(_)) = broker.send_reply(7, b"loop!") {
        assert!(Instant::now() < end, "the agent's reply subscription never reached the broker");
        std::thread::sleep(Duration::from_millis(10));
    }
    let replies = collect(1, Duration::from_secs(5), &mut |t, f| {
        agent.receive_replies(t, f).unwrap();
    });
    assert_eq!(replies, vec![b"loop!".to_vec()]);
    let sent: u64 = msgs.iter().map(|m| m.len() as u64).sum();
    assert_eq!(agent.traffic().bytes_sent, sent);
    assert_eq!(
        broker.traffic()[0],
        (
            "zenoh",
            Traffic { messages_sent: 1, bytes_sent: 5, messages_received: msgs.len() as u64, bytes_received: sent }
        )
    );
}

/// A reply to an agent nobody subscribes for is an error, not a silent loss; an agent
/// cannot reach a broker that is not there; a message beyond the limit is refused.
#[test]
fn missing_peers_and_oversized_messages_are_reported() {
    let s = isolated("missing");
    let err = ZenohAgent::connect(1, &ZenohSettings { connect_timeout: Duration::from_millis(300), ..s.clone() });
    assert!(matches!(err, Err(LinkError::Setup(_))), "connected to nobody");
    let mut broker = ZenohBroker::listen(&s).unwrap();
    assert!(matches!(broker.send_reply(99, b"x"), Err(LinkError::NoReceiver(_))));
    let mut agent = ZenohAgent::connect(1, &s).unwrap();
    let big = s.max_message + 1;
    assert!(matches!(agent.send_keyframe(big, &mut |_| {}), Err(LinkError::TooLarge { .. })));
}

/// The broker takes keyframes from shared memory and from zenoh in one loop, and sends
/// each agent's replies on the link that agent uses.
#[test]
fn dual_broker_serves_both_links() {
    let z = isolated("dual");
    let ipc = IpcSettings { prefix: format!("fnt_{}_dual_", std::process::id()), ..IpcSettings::default() };
    // Messages name their agents in the last byte here.
    let sender_of = |m: &[u8]| m.last().map(|&a| u32::from(a));
    let mut broker = DualBroker::new(IpcBroker::connect(&ipc).unwrap(), ZenohBroker::listen(&z).unwrap(), sender_of);
    let mut near = IpcAgent::connect(1, &ipc).unwrap();
    let mut far = ZenohAgent::connect(2, &z).unwrap();
    let from = |agent: u8| vec![b'F', b'N', b'K', b'F', 0, 0, 0, agent];
    near.send_keyframe(8, &mut |out| out.copy_from_slice(&from(1))).unwrap();
    send_when_matched(&mut far, &from(2));
    let mut got = collect(2, Duration::from_secs(5), &mut |t, f| {
        broker.receive_keyframes(t, f).unwrap();
    });
    got.sort();
    assert_eq!(got, vec![from(1), from(2)]);
    broker.send_reply(1, b"to near").unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    while let Err(LinkError::NoReceiver(_)) = broker.send_reply(2, b"to far") {
        assert!(Instant::now() < end, "the far agent's subscription never arrived");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        collect(1, Duration::from_secs(5), &mut |t, f| {
            near.receive_replies(t, f).unwrap();
        }),
        vec![b"to near".to_vec()]
    );
    assert_eq!(
        collect(1, Duration::from_secs(5), &mut |t, f| {
            far.receive_replies(t, f).unwrap();
        }),
        vec![b"to far".to_vec()]
    );
    let ends: Vec<&str> = broker.traffic().iter().map(|(name, _)| *name).collect();
    assert_eq!(ends, ["iceoryx2", "zenoh"]);
    // Agent 1 was heard on shared memory only: nothing of its went out over zenoh.
    assert_eq!(broker.second().traffic()[0].1.bytes_sent, b"to far".len() as u64);
}
