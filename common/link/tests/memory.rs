//! The allocator settings of `findernet_link::memory`, in a test binary of their own:
//! glibc's thresholds are process-wide, and another test's large allocations would move them.

use findernet_link::memory::keep_freed_memory;

/// Minor page faults of the calling thread so far.
fn thread_faults() -> u64 {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").expect("/proc/thread-self/stat");
    let rest = &stat[stat.rfind(')').expect("a stat line") + 2..];
    rest.split_whitespace().nth(7).and_then(|f| f.parse().ok()).expect("minflt")
}

/// Faults while a fresh 8 MiB buffer is filled, freed, and one like it filled again.
fn faults_of_a_second_buffer() -> u64 {
    let fill = || {
        let mut b = vec![0u8; 8 << 20];
        b.iter_mut().step_by(4096).for_each(|x| *x = 1);
        std::hint::black_box(&b);
    };
    fill();
    let before = thread_faults();
    fill();
    thread_faults() - before
}

/// On glibc, a large buffer freed and allocated again reuses its pages: it faults in almost
/// none of its 2,048 pages, where with glibc's defaults the second buffer faults in every
/// page again (the first is unmapped when freed, the second comes from a heap grown for it).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[test]
fn a_freed_buffer_is_reused_without_page_faults() {
    let default = std::thread::spawn(faults_of_a_second_buffer).join().unwrap();
    assert!(default > 1500, "with glibc's defaults a second 8 MiB buffer faults in its pages: {default}");
    assert!(keep_freed_memory(), "glibc takes the settings");
    let kept = std::thread::spawn(faults_of_a_second_buffer).join().unwrap();
    assert!(kept < 100, "a second 8 MiB buffer reuses the first's pages: {kept} faults");
}
