//! The bare barrier (`standoff scale --modes ipc_barrier`): the host's yardstick, not a copy of
//! the swarm's protocol. Per step the world publishes one tick and wakes the swarm; every
//! agent reads it, answers with one `State` on the uplink and wakes the world with its own
//! event id; the world waits for all N answers. No observations, relays, estimator or
//! recorder: it measures how fast this machine wakes N processes and hears from them, with
//! the services, QoS, wrappers and scheduling policies the roles use
//! (`standoff_protocol::service`).
//!
//! Invariants: every wait is event-driven (`Inbox::wait_ids`, whose timeout only bounds how
//! long a silent peer is tolerated), never a sleep or a spin. Deliberately not here: fault
//! tolerance (a barrier whose peer misses the deadline fails loudly) and any content.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{self, Hello, State, StepKind, Tick, role, tick_kind};
use standoff_protocol::service::{self, Inbox, Qos, RunId, Wake, Waker, names};
use standoff_protocol::timing::{self, StepTiming};
use standoff_protocol::topic;

/// `standoff barrier-world` (hidden): the barrier's clock.
#[derive(Debug, Clone, clap::Args)]
pub struct BarrierWorldArgs {
    /// Run id (iceoryx2 prefix `so_<id>_`), shared with the barrier agents.
    #[arg(long)]
    pub run: String,
    /// Number of agents to wait for (1..=64).
    #[arg(long)]
    pub agents: usize,
    /// Steps after step 0 (steps `0..=K`, as the world runs them).
    #[arg(long)]
    pub steps: u64,
    /// Write each step's wall-clock duration here (`timing.csv`, the world's format).
    #[arg(long)]
    pub timing_out: Option<PathBuf>,
    /// How long to wait for every agent's hello, ms.
    #[arg(long, default_value_t = 60_000)]
    pub startup_ms: u64,
    /// How long one step may wait for the last answer before the barrier fails, ms.
    #[arg(long, default_value_t = 10_000)]
    pub deadline_ms: u64,
}

/// `standoff barrier-agent` (hidden): one barrier agent.
#[derive(Debug, Clone, clap::Args)]
pub struct BarrierAgentArgs {
    /// Run id, shared with the barrier world.
    #[arg(long)]
    pub run: String,
    /// Agent id (0-based).
    #[arg(long)]
    pub id: u32,
    /// Number of agents (fixes the services' QoS).
    #[arg(long)]
    pub agents: usize,
    /// How long to wait without a tick before giving up, ms.
    #[arg(long, default_value_t = 60_000)]
    pub wait_ms: u64,
}

/// What the barrier's world counted, beside its `timing.csv`.
#[derive(Debug, serde::Serialize)]
struct Counters {
    mode: &'static str,
    agents: usize,
    steps: usize,
    /// Returns from the world's waits for the answers.
    world_wakeups: u64,
}

fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> anyhow::Error {
    move |e| anyhow!("{what}: {e:?}")
}

fn all_mask(n: usize) -> u64 {
    if n >= 64 { u64::MAX } else { (1u64 << n) - 1 }
}

fn check_agents(n: usize) -> Result<()> {
    if n == 0 || n > msg::MAX_AGENTS {
        bail!("--agents {n}: must be 1..={}", msg::MAX_AGENTS);
    }
    Ok(())
}

/// An answer with no content, the size of the swarm's.
fn blank_state(step: u64, sender: u32) -> State {
    State {
        step,
        sender,
        flags: 0,
        u1: 0.0,
        u2: 0.0,
        phase: 0.0,
        m: [[0.0; 2]; 2],
        mean: [0.0; 4],
        cov: [[0.0; 4]; 4],
        rejected: 0,
        fused: 0,
        next: [0.0; 2],
        info: standoff_bridge::wire::info_message(step, sender, None),
        team_step: 0,
        team_mean: [0.0; 4],
        team_cov: [[0.0; 4]; 4],
    }
}

