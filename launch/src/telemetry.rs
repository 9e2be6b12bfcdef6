//! The schema of a run's `telemetry.csv` and `track.csv`, in one place: the record (the wire
//! [`TelemetryRow`] and [`Track`] the recorder receives), the columns ([`Column`],
//! [`TrackColumn`]: one list from which the header and the writer's field order both come),
//! the writer ([`RowFormatter`]) and the reader of `telemetry.csv` by column name ([`Reader`]).
//!
//! Invariants: each column is one line of one table (`Variant = "name" => value`), from which
//! the header, `Column::ALL` and the writer's field order are all generated, so they cannot
//! disagree; the stable columns of the design
//! (`t` .. `phase`) come first, extras after. Numbers are written with the shortest
//! round-trip digits in `Display`'s layout ([`crate::decimal`]): the same run gives the same
//! bytes. Columns are only ever appended, never reordered, so readers that look columns up
//! by name (every reader here) read old and new files alike.
//!
//! The reader offers both policies its callers need: the figures are tolerant
//! ([`Record::real_or_nan`]: a missing column or a field that does not parse is NaN), the
//! Monte Carlo strict ([`Reader::require`], [`Record::real`], [`Record::count`]: an error
//! naming the file, the line and the column). The derived columns (`d_m`, `separation`) are
//! computed here ([`row_dm`], [`row_separation`]), and the run's summary ([`crate::report`])
//! uses the same functions.

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use standoff_protocol::msg::state_flags;
pub use standoff_protocol::msg::{TelemetryRow, Track};

use standoff_core::ellipse;
use standoff_core::nalgebra::{Matrix2, Vector2};

/// The Mahalanobis distance of a telemetry row to its own pattern (NaN when undefined): the
/// `d_m` column.
pub fn row_dm(r: &TelemetryRow) -> f64 {
    let m = Matrix2::new(r.m[0][0], r.m[0][1], r.m[1][0], r.m[1][1]);
    let x_r = Vector2::new(r.pose[0] - r.est[0], r.pose[1] - r.est[1]);
    ellipse::mahalanobis_dm(&m, x_r, 1.0).unwrap_or(f64::NAN)
}

/// Distance of a row's robot to the true target: the `separation` column.
pub fn row_separation(r: &TelemetryRow) -> f64 {
    (r.pose[0] - r.target[0]).hypot(r.pose[1] - r.target[1])
}

/// A value of one column of one row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// A real number, written with the shortest round-trip digits ([`crate::decimal`]).
    Real(f64),
    /// A count or an id, written as an integer.
    Count(u64),
}

impl Value {
    fn write(self, out: &mut Vec<u8>) {
        match self {
            Value::Real(v) => crate::decimal::push_f64(out, v),
            Value::Count(v) => push_u64(out, v),
        }
    }
}

/// Appends the decimal digits of `v`, as `Display` writes them, without going through the
/// formatting machinery.
fn push_u64(out: &mut Vec<u8>, mut v: u64) {
    let mut buf = [0u8; 20];
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (v % 10) as u8;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    out.extend_from_slice(&buf[i..]);
}

