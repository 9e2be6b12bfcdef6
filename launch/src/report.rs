//! Run statistics: accumulated row by row from the telemetry (the recorder's only state besides
//! its files), written as `summary.json`, printed as the final table.
//!
//! "Settled" statistics use the rows with `t >= SETTLE_T` (the paper's figures settle within
//! 100 s).

use serde::{Deserialize, Serialize};
use standoff_core::phase;
use standoff_protocol::msg::{TelemetryRow, WorldEvent, event_kind};
use standoff_protocol::scenario::{FaultAction, Scenario};

use std::path::Path;

use crate::telemetry::{row_dm, row_separation};

/// Start of the settled window, s.
pub const SETTLE_T: f64 = 100.0;
/// Format version of `summary.json`.
pub const SUMMARY_FORMAT: u32 = 1;

/// Reads a number that serde_json wrote as `null` for NaN (JSON has no NaN) back as NaN.
fn de_f64<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Per-agent statistics.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct AgentSummary {
    /// Agent id.
    pub id: u32,
    /// How the agent ended: `ok`; `lost` (its process died); `excluded` (alive but silent past
    /// the deadline); `restarted` or `rejoined` (back after a loss or an exclusion); `stopped`
    /// (a planned stop that nothing undid); `continued` (continued, not yet back).
    pub fate: String,
    /// Simulated time the agent was lost (first time), s.
    pub lost_at: Option<f64>,
    /// Simulated time it (last) rejoined, s.
    pub rejoined_at: Option<f64>,
    /// Minimum distance robot to true target over the run, m.
    #[serde(deserialize_with = "de_f64")]
    pub min_separation: f64,
    /// Simulated time inside the standoff distance, s.
    #[serde(deserialize_with = "de_f64")]
    pub time_inside_standoff: f64,
    /// Position error of the agent's estimate at the last step it answered, m.
    #[serde(deserialize_with = "de_f64")]
    pub final_position_error: f64,
    /// RMS position error over settled steps while alive, m.
    #[serde(deserialize_with = "de_f64")]
    pub rms_position_error: f64,
    /// RMS velocity error over settled steps while alive, m/s.
    #[serde(deserialize_with = "de_f64")]
    pub rms_velocity_error: f64,
    /// Mean Mahalanobis distance d_m to its own loiter pattern over settled steps.
    #[serde(deserialize_with = "de_f64")]
    pub mean_dm: f64,
    /// Largest |u2|, rad/s.
    #[serde(deserialize_with = "de_f64")]
    pub max_abs_u2: f64,
    /// Peer messages it rejected.
    pub rejected: u32,
    /// Steps it answered.
    pub steps_alive: u64,
}

/// One event in the summary.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EventSummary {
    /// Step.
    pub step: u64,
    /// Simulated time, s.
    #[serde(deserialize_with = "de_f64")]
    pub t: f64,
    /// Kind name.
    pub kind: String,
    /// Node (`agent:I`, `estimator`).
    pub node: String,
    /// Index into the scenario's faults, if planned.
    pub fault: Option<u32>,
}

