//! Perception on exact synthetic views of a textured plane (ground truth from the plane's
//! homography): matching accuracy, removal of injected wrong matches, goal prediction, the
//! goal-view quota, blob targets and the tracker. Run with `--nocapture` to see the figures.
#![allow(non_snake_case)]

use controller::control::{desired_camera_pose, goal_footprint, predict_goal_features};
use hal::Intrinsics;
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use perception::blobs::{correspond_blobs, detect_blobs, BlobConfig, BlobMatchConfig};
use perception::features::{
    extract_features, make_detector, AkazeConfig, DetectorConfig, ExtractionConfig,
    ExtractionInput, FeatureSet, MaskRule, OrbConfig,
};
use perception::matching::{
    distance_matrix, fundamental_ransac, loop_constraint, match_features, nearest_neighbours,
    ratio_test, remove_duplicates, MatcherConfig, RansacConfig,
};
use perception::synthetic::{blob_target, PlanarScene};
use perception::tracker::{Tracker, TrackerConfig};

fn intr() -> Intrinsics {
    Intrinsics::d415_640x480()
}

fn scene() -> PlanarScene {
    PlanarScene::procedural(11, 3000, 0.0001).unwrap()
}

/// Reference (Handover-like) camera 25 cm above the plane, slightly off-centre.
fn world_T_ref() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.004, -0.003, -0.25),
        UnitQuaternion::identity(),
    )
}

fn extract(
    scene: &PlanarScene,
    world_T_cam: &Isometry3<f64>,
    config: &ExtractionConfig,
    footprint: Option<&[Point2<f64>]>,
) -> FeatureSet {
    let k = intr();
    let (rgb, depth) = scene.render(&k, world_T_cam).unwrap();
    let mut det = make_detector(&config.detector).unwrap();
    let input = ExtractionInput {
        image: &rgb,
        depth: Some(&depth),
        intrinsics: &k,
        mask: MaskRule::Everything,
        roi: None,
        scale: 1.0,
        goal_footprint: footprint,
    };
    extract_features(det.as_mut(), config, &input).unwrap().0
}

/// Pixel error of each match against the plane's exact transfer.
fn match_errors(
    reference: &FeatureSet,
    current: &FeatureSet,
    matches: &[perception::matching::Match],
    world_T_a: &Isometry3<f64>,
    world_T_b: &Isometry3<f64>,
) -> Vec<f64> {
    matches
        .iter()
        .map(|m| {
            let truth = PlanarScene::transfer(
                &intr(),
                world_T_a,
                world_T_b,
                &reference.features[m.ref_index].p_px,
            )
            .unwrap();
            (current.features[m.cur_index].p_px - truth).norm()
        })
        .collect()
}

/// Camera moved 2–8 cm closer and rotated up to 30° (about the optical axis and tilted).
fn test_motions() -> Vec<(&'static str, Isometry3<f64>)> {
    let m = |dz: f64, roll: f64, pitch: f64, yaw: f64, dx: f64| {
        world_T_ref()
            * Isometry3::from_parts(
                Translation3::new(dx, 0.0, dz),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            )
    };
    let d = std::f64::consts::PI / 180.0;
    vec![
        ("2 cm closer", m(0.02, 0.0, 0.0, 0.0, 0.0)),
        (
            "5 cm closer, 15° about axis",
            m(0.05, 0.0, 0.0, 15.0 * d, 0.01),
        ),
        (
            "8 cm closer, 30° about axis",
            m(0.08, 0.0, 0.0, 30.0 * d, 0.0),
        ),
        ("4 cm closer, 20° tilt", m(0.04, 20.0 * d, 0.0, 0.0, 0.0)),
        (
            "6 cm closer, 15° tilt + 20° yaw",
            m(0.06, 0.0, 15.0 * d, 20.0 * d, 0.0),
        ),
    ]
}

