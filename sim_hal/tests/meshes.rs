//! The pybullet mesh set (fetched by `scripts/meshes.sh setup`): every object loads, rests on the
//! table, and its collision solid is as tall as what the camera sees.

use sim_hal::mesh::{mesh_dir, MeshSolid};

fn all_names() -> Vec<String> {
    let mut names: Vec<String> = (0..1000).map(|k| format!("random:{k}")).collect();
    names.extend(["mesh:mug", "toys:cube", "toys:cylinder", "toys:prism"].map(String::from));
    names
}

/// The one file of the set whose vertices are all `nan` (as shipped in pybullet 3.2.7).
const BROKEN: &str = "random:168";

#[test]
fn the_broken_mesh_is_refused_with_its_reason() {
    let err = MeshSolid::load(BROKEN, &mesh_dir()).unwrap_err();
    assert!(err.contains("168.obj has a non-finite vertex"), "{err}");
}

#[test]
fn every_mesh_loads_and_rests_on_the_table() {
    let dir = mesh_dir();
    let mut heights = Vec::new();
    for name in all_names() {
        if name == BROKEN {
            continue;
        }
        let m = MeshSolid::load(&name, &dir).unwrap_or_else(|e| panic!("{e}"));
        let [lo, hi] = m.aabb_m;
        assert!(
            lo.z.abs() < 1e-9,
            "{name}: lowest point {} m off the table",
            lo.z
        );
        // The collision solid reaches the visual mesh's top (within 2 mm: the mug's two files
        // differ) and rests on the table too.
        let c = m.collision.local_aabb();
        assert!(
            (c.maxs.z - hi.z).abs() < 2e-3,
            "{name}: collision top {} vs {}",
            c.maxs.z,
            hi.z
        );
        assert!(
            c.mins.z.abs() < 1e-9,
            "{name}: collision solid {} m off the table",
            c.mins.z
        );
        heights.push(hi.z - lo.z);
    }
    heights.sort_by(f64::total_cmp);
    eprintln!(
        "heights (m): min {:.3} median {:.3} max {:.3}",
        heights[0],
        heights[heights.len() / 2],
        heights[heights.len() - 1]
    );
}

/// The renderer shades a mesh hit with the triangle's kept unit normal instead of normalising
/// parry's per pixel; for that to leave every frame as it was, the kept normal must be, bit for
/// bit, ± parry's ray-hit normal normalised once more, from either side of the triangle.
#[test]
fn kept_unit_normals_are_parrys_hit_normals_normalised() {
    use nalgebra::{Point3, Vector3};
    use parry3d_f64::query::{Ray, RayCast};
    let dir = mesh_dir();
    for name in [
        "random:0",
        "random:7",
        "random:123",
        "mesh:mug",
        "toys:prism",
    ] {
        let m = MeshSolid::load(name, &dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.unit_normals.len(), m.visual.indices().len(), "{name}");
        let mut tested = 0;
        for (k, n) in m.unit_normals.iter().enumerate() {
            let tri = m.visual.triangle(k as u32);
            let centre = Point3::from((tri.a.coords + tri.b.coords + tri.c.coords) / 3.0);
            // A slanted ray through the centre from each side.
            let slant = Vector3::new(0.3, -0.2, 0.1);
            for side in [1.0, -1.0] {
                let d = -(n * side) + slant * 0.1;
                let ray = Ray::new(centre - d * 0.01, d);
                let Some(hit) = tri.cast_local_ray_and_get_normal(&ray, f64::MAX, false) else {
                    continue; // a sliver the slant misses
                };
                let renormalised = hit.normal.normalize();
                assert!(
                    renormalised == *n || renormalised == -*n,
                    "{name} triangle {k}: {renormalised:?} vs ±{n:?}"
                );
                tested += 1;
            }
        }
        assert!(tested > m.unit_normals.len(), "{name}: only {tested} hits");
    }
}
