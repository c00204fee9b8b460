//! Experiment 1 (paper §IV-B): predicting the goal feature configuration. A printed target of
//! dark blobs lies at a random pose in view of the camera, 40 cm above the table. From the first
//! frame's blobs and depth alone the controller predicts where the blobs will be seen with the
//! end-effector at the target's reference pose, then IBVS drives them there, with binary blob
//! correspondence instead of SIFT matching (no matching noise). In the dynamic test the target
//! moves in a random translational motion meanwhile.

use super::{out_dir, write, CommonArgs};
use crate::plot::{image_plane_chart, line_chart, ImagePlaneChart, LineChart, Series};
use controller::command::StateRing;
use controller::config::ControllerConfig;
use controller::control::ibvs::{cam_twist_to_base_ee_twist, ibvs_velocity, FeaturePair};
use controller::control::pbvs::grasp_pose;
use controller::control::predict_goal_features;
use controller::machine::{twist_array, AbortReason, Decision, FrameInput, FrameLog, Outcome};
use controller::runner::FrameController;
use controller::runner::{self, RunReport, RunSettings};
use hal::{Intrinsics, Twist};
use nalgebra::{Isometry3, Matrix2, Point2, Point3, Unit, Vector3};
use perception::blobs::{correspond_blobs, detect_blobs, Blob, BlobConfig, BlobMatchConfig};
use perception::features::depth_at;
use rayon::prelude::*;
use serde::Serialize;
use sim_hal::SimWorld;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct Experiment1Args {
    /// Also run the dynamic test: the target moves in a random translational motion.
    #[arg(long)]
    pub dynamic: bool,
    /// Peak speed of the target in the dynamic test (m/s).
    #[arg(long, default_value_t = 0.05)]
    pub speed: f64,
    /// Trials per test.
    #[arg(long, default_value_t = 1)]
    pub trials: u64,
    /// How long each trial servos (s).
    #[arg(long, default_value_t = 8.0)]
    pub duration_s: f64,
    /// Height of the reference pose's TCP above the target (m): the camera then sees all blobs.
    #[arg(long, default_value_t = 0.2)]
    pub reference_height_m: f64,
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, default_value = "out/experiment1")]
    pub out: PathBuf,
}

/// The first frame: blobs with depth, and the goal they were predicted to reach.
struct Plan {
    reference: Vec<Blob>,
    goals_px: Vec<Option<Point2<f64>>>,
    /// Each goal's predicted depth, the fixed Z of its interaction matrix.
    goal_depths_m: Vec<f64>,
    initial_px: Vec<Point2<f64>>,
}

/// The controller's states.
enum State {
    /// Waiting for a frame that shows the target with depth.
    Acquire,
    /// IBVS on corresponded blobs.
    Servo {
        plan: Plan,
        lost_since_s: Option<f64>,
    },
    Done(Outcome),
}

/// Servo-only controller of Experiment 1.
struct BlobServo<'a> {
    cfg: &'a ControllerConfig,
    ee_T_cam: Isometry3<f64>,
    reference_height_m: f64,
    end_s: f64,
    state: State,
    log: Vec<FrameLog>,
    /// Each reference blob's image path and predicted goal (kept after the servo ends).
    paths_px: Vec<Vec<(f64, f64)>>,
    goals_px: Vec<Option<Point2<f64>>>,
    blobs: BlobConfig,
}

/// The table plane in the camera frame: normal `n` and offset `d` with `n·P = d`.
fn table_in_camera(base_T_cam: &Isometry3<f64>, table_height_m: f64) -> (Unit<Vector3<f64>>, f64) {
    let n = Unit::new_normalize(base_T_cam.rotation.inverse() * Vector3::z());
    (n, table_height_m - base_T_cam.translation.z)
}

