//! Triangle-mesh objects no one here designed: pybullet's `pybullet_data` meshes (zlib licence,
//! fetched by `scripts/meshes.sh` into the git-ignored cache, never committed).
//!
//! - OBJ files are read with `tobj` (quads triangulated, every `o` group kept apart).
//! - The *visual* mesh (what the camera sees) is a parry `TriMesh` with its BVH; the *collision*
//!   solid (what the fingers touch) is a parry `Compound` of the convex hulls of the collision
//!   file's `o` groups. pybullet's random objects are convex decompositions, so the hulls are
//!   their pieces; a non-convex group is over-approximated by its hull.
//! - Each object is put in a stable resting pose: dropped as its file has it, it settles on a
//!   face of the convex hull of all its vertices that its centre of mass projects into (so it
//!   does not topple), the one facing most nearly down (a mug modelled upright stays upright).
//!   The object frame then has its origin on that face below the centre of mass, z up, as for
//!   the boxes and cylinders.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::mass_properties::MassProperties;
use parry3d_f64::shape::{Compound, ConvexPolyhedron, SharedShape, TriMesh};
use parry3d_f64::transformation::try_convex_hull;
use std::path::{Path, PathBuf};

/// Scale of `random_urdfs/NNN/NNN.urdf` (every one of the 1000 says 0.015).
const RANDOM_URDF_SCALE: f64 = 0.015;

/// A mesh object prepared for the sim, in its resting frame (origin on the table, z up).
#[derive(Debug, Clone)]
pub struct MeshSolid {
    /// Where it came from, relative to the mesh directory.
    pub source: String,
    /// What the camera sees.
    pub visual: TriMesh,
    /// What the fingers touch: the solid, and its surface as triangles.
    pub collision: Compound,
    pub collision_surface: TriMesh,
    /// Corners of the visual mesh's bounding box.
    pub aabb_m: [Point3<f64>; 2],
    /// Per visual triangle, the normal the renderer shades a hit on it with, up to its sign:
    /// parry's ray-hit normal (`ab × ac` normalised) normalised once more, kept so that a pixel
    /// does not pay the square root and divisions (the same operations, so the same bits).
    pub unit_normals: Vec<Vector3<f64>>,
}

/// A triangle soup: vertices and index triples.
type Triangles = (Vec<Point3<f64>>, Vec<[u32; 3]>);

/// Where a named mesh object's files are and how they are scaled.
struct MeshSource {
    visual: String,
    collision: String,
    scale: f64,
}

/// The mesh object names: `random:NNN` (0–999), `mesh:mug`, `toys:cube|cylinder|prism`.
fn mesh_source(name: &str) -> Option<MeshSource> {
    if let Some(k) = name.strip_prefix("random:") {
        let k: u16 = k.parse().ok().filter(|k| *k < 1000)?;
        let path = format!("random_urdfs/{k:03}/{k:03}.obj");
        return Some(MeshSource {
            visual: path.clone(),
            collision: path,
            scale: RANDOM_URDF_SCALE,
        });
    }
    let (visual, collision) = match name {
        "mesh:mug" => ("objects/mug.obj", "objects/mug_col.obj"),
        "toys:cube" => ("toys/cube.obj", "toys/cube.obj"),
        "toys:cylinder" => ("toys/cylinder.obj", "toys/cylinder.obj"),
        "toys:prism" => ("toys/prism.obj", "toys/prism.obj"),
        _ => return None,
    };
    Some(MeshSource {
        visual: visual.into(),
        collision: collision.into(),
        scale: 1.0,
    })
}

/// Whether `name` names a mesh object (whether or not its files are present).
pub fn is_mesh_name(name: &str) -> bool {
    mesh_source(name).is_some()
}

/// The directory the meshes are read from: `VSGRASP_MESH_DIR`, else the workspace's cache where
/// `scripts/meshes.sh setup` puts them.
pub fn mesh_dir() -> PathBuf {
    std::env::var_os("VSGRASP_MESH_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../.cache/meshes/pybullet_data"),
        PathBuf::from,
    )
}

/// One OBJ file's `o` groups as triangle soups (vertices scaled to metres).
fn read_obj(path: &Path, scale: f64) -> Result<Vec<Triangles>, String> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let (models, _materials) = tobj::load_obj(path, &opts).map_err(|e| {
        format!(
            "cannot read mesh {}: {e} (run scripts/meshes.sh setup, or set VSGRASP_MESH_DIR)",
            path.display()
        )
    })?;
    let mut groups = Vec::new();
    for m in models {
        let pts: Vec<Point3<f64>> = m
            .mesh
            .positions
            .chunks_exact(3)
            .map(|p| Point3::new(p[0], p[1], p[2]) * scale)
            .collect();
        if pts.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(format!("mesh {} has a non-finite vertex", path.display()));
        }
        let tris: Vec<[u32; 3]> = m
            .mesh
            .indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect();
        if tris.iter().flatten().any(|&i| i as usize >= pts.len()) {
            return Err(format!(
                "mesh {} has a face index out of range",
                path.display()
            ));
        }
        if !tris.is_empty() {
            groups.push((pts, tris));
        }
    }
    if groups.is_empty() {
        return Err(format!("mesh {} has no faces", path.display()));
    }
    Ok(groups)
}

