//! The partial-occlusion fault: from its start time a card hides one side of the object in
//! colour and depth, moves with the object, leaves the other side and earlier frames untouched,
//! and is the same for the same seed.
#![allow(non_snake_case)] // `a_T_b` pose names, as everywhere in the project.

use hal::{RgbdCamera, RgbdFrame};
use nalgebra::Point3;
use sim_hal::{SimConfig, SimWorld};

fn config(occluded: bool) -> SimConfig {
    let mut cfg = SimConfig {
        seed: 5,
        object: "tea_box".into(),
        ..SimConfig::default()
    };
    cfg.motion.max_speed_m_s = 0.0;
    if occluded {
        cfg.faults.occluder_from_s = Some(0.5);
        cfg.faults.occluder_cover_fraction = 0.5;
        cfg.faults.occluder_height_m = 0.02;
    }
    cfg
}

fn frames(w: &mut SimWorld, ticks: u32) -> Vec<RgbdFrame> {
    let mut out = Vec::new();
    for _ in 0..ticks {
        w.tick();
        if let Some(f) = w.poll_frame().unwrap() {
            out.push(f);
        }
    }
    out
}

fn depth_at(f: &RgbdFrame, w: &SimWorld, base_p: &Point3<f64>) -> (f64, f64) {
    let cam_p = w.base_T_cam().inverse() * base_p;
    let uv = f
        .intrinsics
        .project(&cam_p)
        .expect("in front of the camera");
    let (u, v) = (uv.x.round() as usize, uv.y.round() as usize);
    assert!(u < 640 && v < 480, "{uv:?} outside the image");
    (f.depth.data_m[v * 640 + u] as f64, cam_p.z)
}

#[test]
fn the_card_hides_one_side_of_the_object_from_its_start_time_on() {
    let mut clear = SimWorld::new(config(false)).unwrap();
    let mut occl = SimWorld::new(config(true)).unwrap();
    let (a, b) = (frames(&mut clear, 1000), frames(&mut occl, 1000));
    assert_eq!(a.len(), b.len());
    for (fa, fb) in a.iter().zip(&b) {
        let same = fa.color.data == fb.color.data;
        if fa.capture_time_s < 0.5 {
            assert!(
                same,
                "frame at {} s changed before the card came",
                fa.capture_time_s
            );
        } else {
            assert!(
                !same,
                "frame at {} s does not show the card",
                fa.capture_time_s
            );
        }
    }
    let (fa, fb) = (a.last().unwrap(), b.last().unwrap());
    let occluder = occl.occluder().expect("the fault is on");
    let base_T_card = occl.object_pose() * occluder.obj_T_card;
    // The card's top centre: seen at the card's depth, where the clear view sees the object.
    let card_top = base_T_card * Point3::new(0.0, 0.0, 0.002);
    let (seen, expected) = depth_at(fb, &occl, &card_top);
    assert!(
        (seen - expected).abs() < 2e-3,
        "card top seen at {seen} m, expected {expected} m"
    );
    let (clear_seen, _) = depth_at(fa, &clear, &card_top);
    assert!(
        clear_seen > seen + 0.015,
        "clear view {clear_seen} m vs card {seen} m"
    );
    // The mirror point on the object's top, on the uncovered side, is seen as without the card.
    let c = occluder.obj_T_card.translation.vector;
    let top_z = occl.object().shape.height_m();
    let far_side = occl.object_pose() * Point3::new(-c.x, -c.y, top_z);
    let (with, _) = depth_at(fb, &occl, &far_side);
    let (without, expected) = depth_at(fa, &clear, &far_side);
    assert_eq!(with, without);
    assert!((with - expected).abs() < 2e-3);
    // Depth changed on part of the object, not on all of it and not elsewhere.
    let truth = clear.render_view(&clear.base_T_cam());
    let object_px: Vec<usize> = (0..640 * 480)
        .filter(|&i| sim_hal::render::surface_object(truth.surface[i]) == Some(0))
        .collect();
    let changed = object_px
        .iter()
        .filter(|&&i| fa.depth.data_m[i] != fb.depth.data_m[i])
        .count();
    let share = changed as f64 / object_px.len() as f64;
    assert!(
        (0.3..0.85).contains(&share),
        "card hides {share:.2} of the object"
    );
}

#[test]
fn the_occluder_is_seeded_and_its_settings_are_checked() {
    let run = || {
        let mut w = SimWorld::new(config(true)).unwrap();
        frames(&mut w, 700).pop().unwrap().color.data
    };
    assert_eq!(run(), run());
    for (fraction, height) in [(0.0, 0.02), (1.5, 0.02), (0.5, -0.01), (0.5, f64::NAN)] {
        let mut cfg = config(true);
        cfg.faults.occluder_cover_fraction = fraction;
        cfg.faults.occluder_height_m = height;
        let e = SimWorld::new(cfg).err().expect("refused");
        assert!(e.contains("occluder_"), "{e}");
    }
}
