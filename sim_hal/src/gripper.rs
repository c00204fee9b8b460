//! The Franka Hand in the sim, and the rule that decides whether a grasp holds.
//!
//! Grasp outcome criteria, the same for every shape (box, cylinder or mesh), evaluated on the
//! object's parry collider when a closing finger first touches the object (the object keeps
//! moving while the fingers travel, so contact is checked every tick). Each finger pad (18 mm
//! across, its first 20 mm above the fingertip) casts a 19 × 21 grid of rays (1 mm apart) along
//! the jaw axis towards the other finger; the first hit on each pad is its contact.
//! 1. the hand points down (approach within 20° of vertical);
//! 2. the pads overlap the object: on both pads the rays that hit it (or start in it) reach at
//!    least 8 mm above the fingertip (else too high), and the fingertip is at least 3 mm above
//!    the table;
//! 3. no pad ray starts inside the object (by more than a 1 mm graze): the object is no wider
//!    than the opening there (else a finger came down on top of it);
//! 4. the contacts are stable: the surface normal at each pad's first contact is within the
//!    friction cone (μ = 0.4, 21.8°) of the closing direction (otherwise the object twists
//!    out), and on both pads the rays that hit a surface facing it so (normal within that cone)
//!    span at least 8 mm across the pad (otherwise the pad hangs over an end or a corner);
//! 5. no finger or the palm touched the object before the grasp (it would have been knocked
//!    away): the knock rule intersects the whole finger and palm volumes with the collider
//!    every tick the open hand moves, a sweep at 1 kHz (a sideways graze under 1 mm is allowed).
//!
//! When all hold, the fingers stop at the distance between the contacts and the object is
//! rigidly attached to the hand (re-centred between the fingers); otherwise the fingers close on
//! nothing (width → 0) and the object, twisted out, comes to rest just clear of the hand
//! ([`squeeze_out`]), where a later grasp may hold it.

use crate::objects::{Collider, Object, Placed};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::query::{intersection_test, Ray, RayCast};
use parry3d_f64::shape::Cuboid;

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
    /// The object slipped out of the last grasp, and the hand has not been commanded since: it
    /// pushes the object along rather than knocking it.
    pub after_slip: bool,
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

/// Why no grasp of the hand can hold an object, whatever the controller does: a property of
/// the object's shape, reported beside the grasp rates (the controller never sees it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum NoGraspFits {
    /// Lower than the pads' overlap above the table clearance.
    TooFlat { height_m: f64 },
    /// No vertical grasp the search tries holds it by this module's rule; `min_width_m` is its
    /// narrowest horizontal extent over jaw yaws.
    NoVerticalGraspHolds { min_width_m: f64 },
}

/// Whether some vertical grasp of the fully open hand holds `object` by this module's rule:
/// TCPs on a 5 mm grid over its footprint, 3 heights from the table clearance to the pads'
/// overlap below the top, jaw yaws 10° apart, the open hand clear of the object (see
/// [`NoGraspFits`]). A search, not a proof: a grasp between its samples is not found.
pub fn no_grasp_fits(object: &Object) -> Option<NoGraspFits> {
    let height_m = object.shape.height_m();
    let (z_lo, z_hi) = (
        TABLE_CLEARANCE_M + 1e-3,
        height_m - FINGER_PAD_OVERLAP_M - 1e-3,
    );
    if z_hi < z_lo {
        return Some(NoGraspFits::TooFlat { height_m });
    }
    let opening = hal::panda::HAND_MAX_WIDTH_M;
    let [lo, hi] = object.shape.local_aabb_m();
    let steps = |a: f64, b: f64| ((b - a) / 0.005).ceil().max(1.0) as usize;
    let (nx, ny) = (steps(lo.x, hi.x), steps(lo.y, hi.y));
    let collider = &object.collider;
    for k in 0..3 {
        let z = z_lo + (z_hi - z_lo) * k as f64 / 2.0;
        for ix in 0..=nx {
            for iy in 0..=ny {
                let x = lo.x + (hi.x - lo.x) * ix as f64 / nx as f64;
                let y = lo.y + (hi.y - lo.y) * iy as f64 / ny as f64;
                for yaw_step in 0..18 {
                    let yaw = (yaw_step as f64 * 10.0).to_radians();
                    let obj_T_ee = vertical_hand(&Point3::new(x, y, z), yaw);
                    if hand_in_object(collider, &obj_T_ee, opening) {
                        continue;
                    }
                    let pads = (
                        cast_pad(collider, &obj_T_ee, opening, 1.0),
                        cast_pad(collider, &obj_T_ee, opening, -1.0),
                    );
                    if let (Some(p), Some(m)) = pads {
                        if judge(object, &obj_T_ee, 1.0, &p, &m, false) == GraspVerdict::Held {
                            return None;
                        }
                    }
                }
            }
        }
    }
    let verts = collider.surface.vertices();
    let min_width_m = (0..360)
        .map(|k| {
            let (s, c) = (k as f64 * 0.5).to_radians().sin_cos();
            let (lo, hi) = verts
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    let x = p.x * c + p.y * s;
                    (lo.min(x), hi.max(x))
                });
            hi - lo
        })
        .fold(f64::INFINITY, f64::min);
    Some(NoGraspFits::NoVerticalGraspHolds { min_width_m })
}

