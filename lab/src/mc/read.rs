//! Reading a run's `telemetry.csv` into [`RunData`], with the product's one reader
//! ([`standoff_launch::telemetry::Reader`]), strictly: the statistics must not average a
//! guess, so a missing column, a field that does not parse or a second row for a (step,
//! agent) is an error naming the file, the line and the column, and the run is excluded.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use standoff_core::nalgebra::{Matrix4, Vector2, Vector4};
use standoff_launch::telemetry::{Column, Reader, Record};

use super::stats::{AgentRow, RunData, StepRows};

/// The ten covariance columns of the guidance track, in the order [`cov_of`] takes them.
const COV: [Column; 10] = [
    Column::PXx,
    Column::PXy,
    Column::PYy,
    Column::PVxVx,
    Column::PVyVy,
    Column::PXVx,
    Column::PXVy,
    Column::PYVx,
    Column::PYVy,
    Column::PVxVy,
];

/// The same of the team track.
const TEAM_COV: [Column; 10] = [
    Column::TeamPXx,
    Column::TeamPXy,
    Column::TeamPYy,
    Column::TeamPVxVx,
    Column::TeamPVyVy,
    Column::TeamPXVx,
    Column::TeamPXVy,
    Column::TeamPYVx,
    Column::TeamPYVy,
    Column::TeamPVxVy,
];

/// The telemetry columns the statistics read besides the two covariances [`COV`] and
/// [`TEAM_COV`] (the team track's included: the product always writes them, so a file without
/// them is not one of its runs).
const NEEDED: [Column; 20] = [
    Column::T,
    Column::Step,
    Column::Agent,
    Column::Alive,
    Column::X,
    Column::Y,
    Column::TargetX,
    Column::TargetY,
    Column::TargetVx,
    Column::TargetVy,
    Column::EstX,
    Column::EstY,
    Column::EstVx,
    Column::EstVy,
    Column::Phase,
    Column::TeamStep,
    Column::TeamX,
    Column::TeamY,
    Column::TeamVx,
    Column::TeamVy,
];

/// The symmetric covariance from its upper triangle in `cols` (xx, xy, yy, vxvx, vyvy, xvx,
/// xvy, yvx, yvy, vxvy: the file's column order).
fn cov_of(rec: &Record<'_>, cols: &[Column; 10]) -> Result<Matrix4<f64>> {
    let mut v = [0.0; 10];
    for (v, c) in v.iter_mut().zip(cols) {
        *v = rec.real(*c)?;
    }
    let [pxx, pxy, pyy, pvxvx, pvyvy, pxvx, pxvy, pyvx, pyvy, pvxvy] = v;
    #[rustfmt::skip]
    let cov = Matrix4::new(
        pxx,  pxy,  pxvx,  pxvy,
        pxy,  pyy,  pyvx,  pyvy,
        pxvx, pyvx, pvxvx, pvxvy,
        pxvy, pyvy, pvxvy, pvyvy,
    );
    Ok(cov)
}

