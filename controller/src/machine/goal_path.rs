//! Where the servo's goal features f* are on the way in: pre-grasp, then down the approach axis.
//!
//! IBVS sent straight at goals after a large depth change curves the hand sideways: features at
//! different depths ask for image motions no single translation makes, and the least-squares
//! twist trades translation for rotation, which (the camera sits behind the fingers) sweeps the
//! fingertips across the object's rim. So the servo first reaches the pre-grasp pose, `h₀` above
//! the grasp, where that curve is harmless; then f*(h) follows the straight descent: the Handover
//! points projected from the camera `h` above the grasp, `h` falling at the descent speed while
//! the features keep up (mean error under the gate, scaled down towards it), and the descent
//! velocity fed forward, IBVS tracking a planned image trajectory (Mezouar & Chaumette, 2002).
//! Past the retreat threshold `h` rises again (to `h₀` at most): a hand that has fallen behind a
//! moving object takes its fingers off the object's sides; once the fingers close it stays.

use hal::Intrinsics;
use nalgebra::{Isometry3, Point2, Point3, Translation3, Vector3};

/// How the goal moves: when it starts descending and how fast.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DescentRule {
    pub speed_m_s: f64,
    /// Mean feature error (px) at which the descent stops; below it the speed scales linearly.
    pub gate_px: f64,
    /// Above this mean error (px, at least `gate_px`, as the config checks) the goal goes back
    /// up the approach axis, at the descent speed once the error is twice this, to the pre-grasp
    /// height at most: the fingers leave the object's sides while the hand is off it.
    pub retreat_px: f64,
    /// Near the grasp the speed is at most this times the height left (the IBVS gain).
    pub gain_per_s: f64,
}

/// Heights under this count as at the grasp (m).
const AT_GRASP_M: f64 = 0.001;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    PreGrasp,
    /// `height_m` above the grasp; the rate and time of the last step, applied at the next.
    Descending {
        height_m: f64,
        last: Option<(f64, f64)>,
    },
    AtGrasp,
    /// At the grasp while the fingers close: the goal no longer goes back up.
    Closing,
}

pub(crate) struct GoalPath {
    base_T_grasp: Isometry3<f64>,
    ee_T_cam: Isometry3<f64>,
    intrinsics: Intrinsics,
    pregrasp_height_m: f64,
    grasp_goals_px: Vec<Point2<f64>>,
    /// f* of the current stage, in the tracker's reference order.
    goals_px: Vec<Point2<f64>>,
    stage: Stage,
}

impl GoalPath {
    /// `grasp_goals_px` are the predicted goal features (eq. (1)) of `base_points`. Without a
    /// pre-grasp height, or if a point is behind the pre-grasp camera, the goal is the grasp.
    pub fn new(
        base_points: &[Point3<f64>],
        grasp_goals_px: Vec<Point2<f64>>,
        base_T_grasp: Isometry3<f64>,
        ee_T_cam: Isometry3<f64>,
        intrinsics: Intrinsics,
        pregrasp_height_m: f64,
    ) -> Self {
        let mut path = Self {
            base_T_grasp,
            ee_T_cam,
            intrinsics,
            pregrasp_height_m,
            goals_px: grasp_goals_px.clone(),
            grasp_goals_px,
            stage: Stage::AtGrasp,
        };
        if pregrasp_height_m > 0.0 {
            if let Some(goals) = path.goals_at(base_points, pregrasp_height_m) {
                path.goals_px = goals;
                path.stage = Stage::PreGrasp;
            }
        }
        path
    }

    /// The camera `height_m` above the grasp along the approach axis (the hand's z points down).
    fn base_T_cam_at(&self, height_m: f64) -> Isometry3<f64> {
        self.base_T_grasp * Translation3::new(0.0, 0.0, -height_m) * self.ee_T_cam
    }

    fn goals_at(&self, base_points: &[Point3<f64>], height_m: f64) -> Option<Vec<Point2<f64>>> {
        let cam_T_base = self.base_T_cam_at(height_m).inverse();
        base_points
            .iter()
            .map(|p| self.intrinsics.project(&(cam_T_base * p)))
            .collect()
    }

