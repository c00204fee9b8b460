//! One 640×480 RGB + depth render on one core (the renderer is single-threaded), and one full
//! camera frame as the controller receives it (render + noise), from the start height, from
//! the Handover distance and from 15 cm (where the object fills most of the frame); and the same
//! renders of two triangle-mesh objects (pybullet's `random:0` and mug, `scripts/meshes.sh
//! setup`).

use criterion::{criterion_group, criterion_main, Criterion};
use hal::RgbdCamera;
use sim_hal::render::{render, RenderBuffers, RenderOptions};
use sim_hal::{SimConfig, SimWorld};

fn bench_render(c: &mut Criterion) {
    let world = SimWorld::new(SimConfig {
        object: "tea_box".into(),
        ..SimConfig::default()
    })
    .unwrap();
    let intr = world.config().intrinsics;
    let opts = RenderOptions {
        min_range_m: 0.16,
        max_range_m: 3.0,
        brightness_gain: 1.0,
        antialias: true,
    };
    let mut out = RenderBuffers::new(&intr);
    for height in [0.40, 0.25, 0.15] {
        let cam = world.camera_above_object(height);
        c.bench_function(&format!("render_640x480_rgbd_from_{height:.2}m"), |b| {
            b.iter(|| render(world.scene(), &cam, &intr, &opts, &mut out))
        });
    }
    for name in ["random:0", "mesh:mug"] {
        let world = SimWorld::new(SimConfig {
            object: name.into(),
            ..SimConfig::default()
        })
        .unwrap();
        for height in [0.40, 0.25, 0.15] {
            let cam = world.camera_above_object(height);
            let id = format!(
                "render_640x480_rgbd_{}_from_{height:.2}m",
                name.replace(':', "_")
            );
            c.bench_function(&id, |b| {
                b.iter(|| render(world.scene(), &cam, &intr, &opts, &mut out))
            });
        }
    }
    let mut live = SimWorld::new(SimConfig::default()).unwrap();
    c.bench_function("camera_frame_640x480_with_noise", |b| {
        b.iter(|| loop {
            live.tick();
            if let Some(f) = live.poll_frame().unwrap() {
                break f;
            }
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_render
}
criterion_main!(benches);
