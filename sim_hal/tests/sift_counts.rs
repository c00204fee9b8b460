//! Seen from 30 cm, textured objects must carry enough real texture for OpenCV SIFT; the
//! low-texture object deliberately far less. Prints the per-object counts.

use opencv::core::{Mat, Vector, CV_8UC1};
use opencv::features2d::SIFT;
use opencv::prelude::*;
use sim_hal::objects::{LOW_TEXTURE_OBJECTS, OBJECT_NAMES, SMALL_OBJECTS};
use sim_hal::render::surface_object;
use sim_hal::{SimConfig, SimWorld};

fn sift_on_object(name: &str, seed: u64) -> usize {
    let world = SimWorld::new(SimConfig {
        seed,
        object: name.into(),
        ..SimConfig::default()
    })
    .unwrap();
    let view = world.render_view(&world.camera_above_object(0.30));
    let (w, h) = (view.color.width as i32, view.color.height as i32);
    let gray = view.color.to_gray();
    let mask_px: Vec<u8> = view
        .surface
        .iter()
        .map(|s| {
            if surface_object(*s) == Some(0) {
                255
            } else {
                0
            }
        })
        .collect();
    let img = Mat::new_rows_cols_with_data(h, w, &gray).unwrap();
    let mask = Mat::new_rows_cols_with_data(h, w, &mask_px).unwrap();
    assert_eq!(img.typ(), CV_8UC1);
    let mut sift = SIFT::create(0, 3, 0.04, 10.0, 1.6).unwrap();
    let mut kps = Vector::new();
    let mut desc = Mat::default();
    sift.detect_and_compute(&img, &mask, &mut kps, &mut desc, false)
        .unwrap();
    kps.len()
}

#[test]
fn textured_objects_have_enough_sift_features_from_30cm() {
    // The fewest over three seeds (textures and poses vary with the seed).
    let mut report = Vec::new();
    for name in OBJECT_NAMES {
        let counts: Vec<usize> = (0..3).map(|seed| sift_on_object(name, seed)).collect();
        println!("{name:12} SIFT keypoints on the object from 30 cm, seeds 0-2: {counts:?}");
        report.push((name, *counts.iter().min().unwrap()));
    }
    for (name, n) in &report {
        if LOW_TEXTURE_OBJECTS.contains(name) {
            assert!(*n < 40, "{name} should be low-texture, has {n}");
        } else if SMALL_OBJECTS.contains(name) {
            assert!(*n >= 40, "{name}: {n} < 40");
        } else {
            assert!(*n >= 150, "{name}: {n} < 150");
        }
    }
}