    /// f* for this frame: while descending, the goal moved on by last frame's rate.
    pub fn goals(&mut self, base_points: &[Point3<f64>], now_s: f64) -> &[Point2<f64>] {
        if let Stage::Descending { height_m, last } = self.stage {
            let h = match last {
                Some((t_s, rate_m_s)) => (height_m - rate_m_s * (now_s - t_s).max(0.0))
                    .clamp(0.0, self.pregrasp_height_m),
                None => height_m,
            };
            // Between two poses with every point in front, every point stays in front.
            match (h > AT_GRASP_M)
                .then(|| self.goals_at(base_points, h))
                .flatten()
            {
                Some(goals) => {
                    self.goals_px = goals;
                    self.stage = Stage::Descending {
                        height_m: h,
                        last: None,
                    };
                }
                None => {
                    self.goals_px = self.grasp_goals_px.clone();
                    self.stage = Stage::AtGrasp;
                }
            }
        }
        &self.goals_px
    }

    /// After this frame's IBVS step with `mean_error_px` (None: no usable features): the base
    /// velocity to feed forward, along the approach axis while descending, else zero.
    pub fn descent_velocity(
        &mut self,
        now_s: f64,
        mean_error_px: Option<f64>,
        rule: &DescentRule,
    ) -> Vector3<f64> {
        let height_m = match self.stage {
            Stage::Descending { height_m, .. } => height_m,
            Stage::AtGrasp if mean_error_px.is_some_and(|e| e > rule.retreat_px) => 0.0,
            _ => return Vector3::zeros(),
        };
        let share = mean_error_px.map_or(0.0, |e| {
            if e > rule.retreat_px {
                -((e - rule.retreat_px) / rule.retreat_px).min(1.0)
            } else {
                (1.0 - e / rule.gate_px).max(0.0)
            }
        });
        // Slowing into the grasp (h decays at the servo's rate), not stopping dead on it; going
        // back up no higher than the pre-grasp pose.
        let rate_m_s = (rule.speed_m_s * share).min(rule.gain_per_s * height_m);
        let rate_m_s = if height_m >= self.pregrasp_height_m {
            rate_m_s.max(0.0)
        } else {
            rate_m_s
        };
        self.stage = Stage::Descending {
            height_m,
            last: Some((now_s, rate_m_s)),
        };
        self.base_T_grasp.rotation * Vector3::new(0.0, 0.0, rate_m_s)
    }

    /// Whether the goal went back up on the last step (its rate, kept for the next frame).
    pub fn rising(&self) -> bool {
        matches!(self.stage, Stage::Descending { last: Some((_, rate_m_s)), .. } if rate_m_s < 0.0)
    }

    pub fn in_pregrasp(&self) -> bool {
        self.stage == Stage::PreGrasp
    }

    pub fn at_grasp(&self) -> bool {
        matches!(self.stage, Stage::AtGrasp | Stage::Closing)
    }

    /// The fingers are closing: the goal stays at the grasp whatever the error.
    pub fn hold_at_grasp(&mut self) {
        self.goals_px = self.grasp_goals_px.clone();
        self.stage = Stage::Closing;
    }

    /// Pre-grasp reached: start down the approach axis.
    pub fn start_descent(&mut self) {
        if self.stage == Stage::PreGrasp {
            self.stage = Stage::Descending {
                height_m: self.pregrasp_height_m,
                last: None,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// A grasp 0.1 m in front of the base, hand pointing down; camera 10 cm behind and 5 cm
    /// to the side of the fingertips.
    fn setup() -> (Vec<Point3<f64>>, Isometry3<f64>, Isometry3<f64>) {
        let base_T_grasp = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 0.05),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.3),
        );
        let ee_T_cam = Isometry3::translation(0.05, 0.0, -0.1);
        let points = vec![
            Point3::new(0.5, 0.0, 0.07),
            Point3::new(0.52, 0.01, 0.07),
            Point3::new(0.49, -0.02, 0.06),
            Point3::new(0.51, 0.02, 0.05),
        ];
        (points, base_T_grasp, ee_T_cam)
    }

    fn project_all(points: &[Point3<f64>], base_T_cam: &Isometry3<f64>) -> Vec<Point2<f64>> {
        let intr = Intrinsics::d415_640x480();
        points
            .iter()
            .map(|p| intr.project(&(base_T_cam.inverse() * p)).unwrap())
            .collect()
    }

