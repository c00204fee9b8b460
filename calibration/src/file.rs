//! The calibration file (TOML): `ee_T_cam`, the intrinsics it was computed with, when, by which
//! method, and its residuals. The controller loads it with [`CalibrationFile::load`], which
//! refuses anything it cannot trust with a message naming the field and the fix: missing or
//! unknown fields, non-finite numbers, a rotation that is not a rotation, a translation that is
//! clearly not in metres, impossible intrinsics.
//!
//! ```toml
//! format_version = 1
//! created_utc = "2025-01-01T12:00:00Z"
//! method = "refined"
//!
//! [ee_T_cam]
//! translation_m = [0.045, 0.0, -0.085]
//! rotation_matrix = [[0.906, 0.0, -0.423], [0.0, 1.0, 0.0], [0.423, 0.0, 0.906]]
//!
//! [intrinsics]
//! width_px = 640
//! # ... height_px, fx_px, fy_px, cx_px, cy_px
//!
//! [residuals]
//! # ... views, corner_rms_mm, rotation_spread_deg, ...
//!
//! [[methods]]
//! # one table per method: name and its residuals
//! ```

use crate::handeye::{self, Method};
use crate::solve::Calibration;
use crate::CalibrationError;
use nalgebra::{Isometry3, Matrix3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// The only format this code reads and writes.
pub const FORMAT_VERSION: u32 = 1;
/// A wrist camera sits within this distance of the TCP; more means the file is not in metres.
pub const MAX_MOUNT_OFFSET_M: f64 = 0.5;
/// Largest relative focal-length difference between a calibration's camera and the one in use
/// (units of one camera vary by ~1 %; another mode or model by far more).
pub const CAMERA_MATCH_TOLERANCE: f64 = 0.03;
/// Largest |RᵀR − I| accepted in `rotation_matrix` (hand-typed matrices with 6 decimals pass).
pub const ROTATION_TOLERANCE: f64 = 1e-5;

/// A loaded, checked calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationFile {
    /// Pose of the camera's optical frame (x right, y down, z forward) in the TCP frame.
    pub ee_T_cam: Isometry3<f64>,
    /// The colour intrinsics the calibration was computed with.
    pub intrinsics: hal::Intrinsics,
    pub created: SystemTime,
    pub method: Method,
    pub residuals: Residuals,
    /// Every method's residuals, for the record.
    pub methods: Vec<MethodResiduals>,
}

/// Quality figures of the chosen answer and the pose set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Residuals {
    pub views: usize,
    pub corner_rms_mm: f64,
    pub translation_rms_mm: f64,
    pub translation_max_mm: f64,
    pub rotation_rms_deg: f64,
    pub rotation_max_deg: f64,
    pub chain_reprojection_rms_px: f64,
    pub view_reprojection_mean_px: f64,
    pub rotation_spread_deg: [f64; 3],
    pub poorly_conditioned: bool,
}

