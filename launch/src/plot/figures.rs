//! The figures of one run, built from its telemetry and summary (see `docs/figures.md`).
//!
//! Every per-agent quantity is drawn in `series_color(agent id)`; rows with `alive = 0`, a
//! non-finite value or a gap in the step sequence break that agent's line. Reference lines
//! (limits, the standoff distance, the desired phase spacing) are black or grey and dashed.
//! Agents and steps are visited in sorted order, so the figures are a pure function of the files.

use std::collections::BTreeMap;
use std::f64::consts::TAU;

use plotters::style::{BLACK, Color, RGBAColor, RGBColor};
use standoff_core::nalgebra::Vector2;
use standoff_core::phase::{desired_spacing, ring_gaps};

use super::chart::{Figure, LegendAt, Line, Marker, Panel, Shape, Stroke, series_color};
use super::data::{Row, Telemetry};
use crate::report::Summary;

/// The ellipses of Fig. 1 are drawn at this many instants, evenly spread over the run.
const ELLIPSE_INSTANTS: usize = 5;
/// Points on each drawn ellipse.
const ELLIPSE_POINTS: usize = 121;
/// Bounds in the estimation figure are +-`N_SIGMA_BOUND` standard deviations.
const N_SIGMA_BOUND: f64 = 3.0;
/// With more agents than this, per-agent legend entries are left out (colours still match).
const MAX_LEGEND_AGENTS: usize = 8;

fn agent_color(id: u32) -> RGBAColor {
    series_color(id as usize).to_rgba()
}

fn grey(v: u8) -> RGBAColor {
    RGBColor(v, v, v).to_rgba()
}

fn label(show: bool, text: String) -> Option<String> {
    show.then_some(text)
}

/// `(t, f(row))` for one agent's rows, with a NaN break wherever the agent is dead, the value is
/// not finite, or steps are missing.
fn series(rows: &[Row], f: impl Fn(&Row) -> f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(rows.len() + 8);
    let mut prev: Option<u64> = None;
    for r in rows {
        if prev.is_some_and(|p| r.step > p + 1) {
            out.push((f64::NAN, f64::NAN));
        }
        prev = Some(r.step);
        let v = if r.alive { f(r) } else { f64::NAN };
        out.push((r.t, v));
    }
    out
}

/// Inserts a break wherever consecutive values jump by more than `max_jump` (angles wrapping).
fn break_jumps(points: Vec<(f64, f64)>, max_jump: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len());
    let mut last: Option<f64> = None;
    for (t, v) in points {
        if let Some(l) = last
            && v.is_finite()
            && (v - l).abs() > max_jump
        {
            out.push((f64::NAN, f64::NAN));
        }
        last = v.is_finite().then_some(v);
        out.push((t, v));
    }
    out
}

/// Drops the interior of runs of equal values (a step function as few vertices), so dashed
/// reference series keep an even dash pattern and small files.
fn compress_runs(points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(points.len());
    for (i, &p) in points.iter().enumerate() {
        let same_as_prev = i > 0 && points[i - 1].1 == p.1;
        let same_as_next = points.get(i + 1).is_some_and(|n| n.1 == p.1);
        if !(same_as_prev && same_as_next) {
            out.push(p);
        }
    }
    out
}

/// Vertical lines at the run's events (agent lost, fault executed, ...), in the agent's colour
/// when the event names one.
fn add_events(panel: &mut Panel, s: &Summary) {
    for e in &s.events {
        let color = e
            .node
            .strip_prefix("agent:")
            .and_then(|i| i.parse::<u32>().ok())
            .map_or(grey(90), agent_color);
        panel.vline(None, e.t, color, Stroke::Dotted);
    }
}

fn legend_for(n_agents: usize, at: LegendAt) -> LegendAt {
    if n_agents > MAX_LEGEND_AGENTS { LegendAt::None } else { at }
}

/// All figures of the run, with their file stems.
pub(crate) fn all(tel: &Telemetry, s: &Summary) -> Vec<(&'static str, Figure)> {
    vec![
        ("fig_paths", paths(tel, s)),
        ("fig_standoff", standoff(tel, s)),
        ("fig_commands", commands(tel, s)),
        ("fig_estimation", estimation(tel, s)),
        ("fig_phase", phase(tel, s)),
    ]
}

