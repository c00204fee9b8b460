//! One simulated grasp trial through the controller's runner.

use controller::command::StateRing;
use controller::machine::Ctx;
use controller::runner::{self, grasp_machine, FrameObserver, RunReport, RunSettings};
use hal::HalError;
use sim_hal::{SimRig, SimWorld};

/// Run one grasp on the simulated `world` through the [`runner`](controller::runner), the
/// perception latency modelled as `latency_s`, until the machine reaches an outcome and the arm
/// is at rest. The world's truth is there to read afterwards.
pub fn run_trial(
    world: &mut SimWorld,
    ctx: &mut Ctx,
    latency_s: f64,
    observer: Option<FrameObserver<'_>>,
) -> Result<RunReport, HalError> {
    let settings = RunSettings {
        modelled_latency_s: latency_s,
        ..RunSettings::live(ctx.cfg.shaper, ctx.cfg.trial_timeout_s)
    };
    let rig = SimRig::new(world);
    let mut machine = grasp_machine(ctx);
    runner::run(
        &mut rig.arm(),
        &mut rig.hand(),
        &mut rig.camera(),
        &mut machine,
        &settings,
        &StateRing::new(),
        observer,
    )
}
