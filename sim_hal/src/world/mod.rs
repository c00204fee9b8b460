//! The simulated world in lockstep: a kinematic Panda stepped at 1 kHz, the Franka Hand, a wrist
//! D415 capturing at 30 Hz, and one object moving on the table. Driven tick by tick here, or
//! through the `hal` traits by the handles of [`crate::rig::SimRig`], so the controller runs on
//! it unchanged; ground truth is read through methods the controller never sees.

use crate::config::SimConfig;
use crate::gripper::{self, GraspVerdict, GripperSim, Mode};
use crate::motion::PlanarMotion;
use crate::objects::{named_object, Placed};
use crate::occluder::Occluder;
use crate::render::{self, RenderBuffers, Scene, Table};
use crate::targets;
use crate::texture::{self, TextureStyle};
use hal::arm::{ArmCommand, DOF};
use hal::panda;
use nalgebra::{Isometry3, Point2, Point3, SVector, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

mod arm;
mod capture;
mod hand;
pub(crate) mod noise;

use arm::{start_configuration, ArmSim};
use capture::Snapshot;

const TICK_S: f64 = 0.001;

/// Ground-truth figures gathered every tick, for tests and experiment reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct TruthStats {
    pub max_ee_speed_m_s: f64,
    pub max_ee_accel_m_s2: f64,
    pub max_ee_jerk_m_s3: f64,
    /// Commands that broke a Panda velocity/acceleration/jerk limit (joint or Cartesian).
    pub limit_violations: u64,
    /// Which limit was broken first, in words.
    pub first_violation: Option<String>,
    pub min_tcp_height_above_table_m: f64,
    pub finger_collisions: u64,
    pub frames_captured: u64,
    pub frames_dropped: u64,
    /// Where the fingers first touched the object: the TCP and the closing axis in the object
    /// frame (for failure analysis).
    pub contact_tcp_in_object_m: Option<[f64; 3]>,
    pub contact_axis_in_object: Option<[f64; 3]>,
    /// The first tick an open finger was inside the object (what knocked it away).
    pub first_finger_collision: Option<FingerCollision>,
    /// Bounding box of the TCP positions over the trial (base frame, m): with
    /// `min_tcp_height_above_table_m`, what a workspace check needs.
    pub tcp_min_m: [f64; 3],
    pub tcp_max_m: [f64; 3],
    /// Smallest distance of any joint from either of its position limits (rad).
    pub min_joint_margin_rad: f64,
    /// Fastest joint at the last tick (rad/s): 0 once the arm is at rest.
    pub final_joint_speed_rad_s: f64,
    /// Grasp (close) commands the hand received.
    pub grasp_commands: u64,
    /// How the first grasp attempt ended (the trial's verdict is the last one's).
    pub first_grasp_verdict: Option<GraspVerdict>,
    /// Slipped objects pushed out of the hand (see `gripper::squeeze_out`).
    pub objects_squeezed_out: u64,
}

/// When and where a finger first hit the object before a grasp.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct FingerCollision {
    pub t_s: f64,
    /// The TCP in the object frame (m).
    pub tcp_in_object_m: [f64; 3],
    /// The hand's closing axis in the object frame.
    pub axis_in_object: [f64; 3],
    pub opening_m: f64,
}

/// The deterministic world. Same config (seed included) ⇒ bit-identical frames, joint
/// trajectories and outcomes.
pub struct SimWorld {
    cfg: SimConfig,
    tick: u64,
    arm: ArmSim,
    ee_T_cam: Isometry3<f64>,
    scene: Scene,
    /// The partial-occlusion fault's card, outside the scene except while a frame that sees it
    /// is rendered.
    occluder: Option<Occluder>,
    motion: PlanarMotion,
    /// Object resting where it was dropped (after a release), instead of following `motion`.
    resting: Option<Isometry3<f64>>,
    /// Where slips pushed the moving object off its path (world frame, m).
    motion_offset_m: Vector3<f64>,
    held: Option<Isometry3<f64>>,
    knocked: bool,
    hand: GripperSim,
    pending_frames: VecDeque<Snapshot>,
    next_frame_index: u64,
    history: VecDeque<(Isometry3<f64>, Isometry3<f64>)>,
    buffers: RenderBuffers,
    fault_rng: ChaCha8Rng,
    stats: TruthStats,
    ee_history: [Vector3<f64>; 4],
}