/// The stable resting pose: the transform from the mesh's file frame to its resting frame.
///
/// `hull` is the convex hull of every vertex, `com` the centre of mass. Among the hull's
/// faces whose polygon contains the centre of mass's projection (the stable ones), the one whose
/// outward normal is nearest the file's −z is the face it rests on.
pub fn resting_pose(hull: &Triangles, com: &Point3<f64>) -> Option<Isometry3<f64>> {
    let (pts, tris) = hull;
    let centroid =
        Point3::from(pts.iter().map(|p| p.coords).sum::<Vector3<f64>>() / pts.len() as f64);
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for tri in tris {
        let [a, b, c] = tri.map(|i| pts[i as usize]);
        let Some(mut n) = (b - a).cross(&(c - a)).try_normalize(1e-15) else {
            continue;
        };
        if n.dot(&(a - centroid)) < 0.0 {
            n = -n;
        }
        // Height of the centre of mass above this face's plane, and its foot on the plane.
        let h = n.dot(&(a - com));
        let foot = com + n * h;
        if h > 0.0
            && in_triangle(&foot, &a, &b, &c, &n)
            && best.is_none_or(|(bz, _)| n.z < bz - 1e-12)
        {
            best = Some((n.z, n));
        }
    }
    let (_, n) = best?;
    let down = -Vector3::z();
    let rot = UnitQuaternion::rotation_between(&n, &down).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let min_z = pts
        .iter()
        .map(|p| (rot * p).z)
        .fold(f64::INFINITY, f64::min);
    let c = rot * com;
    Some(Translation3::new(-c.x, -c.y, -min_z) * rot)
}

/// Whether `p` (on the plane of triangle `abc` with normal `n`) lies inside it, edges included
/// within 1 µm.
fn in_triangle(
    p: &Point3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
    n: &Vector3<f64>,
) -> bool {
    [(a, b), (b, c), (c, a)].iter().all(|(u, v)| {
        let edge = *v - *u;
        let inward = n.cross(&edge);
        let len = edge.norm();
        len > 0.0 && inward.dot(&(p - *u)) / len >= -1e-6
    })
}

/// The convex hull of `pts`, or a message naming `what`.
fn hull_of(pts: &[Point3<f64>], what: &str) -> Result<Triangles, String> {
    try_convex_hull(pts).map_err(|e| format!("{what}: no convex hull ({e:?})"))
}

impl MeshSolid {
    /// Load the named mesh object from `dir` and put it in its resting pose.
    pub fn load(name: &str, dir: &Path) -> Result<Self, String> {
        let src = mesh_source(name).ok_or_else(|| format!("'{name}' is not a mesh object"))?;
        let visual = read_obj(&dir.join(&src.visual), src.scale)?;
        let collision = if src.collision == src.visual {
            visual.clone()
        } else {
            read_obj(&dir.join(&src.collision), src.scale)?
        };
        // The collision pieces as convex hulls, and their centre of mass (overlaps between the
        // pieces of a decomposition count twice: a small bias on the resting face).
        let mut pieces = Vec::with_capacity(collision.len());
        let (mut volume, mut moment) = (0.0, Vector3::zeros());
        for (k, (pts, _)) in collision.iter().enumerate() {
            let (hp, ht) = hull_of(pts, &format!("{name} piece {k}"))?;
            let mp = MassProperties::from_trimesh(1.0, &hp, &ht);
            let v = mp.mass();
            volume += v;
            moment += mp.local_com.coords * v;
            pieces.push((hp, ht));
        }
        if volume.is_nan() || volume <= 0.0 {
            return Err(format!("{name}: the collision mesh encloses no volume"));
        }
        let com = Point3::from(moment / volume);
        let all: Vec<Point3<f64>> = collision
            .iter()
            .flat_map(|(p, _)| p.iter().copied())
            .collect();
        let hull = hull_of(&all, name)?;
        let rest = resting_pose(&hull, &com)
            .ok_or_else(|| format!("{name}: no hull face under the centre of mass"))?;
        let mut shapes = Vec::with_capacity(pieces.len());
        let (mut surf_v, mut surf_i) = (Vec::new(), Vec::new());
        for (k, (hp, ht)) in pieces.iter().enumerate() {
            let moved: Vec<Point3<f64>> = hp.iter().map(|p| rest * p).collect();
            let poly = ConvexPolyhedron::from_convex_hull(&moved)
                .ok_or_else(|| format!("{name}: collision piece {k} is degenerate"))?;
            shapes.push((Isometry3::identity(), SharedShape::new(poly)));
            let base = surf_v.len() as u32;
            surf_v.extend(moved);
            surf_i.extend(ht.iter().map(|t| t.map(|i| i + base)));
        }
        let (mut verts, mut idx) = (Vec::new(), Vec::new());
        for (pts, tris) in &visual {
            let base = verts.len() as u32;
            verts.extend(pts.iter().map(|p| rest * p));
            idx.extend(tris.iter().map(|t| t.map(|i| i + base)));
        }
        let visual = TriMesh::new(verts, idx).map_err(|e| format!("{name}: visual mesh: {e:?}"))?;
        let aabb = visual.local_aabb();
        let unit_normals = visual
            .triangles()
            .map(|t| (t.b - t.a).cross(&(t.c - t.a)).normalize().normalize())
            .collect();
        Ok(Self {
            source: src.visual,
            visual,
            collision: Compound::new(shapes),
            collision_surface: TriMesh::new(surf_v, surf_i)
                .map_err(|e| format!("{name}: collision surface: {e:?}"))?,
            aabb_m: [aabb.mins, aabb.maxs],
            unit_normals,
        })
    }

