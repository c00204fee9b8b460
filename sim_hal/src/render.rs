//! Ray-cast renderer: a textured table plane and textured solids, Lambertian shading, trilinear
//! texture filtering, anti-aliasing on silhouette pixels, and depth as Z along the optical axis.
//!
//! Rays are cast as `origin + t · d` with `d` the pixel ray scaled to unit z in the camera frame,
//! so the hit parameter `t` *is* the depth Z that an RGB-D camera reports.

use crate::coverage::{Coverage, Guess};
use crate::objects::{Placed, Shape};
use crate::texture::{MipLevel, Texture};
use hal::{DepthImage, Intrinsics, RgbImage};
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use parry3d_f64::query::{Ray, RayCast};

/// The table: a horizontal plane at `height_m`. Its texture covers a square of the texture's
/// size with its top-left corner (−x, +y) at `texture_origin_m`; beyond it the edge texels
/// repeat.
#[derive(Debug, Clone)]
pub struct Table {
    pub height_m: f64,
    pub texture: Texture,
    pub texture_origin_m: [f64; 2],
    /// Half-extent of the table top around the world origin's x–y (beyond it: floor, far away).
    pub half_extent_m: f64,
}

/// Everything the camera can see.
#[derive(Debug, Clone)]
pub struct Scene {
    pub table: Table,
    pub objects: Vec<Placed>,
    /// Unit vector towards the light, world frame.
    pub light_dir: Vector3<f64>,
    pub ambient: f32,
    pub diffuse: f32,
}

/// Per-frame render settings.
#[derive(Debug, Clone, Copy)]
pub struct RenderOptions {
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Multiplies the shaded colour (illumination change).
    pub brightness_gain: f32,
    /// Supersample silhouette pixels.
    pub antialias: bool,
}

/// What a pixel's centre ray hit, for masks and tests.
pub type SurfaceId = u16;
pub const SURFACE_BACKGROUND: SurfaceId = 0;
pub const SURFACE_TABLE: SurfaceId = 1;

/// Surface id of face `face` of object `obj` (index into `Scene::objects`).
pub fn object_surface_id(obj: usize, face: usize) -> SurfaceId {
    (2 + obj * 8 + face) as SurfaceId
}

/// Object index a surface id belongs to, if any.
pub fn surface_object(id: SurfaceId) -> Option<usize> {
    (id >= 2).then(|| (id as usize - 2) / 8)
}

/// Output of one render. Reused between frames to avoid reallocating.
#[derive(Debug, Clone)]
pub struct RenderBuffers {
    pub color: RgbImage,
    pub depth: DepthImage,
    pub surface: Vec<SurfaceId>,
    /// Linear RGB of two rows before quantisation (kept between frames).
    linear: Vec<[f32; 3]>,
}

impl RenderBuffers {
    pub fn new(intrinsics: &Intrinsics) -> Self {
        let (w, h) = (intrinsics.width_px, intrinsics.height_px);
        Self {
            color: RgbImage::new(w, h),
            depth: DepthImage::new(w, h),
            surface: vec![0; (w * h) as usize],
            linear: vec![[0.0; 3]; 2 * w as usize],
        }
    }
}

const BACKGROUND_RGB: [f32; 3] = [0.18, 0.18, 0.2];

/// An object prepared for one frame: the camera expressed in its frame.
struct Prepared<'a> {
    placed: &'a Placed,
    obj_R_cam: Matrix3<f64>,
    obj_origin: Vector3<f64>,
    world_R_obj: Matrix3<f64>,
    /// Image rectangle (u0, v0, u1, v1) outside which no ray can hit the object.
    screen_bounds: [f64; 4],
    /// For a mesh, the frame's guess of the triangle each pixel centre sees.
    coverage: Option<Coverage>,
}

/// Image-space bounds of a shape's bounding box, padded by a pixel; the whole plane when a
/// corner is behind the camera.
fn screen_bounds(shape: &Shape, cam_T_obj: &Isometry3<f64>, intr: &Intrinsics) -> [f64; 4] {
    let [lo, hi] = shape.local_aabb_m();
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for k in 0..8 {
        let p = Point3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        );
        match intr.project(&(cam_T_obj * p)) {
            Some(uv) => {
                b = [
                    b[0].min(uv.x),
                    b[1].min(uv.y),
                    b[2].max(uv.x),
                    b[3].max(uv.y),
                ];
            }
            None => {
                return [
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::INFINITY,
                ]
            }
        }
    }
    [b[0] - 1.0, b[1] - 1.0, b[2] + 1.0, b[3] + 1.0]
}

