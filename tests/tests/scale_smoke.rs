//! Smoke test of `standoff scale`: a tiny experiment (N = 1 and 4, 50 steps, one repeat) runs
//! every mode as real processes and writes a consistent table, report and plots. It checks
//! shapes and consistency only, never a time (benchmarks measure time, tests do not).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

mod common;

fn non_empty(p: &Path) {
    let len = std::fs::metadata(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .len();
    assert!(len > 0, "{} is empty", p.display());
}

/// Runs `standoff scale --steps 50 --repeats 1 --out OUT EXTRA...` under the watchdog and
/// asserts that it succeeded; returns its standard error.
fn run_scale(out: &Path, extra: &[&str]) -> String {
    run_scale_steps(out, 50, extra)
}

/// [`run_scale`] with `--steps STEPS`.
fn run_scale_steps(out: &Path, steps: u64, extra: &[&str]) -> String {
    let out_s = out.display().to_string();
    let steps = steps.to_string();
    let mut args = vec!["scale", "--steps", &steps, "--repeats", "1", "--out", &out_s];
    args.extend_from_slice(extra);
    let res = common::standoff(&args, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(
        res.status.success(),
        "standoff scale failed ({}):\n{stderr}",
        res.status
    );
    stderr
}

/// `OUT/scale.csv`: its header and every row as column -> value.
fn read_scale_csv(out: &Path) -> (Vec<String>, Vec<BTreeMap<String, String>>) {
    let mut rd = csv::Reader::from_path(out.join("scale.csv")).expect("scale.csv");
    let header: Vec<String> = rd.headers().expect("header").iter().map(str::to_owned).collect();
    let rows = rd
        .records()
        .map(|rec| {
            let rec = rec.expect("a csv record");
            header.iter().cloned().zip(rec.iter().map(str::to_owned)).collect()
        })
        .collect();
    (header, rows)
}

/// The rows of `OUT/scale.csv` of a single N, by mode.
fn rows_by_mode(out: &Path) -> BTreeMap<String, BTreeMap<String, String>> {
    read_scale_csv(out)
        .1
        .into_iter()
        .map(|row| (row["mode"].clone(), row))
        .collect()
}

#[test]
fn scale_runs_every_mode_and_writes_consistent_outputs() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("scale");
    let stderr = run_scale(&out, &["--agents", "1,4", "--modes", "swarm,ipc_floor,compute_floor"]);

    // scale.csv: one row per N and mode, every required column, finite positive throughput.
    let (header, records) = read_scale_csv(&out);
    for col in [
        "agents",
        "mode",
        "steps_per_s",
        "latency_median_us",
        "latency_p99_us",
        "rss_peak_kb",
        "cpu_us_per_agent_step",
        "shm_bytes",
        "model_msgs_per_step",
        "model_bytes_per_step",
        "startup_s",
        "measure_median_us",
        "fuse_median_us",
        "world_median_us",
    ] {
        assert!(
            header.iter().any(|h| h == col),
            "scale.csv lacks column {col}: {header:?}"
        );
    }
    let mut rows: BTreeMap<(u64, String), BTreeMap<String, String>> = BTreeMap::new();
    for row in records {
        let key = (
            row["agents"].parse::<u64>().expect("agents is an integer"),
            row["mode"].clone(),
        );
        assert!(rows.insert(key.clone(), row).is_none(), "duplicate row {key:?}");
    }
    let num = |row: &BTreeMap<String, String>, col: &str| -> f64 {
        row[col]
            .parse::<f64>()
            .unwrap_or_else(|_| panic!("{col} = {:?} is not a number", row[col]))
    };
    for n in [1u64, 4] {
        for mode in ["swarm", "ipc_floor", "compute_floor"] {
            let row = rows
                .get(&(n, mode.to_owned()))
                .unwrap_or_else(|| panic!("no row for N={n} {mode}"));
            assert_eq!(row["runs_ok"], "1", "N={n} {mode} failed:\n{stderr}");
            let sps = num(row, "steps_per_s");
            assert!(sps.is_finite() && sps > 0.0, "N={n} {mode}: steps_per_s {sps}");
            let (med, p99) = (num(row, "latency_median_us"), num(row, "latency_p99_us"));
            assert!(med > 0.0 && p99 >= med, "N={n} {mode}: median {med} µs, p99 {p99} µs");
            // Latency 1 (scale's default): one phase per step, timed as MEASURE; FUSE is 0.
            let (measure, fuse) = (num(row, "measure_median_us"), num(row, "fuse_median_us"));
            assert!(
                measure > 0.0 && fuse == 0.0 && num(row, "world_median_us") >= 0.0,
                "N={n} {mode}: halves {measure} + {fuse} µs"
            );
            assert!(num(row, "rss_peak_kb") > 0.0, "N={n} {mode}: no RSS");
            let msgs = num(row, "model_msgs_per_step") as u64;
            // These columns are the traffic model's (the driver's `traffic`), not counted at
            // run time, so this checks that the table reports the model: through the world's
            // relay both grow as N, and the IPC floor carries every message of the swarm, the
            // estimator's and the recorder's included (docs/performance.md, "How it is
            // measured").
            let (want, want_deliveries) = match mode {
                "swarm" | "ipc_floor" => (2 * n + 4, 4 * n + 7),
                _ => (0, 0),
            };
            assert_eq!(msgs, want, "N={n} {mode}: messages per step");
            assert_eq!(
                num(row, "model_deliveries_per_step") as u64,
                want_deliveries,
                "N={n} {mode}: deliveries per step"
            );
            if mode != "compute_floor" {
                assert!(num(row, "shm_bytes") > 0.0, "N={n} {mode}: no shared memory seen");
                assert!(num(row, "startup_s") > 0.0, "N={n} {mode}: no start-up time");
            }
            // The run's own timing file: step 0 plus the 50 steady steps.
            let timing = out.join(format!("{mode}-{n}-0")).join("timing.csv");
            let text = std::fs::read_to_string(&timing).unwrap_or_else(|e| panic!("{}: {e}", timing.display()));
            let steps =
                standoff_protocol::timing::from_csv(&text).unwrap_or_else(|e| panic!("{}: {e}", timing.display()));
            assert_eq!(steps.len(), 51, "{}", timing.display());
            for (k, st) in steps.iter().enumerate() {
                assert!(
                    st.measure_ns > 0 && st.fuse_ns == 0 && st.measure_ns <= st.wall_ns,
                    "{} step {k}: the halves {st:?} do not fit in the step",
                    timing.display()
                );
            }
            if mode == "ipc_floor" {
                // The IPC floor is the real roles running their null step: the world ran its
                // null step and admitted only roles that said hello with theirs (the N agents,
                // the estimator and the recorder the launcher started).
                let counters = common::world_counters(&timing);
                assert_eq!(counters["step"], "null", "N={n}: {counters}");
                let hellos = &counters["hellos"];
                assert_eq!(hellos["null"]["agents"], n, "N={n}: {counters}");
                assert_eq!(hellos["null"]["estimators"], 1, "N={n}: {counters}");
                assert_eq!(hellos["null"]["recorders"], 1, "N={n}: {counters}");
                assert_eq!(hellos["full"]["agents"], 0, "N={n}: {counters}");
                // Its processes are the product's roles, started by the real launcher.
                let procs = common::proc_roles(&out.join(format!("{mode}-{n}-0")));
                assert_eq!(procs.get("world"), Some(&1), "N={n}: {procs:?}");
                assert_eq!(procs.get("agent"), Some(&(n as usize)), "N={n}: {procs:?}");
                assert_eq!(procs.get("estimator"), Some(&1), "N={n}: {procs:?}");
                assert_eq!(procs.get("record"), Some(&1), "N={n}: {procs:?}");
            }
            if mode == "swarm" || mode == "ipc_floor" {
                let counters = common::world_counters(&timing);
                if mode == "swarm" {
                    assert_eq!(counters["step"], "full", "N={n}: {counters}");
                }
                // The world's own counters: one STEP tick woke the swarm each step, and nothing
                // else did (latency 1: no observation goes ahead, no agent is woken alone).
                assert_eq!(counters["steps"], 51, "N={n}: {counters}");
                assert_eq!(counters["measure_fanouts"], 51, "N={n}: {counters}");
                assert_eq!(counters["obs_ahead"], 0, "N={n}: {counters}");
                assert_eq!(counters["measure_singles"], 0, "N={n}: {counters}");
            }
        }
    }
    assert_eq!(
        rows.len(),
        6,
        "exactly 2 N x 3 modes: {:?}",
        rows.keys().collect::<Vec<_>>()
    );

    // A swarm run keeps its summary and timing; its telemetry files were written (the run
    // recorded them) and removed after measuring, as scale.md says.
    for n in [1, 4] {
        let dir = out.join(format!("swarm-{n}-0"));
        non_empty(&dir.join("summary.json"));
        for f in ["telemetry.csv", "track.csv", "run.mcap"] {
            assert!(
                !dir.join(f).exists(),
                "{} was kept without --keep-telemetry",
                dir.join(f).display()
            );
        }
    }
    // scale.md: the ratio table with a row per N; the plots, as PNG and SVG.
    let md = std::fs::read_to_string(out.join("scale.md")).expect("scale.md");
    assert!(md.contains("written and then removed"), "{md}");
    assert!(
        md.contains("swarm / ipc_floor") && md.contains("swarm / compute_floor"),
        "{md}"
    );
    for n in [1, 4] {
        assert!(
            md.lines().any(|l| l.starts_with(&format!("| {n} | "))),
            "scale.md has no row for N={n}:\n{md}"
        );
        for part in ["MEASURE half", "FUSE half", "world alone"] {
            assert!(
                md.lines().any(|l| l.starts_with(&format!("| {n} | {part} | "))),
                "scale.md has no {part} row for N={n}:\n{md}"
            );
        }
    }
    for stem in ["scale_steps", "scale_latency"] {
        let png = out.join(format!("{stem}.png"));
        non_empty(&png);
        let bytes = std::fs::read(&png).expect("png");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", png.display());
        let svg = std::fs::read_to_string(out.join(format!("{stem}.svg"))).expect("svg");
        assert!(svg.contains("<svg"), "{stem}.svg is not an SVG");
    }
}

/// The bare barrier (`ipc_barrier`, the host's yardstick): one half per step and the design's
/// traffic model (one tick, N answers). 2 000 steps, so that
/// the run outlasts the moment the observer needs to see its first tick on a loaded machine (a
/// run of 50 bare steps can end within a few milliseconds, before the driver is scheduled).
#[test]
fn bare_barrier_has_one_half_and_the_designed_traffic() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("scale");
    let stderr = run_scale_steps(&out, 2000, &["--agents", "4", "--modes", "ipc_barrier"]);
    let rows = rows_by_mode(&out);
    let row = &rows["ipc_barrier"];
    assert_eq!(row["runs_ok"], "1", "{stderr}");
    assert_eq!(row["model_msgs_per_step"], "5");
    assert_eq!(row["model_deliveries_per_step"], "8");
    let num = |c: &str| row[c].parse::<f64>().expect("a number");
    assert!(
        num("steps_per_s") > 0.0 && num("rss_peak_kb") > 0.0 && num("startup_s") > 0.0,
        "{row:?}"
    );
    let timing = out.join("ipc_barrier-4-0").join("timing.csv");
    let text = std::fs::read_to_string(&timing).expect("timing.csv");
    let steps = standoff_protocol::timing::from_csv(&text).expect("timing");
    assert_eq!(steps.len(), 2001);
    assert!(
        steps
            .iter()
            .all(|st| st.measure_ns == 0 && st.fuse_ns == st.wall_ns && st.wall_ns > 0),
        "{}: a step with two halves",
        timing.display()
    );
    let counters = common::world_counters(&timing);
    assert_eq!(counters["mode"], "ipc_barrier");
    assert_eq!(counters["steps"], 2001, "{counters}");
}
