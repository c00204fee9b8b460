//! The simulated world in lockstep: a kinematic Panda stepped at 1 kHz, the Franka Hand, a wrist
//! D415 capturing at 30 Hz, and one object moving on the table. Driven tick by tick here, or
//! through the `hal` traits by the handles of [`crate::rig::SimRig`], so the controller runs on
//! it unchanged; ground truth is read through methods the controller never sees.

use crate::config::SimConfig;
use crate::gripper::{self, Contact, GraspVerdict, GripperSim, Mode};
use crate::motion::PlanarMotion;
use crate::objects::{make_object, Placed, Shape};
use crate::occluder::Occluder;
use crate::render::{self, RenderBuffers, RenderOptions, Scene, Table};
use crate::targets;
use crate::texture::{self, TextureStyle};
use hal::arm::{ArmCommand, DOF};
use hal::panda;
use hal::{ArmFault, ArmState, Gripper, GripperState, HalError, Intrinsics, RgbdCamera, RgbdFrame};
use nalgebra::{Isometry3, Point2, Point3, SVector, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

const TICK_S: f64 = 0.001;
/// Allowed overshoot of a limit before it counts as a violation (floating-point rounding of a
/// limiter that sits exactly on the limit).
const LIMIT_TOLERANCE: f64 = 1.005;
/// Damping of the twist → joint velocity resolution.
const DLS_DAMPING: f64 = 0.02;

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

/// A frame captured but not yet delivered: the state at exposure time.
#[derive(Debug, Clone)]
struct Snapshot {
    frame_index: u64,
    capture_time_s: f64,
    deliver_tick: u64,
    /// Camera and object poses over the exposure (one pose without blur).
    exposure: Vec<(Isometry3<f64>, Isometry3<f64>)>,
    brightness_gain: f32,
    /// The occluding card is in view.
    occluded: bool,
}

#[derive(Debug, Clone)]
struct ArmSim {
    q: [f64; DOF],
    dq: [f64; DOF],
    ddq: [f64; DOF],
    pending: Option<ArmCommand>,
    last: ArmCommand,
    last_twist: SVector<f64, 6>,
    last_twist_acc: SVector<f64, 6>,
    missed: u32,
    fault: Option<ArmFault>,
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
            name => make_object(name, cfg.seed).ok_or_else(|| {
                format!(
                    "unknown object '{name}'; choose one of {:?}, blob_target, chessboard",
                    crate::objects::OBJECT_NAMES
                )
            })?,
        };
        let radius = match object.shape {
            Shape::Box { size_m } => 0.5 * size_m[0].hypot(size_m[1]),
            Shape::Cylinder { radius_m, .. } => radius_m,
        };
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
            held: None,
            knocked: false,
            hand: GripperSim {
                width_m: panda::HAND_MAX_WIDTH_M,
                speed_m_s: cfg.gripper_speed_m_s,
                mode: Mode::Idle,
                grasp_band: None,
                stuck: cfg.faults.gripper_stuck,
                verdict: None,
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

    /// Teleport the arm to joint positions at rest (tests, calibration set-up). Refused while
    /// the object is held.
    pub fn set_joint_positions(&mut self, q_rad: &[f64; DOF]) -> Result<(), String> {
        if !panda::within_joint_limits(q_rad, 0.0) {
            return Err("joint positions outside the Panda's limits".into());
        }
        self.arm.q = *q_rad;
        self.arm.dq = [0.0; DOF];
        self.arm.ddq = [0.0; DOF];
        self.ee_history = [panda::base_T_ee(q_rad).translation.vector; 4];
        Ok(())
    }

    /// Joint positions as the encoders report them: the true ones plus Gaussian noise of σ =
    /// `joint_noise_rad`, drawn from a stream keyed by seed and tick, so reads within one tick
    /// agree and runs are reproducible. The reported `base_T_ee` is FK of these, as on the
    /// robot.
    fn measured_joint_positions(&self) -> [f64; DOF] {
        let sigma = self.cfg.joint_noise_rad;
        let mut q = self.arm.q;
        if sigma > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.cfg.seed ^ 0x6a6f_696e_7400 ^ self.tick.wrapping_mul(0xD1B5_4A32_D192_ED03),
            );
            for qi in q.iter_mut() {
                *qi += sigma * standard_normal(&mut rng);
            }
        }
        q
    }

    fn render_options(&self, gain: f32) -> RenderOptions {
        RenderOptions {
            min_range_m: self.cfg.min_range_m,
            max_range_m: self.cfg.max_range_m,
            brightness_gain: gain,
            antialias: true,
        }
    }

    // ----- stepping -----

    fn step_arm(&mut self) {
        let arm = &mut self.arm;
        if let Some(t) = self.cfg.faults.arm_reflex_at_s {
            if self.tick as f64 * TICK_S >= t && arm.fault.is_none() {
                arm.fault = Some(ArmFault::Reflex);
            }
        }
        if arm.fault.is_some() {
            arm.dq = [0.0; DOF];
            arm.ddq = [0.0; DOF];
            arm.pending = None;
            return;
        }
        let moving = arm.dq.iter().any(|v| *v != 0.0);
        let cmd = match arm.pending.take() {
            Some(c) => {
                arm.missed = 0;
                c
            }
            None => {
                if moving {
                    arm.missed += 1;
                    if arm.missed > self.cfg.max_missed_commands {
                        arm.fault = Some(ArmFault::CommunicationLost);
                        arm.dq = [0.0; DOF];
                        return;
                    }
                    arm.last
                } else {
                    return;
                }
            }
        };
        arm.last = cmd;
        let mut violation: Option<String> = None;
        let dq_cmd = match cmd {
            ArmCommand::JointVelocity(dq) => dq,
            ArmCommand::EeTwist(tw) => {
                let nu = tw.to_vector();
                let acc = (nu - arm.last_twist) / TICK_S;
                let jerk = (acc - arm.last_twist_acc) / TICK_S;
                let checks = [
                    (
                        nu.fixed_rows::<3>(0).norm(),
                        panda::EE_LINEAR_VEL_MAX_M_S,
                        "linear velocity",
                    ),
                    (
                        nu.fixed_rows::<3>(3).norm(),
                        panda::EE_ANGULAR_VEL_MAX_RAD_S,
                        "angular velocity",
                    ),
                    (
                        acc.fixed_rows::<3>(0).norm(),
                        panda::EE_LINEAR_ACC_MAX_M_S2,
                        "linear acceleration",
                    ),
                    (
                        acc.fixed_rows::<3>(3).norm(),
                        panda::EE_ANGULAR_ACC_MAX_RAD_S2,
                        "angular acceleration",
                    ),
                    (
                        jerk.fixed_rows::<3>(0).norm(),
                        panda::EE_LINEAR_JERK_MAX_M_S3,
                        "linear jerk",
                    ),
                    (
                        jerk.fixed_rows::<3>(3).norm(),
                        panda::EE_ANGULAR_JERK_MAX_RAD_S3,
                        "angular jerk",
                    ),
                ];
                for (value, limit, what) in checks {
                    if violation.is_none() && value > limit * LIMIT_TOLERANCE {
                        violation = Some(format!("Cartesian {what} {value:.4} > limit {limit}"));
                    }
                }
                arm.last_twist = nu;
                arm.last_twist_acc = acc;
                panda::resolve_twist_dls(&arm.q, &nu, DLS_DAMPING)
            }
        };
        for (i, &dq) in dq_cmd.iter().enumerate() {
            let acc = (dq - arm.dq[i]) / TICK_S;
            let jerk = (acc - arm.ddq[i]) / TICK_S;
            let q_next = arm.q[i] + dq * TICK_S;
            let v = if !dq.is_finite() {
                Some(format!("joint {} velocity is not finite", i + 1))
            } else if dq.abs() > panda::DQ_MAX_RAD_S[i] * LIMIT_TOLERANCE {
                Some(format!("joint {} velocity {dq:.4} rad/s", i + 1))
            } else if acc.abs() > panda::DDQ_MAX_RAD_S2[i] * LIMIT_TOLERANCE {
                Some(format!("joint {} acceleration {acc:.3} rad/s²", i + 1))
            } else if jerk.abs() > panda::DDDQ_MAX_RAD_S3[i] * LIMIT_TOLERANCE {
                Some(format!("joint {} jerk {jerk:.1} rad/s³", i + 1))
            } else if q_next < panda::Q_MIN_RAD[i] || q_next > panda::Q_MAX_RAD[i] {
                Some(format!("joint {} position {q_next:.4} rad", i + 1))
            } else {
                None
            };
            if violation.is_none() {
                violation = v;
            }
        }
        if let Some(v) = violation {
            self.stats.limit_violations += 1;
            if self.stats.first_violation.is_none() {
                self.stats.first_violation =
                    Some(format!("t={:.3}s: {v}", self.tick as f64 * TICK_S));
            }
            // A joint would leave its range: the real arm faults, so does the sim, always.
            let position = v.contains("position");
            if self.cfg.enforce_motion_limits || position {
                arm.fault = Some(ArmFault::MotionLimit);
                arm.dq = [0.0; DOF];
                arm.ddq = [0.0; DOF];
                return;
            }
        }
        // Limits not enforced: the arm saturates at its velocity limits instead.
        for (i, &cmd) in dq_cmd.iter().enumerate() {
            let dq = if cmd.is_finite() {
                cmd.clamp(-panda::DQ_MAX_RAD_S[i], panda::DQ_MAX_RAD_S[i])
            } else {
                0.0
            };
            arm.ddq[i] = (dq - arm.dq[i]) / TICK_S;
            arm.dq[i] = dq;
            arm.q[i] += dq * TICK_S;
        }
    }

    fn step_object(&mut self) {
        let t = self.time_s();
        let world_T_ee = panda::base_T_ee(&self.arm.q);
        let pose = if let Some(ee_T_obj) = self.held {
            world_T_ee * ee_T_obj
        } else if let Some(rest) = self.resting {
            rest
        } else {
            planar_pose(self.motion.pose(t), self.cfg.table_height_m)
        };
        self.scene.objects[0].world_T_obj = pose;
    }

    fn step_gripper(&mut self) {
        let world_T_ee = panda::base_T_ee(&self.arm.q);
        let hand = &mut self.hand;
        if hand.stuck {
            // The hand does not move: a grasp fails as the Franka Hand's does.
            hand.mode = Mode::Idle;
            hand.grasp_band = None;
            return;
        }
        let step = hand.speed_m_s * TICK_S;
        match hand.mode {
            Mode::Idle => {}
            Mode::Moving { target_m } => {
                if let Some(ee_T_obj) = self.held.take() {
                    // Opening releases the object onto the table where it is.
                    let w = world_T_ee * ee_T_obj;
                    let (_, _, yaw) = w.rotation.euler_angles();
                    self.resting = Some(planar_pose(
                        [w.translation.x, w.translation.y, yaw],
                        self.cfg.table_height_m,
                    ));
                }
                hand.width_m = approach(hand.width_m, target_m, step);
                if hand.width_m == target_m {
                    hand.mode = Mode::Idle;
                }
            }
            Mode::Grasping => {
                let next = (hand.width_m - step).max(0.0);
                let obj_T_ee = self.scene.objects[0].world_T_obj.inverse() * world_T_ee;
                let contact = gripper::contact(
                    &world_T_ee,
                    hand.width_m,
                    next,
                    &self.scene.objects[0],
                    self.knocked,
                );
                if !matches!(contact, Contact::None) && self.stats.contact_tcp_in_object_m.is_none()
                {
                    let p = obj_T_ee.translation.vector;
                    let a = obj_T_ee.rotation * Vector3::y();
                    self.stats.contact_tcp_in_object_m = Some([p.x, p.y, p.z]);
                    self.stats.contact_axis_in_object = Some([a.x, a.y, a.z]);
                }
                match contact {
                    Contact::None => {
                        hand.width_m = next;
                        if next == 0.0 {
                            hand.mode = Mode::Idle;
                            hand.verdict.get_or_insert(GraspVerdict::ClosedOnNothing);
                        }
                    }
                    Contact::Held { width_m, ee_T_obj } => {
                        hand.width_m = width_m;
                        hand.mode = Mode::Idle;
                        hand.verdict = Some(GraspVerdict::Held);
                        self.held = Some(ee_T_obj);
                        self.resting = None;
                    }
                    Contact::Slipped(v) => {
                        // The object slips out; the fingers carry on closing on nothing.
                        hand.verdict = Some(v);
                        hand.width_m = next;
                        hand.mode = Mode::Moving { target_m: 0.0 };
                        self.knocked = true;
                    }
                }
            }
        }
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
        self.stats.final_joint_speed_rad_s = self.arm.dq.iter().fold(0.0, |m, v| m.max(v.abs()));
        if self.held.is_none()
            && !matches!(self.hand.mode, Mode::Grasping)
            && gripper::finger_inside(&world_T_ee, self.hand.width_m, &self.scene.objects[0])
        {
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

    fn capture_if_due(&mut self) {
        // Frame k is exposed at k / rate; integer comparison keeps it exact.
        let due_tick =
            (self.next_frame_index as f64 * 1000.0 / self.cfg.camera_rate_hz).ceil() as u64;
        if self.tick < due_tick {
            return;
        }
        let index = self.next_frame_index;
        self.next_frame_index += 1;
        let f = self.cfg.faults;
        let t = self.time_s();
        if f.camera_stops_at_s.is_some_and(|s| t >= s) {
            return;
        }
        self.stats.frames_captured += 1;
        if f.drop_frame_prob > 0.0 && self.fault_rng.gen_bool(f.drop_frame_prob.min(1.0)) {
            self.stats.frames_dropped += 1;
            return;
        }
        let n_blur = if f.motion_blur_exposure_s > 0.0 {
            ((f.motion_blur_exposure_s / TICK_S).round() as usize).clamp(1, self.history.len())
        } else {
            1
        };
        let samples = 4.min(n_blur);
        let exposure = if samples == 1 {
            vec![self.history[0]]
        } else {
            (0..samples)
                .map(|k| self.history[k * (n_blur - 1) / (samples - 1)])
                .collect()
        };
        let gain = match f.brightness_change_at_s {
            Some(s) if t >= s => f.brightness_gain,
            _ => 1.0,
        };
        self.pending_frames.push_back(Snapshot {
            frame_index: index,
            capture_time_s: t,
            deliver_tick: self.tick + (f.frame_delay_s / TICK_S).round() as u64,
            exposure,
            brightness_gain: gain,
            occluded: self.occluder.as_ref().is_some_and(|o| o.active_at(t)),
        });
    }

    /// With a bounded frame queue, discard the oldest frames ready for delivery beyond the
    /// capacity (never rendered, so a caller that polls only when it needs an image pays for one
    /// render). Counted as dropped.
    fn enforce_frame_queue_capacity(&mut self) {
        let Some(capacity) = self.cfg.frame_queue_capacity else {
            return;
        };
        let ready = self
            .pending_frames
            .iter()
            .take_while(|s| s.deliver_tick <= self.tick)
            .count();
        for _ in capacity as usize..ready {
            self.pending_frames.pop_front();
            self.stats.frames_dropped += 1;
        }
    }

    fn render_snapshot(&mut self, snap: &Snapshot) -> RgbdFrame {
        let intr = self.cfg.intrinsics;
        let opts = self.render_options(snap.brightness_gain);
        let live_pose = self.scene.objects[0].world_T_obj;
        let n = snap.exposure.len();
        let mut acc: Vec<f32> = Vec::new();
        let occluder = self.occluder.as_ref().filter(|_| snap.occluded);
        let obj_T_card = occluder.map(|o| o.obj_T_card);
        if let Some(o) = occluder {
            // A small plain texture: cloning it costs far less than the render.
            self.scene.objects.push(Placed {
                object: o.card.clone(),
                world_T_obj: live_pose * o.obj_T_card,
            });
        }
        for (k, (world_T_cam, world_T_obj)) in snap.exposure.iter().enumerate() {
            self.scene.objects[0].world_T_obj = *world_T_obj;
            if let Some(obj_T_card) = obj_T_card {
                self.scene.objects[1].world_T_obj = world_T_obj * obj_T_card;
            }
            if k == 0 {
                render::render(&self.scene, world_T_cam, &intr, &opts, &mut self.buffers);
                if n > 1 {
                    acc = self.buffers.color.data.iter().map(|v| *v as f32).collect();
                }
            } else {
                let mut extra = RenderBuffers::new(&intr);
                render::render(&self.scene, world_T_cam, &intr, &opts, &mut extra);
                for (a, v) in acc.iter_mut().zip(extra.color.data.iter()) {
                    *a += *v as f32;
                }
            }
        }
        self.scene.objects[0].world_T_obj = live_pose;
        if obj_T_card.is_some() {
            self.scene.objects.truncate(1);
        }
        let mut color = self.buffers.color.clone();
        if n > 1 {
            for (c, a) in color.data.iter_mut().zip(acc.iter()) {
                *c = (a / n as f32).round() as u8;
            }
        }
        let mut depth = self.buffers.depth.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.cfg.seed ^ snap.frame_index.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        add_pixel_noise(&mut color.data, self.cfg.pixel_noise_levels, &mut rng);
        add_depth_noise(&mut depth.data_m, self.cfg.depth_noise_per_m, &mut rng);
        let f = self.cfg.faults;
        if f.depth_dropout_prob > 0.0 && rng.gen_bool(f.depth_dropout_prob.min(1.0)) {
            let (w, h) = (intr.width_px as usize, intr.height_px as usize);
            let (bw, bh) = (rng.gen_range(w / 8..w / 2), rng.gen_range(h / 8..h / 2));
            let (x0, y0) = (rng.gen_range(0..w - bw), rng.gen_range(0..h - bh));
            for y in y0..y0 + bh {
                depth.data_m[y * w + x0..y * w + x0 + bw].fill(f32::NAN);
            }
        }
        if f.depth_outlier_fraction > 0.0 {
            for d in depth.data_m.iter_mut() {
                if rng.gen_bool(f.depth_outlier_fraction.min(1.0)) {
                    *d = rng.gen_range(0.17..1.5);
                }
            }
        }
        RgbdFrame {
            color,
            depth,
            intrinsics: intr,
            capture_time_s: snap.capture_time_s,
            frame_index: snap.frame_index,
        }
    }
}

/// Move `x` toward `target` by at most `step`.
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if (target - x).abs() <= step {
        target
    } else {
        x + step * (target - x).signum()
    }
}

