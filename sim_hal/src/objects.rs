//! The object set: household-like boxes and cylinders, each face textured, the third-party
//! triangle meshes of [`crate::mesh`] (textured by triplanar projection), plus the printed
//! targets (Experiment 1 blob sheet, calibration chessboard). The boxes' and cylinders' sizes
//! follow what an 80 mm Franka Hand can grasp across at least one axis; the meshes' do not.

use crate::mesh::{mesh_dir, MeshSolid};
use crate::texture::{self, Texture, TextureStyle};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::shape::{Cuboid, Cylinder, SharedShape, TriMesh};
use std::sync::Arc;

/// Solid shape in its own frame: origin at the centre of the base (on the table), z up.
#[derive(Debug, Clone)]
pub enum Shape {
    /// Box with full extents along x, y, z.
    Box { size_m: [f64; 3] },
    /// Upright cylinder.
    Cylinder { radius_m: f64, height_m: f64 },
    /// A triangle mesh in its resting pose.
    Mesh(Arc<MeshSolid>),
}

impl Shape {
    pub fn height_m(&self) -> f64 {
        match self {
            Shape::Box { size_m } => size_m[2],
            Shape::Cylinder { height_m, .. } => *height_m,
            Shape::Mesh(m) => m.aabb_m[1].z,
        }
    }

    /// Corners of the bounding box in the object frame.
    pub fn local_aabb_m(&self) -> [Point3<f64>; 2] {
        match self {
            Shape::Box { size_m: [x, y, z] } => [
                Point3::new(-x / 2.0, -y / 2.0, 0.0),
                Point3::new(x / 2.0, y / 2.0, *z),
            ],
            Shape::Cylinder {
                radius_m: r,
                height_m,
            } => [Point3::new(-r, -r, 0.0), Point3::new(*r, *r, *height_m)],
            Shape::Mesh(m) => m.aabb_m,
        }
    }

    /// Radius of the smallest vertical cylinder about the object's z axis that holds it.
    pub fn footprint_radius_m(&self) -> f64 {
        match self {
            Shape::Box { size_m } => 0.5 * size_m[0].hypot(size_m[1]),
            Shape::Cylinder { radius_m, .. } => *radius_m,
            Shape::Mesh(m) => m
                .visual
                .vertices()
                .iter()
                .map(|p| p.x.hypot(p.y))
                .fold(0.0, f64::max),
        }
    }
}

/// Cylinders' contact surfaces are prisms of this many sides: chords within 0.01 mm and normals
/// within 0.7° of the true cylinder's.
const CYLINDER_SIDES: u32 = 128;

/// What every contact query (the grasp rule, the knock rule) runs on, whatever the shape, in the
/// object frame: the surface as triangles (exact ray hits and face normals) and the solid
/// (containment and overlap).
#[derive(Debug, Clone)]
pub struct Collider {
    pub surface: TriMesh,
    pub solid: SharedShape,
    pub obj_T_solid: Isometry3<f64>,
}

impl Collider {
    fn of(shape: &Shape) -> Self {
        let (obj_T_solid, solid, (verts, idx)) = match shape {
            Shape::Box { size_m } => {
                let half = Vector3::from(*size_m) * 0.5;
                let cuboid = Cuboid::new(half);
                let tris = cuboid.to_trimesh();
                let pose = Translation3::new(0.0, 0.0, half.z).into();
                (pose, SharedShape::new(cuboid), tris)
            }
            Shape::Cylinder { radius_m, height_m } => {
                // parry's cylinder stands on its y axis; turn it onto z.
                let pose = Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, height_m * 0.5),
                    UnitQuaternion::from_axis_angle(
                        &Vector3::x_axis(),
                        std::f64::consts::FRAC_PI_2,
                    ),
                );
                let cylinder = Cylinder::new(height_m * 0.5, *radius_m);
                let tris = cylinder.to_trimesh(CYLINDER_SIDES);
                (pose, SharedShape::new(cylinder), tris)
            }
            Shape::Mesh(m) => {
                let tris = (
                    m.collision_surface.vertices().to_vec(),
                    m.collision_surface.indices().to_vec(),
                );
                (
                    Isometry3::identity(),
                    SharedShape::new(m.collision.clone()),
                    tris,
                )
            }
        };
        let verts = verts.into_iter().map(|p| obj_T_solid * p).collect();
        Self {
            // Only an empty index list fails, and every shape above has faces.
            surface: TriMesh::new(verts, idx).expect("a solid has faces"),
            solid,
            obj_T_solid,
        }
    }
}

