//! Completing the files of a run whose recorder died. A SIGKILLed recorder cannot finish its
//! files: each ends where its last buffer was written out (maybe in the middle of a line or
//! of an MCAP chunk), `run.mcap` has no summary or footer and there is no `summary.json`. The
//! launcher, which owns the output directory, completes them after it reaped the swarm
//! ([`salvage`]), so that `standoff report` and `standoff plot` read the partial run like any
//! other: what reached the files is kept, what the recorder still held in memory is lost.
//!
//! - The CSV files are cut after their last whole line ([`whole_lines_len`]); `telemetry.csv`
//!   also after its last whole step (every agent's row), and a file the recorder never wrote
//!   out gets its header.
//! - `run.mcap` is rewritten from its readable prefix ([`finalize_mcap`]): every message up to
//!   the first damaged or missing record, through the `mcap` crate's own reader and writer.
//! - `summary.json` is computed from the completed files by the recorder's own statistics
//!   ([`crate::report::Accumulator`], fed by [`summarize`]), so the summary is exactly what the
//!   files hold; its outcome is [`OUTCOME`].
//!
//! It does not invent data: a step, track or event that did not reach the files is not in the
//! summary either.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use anyhow::{Context, Result};
use standoff_protocol::msg::{TelemetryRow, WorldEvent};
use standoff_protocol::scenario::Scenario;

use crate::recorder::EVENTS_HEADER;
use crate::report::{self, Accumulator, Summary};
use crate::telemetry::{self, RowFormatter};

/// The outcome of a run whose recorder died (`summary.json`, the table, `--json`).
pub const OUTCOME: &str = "recorder_lost";

/// The length of the whole lines at the start of `bytes`: up to and including its last `\n`
/// (0 without one).
pub fn whole_lines_len(bytes: &[u8]) -> usize {
    bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1)
}

/// What [`salvage`] did, for the launcher's log line.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Salvaged {
    /// Bytes cut off the CSV files (a partial line, a partial step).
    pub bytes_cut: u64,
    /// Messages kept in `run.mcap` (`None`: it was complete already).
    pub mcap_messages: Option<u64>,
    /// Steps of telemetry kept.
    pub steps: u64,
}

/// Cuts the file at `path` after its last whole line; one without a whole line (or without
/// its header's line: the recorder wrote nothing out) becomes `header` alone. Returns the
/// bytes cut. Reads only the file's tail.
///
/// # Errors
/// File errors.
pub fn truncate_to_whole_lines(path: &Path, header: &[u8]) -> Result<u64> {
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let len = f.metadata()?.len();
    // Back from the end a block at a time until a newline: a line is well under one block.
    let mut end = len;
    let mut keep = 0;
    while end > 0 {
        let start = end.saturating_sub(64 * 1024);
        let mut block = vec![0; (end - start) as usize];
        f.seek(SeekFrom::Start(start))?;
        f.read_exact(&mut block)?;
        let n = whole_lines_len(&block);
        if n > 0 {
            keep = start + n as u64;
            break;
        }
        end = start;
    }
    let header_whole = keep >= header.len() as u64;
    if !header_whole {
        keep = 0;
    }
    f.set_len(keep)
        .with_context(|| format!("truncating {}", path.display()))?;
    if !header_whole {
        f.seek(SeekFrom::Start(0))?;
        f.write_all(header)?;
    }
    Ok(len - keep)
}

/// Writes every message of the MCAP recording `bytes` up to its first damaged or missing
/// record (a file cut short: its writer was killed) into `out`, a new recording with its
/// summary and footer. Returns the messages written.
///
/// # Errors
/// `bytes` does not start as an MCAP file; write errors.
pub fn finalize_mcap<W: Write + Seek>(bytes: &[u8], out: W) -> Result<u64> {
    if !bytes.starts_with(mcap::MAGIC) {
        anyhow::bail!("not an MCAP recording (no magic)");
    }
    let mut writer = mcap::Writer::new(out)?;
    let mut n = 0;
    // The stream reports a truncated file after its last whole message: that error is the end.
    for m in mcap::MessageStream::new(bytes)?.map_while(Result::ok) {
        writer.write(&m)?;
        n += 1;
    }
    writer.finish()?;
    Ok(n)
}

/// Whether `bytes` is a complete MCAP recording (its summary readable through the footer).
pub fn mcap_complete(bytes: &[u8]) -> bool {
    matches!(mcap::Summary::read(bytes), Ok(Some(_)))
}

