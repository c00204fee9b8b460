//! Grasp synthesis timings on one core: pre-processing, inference and post-processing
//! separately and together, for GG-CNN and for the antipodal synthesiser; and the Approach's
//! hand-check height map with its flying-pixel mask.
//!
//! The matrix products are single-threaded (`gemm` with `Parallelism::None`)
//! and OpenCV is told to use one thread. Run pinned to one core:
//! `RAYON_NUM_THREADS=1 taskset -c 0 cargo bench -p vsgrasp --bench grasp`.
//! GG-CNN runs with the weights shipped in `models/ggcnn/`.
//!
//! Each benchmark runs twice: in wall time (`wall/…`) and in the thread's CPU time
//! (`cpu/…`, `CLOCK_THREAD_CPUTIME_ID`), which leaves out the time the thread waits for a core
//! on a machine shared with other builds.

use controller::control::flying_pixels::flying_pixel_mask;
use controller::control::hand_fit::{HandFitConfig, HeightMap};
use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use ggcnn::{GgCnn, RawOutputs};
use hal::{DepthImage, Intrinsics};
use nalgebra::Isometry3;
use perception::grasp::postprocess::{postprocess, PostprocessConfig};
use perception::grasp::preprocess::{preprocess, PreprocessConfig};
use perception::grasp::{AntipodalSynthesizer, GgCnnSynthesizer, GraspSynthesizer};

/// A D415 frame of a 90 × 45 × 50 mm box, rotated 30°, on a table 0.5 m away, with sensor
/// noise and the invalid-depth shadows a RealSense leaves beside depth edges.
fn scene(k: &Intrinsics) -> DepthImage {
    let mut d = DepthImage::new(k.width_px, k.height_px);
    let (table, top, beta) = (0.5f64, 0.45f64, 30f64.to_radians());
    let mut noise = 12345u32;
    for v in 0..k.height_px {
        for u in 0..k.width_px {
            let ray = k.pixel_ray(u as f64, v as f64);
            let (x, y) = (ray.x * top - 0.01, ray.y * top + 0.01);
            let a = x * beta.cos() + y * beta.sin();
            let b = -x * beta.sin() + y * beta.cos();
            noise ^= noise << 13;
            noise ^= noise >> 17;
            noise ^= noise << 5;
            let n = (noise as f64 / u32::MAX as f64 - 0.5) * 0.002;
            let z = if a.abs() <= 0.0225 && b.abs() <= 0.045 {
                top
            } else if a > 0.0225 && a < 0.03 && b.abs() <= 0.045 {
                f64::NAN // shadow on one side of the box
            } else {
                table
            };
            d.data_m[(v * k.width_px + u) as usize] = (z + n) as f32;
        }
    }
    d
}

/// CPU time of the calling thread.
fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer to a timespec on the stack.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Criterion measurement in thread CPU time, nanoseconds.
struct ThreadCpu;

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns() - start
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &CpuMs
    }
}

/// Shows CPU nanoseconds as milliseconds.
struct CpuMs;

impl ValueFormatter for CpuMs {
    fn scale_values(&self, _typical: f64, values: &mut [f64]) -> &'static str {
        values.iter_mut().for_each(|v| *v /= 1e6);
        "ms (cpu)"
    }
    fn scale_throughputs(
        &self,
        _typical: f64,
        _t: &Throughput,
        values: &mut [f64],
    ) -> &'static str {
        values.iter_mut().for_each(|v| *v = 1e9 / *v);
        "runs/s (cpu)"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

fn bench<M: Measurement>(c: &mut Criterion<M>, clock: &str) {
    opencv::core::set_num_threads(1).expect("OpenCV thread count");
    // As the `vsgrasp` binary does at start-up.
    vsgrasp::allocator::keep_freed_memory();
    let k = Intrinsics::d415_640x480();
    let depth = scene(&k);

    {
        let pre_cfg = PreprocessConfig::default();
        let post_cfg = PostprocessConfig::default();
        let pre = preprocess(&depth, &pre_cfg).unwrap();
        let mut net = GgCnn::shipped().unwrap();
        let mut raw = RawOutputs::default();
        net.forward_into(&pre.input, &mut raw).unwrap();
        let mut g = c.benchmark_group(format!("{clock}/ggcnn"));
        g.bench_function("preprocess", |b| {
            b.iter(|| preprocess(black_box(&depth), &pre_cfg).unwrap())
        });
        g.bench_function("inference", |b| {
            b.iter(|| net.forward_into(black_box(&pre.input), &mut raw).unwrap())
        });
        g.bench_function("postprocess", |b| {
            b.iter(|| postprocess(black_box(&raw), &pre, &post_cfg).unwrap())
        });
        let mut syn = GgCnnSynthesizer::new(GgCnn::shipped().unwrap());
        g.bench_function("synthesize", |b| {
            b.iter(|| syn.synthesize(black_box(&depth), &k).unwrap())
        });
        g.finish();
    }

    let mut syn = AntipodalSynthesizer::default();
    let hm = syn.height_map(&depth, &k).unwrap();
    let chords = syn.chords(&hm, &k);
    let mut g = c.benchmark_group(format!("{clock}/antipodal"));
    g.bench_function("height_map", |b| {
        b.iter(|| syn.height_map(black_box(&depth), &k).unwrap())
    });
    g.bench_function("chords", |b| b.iter(|| syn.chords(black_box(&hm), &k)));
    g.bench_function("select", |b| {
        b.iter(|| syn.select(black_box(&hm), &chords, &k).unwrap())
    });
    g.bench_function("synthesize", |b| {
        b.iter(|| syn.synthesize(black_box(&depth), &k).unwrap())
    });
    g.finish();

    // The Approach's hand check builds this map on every frame, the flying pixels first.
    let fit = HandFitConfig::default();
    let cam_pose = Isometry3::translation(0.5, 0.0, 0.5);
    let mut g = c.benchmark_group(format!("{clock}/hand_fit"));
    g.bench_function("flying_pixel_mask", |b| {
        b.iter(|| flying_pixel_mask(black_box(&depth), fit.flying_jump_m as f32))
    });
    g.bench_function("height_map", |b| {
        b.iter(|| HeightMap::from_depth(black_box(&depth), &k, &cam_pose, &fit, 0.0))
    });
    g.finish();
}

fn wall(c: &mut Criterion<WallTime>) {
    bench(c, "wall");
}

fn cpu(c: &mut Criterion<ThreadCpu>) {
    bench(c, "cpu");
}

criterion_group!(wall_benches, wall);
criterion_group! {
    name = cpu_benches;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = cpu
}
criterion_main!(wall_benches, cpu_benches);
