//! The command shaper: watchdog, workspace and floor barriers, continuity filter and the
//! Panda's Cartesian rate limits, optionally resolved to joint velocities with joint-limit
//! braking. Runs every 1 ms; fixed-size state only, so a tick never allocates.

use super::mailbox::{Receiver, TimedTwist};
use crate::error::ConfigError;
use hal::arm::{ArmCommand, ArmState, DOF};
use hal::panda;
use hal::Twist;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The box the TCP must stay in, and the table floor under it (base frame, m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
    /// Lowest the TCP may go: table top plus a margin for the fingertips.
    pub floor_z_m: f64,
    /// Allowed speed towards a boundary per metre of distance to it (1/s): the closer, the
    /// slower, reaching zero on the boundary, so the stop is smooth.
    pub barrier_gain_per_s: f64,
}

impl Default for Workspace {
    fn default() -> Self {
        Self {
            min_m: [0.15, -0.45, 0.0],
            max_m: [0.85, 0.45, 0.80],
            floor_z_m: 0.005,
            barrier_gain_per_s: 3.0,
        }
    }
}

/// Which joint acceleration/jerk table a joint-velocity stream is shaped inside (each joint is
/// held to `joint_limit_fraction` of it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointStreamLimits {
    /// The Panda's (FER) limit sheet, which a Panda on FCI v5 checks the stream with.
    #[default]
    Panda,
    /// The stricter of the sheet and libfranka ≥ 0.10's uniform 10 rad/s² / 5000 rad/s³, which an
    /// FCI v10 control box (FR3) checks with, and franka-sim whatever protocol it speaks.
    Fci10,
}

impl JointStreamLimits {
    /// The table a robot speaking FCI `protocol` checks a joint-velocity stream with.
    pub fn for_protocol(protocol: u16) -> Self {
        if protocol >= 10 {
            Self::Fci10
        } else {
            Self::Panda
        }
    }

    pub fn acceleration_rad_s2(self) -> &'static [f64; DOF] {
        match self {
            Self::Panda => &panda::DDQ_MAX_RAD_S2,
            Self::Fci10 => &panda::DDQ_STREAM_MAX_RAD_S2,
        }
    }

    pub fn jerk_rad_s3(self) -> &'static [f64; DOF] {
        match self {
            Self::Panda => &panda::DDDQ_MAX_RAD_S3,
            Self::Fci10 => &panda::DDDQ_STREAM_MAX_RAD_S3,
        }
    }
}

/// Limits and filter settings. Every limit must be at or below the Panda's own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShaperConfig {
    pub linear_vel_max_m_s: f64,
    pub linear_acc_max_m_s2: f64,
    pub linear_jerk_max_m_s3: f64,
    pub angular_vel_max_rad_s: f64,
    pub angular_acc_max_rad_s2: f64,
    pub angular_jerk_max_rad_s3: f64,
    /// Time constant of the continuity filter (s): a step in the target becomes an
    /// acceleration-limited, jerk-limited exponential approach.
    pub smoothing_time_s: f64,
    /// No new target for this long ⇒ smooth stop (s).
    pub watchdog_timeout_s: f64,
    pub workspace: Workspace,
    /// Command joint velocities (resolved by damped least squares) instead of a Cartesian twist.
    /// Each joint is then also held to this fraction of its acceleration and jerk limits, so no
    /// configuration (near a singularity, say) can turn a smooth twist into a joint reflex.
    pub joint_velocity_mode: bool,
    pub joint_limit_fraction: f64,
    /// The joint table that fraction is of: the connected robot's (`vsgrasp run` picks it
    /// from the FCI protocol).
    pub joint_stream_limits: JointStreamLimits,
    /// Joints brake so as to stop this far inside their limits (rad).
    pub joint_limit_margin_rad: f64,
    /// Deceleration used for joint-limit braking (rad/s²).
    pub joint_brake_acc_rad_s2: f64,
}

