//! Exact synthetic views of a textured plane, for tests and benchmarks that need ground truth
//! independent of the simulator: a procedural texture lies on the world plane `Z = 0` and is
//! rendered by its exact homography into any camera pose, with the matching depth image.
//!
//! World frame: the texture is centred at the origin, texture columns along `+X`, rows along
//! `+Y`; a camera at `(0, 0, −d)` with identity rotation looks straight at it, image upright.

use hal::{DepthImage, Intrinsics, RgbImage};
use nalgebra::{Isometry3, Matrix3, Point2, Point3};
use opencv::core::{Mat, Point, Scalar, Size, Vector, CV_8UC1};
use opencv::imgproc;
use opencv::prelude::*;

use super::PerceptionError;

/// A grey texture on the world plane `Z = 0`.
pub struct PlanarScene {
    /// 8-bit single-channel texture.
    pub texture: Mat,
    /// Size of one texel on the plane.
    pub texel_m: f64,
    /// Grey level outside the texture.
    pub background: u8,
}

/// SplitMix64: a small deterministic generator, enough for procedural textures.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

fn uniform(rng: &mut SplitMix, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
}

impl PlanarScene {
    /// A deterministic texture of `size_px²` texels with random discs, boxes and strokes whose
    /// sizes are spread log-uniformly, so that there is structure at every scale (features survive
    /// a 3–5× zoom).
    pub fn procedural(seed: u64, size_px: i32, texel_m: f64) -> Result<Self, PerceptionError> {
        let mut rng = SplitMix(seed);
        let mut tex =
            Mat::new_rows_cols_with_default(size_px, size_px, CV_8UC1, Scalar::all(128.0))?;
        let s = size_px as f64;
        let n_shapes = (s * s / 900.0) as usize;
        for _ in 0..n_shapes {
            let c = Point::new(
                uniform(&mut rng, 0.0, s) as i32,
                uniform(&mut rng, 0.0, s) as i32,
            );
            let r = uniform(&mut rng, 2.0f64.ln(), (s / 12.0).ln()).exp();
            let grey = Scalar::all(uniform(&mut rng, 0.0, 255.0).round());
            match rng.next_u64() % 3 {
                0 => imgproc::circle(&mut tex, c, r as i32, grey, -1, imgproc::LINE_AA, 0)?,
                1 => {
                    let w = r * uniform(&mut rng, 0.5, 2.0);
                    let rect =
                        opencv::core::Rect::new(c.x, c.y, w.max(2.0) as i32, r.max(2.0) as i32);
                    imgproc::rectangle(&mut tex, rect, grey, -1, imgproc::LINE_8, 0)?;
                }
                _ => {
                    let a = uniform(&mut rng, 0.0, std::f64::consts::TAU);
                    let e = Point::new(
                        c.x + (2.0 * r * a.cos()) as i32,
                        c.y + (2.0 * r * a.sin()) as i32,
                    );
                    let thick = (r / 4.0).clamp(1.0, 12.0) as i32;
                    imgproc::line(&mut tex, c, e, grey, thick, imgproc::LINE_AA, 0)?;
                }
            }
        }
        Ok(Self {
            texture: tex,
            texel_m,
            background: 128,
        })
    }

    /// World point of texel coordinates `(col, row)` (texel centres at integers).
    pub fn texel_to_world(&self, col: f64, row: f64) -> Point3<f64> {
        let (w, h) = (self.texture.cols() as f64, self.texture.rows() as f64);
        Point3::new(
            self.texel_m * (col - (w - 1.0) / 2.0),
            self.texel_m * (row - (h - 1.0) / 2.0),
            0.0,
        )
    }

    /// Homography from texel coordinates to pixels of a camera with `k` at `world_T_cam`.
    fn texel_to_image(&self, k: &Matrix3<f64>, world_T_cam: &Isometry3<f64>) -> Matrix3<f64> {
        let cam_T_world = world_T_cam.inverse();
        let r = cam_T_world.rotation.to_rotation_matrix();
        let o = self.texel_to_world(0.0, 0.0);
        let t = cam_T_world * o;
        let mut m = Matrix3::zeros();
        m.set_column(0, &(r.matrix().column(0) * self.texel_m));
        m.set_column(1, &(r.matrix().column(1) * self.texel_m));
        m.set_column(2, &t.coords);
        k * m
    }

