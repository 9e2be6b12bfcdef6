//! Reading `telemetry.csv` back for the figures.
//!
//! Columns are looked up by name, so files with extra or reordered columns still plot; only
//! `t`, `step` and `agent` are required. A missing numeric column, or a field that does not
//! parse, reads as NaN (which breaks the lines there); a missing `alive` column means alive.
//! Rows are grouped by agent in a `BTreeMap` (sorted ids) and sorted by step, so everything
//! drawn from them comes out in the same order whatever order the rows were written in.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use standoff_core::nalgebra::{Matrix2, Vector2};

/// One telemetry row, with the columns the figures use.
#[derive(Clone, Debug)]
pub(crate) struct Row {
    pub t: f64,
    pub step: u64,
    pub alive: bool,
    pub x: f64,
    pub y: f64,
    pub u1: f64,
    pub u2: f64,
    pub target: [f64; 4],
    pub est: [f64; 4],
    pub p_xx: f64,
    pub p_yy: f64,
    pub p_vxvx: f64,
    pub p_vyvy: f64,
    /// `M` row-major: `[m11, m12, m21, m22]`.
    pub m: [f64; 4],
    pub phase: f64,
    pub d_m: f64,
    pub separation: f64,
}

impl Row {
    /// The loiter transform `M`.
    pub fn m_matrix(&self) -> Matrix2<f64> {
        Matrix2::new(self.m[0], self.m[1], self.m[2], self.m[3])
    }
}

/// Every row of a run, per agent (sorted by id), each agent's rows sorted by step.
#[derive(Clone, Debug, Default)]
pub(crate) struct Telemetry {
    pub agents: BTreeMap<u32, Vec<Row>>,
}

const COLUMNS: [&str; 27] = [
    "t",
    "step",
    "agent",
    "alive",
    "x",
    "y",
    "u1",
    "u2",
    "target_x",
    "target_y",
    "target_vx",
    "target_vy",
    "est_x",
    "est_y",
    "est_vx",
    "est_vy",
    "p_xx",
    "p_yy",
    "p_vxvx",
    "p_vyvy",
    "m11",
    "m12",
    "m21",
    "m22",
    "phase",
    "d_m",
    "separation",
];

/// Reads `path`. `r_d` is the loiter pattern's radius, used only to recompute `d_m` when the
/// file has no `d_m` column.
///
/// # Errors
/// File and CSV errors; a missing `t`, `step` or `agent` column; a row whose `step` or `agent`
/// is not an integer.
pub(crate) fn read(path: &Path, r_d: f64) -> Result<Telemetry> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_path(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let header = rdr
        .headers()
        .with_context(|| format!("reading the header of {}", path.display()))?
        .clone();
    let idx: Vec<Option<usize>> = COLUMNS
        .iter()
        .map(|c| header.iter().position(|h| h.trim() == *c))
        .collect();
    for (i, name) in COLUMNS.iter().enumerate().take(3) {
        if idx[i].is_none() {
            bail!("{}: no column {name}", path.display());
        }
    }
    let mut agents: BTreeMap<u32, Vec<Row>> = BTreeMap::new();
    for (line, rec) in rdr.records().enumerate() {
        let rec = rec.with_context(|| format!("{}: record {}", path.display(), line + 1))?;
        let get = |i: usize| -> f64 {
            idx[i]
                .and_then(|j| rec.get(j))
                .and_then(|s| s.trim().parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let int = |i: usize| -> Result<u64> {
            let s = idx[i].and_then(|j| rec.get(j)).unwrap_or("").trim();
            s.parse::<u64>()
                .with_context(|| format!("{}: record {}: {} = {s:?}", path.display(), line + 1, COLUMNS[i]))
        };
        let step = int(1)?;
        let agent = u32::try_from(int(2)?).context("agent id out of range")?;
        let alive = idx[3].is_none() || get(3) != 0.0;
        let mut row = Row {
            t: get(0),
            step,
            alive,
            x: get(4),
            y: get(5),
            u1: get(6),
            u2: get(7),
            target: [get(8), get(9), get(10), get(11)],
            est: [get(12), get(13), get(14), get(15)],
            p_xx: get(16),
            p_yy: get(17),
            p_vxvx: get(18),
            p_vyvy: get(19),
            m: [get(20), get(21), get(22), get(23)],
            phase: get(24),
            d_m: get(25),
            separation: get(26),
        };
        if idx[26].is_none() {
            row.separation = (row.x - row.target[0]).hypot(row.y - row.target[1]);
        }
        if idx[25].is_none() {
            let x_r = Vector2::new(row.x - row.est[0], row.y - row.est[1]);
            row.d_m = standoff_core::ellipse::mahalanobis_dm(&row.m_matrix(), x_r, r_d).unwrap_or(f64::NAN);
        }
        agents.entry(agent).or_default().push(row);
    }
    for rows in agents.values_mut() {
        // Stable: rows of one step keep their file order.
        rows.sort_by_key(|r| r.step);
    }
    Ok(Telemetry { agents })
}
