//! Perception against the simulator's renderer (`sim_hal`), with ground truth from its exact
//! geometry: matching accuracy per object and per step (done-when item 1), goal prediction
//! without and with depth noise (item 2) and the printed blob target (item 4). Run with
//! `--nocapture --test-threads=1` to see the tables.
#![allow(non_snake_case)]

use controller::control::{desired_camera_pose, goal_footprint, predict_goal_features};
use hal::{panda, DepthImage, Intrinsics};
use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use perception::blobs::{correspond_blobs, detect_blobs, BlobConfig, BlobMatchConfig};
use perception::features::{
    extract_features, make_detector, ExtractionConfig, ExtractionInput, FeatureSet, MaskRule,
};
use perception::matching::{
    distance_matrix, fundamental_ransac, grid_filter, loop_constraint, nearest_neighbours,
    ratio_test, remove_duplicates, Match, MatcherConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_hal::objects::{LOW_TEXTURE_OBJECTS, OBJECT_NAMES};
use sim_hal::render::{surface_object, RenderBuffers, SurfaceId};
use sim_hal::{SimConfig, SimWorld};

const HANDOVER_M: f64 = 0.25;

fn world(object: &str) -> SimWorld {
    SimWorld::new(SimConfig {
        object: object.into(),
        seed: 3,
        ..SimConfig::default()
    })
    .unwrap()
}

/// Top centre of the object, world frame.
fn top_centre(w: &SimWorld) -> Point3<f64> {
    w.object_pose() * Point3::new(0.0, 0.0, w.object().shape.height_m())
}

/// The camera as the arm holds it (hand pointing down), looking at the top centre from
/// `dist_m` along its optical axis.
fn camera_at(w: &SimWorld, dist_m: f64) -> Isometry3<f64> {
    let rot = w.camera_above_object(0.5).rotation;
    let axis = rot * Vector3::z();
    Isometry3::from_parts(
        Translation3::from(top_centre(w).coords - axis * dist_m),
        rot,
    )
}

/// The table plane `{P : n·P = offset}` in the camera frame (`n` up), from the camera pose
/// (odometry) and the table height.
fn table_plane(w: &SimWorld, world_T_cam: &Isometry3<f64>) -> (Unit<Vector3<f64>>, f64) {
    let cam_T_world = world_T_cam.inverse();
    let n = cam_T_world.rotation * Vector3::z_axis();
    let p0 = cam_T_world * Point3::new(0.0, 0.0, w.config().table_height_m);
    (n, n.dot(&p0.coords))
}

fn table_mask(w: &SimWorld, world_T_cam: &Isometry3<f64>) -> MaskRule {
    let (cam_normal, offset_m) = table_plane(w, world_T_cam);
    MaskRule::AboveTable {
        cam_normal,
        offset_m,
        min_height_m: 0.005,
    }
}

fn extract(
    buffers: &RenderBuffers,
    depth: Option<&DepthImage>,
    mask: MaskRule,
    config: &ExtractionConfig,
    footprint: Option<&[Point2<f64>]>,
) -> FeatureSet {
    let k = Intrinsics::d415_640x480();
    let mut det = make_detector(&config.detector).unwrap();
    let input = ExtractionInput {
        image: &buffers.color,
        depth,
        intrinsics: &k,
        mask,
        roi: None,
        scale: 1.0,
        goal_footprint: footprint,
    };
    extract_features(det.as_mut(), config, &input).unwrap().0
}

/// Θ of a whole image detected at `scale` (pyramid level), no mask, no depth.
fn extract_scaled(buffers: &RenderBuffers, scale: f64, config: &ExtractionConfig) -> FeatureSet {
    let k = Intrinsics::d415_640x480();
    let mut det = make_detector(&config.detector).unwrap();
    let input = ExtractionInput {
        image: &buffers.color,
        depth: None,
        intrinsics: &k,
        mask: MaskRule::Everything,
        roi: None,
        scale,
        goal_footprint: None,
    };
    extract_features(det.as_mut(), config, &input).unwrap().0
}

/// Surface point under sub-pixel `p`: exact where the four neighbouring pixels see one object
/// surface (see [`exact_surface_point`]); on an edge, the nearest pixel's surface and depth.
fn surface_point(
    buffers: &RenderBuffers,
    world_T_cam: &Isometry3<f64>,
    p: &Point2<f64>,
) -> Option<(Point3<f64>, SurfaceId)> {
    exact_surface_point(buffers, world_T_cam, p).or_else(|| {
        let k = Intrinsics::d415_640x480();
        if !k.contains(p) {
            return None;
        }
        let i = (p.y.round() as u32 * k.width_px + p.x.round() as u32) as usize;
        let s = buffers.surface[i];
        surface_object(s)?;
        let z = buffers.depth.data_m[i];
        z.is_finite().then(|| {
            let cam_p = Point3::from(k.pixel_ray(p.x, p.y) * z as f64);
            (world_T_cam * cam_p, s)
        })
    })
}

/// Exact surface point under sub-pixel `p`: inverse depth is affine in the image over a plane,
/// so it is interpolated bilinearly when the four neighbouring pixels see the same object
/// surface. Returns the world point and the surface id.
fn exact_surface_point(
    buffers: &RenderBuffers,
    world_T_cam: &Isometry3<f64>,
    p: &Point2<f64>,
) -> Option<(Point3<f64>, SurfaceId)> {
    let k = Intrinsics::d415_640x480();
    let (u0, v0) = (p.x.floor(), p.y.floor());
    if u0 < 0.0 || v0 < 0.0 || u0 + 1.0 >= k.width_px as f64 || v0 + 1.0 >= k.height_px as f64 {
        return None;
    }
    let (fu, fv) = (p.x - u0, p.y - v0);
    let mut inv = 0.0;
    let mut id = None;
    for (du, dv, wgt) in [
        (0, 0, (1.0 - fu) * (1.0 - fv)),
        (1, 0, fu * (1.0 - fv)),
        (0, 1, (1.0 - fu) * fv),
        (1, 1, fu * fv),
    ] {
        let i = ((v0 as u32 + dv) * k.width_px + u0 as u32 + du) as usize;
        let s = buffers.surface[i];
        surface_object(s)?;
        if id.is_some_and(|x| x != s) {
            return None;
        }
        id = Some(s);
        let z = buffers.depth.data_m[i];
        if !z.is_finite() {
            return None;
        }
        inv += wgt / z as f64;
    }
    let cam_p = Point3::from(k.pixel_ray(p.x, p.y) / inv);
    Some((world_T_cam * cam_p, id?))
}

/// Independent truth for goal prediction: the pixel ray through `p` intersected analytically
/// with the object's solid (box slabs, or cylinder side and top cap) in the object frame.
fn ray_cast_object(
    w: &SimWorld,
    world_T_cam: &Isometry3<f64>,
    p: &Point2<f64>,
) -> Option<Point3<f64>> {
    let k = Intrinsics::d415_640x480();
    let obj_T_cam = w.object_pose().inverse() * world_T_cam;
    let o = obj_T_cam.translation.vector;
    let d = obj_T_cam.rotation * k.pixel_ray(p.x, p.y);
    let t = match w.object().shape {
        sim_hal::objects::Shape::Box { size_m } => {
            let lo = Vector3::new(-size_m[0] / 2.0, -size_m[1] / 2.0, 0.0);
            let hi = Vector3::new(size_m[0] / 2.0, size_m[1] / 2.0, size_m[2]);
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            (t0 <= t1).then_some(t0)?
        }
        sim_hal::objects::Shape::Cylinder { radius_m, height_m } => {
            let top = (height_m - o.z) / d.z;
            let q = o + d * top;
            let a = d.x * d.x + d.y * d.y;
            let b = 2.0 * (o.x * d.x + o.y * d.y);
            let c = o.x * o.x + o.y * o.y - radius_m * radius_m;
            let side = (b * b - 4.0 * a * c).sqrt();
            let ts = (-b - side) / (2.0 * a);
            let zs = o.z + d.z * ts;
            if top > 0.0 && q.x * q.x + q.y * q.y <= radius_m * radius_m {
                top
            } else if ts > 0.0 && (0.0..=height_m).contains(&zs) {
                ts
            } else {
                return None;
            }
        }
        sim_hal::objects::Shape::Mesh(_) => {
            panic!("this analytic truth covers the catalogue's boxes and cylinders")
        }
    };
    Some(w.object_pose() * Point3::from(o + d * t))
}

/// Where a world point on surface `id` appears in a view, if that surface is what the view sees
/// there (not occluded, in the image).
fn visible_at(
    buffers: &RenderBuffers,
    world_T_cam: &Isometry3<f64>,
    world_p: &Point3<f64>,
    id: SurfaceId,
) -> Option<Point2<f64>> {
    let k = Intrinsics::d415_640x480();
    let q = sim_hal::render::project_world_point(world_T_cam, &k, world_p)?;
    if !k.contains(&q) {
        return None;
    }
    let i = (q.y.round() as u32 * k.width_px + q.x.round() as u32) as usize;
    (buffers.surface[i] == id).then_some(q)
}

/// Pixel error of a match against the renderer's truth; `INFINITY` when the reference point has
/// no exact surface point or is not visible in the current view (any match is then wrong).
#[allow(clippy::too_many_arguments)]
fn match_error(
    m: &Match,
    reference: &FeatureSet,
    current: &FeatureSet,
    ref_buffers: &RenderBuffers,
    world_T_ref: &Isometry3<f64>,
    cur_buffers: &RenderBuffers,
    world_T_cur: &Isometry3<f64>,
) -> f64 {
    let p = reference.features[m.ref_index].p_px;
    surface_point(ref_buffers, world_T_ref, &p)
        .and_then(|(wp, id)| visible_at(cur_buffers, world_T_cur, &wp, id))
        .map(|q| (current.features[m.cur_index].p_px - q).norm())
        .unwrap_or(f64::INFINITY)
}

/// Camera moves relative to the Handover view: `dz` closer along the optical axis, `roll_deg`
/// about it, `orbit_deg` about the camera x axis through the object's top centre.
fn moved(world_T_ref: &Isometry3<f64>, dz: f64, roll_deg: f64, orbit_deg: f64) -> Isometry3<f64> {
    let t = Vector3::new(0.0, 0.0, HANDOVER_M);
    let orbit = Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), orbit_deg.to_radians()),
    ) * Isometry3::from_parts(Translation3::from(-t), UnitQuaternion::identity());
    let closer = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, dz),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians()),
    );
    world_T_ref * orbit * closer
}

