//! The real-time loop on the Panda (feature `panda`).
//!
//! The calling thread is the 30 Hz side: it owns the camera (librealsense handles stay on the
//! thread that opened them), the controller and the hand; each frame gets the arm pose at its
//! exposure from the [`StateRing`], and each decision is published into the mailbox at once
//! (the perception latency is real here, not simulated). A second thread runs the 1 kHz FCI
//! loop through the [`CommandShaper`], which enforces the limits, workspace box, floor and
//! watchdog, and records every measured state. A dry run replaces that loop by one that only
//! reads states, and sends neither targets nor gripper commands.

use super::{exposure_on_run_clock, frame_line, RunMode, RunReport, RunSettings};
use crate::command::mailbox::split;
use crate::command::panda_loop::{run_shaped_motion, LoopReport};
use crate::command::{CommandShaper, Mailbox, StateRing, StateSample, TimedTwist};
use crate::machine::{AbortReason, FrameInput, GripperCommand, Outcome};
use crate::trial::{log_figures, FrameController};
use hal::panda_backend::PandaArm;
use hal::{Gripper, HalError, RgbdCamera};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Idle wait of the camera thread between polls when no frame has arrived.
const POLL_IDLE: Duration = Duration::from_millis(1);

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Sets a flag when dropped, so the camera thread learns that the control thread has ended
/// however it ended.
struct RaiseOnDrop<'a>(&'a AtomicBool);

impl Drop for RaiseOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// End the controller for `reason` and return the cause in words, for the report.
fn abort(controller: &mut dyn FrameController, reason: AbortReason, cause: String) -> String {
    controller.abort(reason);
    cause
}

/// Dry run: sample the arm's state until `stop`, moving nothing.
fn read_states(
    arm: &PandaArm,
    epoch: Instant,
    stop: &AtomicBool,
    states: &StateRing,
) -> Result<(), HalError> {
    while !stop.load(Ordering::SeqCst) {
        let s = arm.read_state()?;
        states.push(&StateSample {
            t_s: epoch.elapsed().as_secs_f64(),
            q_rad: s.q_rad,
            dq_rad_s: s.dq_rad_s,
        });
    }
    Ok(())
}

