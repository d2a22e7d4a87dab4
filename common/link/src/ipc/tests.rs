//! Tests of the shared-memory link with both ends in this process.

use super::*;

/// Settings under a prefix no other test (or run) uses.
fn isolated(tag: &str) -> IpcSettings {
    IpcSettings { prefix: format!("fnt_{}_{tag}_", std::process::id()), queue: 8, ..IpcSettings::default() }
}

/// A receive call of either end: wait up to a timeout, hand each message to a callback.
type Receive<'a> = dyn FnMut(Duration, &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> + 'a;

/// Messages from the first receive call that returns any (up to a second of waiting).
fn collect(n: &mut Receive<'_>) -> Vec<Vec<u8>> {
    let mut got = Vec::new();
    for _ in 0..20 {
        n(Duration::from_millis(50), &mut |m| got.push(m.to_vec())).unwrap();
        if !got.is_empty() {
            break;
        }
    }
    got
}

/// A keyframe written in place reaches the broker byte for byte, and the broker's reply
/// reaches that agent.
#[test]
fn keyframe_and_reply_round_trip() {
    let s = isolated("rt");
    let mut broker = IpcBroker::connect(&s).unwrap();
    let mut agent = IpcAgent::connect(7, &s).unwrap();
    let msg: Vec<u8> = (0..1500u32).map(|i| (i * 31 % 251) as u8).collect();
    agent.send_keyframe(msg.len(), &mut |out| out.copy_from_slice(&msg)).unwrap();
    let got = collect(&mut |t, f| broker.receive_keyframes(t, f));
    assert_eq!(got, vec![msg]);
    broker.send_reply(7, b"loop!").unwrap();
    let replies = collect(&mut |t, f| agent.receive_replies(t, f));
    assert_eq!(replies, vec![b"loop!".to_vec()]);
}

/// With nobody subscribed, a send is an error the agent can retry, not a silent loss.
#[test]
fn send_without_broker_is_reported() {
    let s = isolated("nobody");
    let mut agent = IpcAgent::connect(1, &s).unwrap();
    let err = agent.send_keyframe(4, &mut |out| out.copy_from_slice(b"abcd")).unwrap_err();
    assert!(matches!(err, LinkError::NoReceiver(_)), "{err}");
}

/// A full queue of keyframes from several agents arrives complete and in each agent's
/// order: nothing is overwritten.
#[test]
fn a_full_queue_loses_nothing() {
    let s = isolated("full");
    let mut broker = IpcBroker::connect(&s).unwrap();
    let mut agents: Vec<IpcAgent> = (0..2).map(|a| IpcAgent::connect(a, &s).unwrap()).collect();
    for k in 0..s.queue as u8 {
        for (a, agent) in agents.iter_mut().enumerate() {
            if (k as usize) < s.queue / 2 || a == 0 {
                agent.send_keyframe(2, &mut |out| out.copy_from_slice(&[a as u8, k])).unwrap();
            }
        }
    }
    let mut got = Vec::new();
    while broker.receive_keyframes(Duration::from_millis(20), &mut |m| got.push(m.to_vec())).unwrap() > 0 {}
    for a in 0..2u8 {
        let seqs: Vec<u8> = got.iter().filter(|m| m[0] == a).map(|m| m[1]).collect();
        let expected = if a == 0 { s.queue } else { s.queue / 2 };
        assert_eq!(seqs, (0..expected as u8).collect::<Vec<_>>(), "agent {a}");
    }
}

/// Runs under different prefixes do not see each other, and oversized messages are refused.
#[test]
fn prefixes_isolate_runs_and_size_is_limited() {
    let (a, b) = (isolated("iso_a"), isolated("iso_b"));
    let _broker = IpcBroker::connect(&a).unwrap();
    let mut agent = IpcAgent::connect(0, &b).unwrap();
    assert!(matches!(agent.send_keyframe(1, &mut |o| o[0] = 1), Err(LinkError::NoReceiver(_))));
    let mut near = IpcAgent::connect(0, &a).unwrap();
    let too_big = a.max_message + 1;
    assert!(matches!(near.send_keyframe(too_big, &mut |_| {}), Err(LinkError::TooLarge { .. })));
}

/// A receive that must not wait returns at once when nothing is there (a timed wait of
/// zero would block without end), and one of half a millisecond returns too.
#[test]
fn zero_and_tiny_timeouts_return() {
    let s = isolated("zero");
    let (tx, rx) = std::sync::mpsc::channel();
    // On its own thread (the ports are made there), so a receive that blocks fails the test.
    std::thread::spawn(move || {
        let mut broker = IpcBroker::connect(&s).unwrap();
        let zero = broker.receive_keyframes(Duration::ZERO, &mut |_| {}).unwrap();
        let tiny = broker.receive_keyframes(Duration::from_micros(500), &mut |_| {}).unwrap();
        tx.send((zero, tiny)).unwrap();
    });
    assert_eq!(rx.recv_timeout(Duration::from_secs(10)), Ok((0, 0)), "a short receive blocked");
}
