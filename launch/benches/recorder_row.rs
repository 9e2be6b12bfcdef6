//! What the recorder spends on one telemetry row: its `telemetry.csv` line
//! (`telemetry::RowFormatter::format`) and its `run.mcap` record, as written now (CDR,
//! `mcap_log::telemetry_cdr`) and as JSON, the encoding it replaced, side by side.
//!
//! `cargo bench -p standoff-launch --bench recorder_row`. A benchmark, not a test: no threshold.

use criterion::{Criterion, criterion_group, criterion_main};
use standoff_launch::mcap_log::telemetry_cdr;
use standoff_launch::telemetry::RowFormatter;
use standoff_protocol::msg::{TelemetryRow, state_flags};

/// A row with the magnitudes of a running swarm (metres, radians, variances).
fn row() -> TelemetryRow {
    TelemetryRow {
        step: 1234,
        t: 1234.0,
        agent: 17,
        alive: 1,
        pose: [12_651.873_392_016_43, -341.255_019_348_1, 4.712_388_980_384_69],
        u: [21.367_104_211_9, -0.041_875_330_2],
        target: [12_340.0, 0.512_773_019, 10.013_991_2, -0.000_318_26],
        est: [12_338.127_65, 2.301_984_57, 9.874_003_1, 0.041_873_9],
        cov: [
            [412.308_771, 3.207_115, 41.102_44, 0.209_31],
            [3.207_115, 388.701_93, 0.307_2, 39.441_07],
            [41.102_44, 0.307_2, 6.560_213, 0.011_8],
            [0.209_31, 39.441_07, 0.011_8, 6.398_71],
        ],
        m: [[1_512.318_4, 12.116_9], [12.116_9, 1_498.702_2]],
        phase: 2.345_678_123_9,
        flags: 1 | state_flags::HAS_TEAM,
        rejected: 0,
        fused: 64,
        _pad: 0,
        team_step: 1233,
        team: [12_328.241_07, 2.287_105_33, 9.880_417_2, 0.040_118_6],
        team_cov: [
            [398.102_554, 3.101_87, 40.004_12, 0.201_77],
            [3.101_87, 376.550_31, 0.298_6, 38.307_95],
            [40.004_12, 0.298_6, 6.412_09, 0.011_2],
            [0.201_77, 38.307_95, 0.011_2, 6.251_33],
        ],
    }
}

fn recorder_row(c: &mut Criterion) {
    let r = row();
    let mut fmt = RowFormatter::default();
    let mut buf = Vec::with_capacity(4096);
    let mut g = c.benchmark_group("recorder_row");
    g.bench_function("csv_line", |b| b.iter(|| fmt.format(std::hint::black_box(&r)).len()));
    g.bench_function("mcap_cdr", |b| {
        b.iter(|| {
            buf.clear();
            telemetry_cdr(std::hint::black_box(&r), &mut buf);
            buf.len()
        })
    });
    g.bench_function("mcap_json_former", |b| {
        b.iter(|| {
            buf.clear();
            serde_json::to_writer(&mut buf, std::hint::black_box(&r)).expect("JSON");
            buf.len()
        })
    });
    g.finish();
}

criterion_group!(benches, recorder_row);
criterion_main!(benches);