/// Pose of an object resting on the table at planar pose `(x, y, yaw)`.
pub fn planar_pose(p: [f64; 3], table_height_m: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], table_height_m),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p[2]),
    )
}

/// Approximately Gaussian colour noise (sum of three uniforms), σ in 8-bit levels.
fn add_pixel_noise(data: &mut [u8], sigma: f64, rng: &mut ChaCha8Rng) {
    if sigma <= 0.0 {
        return;
    }
    // Sum of three U(−a, a) has variance a²; scale so σ matches.
    let a = sigma as f32;
    for v in data.iter_mut() {
        let r: u32 = rng.gen();
        let s = ((r & 0x3ff) as f32 + ((r >> 10) & 0x3ff) as f32 + ((r >> 20) & 0x3ff) as f32)
            / 1023.0
            - 1.5;
        *v = (*v as f32 + s * 2.0 * a).round().clamp(0.0, 255.0) as u8;
    }
}

/// One standard normal sample (Box–Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Range-proportional depth noise σ = k · Z².
fn add_depth_noise(depth: &mut [f32], k_per_m: f64, rng: &mut ChaCha8Rng) {
    if k_per_m <= 0.0 {
        return;
    }
    for d in depth.iter_mut().filter(|d| d.is_finite()) {
        let z = *d as f64;
        *d = (z + standard_normal(rng) * k_per_m * z * z) as f32;
    }
}