impl Default for ShaperConfig {
    fn default() -> Self {
        // Well inside the Panda's limits (1.7 m/s, 13 m/s², 6500 m/s³; 2.5 rad/s, 25 rad/s²,
        // 12500 rad/s³): a servoing arm near people has no business going faster.
        Self {
            linear_vel_max_m_s: 0.5,
            linear_acc_max_m_s2: 3.0,
            linear_jerk_max_m_s3: 1000.0,
            angular_vel_max_rad_s: 1.2,
            angular_acc_max_rad_s2: 6.0,
            angular_jerk_max_rad_s3: 2000.0,
            smoothing_time_s: 0.05,
            watchdog_timeout_s: 0.05,
            workspace: Workspace::default(),
            joint_velocity_mode: true,
            joint_limit_fraction: 0.5,
            joint_stream_limits: JointStreamLimits::Panda,
            joint_limit_margin_rad: 0.05,
            joint_brake_acc_rad_s2: 2.0,
        }
    }
}

impl ShaperConfig {
    /// Refuse limits above the Panda's, non-positive or non-finite settings, an empty box.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos = [
            (
                "linear_vel_max_m_s",
                self.linear_vel_max_m_s,
                panda::EE_LINEAR_VEL_MAX_M_S,
            ),
            (
                "linear_acc_max_m_s2",
                self.linear_acc_max_m_s2,
                panda::EE_LINEAR_ACC_MAX_M_S2,
            ),
            (
                "linear_jerk_max_m_s3",
                self.linear_jerk_max_m_s3,
                panda::EE_LINEAR_JERK_MAX_M_S3,
            ),
            (
                "angular_vel_max_rad_s",
                self.angular_vel_max_rad_s,
                panda::EE_ANGULAR_VEL_MAX_RAD_S,
            ),
            (
                "angular_acc_max_rad_s2",
                self.angular_acc_max_rad_s2,
                panda::EE_ANGULAR_ACC_MAX_RAD_S2,
            ),
            (
                "angular_jerk_max_rad_s3",
                self.angular_jerk_max_rad_s3,
                panda::EE_ANGULAR_JERK_MAX_RAD_S3,
            ),
        ];
        for (name, v, limit) in pos {
            if !(v.is_finite() && v > 0.0 && v <= limit) {
                return Err(ConfigError::refused(
                    name,
                    format!("{name} = {v} must be in (0, {limit}] (the Panda's limit)"),
                ));
            }
        }
        for (name, v) in [
            ("smoothing_time_s", self.smoothing_time_s),
            ("watchdog_timeout_s", self.watchdog_timeout_s),
            (
                "workspace.barrier_gain_per_s",
                self.workspace.barrier_gain_per_s,
            ),
            ("joint_brake_acc_rad_s2", self.joint_brake_acc_rad_s2),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::refused(
                    name,
                    format!("{name} = {v} must be a positive number"),
                ));
            }
        }
        if !(self.joint_limit_fraction > 0.0 && self.joint_limit_fraction <= 1.0) {
            return Err(ConfigError::refused(
                "joint_limit_fraction",
                format!(
                    "joint_limit_fraction = {} must be in (0, 1]",
                    self.joint_limit_fraction
                ),
            ));
        }
        if !(self.joint_limit_margin_rad.is_finite() && self.joint_limit_margin_rad >= 0.0) {
            return Err(ConfigError::refused(
                "joint_limit_margin_rad",
                "joint_limit_margin_rad must be ≥ 0",
            ));
        }
        let w = &self.workspace;
        for k in 0..3 {
            if !(w.min_m[k].is_finite() && w.max_m[k].is_finite() && w.min_m[k] < w.max_m[k]) {
                return Err(ConfigError::refused(
                    "workspace.min_m",
                    format!(
                        "workspace axis {k}: min {} must be below max {}",
                        w.min_m[k], w.max_m[k]
                    ),
                ));
            }
        }
        if !(w.floor_z_m.is_finite() && w.floor_z_m < w.max_m[2]) {
            return Err(ConfigError::refused(
                "workspace.floor_z_m",
                format!("workspace.floor_z_m = {} must be below max z", w.floor_z_m),
            ));
        }
        Ok(())
    }
}

/// Time constant with which the joint command follows the resolved twist (s).
const JOINT_TRACKING_S: f64 = 0.005;