/// The statistics of what the files hold, by the recorder's own [`Accumulator`]: every step of
/// `telemetry` (grouped by step, in file order), the tracks of `tracks` scored against their
/// step's truth (a track whose step has no telemetry is not scored), every event of `events`
/// up to its first line that does not parse. Returns the summary and, when the last step of
/// `telemetry` lacks some agent's row, the byte offset of that step's first row (where the
/// file is cut: a step is whole or absent).
///
/// # Errors
/// A file that cannot be read; a telemetry row that does not parse.
pub fn summarize(
    telemetry: &Path,
    tracks: &Path,
    events: &Path,
    run: &str,
    outcome: &str,
    s: &Scenario,
) -> Result<(Summary, Option<u64>)> {
    let mut acc = Accumulator::new(s);
    let n = s.agents.len();
    // Truth per step (target x, y, t), for the tracks.
    let mut truth: Vec<[f64; 3]> = Vec::new();
    let mut step_rows: Vec<TelemetryRow> = Vec::with_capacity(n);
    let mut step_start = 0;
    let mut add = |rows: &[TelemetryRow], acc: &mut Accumulator| {
        let Some(r) = rows.first() else { return };
        let k = r.step as usize;
        if truth.len() <= k {
            truth.resize(k + 1, [f64::NAN; 3]);
        }
        truth[k] = [r.target[0], r.target[1], r.t];
        acc.add_step(rows);
    };
    let mut rd = telemetry::Reader::open(telemetry)?;
    for rec in rd.records() {
        let rec = rec?;
        let row = rec.row()?;
        if step_rows.first().is_some_and(|f| f.step != row.step) {
            add(&step_rows, &mut acc);
            step_rows.clear();
        }
        if step_rows.is_empty() {
            step_start = rec.byte();
        }
        step_rows.push(row);
    }
    let cut = if step_rows.len() == n {
        add(&step_rows, &mut acc);
        None
    } else {
        (!step_rows.is_empty()).then_some(step_start)
    };

    let mut tr = csv::Reader::from_path(tracks).with_context(|| format!("opening {}", tracks.display()))?;
    let col = |h: &csv::StringRecord, name: &str| h.iter().position(|c| c == name);
    let h = tr.headers()?.clone();
    if let (Some(ks), Some(ix), Some(iy)) = (col(&h, "step"), col(&h, "est_x"), col(&h, "est_y")) {
        for rec in tr.records().map_while(Result::ok) {
            let num = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok());
            let (Some(k), Some(x), Some(y)) = (rec.get(ks).and_then(|v| v.parse::<usize>().ok()), num(ix), num(iy))
            else {
                break;
            };
            if let Some(t) = truth.get(k).filter(|t| t[0].is_finite()) {
                acc.add_track([x, y], [t[0], t[1]], t[2]);
            }
        }
    }

    let mut ev = csv::Reader::from_path(events).with_context(|| format!("opening {}", events.display()))?;
    for rec in ev.records() {
        let Some(e) = rec.ok().and_then(|r| event_of(&r)) else {
            break;
        };
        acc.add_event(e);
    }
    Ok((acc.finish(run, outcome, s), cut))
}

/// An `events.csv` line ([`EVENTS_HEADER`]) read back.
fn event_of(r: &csv::StringRecord) -> Option<WorldEvent> {
    Some(WorldEvent {
        t: r.get(0)?.parse().ok()?,
        step: r.get(1)?.parse().ok()?,
        kind: report::event_kind_of(r.get(2)?)?,
        node: report::node_id_of(r.get(3)?)?,
        fault: match r.get(4)? {
            "" => u32::MAX,
            f => f.parse().ok()?,
        },
        detail: r.get(5)?.parse().ok()?,
    })
}

