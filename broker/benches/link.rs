//! The two links in the same run, on one real keyframe (KITTI 00 frame 94, signed: about
//! 1.2 KB on the wire):
//! 1. delivery: written in place into an iceoryx2 shared-memory sample and received, against
//!    the same bytes over a plain TCP loopback connection, one thread sending then receiving;
//! 2. round trip: an agent end sends the keyframe, a broker end on another thread receives it
//!    and answers with an acknowledgement, the agent receives that; iceoryx2 against zenoh
//!    (TCP loopback, a router session and a client session, as between machines);
//! 3. throughput: keyframes sent back to back until the broker end has all of them.
//!
//! Prints p50 / p99 in microseconds and keyframes per second. Between network namespaces
//! the swarm report gives the end-to-end figures (`findernet-sim swarm --link zenoh`).
//!
//! Run: `cargo bench -p findernet-broker --bench link` (the real scan is read from
//! `$FINDERNET_REAL_DATA`, by default `../shared/data/real`).

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use burn::prelude::*;
use findernet::cloud::read_cloud;
use findernet::codec::reply::KeyframeId;
use findernet::codec::seal::{AgentKey, Direction};
use findernet::codec::{Ack, AckStatus};
use findernet::eval::stats::quantile;
use findernet::pipeline::{DEFAULT_BITS, keyframe_of};
use findernet_link::ipc::{IpcAgent, IpcBroker, IpcSettings};
use findernet_link::zenoh::{ZenohAgent, ZenohBroker, ZenohSettings};
use findernet_link::{AgentLink, BrokerLink, LinkError};

/// KITTI 00 frame 94 of the real samples.
fn real_scan() -> std::path::PathBuf {
    let root = std::env::var_os("FINDERNET_REAL_DATA").map(std::path::PathBuf::from);
    root.unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into())
        .join("kitti00_samples/000094.bin")
}

const DELIVERIES: usize = 20_000;
const ROUND_TRIPS: usize = 5_000;
const BURST: usize = 20_000;

fn percentiles(mut v: Vec<f64>) -> (f64, f64) {
    (quantile(&mut v, 0.5), quantile(&mut v, 0.99))
}

/// A broker end on its own thread that acknowledges every keyframe until told to stop;
/// returns how many it received.
fn echo_broker<B: BrokerLink>(
    make: impl FnOnce() -> B + Send + 'static,
    stop: Arc<AtomicBool>,
    ready: std::sync::mpsc::Sender<()>,
) -> std::thread::JoinHandle<usize> {
    std::thread::spawn(move || {
        let mut broker = make();
        ready.send(()).unwrap();
        let ack = Ack { keyframe: KeyframeId { agent: 0, seq: 0 }, status: AckStatus::Stored }.encode();
        let mut n = 0;
        while !stop.load(Ordering::Relaxed) {
            let mut got = 0;
            broker.receive_keyframes(Duration::from_millis(5), &mut |_| got += 1).unwrap();
            for _ in 0..got {
                // An agent not (yet) subscribed loses its acknowledgement; the round trip
                // retries.
                let _ = broker.send_reply(0, &ack);
            }
            n += got;
        }
        n
    })
}

/// A counting broker end on its own thread: returns when `expect` keyframes arrived, with
/// the time the last one came.
fn counting_broker<B: BrokerLink>(
    make: impl FnOnce() -> B + Send + 'static,
    expect: usize,
    ready: std::sync::mpsc::Sender<()>,
) -> std::thread::JoinHandle<Instant> {
    std::thread::spawn(move || {
        let mut broker = make();
        ready.send(()).unwrap();
        let mut n = 0;
        while n < expect {
            broker.receive_keyframes(Duration::from_millis(100), &mut |_| n += 1).unwrap();
        }
        Instant::now()
    })
}

/// Send until the link has a receiver (zenoh's declarations travel asynchronously).
fn send_retrying(agent: &mut dyn AgentLink, msg: &[u8]) {
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        match agent.send_keyframe(msg.len(), &mut |out| out.copy_from_slice(msg)) {
            Ok(()) => return,
            Err(LinkError::NoReceiver(_)) if Instant::now() < end => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => panic!("send: {e}"),
        }
    }
}