/// The whole summary.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// [`SUMMARY_FORMAT`].
    pub format: u32,
    /// Run id.
    pub run: String,
    /// Why the run ended: `finished`, `terminated`, `no_agents`, `world_lost`,
    /// `recorder_lost` (the recorder died; the run stopped early and the launcher completed
    /// its files: [`crate::salvage`]).
    pub outcome: String,
    /// r_d of the loiter pattern (M carries the scale; erratum 4).
    #[serde(deserialize_with = "de_f64")]
    pub r_d: f64,
    /// Steps recorded.
    pub steps: u64,
    /// Per-agent statistics.
    pub agents: Vec<AgentSummary>,
    /// Phase-gap error at the last step, deg.
    #[serde(deserialize_with = "de_f64")]
    pub final_spacing_error_deg: f64,
    /// Mean phase-gap error over settled steps, deg.
    #[serde(deserialize_with = "de_f64")]
    pub mean_spacing_error_deg: f64,
    /// Estimator RMS position error over settled steps, m (NaN without estimator).
    #[serde(deserialize_with = "de_f64")]
    pub estimator_rms_position_error: f64,
    /// Everything the world noticed or did.
    pub events: Vec<EventSummary>,
    /// Headline: worst agent RMS position error, m.
    #[serde(deserialize_with = "de_f64")]
    pub position_rms: f64,
    /// Headline: worst agent RMS velocity error, m/s.
    #[serde(deserialize_with = "de_f64")]
    pub velocity_rms: f64,
    /// Headline: minimum separation over all agents, m.
    #[serde(deserialize_with = "de_f64")]
    pub min_separation: f64,
    /// Rows lost in transit (gaps in the step sequence the recorder saw).
    pub missing_steps: u64,
    /// `[comms] latency` of the run, steps: 1, one wake-up per step, the team track a period
    /// behind; 0, instant fusion.
    #[serde(default)]
    pub latency: u32,
    /// The scenario as run.
    pub scenario: Scenario,
}

#[derive(Debug, Clone, Default)]
struct Acc {
    min_sep: f64,
    inside: f64,
    final_err: f64,
    se_pos: f64,
    se_vel: f64,
    n_settled: u64,
    dm_sum: f64,
    n_dm: u64,
    max_u2: f64,
    rejected: u32,
    steps_alive: u64,
}

/// Accumulates statistics over telemetry rows, in step order.
#[derive(Debug, Clone)]
pub struct Accumulator {
    ts: f64,
    r_off: f64,
    agents: Vec<Acc>,
    spacing_sum: f64,
    spacing_n: u64,
    last_spacing: f64,
    est_se: f64,
    est_n: u64,
    steps: u64,
    last_step: Option<u64>,
    missing: u64,
    events: Vec<WorldEvent>,
}

impl Accumulator {
    /// An empty accumulator for a scenario.
    pub fn new(s: &Scenario) -> Self {
        Self {
            ts: s.ts,
            r_off: s.guidance.standoff,
            agents: (0..s.agents.len())
                .map(|_| Acc {
                    min_sep: f64::INFINITY,
                    final_err: f64::NAN,
                    ..Acc::default()
                })
                .collect(),
            spacing_sum: 0.0,
            spacing_n: 0,
            last_spacing: f64::NAN,
            est_se: 0.0,
            est_n: 0,
            steps: 0,
            last_step: None,
            missing: 0,
            events: Vec::new(),
        }
    }

    /// Adds the rows of one step (one row per agent).
    pub fn add_step(&mut self, rows: &[TelemetryRow]) {
        let Some(first) = rows.first() else { return };
        // Checked: a forged row of step 2^64 - 1 must not wrap the count (or panic).
        if let Some(gap) = self.last_step.and_then(|l| first.step.checked_sub(l)?.checked_sub(1)) {
            self.missing = self.missing.saturating_add(gap);
        }
        self.last_step = Some(first.step);
        self.steps += 1;
        let settled = first.t >= SETTLE_T;
        let mut phases = Vec::with_capacity(rows.len());
        for r in rows {
            let Some(a) = self.agents.get_mut(r.agent as usize) else {
                continue;
            };
            let sep = row_separation(r);
            // The robot physically exists whatever its agent's state: separation counts always.
            a.min_sep = a.min_sep.min(sep);
            if sep < self.r_off {
                a.inside += self.ts;
            }
            if r.alive == 0 {
                continue;
            }
            a.steps_alive += 1;
            a.max_u2 = a.max_u2.max(r.u[1].abs());
            a.rejected = a.rejected.max(r.rejected);
            let ep = (r.est[0] - r.target[0]).hypot(r.est[1] - r.target[1]);
            let ev = (r.est[2] - r.target[2]).hypot(r.est[3] - r.target[3]);
            if ep.is_finite() {
                a.final_err = ep;
            }
            if settled && ep.is_finite() && ev.is_finite() {
                a.se_pos += ep * ep;
                a.se_vel += ev * ev;
                a.n_settled += 1;
            }
            let dm = row_dm(r);
            if settled && dm.is_finite() {
                a.dm_sum += dm;
                a.n_dm += 1;
            }
            if r.phase.is_finite() {
                phases.push(r.phase);
            }
        }
        let e = phase::spacing_error(&phases);
        self.last_spacing = e;
        if settled && e.is_finite() {
            self.spacing_sum += e;
            self.spacing_n += 1;
        }
    }

