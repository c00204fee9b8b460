//! Printed targets lying flat on the table: the paper's Experiment-1 sheet of binary blobs, and
//! the chessboard used for hand-eye calibration. Both are thin boxes whose top face carries the
//! print; their layouts are public so tests and reports know the ground truth.

use crate::objects::{Object, Shape, TEXELS_PER_M};
use crate::texture::Canvas;
use nalgebra::Point3;

/// Thickness of a printed sheet (m).
pub const SHEET_THICKNESS_M: f64 = 0.0003;
/// A4 landscape.
pub const A4_M: [f64; 2] = [0.297, 0.210];

/// A blob's outline.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum BlobShape {
    Circle { radius_m: f64 },
    Square { side_m: f64 },
    Triangle { side_m: f64 },
    Rectangle { width_m: f64, height_m: f64 },
}

impl BlobShape {
    pub fn area_m2(&self) -> f64 {
        match *self {
            BlobShape::Circle { radius_m } => std::f64::consts::PI * radius_m * radius_m,
            BlobShape::Square { side_m } => side_m * side_m,
            BlobShape::Triangle { side_m } => 3f64.sqrt() / 4.0 * side_m * side_m,
            BlobShape::Rectangle { width_m, height_m } => width_m * height_m,
        }
    }
}

/// One printed blob: its shape and the centroid in the sheet frame (origin at the sheet
/// centre, on the table surface; x along the long side).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Blob {
    pub shape: BlobShape,
    pub centre_m: [f64; 2],
}

/// The Experiment-1 sheet: six dark blobs of distinct sizes and shapes (areas differ by ≥ 20%),
/// spread over the page so the stacked Jacobian is well conditioned.
pub fn blob_layout() -> Vec<Blob> {
    use BlobShape::*;
    vec![
        Blob {
            shape: Circle { radius_m: 0.010 },
            centre_m: [-0.095, 0.055],
        },
        Blob {
            shape: Triangle { side_m: 0.030 },
            centre_m: [0.0, 0.060],
        },
        Blob {
            shape: Circle { radius_m: 0.014 },
            centre_m: [0.095, 0.050],
        },
        Blob {
            shape: Square { side_m: 0.030 },
            centre_m: [-0.090, -0.050],
        },
        Blob {
            shape: Rectangle {
                width_m: 0.050,
                height_m: 0.024,
            },
            centre_m: [0.005, -0.045],
        },
        Blob {
            shape: Circle { radius_m: 0.024 },
            centre_m: [0.090, -0.050],
        },
    ]
}

/// Sheet-frame point → texel coordinates of the top face (s right along x, t down along −y).
fn to_texel(x_m: f64, y_m: f64, size_m: [f64; 2]) -> (f64, f64) {
    (
        (x_m + size_m[0] * 0.5) * TEXELS_PER_M,
        (size_m[1] * 0.5 - y_m) * TEXELS_PER_M,
    )
}

fn sheet(name: &str, size_m: [f64; 2], canvas: Canvas) -> Object {
    let white = |w: f64, h: f64| {
        Canvas::new(
            ((w * TEXELS_PER_M) as usize).max(2),
            ((h * TEXELS_PER_M) as usize).max(2),
            [240, 240, 240],
        )
        .into_texture(TEXELS_PER_M)
    };
    let t = SHEET_THICKNESS_M;
    Object::new(
        name,
        Shape::Box {
            size_m: [size_m[0], size_m[1], t],
        },
        vec![
            canvas.into_texture(TEXELS_PER_M),
            white(size_m[1], t),
            white(size_m[1], t),
            white(size_m[0], t),
            white(size_m[0], t),
        ],
        false,
    )
}

