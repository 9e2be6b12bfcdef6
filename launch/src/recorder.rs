//! The recorder process: writes every telemetry row, track and event it receives, reports its
//! progress so the world never outruns it (no sample is overwritten), and writes `summary.json`
//! when the world stops, or when the world vanishes (then with the rows it has). The files'
//! columns and their writer are [`crate::telemetry`]'s. A killed recorder cannot finish its
//! files: the launcher completes what reached them ([`crate::salvage`]).

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::PayloadHeader;
use standoff_protocol::exit::Exit;
use standoff_protocol::msg::{
    self, Progress, StepKind, TelemetryRow, Tick, Track, WorldEvent, role, stop_reason, tick_kind,
};
use standoff_protocol::scenario::Scenario;
use standoff_protocol::service::{self, Inbox, Ipc, Qos, RunId, Wake, Waker, names};
use standoff_protocol::startup::{Fetched, Greeter, fetch_scenario};
use standoff_protocol::topic;

use crate::report::{self, Accumulator};
use crate::telemetry::RowFormatter;

/// Buffer of every recorder file: the recorder writes a batch of rows at a time. A killed
/// recorder loses what its buffers hold; the launcher completes what reached the files
/// ([`crate::salvage`]).
const FILE_BUFFER: usize = 1 << 20;

/// The columns of `events.csv`.
pub const EVENTS_HEADER: [&str; 6] = ["t", "step", "kind", "node", "fault", "detail"];

struct Files {
    /// Written line by line ([`RowFormatter`]), as `tracks`.
    telemetry: BufWriter<File>,
    tracks: BufWriter<File>,
    events: csv::Writer<BufWriter<File>>,
}

impl Files {
    fn create(out: &Path) -> Result<Self> {
        let create = |name: &str| -> Result<BufWriter<File>> {
            let p = out.join(name);
            let f = File::create(&p).with_context(|| format!("creating {}", p.display()))?;
            Ok(BufWriter::with_capacity(FILE_BUFFER, f))
        };
        let open = |name: &str| -> Result<csv::Writer<BufWriter<File>>> { Ok(csv::Writer::from_writer(create(name)?)) };
        let mut fmt = RowFormatter::default();
        let mut telemetry = create("telemetry.csv")?;
        telemetry.write_all(fmt.header())?;
        let mut tracks = create("track.csv")?;
        tracks.write_all(fmt.track_header())?;
        let mut events = open("events.csv")?;
        events.write_record(EVENTS_HEADER)?;
        Ok(Self {
            telemetry,
            tracks,
            events,
        })
    }

    fn flush(&mut self) -> Result<()> {
        self.telemetry.flush()?;
        self.tracks.flush()?;
        self.events.flush()?;
        Ok(())
    }
}