/// Runs the barrier's world: waits for every agent's hello, runs steps `0..=K`, sends STOP.
///
/// # Errors
/// iceoryx2 failures, a start-up or step deadline passed, an unwritable timing file.
pub fn barrier_world(a: &BarrierWorldArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let run = RunId::new(&a.run)?;
    let n = a.agents;
    let node = service::create_node(&run, "world")?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(n);
    let inbox = Inbox::new(&node, &run, names::EV_WORLD, boot.slots, &boot)?;
    let wake_swarm = Waker::new(&node, &run, names::EV_SWARM, boot.slots, &boot)?;
    let tick = topic::TICK.publisher(&node, &run, &qos)?;
    let state = topic::STATE.subscriber(&node, &run, &qos)?;
    let hello = topic::HELLO.subscriber(&node, &run, &qos)?;
    let want = all_mask(n);
    let send_tick = |step: u64, kind: u32| -> Result<()> {
        tick.send_copy(Tick {
            step,
            t: step as f64,
            kind,
            n_agents: n as u32,
            alive_mask: want,
            contributor_mask: want,
            sender: msg::WORLD_ID,
            reason: 0,
        })
        .map_err(ipc("tick send"))?;
        wake_swarm.wake();
        Ok(())
    };
    // Start-up: every agent's hello, then connect, so the first tick is not lost.
    let t0 = Instant::now();
    let mut seen = 0u64;
    while seen != want {
        while let Ok(Some(h)) = hello.receive() {
            if h.role == role::AGENT && (h.sender as usize) < n {
                seen |= 1 << h.sender;
            }
        }
        if seen == want {
            break;
        }
        if t0.elapsed() > Duration::from_millis(a.startup_ms) {
            bail!(
                "barrier world: {} of {n} agents said hello within {} ms",
                seen.count_ones(),
                a.startup_ms
            );
        }
        let mut ignored = 0;
        if inbox.wait_ids(Duration::from_millis(100), &mut ignored) == Wake::Terminate {
            return Ok(Exit::Interrupted.code());
        }
    }
    use iceoryx2::port::update_connections::UpdateConnections as _;
    let _ = tick.update_connections();
    let deadline = Duration::from_millis(a.deadline_ms);
    let mut steps = Vec::with_capacity(a.steps as usize + 1);
    let mut wakeups = 0u64;
    for k in 0..=a.steps {
        let step_t0 = Instant::now();
        send_tick(k, tick_kind::FUSE)?;
        let mut answered = 0u64;
        while answered != want {
            while let Ok(Some(m)) = state.receive() {
                if m.step == k && (m.sender as usize) < n {
                    answered |= 1 << m.sender;
                }
            }
            if answered == want {
                break;
            }
            let elapsed = step_t0.elapsed();
            if elapsed >= deadline {
                bail!(
                    "barrier world: step {k}: no answer from agents {:#x} within {} ms",
                    want & !answered,
                    a.deadline_ms
                );
            }
            let mut ignored = 0;
            wakeups += 1;
            if inbox.wait_ids((deadline - elapsed).min(Duration::from_millis(100)), &mut ignored) == Wake::Terminate {
                return Ok(Exit::Interrupted.code());
            }
        }
        let wall_ns = step_t0.elapsed().as_nanos() as u64;
        steps.push(StepTiming {
            wall_ns,
            measure_ns: 0,
            fuse_ns: wall_ns,
        });
    }
    send_tick(a.steps, tick_kind::STOP)?;
    if let Some(p) = &a.timing_out {
        std::fs::write(p, timing::to_csv(&steps)).map_err(|e| anyhow!("writing {}: {e}", p.display()))?;
        let counters = Counters {
            mode: "ipc_barrier",
            agents: n,
            steps: steps.len(),
            world_wakeups: wakeups,
        };
        let json = p.with_extension("json");
        std::fs::write(&json, serde_json::to_string(&counters)? + "\n")
            .map_err(|e| anyhow!("writing {}: {e}", json.display()))?;
    }
    Ok(Exit::Ok.code())
}

/// Runs one barrier agent until the world's STOP.
///
/// # Errors
/// iceoryx2 failures.
pub fn barrier_agent(a: &BarrierAgentArgs) -> Result<i32> {
    check_agents(a.agents)?;
    let run = RunId::new(&a.run)?;
    let id = a.id;
    if id as usize >= a.agents {
        bail!("--id {id}: the barrier has {} agents", a.agents);
    }
    let node = service::create_node(&run, &service::agent_node_name(id))?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let qos = Qos::for_swarm(a.agents);
    let inbox = Inbox::new(&node, &run, names::EV_SWARM, boot.slots, &boot)?;
    let tick = topic::TICK.subscriber(&node, &run, &qos)?;
    let hello = topic::HELLO.publisher(&node, &run, &qos)?;
    let wake_world = Waker::new(&node, &run, names::EV_WORLD, boot.slots, &boot)?;
    let answer = topic::STATE.publisher(&node, &run, &qos)?;
    let say_hello = || {
        let _ = hello.send_copy(Hello {
            role: role::AGENT,
            sender: id,
            pid: std::process::id(),
            flags: StepKind::Null.hello_flags(),
            last_step: u64::MAX,
        });
        wake_world.wake();
    };
    say_hello();
    let idle = Duration::from_millis(a.wait_ms);
    let mut started = false;
    let mut last_tick = Instant::now();
    loop {
        let mut ticked = false;
        while let Ok(Some(t)) = tick.receive() {
            ticked = true;
            match t.kind {
                tick_kind::STOP => return Ok(Exit::Ok.code()),
                tick_kind::FUSE => {
                    answer.send_copy(blank_state(t.step, id)).map_err(ipc("state send"))?;
                    wake_world.wake_as(id);
                }
                _ => {}
            }
        }
        if ticked {
            started = true;
            last_tick = Instant::now();
            continue;
        }
        // Before the first tick, say hello every 100 ms (the world may not be up yet).
        let slice = if started { idle } else { Duration::from_millis(100) };
        let mut ignored = 0;
        match inbox.wait_ids(slice, &mut ignored) {
            Wake::Terminate => return Ok(Exit::Interrupted.code()),
            Wake::Timeout | Wake::PeerDied if !started => say_hello(),
            _ => {}
        }
        if last_tick.elapsed() > idle {
            standoff_protocol::elog!("barrier agent {id}: no tick for {} ms; exiting", idle.as_millis());
            return Ok(Exit::WorldLost.code());
        }
    }
}