impl SimWorld {
    /// Build the world: scene, textures, object trajectory and the start pose (camera
    /// `start_camera_height_m` above the table, looking at the zone centre, hand pointing down).
    pub fn new(cfg: SimConfig) -> Result<Self, String> {
        cfg.validate()?;
        cfg.intrinsics.validate()?;
        if cfg.frame_queue_capacity == Some(0) {
            return Err(
                "frame_queue_capacity must be at least 1 (or absent to keep every frame)".into(),
            );
        }
        let board = cfg.chessboard;
        let sheet = board.sheet_size_m();
        if board.inner_cols < 2
            || board.inner_rows < 2
            || !(sheet[0].is_finite() && sheet[0] <= 0.6 && sheet[1] <= 0.6 && board.square_m > 0.0)
        {
            return Err(format!(
                "chessboard {board:?} must have at least 2 × 2 inner corners, positive squares \
                 and a sheet no larger than 0.6 m (square_m is in metres)"
            ));
        }
        let object = match cfg.object.as_str() {
            "blob_target" => targets::blob_target(cfg.seed),
            "chessboard" => targets::chessboard(&cfg.chessboard),
            name => {
                named_object(name, cfg.seed).map_err(|e| format!("{e}, blob_target, chessboard"))?
            }
        };
        let radius = object.shape.footprint_radius_m();
        let motion = PlanarMotion::new(&cfg.motion, radius, cfg.seed);
        // One metre of wood grain around the object zone, at 1 mm per texel.
        let zc = cfg.motion.zone_centre_m;
        let table = Table {
            height_m: cfg.table_height_m,
            texture: texture::generate(TextureStyle::Wood, 1.0, 1.0, 1000.0, cfg.seed ^ 0x7ab1e),
            texture_origin_m: [zc[0] - 0.5, zc[1] + 0.5],
            half_extent_m: 1.2,
        };
        let occluder = cfg
            .faults
            .occluder_from_s
            .map(|from_s| {
                Occluder::new(
                    &object,
                    from_s,
                    cfg.faults.occluder_cover_fraction,
                    cfg.faults.occluder_height_m,
                    cfg.seed,
                )
                .and_then(|o| o.lasting(cfg.faults.occluder_for_s))
            })
            .transpose()?;
        let world_T_obj = planar_pose(motion.pose(0.0), cfg.table_height_m);
        let scene = Scene {
            table,
            objects: vec![Placed {
                object,
                world_T_obj,
            }],
            light_dir: Vector3::new(0.3, 0.2, 1.0).normalize(),
            ambient: 0.35,
            diffuse: 0.6,
        };
        let ee_T_cam = cfg.ee_T_cam.to_isometry();
        let q = start_configuration(&cfg, &ee_T_cam)?;
        let buffers = RenderBuffers::new(&cfg.intrinsics);
        let start_tcp = panda::base_T_ee(&q).translation.vector;
        let mut world = Self {
            tick: 0,
            arm: ArmSim {
                q,
                dq: [0.0; DOF],
                ddq: [0.0; DOF],
                dq_true: [0.0; DOF],
                pending: None,
                last: ArmCommand::JointVelocity([0.0; DOF]),
                last_twist: SVector::zeros(),
                last_twist_acc: SVector::zeros(),
                missed: 0,
                fault: None,
            },
            ee_T_cam,
            scene,
            occluder,
            motion,
            resting: None,
            motion_offset_m: Vector3::zeros(),
            held: None,
            knocked: false,
            hand: GripperSim {
                width_m: panda::HAND_MAX_WIDTH_M,
                speed_m_s: cfg.gripper_speed_m_s,
                mode: Mode::Idle,
                grasp_band: None,
                stuck: cfg.faults.gripper_stuck,
                verdict: None,
                after_slip: false,
            },
            pending_frames: VecDeque::new(),
            next_frame_index: 0,
            history: VecDeque::new(),
            buffers,
            fault_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xfa17),
            stats: TruthStats {
                min_tcp_height_above_table_m: f64::INFINITY,
                tcp_min_m: [f64::INFINITY; 3],
                tcp_max_m: [f64::NEG_INFINITY; 3],
                min_joint_margin_rad: f64::INFINITY,
                ..Default::default()
            },
            ee_history: [start_tcp; 4],
            cfg,
        };
        world.record_history();
        world.capture_if_due();
        Ok(world)
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Time now (s).
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * TICK_S
    }

    // ----- ground truth (tests and reports only) -----

    /// True pose of the object in the base frame.
    pub fn object_pose(&self) -> Isometry3<f64> {
        self.scene.objects[0].world_T_obj
    }

    /// The object being simulated.
    pub fn object(&self) -> &crate::objects::Object {
        &self.scene.objects[0].object
    }

    /// The partial-occlusion card, when that fault is on.
    pub fn occluder(&self) -> Option<&Occluder> {
        self.occluder.as_ref()
    }

    /// True camera pose in the base frame.
    pub fn base_T_cam(&self) -> Isometry3<f64> {
        panda::base_T_ee(&self.arm.q) * self.ee_T_cam
    }

    /// True camera mount.
    pub fn ee_T_cam(&self) -> Isometry3<f64> {
        self.ee_T_cam
    }

    /// Where a point given in the object frame appears in the image now.
    pub fn project_object_point(&self, obj_p: &Point3<f64>) -> Option<Point2<f64>> {
        let world_p = self.object_pose() * obj_p;
        render::project_world_point(&self.base_T_cam(), &self.cfg.intrinsics, &world_p)
    }

    /// How the last grasp attempt ended, if one ended.
    pub fn grasp_verdict(&self) -> Option<GraspVerdict> {
        self.hand.verdict
    }

    /// Whether the object rides in the hand.
    pub fn object_held(&self) -> bool {
        self.held.is_some()
    }

    pub fn stats(&self) -> &TruthStats {
        &self.stats
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Noise-free render of the current scene from any camera pose (for tests that need views
    /// the arm is not at).
    pub fn render_view(&self, world_T_cam: &Isometry3<f64>) -> RenderBuffers {
        let mut out = RenderBuffers::new(&self.cfg.intrinsics);
        render::render(
            &self.scene,
            world_T_cam,
            &self.cfg.intrinsics,
            &self.render_options(1.0),
            &mut out,
        );
        out
    }

    /// A camera pose looking at the object's top centre from `height_m` above the table, with the
    /// hand pointing straight down (as the arm would hold it): for views in tests and `sim-view`.
    pub fn camera_above_object(&self, height_m: f64) -> Isometry3<f64> {
        let obj = self.object_pose();
        let top = obj * Point3::new(0.0, 0.0, self.object().shape.height_m());
        let ready_rot = panda::base_T_ee(&panda::Q_READY_RAD).rotation;
        let rot = ready_rot * self.ee_T_cam.rotation;
        let axis = rot * Vector3::z();
        let dist = (height_m - (top.z - self.cfg.table_height_m)) / -axis.z;
        Isometry3::from_parts(Translation3::from(top.coords - axis * dist), rot)
    }

    /// Place the object at a planar pose and hold it static there (tests).
    pub fn set_object_pose(&mut self, x_m: f64, y_m: f64, yaw_rad: f64) {
        let p = planar_pose([x_m, y_m, yaw_rad], self.cfg.table_height_m);
        self.resting = Some(p);
        self.held = None;
        self.scene.objects[0].world_T_obj = p;
    }

    // ----- stepping -----

    fn step_object(&mut self) {
        let t = self.time_s();
        let world_T_ee = panda::base_T_ee(&self.arm.q);
        let pose = if let Some(ee_T_obj) = self.held {
            world_T_ee * ee_T_obj
        } else if let Some(rest) = self.resting {
            rest
        } else {
            Translation3::from(self.motion_offset_m)
                * planar_pose(self.motion.pose(t), self.cfg.table_height_m)
        };
        self.scene.objects[0].world_T_obj = pose;
    }

    fn step_truth(&mut self) {
        let world_T_ee = panda::base_T_ee(&self.arm.q);
        let p = world_T_ee.translation.vector;
        self.stats.min_tcp_height_above_table_m = self
            .stats
            .min_tcp_height_above_table_m
            .min(p.z - self.cfg.table_height_m);
        for k in 0..3 {
            self.stats.tcp_min_m[k] = self.stats.tcp_min_m[k].min(p[k]);
            self.stats.tcp_max_m[k] = self.stats.tcp_max_m[k].max(p[k]);
        }
        for (i, q) in self.arm.q.iter().enumerate() {
            let margin = (q - panda::Q_MIN_RAD[i]).min(panda::Q_MAX_RAD[i] - q);
            self.stats.min_joint_margin_rad = self.stats.min_joint_margin_rad.min(margin);
        }
        self.stats.final_joint_speed_rad_s =
            self.arm.dq_true.iter().fold(0.0, |m, v| m.max(v.abs()));
        let touching = self.held.is_none()
            && !matches!(self.hand.mode, Mode::Grasping)
            && gripper::finger_inside(&world_T_ee, self.hand.width_m, &self.scene.objects[0]);
        // The object that slipped out is pushed along by the hand until the hand's next
        // command (Close keeps servoing on it while the fingers shut).
        let pushed = touching && self.hand.after_slip && {
            let shift =
                gripper::squeeze_out(&world_T_ee, self.hand.width_m, &self.scene.objects[0]);
            shift.inspect(|&s| self.displace_object(s)).is_some()
        };
        if touching && !pushed {
            self.stats.finger_collisions += 1;
            self.knocked = true;
            if self.stats.first_finger_collision.is_none() {
                let obj_T_ee = self.scene.objects[0].world_T_obj.inverse() * world_T_ee;
                let (p, a) = (
                    obj_T_ee.translation.vector,
                    obj_T_ee.rotation * Vector3::y(),
                );
                self.stats.first_finger_collision = Some(FingerCollision {
                    t_s: self.time_s(),
                    tcp_in_object_m: [p.x, p.y, p.z],
                    axis_in_object: [a.x, a.y, a.z],
                    opening_m: self.hand.width_m,
                });
            }
        }
        // Finite differences of the TCP position over the last ticks.
        self.ee_history.rotate_right(1);
        self.ee_history[0] = p;
        let h = &self.ee_history;
        let v = (h[0] - h[1]) / TICK_S;
        let a = (h[0] - 2.0 * h[1] + h[2]) / (TICK_S * TICK_S);
        let j = (h[0] - 3.0 * h[1] + 3.0 * h[2] - h[3]) / (TICK_S * TICK_S * TICK_S);
        let s = &mut self.stats;
        s.max_ee_speed_m_s = s.max_ee_speed_m_s.max(v.norm());
        s.max_ee_accel_m_s2 = s.max_ee_accel_m_s2.max(a.norm());
        s.max_ee_jerk_m_s3 = s.max_ee_jerk_m_s3.max(j.norm());
    }

    fn record_history(&mut self) {
        self.history
            .push_front((self.base_T_cam(), self.scene.objects[0].world_T_obj));
        self.history.truncate(64);
    }
}

/// Pose of an object resting on the table at planar pose `(x, y, yaw)`.
pub fn planar_pose(p: [f64; 3], table_height_m: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], table_height_m),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p[2]),
    )
}

/// The arm and the clock, driven directly (tests, the lockstep [`crate::rig::SimArm`]).
impl SimWorld {
    /// Command period (s): 1 ms, as on the Panda.
    pub fn period_s(&self) -> f64 {
        TICK_S
    }

    /// Advance one command period: arm (applying the pending command), object, hand, truth,
    /// camera capture.
    pub fn tick(&mut self) {
        self.tick += 1;
        self.step_arm();
        self.step_object();
        self.step_gripper();
        self.step_truth();
        self.record_history();
        self.capture_if_due();
        self.enforce_frame_queue_capacity();
    }
}