/// Completes the files of the run `run` in `dir`, whose recorder died (see the module doc),
/// and writes its `summary.json` with outcome [`OUTCOME`].
///
/// # Errors
/// File errors; a telemetry row that does not parse.
pub fn salvage(dir: &Path, run: &str, s: &Scenario) -> Result<Salvaged> {
    let mut fmt = RowFormatter::default();
    let tel = dir.join("telemetry.csv");
    let tracks = dir.join("track.csv");
    let events = dir.join("events.csv");
    let mut done = Salvaged {
        bytes_cut: truncate_to_whole_lines(&tel, fmt.header())?,
        ..Salvaged::default()
    };
    done.bytes_cut += truncate_to_whole_lines(&tracks, fmt.track_header())?;
    done.bytes_cut += truncate_to_whole_lines(&events, (EVENTS_HEADER.join(",") + "\n").as_bytes())?;
    let (summary, cut) = summarize(&tel, &tracks, &events, run, OUTCOME, s)?;
    if let Some(at) = cut {
        let f = OpenOptions::new().write(true).open(&tel)?;
        done.bytes_cut += f.metadata()?.len() - at;
        f.set_len(at)?;
    }
    done.steps = summary.steps;

    let mcap = dir.join("run.mcap");
    let bytes = std::fs::read(&mcap).unwrap_or_default();
    if !mcap_complete(&bytes) {
        let tmp = dir.join("run.mcap.tmp");
        let out = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let n = match finalize_mcap(&bytes, std::io::BufWriter::new(out)) {
            Ok(n) => n,
            // Not even its start reached the file: a recording with its channels and nothing
            // in them.
            Err(_) => {
                crate::mcap_log::McapLog::create_at(&tmp)?.finish()?;
                0
            }
        };
        std::fs::rename(&tmp, &mcap)?;
        done.mcap_messages = Some(n);
    }
    crate::recorder::write_summary(dir, &summary)?;
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_lines_end_at_the_last_newline() {
        assert_eq!(whole_lines_len(b""), 0);
        assert_eq!(whole_lines_len(b"a,b"), 0);
        assert_eq!(whole_lines_len(b"a,b\n"), 4);
        assert_eq!(whole_lines_len(b"a,b\n1,2\n3,"), 8);
        assert_eq!(whole_lines_len(b"\n\n"), 2);
    }

    /// A file cut in a line keeps its whole lines; one cut in its header, or empty, or
    /// missing, becomes its header; a whole file stays as it is. Lines longer than the tail
    /// block are found too.
    #[test]
    fn a_csv_is_cut_after_its_last_whole_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.csv");
        let h = b"a,b\n";
        for (before, after, cut) in [
            (&b"a,b\n1,2\n3,4\n"[..], &b"a,b\n1,2\n3,4\n"[..], 0),
            (b"a,b\n1,2\n3,", b"a,b\n1,2\n", 2),
            (b"a,b\n1,", b"a,b\n", 2),
            (b"a,", b"a,b\n", 2),
            (b"", b"a,b\n", 0),
        ] {
            std::fs::write(&p, before).unwrap();
            let removed = truncate_to_whole_lines(&p, h).unwrap();
            assert_eq!(
                std::fs::read(&p).unwrap(),
                after,
                "{:?}",
                String::from_utf8_lossy(before)
            );
            assert_eq!(removed, cut, "the bytes of the file removed");
        }
        std::fs::remove_file(&p).unwrap();
        truncate_to_whole_lines(&p, h).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), h);
        let long = [&b"a,b\n"[..], &vec![b'7'; 200_000], b"\n", &vec![b'8'; 100_000]].concat();
        std::fs::write(&p, &long).unwrap();
        truncate_to_whole_lines(&p, h).unwrap();
        assert_eq!(std::fs::read(&p).unwrap().len(), 4 + 200_001);
    }

    /// An MCAP recording cut anywhere (its writer killed) is rewritten as a complete one with
    /// the messages of its readable prefix, in order; a complete one is recognised as such.
    #[test]
    fn a_cut_mcap_is_rewritten_complete_with_its_readable_prefix() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("whole.mcap");
        let mut log = crate::mcap_log::McapLog::create_at(&path).unwrap();
        let s = standoff_protocol::scenario::load(standoff_protocol::scenario::embedded("paper").unwrap()).unwrap();
        log.write("/scenario", 0.0, &s).unwrap();
        // Several chunks (of about 1 MiB each), so that a cut keeps whole ones.
        for step in 0..20_000u64 {
            let tick = standoff_protocol::msg::Tick {
                step,
                t: step as f64,
                kind: 0,
                n_agents: 2,
                alive_mask: 3,
                contributor_mask: 3,
                sender: 0,
                reason: 0,
            };
            log.write("/tick", step as f64, &tick).unwrap();
        }
        log.finish().unwrap();
        let whole = std::fs::read(&path).unwrap();
        assert!(mcap_complete(&whole));
        let all: Vec<u32> = mcap::MessageStream::new(&whole)
            .unwrap()
            .map(|m| m.unwrap().sequence)
            .collect();
        assert_eq!(all.len(), 20_001);
        // The file as a killed writer leaves it: cut anywhere, without its summary and footer.
        let mut kept_before = usize::MAX;
        for cut in [whole.len() - 1, whole.len() * 2 / 3, whole.len() / 3, 100, 8] {
            let part = &whole[..cut];
            assert!(!mcap_complete(part));
            let mut out = std::io::Cursor::new(Vec::new());
            let n = finalize_mcap(part, &mut out).unwrap() as usize;
            let fixed = out.into_inner();
            assert!(mcap_complete(&fixed), "cut at {cut}");
            assert!(mcap::read::footer(&fixed).is_ok());
            let seq: Vec<u32> = mcap::MessageStream::new(&fixed)
                .unwrap()
                .map(|m| m.unwrap().sequence)
                .collect();
            assert_eq!(seq.len(), n);
            assert_eq!(seq[..], all[..n], "the prefix, in order");
            assert!(n <= kept_before, "a shorter file keeps no more");
            assert_eq!(n > 0, cut >= whole.len() / 3, "cut at {cut}: {n} messages kept");
            kept_before = n;
        }
        assert!(finalize_mcap(b"not an mcap", std::io::Cursor::new(Vec::new())).is_err());
    }

    fn paper(agents: usize) -> Scenario {
        let s = standoff_protocol::scenario::load(standoff_protocol::scenario::embedded("paper").unwrap()).unwrap();
        s.with_agent_count(agents)
    }

    /// Two robots circling a target that moves along x; agent 1 lost from step 120.
    fn rows(k: u64) -> Vec<TelemetryRow> {
        let t = k as f64;
        (0..2u32)
            .map(|i| {
                let th = 0.05 * t + f64::from(i) * 2.9;
                let target = [10.0 * t, 3.0, 10.0, 0.0];
                let p = 900.0 / (1.0 + t) + 40.0;
                TelemetryRow {
                    step: k,
                    t,
                    agent: i,
                    alive: u32::from(i == 0 || k < 120),
                    pose: [target[0] + 320.0 * th.cos(), target[1] + 310.0 * th.sin(), th],
                    u: [20.0, 0.01 * (0.3 * t).sin()],
                    target,
                    est: [target[0] + 5.0 * (0.1 * t).sin(), 3.0 - 4.0 * (0.2 * t).cos(), 9.5, 0.2],
                    cov: [
                        [p, 1.0, 0.0, 0.0],
                        [1.0, p, 0.0, 0.0],
                        [0.0, 0.0, 4.0, 0.0],
                        [0.0, 0.0, 0.0, 4.0],
                    ],
                    m: [[300.0 + p.sqrt(), 0.0], [0.0, 300.0 + p.sqrt()]],
                    phase: th.rem_euclid(std::f64::consts::TAU),
                    flags: 0,
                    rejected: i,
                    fused: 2,
                    _pad: 0,
                    team_step: k.saturating_sub(1),
                    team: [target[0], 3.0, 10.0, 0.0],
                    team_cov: [[p; 4]; 4],
                }
            })
            .collect()
    }

    fn track(k: u64) -> standoff_protocol::msg::Track {
        standoff_protocol::msg::Track {
            step: k,
            sender: standoff_protocol::msg::ESTIMATOR_ID,
            fused: 2,
            mean: [10.0 * k as f64 + 7.0, 1.0, 10.0, 0.0],
            cov: [
                [30.0, 0.0, 0.0, 0.0],
                [0.0, 30.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        }
    }

    /// Feeds `steps` steps to the recorder's own sink, with a track per step and two events.
    fn record(dir: &Path, s: &Scenario, steps: u64) -> Box<crate::recorder::Recording> {
        use crate::recorder::{Recording, Sink as _};
        let mut rec = Box::new(Recording::create(dir, s).unwrap());
        for k in 0..steps {
            rec.rows(&rows(k)).unwrap();
            rec.track(&track(k)).unwrap();
            if k == 120 {
                for (kind, fault) in [(standoff_protocol::msg::event_kind::AGENT_LOST, u32::MAX), (1, 0)] {
                    rec.event(&WorldEvent {
                        step: k,
                        t: k as f64,
                        kind,
                        node: 1,
                        fault,
                        detail: 4242,
                    })
                    .unwrap();
                }
            }
        }
        rec
    }

    fn json(s: &Summary) -> String {
        serde_json::to_string(s).unwrap()
    }

    /// The summary rebuilt from a run's files is the one the recorder computed from the
    /// messages (the same statistics, one home): same figures to the last digit, the same
    /// fates and events.
    #[test]
    fn the_files_summarize_to_the_recorders_own_summary() {
        use crate::recorder::Sink as _;
        let dir = tempfile::tempdir().unwrap();
        let s = paper(2);
        let rec = record(dir.path(), &s, 300);
        let run = standoff_protocol::service::RunId::new("salvagetest").unwrap();
        rec.finish(&run, "finished", &s).unwrap();
        let theirs = crate::recorder::read_summary(dir.path()).unwrap();
        assert_eq!(theirs.steps, 300);
        assert!(theirs.estimator_rms_position_error.is_finite() && theirs.agents[0].mean_dm.is_finite());
        let d = dir.path();
        let (ours, cut) = summarize(
            &d.join("telemetry.csv"),
            &d.join("track.csv"),
            &d.join("events.csv"),
            "salvagetest",
            "finished",
            &s,
        )
        .unwrap();
        assert_eq!(cut, None);
        assert_eq!(json(&ours), json(&theirs));
        assert_eq!(ours.agents[1].fate, "lost");
        assert!(ours.estimator_rms_position_error.is_finite());
    }

    /// A recorder killed mid-run (its buffers never written out): the launcher's salvage
    /// leaves whole lines and whole steps, a finalized `run.mcap`, and a summary of exactly
    /// what the files hold, with outcome `recorder_lost`; the figures and the report read it.
    #[test]
    fn a_killed_recorders_files_are_completed_and_summarized() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let s = paper(2);
        // Enough rows that some buffers went out, cut wherever they were.
        let rec = record(d, &s, 3000);
        std::mem::forget(rec);
        let tel = std::fs::read(d.join("telemetry.csv")).unwrap();
        assert!(!tel.is_empty(), "some rows reached the file");
        assert!(!mcap_complete(&std::fs::read(d.join("run.mcap")).unwrap()));
        // Cut it in the middle of a line, as a kill in the middle of a write would.
        std::fs::write(d.join("telemetry.csv"), &tel[..tel.len() - 100]).unwrap();
        let done = salvage(d, "killed", &s).unwrap();
        assert!(done.bytes_cut > 0);
        let tel = std::fs::read_to_string(d.join("telemetry.csv")).unwrap();
        assert!(tel.ends_with('\n'));
        let lines = tel.lines().count() as u64 - 1;
        assert_eq!(lines, 2 * done.steps, "whole steps only");
        for f in ["track.csv", "events.csv"] {
            let text = std::fs::read_to_string(d.join(f)).unwrap();
            assert!(text.ends_with('\n'), "{f}");
        }
        let mcap = std::fs::read(d.join("run.mcap")).unwrap();
        assert!(mcap_complete(&mcap));
        assert!(done.mcap_messages.is_some_and(|n| n > 0));
        let sum = crate::recorder::read_summary(d).unwrap();
        assert_eq!(sum.outcome, OUTCOME);
        assert_eq!(sum.steps, done.steps);
        assert!(sum.steps > 0 && sum.steps < 3000);
        // Events reach the file at once: both are in the summary.
        assert_eq!(sum.events.len(), 2);
        assert_eq!(sum.agents[1].fate, "lost");
        assert!(crate::report::table(&sum, f64::NAN).contains("recorder_lost"));
        // A second salvage changes nothing.
        let again = salvage(d, "killed", &s).unwrap();
        assert_eq!((again.bytes_cut, again.mcap_messages), (0, None));
        assert_eq!(json(&crate::recorder::read_summary(d).unwrap()), json(&sum));
    }

    /// A recorder killed before anything reached its files leaves files with their headers, an
    /// empty but complete recording and a summary of no steps.
    #[test]
    fn a_recorder_killed_before_writing_leaves_headers_and_an_empty_summary() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let s = paper(2);
        std::mem::forget(record(d, &s, 3));
        let done = salvage(d, "early", &s).unwrap();
        assert_eq!(done.steps, 0);
        assert_eq!(done.mcap_messages, Some(0));
        assert!(mcap_complete(&std::fs::read(d.join("run.mcap")).unwrap()));
        let tel = std::fs::read_to_string(d.join("telemetry.csv")).unwrap();
        assert_eq!(tel.lines().count(), 1);
        assert_eq!(crate::recorder::read_summary(d).unwrap().steps, 0);
    }
}