#[test]
fn sift_hierarchy_is_accurate_on_plane_views() {
    let scene = scene();
    let cfg = ExtractionConfig {
        n_features: 500,
        min_in_goal_view: 0,
        ..Default::default()
    };
    let reference = extract(&scene, &world_T_ref(), &cfg, None);
    assert!(reference.len() >= 300, "only {} features", reference.len());
    for (name, world_T_cur) in test_motions() {
        let current = extract(&scene, &world_T_cur, &cfg, None);
        let (matches, d) = match_features(&reference, &current, &MatcherConfig::default()).unwrap();
        let err = match_errors(&reference, &current, &matches, &world_T_ref(), &world_T_cur);
        let good = err.iter().filter(|e| **e <= 2.0).count();
        println!(
            "{name:32} ref {} cur {} | ratio {} dup {} loop {} ransac {} grid {} | within 2 px {}/{} | t {:.1} ms",
            d.n_reference, d.n_current, d.after_ratio, d.after_duplicates, d.after_loop,
            d.after_ransac, d.after_grid, good, matches.len(), d.t_total_ms
        );
        assert!(
            matches.len() >= 12,
            "{name}: only {} matches",
            matches.len()
        );
        assert!(
            good as f64 >= 0.99 * matches.len() as f64,
            "{name}: {good}/{} within 2 px",
            matches.len()
        );
        assert!(d.after_ratio >= d.after_duplicates && d.after_duplicates >= d.after_loop);
        assert!(d.after_loop >= d.after_ransac && d.after_ransac >= d.after_grid);
    }
}

/// Wrong matches injected with copies of reference descriptors at wrong places pass the ratio
/// test, the duplicate check and the loop constraint (they are exact descriptor matches) and are
/// removed by the fundamental-matrix RANSAC.
#[test]
fn ransac_removes_injected_wrong_matches() {
    let scene = scene();
    let cfg = ExtractionConfig {
        n_features: 400,
        min_in_goal_view: 0,
        ..Default::default()
    };
    let (_, world_T_cur) = test_motions()[1];
    let reference = extract(&scene, &world_T_ref(), &cfg, None);
    let mut current = extract(&scene, &world_T_cur, &cfg, None);
    let perception::features::Descriptors::Float { dim, data } = &mut current.descriptors else {
        panic!("SIFT descriptors are float");
    };
    let perception::features::Descriptors::Float { data: ref_data, .. } = &reference.descriptors
    else {
        panic!("SIFT descriptors are float");
    };
    let n_inject = 10;
    let mut injected = Vec::new();
    for k in 0..n_inject {
        let ri = 7 + 23 * k;
        data.extend_from_slice(&ref_data[ri * *dim..(ri + 1) * *dim]);
        let mut f = current.features[0];
        // A place far from where feature ri really appears.
        f.p_px = Point2::new(30.0 + 57.0 * k as f64, 420.0 - 31.0 * k as f64);
        current.features.push(f);
        injected.push((ri, current.features.len() - 1));
    }
    let dm = distance_matrix(&reference.descriptors, &current.descriptors).unwrap();
    let m1 = ratio_test(&nearest_neighbours(&dm), 0.8);
    let m2 = remove_duplicates(&m1, &reference, &current, 5.0);
    let m3 = loop_constraint(&m2, &dm);
    let is_injected =
        |m: &perception::matching::Match| injected.contains(&(m.ref_index, m.cur_index));
    let survived_loop = m3.iter().filter(|m| is_injected(m)).count();
    let out = fundamental_ransac(&m3, &reference, &current, &RansacConfig::default()).unwrap();
    let survived_ransac = out.inliers.iter().filter(|m| is_injected(m)).count();
    let err = match_errors(
        &reference,
        &current,
        &out.inliers,
        &world_T_ref(),
        &world_T_cur,
    );
    println!(
        "injected {n_inject}: after loop {survived_loop}, after RANSAC {survived_ransac}; \
         RANSAC kept {} of {} (worst error {:.2} px)",
        out.inliers.len(),
        m3.len(),
        err.iter().cloned().fold(0.0, f64::max)
    );
    assert!(
        survived_loop >= n_inject - 2,
        "injection did not reach RANSAC"
    );
    assert_eq!(survived_ransac, 0);
    assert!(out.fundamental.is_some());
}