/// Fig. 3-4: paths, and the loiter ellipses at a few instants around each agent's estimate.
fn paths(tel: &Telemetry, s: &Summary) -> Figure {
    let n = tel.agents.len();
    let show = n <= MAX_LEGEND_AGENTS;
    let mut panel = Panel::new("", "x (m)", "y (m)");
    panel.equal_aspect = true;
    panel.legend = LegendAt::UpperRight;

    // Truth: one target for everyone; take it from the first agent that reports each step.
    let mut truth: BTreeMap<u64, (f64, f64, f64)> = BTreeMap::new();
    for rows in tel.agents.values() {
        for r in rows {
            truth.entry(r.step).or_insert((r.t, r.target[0], r.target[1]));
        }
    }
    let mut target_pts = Vec::with_capacity(truth.len());
    let mut prev: Option<u64> = None;
    for (&step, &(_, x, y)) in &truth {
        if prev.is_some_and(|p| step > p + 1) {
            target_pts.push((f64::NAN, f64::NAN));
        }
        prev = Some(step);
        target_pts.push((x, y));
    }
    panel
        .lines
        .push(Line::new(Some("target (truth)".into()), BLACK.to_rgba(), Stroke::Solid, 2, target_pts));

    for (&id, rows) in &tel.agents {
        let mut pts = Vec::with_capacity(rows.len());
        let mut prev: Option<u64> = None;
        for r in rows {
            if prev.is_some_and(|p| r.step > p + 1) || !r.alive {
                pts.push((f64::NAN, f64::NAN));
            }
            prev = Some(r.step);
            if r.alive {
                pts.push((r.x, r.y));
            }
        }
        panel.lines.push(Line::new(
            label(show, format!("agent {id}")),
            agent_color(id),
            Stroke::Solid,
            2,
            pts,
        ));
    }

    // Instants evenly spread over the recorded steps.
    let steps: Vec<u64> = truth.keys().copied().collect();
    let mut instants: Vec<u64> = Vec::new();
    if !steps.is_empty() {
        let k = ELLIPSE_INSTANTS.min(steps.len());
        for i in 0..k {
            let j = if k == 1 { 0 } else { i * (steps.len() - 1) / (k - 1) };
            if instants.last() != Some(&steps[j]) {
                instants.push(steps[j]);
            }
        }
    }
    let r_d = if s.r_d.is_finite() { s.r_d } else { 1.0 };
    let mut times = Vec::new();
    for &step in &instants {
        if let Some(&(t, tx, ty)) = truth.get(&step) {
            times.push(format!("{t:.0}"));
            panel.markers.push(Marker {
                at: (tx, ty),
                color: BLACK.to_rgba(),
                shape: Shape::Square,
                text: Some(format!("t = {t:.0} s")),
            });
        }
        for (&id, rows) in &tel.agents {
            let Ok(i) = rows.binary_search_by_key(&step, |r| r.step) else {
                continue;
            };
            let r = &rows[i];
            if !r.alive {
                continue;
            }
            let m = r.m_matrix();
            let c = Vector2::new(r.est[0], r.est[1]);
            if !(m.iter().all(|v| v.is_finite()) && c.x.is_finite() && c.y.is_finite()) {
                continue;
            }
            let pts: Vec<(f64, f64)> = (0..ELLIPSE_POINTS)
                .map(|k| {
                    let th = TAU * k as f64 / (ELLIPSE_POINTS - 1) as f64;
                    let p = c + m * Vector2::new(th.cos(), th.sin()) * r_d;
                    (p.x, p.y)
                })
                .collect();
            let first = step == instants[0];
            panel.lines.push(Line::new(
                label(show && first, format!("agent {id} loiter pattern")),
                agent_color(id).mix(0.8),
                Stroke::Dashed,
                1,
                pts,
            ));
            panel.markers.push(Marker {
                at: (r.x, r.y),
                color: agent_color(id),
                shape: Shape::Circle,
                text: None,
            });
            panel.markers.push(Marker {
                at: (c.x, c.y),
                color: agent_color(id),
                shape: Shape::Cross,
                text: None,
            });
        }
    }
    Figure {
        title: format!(
            "Paths (truth) and loiter patterns around each agent's estimate (x) at t = {} s",
            times.join(", ")
        ),
        size: (1400, 1000),
        grid: (1, 1),
        panels: vec![panel],
    }
}

