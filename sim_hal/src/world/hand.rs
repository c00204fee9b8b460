//! The simulated Franka Hand: the fingers moving at their speed, stopping on the object, and
//! the hand's interface.

use super::{planar_pose, SimWorld, TICK_S};
use crate::gripper::{self, Contact, GraspVerdict, Mode};
use hal::panda;
use hal::{Gripper, GripperState, HalError};
use nalgebra::{Translation3, Vector3};

impl SimWorld {
    pub(super) fn step_gripper(&mut self) {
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
                        // The object slips out and comes to rest clear of the hand; the
                        // fingers carry on closing on nothing. Where nothing clears it, it
                        // stays knocked: no later grasp holds it.
                        hand.verdict = Some(v);
                        hand.width_m = next;
                        hand.mode = Mode::Moving { target_m: 0.0 };
                        hand.after_slip = true;
                        match gripper::squeeze_out(&world_T_ee, next, &self.scene.objects[0]) {
                            Some(shift) => self.displace_object(shift),
                            None => self.knocked = true,
                        }
                    }
                }
            }
        }
        if let Some(v) = self.hand.verdict {
            self.stats.first_grasp_verdict.get_or_insert(v);
        }
    }

    /// Move the object by `shift` (world frame, horizontal), on its way if it was moving, and
    /// count it undisturbed there.
    pub(super) fn displace_object(&mut self, shift: Vector3<f64>) {
        let shifted = Translation3::from(shift) * self.scene.objects[0].world_T_obj;
        match self.resting.as_mut() {
            Some(rest) => *rest = Translation3::from(shift) * *rest,
            None => self.motion_offset_m += shift,
        }
        self.scene.objects[0].world_T_obj = shifted;
        self.knocked = false;
        self.stats.objects_squeezed_out += 1;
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

impl Gripper for SimWorld {
    fn move_to(&mut self, width_m: f64, _speed_m_s: f64) -> Result<(), HalError> {
        check_width(width_m)?;
        self.hand.mode = Mode::Moving { target_m: width_m };
        self.hand.grasp_band = None;
        self.hand.after_slip = false;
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
        self.hand.after_slip = false;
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