/// Runs the recorder for `run`, writing into `out`. Returns the exit code.
///
/// # Errors
/// iceoryx2 and file errors.
pub fn run(run: &RunId, out: &Path, wait: Duration, step: StepKind) -> Result<i32> {
    let node = match service::create_role_node(run, "recorder") {
        Ok(n) => n,
        Err(e) => {
            standoff_protocol::elog!("recorder: {e}");
            return Ok(e.exit().code());
        }
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let boot = Qos::for_swarm(msg::MAX_AGENTS);
    let inbox = Inbox::new(&node, run, names::EV_RECORDER, boot.slots, &boot)?;
    let Some(Fetched { scenario: s, world }) = fetch_scenario(&node, run, &inbox, wait)? else {
        standoff_protocol::elog!(
            "recorder: no world published a scenario for run {run} within {} ms",
            wait.as_millis()
        );
        return Ok(Exit::WorldLost.code());
    };
    let qos = Qos::for_swarm(s.agents.len());
    let buffered = qos.telemetry_buffer();
    let tele = topic::TELEMETRY.subscriber_buffered(&node, run, &qos, buffered)?;
    let track = topic::TRACK.subscriber_buffered(&node, run, &qos, buffered)?;
    let events = topic::EVENTS.subscriber_buffered(&node, run, &qos, buffered)?;
    let tick = topic::TICK.subscriber_buffered(&node, run, &qos, qos.tick_buffer())?;
    let progress = topic::PROGRESS.publisher(&node, run, &qos)?;
    let greeter = Greeter::open(&node, run, &qos, role::RECORDER, msg::RECORDER_ID, step)?;
    let wake_flow = Waker::new(&node, run, names::EV_FLOW, boot.slots, &boot)?;

    let mut sink: Box<dyn Sink> = match step {
        StepKind::Full => Box::new(Recording::create(out, &s)?),
        StepKind::Null => Box::new(NullSink),
    };
    let mut started = false;
    // STOP seen: one more round reads what came before it (`stopping`), then we are done.
    let mut stopping = false;
    let mut stopped = false;
    let mut outcome = "world_lost";
    let idle = Duration::from_millis(s.timing.deadline_ms.max(500) * 3);
    let mut last_heard = Instant::now();
    let say_hello = || {
        // Connect our side to every publisher that exists now, before the world may start on
        // our hello: iceoryx2 drops the samples a publisher sends before the connection exists.
        let _ = tele.update_connections();
        let _ = track.update_connections();
        let _ = events.update_connections();
        let _ = tick.update_connections();
        greeter.say(None);
    };
    say_hello();
    // Telemetry, events and ticks are the world's: anybody else's are not recorded.
    let mut foreign = Foreign::default();
    loop {
        if stopped {
            wake_flow.wake();
            break;
        }
        let wake = if stopping {
            stopped = true;
            Wake::Notified
        } else {
            inbox.wait(Duration::from_millis(if started { 500 } else { 100 }))
        };
        if !stopping && (wake == Wake::Terminate || service::termination_requested()) {
            // Read what is queued (a STOP among it names the end) and stop. The launcher also
            // terminates us when the world died and we have not noticed yet (a starved
            // `SCHED_IDLE` process on busy cores): without a STOP, that run ended by the
            // world's loss.
            outcome = if service::node_alive(run, "world") {
                "terminated"
            } else {
                "world_lost"
            };
            stopping = true;
        }
        let mut any = false;
        let mut done_step = None;
        while let Ok(Some(sample)) = tele.receive() {
            any = true;
            if sample.header().node_id().value() != world {
                foreign.note("telemetry");
                continue;
            }
            let rows: &[TelemetryRow] = sample.payload();
            sink.rows(rows)?;
            done_step = rows.first().map(|r| r.step).or(done_step);
        }
        if let Some(step) = done_step {
            report_progress(&progress, &wake_flow, step);
            sink.flush_batch()?;
        }
        while let Ok(Some(t)) = track.receive() {
            any = true;
            sink.track(&t)?;
        }
        while let Ok(Some(e)) = events.receive() {
            any = true;
            if e.header().node_id().value() != world {
                foreign.note("event");
                continue;
            }
            sink.event(&e)?;
        }
        while let Ok(Some(t)) = tick.receive() {
            any = true;
            if t.header().node_id().value() != world {
                foreign.note("tick");
                continue;
            }
            if !started {
                // Idle CPU time only from the first tick on: under the default policy until
                // then, so that a busy machine cannot starve our start-up past the world's
                // start-up limit (it did: 4 busy processes on 2 cores held a `SCHED_IDLE`
                // recorder off its hello for 20 s).
                crate::sched::apply(crate::sched::Policy::Idle, "recorder");
            }
            started = true;
            sink.tick(&t)?;
            if t.kind == tick_kind::STOP {
                outcome = match t.reason {
                    stop_reason::FINISHED => "finished",
                    stop_reason::NO_AGENTS => "no_agents",
                    // Only a second recorder, not the one the world waited for, can read it.
                    stop_reason::RECORDER_LOST => crate::salvage::OUTCOME,
                    _ => "terminated",
                };
                // Everything sent before STOP is queued (the world sends STOP after the
                // estimator's last track): one more round without waiting reads it.
                stopping = true;
                break;
            }
        }
        if any {
            last_heard = Instant::now();
        } else if !started {
            say_hello();
        } else if (wake != Wake::Notified || last_heard.elapsed() > idle) && !service::node_alive(run, "world") {
            standoff_protocol::elog!("recorder: the world is gone; writing what was received");
            break;
        }
    }
    sink.finish(run, outcome, &s)?;
    Ok(Exit::Ok.code())
}

/// Where the recorder puts what it receives: the run's files, or nowhere (the null step).
pub(crate) trait Sink {
    /// One step's telemetry slice.
    fn rows(&mut self, rows: &[TelemetryRow]) -> Result<()>;
    /// One estimator track.
    fn track(&mut self, t: &Track) -> Result<()>;
    /// One world event.
    fn event(&mut self, e: &WorldEvent) -> Result<()>;
    /// One tick of the world's clock.
    fn tick(&mut self, t: &Tick) -> Result<()>;
    /// The end of a batch of rows: what the CSV files hold goes out to them (one write each
    /// per batch, not per line), so a killed recorder loses no more than the batch it was
    /// reading (and what `run.mcap` holds in its open chunk).
    fn flush_batch(&mut self) -> Result<()>;
    /// The end of the run: flush, finalize, summarize.
    fn finish(self: Box<Self>, run: &RunId, outcome: &str, s: &Scenario) -> Result<()>;
}

/// The null step's sink: the recorder reads and acknowledges everything as the real one does
/// and writes nothing (the IPC floor measures the protocol, not the files).
struct NullSink;

impl Sink for NullSink {
    fn rows(&mut self, _: &[TelemetryRow]) -> Result<()> {
        Ok(())
    }
    fn track(&mut self, _: &Track) -> Result<()> {
        Ok(())
    }
    fn event(&mut self, _: &WorldEvent) -> Result<()> {
        Ok(())
    }
    fn tick(&mut self, _: &Tick) -> Result<()> {
        Ok(())
    }
    fn flush_batch(&mut self) -> Result<()> {
        Ok(())
    }
    fn finish(self: Box<Self>, _: &RunId, _: &str, _: &Scenario) -> Result<()> {
        Ok(())
    }
}

/// The real sink: `telemetry.csv`, `track.csv`, `events.csv`, `run.mcap` and `summary.json`.
pub(crate) struct Recording {
    out: PathBuf,
    files: Files,
    fmt: RowFormatter,
    mcap: crate::mcap_log::McapLog,
    acc: Accumulator,
    ts: f64,
    /// Truth per step, for scoring the estimator's track (which may arrive before its row).
    truth: Vec<[f64; 3]>,
    /// The scenario's last step.
    last_step: u64,
    pending_tracks: Vec<Track>,
}

impl Recording {
    pub(crate) fn create(out: &Path, s: &Scenario) -> Result<Self> {
        let mut mcap = crate::mcap_log::McapLog::create(out)?;
        mcap.write("/scenario", 0.0, s)?;
        Ok(Self {
            out: out.to_path_buf(),
            files: Files::create(out)?,
            fmt: RowFormatter::default(),
            mcap,
            acc: Accumulator::new(s),
            ts: s.ts,
            truth: Vec::new(),
            last_step: s.steps(),
            pending_tracks: Vec::new(),
        })
    }

    /// Scores and writes the tracks whose step's truth has arrived.
    fn settle_tracks(&mut self) -> Result<()> {
        let mut written = Ok(());
        let (truth, acc, files, fmt) = (&self.truth, &mut self.acc, &mut self.files, &mut self.fmt);
        self.pending_tracks.retain(|t| {
            let Some(tr) = truth.get(t.step as usize).filter(|v| v[0].is_finite()) else {
                return true;
            };
            acc.add_track([t.mean[0], t.mean[1]], [tr[0], tr[1]], tr[2]);
            if written.is_ok() {
                written = files.tracks.write_all(fmt.format_track(tr[2], t));
            }
            false
        });
        written.context("writing track.csv")
    }
}

impl Sink for Recording {
    fn rows(&mut self, rows: &[TelemetryRow]) -> Result<()> {
        for r in rows {
            self.files.telemetry.write_all(self.fmt.format(r))?;
            self.mcap.write_telemetry(r)?;
        }
        if let Some(r) = rows.first() {
            // Truth is kept by step for the tracks that come later; a row of a step beyond the
            // scenario's last cannot be genuine (a forged one) and gets no storage up to its
            // step (it is written as received).
            if r.step <= self.last_step {
                let k = r.step as usize;
                if self.truth.len() <= k {
                    self.truth.resize(k + 1, [f64::NAN; 3]);
                }
                self.truth[k] = [r.target[0], r.target[1], r.t];
            }
            self.acc.add_step(rows);
        }
        self.settle_tracks()
    }

    fn track(&mut self, t: &Track) -> Result<()> {
        self.mcap.write("/track", t.step as f64 * self.ts, t)?;
        self.pending_tracks.push(*t);
        self.settle_tracks()
    }

    fn event(&mut self, e: &WorldEvent) -> Result<()> {
        self.files.events.write_record([
            e.t.to_string(),
            e.step.to_string(),
            report::event_name(e.kind).to_string(),
            report::node_name(e.node),
            if e.fault == u32::MAX {
                String::new()
            } else {
                e.fault.to_string()
            },
            e.detail.to_string(),
        ])?;
        // Events are few and tell what happened: each reaches the file at once, so a killed
        // recorder leaves every event it received (rows and tracks wait for a full buffer).
        self.files.events.flush()?;
        self.mcap.write("/events", e.t, e)?;
        self.acc.add_event(*e);
        Ok(())
    }

    fn tick(&mut self, t: &Tick) -> Result<()> {
        self.mcap.write("/tick", t.t, t)
    }

    fn flush_batch(&mut self) -> Result<()> {
        self.files.flush().context("writing the CSV files")
    }

    fn finish(mut self: Box<Self>, run: &RunId, outcome: &str, s: &Scenario) -> Result<()> {
        self.files.flush()?;
        self.mcap.finish()?;
        write_summary(&self.out, &self.acc.finish(run.as_str(), outcome, s))?;
        Ok(())
    }
}

/// Tells the world that every row up to `step` is read: one report per batch, on the flow
/// channel (the world listens there only while it waits for the recorder). The IPC floor's
/// recorder reports the same way.
pub(crate) fn report_progress(progress: &Publisher<Ipc, Progress, ()>, wake_flow: &Waker, step: u64) {
    let _ = progress.send_copy(Progress {
        step,
        sender: msg::RECORDER_ID,
        _pad: 0,
    });
    wake_flow.wake();
}

/// Writes `summary.json` atomically (temp file, then rename).
///
/// # Errors
/// File errors.
pub fn write_summary(out: &Path, s: &report::Summary) -> Result<PathBuf> {
    let path = out.join("summary.json");
    let tmp = out.join("summary.json.tmp");
    let text = serde_json::to_string_pretty(s)?;
    std::fs::write(&tmp, text + "\n").with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path)?;
    Ok(path)
}

