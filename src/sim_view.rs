//! `vsgrasp sim-view`: render the simulated world from a chosen camera height so a person can
//! look at what the controller will see.

use crate::viz;
use sim_hal::{SimConfig, SimWorld};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct SimViewArgs {
    /// Object to place (tea_box, soup_can, cube, wallet, mug, soap_box, pill_bottle, sponge,
    /// white_block, blob_target, chessboard).
    #[arg(long, default_value = "tea_box")]
    pub object: String,
    /// Seed of scene, textures and pose.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera height above the table (m); the camera looks at the object's top centre.
    #[arg(long, default_value_t = 0.30)]
    pub height_m: f64,
    /// Output folder (created if missing).
    #[arg(long, default_value = "out/sim-view")]
    pub out: PathBuf,
}

pub fn run(args: &SimViewArgs) -> Result<(), String> {
    if !(args.height_m.is_finite() && args.height_m > 0.0 && args.height_m < 2.0) {
        return Err(format!("--height-m {} must be in (0, 2) m", args.height_m));
    }
    let cfg = SimConfig {
        seed: args.seed,
        object: args.object.clone(),
        ..SimConfig::default()
    };
    let world = SimWorld::new(cfg)?;
    let view = world.render_view(&world.camera_above_object(args.height_m));
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    let color = args.out.join(format!("{}_color.png", args.object));
    let depth = args.out.join(format!("{}_depth.png", args.object));
    viz::write_rgb_png(&view.color, &color)?;
    viz::write_rgb_png(&viz::depth_to_rgb(&view.depth), &depth)?;
    println!("wrote {} and {}", color.display(), depth.display());
    Ok(())
}
