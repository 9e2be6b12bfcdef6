//! Figures of a run, after the paper's Figs. 3-8, as PNG and SVG files in the run directory.
//!
//! [`plot_run`] reads `telemetry.csv` and `summary.json` and writes
//!
//! | file stem        | what                                                              | paper     |
//! |------------------|-------------------------------------------------------------------|-----------|
//! | `fig_paths`      | robot and target paths (truth), loiter patterns at 5 instants      | Figs. 3-4 |
//! | `fig_standoff`   | (a) d_m per agent, (b) separation to the true target and r_off     | Fig. 6    |
//! | `fig_commands`   | (a) turn rate u2 with +-omega_max, (b) speed u1 with v_min, v_max  | Fig. 7    |
//! | `fig_estimation` | x, y, vx, vy errors (estimate - truth) with +-3 sigma bounds      | Fig. 8    |
//! | `fig_phase`      | gap to the next robot ahead in phase, desired spacing             | eq. (18)  |
//!
//! each as `STEM.png` and `STEM.svg`; `docs/figures.md` describes them in detail.
//!
//! Invariants: an agent has the same colour ([`series_color`] of its id) in every figure; dead
//! rows (`alive = 0`), non-finite values and missing steps break lines instead of joining
//! across them; output is deterministic (sorted iteration, no timestamps, no randomness), so
//! the same run gives byte-identical files. PNG text uses the DejaVu Sans font embedded in the
//! binary ([`register_font`]), never a system font.
//!
//! Not here: Monte Carlo figures (the `mc` module reuses [`line_chart`]), statistics (those
//! are in `summary.json`).

mod chart;
mod data;
mod figures;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::Context;
use plotters::style::FontStyle;

pub use chart::{PALETTE, line_chart, series_color};

/// DejaVu Sans (see `launch/assets/fonts/DejaVu-LICENSE`).
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Outcome of the one registration: `Err` holds the reason text.
static FONT: OnceLock<Result<(), String>> = OnceLock::new();

/// Registers the embedded DejaVu Sans with plotters' ab_glyph text renderer as `sans-serif`
/// (and, so that any family name plotters falls back to resolves, as `serif` and
/// `monospace`), for every style. Idempotent and thread-safe: the first call registers, later
/// calls do nothing. Every drawing function here calls it; other modules drawing with plotters
/// directly must call it before their first text.
pub fn register_font() {
    FONT.get_or_init(|| {
        for family in ["sans-serif", "serif", "monospace"] {
            plotters::style::register_font(family, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| format!("the embedded font is not a valid TrueType font (family {family})"))?;
        }
        Ok(())
    });
}

/// [`register_font`], as a `Result`.
fn ensure_font() -> anyhow::Result<()> {
    register_font();
    match FONT.get() {
        Some(Ok(())) => Ok(()),
        Some(Err(e)) => Err(anyhow::anyhow!("{e}")),
        None => Err(anyhow::anyhow!("font registration did not run")),
    }
}

