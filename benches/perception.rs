//! Perception benchmarks on simulator frames (tea box), one OpenCV thread:
//! SIFT/ORB/AKAZE extraction at 640×480, 320×240 (pyramid level 1) and in an object ROI, the
//! matching hierarchy, and the whole IBVS perception + control step along an approach.
//!
//! Besides criterion's statistics, the step group prints p50/p95/max over the approach frames
//! with the per-stage breakdown from the diagnostics (criterion reports means, not tails).
//!
//! `cargo bench -p vsgrasp --bench perception`
#![allow(non_snake_case)]

use std::collections::HashMap;
use std::time::Instant;

use controller::control::ibvs::{ibvs_velocity, FeaturePair};
use controller::control::{desired_camera_pose, goal_footprint, predict_goal_features};
use criterion::{criterion_group, criterion_main, Criterion};
use hal::{panda, DepthImage, Intrinsics, RgbImage};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use perception::features::{
    extract_features, make_detector, AkazeConfig, DetectorConfig, ExtractionConfig,
    ExtractionInput, FeatureSet, MaskRule, OrbConfig, RoiPx,
};
use perception::matching::{match_features, MatcherConfig};
use perception::tracker::{Tracker, TrackerConfig};
use sim_hal::{SimConfig, SimWorld};

struct Scenario {
    k: Intrinsics,
    theta_f: FeatureSet,
    /// Goal pixel of each Θᶠ feature that has one.
    goal_px: HashMap<usize, Point2<f64>>,
    /// Frames along the straight-line approach from Handover (25 cm) to the grasp pose.
    frames: Vec<RgbImage>,
    /// The Handover frame, its depth, object mask and goal footprint (the one full extraction
    /// with depth, at the switch to IBVS).
    handover: (RgbImage, DepthImage, MaskRule, Option<[Point2<f64>; 4]>),
    handover_config: ExtractionConfig,
}

fn scenario(detector: DetectorConfig) -> Scenario {
    let k = Intrinsics::d415_640x480();
    let w = SimWorld::new(SimConfig {
        object: "tea_box".into(),
        seed: 3,
        ..SimConfig::default()
    })
    .unwrap();
    let top = w.object_pose() * Point3::new(0.0, 0.0, w.object().shape.height_m());
    let rot = w.camera_above_object(0.5).rotation;
    let world_T_ref = Isometry3::from_parts(
        Translation3::from(top.coords - rot * Vector3::z() * 0.25),
        rot,
    );
    let ready = panda::base_T_ee(&panda::Q_READY_RAD).rotation;
    let base_T_grasp =
        Isometry3::from_parts(Translation3::from(top.coords - Vector3::z() * 0.02), ready);
    let cam_T_grasp = world_T_ref.inverse() * base_T_grasp;
    let cam_T_goal = desired_camera_pose(&cam_T_grasp, &w.ee_T_cam());
    let rb = w.render_view(&world_T_ref);
    let cam_T_world = world_T_ref.inverse();
    let n = cam_T_world.rotation * Vector3::z_axis();
    let footprint = goal_footprint(&k, &cam_T_goal, cam_T_grasp.translation.z - 0.02);
    let cfg = ExtractionConfig {
        n_features: 300,
        min_in_goal_view: 120,
        detector,
        max_size_px: match detector {
            DetectorConfig::Sift(_) => Some(12.0),
            _ => None,
        },
        ..ExtractionConfig::default()
    };
    let mut det = make_detector(&cfg.detector).unwrap();
    let mask = MaskRule::AboveTable {
        cam_normal: n,
        offset_m: n.dot(&(cam_T_world * Point3::origin()).coords),
        min_height_m: 0.005,
    };
    let input = ExtractionInput {
        image: &rb.color,
        depth: Some(&rb.depth),
        intrinsics: &k,
        mask,
        roi: None,
        scale: 1.0,
        goal_footprint: footprint.as_ref().map(|f| &f[..]),
    };
    let (theta_f, _) = extract_features(det.as_mut(), &cfg, &input).unwrap();
    let pred = predict_goal_features(&theta_f.features, &k, &cam_T_grasp, &w.ee_T_cam());
    let goal_px = pred.features.iter().map(|g| (g.index, g.goal_px)).collect();
    // 12 frames from Handover to 85 % of the way to the goal.
    let frames = (0..12)
        .map(|i| {
            let s = 0.85 * i as f64 / 11.0;
            let t = cam_T_goal.translation.vector * s;
            let r = UnitQuaternion::identity().slerp(&cam_T_goal.rotation, s);
            let pose = world_T_ref * Isometry3::from_parts(Translation3::from(t), r);
            w.render_view(&pose).color
        })
        .collect();
    Scenario {
        k,
        theta_f,
        goal_px,
        frames,
        handover: (rb.color.clone(), rb.depth.clone(), mask, footprint),
        handover_config: cfg,
    }
}

