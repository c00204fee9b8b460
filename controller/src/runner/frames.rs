//! The camera-rate half of the runner: polls the camera, gives each frame the arm pose at its
//! exposure (from the [`StateRing`]) and the hand's state, runs the controller, and dispatches
//! its decision — the target twist into the mailbox, a stop to the command side, a grasp to
//! the hand — once its latency has passed. It also keeps the run's watchdogs (a silent camera,
//! the timeout) and the report's frame figures.

use super::cycle::Signals;
use super::{RunMode, RunSettings};
use crate::command::mailbox::Sender;
use crate::command::{StateRing, TimedTwist};
use crate::machine::FrameLog;
use crate::machine::{AbortReason, Decision, FrameInput, GripperCommand, Outcome};
use crate::realtime::exposure_on_run_clock;
use crate::runner::FrameController;
use hal::{ArmClock, Gripper, HalError, RgbdCamera};
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::Ordering;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What the camera side measured over a run.
#[derive(Debug, Default)]
pub struct FrameStats {
    pub time_in_state_s: BTreeMap<&'static str, f64>,
    /// The state the controller was in when it reached its outcome.
    pub terminal_state: &'static str,
    pub frames: u64,
    /// Gaps in the device's frame counter.
    pub dropped_frames: u64,
    /// Wall-clock time each frame spent in the controller (s), on a real-time arm.
    pub frame_times_s: Vec<f64>,
    /// Why the run stopped early, in words (camera, hand or arm error), if it did.
    pub stop_cause: Option<String>,
    pub started_s: f64,
    pub ended_s: f64,
}

/// Sees each frame with its log entry and processing time (s).
type Observer<'a, 'o> = &'a mut (dyn FnMut(&hal::RgbdFrame, &FrameLog, f64) + 'o);

pub struct FrameSide<'a, 'o> {
    hand: &'a mut dyn Gripper,
    camera: &'a mut dyn RgbdCamera,
    controller: &'a mut dyn FrameController,
    outbox: Sender<'a>,
    states: &'a StateRing,
    signals: &'a Signals,
    settings: RunSettings,
    clock: ArmClock,
    observer: Option<Observer<'a, 'o>>,
    /// Decisions waiting for their release time (the modelled latency in lockstep).
    pending: VecDeque<(f64, Decision)>,
    /// With measured latency in lockstep: when perception finishes its last frame (s).
    busy_until_s: f64,
    last_now_s: Option<f64>,
    last_frame_s: f64,
    last_index: Option<u64>,
    stats: FrameStats,
}

