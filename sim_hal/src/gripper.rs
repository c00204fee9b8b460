//! The Franka Hand in the sim, and the rule that decides whether a grasp holds.
//!
//! Grasp outcome criteria, evaluated when a closing finger first touches the object (the object
//! keeps moving while the fingers travel, so contact is checked every tick):
//! 1. the hand points down (closing axis within 20° of horizontal);
//! 2. the fingertips are within the object's height range: TCP at least 3 mm above the table
//!    and at least 8 mm below the object's top, so the pads overlap its side;
//! 3. the closing line (through the TCP along the hand's y axis) crosses the object, with the
//!    chord no wider than the opening at that moment (else a finger came down on top of it);
//! 4. the contacts are stable: on a box both 18 mm finger pads lie wholly on one pair of opposite
//!    faces and the closing axis is within the friction cone (μ = 0.4, 21.8°) of their normal; on
//!    a cylinder the closing line passes the axis closer than r·sin(atan μ), so the contact
//!    normals stay inside the friction cone (otherwise the object twists out);
//! 5. no finger touched the object before the grasp (it would have been knocked away).
//!
//! When all hold, the fingers stop at the chord width and the object is rigidly attached to the
//! hand (re-centred between the fingers); otherwise the fingers close on nothing (width → 0).

use crate::objects::{Placed, Shape};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

/// Why a grasp did or did not hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum GraspVerdict {
    Held,
    HandTilted,
    TooHigh,
    TooLow,
    WiderThanOpening,
    OffCentre,
    KnockedBefore,
    NotGraspable,
    ClosedOnNothing,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Mode {
    Idle,
    Moving {
        target_m: f64,
    },
    /// Closing until contact or zero; the target and tolerance are in `grasp_band`.
    Grasping,
}

#[derive(Debug, Clone)]
pub(crate) struct GripperSim {
    pub width_m: f64,
    pub speed_m_s: f64,
    pub mode: Mode,
    /// The last grasp's target width and tolerance while it stands (cleared by a move or a
    /// failed grasp): the Franka Hand reports "grasped" while the fingers rest within the
    /// tolerance of the target, whatever is between them.
    pub grasp_band: Option<(f64, f64)>,
    pub stuck: bool,
    /// Set when a grasp attempt ends.
    pub verdict: Option<GraspVerdict>,
}

pub(crate) const FINGER_PAD_OVERLAP_M: f64 = 0.008;
pub(crate) const TABLE_CLEARANCE_M: f64 = 0.003;
const MAX_TILT_COS: f64 = 0.9397; // cos 20°

/// Outcome of a contact test for one tick.
pub(crate) enum Contact {
    /// The fingers have not reached the object yet.
    None,
    /// Contact: the object holds at `width_m` with `ee_T_obj`, or slips for the given reason.
    Held {
        width_m: f64,
        ee_T_obj: Isometry3<f64>,
    },
    Slipped(GraspVerdict),
}

impl GripperSim {
    /// What the hand reports as `is_grasped`: at rest within the last grasp's tolerance of its
    /// target width. Closing on nothing to a target of 0 counts, as on the real hand; only the
    /// width tells such a grasp from a hold.
    pub fn reports_grasped(&self) -> bool {
        matches!(self.mode, Mode::Idle)
            && self
                .grasp_band
                .is_some_and(|(target_m, epsilon_m)| (self.width_m - target_m).abs() <= epsilon_m)
    }
}