    /// Adds an estimator track sample against the truth of its step.
    pub fn add_track(&mut self, est: [f64; 2], truth: [f64; 2], t: f64) {
        if t >= SETTLE_T {
            let e = (est[0] - truth[0]).hypot(est[1] - truth[1]);
            if e.is_finite() {
                self.est_se += e * e;
                self.est_n += 1;
            }
        }
    }

    /// Records a world event.
    pub fn add_event(&mut self, e: WorldEvent) {
        self.events.push(e);
    }

    /// The summary.
    pub fn finish(&self, run: &str, outcome: &str, s: &Scenario) -> Summary {
        let rms = |se: f64, n: u64| {
            if n > 0 { (se / n as f64).sqrt() } else { f64::NAN }
        };
        let mut agents: Vec<AgentSummary> = self
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| AgentSummary {
                id: i as u32,
                fate: "ok".into(),
                min_separation: a.min_sep,
                time_inside_standoff: a.inside,
                final_position_error: a.final_err,
                rms_position_error: rms(a.se_pos, a.n_settled),
                rms_velocity_error: rms(a.se_vel, a.n_settled),
                mean_dm: if a.n_dm > 0 { a.dm_sum / a.n_dm as f64 } else { f64::NAN },
                max_abs_u2: a.max_u2,
                rejected: a.rejected,
                steps_alive: a.steps_alive,
                ..AgentSummary::default()
            })
            .collect();
        for e in &self.events {
            let Some(a) = agents.get_mut(e.node as usize) else {
                continue;
            };
            match e.kind {
                event_kind::AGENT_LOST => {
                    a.fate = "lost".into();
                    a.lost_at.get_or_insert(e.t);
                }
                event_kind::AGENT_UNRESPONSIVE => {
                    a.fate = "excluded".into();
                    a.lost_at.get_or_insert(e.t);
                }
                // A planned stop takes the agent out without a death; if nothing follows (no
                // continue, no rejoin), that is how it ended.
                event_kind::FAULT_EXECUTED => match s.faults.get(e.fault as usize).map(|f| f.action) {
                    Some(FaultAction::Stop) => {
                        a.fate = "stopped".into();
                        a.lost_at.get_or_insert(e.t);
                    }
                    Some(FaultAction::Continue) if a.fate == "stopped" => a.fate = "continued".into(),
                    _ => {}
                },
                event_kind::AGENT_JOINED => {
                    a.fate = if a.fate == "lost" {
                        "restarted".into()
                    } else {
                        "rejoined".into()
                    };
                    a.rejoined_at = Some(e.t);
                }
                _ => {}
            }
        }
        let worst =
            |f: fn(&AgentSummary) -> f64| agents.iter().map(f).filter(|v| v.is_finite()).fold(f64::NAN, f64::max);
        let position_rms = worst(|a| a.rms_position_error);
        let velocity_rms = worst(|a| a.rms_velocity_error);
        let min_separation = agents.iter().map(|a| a.min_separation).fold(f64::INFINITY, f64::min);
        Summary {
            format: SUMMARY_FORMAT,
            run: run.into(),
            outcome: outcome.into(),
            r_d: 1.0,
            steps: self.steps,
            final_spacing_error_deg: self.last_spacing.to_degrees(),
            mean_spacing_error_deg: if self.spacing_n > 0 {
                (self.spacing_sum / self.spacing_n as f64).to_degrees()
            } else {
                f64::NAN
            },
            estimator_rms_position_error: rms(self.est_se, self.est_n),
            events: self.events.iter().map(event_summary).collect(),
            position_rms,
            velocity_rms,
            min_separation,
            missing_steps: self.missing,
            latency: s.comms.latency,
            agents: std::mem::take(&mut agents),
            scenario: s.clone(),
        }
    }
}

