//! The real Franka Panda and Franka Hand over FCI, through `franka-rs` (feature `panda`).
//!
//! # Why joint velocities, not Cartesian velocities
//! The arm is driven through FCI's joint-velocity motion generator. With the Cartesian
//! interface the control box differentiates the commanded end-effector motion itself and checks
//! it against the *Cartesian* acceleration/jerk limits *and* against the joint limits after its
//! own inverse kinematics; near singularities or joint limits a smooth Cartesian command turns
//! into joint jumps, and the motion aborts with `cartesian_motion_generator_*_discontinuity` /
//! `joint_*_discontinuity` reflexes that the client cannot see coming. Commanding joint
//! velocities keeps the inverse kinematics on our side: the caller of
//! [`Arm::run`] (the controller's command shaper) resolves the twist and
//! limits each joint's acceleration and jerk against the Panda's own tables ([`crate::panda`]),
//! so what is sent is exactly what the box checks.
//!
//! # Realtime
//! [`Arm::run`] calls its closure once per millisecond from franka-rs's
//! control loop; the closure must not block or allocate. Nothing this module does inside the
//! loop allocates: the state conversion is fixed-size.
//!
//! franka-rs (like libfranka) raises the thread that *connects* to `SCHED_FIFO` at the highest
//! priority. A program whose control loop runs on another thread than the camera and planning
//! would then run its perception at realtime priority too, able to starve the loop. So
//! [`PandaArm::connect`] returns the connecting thread to normal scheduling, and
//! [`Arm::run`] raises whichever thread calls it for the motion's length.

