//! Reading `telemetry.csv` back for the figures, with [`crate::telemetry::Reader`].
//!
//! Columns are looked up by name, so files with extra or reordered columns still plot; only
//! `t`, `step` and `agent` are required. A missing numeric column, or a field that does not
//! parse, reads as NaN (which breaks the lines there); a missing `alive` column means alive.
//! Rows are grouped by agent in a `BTreeMap` (sorted ids) and sorted by step, so everything
//! drawn from them comes out in the same order whatever order the rows were written in.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use standoff_core::nalgebra::{Matrix2, Vector2};

use crate::telemetry::{self, Column};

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

/// Reads `path`. `r_d` is the loiter pattern's radius, used only to recompute `d_m` when the
/// file has no `d_m` column.
///
/// # Errors
/// File and CSV errors; a missing `t`, `step` or `agent` column; a row whose `step` or `agent`
/// is not an integer.
pub(crate) fn read(path: &Path, r_d: f64) -> Result<Telemetry> {
    let mut rdr = telemetry::Reader::open(path)?;
    rdr.require(&[Column::T, Column::Step, Column::Agent])?;
    let (has_alive, has_dm, has_separation) =
        (rdr.has(Column::Alive), rdr.has(Column::Dm), rdr.has(Column::Separation));
    let mut agents: BTreeMap<u32, Vec<Row>> = BTreeMap::new();
    for rec in rdr.records() {
        let rec = rec?;
        let get = |c: Column| rec.real_or_nan(c);
        let step = rec.count(Column::Step)?;
        let agent = u32::try_from(rec.count(Column::Agent)?)
            .with_context(|| format!("{}: agent id out of range", rec.place()))?;
        let alive = !has_alive || get(Column::Alive) != 0.0;
        let mut row = Row {
            t: get(Column::T),
            step,
            alive,
            x: get(Column::X),
            y: get(Column::Y),
            u1: get(Column::U1),
            u2: get(Column::U2),
            target: [
                get(Column::TargetX),
                get(Column::TargetY),
                get(Column::TargetVx),
                get(Column::TargetVy),
            ],
            est: [
                get(Column::EstX),
                get(Column::EstY),
                get(Column::EstVx),
                get(Column::EstVy),
            ],
            p_xx: get(Column::PXx),
            p_yy: get(Column::PYy),
            p_vxvx: get(Column::PVxVx),
            p_vyvy: get(Column::PVyVy),
            m: [get(Column::M11), get(Column::M12), get(Column::M21), get(Column::M22)],
            phase: get(Column::Phase),
            d_m: get(Column::Dm),
            separation: get(Column::Separation),
        };
        if !has_separation {
            row.separation = (row.x - row.target[0]).hypot(row.y - row.target[1]);
        }
        if !has_dm {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_columns_read_as_nan_and_derived_ones_are_recomputed() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("telemetry.csv");
        // No alive, d_m or separation columns; agent 1 before agent 0, steps out of order.
        std::fs::write(
            &p,
            "step,agent,t,x,y,target_x,target_y,est_x,est_y,m11,m12,m21,m22\n\
             1,1,1,3,4,0,0,0,0,5,0,0,5\n\
             0,1,0,6,8,0,0,0,0,5,0,0,5\n\
             0,0,0,x,0,0,0,0,0,1,0,0,1\n",
        )
        .unwrap();
        let tel = read(&p, 1.0).unwrap();
        assert_eq!(tel.agents.keys().copied().collect::<Vec<_>>(), [0, 1]);
        let a1 = &tel.agents[&1];
        assert_eq!(a1.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1]);
        assert!(a1[0].alive && a1[0].u1.is_nan() && a1[0].phase.is_nan());
        assert_eq!(a1[0].separation, 10.0);
        // Recomputed from the position, the estimate and M.
        assert!(a1[0].d_m.is_finite());
        // A field that does not parse is NaN, not an error.
        assert!(tel.agents[&0][0].x.is_nan());
    }

    #[test]
    fn the_keys_are_required_and_integers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("telemetry.csv");
        std::fs::write(&p, "t,agent,x\n0,0,1\n").unwrap();
        let err = format!("{:#}", read(&p, 1.0).unwrap_err());
        assert!(err.contains("no column step"), "{err}");
        std::fs::write(&p, "t,step,agent\n0,0.5,0\n").unwrap();
        let err = format!("{:#}", read(&p, 1.0).unwrap_err());
        assert!(err.contains("line 2: step = \"0.5\""), "{err}");
    }
}
