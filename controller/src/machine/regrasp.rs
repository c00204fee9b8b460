//! Regrasp: the fingers closed on nothing (the object slipped out or was never between them).
//! The hand rises along the base z with the fingers still shut (opening them by the object could
//! push it), opens them, and a new Approach detects the grasp afresh: the object has likely
//! moved, so nothing of the last approach is kept but the table check.

use super::verify::straight_move;
use super::{Approach, Ctx, Decision, FrameInput, GripperCommand, Outcome, Phase, Step};
use hal::panda::{pose_error, HAND_MAX_WIDTH_M};
use nalgebra::{Isometry3, Translation3};

/// The rise counts as done this near its goal (m): its height matters little, and the PBVS law
/// slows down near it.
const RISEN_M: f64 = 0.02;
/// The rise may take this much longer than its distance at full speed (s).
const RISE_SLACK_S: f64 = 2.0;
/// Open fingers: within this of the hand's full width (m), or at rest after this long (s).
const OPEN_TOLERANCE_M: f64 = 0.002;
const OPEN_TIMEOUT_S: f64 = 2.0;
/// The fingers' speed when opening (m/s; the Franka Hand's maximum is 0.1).
const OPEN_SPEED_M_S: f64 = 0.1;

pub struct Regrasp {
    base_T_risen: Isometry3<f64>,
    started_s: f64,
    /// When the open command went out.
    opening_since_s: Option<f64>,
}

impl Regrasp {
    pub(crate) fn new(input: &FrameInput<'_>, ctx: &Ctx) -> Self {
        Self {
            base_T_risen: Translation3::new(0.0, 0.0, ctx.cfg.verify.regrasp_rise_m)
                * input.base_T_ee,
            started_s: input.now_s,
            opening_since_s: None,
        }
    }