/// A hand pointing straight down with its TCP at `tcp` and its jaw at `yaw` about z (in the
/// object frame, z up).
fn vertical_hand(tcp: &Point3<f64>, yaw: f64) -> Isometry3<f64> {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    Isometry3::from_parts(
        tcp.coords.into(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * down,
    )
}

/// Coulomb friction between pads and objects.
const FRICTION_COEFFICIENT: f64 = 0.4;
/// Half the width of a Franka Hand finger pad (along the hand's x axis).
const PAD_HALF_WIDTH_M: f64 = 0.009;
/// Columns across a pad and rows up it, and the rows' spacing from the fingertip up.
const PAD_COLUMNS: usize = 19;
const PAD_ROWS: usize = 21;
const PAD_ROW_SPACING_M: f64 = 0.001;
/// Half a finger's extents (x across, y outward from the pad, z up the finger) and half the hand
/// body's, from the hand's published geometry in [`hal::panda`].
const FINGER_HALF_M: [f64; 3] = [
    hal::panda::FINGER_WIDTH_M / 2.0,
    hal::panda::FINGER_THICKNESS_M / 2.0,
    hal::panda::FINGER_LENGTH_M / 2.0,
];
const PALM_HALF_M: [f64; 3] = [
    hal::panda::HAND_BODY_SIZE_M[0] / 2.0,
    hal::panda::HAND_BODY_SIZE_M[1] / 2.0,
    hal::panda::HAND_BODY_SIZE_M[2] / 2.0,
];
const FINGER_LENGTH_M: f64 = hal::panda::FINGER_LENGTH_M;
/// How far the hand may overlap the object sideways before it counts as a knock: a graze under
/// a millimetre slides off or nudges the object, it does not knock it away. The fingertips'
/// and the hand body's undersides count in full (coming down on the object's top).
const KNOCK_GRAZE_M: f64 = 0.001;

/// One pad's rays: how far the finger travels to its first contact, the surface normal there,
/// how high above the fingertip the rays hit, how wide the part of the pad over a surface facing
/// it is, and whether a ray starts inside the object.
#[derive(Debug, Clone, Copy)]
struct PadContact {
    travel_m: f64,
    normal: Vector3<f64>,
    patch_top_m: f64,
    patch_width_m: f64,
    inside: bool,
}

/// Cast the pad of the finger on side `side` (+1: +y of the hand, −1: −y), open at `opening_m`,
/// along the jaw axis towards the other finger; `None` if no ray hits the object.
fn cast_pad(
    collider: &Collider,
    obj_T_ee: &Isometry3<f64>,
    opening_m: f64,
    side: f64,
) -> Option<PadContact> {
    let jaw = obj_T_ee.rotation * Vector3::y();
    let across = obj_T_ee.rotation * Vector3::x();
    let up = obj_T_ee.rotation * -Vector3::z();
    let tip = Point3::from(obj_T_ee.translation.vector) + jaw * (side * opening_m * 0.5);
    let dir = -jaw * side;
    let mut hits = [[None; PAD_COLUMNS]; PAD_ROWS];
    let mut inside = false;
    // Rows where a ray hits the object or starts in it: the pad overlaps the object there.
    let mut row_on_object = [false; PAD_ROWS];
    for (i, row) in hits.iter_mut().enumerate() {
        for (j, hit) in row.iter_mut().enumerate() {
            let c = (j as f64 / (PAD_COLUMNS - 1) as f64 * 2.0 - 1.0) * PAD_HALF_WIDTH_M;
            // From a graze behind the pad: a pad less than that into the object touches it at
            // once (travel 0) on the face it grazes, as the knock rule lets it.
            let o = tip + across * c + up * (i as f64 * PAD_ROW_SPACING_M) - dir * KNOCK_GRAZE_M;
            *hit = collider
                .surface
                .cast_local_ray_and_get_normal(&Ray::new(o, dir), opening_m + KNOCK_GRAZE_M, false)
                .map(|h| {
                    // The outward normal, whichever side of the triangle was hit.
                    let n = h.normal.normalize();
                    let travel_m = (h.time_of_impact - KNOCK_GRAZE_M).max(0.0);
                    (travel_m, if n.dot(&dir) > 0.0 { -n } else { n })
                });
            let starts_in = collider.solid.contains_point(&collider.obj_T_solid, &o);
            inside |= starts_in;
            row_on_object[i] |= starts_in || hit.is_some();
        }
    }
    let first =
        hits.iter()
            .flatten()
            .flatten()
            .fold(
                None,
                |best: Option<(f64, Vector3<f64>)>, &(t, n)| match best {
                    Some((bt, _)) if bt <= t => best,
                    _ => Some((t, n)),
                },
            );
    // A pad that starts in the object touches it at once (rays from inside may see no face).
    let (travel_m, normal) = match first {
        _ if inside => (0.0, Vector3::zeros()),
        Some(hit) => hit,
        None => return None,
    };
    let cone_cos = FRICTION_COEFFICIENT.atan().cos();
    let in_patch =
        |h: &Option<(f64, Vector3<f64>)>| h.is_some_and(|(_, n)| -n.dot(&dir) >= cone_cos);
    let patch_top_m = (0..PAD_ROWS)
        .filter(|&i| row_on_object[i])
        .map(|i| (i as f64 + 0.5) * PAD_ROW_SPACING_M)
        .fold(0.0, f64::max);
    let columns: Vec<usize> = (0..PAD_COLUMNS)
        .filter(|&j| hits.iter().any(|row| in_patch(&row[j])))
        .collect();
    let column_spacing_m = 2.0 * PAD_HALF_WIDTH_M / (PAD_COLUMNS - 1) as f64;
    let patch_width_m = match (columns.first(), columns.last()) {
        (Some(a), Some(b)) => (b - a + 1) as f64 * column_spacing_m,
        _ => 0.0,
    };
    Some(PadContact {
        travel_m,
        normal,
        patch_top_m,
        patch_width_m,
        inside,
    })
}

/// Criteria 1–5 of the module doc on the two pads' contacts; `down_cos` is the cosine between
/// the approach and straight down.
fn judge(
    object: &Object,
    obj_T_ee: &Isometry3<f64>,
    down_cos: f64,
    plus: &PadContact,
    minus: &PadContact,
    knocked: bool,
) -> GraspVerdict {
    let jaw = obj_T_ee.rotation * Vector3::y();
    let cone_cos = FRICTION_COEFFICIENT.atan().cos();
    if !object.graspable {
        GraspVerdict::NotGraspable
    } else if down_cos < MAX_TILT_COS {
        GraspVerdict::HandTilted
    } else if plus.patch_top_m.min(minus.patch_top_m) < FINGER_PAD_OVERLAP_M {
        GraspVerdict::TooHigh
    } else if obj_T_ee.translation.z < TABLE_CLEARANCE_M {
        GraspVerdict::TooLow
    } else if plus.inside || minus.inside {
        GraspVerdict::WiderThanOpening
    } else if plus.normal.dot(&jaw) < cone_cos
        || minus.normal.dot(&-jaw) < cone_cos
        || plus.patch_width_m.min(minus.patch_width_m) < FINGER_PAD_OVERLAP_M
    {
        GraspVerdict::OffCentre
    } else if knocked {
        GraspVerdict::KnockedBefore
    } else {
        GraspVerdict::Held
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
    let (Some(plus), Some(minus)) = (
        cast_pad(&placed.object.collider, &obj_T_ee, opening_m, 1.0),
        cast_pad(&placed.object.collider, &obj_T_ee, opening_m, -1.0),
    ) else {
        return Contact::None;
    };
    // Each finger travels half the closing this tick; the first to arrive makes contact.
    if plus.travel_m.min(minus.travel_m) > (opening_m - width_m) * 0.5 {
        return Contact::None;
    }
    let approach = world_T_ee.rotation * Vector3::z();
    let verdict = judge(
        &placed.object,
        &obj_T_ee,
        -approach.z,
        &plus,
        &minus,
        knocked,
    );
    if verdict != GraspVerdict::Held {
        return Contact::Slipped(verdict);
    }
    // Fingers push the object to the middle: shift it along the closing axis so the contacts
    // are centred on the TCP, then it rides with the hand.
    let jaw = obj_T_ee.rotation * Vector3::y();
    let mid = (minus.travel_m - plus.travel_m) * 0.5;
    let world_shift = placed.world_T_obj.rotation * (jaw * mid);
    let world_T_obj = Translation3::from(-world_shift) * placed.world_T_obj;
    Contact::Held {
        width_m: opening_m - plus.travel_m - minus.travel_m,
        ee_T_obj: world_T_ee.inverse() * world_T_obj,
    }
}

/// Steps and reach of the search in [`squeeze_out`].
const SQUEEZE_STEP_M: f64 = 0.002;
const SQUEEZE_MAX_M: f64 = 0.15;

/// Where an object that slipped out of fingers closing from `width_m` comes to rest: pushed
/// horizontally across the jaw (the hand's x axis), the shortest way out of the hand, so that no
/// finger at any width from `width_m` down to closed and not the hand body touches it (the
/// finger sweep sampled every 2 mm of width). Towards the side the object's origin lies on when
/// both are as short. Returns the world-frame shift, or `None` when nothing within 15 cm clears
/// it (a tilted hand, or an object reaching round the hand).
pub(crate) fn squeeze_out(
    world_T_ee: &Isometry3<f64>,
    width_m: f64,
    placed: &Placed,
) -> Option<Vector3<f64>> {
    let across = world_T_ee.rotation * Vector3::x();
    let across = Vector3::new(across.x, across.y, 0.0).try_normalize(1e-6)?;
    let towards = (placed.world_T_obj.translation.vector - world_T_ee.translation.vector)
        .dot(&across)
        .signum();
    let widths = (width_m / SQUEEZE_STEP_M).ceil() as usize;
    let clear = |shift: Vector3<f64>| {
        // The hand seen from the object moved by `shift`.
        let obj_T_ee = placed.world_T_obj.inverse() * Translation3::from(-shift) * world_T_ee;
        (0..=widths).all(|k| {
            let w = (k as f64 * SQUEEZE_STEP_M).min(width_m);
            !hand_in_object(&placed.object.collider, &obj_T_ee, w)
        })
    };
    let steps = (SQUEEZE_MAX_M / SQUEEZE_STEP_M).round() as usize;
    (1..=steps)
        .flat_map(|k| [towards, -towards].map(|s| across * (s * k as f64 * SQUEEZE_STEP_M)))
        .find(|&shift| clear(shift))
}

/// Whether the open hand (fingers `width_m` apart) intersects the object: either finger's
/// volume or the hand body above them.
pub(crate) fn finger_inside(world_T_ee: &Isometry3<f64>, width_m: f64, placed: &Placed) -> bool {
    hand_in_object(
        &placed.object.collider,
        &(placed.world_T_obj.inverse() * world_T_ee),
        width_m,
    )
}

/// [`finger_inside`] in the object frame.
fn hand_in_object(collider: &Collider, obj_T_ee: &Isometry3<f64>, width_m: f64) -> bool {
    let graze = Vector3::new(KNOCK_GRAZE_M, KNOCK_GRAZE_M, 0.0);
    let finger = Cuboid::new(Vector3::from(FINGER_HALF_M) - graze);
    let palm = Cuboid::new(Vector3::from(PALM_HALF_M) - graze);
    let y = width_m * 0.5 + FINGER_HALF_M[1];
    let parts: [(&Cuboid, Vector3<f64>); 3] = [
        (&finger, Vector3::new(0.0, y, -FINGER_HALF_M[2])),
        (&finger, Vector3::new(0.0, -y, -FINGER_HALF_M[2])),
        (
            &palm,
            Vector3::new(0.0, 0.0, -FINGER_LENGTH_M - PALM_HALF_M[2]),
        ),
    ];
    parts.iter().any(|(part, offset)| {
        let obj_T_part = obj_T_ee * Translation3::from(*offset);
        // Every pair here (cuboid against a convex solid or a compound of them) is supported;
        // an unsupported one would count as no contact.
        intersection_test(&collider.obj_T_solid, &*collider.solid, &obj_T_part, *part)
            .unwrap_or(false)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::{make_object, Shape, OBJECT_NAMES};
    use std::collections::BTreeMap;

    /// The per-shape rule this module had before the general one (kept here as the reference
    /// its verdicts are compared with): the closing line through the TCP, its horizontal chord,
    /// pads wholly on one pair of box faces, or the closing line near a cylinder's axis.
    fn old_verdict(
        shape: &Shape,
        tcp: &Point3<f64>,
        dir: &Vector3<f64>,
    ) -> Option<(GraspVerdict, f64)> {
        let (s0, s1) = old_chord(shape, tcp, dir)?;
        let cone = FRICTION_COEFFICIENT.atan();
        let v = if tcp.z > shape.height_m() - FINGER_PAD_OVERLAP_M {
            GraspVerdict::TooHigh
        } else if tcp.z < TABLE_CLEARANCE_M {
            GraspVerdict::TooLow
        } else if s1 - s0 > HAND_OPENING_M + 1e-9 {
            GraspVerdict::WiderThanOpening
        } else {
            let stable = match shape {
                Shape::Box { .. } => {
                    let perp = Vector3::new(-dir.y, dir.x, 0.0) * PAD_HALF_WIDTH_M;
                    let faces = |o: &Point3<f64>| old_box_faces(shape, o, dir);
                    match faces(tcp) {
                        Some((a, b)) => {
                            a == b
                                && dir[a].abs() >= cone.cos()
                                && faces(&(tcp + perp)) == Some((a, b))
                                && faces(&(tcp - perp)) == Some((a, b))
                        }
                        None => false,
                    }
                }
                Shape::Cylinder { radius_m, .. } => {
                    let xy = Vector3::new(tcp.x, tcp.y, 0.0);
                    (xy - dir * xy.dot(dir)).norm() <= radius_m * cone.sin()
                }
                Shape::Mesh(_) => unreachable!("the old rule had no meshes"),
            };
            if stable {
                GraspVerdict::Held
            } else {
                GraspVerdict::OffCentre
            }
        };
        Some((v, s1 - s0))
    }

    fn old_chord(shape: &Shape, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, f64)> {
        if o.z >= shape.height_m() {
            return None;
        }
        match shape {
            Shape::Box { size_m } => {
                let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
                for k in 0..2 {
                    let h = size_m[k] * 0.5;
                    if d[k].abs() < 1e-12 {
                        if o[k].abs() > h {
                            return None;
                        }
                    } else {
                        let (a, b) = ((-h - o[k]) / d[k], (h - o[k]) / d[k]);
                        lo = lo.max(a.min(b));
                        hi = hi.min(a.max(b));
                    }
                }
                (lo < hi).then_some((lo, hi))
            }
            Shape::Cylinder { radius_m, .. } => {
                let b = 2.0 * (o.x * d.x + o.y * d.y);
                let c = o.x * o.x + o.y * o.y - radius_m * radius_m;
                let disc = b * b - 4.0 * c;
                (disc > 0.0).then(|| ((-b - disc.sqrt()) / 2.0, (-b + disc.sqrt()) / 2.0))
            }
            Shape::Mesh(_) => None,
        }
    }

    fn old_box_faces(shape: &Shape, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(usize, usize)> {
        let Shape::Box { size_m } = shape else {
            return None;
        };
        let (mut t_in, mut t_out, mut a_in, mut a_out) = (f64::NEG_INFINITY, f64::INFINITY, 0, 0);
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
                (t_in, a_in) = (a.min(b), k);
            }
            if a.max(b) < t_out {
                (t_out, a_out) = (a.max(b), k);
            }
        }
        (t_in < t_out).then_some((a_in, a_out))
    }

    const HAND_OPENING_M: f64 = 0.08;

    fn old_contains(shape: &Shape, p: &Point3<f64>) -> bool {
        match shape {
            Shape::Box { size_m } => {
                p.x.abs() <= size_m[0] * 0.5
                    && p.y.abs() <= size_m[1] * 0.5
                    && p.z >= 0.0
                    && p.z <= size_m[2]
            }
            Shape::Cylinder { radius_m, height_m } => {
                p.x * p.x + p.y * p.y <= radius_m * radius_m && p.z >= 0.0 && p.z <= *height_m
            }
            Shape::Mesh(_) => false,
        }
    }

    /// Both rules over a grid of vertical grasps (TCP positions over the object and 1 cm
    /// around it, 12 jaw yaws, at 2 mm, 2 cm and 7.5 mm below the top) on every catalogue
    /// object. Where neither knock rule finds the open hand in the object (the new one, on the
    /// finger and palm volumes, flags every pose the old four points did, and more), every grasp
    /// the old rule held is held (width within 2 · 9 mm · tan 21.8°: the pad's first contact on
    /// a turned box is at its edge, not on the closing line), and the only other changes are
    /// - the old closing line misses the object but a pad reaches it (18 mm wide, not a line);
    /// - old off-centre, now held: a pad hanging over a box's end or corner with at least 8 mm
    ///   of it on a face within the friction cone (the old rule wanted the whole pad on one
    ///   face pair).
    #[test]
    fn the_general_rule_keeps_the_boxes_and_cylinders_verdicts() {
        let mut same = 0usize;
        let mut changed: BTreeMap<String, usize> = BTreeMap::new();
        let mut worst_width_m = 0.0f64;
        let mut knocks: BTreeMap<(bool, bool), usize> = BTreeMap::new();
        for name in OBJECT_NAMES {
            let object = make_object(name, 1).unwrap();
            let [lo, hi] = object.shape.local_aabb_m();
            let h = object.shape.height_m();
            let placed = Placed {
                object,
                world_T_obj: Isometry3::identity(),
            };
            for z in [0.002, 0.02, h - 0.0075] {
                for ix in -8..=8 {
                    for iy in -8..=8 {
                        let p = Point3::new(
                            ix as f64 / 8.0 * (hi.x + 0.01),
                            iy as f64 / 8.0 * (hi.y + 0.01),
                            z,
                        );
                        if p.x < lo.x - 0.011 || p.y < lo.y - 0.011 {
                            continue;
                        }
                        for k in 0..12 {
                            let yaw = k as f64 * std::f64::consts::PI / 12.0;
                            let ee = vertical_hand(&p, yaw);
                            // A hand whose open fingers are in the object was knocked on the
                            // way down under either knock rule: no grasp to compare.
                            let old_knock =
                                [(0.044, 0.0), (-0.044, 0.0), (0.044, -0.02), (-0.044, -0.02)]
                                    .iter()
                                    .any(|(y, z)| {
                                        old_contains(
                                            &placed.object.shape,
                                            &(ee * Point3::new(0.0, *y, *z)),
                                        )
                                    });
                            let new_knock = finger_inside(&ee, HAND_OPENING_M, &placed);
                            if old_knock || new_knock {
                                *knocks.entry((old_knock, new_knock)).or_default() += 1;
                                continue;
                            }
                            let dir = ee.rotation * Vector3::y();
                            let old = old_verdict(&placed.object.shape, &p, &dir);
                            let new = match contact(&ee, HAND_OPENING_M, 0.0, &placed, false) {
                                Contact::None => None,
                                Contact::Held { width_m, .. } => {
                                    Some((GraspVerdict::Held, width_m))
                                }
                                Contact::Slipped(v) => Some((v, f64::NAN)),
                            };
                            match (old, new) {
                                (Some((a, wa)), Some((b, wb))) if a == b => {
                                    same += 1;
                                    if a == GraspVerdict::Held {
                                        worst_width_m = worst_width_m.max((wa - wb).abs());
                                    }
                                }
                                (None, None) => same += 1,
                                (a, b) => {
                                    let kind = match &placed.object.shape {
                                        Shape::Cylinder { .. } => "cylinder",
                                        _ => "box",
                                    };
                                    let key = format!(
                                        "{kind}: {:?} -> {:?}",
                                        a.map(|v| v.0),
                                        b.map(|v| v.0)
                                    );
                                    *changed.entry(key).or_default() += 1;
                                }
                            }
                        }
                    }
                }
            }
        }
        let total = same + changed.values().sum::<usize>();
        eprintln!(
            "{same} of {total} the same; changed: {changed:#?}; knocks (old, new): {knocks:?}"
        );
        assert!(same * 10 >= total * 7, "{same} of {total}");
        assert!(!knocks.contains_key(&(true, false)), "{knocks:?}");
        assert!(
            worst_width_m <= 2.0 * PAD_HALF_WIDTH_M * FRICTION_COEFFICIENT,
            "{worst_width_m}"
        );
        for kind in changed.keys() {
            assert!(
                kind.contains(": None -> ") || kind == "box: Some(OffCentre) -> Some(Held)",
                "unexplained change {kind}: {changed:?}"
            );
        }
    }

    /// The open hand centred on each catalogue object, jaw across its narrow side, fingertips
    /// 2 cm below the top: nothing knocked, and it holds at the object's width there. Lowered
    /// until the hand body meets the top, it is knocked.
    #[test]
    fn centred_grasps_hold_at_the_width_and_the_palm_knocks() {
        for name in OBJECT_NAMES {
            let object = make_object(name, 1).unwrap();
            let (narrow_m, yaw) = match object.shape {
                Shape::Box { size_m } if size_m[0] < size_m[1] => {
                    (size_m[0], std::f64::consts::FRAC_PI_2)
                }
                Shape::Box { size_m } => (size_m[1], 0.0),
                Shape::Cylinder { radius_m, .. } => (2.0 * radius_m, 0.3),
                Shape::Mesh(_) => unreachable!("the catalogue has no meshes"),
            };
            let h = object.shape.height_m();
            let placed = Placed {
                object,
                world_T_obj: Isometry3::identity(),
            };
            let ee = vertical_hand(&Point3::new(0.0, 0.0, h - 0.02), yaw);
            assert!(!finger_inside(&ee, HAND_OPENING_M, &placed), "{name}");
            match contact(&ee, HAND_OPENING_M, 0.0, &placed, false) {
                Contact::Held { width_m, .. } => {
                    // Within the cylinders' prism approximation.
                    assert!(
                        (width_m - narrow_m).abs() < 2e-5,
                        "{name}: {width_m} vs {narrow_m}"
                    )
                }
                Contact::Slipped(v) => panic!(
                    "{name}: {v:?} {:?} {:?}",
                    cast_pad(&placed.object.collider, &ee, HAND_OPENING_M, 1.0),
                    cast_pad(&placed.object.collider, &ee, HAND_OPENING_M, -1.0)
                ),
                Contact::None => panic!("{name}: no contact"),
            }
            let low = vertical_hand(&Point3::new(0.0, 0.0, h - FINGER_LENGTH_M - 0.001), yaw);
            assert!(finger_inside(&low, HAND_OPENING_M, &placed), "{name}: palm");
            // An opening narrower than the object puts the fingers in it.
            assert!(
                finger_inside(&ee, narrow_m - 0.004, &placed),
                "{name}: fingers"
            );
        }
    }

    #[test]
    fn every_catalogue_object_fits_the_hand_and_a_wide_or_flat_box_does_not() {
        for name in OBJECT_NAMES {
            assert_eq!(
                no_grasp_fits(&make_object(name, 1).unwrap()),
                None,
                "{name}"
            );
        }
        let boxed = |size_m| Object::new("b", Shape::Box { size_m }, Vec::new(), true);
        match no_grasp_fits(&boxed([0.09, 0.12, 0.05])) {
            Some(NoGraspFits::NoVerticalGraspHolds { min_width_m }) => {
                assert!((min_width_m - 0.09).abs() < 1e-12, "{min_width_m}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            no_grasp_fits(&boxed([0.05, 0.05, 0.01])),
            Some(NoGraspFits::TooFlat { height_m: 0.01 })
        );
    }
}