/// Round-trip times (us) of `ROUND_TRIPS` keyframes answered by an echo broker.
fn round_trips(agent: &mut dyn AgentLink, msg: &[u8]) -> Vec<f64> {
    // Warm up: until an acknowledgement comes back, the reply path is not set up.
    let mut warm = false;
    while !warm {
        send_retrying(agent, msg);
        agent.receive_replies(Duration::from_millis(200), &mut |_| warm = true).unwrap();
    }
    let mut times = Vec::with_capacity(ROUND_TRIPS);
    for _ in 0..ROUND_TRIPS {
        let t = Instant::now();
        send_retrying(agent, msg);
        let mut got = 0;
        while got == 0 {
            agent.receive_replies(Duration::from_millis(100), &mut |_| got += 1).unwrap();
        }
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    times
}

/// Keyframes per second of a burst of `BURST` sent back to back (after one that waits for
/// the receiver), counted until the broker end has them all.
fn burst<B: BrokerLink>(
    make_broker: impl FnOnce() -> B + Send + 'static,
    make_agent: impl FnOnce() -> Box<dyn AgentLink>,
    msg: &[u8],
) -> f64 {
    let (tx, rx) = std::sync::mpsc::channel();
    let broker = counting_broker(make_broker, BURST + 1, tx);
    rx.recv().unwrap();
    let mut agent = make_agent();
    send_retrying(agent.as_mut(), msg);
    let start = Instant::now();
    for _ in 0..BURST {
        send_retrying(agent.as_mut(), msg);
    }
    let done = broker.join().unwrap();
    BURST as f64 / (done - start).as_secs_f64()
}

fn zenoh_settings(tag: &str) -> ZenohSettings {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    ZenohSettings {
        endpoints: vec![format!("tcp/127.0.0.1:{port}")],
        prefix: format!("fnbench/{}/{tag}", std::process::id()),
        ..ZenohSettings::default()
    }
}

fn ipc_settings(tag: &str) -> IpcSettings {
    IpcSettings { prefix: format!("fnbench_{}_{tag}_", std::process::id()), ..IpcSettings::default() }
}

fn main() {
    let device = Device::flex();
    let model = findernet::model::weights::embedded(&device).expect("shipped model");
    let cloud = read_cloud(&real_scan()).expect("real scan").cloud;
    let encoded = keyframe_of(&model, &cloud, DEFAULT_BITS, &device).expect("ground plane").0.encoded();
    let signed = AgentKey::generate(0).seal(Direction::ToBroker, &encoded.to_vec());
    let len = encoded.len();

    // 1. Delivery, one thread.
    let settings = ipc_settings("delivery");
    let mut broker = IpcBroker::connect(&settings).expect("broker end");
    let mut agent = IpcAgent::connect(0, &settings).expect("agent end");
    let mut ipc = Vec::with_capacity(DELIVERIES);
    let mut got = 0usize;
    for _ in 0..DELIVERIES {
        let t = Instant::now();
        agent.send_keyframe(len, &mut |out| encoded.write_to(out)).expect("send");
        broker.receive_keyframes(Duration::from_millis(100), &mut |m| got += m.len()).expect("receive");
        ipc.push(t.elapsed().as_secs_f64() * 1e6);
    }
    assert_eq!(got, DELIVERIES * len, "every keyframe arrived whole");
    drop((agent, broker));
    let listener = TcpListener::bind("127.0.0.1:0").expect("loopback");
    let mut tx = TcpStream::connect(listener.local_addr().unwrap()).expect("connect");
    let (mut rx, _) = listener.accept().expect("accept");
    tx.set_nodelay(true).unwrap();
    let mut frame = vec![0u8; 4 + len];
    let mut inbox = vec![0u8; 4 + len];
    let mut tcp = Vec::with_capacity(DELIVERIES);
    for _ in 0..DELIVERIES {
        let t = Instant::now();
        // The same work as the shared-memory path: write the message, send it, read it whole.
        frame[..4].copy_from_slice(&(len as u32).to_le_bytes());
        encoded.write_to(&mut frame[4..]);
        tx.write_all(&frame).expect("tcp write");
        rx.read_exact(&mut inbox).expect("tcp read");
        tcp.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let (i50, i99) = percentiles(ipc);
    let (t50, t99) = percentiles(tcp);
    println!("keyframe of {len} bytes ({} signed), {DELIVERIES} deliveries each", signed.len());
    println!("delivery, iceoryx2 shared memory (written in place): p50 {i50:.2} us, p99 {i99:.2} us");
    println!("delivery, plain TCP loopback (same bytes):           p50 {t50:.2} us, p99 {t99:.2} us");

    // 2. Round trip through an acknowledging broker on another thread.
    let stop = Arc::new(AtomicBool::new(false));
    let mut rtt = Vec::new();
    for name in ["iceoryx2", "zenoh"] {
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        stop.store(false, Ordering::Relaxed);
        let (echo, mut agent): (_, Box<dyn AgentLink>) = if name == "iceoryx2" {
            let s = ipc_settings("rtt");
            let bs = s.clone();
            let echo = echo_broker(move || IpcBroker::connect(&bs).expect("broker end"), stop.clone(), ready_tx);
            ready_rx.recv().unwrap();
            (echo, Box::new(IpcAgent::connect(0, &s).expect("agent end")))
        } else {
            let s = zenoh_settings("rtt");
            let bs = s.clone();
            let echo = echo_broker(move || ZenohBroker::listen(&bs).expect("broker end"), stop.clone(), ready_tx);
            ready_rx.recv().unwrap();
            (echo, Box::new(ZenohAgent::connect(0, &s).expect("agent end")))
        };
        let times = round_trips(agent.as_mut(), &signed);
        stop.store(true, Ordering::Relaxed);
        echo.join().unwrap();
        let (p50, p99) = percentiles(times);
        rtt.push((name, p50, p99));
    }
    for (name, p50, p99) in rtt {
        println!(
            "round trip keyframe -> acknowledgement, {name:<8}: p50 {p50:8.1} us, p99 {p99:8.1} us ({ROUND_TRIPS})"
        );
    }

    // 3. Throughput.
    let s = ipc_settings("burst");
    let bs = s.clone();
    let ipc_rate = burst(
        move || IpcBroker::connect(&bs).expect("broker end"),
        || Box::new(IpcAgent::connect(0, &s).expect("agent end")),
        &signed,
    );
    let z = zenoh_settings("burst");
    let bz = z.clone();
    let zenoh_rate = burst(
        move || ZenohBroker::listen(&bz).expect("broker end"),
        || Box::new(ZenohAgent::connect(0, &z).expect("agent end")),
        &signed,
    );
    println!("throughput, {BURST} keyframes back to back, iceoryx2: {ipc_rate:9.0} keyframes/s");
    println!(
        "throughput, {BURST} keyframes back to back, zenoh:    {zenoh_rate:9.0} keyframes/s ({:.1} MB/s of payload)",
        zenoh_rate * signed.len() as f64 / 1e6
    );
}