impl<'a, 'o> FrameSide<'a, 'o> {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        hand: &'a mut dyn Gripper,
        camera: &'a mut dyn RgbdCamera,
        controller: &'a mut dyn FrameController,
        outbox: Sender<'a>,
        states: &'a StateRing,
        signals: &'a Signals,
        settings: RunSettings,
        clock: ArmClock,
        observer: Option<Observer<'a, 'o>>,
    ) -> Self {
        let terminal_state = controller.state_name();
        Self {
            hand,
            camera,
            controller,
            outbox,
            states,
            signals,
            settings,
            clock,
            observer,
            pending: VecDeque::new(),
            busy_until_s: f64::NEG_INFINITY,
            last_now_s: None,
            last_frame_s: 0.0,
            last_index: None,
            stats: FrameStats {
                terminal_state,
                ..FrameStats::default()
            },
        }
    }

    /// The controller has an outcome.
    pub fn done(&self) -> bool {
        self.controller.outcome().is_some()
    }

    /// Time passes: count it to the current state, start the clocks on the first call, and
    /// release the decisions whose latency has passed.
    pub fn before_cycle(&mut self, now_s: f64) {
        match self.last_now_s {
            None => {
                self.stats.started_s = now_s;
                self.last_frame_s = now_s;
            }
            Some(last) if !self.done() => {
                *self
                    .stats
                    .time_in_state_s
                    .entry(self.stats.terminal_state)
                    .or_default() += now_s - last;
            }
            Some(_) => {}
        }
        self.last_now_s = Some(now_s);
        self.stats.ended_s = now_s;
        while self.pending.front().is_some_and(|(t, _)| *t <= now_s) {
            let (_, d) = self.pending.pop_front().expect("front exists");
            self.dispatch(d, now_s);
        }
    }

    /// Look at the camera once, run the controller on a new frame, and check the watchdogs.
    /// Returns whether a frame was processed.
    pub fn after_cycle(&mut self, now_s: f64) -> bool {
        if self.done() {
            return false;
        }
        // With measured latency in lockstep, perception is busy until its last frame is done:
        // the camera keeps what arrives meanwhile (its queue decides what is dropped).
        let busy = self.clock == ArmClock::Lockstep
            && self.settings.measured_latency
            && now_s < self.busy_until_s;
        let polled = if busy {
            Ok(None)
        } else {
            crate::profile::timed(crate::profile::Section::Render, || self.camera.poll_frame())
        };
        let processed = match polled {
            Err(e) => {
                self.abort(AbortReason::CameraLost, Some(e.to_string()));
                false
            }
            Ok(Some(frame)) => self.process(frame, now_s),
            Ok(None) => {
                let silent_s = now_s - self.last_frame_s;
                if !busy && silent_s > self.settings.camera_timeout_s {
                    let cause = format!(
                        "no camera frame for {silent_s:.2} s (limit {:.2} s)",
                        self.settings.camera_timeout_s
                    );
                    self.abort(AbortReason::CameraLost, Some(cause));
                }
                false
            }
        };
        if !self.done() && now_s - self.stats.started_s > self.settings.timeout_s {
            self.abort(AbortReason::Timeout, None);
        }
        processed
    }

    /// The arm's motion ended with an error: the controller ends on it.
    pub fn arm_ended(&mut self, e: &HalError) {
        let reason = match e {
            HalError::ArmStopped { fault, .. } | HalError::ArmFault(fault) => fault.to_string(),
            other => other.to_string(),
        };
        let cause = match self.stats.stop_cause.take() {
            Some(c) => format!("{c}; then {e}"),
            None => e.to_string(),
        };
        self.abort(AbortReason::ArmFault(reason), Some(cause));
    }

    /// End the controller from outside, once.
    pub fn abort(&mut self, reason: AbortReason, cause: Option<String>) {
        if !self.done() {
            self.controller.abort(reason);
        }
        if let Some(c) = cause {
            self.stats.stop_cause.get_or_insert(c);
        }
        self.signals.done.store(true, Ordering::Relaxed);
    }

    pub fn outcome(&self) -> Outcome {
        self.controller
            .outcome()
            .unwrap_or(Outcome::Aborted(AbortReason::Timeout))
    }

    pub fn controller(&self) -> &dyn FrameController {
        &*self.controller
    }

    pub fn into_stats(self) -> FrameStats {
        self.stats
    }

    fn process(&mut self, mut frame: hal::RgbdFrame, now_s: f64) -> bool {
        if self.clock == ArmClock::RealTime {
            frame.capture_time_s = exposure_on_run_clock(frame.capture_time_s, unix_now_s(), now_s);
        }
        self.last_frame_s = now_s;
        if let Some(prev) = self.last_index {
            self.stats.dropped_frames += frame.frame_index.saturating_sub(prev + 1);
        }
        self.last_index = Some(frame.frame_index);
        // Until the command side has sampled the arm there is no pose for the frame.
        let Some(sample) = self.states.nearest(frame.capture_time_s) else {
            return false;
        };
        let input = FrameInput {
            frame: &frame,
            base_T_ee: sample.base_T_ee(),
            gripper: self.hand.state(),
            now_s: frame.capture_time_s,
            decided_s: now_s.max(frame.capture_time_s),
        };
        let logged = self.controller.log().len();
        let started = Instant::now();
        let decision = self.controller.on_frame(&input);
        let processing_s = started.elapsed().as_secs_f64();
        self.stats.frames += 1;
        // Wall-clock time is no part of a lockstep run (and would make reruns differ).
        if self.clock == ArmClock::RealTime {
            self.stats.frame_times_s.push(processing_s);
        }
        if let (Some(obs), Some(entry)) = (
            self.observer.as_mut(),
            // One entry per frame, none once the controller is done.
            self.controller.log().get(logged),
        ) {
            obs(&frame, entry, processing_s);
        }
        if self.done() {
            self.signals.done.store(true, Ordering::Relaxed);
        } else {
            self.stats.terminal_state = self.controller.state_name();
            let servoing = self.stats.terminal_state == "servo";
            self.signals.servoing.store(servoing, Ordering::Relaxed);
        }
        match self.clock {
            // Perception takes no simulated time: its latency is modelled, or measured here
            // and counted from the frame's delivery.
            ArmClock::Lockstep => {
                let release_s = if self.settings.measured_latency {
                    self.busy_until_s = measured_release_s(now_s, processing_s, self.busy_until_s);
                    self.busy_until_s
                } else {
                    frame.capture_time_s + self.settings.modelled_latency_s
                };
                self.pending.push_back((release_s, decision));
            }
            // The latency is real: publish now. The camera's silence counts from here.
            ArmClock::RealTime => {
                let done_s = now_s + processing_s;
                self.last_frame_s = done_s;
                self.dispatch(decision, done_s);
            }
        }
        true
    }

    /// Hand a decision to the command side and the hand.
    fn dispatch(&mut self, d: Decision, now_s: f64) {
        let live = self.settings.mode == RunMode::Live;
        if d.stop {
            self.signals.brake.store(true, Ordering::Relaxed);
        } else if live {
            // A full mailbox means the command side stalled: its watchdog stops the arm.
            let _ = self.outbox.send(TimedTwist {
                base_twist: d.base_twist,
                issued_s: now_s,
            });
        }
        match d.gripper {
            Some(GripperCommand::Grasp {
                width_m,
                speed_m_s,
                force_n,
                epsilon_m,
            }) => {
                if !live {
                    tracing::info!("dry run: would grasp to {width_m:.3} m with {force_n:.0} N");
                } else if let Err(e) = self.hand.grasp(width_m, speed_m_s, force_n, epsilon_m) {
                    self.abort(
                        AbortReason::ArmFault("the hand refused the grasp".into()),
                        Some(e.to_string()),
                    );
                }
            }
            Some(GripperCommand::Open { width_m, speed_m_s }) => {
                if !live {
                    tracing::info!("dry run: would open the hand to {width_m:.3} m");
                } else if let Err(e) = self.hand.move_to(width_m, speed_m_s) {
                    self.abort(
                        AbortReason::ArmFault("the hand refused to open".into()),
                        Some(e.to_string()),
                    );
                }
            }
            None => {}
        }
    }
}
/// When a lockstep frame's decision is released with measured latency: perception starts at
/// the frame's delivery `delivered_s`, or when it finished the frame before (`busy_until_s`: one
/// perception thread; a busy runner does not take frames, see `after_cycle`), and takes
/// `processing_s` of wall time.
fn measured_release_s(delivered_s: f64, processing_s: f64, busy_until_s: f64) -> f64 {
    busy_until_s.max(delivered_s) + processing_s
}

#[cfg(test)]
mod measured_latency_tests {
    use super::measured_release_s;

    #[test]
    fn a_frame_waits_for_the_one_before_it() {
        // Delivered at 0.1 s, 80 ms of perception: released at 0.18 s.
        let first = measured_release_s(0.1, 0.08, f64::NEG_INFINITY);
        assert!((first - 0.18).abs() < 1e-12);
        // The next frame arrives at 0.133 s while perception is busy: it starts at 0.18 s.
        let second = measured_release_s(0.133, 0.02, first);
        assert!((second - 0.2).abs() < 1e-12);
        // A frame after an idle spell starts at its delivery.
        assert!((measured_release_s(0.5, 0.03, second) - 0.53).abs() < 1e-12);
    }
}
