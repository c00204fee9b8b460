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