/// Generates a column enum from one table of `Variant = "name" => value`: its `ALL` list, its
/// names, its header, the value of a record in each column, and the writer of a record's line
/// (straight-line code over the same table, as fast as fields pushed by hand).
macro_rules! columns {
    (
        $(#[$m:meta])* $ty:ident, $header:ident, ($($arg:ident: $argty:ty),*) {
            $($(#[$vm:meta])* $v:ident = $name:literal => $value:expr,)*
        }
    ) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum $ty {
            $($(#[$vm])* $v,)*
        }

        impl $ty {
            /// Every column, in the file's order.
            pub const ALL: [$ty; [$($name),*].len()] = [$($ty::$v),*];
            /// The number of columns.
            pub const COUNT: usize = Self::ALL.len();

            /// The column's name in the header.
            pub const fn name(self) -> &'static str {
                match self {
                    $($ty::$v => $name,)*
                }
            }

            /// The column called `name`, if any.
            pub fn from_name(name: &str) -> Option<Self> {
                Self::ALL.into_iter().find(|c| c.name() == name)
            }

            /// The position of the column in the file.
            pub const fn index(self) -> usize {
                self as usize
            }

            /// The value of this column in the record.
            #[allow(unused_imports)]
            pub fn value(self, $($arg: $argty),*) -> Value {
                use Value::{Count, Real};
                match self {
                    $($ty::$v => $value,)*
                }
            }

            /// Appends the record's fields, each followed by a comma, in the file's order.
            #[allow(unused_imports)]
            fn write_fields(out: &mut Vec<u8>, $($arg: $argty),*) {
                use Value::{Count, Real};
                $(
                    Value::write($value, out);
                    out.push(b',');
                )*
            }
        }

        /// The header of the file: every column's name, in order.
        pub const $header: [&str; $ty::COUNT] = {
            let mut out = [""; $ty::COUNT];
            let mut i = 0;
            while i < $ty::COUNT {
                out[i] = $ty::ALL[i].name();
                i += 1;
            }
            out
        };
    };
}

columns! {
    /// A column of `telemetry.csv` (one row per step and agent): the design's stable set
    /// first, then the extras.
    Column, HEADER, (r: &TelemetryRow) {
        /// Simulated time, s.
        T = "t" => Real(r.t),
        /// Step k.
        Step = "step" => Count(r.step),
        /// Agent id.
        Agent = "agent" => Count(r.agent.into()),
        /// 1 while the agent takes part, 0 once lost.
        Alive = "alive" => Count(r.alive.into()),
        /// True robot x, m.
        X = "x" => Real(r.pose[0]),
        /// True robot y, m.
        Y = "y" => Real(r.pose[1]),
        /// True heading, rad.
        Psi = "psi" => Real(r.pose[2]),
        /// Speed command over the step, m/s.
        U1 = "u1" => Real(r.u[0]),
        /// Turn-rate command over the step, rad/s.
        U2 = "u2" => Real(r.u[1]),
        /// True target x, m.
        TargetX = "target_x" => Real(r.target[0]),
        /// True target y, m.
        TargetY = "target_y" => Real(r.target[1]),
        /// True target vx, m/s.
        TargetVx = "target_vx" => Real(r.target[2]),
        /// True target vy, m/s.
        TargetVy = "target_vy" => Real(r.target[3]),
        /// The agent's estimate x after its update, m.
        EstX = "est_x" => Real(r.est[0]),
        /// Estimate y, m.
        EstY = "est_y" => Real(r.est[1]),
        /// Estimate vx, m/s.
        EstVx = "est_vx" => Real(r.est[2]),
        /// Estimate vy, m/s.
        EstVy = "est_vy" => Real(r.est[3]),
        /// Covariance (x, x), m^2.
        PXx = "p_xx" => Real(r.cov[0][0]),
        /// Covariance (x, y), m^2.
        PXy = "p_xy" => Real(r.cov[0][1]),
        /// Covariance (y, y), m^2.
        PYy = "p_yy" => Real(r.cov[1][1]),
        /// Ellipse transform M, row 1 column 1.
        M11 = "m11" => Real(r.m[0][0]),
        /// M, row 1 column 2.
        M12 = "m12" => Real(r.m[0][1]),
        /// M, row 2 column 1.
        M21 = "m21" => Real(r.m[1][0]),
        /// M, row 2 column 2.
        M22 = "m22" => Real(r.m[1][1]),
        /// Phase angle on the pattern, rad in [0, 2pi).
        Phase = "phase" => Real(r.phase),
        /// Covariance (vx, vx), (m/s)^2.
        PVxVx = "p_vxvx" => Real(r.cov[2][2]),
        /// Covariance (vy, vy), (m/s)^2.
        PVyVy = "p_vyvy" => Real(r.cov[3][3]),
        /// Mahalanobis distance to the agent's own pattern ([`row_dm`]).
        Dm = "d_m" => Real(row_dm(r)),
        /// Distance of the robot to the true target, m ([`row_separation`]).
        Separation = "separation" => Real(row_separation(r)),
        /// 1 while the agent is degraded.
        Degraded = "degraded" => Count(u64::from(r.flags & state_flags::DEGRADED != 0)),
        /// Contributions the agent fused at this step.
        Fused = "fused" => Count(r.fused.into()),
        /// Peer messages the agent rejected so far.
        Rejected = "rejected" => Count(r.rejected.into()),
        /// Covariance (x, vx).
        PXVx = "p_xvx" => Real(r.cov[0][2]),
        /// Covariance (x, vy).
        PXVy = "p_xvy" => Real(r.cov[0][3]),
        /// Covariance (y, vx).
        PYVx = "p_yvx" => Real(r.cov[1][2]),
        /// Covariance (y, vy).
        PYVy = "p_yvy" => Real(r.cov[1][3]),
        /// Covariance (vx, vy).
        PVxVy = "p_vxvy" => Real(r.cov[2][3]),
        /// The step of the agent's team track (k - 1 with latency 1, k with latency 0; 0 and
        /// NaN `team_*` without one).
        TeamStep = "team_step" => Count(r.team_step),
        /// Team track x, m: every contribution of `team_step` fused.
        TeamX = "team_x" => Real(r.team[0]),
        /// Team track y, m.
        TeamY = "team_y" => Real(r.team[1]),
        /// Team track vx, m/s.
        TeamVx = "team_vx" => Real(r.team[2]),
        /// Team track vy, m/s.
        TeamVy = "team_vy" => Real(r.team[3]),
        /// Team covariance (x, x), m^2.
        TeamPXx = "team_p_xx" => Real(r.team_cov[0][0]),
        /// Team covariance (x, y), m^2.
        TeamPXy = "team_p_xy" => Real(r.team_cov[0][1]),
        /// Team covariance (y, y), m^2.
        TeamPYy = "team_p_yy" => Real(r.team_cov[1][1]),
        /// Team covariance (vx, vx), (m/s)^2.
        TeamPVxVx = "team_p_vxvx" => Real(r.team_cov[2][2]),
        /// Team covariance (vy, vy), (m/s)^2.
        TeamPVyVy = "team_p_vyvy" => Real(r.team_cov[3][3]),
        /// Team covariance (x, vx).
        TeamPXVx = "team_p_xvx" => Real(r.team_cov[0][2]),
        /// Team covariance (x, vy).
        TeamPXVy = "team_p_xvy" => Real(r.team_cov[0][3]),
        /// Team covariance (y, vx).
        TeamPYVx = "team_p_yvx" => Real(r.team_cov[1][2]),
        /// Team covariance (y, vy).
        TeamPYVy = "team_p_yvy" => Real(r.team_cov[1][3]),
        /// Team covariance (vx, vy).
        TeamPVxVy = "team_p_vxvy" => Real(r.team_cov[2][3]),
    }
}

columns! {
    /// A column of `track.csv`: the estimator's track, one row per step.
    TrackColumn, TRACK_HEADER, (t: f64, tr: &Track) {
        /// Simulated time of the step, s (from the telemetry's truth of that step).
        T = "t" => Real(t),
        /// Step k.
        Step = "step" => Count(tr.step),
        /// Track x, m.
        EstX = "est_x" => Real(tr.mean[0]),
        /// Track y, m.
        EstY = "est_y" => Real(tr.mean[1]),
        /// Track vx, m/s.
        EstVx = "est_vx" => Real(tr.mean[2]),
        /// Track vy, m/s.
        EstVy = "est_vy" => Real(tr.mean[3]),
        /// Covariance (x, x), m^2.
        PXx = "p_xx" => Real(tr.cov[0][0]),
        /// Covariance (x, y), m^2.
        PXy = "p_xy" => Real(tr.cov[0][1]),
        /// Covariance (y, y), m^2.
        PYy = "p_yy" => Real(tr.cov[1][1]),
        /// Contributions fused at this step.
        Fused = "fused" => Count(tr.fused.into()),
    }
}

/// Formats telemetry and track rows as CSV lines into one reused line, so writing a row
/// allocates nothing. Every field is a number, which CSV never quotes, so the line is written
/// as it is, without a CSV writer's field-by-field copies and quoting scans (a third of the
/// formatting's time).
#[derive(Debug, Default)]
pub struct RowFormatter {
    line: Vec<u8>,
}

impl RowFormatter {
    /// Ends the line: the last field's comma becomes its `\n`.
    fn finish(&mut self) -> &[u8] {
        self.line.pop();
        self.line.push(b'\n');
        &self.line
    }

    fn header_of(&mut self, names: &[&str]) -> &[u8] {
        self.line.clear();
        for n in names {
            self.line.extend_from_slice(n.as_bytes());
            self.line.push(b',');
        }
        self.finish()
    }

    /// `telemetry.csv`'s header line ([`HEADER`], plain names as a CSV writer would write
    /// them), with its `\n`.
    pub fn header(&mut self) -> &[u8] {
        self.header_of(&HEADER)
    }

    /// The CSV line of `r`, in the order of [`Column::ALL`], with its `\n`.
    pub fn format(&mut self, r: &TelemetryRow) -> &[u8] {
        self.line.clear();
        Column::write_fields(&mut self.line, r);
        self.finish()
    }

    /// `track.csv`'s header line ([`TRACK_HEADER`]), with its `\n`.
    pub fn track_header(&mut self) -> &[u8] {
        self.header_of(&TRACK_HEADER)
    }

    /// The `track.csv` line of the estimator's track `tr` at simulated time `t`, in the order
    /// of [`TrackColumn::ALL`], with its `\n`.
    pub fn format_track(&mut self, t: f64, tr: &Track) -> &[u8] {
        self.line.clear();
        TrackColumn::write_fields(&mut self.line, t, tr);
        self.finish()
    }
}

/// An open `telemetry.csv`, its columns located by name (surrounding blanks ignored), so that
/// files with extra or reordered columns read alike.
#[derive(Debug)]
pub struct Reader {
    path: PathBuf,
    csv: csv::Reader<File>,
    index: [Option<usize>; Column::COUNT],
}

impl Reader {
    /// Opens `path` and reads its header.
    ///
    /// # Errors
    /// The file cannot be opened, or its header cannot be read.
    pub fn open(path: &Path) -> Result<Self> {
        let mut csv = csv::ReaderBuilder::new()
            .has_headers(true)
            .from_path(path)
            .with_context(|| format!("opening {}", path.display()))?;
        let header = csv
            .headers()
            .with_context(|| format!("reading the header of {}", path.display()))?
            .clone();
        let index = Column::ALL.map(|c| header.iter().position(|h| h.trim() == c.name()));
        Ok(Self {
            path: path.to_path_buf(),
            csv,
            index,
        })
    }

    /// Whether the file has the column `c`.
    pub fn has(&self, c: Column) -> bool {
        self.index[c.index()].is_some()
    }

    /// Checks that the file has every column of `columns`.
    ///
    /// # Errors
    /// The first missing one, named with the file.
    pub fn require(&self, columns: &[Column]) -> Result<()> {
        match columns.iter().find(|c| !self.has(**c)) {
            Some(c) => Err(anyhow!("{}: no column {}", self.path.display(), c.name())),
            None => Ok(()),
        }
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The data rows, in file order.
    ///
    /// # Errors
    /// Each item: a CSV error (a row with another number of fields than the header), named
    /// with the file and line.
    pub fn records(&mut self) -> impl Iterator<Item = Result<Record<'_>>> {
        let (path, index) = (&self.path, &self.index);
        self.csv.records().enumerate().map(move |(i, rec)| {
            // The header is line 1; without a position (never, from a file) count rows.
            let fallback = i as u64 + 2;
            let fields = rec.with_context(|| format!("{}: line {fallback}", path.display()))?;
            let line = fields.position().map_or(fallback, csv::Position::line);
            Ok(Record {
                path,
                index,
                line,
                fields,
            })
        })
    }
}

/// One data row of a [`Reader`], its fields looked up by column.
#[derive(Debug)]
pub struct Record<'a> {
    path: &'a Path,
    index: &'a [Option<usize>; Column::COUNT],
    line: u64,
    fields: csv::StringRecord,
}

impl Record<'_> {
    /// The row's line in the file (the header is line 1).
    pub fn line(&self) -> u64 {
        self.line
    }

    /// `FILE: line N`, for an error about this row.
    pub fn place(&self) -> String {
        format!("{}: line {}", self.path.display(), self.line)
    }

    /// The field of column `c`, blanks trimmed (`None` without that column).
    pub fn text(&self, c: Column) -> Option<&str> {
        self.index[c.index()].and_then(|j| self.fields.get(j)).map(str::trim)
    }

    fn parse<T: std::str::FromStr>(&self, c: Column) -> Result<T>
    where
        T::Err: std::error::Error + Send + Sync + 'static,
    {
        let Some(field) = self.text(c) else {
            return Err(anyhow!("{}: no column {}", self.place(), c.name()));
        };
        field
            .parse()
            .with_context(|| format!("{}: {} = {field:?}", self.place(), c.name()))
    }

    /// The real number in column `c` (strict).
    ///
    /// # Errors
    /// No such column, or a field that is not a number, named with file, line and column.
    pub fn real(&self, c: Column) -> Result<f64> {
        self.parse(c)
    }

    /// The non-negative integer in column `c` (strict: `3.0` is not one).
    ///
    /// # Errors
    /// No such column, or a field that is not such an integer, named with file, line and
    /// column.
    pub fn count(&self, c: Column) -> Result<u64> {
        self.parse(c)
    }

    /// The real number in column `c`, or NaN when the file has no such column or the field
    /// does not parse (tolerant: a gap in a figure, not an error).
    pub fn real_or_nan(&self, c: Column) -> f64 {
        self.text(c).and_then(|s| s.parse().ok()).unwrap_or(f64::NAN)
    }

    /// The byte offset of the row's start in the file.
    pub fn byte(&self) -> u64 {
        self.fields.position().map_or(0, csv::Position::byte)
    }

    /// The wire row this line was written from ([`RowFormatter::format`] read back; strict:
    /// every column must be there and parse). What the file does not hold comes back as its
    /// mirror or nothing: the covariances' lower triangles from the upper ones, of the flags
    /// only [`state_flags::DEGRADED`]. That is all a summary reads ([`crate::report`]), so a
    /// summary rebuilt from the file ([`crate::salvage`]) is the recorder's.
    ///
    /// # Errors
    /// A missing column or a field that does not parse, named with file, line and column.
    pub fn row(&self) -> Result<TelemetryRow> {
        let r = |c: Column| self.real(c);
        let small = |c: Column| -> Result<u32> {
            u32::try_from(self.count(c)?).with_context(|| format!("{}: {} out of range", self.place(), c.name()))
        };
        // The upper triangle and diagonal of a symmetric 4x4 matrix, in the file's columns.
        let sym = |cols: [Column; 10]| -> Result<[[f64; 4]; 4]> {
            let [xx, xy, yy, vxvx, vyvy, xvx, xvy, yvx, yvy, vxvy] = cols.map(r);
            let (xx, xy, yy, vxvx, vyvy) = (xx?, xy?, yy?, vxvx?, vyvy?);
            let (xvx, xvy, yvx, yvy, vxvy) = (xvx?, xvy?, yvx?, yvy?, vxvy?);
            Ok([
                [xx, xy, xvx, xvy],
                [xy, yy, yvx, yvy],
                [xvx, yvx, vxvx, vxvy],
                [xvy, yvy, vxvy, vyvy],
            ])
        };
        use Column as C;
        Ok(TelemetryRow {
            step: self.count(C::Step)?,
            t: r(C::T)?,
            agent: small(C::Agent)?,
            alive: small(C::Alive)?,
            pose: [r(C::X)?, r(C::Y)?, r(C::Psi)?],
            u: [r(C::U1)?, r(C::U2)?],
            target: [r(C::TargetX)?, r(C::TargetY)?, r(C::TargetVx)?, r(C::TargetVy)?],
            est: [r(C::EstX)?, r(C::EstY)?, r(C::EstVx)?, r(C::EstVy)?],
            cov: sym([
                C::PXx,
                C::PXy,
                C::PYy,
                C::PVxVx,
                C::PVyVy,
                C::PXVx,
                C::PXVy,
                C::PYVx,
                C::PYVy,
                C::PVxVy,
            ])?,
            m: [[r(C::M11)?, r(C::M12)?], [r(C::M21)?, r(C::M22)?]],
            phase: r(C::Phase)?,
            flags: if self.count(C::Degraded)? != 0 {
                state_flags::DEGRADED
            } else {
                0
            },
            rejected: small(C::Rejected)?,
            fused: small(C::Fused)?,
            _pad: 0,
            team_step: self.count(C::TeamStep)?,
            team: [r(C::TeamX)?, r(C::TeamY)?, r(C::TeamVx)?, r(C::TeamVy)?],
            team_cov: sym([
                C::TeamPXx,
                C::TeamPXy,
                C::TeamPYy,
                C::TeamPVxVx,
                C::TeamPVyVy,
                C::TeamPXVx,
                C::TeamPXVy,
                C::TeamPYVx,
                C::TeamPYVy,
                C::TeamPVxVy,
            ])?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use standoff_protocol::msg;

    fn sample_row(i: u32, v: f64, w: f64) -> TelemetryRow {
        let mut cov = [[0.0; 4]; 4];
        for (a, row) in cov.iter_mut().enumerate() {
            for (b, c) in row.iter_mut().enumerate() {
                *c = v * (a as f64 + 1.0) - w * b as f64;
            }
        }
        TelemetryRow {
            step: 17 + u64::from(i),
            t: v * 0.5,
            agent: i,
            alive: i % 2,
            pose: [v, -w, w * 3.0],
            u: [-v / 7.0, w],
            target: [w, v, 0.0, -v],
            est: [v + 1.0, w - 1.0, v * w, 1.0],
            cov,
            m: [[w + 300.0, v], [-v, w + 290.0]],
            phase: w.abs(),
            flags: if i.is_multiple_of(3) {
                msg::state_flags::DEGRADED
            } else {
                0
            },
            rejected: i * 2,
            fused: i + 1,
            _pad: 0,
            team_step: 0,
            team: [f64::NAN; 4],
            team_cov: [[f64::NAN; 4]; 4],
        }
    }

    /// The reader gives back the row the formatter wrote, bit for bit, with symmetric
    /// covariances (the wire's are) and the degraded flag; a line cut short is an error.
    #[test]
    fn a_line_reads_back_as_the_row_it_was_written_from() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("telemetry.csv");
        let sym = |m: [[f64; 4]; 4]| {
            let mut o = m;
            for a in 0..4 {
                for b in 0..a {
                    o[a][b] = m[b][a];
                }
            }
            o
        };
        let mut rows: Vec<TelemetryRow> = (0..4)
            .map(|i| sample_row(i, 1.0 / 3.0 + f64::from(i), -2.5e-7))
            .collect();
        rows[1].team_step = 9;
        rows[1].team = [1.5, f64::INFINITY, -0.0, 1e300];
        rows[1].team_cov = [[0.1, 0.2, 0.3, 0.4], [0.0; 4], [0.0; 4], [0.0; 4]];
        for r in &mut rows {
            r.cov = sym(r.cov);
            r.team_cov = sym(r.team_cov);
        }
        let mut fmt = RowFormatter::default();
        let mut bytes = fmt.header().to_vec();
        for r in &rows {
            bytes.extend_from_slice(fmt.format(r));
        }
        std::fs::write(&p, &bytes).unwrap();
        let mut rd = Reader::open(&p).unwrap();
        let back: Vec<TelemetryRow> = rd.records().map(|rec| rec.unwrap().row().unwrap()).collect();
        let bits = |r: &TelemetryRow| {
            let mut v = Vec::new();
            crate::mcap_log::telemetry_cdr(r, &mut v);
            v
        };
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(bits(a), bits(b), "agent {}", a.agent);
        }
        // A line cut in its middle is no row.
        let cut = bytes.len() - 40;
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let mut rd = Reader::open(&p).unwrap();
        let last = rd.records().last().unwrap();
        assert!(last.is_err() || last.unwrap().row().is_err());
    }

    /// A row's line as the recorder wrote it before the schema had one home: every field by
    /// hand, in the order it had, with the same digits. The second formulation the formatter
    /// must match byte for byte (`telemetry.csv` keeps its bytes).
    fn former_line(r: &TelemetryRow) -> String {
        let f = |v: f64| {
            let mut b = Vec::new();
            crate::decimal::push_f64(&mut b, v);
            String::from_utf8(b).expect("utf-8")
        };
        let mut fields = vec![f(r.t), r.step.to_string(), r.agent.to_string(), r.alive.to_string()];
        for v in r.pose.iter().chain(&r.u).chain(&r.target).chain(&r.est) {
            fields.push(f(*v));
        }
        fields.extend([f(r.cov[0][0]), f(r.cov[0][1]), f(r.cov[1][1])]);
        fields.extend(r.m.iter().flatten().map(|v| f(*v)));
        fields.extend([
            f(r.phase),
            f(r.cov[2][2]),
            f(r.cov[3][3]),
            f(row_dm(r)),
            f(row_separation(r)),
            u32::from(r.flags & msg::state_flags::DEGRADED != 0).to_string(),
            r.fused.to_string(),
            r.rejected.to_string(),
            f(r.cov[0][2]),
            f(r.cov[0][3]),
            f(r.cov[1][2]),
            f(r.cov[1][3]),
            f(r.cov[2][3]),
        ]);
        fields.join(",") + "\n"
    }

    const VALUES: [f64; 9] = [
        0.0,
        -0.0,
        1.0,
        -28.873388661932097,
        0.00002043418036352811,
        1e-7,
        1e21,
        1957.3967259275687,
        f64::MIN_POSITIVE,
    ];

    #[test]
    fn integers_have_display_digits() {
        for v in [0, 1, 9, 10, 99, 100, 12_345, u64::from(u32::MAX), u64::MAX] {
            let mut out = Vec::new();
            push_u64(&mut out, v);
            assert_eq!(out, v.to_string().as_bytes());
        }
    }

    #[test]
    fn header_is_the_stable_set_then_the_extras() {
        assert_eq!(
            HEADER.join(","),
            "t,step,agent,alive,x,y,psi,u1,u2,target_x,target_y,target_vx,target_vy,\
             est_x,est_y,est_vx,est_vy,p_xx,p_xy,p_yy,m11,m12,m21,m22,phase,\
             p_vxvx,p_vyvy,d_m,separation,degraded,fused,rejected,\
             p_xvx,p_xvy,p_yvx,p_yvy,p_vxvy,\
             team_step,team_x,team_y,team_vx,team_vy,team_p_xx,team_p_xy,team_p_yy,\
             team_p_vxvx,team_p_vyvy,team_p_xvx,team_p_xvy,team_p_yvx,team_p_yvy,team_p_vxvy"
        );
        assert_eq!(
            TRACK_HEADER.join(","),
            "t,step,est_x,est_y,est_vx,est_vy,p_xx,p_xy,p_yy,fused"
        );
        let mut fmt = RowFormatter::default();
        assert_eq!(fmt.header(), format!("{}\n", HEADER.join(",")).as_bytes());
        assert_eq!(fmt.track_header(), format!("{}\n", TRACK_HEADER.join(",")).as_bytes());
        for c in Column::ALL {
            assert_eq!(Column::from_name(c.name()), Some(c));
            assert_eq!(HEADER[c.index()], c.name());
        }
        assert_eq!(Column::from_name("nope"), None);
    }

    #[test]
    fn row_lines_keep_the_former_order_and_digits() {
        let mut fmt = RowFormatter::default();
        for (i, &v) in VALUES.iter().enumerate() {
            let w = VALUES[(i + 3) % VALUES.len()];
            let r = sample_row(i as u32, v, w);
            let got = String::from_utf8(fmt.format(&r).to_vec()).expect("utf-8");
            // The former columns are written as before; the team track's come after them.
            let former = former_line(&r);
            assert!(got.starts_with(former.trim_end()), "value {v}: {got} vs {former}");
            assert_eq!(got.trim_end().split(',').count(), Column::COUNT);
        }
        // A NaN estimate (an agent without one yet) is spelled as `Display` spells it.
        let mut r = sample_row(1, 2.0, 3.0);
        r.est = [f64::NAN; 4];
        let line = String::from_utf8(fmt.format(&r).to_vec()).expect("utf-8");
        assert_eq!(line.split(',').nth(Column::EstX.index()), Some("NaN"));
    }

    /// A `track.csv` line as the recorder wrote it before (`to_string` of every field, joined by
    /// a CSV writer, which quotes no number): the second formulation the formatter must match.
    fn display_line(t: f64, tr: &Track) -> String {
        let fields = [
            t.to_string(),
            tr.step.to_string(),
            tr.mean[0].to_string(),
            tr.mean[1].to_string(),
            tr.mean[2].to_string(),
            tr.mean[3].to_string(),
            tr.cov[0][0].to_string(),
            tr.cov[0][1].to_string(),
            tr.cov[1][1].to_string(),
            tr.fused.to_string(),
        ];
        fields.join(",") + "\n"
    }

    #[test]
    fn track_lines_have_display_digits() {
        let mut fmt = RowFormatter::default();
        for (i, &v) in VALUES.iter().enumerate() {
            let w = VALUES[(i + 3) % VALUES.len()];
            let tr = Track {
                step: 17 + i as u64,
                sender: msg::ESTIMATOR_ID,
                fused: i as u32,
                mean: [v, -w, w * 3.0, -v / 7.0],
                cov: [[w, v, 0.0, 0.0], [v, w + 1.0, 0.0, 0.0], [0.0; 4], [0.0; 4]],
            };
            let t = v * 0.5;
            let got = String::from_utf8(fmt.format_track(t, &tr).to_vec()).expect("utf-8");
            assert_eq!(got, display_line(t, &tr), "value {v}");
        }
    }

    fn write(dir: &Path, text: &str) -> PathBuf {
        let p = dir.join("telemetry.csv");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn the_reader_reads_what_the_writer_wrote_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let mut fmt = RowFormatter::default();
        let mut text = fmt.header().to_vec();
        let rows: Vec<TelemetryRow> = (0..3).map(|i| sample_row(i, 1.5 * f64::from(i), 7.25)).collect();
        for r in &rows {
            text.extend_from_slice(fmt.format(r));
        }
        let p = write(dir.path(), std::str::from_utf8(&text).unwrap());
        let mut rd = Reader::open(&p).unwrap();
        assert!(Column::ALL.iter().all(|c| rd.has(*c)));
        rd.require(&Column::ALL).unwrap();
        let back: Vec<(u64, u64, f64, f64, u64)> = rd
            .records()
            .map(|rec| {
                let rec = rec.unwrap();
                (
                    rec.line(),
                    rec.count(Column::Agent).unwrap(),
                    rec.real(Column::EstX).unwrap(),
                    rec.real_or_nan(Column::PVxVy),
                    rec.count(Column::Degraded).unwrap(),
                )
            })
            .collect();
        for (i, (b, r)) in back.iter().zip(&rows).enumerate() {
            assert_eq!(b.0, i as u64 + 2);
            assert_eq!(b.1, u64::from(r.agent));
            assert_eq!(b.2, r.est[0]);
            assert_eq!(b.3, r.cov[2][3]);
            assert_eq!(b.4, u64::from(r.flags & msg::state_flags::DEGRADED != 0));
        }
    }

    /// A line read back as a row and written again gives the same bytes, and a row with a
    /// symmetric covariance and only the flag the file has comes back field for field.
    #[test]
    fn tolerant_reads_are_nan_strict_reads_name_file_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        // Reordered, padded, without most columns, and one field that is not a number.
        let p = write(dir.path(), " agent ,step,t,x\n0,0,0.0,1.5\n1,0,0.0,oops\n");
        let mut rd = Reader::open(&p).unwrap();
        assert!(rd.has(Column::Agent) && !rd.has(Column::Y));
        rd.require(&[Column::T, Column::Step, Column::Agent]).unwrap();
        let err = rd.require(&[Column::T, Column::Y]).unwrap_err().to_string();
        assert!(err.contains("telemetry.csv: no column y"), "{err}");
        let recs: Vec<Record<'_>> = rd.records().map(Result::unwrap).collect();
        assert_eq!(recs[0].real(Column::X).unwrap(), 1.5);
        assert_eq!(recs[0].count(Column::Agent).unwrap(), 0);
        assert!(recs[0].real_or_nan(Column::Y).is_nan());
        assert!(recs[1].real_or_nan(Column::X).is_nan());
        let err = format!("{:#}", recs[1].real(Column::X).unwrap_err());
        assert!(err.contains("telemetry.csv: line 3: x = \"oops\""), "{err}");
        let err = format!("{:#}", recs[1].real(Column::Y).unwrap_err());
        assert!(err.contains("telemetry.csv: line 3: no column y"), "{err}");
        let err = format!("{:#}", recs[1].count(Column::T).unwrap_err());
        assert!(err.contains("line 3: t = \"0.0\""), "{err}");
    }
}
