//! Any bytes as a calibration file: never a panic; what is accepted is a finite wrist mount
//! with a proper rotation.
#![no_main]

use calibration::file::MAX_MOUNT_OFFSET_M;
use calibration::CalibrationFile;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(f) = CalibrationFile::parse(&text, Path::new("fuzz.toml")) {
        let t = f.ee_T_cam.translation.vector;
        assert!(t.iter().all(|x| x.is_finite()) && t.norm() <= MAX_MOUNT_OFFSET_M);
        let r = f.ee_T_cam.rotation.to_rotation_matrix().into_inner();
        assert!(
            r.determinant() > 0.0
                && (r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-6
        );
    }
});
