//! What a run on the real arm needs besides the [`runner`](crate::runner): the camera clock
//! mapping, the pre-flight check and the live log line. No robot needed, so tested in every
//! build.

use crate::command::ShaperConfig;
use crate::machine::FrameLog;
use hal::arm::ArmState;
use hal::panda;

/// One line of the live log for a processed frame: what was seen and what was planned.
pub fn frame_line(entry: &FrameLog, processing_s: f64) -> String {
    let v = &entry.base_twist;
    let mut line = format!(
        "t {:7.3} s  {:<9} matches {:3}",
        entry.t_s, entry.state, entry.n_matches
    );
    if let Some(d) = entry.object_depth_m {
        line += &format!("  depth {d:.3} m");
    }
    if let Some(e) = entry.mean_error_px {
        line += &format!("  error {e:.1} px");
    }
    if let Some(g) = &entry.grasp {
        line += &format!("  grasp q {:.2} w {:.3} m", g.quality, g.width_m);
    }
    line += &format!(
        "  v [{:+.3} {:+.3} {:+.3}] m/s  w [{:+.3} {:+.3} {:+.3}] rad/s  ({:.0} ms)",
        v[0],
        v[1],
        v[2],
        v[3],
        v[4],
        v[5],
        processing_s * 1000.0
    );
    line
}

/// A frame's exposure time on the run's clock. The D415 stamps frames on the host's wall clock
/// (librealsense's global time, ms since the Unix epoch); the run measures on a monotonic clock
/// from its start. A stamp that is not a plausible recent wall-clock time (another time domain)
/// is replaced by the arrival time, which errs late by the transfer time only.
pub fn exposure_on_run_clock(capture_unix_s: f64, now_unix_s: f64, now_run_s: f64) -> f64 {
    let age_s = now_unix_s - capture_unix_s;
    if (-0.05..=1.0).contains(&age_s) {
        now_run_s - age_s.max(0.0)
    } else {
        now_run_s
    }
}

/// Refuse to start from a state the command path would not let the arm leave safely: a fault,
/// motion, a TCP outside the workspace box or under the floor, a joint at its limit.
pub fn preflight(state: &ArmState, shaper: &ShaperConfig) -> Result<(), String> {
    if let Some(f) = state.fault {
        return Err(format!(
            "the arm reports a fault ({f}); clear it in Desk first"
        ));
    }
    let dq_max = state.dq_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if dq_max > 0.01 {
        return Err(format!(
            "the arm is moving ({dq_max:.3} rad/s); start from rest"
        ));
    }
    let p = state.base_T_ee.translation.vector;
    let w = &shaper.workspace;
    let inside = (0..3).all(|k| w.min_m[k] <= p[k] && p[k] <= w.max_m[k]);
    if !inside || p.z < w.floor_z_m {
        return Err(format!(
            "the TCP is at [{:.3}, {:.3}, {:.3}] m, outside the workspace box [{:.2}, {:.2}, \
             {:.2}]..[{:.2}, {:.2}, {:.2}] m (floor {:.3} m); guide the arm into it first",
            p.x,
            p.y,
            p.z,
            w.min_m[0],
            w.min_m[1],
            w.min_m[2],
            w.max_m[0],
            w.max_m[1],
            w.max_m[2],
            w.floor_z_m
        ));
    }
    if !panda::within_joint_limits(&state.q_rad, shaper.joint_limit_margin_rad) {
        return Err(format!(
            "a joint is within {} rad of its limit; guide the arm away from it first",
            shaper.joint_limit_margin_rad
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::arm::DOF;

    fn ready() -> ArmState {
        ArmState {
            time_s: 0.0,
            q_rad: panda::Q_READY_RAD,
            dq_rad_s: [0.0; DOF],
            base_T_ee: panda::base_T_ee(&panda::Q_READY_RAD),
            fault: None,
            commanded: None,
        }
    }

    #[test]
    fn wall_clock_stamps_map_onto_the_run_clock_and_others_fall_back_to_arrival() {
        // Exposed 40 ms before now.
        assert!((exposure_on_run_clock(1000.0 - 0.04, 1000.0, 5.0) - 4.96).abs() < 1e-12);
        // A little in the future (clock jitter): arrival.
        assert_eq!(exposure_on_run_clock(1000.01, 1000.0, 5.0), 5.0);
        // Device clock in ms since power-up, or a stale stamp: arrival.
        assert_eq!(exposure_on_run_clock(12.5, 1000.0, 5.0), 5.0);
        assert_eq!(exposure_on_run_clock(990.0, 1000.0, 5.0), 5.0);
    }

    #[test]
    fn preflight_accepts_the_ready_pose_and_refuses_unsafe_starts() {
        let cfg = ShaperConfig::default();
        preflight(&ready(), &cfg).unwrap();
        let mut moving = ready();
        moving.dq_rad_s[3] = 0.1;
        assert!(preflight(&moving, &cfg).unwrap_err().contains("moving"));
        let mut faulted = ready();
        faulted.fault = Some(hal::ArmFault::Reflex);
        assert!(preflight(&faulted, &cfg).unwrap_err().contains("fault"));
        let mut low = cfg;
        low.workspace.floor_z_m = ready().base_T_ee.translation.z + 0.01;
        assert!(preflight(&ready(), &low).unwrap_err().contains("outside"));
        let mut at_limit = ready();
        at_limit.q_rad[0] = panda::Q_MAX_RAD[0] - 0.01;
        at_limit.base_T_ee = panda::base_T_ee(&at_limit.q_rad);
        let e = preflight(&at_limit, &cfg).unwrap_err();
        assert!(e.contains("limit") || e.contains("outside"), "{e}");
    }

    #[test]
    fn frame_lines_carry_the_state_and_the_planned_twist() {
        let mut entry = FrameLog::new(1.5, "approach");
        entry.object_depth_m = Some(0.321);
        entry.base_twist = [0.01, -0.02, -0.05, 0.0, 0.0, 0.1];
        let line = frame_line(&entry, 0.042);
        for part in ["approach", "depth 0.321 m", "-0.050", "+0.100", "(42 ms)"] {
            assert!(line.contains(part), "{part} missing in {line}");
        }
    }
}