/// Every event kind with its name in `events.csv`, the summary and the table.
const EVENT_NAMES: [(u32, &str); 8] = [
    (event_kind::FAULT_EXECUTED, "fault_executed"),
    (event_kind::AGENT_LOST, "agent_lost"),
    (event_kind::AGENT_UNRESPONSIVE, "agent_unresponsive"),
    (event_kind::AGENT_JOINED, "agent_joined"),
    (event_kind::FAULT_FAILED, "fault_failed"),
    (event_kind::ESTIMATOR_LOST, "estimator_lost"),
    (event_kind::RECORDER_LOST, "recorder_lost"),
    (event_kind::IMPOSTOR, "impostor"),
];

/// A readable name of an event kind.
pub fn event_name(kind: u32) -> &'static str {
    EVENT_NAMES
        .iter()
        .find(|(k, _)| *k == kind)
        .map_or("unknown", |(_, n)| n)
}

/// The event kind called `name` ([`event_name`] read back), if it is one.
pub fn event_kind_of(name: &str) -> Option<u32> {
    EVENT_NAMES.iter().find(|(_, n)| *n == name).map(|(k, _)| *k)
}

/// A node id as text.
pub fn node_name(id: u32) -> String {
    match id {
        standoff_protocol::msg::ESTIMATOR_ID => "estimator".into(),
        standoff_protocol::msg::RECORDER_ID => "recorder".into(),
        i => format!("agent:{i}"),
    }
}

/// The node id a [`node_name`] names, if it names one.
pub fn node_id_of(name: &str) -> Option<u32> {
    match name {
        "estimator" => Some(standoff_protocol::msg::ESTIMATOR_ID),
        "recorder" => Some(standoff_protocol::msg::RECORDER_ID),
        _ => name.strip_prefix("agent:")?.parse().ok(),
    }
}

fn event_summary(e: &WorldEvent) -> EventSummary {
    EventSummary {
        step: e.step,
        t: e.t,
        kind: event_name(e.kind).into(),
        node: node_name(e.node),
        fault: (e.fault != u32::MAX).then_some(e.fault),
    }
}

/// The summary of a recorded run computed again from its files, as the recorder computed it
/// from the samples it received: `telemetry.csv` a step at a time, the estimator's tracks of
/// `track.csv` against the truth of their steps, the events of `events.csv`, each in file
/// order (the recorder's order). A recorder that wrote every sample it took in gives back its
/// own `summary.json` to the last digit (the files hold shortest round-trip digits).
///
/// # Errors
/// A missing or malformed file, row or field, named with the file and line.
pub fn summary_from_files(dir: &Path, run: &str, outcome: &str, s: &Scenario) -> anyhow::Result<Summary> {
    let (summary, cut) = crate::salvage::summarize(
        &dir.join("telemetry.csv"),
        &dir.join("track.csv"),
        &dir.join("events.csv"),
        run,
        outcome,
        s,
    )?;
    match cut {
        None => Ok(summary),
        Some(byte) => anyhow::bail!(
            "{}: its last step (from byte {byte}) lacks some agent's row",
            dir.join("telemetry.csv").display()
        ),
    }
}

/// `v` with `prec` decimals and its unit, or "n/a" when there is no value (a run shorter than
/// the settling time, no estimator): a table says so rather than printing NaN.
fn fixed(v: f64, prec: usize, unit: &str) -> String {
    if v.is_finite() {
        format!("{v:.prec$}{unit}")
    } else {
        "n/a".to_owned()
    }
}