/// Goal prediction on a plane: Θᶠ with exact depth, predicted goal pixels against the exact
/// projection of the same plane points into the goal camera, and against where SIFT finds the
/// matched features in the rendered goal view.
#[test]
fn goal_prediction_on_plane() {
    let k = intr();
    let scene = scene();
    // Hand-eye: camera 6 cm behind and 5 cm above the fingertip frame, looking along its z.
    let ee_T_cam = Isometry3::from_parts(
        Translation3::new(0.0, 0.05, -0.06),
        UnitQuaternion::identity(),
    );
    // Grasp on the plane, 2 cm off the optical axis, rotated 25° about the view axis.
    let cam_T_grasp = Isometry3::from_parts(
        Translation3::new(0.02, -0.045, 0.25),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 25f64.to_radians()),
    );
    let cam_T_goal = desired_camera_pose(&cam_T_grasp, &ee_T_cam);
    let world_T_goal = world_T_ref() * cam_T_goal;
    let footprint = goal_footprint(&k, &cam_T_goal, 0.25).unwrap();
    let cfg = ExtractionConfig {
        n_features: 300,
        min_in_goal_view: 120,
        ..Default::default()
    };
    let theta_f = extract(&scene, &world_T_ref(), &cfg, Some(&footprint));
    let pred = predict_goal_features(&theta_f.features, &k, &cam_T_grasp, &ee_T_cam);
    println!(
        "goal prediction: {} of {} kept (outside {}, behind {}, no depth {})",
        pred.features.len(),
        pred.n_input,
        pred.dropped_outside,
        pred.dropped_behind,
        pred.dropped_no_depth
    );
    assert!(pred.features.len() >= 50);
    let mut worst: f64 = 0.0;
    for g in &pred.features {
        let truth = PlanarScene::transfer(
            &k,
            &world_T_ref(),
            &world_T_goal,
            &theta_f.features[g.index].p_px,
        )
        .unwrap();
        worst = worst.max((g.goal_px - truth).norm());
        assert!((g.goal_depth_m - 0.25 + cam_T_goal.translation.z).abs() < 1e-6);
    }
    println!("goal prediction vs exact projection: worst {worst:.2e} px");
    assert!(worst < 0.5);

    // Where SIFT sees them in the rendered goal view (3.6x closer).
    let goal = extract(
        &scene,
        &world_T_goal,
        &ExtractionConfig {
            n_features: 800,
            min_in_goal_view: 0,
            ..Default::default()
        },
        None,
    );
    let (matches, d) = match_features(&theta_f, &goal, &MatcherConfig::default()).unwrap();
    let mut errs: Vec<f64> = matches
        .iter()
        .filter_map(|m| {
            let g = pred.features.iter().find(|g| g.index == m.ref_index)?;
            Some((goal.features[m.cur_index].p_px - g.goal_px).norm())
        })
        .collect();
    errs.sort_by(f64::total_cmp);
    println!(
        "at goal: {} matches (ratio {} loop {} ransac {}), SIFT-vs-predicted median {:.2} px, p90 {:.2} px",
        matches.len(),
        d.after_ratio,
        d.after_loop,
        d.after_ransac,
        errs.get(errs.len() / 2).copied().unwrap_or(f64::NAN),
        errs.get(errs.len() * 9 / 10).copied().unwrap_or(f64::NAN)
    );
    assert!(
        matches.len() >= 12,
        "only {} matches at the goal",
        matches.len()
    );
}

/// The quota keeps enough features inside the small goal footprint; without it, the strongest
/// features elsewhere crowd them out.
#[test]
fn goal_view_quota_keeps_features_in_footprint() {
    let k = intr();
    let scene = scene();
    let cam_T_goal = Isometry3::translation(0.03, 0.02, 0.18);
    let footprint = goal_footprint(&k, &cam_T_goal, 0.25).unwrap();
    let (rgb, depth) = scene.render(&k, &world_T_ref()).unwrap();
    let run = |quota: usize| {
        let cfg = ExtractionConfig {
            n_features: 150,
            min_in_goal_view: quota,
            ..Default::default()
        };
        let mut det = make_detector(&cfg.detector).unwrap();
        let input = ExtractionInput {
            image: &rgb,
            depth: Some(&depth),
            intrinsics: &k,
            mask: MaskRule::Everything,
            roi: None,
            scale: 1.0,
            goal_footprint: Some(&footprint),
        };
        extract_features(det.as_mut(), &cfg, &input).unwrap().1
    };
    let without = run(0);
    let with = run(80);
    println!(
        "footprint holds {} detections; selected inside: {} without quota, {} with quota 80",
        with.n_detected_in_goal_view, without.n_selected_in_goal_view, with.n_selected_in_goal_view
    );
    assert_eq!(with.n_selected, 150);
    assert!(with.n_selected_in_goal_view >= 80.min(with.n_detected_in_goal_view));
    assert!(with.n_selected_in_goal_view > without.n_selected_in_goal_view);
    assert_eq!(with.n_with_depth, 150);
}