fn extraction(c: &mut Criterion) {
    opencv::core::set_num_threads(1).unwrap();
    let sc = scenario(DetectorConfig::default());
    let img = &sc.frames[5];
    let mut g = c.benchmark_group("extract");
    let base = ExtractionInput {
        image: img,
        depth: None,
        intrinsics: &sc.k,
        mask: MaskRule::Everything,
        roi: None,
        scale: 1.0,
        goal_footprint: None,
    };
    let cfg = |d: DetectorConfig| ExtractionConfig {
        n_features: 500,
        min_in_goal_view: 0,
        detector: d,
        max_size_px: match d {
            DetectorConfig::Sift(_) => Some(12.0),
            _ => None,
        },
        ..ExtractionConfig::default()
    };
    // The object ROI: bounding box of the tea box's matches in this frame.
    let mut det = make_detector(&DetectorConfig::default()).unwrap();
    let (cur, _) = extract_features(det.as_mut(), &cfg(DetectorConfig::default()), &base).unwrap();
    let (ms, _) = match_features(&sc.theta_f, &cur, &MatcherConfig::default()).unwrap();
    let roi = RoiPx::around(
        ms.iter().map(|m| cur.features[m.cur_index].p_px),
        30.0,
        640,
        480,
    )
    .unwrap();
    println!("object ROI {}x{} px", roi.width, roi.height);
    let cases: Vec<(&str, DetectorConfig, Option<RoiPx>, f64)> = vec![
        ("sift_640x480", DetectorConfig::default(), None, 1.0),
        ("sift_320x240", DetectorConfig::default(), None, 0.5),
        ("sift_roi", DetectorConfig::default(), Some(roi), 1.0),
        ("sift_roi_half", DetectorConfig::default(), Some(roi), 0.5),
        (
            "orb_640x480",
            DetectorConfig::Orb(OrbConfig::default()),
            None,
            1.0,
        ),
        (
            "orb_320x240",
            DetectorConfig::Orb(OrbConfig::default()),
            None,
            0.5,
        ),
        (
            "akaze_640x480",
            DetectorConfig::Akaze(AkazeConfig::default()),
            None,
            1.0,
        ),
        (
            "akaze_320x240",
            DetectorConfig::Akaze(AkazeConfig::default()),
            None,
            0.5,
        ),
    ];
    {
        let (img, depth, mask, fp) = &sc.handover;
        let input = ExtractionInput {
            image: img,
            depth: Some(depth),
            intrinsics: &sc.k,
            mask: *mask,
            roi: None,
            scale: 1.0,
            goal_footprint: fp.as_ref().map(|f| &f[..]),
        };
        let mut det = make_detector(&DetectorConfig::default()).unwrap();
        let (t, d) = extract_features(det.as_mut(), &sc.handover_config, &input).unwrap();
        println!(
            "handover: {} detected, {} kept, {} in goal view, {} with depth",
            d.n_detected,
            t.len(),
            d.n_selected_in_goal_view,
            d.n_with_depth
        );
        g.bench_function("sift_handover_masked_with_depth", |b| {
            b.iter(|| extract_features(det.as_mut(), &sc.handover_config, &input).unwrap())
        });
    }
    for (name, d, roi, scale) in cases {
        let mut det = make_detector(&d).unwrap();
        let c = cfg(d);
        let input = ExtractionInput { roi, scale, ..base };
        g.bench_function(name, |b| {
            b.iter(|| extract_features(det.as_mut(), &c, &input).unwrap())
        });
    }
    g.finish();
}

fn matching(c: &mut Criterion) {
    opencv::core::set_num_threads(1).unwrap();
    let sc = scenario(DetectorConfig::default());
    let mut det = make_detector(&DetectorConfig::default()).unwrap();
    let cfg = ExtractionConfig {
        n_features: 500,
        min_in_goal_view: 0,
        ..ExtractionConfig::default()
    };
    let input = ExtractionInput {
        image: &sc.frames[5],
        depth: None,
        intrinsics: &sc.k,
        mask: MaskRule::Everything,
        roi: None,
        scale: 1.0,
        goal_footprint: None,
    };
    let (cur, _) = extract_features(det.as_mut(), &cfg, &input).unwrap();
    let (_, d) = match_features(&sc.theta_f, &cur, &MatcherConfig::default()).unwrap();
    println!(
        "hierarchy {}x{}: ratio {} dup {} loop {} ransac {} grid {}",
        d.n_reference,
        d.n_current,
        d.after_ratio,
        d.after_duplicates,
        d.after_loop,
        d.after_ransac,
        d.after_grid
    );
    c.bench_function("match/hierarchy_sift_300x500", |b| {
        b.iter(|| match_features(&sc.theta_f, &cur, &MatcherConfig::default()).unwrap())
    });
}