struct Hit {
    t: f64,
    surface: SurfaceId,
    /// Texture coordinates on the face (m) and the face normal in the world frame.
    s_m: f64,
    t_m: f64,
    world_normal: Vector3<f64>,
    /// Index of the texture: `None` for the table.
    texture: Option<(usize, usize)>,
}

/// Ray / solid intersection in the object frame; returns the nearest entry hit with `t > 0` (a
/// mesh is only searched up to `max_t`, with parry's BVH where `guess` does not settle it).
fn intersect_shape(
    shape: &Shape,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    max_t: f64,
    guess: Guess,
) -> Option<(f64, usize, Vector3<f64>, f64, f64)> {
    match *shape {
        Shape::Box { size_m } => {
            let h = Vector3::new(size_m[0] * 0.5, size_m[1] * 0.5, size_m[2] * 0.5);
            let c = Vector3::new(0.0, 0.0, h.z);
            let mut t_near = f64::NEG_INFINITY;
            let mut t_far = f64::INFINITY;
            let mut axis = 0;
            let mut sign = 1.0;
            for k in 0..3 {
                let ok = o[k] - c[k];
                if d[k].abs() < 1e-15 {
                    if ok.abs() > h[k] {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / d[k];
                let (mut t0, mut t1) = ((-h[k] - ok) * inv, (h[k] - ok) * inv);
                let mut s = -1.0;
                if t0 > t1 {
                    std::mem::swap(&mut t0, &mut t1);
                    s = 1.0;
                }
                if t0 > t_near {
                    t_near = t0;
                    axis = k;
                    sign = s;
                }
                t_far = t_far.min(t1);
            }
            if t_near > t_far || t_near <= 0.0 {
                return None;
            }
            let p = o + d * t_near;
            let (face, s_m, t_m) = match (axis, sign > 0.0) {
                (2, true) => (0, p.x + h.x, h.y - p.y),
                (0, true) => (1, p.y + h.y, size_m[2] - p.z),
                (0, false) => (2, h.y - p.y, size_m[2] - p.z),
                (1, true) => (3, h.x - p.x, size_m[2] - p.z),
                (1, false) => (4, p.x + h.x, size_m[2] - p.z),
                _ => return None, // the bottom face rests on the table
            };
            let mut n = Vector3::zeros();
            n[axis] = sign;
            Some((t_near, face, n, s_m, t_m))
        }
        Shape::Cylinder { radius_m, height_m } => {
            let mut best: Option<(f64, usize, Vector3<f64>, f64, f64)> = None;
            // Top cap.
            if d.z.abs() > 1e-15 {
                let t = (height_m - o.z) / d.z;
                if t > 0.0 {
                    let p = o + d * t;
                    if p.x * p.x + p.y * p.y <= radius_m * radius_m {
                        best = Some((t, 0, Vector3::z(), p.x + radius_m, radius_m - p.y));
                    }
                }
            }
            // Side.
            let a = d.x * d.x + d.y * d.y;
            if a > 1e-15 {
                let b = 2.0 * (o.x * d.x + o.y * d.y);
                let c = o.x * o.x + o.y * o.y - radius_m * radius_m;
                let disc = b * b - 4.0 * a * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / (2.0 * a);
                    if t > 0.0 && best.is_none_or(|bh| t < bh.0) {
                        let p = o + d * t;
                        if p.z >= 0.0 && p.z <= height_m {
                            let ang = p.y.atan2(p.x).rem_euclid(std::f64::consts::TAU);
                            let n = Vector3::new(p.x, p.y, 0.0) / radius_m;
                            best = Some((t, 1, n, ang * radius_m, height_m - p.z));
                        }
                    }
                }
            }
            best
        }
        Shape::Mesh(ref m) => {
            let ray = Ray::new(Point3::from(*o), *d);
            let search = || m.visual.cast_local_ray_and_get_normal(&ray, max_t, false);
            let (hit, tri) = match guess {
                Guess::Miss => return None,
                Guess::Triangle(k) => {
                    match m
                        .visual
                        .triangle(k)
                        .cast_local_ray_and_get_normal(&ray, max_t, false)
                    {
                        Some(hit) => (hit, Some(k as usize)),
                        None => (search()?, None),
                    }
                }
                Guess::Unknown => (search()?, None),
            };
            // The face towards the camera (a back face's normal is flipped). On the guessed
            // triangle the normal is ±its unit normal (parry's is ±ab × ac normalised) and
            // the sign is read off the ray; where the ray grazes it, off parry's normal.
            let n = match tri {
                Some(k) => {
                    let n = m.unit_normals[k];
                    let flip = match n.dot(d).partial_cmp(&0.0) {
                        Some(std::cmp::Ordering::Greater) => true,
                        Some(std::cmp::Ordering::Less) => false,
                        _ => hit.normal.dot(&n) < 0.0,
                    };
                    if flip {
                        -n
                    } else {
                        n
                    }
                }
                None => {
                    let n = hit.normal.normalize();
                    if n.dot(d) > 0.0 {
                        -n
                    } else {
                        n
                    }
                }
            };
            let p = o + d * hit.time_of_impact;
            let [lo, hi] = m.aabb_m;
            // Triplanar: the projection along the axis the normal is nearest.
            let axis = n.iamax();
            let (s_m, t_m) = match axis {
                0 => (p.y - lo.y, hi.z - p.z),
                1 => (p.x - lo.x, hi.z - p.z),
                _ => (p.x - lo.x, hi.y - p.y),
            };
            Some((hit.time_of_impact, axis, n, s_m, t_m))
        }
    }
}

fn cast(
    scene: &Scene,
    prepared: &[Prepared],
    world_origin: &Vector3<f64>,
    cam_dir: &Vector3<f64>,
    wd: &Vector3<f64>,
    uv: (f64, f64),
) -> Option<Hit> {
    // The table first: nothing behind it needs testing.
    let mut best: Option<Hit> = None;
    if wd.z.abs() > 1e-12 {
        let t = (scene.table.height_m - world_origin.z) / wd.z;
        if t > 0.0 {
            let p = world_origin + wd * t;
            let e = scene.table.half_extent_m;
            if p.x.abs() <= e && p.y.abs() <= e {
                best = Some(Hit {
                    t,
                    surface: SURFACE_TABLE,
                    s_m: p.x - scene.table.texture_origin_m[0],
                    t_m: scene.table.texture_origin_m[1] - p.y,
                    world_normal: Vector3::z(),
                    texture: None,
                });
            }
        }
    }
    for (i, pr) in prepared.iter().enumerate() {
        let b = &pr.screen_bounds;
        if uv.0 < b[0] || uv.0 > b[2] || uv.1 < b[1] || uv.1 > b[3] {
            continue;
        }
        let d = pr.obj_R_cam * cam_dir;
        let max_t = best.as_ref().map_or(f64::MAX, |b| b.t);
        // Pixel centres have a guess; anti-aliasing's sub-samples do not.
        let guess = match (&pr.coverage, uv.0.fract() == 0.0 && uv.1.fract() == 0.0) {
            (Some(c), true) => c.at(uv.0 as i64, uv.1 as i64),
            _ => Guess::Unknown,
        };
        if let Some((t, face, n, s_m, t_m)) =
            intersect_shape(&pr.placed.object.shape, &pr.obj_origin, &d, max_t, guess)
        {
            // An object wins a tie with the table, the first object one with a later one.
            let wins = best
                .as_ref()
                .is_none_or(|b| t < b.t || (b.texture.is_none() && t == b.t));
            if wins {
                best = Some(Hit {
                    t,
                    // A mesh is one surface: its facets' projections are not silhouettes to
                    // supersample.
                    surface: object_surface_id(
                        i,
                        if matches!(pr.placed.object.shape, Shape::Mesh(_)) {
                            0
                        } else {
                            face
                        },
                    ),
                    s_m,
                    t_m,
                    world_normal: pr.world_R_obj * n,
                    texture: Some((i, face)),
                });
            }
        }
    }
    best
}

/// What shading a hit needs: the texture, where on it, the pixel's footprint (`None` for a
/// pixel known to cover at most one texel) and the light gain.
struct Shading<'a> {
    texture: &'a Texture,
    s_m: f64,
    t_m: f64,
    footprint_m: Option<f64>,
    k: f32,
}