/// The blob sheet (white A4 with black blobs). `seed` is unused by the print itself (it is the
/// same sheet every time, as a printed target is) and kept for a uniform constructor.
pub fn blob_target(_seed: u64) -> Object {
    let size = A4_M;
    let mut cv = Canvas::new(
        (size[0] * TEXELS_PER_M) as usize,
        (size[1] * TEXELS_PER_M) as usize,
        [245, 245, 245],
    );
    let black = [20, 20, 20];
    for b in blob_layout() {
        let [cx, cy] = b.centre_m;
        let (u, v) = to_texel(cx, cy, size);
        match b.shape {
            BlobShape::Circle { radius_m } => cv.fill_circle(u, v, radius_m * TEXELS_PER_M, black),
            BlobShape::Square { side_m } => {
                let h = side_m * 0.5 * TEXELS_PER_M;
                cv.fill_rect(u - h, v - h, u + h, v + h, black);
            }
            BlobShape::Rectangle { width_m, height_m } => {
                let (hw, hh) = (width_m * 0.5 * TEXELS_PER_M, height_m * 0.5 * TEXELS_PER_M);
                cv.fill_rect(u - hw, v - hh, u + hw, v + hh, black);
            }
            BlobShape::Triangle { side_m } => {
                // Equilateral, centroid at the blob centre, apex towards +y (up in texels: −v).
                let r = side_m / 3f64.sqrt() * TEXELS_PER_M;
                let pts: Vec<(f64, f64)> = [90f64, 210.0, 330.0]
                    .iter()
                    .map(|a| (u + r * a.to_radians().cos(), v - r * a.to_radians().sin()))
                    .collect();
                cv.fill_convex(&pts, black);
            }
        }
    }
    sheet("blob_target", size, cv)
}

/// A printed chessboard: `inner_cols` × `inner_rows` inner corners, squares of `square_m`, and
/// a white margin of one square.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChessboardSpec {
    pub inner_cols: u32,
    pub inner_rows: u32,
    pub square_m: f64,
}

impl Default for ChessboardSpec {
    fn default() -> Self {
        Self {
            inner_cols: 9,
            inner_rows: 6,
            square_m: 0.02,
        }
    }
}

impl ChessboardSpec {
    /// Sheet size including the margin.
    pub fn sheet_size_m(&self) -> [f64; 2] {
        [
            (self.inner_cols + 3) as f64 * self.square_m,
            (self.inner_rows + 3) as f64 * self.square_m,
        ]
    }

    /// Inner corners in the sheet frame, row-major from the corner at −x, +y.
    pub fn corners_m(&self) -> Vec<Point3<f64>> {
        let (c, r, s) = (
            self.inner_cols as f64,
            self.inner_rows as f64,
            self.square_m,
        );
        let mut pts = Vec::new();
        for j in 0..self.inner_rows {
            for i in 0..self.inner_cols {
                pts.push(Point3::new(
                    (i as f64 - (c - 1.0) * 0.5) * s,
                    ((r - 1.0) * 0.5 - j as f64) * s,
                    SHEET_THICKNESS_M,
                ));
            }
        }
        pts
    }
}

pub fn chessboard(spec: &ChessboardSpec) -> Object {
    let size = spec.sheet_size_m();
    let mut cv = Canvas::new(
        (size[0] * TEXELS_PER_M) as usize,
        (size[1] * TEXELS_PER_M) as usize,
        [245, 245, 245],
    );
    let (nx, ny) = (spec.inner_cols + 1, spec.inner_rows + 1);
    for j in 0..ny {
        for i in 0..nx {
            if (i + j) % 2 == 0 {
                let x0 = (i as f64 - nx as f64 * 0.5) * spec.square_m;
                let y1 = (ny as f64 * 0.5 - j as f64) * spec.square_m;
                let (u0, v0) = to_texel(x0, y1, size);
                let (u1, v1) = to_texel(x0 + spec.square_m, y1 - spec.square_m, size);
                cv.fill_rect(u0, v0, u1, v1, [15, 15, 15]);
            }
        }
    }
    sheet("chessboard", size, cv)
}