    /// The scene's goal path with the given pre-grasp height, and the grasp's own goals.
    fn path(pregrasp_height_m: f64) -> (Vec<Point3<f64>>, GoalPath, Vec<Point2<f64>>) {
        let (points, base_T_grasp, ee_T_cam) = setup();
        let grasp_goals = project_all(&points, &(base_T_grasp * ee_T_cam));
        let path = GoalPath::new(
            &points,
            grasp_goals.clone(),
            base_T_grasp,
            ee_T_cam,
            Intrinsics::d415_640x480(),
            pregrasp_height_m,
        );
        (points, path, grasp_goals)
    }

    #[test]
    fn pregrasp_goals_are_the_view_from_above_the_grasp() {
        let (points, mut path, _) = path(0.04);
        let (_, base_T_grasp, ee_T_cam) = setup();
        assert!(path.in_pregrasp());
        // Independently: the camera 4 cm up the world's vertical (the hand points straight down).
        let base_T_cam_pre = Translation3::new(0.0, 0.0, 0.04) * base_T_grasp * ee_T_cam;
        let expected = project_all(&points, &base_T_cam_pre);
        for (g, e) in path.goals(&points, 0.0).iter().zip(&expected) {
            assert!((g - e).norm() < 1e-9, "{g} vs {e}");
        }
    }

    #[test]
    fn descent_moves_the_goal_at_the_gated_speed_and_ends_at_the_grasp() {
        let (points, mut path, grasp_goals) = path(0.04);
        let (_, base_T_grasp, ee_T_cam) = setup();
        let rule = DescentRule {
            speed_m_s: 0.1,
            gate_px: 20.0,
            retreat_px: f64::INFINITY,
            gain_per_s: 8.0,
        };
        // Not descending yet: nothing fed forward.
        assert_eq!(
            path.descent_velocity(0.0, Some(0.0), &rule),
            Vector3::zeros()
        );
        path.start_descent();
        path.goals(&points, 0.0);
        // Error at half the gate: half speed, straight down in the base frame.
        let v = path.descent_velocity(0.0, Some(10.0), &rule);
        assert!((v - Vector3::new(0.0, 0.0, -0.05)).norm() < 1e-12, "{v}");
        // 0.1 s later the goal is the view from 4 − 0.5 = 3.5 cm above the grasp.
        let base_T_cam = Translation3::new(0.0, 0.0, 0.035) * base_T_grasp * ee_T_cam;
        let expected = project_all(&points, &base_T_cam);
        for (g, e) in path.goals(&points, 0.1).iter().zip(&expected) {
            assert!((g - e).norm() < 1e-9, "{g} vs {e}");
        }
        // At or above the gate, or without features, the goal waits.
        assert_eq!(
            path.descent_velocity(0.1, Some(25.0), &rule),
            Vector3::zeros()
        );
        path.goals(&points, 0.5);
        assert_eq!(path.descent_velocity(0.5, None, &rule), Vector3::zeros());
        path.goals(&points, 0.9);
        for (g, e) in path.goals_px.iter().zip(&expected) {
            assert!((g - e).norm() < 1e-9);
        }
        // Full speed until the height left is under speed / gain, then slowing exponentially.
        let v = path.descent_velocity(0.9, Some(0.0), &rule);
        assert!((v.z + 0.1).abs() < 1e-12, "{v}");
        path.goals(&points, 1.2); // 35 mm − 0.3 s × 0.1 m/s = 5 mm left
        let v = path.descent_velocity(1.2, Some(0.0), &rule);
        assert!((v.z + 8.0 * 0.005).abs() < 1e-9, "{v}");
        let mut t = 1.2;
        while !path.at_grasp() && t < 3.0 {
            t += 0.01;
            path.goals(&points, t);
            path.descent_velocity(t, Some(0.0), &rule);
        }
        // From 5 mm to 1 mm at 8/s: ln 5 / 8 = 0.2 s.
        assert!(
            (t - 1.2 - 0.2).abs() < 0.02,
            "reached the grasp after {} s",
            t - 1.2
        );
        assert_eq!(path.goals(&points, t), grasp_goals.as_slice());
        assert!(path.at_grasp());
        assert_eq!(
            path.descent_velocity(2.0, Some(0.0), &rule),
            Vector3::zeros()
        );
    }

