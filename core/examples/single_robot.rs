//! The paper's single-robot example (Figs. 3-5): one robot orbits a known static target on the
//! Fig. 3 ellipse (300 x 150 m, rotated 45 degrees); prints d_m every 10 s.
//!
//! `cargo run --release -p standoff-core --example single_robot`
#![allow(non_snake_case)]

use standoff_core::ellipse;
use standoff_core::field::{self, GuidanceParams};
use standoff_core::kinematics::{self, Limits, Pose};
use standoff_core::nalgebra::{Matrix2, Vector2};

fn main() {
    let M = Matrix2::new(212.13, -106.07, 212.13, 106.07);
    let limits = Limits {
        v_min: 15.0,
        v_max: 25.0,
        omega_max: 0.3,
    };
    let params = GuidanceParams::default();
    let (target, still) = (Vector2::zeros(), Vector2::zeros());
    let mut pose = Pose {
        x: 800.0,
        y: 800.0,
        psi: 0.0,
    };
    println!("{:>6} {:>10} {:>8}", "t [s]", "d_m", "u2");
    for k in 0..=300 {
        let c = match field::guidance(&pose, target, still, still, &M, 20.0, &limits, &params, 1.0) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("guidance failed at t = {k} s: {e}");
                return;
            }
        };
        if k % 10 == 0 {
            let dm = ellipse::mahalanobis_dm(&M, pose.position() - target, 1.0).unwrap_or(f64::NAN);
            println!("{k:>6} {dm:>10.4} {:>8.3}", c.u2);
        }
        pose = kinematics::integrate(&pose, c.u1, c.u2, still, 1.0, 10);
    }
}
