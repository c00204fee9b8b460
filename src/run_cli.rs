//! `vsgrasp run`: one grasp on the real Panda with the wrist D415, through the same controller
//! as `vsgrasp sim`, in real time ([`controller::realtime`]). Nothing moves before the plan has been
//! printed and the user has typed the confirmation (or passed `--yes`); `--dry-run` moves
//! nothing at all. Needs the `hardware` feature; other builds say how to get it.

use crate::sim_cli::SynthesizerArgs;
use controller::command::ShaperConfig;
use nalgebra::Isometry3;
use std::io::{BufRead, Write};
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// FCI address of the Panda's control box (host name or IP, optionally `:port`).
    #[arg(long, value_name = "HOST")]
    pub robot: String,
    /// Serial number of the wrist D415 (needed only when several RealSense cameras are attached).
    #[arg(long, value_name = "SERIAL")]
    pub camera: Option<String>,
    /// Controller configuration (TOML): limits, workspace box, table height, gains.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Hand-eye calibration (from `vsgrasp calibrate --robot`): the camera mount ee_T_cam.
    #[arg(long, value_name = "FILE")]
    pub calibration: PathBuf,
    /// Stream perception and planned velocities without commanding the arm or the hand.
    #[arg(long)]
    pub dry_run: bool,
    /// Start moving without asking for the typed confirmation.
    #[arg(long)]
    pub yes: bool,
    #[command(flatten)]
    pub synthesizer: SynthesizerArgs,
    /// Payload beyond the Franka Hand: the camera and its mount (kg).
    #[arg(long, default_value_t = 0.0)]
    pub load_mass_kg: f64,
    /// Its centre of mass in the flange frame (m).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.0, 0.0], allow_negative_numbers = true)]
    pub load_com_m: Vec<f64>,
    /// No camera frame for this long stops the arm (s).
    #[arg(long, default_value_t = 0.5)]
    pub camera_timeout_s: f64,
    /// Do not require a PREEMPT_RT kernel and realtime priority. For simulators only: on the
    /// real arm late control cycles end the motion with a communication reflex.
    #[arg(long)]
    pub allow_non_realtime: bool,
    /// Write the per-frame log (state, object depth, feature error, matches, twist) as JSON.
    #[arg(long)]
    pub log: Option<PathBuf>,
}

/// What the plan shows before anything moves.
pub struct Plan<'a> {
    pub host: &'a str,
    pub fci_protocol: u16,
    pub camera_serial: &'a str,
    pub calibration: &'a std::path::Path,
    pub ee_T_cam: &'a Isometry3<f64>,
    pub tcp_m: [f64; 3],
    pub shaper: &'a ShaperConfig,
    pub table_height_m: f64,
    pub timeout_s: f64,
    pub load_mass_kg: f64,
    pub dry_run: bool,
}

