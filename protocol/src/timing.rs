//! `timing.csv`: the wall-clock time of every lockstep step, split into its two halves, as the
//! world (and the scaling floors, which keep its format) measure it. `standoff scale` reads it.
//!
//! Columns `step,wall_ns,measure_ns,fuse_ns`:
//! - `wall_ns`: the whole step, from its start (faults, observations) to the start of the next:
//!   after the last answer the world relays, publishes telemetry, keeps the estimator and the
//!   recorder within their windows and integrates, and the next step cannot begin before that;
//! - `measure_ns`: from just before the MEASURE tick to the last `Info` of the step: the
//!   participants' first half (wake-up, peer states, own measurement, answer);
//! - `fuse_ns`: from just before the FUSE tick to the last `State`: the second half (peer
//!   information, fusion, guidance, answer);
//! - the rest, `wall_ns - measure_ns - fuse_ns`, is the world's own share: its work while every
//!   participant waits (observations, relays, telemetry, integration) and its waits for the
//!   estimator and the recorder (flow control).
//!
//! Wall-clock durations are diagnostics: they never enter a result of the simulation.

use std::fmt::Write as _;

/// The header line of `timing.csv`.
pub const HEADER: &str = "step,wall_ns,measure_ns,fuse_ns";

/// One step's durations, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepTiming {
    /// The whole step.
    pub wall_ns: u64,
    /// The MEASURE half: tick to the last `Info`.
    pub measure_ns: u64,
    /// The FUSE half: tick to the last `State`.
    pub fuse_ns: u64,
}

impl StepTiming {
    /// The world's own share: the step minus both halves.
    pub fn world_ns(&self) -> u64 {
        self.wall_ns.saturating_sub(self.measure_ns + self.fuse_ns)
    }
}

/// The file's text: the header and one line per step, step 0 first.
pub fn to_csv(steps: &[StepTiming]) -> String {
    let mut text = String::with_capacity(40 * steps.len() + HEADER.len() + 1);
    text.push_str(HEADER);
    text.push('\n');
    for (k, s) in steps.iter().enumerate() {
        let _ = writeln!(text, "{k},{},{},{}", s.wall_ns, s.measure_ns, s.fuse_ns);
    }
    text
}

/// Why a `timing.csv` text was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TimingError {
    /// The first line is not [`HEADER`].
    #[error("line 1: expected the header `{HEADER}`, found `{0}`")]
    Header(String),
    /// A line does not hold four non-negative integers, or its step is out of order.
    #[error("line {line}: expected `step,wall_ns,measure_ns,fuse_ns` for step {step}, found `{text}`")]
    Line {
        /// 1-based line number.
        line: usize,
        /// The step this line should carry.
        step: usize,
        /// The line as read.
        text: String,
    },
}

/// Parses the text of a `timing.csv`, every step (step 0 included).
///
/// # Errors
/// [`TimingError`] naming the first offending line.
pub fn from_csv(text: &str) -> Result<Vec<StepTiming>, TimingError> {
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if header.trim() != HEADER {
        return Err(TimingError::Header(header.to_owned()));
    }
    let mut out = Vec::new();
    for (i, line) in lines.enumerate() {
        let bad = || TimingError::Line {
            line: i + 2,
            step: i,
            text: line.to_owned(),
        };
        let v: Vec<u64> = line
            .split(',')
            .map(|f| f.trim().parse::<u64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        match v[..] {
            [k, wall_ns, measure_ns, fuse_ns] if k == i as u64 => out.push(StepTiming {
                wall_ns,
                measure_ns,
                fuse_ns,
            }),
            _ => return Err(bad()),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let steps = vec![
            StepTiming {
                wall_ns: 900,
                measure_ns: 300,
                fuse_ns: 400,
            },
            StepTiming {
                wall_ns: u64::MAX,
                measure_ns: 0,
                fuse_ns: 1,
            },
        ];
        assert_eq!(from_csv(&to_csv(&steps)).unwrap(), steps);
        assert_eq!(steps[0].world_ns(), 200);
        assert_eq!(from_csv(&to_csv(&[])).unwrap(), vec![]);
    }

    #[test]
    fn names_the_offending_line() {
        assert!(matches!(from_csv("step,wall_ns\n0,5\n"), Err(TimingError::Header(_))));
        let e = from_csv(&format!("{HEADER}\n0,1,1,1\n2,1,1,1\n")).unwrap_err();
        assert!(matches!(e, TimingError::Line { line: 3, step: 1, .. }), "{e}");
        let e = from_csv(&format!("{HEADER}\n0,1,x,1\n")).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        assert!(from_csv(&format!("{HEADER}\n0,1,1\n")).is_err());
    }
}