/// ORB and AKAZE behind the same trait also match the plane views (fewer survive).
#[test]
fn orb_and_akaze_match_behind_the_same_trait() {
    let scene = scene();
    let (_, world_T_cur) = test_motions()[1];
    for det in [
        DetectorConfig::Orb(OrbConfig::default()),
        DetectorConfig::Akaze(AkazeConfig::default()),
    ] {
        // Keypoint sizes are detector-specific (ORB: patch size x level scale), so no size cap.
        let cfg = ExtractionConfig {
            n_features: 500,
            min_in_goal_view: 0,
            max_size_px: None,
            detector: det,
            ..Default::default()
        };
        let reference = extract(&scene, &world_T_ref(), &cfg, None);
        let current = extract(&scene, &world_T_cur, &cfg, None);
        let (matches, d) = match_features(&reference, &current, &MatcherConfig::default()).unwrap();
        let err = match_errors(&reference, &current, &matches, &world_T_ref(), &world_T_cur);
        let good = err.iter().filter(|e| **e <= 2.0).count();
        println!(
            "{:?}: ref {} cur {} final {} within 2 px {}",
            reference.kind,
            reference.len(),
            current.len(),
            d.after_grid,
            good
        );
        assert!(matches.len() >= 12);
        assert!(good as f64 >= 0.95 * matches.len() as f64);
    }
}

/// Tracker over an approach: frames moving from 25 cm to 9 cm; after the first frame it works in
/// an ROI and at a coarser level, and its matches stay correct.
#[test]
fn tracker_follows_an_approach_with_roi_and_pyramid() {
    let k = intr();
    let scene = scene();
    let cfg = ExtractionConfig {
        n_features: 300,
        min_in_goal_view: 0,
        ..Default::default()
    };
    let reference = extract(&scene, &world_T_ref(), &cfg, None);
    let det = make_detector(&cfg.detector).unwrap();
    let mut tracker = Tracker::new(det, reference.clone(), TrackerConfig::default()).unwrap();
    for step in 0..8 {
        let dz = 0.02 * step as f64;
        let world_T_cur = world_T_ref()
            * Isometry3::from_parts(
                Translation3::new(0.002 * step as f64, 0.0, dz),
                UnitQuaternion::from_scaled_axis(Vector3::z() * 0.03 * step as f64),
            );
        let (rgb, _) = scene.render(&k, &world_T_cur).unwrap();
        let r = tracker.track(&rgb, &k).unwrap();
        let err = match_errors(
            &reference,
            &r.current,
            &r.matches,
            &world_T_ref(),
            &world_T_cur,
        );
        let good = err.iter().filter(|e| **e <= 2.0).count();
        let d = &r.diagnostics;
        println!(
            "z {:.2} m: roi {}x{} scale {:.2} detected {} matches {} good {} worst {:.2} t {:.1} ms",
            0.25 - dz,
            d.roi.width,
            d.roi.height,
            d.scale,
            d.extraction.n_detected,
            r.matches.len(),
            good,
            err.iter().cloned().fold(0.0, f64::max),
            d.t_total_ms
        );
        assert!(
            r.matches.len() >= 12,
            "step {step}: {} matches",
            r.matches.len()
        );
        // Detection at scale s localises to about a detection pixel: 2 px at full resolution
        // for nearly all matches, and none beyond 2/s px.
        assert!(good as f64 >= 0.95 * r.matches.len() as f64);
        assert!(err.iter().all(|e| *e <= 2.0 / d.scale));
        assert!(d.scale <= 0.71, "detection exceeded the pixel budget");
    }
}