/// Check fingers closing from `opening_m` to `width_m` this tick against `placed`, for the hand
/// at `world_T_ee`.
pub(crate) fn contact(
    world_T_ee: &Isometry3<f64>,
    opening_m: f64,
    width_m: f64,
    placed: &Placed,
    knocked: bool,
) -> Contact {
    let obj_T_ee = placed.world_T_obj.inverse() * world_T_ee;
    let tcp = Point3::from(obj_T_ee.translation.vector);
    let close_axis = obj_T_ee.rotation * Vector3::y();
    let horiz = Vector3::new(close_axis.x, close_axis.y, 0.0);
    let Some(dir) = horiz.try_normalize(1e-9) else {
        return Contact::None;
    };
    // Fingertips entirely above the object: they close over it without touching.
    if tcp.z >= placed.object.shape.height_m() {
        return Contact::None;
    }
    let Some((s0, s1)) = placed.object.shape.horizontal_chord(&tcp, &dir) else {
        return Contact::None;
    };
    if s0.abs().max(s1.abs()) < width_m * 0.5 {
        return Contact::None;
    }
    let approach = world_T_ee.rotation * Vector3::z();
    let verdict = if !placed.object.graspable {
        GraspVerdict::NotGraspable
    } else if -approach.z < MAX_TILT_COS {
        GraspVerdict::HandTilted
    } else if tcp.z > placed.object.shape.height_m() - FINGER_PAD_OVERLAP_M {
        GraspVerdict::TooHigh
    } else if tcp.z < TABLE_CLEARANCE_M {
        GraspVerdict::TooLow
    } else if s1 - s0 > opening_m + 1e-9 {
        GraspVerdict::WiderThanOpening
    } else if !contact_is_stable(&placed.object.shape, &tcp, &dir) {
        GraspVerdict::OffCentre
    } else if knocked {
        GraspVerdict::KnockedBefore
    } else {
        GraspVerdict::Held
    };
    if verdict != GraspVerdict::Held {
        return Contact::Slipped(verdict);
    }
    // Fingers push the object to the middle: shift it along the closing axis so the chord is
    // centred on the TCP, then it rides with the hand.
    let mid = (s0 + s1) * 0.5;
    let world_shift = placed.world_T_obj.rotation * (dir * mid);
    let world_T_obj = Translation3::from(-world_shift) * placed.world_T_obj;
    Contact::Held {
        width_m: s1 - s0,
        ee_T_obj: world_T_ee.inverse() * world_T_obj,
    }
}

/// Coulomb friction between pads and objects.
const FRICTION_COEFFICIENT: f64 = 0.4;
/// Half the width of a Franka Hand finger pad.
const PAD_HALF_WIDTH_M: f64 = 0.009;

/// Which slab axes (0 = x faces, 1 = y faces) a horizontal line enters and leaves a box by.
fn box_faces(size_m: &[f64; 3], o: &Point3<f64>, d: &Vector3<f64>) -> Option<(usize, usize)> {
    let (mut t_in, mut t_out) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut a_in, mut a_out) = (0, 0);
    for k in 0..2 {
        let h = size_m[k] * 0.5;
        if d[k].abs() < 1e-12 {
            if o[k].abs() > h {
                return None;
            }
            continue;
        }
        let (a, b) = ((-h - o[k]) / d[k], (h - o[k]) / d[k]);
        if a.min(b) > t_in {
            t_in = a.min(b);
            a_in = k;
        }
        if a.max(b) < t_out {
            t_out = a.max(b);
            a_out = k;
        }
    }
    (t_in < t_out).then_some((a_in, a_out))
}

/// Criterion 4 of the module doc, in the object frame (`dir` horizontal unit closing axis).
fn contact_is_stable(shape: &Shape, tcp: &Point3<f64>, dir: &Vector3<f64>) -> bool {
    let cone = FRICTION_COEFFICIENT.atan();
    match shape {
        Shape::Box { size_m } => {
            let perp = Vector3::new(-dir.y, dir.x, 0.0) * PAD_HALF_WIDTH_M;
            let centre = box_faces(size_m, tcp, dir);
            let Some((a_in, a_out)) = centre else {
                return false;
            };
            a_in == a_out
                && dir[a_in].abs() >= cone.cos()
                && box_faces(size_m, &(tcp + perp), dir) == centre
                && box_faces(size_m, &(tcp - perp), dir) == centre
        }
        Shape::Cylinder { radius_m, .. } => {
            let tcp_xy = Vector3::new(tcp.x, tcp.y, 0.0);
            let off_axis_m = (tcp_xy - dir * tcp_xy.dot(dir)).norm();
            off_axis_m <= radius_m * cone.sin()
        }
    }
}

/// Whether an open finger is inside the object: the outer fingertip points and the points 2 cm
/// up the fingers, on both sides of the TCP.
pub(crate) fn finger_inside(world_T_ee: &Isometry3<f64>, width_m: f64, placed: &Placed) -> bool {
    let obj_T_ee = placed.world_T_obj.inverse() * world_T_ee;
    let half = width_m * 0.5 + 0.004;
    [(half, 0.0), (-half, 0.0), (half, -0.02), (-half, -0.02)]
        .iter()
        .any(|(y, z)| {
            placed
                .object
                .shape
                .contains(&(obj_T_ee * Point3::new(0.0, *y, *z)))
        })
}
