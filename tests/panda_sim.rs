//! The Panda backend against franka-sim, an independent FCI server with MuJoCo physics and the
//! Panda's limit tables (`protocol_version=5`), with motion-limit enforcement on: any command
//! that breaks an FCI position/velocity/acceleration/jerk limit aborts the motion as on the
//! real robot. Run through `scripts/franka_sim_peer.sh test`, which starts the server in a
//! private network namespace; the address comes from `VSGRASP_PANDA_SIM` (default 127.0.0.1).
#![cfg(feature = "panda")]

use controller::command::mailbox::{split, Receiver};
use controller::command::{
    CommandShaper, JointStreamLimits, Mailbox, ShaperConfig, StateRing, TimedTwist,
};
use controller::runner::cycle::{CommandCycle, CommandStats, Signals};
use hal::arm::{ArmCommand, ArmFault, ControlStep, DOF};
use hal::panda_backend::{PandaArm, PandaConfig, PandaHand};
use hal::{panda, Arm, Gripper, HalError, Twist};
use nalgebra::{SVector, Vector3};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Counts allocations made on threads that opted in (the thread running the control loop).
struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNT_HERE: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNT_HERE.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The default shaper inside the limits franka-sim judges a velocity stream by (libfranka
/// ≥ 0.10's, whatever the protocol).
fn franka_sim_shaper() -> ShaperConfig {
    ShaperConfig {
        joint_stream_limits: JointStreamLimits::Fci10,
        ..ShaperConfig::default()
    }
}

fn host() -> String {
    std::env::var("VSGRASP_PANDA_SIM").unwrap_or_else(|_| "127.0.0.1".to_string())
}

fn connect() -> PandaArm {
    let mut cfg = PandaConfig::new(&host());
    cfg.realtime = false;
    match PandaArm::connect(&cfg) {
        Ok(a) => a,
        Err(e) => panic!(
            "{e}\n(start the simulator with scripts/franka_sim_peer.sh test, which runs this test)"
        ),
    }
}

/// What a shaped motion did: the command side's figures, and the TCP displacement its joint
/// velocities integrate to (J(q)·dq over the robot's periods, base frame).
#[derive(Debug)]
struct Shaped {
    stats: CommandStats,
    commanded_displacement_m: Vector3<f64>,
    last_dq_rad_s: [f64; DOF],
}

/// The runner's command side on the arm, until `signals.done` is raised and the arm is at rest.
fn run_shaped(
    arm: &mut PandaArm,
    shaper: CommandShaper,
    inbox: Receiver<'_>,
    epoch: Instant,
    signals: &Signals,
) -> Result<Shaped, HalError> {
    let states = StateRing::new();
    let mut cycle = CommandCycle::new(shaper, inbox, &states, signals);
    let mut moved = SVector::<f64, 6>::zeros();
    let mut last_dq_rad_s = [0.0; DOF];
    arm.run(&mut |state, period_s| {
        let step = cycle.step(state, period_s, epoch.elapsed().as_secs_f64());
        if let ArmCommand::JointVelocity(dq) = step.command {
            moved += panda::geometric_jacobian(&state.q_rad) * SVector::from(dq) * period_s;
            last_dq_rad_s = dq;
        }
        step
    })?;
    Ok(Shaped {
        stats: cycle.stats(),
        commanded_displacement_m: moved.fixed_rows::<3>(0).into_owned(),
        last_dq_rad_s,
    })
}

/// The 30 Hz side publishes twists through the mailbox while the 1 kHz FCI callback shapes them:
/// rest, a deliberate velocity step along +x, a step to -z, then silence (watchdog) and a stop.
#[test]
fn shaped_twists_move_the_arm_continuously_and_the_watchdog_stops_it() {
    let mut arm = connect();
    println!(
        "franka-sim: server version {}, FCI protocol v{}",
        arm.server_version(),
        arm.protocol_version()
    );
    let start = arm.read_state().expect("read state");
    assert!(start.q_rad.iter().all(|q| q.is_finite()));
    let shaper = CommandShaper::new(franka_sim_shaper()).unwrap();
    let share = shaper.config().joint_limit_fraction;
    let mut mailbox = Mailbox::new();
    let (mut tx, rx) = split(&mut mailbox);
    let signals = Signals::default();
    let epoch = Instant::now();
    // (until_s, twist): the twist is published every 33 ms until `until_s`.
    let schedule = [
        (0.3, Vector3::zeros()),
        (1.3, Vector3::new(0.05, 0.0, 0.0)),
        (1.9, Vector3::new(0.0, 0.0, -0.05)),
    ];
    let silence_until_s = 2.9;
    let report = std::thread::scope(|s| {
        s.spawn(|| {
            let mut next = 0.0;
            loop {
                let now = epoch.elapsed().as_secs_f64();
                let Some(&(_, v)) = schedule.iter().find(|(until, _)| now < *until) else {
                    break;
                };
                if tx
                    .send(TimedTwist {
                        base_twist: Twist::new(v, Vector3::zeros()),
                        issued_s: now,
                    })
                    .is_err()
                {
                    break; // the control loop has ended; the result says why
                }
                next += 1.0 / 30.0;
                std::thread::sleep(Duration::from_secs_f64((next - now).max(0.0)));
            }
            std::thread::sleep(Duration::from_secs_f64(
                (silence_until_s - epoch.elapsed().as_secs_f64()).max(0.0),
            ));
            signals.done.store(true, Ordering::SeqCst);
        });
        run_shaped(&mut arm, shaper, rx, epoch, &signals)
    });
    let report = report.unwrap_or_else(|e| panic!("motion aborted: {e}"));
    let end = arm.read_state().expect("read state after motion");
    let moved = end.base_T_ee.translation.vector - start.base_T_ee.translation.vector;
    println!("report {report:?}\nTCP moved {moved:?} m");
    // ~2.9 s of targets and silence plus the brake; a cycle spans 2 ms or more when the loaded
    // simulator is late, so only a floor well below 2900 is safe.
    assert!(report.stats.cycles > 1000, "{} cycles", report.stats.cycles);
    // The TCP went where the shaped commands said (the simulator's joint servo lags a little)...
    let commanded = report.commanded_displacement_m;
    assert!(
        (moved - commanded).norm() < 0.005 + 0.15 * commanded.norm(),
        "moved {moved:?}, commanded {commanded:?}"
    );
    // ...and that is the schedule: ~1 s at 0.05 m/s along x, ~0.6 s at 0.05 m/s down (less the
    // filtered edges and any late cycles on a loaded machine).
    assert!((0.025..0.055).contains(&commanded.x), "{commanded:?}");
    assert!((-0.033..-0.015).contains(&commanded.z), "{commanded:?}");
    assert!(commanded.y.abs() < 1e-3, "{commanded:?}");
    // The watchdog braked during the ~1 s of silence and the arm is at rest.
    assert!(
        report.stats.watchdog_cycles > 300,
        "{}",
        report.stats.watchdog_cycles
    );
    assert_eq!(report.last_dq_rad_s, [0.0; DOF]);
    let dq_max = end.dq_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(dq_max < 0.01, "arm still moving: {:?}", end.dq_rad_s);
    // Continuity: even through the step, no joint was asked to accelerate or jerk beyond the
    // shaper's share of its limit (half by default), judged against what the robot applied.
    let peaks = &report.stats.joints;
    let acc = peaks.acceleration.iter().fold(0.0f64, |m, v| m.max(*v));
    let jerk = peaks.jerk.iter().fold(0.0f64, |m, v| m.max(*v));
    println!("peak joint acceleration {acc:.3}, jerk {jerk:.3} of the stream limits");
    assert!(acc <= share + 1e-6 && jerk <= share + 1e-6, "{peaks:?}");
    assert!(acc > 0.1 * share, "the step never drove the limiter");
}

/// A velocity jump straight to the robot (bypassing the shaper) is refused by the robot's
/// limit check: the motion ends with the fault in words, and only an explicit recovery clears it.
#[test]
fn an_unshaped_jump_ends_the_motion_with_the_fault_in_words_until_recovered() {
    let mut arm = connect();
    let mut cycles = 0;
    let err = arm
        .run(&mut |_, _| {
            cycles += 1;
            let mut dq = [0.0; DOF];
            if cycles > 10 {
                dq[0] = 0.5;
            }
            ControlStep {
                command: ArmCommand::JointVelocity(dq),
                finished: cycles > 200,
            }
        })
        .expect_err("a 0.5 rad/s jump must break the acceleration limit");
    println!("{err}");
    match &err {
        HalError::ArmStopped { fault, detail } => {
            assert_eq!(*fault, ArmFault::MotionLimit);
            assert!(detail.contains("recover()"), "{detail}");
        }
        other => panic!("expected ArmStopped, got {other:?}"),
    }
    assert_eq!(arm.fault(), Some(ArmFault::MotionLimit));
    let rest = ControlStep {
        command: ArmCommand::JointVelocity([0.0; DOF]),
        finished: true,
    };
    let refused = arm.run(&mut |_, _| rest);
    assert!(matches!(refused, Err(HalError::ArmStopped { .. })));
    arm.recover().expect("automatic error recovery");
    assert_eq!(arm.fault(), None);
    arm.run(&mut |_, _| rest)
        .expect("a zero motion after recovery");
}

fn wait_still(hand: &PandaHand) {
    let t0 = Instant::now();
    while hand.state().is_moving {
        assert!(t0.elapsed() < Duration::from_secs(15), "hand still moving");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Franka Hand over the gripper protocol: commands return at once, width and holding read back.
#[test]
fn hand_moves_and_grasps_without_blocking() {
    let mut hand = PandaHand::connect(&host()).unwrap_or_else(|e| panic!("{e}"));
    println!("hand: gripper protocol {}", hand.server_version());
    let t0 = Instant::now();
    hand.home().unwrap();
    assert!(t0.elapsed() < Duration::from_millis(50), "home() blocked");
    wait_still(&hand);
    assert!(hand.take_error().is_none());
    hand.move_to(0.06, 0.1).unwrap();
    assert!(hand.state().is_moving);
    assert!(matches!(
        hand.move_to(0.02, 0.1),
        Err(HalError::InvalidRequest { .. })
    ));
    wait_still(&hand);
    std::thread::sleep(Duration::from_millis(50));
    let s = hand.state();
    assert!((s.width_m - 0.06).abs() < 0.003, "{s:?}");
    // The runner puts a 30 mm object between the fingers.
    hand.grasp(0.03, 0.05, 20.0, 0.005).unwrap();
    wait_still(&hand);
    std::thread::sleep(Duration::from_millis(50));
    assert!(hand.take_error().is_none());
    let s = hand.state();
    assert!(s.is_grasped, "{s:?}");
    assert!((s.width_m - 0.03).abs() < 0.005, "{s:?}");
    assert!(matches!(
        hand.move_to(0.5, 0.1),
        Err(HalError::InvalidRequest { .. })
    ));
}

/// Allocations on the control thread over a shaped motion of `hold_s` (watchdog braking at rest
/// until the stop), and its cycle count.
fn allocations_over_motion(arm: &mut PandaArm, hold_s: f64) -> (usize, u64) {
    let shaper = CommandShaper::new(franka_sim_shaper()).unwrap();
    let mut mailbox = Mailbox::new();
    let (mut tx, rx) = split(&mut mailbox);
    let signals = Signals::default();
    let epoch = Instant::now();
    tx.send(TimedTwist {
        base_twist: Twist::new(Vector3::new(0.02, 0.0, 0.0), Vector3::zeros()),
        issued_s: 0.0,
    })
    .unwrap();
    let report = std::thread::scope(|s| {
        s.spawn(|| {
            std::thread::sleep(Duration::from_secs_f64(hold_s));
            signals.done.store(true, Ordering::SeqCst);
        });
        let before = ALLOCS.load(Ordering::SeqCst);
        COUNT_HERE.with(|c| c.set(true));
        let r = run_shaped(arm, shaper, rx, epoch, &signals);
        COUNT_HERE.with(|c| c.set(false));
        r.map(|r| (ALLOCS.load(Ordering::SeqCst) - before, r.stats.cycles))
    });
    report.unwrap_or_else(|e| panic!("motion aborted: {e}"))
}

/// The 1 kHz path (franka-rs's loop and the runner's whole command cycle) allocates nothing per cycle: a
/// motion three times as long makes no more allocations (only start-up and teardown do).
#[test]
fn the_control_loop_allocates_nothing_per_cycle() {
    let mut arm = connect();
    let (short_allocs, short_cycles) = allocations_over_motion(&mut arm, 0.5);
    let (long_allocs, long_cycles) = allocations_over_motion(&mut arm, 1.5);
    println!(
        "allocations: {short_allocs} over {short_cycles} cycles, {long_allocs} over {long_cycles}"
    );
    assert!(
        long_cycles > 2 * short_cycles,
        "{short_cycles} vs {long_cycles}"
    );
    assert_eq!(
        long_allocs, short_allocs,
        "allocations grew with the cycle count"
    );
}
