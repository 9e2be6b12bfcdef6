//! Wall time of `standoff run` on the embedded paper scenario, from process start to report:
//! 300 simulated seconds, six processes (launcher, world, two agents, estimator, recorder).
//!
//! `cargo bench --bench run_wall` (criterion prints the median of the samples).
//! A benchmark, not a test: these machines are shared and noisy, so no threshold is asserted.

use std::process::{Command, Stdio};

use criterion::{Criterion, criterion_group, criterion_main};

fn run_paper(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut i = 0u32;
    let mut g = c.benchmark_group("standoff_run");
    g.sample_size(15);
    g.bench_function("paper_300s_with_figures", |b| {
        b.iter(|| {
            i += 1;
            let out = dir.path().join(format!("r{i}"));
            let st = Command::new(env!("CARGO_BIN_EXE_standoff"))
                .args(["run", "--quiet", "--out"])
                .arg(&out)
                .stdout(Stdio::null())
                .status()
                .expect("standoff runs");
            assert!(st.success());
        })
    });
    g.bench_function("paper_300s_no_figures", |b| {
        b.iter(|| {
            i += 1;
            let out = dir.path().join(format!("r{i}"));
            let st = Command::new(env!("CARGO_BIN_EXE_standoff"))
                .args(["run", "--quiet", "--no-plots", "--out"])
                .arg(&out)
                .stdout(Stdio::null())
                .status()
                .expect("standoff runs");
            assert!(st.success());
        })
    });
    g.finish();
}

criterion_group!(benches, run_paper);
criterion_main!(benches);