    pub fn step(mut self, input: &FrameInput<'_>, ctx: &mut Ctx) -> Step<Self> {
        let v = &ctx.cfg.verify;
        if let Some(since_s) = self.opening_since_s {
            let g = &input.gripper;
            let open = g.width_m >= HAND_MAX_WIDTH_M - OPEN_TOLERANCE_M;
            if !g.is_moving && (open || input.now_s - since_s > OPEN_TIMEOUT_S) {
                return Step::Go(if open {
                    Phase::Approach(Approach::after_regrasp(&ctx.cfg))
                } else {
                    // The hand did not open: nothing more can be grasped.
                    Phase::Done(Outcome::Missed(format!(
                        "fingers closed on nothing; the hand did not open again for a regrasp \
                         ({:.1} mm)",
                        g.width_m * 1e3
                    )))
                });
            }
            return Step::Stay(self, Decision::hold());
        }
        let (dp, _) = pose_error(&input.base_T_ee, &self.base_T_risen);
        let rise_bound_s = v.regrasp_rise_m / v.regrasp_rise_speed_m_s + RISE_SLACK_S;
        if dp.norm() < RISEN_M || input.now_s - self.started_s > rise_bound_s {
            self.opening_since_s = Some(input.now_s);
            let mut decision = Decision::hold();
            decision.gripper = Some(GripperCommand::Open {
                width_m: HAND_MAX_WIDTH_M,
                speed_m_s: OPEN_SPEED_M_S,
            });
            return Step::Stay(self, decision);
        }
        let twist = straight_move(
            &input.base_T_ee,
            &self.base_T_risen,
            ctx,
            v.regrasp_rise_speed_m_s,
        );
        Step::Stay(self, Decision::moving(twist))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ControllerConfig;
    use crate::machine::Verify;
    use hal::{DepthImage, GripperState, Intrinsics, RgbImage, RgbdFrame};
    use nalgebra::{UnitQuaternion, Vector3};
    use perception::features::make_detector;
    use perception::grasp::{AntipodalConfig, AntipodalSynthesizer};

    fn ctx(regrasps: u32, grasps_commanded: u32) -> Ctx {
        let mut cfg = ControllerConfig::default();
        cfg.verify.regrasps = regrasps;
        Ctx {
            ee_T_cam: Isometry3::identity(),
            detector: make_detector(&cfg.approach.extraction.detector).unwrap(),
            cfg,
            synthesizer: Box::new(AntipodalSynthesizer::new(AntipodalConfig::default())),
            log: Vec::new(),
            grasps_commanded,
        }
    }

    fn frame() -> RgbdFrame {
        let intrinsics = Intrinsics::d415_640x480();
        RgbdFrame {
            color: RgbImage::new(intrinsics.width_px, intrinsics.height_px),
            depth: DepthImage::new(intrinsics.width_px, intrinsics.height_px),
            intrinsics,
            capture_time_s: 0.0,
            frame_index: 0,
        }
    }

    /// The hand pointing down at `z_m`, fingers `width_m` apart.
    fn input(
        frame: &RgbdFrame,
        z_m: f64,
        width_m: f64,
        is_moving: bool,
        now_s: f64,
    ) -> FrameInput<'_> {
        FrameInput {
            frame,
            base_T_ee: Isometry3::from_parts(
                Translation3::new(0.4, 0.0, z_m),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
            gripper: GripperState {
                width_m,
                max_width_m: HAND_MAX_WIDTH_M,
                is_moving,
                is_grasped: true,
            },
            now_s,
            decided_s: now_s,
        }
    }

    #[test]
    fn fingers_closed_on_nothing_regrasp_while_the_config_allows() {
        let f = frame();
        let closed = input(&f, 0.05, 0.0, false, 1.0);
        for (regrasps, commanded, regrasp) in [(0, 1, false), (1, 1, true), (1, 2, false)] {
            let mut ctx = ctx(regrasps, commanded);
            let next = match Verify::new(&closed).step(&closed, &mut ctx) {
                Step::Go(next) => next,
                Step::Stay(..) => panic!("verify stayed with the fingers shut"),
            };
            match next {
                Phase::Regrasp(_) => assert!(regrasp, "{regrasps} regrasps, {commanded} grasps"),
                Phase::Done(Outcome::Missed(_)) => assert!(!regrasp),
                other => panic!("verify went to {}", other.name()),
            }
        }
    }

    #[test]
    fn regrasp_rises_with_the_fingers_shut_then_opens_then_approaches_afresh() {
        let f = frame();
        let mut ctx = ctx(1, 1);
        let (rise_m, speed_m_s) = (
            ctx.cfg.verify.regrasp_rise_m,
            ctx.cfg.verify.regrasp_rise_speed_m_s,
        );
        let start = input(&f, 0.05, 0.0, false, 1.0);
        let Step::Stay(regrasp, d) = Regrasp::new(&start, &ctx).step(&start, &mut ctx) else {
            panic!("regrasp left at once");
        };
        let v = d.base_twist.linear_m_s;
        assert!(v.z > 0.0 && (v.norm() - speed_m_s).abs() < 1e-9, "{v:?}");
        assert!(v.xy().norm() < 1e-9 && d.base_twist.angular_rad_s.norm() < 1e-9);
        assert_eq!(d.gripper, None, "fingers opened before the rise");
        // Risen: the fingers open.
        let risen = input(&f, 0.05 + rise_m, 0.0, false, 3.5);
        let Step::Stay(regrasp, d) = regrasp.step(&risen, &mut ctx) else {
            panic!("regrasp left before opening");
        };
        assert!(
            matches!(d.gripper, Some(GripperCommand::Open { width_m, .. }) if width_m == HAND_MAX_WIDTH_M)
        );
        assert_eq!(d.base_twist.linear_m_s, Vector3::zeros());
        // Still opening: hold.
        let opening = input(&f, 0.05 + rise_m, 0.04, true, 3.8);
        let Step::Stay(regrasp, d) = regrasp.step(&opening, &mut ctx) else {
            panic!("regrasp left while the fingers moved");
        };
        assert!(d.gripper.is_none() && d.base_twist.linear_m_s == Vector3::zeros());
        // Open: a new Approach.
        let open = input(&f, 0.05 + rise_m, HAND_MAX_WIDTH_M, false, 4.4);
        assert!(matches!(
            regrasp.step(&open, &mut ctx),
            Step::Go(Phase::Approach(_))
        ));
    }

    #[test]
    fn a_hand_that_does_not_open_ends_the_trial_missed() {
        let f = frame();
        let mut ctx = ctx(1, 1);
        let rise_m = ctx.cfg.verify.regrasp_rise_m;
        let start = input(&f, 0.05, 0.0, false, 1.0);
        let risen = input(&f, 0.05 + rise_m, 0.0, false, 3.5);
        let Step::Stay(regrasp, _) = Regrasp::new(&start, &ctx).step(&risen, &mut ctx) else {
            panic!("regrasp left before opening");
        };
        // Not moving, not open, before the timeout: wait; after it: missed.
        let stuck = input(&f, 0.05 + rise_m, 0.0, false, 3.5 + OPEN_TIMEOUT_S / 2.0);
        let Step::Stay(regrasp, _) = regrasp.step(&stuck, &mut ctx) else {
            panic!("gave up before the timeout");
        };
        let late = input(&f, 0.05 + rise_m, 0.0, false, 3.6 + OPEN_TIMEOUT_S);
        assert!(matches!(
            regrasp.step(&late, &mut ctx),
            Step::Go(Phase::Done(Outcome::Missed(_)))
        ));
    }
}