/// The target's reference pose for the end-effector: hand down, jaw along the layout's long axis
/// (principal axis of the blobs' 3-D points in the table plane; of its two directions the one
/// nearer the current hand is taken), `height_m` above the target, placed so the camera's
/// optical axis meets the target at the blobs' centroid (every blob stays in view).
fn reference_pose(
    base_points: &[Point3<f64>],
    base_T_ee: &Isometry3<f64>,
    ee_T_cam: &Isometry3<f64>,
    height_m: f64,
) -> Option<Isometry3<f64>> {
    let n = base_points.len() as f64;
    let c = base_points
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.coords)
        / n;
    let mut cov = Matrix2::zeros();
    for p in base_points {
        let d = nalgebra::Vector2::new(p.x - c.x, p.y - c.y);
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let i = if eig.eigenvalues[0] >= eig.eigenvalues[1] {
        0
    } else {
        1
    };
    let axis = eig.eigenvectors.column(i);
    let above = Point3::new(c.x, c.y, c.z + height_m);
    let mut goal = grasp_pose(
        &above,
        &Vector3::new(axis[0], axis[1], 0.0),
        base_T_ee,
        0.0,
        f64::NEG_INFINITY,
    )?;
    // Where the goal camera's optical axis meets the target plane; a horizontal shift of the
    // hand moves that point by the same amount.
    let base_T_cam = goal * ee_T_cam;
    let axis_dir = base_T_cam.rotation * Vector3::z();
    if axis_dir.z > -1e-3 {
        return None;
    }
    let o = base_T_cam.translation.vector;
    let hit = o + axis_dir * ((c.z - o.z) / axis_dir.z);
    goal.translation.vector += Vector3::new(c.x - hit.x, c.y - hit.y, 0.0);
    Some(goal)
}

impl BlobServo<'_> {
    fn detect(&self, input: &FrameInput<'_>) -> Vec<Blob> {
        let base_T_cam = input.base_T_cam(&self.ee_T_cam);
        let (n, d) = table_in_camera(&base_T_cam, self.cfg.table_height_m);
        match detect_blobs(&input.frame.color, &self.blobs) {
            Ok((b, _)) => b
                .into_iter()
                .map(|b| b.on_plane(&input.frame.intrinsics, &n, d))
                .collect(),
            Err(_) => Vec::new(),
        }
    }

    /// Predict the goal of every blob seen with depth (paper eq. (1) through
    /// [`predict_goal_features`]).
    fn plan(&self, input: &FrameInput<'_>) -> Option<Plan> {
        let blobs = self.detect(input);
        let intr: &Intrinsics = &input.frame.intrinsics;
        let features: Vec<_> = blobs
            .iter()
            .map(|b| b.as_feature(depth_at(&input.frame.depth, &b.centroid_px, 2, None)))
            .collect();
        let base_T_cam = input.base_T_cam(&self.ee_T_cam);
        let base_points: Vec<Point3<f64>> = features
            .iter()
            .filter_map(|f| {
                let z = f.z_m?;
                Some(base_T_cam * Point3::from(intr.pixel_ray(f.p_px.x, f.p_px.y) * z))
            })
            .collect();
        if base_points.len() < self.cfg.servo.min_features.max(3) {
            return None;
        }
        let base_T_goal = reference_pose(
            &base_points,
            &input.base_T_ee,
            &self.ee_T_cam,
            self.reference_height_m,
        )?;
        let cam_T_goal = base_T_cam.inverse() * base_T_goal;
        let prediction = predict_goal_features(&features, intr, &cam_T_goal, &self.ee_T_cam);
        let mut goals_px = vec![None; blobs.len()];
        let mut goal_depths_m = vec![f64::NAN; blobs.len()];
        for g in &prediction.features {
            goals_px[g.index] = Some(g.goal_px);
            goal_depths_m[g.index] = g.goal_depth_m;
        }
        Some(Plan {
            initial_px: blobs.iter().map(|b| b.centroid_px).collect(),
            reference: blobs,
            goals_px,
            goal_depths_m,
        })
    }

    fn servo(&mut self, input: &FrameInput<'_>, log: &mut FrameLog) -> Result<Twist, AbortReason> {
        let blobs = self.detect(input);
        let State::Servo { plan, lost_since_s } = &mut self.state else {
            return Ok(Twist::ZERO);
        };
        let matches = correspond_blobs(&plan.reference, &blobs, &BlobMatchConfig::default());
        let mut pairs = Vec::new();
        for m in &matches {
            let p = blobs[m.cur_index].centroid_px;
            self.paths_px[m.ref_index].push((p.x, p.y));
            if let Some(goal_px) = plan.goals_px[m.ref_index] {
                // Z fixed per feature as in the paper, at its predicted goal depth: the grasp's
                // 5 cm belongs to the grasp geometry, not to a sheet seen from 25 cm.
                pairs.push(FeaturePair {
                    current_px: p,
                    goal_px,
                    depth_m: plan.goal_depths_m[m.ref_index],
                });
            }
        }
        log.n_matches = pairs.len();
        log.features = pairs.iter().map(|p| (p.current_px, p.goal_px)).collect();
        let c = self.cfg;
        match ibvs_velocity(
            &input.frame.intrinsics,
            &pairs,
            c.servo.ibvs_gain_per_s,
            c.servo.min_features,
            c.servo.max_condition,
        ) {
            Ok(step) => {
                *lost_since_s = None;
                log.mean_error_px = Some(step.mean_error_px);
                let base_T_cam = input.base_T_cam(&self.ee_T_cam);
                Ok(
                    cam_twist_to_base_ee_twist(&step.cam_twist, &base_T_cam, &input.base_T_ee)
                        .capped(c.servo.ibvs_max_linear_m_s, c.servo.ibvs_max_angular_rad_s),
                )
            }
            Err(_) => {
                let since = *lost_since_s.get_or_insert(input.now_s);
                if input.now_s - since >= c.servo.lost_features_timeout_s {
                    Err(AbortReason::LostFeatures)
                } else {
                    Ok(Twist::ZERO)
                }
            }
        }
    }
}