/// An echo further than this from the last command (rad/s) is not the command read back
/// through the wire's float32 (at most ~2e-7 rad/s off at the Panda's speeds) but a
/// substitute: the robot extrapolated a lost packet.
const ECHO_TOLERANCE_RAD_S: f64 = 1e-6;

/// The joint velocity and acceleration the robot applied last cycle, which it differences the
/// next command against, given its echo and what was sent (`sent_dq`, `sent_ddq`).
///
/// An echo whose velocity differs from the one sent is a substitute: after a lost packet the
/// robot extrapolated (velocity += frozen acceleration · 1 ms), so the next command must be
/// one rate-limited step from the echo, velocity *and* acceleration. An echo of the velocity
/// sent means the command was applied, so its acceleration is the one sent: a robot reports
/// the same, and franka-sim on a loaded host, applying a late command without recording it,
/// echoes it beside a stale acceleration that its own check does not use. A non-finite echo is
/// ignored.
pub fn applied_motion(
    echo: Option<&hal::CommandEcho>,
    sent_dq: &[f64; DOF],
    sent_ddq: &[f64; DOF],
) -> ([f64; DOF], [f64; DOF]) {
    let Some(echo) = echo else {
        return (*sent_dq, *sent_ddq);
    };
    let differs = sent_dq
        .iter()
        .zip(echo.dq_rad_s.iter())
        .any(|(ours, applied)| (ours - applied).abs() > ECHO_TOLERANCE_RAD_S);
    let finite = echo
        .dq_rad_s
        .iter()
        .chain(echo.ddq_rad_s2.iter())
        .all(|v| v.is_finite());
    if differs && finite {
        (echo.dq_rad_s, echo.ddq_rad_s2)
    } else {
        (*sent_dq, *sent_ddq)
    }
}

/// What the last tick did, for logs and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShaperStatus {
    /// The twist commanded this tick (base frame, TCP).
    pub base_twist: Twist,
    /// No fresh target: decelerating to rest.
    pub watchdog_tripped: bool,
    /// A workspace or floor barrier reduced the target.
    pub at_boundary: bool,
    /// A stop was requested and the arm is decelerating or at rest.
    pub stopping: bool,
}

/// Rate-limited state of one 3-vector (linear or angular).
#[derive(Debug, Clone, Copy, Default)]
struct Axis3 {
    v: Vector3<f64>,
    a: Vector3<f64>,
}

fn clamp_norm(x: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = x.norm();
    if n > max && n > 0.0 {
        x * (max / n)
    } else {
        x
    }
}

impl Axis3 {
    /// One tick of the continuity filter: the acceleration that would close the velocity error
    /// in `tau`, clipped to `a_max`, reached under the jerk limit.
    fn step(
        &mut self,
        target: Vector3<f64>,
        dt: f64,
        tau: f64,
        v_max: f64,
        a_max: f64,
        j_max: f64,
    ) {
        let target = clamp_norm(target, v_max);
        let a_des = clamp_norm((target - self.v) / tau, a_max);
        // Approaching the target the jerk limit must also be able to bring a back to zero in
        // time: cap a by sqrt(2 j |Δv|) along the remaining error.
        let err = (target - self.v).norm();
        let a_des = clamp_norm(a_des, (2.0 * j_max * err).sqrt());
        self.a += clamp_norm(a_des - self.a, j_max * dt);
        self.v += self.a * dt;
        // The exponential tail never ends; settle once the error is negligible (a 10 µm/s,
        // 0.01 m/s² snap is far inside every limit), so a stop really reaches rest.
        if (target - self.v).norm() < 1e-5 && self.a.norm() < 1e-2 {
            self.v = target;
            self.a = Vector3::zeros();
        }
    }
}

/// The 1 kHz shaper. Create once; call [`CommandShaper::tick`] every command period.
pub struct CommandShaper {
    cfg: ShaperConfig,
    linear: Axis3,
    angular: Axis3,
    /// Last joint velocity and acceleration commanded (joint mode).
    dq: [f64; DOF],
    ddq: [f64; DOF],
    target: Option<TimedTwist>,
    stop_requested: bool,
}