impl<'a> Shading<'a> {
    fn new(scene: &'a Scene, hit: &Hit, footprint_m: Option<f64>, gain: f32) -> Self {
        let texture = match hit.texture {
            Some((obj, face)) => &scene.objects[obj].object.faces[face],
            None => &scene.table.texture,
        };
        let lambert = hit.world_normal.dot(&scene.light_dir).max(0.0) as f32;
        Self {
            texture,
            s_m: hit.s_m,
            t_m: hit.t_m,
            footprint_m,
            k: (scene.ambient + scene.diffuse * lambert) * gain,
        }
    }

    /// The mip level the texture is read at.
    fn mip(&self) -> MipLevel {
        self.footprint_m
            .map_or(MipLevel::BASE, |f| self.texture.mip_level(f))
    }

    /// The shaded colour, `mip` being [`Shading::mip`].
    fn shade(&self, mip: MipLevel) -> [f32; 3] {
        let albedo = self.texture.sample_at(self.s_m, self.t_m, mip);
        [albedo[0] * self.k, albedo[1] * self.k, albedo[2] * self.k]
    }
}

/// The camera's view of the scene for one frame: casts pixel rays and finds their shading.
struct Tracer<'a> {
    scene: &'a Scene,
    prepared: Vec<Prepared<'a>>,
    world_R_cam: Matrix3<f64>,
    world_origin: Vector3<f64>,
    inv_f: f64,
    table_texels_per_t2: f64,
    gain: f32,
}

