//! Conversions between nalgebra / HAL types and OpenCV's, in one place so the algorithm modules
//! read in the project's types.

use crate::CalibrationError;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion};
use opencv::core::{Mat, Point2f, Point3f, Vector, CV_8UC1};
use opencv::prelude::*;

fn err(operation: &'static str) -> impl Fn(opencv::Error) -> CalibrationError {
    move |e| CalibrationError::opencv(operation, e)
}

/// An 8-bit single-channel image (copied, so the Mat owns its data).
pub(crate) fn gray_mat(gray: &[u8], width: u32, height: u32) -> Result<Mat, CalibrationError> {
    let flat = Mat::from_slice(gray).map_err(err("Mat::from_slice"))?;
    let shaped = flat
        .reshape(1, height as i32)
        .map_err(err("Mat::reshape"))?;
    let mut owned = Mat::default();
    shaped
        .convert_to(&mut owned, CV_8UC1, 1.0, 0.0)
        .map_err(err("Mat::convert_to"))?;
    if owned.cols() != width as i32 {
        return Err(CalibrationError::InvalidInput(format!(
            "grey buffer of {} bytes is not {width}x{height}",
            gray.len()
        )));
    }
    Ok(owned)
}

pub(crate) fn points3(points: &[Point3<f64>]) -> Vector<Point3f> {
    points
        .iter()
        .map(|p| Point3f::new(p.x as f32, p.y as f32, p.z as f32))
        .collect()
}

pub(crate) fn points2(points: &[Point2<f64>]) -> Vector<Point2f> {
    points
        .iter()
        .map(|p| Point2f::new(p.x as f32, p.y as f32))
        .collect()
}

/// A 3 × 3 CV_64F matrix.
pub(crate) fn mat3(m: &Matrix3<f64>) -> Result<Mat, CalibrationError> {
    let rows: Vec<[f64; 3]> = (0..3).map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]]).collect();
    Mat::from_slice_2d(&rows).map_err(err("Mat::from_slice_2d"))
}

/// A 3 × 1 CV_64F column.
pub(crate) fn col3(v: &nalgebra::Vector3<f64>) -> Result<Mat, CalibrationError> {
    Mat::from_slice_2d(&[[v.x], [v.y], [v.z]]).map_err(err("Mat::from_slice_2d"))
}

/// Read a 3 × 3 (or 9-element) CV_64F matrix.
pub(crate) fn read_mat3(m: &Mat) -> Result<Matrix3<f64>, CalibrationError> {
    let v = read_f64s(m, 9)?;
    Ok(Matrix3::from_row_slice(&v))
}

/// Read a 3-element CV_64F vector (row or column).
pub(crate) fn read_vec3(m: &Mat) -> Result<nalgebra::Vector3<f64>, CalibrationError> {
    let v = read_f64s(m, 3)?;
    Ok(nalgebra::Vector3::new(v[0], v[1], v[2]))
}

fn read_f64s(m: &Mat, n: usize) -> Result<Vec<f64>, CalibrationError> {
    let mut f = Mat::default();
    m.convert_to(&mut f, opencv::core::CV_64F, 1.0, 0.0)
        .map_err(err("Mat::convert_to"))?;
    let cont = if f.is_continuous() {
        f
    } else {
        f.try_clone().map_err(err("Mat::clone"))?
    };
    let data = cont.data_typed::<f64>().map_err(err("Mat::data_typed"))?;
    if data.len() != n || data.iter().any(|x| !x.is_finite()) {
        return Err(CalibrationError::OpenCv {
            operation: "result",
            detail: format!("expected {n} finite numbers, got {data:?}"),
        });
    }
    Ok(data.to_vec())
}

/// A rigid transform from a rotation matrix that is orthonormal up to rounding.
pub(crate) fn isometry(r: &Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(r));
    Isometry3::from_parts(Translation3::from(*t), rot)
}

/// A transform from OpenCV's Rodrigues vector and translation.
pub(crate) fn isometry_from_rvec_tvec(
    rvec: &Mat,
    tvec: &Mat,
) -> Result<Isometry3<f64>, CalibrationError> {
    let r = read_vec3(rvec)?;
    let t = read_vec3(tvec)?;
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_scaled_axis(r),
    ))
}