/// One method's residuals.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodResiduals {
    pub name: Method,
    pub corner_rms_mm: f64,
    pub translation_rms_mm: f64,
    pub rotation_rms_deg: f64,
    pub chain_reprojection_rms_px: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPose {
    translation_m: [f64; 3],
    rotation_matrix: [[f64; 3]; 3],
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIntrinsics {
    width_px: u32,
    height_px: u32,
    fx_px: f64,
    fy_px: f64,
    cx_px: f64,
    cy_px: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    format_version: u32,
    created_utc: String,
    method: Method,
    ee_T_cam: RawPose,
    intrinsics: RawIntrinsics,
    residuals: Residuals,
    methods: Vec<MethodResiduals>,
}

const HEADER: &str = "# vsgrasp hand-eye calibration (written by `vsgrasp calibrate`).
# ee_T_cam: pose of the camera's optical frame (x right, y down, z forward) in the
# end-effector (TCP) frame. Lengths in metres (_m) or millimetres (_mm), angles in degrees.
";

impl CalibrationFile {
    /// The file contents for a solved calibration.
    pub fn from_calibration(
        calibration: &Calibration,
        intrinsics: hal::Intrinsics,
        created: SystemTime,
    ) -> Self {
        let c = &calibration.chosen.consistency;
        let sp = &calibration.rotation_spread;
        Self {
            ee_T_cam: calibration.ee_T_cam,
            intrinsics,
            created,
            method: calibration.method,
            residuals: Residuals {
                views: calibration.views,
                corner_rms_mm: c.corner_rms_mm,
                translation_rms_mm: c.translation_rms_mm,
                translation_max_mm: c.translation_max_mm,
                rotation_rms_deg: c.rotation_rms_deg,
                rotation_max_deg: c.rotation_max_deg,
                chain_reprojection_rms_px: calibration.chosen.reprojection_rms_px,
                view_reprojection_mean_px: calibration.view_reprojection_mean_px,
                rotation_spread_deg: sp.principal_deg,
                poorly_conditioned: sp.poorly_conditioned,
            },
            methods: calibration
                .methods
                .iter()
                .map(|m| MethodResiduals {
                    name: m.method,
                    corner_rms_mm: m.consistency.corner_rms_mm,
                    translation_rms_mm: m.consistency.translation_rms_mm,
                    rotation_rms_deg: m.consistency.rotation_rms_deg,
                    chain_reprojection_rms_px: m.reprojection_rms_px,
                })
                .collect(),
        }
    }

    /// TOML text of the file.
    pub fn to_toml_string(&self) -> Result<String, CalibrationError> {
        let r = self.ee_T_cam.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = self.ee_T_cam.translation.vector;
        let i = &self.intrinsics;
        let raw = RawFile {
            format_version: FORMAT_VERSION,
            created_utc: humantime::format_rfc3339_seconds(self.created).to_string(),
            method: self.method,
            ee_T_cam: RawPose {
                translation_m: [t.x, t.y, t.z],
                rotation_matrix: [
                    [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                    [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                    [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
                ],
            },
            intrinsics: RawIntrinsics {
                width_px: i.width_px,
                height_px: i.height_px,
                fx_px: i.fx_px,
                fy_px: i.fy_px,
                cx_px: i.cx_px,
                cy_px: i.cy_px,
            },
            residuals: self.residuals,
            methods: self.methods.clone(),
        };
        let body = toml::to_string(&raw).map_err(|e| CalibrationError::File {
            path: PathBuf::from("<calibration>"),
            detail: format!("cannot write TOML: {e}"),
        })?;
        Ok(format!("{HEADER}{body}"))
    }

    /// Write the file (after checking it would load back).
    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let text = self.to_toml_string()?;
        Self::parse(&text, path)?;
        std::fs::write(path, text).map_err(|e| CalibrationError::Io {
            path: path.to_path_buf(),
            detail: format!("cannot write the calibration file: {e}"),
        })
    }

    /// Read and check a calibration file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, CalibrationError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| CalibrationError::Io {
            path: path.to_path_buf(),
            detail: format!(
                "cannot read the calibration file ({e}); run `vsgrasp calibrate` to create it"
            ),
        })?;
        Self::parse(&text, path)
    }

    /// Refuse a calibration made for another camera mode than the one in use: the mount it
    /// holds was solved with its own intrinsics. `path` only names the file in messages.
    pub fn check_camera(
        &self,
        camera: &hal::Intrinsics,
        path: &Path,
    ) -> Result<(), CalibrationError> {
        let c = &self.intrinsics;
        let same_size = c.width_px == camera.width_px && c.height_px == camera.height_px;
        let near = |a: f64, b: f64| (a - b).abs() <= CAMERA_MATCH_TOLERANCE * b.abs();
        if same_size && near(c.fx_px, camera.fx_px) && near(c.fy_px, camera.fy_px) {
            return Ok(());
        }
        Err(CalibrationError::File {
            path: path.to_path_buf(),
            detail: format!(
                "made with {}x{} intrinsics (fx {:.1}, fy {:.1} px) but the camera delivers {}x{}                  (fx {:.1}, fy {:.1} px): another camera or stream mode; recalibrate with                  `vsgrasp calibrate` in the mode the controller uses",
                c.width_px,
                c.height_px,
                c.fx_px,
                c.fy_px,
                camera.width_px,
                camera.height_px,
                camera.fx_px,
                camera.fy_px
            ),
        })
    }

    /// Check TOML text; `path` only names the file in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CalibrationError> {
        let fail = |detail: String| CalibrationError::File {
            path: path.to_path_buf(),
            detail,
        };
        let raw: RawFile = toml::from_str(text).map_err(|e| {
            fail(format!(
                "malformed calibration file: {}",
                e.to_string().trim()
            ))
        })?;
        if raw.format_version != FORMAT_VERSION {
            return Err(fail(format!(
                "format_version = {} is not supported (this build reads {FORMAT_VERSION}); \
                 recalibrate with this build",
                raw.format_version
            )));
        }
        let created = humantime::parse_rfc3339(&raw.created_utc).map_err(|e| {
            fail(format!(
                "created_utc = \"{}\" is not an RFC 3339 UTC time like \"2025-01-01T12:00:00Z\" ({e})",
                raw.created_utc
            ))
        })?;
        let ee_T_cam = check_pose(&raw.ee_T_cam).map_err(fail)?;
        let intrinsics = check_intrinsics(&raw.intrinsics).map_err(fail)?;
        check_residuals(&raw.residuals).map_err(fail)?;
        for m in &raw.methods {
            for (name, v) in [
                ("corner_rms_mm", m.corner_rms_mm),
                ("translation_rms_mm", m.translation_rms_mm),
                ("rotation_rms_deg", m.rotation_rms_deg),
                ("chain_reprojection_rms_px", m.chain_reprojection_rms_px),
            ] {
                check_nonnegative(&format!("methods.{}.{name}", m.name), v).map_err(fail)?;
            }
        }
        Ok(Self {
            ee_T_cam,
            intrinsics,
            created,
            method: raw.method,
            residuals: raw.residuals,
            methods: raw.methods,
        })
    }
}