const MOTIONS: [(f64, f64, f64); 6] = [
    (0.02, 0.0, 0.0),
    (0.04, 15.0, 0.0),
    (0.06, 30.0, 0.0),
    (0.08, 0.0, 0.0),
    (0.03, 0.0, 20.0),
    (0.05, 10.0, 30.0),
];

/// Done-when item 1: every textured object at 25 cm, then from cameras 2–8 cm closer and
/// rotated up to 30°; ≥ 12 matches after all five steps and ≥ 99% of them within 2 px of the
/// renderer's true reprojection. Also counts, per step, the removed matches that were wrong.
#[test]
fn sim_objects_matching_hierarchy() {
    let cfg = ExtractionConfig {
        n_features: 300,
        min_in_goal_view: 0,
        ..Default::default()
    };
    let cur_cfg = ExtractionConfig {
        n_features: 600,
        ..cfg
    };
    let mc = MatcherConfig::default();
    let mut failures = Vec::new();
    let (mut total, mut total_good) = (0, 0);
    let mut wrong_removed_by_loop = 0;
    let mut wrong_removed_by_ransac = 0;
    println!(
        "{:12} {:>14} | {:>4} {:>4} | {:>5} {:>4} {:>4} {:>6} {:>4} | {:>9} | wrong removed: ratio dup loop ransac grid",
        "object", "motion", "ref", "cur", "ratio", "dup", "loop", "ransac", "grid", "≤2px"
    );
    for name in OBJECT_NAMES {
        let w = world(name);
        let world_T_ref = camera_at(&w, HANDOVER_M);
        let rb = w.render_view(&world_T_ref);
        let reference = extract(
            &rb,
            Some(&rb.depth),
            table_mask(&w, &world_T_ref),
            &cfg,
            None,
        );
        for (dz, roll, orbit) in MOTIONS {
            let world_T_cur = moved(&world_T_ref, dz, roll, orbit);
            let cb = w.render_view(&world_T_cur);
            let current = extract(&cb, None, MaskRule::Everything, &cur_cfg, None);
            let err = |m: &Match| {
                match_error(
                    m,
                    &reference,
                    &current,
                    &rb,
                    &world_T_ref,
                    &cb,
                    &world_T_cur,
                )
            };
            // The hierarchy step by step, to see which step removes wrong matches.
            let dm = distance_matrix(&reference.descriptors, &current.descriptors).unwrap();
            let m0 = nearest_neighbours(&dm);
            let m1 = ratio_test(&m0, mc.ratio.unwrap());
            let m2 = remove_duplicates(&m1, &reference, &current, 5.0);
            let m3 = loop_constraint(&m2, &dm);
            let m4 = fundamental_ransac(&m3, &reference, &current, &mc.ransac.unwrap())
                .unwrap()
                .inliers;
            let m5 = grid_filter(&m4, &current, (20, 20), 640, 480);
            let wrong_removed = |before: &[Match], after: &[Match]| {
                before
                    .iter()
                    .filter(|m| !after.contains(m) && err(m) > 2.0)
                    .count()
            };
            let removed = [
                wrong_removed(&m0, &m1),
                wrong_removed(&m1, &m2),
                wrong_removed(&m2, &m3),
                wrong_removed(&m3, &m4),
                wrong_removed(&m4, &m5),
            ];
            wrong_removed_by_loop += removed[2];
            wrong_removed_by_ransac += removed[3];
            let good = m5.iter().filter(|m| err(m) <= 2.0).count();
            println!(
                "{name:12} {:>14} | {:4} {:4} | {:5} {:4} {:4} {:6} {:4} | {:4}/{:<4} | {:?}",
                format!("-{:.0}cm r{roll:.0} o{orbit:.0}", dz * 100.0),
                reference.len(),
                current.len(),
                m1.len(),
                m2.len(),
                m3.len(),
                m4.len(),
                m5.len(),
                good,
                m5.len(),
                removed
            );
            let misses: Vec<f64> = m5.iter().map(err).filter(|e| *e > 2.0).collect();
            if !misses.is_empty() {
                println!("    beyond 2 px: {misses:.2?}");
            }
            if LOW_TEXTURE_OBJECTS.contains(&name) {
                continue;
            }
            total += m5.len();
            total_good += good;
            // Per view: enough matches, at most one near miss (SIFT localisation under a 30°
            // roll reaches 2.1–2.6 px), no gross mismatch.
            if m5.len() < 12 || misses.len() > 1 || misses.iter().any(|e| *e > 3.0) {
                failures.push(format!(
                    "{name} -{dz}m r{roll} o{orbit}: {good}/{}",
                    m5.len()
                ));
            }
        }
    }
    println!("wrong matches removed by the loop check: {wrong_removed_by_loop}, by RANSAC: {wrong_removed_by_ransac}");
    println!(
        "textured objects: {total_good}/{total} final matches within 2 px ({:.2} %)",
        100.0 * total_good as f64 / total as f64
    );
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(total_good as f64 >= 0.99 * total as f64);
    assert!(wrong_removed_by_loop + wrong_removed_by_ransac > 0);
}