impl FrameController for BlobServo<'_> {
    fn on_frame(&mut self, input: &FrameInput<'_>) -> Decision {
        let mut log = FrameLog::new(input.now_s, self.state_name());
        let decision = match &self.state {
            State::Done(_) => Decision::stop(),
            State::Acquire => {
                if let Some(plan) = self.plan(input) {
                    self.paths_px = plan.initial_px.iter().map(|p| vec![(p.x, p.y)]).collect();
                    self.goals_px = plan.goals_px.clone();
                    self.state = State::Servo {
                        plan,
                        lost_since_s: None,
                    };
                }
                Decision::hold()
            }
            State::Servo { .. } => match self.servo(input, &mut log) {
                Ok(_) if input.now_s >= self.end_s => {
                    let e = log.mean_error_px.unwrap_or(f64::INFINITY);
                    self.state = State::Done(if e < self.cfg.servo.close_error_px {
                        Outcome::Reached
                    } else {
                        Outcome::Aborted(AbortReason::Timeout)
                    });
                    Decision::stop()
                }
                Ok(t) => {
                    log.base_twist = twist_array(&t);
                    Decision::moving(t)
                }
                Err(r) => {
                    self.state = State::Done(Outcome::Aborted(r));
                    Decision::stop()
                }
            },
        };
        self.log.push(log);
        decision
    }

    fn state_name(&self) -> &'static str {
        match self.state {
            State::Acquire => "acquire",
            State::Servo { .. } => "servo",
            State::Done(_) => "done",
        }
    }

    fn outcome(&self) -> Option<Outcome> {
        match &self.state {
            State::Done(o) => Some(o.clone()),
            _ => None,
        }
    }

    fn abort(&mut self, reason: AbortReason) {
        self.state = State::Done(Outcome::Aborted(reason));
    }

    fn log(&self) -> &[FrameLog] {
        &self.log
    }
}