/// Fig. 6: d_m (a) and the true separation with r_off (b).
fn standoff(tel: &Telemetry, s: &Summary) -> Figure {
    let n = tel.agents.len();
    let show = n <= MAX_LEGEND_AGENTS;
    let mut a = Panel::new(
        "(a) Mahalanobis distance to the loiter pattern, d_m = x_r' (M M')^-1 x_r - r_d^2",
        "time (s)",
        "d_m",
    );
    let mut b = Panel::new("(b) Separation robot - true target", "time (s)", "separation (m)");
    a.legend = legend_for(n, LegendAt::UpperRight);
    b.legend = legend_for(n, LegendAt::UpperRight);
    a.hline(Some("on the pattern (d_m = 0)".into()), 0.0, grey(0), Stroke::Dashed);
    let r_off = s.scenario.guidance.standoff;
    b.hline(Some(format!("standoff r_off = {r_off} m")), r_off, grey(0), Stroke::Dashed);
    for (&id, rows) in &tel.agents {
        let c = agent_color(id);
        a.lines
            .push(Line::new(label(show, format!("agent {id}")), c, Stroke::Solid, 2, series(rows, |r| r.d_m)));
        b.lines.push(Line::new(
            label(show, format!("agent {id}")),
            c,
            Stroke::Solid,
            2,
            series(rows, |r| r.separation),
        ));
    }
    add_events(&mut a, s);
    add_events(&mut b, s);
    Figure {
        title: "Lyapunov function and standoff distance".into(),
        size: (1200, 1000),
        grid: (2, 1),
        panels: vec![a, b],
    }
}