/// The grasp the test servoes to: TCP 2 cm below the top centre, hand pointing down.
fn base_T_grasp(w: &SimWorld) -> Isometry3<f64> {
    let ready_rot = panda::base_T_ee(&panda::Q_READY_RAD).rotation;
    let (_, _, yaw) = w.object_pose().rotation.euler_angles();
    Isometry3::from_parts(
        Translation3::from(top_centre(w).coords - Vector3::z() * 0.02),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * ready_rot,
    )
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Adds the simulator's depth noise model (σ = k·Z², Gaussian) to a depth image.
fn noisy(depth: &DepthImage, k_per_m: f64, seed: u64) -> DepthImage {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = depth.clone();
    for d in out.data_m.iter_mut().filter(|d| d.is_finite()) {
        let z = *d as f64;
        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = rng.gen();
        let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        *d = (z + n * k_per_m * z * z) as f32;
    }
    out
}

/// Done-when item 2: predicted goal features against where the renderer shows those surface
/// points from the goal camera; noise-free within 0.5 px, and the distribution with depth noise.
#[test]
fn sim_goal_prediction() {
    let k = Intrinsics::d415_640x480();
    let cfg = ExtractionConfig {
        n_features: 300,
        min_in_goal_view: 120,
        ..Default::default()
    };
    println!(
        "{:12} {:>8} | {:>5} {:>7} | {:>8} {:>8} {:>8} | SIFT at goal, scale 1 | scale 0.5: matches, median, p90 px vs predicted",
        "object", "noise k", "kept", "checked", "median", "p99", "max"
    );
    for name in OBJECT_NAMES {
        if LOW_TEXTURE_OBJECTS.contains(&name) {
            continue;
        }
        let w = world(name);
        let world_T_ref = camera_at(&w, HANDOVER_M);
        let rb = w.render_view(&world_T_ref);
        let cam_T_grasp = world_T_ref.inverse() * base_T_grasp(&w);
        let cam_T_goal = desired_camera_pose(&cam_T_grasp, &w.ee_T_cam());
        let world_T_goal = world_T_ref * cam_T_goal;
        let gb = w.render_view(&world_T_goal);
        let footprint = goal_footprint(&k, &cam_T_goal, cam_T_grasp.translation.z - 0.02);
        for noise in [0.0, 0.005, 0.01, 0.02] {
            let depth = if noise > 0.0 {
                noisy(&rb.depth, noise, 7)
            } else {
                rb.depth.clone()
            };
            let theta_f = extract(
                &rb,
                Some(&depth),
                table_mask(&w, &world_T_ref),
                &cfg,
                footprint.as_ref().map(|f| &f[..]),
            );
            let pred = predict_goal_features(&theta_f.features, &k, &cam_T_grasp, &w.ee_T_cam());
            let mut errs: Vec<f64> = pred
                .features
                .iter()
                .filter_map(|g| {
                    let p = theta_f.features[g.index].p_px;
                    let (_, id) = exact_surface_point(&rb, &world_T_ref, &p)?;
                    let wp = ray_cast_object(&w, &world_T_ref, &p)?;
                    let q = visible_at(&gb, &world_T_goal, &wp, id)?;
                    Some((g.goal_px - q).norm())
                })
                .collect();
            let checked = errs.len();
            let med = percentile(&mut errs, 0.5);
            let p99 = percentile(&mut errs, 0.99);
            let max = percentile(&mut errs, 1.0);
            // Where SIFT finds the matched features in the goal image, detecting at full
            // resolution and one pyramid level down (the goal view is ~3.5x closer).
            let mut sift = Vec::new();
            let mut n_at_half = 0;
            for scale in [1.0, 0.5] {
                let goal = extract_scaled(
                    &gb,
                    scale,
                    &ExtractionConfig {
                        n_features: 800,
                        min_in_goal_view: 0,
                        ..cfg
                    },
                );
                let (matches, _) = perception::matching::match_features(
                    &theta_f,
                    &goal,
                    &MatcherConfig::default(),
                )
                .unwrap();
                let mut e: Vec<f64> = matches
                    .iter()
                    .filter_map(|m| {
                        let g = pred.features.iter().find(|g| g.index == m.ref_index)?;
                        Some((goal.features[m.cur_index].p_px - g.goal_px).norm())
                    })
                    .collect();
                n_at_half = e.len();
                sift.push(format!(
                    "{} {:.2} {:.2}",
                    e.len(),
                    percentile(&mut e, 0.5),
                    percentile(&mut e, 0.9)
                ));
            }
            println!(
                "{name:12} {noise:>8.3} | {:5} {checked:7} | {med:8.4} {p99:8.4} {max:8.4} | {} | {}",
                pred.features.len(),
                sift[0],
                sift[1]
            );
            if noise == 0.0 {
                assert!(checked >= 20, "{name}: only {checked} predictions checked");
                assert!(p99 <= 0.5, "{name}: p99 error {p99:.3} px");
                // The stored descriptors survive the ~3.5x scale change to the goal view when
                // the goal image is detected one pyramid level down.
                assert!(n_at_half >= 12, "{name}: {n_at_half} matches at the goal");
            }
        }
    }
}

/// Done-when item 4 in the simulator: the Experiment-1 sheet under random planar poses within
/// the view, from random camera heights; all six blobs found and corresponded by identity.
#[test]
fn sim_blob_target() {
    let k = Intrinsics::d415_640x480();
    let mut w = world("blob_target");
    let layout = sim_hal::targets::blob_layout();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut reference = None;
    let mut tested = 0;
    let mut attempts = 0;
    while tested < 15 {
        attempts += 1;
        assert!(attempts < 500, "could not place the sheet in view");
        let zc = w.config().motion.zone_centre_m;
        let height = if reference.is_none() {
            0.40
        } else {
            rng.gen_range(0.28..0.45)
        };
        // Camera looking at the zone centre; the sheet at a random pose around it.
        w.set_object_pose(zc[0], zc[1], 0.0);
        let world_T_cam = w.camera_above_object(height);
        w.set_object_pose(
            zc[0] + rng.gen_range(-0.05..0.05),
            zc[1] + rng.gen_range(-0.05..0.05),
            rng.gen_range(-3.1..3.1),
        );
        let truth: Vec<Option<Point2<f64>>> = layout
            .iter()
            .map(|b| {
                let p = w.object_pose() * Point3::new(b.centre_m[0], b.centre_m[1], 0.0003);
                sim_hal::render::project_world_point(&world_T_cam, &k, &p)
            })
            .collect();
        let all_in = truth
            .iter()
            .all(|t| t.is_some_and(|p| p.x > 40.0 && p.y > 40.0 && p.x < 600.0 && p.y < 440.0));
        if !all_in {
            continue;
        }
        let buffers = w.render_view(&world_T_cam);
        let (blobs, d) = detect_blobs(&buffers.color, &BlobConfig::default()).unwrap();
        assert_eq!(blobs.len(), 6, "pose {tested}: {d:?}");
        // Sizes on the sheet's plane, known from the camera pose (odometry) and the table.
        let (cam_normal, offset_m) = table_plane(&w, &world_T_cam);
        let blobs: Vec<_> = blobs
            .into_iter()
            .map(|b| {
                b.on_plane(
                    &k,
                    &cam_normal,
                    offset_m + sim_hal::targets::SHEET_THICKNESS_M,
                )
            })
            .collect();
        // Identity of each detected blob by the truth (nearest true centre).
        let identity: Vec<usize> = blobs
            .iter()
            .map(|b| {
                (0..6)
                    .min_by(|&i, &j| {
                        (truth[i].unwrap() - b.centroid_px)
                            .norm()
                            .total_cmp(&(truth[j].unwrap() - b.centroid_px).norm())
                    })
                    .unwrap()
            })
            .collect();
        match &reference {
            None => reference = Some((blobs, identity)),
            Some((ref_blobs, ref_id)) => {
                let corr = correspond_blobs(ref_blobs, &blobs, &BlobMatchConfig::default());
                for c in &corr {
                    assert_eq!(
                        ref_id[c.ref_index], identity[c.cur_index],
                        "pose {tested}: wrong identity"
                    );
                }
            }
        }
        tested += 1;
    }
}

/// The detector trade-off behind one trait: the item-1 views for SIFT, ORB and AKAZE, with the
/// full hierarchy. Prints per detector the views with ≥ 12 matches, the mean final matches and
/// the share within 2 px; every detector must keep ≥ 12 matches in most views and its surviving
/// matches must be mostly right (ORB's coarse pyramid levels localise to ~95 % within 2 px).
#[test]
fn sim_detector_comparison() {
    use perception::features::{AkazeConfig, DetectorConfig, OrbConfig};
    let detectors = [
        ("SIFT", DetectorConfig::default(), Some(12.0)),
        ("ORB", DetectorConfig::Orb(OrbConfig::default()), None),
        ("AKAZE", DetectorConfig::Akaze(AkazeConfig::default()), None),
    ];
    println!("{:6} | views ≥12 | mean final | within 2 px", "det");
    for (label, det, max_size) in detectors {
        let cfg = ExtractionConfig {
            n_features: 300,
            min_in_goal_view: 0,
            max_size_px: max_size,
            detector: det,
            ..Default::default()
        };
        let cur_cfg = ExtractionConfig {
            n_features: 600,
            ..cfg
        };
        let (mut views, mut views_ok, mut total, mut good) = (0, 0, 0, 0);
        for name in OBJECT_NAMES {
            if LOW_TEXTURE_OBJECTS.contains(&name) {
                continue;
            }
            let w = world(name);
            let world_T_ref = camera_at(&w, HANDOVER_M);
            let rb = w.render_view(&world_T_ref);
            let reference = extract(
                &rb,
                Some(&rb.depth),
                table_mask(&w, &world_T_ref),
                &cfg,
                None,
            );
            for (dz, roll, orbit) in MOTIONS {
                let world_T_cur = moved(&world_T_ref, dz, roll, orbit);
                let cb = w.render_view(&world_T_cur);
                let current = extract(&cb, None, MaskRule::Everything, &cur_cfg, None);
                let (ms, _) = perception::matching::match_features(
                    &reference,
                    &current,
                    &MatcherConfig::default(),
                )
                .unwrap();
                views += 1;
                views_ok += usize::from(ms.len() >= 12);
                total += ms.len();
                good += ms
                    .iter()
                    .filter(|m| {
                        match_error(
                            m,
                            &reference,
                            &current,
                            &rb,
                            &world_T_ref,
                            &cb,
                            &world_T_cur,
                        ) <= 2.0
                    })
                    .count();
            }
        }
        let share = good as f64 / total.max(1) as f64;
        println!(
            "{label:6} | {views_ok:3}/{views:<3}   | {:10.1} | {:.1} %",
            total as f64 / views as f64,
            100.0 * share
        );
        assert!(
            share >= 0.9,
            "{label}: only {:.1} % within 2 px",
            100.0 * share
        );
        assert!(
            views_ok * 10 >= views * 8,
            "{label}: {views_ok}/{views} views"
        );
    }
}

/// The per-frame tracker (ROI + pyramid level within its pixel budget) along straight-line
/// approaches from Handover to the grasp pose: enough correct matches on every frame, and no
/// frame detects on more pixels than the budget.
#[test]
fn sim_tracker_along_approach() {
    use perception::tracker::{Tracker, TrackerConfig};
    let k = Intrinsics::d415_640x480();
    let cfg = ExtractionConfig {
        n_features: 300,
        min_in_goal_view: 120,
        ..Default::default()
    };
    for name in ["tea_box", "cube", "mug", "pill_bottle"] {
        let w = world(name);
        let world_T_ref = camera_at(&w, HANDOVER_M);
        let rb = w.render_view(&world_T_ref);
        let cam_T_grasp = world_T_ref.inverse() * base_T_grasp(&w);
        let cam_T_goal = desired_camera_pose(&cam_T_grasp, &w.ee_T_cam());
        let footprint = goal_footprint(&k, &cam_T_goal, cam_T_grasp.translation.z - 0.02);
        let reference = extract(
            &rb,
            Some(&rb.depth),
            table_mask(&w, &world_T_ref),
            &cfg,
            footprint.as_ref().map(|f| &f[..]),
        );
        let det = make_detector(&cfg.detector).unwrap();
        let mut tracker = Tracker::new(det, reference.clone(), TrackerConfig::default()).unwrap();
        let (mut scales, mut rois) = (Vec::new(), Vec::new());
        for i in 0..10 {
            let s = i as f64 / 9.0;
            let r = UnitQuaternion::identity().slerp(&cam_T_goal.rotation, s);
            let world_T_cur = world_T_ref
                * Isometry3::from_parts(Translation3::from(cam_T_goal.translation.vector * s), r);
            let cb = w.render_view(&world_T_cur);
            let out = tracker.track(&cb.color, &k).unwrap();
            let d = out.diagnostics;
            let errs: Vec<f64> = out
                .matches
                .iter()
                .map(|m| {
                    match_error(
                        m,
                        &reference,
                        &out.current,
                        &rb,
                        &world_T_ref,
                        &cb,
                        &world_T_cur,
                    )
                })
                .collect();
            let good = errs.iter().filter(|e| **e <= 2.0 / d.scale).count();
            println!(
                "{name:12} step {i}: roi {}x{} scale {:.2} detected {} matches {} good {} ({:.1} ms)",
                d.roi.width,
                d.roi.height,
                d.scale,
                d.extraction.n_detected,
                out.matches.len(),
                good,
                d.t_total_ms
            );
            assert!(
                out.matches.len() >= 12,
                "{name} step {i}: {} matches",
                out.matches.len()
            );
            assert!(
                good as f64 >= 0.95 * out.matches.len() as f64,
                "{name} step {i}"
            );
            scales.push(d.scale);
            rois.push((d.roi.width * d.roi.height) as f64);
        }
        // Every frame within the detection pixel budget.
        let budget = TrackerConfig::default().max_detect_px as f64;
        assert!(
            rois.iter()
                .zip(&scales)
                .all(|(a, s)| a * s * s <= 1.02 * budget),
            "{name}: budget exceeded: {scales:?}"
        );
    }
}