/// One Experiment 1 trial.
#[derive(Debug, Clone, Serialize)]
pub struct Experiment1Trial {
    pub seed: u64,
    pub speed_m_s: f64,
    #[serde(flatten)]
    pub summary: RunReport,
    pub n_blobs: usize,
    pub n_goals: usize,
    pub initial_error_px: Option<f64>,
    /// First time the mean error fell below the close threshold (s from the start).
    pub converged_at_s: Option<f64>,
    #[serde(skip)]
    pub log: Vec<FrameLog>,
    /// Blobs with a predicted goal: where each started, its goal, its path (figures).
    #[serde(skip)]
    pub initial_px: Vec<(f64, f64)>,
    #[serde(skip)]
    pub goal_px: Vec<(f64, f64)>,
    #[serde(skip)]
    pub paths_px: Vec<Vec<(f64, f64)>>,
}

/// Run one trial of the blob target at `speed_m_s` (0 = static) in `r`'s world, with its
/// controller configuration, mount and latency.
pub fn run_trial(
    r: &super::Resolved,
    seed: u64,
    speed_m_s: f64,
    duration_s: f64,
    reference_height_m: f64,
) -> Result<Experiment1Trial, String> {
    let cfg = &r.cfg;
    let mut sim = r.world.trial("blob_target", seed, speed_m_s);
    // Moved by hand in a random translational motion: no turning.
    sim.motion.max_yaw_rate_rad_s = 0.0;
    let mut world = SimWorld::new(sim)?;
    let mut ctl = BlobServo {
        cfg,
        ee_T_cam: r.hand_eye.ee_T_cam().unwrap_or_else(|| world.ee_T_cam()),
        reference_height_m,
        end_s: world.time_s() + duration_s,
        state: State::Acquire,
        log: Vec::new(),
        paths_px: Vec::new(),
        goals_px: Vec::new(),
        blobs: BlobConfig::default(),
    };
    let settings = r
        .latency
        .apply(RunSettings::live(cfg.shaper, duration_s + 2.0));
    let rig = sim_hal::SimRig::new(&mut world);
    let summary = runner::run(
        &mut rig.arm(),
        &mut rig.hand(),
        &mut rig.camera(),
        &mut ctl,
        &settings,
        &StateRing::new(),
        None,
    )
    .map_err(|e| e.to_string())?;
    let start_s = ctl.log.first().map_or(0.0, |l| l.t_s);
    let mut initial_px = Vec::new();
    let mut goal_px = Vec::new();
    let mut paths_px = Vec::new();
    for (path, goal) in ctl.paths_px.iter().zip(&ctl.goals_px) {
        if let Some(g) = goal {
            initial_px.push(path[0]);
            goal_px.push((g.x, g.y));
            paths_px.push(path.clone());
        }
    }
    Ok(Experiment1Trial {
        seed,
        speed_m_s,
        n_blobs: ctl.paths_px.len(),
        n_goals: goal_px.len(),
        initial_error_px: ctl.log.iter().find_map(|l| l.mean_error_px),
        converged_at_s: ctl
            .log
            .iter()
            .find(|l| {
                l.mean_error_px
                    .is_some_and(|e| e < cfg.servo.close_error_px)
            })
            .map(|l| l.t_s - start_s),
        summary,
        initial_px,
        goal_px,
        paths_px,
        log: ctl.log,
    })
}

#[derive(Serialize)]
struct Report<'a> {
    reference_height_m: f64,
    duration_s: f64,
    latency_ms: f64,
    /// The world, the mount and the latency, as the header says.
    header: String,
    trials: &'a [Experiment1Trial],
}

