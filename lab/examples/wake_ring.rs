//! What one process wake-up costs on this machine: K processes in a ring of pipes pass a single
//! one-byte token, so one process at a time does the work and every hop wakes a sleeping
//! process. Prints the wall time per hop and the CPU time one process in the middle of the ring
//! is charged per hop it makes (being woken once and waking its successor once, as
//! `/proc/PID/schedstat` counts it): a virtual machine's cost of bringing an idle vCPU back
//! shows up there.
//!
//! ```text
//! cargo build --release -p standoff --example wake_ring
//! target/release/examples/wake_ring 32 3000                 # free to use both vCPUs
//! taskset -c 0 target/release/examples/wake_ring 32 3000    # one vCPU
//! chrt -b 0 target/release/examples/wake_ring 32 3000       # SCHED_BATCH
//! ```
//!
//! Arguments: processes K (2..=256, default 32), round trips (at least 1, default 3000), and
//! pages each child touches per hop (default 0). Policy and affinity are inherited by the
//! children, so `taskset` and `chrt` apply to the whole ring. `docs/performance.md` has the
//! figures.

use std::io::{Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, ExitCode, Stdio};
use std::time::Instant;

/// Positional argument `i`, or `default` when it is absent; an argument that is not a number
/// in `range` is an error.
fn arg(i: usize, default: usize, range: std::ops::RangeInclusive<usize>) -> Result<usize, String> {
    let Some(a) = std::env::args().nth(i) else {
        return Ok(default);
    };
    match a.parse::<usize>() {
        Ok(v) if range.contains(&v) => Ok(v),
        _ => Err(format!(
            "argument {i} ({a:?}) must be a number in {}..={}",
            range.start(),
            range.end()
        )),
    }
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

/// Closes the ring (every member then reads EOF and exits, one after the other) and waits for
/// the children, on every path out.
fn close(to_ring: Option<ChildStdin>, children: &mut [Child]) {
    drop(to_ring);
    for c in children {
        let _ = c.wait();
    }
}

fn fail(msg: &str) -> ExitCode {
    eprintln!("wake_ring: {msg}");
    ExitCode::FAILURE
}

fn main() -> ExitCode {
    if std::env::args().nth(1).as_deref() == Some("--member") {
        member(arg(2, 0, 0..=65_536).unwrap_or(0));
        return ExitCode::SUCCESS;
    }
    let parsed = (|| {
        Ok::<_, String>((
            arg(1, 32, 2..=256)?,
            arg(2, 3000, 1..=10_000_000)?,
            arg(3, 0, 0..=65_536)?,
        ))
    })();
    let (k, trips, pages) = match parsed {
        Ok(v) => v,
        Err(e) => return fail(&e),
    };
    let Ok(exe) = std::env::current_exe() else {
        return fail("cannot find its own executable");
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
            Err(e) => {
                close(first_in, &mut children);
                return fail(&format!("spawn failed: {e}"));
            }
        };
        if first_in.is_none() {
            first_in = child.stdin.take();
        }
        prev_out = child.stdout.take();
        children.push(child);
    }
    let (Some(mut to_ring), Some(mut from_ring)) = (first_in.take(), prev_out) else {
        close(first_in, &mut children);
        return fail("no pipes");
    };
    let mut token = [7u8; 1];
    let mut trip = |to: &mut ChildStdin, from: &mut ChildStdout| {
        to.write_all(&token).is_ok() && from.read_exact(&mut token).is_ok()
    };
    for _ in 0..200 {
        if !trip(&mut to_ring, &mut from_ring) {
            close(Some(to_ring), &mut children);
            return fail("the ring broke while warming up");
        }
    }
    let middle = children[children.len() / 2].id();
    let cpu0 = cpu_ns(middle);
    let t0 = Instant::now();
    for _ in 0..trips {
        if !trip(&mut to_ring, &mut from_ring) {
            close(Some(to_ring), &mut children);
            return fail("the ring broke");
        }
    }
    let wall = t0.elapsed().as_nanos() as f64;
    let cpu1 = cpu_ns(middle);
    close(Some(to_ring), &mut children);
    let hops = trips as f64 * k as f64;
    print!(
        "{k} processes, {trips} round trips, {pages} pages per hop: {:.2} us per hop",
        wall / hops / 1e3
    );
    match (cpu0, cpu1) {
        (Some(a), Some(b)) => println!(
            ", {:.2} us of CPU per hop of the middle process",
            b.saturating_sub(a) as f64 / trips as f64 / 1e3
        ),
        _ => println!(),
    }
    ExitCode::SUCCESS
}