/// The final table of `standoff run`.
pub fn table(s: &Summary, wall_s: f64) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "run {} ({}, latency {}): {} after {} steps{}",
        s.run,
        s.scenario.name,
        s.latency,
        s.outcome,
        s.steps,
        if wall_s.is_finite() {
            format!(", wall time {wall_s:.2} s")
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        out,
        "{:<8} {:<10} {:>10} {:>9} {:>10} {:>9} {:>9} {:>8}",
        "agent", "fate", "min sep m", "inside s", "final err", "rms pos", "rms vel", "mean dm"
    );
    for a in &s.agents {
        let _ = writeln!(
            out,
            "{:<8} {:<10} {:>10} {:>9} {:>10} {:>9} {:>9} {:>8}",
            format!("agent:{}", a.id),
            a.fate,
            fixed(a.min_separation, 1, ""),
            fixed(a.time_inside_standoff, 1, ""),
            fixed(a.final_position_error, 1, ""),
            fixed(a.rms_position_error, 1, ""),
            fixed(a.rms_velocity_error, 2, ""),
            fixed(a.mean_dm, 3, "")
        );
    }
    let _ = writeln!(
        out,
        "phase spacing error: final {}, mean after {SETTLE_T:.0} s {}; estimator rms pos {}",
        fixed(s.final_spacing_error_deg, 1, " deg"),
        fixed(s.mean_spacing_error_deg, 1, " deg"),
        fixed(s.estimator_rms_position_error, 1, " m")
    );
    for e in &s.events {
        let planned = e.fault.map_or(String::from("unplanned"), |f| format!("fault #{f}"));
        let _ = writeln!(out, "  t = {:>7.1} s  {:<20} {:<10} ({planned})", e.t, e.kind, e.node);
    }
    out
}

#[cfg(test)]
mod table_tests {
    use super::*;

    /// `events.csv` names kinds and nodes; the names read back as what was written.
    #[test]
    fn event_and_node_names_read_back() {
        for (k, n) in EVENT_NAMES {
            assert_eq!(event_name(k), n);
            assert_eq!(event_kind_of(n), Some(k));
        }
        assert_eq!(event_name(999), "unknown");
        assert_eq!(event_kind_of("unknown"), None);
        for id in [
            0,
            7,
            63,
            standoff_protocol::msg::ESTIMATOR_ID,
            standoff_protocol::msg::RECORDER_ID,
        ] {
            assert_eq!(node_id_of(&node_name(id)), Some(id));
        }
        assert_eq!(node_id_of("agent:x"), None);
        assert_eq!(node_id_of("world"), None);
    }

    #[test]
    fn a_missing_figure_reads_n_a_and_a_present_one_keeps_its_digits() {
        assert_eq!(fixed(f64::NAN, 1, " m"), "n/a");
        assert_eq!(fixed(f64::INFINITY, 2, ""), "n/a");
        assert_eq!(fixed(22.24, 1, " m"), "22.2 m");
        assert_eq!(format!("{:>10}", fixed(292.78, 1, "")), format!("{:>10.1}", 292.78));
    }
}

#[cfg(test)]
mod rederive_tests {
    use super::*;
    use crate::telemetry::RowFormatter;
    use standoff_protocol::msg::Track;
    use std::io::Write as _;

    fn row(step: u64, agent: u32, alive: bool) -> TelemetryRow {
        let t = step as f64;
        let a = f64::from(agent);
        let mut cov = [[0.0; 4]; 4];
        for (i, r) in cov.iter_mut().enumerate() {
            r[i] = 100.0 + a + t.sin();
        }
        TelemetryRow {
            step,
            t,
            agent,
            alive: u32::from(alive),
            pose: [300.0 * (t / 7.0 + a).cos(), 310.0 * (t / 7.0 + a).sin(), 0.3 * t],
            u: [20.0, 0.01 * (t - a)],
            target: [10.0 * t, 0.5, 10.0, 0.0],
            est: [10.0 * t + 3.0 * (t * a).sin(), 0.5 - a, 10.2, -0.1],
            cov,
            m: [[320.0 + a, 1.0], [1.0, 300.0]],
            phase: (t * 0.1 + a * 2.0) % std::f64::consts::TAU,
            flags: 0,
            rejected: (step / 50) as u32,
            fused: 2,
            _pad: 0,
            team_step: step.saturating_sub(1),
            team: [f64::NAN; 4],
            team_cov: [[f64::NAN; 4]; 4],
        }
    }