impl<'a> Tracer<'a> {
    fn new(scene: &'a Scene, world_T_cam: &Isometry3<f64>, intr: &Intrinsics, gain: f32) -> Self {
        let world_origin = world_T_cam.translation.vector;
        let prepared = scene
            .objects
            .iter()
            .map(|p| {
                let obj_T_cam = p.world_T_obj.inverse() * world_T_cam;
                let bounds = screen_bounds(&p.object.shape, &obj_T_cam.inverse(), intr);
                let coverage = match &p.object.shape {
                    Shape::Mesh(m) => Coverage::new(&m.visual, &obj_T_cam.inverse(), intr, bounds),
                    _ => None,
                };
                Prepared {
                    placed: p,
                    obj_R_cam: obj_T_cam.rotation.to_rotation_matrix().into_inner(),
                    obj_origin: obj_T_cam.translation.vector,
                    world_R_obj: p.world_T_obj.rotation.to_rotation_matrix().into_inner(),
                    screen_bounds: bounds,
                    coverage,
                }
            })
            .collect();
        let inv_f = 1.0 / intr.fx_px.min(intr.fy_px);
        // On the table plane the footprint below is t·|d|·f⁻¹ / cos = t²·|d|²·f⁻¹ / |h − z_cam|
        // (cos = |d_z| / |d|, t = (h − z_cam) / d_z), or less where cos is clamped. A table
        // pixel whose t²·|d|² times this factor is clearly below one texel reads the base level
        // without the exact footprint's square root and two divisions; the result is the same.
        // (A camera on the plane makes the factor infinite or NaN: no shortcut.)
        let table_gap_m = (scene.table.height_m - world_origin.z).abs();
        Self {
            scene,
            prepared,
            world_R_cam: world_T_cam.rotation.to_rotation_matrix().into_inner(),
            world_origin,
            inv_f,
            table_texels_per_t2: inv_f * scene.table.texture.texels_per_m() / table_gap_m,
            gain,
        }
    }

    /// The surface and depth the ray through pixel `uv` hits, with its shading written to
    /// `shading` (`None` where nothing is hit); `ray` is (x, y) of the pixel ray,
    /// `intr.pixel_ray(u, v)`. The shading goes straight to its slot rather than through a
    /// returned value the caller copies (the copy stalled on the stores that built it).
    fn trace(
        &self,
        uv: (f64, f64),
        ray: (f64, f64),
        shading: &mut Option<Shading<'a>>,
    ) -> Option<(SurfaceId, f64)> {
        let dir = Vector3::new(ray.0, ray.1, 1.0);
        let world_dir = self.world_R_cam * dir;
        let Some(hit) = cast(
            self.scene,
            &self.prepared,
            &self.world_origin,
            &dir,
            &world_dir,
            uv,
        ) else {
            *shading = None;
            return None;
        };
        let within_a_texel = hit.texture.is_none()
            && hit.t * hit.t * world_dir.norm_squared() * self.table_texels_per_t2 <= 1.0 - 1e-9;
        let footprint = (!within_a_texel).then(|| {
            let len = world_dir.norm();
            let cos_inc = (hit.world_normal.dot(&world_dir).abs() / len).max(0.15);
            // Pixel footprint on the surface: ray length per pixel over the incidence.
            hit.t * len * self.inv_f / cos_inc
        });
        *shading = Some(Shading::new(self.scene, &hit, footprint, self.gain));
        Some((hit.surface, hit.t))
    }

