//! The figures of `standoff scale`: steps/s and step latency against N, on log-log axes
//! (`scale_steps.{png,svg}`, `scale_latency.{png,svg}`), one colour per mode in both, the
//! project's font and palette (`standoff_launch::plot`). Deterministic: the same rows draw the
//! same files.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::Mode;
use super::table::Row;

/// One log-log chart: `series` as lines with markers, `hlines` as dashed horizontal lines.
/// `standoff_launch::plot::line_chart` draws linear axes only; steps/s and latency span three to five
/// decades over N = 1..64, so these two charts are drawn here on log axes (same font, same
/// palette).
fn log_chart<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
    hlines: &[(String, f64)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| *x > 0.0 && *y > 0.0 && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, 0.0f64, f64::INFINITY, 0.0f64);
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    for (_, y) in hlines {
        (y0, y1) = (y0.min(*y), y1.max(*y));
    }
    if !(x0.is_finite() && y0.is_finite()) {
        bail!("{title}: nothing to draw");
    }
    let (x0, x1) = (x0 / 1.15, x1 * 1.15);
    let (y0, y1) = (y0 / 1.5, y1 * 1.5);
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("agents N (log scale)")
        .y_desc(y_label)
        .light_line_style(RGBColor(240, 240, 240))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| {
            if *v >= 10.0 {
                format!("{v:.0}")
            } else {
                format!("{v:.1}")
            }
        })
        .label_style(("sans-serif", 15))
        .draw()?;
    for sr in series {
        let color = standoff_launch::plot::series_color(sr.color);
        let style = color.stroke_width(2);
        let p: Vec<(f64, f64)> = sr
            .points
            .iter()
            .copied()
            .filter(|(x, y)| *x > 0.0 && *y > 0.0 && y.is_finite())
            .collect();
        let drawn = if sr.dashed {
            chart.draw_series(DashedLineSeries::new(p.clone(), 10, 6, style))?
        } else {
            chart.draw_series(LineSeries::new(p.clone(), style))?
        };
        drawn
            .label(sr.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        chart.draw_series(p.iter().map(|&q| Circle::new(q, 4, color.filled())))?;
    }
    for (i, (label, y)) in hlines.iter().enumerate() {
        let grey = [0u8, 110][i % 2];
        let style = RGBColor(grey, grey, grey).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(vec![(x0, *y), (x1, *y)], 8, 6, style))?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()?;
    Ok(())
}

/// One line of a [`log_chart`].
struct Series {
    label: String,
    /// Index into the project palette (`standoff_launch::plot::series_color`).
    color: usize,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

/// Draws [`log_chart`] to `stem.png` and `stem.svg`; returns both paths.
fn log_chart_files(
    stem: &Path,
    title: &str,
    y_label: &str,
    series: &[Series],
    hlines: &[(String, f64)],
) -> Result<Vec<PathBuf>> {
    standoff_launch::plot::register_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let size = (1200, 700);
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        log_chart(&root, title, y_label, series, hlines)?;
        root.present().with_context(|| format!("writing {}", png.display()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        log_chart(&root, title, y_label, series, hlines)?;
        root.present().with_context(|| format!("writing {}", svg.display()))?;
    }
    Ok(vec![png, svg])
}

/// Draws steps/s and latency against N (log-log); a mode has one colour in both charts.
pub(super) fn plot(out: &Path, rows: &[Row]) -> Result<Vec<PathBuf>> {
    let modes = [Mode::Swarm, Mode::IpcFloor, Mode::ComputeFloor, Mode::IpcBarrier];
    let line = |m: Mode, label: String, dashed: bool, f: &dyn Fn(&Row) -> f64| -> Option<Series> {
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.mode == m)
            .map(|r| (r.agents as f64, f(r)))
            .collect();
        let color = modes.iter().position(|&x| x == m).unwrap_or(0);
        (!points.is_empty()).then_some(Series {
            label,
            color,
            dashed,
            points,
        })
    };
    let mut files = Vec::new();
    let steps: Vec<Series> = modes
        .iter()
        .filter_map(|&m| line(m, m.name().to_owned(), false, &|r| r.steps_per_s))
        .collect();
    // The throughput targets are shares of the barrier measured beside the swarm.
    let mut hl = Vec::new();
    for (n, share) in super::table::BARRIER_SHARE {
        if let Some(b) = rows.iter().find(|r| r.agents == n && r.mode == Mode::IpcBarrier)
            && b.steps_per_s.is_finite()
        {
            let want = share * b.steps_per_s;
            hl.push((format!("target N={n}: {share:.2} x barrier = {want:.0} steps/s"), want));
        }
    }
    files.extend(log_chart_files(
        &out.join("scale_steps"),
        "Lockstep steps per second against the number of agents",
        "steps / s (log scale)",
        &steps,
        &hl,
    )?);
    let mut lat = Vec::new();
    for &m in &modes {
        lat.extend(line(m, format!("{} median", m.name()), false, &|r| r.latency_median_us));
        lat.extend(line(m, format!("{} p99", m.name()), true, &|r| r.latency_p99_us));
    }
    files.extend(log_chart_files(
        &out.join("scale_latency"),
        "Step latency against the number of agents (solid: median, dashed: 99th percentile)",
        "µs per step (log scale)",
        &lat,
        &[],
    )?);
    Ok(files)
}
