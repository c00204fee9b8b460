//! Which triangle of a mesh each pixel centre's ray meets first: a per-frame guess that spares
//! the renderer a BVH search per pixel. The guess is only ever confirmed by parry's own
//! ray–triangle test, and a pixel whose guess that test rejects goes to parry's BVH ray cast, so
//! the hit is parry's (the guess picks among the triangles; parry computes the intersection).
//!
//! Each triangle (both sides, as parry's ray cast hits both) is projected and filled over the
//! pixel centres it covers, grown by [`GROW_PX`] so that no pixel parry would find on it is left
//! out; a pixel keeps the triangle whose plane its ray meets nearest. A pixel no grown triangle
//! covers is one parry's ray misses.

use hal::Intrinsics;
use nalgebra::{Isometry3, Point3, Vector3};
use parry3d_f64::shape::TriMesh;

/// How far (in pixels, along each edge's normal) a triangle is grown when filled: far above
/// the rounding of projecting it, far below a pixel.
const GROW_PX: f64 = 1e-3;

/// The guess for a rectangle of pixels.
#[derive(Debug, Clone)]
pub struct Coverage {
    /// Pixel columns `u0..u0 + w`, rows `v0..v0 + h`.
    u0: i64,
    v0: i64,
    w: usize,
    h: usize,
    /// Per pixel: the triangle index + 1, or 0 where no triangle covers the pixel centre.
    tri: Vec<u32>,
    /// Per pixel: the depth (ray parameter at unit z) of that triangle's plane.
    depth: Vec<f64>,
}

/// What the guess says about one pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Guess {
    /// Not covered: the pixel is outside the guessed rectangle or the guess is not known.
    Unknown,
    /// No triangle covers it: parry's ray misses the mesh.
    Miss,
    /// This triangle's plane is the nearest the ray meets among those covering it.
    Triangle(u32),
}

impl Coverage {
    /// The guess for `mesh` (in its object frame) seen from a camera at `cam_T_obj` over the
    /// pixel rectangle `bounds` (u0, v0, u1, v1, as the renderer's screen bounds); `None` when a
    /// vertex is at or behind the camera plane (the projection is not defined there).
    pub fn new(
        mesh: &TriMesh,
        cam_T_obj: &Isometry3<f64>,
        intr: &Intrinsics,
        bounds: [f64; 4],
    ) -> Option<Self> {
        let verts: Vec<Point3<f64>> = mesh.vertices().iter().map(|p| cam_T_obj * p).collect();
        if verts.iter().any(|p| p.z <= 1e-6 || !p.z.is_finite()) {
            return None;
        }
        let u0 = bounds[0].max(0.0).ceil() as i64;
        let v0 = bounds[1].max(0.0).ceil() as i64;
        let u1 = bounds[2].min(intr.width_px as f64 - 1.0).floor() as i64;
        let v1 = bounds[3].min(intr.height_px as f64 - 1.0).floor() as i64;
        let (w, h) = ((u1 - u0 + 1).max(0) as usize, (v1 - v0 + 1).max(0) as usize);
        let mut c = Self {
            u0,
            v0,
            w,
            h,
            tri: vec![0; w * h],
            depth: vec![f64::INFINITY; w * h],
        };
        let px: Vec<[f64; 2]> = verts
            .iter()
            .map(|p| {
                [
                    intr.fx_px * p.x / p.z + intr.cx_px,
                    intr.fy_px * p.y / p.z + intr.cy_px,
                ]
            })
            .collect();
        for (k, idx) in mesh.indices().iter().enumerate() {
            c.fill(k as u32, idx.map(|i| i as usize), &verts, &px, intr);
        }
        Some(c)
    }

    /// Fill triangle `k` (vertex indices `idx`) where it is the nearest so far.
    fn fill(
        &mut self,
        k: u32,
        idx: [usize; 3],
        verts: &[Point3<f64>],
        px: &[[f64; 2]],
        intr: &Intrinsics,
    ) {
        let [a, b, c] = idx.map(|i| px[i]);
        // Signed area; edge functions are taken with the sign that makes the inside positive.
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area == 0.0 {
            return; // seen edge-on: parry's ray meets its plane nowhere inside it
        }
        let s = area.signum();
        let edges = [(a, b), (b, c), (c, a)].map(|(p, q)| {
            // e(x) = s·((q − p) × (x − p)) / |q − p| + GROW: positive inside the grown triangle.
            let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
            let len = ex.hypot(ey);
            (p, ex * s / len, ey * s / len)
        });
        let lo_u = a[0].min(b[0]).min(c[0]) - GROW_PX;
        let hi_u = a[0].max(b[0]).max(c[0]) + GROW_PX;
        let lo_v = a[1].min(b[1]).min(c[1]) - GROW_PX;
        let hi_v = a[1].max(b[1]).max(c[1]) + GROW_PX;
        let cu0 = (lo_u.ceil() as i64).max(self.u0);
        let cu1 = (hi_u.floor() as i64).min(self.u0 + self.w as i64 - 1);
        let cv0 = (lo_v.ceil() as i64).max(self.v0);
        let cv1 = (hi_v.floor() as i64).min(self.v0 + self.h as i64 - 1);
        if cu0 > cu1 || cv0 > cv1 {
            return;
        }
        // The plane n·x = n·A in the camera frame; the ray x = t·(x, y, 1) meets it at
        // t = n·A / n·d.
        let [pa, pb, pc] = idx.map(|i| verts[i]);
        let n: Vector3<f64> = (pb - pa).cross(&(pc - pa));
        let na = n.dot(&pa.coords);
        for v in cv0..=cv1 {
            let fv = v as f64;
            // Each edge function is linear along the row: the columns where all three are
            // ≥ −GROW form one interval; it is widened a little and each pixel still tested.
            let (mut lo, mut hi) = (cu0 as f64, cu1 as f64);
            for (p, ex, ey) in &edges {
                // e(u) = ex·(v − p_v) − ey·(u − p_u) ≥ −GROW.
                let reach = ex * (fv - p[1]) + GROW_PX;
                if *ey > 0.0 {
                    hi = hi.min(p[0] + reach / ey + 1e-6);
                } else if *ey < 0.0 {
                    lo = lo.max(p[0] + reach / ey - 1e-6);
                } else if reach < 0.0 {
                    lo = f64::INFINITY;
                }
            }
            if lo > hi {
                continue;
            }
            let y = (fv - intr.cy_px) / intr.fy_px;
            let row = (v - self.v0) as usize * self.w;
            for u in (lo.ceil() as i64)..=(hi.floor() as i64) {
                let fu = u as f64;
                let inside = edges
                    .iter()
                    .all(|(p, ex, ey)| ex * (fv - p[1]) - ey * (fu - p[0]) >= -GROW_PX);
                if !inside {
                    continue;
                }
                let x = (fu - intr.cx_px) / intr.fx_px;
                let nd = n.x * x + n.y * y + n.z;
                if nd == 0.0 {
                    continue;
                }
                let t = na / nd;
                let i = row + (u - self.u0) as usize;
                if t > 0.0 && t < self.depth[i] {
                    self.depth[i] = t;
                    self.tri[i] = k + 1;
                }
            }
        }
    }

    /// The guess at pixel `(u, v)`.
    pub fn at(&self, u: i64, v: i64) -> Guess {
        let (du, dv) = (u - self.u0, v - self.v0);
        if du < 0 || dv < 0 || du as usize >= self.w || dv as usize >= self.h {
            return Guess::Unknown;
        }
        match self.tri[dv as usize * self.w + du as usize] {
            0 => Guess::Miss,
            k => Guess::Triangle(k - 1),
        }
    }
}