/// Reads a run's summary.
///
/// # Errors
/// File or JSON errors.
pub fn read_summary(dir: &Path) -> Result<report::Summary> {
    let p = dir.join("summary.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let s: report::Summary = serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
    Ok(s)
}

/// The scenario the recorder was given, for callers that have only a run directory.
pub fn scenario_of(dir: &Path) -> Result<Scenario> {
    Ok(read_summary(dir)?.scenario)
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::scenario::{embedded, load};

    fn row(step: u64) -> TelemetryRow {
        TelemetryRow {
            step,
            t: step as f64,
            agent: 0,
            alive: 1,
            pose: [800.0, 800.0, 0.0],
            u: [20.0, 0.0],
            target: [0.0; 4],
            est: [0.0; 4],
            cov: [[0.0; 4]; 4],
            m: [[0.0; 2]; 2],
            phase: 0.0,
            flags: 0,
            rejected: 0,
            fused: 0,
            _pad: 0,
            team_step: 0,
            team: [0.0; 4],
            team_cov: [[0.0; 4]; 4],
        }
    }

    /// Regression (found by `launch/tests/fuzz.rs`): the recorder kept the truth of every
    /// row's step in a list indexed by the step, grown to it, so a forged row of step 2^64 - 1
    /// panicked it (the index wraps) and one of step 2^40 asked for 26 TB. A step beyond the
    /// scenario's last now gets no storage; the row is still written. Without the bound this
    /// test panics with an index out of bounds.
    #[test]
    fn a_row_of_a_step_beyond_the_run_does_not_grow_the_truth_to_it() {
        let s = load(embedded("paper").unwrap()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut r = Recording::create(dir.path(), &s).unwrap();
        r.rows(&[row(0)]).unwrap();
        r.rows(&[row(u64::MAX)]).unwrap();
        r.rows(&[row(1 << 40)]).unwrap();
        r.rows(&[row(s.steps())]).unwrap();
        assert_eq!(r.truth.len() as u64, s.steps() + 1);
        Box::new(r)
            .finish(&RunId::new("fuzz").unwrap(), "finished", &s)
            .unwrap();
        let text = std::fs::read_to_string(dir.path().join("telemetry.csv")).unwrap();
        assert_eq!(text.lines().count(), 5, "every row is written, the forged ones too");
    }
}

/// Samples on the world's services from another node, dropped unrecorded and logged (the first
/// 10, then every 1000th).
#[derive(Debug, Default)]
struct Foreign(u64);

impl Foreign {
    fn note(&mut self, what: &str) {
        self.0 += 1;
        if self.0 <= 10 || self.0.is_multiple_of(1000) {
            standoff_protocol::elog!("recorder: ignored a {what} that is not the world's ({} so far)", self.0);
        }
    }
}