use crate::arm::{ArmClock, ArmCommand, ArmFault, ArmState, CommandEcho, ControlStep, RunEnd, DOF};
use crate::gripper::GripperState;
use crate::{panda, Arm, Gripper, HalError};
use franka::{
    realtime, ControllerMode, FciVersion, FrankaError, JointVelocities, RealtimeConfig, Robot,
    RobotOptions, RobotState, MAX_CUTOFF_FREQUENCY,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread;

const ARM: &str = "Panda arm";
const HAND: &str = "Franka Hand";

/// How to connect to and configure the arm before any motion.
#[derive(Debug, Clone, PartialEq)]
pub struct PandaConfig {
    /// FCI address of the control box (`"172.16.0.2"`, optionally `":port"`).
    pub host: String,
    /// Require a `PREEMPT_RT` kernel and `SCHED_FIFO` priority (true on the real robot).
    pub realtime: bool,
    /// Collision thresholds: joint torques (N m) above which the arm stops (same for the
    /// acceleration and the constant-velocity phase); contacts are reported from half of it.
    pub torque_stop_nm: [f64; DOF],
    /// Cartesian force/torque thresholds (N, N m) above which the arm stops.
    pub force_stop: [f64; 6],
    /// Payload beyond the configured end effector (kg); the camera mount, for example.
    pub load_mass_kg: f64,
    /// Its centre of mass in the flange frame (m).
    pub load_com_flange_m: [f64; 3],
    /// Use franka-rs's client-side rate limiter on top of the caller's shaping. Off by default:
    /// the caller's command is then what the robot receives, so a limit error is the caller's.
    pub client_rate_limit: bool,
    /// Cutoff of franka-rs's low-pass filter on the command (Hz); 1000 disables it.
    pub cutoff_hz: f64,
}

impl PandaConfig {
    /// Conservative defaults for `host`: libfranka's example collision thresholds (20 N m /
    /// 20 N), no payload, no client-side rate limiting or filtering.
    pub fn new(host: &str) -> Self {
        Self {
            host: host.to_string(),
            realtime: true,
            torque_stop_nm: [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0],
            force_stop: [20.0, 20.0, 20.0, 25.0, 25.0, 25.0],
            load_mass_kg: 0.0,
            load_com_flange_m: [0.0, 0.0, 0.0],
            client_rate_limit: false,
            cutoff_hz: MAX_CUTOFF_FREQUENCY,
        }
    }
}

/// A connected Panda. Configured (collision behaviour, load) on connect, so motion may start.
pub struct PandaArm {
    robot: Robot,
    realtime: bool,
    fault: Option<ArmFault>,
    client_rate_limit: bool,
    cutoff_hz: f64,
}

fn franka_err(context: &str, e: FrankaError) -> HalError {
    match e {
        FrankaError::Control(c) => {
            let names = c.last_motion_errors.names();
            let fault = classify(&names);
            HalError::ArmStopped {
                fault,
                detail: format!(
                    "{context}: {} (errors: {}). Find the cause; then call recover() to clear \
                     it, or use the robot's Desk if it asks for manual recovery",
                    c.message,
                    if names.is_empty() {
                        "none reported".to_string()
                    } else {
                        names.join(", ")
                    }
                ),
            }
        }
        FrankaError::Network(d) => HalError::Communication {
            device: ARM,
            detail: format!(
                "{context}: {d}. Check the cable, that FCI is enabled in Desk, the brakes are \
                 open and the host address is the control box's"
            ),
        },
        FrankaError::IncompatibleVersion {
            server_version,
            library_version,
        } => HalError::Communication {
            device: ARM,
            detail: format!(
                "{context}: the robot speaks FCI version {server_version}, this client asked for \
                 {library_version}; franka-rs supports 5 (Panda, system 4.2) and 10 (FR3)"
            ),
        },
        FrankaError::Realtime(d) => HalError::InvalidRequest {
            device: ARM,
            detail: format!(
                "{context}: {}. Run on a PREEMPT_RT kernel with realtime priority allowed \
                 (limits.conf rtprio 99); only a simulator may do without (`--allow-non-realtime`, \
                 PandaConfig::realtime = false)",
                d.trim_end_matches('.')
            ),
        },
        other => HalError::InvalidRequest {
            device: ARM,
            detail: format!("{context}: {other}"),
        },
    }
}

/// Put the calling thread back on the default time-sharing scheduler. Failing to is harmless
/// (it can only fail for a thread that was never raised), so the result is not reported.
fn normal_scheduling() {
    // SAFETY: plain syscall wrappers on the calling thread with a zeroed parameter block.
    unsafe {
        let param: libc::sched_param = std::mem::zeroed();
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
    }
}

/// Map the robot's reported error names onto the HAL's fault classes.
fn classify(names: &[&str]) -> ArmFault {
    if names.iter().any(|n| n.contains("communication")) {
        ArmFault::CommunicationLost
    } else if names.iter().any(|n| n.contains("reflex")) {
        ArmFault::Reflex
    } else if names
        .iter()
        .any(|n| n.contains("discontinuity") || n.contains("violation") || n.contains("limits"))
    {
        ArmFault::MotionLimit
    } else {
        ArmFault::Reflex
    }
}

/// Convert franka-rs's state into the HAL's. The end-effector pose comes from the project's own
/// kinematics (flange + TCP offset, [`panda::base_T_ee`]) so it matches what the command path
/// resolves twists with, whatever end effector Desk is configured for. Allocation-free.
pub fn arm_state(s: &RobotState, fault: Option<ArmFault>) -> ArmState {
    ArmState {
        time_s: s.time.as_secs_f64(),
        q_rad: s.q,
        dq_rad_s: s.dq,
        base_T_ee: panda::base_T_ee(&s.q),
        fault,
        commanded: Some(CommandEcho {
            dq_rad_s: s.dq_d,
            ddq_rad_s2: s.ddq_d,
        }),
    }
}

impl PandaArm {
    /// Connect (FCI v10, falling back to v5 for a Panda), then set the collision behaviour and
    /// the load: both must be in place before the first motion.
    pub fn connect(cfg: &PandaConfig) -> Result<Self, HalError> {
        let realtime = if cfg.realtime {
            RealtimeConfig::Enforce
        } else {
            RealtimeConfig::Ignore
        };
        let robot = Robot::with_options(&cfg.host, RobotOptions::new(realtime))
            .map_err(|e| franka_err(&format!("connecting to {}", cfg.host), e));
        normal_scheduling();
        let robot = robot?;
        let lower = cfg.torque_stop_nm.map(|t| 0.5 * t);
        let lower_f = cfg.force_stop.map(|f| 0.5 * f);
        robot
            .set_collision_behavior_simple(lower, cfg.torque_stop_nm, lower_f, cfg.force_stop)
            .map_err(|e| franka_err("setting the collision behaviour", e))?;
        robot
            .set_load(cfg.load_mass_kg, cfg.load_com_flange_m, [0.0; 9])
            .map_err(|e| franka_err("setting the load", e))?;
        let arm = Self {
            robot,
            realtime: cfg.realtime,
            fault: None,
            client_rate_limit: cfg.client_rate_limit,
            cutoff_hz: cfg.cutoff_hz,
        };
        arm.read_state()?;
        Ok(arm)
    }

    /// Version the control box reported in the handshake.
    pub fn server_version(&self) -> u16 {
        self.robot.server_version()
    }

    /// Negotiated FCI protocol: 5 (Panda) or 10 (FR3).
    pub fn protocol_version(&self) -> u16 {
        match self.robot.fci_version() {
            FciVersion::V5 => 5,
            FciVersion::V10 => 10,
        }
    }

    /// One fresh state from the robot.
    pub fn read_state(&self) -> Result<ArmState, HalError> {
        let s = self
            .robot
            .read_once()
            .map_err(|e| franka_err("reading the robot state", e))?;
        Ok(arm_state(&s, self.fault))
    }

    /// The fault that ended the last motion, if not recovered since.
    pub fn fault(&self) -> Option<ArmFault> {
        self.fault
    }
}

impl Arm for PandaArm {
    fn state(&mut self) -> Result<ArmState, HalError> {
        self.read_state()
    }

    /// The 1 kHz joint-velocity loop (FCI's joint-velocity generator, joint impedance). Only
    /// [`ArmCommand::JointVelocity`] is accepted: a Cartesian command ends the motion at rest
    /// with an error. The calling thread is raised to realtime priority for the motion's length.
    fn run(
        &mut self,
        cycle: &mut dyn FnMut(&ArmState, f64) -> ControlStep,
    ) -> Result<RunEnd, HalError> {
        if let Some(f) = self.fault {
            return Err(HalError::ArmStopped {
                fault: f,
                detail: "an earlier motion ended with this fault; call recover() once its cause \
                         is understood"
                    .to_string(),
            });
        }
        if let Err(detail) = realtime::set_current_thread_to_highest_scheduler_priority() {
            if self.realtime {
                return Err(franka_err(
                    "raising the control thread's priority",
                    FrankaError::Realtime(detail),
                ));
            }
        }
        let mut cycles = 0u64;
        let mut cartesian = false;
        let result = self.robot.control_joint_velocities(
            |s, period| {
                cycles += 1;
                let step = cycle(&arm_state(s, None), period.as_secs_f64());
                let (dq, finished) = match step.command {
                    ArmCommand::JointVelocity(dq) => (dq, step.finished),
                    ArmCommand::EeTwist(_) => {
                        cartesian = true;
                        ([0.0; DOF], true)
                    }
                };
                let mut out = JointVelocities::new(dq);
                out.motion_finished = finished;
                out
            },
            ControllerMode::JointImpedance,
            self.client_rate_limit,
            self.cutoff_hz,
        );
        normal_scheduling();
        match result {
            Ok(()) if cartesian => Err(HalError::InvalidRequest {
                device: ARM,
                detail: "the Panda backend commands joint velocities; set shaper \
                         joint_velocity_mode = true"
                    .to_string(),
            }),
            Ok(()) => Ok(RunEnd { cycles }),
            Err(e) => {
                let err = franka_err(&format!("joint-velocity motion after {cycles} cycles"), e);
                if let HalError::ArmStopped { fault, .. } = &err {
                    self.fault = Some(*fault);
                } else {
                    self.fault = Some(ArmFault::CommunicationLost);
                }
                Err(err)
            }
        }
    }

    fn observe(&mut self, sample: &mut dyn FnMut(&ArmState) -> bool) -> Result<(), HalError> {
        while sample(&self.read_state()?) {}
        Ok(())
    }

    /// Clear a reflex with the robot's automatic error recovery. Call only on the user's
    /// request, with the cause understood and the workspace clear; the robot refuses when
    /// manual recovery (Desk) is needed, and that refusal is returned.
    fn recover(&mut self) -> Result<(), HalError> {
        self.robot
            .automatic_error_recovery()
            .map_err(|e| franka_err("automatic error recovery", e))?;
        self.fault = None;
        Ok(())
    }

    fn clock(&self) -> ArmClock {
        ArmClock::RealTime
    }
}

enum HandCommand {
    Home,
    Move {
        width_m: f64,
        speed_m_s: f64,
    },
    Grasp {
        width_m: f64,
        speed_m_s: f64,
        force_n: f64,
        epsilon_m: f64,
    },
}

#[derive(Debug, Default)]
struct HandShared {
    state: Option<GripperState>,
    last_error: Option<HalError>,
}

/// The Franka Hand. Commands go to a worker thread (the FCI gripper calls block until the
/// fingers stop) and a second thread keeps the latest state, so [`Gripper`] calls return at once.
/// Dropping it ends both threads and closes the connection (the hand serves one client).
pub struct PandaHand {
    /// `None` only while dropping: closing the channel ends the command thread.
    commands: Option<mpsc::Sender<HandCommand>>,
    closed: Arc<AtomicBool>,
    threads: Vec<thread::JoinHandle<()>>,
    shared: Arc<Mutex<HandShared>>,
    moving: Arc<AtomicBool>,
    max_width_m: f64,
    server_version: u16,
}

fn hand_err(context: &str, e: FrankaError) -> HalError {
    HalError::Communication {
        device: HAND,
        detail: format!(
            "{context}: {e}. Check that the hand is attached, enabled in Desk and homed"
        ),
    }
}

impl PandaHand {
    /// Connect to the hand of the robot at `host` (gripper port 1338 unless `host` names one).
    pub fn connect(host: &str) -> Result<Self, HalError> {
        let gripper = Arc::new(
            franka::Gripper::new(host)
                .map_err(|e| hand_err(&format!("connecting to {host}"), e))?,
        );
        let first = gripper
            .read_once()
            .map_err(|e| hand_err("reading the first state", e))?;
        let server_version = gripper.server_version();
        let shared = Arc::new(Mutex::new(HandShared::default()));
        let moving = Arc::new(AtomicBool::new(false));
        let to_state = |g: &franka::GripperState, moving: bool| GripperState {
            width_m: g.width,
            max_width_m: g.max_width,
            is_moving: moving,
            is_grasped: g.is_grasped,
        };
        if let Ok(mut s) = shared.lock() {
            s.state = Some(to_state(&first, false));
        }
        let (tx, rx) = mpsc::channel::<HandCommand>();
        let closed = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::with_capacity(2);
        {
            let gripper = Arc::clone(&gripper);
            let shared = Arc::clone(&shared);
            let moving = Arc::clone(&moving);
            let handle = thread::Builder::new()
                .name("franka-hand-cmd".into())
                .spawn(move || {
                    for cmd in rx {
                        let r = match cmd {
                            HandCommand::Home => gripper.homing(),
                            HandCommand::Move { width_m, speed_m_s } => {
                                gripper.move_gripper(width_m, speed_m_s)
                            }
                            HandCommand::Grasp {
                                width_m,
                                speed_m_s,
                                force_n,
                                epsilon_m,
                            } => gripper.grasp(width_m, speed_m_s, force_n, epsilon_m, epsilon_m),
                        };
                        moving.store(false, Ordering::SeqCst);
                        if let Err(e) = r {
                            if let Ok(mut s) = shared.lock() {
                                s.last_error = Some(hand_err("the last hand command", e));
                            }
                        }
                    }
                })
                .map_err(|e| HalError::Communication {
                    device: HAND,
                    detail: format!("could not start the command thread: {e}"),
                })?;
            threads.push(handle);
        }
        {
            let shared = Arc::clone(&shared);
            let moving = Arc::clone(&moving);
            let closed = Arc::clone(&closed);
            let handle = thread::Builder::new()
                .name("franka-hand-state".into())
                .spawn(move || {
                    while !closed.load(Ordering::SeqCst) {
                        let r = gripper.read_once();
                        let Ok(mut s) = shared.lock() else { return };
                        match r {
                            Ok(g) => s.state = Some(to_state(&g, moving.load(Ordering::SeqCst))),
                            Err(e) => {
                                s.last_error = Some(hand_err("reading the hand state", e));
                                return;
                            }
                        }
                    }
                })
                .map_err(|e| HalError::Communication {
                    device: HAND,
                    detail: format!("could not start the state thread: {e}"),
                })?;
            threads.push(handle);
        }
        Ok(Self {
            commands: Some(tx),
            closed,
            threads,
            shared,
            moving,
            max_width_m: first.max_width,
            server_version,
        })
    }

    /// Gripper protocol version the hand reported.
    pub fn server_version(&self) -> u16 {
        self.server_version
    }

    /// Start homing the fingers (measures the maximum width). Non-blocking.
    pub fn home(&mut self) -> Result<(), HalError> {
        self.send(HandCommand::Home)
    }

    /// The error of the last command or state read, taken (reported once).
    pub fn take_error(&mut self) -> Option<HalError> {
        self.shared
            .lock()
            .ok()
            .and_then(|mut s| s.last_error.take())
    }

    fn send(&mut self, cmd: HandCommand) -> Result<(), HalError> {
        if let Some(e) = self.take_error() {
            return Err(e);
        }
        if self.moving.swap(true, Ordering::SeqCst) {
            return Err(HalError::InvalidRequest {
                device: HAND,
                detail: "the fingers are still moving; wait until state().is_moving is false"
                    .to_string(),
            });
        }
        let sent = match &self.commands {
            Some(c) => c.send(cmd).is_ok(),
            None => false,
        };
        if sent {
            return Ok(());
        }
        self.moving.store(false, Ordering::SeqCst);
        Err(HalError::Communication {
            device: HAND,
            detail: "the hand's command thread has stopped; reconnect".to_string(),
        })
    }

    fn check_width(&self, width_m: f64) -> Result<(), HalError> {
        let max = if self.max_width_m > 0.0 {
            self.max_width_m
        } else {
            panda::HAND_MAX_WIDTH_M
        };
        if width_m.is_finite() && (0.0..=max).contains(&width_m) {
            Ok(())
        } else {
            Err(HalError::InvalidRequest {
                device: HAND,
                detail: format!("width {width_m} m is outside 0..{max} m"),
            })
        }
    }
}

impl Drop for PandaHand {
    /// Waits for a finger motion in progress to end, then for the state thread's last read.
    fn drop(&mut self) {
        self.closed.store(true, Ordering::SeqCst);
        self.commands = None;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Gripper for PandaHand {
    fn move_to(&mut self, width_m: f64, speed_m_s: f64) -> Result<(), HalError> {
        self.check_width(width_m)?;
        self.send(HandCommand::Move { width_m, speed_m_s })
    }

    fn grasp(
        &mut self,
        width_m: f64,
        speed_m_s: f64,
        force_n: f64,
        epsilon_m: f64,
    ) -> Result<(), HalError> {
        self.check_width(width_m)?;
        self.send(HandCommand::Grasp {
            width_m,
            speed_m_s,
            force_n,
            epsilon_m,
        })
    }

    fn state(&self) -> GripperState {
        let moving = self.moving.load(Ordering::SeqCst);
        let last = self.shared.lock().ok().and_then(|s| s.state);
        let mut s = last.unwrap_or(GripperState {
            width_m: 0.0,
            max_width_m: self.max_width_m,
            is_moving: moving,
            is_grasped: false,
        });
        s.is_moving = moving;
        s
    }
}