/// Reads a run's `telemetry.csv` (columns found by name).
///
/// # Errors
/// A missing file or column, an unparsable field or a duplicate (step, agent) row, each
/// naming the file and line.
pub fn read_telemetry(path: &Path, seed: u64) -> Result<RunData> {
    let mut rdr = Reader::open(path)?;
    for cols in [&NEEDED[..], &COV, &TEAM_COV] {
        rdr.require(cols)?;
    }
    let mut steps: BTreeMap<u64, StepRows> = BTreeMap::new();
    for rec in rdr.records() {
        let rec = rec?;
        let v = |c: Column| rec.real(c);
        let step = rec.count(Column::Step)?;
        let agent = u32::try_from(rec.count(Column::Agent)?)
            .with_context(|| format!("{}: agent id out of range", rec.place()))?;
        let row = AgentRow {
            agent,
            alive: v(Column::Alive)? != 0.0,
            robot: Vector2::new(v(Column::X)?, v(Column::Y)?),
            target: Vector4::new(
                v(Column::TargetX)?,
                v(Column::TargetY)?,
                v(Column::TargetVx)?,
                v(Column::TargetVy)?,
            ),
            est: Vector4::new(v(Column::EstX)?, v(Column::EstY)?, v(Column::EstVx)?, v(Column::EstVy)?),
            cov: cov_of(&rec, &COV)?,
            team_step: rec.count(Column::TeamStep)?,
            team: Vector4::new(
                v(Column::TeamX)?,
                v(Column::TeamY)?,
                v(Column::TeamVx)?,
                v(Column::TeamVy)?,
            ),
            team_cov: cov_of(&rec, &TEAM_COV)?,
            phase: v(Column::Phase)?,
        };
        let t = v(Column::T)?;
        let s = steps.entry(step).or_insert_with(|| StepRows {
            step,
            t,
            rows: Vec::new(),
        });
        if s.rows.iter().any(|r| r.agent == row.agent) {
            bail!("{}: second row for step {} agent {}", rec.place(), s.step, row.agent);
        }
        s.rows.push(row);
    }
    let mut steps: Vec<StepRows> = steps.into_values().collect();
    for s in &mut steps {
        s.rows.sort_by_key(|r| r.agent);
    }
    if steps.is_empty() {
        bail!("{}: no telemetry rows", path.display());
    }
    Ok(RunData { seed, steps })
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_launch::telemetry::{HEADER, RowFormatter, TelemetryRow};

    fn row(step: u64, agent: u32) -> TelemetryRow {
        let mut cov = [[0.0; 4]; 4];
        for (a, r) in cov.iter_mut().enumerate() {
            for (b, c) in r.iter_mut().enumerate() {
                *c = if a == b { 4.0 + a as f64 } else { 0.1 * (a + b) as f64 };
            }
        }
        TelemetryRow {
            step,
            t: step as f64,
            agent,
            alive: 1,
            pose: [100.0 + f64::from(agent), -50.0, 0.3],
            u: [20.0, 0.01],
            target: [10.0 * step as f64, 0.0, 10.0, 0.0],
            est: [10.0 * step as f64 + 1.5, -2.0, 9.5, 0.25],
            cov,
            m: [[300.0, 0.0], [0.0, 300.0]],
            phase: 0.5 * f64::from(agent),
            flags: 0,
            rejected: 0,
            fused: 2,
            _pad: 0,
            team_step: step.saturating_sub(1),
            // Step 0 has no team track yet (a latency of one step): NaN, as the product writes.
            team: if step == 0 {
                [f64::NAN; 4]
            } else {
                [10.0 * step as f64 - 8.5, 2.0, 10.5, -0.25]
            },
            team_cov: cov.map(|r| r.map(|c| if step == 0 { f64::NAN } else { 0.5 * c })),
        }
    }

    fn file(dir: &Path, rows: &[TelemetryRow]) -> std::path::PathBuf {
        let mut fmt = RowFormatter::default();
        let mut text = fmt.header().to_vec();
        for r in rows {
            text.extend_from_slice(fmt.format(r));
        }
        let p = dir.join("telemetry.csv");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn reads_what_the_recorder_writes() {
        let dir = tempfile::tempdir().unwrap();
        // Agent 1 before agent 0: the rows come out sorted by step, then agent.
        let rows = [row(0, 1), row(0, 0), row(1, 0), row(1, 1)];
        let d = read_telemetry(&file(dir.path(), &rows), 9).unwrap();
        assert_eq!(d.seed, 9);
        assert_eq!(d.steps.len(), 2);
        let r = &d.steps[0].rows[1];
        assert_eq!((d.steps[0].step, r.agent), (0, 1));
        let w = row(0, 1);
        assert_eq!(r.robot, Vector2::new(w.pose[0], w.pose[1]));
        assert_eq!(r.est, Vector4::from(w.est));
        let r1 = &d.steps[1].rows[0];
        let w1 = row(1, 0);
        assert_eq!((r1.team_step, r1.team), (0, Vector4::from(w1.team)));
        assert!(r.team.iter().chain(r.team_cov.iter()).all(|v| v.is_nan()));
        for (got, want) in [(r.cov, w.cov), (r1.team_cov, w1.team_cov)] {
            for a in 0..4 {
                for b in 0..4 {
                    // The file holds the upper triangle; the matrix is its symmetric completion.
                    let (i, j) = (a.min(b), a.max(b));
                    assert_eq!(got[(a, b)], want[i][j], "({a}, {b})");
                }
            }
        }
        assert_eq!(r.phase, 0.5);
    }

    #[test]
    fn errors_name_the_file_the_line_and_the_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = file(dir.path(), &[row(0, 0), row(0, 1)]);
        let text = std::fs::read_to_string(&p).unwrap();

        // An unparsable field, on the file's third line.
        let col = HEADER.iter().position(|h| *h == "est_y").unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        let mut fields: Vec<&str> = lines[2].split(',').collect();
        fields[col] = "x";
        lines[2] = fields.join(",");
        std::fs::write(&p, lines.join("\n") + "\n").unwrap();
        let err = format!("{:#}", read_telemetry(&p, 1).unwrap_err());
        assert!(err.contains("telemetry.csv: line 3: est_y = \"x\""), "{err}");

        // A missing column, of the guidance track or of the team track.
        for name in ["p_yvx", "team_p_vxvy", "team_step"] {
            let drop = HEADER.iter().position(|h| *h == name).unwrap();
            let cut: Vec<String> = text
                .lines()
                .map(|l| {
                    let mut f: Vec<&str> = l.split(',').collect();
                    f.remove(drop);
                    f.join(",")
                })
                .collect();
            std::fs::write(&p, cut.join("\n") + "\n").unwrap();
            let err = format!("{:#}", read_telemetry(&p, 1).unwrap_err());
            assert!(err.contains(&format!("telemetry.csv: no column {name}")), "{err}");
        }

        // A second row for the same step and agent.
        let p = file(dir.path(), &[row(0, 0), row(0, 0)]);
        let err = format!("{:#}", read_telemetry(&p, 1).unwrap_err());
        assert!(err.contains("line 3: second row for step 0 agent 0"), "{err}");

        // No rows at all.
        let p = file(dir.path(), &[]);
        assert!(read_telemetry(&p, 1).is_err());
    }
}
