//! Network inference cost per 1-s window in tract, single thread: the shipped compact model and,
//! in the same run, the paper-size Mini-QuadNet (random weights are fine for timing).
//!
//! Run: `cargo bench --bench network`. The MQN file is not in the repository (126 MB): the
//! training pipeline writes it (`python -m mqnav_training.train --platform quadrotor` exports
//! `out/models/mqn-random.onnx`); without it only the compact model is measured.

use criterion::{criterion_group, criterion_main, Criterion};
use mqnav::mqn::model::Model;
use mqnav::mqn::window::WINDOW;
use std::hint::black_box;
use std::path::PathBuf;

// One sample index across the six channel arrays.
#[allow(clippy::needless_range_loop)]
fn window() -> [[f32; WINDOW]; 6] {
    let mut w = [[0f32; WINDOW]; 6];
    for j in 0..WINDOW {
        let t = j as f32 / 120.0;
        w[0][j] = 0.8 * (6.0 * t).sin();
        w[1][j] = 1.1 * (3.0 * t).cos();
        w[2][j] = -9.8 + 0.3 * (9.0 * t).sin();
        w[3][j] = 0.2 * (5.0 * t).sin();
        w[4][j] = 0.1 * (4.0 * t).cos();
        w[5][j] = 0.3 * (2.0 * t).sin();
    }
    w
}

fn bench(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let w = window();
    let compact = Model::load(&root.join("models/quadrotor-compact.onnx")).expect("shipped model");
    c.bench_function("compact model (44 k parameters), one window", |b| {
        b.iter(|| black_box(compact.run(black_box(&w), Some(1)).unwrap()))
    });
    let mqn = root.join("out/models/mqn-random.onnx");
    match Model::load(&mqn) {
        Ok(m) => {
            c.bench_function("paper-size MQN (31.5 M parameters), one window", |b| {
                b.iter(|| black_box(m.run(black_box(&w), Some(1)).unwrap()))
            });
        }
        Err(e) => eprintln!("skipping the paper-size MQN: {e}"),
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