impl Plan<'_> {
    pub fn text(&self) -> String {
        let t = self.ee_T_cam.translation.vector * 1000.0;
        let (r, p, y) = self.ee_T_cam.rotation.euler_angles();
        let s = self.shaper;
        let w = &s.workspace;
        format!(
            "vsgrasp run{dry}\n\
             robot      {host} (FCI protocol v{proto}), TCP now at [{:.3}, {:.3}, {:.3}] m\n\
             camera     D415 {serial}\n\
             mount      ee_T_cam from {cal}: [{:.1}, {:.1}, {:.1}] mm, rpy [{:.2}, {:.2}, {:.2}]°\n\
             limits     {:.2} m/s, {:.1} m/s², {:.0} m/s³; {:.2} rad/s, {:.1} rad/s²; joints at {:.0}% \
             of the {} acceleration/jerk table\n\
             workspace  x [{:.2}, {:.2}] y [{:.2}, {:.2}] z [{:.2}, {:.2}] m, floor {:.3} m, \
             table at {:.3} m\n\
             stops      no target for {:.0} ms or no frame ⇒ smooth stop; whole grasp within {:.0} s\n\
             payload    {:.3} kg beyond the hand\n",
            self.tcp_m[0],
            self.tcp_m[1],
            self.tcp_m[2],
            t.x,
            t.y,
            t.z,
            r.to_degrees(),
            p.to_degrees(),
            y.to_degrees(),
            s.linear_vel_max_m_s,
            s.linear_acc_max_m_s2,
            s.linear_jerk_max_m_s3,
            s.angular_vel_max_rad_s,
            s.angular_acc_max_rad_s2,
            s.joint_limit_fraction * 100.0,
            match s.joint_stream_limits {
                controller::command::JointStreamLimits::Panda => "Panda's",
                controller::command::JointStreamLimits::Fci10 => "FCI v10",
            },
            w.min_m[0],
            w.max_m[0],
            w.min_m[1],
            w.max_m[1],
            w.min_m[2],
            w.max_m[2],
            w.floor_z_m,
            self.table_height_m,
            s.watchdog_timeout_s * 1000.0,
            self.timeout_s,
            self.load_mass_kg,
            dry = if self.dry_run {
                " --dry-run: perception and planning only, the arm and hand stay still"
            } else {
                ""
            },
            host = self.host,
            proto = self.fci_protocol,
            serial = self.camera_serial,
            cal = self.calibration.display(),
        )
    }
}

/// The word the user must type before the arm moves.
pub const CONFIRM_WORD: &str = "move";

/// Remind the user of the stop button and wait for the typed confirmation. End of input or any
/// other answer is a refusal.
pub fn confirm(input: &mut dyn BufRead, out: &mut dyn Write) -> bool {
    let _ = write!(
        out,
        "Hold the external stop button in your hand now; press it if the arm does anything \
         unexpected.\nType '{CONFIRM_WORD}' and Enter to start (anything else cancels): "
    );
    let _ = out.flush();
    let mut answer = String::new();
    matches!(input.read_line(&mut answer), Ok(n) if n > 0) && answer.trim() == CONFIRM_WORD
}

pub fn run(args: &RunArgs) -> Result<(), String> {
    #[cfg(all(feature = "panda", feature = "d415"))]
    {
        hardware::run(args)
    }
    #[cfg(not(all(feature = "panda", feature = "d415")))]
    {
        let _ = args;
        Err(
            "this build has no real backends, so `vsgrasp run` cannot reach the robot. \
             Rebuild with them: `cargo build --release --features hardware` (the D415 backend \
             needs librealsense2; without a system package run \
             `eval \"$(scripts/realsense_peer.sh env)\"` first), see README \"Running on the \
             real Panda\""
                .into(),
        )
    }
}

#[cfg(all(feature = "panda", feature = "d415"))]
mod hardware {
    use super::{confirm, Plan, RunArgs};
    use controller::command::{JointStreamLimits, StateRing};
    use controller::config::ControllerConfig;
    use controller::machine::{Ctx, Outcome};
    use controller::realtime::{frame_line, preflight};
    use controller::runner::grasp_machine;
    use controller::runner::{self, RunMode, RunSettings};
    use hal::d415_backend::D415Camera;
    use hal::panda_backend::{PandaArm, PandaConfig, PandaHand};
    use perception::features::make_detector;

