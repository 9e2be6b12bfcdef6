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

/// The paths figure draws the loiter patterns at this many instants, evenly spread over the run.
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

/// A short name of an event kind for a note on the time axis.
fn short_kind(kind: &str) -> &str {
    match kind {
        "fault_executed" => "fault",
        "agent_lost" | "estimator_lost" => "lost",
        "agent_unresponsive" => "unresponsive",
        "agent_joined" => "joined",
        "fault_failed" => "fault failed",
        other => other,
    }
}

/// Vertical dotted lines at the run's events (agent lost, fault executed, ...), one per time and
/// node, in the agent's colour when the event names one, with the events' names at the top.
fn add_events(panel: &mut Panel, s: &Summary) {
    // (t bits for ordering, node) -> kinds; t is finite and >= 0, so its bits sort like t.
    let mut groups: BTreeMap<(u64, String), Vec<&str>> = BTreeMap::new();
    for e in s.events.iter().filter(|e| e.t.is_finite()) {
        let kinds = groups.entry((e.t.max(0.0).to_bits(), e.node.clone())).or_default();
        let k = short_kind(&e.kind);
        if !kinds.contains(&k) {
            kinds.push(k);
        }
    }
    for ((t, node), kinds) in groups {
        let color = node
            .strip_prefix("agent:")
            .and_then(|i| i.parse::<u32>().ok())
            .map_or(grey(90), agent_color);
        panel.vline(f64::from_bits(t), color, Some(format!("{node} {}", kinds.join(", "))));
    }
}

fn legend_for(n_agents: usize, at: LegendAt) -> LegendAt {
    if n_agents > MAX_LEGEND_AGENTS {
        LegendAt::None
    } else {
        at
    }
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
    panel.legend = LegendAt::Auto;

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
    panel.lines.push(Line::new(
        Some("target (truth)".into()),
        BLACK.to_rgba(),
        Stroke::Solid,
        2,
        target_pts,
    ));

    let last_step = truth.keys().next_back().copied().unwrap_or(0);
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
        // Where the agent stopped answering: its last alive row before a dead row, a gap in
        // the steps, or the end of its rows before the end of the run.
        for (i, r) in rows.iter().enumerate() {
            let ends = match rows.get(i + 1) {
                Some(next) => !next.alive || next.step > r.step + 1,
                None => r.step < last_step,
            };
            if r.alive && ends {
                panel.markers.push(Marker {
                    at: (r.x, r.y),
                    color: agent_color(id),
                    shape: Shape::Triangle,
                    text: Some(format!("agent {id} lost, t = {:.0} s", r.t)),
                });
            }
        }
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
    let mut patterns_labelled = false;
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
            let first = !patterns_labelled;
            patterns_labelled = true;
            panel.lines.push(Line::new(
                label(first, "loiter patterns (dashed, agent colour)".into()),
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
    thin_time_labels(&mut panel);
    Figure {
        title: format!(
            "Paths (truth) and loiter patterns around each agent's estimate (x) at t = {} s",
            times.join(", ")
        ),
        size: (PATHS_WIDTH, paths_height(&panel)),
        grid: (1, 1),
        panels: vec![panel],
    }
}

/// Width of the paths figure, px; its height follows the data's aspect ratio.
const PATHS_WIDTH: u32 = 1400;

/// The extent of everything finite in `panel`: `(x0, x1, y0, y1)`.
fn extent(panel: &Panel) -> Option<(f64, f64, f64, f64)> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let pts = panel
        .lines
        .iter()
        .flat_map(|l| l.points.iter())
        .chain(panel.markers.iter().map(|m| &m.at));
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
    }
    (x1 > x0 && y1 > y0).then_some((x0, x1, y0, y1))
}

/// A height that makes the equal-aspect plot fill the figure: the data's aspect ratio times the
/// plotting width, plus title and axis room, within 600-1400 px.
fn paths_height(panel: &Panel) -> u32 {
    let Some((x0, x1, y0, y1)) = extent(panel) else {
        return 1000;
    };
    let plot_w = f64::from(PATHS_WIDTH - 100);
    let h = plot_w * (y1 - y0) / (x1 - x0) + 130.0;
    h.clamp(600.0, 1400.0).round() as u32
}