/// Start configuration: hand pointing straight down (as in Franka's ready pose), the camera
/// `start_camera_height_m` above the table with its optical axis through the zone centre.
fn start_configuration(cfg: &SimConfig, ee_T_cam: &Isometry3<f64>) -> Result<[f64; DOF], String> {
    let ready_rot = panda::base_T_ee(&panda::Q_READY_RAD).rotation;
    let cam_axis_world = ready_rot * (ee_T_cam.rotation * Vector3::z());
    if cam_axis_world.z > -0.2 {
        return Err("the configured ee_T_cam does not look down when the hand does".into());
    }
    let c = cfg.motion.zone_centre_m;
    let target = Vector3::new(c[0], c[1], cfg.table_height_m);
    let dist = cfg.start_camera_height_m / -cam_axis_world.z;
    let cam_pos = target - cam_axis_world * dist;
    let base_T_cam =
        Isometry3::from_parts(Translation3::from(cam_pos), ready_rot * ee_T_cam.rotation);
    let base_T_ee = base_T_cam * ee_T_cam.inverse();
    panda::inverse_kinematics(&base_T_ee, &panda::Q_READY_RAD)
        .ok_or_else(|| "start pose above the object zone is out of the arm's reach".to_string())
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

    /// The arm as the robot would report it this tick (encoder noise included).
    pub fn arm_state(&self) -> ArmState {
        let q_rad = self.measured_joint_positions();
        ArmState {
            time_s: self.time_s(),
            q_rad,
            dq_rad_s: self.arm.dq,
            base_T_ee: panda::base_T_ee(&q_rad),
            fault: self.arm.fault,
            commanded: Some(hal::CommandEcho {
                dq_rad_s: self.arm.dq,
                ddq_rad_s2: self.arm.ddq,
            }),
        }
    }

    /// The command for the next tick. Must be given every tick while moving: a moving arm
    /// missing more than `max_missed_commands` faults (communication lost).
    pub fn command(&mut self, command: &ArmCommand) -> Result<(), HalError> {
        if let Some(f) = self.arm.fault {
            return Err(HalError::ArmFault(f));
        }
        self.arm.pending = Some(*command);
        Ok(())
    }

    /// Clear a fault at rest.
    pub fn recover(&mut self) -> Result<(), HalError> {
        if self.arm.dq.iter().any(|v| *v != 0.0) {
            return Err(HalError::InvalidRequest {
                device: "arm",
                detail: "cannot recover while moving".into(),
            });
        }
        self.arm.fault = None;
        self.arm.last = ArmCommand::JointVelocity([0.0; DOF]);
        self.arm.last_twist = SVector::zeros();
        self.arm.last_twist_acc = SVector::zeros();
        if self.cfg.faults.arm_reflex_at_s.is_some() {
            self.cfg.faults.arm_reflex_at_s = None;
        }
        Ok(())
    }
}