    pub fn run(args: &RunArgs) -> Result<(), String> {
        let cfg = ControllerConfig::load(&args.config).map_err(|e| e.to_string())?;
        if !cfg.shaper.joint_velocity_mode {
            return Err(format!(
                "{}: shaper.joint_velocity_mode must be true on the Panda (the backend commands \
                 joint velocities)",
                args.config.display()
            ));
        }
        let com: [f64; 3] = args.load_com_m.as_slice().try_into().map_err(|_| {
            "--load-com-m takes three comma-separated numbers (m), e.g. 0,0.03,0.05".to_string()
        })?;
        if !(args.load_mass_kg.is_finite() && (0.0..=1.0).contains(&args.load_mass_kg)) {
            return Err(
                "--load-mass-kg must be in [0, 1] (a D415 and its mount weigh ~0.15)".into(),
            );
        }
        if !(args.camera_timeout_s > 0.0 && args.camera_timeout_s <= 2.0) {
            return Err("--camera-timeout-s must be in (0, 2]".into());
        }
        let calibration = calibration::CalibrationFile::load(&args.calibration)
            .map_err(|e| format!("{e} (check --calibration)"))?;
        let synthesizer = args.synthesizer.build(&cfg)?;
        let detector =
            make_detector(&cfg.approach.extraction.detector).map_err(|e| e.to_string())?;

        let mut arm_cfg = PandaConfig::new(&args.robot);
        arm_cfg.realtime = !args.allow_non_realtime;
        arm_cfg.load_mass_kg = args.load_mass_kg;
        arm_cfg.load_com_flange_m = com;
        let mut arm = PandaArm::connect(&arm_cfg)
            .map_err(|e| format!("cannot use the Panda at {}: {e}", args.robot))?;
        let start = arm.read_state().map_err(|e| e.to_string())?;
        preflight(&start, &cfg.shaper)?;
        // Shape inside the joint table the connected robot checks the stream with.
        let mut cfg = cfg;
        let robot_limits = JointStreamLimits::for_protocol(arm.protocol_version());
        if robot_limits == JointStreamLimits::Fci10 {
            cfg.shaper.joint_stream_limits = robot_limits;
        }
        let mut hand = PandaHand::connect(&args.robot)
            .map_err(|e| format!("cannot use the Franka Hand at {}: {e}", args.robot))?;
        let mut camera = D415Camera::open(args.camera.as_deref())
            .map_err(|e| format!("cannot use the wrist camera: {e}"))?;

        let p = start.base_T_ee.translation.vector;
        let plan = Plan {
            host: &args.robot,
            fci_protocol: arm.protocol_version(),
            camera_serial: camera.serial(),
            calibration: &args.calibration,
            ee_T_cam: &calibration.ee_T_cam,
            tcp_m: [p.x, p.y, p.z],
            shaper: &cfg.shaper,
            table_height_m: cfg.table_height_m,
            timeout_s: cfg.trial_timeout_s,
            load_mass_kg: args.load_mass_kg,
            dry_run: args.dry_run,
        };
        print!("{}", plan.text());
        let device = hal::RgbdCamera::intrinsics(&camera);
        if device != calibration.intrinsics {
            println!(
                "note       the camera's intrinsics differ from the calibration's (the controller \
                 uses the camera's): {device:?} vs {:?}",
                calibration.intrinsics
            );
        }
        if !args.dry_run && !args.yes {
            let stdin = std::io::stdin();
            if !confirm(&mut stdin.lock(), &mut std::io::stdout()) {
                return Err("not confirmed; nothing moved".into());
            }
        }
        let settings = RunSettings {
            mode: if args.dry_run {
                RunMode::DryRun
            } else {
                RunMode::Live
            },
            shaper: cfg.shaper,
            timeout_s: cfg.trial_timeout_s,
            camera_timeout_s: args.camera_timeout_s,
            modelled_latency_s: 0.0,
            measured_latency: false,
        };
        let mut ctx = Ctx {
            cfg,
            ee_T_cam: calibration.ee_T_cam,
            synthesizer,
            detector,
            log: Vec::new(),
            grasps_commanded: 0,
        };
        let states = StateRing::new();
        let report = {
            let mut machine = grasp_machine(&mut ctx);
            runner::run(
                &mut arm,
                &mut hand,
                &mut camera,
                &mut machine,
                &settings,
                &states,
                Some(&mut |_, entry, processing_s| println!("{}", frame_line(entry, processing_s))),
            )
            .map_err(|e| e.to_string())?
        };
        if let Some(path) = &args.log {
            let text = serde_json::to_string_pretty(&ctx.log).map_err(|e| e.to_string())?;
            std::fs::write(path, text)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        }
        let slowest_ms = report.frame_times.map_or(0.0, |t| t.max_ms);
        if slowest_ms > settings.shaper.watchdog_timeout_s * 1000.0 {
            println!(
                "note: a frame took {slowest_ms:.0} ms in the controller, longer than the {:.0} ms \
                 watchdog, so the arm braked between frames ({} cycles, {} of them servoing); \
                 raise shaper.watchdog_timeout_s or use a faster machine",
                settings.shaper.watchdog_timeout_s * 1000.0,
                report.watchdog_cycles,
                report.watchdog_cycles_servoing
            );
        }
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?
        );
        match (&report.outcome, &report.stop_cause) {
            (_, Some(cause)) => Err(format!("the run stopped early: {cause}")),
            (Outcome::Grasped, None) => Ok(()),
            (_, None) if args.dry_run => Ok(()),
            (o, None) => Err(format!("no grasp: {o:?}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: RunArgs,
    }

    fn parse(argv: &[&str]) -> Result<RunArgs, String> {
        Cli::try_parse_from(std::iter::once("run").chain(argv.iter().copied()))
            .map(|c| c.args)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn robot_config_and_calibration_are_required() {
        assert!(parse(&["--config", "c.toml", "--calibration", "k.toml"]).is_err());
        assert!(parse(&["--robot", "h", "--calibration", "k.toml"]).is_err());
        assert!(parse(&["--robot", "h", "--config", "c.toml"]).is_err());
        let a = parse(&[
            "--robot",
            "172.16.0.2",
            "--config",
            "c.toml",
            "--calibration",
            "k.toml",
            "--dry-run",
        ])
        .unwrap();
        assert!(a.dry_run && !a.yes && a.camera.is_none());
    }

    #[cfg(not(all(feature = "panda", feature = "d415")))]
    #[test]
    fn without_the_backends_it_says_how_to_build_them() {
        let a = parse(&["--robot", "h", "--config", "c", "--calibration", "k"]).unwrap();
        let e = run(&a).unwrap_err();
        assert!(e.contains("--features hardware"), "{e}");
    }

    #[test]
    fn only_the_exact_word_confirms() {
        let ask = |typed: &str| {
            let mut out = Vec::new();
            let ok = confirm(&mut typed.as_bytes(), &mut out);
            let prompt = String::from_utf8(out).unwrap();
            assert!(prompt.contains("stop button") && prompt.contains(CONFIRM_WORD));
            ok
        };
        assert!(ask("move\n"));
        assert!(ask("  move  \n"));
        assert!(!ask(""), "end of input refuses");
        assert!(!ask("\n"));
        assert!(!ask("y\n"));
        assert!(!ask("moved\n"));
    }

    #[test]
    fn the_plan_shows_mount_limits_and_workspace() {
        let shaper = ShaperConfig::default();
        let ee_T_cam = sim_hal::default_ee_T_cam();
        let plan = Plan {
            host: "172.16.0.2",
            fci_protocol: 5,
            camera_serial: "012345678901",
            calibration: std::path::Path::new("cal.toml"),
            ee_T_cam: &ee_T_cam,
            tcp_m: [0.3, 0.0, 0.5],
            shaper: &shaper,
            table_height_m: 0.0,
            timeout_s: 30.0,
            load_mass_kg: 0.15,
            dry_run: false,
        }
        .text();
        let t = ee_T_cam.translation.vector * 1000.0;
        for part in [
            "172.16.0.2".to_string(),
            "v5".into(),
            "012345678901".into(),
            format!("[{:.1}, {:.1}, {:.1}] mm", t.x, t.y, t.z),
            format!("{:.2} m/s", shaper.linear_vel_max_m_s),
            format!(
                "x [{:.2}, {:.2}]",
                shaper.workspace.min_m[0], shaper.workspace.max_m[0]
            ),
            format!("floor {:.3} m", shaper.workspace.floor_z_m),
            "0.150 kg".into(),
        ] {
            assert!(plan.contains(&part), "{part} missing:\n{plan}");
        }
        assert!(!plan.contains("dry-run"));
    }
}