/// Draws every figure of the run in `dir` (see the module documentation); returns the files
/// written, in a fixed order (per figure: PNG, then SVG).
///
/// # Errors
/// File, CSV and drawing errors: a missing or unreadable `summary.json` or `telemetry.csv`, a
/// telemetry file without `t`, `step` or `agent` columns, an unwritable directory.
pub fn plot_run(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    ensure_font()?;
    let summary = crate::recorder::read_summary(dir)?;
    let tel = data::read(&dir.join("telemetry.csv"), summary.r_d)?;
    let mut out = Vec::new();
    for (stem, fig) in figures::all(&tel, &summary) {
        let files = chart::render(&dir.join(stem), &fig).with_context(|| format!("drawing {stem}"))?;
        out.extend(files);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fmt::Write as _;

    /// A small synthetic run: two agents circling a target moving along x, agent 1 dead for a
    /// few steps, a NaN in agent 0's d_m.
    fn write_run(dir: &Path) {
        let s = standoff_protocol::scenario::load(standoff_protocol::scenario::embedded("paper").unwrap()).unwrap();
        let summary = crate::report::Accumulator::new(&s).finish("t", "finished", &s);
        crate::recorder::write_summary(dir, &summary).unwrap();
        let mut csv = crate::telemetry::HEADER.join(",");
        csv.push('\n');
        for step in 0..60u32 {
            let t = f64::from(step);
            let (tx, ty) = (10.0 * t, 0.0);
            for agent in 0..2u32 {
                let th = 0.07 * t + f64::from(agent) * 1.7;
                let r = 400.0 - 1.5 * t;
                let (x, y) = (tx + r * th.cos(), ty + r * th.sin());
                let alive = u32::from(!(agent == 1 && (20..25).contains(&step)));
                let pxx = 4000.0 / (1.0 + t);
                let m = 300.0 + 3.0 * pxx.sqrt();
                let dm = if agent == 0 && step == 30 {
                    f64::NAN
                } else {
                    (r / m).powi(2) - 1.0
                };
                let ex = tx + 20.0 * (0.3 * t).sin();
                let ey = ty + 15.0 * (0.2 * t).cos();
                let vals: Vec<f64> = vec![
                    t,
                    t,
                    f64::from(agent),
                    f64::from(alive),
                    x,
                    y,
                    th + 1.57,
                    20.0 + 3.0 * (0.1 * t).sin(),
                    0.15 * (0.5 * t).sin(),
                    tx,
                    ty,
                    10.0,
                    0.0,
                    ex,
                    ey,
                    10.0 + (0.3 * t).cos(),
                    0.5 * (0.2 * t).sin(),
                    pxx,
                    0.0,
                    pxx * 0.8,
                    m,
                    0.0,
                    0.0,
                    m * 0.9,
                    th.rem_euclid(std::f64::consts::TAU),
                    20.0 / (1.0 + t),
                    20.0 / (1.0 + t),
                    dm,
                    r,
                    0.0,
                    2.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    // The team track's 15 columns: none in this synthetic run.
                    0.0,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                    f64::NAN,
                ];
                assert_eq!(vals.len(), crate::telemetry::HEADER.len());
                let fields: Vec<String> = vals
                    .iter()
                    .map(|v| if v.is_nan() { "NaN".to_string() } else { v.to_string() })
                    .collect();
                writeln!(csv, "{}", fields.join(",")).unwrap();
            }
        }
        std::fs::write(dir.join("telemetry.csv"), csv).unwrap();
    }

    #[test]
    fn every_figure_is_written_and_deterministic() {
        let dir = tempfile::tempdir().unwrap();
        write_run(dir.path());
        let first = plot_run(dir.path()).unwrap();
        let stems = [
            "fig_paths",
            "fig_standoff",
            "fig_commands",
            "fig_estimation",
            "fig_phase",
        ];
        assert_eq!(first.len(), 2 * stems.len());
        for stem in stems {
            for ext in ["png", "svg"] {
                let p = dir.path().join(format!("{stem}.{ext}"));
                assert!(first.contains(&p), "{} not reported", p.display());
                let len = std::fs::metadata(&p).unwrap().len();
                assert!(len > 1000, "{} has only {len} bytes", p.display());
            }
        }
        let bytes: Vec<Vec<u8>> = first.iter().map(|p| std::fs::read(p).unwrap()).collect();
        let second = plot_run(dir.path()).unwrap();
        assert_eq!(first, second);
        for (p, b) in second.iter().zip(&bytes) {
            assert_eq!(
                &std::fs::read(p).unwrap(),
                b,
                "{} differs between two plots",
                p.display()
            );
        }
        let png = std::fs::read(dir.path().join("fig_paths.png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let svg = std::fs::read_to_string(dir.path().join("fig_standoff.svg")).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("standoff r_off = 300 m"));
    }

    #[test]
    fn line_chart_writes_both_formats() {
        let dir = tempfile::tempdir().unwrap();
        let series = vec![
            (
                "rms".to_string(),
                vec![(0.0, 1.0), (1.0, 2.0), (2.0, f64::NAN), (3.0, 1.5)],
            ),
            (String::new(), vec![(0.0, 0.5), (3.0, 0.7)]),
        ];
        let files = line_chart(
            &dir.path().join("mc.fig"),
            "title",
            "x",
            "y",
            &series,
            &[("limit".to_string(), 2.5)],
        )
        .unwrap();
        assert_eq!(
            files,
            vec![dir.path().join("mc.fig.png"), dir.path().join("mc.fig.svg")]
        );
        for f in files {
            assert!(std::fs::metadata(f).unwrap().len() > 1000);
        }
    }

    #[test]
    fn missing_telemetry_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(plot_run(dir.path()).is_err());
    }

    #[test]
    fn register_font_is_idempotent() {
        register_font();
        register_font();
        assert!(ensure_font().is_ok());
    }
}