    /// Full extents of the bounding box (m).
    pub fn size_m(&self) -> Vector3<f64> {
        self.aabb_m[1] - self.aabb_m[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rest_of(pts: &[Point3<f64>], com: Point3<f64>) -> (Vec<Point3<f64>>, Point3<f64>) {
        let hull = try_convex_hull(pts).unwrap();
        let rest = resting_pose(&hull, &com).unwrap();
        (pts.iter().map(|p| rest * p).collect(), rest * com)
    }

    fn z_range(pts: &[Point3<f64>]) -> (f64, f64) {
        pts.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p.z), h.max(p.z))
            })
    }

    fn box_corners(half: [f64; 3]) -> Vec<Point3<f64>> {
        (0..8)
            .map(|k| {
                let b = |bit: i32, h: f64| if k & bit == 0 { -h } else { h };
                Point3::new(b(1, half[0]), b(2, half[1]), half[2] + b(4, half[2]))
            })
            .collect()
    }

    /// A box standing on its smallest face is stable there, so it stays standing.
    #[test]
    fn a_box_keeps_the_stable_face_it_was_modelled_on() {
        let pts = box_corners([0.01, 0.03, 0.05]);
        let (moved, c) = rest_of(&pts, Point3::new(0.0, 0.0, 0.05));
        let (lo, hi) = z_range(&moved);
        assert!(lo.abs() < 1e-12 && (hi - 0.1).abs() < 1e-12, "{lo} {hi}");
        assert!(
            c.x.abs() < 1e-12 && c.y.abs() < 1e-12 && (c.z - 0.05).abs() < 1e-12,
            "{c}"
        );
    }

    /// A parallelepiped leaning so far that its centre of mass is outside its base topples onto
    /// the slanted face below it: height 0.02·0.02/√(0.06² + 0.02²) (the far base edge over that
    /// face), centre of mass half of it up (a parallelepiped's centre is its middle).
    #[test]
    fn a_leaning_solid_topples_onto_the_face_below_its_centre_of_mass() {
        let mut pts = Vec::new();
        for (dx, z) in [(0.0, 0.0), (0.06, 0.02)] {
            for (x, y) in [(-0.01, -0.01), (0.01, -0.01), (0.01, 0.01), (-0.01, 0.01)] {
                pts.push(Point3::new(x + dx, y, z));
            }
        }
        let (moved, c) = rest_of(&pts, Point3::new(0.03, 0.0, 0.01));
        let h = 0.02 * 0.02 / f64::hypot(0.06, 0.02);
        let (lo, hi) = z_range(&moved);
        assert!(
            lo.abs() < 1e-12 && (hi - h).abs() < 1e-9,
            "{lo} {hi} vs {h}"
        );
        assert!(
            c.x.abs() < 1e-12 && c.y.abs() < 1e-12 && (c.z - h / 2.0).abs() < 1e-9,
            "{c}"
        );
    }

    #[test]
    fn names_map_to_files_and_bad_ones_do_not() {
        assert_eq!(
            mesh_source("random:7").unwrap().visual,
            "random_urdfs/007/007.obj"
        );
        assert!(mesh_source("random:1000").is_none());
        assert!(mesh_source("random:-1").is_none());
        assert!(mesh_source("mesh:mug")
            .unwrap()
            .collision
            .ends_with("mug_col.obj"));
        assert!(!is_mesh_name("mug"));
    }

    #[test]
    fn a_missing_mesh_directory_says_how_to_get_the_meshes() {
        let err = MeshSolid::load("random:3", Path::new("/nonexistent")).unwrap_err();
        assert!(err.contains("scripts/meshes.sh setup"), "{err}");
    }
}