    /// The summary computed again from the files a recorder wrote is the one it computed from
    /// the samples, to the last digit, fates included; a truncated telemetry file is not.
    #[test]
    fn the_files_give_back_the_recorders_summary() {
        let s = standoff_protocol::scenario::load(standoff_protocol::scenario::embedded("paper").unwrap())
            .unwrap()
            .with_agent_count(3);
        let dir = tempfile::tempdir().unwrap();
        let mut acc = Accumulator::new(&s);
        let mut fmt = RowFormatter::default();
        let mut tele = fmt.header().to_vec();
        let mut tracks = fmt.track_header().to_vec();
        for k in 0..150u64 {
            let rows: Vec<TelemetryRow> = (0..3).map(|i| row(k, i, !(i == 2 && (40..90).contains(&k)))).collect();
            for r in &rows {
                tele.extend_from_slice(fmt.format(r));
            }
            acc.add_step(&rows);
            if k > 0 {
                let tr = Track {
                    step: k - 1,
                    sender: standoff_protocol::msg::ESTIMATOR_ID,
                    fused: 3,
                    mean: [10.0 * (k - 1) as f64 + 1.5, 0.25, 10.0, 0.0],
                    cov: [[0.0; 4]; 4],
                };
                let truth = row(k - 1, 0, true);
                acc.add_track([tr.mean[0], tr.mean[1]], [truth.target[0], truth.target[1]], truth.t);
                tracks.extend_from_slice(fmt.format_track(truth.t, &tr));
            }
        }
        let events = [
            (40, event_kind::AGENT_LOST, 2, u32::MAX),
            (90, event_kind::AGENT_JOINED, 2, u32::MAX),
        ];
        let mut ev = csv::Writer::from_writer(Vec::new());
        ev.write_record(["t", "step", "kind", "node", "fault", "detail"])
            .unwrap();
        for (k, kind, node, fault) in events {
            let e = WorldEvent {
                step: k,
                t: k as f64,
                kind,
                node,
                fault,
                detail: 7,
            };
            acc.add_event(e);
            ev.write_record([
                e.t.to_string(),
                k.to_string(),
                event_name(kind).into(),
                node_name(node),
                String::new(),
                "7".into(),
            ])
            .unwrap();
        }
        std::fs::write(dir.path().join("telemetry.csv"), &tele).unwrap();
        std::fs::write(dir.path().join("track.csv"), &tracks).unwrap();
        std::fs::write(dir.path().join("events.csv"), ev.into_inner().unwrap()).unwrap();
        let json = |s: &Summary| serde_json::to_string(s).unwrap();
        let recorded = acc.finish("r", "finished", &s);
        let again = summary_from_files(dir.path(), "r", "finished", &s).unwrap();
        assert_eq!(json(&again), json(&recorded));
        assert_eq!(again.agents[2].fate, "restarted");
        assert!(recorded.estimator_rms_position_error.is_finite() && recorded.mean_spacing_error_deg.is_finite());

        // A step missing from the files (its rows, its track) shows.
        let without = |text: &[u8], name: &str, from: usize, n: usize| {
            let lines: Vec<&str> = std::str::from_utf8(text).unwrap().lines().collect();
            let mut f = std::fs::File::create(dir.path().join(name)).unwrap();
            for l in lines.iter().take(from).chain(lines.iter().skip(from + n)) {
                writeln!(f, "{l}").unwrap();
            }
        };
        without(&tele, "telemetry.csv", 1 + 3 * 33, 3);
        without(&tracks, "track.csv", 1 + 33, 1);
        let short = summary_from_files(dir.path(), "r", "finished", &s).unwrap();
        assert_eq!((short.steps, short.missing_steps), (149, 1));
        assert_ne!(json(&short), json(&recorded));
    }
}