impl Gripper for SimWorld {
    fn move_to(&mut self, width_m: f64, _speed_m_s: f64) -> Result<(), HalError> {
        check_width(width_m)?;
        self.hand.mode = Mode::Moving { target_m: width_m };
        self.hand.grasp_band = None;
        Ok(())
    }

    fn grasp(
        &mut self,
        width_m: f64,
        _speed_m_s: f64,
        force_n: f64,
        epsilon_m: f64,
    ) -> Result<(), HalError> {
        check_width(width_m)?;
        if !(force_n.is_finite() && force_n > 0.0 && force_n <= 70.0) {
            return Err(HalError::InvalidRequest {
                device: "gripper",
                detail: format!("grasp force {force_n} N outside (0, 70] N"),
            });
        }
        self.stats.grasp_commands += 1;
        self.hand.mode = Mode::Grasping;
        self.hand.grasp_band = Some((width_m, epsilon_m));
        self.hand.verdict = None;
        Ok(())
    }

    fn state(&self) -> GripperState {
        GripperState {
            width_m: self.hand.width_m,
            max_width_m: panda::HAND_MAX_WIDTH_M,
            is_moving: !matches!(self.hand.mode, Mode::Idle),
            is_grasped: self.hand.reports_grasped(),
        }
    }
}

fn check_width(width_m: f64) -> Result<(), HalError> {
    if width_m.is_finite() && (0.0..=panda::HAND_MAX_WIDTH_M).contains(&width_m) {
        Ok(())
    } else {
        Err(HalError::InvalidRequest {
            device: "gripper",
            detail: format!("width {width_m} m outside 0–0.08 m"),
        })
    }
}

impl RgbdCamera for SimWorld {
    fn intrinsics(&self) -> Intrinsics {
        self.cfg.intrinsics
    }

    fn poll_frame(&mut self) -> Result<Option<RgbdFrame>, HalError> {
        match self.pending_frames.front() {
            Some(s) if s.deliver_tick <= self.tick => {
                let snap = self.pending_frames.pop_front().expect("front exists");
                Ok(Some(self.render_snapshot(&snap)))
            }
            _ => Ok(None),
        }
    }
}