/// Experiment 1 target: all blobs found and corresponded by identity under random poses of the
/// sheet within the view.
#[test]
fn blob_target_under_random_poses() {
    let k = intr();
    // A4 at 0.5 mm per texel: 420 x 594 texels.
    let texel = 0.0005;
    // A 3 x 2 layout around the sheet centre, 55 mm apart.
    let discs = vec![
        (Point2::new(100.0, 240.0), 40.0),
        (Point2::new(320.0, 240.0), 25.0),
        (Point2::new(320.0, 355.0), 14.0),
    ];
    let square = |c: Point2<f64>, h: f64| {
        vec![
            Point2::new(c.x - h, c.y - h),
            Point2::new(c.x + h, c.y - h),
            Point2::new(c.x + h, c.y + h),
            Point2::new(c.x - h, c.y + h),
        ]
    };
    let triangle = |c: Point2<f64>, r: f64| {
        (0..3)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / 3.0 - std::f64::consts::FRAC_PI_2;
                Point2::new(c.x + r * a.cos(), c.y + r * a.sin())
            })
            .collect::<Vec<_>>()
    };
    let bar = vec![
        Point2::new(160.0, 340.0),
        Point2::new(260.0, 340.0),
        Point2::new(260.0, 370.0),
        Point2::new(160.0, 370.0),
    ];
    let polygons = vec![
        square(Point2::new(210.0, 240.0), 32.0),
        triangle(Point2::new(100.0, 355.0), 50.0),
        bar,
    ];
    let border = 200;
    let target = blob_target((420, 594), border, texel, &discs, &polygons).unwrap();
    // Texel -> world of each blob's centre (discs: centre; polygons: vertex mean, which is
    // the area centroid for these regular shapes and the rectangle).
    let centre_world =
        |p: Point2<f64>| target.texel_to_world(p.x + border as f64, p.y + border as f64);
    let mut centres: Vec<nalgebra::Point3<f64>> =
        discs.iter().map(|(c, _)| centre_world(*c)).collect();
    for poly in &polygons {
        let n = poly.len() as f64;
        let m = poly
            .iter()
            .fold(Point2::origin(), |a: Point2<f64>, p| a + p.coords / n);
        centres.push(centre_world(m));
    }

    // Reference: 40 cm above the sheet centre (Experiment 1 start).
    let world_T_ref = Isometry3::translation(0.0, 0.0, -0.40);
    let (rgb0, _) = target.render(&k, &world_T_ref).unwrap();
    let (ref_blobs, d0) = detect_blobs(&rgb0, &BlobConfig::default()).unwrap();
    println!(
        "{d0:?} {:?}",
        ref_blobs
            .iter()
            .map(|b| (b.area_px, b.circularity))
            .collect::<Vec<_>>()
    );
    assert_eq!(ref_blobs.len(), 6, "reference view: {d0:?}");

    let mut state = 12345u64;
    let mut rnd = |lo: f64, hi: f64| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    let mut tested = 0;
    let mut attempts = 0;
    while tested < 20 {
        attempts += 1;
        assert!(attempts < 5000, "could not place the target in view");
        let world_T_cam = Isometry3::from_parts(
            Translation3::new(rnd(-0.04, 0.04), rnd(-0.04, 0.04), -rnd(0.22, 0.45)),
            UnitQuaternion::from_euler_angles(rnd(-0.2, 0.2), rnd(-0.2, 0.2), rnd(-3.1, 3.1)),
        );
        // Only poses with every blob well inside the view.
        let in_view = centres.iter().all(|c| {
            k.project(&(world_T_cam.inverse() * c))
                .is_some_and(|p| p.x > 70.0 && p.y > 70.0 && p.x < 570.0 && p.y < 410.0)
        });
        if !in_view {
            continue;
        }
        let (rgb, _) = target.render(&k, &world_T_cam).unwrap();
        let (blobs, d) = detect_blobs(&rgb, &BlobConfig::default()).unwrap();
        assert_eq!(blobs.len(), 6, "pose {tested}: {d:?}");
        let corr = correspond_blobs(&ref_blobs, &blobs, &BlobMatchConfig::default());
        assert_eq!(corr.len(), 6);
        for c in &corr {
            // Identity check: the reference blob's true centre seen from the new pose must be
            // where the corresponded blob is (perspective shifts area centroids by a pixel or two).
            let i = (0..6)
                .min_by(|&a, &b| {
                    let pa = k.project(&(world_T_ref.inverse() * centres[a])).unwrap();
                    let pb = k.project(&(world_T_ref.inverse() * centres[b])).unwrap();
                    (pa - ref_blobs[c.ref_index].centroid_px)
                        .norm()
                        .total_cmp(&(pb - ref_blobs[c.ref_index].centroid_px).norm())
                })
                .unwrap();
            let truth = k.project(&(world_T_cam.inverse() * centres[i])).unwrap();
            let e = (blobs[c.cur_index].centroid_px - truth).norm();
            assert!(
                e < 4.0,
                "pose {tested}: blob {i} corresponded {e:.1} px away"
            );
        }
        tested += 1;
    }
}