/// Translation finite and plausibly in metres; rotation finite, orthonormal and proper.
fn check_pose(raw: &RawPose) -> Result<Isometry3<f64>, String> {
    for (k, v) in raw.translation_m.iter().enumerate() {
        if !v.is_finite() {
            return Err(format!(
                "ee_T_cam.translation_m[{k}] = {v} is not a finite number"
            ));
        }
    }
    let t = Vector3::from(raw.translation_m);
    if t.norm() > MAX_MOUNT_OFFSET_M {
        let hint = if t.norm() / 1000.0 <= MAX_MOUNT_OFFSET_M {
            format!(
                "; it looks like millimetres — give metres, e.g. [{:.4}, {:.4}, {:.4}]",
                t.x / 1000.0,
                t.y / 1000.0,
                t.z / 1000.0
            )
        } else {
            String::new()
        };
        return Err(format!(
            "ee_T_cam.translation_m puts the camera {:.3} m from the TCP, more than a wrist \
             camera's {MAX_MOUNT_OFFSET_M} m (wrong units?){hint}",
            t.norm()
        ));
    }
    let rows = &raw.rotation_matrix;
    for (r, row) in rows.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(format!(
                    "ee_T_cam.rotation_matrix[{r}][{c}] = {v} is not a finite number"
                ));
            }
        }
    }
    let m = Matrix3::from_fn(|r, c| rows[r][c]);
    let (deviation, det) = handeye::orthonormality(&m);
    if det < 0.0 {
        return Err(format!(
            "ee_T_cam.rotation_matrix has determinant {det:.4}: a reflection, not a rotation \
             (a flipped axis?); write the camera's x, y, z axes in TCP coordinates as its columns"
        ));
    }
    if deviation > ROTATION_TOLERANCE {
        return Err(format!(
            "ee_T_cam.rotation_matrix is not a rotation: max |RᵀR − I| = {deviation:.2e} \
             (tolerance {ROTATION_TOLERANCE:.0e}); it must be orthonormal — rows as written, \
             no scaling, no degrees"
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        handeye::rotation_from_matrix(&m),
    ))
}

