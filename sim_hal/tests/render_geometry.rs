//! The renderer is geometrically exact: silhouettes fall on projected edges, depth equals the
//! analytic Z, and the rated minimum range turns depth into NaN.
#![allow(non_snake_case)] // `a_T_b` pose names, as everywhere in the project.

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use sim_hal::objects::Shape;
use sim_hal::render::{object_surface_id, surface_object};
use sim_hal::{SimConfig, SimWorld};

fn world_with_box(x: f64, y: f64, yaw: f64) -> SimWorld {
    let mut w = SimWorld::new(SimConfig {
        object: "tea_box".into(),
        ..SimConfig::default()
    })
    .unwrap();
    w.set_object_pose(x, y, yaw);
    w
}

fn box_size(w: &SimWorld) -> [f64; 3] {
    match w.object().shape {
        Shape::Box { size_m } => size_m,
        _ => unreachable!("tea_box is a box"),
    }
}

#[test]
fn top_face_edges_fall_on_projected_corners_within_one_pixel() {
    let w = world_with_box(0.46, 0.03, 0.35);
    let cam = w.camera_above_object(0.30);
    let view = w.render_view(&cam);
    let intr = w.config().intrinsics;
    let [sx, sy, sz] = box_size(&w);
    let top_id = object_surface_id(0, 0);
    let corners: Vec<Point2<f64>> = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
        .iter()
        .map(|(a, b)| {
            let p = w.object_pose() * Point3::new(a * sx * 0.5, b * sy * 0.5, sz);
            intr.project(&(cam.inverse() * p)).unwrap()
        })
        .collect();
    let id_at = |u: i64, v: i64| view.surface[(v * intr.width_px as i64 + u) as usize];
    let mut checked = 0;
    for k in 0..4 {
        let (a, b) = (corners[k], corners[(k + 1) % 4]);
        for s in 1..20 {
            // Points along the projected edge, away from the corners.
            let t = 0.1 + 0.8 * s as f64 / 20.0;
            let p = a + (b - a) * t;
            let (u, v) = (p.x.round() as i64, p.y.round() as i64);
            // Within one pixel of the projected edge there is both top and non-top.
            let mut seen_top = false;
            let mut seen_other = false;
            for dv in -1..=1 {
                for du in -1..=1 {
                    if id_at(u + du, v + dv) == top_id {
                        seen_top = true;
                    } else {
                        seen_other = true;
                    }
                }
            }
            assert!(
                seen_top && seen_other,
                "edge {k} sample {s} at ({u},{v}) is not on a silhouette"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 76);
}

#[test]
fn depth_on_the_top_face_equals_analytic_z() {
    let w = world_with_box(0.44, -0.02, -0.6);
    let cam = w.camera_above_object(0.28);
    let view = w.render_view(&cam);
    let intr = w.config().intrinsics;
    let [_, _, sz] = box_size(&w);
    // Top plane in the camera frame: n·p = d.
    let obj_T_cam = w.object_pose().inverse() * cam;
    let cam_T_obj = obj_T_cam.inverse();
    let n = cam_T_obj.rotation * Vector3::z();
    let p0 = cam_T_obj * Point3::new(0.0, 0.0, sz);
    let d = n.dot(&p0.coords);
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for v in 0..intr.height_px {
        for u in 0..intr.width_px {
            let i = (v * intr.width_px + u) as usize;
            if view.surface[i] != object_surface_id(0, 0) {
                continue;
            }
            let ray = intr.pixel_ray(u as f64, v as f64);
            let z = d / n.dot(&ray);
            worst = worst.max((view.depth.data_m[i] as f64 - z).abs());
            count += 1;
        }
    }
    assert!(count > 5000, "top face covers only {count} px");
    assert!(worst < 1e-3, "depth error {worst} m");
    println!("top face: {count} px, max |depth − analytic Z| = {worst:.2e} m");
}

#[test]
fn pixels_nearer_than_the_minimum_range_are_nan() {
    let w = world_with_box(0.45, 0.0, 0.0);
    let [_, _, sz] = box_size(&w);
    // Camera looking straight down 0.14 m above the box top: the top is inside the minimum
    // range, the table (0.21 m) is not.
    let cam = Isometry3::from_parts(
        Translation3::new(0.45, 0.0, sz + 0.14),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    );
    let view = w.render_view(&cam);
    let min_range = w.config().min_range_m;
    let (mut near, mut far) = (0, 0);
    for (s, d) in view.surface.iter().zip(view.depth.data_m.iter()) {
        if surface_object(*s) == Some(0) {
            assert!(d.is_nan(), "object pixel at {d} m should be NaN");
            near += 1;
        } else if *s == sim_hal::render::SURFACE_TABLE {
            assert!(*d as f64 >= min_range, "table pixel at {d}");
            far += 1;
        }
    }
    assert!(near > 1000 && far > 1000, "{near} near, {far} far");
}

/// A mesh's depth is parry's: at every pixel centre where parry's BVH ray cast meets the mesh
/// nearer than the table, the render shows the object at exactly that depth, and nowhere else
/// (the per-frame triangle guess only chooses which triangle parry tests). Four pybullet meshes
/// (`scripts/meshes.sh setup`), from above at three heights and from an oblique pose.
#[test]
fn mesh_depth_is_parrys_ray_cast_at_every_pixel() {
    use parry3d_f64::query::{Ray, RayCast};
    for name in ["random:0", "random:7", "mesh:mug", "toys:prism"] {
        let w = SimWorld::new(SimConfig {
            object: name.into(),
            ..SimConfig::default()
        })
        .unwrap();
        let Shape::Mesh(m) = &w.object().shape else {
            panic!("{name} is a mesh");
        };
        let intr = w.config().intrinsics;
        let oblique = Isometry3::from_parts(
            Translation3::new(-0.06, 0.05, 0.0),
            UnitQuaternion::from_euler_angles(0.3, -0.25, 0.4),
        ) * w.camera_above_object(0.3);
        let cams = [0.4, 0.25, 0.15].map(|h| w.camera_above_object(h));
        let mut seen = 0usize;
        for cam in cams.iter().chain([&oblique]) {
            let view = w.render_view(cam);
            let obj_T_cam = w.object_pose().inverse() * cam;
            for v in 0..intr.height_px {
                for u in 0..intr.width_px {
                    let i = (v * intr.width_px + u) as usize;
                    let d = obj_T_cam.rotation * intr.pixel_ray(u as f64, v as f64);
                    let ray = Ray::new(Point3::from(obj_T_cam.translation.vector), d);
                    let truth = m.visual.cast_local_ray(&ray, f64::MAX, false);
                    let on_mesh = surface_object(view.surface[i]) == Some(0);
                    // The table is at z = 0 of the object frame: a hit below it is hidden.
                    let visible = truth.filter(|t| ray.point_at(*t).z >= -1e-12);
                    match visible {
                        Some(t) if on_mesh => {
                            let z = view.depth.data_m[i];
                            assert!(z.is_nan() || z == t as f32, "{name} ({u}, {v}): {z} vs {t}");
                            seen += 1;
                        }
                        Some(t) => {
                            panic!("{name} ({u}, {v}): parry meets the mesh at {t}, not drawn")
                        }
                        None => assert!(!on_mesh, "{name} ({u}, {v}): drawn where parry misses"),
                    }
                }
            }
        }
        assert!(seen > 100_000, "{name}: only {seen} mesh pixels");
    }
}