    /// Renders the view of a camera at `world_T_cam`: the texture warped by its exact homography
    /// (2× supersampled, then area-averaged), and the depth of the plane (NaN where the ray misses
    /// it or the texture).
    pub fn render(
        &self,
        intrinsics: &Intrinsics,
        world_T_cam: &Isometry3<f64>,
    ) -> Result<(RgbImage, DepthImage), PerceptionError> {
        let (w, h) = (intrinsics.width_px, intrinsics.height_px);
        // K of the 2x image: u₂ = 2u + 0.5 with pixel centres at integers.
        let k2 = Matrix3::new(
            2.0 * intrinsics.fx_px,
            0.0,
            2.0 * intrinsics.cx_px + 0.5,
            0.0,
            2.0 * intrinsics.fy_px,
            2.0 * intrinsics.cy_px + 0.5,
            0.0,
            0.0,
            1.0,
        );
        let hmg = self.texel_to_image(&k2, world_T_cam);
        let mut hm = Mat::new_rows_cols_with_default(3, 3, opencv::core::CV_64F, Scalar::all(0.0))?;
        for r in 0..3 {
            for c in 0..3 {
                *hm.at_2d_mut::<f64>(r, c)? = hmg[(r as usize, c as usize)];
            }
        }
        let mut big = Mat::default();
        imgproc::warp_perspective(
            &self.texture,
            &mut big,
            &hm,
            Size::new(2 * w as i32, 2 * h as i32),
            imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(self.background as f64),
        )?;
        let mut small = Mat::default();
        imgproc::resize(
            &big,
            &mut small,
            Size::new(w as i32, h as i32),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )?;
        let mut rgb = RgbImage::new(w, h);
        for v in 0..h as i32 {
            let row = small.at_row::<u8>(v)?;
            for (u, g) in row.iter().enumerate() {
                let i = ((v as usize) * w as usize + u) * 3;
                rgb.data[i..i + 3].copy_from_slice(&[*g, *g, *g]);
            }
        }
        let mut depth = DepthImage::new(w, h);
        let (tw, th) = (self.texture.cols() as f64, self.texture.rows() as f64);
        let half = (
            self.texel_m * (tw - 1.0) / 2.0,
            self.texel_m * (th - 1.0) / 2.0,
        );
        for v in 0..h {
            for u in 0..w {
                let ray = world_T_cam.rotation * intrinsics.pixel_ray(u as f64, v as f64);
                let o = world_T_cam.translation.vector;
                if ray.z.abs() < 1e-12 {
                    continue;
                }
                let t = -o.z / ray.z;
                let p = o + ray * t;
                if t > 0.0 && p.x.abs() <= half.0 && p.y.abs() <= half.1 {
                    depth.data_m[(v * w + u) as usize] = t as f32;
                }
            }
        }
        Ok((rgb, depth))
    }

    /// Where pixel `p_px` of camera `a` (a point of the plane) appears in camera `b`; `None`
    /// when the ray misses the plane or the point is behind `b`.
    pub fn transfer(
        intrinsics: &Intrinsics,
        world_T_a: &Isometry3<f64>,
        world_T_b: &Isometry3<f64>,
        p_px: &Point2<f64>,
    ) -> Option<Point2<f64>> {
        let ray = world_T_a.rotation * intrinsics.pixel_ray(p_px.x, p_px.y);
        let o = world_T_a.translation.vector;
        let t = -o.z / ray.z;
        if t.is_nan() || t <= 0.0 {
            return None;
        }
        let world_p = Point3::from(o + ray * t);
        intrinsics.project(&(world_T_b.inverse() * world_p))
    }
}

/// Draws filled dark polygons/discs on a white sheet: the Experiment 1 target. `shapes` are
/// given in sheet texel coordinates (origin at the sheet's top-left corner); the sheet lies on a
/// darker table border of `border_px` texels.
pub fn blob_target(
    sheet_px: (i32, i32),
    border_px: i32,
    texel_m: f64,
    discs: &[(Point2<f64>, f64)],
    polygons: &[Vec<Point2<f64>>],
) -> Result<PlanarScene, PerceptionError> {
    let (sw, sh) = sheet_px;
    let mut tex = Mat::new_rows_cols_with_default(
        sh + 2 * border_px,
        sw + 2 * border_px,
        CV_8UC1,
        Scalar::all(90.0),
    )?;
    imgproc::rectangle(
        &mut tex,
        opencv::core::Rect::new(border_px, border_px, sw, sh),
        Scalar::all(245.0),
        -1,
        imgproc::LINE_8,
        0,
    )?;
    // Drawn with 4 fractional bits for sub-texel accuracy.
    let sub = |p: &Point2<f64>| {
        Point::new(
            ((p.x + border_px as f64) * 16.0).round() as i32,
            ((p.y + border_px as f64) * 16.0).round() as i32,
        )
    };
    for (c, r) in discs {
        imgproc::circle(
            &mut tex,
            sub(c),
            (r * 16.0).round() as i32,
            Scalar::all(20.0),
            -1,
            imgproc::LINE_AA,
            4,
        )?;
    }
    for poly in polygons {
        let pts: Vector<Point> = poly.iter().map(sub).collect();
        let mut polys = Vector::<Vector<Point>>::new();
        polys.push(pts);
        imgproc::fill_poly(
            &mut tex,
            &polys,
            Scalar::all(20.0),
            imgproc::LINE_AA,
            4,
            Point::new(0, 0),
        )?;
    }
    Ok(PlanarScene {
        texture: tex,
        texel_m,
        background: 90,
    })
}