fn check_intrinsics(raw: &RawIntrinsics) -> Result<hal::Intrinsics, String> {
    let i = hal::Intrinsics {
        width_px: raw.width_px,
        height_px: raw.height_px,
        fx_px: raw.fx_px,
        fy_px: raw.fy_px,
        cx_px: raw.cx_px,
        cy_px: raw.cy_px,
    };
    i.validate().map_err(|e| format!("intrinsics: {e}"))?;
    // A focal length of a few units is millimetres or normalised coordinates, not pixels.
    if i.fx_px < 50.0 || i.fy_px < 50.0 {
        return Err(format!(
            "intrinsics: fx_px = {}, fy_px = {} are not focal lengths in pixels (expected \
             hundreds, e.g. 615 for the D415 at 640x480); millimetres or normalised?",
            i.fx_px, i.fy_px
        ));
    }
    Ok(i)
}

fn check_nonnegative(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(format!("{name} = {v} must be a non-negative finite number"))
    }
}

fn check_residuals(r: &Residuals) -> Result<(), String> {
    for (name, v) in [
        ("residuals.corner_rms_mm", r.corner_rms_mm),
        ("residuals.translation_rms_mm", r.translation_rms_mm),
        ("residuals.translation_max_mm", r.translation_max_mm),
        ("residuals.rotation_rms_deg", r.rotation_rms_deg),
        ("residuals.rotation_max_deg", r.rotation_max_deg),
        (
            "residuals.chain_reprojection_rms_px",
            r.chain_reprojection_rms_px,
        ),
        (
            "residuals.view_reprojection_mean_px",
            r.view_reprojection_mean_px,
        ),
        ("residuals.rotation_spread_deg[0]", r.rotation_spread_deg[0]),
        ("residuals.rotation_spread_deg[1]", r.rotation_spread_deg[1]),
        ("residuals.rotation_spread_deg[2]", r.rotation_spread_deg[2]),
    ] {
        check_nonnegative(name, v)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use std::time::{Duration, UNIX_EPOCH};

    fn sample() -> CalibrationFile {
        CalibrationFile {
            ee_T_cam: Isometry3::from_parts(
                Translation3::new(0.045, 0.001, -0.085),
                UnitQuaternion::from_euler_angles(0.01, -0.436, 0.02),
            ),
            intrinsics: hal::Intrinsics::d415_640x480(),
            created: UNIX_EPOCH + Duration::from_secs(1_700_000_000),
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
    }

    fn parse(text: &str) -> Result<CalibrationFile, String> {
        CalibrationFile::parse(text, Path::new("cal.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn round_trip_keeps_every_field() {
        let f = sample();
        let text = f.to_toml_string().unwrap();
        assert!(text.contains("translation_m") && text.contains("rotation_matrix"));
        // 1_700_000_000 s after the epoch is 2023-11-14T22:13:20Z (e.g. `date -u -d @1700000000`).
        assert!(
            text.contains("created_utc = \"2023-11-14T22:13:20Z\""),
            "{text}"
        );
        let back = parse(&text).unwrap();
        assert_eq!(back.intrinsics, f.intrinsics);
        assert_eq!(back.created, f.created);
        assert_eq!(back.method, f.method);
        assert_eq!(back.residuals, f.residuals);
        assert_eq!(back.methods, f.methods);
        let d = back.ee_T_cam.inverse() * f.ee_T_cam;
        assert!(d.translation.vector.norm() < 1e-15 && d.rotation.angle() < 1e-12);
    }

    #[test]
    fn save_and_load_through_the_file_system() {
        let dir = std::env::temp_dir().join(format!("vsgrasp-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cal.toml");
        sample().save(&path).unwrap();
        let back = CalibrationFile::load(&path).unwrap();
        assert_eq!(back.method, Method::Park);
        let missing = CalibrationFile::load(dir.join("nope.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            missing.contains("nope.toml") && missing.contains("vsgrasp calibrate"),
            "{missing}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Each malformed variant of a valid file fails with a message naming the problem.
    #[test]
    fn malformed_files_name_the_problem() {
        let good = sample().to_toml_string().unwrap();
        let line_of = |key: &str| {
            good.lines()
                .find(|l| l.starts_with(key))
                .unwrap_or_else(|| panic!("{key} in {good}"))
                .to_string()
        };
        let translation = line_of("translation_m");
        let rotation = line_of("rotation_matrix");
        let fx = line_of("fx_px");
        let cases: Vec<(&str, String, Vec<&str>)> = vec![
            (
                "missing field",
                good.replace(&format!("{translation}\n"), ""),
                vec!["missing field", "translation_m"],
            ),
            (
                "unknown field",
                good.replace(
                    &translation,
                    &format!("{translation}\ntranslation_mm = [45.0, 0.0, -85.0]"),
                ),
                vec!["unknown field", "translation_mm"],
            ),
            (
                "NaN",
                good.replace(&translation, "translation_m = [0.045, nan, -0.085]"),
                vec!["translation_m[1]", "not a finite number"],
            ),
            (
                "NaN in rotation",
                good.replace(
                    &rotation,
                    "rotation_matrix = [[1.0, 0.0, 0.0], [0.0, inf, 0.0], [0.0, 0.0, 1.0]]",
                ),
                vec!["rotation_matrix[1][1]", "not a finite number"],
            ),
            (
                "non-orthonormal rotation",
                good.replace(
                    &rotation,
                    "rotation_matrix = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
                ),
                vec!["not a rotation", "orthonormal"],
            ),
            (
                "reflection",
                good.replace(
                    &rotation,
                    "rotation_matrix = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]",
                ),
                vec!["reflection", "determinant"],
            ),
            (
                "millimetres",
                good.replace(&translation, "translation_m = [45.0, 1.0, -85.0]"),
                vec!["millimetres", "metres", "[0.0450, 0.0010, -0.0850]"],
            ),
            (
                "focal length not in pixels",
                good.replace(&fx, "fx_px = 1.93"),
                vec!["fx_px", "pixels"],
            ),
            (
                "wrong type",
                good.replace(&translation, "translation_m = \"0.045 0 -0.085\""),
                vec!["translation_m", "invalid type"],
            ),
            (
                "bad date",
                good.replace("2023-11-14T22:13:20Z", "yesterday"),
                vec!["created_utc", "RFC 3339"],
            ),
            (
                "unknown method",
                good.replace("method = \"park\"", "method = \"magic\""),
                vec!["magic", "tsai"],
            ),
            (
                "future format",
                good.replace("format_version = 1", "format_version = 2"),
                vec!["format_version = 2", "not supported"],
            ),
            (
                "negative residual",
                good.replace("corner_rms_mm = 0.4", "corner_rms_mm = -0.4"),
                vec!["residuals.corner_rms_mm", "non-negative"],
            ),
        ];
        for (what, text, needles) in cases {
            assert_ne!(text, good, "{what}: the edit did not apply");
            let msg = parse(&text).expect_err(what);
            assert!(msg.starts_with("cal.toml: "), "{what}: {msg}");
            for n in needles {
                assert!(msg.contains(n), "{what}: '{n}' not in: {msg}");
            }
        }
    }

    #[test]
    fn a_hand_typed_rotation_with_six_decimals_is_accepted_and_made_orthonormal() {
        let good = sample().to_toml_string().unwrap();
        let rotation = good
            .lines()
            .find(|l| l.starts_with("rotation_matrix"))
            .unwrap()
            .to_string();
        // 25° about y, rounded to 6 decimals.
        let typed = "rotation_matrix = [[0.906308, 0.0, -0.422618], [0.0, 1.0, 0.0], [0.422618, 0.0, 0.906308]]";
        let f = parse(&good.replace(&rotation, typed)).unwrap();
        let expected = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), (-25.0f64).to_radians());
        assert!(f.ee_T_cam.rotation.angle_to(&expected) < 1e-5);
        let (dev, _) = handeye::orthonormality(f.ee_T_cam.rotation.to_rotation_matrix().matrix());
        assert!(dev < 1e-12);
    }
}