impl CommandShaper {
    pub fn new(cfg: ShaperConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            linear: Axis3::default(),
            angular: Axis3::default(),
            dq: [0.0; DOF],
            ddq: [0.0; DOF],
            target: None,
            stop_requested: false,
        })
    }

    pub fn config(&self) -> &ShaperConfig {
        &self.cfg
    }

    /// Decelerate to rest and ignore further targets until [`CommandShaper::resume`].
    pub fn request_stop(&mut self) {
        self.stop_requested = true;
    }

    pub fn resume(&mut self) {
        self.stop_requested = false;
    }

    /// Whether the commanded motion has come to rest.
    pub fn at_rest(&self) -> bool {
        self.linear.v.norm() < 1e-6
            && self.angular.v.norm() < 1e-6
            && self.dq.iter().all(|v| v.abs() < 1e-6)
    }

    /// One command period: take the newest target from `inbox`, shape it, and return the
    /// command for the arm.
    pub fn tick(
        &mut self,
        now_s: f64,
        dt_s: f64,
        arm: &ArmState,
        inbox: &mut Receiver<'_>,
    ) -> (ArmCommand, ShaperStatus) {
        if let Some(t) = inbox.latest() {
            if t.base_twist.is_finite() {
                self.target = Some(t);
            }
        }
        let fresh = self
            .target
            .filter(|t| now_s - t.issued_s <= self.cfg.watchdog_timeout_s);
        let mut target = match (self.stop_requested, fresh) {
            (false, Some(t)) => t.base_twist,
            _ => Twist::ZERO,
        };
        let at_boundary = self.apply_workspace(&mut target, &arm.base_T_ee.translation.vector);
        let c = &self.cfg;
        self.linear.step(
            target.linear_m_s,
            dt_s,
            c.smoothing_time_s,
            c.linear_vel_max_m_s,
            c.linear_acc_max_m_s2,
            c.linear_jerk_max_m_s3,
        );
        self.angular.step(
            target.angular_rad_s,
            dt_s,
            c.smoothing_time_s,
            c.angular_vel_max_rad_s,
            c.angular_acc_max_rad_s2,
            c.angular_jerk_max_rad_s3,
        );
        let base_twist = Twist::new(self.linear.v, self.angular.v);
        let command = if c.joint_velocity_mode {
            if let Some(echo) = &arm.commanded {
                self.anchor_on_echo(echo);
            }
            let dq = self.joint_velocities(&arm.q_rad, &base_twist);
            ArmCommand::JointVelocity(self.limit_joint_rates(dq, dt_s))
        } else {
            ArmCommand::EeTwist(base_twist)
        };
        let status = ShaperStatus {
            base_twist,
            watchdog_tripped: !self.stop_requested && fresh.is_none(),
            at_boundary,
            stopping: self.stop_requested,
        };
        (command, status)
    }

    /// Velocity barriers: towards each face of the box and the floor, the allowed speed is
    /// `gain · distance`, zero on the face; moving away is always allowed.
    fn apply_workspace(&self, target: &mut Twist, tcp_m: &Vector3<f64>) -> bool {
        let w = &self.cfg.workspace;
        let g = w.barrier_gain_per_s;
        let mut limited = false;
        for k in 0..3 {
            let lo = if k == 2 {
                w.min_m[2].max(w.floor_z_m)
            } else {
                w.min_m[k]
            };
            let down_max = g * (tcp_m[k] - lo).max(0.0);
            let up_max = g * (w.max_m[k] - tcp_m[k]).max(0.0);
            let v = target.linear_m_s[k];
            let clamped = v.clamp(-down_max, up_max);
            if clamped != v {
                limited = true;
                target.linear_m_s[k] = clamped;
            }
        }
        limited
    }

    /// Continue from what the robot applied ([`applied_motion`]).
    fn anchor_on_echo(&mut self, echo: &hal::CommandEcho) {
        (self.dq, self.ddq) = applied_motion(Some(echo), &self.dq, &self.ddq);
    }

    /// Per-joint acceleration and jerk limits on the joint command: the acceleration may move
    /// from the last one by at most `jerk · dt`, and stays within the acceleration limit.
    fn limit_joint_rates(&mut self, dq_des: [f64; DOF], dt: f64) -> [f64; DOF] {
        let f = self.cfg.joint_limit_fraction;
        let (acc, jerk) = (
            self.cfg.joint_stream_limits.acceleration_rad_s2(),
            self.cfg.joint_stream_limits.jerk_rad_s3(),
        );
        for (i, &want) in dq_des.iter().enumerate() {
            let a_max = acc[i] * f;
            let j_step = jerk[i] * f * dt;
            // Track the resolved velocity within a few ticks, braking early enough that the
            // jerk limit can bring the acceleration back to zero on arrival (no overshoot).
            let err = want - self.dq[i];
            let brake = (2.0 * jerk[i] * f * err.abs()).sqrt();
            let a_des = (err / JOINT_TRACKING_S).clamp(-brake, brake);
            let a = a_des
                .clamp(self.ddq[i] - j_step, self.ddq[i] + j_step)
                .clamp(-a_max, a_max);
            self.ddq[i] = a;
            self.dq[i] += a * dt;
        }
        self.dq
    }

    /// Damped least-squares joint velocities, braked near the joint limits so each joint could
    /// still stop `joint_limit_margin_rad` inside its range, and scaled into the velocity limits.
    fn joint_velocities(&self, q: &[f64; DOF], base_twist: &Twist) -> [f64; DOF] {
        let mut dq = panda::resolve_twist_dls(q, &base_twist.to_vector(), 0.02);
        let c = &self.cfg;
        let mut scale: f64 = 1.0;
        for i in 0..DOF {
            let room_lo = (q[i] - panda::Q_MIN_RAD[i] - c.joint_limit_margin_rad).max(0.0);
            let room_hi = (panda::Q_MAX_RAD[i] - c.joint_limit_margin_rad - q[i]).max(0.0);
            let v_lo = (2.0 * c.joint_brake_acc_rad_s2 * room_lo).sqrt();
            let v_hi = (2.0 * c.joint_brake_acc_rad_s2 * room_hi).sqrt();
            dq[i] = dq[i].clamp(-v_lo, v_hi);
            let lim = panda::DQ_MAX_RAD_S[i] * 0.9;
            if dq[i].abs() > lim {
                scale = scale.min(lim / dq[i].abs());
            }
        }
        dq.iter_mut().for_each(|v| *v *= scale);
        dq
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::command::mailbox::{split, Mailbox};
    use nalgebra::Isometry3;

    fn arm_at(x: f64, y: f64, z: f64) -> ArmState {
        ArmState {
            time_s: 0.0,
            q_rad: panda::Q_READY_RAD,
            dq_rad_s: [0.0; DOF],
            base_T_ee: Isometry3::translation(x, y, z),
            fault: None,
            commanded: None,
        }
    }

    /// Run `ticks` of the shaper on a target published every 33 ms; returns the twists.
    fn run(
        shaper: &mut CommandShaper,
        target: Twist,
        ticks: usize,
        publish: bool,
        arm: &ArmState,
    ) -> Vec<Twist> {
        let mut mb = Mailbox::new();
        let (mut tx, mut rx) = split(&mut mb);
        let mut out = Vec::new();
        for k in 0..ticks {
            let now = k as f64 * 0.001;
            if publish && k % 33 == 0 {
                tx.send(TimedTwist {
                    base_twist: target,
                    issued_s: now,
                })
                .unwrap();
            }
            let (_, st) = shaper.tick(now, 0.001, arm, &mut rx);
            out.push(st.base_twist);
        }
        out
    }

    fn max_rates(tw: &[Twist]) -> (f64, f64, f64) {
        let dt = 0.001;
        let v: Vec<Vector3<f64>> = std::iter::once(Vector3::zeros())
            .chain(tw.iter().map(|t| t.linear_m_s))
            .collect();
        let (mut vm, mut am, mut jm): (f64, f64, f64) = (0.0, 0.0, 0.0);
        let mut a_prev = Vector3::zeros();
        for k in 1..v.len() {
            let a = (v[k] - v[k - 1]) / dt;
            vm = vm.max(v[k].norm());
            am = am.max(a.norm());
            jm = jm.max(((a - a_prev) / dt).norm());
            a_prev = a;
        }
        (vm, am, jm)
    }

    #[test]
    fn a_step_target_is_reached_within_the_limits() {
        let cfg = ShaperConfig::default();
        let mut s = CommandShaper::new(cfg).unwrap();
        let target = Twist::new(Vector3::new(0.2, 0.0, -0.1), Vector3::new(0.0, 0.0, 0.5));
        let tw = run(&mut s, target, 1000, true, &arm_at(0.45, 0.0, 0.4));
        let last = tw.last().unwrap();
        assert!(
            (last.linear_m_s - target.linear_m_s).norm() < 1e-4,
            "{last:?}"
        );
        assert!((last.angular_rad_s - target.angular_rad_s).norm() < 1e-4);
        let (v, a, j) = max_rates(&tw);
        assert!(v <= cfg.linear_vel_max_m_s + 1e-9);
        assert!(a <= cfg.linear_acc_max_m_s2 * (1.0 + 1e-9), "acc {a}");
        assert!(j <= cfg.linear_jerk_max_m_s3 * (1.0 + 1e-9), "jerk {j}");
        // Velocity never overshoots the target by more than 2%.
        let peak = tw.iter().map(|t| t.linear_m_s.norm()).fold(0.0, f64::max);
        assert!(peak <= target.linear_m_s.norm() * 1.02, "peak {peak}");
    }

    #[test]
    fn watchdog_brings_the_arm_to_rest_when_targets_stop() {
        let mut s = CommandShaper::new(ShaperConfig::default()).unwrap();
        let arm = arm_at(0.45, 0.0, 0.4);
        let target = Twist::new(Vector3::new(0.1, 0.0, 0.0), Vector3::zeros());
        run(&mut s, target, 500, true, &arm);
        assert!(!s.at_rest());
        let mut mb = Mailbox::new();
        let (_tx, mut rx) = split(&mut mb);
        let mut tripped_at = None;
        for k in 0..1000 {
            let (_, st) = s.tick(0.5 + k as f64 * 0.001, 0.001, &arm, &mut rx);
            if st.watchdog_tripped && tripped_at.is_none() {
                tripped_at = Some(k);
            }
        }
        assert!(tripped_at.unwrap() <= 60, "tripped at {tripped_at:?} ms");
        assert!(s.at_rest());
    }

    #[test]
    fn floor_and_box_barriers_stop_motion_smoothly() {
        let mut s = CommandShaper::new(ShaperConfig::default()).unwrap();
        // 1 cm above the floor, commanded down at 0.2 m/s: allowed 3 cm/s towards it.
        let arm = arm_at(0.45, 0.0, 0.015);
        let tw = run(
            &mut s,
            Twist::new(Vector3::new(0.0, 0.0, -0.2), Vector3::zeros()),
            500,
            true,
            &arm,
        );
        assert!(
            (tw.last().unwrap().linear_m_s.z + 0.03).abs() < 1e-3,
            "{:?}",
            tw.last()
        );
        // At the floor: nothing downwards, upwards still allowed.
        let mut s = CommandShaper::new(ShaperConfig::default()).unwrap();
        let arm = arm_at(0.45, 0.0, 0.005);
        let tw = run(
            &mut s,
            Twist::new(Vector3::new(0.0, 0.0, -0.2), Vector3::zeros()),
            300,
            true,
            &arm,
        );
        assert!(tw.last().unwrap().linear_m_s.z.abs() < 1e-9);
        let tw = run(
            &mut s,
            Twist::new(Vector3::new(0.0, 0.0, 0.1), Vector3::zeros()),
            500,
            true,
            &arm,
        );
        assert!(tw.last().unwrap().linear_m_s.z > 0.09);
    }

    #[test]
    fn stop_request_decelerates_and_ignores_targets() {
        let mut s = CommandShaper::new(ShaperConfig::default()).unwrap();
        let arm = arm_at(0.45, 0.0, 0.4);
        let target = Twist::new(Vector3::new(0.3, 0.0, 0.0), Vector3::zeros());
        let mut tw = run(&mut s, target, 300, true, &arm);
        s.request_stop();
        tw.extend(run(&mut s, target, 600, true, &arm));
        assert!(s.at_rest(), "{:?}", tw.last());
        let (_, a, j) = max_rates(&tw);
        assert!(a <= 3.0 + 1e-6 && j <= 1000.0 + 1e-3);
    }

    #[test]
    fn joint_mode_brakes_before_a_joint_limit() {
        let cfg = ShaperConfig {
            joint_velocity_mode: true,
            ..ShaperConfig::default()
        };
        let s = CommandShaper::new(cfg).unwrap();
        // Joint 4 at its upper limit minus the margin: no further motion that way.
        let mut q = panda::Q_READY_RAD;
        q[3] = panda::Q_MAX_RAD[3] - 0.05;
        let jac = panda::geometric_jacobian(&q);
        let push = jac.column(3).into_owned();
        let tw = Twist::from_vector(&(push * 0.2));
        let dq = s.joint_velocities(&q, &tw);
        assert!(
            dq[3] <= 1e-12,
            "joint 4 still driven towards its limit: {}",
            dq[3]
        );
        assert!(dq
            .iter()
            .zip(panda::DQ_MAX_RAD_S.iter())
            .all(|(v, m)| v.abs() <= *m));
    }

    #[test]
    fn joint_mode_keeps_every_joint_within_its_rate_limits() {
        let mut s = CommandShaper::new(ShaperConfig::default()).unwrap();
        let arm = arm_at(0.45, 0.0, 0.4);
        let mut mb = Mailbox::new();
        let (mut tx, mut rx) = split(&mut mb);
        let (mut dq_prev, mut ddq_prev) = ([0.0; DOF], [0.0; DOF]);
        for k in 0..2000 {
            let now = k as f64 * 0.001;
            if k % 33 == 0 {
                // Targets that jump around: direction flips every 0.3 s.
                let sgn = if (k / 300) % 2 == 0 { 1.0 } else { -1.0 };
                let tw = Twist::new(
                    Vector3::new(0.3 * sgn, -0.2, 0.1 * sgn),
                    Vector3::new(0.5, -0.8 * sgn, 1.0),
                );
                tx.send(TimedTwist {
                    base_twist: tw,
                    issued_s: now,
                })
                .unwrap();
            }
            let (cmd, _) = s.tick(now, 0.001, &arm, &mut rx);
            let ArmCommand::JointVelocity(dq) = cmd else {
                panic!("joint mode")
            };
            for i in 0..DOF {
                let a = (dq[i] - dq_prev[i]) / 0.001;
                let j = (a - ddq_prev[i]) / 0.001;
                assert!(
                    dq[i].abs() <= panda::DQ_MAX_RAD_S[i],
                    "joint {i} velocity {}",
                    dq[i]
                );
                assert!(
                    a.abs() <= panda::DDQ_MAX_RAD_S2[i] * 0.5 + 1e-9,
                    "joint {i} acceleration {a}"
                );
                assert!(
                    j.abs() <= panda::DDDQ_MAX_RAD_S3[i] * 0.5 + 1e-6,
                    "joint {i} jerk {j}"
                );
                ddq_prev[i] = a;
            }
            dq_prev = dq;
        }
    }

    /// A robot that loses packets: every 7th cycle it applies its own extrapolation (velocity
    /// += frozen acceleration · 1 ms) instead of the command, and echoes that. Differenced
    /// against what the robot applied, as the robot does, the commands stay inside the jerk
    /// limits; stepping on from the shaper's own output would not.
    #[test]
    fn after_a_lost_packet_the_next_command_continues_from_the_robots_extrapolation() {
        let cfg = ShaperConfig {
            joint_stream_limits: JointStreamLimits::Fci10,
            ..ShaperConfig::default()
        };
        let run = |anchor: bool| -> f64 {
            let mut s = CommandShaper::new(cfg).unwrap();
            let mut arm = arm_at(0.45, 0.0, 0.4);
            let mut mb = Mailbox::new();
            let (mut tx, mut rx) = split(&mut mb);
            let (mut applied, mut applied_acc) = ([0.0; DOF], [0.0; DOF]);
            let mut worst = 0.0f64;
            for k in 0..600 {
                let now = k as f64 * 0.001;
                if k % 33 == 0 {
                    let sgn = if (k / 200) % 2 == 0 { 1.0 } else { -1.0 };
                    let tw = Twist::new(
                        Vector3::new(0.3 * sgn, -0.2, 0.1),
                        Vector3::new(0.0, 0.0, 1.0 * sgn),
                    );
                    tx.send(TimedTwist {
                        base_twist: tw,
                        issued_s: now,
                    })
                    .unwrap();
                }
                arm.commanded = anchor.then_some(hal::CommandEcho {
                    dq_rad_s: applied,
                    ddq_rad_s2: applied_acc,
                });
                let (cmd, _) = s.tick(now, 0.001, &arm, &mut rx);
                let ArmCommand::JointVelocity(dq) = cmd else {
                    panic!("joint mode")
                };
                let next: [f64; DOF] = if k % 7 == 3 {
                    std::array::from_fn(|i| applied[i] + applied_acc[i] * 0.001)
                } else {
                    dq
                };
                for i in 0..DOF {
                    let a = (next[i] - applied[i]) / 0.001;
                    let j = (a - applied_acc[i]) / 0.001;
                    worst = worst.max(j.abs() / panda::DDDQ_STREAM_MAX_RAD_S3[i]);
                    applied_acc[i] = a;
                }
                applied = next;
            }
            worst
        };
        let anchored = run(true);
        assert!(
            anchored <= 0.5 + 1e-6,
            "anchored: {anchored} of the jerk limit"
        );
        let unanchored = run(false);
        assert!(
            unanchored > 1.0,
            "the test must provoke the reflex: {unanchored}"
        );
    }

    /// The robot's reference for the next command: its substitute where it extrapolated, the
    /// command sent where it applied that (whatever acceleration it echoes beside it).
    #[test]
    fn the_applied_motion_is_the_echo_only_where_the_robot_substituted_its_own() {
        let sent_dq = [0.1, -0.2, 0.0, 0.3, 0.0, 0.05, 0.2];
        let sent_ddq = [1.0, 0.0, -2.0, 0.5, 0.0, 0.0, 3.0];
        assert_eq!(
            applied_motion(None, &sent_dq, &sent_ddq),
            (sent_dq, sent_ddq)
        );
        // Read back through float32, next to the stale acceleration a late command carries.
        let applied = hal::CommandEcho {
            dq_rad_s: sent_dq.map(|v| v as f32 as f64),
            ddq_rad_s2: [-1.6; DOF],
        };
        assert_eq!(
            applied_motion(Some(&applied), &sent_dq, &sent_ddq),
            (sent_dq, sent_ddq)
        );
        let extrapolated = hal::CommandEcho {
            dq_rad_s: std::array::from_fn(|i| sent_dq[i] - 0.001 * sent_ddq[i]),
            ddq_rad_s2: [0.7; DOF],
        };
        assert_eq!(
            applied_motion(Some(&extrapolated), &sent_dq, &sent_ddq),
            (extrapolated.dq_rad_s, extrapolated.ddq_rad_s2)
        );
        let broken = hal::CommandEcho {
            ddq_rad_s2: [f64::NAN; DOF],
            ..extrapolated
        };
        assert_eq!(
            applied_motion(Some(&broken), &sent_dq, &sent_ddq),
            (sent_dq, sent_ddq)
        );
    }

    #[test]
    fn config_above_panda_limits_is_refused() {
        let bad = ShaperConfig {
            linear_vel_max_m_s: 2.0,
            ..ShaperConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().field(),
            Some("linear_vel_max_m_s")
        );
        let bad = ShaperConfig {
            smoothing_time_s: f64::NAN,
            ..ShaperConfig::default()
        };
        assert!(bad.validate().is_err());
    }
}
