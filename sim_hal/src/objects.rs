//! The object set: household-like boxes and cylinders, each face textured, plus the printed
//! targets (Experiment 1 blob sheet, calibration chessboard). Sizes follow what an 80 mm Franka
//! Hand can grasp across at least one axis.

use crate::texture::{self, Texture, TextureStyle};
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Solid shape in its own frame: origin at the centre of the base (on the table), z up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// Box with full extents along x, y, z.
    Box { size_m: [f64; 3] },
    /// Upright cylinder.
    Cylinder { radius_m: f64, height_m: f64 },
}

impl Shape {
    pub fn height_m(&self) -> f64 {
        match self {
            Shape::Box { size_m } => size_m[2],
            Shape::Cylinder { height_m, .. } => *height_m,
        }
    }

    /// Whether a point in the object frame is inside the solid.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match self {
            Shape::Box { size_m } => {
                p.x.abs() <= size_m[0] * 0.5
                    && p.y.abs() <= size_m[1] * 0.5
                    && p.z >= 0.0
                    && p.z <= size_m[2]
            }
            Shape::Cylinder { radius_m, height_m } => {
                p.x * p.x + p.y * p.y <= radius_m * radius_m && p.z >= 0.0 && p.z <= *height_m
            }
        }
    }

    /// Chord of the object's horizontal cross-section along the line `origin + s·dir` (object
    /// frame, z ignored, `dir` unit): the interval `[s0, s1]` inside, if the line crosses it.
    pub fn horizontal_chord(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<(f64, f64)> {
        let (ox, oy, dx, dy) = (origin.x, origin.y, dir.x, dir.y);
        match self {
            Shape::Box { size_m } => {
                let (hx, hy) = (size_m[0] * 0.5, size_m[1] * 0.5);
                let mut lo = f64::NEG_INFINITY;
                let mut hi = f64::INFINITY;
                for (o, d, h) in [(ox, dx, hx), (oy, dy, hy)] {
                    if d.abs() < 1e-12 {
                        if o.abs() > h {
                            return None;
                        }
                    } else {
                        let (a, b) = ((-h - o) / d, (h - o) / d);
                        lo = lo.max(a.min(b));
                        hi = hi.min(a.max(b));
                    }
                }
                (lo < hi).then_some((lo, hi))
            }
            Shape::Cylinder { radius_m, .. } => {
                let a = dx * dx + dy * dy;
                if a < 1e-12 {
                    return None;
                }
                let b = 2.0 * (ox * dx + oy * dy);
                let c = ox * ox + oy * oy - radius_m * radius_m;
                let disc = b * b - 4.0 * a * c;
                if disc <= 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                Some(((-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)))
            }
        }
    }
}

/// A face of an object with its texture. Faces are indexed per shape:
/// box: 0 top (+z), 1 +x, 2 −x, 3 +y, 4 −y; cylinder: 0 top cap, 1 side.
#[derive(Debug, Clone)]
pub struct Object {
    pub name: String,
    pub shape: Shape,
    pub faces: Vec<Texture>,
    /// False for sheets lying flat (targets), which can be seen but not grasped.
    pub graspable: bool,
}

/// Where an object is: its pose in the world (base) frame.
#[derive(Debug, Clone)]
pub struct Placed {
    pub object: Object,
    pub world_T_obj: Isometry3<f64>,
}

/// The catalogue of named objects.
pub const OBJECT_NAMES: [&str; 9] = [
    "tea_box",
    "soup_can",
    "cube",
    "wallet",
    "mug",
    "soap_box",
    "pill_bottle",
    "sponge",
    "white_block",
];

/// Objects whose visible surface from 30 cm is under ~40 cm² (the feature-count bar is lower).
pub const SMALL_OBJECTS: [&str; 2] = ["cube", "pill_bottle"];

/// Objects deliberately made poor in features.
pub const LOW_TEXTURE_OBJECTS: [&str; 1] = ["white_block"];

/// The textured household objects (the catalogue without the low-texture ones), in catalogue
/// order.
pub fn textured_objects() -> impl Iterator<Item = &'static str> {
    OBJECT_NAMES
        .into_iter()
        .filter(|n| !LOW_TEXTURE_OBJECTS.contains(n))
}

/// Texture resolution: 0.125 mm per texel, finer than a pixel at the closest grasp view.
pub const TEXELS_PER_M: f64 = 8000.0;

fn box_faces(size_m: [f64; 3], styles: [TextureStyle; 2], seed: u64) -> Vec<Texture> {
    let [sx, sy, sz] = size_m;
    let t = |style, w, h, k: u64| texture::generate(style, w, h, TEXELS_PER_M, seed ^ (k << 32));
    vec![
        t(styles[0], sx, sy, 1),
        t(styles[1], sy, sz, 2),
        t(styles[1], sy, sz, 3),
        t(styles[1], sx, sz, 4),
        t(styles[1], sx, sz, 5),
    ]
}

fn cylinder_faces(
    radius_m: f64,
    height_m: f64,
    styles: [TextureStyle; 2],
    seed: u64,
) -> Vec<Texture> {
    let t = |style, w, h, k: u64| texture::generate(style, w, h, TEXELS_PER_M, seed ^ (k << 32));
    vec![
        t(styles[0], 2.0 * radius_m, 2.0 * radius_m, 1),
        t(styles[1], std::f64::consts::TAU * radius_m, height_m, 2),
    ]
}

/// Build a named object; textures are seeded by `seed` (same seed, same object).
pub fn make_object(name: &str, seed: u64) -> Option<Object> {
    use TextureStyle::*;
    let (shape, styles) = match name {
        "tea_box" => (
            Shape::Box {
                size_m: [0.14, 0.065, 0.07],
            },
            [Print, Stripes],
        ),
        "soup_can" => (
            Shape::Cylinder {
                radius_m: 0.033,
                height_m: 0.10,
            },
            [Photo, Stripes],
        ),
        "cube" => (
            Shape::Box {
                size_m: [0.05, 0.05, 0.05],
            },
            [Glyphs, Print],
        ),
        "wallet" => (
            Shape::Box {
                size_m: [0.12, 0.07, 0.03],
            },
            [Photo, Glyphs],
        ),
        "mug" => (
            Shape::Cylinder {
                radius_m: 0.036,
                height_m: 0.09,
            },
            [Glyphs, Print],
        ),
        "soap_box" => (
            Shape::Box {
                size_m: [0.09, 0.055, 0.04],
            },
            [Print, Photo],
        ),
        "pill_bottle" => (
            Shape::Cylinder {
                radius_m: 0.026,
                height_m: 0.08,
            },
            [Print, Glyphs],
        ),
        "sponge" => (
            Shape::Box {
                size_m: [0.10, 0.068, 0.04],
            },
            [Photo, Photo],
        ),
        "white_block" => (
            Shape::Box {
                size_m: [0.08, 0.05, 0.05],
            },
            [Plain, Plain],
        ),
        _ => return None,
    };
    let name_seed = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    let seed = seed ^ name_seed;
    let faces = match shape {
        Shape::Box { size_m } => box_faces(size_m, styles, seed),
        Shape::Cylinder { radius_m, height_m } => cylinder_faces(radius_m, height_m, styles, seed),
    };
    Some(Object {
        name: name.to_string(),
        shape,
        faces,
        graspable: true,
    })
}
