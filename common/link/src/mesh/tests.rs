use super::*;

/// Endpoints on free loopback ports.
fn endpoints(n: usize) -> Vec<String> {
    let ports: Vec<u16> = (0..n)
        .map(|_| std::net::TcpListener::bind("127.0.0.1:0").unwrap())
        .collect::<Vec<_>>()
        .iter()
        .map(|l| l.local_addr().unwrap().port())
        .collect();
    ports.into_iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect()
}

fn settings(me: u32, endpoints: &[String], prefix: &str) -> MeshSettings {
    MeshSettings { me, endpoints: endpoints.to_vec(), prefix: prefix.into(), timeout: Duration::from_secs(5) }
}

/// Each member answers with its number and the request's length, twice.
fn echo(me: u8) -> Box<Serve> {
    Box::new(move |req: &[u8], answer: &mut dyn FnMut(Vec<u8>)| {
        answer(vec![me, req.len() as u8]);
        answer(vec![me, 0]);
    })
}

/// Three members: a request reaches the two others (never the asker) and every answer comes
/// back with who gave it; a note reaches the others; a member that leaves is no longer
/// alive for the rest, and its requests are not waited for.
#[test]
fn members_answer_requests_take_notes_and_see_a_member_leave() {
    let e = endpoints(3);
    let prefix = format!("fnmesh/{}", std::process::id());
    let a = Mesh::join(&settings(0, &e, &prefix), echo(0), true).unwrap();
    let b = Mesh::join(&settings(1, &e, &prefix), echo(1), false).unwrap();
    let c = Mesh::join(&settings(2, &e, &prefix), echo(2), true).unwrap();
    for m in [&a, &b, &c] {
        assert!(m.wait_for(3, Duration::from_secs(10)), "member {} sees {:?}", m.me(), m.alive());
    }
    // Queryables are declared before the tokens, so a live member answers.
    let mut got = Vec::new();
    let n = a.ask(&[7, 7, 7], &mut |from, bytes| got.push((from, bytes.to_vec()))).unwrap();
    got.sort();
    assert_eq!(n, 4);
    assert_eq!(got, vec![(1, vec![1, 0]), (1, vec![1, 3]), (2, vec![2, 0]), (2, vec![2, 3])]);
    b.note(b"loop").unwrap();
    let start = Instant::now();
    let (mut at_a, mut at_c) = (Vec::new(), Vec::new());
    while (at_a.is_empty() || at_c.is_empty()) && start.elapsed() < Duration::from_secs(10) {
        a.take_notes(&mut |n| at_a.push(n.to_vec()));
        c.take_notes(&mut |n| at_c.push(n.to_vec()));
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!((at_a, at_c), (vec![b"loop".to_vec()], vec![b"loop".to_vec()]));
    assert_eq!(b.take_notes(&mut |_| {}), 0, "a member does not take its own notes");
    // A member that takes no notes holds none, however many the others put: nothing queues
    // up on its side of the link (a queue nobody drains would stall the link).
    for _ in 0..3 {
        a.note(b"x").unwrap();
    }
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(b.take_notes(&mut |_| {}), 0);
    assert_eq!((a.notes_dropped(), c.notes_dropped()), (0, 0));
    let before = a.changes();
    drop(c);
    let start = Instant::now();
    while a.alive().contains(&2) && start.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(a.alive(), BTreeSet::from([0, 1]));
    assert!(a.changes() > before);
    let n = a.ask(&[1], &mut |from, _| assert_eq!(from, 1)).unwrap();
    assert_eq!(n, 2);
}

/// A member number past the endpoints is refused with both named.
#[test]
fn a_member_without_an_endpoint_is_refused() {
    let e = endpoints(1);
    let err = Mesh::join(&settings(3, &e, "fnmesh/x"), echo(0), false).err().unwrap();
    assert!(err.to_string().contains("member 3 of 1 endpoints"), "{err}");
}
