//! The motion limits the simulated arm checks every tick, as the Panda's controller does.

use thiserror::Error;

/// A command the real arm would refuse (joints numbered 1–7 as on the robot).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum LimitViolation {
    #[error("Cartesian {what} {value:.4} > limit {limit}")]
    Cartesian {
        what: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("joint {joint} velocity is not finite")]
    NonFiniteVelocity { joint: usize },
    #[error("joint {joint} velocity {value:.4} rad/s")]
    Velocity { joint: usize, value: f64 },
    #[error("joint {joint} acceleration {value:.3} rad/s²")]
    Acceleration { joint: usize, value: f64 },
    #[error("joint {joint} jerk {value:.1} rad/s³")]
    Jerk { joint: usize, value: f64 },
    #[error("joint {joint} position {value:.4} rad")]
    Position { joint: usize, value: f64 },
}

impl LimitViolation {
    /// A joint leaving its range faults the real arm whatever else is enforced.
    pub fn always_faults(&self) -> bool {
        matches!(self, LimitViolation::Position { .. })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_leaving_the_joint_range_always_faults_and_messages_name_the_joint() {
        let position = LimitViolation::Position {
            joint: 4,
            value: -3.1,
        };
        assert!(position.always_faults());
        assert_eq!(position.to_string(), "joint 4 position -3.1000 rad");
        let jerk = LimitViolation::Jerk {
            joint: 7,
            value: 12000.0,
        };
        assert!(!jerk.always_faults());
        assert_eq!(jerk.to_string(), "joint 7 jerk 12000.0 rad/s³");
    }
}
