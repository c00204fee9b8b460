//! Test fixtures shared by the integration tests.

use calibration::file::{MethodResiduals, Residuals};
use calibration::{CalibrationFile, Method};
use hal::Intrinsics;

/// A calibration file as `vsgrasp calibrate` writes it, for the sim's camera mount.
pub fn calibration_text(intrinsics: Intrinsics) -> String {
    CalibrationFile {
        ee_T_cam: sim_hal::default_ee_T_cam(),
        intrinsics,
        created: std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_700_000_000),
        method: Method::Park,
        residuals: Residuals {
            views: 15,
            corner_rms_mm: 0.4,
            translation_rms_mm: 0.3,
            translation_max_mm: 0.6,
            rotation_rms_deg: 0.05,
            rotation_max_deg: 0.1,
            chain_reprojection_rms_px: 0.2,
            view_reprojection_mean_px: 0.1,
            rotation_spread_deg: [60.0, 30.0, 20.0],
            poorly_conditioned: false,
        },
        methods: vec![MethodResiduals {
            name: Method::Tsai,
            corner_rms_mm: 0.5,
            translation_rms_mm: 0.4,
            rotation_rms_deg: 0.06,
            chain_reprojection_rms_px: 0.3,
        }],
    }
    .to_toml_string()
    .unwrap()
}