    /// Without a retreat (`retreat_px` infinite, the earlier controllers) the goal waits above
    /// the gate while descending and stays at the grasp whatever the error.
    #[test]
    fn without_a_retreat_the_goal_never_goes_back_up() {
        let (points, mut path, grasp_goals) = path(0.04);
        let rule = DescentRule {
            speed_m_s: 0.1,
            gate_px: 40.0,
            retreat_px: f64::INFINITY,
            gain_per_s: 8.0,
        };
        path.start_descent();
        assert_eq!(
            path.descent_velocity(0.0, Some(500.0), &rule),
            Vector3::zeros()
        );
        assert!(!path.rising());
        let mut t = 0.0;
        while !path.at_grasp() {
            t += 0.01;
            path.goals(&points, t);
            let v = path.descent_velocity(t, Some(0.0), &rule);
            assert!(v.iter().all(|c| c.is_finite()), "{v}");
        }
        for error_px in [50.0, 500.0, f64::MAX] {
            assert_eq!(
                path.descent_velocity(t, Some(error_px), &rule),
                Vector3::zeros()
            );
            assert!(path.at_grasp() && !path.rising());
        }
        assert_eq!(path.goals(&points, t + 1.0), grasp_goals.as_slice());
    }

    /// At the grasp, an error past the retreat threshold sends the goal back up the approach
    /// axis (full speed at twice the threshold), never above the pre-grasp pose; between the
    /// gate and the threshold it waits; under the gate it comes down again.
    #[test]
    fn a_large_error_at_the_grasp_sends_the_goal_back_up() {
        let (points, mut path, grasp_goals) = path(0.04);
        let (_, base_T_grasp, ee_T_cam) = setup();
        let rule = DescentRule {
            speed_m_s: 0.1,
            gate_px: 20.0,
            retreat_px: 30.0,
            gain_per_s: 8.0,
        };
        path.start_descent();
        let mut t = 0.0;
        while !path.at_grasp() {
            t += 0.01;
            path.goals(&points, t);
            path.descent_velocity(t, Some(0.0), &rule);
        }
        // Between the gate and the threshold: the goal stays at the grasp.
        assert_eq!(
            path.descent_velocity(t, Some(25.0), &rule),
            Vector3::zeros()
        );
        assert!(path.at_grasp());
        // 45 px: half past the threshold, up at half speed (the hand's z points down).
        let v = path.descent_velocity(t, Some(45.0), &rule);
        assert!((v - Vector3::new(0.0, 0.0, 0.05)).norm() < 1e-12, "{v}");
        assert!(!path.at_grasp());
        assert!(path.rising());
        // 0.1 s later the goal is the view from 5 mm above the grasp.
        let expected = project_all(
            &points,
            &(Translation3::new(0.0, 0.0, 0.005) * base_T_grasp * ee_T_cam),
        );
        for (g, e) in path.goals(&points, t + 0.1).iter().zip(&expected) {
            assert!((g - e).norm() < 1e-9, "{g} vs {e}");
        }
        // At twice the threshold and beyond, full speed, up to the pre-grasp pose and no higher.
        let v = path.descent_velocity(t + 0.1, Some(200.0), &rule);
        assert!((v.z - 0.1).abs() < 1e-12, "{v}");
        path.goals(&points, t + 2.0);
        let expected = project_all(
            &points,
            &(Translation3::new(0.0, 0.0, 0.04) * base_T_grasp * ee_T_cam),
        );
        for (g, e) in path.goals_px.iter().zip(&expected) {
            assert!((g - e).norm() < 1e-9, "{g} vs {e}");
        }
        assert_eq!(
            path.descent_velocity(t + 2.0, Some(200.0), &rule),
            Vector3::zeros()
        );
        // Under the gate it comes down again.
        let v = path.descent_velocity(t + 2.0, Some(10.0), &rule);
        assert!((v.z + 0.05).abs() < 1e-12, "{v}");
        assert!(!path.rising());
        // While the fingers close, the goal stays at the grasp whatever the error.
        path.hold_at_grasp();
        assert_eq!(
            path.descent_velocity(t + 2.1, Some(200.0), &rule),
            Vector3::zeros()
        );
        assert!(path.at_grasp());
        assert_eq!(path.goals(&points, t + 3.0), grasp_goals.as_slice());
    }

    #[test]
    fn no_pregrasp_height_servos_straight_to_the_grasp() {
        let (points, mut path, grasp_goals) = path(0.0);
        assert!(path.at_grasp());
        assert_eq!(path.goals(&points, 0.0), grasp_goals.as_slice());
    }
}