    /// Rotated-grid 4× supersampling of row `v`'s linear colours `lin` on the pixels whose
    /// surface (in `surface`, the frame's, with the rows above and below traced) differs from a
    /// neighbour's.
    fn antialias_row(
        &self,
        intr: &Intrinsics,
        surface: &[SurfaceId],
        v: usize,
        lin: &mut [[f32; 3]],
    ) {
        const OFFS: [(f64, f64); 4] = [
            (-0.375, -0.125),
            (0.125, -0.375),
            (0.375, 0.125),
            (-0.125, 0.375),
        ];
        let (w, h) = (lin.len(), surface.len() / lin.len());
        for (u, lin) in lin.iter_mut().enumerate() {
            let i = v * w + u;
            let s = surface[i];
            let edge = (u + 1 < w && surface[i + 1] != s)
                || (u > 0 && surface[i - 1] != s)
                || (v + 1 < h && surface[i + w] != s)
                || (v > 0 && surface[i - w] != s);
            if !edge {
                continue;
            }
            let mut acc = *lin;
            for (du, dv) in OFFS {
                let (u, v) = (u as f64 + du, v as f64 + dv);
                let ray = intr.pixel_ray(u, v);
                let mut shading = None;
                self.trace((u, v), (ray.x, ray.y), &mut shading);
                let c = shading.map_or(BACKGROUND_RGB, |s| s.shade(s.mip()));
                for k in 0..3 {
                    acc[k] += c[k];
                }
            }
            *lin = [acc[0] / 5.0, acc[1] / 5.0, acc[2] / 5.0];
        }
    }
}

/// Render `scene` seen from `world_T_cam` into `out`.
pub fn render(
    scene: &Scene,
    world_T_cam: &Isometry3<f64>,
    intr: &Intrinsics,
    opts: &RenderOptions,
    out: &mut RenderBuffers,
) {
    let (w, h) = (intr.width_px as usize, intr.height_px as usize);
    let tracer = Tracer::new(scene, world_T_cam, intr, opts.brightness_gain);
    // Linear RGB of the last two rows: a row is anti-aliased and quantised once the row below
    // it has been traced (its edge test needs the surfaces on both sides).
    let mut linear = std::mem::take(&mut out.linear);
    linear.resize(2 * w, [0.0; 3]);
    // Pixel-centre rays: x depends on the column only, y on the row (the values `pixel_ray`
    // gives, without its two divisions per pixel).
    let ray_x: Vec<f64> = (0..w).map(|u| intr.pixel_ray(u as f64, 0.0).x).collect();
    // A row is traced first, then shaded: two short dependency chains per pixel instead of
    // one long one, so more pixels overlap in the CPU.
    let mut row: Vec<Option<Shading>> = (0..w).map(|_| None).collect();
    let mut mips = vec![MipLevel::BASE; w];
    for v in 0..=h {
        if v < h {
            let ray_y = intr.pixel_ray(0.0, v as f64).y;
            let (surface, depth) = (
                &mut out.surface[v * w..][..w],
                &mut out.depth.data_m[v * w..][..w],
            );
            for (u, (shading, (s, d))) in row
                .iter_mut()
                .zip(surface.iter_mut().zip(depth))
                .enumerate()
            {
                (*s, *d) = match tracer.trace((u as f64, v as f64), (ray_x[u], ray_y), shading) {
                    Some((surface, z)) if z >= opts.min_range_m && z <= opts.max_range_m => {
                        (surface, z as f32)
                    }
                    Some((surface, _)) => (surface, f32::NAN),
                    None => (SURFACE_BACKGROUND, f32::NAN),
                };
            }
            let lin = &mut linear[(v % 2) * w..][..w];
            // Mip levels first, then the texture reads: again two shorter chains.
            for (mip, shading) in mips.iter_mut().zip(&row) {
                *mip = shading.as_ref().map_or(MipLevel::BASE, Shading::mip);
            }
            for ((c, shading), &mip) in lin.iter_mut().zip(&row).zip(&mips) {
                *c = shading.as_ref().map_or(BACKGROUND_RGB, |s| s.shade(mip));
            }
        }
        let Some(v) = v.checked_sub(1) else {
            continue;
        };
        let lin = &mut linear[(v % 2) * w..][..w];
        if opts.antialias {
            tracer.antialias_row(intr, &out.surface, v, lin);
        }
        let rgb = &mut out.color.data[v * w * 3..][..w * 3];
        for (px, c) in rgb.iter_mut().zip(lin.as_flattened()) {
            *px = (c * 255.0 + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    out.linear = linear;
}

/// Where a point on an object projects, by the same camera model the renderer uses.
pub fn project_world_point(
    world_T_cam: &Isometry3<f64>,
    intr: &Intrinsics,
    world_p: &Point3<f64>,
) -> Option<nalgebra::Point2<f64>> {
    intr.project(&(world_T_cam.inverse() * world_p))
}