/// A face of an object with its texture. Faces are indexed per shape:
/// box: 0 top (+z), 1 +x, 2 −x, 3 +y, 4 −y; cylinder: 0 top cap, 1 side; mesh: the triplanar
/// projections along 0 x, 1 y, 2 z (a facet takes the one its normal is nearest).
#[derive(Debug, Clone)]
pub struct Object {
    pub name: String,
    pub shape: Shape,
    pub faces: Vec<Texture>,
    /// False for sheets lying flat (targets), which can be seen but not grasped.
    pub graspable: bool,
    /// The shape for contact queries, built once.
    pub collider: Arc<Collider>,
}

impl Object {
    pub fn new(name: &str, shape: Shape, faces: Vec<Texture>, graspable: bool) -> Self {
        Self {
            name: name.to_string(),
            collider: Arc::new(Collider::of(&shape)),
            shape,
            faces,
            graspable,
        }
    }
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

/// The triplanar textures of a mesh: one for each axis, the size of the bounding box's side
/// across it.
fn mesh_faces(solid: &MeshSolid, styles: [TextureStyle; 2], seed: u64) -> Vec<Texture> {
    let s = solid.size_m();
    let t = |style, w: f64, h: f64, k: u64| {
        texture::generate(
            style,
            w.max(1e-3),
            h.max(1e-3),
            TEXELS_PER_M,
            seed ^ (k << 32),
        )
    };
    vec![
        t(styles[1], s.y, s.z, 1),
        t(styles[1], s.x, s.z, 2),
        t(styles[0], s.x, s.y, 3),
    ]
}

/// Build a named mesh object (`random:NNN`, `mesh:mug`, `toys:…`) from the meshes in
/// [`mesh_dir`], textured from `seed` with a style pair drawn from the name.
pub fn make_mesh_object(name: &str, seed: u64) -> Result<Object, String> {
    use TextureStyle::*;
    let solid = MeshSolid::load(name, &mesh_dir())?;
    let ns = name_seed(name);
    let seed = seed ^ ns;
    const PAIRS: [[TextureStyle; 2]; 4] = [
        [Print, Stripes],
        [Photo, Glyphs],
        [Glyphs, Print],
        [Photo, Photo],
    ];
    let faces = mesh_faces(&solid, PAIRS[(ns % 4) as usize], seed);
    Ok(Object::new(name, Shape::Mesh(Arc::new(solid)), faces, true))
}

/// FNV-1a of a name: what makes two objects' textures differ under one seed.
fn name_seed(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// A graspable object by name: the catalogue's or a mesh (see [`make_mesh_object`]).
pub fn named_object(name: &str, seed: u64) -> Result<Object, String> {
    if crate::mesh::is_mesh_name(name) {
        return make_mesh_object(name, seed);
    }
    make_object(name, seed).ok_or_else(|| {
        format!(
            "unknown object '{name}'; choose one of {OBJECT_NAMES:?}, or a mesh (random:0 … \
             random:999, mesh:mug, toys:cube, toys:cylinder, toys:prism)"
        )
    })
}

/// Build a named catalogue object; textures are seeded by `seed` (same seed, same object).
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
    let seed = seed ^ name_seed(name);
    let faces = match shape {
        Shape::Box { size_m } => box_faces(size_m, styles, seed),
        Shape::Cylinder { radius_m, height_m } => cylinder_faces(radius_m, height_m, styles, seed),
        Shape::Mesh(_) => return None, // the catalogue's shapes are boxes and cylinders
    };
    Some(Object::new(name, shape, faces, true))
}