/// The distinct values of `f` over the scenario's agents, sorted.
fn distinct(s: &Summary, f: impl Fn(&standoff_protocol::scenario::AgentSpec) -> f64) -> Vec<f64> {
    let mut v: Vec<f64> = s.scenario.agents.iter().map(f).filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// Fig. 7: turn-rate (a) and speed (b) commands with their limits.
fn commands(tel: &Telemetry, s: &Summary) -> Figure {
    let n = tel.agents.len();
    let show = n <= MAX_LEGEND_AGENTS;
    let mut a = Panel::new("(a) Turn-rate command u2", "time (s)", "u2 (rad/s)");
    let mut b = Panel::new("(b) Speed command u1", "time (s)", "u1 (m/s)");
    a.legend = legend_for(n, LegendAt::UpperRight);
    b.legend = legend_for(n, LegendAt::UpperRight);
    for w in distinct(s, |a| a.omega_max) {
        a.hline(Some(format!("+-omega_max = {w} rad/s")), w, grey(0), Stroke::Dashed);
        a.hline(None, -w, grey(0), Stroke::Dashed);
    }
    for v in distinct(s, |a| a.v_max) {
        b.hline(Some(format!("v_max = {v} m/s")), v, grey(0), Stroke::Dashed);
    }
    for v in distinct(s, |a| a.v_min) {
        b.hline(Some(format!("v_min = {v} m/s")), v, grey(0), Stroke::Dashed);
    }
    for v in distinct(s, |a| a.v0) {
        b.hline(Some(format!("v0 = {v} m/s")), v, grey(150), Stroke::Dotted);
    }
    for (&id, rows) in &tel.agents {
        let c = agent_color(id);
        a.lines
            .push(Line::new(label(show, format!("agent {id}")), c, Stroke::Solid, 1, series(rows, |r| r.u2)));
        b.lines
            .push(Line::new(label(show, format!("agent {id}")), c, Stroke::Solid, 1, series(rows, |r| r.u1)));
    }
    add_events(&mut a, s);
    add_events(&mut b, s);
    Figure {
        title: "Turn-rate and speed commands".into(),
        size: (1200, 1000),
        grid: (2, 1),
        panels: vec![a, b],
    }
}

/// Fig. 8: estimate errors (estimate - truth) with +-3 sigma bounds, per agent.
fn estimation(tel: &Telemetry, s: &Summary) -> Figure {
    let n = tel.agents.len();
    let show = n <= MAX_LEGEND_AGENTS;
    // (title, unit, state index, variance)
    type Var = fn(&Row) -> f64;
    let specs: [(&str, &str, usize, Var); 4] = [
        ("(a) x position error", "m", 0, |r| r.p_xx),
        ("(b) y position error", "m", 1, |r| r.p_yy),
        ("(c) x velocity error", "m/s", 2, |r| r.p_vxvx),
        ("(d) y velocity error", "m/s", 3, |r| r.p_vyvy),
    ];
    let mut panels = Vec::new();
    for (title, unit, k, var) in specs {
        let mut p = Panel::new(title, "time (s)", &format!("error ({unit})"));
        p.legend = legend_for(n, LegendAt::UpperRight);
        p.hline(None, 0.0, grey(150), Stroke::Solid);
        for (&id, rows) in &tel.agents {
            let c = agent_color(id);
            p.lines.push(Line::new(
                label(show, format!("agent {id}")),
                c,
                Stroke::Solid,
                2,
                series(rows, |r| r.est[k] - r.target[k]),
            ));
            let sig = |r: &Row| N_SIGMA_BOUND * var(r).sqrt();
            p.lines.push(Line::new(
                label(show, format!("agent {id} +-3 sigma")),
                c.mix(0.7),
                Stroke::Dashed,
                1,
                series(rows, sig),
            ));
            p.lines
                .push(Line::new(None, c.mix(0.7), Stroke::Dashed, 1, series(rows, |r| -sig(r))));
        }
        add_events(&mut p, s);
        panels.push(p);
    }
    Figure {
        title: "Estimator performance: estimate - truth, with +-3 sigma bounds".into(),
        size: (1400, 1000),
        grid: (2, 2),
        panels,
    }
}

/// Phase gaps: for every agent, the gap to the next robot ahead in phase, with the desired
/// spacing for the number of robots alive; with fewer than two robots, the phase itself.
fn phase(tel: &Telemetry, s: &Summary) -> Figure {
    let n = tel.agents.len();
    let show = n <= MAX_LEGEND_AGENTS;
    // Per step: the live agents' phases, by id.
    let mut by_step: BTreeMap<u64, (f64, Vec<(u32, f64)>)> = BTreeMap::new();
    for (&id, rows) in &tel.agents {
        for r in rows {
            let e = by_step.entry(r.step).or_insert((r.t, Vec::new()));
            if r.alive && r.phase.is_finite() {
                e.1.push((id, r.phase));
            }
        }
    }
    let max_alive = by_step.values().map(|(_, v)| v.len()).max().unwrap_or(0);
    let mut p;
    if max_alive < 2 {
        p = Panel::new("Phase angle (fewer than two robots: no gaps)", "time (s)", "phase (deg)");
        p.y_range = Some((0.0, 360.0));
        for (&id, rows) in &tel.agents {
            let pts = break_jumps(series(rows, |r| r.phase.to_degrees()), 180.0);
            p.lines
                .push(Line::new(label(show, format!("agent {id}")), agent_color(id), Stroke::Solid, 2, pts));
        }
    } else {
        p = Panel::new(
            "Gap from each robot to the next one ahead in phase",
            "time (s)",
            "phase gap (deg)",
        );
        p.y_range = Some((0.0, 360.0));
        let mut gaps: BTreeMap<u32, Vec<(f64, f64)>> = tel.agents.keys().map(|&id| (id, Vec::new())).collect();
        let mut desired = Vec::with_capacity(by_step.len());
        let mut complement = Vec::with_capacity(by_step.len());
        for (t, live) in by_step.values() {
            let k = live.len();
            let d = if k >= 2 { desired_spacing(k).to_degrees() } else { f64::NAN };
            desired.push((*t, d));
            complement.push((*t, if k == 2 { 360.0 - d } else { f64::NAN }));
            for (&id, pts) in gaps.iter_mut() {
                let own = live.iter().find(|(a, _)| *a == id).map(|&(_, ph)| ph);
                let g = match own {
                    Some(own) if k >= 2 => {
                        let peers: Vec<f64> = live.iter().filter(|(a, _)| *a != id).map(|&(_, ph)| ph).collect();
                        ring_gaps(own, &peers).map_or(f64::NAN, |(ahead, _)| ahead.to_degrees())
                    }
                    _ => f64::NAN,
                };
                pts.push((*t, g));
            }
        }
        let k_text = if by_step.values().all(|(_, v)| v.len() == 2 || v.len() < 2) {
            "desired 90 deg".to_string()
        } else {
            "desired 360/N deg".to_string()
        };
        p.lines
            .push(Line::new(Some(k_text), grey(0), Stroke::Dashed, 1, compress_runs(desired)));
        if complement.iter().any(|c| c.1.is_finite()) {
            p.lines.push(Line::new(
                Some("360 - 90 deg (the leader's gap)".into()),
                grey(120),
                Stroke::Dotted,
                1,
                compress_runs(complement),
            ));
        }
        for (id, pts) in gaps {
            p.lines.push(Line::new(
                label(show, format!("gap ahead of agent {id}")),
                agent_color(id),
                Stroke::Solid,
                2,
                break_jumps(pts, 180.0),
            ));
        }
    }
    p.legend = legend_for(n, LegendAt::UpperRight);
    add_events(&mut p, s);
    Figure {
        title: "Phase coordination".into(),
        size: (1200, 650),
        grid: (1, 1),
        panels: vec![p],
    }
}