/// One IBVS cycle: track (ROI + level planning, extraction, matching), then the control law on
/// the matched goal features with Z fixed at 5 cm as in the paper.
fn ibvs_step(tracker: &mut Tracker, sc: &Scenario, img: &RgbImage) -> (usize, f64, f64, f64) {
    let r = tracker.track(img, &sc.k).unwrap();
    let pairs: Vec<FeaturePair> = r
        .matched_points()
        .into_iter()
        .filter_map(|(i, p)| {
            sc.goal_px.get(&i).map(|g| FeaturePair {
                current_px: p,
                goal_px: *g,
                depth_m: 0.05,
            })
        })
        .collect();
    std::hint::black_box(ibvs_velocity(&sc.k, &pairs, 0.5, 3, 1e6).ok());
    let d = r.diagnostics;
    (
        pairs.len(),
        d.extraction.t_total_ms,
        d.matching.t_total_ms,
        d.scale,
    )
}

fn step(c: &mut Criterion) {
    opencv::core::set_num_threads(1).unwrap();
    let designs: Vec<(&str, DetectorConfig, TrackerConfig)> = vec![
        (
            "sift_full_res",
            DetectorConfig::default(),
            TrackerConfig {
                max_detect_px: 640 * 480,
                min_scale: 1.0,
                roi_margin_px: 1e4,
                ..TrackerConfig::default()
            },
        ),
        (
            "sift_designed",
            DetectorConfig::default(),
            TrackerConfig::default(),
        ),
        (
            "orb_designed",
            DetectorConfig::Orb(OrbConfig::default()),
            TrackerConfig {
                extraction: ExtractionConfig {
                    n_features: 500,
                    min_in_goal_view: 0,
                    max_size_px: None,
                    detector: DetectorConfig::Orb(OrbConfig::default()),
                    ..ExtractionConfig::default()
                },
                ..TrackerConfig::default()
            },
        ),
        (
            "akaze_designed",
            DetectorConfig::Akaze(AkazeConfig::default()),
            TrackerConfig {
                extraction: ExtractionConfig {
                    n_features: 500,
                    min_in_goal_view: 0,
                    max_size_px: None,
                    detector: DetectorConfig::Akaze(AkazeConfig::default()),
                    ..ExtractionConfig::default()
                },
                ..TrackerConfig::default()
            },
        ),
    ];
    let mut g = c.benchmark_group("step");
    for (name, det_cfg, tcfg) in designs {
        let sc = scenario(det_cfg);
        // Tail latency over the approach, 5 passes.
        let mut times = Vec::new();
        let mut min_matches = usize::MAX;
        let mut stage = (0.0, 0.0);
        for _ in 0..5 {
            let mut tracker =
                Tracker::new(make_detector(&det_cfg).unwrap(), sc.theta_f.clone(), tcfg).unwrap();
            for img in &sc.frames {
                let t = Instant::now();
                let (n, te, tm, _) = ibvs_step(&mut tracker, &sc, img);
                times.push(t.elapsed().as_secs_f64() * 1e3);
                min_matches = min_matches.min(n);
                stage.0 += te;
                stage.1 += tm;
            }
        }
        let n = times.len() as f64;
        times.sort_by(f64::total_cmp);
        let pct = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
        println!(
            "{name}: step p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms | mean extraction {:.1} ms, matching {:.1} ms | fewest goal-matched features {min_matches}",
            pct(0.5),
            pct(0.95),
            pct(1.0),
            stage.0 / n,
            stage.1 / n
        );
        let mut tracker =
            Tracker::new(make_detector(&det_cfg).unwrap(), sc.theta_f.clone(), tcfg).unwrap();
        let mut i = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                let img = &sc.frames[i % sc.frames.len()];
                if i % sc.frames.len() == 0 {
                    tracker.reset();
                }
                i += 1;
                ibvs_step(&mut tracker, &sc, img)
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = extraction, matching, step
}
criterion_main!(benches);
