//! Delivery of one real keyframe (KITTI 00 frame 94, about 1.2 KB on the wire): written in
//! place into an iceoryx2 shared-memory sample and received, against the same bytes sent
//! and received over a TCP loopback connection, in the same run and the same way (one
//! thread sends, then receives). Prints p50 / p99 in microseconds.
//!
//! Run: `cargo bench --workspace --bench link`.

mod support;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use burn::prelude::*;
use findernet::cloud::read_cloud;
use findernet::link::ipc::{IpcAgent, IpcBroker, IpcSettings};
use findernet::link::{AgentLink, BrokerLink};
use findernet::pipeline::{DEFAULT_BITS, keyframe_of};

const ROUNDS: usize = 20_000;

fn percentiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[(v.len() as f64 * 0.99) as usize])
}

fn main() {
    let device = Device::flex();
    let model = findernet::model::weights::embedded(&device).expect("shipped model");
    let cloud = read_cloud(&support::kitti_sample("000094.bin")).expect("real scan").cloud;
    let encoded = keyframe_of(&model, &cloud, DEFAULT_BITS, &device).expect("ground plane").0.encoded();
    let len = encoded.len();

    let settings = IpcSettings { prefix: format!("fnbench_{}_", std::process::id()), ..IpcSettings::default() };
    let mut broker = IpcBroker::connect(&settings).expect("broker end");
    let mut agent = IpcAgent::connect(0, &settings).expect("agent end");
    let mut ipc = Vec::with_capacity(ROUNDS);
    let mut got = 0usize;
    for _ in 0..ROUNDS {
        let t = Instant::now();
        agent.send_keyframe(len, &mut |out| encoded.write_to(out)).expect("send");
        broker.receive_keyframes(Duration::from_millis(100), &mut |m| got += m.len()).expect("receive");
        ipc.push(t.elapsed().as_secs_f64() * 1e6);
    }
    assert_eq!(got, ROUNDS * len, "every keyframe arrived whole");

    let listener = TcpListener::bind("127.0.0.1:0").expect("loopback");
    let mut tx = TcpStream::connect(listener.local_addr().unwrap()).expect("connect");
    let (mut rx, _) = listener.accept().expect("accept");
    tx.set_nodelay(true).unwrap();
    let mut frame = vec![0u8; 4 + len];
    let mut inbox = vec![0u8; 4 + len];
    let mut tcp = Vec::with_capacity(ROUNDS);
    for _ in 0..ROUNDS {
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
    println!("keyframe of {len} bytes, {ROUNDS} deliveries each");
    println!("iceoryx2 shared memory (written in place): p50 {i50:.2} us, p99 {i99:.2} us");
    println!("TCP loopback (same bytes):                  p50 {t50:.2} us, p99 {t99:.2} us");
}