/// Run `controller` on the real arm until it reaches an outcome (or the run is aborted) and
/// the arm has braked to rest. `lines` receives one log line per processed frame.
///
/// `states` is shared with whoever else wants the arm's measured state (it must be empty or
/// stamped from `epoch`). Camera, arm and timeout problems end the run with a smooth stop and
/// an [`Outcome::Aborted`]; the error is in [`RunReport::stop_cause`]. Only a failure to
/// start is returned as `Err`.
#[allow(clippy::too_many_arguments)]
pub fn run_realtime(
    arm: &mut PandaArm,
    hand: &mut dyn Gripper,
    camera: &mut dyn RgbdCamera,
    controller: &mut dyn FrameController,
    settings: &RunSettings,
    states: &StateRing,
    epoch: Instant,
    lines: &mut dyn FnMut(&str),
) -> Result<RunReport, HalError> {
    let mut shaper = CommandShaper::new(settings.shaper).map_err(|e| HalError::InvalidRequest {
        device: "command path",
        detail: e,
    })?;
    let mut mailbox = Mailbox::new();
    let (mut tx, mut rx) = split(&mut mailbox);
    let stop = AtomicBool::new(false);
    let control_ended = AtomicBool::new(false);
    let live = settings.mode == RunMode::Live;
    std::thread::scope(|scope| {
        let control = std::thread::Builder::new()
            .name("fci-1khz".into())
            .spawn_scoped(scope, || -> Result<Option<LoopReport>, HalError> {
                let _ended = RaiseOnDrop(&control_ended);
                if live {
                    run_shaped_motion(arm, &mut shaper, &mut rx, epoch, &stop, states).map(Some)
                } else {
                    read_states(arm, epoch, &stop, states).map(|()| None)
                }
            })
            .map_err(|e| HalError::InvalidRequest {
                device: "command path",
                detail: format!("could not start the control thread: {e}"),
            })?;

        let start_s = epoch.elapsed().as_secs_f64();
        let mut last_s = start_s;
        let mut last_frame_s = start_s;
        let mut last_index: Option<u64> = None;
        let mut report = RunReport {
            outcome: Outcome::Aborted(AbortReason::Timeout),
            terminal_state: controller.state_name(),
            time_in_state_s: BTreeMap::new(),
            duration_s: 0.0,
            frames: 0,
            dropped_frames: 0,
            max_frame_processing_s: 0.0,
            handover_distance_m: None,
            final_feature_error_px: None,
            control_cycles: 0,
            watchdog_cycles: 0,
            max_joint_acc_fraction: 0.0,
            stop_cause: None,
        };
        let mut outcome: Option<Outcome> = None;
        while outcome.is_none() {
            let now_s = epoch.elapsed().as_secs_f64();
            *report
                .time_in_state_s
                .entry(controller.state_name())
                .or_default() += now_s - last_s;
            last_s = now_s;
            if control_ended.load(Ordering::SeqCst) {
                report.stop_cause = Some(abort(
                    controller,
                    AbortReason::ArmFault("the 1 kHz control loop ended".into()),
                    "the 1 kHz control loop ended (its error follows)".into(),
                ));
            } else if now_s - start_s > settings.timeout_s {
                controller.abort(AbortReason::Timeout);
            } else {
                match camera.poll_frame() {
                    Err(e) => {
                        report.stop_cause =
                            Some(abort(controller, AbortReason::CameraLost, e.to_string()));
                    }
                    Ok(None) if now_s - last_frame_s > settings.camera_timeout_s => {
                        report.stop_cause = Some(abort(
                            controller,
                            AbortReason::CameraLost,
                            format!(
                                "no camera frame for {:.2} s (limit {:.2} s)",
                                now_s - last_frame_s,
                                settings.camera_timeout_s
                            ),
                        ));
                    }
                    Ok(None) => std::thread::sleep(POLL_IDLE),
                    Ok(Some(mut frame)) => {
                        last_frame_s = now_s;
                        frame.capture_time_s =
                            exposure_on_run_clock(frame.capture_time_s, unix_now_s(), now_s);
                        if let Some(prev) = last_index {
                            report.dropped_frames += frame.frame_index.saturating_sub(prev + 1);
                        }
                        last_index = Some(frame.frame_index);
                        // Until the control thread has sampled the arm there is no pose.
                        let Some(sample) = states.nearest(frame.capture_time_s) else {
                            continue;
                        };
                        let input = FrameInput {
                            frame: &frame,
                            base_T_ee: sample.base_T_ee(),
                            gripper: hand.state(),
                            now_s: frame.capture_time_s,
                        };
                        let logged = controller.log().len();
                        let decision = controller.on_frame(&input);
                        let done_s = epoch.elapsed().as_secs_f64();
                        // The camera's silence counts from when it was next looked at.
                        last_frame_s = done_s;
                        report.frames += 1;
                        report.max_frame_processing_s =
                            report.max_frame_processing_s.max(done_s - now_s);
                        if let Some(entry) = controller.log().get(logged..).and_then(|l| l.last()) {
                            lines(&frame_line(entry, done_s - now_s));
                        }
                        if live && !decision.stop {
                            // A full mailbox means the 1 kHz side has ended; the flag says so
                            // on the next pass.
                            let _ = tx.send(TimedTwist {
                                base_twist: decision.base_twist,
                                issued_s: done_s,
                            });
                        }
                        if let Some(GripperCommand::Grasp {
                            width_m,
                            speed_m_s,
                            force_n,
                            epsilon_m,
                        }) = decision.gripper
                        {
                            if live {
                                if let Err(e) = hand.grasp(width_m, speed_m_s, force_n, epsilon_m) {
                                    report.stop_cause = Some(abort(
                                        controller,
                                        AbortReason::ArmFault("the hand refused the grasp".into()),
                                        e.to_string(),
                                    ));
                                }
                            } else {
                                lines(&format!(
                                    "dry run: would grasp to {width_m:.3} m with {force_n:.0} N"
                                ));
                            }
                        }
                    }
                }
            }
            outcome = controller.outcome();
        }
        // Brake to rest (the shaper's smooth stop) and end the FCI motion.
        stop.store(true, Ordering::SeqCst);
        let control_result = control.join().unwrap_or_else(|_| {
            Err(HalError::InvalidRequest {
                device: "command path",
                detail: "the control thread panicked".into(),
            })
        });
        match control_result {
            Ok(Some(l)) => {
                report.control_cycles = l.cycles;
                report.watchdog_cycles = l.watchdog_cycles;
                report.max_joint_acc_fraction = l.max_acc_fraction;
            }
            Ok(None) => {}
            Err(e) => {
                report.stop_cause = Some(match report.stop_cause.take() {
                    Some(c) if !c.starts_with("the 1 kHz") => format!("{c}; then {e}"),
                    _ => e.to_string(),
                })
            }
        }
        report.outcome = outcome.unwrap_or(Outcome::Aborted(AbortReason::Timeout));
        report.terminal_state = controller
            .log()
            .last()
            .map_or(controller.state_name(), |l| l.state);
        report.duration_s = epoch.elapsed().as_secs_f64() - start_s;
        (report.handover_distance_m, report.final_feature_error_px) = log_figures(controller.log());
        Ok(report)
    })
}
