//! `vsgrasp sim`: one grasp trial on the simulated world, with a JSON summary (what the
//! controller saw, and the simulator's ground truth beside it).

use crate::trial::run_trial;
use controller::config::{ControllerConfig, ControllerKind};
use controller::machine::Ctx;
use controller::runner::RunReport;
use perception::features::make_detector;
use perception::grasp::{
    AntipodalConfig, AntipodalSynthesizer, GgCnn, GgCnnSynthesizer, GraspSynthesizer,
};
use serde::Serialize;
use sim_hal::{GraspVerdict, SimConfig, SimWorld};
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    /// Object to grasp (tea_box, soup_can, cube, wallet, mug, soap_box, pill_bottle, sponge,
    /// white_block), or one of pybullet's meshes: random:0 … random:999, mesh:mug, toys:cube,
    /// toys:cylinder, toys:prism (`scripts/meshes.sh setup` fetches them).
    #[arg(long, default_value = "tea_box")]
    pub object: String,
    /// Peak planar speed of the object (m/s); 0 = static.
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Seed of the scene, textures, motion and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_parser = crate::cli_values::controller_kind(), default_value_t = ControllerKind::Switching)]
    pub controller: ControllerKind,
    /// Perception latency from exposure to command (ms).
    #[arg(long, default_value_t = 33.3)]
    pub latency_ms: f64,
    /// Use each frame's measured latency (the world's delivery delay plus the perception time
    /// on this machine) instead of `--latency-ms`: a realism check, not reproducible.
    #[arg(long)]
    pub measured_latency: bool,
    #[command(flatten)]
    pub synthesizer: SynthesizerArgs,
    #[command(flatten)]
    pub world: crate::world_arg::WorldArgs,
    /// Hand-eye calibration file (from `vsgrasp calibrate`): the controller uses its `ee_T_cam`.
    /// Without it the controller gets the true mount in the `ideal` world, and in any other a
    /// calibration made on that world first (`calibrate --sim --world W --seed <--seed>`).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Controller configuration (TOML); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write an annotated frame strip (every 5th frame: matched features, goal features, state)
    /// as PNGs into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the per-frame log (state, object depth, feature error, matches, twist) as JSON.
    #[arg(long)]
    pub log: Option<PathBuf>,
}

/// A trial's controller summary with the simulator's ground truth.
#[derive(Debug, Clone, Serialize)]
pub struct SimTrialReport {
    pub object: String,
    pub seed: u64,
    pub speed_m_s: f64,
    pub controller: &'static str,
    #[serde(flatten)]
    pub summary: RunReport,
    /// Ground truth: did the object end up in the hand, and why not.
    pub truth_held: bool,
    pub truth_grasp_verdict: Option<GraspVerdict>,
    /// Ground truth: the object's planar pose (x, y, yaw) at the end of the trial.
    pub truth_object_xy_yaw: [f64; 3],
    /// Ground truth from the sim: the arm's actual motion and the limits it checked.
    pub truth: sim_hal::world::TruthStats,
}

/// Which grasp synthesiser turns depth into grasps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SynthesizerKind {
    /// GG-CNN (the paper's), with the original weights shipped in `models/ggcnn/`.
    Ggcnn,
    /// The weight-free antipodal detector on the height above the table (a baseline).
    Antipodal,
}

impl SynthesizerKind {
    pub fn name(&self) -> &'static str {
        match self {
            SynthesizerKind::Ggcnn => "ggcnn",
            SynthesizerKind::Antipodal => "antipodal",
        }
    }
}

/// The synthesiser options every command that grasps shares.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct SynthesizerArgs {
    /// Grasp synthesiser.
    #[arg(long, value_enum, default_value_t = SynthesizerKind::Ggcnn)]
    pub synthesizer: SynthesizerKind,
    /// GG-CNN weights (safetensors, see docs/ggcnn.md) to use instead of the shipped ones.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
}

impl SynthesizerArgs {
    /// The weight-free antipodal detector.
    pub fn antipodal() -> Self {
        Self {
            synthesizer: SynthesizerKind::Antipodal,
            weights: None,
        }
    }

    /// GG-CNN with the shipped weights.
    pub fn ggcnn() -> Self {
        Self {
            synthesizer: SynthesizerKind::Ggcnn,
            weights: None,
        }
    }

    /// The GG-CNN synthesiser asked for (`None` when the antipodal one is).
    pub fn load_ggcnn(&self) -> Result<Option<GgCnnSynthesizer>, String> {
        match (self.synthesizer, &self.weights) {
            (SynthesizerKind::Ggcnn, None) => Ok(Some(GgCnnSynthesizer::new(
                GgCnn::shipped().map_err(|e| format!("the shipped GG-CNN weights: {e}"))?,
            ))),
            (SynthesizerKind::Ggcnn, Some(p)) => GgCnnSynthesizer::load(p).map(Some).map_err(|e| {
                format!(
                    "{e}: --weights must be GG-CNN weights as safetensors \
                     (models/ggcnn/ggcnn_epoch_29_weights.safetensors is the shipped set), \
                     or leave it out for the shipped weights"
                )
            }),
            (SynthesizerKind::Antipodal, Some(_)) => Err(
                "--weights are GG-CNN weights: give --synthesizer ggcnn with them, or leave \
                 --weights out for the antipodal synthesiser"
                    .into(),
            ),
            (SynthesizerKind::Antipodal, None) => Ok(None),
        }
    }

