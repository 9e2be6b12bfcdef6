//! What one process wake-up costs on this machine: K processes in a ring of pipes pass a one-byte
//! token, so exactly one of them is runnable at any moment and every hop is a wake-up of a
//! sleeping process. Prints the wall time per hop and the CPU time a middle process is charged
//! per hop (`/proc/PID/schedstat`), which is where a virtual machine's cost of bringing an idle
//! vCPU back shows up.
//!
//! ```text
//! cargo run --release -p standoff --example wake_ring -- 32 3000          # free to use both vCPUs
//! taskset -c 0 cargo run --release -p standoff --example wake_ring -- 32 3000   # one vCPU
//! chrt -b 0 cargo run --release -p standoff --example wake_ring -- 32 3000      # SCHED_BATCH
//! ```
//!
//! Arguments: processes K (2..=256, default 32), round trips (default 3000), and pages each
//! process touches per hop (default 0). Policy and affinity are inherited by the children, so
//! `taskset` and `chrt` apply to the whole ring. `docs/performance.md` has the figures.

use std::io::{Read, Write};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Instant;

fn arg(i: usize, default: usize) -> usize {
    std::env::args().nth(i).and_then(|a| a.parse().ok()).unwrap_or(default)
}

/// A ring member: read a byte, touch `pages` private pages, pass the byte on, until EOF.
fn member(pages: usize) {
    let mut buf = vec![1u8; pages.max(1) * 4096];
    let (mut input, mut output) = (std::io::stdin().lock(), std::io::stdout().lock());
    let mut token = [0u8; 1];
    while input.read_exact(&mut token).is_ok() {
        for p in 0..pages {
            buf[p * 4096] = buf[p * 4096].wrapping_add(token[0]);
        }
        if output.write_all(&token).and_then(|()| output.flush()).is_err() {
            return;
        }
    }
}

/// Nanoseconds process `pid` has run on a CPU, the first field of its `schedstat`.
fn cpu_ns(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/schedstat")).ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("--member") {
        return member(arg(2, 0));
    }
    let k = arg(1, 32).clamp(2, 256);
    let trips = arg(2, 3000).max(1);
    let pages = arg(3, 0);
    let Ok(exe) = std::env::current_exe() else {
        return eprintln!("wake_ring: cannot find its own executable");
    };
    // The parent is member 0; members 1..k are children chained stdout to stdin.
    let mut children: Vec<Child> = Vec::with_capacity(k - 1);
    let mut first_in = None;
    let mut prev_out: Option<ChildStdout> = None;
    for _ in 1..k {
        let stdin = match prev_out.take() {
            Some(out) => Stdio::from(out),
            None => Stdio::piped(),
        };
        let spawned = Command::new(&exe)
            .args(["--member", &pages.to_string()])
            .stdin(stdin)
            .stdout(Stdio::piped())
            .spawn();
        let mut child = match spawned {
            Ok(c) => c,
            Err(e) => return eprintln!("wake_ring: spawn failed: {e}"),
        };
        if first_in.is_none() {
            first_in = child.stdin.take();
        }
        prev_out = child.stdout.take();
        children.push(child);
    }
    let (Some(mut to_ring), Some(mut from_ring)) = (first_in, prev_out) else {
        return eprintln!("wake_ring: no pipes");
    };
    let mut token = [7u8; 1];
    let mut trip = |to: &mut std::process::ChildStdin, from: &mut ChildStdout| {
        to.write_all(&token).is_ok() && from.read_exact(&mut token).is_ok()
    };
    for _ in 0..200 {
        if !trip(&mut to_ring, &mut from_ring) {
            return eprintln!("wake_ring: the ring broke while warming up");
        }
    }
    let middle = children[children.len() / 2].id();
    let cpu0 = cpu_ns(middle);
    let t0 = Instant::now();
    for _ in 0..trips {
        if !trip(&mut to_ring, &mut from_ring) {
            return eprintln!("wake_ring: the ring broke");
        }
    }
    let wall = t0.elapsed().as_nanos() as f64;
    let cpu1 = cpu_ns(middle);
    drop(to_ring);
    for c in &mut children {
        let _ = c.wait();
    }
    let hops = (trips * k) as f64;
    print!(
        "{k} processes, {pages} pages per hop: {:.2} us per hop",
        wall / hops / 1e3
    );
    match (cpu0, cpu1) {
        (Some(a), Some(b)) => println!(
            ", {:.2} us of CPU per hop (middle process)",
            (b - a) as f64 / trips as f64 / 1e3
        ),
        _ => println!(),
    }
}