/// Drops the time labels of target markers that would overlap the previous label (a slow or
/// stationary target).
fn thin_time_labels(panel: &mut Panel) {
    let Some((x0, x1, y0, y1)) = extent(panel) else {
        return;
    };
    let min_dist = 0.06 * (x1 - x0).max(y1 - y0);
    let mut last: Option<(f64, f64)> = None;
    for m in panel.markers.iter_mut().filter(|m| m.shape == Shape::Square) {
        if last.is_some_and(|(lx, ly)| (m.at.0 - lx).hypot(m.at.1 - ly) < min_dist) {
            m.text = None;
        } else {
            last = Some(m.at);
        }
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
    a.legend = legend_for(n, LegendAt::Auto);
    b.legend = legend_for(n, LegendAt::Auto);
    a.hline(Some("on the pattern (d_m = 0)".into()), 0.0, grey(0), Stroke::Dashed);
    let r_off = s.scenario.guidance.standoff;
    b.hline(
        Some(format!("standoff r_off = {r_off} m")),
        r_off,
        grey(0),
        Stroke::Dashed,
    );
    for (&id, rows) in &tel.agents {
        let c = agent_color(id);
        a.lines.push(Line::new(
            label(show, format!("agent {id}")),
            c,
            Stroke::Solid,
            2,
            series(rows, |r| r.d_m),
        ));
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
    a.legend = legend_for(n, LegendAt::Auto);
    b.legend = legend_for(n, LegendAt::Auto);
    for w in distinct(s, |a| a.omega_max) {
        a.hline(Some(format!("±ω_max = {w} rad/s")), w, grey(0), Stroke::Dashed);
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
        a.lines.push(Line::new(
            label(show, format!("agent {id}")),
            c,
            Stroke::Solid,
            1,
            series(rows, |r| r.u2),
        ));
        b.lines.push(Line::new(
            label(show, format!("agent {id}")),
            c,
            Stroke::Solid,
            1,
            series(rows, |r| r.u1),
        ));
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

/// Whether agent `a`'s estimate equals `b`'s at every step where `b` is alive (with track
/// exchange every agent holds the fused track, and drawing it N times would hide all but one).
fn covers(a: &[Row], b: &[Row]) -> bool {
    b.iter().filter(|r| r.alive).all(|rb| {
        a.binary_search_by_key(&rb.step, |r| r.step).is_ok_and(|i| {
            let ra = &a[i];
            ra.alive
                && ra.est == rb.est
                && ra.target == rb.target
                && [ra.p_xx, ra.p_yy, ra.p_vxvx, ra.p_vyvy] == [rb.p_xx, rb.p_yy, rb.p_vxvx, rb.p_vyvy]
        })
    })
}

/// Agents grouped by identical estimates: `(drawn agent, the agents it stands for)`, by id.
fn estimate_groups(tel: &Telemetry) -> Vec<(u32, Vec<u32>)> {
    let mut groups: Vec<(u32, Vec<u32>)> = Vec::new();
    for (&id, rows) in &tel.agents {
        let leader = groups
            .iter_mut()
            .find(|(lead, _)| tel.agents.get(lead).is_some_and(|lr| covers(lr, rows)));
        match leader {
            Some((_, members)) => members.push(id),
            None => groups.push((id, vec![id])),
        }
    }
    groups
}

fn group_label(members: &[u32]) -> String {
    match members {
        [one] => format!("agent {one}"),
        _ => {
            let ids: Vec<String> = members.iter().map(u32::to_string).collect();
            format!("agents {} (same estimate)", ids.join(", "))
        }
    }
}

/// Fig. 8: estimate errors (estimate - truth) with +-3 sigma bounds, per agent (agents holding
/// the same estimate drawn once, in the colour of the lowest id).
fn estimation(tel: &Telemetry, s: &Summary) -> Figure {
    let groups = estimate_groups(tel);
    let show = groups.len() <= MAX_LEGEND_AGENTS;
    type Var = fn(&Row) -> f64;
    // (title, unit, state index, its variance)
    let specs: [(&str, &str, usize, Var); 4] = [
        ("(a) x position error", "m", 0, |r| r.p_xx),
        ("(b) y position error", "m", 1, |r| r.p_yy),
        ("(c) x velocity error", "m/s", 2, |r| r.p_vxvx),
        ("(d) y velocity error", "m/s", 3, |r| r.p_vyvy),
    ];
    let mut panels = Vec::new();
    for (title, unit, k, var) in specs {
        let mut p = Panel::new(title, "time (s)", &format!("error ({unit})"));
        p.legend = legend_for(groups.len(), LegendAt::Auto);
        p.hline(None, 0.0, grey(150), Stroke::Solid);
        for (gi, (id, members)) in groups.iter().enumerate() {
            let Some(rows) = tel.agents.get(id) else {
                continue;
            };
            let c = agent_color(*id);
            p.lines.push(Line::new(
                label(show, group_label(members)),
                c,
                Stroke::Solid,
                2,
                series(rows, |r| r.est[k] - r.target[k]),
            ));
            let sig = |r: &Row| N_SIGMA_BOUND * var(r).sqrt();
            p.lines.push(Line::new(
                label(show && gi == 0, "±3σ bounds (dashed, same colour)".into()),
                c.mix(0.75),
                Stroke::Dashed,
                1,
                series(rows, sig),
            ));
            p.lines.push(Line::new(
                None,
                c.mix(0.75),
                Stroke::Dashed,
                1,
                series(rows, |r| -sig(r)),
            ));
        }
        add_events(&mut p, s);
        panels.push(p);
    }
    Figure {
        title: "Estimator performance: estimate − truth, with ±3σ bounds".into(),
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
        p = Panel::new(
            "Phase angle (fewer than two robots: no gaps)",
            "time (s)",
            "phase (deg)",
        );
        p.y_range = Some((0.0, 360.0));
        for (&id, rows) in &tel.agents {
            let pts = break_jumps(series(rows, |r| r.phase.to_degrees()), 180.0);
            p.lines.push(Line::new(
                label(show, format!("agent {id}")),
                agent_color(id),
                Stroke::Solid,
                2,
                pts,
            ));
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
        let mut prev_k: Option<usize> = None;
        for (t, live) in by_step.values() {
            let k = live.len();
            // A robot lost or joining re-partitions the ring: the gaps jump, so break the lines.
            if prev_k.is_some_and(|p| p != k) {
                let gap = (f64::NAN, f64::NAN);
                desired.push(gap);
                complement.push(gap);
                for pts in gaps.values_mut() {
                    pts.push(gap);
                }
            }
            prev_k = Some(k);
            let d = if k >= 2 {
                desired_spacing(k).to_degrees()
            } else {
                f64::NAN
            };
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
        let mut ks: Vec<usize> = by_step.values().map(|(_, v)| v.len()).filter(|&k| k >= 2).collect();
        ks.sort_unstable();
        ks.dedup();
        let k_text = match ks.as_slice() {
            [2] => "desired 90 deg".to_string(),
            [k] => format!("desired 360/{k} = {:.0} deg", desired_spacing(*k).to_degrees()),
            _ => "desired: 90 deg for 2 alive, 360/N for N ≥ 3".to_string(),
        };
        p.lines.push(Line::new(
            Some(k_text),
            grey(0),
            Stroke::Dashed,
            1,
            compress_runs(desired),
        ));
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
    if max_alive >= 2 {
        // Many robots have small gaps: fit the axis to them rather than to a full turn.
        let top = p
            .lines
            .iter()
            .flat_map(|l| l.points.iter())
            .map(|q| q.1)
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        p.y_range = Some((0.0, (top * 1.05).clamp(10.0, 360.0)));
    }
    p.legend = legend_for(n, LegendAt::Auto);
    add_events(&mut p, s);
    Figure {
        title: "Phase coordination".into(),
        size: (1200, 650),
        grid: (1, 1),
        panels: vec![p],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, alive: bool, est_x: f64) -> Row {
        Row {
            t: step as f64,
            step,
            alive,
            x: 1.0,
            y: 2.0,
            u1: 20.0,
            u2: 0.1,
            target: [0.0; 4],
            est: [est_x, 0.0, 0.0, 0.0],
            p_xx: 1.0,
            p_yy: 1.0,
            p_vxvx: 1.0,
            p_vyvy: 1.0,
            m: [300.0, 0.0, 0.0, 300.0],
            phase: 0.0,
            d_m: 0.0,
            separation: 300.0,
        }
    }

    #[test]
    fn series_breaks_at_dead_rows_and_missing_steps() {
        let rows = [
            row(0, true, 0.0),
            row(1, false, 0.0),
            row(2, true, 0.0),
            row(5, true, 0.0),
        ];
        let pts = series(&rows, |r| r.u1);
        let segs = super::super::chart::segments(&pts);
        assert_eq!(segs, vec![vec![(0.0, 20.0)], vec![(2.0, 20.0)], vec![(5.0, 20.0)]]);
    }

    #[test]
    fn identical_estimates_are_drawn_once() {
        let mut tel = Telemetry::default();
        tel.agents.insert(0, vec![row(0, true, 1.0), row(1, true, 2.0)]);
        // Agent 1 holds the same track while alive (it dies at step 1).
        tel.agents.insert(1, vec![row(0, true, 1.0), row(1, false, 9.0)]);
        tel.agents.insert(2, vec![row(0, true, 1.0), row(1, true, 3.0)]);
        assert_eq!(estimate_groups(&tel), vec![(0, vec![0, 1]), (2, vec![2])]);
        assert_eq!(group_label(&[0, 1]), "agents 0, 1 (same estimate)");
    }

    #[test]
    fn jumps_and_runs() {
        let pts = break_jumps(vec![(0.0, 350.0), (1.0, 5.0), (2.0, 10.0)], 180.0);
        assert!(pts[1].0.is_nan());
        let c = compress_runs(vec![(0.0, 1.0), (1.0, 1.0), (2.0, 1.0), (3.0, 2.0)]);
        assert_eq!(c, vec![(0.0, 1.0), (2.0, 1.0), (3.0, 2.0)]);
    }
}
