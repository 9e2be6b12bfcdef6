//! Micro-benchmarks of the math every agent runs every step (`cargo bench -p standoff-core`):
//! one guidance step, fusing N contributions, a filter predict, the loiter ellipse from a
//! covariance, and the validation a receiver does on every peer message (building a
//! `Contribution` and a `Gaussian`, each checked for symmetry and definiteness).
//!
//! These bound the compute floor of `standoff scale` (docs/performance.md): per agent and step
//! the shells call guidance once, predict once, the ellipse once, and validate N-1 peer
//! contributions and N-1 peer tracks.
#![allow(non_snake_case)]

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use standoff_core::ellipse;
use standoff_core::estimation::{self, Contribution, CrlbPoint, CvModel, Gaussian};
use standoff_core::field::{self, GuidanceParams};
use standoff_core::kinematics::{Limits, Pose};
use standoff_core::nalgebra::{Matrix4, Vector2, Vector4};
use standoff_core::sensor::{Measurement, SensorNoise};

/// A posterior like the paper scenario's after a few dozen steps.
fn posterior() -> Gaussian {
    let cov = Matrix4::new(
        400.0, 30.0, 40.0, 2.0, //
        30.0, 250.0, 3.0, 25.0, //
        40.0, 3.0, 9.0, 0.5, //
        2.0, 25.0, 0.5, 6.0,
    );
    Gaussian::new(Vector4::new(120.0, -35.0, 10.0, 0.3), cov).expect("a valid posterior")
}

/// Robot i of n on a 330 m circle around the target with a consistent range-bearing fix.
fn contribution(i: usize, n: usize, noise: &SensorNoise, target: Vector2<f64>) -> Contribution {
    let a = std::f64::consts::TAU * i as f64 / n as f64;
    let robot = target + Vector2::new(330.0 * a.cos(), 330.0 * a.sin());
    let d = target - robot;
    let z = Measurement {
        range: Some(d.norm() + 15.0),
        bearing: Some(d.y.atan2(d.x) + 0.01),
    };
    estimation::contribution_two_step(noise, robot, &z, target, CrlbPoint::Predicted).expect("a valid contribution")
}

fn guidance(c: &mut Criterion) {
    let g = posterior();
    let M = ellipse::loiter_transform(&g.position_cov(), 3.0, 300.0).expect("a valid ellipse");
    let pose = Pose {
        x: 520.0,
        y: 310.0,
        psi: 2.0,
    };
    let limits = Limits {
        v_min: 15.0,
        v_max: 25.0,
        omega_max: 0.2,
    };
    let params = GuidanceParams::default();
    c.bench_function("guidance_step", |b| {
        b.iter(|| {
            field::guidance(
                black_box(&pose),
                black_box(g.position()),
                black_box(g.velocity()),
                Vector2::zeros(),
                black_box(&M),
                20.0,
                &limits,
                &params,
                1.0,
            )
        })
    });
}

fn fusion(c: &mut Criterion) {
    let noise = SensorNoise::from_degrees(200.0, 5.0);
    let prior = posterior();
    let mut group = c.benchmark_group("fuse_contributions");
    for n in [1usize, 2, 8, 32, 64] {
        let parts: Vec<Contribution> = (0..n).map(|i| contribution(i, n, &noise, prior.position())).collect();
        group.bench_with_input(BenchmarkId::from_parameter(n), &parts, |b, parts| {
            b.iter(|| {
                let total = Contribution::sum(black_box(parts));
                estimation::information_update(black_box(&prior), &total)
            })
        });
    }
    group.finish();
}

fn predict(c: &mut Criterion) {
    let g = posterior();
    let model = CvModel::new(1.0, 1.0).expect("a valid CV model");
    c.bench_function("filter_predict", |b| {
        b.iter(|| estimation::predict(black_box(&g), &model))
    });
}

fn ellipse_from_covariance(c: &mut Criterion) {
    let P = posterior().position_cov();
    c.bench_function("loiter_transform", |b| {
        b.iter(|| ellipse::loiter_transform(black_box(&P), 3.0, 300.0))
    });
}

fn validation(c: &mut Criterion) {
    let g = posterior();
    let (mean, cov) = (g.mean(), g.cov());
    let noise = SensorNoise::from_degrees(200.0, 5.0);
    let k = contribution(0, 4, &noise, g.position());
    let (i, I) = (k.i(), k.I());
    let mut group = c.benchmark_group("validate_peer_message");
    group.bench_function("contribution", |b| {
        b.iter(|| Contribution::new(black_box(i), black_box(I)))
    });
    group.bench_function("gaussian", |b| {
        b.iter(|| Gaussian::new(black_box(mean), black_box(cov)))
    });
    group.finish();
}

criterion_group!(benches, guidance, fusion, predict, ellipse_from_covariance, validation);
criterion_main!(benches);