    /// Build the synthesiser asked for, GG-CNN with the window of `cfg.approach.ggcnn_crop`.
    pub fn build(&self, cfg: &ControllerConfig) -> Result<Box<dyn GraspSynthesizer>, String> {
        Ok(match self.load_ggcnn()? {
            Some(mut g) => {
                g.crop = cfg.approach.ggcnn_crop;
                Box::new(g)
            }
            // The classical detector has no training-set scale to respect: let it see the whole
            // image height so an object anywhere in the zone is found from the start pose.
            None => Box::new(AntipodalSynthesizer::new(AntipodalConfig {
                crop_size_px: 480,
                crop_offset_px: (0, 0),
                ..AntipodalConfig::default()
            })),
        })
    }
}

/// The `ideal` world for a trial of `object` moving at `speed_m_s`.
pub fn sim_config(object: &str, seed: u64, speed_m_s: f64) -> SimConfig {
    crate::world_arg::World::ideal().trial(object, seed, speed_m_s)
}

/// The `ee_T_cam` of a hand-eye calibration file (from `vsgrasp calibrate`), checked against
/// the camera it is to be used with.
pub fn calibrated_ee_T_cam(
    path: &std::path::Path,
    intrinsics: &hal::Intrinsics,
) -> Result<nalgebra::Isometry3<f64>, String> {
    let cal = calibration::CalibrationFile::load(path).map_err(|e| e.to_string())?;
    cal.check_camera(intrinsics, path)
        .map_err(|e| e.to_string())?;
    Ok(cal.ee_T_cam)
}

/// Run one trial and report it.
pub fn run_sim_trial(
    sim: SimConfig,
    mut cfg: ControllerConfig,
    controller: ControllerKind,
    latency: crate::trial::Latency,
    synthesizer: Box<dyn GraspSynthesizer>,
    controller_ee_T_cam: Option<nalgebra::Isometry3<f64>>,
    observer: Option<controller::runner::FrameObserver<'_>>,
) -> Result<(SimTrialReport, Ctx), String> {
    cfg.controller = controller;
    cfg.validate().map_err(|e| e.to_string())?;
    let (object, seed, speed) = (sim.object.clone(), sim.seed, sim.motion.max_speed_m_s);
    let mut world = SimWorld::new(sim)?;
    let detector = make_detector(&cfg.approach.extraction.detector).map_err(|e| e.to_string())?;
    let mut ctx = Ctx {
        ee_T_cam: controller_ee_T_cam.unwrap_or_else(|| world.ee_T_cam()),
        cfg,
        synthesizer,
        detector,
        log: Vec::new(),
        grasps_commanded: 0,
    };
    let summary = run_trial(&mut world, &mut ctx, latency, observer).map_err(|e| e.to_string())?;
    let report = SimTrialReport {
        object,
        seed,
        speed_m_s: speed,
        controller: controller.name(),
        summary,
        truth_object_xy_yaw: {
            let p = world.object_pose();
            [
                p.translation.x,
                p.translation.y,
                p.rotation.euler_angles().2,
            ]
        },
        truth_held: world.object_held(),
        truth_grasp_verdict: world.grasp_verdict(),
        truth: world.stats().clone(),
    };
    Ok((report, ctx))
}

pub fn run(args: &SimArgs) -> Result<(), String> {
    if !(args.speed.is_finite() && (0.0..=0.5).contains(&args.speed)) {
        return Err(format!("--speed {} must be in [0, 0.5] m/s", args.speed));
    }
    if !(args.latency_ms.is_finite() && (0.0..=500.0).contains(&args.latency_ms)) {
        return Err(format!(
            "--latency-ms {} must be in [0, 500]",
            args.latency_ms
        ));
    }
    let cfg = match &args.config {
        Some(p) => ControllerConfig::load(p).map_err(|e| e.to_string())?,
        None => ControllerConfig::default(),
    };
    let synth = args.synthesizer.build(&cfg)?;
    let world = &args.world.world;
    let sim = world.trial(&args.object, args.seed, args.speed);
    let hand_eye =
        crate::world_arg::HandEye::resolve(world, args.calibration.as_deref(), args.seed)?;
    // The JSON summary is stdout; what the run was given goes to stderr.
    eprintln!("{}", world.header_line());
    eprintln!("{}", hand_eye.header_line(world));
    let mut strip = args
        .out
        .as_ref()
        .map(|d| crate::viz::FrameStrip::new(d, 5))
        .transpose()?;
    let mut write_errors = Vec::new();
    let mut obs = |f: &hal::RgbdFrame, l: &controller::machine::FrameLog, _processing_s: f64| {
        if let Some(s) = strip.as_mut() {
            if let Err(e) = s.push(f, l) {
                write_errors.push(e);
            }
        }
    };
    let (report, ctx) = run_sim_trial(
        sim,
        cfg,
        args.controller,
        crate::trial::Latency {
            modelled_s: args.latency_ms / 1000.0,
            measured: args.measured_latency,
        },
        synth,
        hand_eye.ee_T_cam(),
        Some(&mut obs),
    )?;
    if let Some(e) = write_errors.first() {
        return Err(e.clone());
    }
    if let Some(path) = &args.log {
        let text = serde_json::to_string_pretty(&ctx.log).map_err(|e| e.to_string())?;
        std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
    println!("{json}");
    Ok(())
}