pub fn run(args: &Experiment1Args) -> Result<(), String> {
    super::check_speed(args.speed)?;
    if args.trials == 0 || !(args.duration_s > 0.0 && args.duration_s <= 60.0) {
        return Err("--trials must be ≥ 1 and --duration-s in (0, 60]".into());
    }
    let r = args.common.resolve()?;
    let mut runs: Vec<(u64, f64)> = (0..args.trials)
        .map(|k| (args.common.seed + k, 0.0))
        .collect();
    if args.dynamic {
        runs.extend((0..args.trials).map(|k| (args.common.seed + k, args.speed)));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.common.jobs)
        .build()
        .map_err(|e| e.to_string())?;
    let trials: Vec<Experiment1Trial> = pool.install(|| {
        runs.par_iter()
            .map(|(seed, v)| run_trial(&r, *seed, *v, args.duration_s, args.reference_height_m))
            .collect::<Result<_, _>>()
    })?;
    out_dir(&args.out)?;
    let mut series = Vec::new();
    for t in trials.iter().filter(|t| t.seed == args.common.seed) {
        let t0 = t.log.first().map_or(0.0, |l| l.t_s);
        let label = if t.speed_m_s > 0.0 {
            format!("dynamic ({} m/s)", t.speed_m_s)
        } else {
            "static".to_string()
        };
        series.push(Series::line(
            label,
            t.log
                .iter()
                .filter_map(|l| l.mean_error_px.map(|e| (l.t_s - t0, e)))
                .collect(),
        ));
        let name = if t.speed_m_s > 0.0 {
            "dynamic"
        } else {
            "static"
        };
        let (w, h) = (640, 480);
        image_plane_chart(
            &args.out.join(format!("fig7a_{name}_predicted")),
            &ImagePlaneChart {
                title: &format!("Experiment 1 ({name}): initial and predicted goal features"),
                width_px: w,
                height_px: h,
                initial_px: &t.initial_px,
                goal_px: &t.goal_px,
                paths_px: &[],
            },
        )?;
        image_plane_chart(
            &args.out.join(format!("fig7b_{name}_trajectories")),
            &ImagePlaneChart {
                title: &format!("Experiment 1 ({name}): feature trajectories"),
                width_px: w,
                height_px: h,
                initial_px: &t.initial_px,
                goal_px: &t.goal_px,
                paths_px: &t.paths_px,
            },
        )?;
    }
    line_chart(
        &args.out.join("fig5_feature_error"),
        &LineChart {
            title: "Experiment 1: mean feature error (blob target)",
            x_label: "time (s)",
            y_label: "mean feature error (px)",
            series: &series,
            markers: &[],
        },
    )?;
    let report = Report {
        reference_height_m: args.reference_height_m,
        duration_s: args.duration_s,
        latency_ms: args.common.latency_ms,
        header: r.header_lines(),
        trials: &trials,
    };
    write(
        &args.out,
        "experiment1.json",
        &serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?,
    )?;
    let mut md = format!(
        "# Experiment 1: predicted goal features, blob target\n\n{}\n\n\
         | test | seed | blobs | goals | initial error (px) | final error (px) | converged at (s) | outcome |\n\
         |---|---|---|---|---|---|---|---|\n",
        r.header_lines().replace('\n', "  \n")
    );
    for t in &trials {
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:?} |\n",
            if t.speed_m_s > 0.0 {
                "dynamic"
            } else {
                "static"
            },
            t.seed,
            t.n_blobs,
            t.n_goals,
            t.initial_error_px.map_or("–".into(), |e| format!("{e:.1}")),
            t.summary
                .final_feature_error_px
                .map_or("–".into(), |e| format!("{e:.1}")),
            t.converged_at_s.map_or("–".into(), |s| format!("{s:.2}")),
            t.summary.outcome,
        );
    }
    md += "\nFigures: [fig5_feature_error.png](fig5_feature_error.png) (paper Fig. 5), \
           fig7a_*_predicted.png (Fig. 7a: initial, predicted goal, ideal straight paths), \
           fig7b_*_trajectories.png (Fig. 7b: actual paths).\n";
    write(&args.out, "experiment1.md", &md)?;
    println!("{md}");
    Ok(())
}
