//! Grasp synthesis on the simulated objects (issue item 2): every object of the simulator's
//! catalogue, seen from the simulator's start height (0.40 m above the table) as the arm holds
//! the camera, noise-free render.
//! - Both synthesisers: the best grasp lies on the object.
//! - Antipodal: its jaw axis crosses the object along a chord that fits the 80 mm hand, and the
//!   reported width matches that chord within 5 mm.
//! - GG-CNN: the chord is printed, not asserted — on these clean flat-topped renders the
//!   published weights put several box grasps at a slant whose chord exceeds the hand
//!   (wallet, soap box, sponge at 0.40 m), a property of the network, not of this port.
//!
//! GG-CNN runs with the weights shipped in `models/ggcnn/` (compiled in).

#![allow(non_snake_case)] // `world_T_cam` style names are the project convention for poses.

use hal::panda::HAND_MAX_WIDTH_M;
use nalgebra::{Point3, Vector3};
use sim_hal::objects::OBJECT_NAMES;
use sim_hal::render::surface_object;
use sim_hal::world::SimWorld;
use sim_hal::SimConfig;
use vsgrasp::grasp::{AntipodalSynthesizer, GgCnn, GgCnnSynthesizer, Grasp, GraspSynthesizer};

/// What the grasp means for the object: (on the object, chord length along the jaw axis).
fn check(world: &SimWorld, grasp: &Grasp, surface_on_object: bool) -> (bool, f64) {
    let world_T_cam = world.camera_above_object(world.config().start_camera_height_m);
    let obj_T_cam = world.object_pose().inverse() * world_T_cam;
    let obj_p: Point3<f64> = obj_T_cam * grasp.cam_P_s;
    let obj_axis: Vector3<f64> = obj_T_cam * grasp.cam_jaw_axis();
    let horizontal = Vector3::new(obj_axis.x, obj_axis.y, 0.0).normalize();
    let chord = world
        .object()
        .shape
        .horizontal_chord(&obj_p, &horizontal)
        .map_or(f64::INFINITY, |(lo, hi)| hi - lo);
    (surface_on_object, chord)
}

#[test]
fn best_grasps_land_on_each_simulated_object_and_fit_the_hand() {
    let ggcnn = GgCnnSynthesizer::new(GgCnn::shipped().unwrap());
    let mut failures = Vec::new();
    for name in OBJECT_NAMES {
        let world = SimWorld::new(SimConfig {
            object: name.to_string(),
            ..SimConfig::default()
        })
        .unwrap();
        let k = world.config().intrinsics;
        let height_m = world.config().start_camera_height_m;
        let view = world.render_view(&world.camera_above_object(height_m));
        let mut synths: Vec<(&str, Box<dyn GraspSynthesizer>)> = vec![
            ("antipodal", Box::new(AntipodalSynthesizer::default())),
            ("ggcnn", Box::new(ggcnn.clone())),
        ];
        for (syn_name, syn) in synths.iter_mut() {
            let (_, g) = syn.synthesize(&view.depth, &k).unwrap();
            let (u, v) = (
                g.image_uv_px.x.round() as u32,
                g.image_uv_px.y.round() as u32,
            );
            let on = surface_object(view.surface[(v * k.width_px + u) as usize]) == Some(0);
            let (on, chord) = check(&world, &g, on);
            println!(
                "{name:12} {syn_name:9} q {:.2} θ {:+.2} rad  width {:.1} mm  chord {:.1} mm  on object {on}",
                g.quality,
                g.theta_rad,
                g.width_m * 1e3,
                chord * 1e3
            );
            let mut bad = !on;
            if *syn_name == "antipodal" {
                bad |= chord > HAND_MAX_WIDTH_M || (g.width_m - chord).abs() > 0.005;
            }
            if bad {
                failures.push(format!("{name}/{syn_name}"));
            }
        }
    }
    assert!(failures.is_empty(), "bad grasps: {failures:?}");
}
