//! `vsgrasp run` and `vsgrasp calibrate --robot` as a user meets them: without the backends
//! they say how to build them; with them, an unreachable robot or a missing camera is one clear
//! message, a non-zero exit, and no motion. The hardware cases run inside `scripts/franka_sim_peer.sh test` (franka-sim in a
//! private network namespace, no camera attached).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A valid controller config and calibration file in a fresh folder.
fn inputs(name: &str) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("vsgrasp-run-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("config.toml");
    let text = toml::to_string(&controller::config::ControllerConfig::default()).unwrap();
    std::fs::write(&config, text).unwrap();
    let calibration = dir.join("calibration.toml");
    std::fs::write(
        &calibration,
        common::calibration_text(hal::Intrinsics::d415_640x480()),
    )
    .unwrap();
    (config, calibration)
}

fn vsgrasp_run(robot: &str, config: &Path, calibration: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
        .args(["run", "--robot", robot, "--config"])
        .arg(config)
        .arg("--calibration")
        .arg(calibration)
        .args(extra)
        .stdin(std::process::Stdio::null())
        .output()
        .expect("vsgrasp runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[cfg(not(all(feature = "panda", feature = "d415")))]
#[test]
fn without_the_backends_run_says_how_to_build_them() {
    let (config, calibration) = inputs("nohw");
    let out = vsgrasp_run("172.16.0.2", &config, &calibration, &[]);
    let err = stderr(&out);
    assert!(!out.status.success());
    assert!(err.contains("--features hardware"), "{err}");
}

#[cfg(all(feature = "panda", feature = "d415"))]
mod hardware {
    use super::*;
    use hal::panda_backend::{PandaArm, PandaConfig};

    fn one_error_line(err: &str) {
        assert_eq!(err.matches("error:").count(), 1, "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }

    #[test]
    fn an_unreachable_robot_is_one_clear_message_and_a_failure() {
        let (config, calibration) = inputs("unreachable");
        // Nothing listens on port 9 of the loopback.
        let out = vsgrasp_run(
            "127.0.0.1:9",
            &config,
            &calibration,
            &["--yes", "--allow-non-realtime"],
        );
        let err = stderr(&out);
        println!("{err}");
        assert!(!out.status.success());
        assert!(err.contains("cannot use the Panda at 127.0.0.1:9"), "{err}");
        one_error_line(&err);
    }

    #[test]
    fn no_camera_is_one_clear_message_and_the_arm_does_not_move() {
        let host = std::env::var("VSGRASP_PANDA_SIM").unwrap_or_else(|_| "127.0.0.1".into());
        let q = || {
            let mut cfg = PandaConfig::new(&host);
            cfg.realtime = false;
            let arm = PandaArm::connect(&cfg).unwrap_or_else(|e| {
                panic!("{e}\n(start the simulator with scripts/franka_sim_peer.sh test)")
            });
            arm.read_state().unwrap().q_rad
        };
        let q0 = q();
        let (config, calibration) = inputs("nocamera");
        let out = vsgrasp_run(
            &host,
            &config,
            &calibration,
            &["--yes", "--allow-non-realtime"],
        );
        let err = stderr(&out);
        println!("{err}");
        assert!(!out.status.success());
        assert!(
            err.contains("cannot use the wrist camera") && err.contains("no RealSense camera"),
            "{err}"
        );
        one_error_line(&err);
        let q1 = q();
        let moved = q0
            .iter()
            .zip(&q1)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(moved < 1e-3, "{q0:?} -> {q1:?}");
    }

    /// `vsgrasp calibrate --robot` connects to the arm, then fails on the missing camera with
    /// one message, before anything moves.
    #[test]
    fn robot_calibration_without_a_camera_is_one_clear_message_and_nothing_moves() {
        let host = std::env::var("VSGRASP_PANDA_SIM").unwrap_or_else(|_| "127.0.0.1".into());
        let q = || {
            let mut cfg = PandaConfig::new(&host);
            cfg.realtime = false;
            PandaArm::connect(&cfg)
                .unwrap_or_else(|e| panic!("{e}"))
                .read_state()
                .unwrap()
                .q_rad
        };
        let q0 = q();
        let out_file =
            std::env::temp_dir().join(format!("vsgrasp-cal-{}.toml", std::process::id()));
        let out = Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
            .args([
                "calibrate",
                "--robot",
                &host,
                "--camera",
                "000000000000",
                "--out",
            ])
            .arg(&out_file)
            .args(["--yes", "--allow-non-realtime"])
            .stdin(std::process::Stdio::null())
            .output()
            .expect("vsgrasp runs");
        let err = stderr(&out);
        println!("{err}");
        assert!(!out.status.success());
        assert!(err.contains("cannot use the wrist camera"), "{err}");
        one_error_line(&err);
        assert!(!out_file.exists(), "no file may be written");
        let moved = q0
            .iter()
            .zip(&q())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(moved < 1e-3, "the arm moved {moved} rad");
    }
}
