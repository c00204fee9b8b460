//! The 1 kHz command path allocates nothing: a counting global allocator watches every tick of
//! the shaper (Cartesian and joint-velocity modes, watchdog and barriers included), and every
//! call of the runner's whole control callback (`CommandCycle::step`: mailbox, shaper, state
//! ring, peaks, stop and finish), while the 30 Hz side publishes targets through the mailbox.

use controller::command::mailbox::split;
use controller::command::{CommandShaper, Mailbox, ShaperConfig, StateRing, TimedTwist};
use controller::runner::cycle::{CommandCycle, Signals};
use hal::arm::ArmState;
use hal::{panda, Twist};
use nalgebra::{Isometry3, Vector3};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Counting is on for this thread only: the test harness's own threads may allocate
    /// meanwhile; the claim is about the thread running the command path.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn command_ticks_allocate_nothing() {
    for joint_mode in [false, true] {
        let cfg = ShaperConfig {
            joint_velocity_mode: joint_mode,
            ..ShaperConfig::default()
        };
        let mut shaper = CommandShaper::new(cfg).unwrap();
        let mut mailbox = Mailbox::new();
        let (mut tx, mut rx) = split(&mut mailbox);
        let mut arm = ArmState {
            time_s: 0.0,
            q_rad: panda::Q_READY_RAD,
            dq_rad_s: [0.0; 7],
            base_T_ee: Isometry3::translation(0.45, 0.0, 0.3),
            fault: None,
            commanded: None,
        };
        let mut sum = 0.0;
        COUNTING.set(true);
        for k in 0..6000u32 {
            let now = k as f64 * 0.001;
            // Targets for 3 s, then silence (watchdog), near the floor at the end (barrier).
            if k < 3000 && k % 33 == 0 {
                let w = (k as f64 * 0.01).sin();
                tx.send(TimedTwist {
                    base_twist: Twist::new(
                        Vector3::new(0.1 * w, -0.05, -0.1),
                        Vector3::new(0.0, 0.0, 0.3 * w),
                    ),
                    issued_s: now,
                })
                .unwrap();
            }
            if k == 4500 {
                arm.base_T_ee = Isometry3::translation(0.45, 0.0, 0.01);
            }
            let (cmd, status) = shaper.tick(now, 0.001, &arm, &mut rx);
            sum += status.base_twist.linear_m_s.norm();
            std::hint::black_box(cmd);
        }
        COUNTING.set(false);
        assert!(sum > 0.0);
        assert_eq!(
            ALLOCS.load(Ordering::SeqCst),
            0,
            "joint mode {joint_mode}: the command path allocated"
        );
    }
}

/// The runner's control callback as the arm calls it: targets, silence, a stop and the finish
/// at rest, with the robot's echo fed back (lost packets included) — no allocation.
#[test]
fn the_runners_control_callback_allocates_nothing() {
    let states = StateRing::new();
    let signals = Signals::default();
    let mut mailbox = Mailbox::new();
    let (mut tx, rx) = split(&mut mailbox);
    let shaper = CommandShaper::new(ShaperConfig::default()).unwrap();
    let mut cycle = CommandCycle::new(shaper, rx, &states, &signals);
    let mut arm = ArmState {
        time_s: 0.0,
        q_rad: panda::Q_READY_RAD,
        dq_rad_s: [0.0; 7],
        base_T_ee: panda::base_T_ee(&panda::Q_READY_RAD),
        fault: None,
        commanded: None,
    };
    let mut finished = false;
    COUNTING.set(true);
    for k in 0..6000u32 {
        let now = k as f64 * 0.001;
        if k < 3000 && k % 33 == 0 {
            let w = (k as f64 * 0.01).sin();
            let _ = tx.send(TimedTwist {
                base_twist: Twist::new(Vector3::new(0.05 * w, 0.02, -0.03), Vector3::zeros()),
                issued_s: now,
            });
        }
        if k == 4000 {
            signals.done.store(true, Ordering::Relaxed);
        }
        let step = cycle.step(&arm, if k == 0 { 0.0 } else { 0.001 }, now);
        if let hal::ArmCommand::JointVelocity(dq) = step.command {
            // Every 9th cycle the "robot" loses the packet and echoes its extrapolation.
            let applied = if k % 9 == 4 {
                arm.commanded.map_or(dq, |e| {
                    std::array::from_fn(|i| e.dq_rad_s[i] + e.ddq_rad_s2[i] * 0.001)
                })
            } else {
                dq
            };
            let prev = arm.commanded.map_or([0.0; 7], |e| e.dq_rad_s);
            arm.commanded = Some(hal::CommandEcho {
                dq_rad_s: applied,
                ddq_rad_s2: std::array::from_fn(|i| (applied[i] - prev[i]) / 0.001),
            });
            arm.dq_rad_s = applied;
            for (q, v) in arm.q_rad.iter_mut().zip(applied) {
                *q += v * 0.001;
            }
        }
        arm.time_s = now;
        if step.finished {
            finished = true;
            break;
        }
    }
    COUNTING.set(false);
    assert!(finished, "the motion never finished at rest");
    assert!(cycle.stats().cycles > 4000);
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "the control callback allocated"
    );
}
