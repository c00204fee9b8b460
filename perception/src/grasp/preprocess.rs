//! GG-CNN pre-processing as the authors ran it on their Panda: crop a square window, mark the
//! invalid pixels, dilate that mask by 3×3, fill it with OpenCV's Navier–Stokes inpainting
//! (radius 1, on depth scaled into [−1, 1]), resize to the network size, subtract the mean and
//! clip to [−1, 1].

use super::GraspError;
use super::INPUT_SIZE;
use hal::DepthImage;
use opencv::boxed_ref::BoxedRef;
use opencv::core::{self, Mat, Point, Scalar, Size, BORDER_CONSTANT, BORDER_REFLECT_101, CV_8U};
use opencv::prelude::*;
use opencv::{imgproc, photo};

/// Where the square working window sits in the full image, and the map size it is resized to.
/// A metric-scale GG-CNN window ([`preprocess_window`]) may reach past the image's edges.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CropWindow {
    /// Left column of the window in the image (negative: left of the image).
    pub x0_px: i32,
    /// Top row of the window in the image (negative: above the image).
    pub y0_px: i32,
    /// Side of the window in image pixels.
    pub size_px: u32,
    /// Side of the maps (network input) in map pixels.
    pub out_size_px: u32,
    /// The maps' axes turned by this much from the image's about the window's centre,
    /// counter-clockwise as the image is displayed (the sense of `Grasp::theta_rad`).
    pub rotation_rad: f64,
}

impl CropWindow {
    /// Image pixels per map pixel.
    pub fn image_px_per_map_px(&self) -> f64 {
        self.size_px as f64 / self.out_size_px as f64
    }

    /// Image coordinates of the centre of map pixel (c, r) (pixel centres at integers).
    pub fn map_to_image(&self, c: f64, r: f64) -> nalgebra::Point2<f64> {
        self.image_mapper()(c, r)
    }

    /// [`CropWindow::map_to_image`] with the window's constants computed once, for loops.
    pub fn image_mapper(&self) -> impl Fn(f64, f64) -> nalgebra::Point2<f64> {
        let s = self.image_px_per_map_px();
        let half = self.size_px as f64 / 2.0;
        let (u0, v0) = (
            self.x0_px as f64 + half - 0.5,
            self.y0_px as f64 + half - 0.5,
        );
        // Counter-clockwise as displayed: map +u is image (cos ρ, −sin ρ).
        let (sin, cos) = self.rotation_rad.sin_cos();
        move |c, r| {
            let (du, dv) = ((c + 0.5) * s - half, (r + 0.5) * s - half);
            nalgebra::Point2::new(u0 + du * cos + dv * sin, v0 - du * sin + dv * cos)
        }
    }

    /// A jaw angle measured in the maps, as an image angle in (−π/2, π/2].
    pub fn map_angle_to_image(&self, theta_rad: f64) -> f64 {
        let t = (theta_rad + self.rotation_rad).rem_euclid(std::f64::consts::PI);
        if t > std::f64::consts::FRAC_PI_2 {
            t - std::f64::consts::PI
        } else {
            t
        }
    }
}

/// Pre-processing parameters; the defaults are the authors'.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PreprocessConfig {
    /// Side of the square crop in image pixels (300).
    pub crop_size_px: u32,
    /// Shift of the crop from the image centre, (right, down) in pixels. The authors used
    /// (0, −40): 40 px up, to centre the crop on the gripper in their camera mount.
    pub crop_offset_px: (i32, i32),
    /// Side of the network input (300).
    pub out_size_px: u32,
    /// Inpainting radius in pixels (1).
    pub inpaint_radius_px: f64,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            crop_size_px: INPUT_SIZE as u32,
            crop_offset_px: (0, -40),
            out_size_px: INPUT_SIZE as u32,
            inpaint_radius_px: 1.0,
        }
    }
}

/// The network input and what post-processing needs from the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Preprocessed {
    pub crop: CropWindow,
    /// `out_size²` values in [−1, 1]: inpainted depth minus its mean, clipped.
    pub input: Vec<f32>,
    /// 1 where the (dilated) invalid-depth mask is set, resized to the maps.
    pub invalid_mask: Vec<u8>,
    /// Inpainted depth in metres, resized to the maps.
    pub depth_m: Vec<f32>,
}

/// The crop window for an image, shifted by the offset and kept inside the image (a window
/// larger than the image shrinks to the image's short side).
pub fn crop_window(width_px: u32, height_px: u32, cfg: &PreprocessConfig) -> CropWindow {
    let size = cfg.crop_size_px.min(width_px).min(height_px);
    let place = |len: u32, off: i32| -> i32 {
        let start = (len as i64 - size as i64) / 2 + off as i64;
        start.clamp(0, (len - size) as i64) as i32
    };
    CropWindow {
        x0_px: place(width_px, cfg.crop_offset_px.0),
        y0_px: place(height_px, cfg.crop_offset_px.1),
        size_px: size,
        out_size_px: cfg.out_size_px,
        rotation_rad: 0.0,
    }
}

/// A sensor value counts as depth only when finite and positive.
pub fn is_valid_depth(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

/// A single-channel Mat over a `rows × cols` row-major buffer, without copying it.
pub(crate) fn mat_view<T: opencv::core::DataType>(
    rows: usize,
    cols: usize,
    data: &[T],
) -> Result<BoxedRef<'_, Mat>, GraspError> {
    Mat::new_rows_cols_with_data(rows as i32, cols as i32, data)
        .map_err(GraspError::opencv("wrapping a buffer"))
}

/// An owned single-channel Mat copied from a `rows × cols` row-major buffer.
pub(crate) fn mat_from<T: opencv::core::DataType>(
    rows: usize,
    cols: usize,
    data: &[T],
) -> Result<Mat, GraspError> {
    mat_view(rows, cols, data)?
        .try_clone()
        .map_err(GraspError::opencv("copying a buffer"))
}

/// The contents of a continuous single-channel Mat.
pub(crate) fn mat_to_vec<T: opencv::core::DataType + Copy>(m: &Mat) -> Result<Vec<T>, GraspError> {
    Ok(m.data_typed::<T>()
        .map_err(GraspError::opencv("reading a buffer"))?
        .to_vec())
}

/// Step 1: the crop, with a one-pixel mirrored border (OpenCV's default, as the authors added
/// before inpainting so that holes on the window edge are filled from inside the window).
pub fn crop_with_border(depth: &DepthImage, crop: &CropWindow) -> Result<Mat, GraspError> {
    let n = crop.size_px as usize;
    let mut buf = Vec::with_capacity(n * n);
    for r in 0..n {
        // `crop_window` keeps the window inside the image, so x0, y0 ≥ 0.
        let row0 = (crop.y0_px as usize + r) * depth.width as usize + crop.x0_px as usize;
        buf.extend_from_slice(&depth.data_m[row0..row0 + n]);
    }
    let m = mat_view(n, n, &buf)?;
    let mut out = Mat::default();
    core::copy_make_border(
        &m,
        &mut out,
        1,
        1,
        1,
        1,
        BORDER_REFLECT_101,
        Scalar::default(),
    )
    .map_err(GraspError::opencv("copyMakeBorder"))?;
    Ok(out)
}

/// Step 2: 1 where the depth is NaN, infinite or non-positive.
pub fn invalid_mask(depth: &[f32]) -> Vec<u8> {
    depth
        .iter()
        .map(|&d| u8::from(!is_valid_depth(d)))
        .collect()
}

/// Step 3: dilate the invalid mask by a 3×3 square, so the unreliable pixels at hole edges
/// are re-estimated too.
pub fn dilate_3x3(mask: &Mat) -> Result<Mat, GraspError> {
    dilate_square(mask, 1)
}

/// Dilate a mask by a (2·radius + 1)² square.
fn dilate_square(mask: &Mat, radius_px: i32) -> Result<Mat, GraspError> {
    let side = 2 * radius_px + 1;
    let kernel = Mat::new_rows_cols_with_default(side, side, CV_8U, Scalar::all(1.0))
        .map_err(GraspError::opencv("dilate kernel"))?;
    let mut out = Mat::default();
    imgproc::dilate(
        mask,
        &mut out,
        &kernel,
        Point::new(-1, -1),
        1,
        BORDER_CONSTANT,
        imgproc::morphology_default_border_value().map_err(GraspError::opencv("dilate"))?,
    )
    .map_err(GraspError::opencv("dilate"))?;
    Ok(out)
}

/// Step 4: fill the masked pixels with OpenCV's Navier–Stokes inpainting. The masked depth is
/// set to 0 and the image divided by its largest magnitude first (OpenCV inpaints in that
/// scale, as the authors ran it), then scaled back to metres.
pub fn inpaint_ns(depth: &Mat, mask: &Mat, radius_px: f64) -> Result<Mat, GraspError> {
    let mut d: Vec<f32> = mat_to_vec(depth)?;
    let m: &[u8] = mask
        .data_typed()
        .map_err(GraspError::opencv("reading the mask"))?;
    if d.len() != m.len() {
        return Err(GraspError::InvalidInput(
            "inpaint mask and depth differ in size".into(),
        ));
    }
    for (v, &k) in d.iter_mut().zip(m) {
        if k != 0 || !v.is_finite() {
            *v = 0.0;
        }
    }
    let scale = max_abs(&d);
    if scale == 0.0 {
        return Err(GraspError::NoValidDepth);
    }
    d.iter_mut().for_each(|v| *v /= scale);
    let (rows, cols) = (depth.rows() as usize, depth.cols() as usize);
    let src = mat_view(rows, cols, &d)?;
    let mut out = Mat::default();
    photo::inpaint(&src, mask, &mut out, radius_px, photo::INPAINT_NS)
        .map_err(GraspError::opencv("inpaint"))?;
    let mut back = Mat::default();
    out.convert_to(&mut back, core::CV_32F, scale as f64, 0.0)
        .map_err(GraspError::opencv("rescaling inpainted depth"))?;
    Ok(back)
}

/// The largest |v| of finite values (0 for none), kept by lanes: one running maximum is a
/// serial chain of 90 000 dependent steps.
fn max_abs(values: &[f32]) -> f32 {
    let mut lanes = [0.0f32; LANES];
    let chunks = values.chunks_exact(LANES);
    for &v in chunks.remainder() {
        lanes[0] = lanes[0].max(v.abs());
    }
    for chunk in chunks {
        for (l, v) in lanes.iter_mut().zip(chunk) {
            *l = l.max(v.abs());
        }
    }
    lanes.into_iter().fold(0.0, f32::max)
}

/// The mean in f64, summed in `LANES` interleaved partial sums (so the additions overlap;
/// as accurate as one running sum or better).
fn mean_f64(values: &[f32]) -> f64 {
    let mut lanes = [0.0f64; LANES];
    let chunks = values.chunks_exact(LANES);
    let rest: f64 = chunks.remainder().iter().map(|&v| v as f64).sum();
    for chunk in chunks {
        for (l, &v) in lanes.iter_mut().zip(chunk) {
            *l += v as f64;
        }
    }
    (lanes.iter().sum::<f64>() + rest) / values.len() as f64
}

/// Partial results kept side by side in the reductions above.
const LANES: usize = 8;

/// Step 6: the network input, `clip(depth − mean(depth), −1, 1)` (the network sees depth
/// relative to the scene's mean, so the camera height drops out).
pub fn normalise_input(depth_m: &[f32]) -> Vec<f32> {
    let mean = mean_f64(depth_m) as f32;
    depth_m
        .iter()
        .map(|&v| (v - mean).clamp(-1.0, 1.0))
        .collect()
}

/// Step 5: the inside of `m` without the one-pixel border added by [`crop_with_border`],
/// resized to the network's `size × size` by `interpolation` when it is not that size already
/// (a plain copy for a 300 px crop).
fn strip_border_resized<T: opencv::core::DataType + Copy>(
    m: &Mat,
    size: u32,
    interpolation: i32,
) -> Result<Vec<T>, GraspError> {
    let (rows, cols) = (m.rows() as usize, m.cols() as usize);
    if rows - 2 == size as usize && cols - 2 == size as usize {
        let data: &[T] = m.data_typed().map_err(GraspError::opencv("strip border"))?;
        let mut out = Vec::with_capacity((rows - 2) * (cols - 2));
        for row in data.chunks_exact(cols).skip(1).take(rows - 2) {
            out.extend_from_slice(&row[1..cols - 1]);
        }
        return Ok(out);
    }
    let roi = core::Rect::new(1, 1, m.cols() - 2, m.rows() - 2);
    let view = Mat::roi(m, roi).map_err(GraspError::opencv("strip border"))?;
    let mut out = Mat::default();
    let dsize = Size::new(size as i32, size as i32);
    imgproc::resize(&view, &mut out, dsize, 0.0, 0.0, interpolation)
        .map_err(GraspError::opencv("resize"))?;
    mat_to_vec(&out)
}

/// A depth image whose buffer holds its width × height values (at least one).
fn check_depth_buffer(depth: &DepthImage) -> Result<(), GraspError> {
    if depth.data_m.len() != depth.width as usize * depth.height as usize || depth.data_m.is_empty()
    {
        return Err(GraspError::InvalidInput(format!(
            "depth buffer holds {} values for a {}x{} image",
            depth.data_m.len(),
            depth.width,
            depth.height
        )));
    }
    Ok(())
}

/// All of pre-processing: depth frame → network input (see the module doc).
pub fn preprocess(depth: &DepthImage, cfg: &PreprocessConfig) -> Result<Preprocessed, GraspError> {
    if cfg.crop_size_px == 0 || cfg.out_size_px == 0 {
        return Err(GraspError::InvalidInput(
            "crop and output sizes must be positive".into(),
        ));
    }
    check_depth_buffer(depth)?;
    let crop = crop_window(depth.width, depth.height, cfg);
    let (depth_m, invalid_mask) = fill_holes(&crop_with_border(depth, &crop)?, cfg)?;
    Ok(Preprocessed {
        crop,
        input: normalise_input(&depth_m),
        invalid_mask,
        depth_m,
    })
}

/// Steps 2–5 on a window with its one-pixel border: the invalid mask, its 3×3 dilation,
/// inpainting, and the border stripped — resized by pixel-area averaging (the mask by nearest
/// neighbour) when the window is not the network's size. Returns the depth and the mask.
fn fill_holes(bordered: &Mat, cfg: &PreprocessConfig) -> Result<(Vec<f32>, Vec<u8>), GraspError> {
    let n = bordered.rows() as usize;
    let bordered_m: &[f32] = bordered
        .data_typed()
        .map_err(GraspError::opencv("reading the window"))?;
    let mask = dilate_3x3(&mat_from(n, n, &invalid_mask(bordered_m))?)?;
    let filled = inpaint_ns(bordered, &mask, cfg.inpaint_radius_px)?;
    Ok((
        strip_border_resized(&filled, cfg.out_size_px, imgproc::INTER_AREA)?,
        strip_border_resized(&mask, cfg.out_size_px, imgproc::INTER_NEAREST)?,
    ))
}

/// Map pixels this close to the image's edge get no grasp (8 map px ≈ 1 cm at 800 px/m).
const IMAGE_EDGE_MARGIN_PX: i32 = 8;

/// A grasp point must stand at least this far above the background (the table), m.
const MIN_OBJECT_HEIGHT_M: f32 = 0.01;

/// A square GG-CNN window of any size and place (the metric-scale crop): centre and side in
/// image pixels, and the depth that stands for the table beyond the image's edges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewWindow {
    pub centre_px: nalgebra::Point2<f64>,
    pub side_px: f64,
    pub background_m: f32,
    /// The window turned by this much, counter-clockwise as displayed (see
    /// [`CropWindow::rotation_rad`]).
    pub rotation_rad: f64,
}

/// The table's depth in a frame, for padding a window that reaches past the image: the 90th
/// percentile of the valid depths (every 7th pixel). The table is the farthest surface the
/// wrist camera sees, and an object would have to fill 90 % of the view to move it.
pub fn background_depth_m(depth: &DepthImage) -> Option<f32> {
    let mut valid: Vec<f32> = depth
        .data_m
        .iter()
        .step_by(7)
        .copied()
        .filter(|&d| is_valid_depth(d))
        .collect();
    if valid.is_empty() {
        return None;
    }
    let k = (valid.len() * 9 / 10).min(valid.len() - 1);
    let (_, p90, _) = valid.select_nth_unstable_by(k, f32::total_cmp);
    Some(*p90)
}

/// Steps 1 and 5 for a window of any size: each map pixel is the mean of the valid depths in
/// its footprint of image pixels (NaN when it has none, a hole to inpaint), and
/// `window.background_m` where the footprint lies wholly outside the image. Returns the
/// `out × out` depth and a mask that is 1 on map pixels outside the image.
fn sample_window(depth: &DepthImage, crop: &CropWindow, background_m: f32) -> (Vec<f32>, Vec<u8>) {
    let out = crop.out_size_px as usize;
    let s = crop.image_px_per_map_px();
    // Footprint of a map pixel centred at image coordinate x along one axis: image indices
    // [lo, hi), at least one pixel (for an unturned window, exactly the pixels it covers).
    let span = |x: f64| -> (i64, i64) {
        let lo = (x - s / 2.0 + 0.5).floor() as i64;
        (lo, ((x + s / 2.0 + 0.5).floor() as i64).max(lo + 1))
    };
    let (w, h) = (depth.width as i64, depth.height as i64);
    let mut depth_m = vec![f32::NAN; out * out];
    let mut outside = vec![0u8; out * out];
    let to_image = crop.image_mapper();
    for r in 0..out {
        for c in 0..out {
            let p = to_image(c as f64, r as f64);
            let (u0, u1) = span(p.x);
            let (v0, v1) = span(p.y);
            let (u0, u1) = (u0.max(0), u1.min(w));
            let (v0, v1) = (v0.max(0), v1.min(h));
            let i = r * out + c;
            if v0 >= v1 || u0 >= u1 {
                depth_m[i] = background_m;
                outside[i] = 1;
                continue;
            }
            let (mut sum, mut n) = (0.0f32, 0u32);
            for v in v0..v1 {
                let row = &depth.data_m[(v * w) as usize..((v + 1) * w) as usize];
                for &d in &row[u0 as usize..u1 as usize] {
                    if is_valid_depth(d) {
                        sum += d;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                depth_m[i] = sum / n as f32;
            }
        }
    }
    (depth_m, outside)
}

/// The authors' pre-processing on a window chosen by the caller instead of the fixed crop:
/// sampled to the network size first ([`sample_window`]), then the invalid mask, its 3×3
/// dilation, Navier–Stokes inpainting and the normalisation as in [`preprocess`]. Map pixels
/// outside the image are set in `invalid_mask`, so post-processing zeroes their quality like a
/// hole's and no grasp is taken where the camera sees nothing.
pub fn preprocess_window(
    depth: &DepthImage,
    window: &ViewWindow,
    cfg: &PreprocessConfig,
) -> Result<Preprocessed, GraspError> {
    let ok = |v: f64| v.is_finite();
    if !(ok(window.centre_px.x) && ok(window.centre_px.y) && ok(window.side_px))
        || window.side_px < 1.0
        || !is_valid_depth(window.background_m)
    {
        return Err(GraspError::InvalidInput(format!(
            "window centre ({}, {}) px, side {} px, background {} m: need finite values, a side \
             of at least 1 px and a positive background depth",
            window.centre_px.x, window.centre_px.y, window.side_px, window.background_m
        )));
    }
    if cfg.out_size_px == 0 {
        return Err(GraspError::InvalidInput(
            "the output size must be positive".into(),
        ));
    }
    check_depth_buffer(depth)?;
    // A side beyond 100 000 px is no image a camera makes; `as` would saturate anyway.
    let side = window.side_px.round().min(1e5) as u32;
    let corner = |c: f64| (c + 0.5 - side as f64 / 2.0).round().clamp(-1e6, 1e6) as i32;
    let crop = CropWindow {
        x0_px: corner(window.centre_px.x),
        y0_px: corner(window.centre_px.y),
        size_px: side,
        out_size_px: cfg.out_size_px,
        rotation_rad: window.rotation_rad,
    };
    let (sampled, outside) = sample_window(depth, &crop, window.background_m);
    if sampled
        .iter()
        .zip(&outside)
        .all(|(&d, &o)| o == 1 || !is_valid_depth(d))
    {
        return Err(GraspError::NoValidDepth);
    }
    let n = cfg.out_size_px as usize;
    let mut bordered = Mat::default();
    core::copy_make_border(
        &mat_view(n, n, &sampled)?,
        &mut bordered,
        1,
        1,
        1,
        1,
        BORDER_REFLECT_101,
        Scalar::default(),
    )
    .map_err(GraspError::opencv("copyMakeBorder"))?;
    let (depth_m, mut invalid) = fill_holes(&bordered, cfg)?;
    // The image's edge, where the padding meets the measured depth, is a step GG-CNN takes for
    // an object's side: no grasp within a margin of it. Nor on the table itself (a table's
    // far edge is such a step too): only on what stands above the background.
    let near_outside: Vec<u8> = mat_to_vec(&dilate_square(
        &mat_from(n, n, &outside)?,
        IMAGE_EDGE_MARGIN_PX,
    )?)?;
    let table_m = window.background_m - MIN_OBJECT_HEIGHT_M;
    for ((m, &o), &d) in invalid.iter_mut().zip(&near_outside).zip(&sampled) {
        *m |= o | u8::from(d >= table_m);
    }
    Ok(Preprocessed {
        crop,
        input: normalise_input(&depth_m),
        invalid_mask: invalid,
        depth_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_depth(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> DepthImage {
        let mut d = DepthImage::new(w, h);
        for v in 0..h {
            for u in 0..w {
                d.data_m[(v * w + u) as usize] = f(u, v);
            }
        }
        d
    }

    #[test]
    fn a_window_past_the_image_is_padded_with_the_background_and_masked() {
        // A plane at 0.5 m with a 0.45 m square in the middle; a 900 px window on the 640×480
        // image: 3 image px per map px, the map's border band outside the image.
        let d = plane_depth(640, 480, |u, v| {
            if (300..340).contains(&u) && (220..260).contains(&v) {
                0.45
            } else {
                0.5
            }
        });
        let w = ViewWindow {
            centre_px: nalgebra::Point2::new(319.5, 239.5),
            side_px: 900.0,
            background_m: 0.55,
            rotation_rad: 0.0,
        };
        let p = preprocess_window(&d, &w, &PreprocessConfig::default()).unwrap();
        assert_eq!(
            (p.crop.x0_px, p.crop.y0_px, p.crop.size_px),
            (-130, -210, 900)
        );
        let at = |c: usize, r: usize| (p.depth_m[r * 300 + c], p.invalid_mask[r * 300 + c]);
        // Outside the image: the background, masked.
        assert_eq!(at(10, 20), (0.55, 1));
        assert_eq!(at(150, 10), (0.55, 1));
        // Inside: the table, and the square's centre, unmasked.
        let (z, m) = at(100, 150);
        assert!((z - 0.5).abs() < 1e-6 && m == 0, "{z} {m}");
        let (z, m) = at(150, 150);
        assert!((z - 0.45).abs() < 1e-6 && m == 0, "{z} {m}");
        // The map pixel maps back onto the image pixel it sampled.
        let uv = p.crop.map_to_image(150.0, 150.0);
        // Map pixel 150 averages image pixels 320..=322 (from −130 + 3·150).
        assert!(
            (uv.x - 321.0).abs() < 1e-9 && (uv.y - 241.0).abs() < 1e-9,
            "{uv}"
        );
        // A window smaller than the map (upsampled) and nonsense windows.
        let small = ViewWindow {
            side_px: 150.0,
            ..w
        };
        let p = preprocess_window(&d, &small, &PreprocessConfig::default()).unwrap();
        assert!(p.invalid_mask.iter().all(|&m| m == 0));
        for bad in [
            ViewWindow { side_px: 0.5, ..w },
            ViewWindow {
                side_px: f64::NAN,
                ..w
            },
            ViewWindow {
                background_m: 0.0,
                ..w
            },
        ] {
            assert!(matches!(
                preprocess_window(&d, &bad, &PreprocessConfig::default()),
                Err(GraspError::InvalidInput(_))
            ));
        }
        assert_eq!(background_depth_m(&d), Some(0.5));
    }

    #[test]
    fn a_turned_window_maps_its_pixels_and_angles_into_the_image() {
        let crop = CropWindow {
            x0_px: 100,
            y0_px: 50,
            size_px: 300,
            out_size_px: 300,
            rotation_rad: std::f64::consts::FRAC_PI_2,
        };
        // The centre stays; map +u points up the image (counter-clockwise as displayed).
        let c = crop.map_to_image(149.5, 149.5);
        assert!(
            (c.x - 249.5).abs() < 1e-9 && (c.y - 199.5).abs() < 1e-9,
            "{c}"
        );
        let right = crop.map_to_image(159.5, 149.5) - c;
        assert!(
            right.x.abs() < 1e-9 && (right.y + 10.0).abs() < 1e-9,
            "{right}"
        );
        let down = crop.map_to_image(149.5, 159.5) - c;
        assert!(
            (down.x - 10.0).abs() < 1e-9 && down.y.abs() < 1e-9,
            "{down}"
        );
        // Angles turn with the window and wrap into (−π/2, π/2].
        let half = std::f64::consts::FRAC_PI_2;
        assert!((crop.map_angle_to_image(0.0) - half).abs() < 1e-12);
        assert!((crop.map_angle_to_image(0.3) - (0.3 - half)).abs() < 1e-12);
        // A turned window samples the scene turned: a bar along the image rows lies along the
        // map's columns.
        let d = plane_depth(
            640,
            480,
            |_, v| if (235..245).contains(&v) { 0.45 } else { 0.5 },
        );
        let w = ViewWindow {
            centre_px: nalgebra::Point2::new(319.5, 239.5),
            side_px: 300.0,
            background_m: 0.5,
            rotation_rad: half,
        };
        let p = preprocess_window(&d, &w, &PreprocessConfig::default()).unwrap();
        assert!((p.depth_m[20 * 300 + 150] - 0.45).abs() < 1e-6);
        assert!((p.depth_m[150 * 300 + 20] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn crop_is_centred_shifted_and_clamped() {
        let cfg = PreprocessConfig::default();
        let c = crop_window(640, 480, &cfg);
        assert_eq!((c.x0_px, c.y0_px, c.size_px), (170, 50, 300));
        let c = crop_window(300, 300, &cfg);
        assert_eq!((c.x0_px, c.y0_px, c.size_px), (0, 0, 300));
        let c = crop_window(200, 250, &cfg);
        assert_eq!((c.x0_px, c.y0_px, c.size_px), (0, 0, 200));
        assert!((c.image_px_per_map_px() - 200.0 / 300.0).abs() < 1e-12);
    }

    #[test]
    fn lane_reductions_match_plain_ones() {
        // 8 lanes and a remainder; the largest magnitude negative and in the remainder.
        let v: Vec<f32> = (0..91)
            .map(|i| ((i * 37) % 19) as f32 * 0.1 - 0.9)
            .collect();
        let mut w = v.clone();
        w[90] = -4.5;
        for x in [&v, &w] {
            assert_eq!(max_abs(x), x.iter().fold(0.0f32, |a, v| a.max(v.abs())));
            let plain = x.iter().map(|&v| v as f64).sum::<f64>() / x.len() as f64;
            assert!((mean_f64(x) - plain).abs() < 1e-15);
        }
        assert_eq!(max_abs(&[]), 0.0);
    }

    #[test]
    fn invalid_mask_marks_nan_inf_and_non_positive() {
        let m = invalid_mask(&[0.5, f32::NAN, f32::INFINITY, 0.0, -1.0, 1e-3]);
        assert_eq!(m, vec![0, 1, 1, 1, 1, 0]);
    }

    #[test]
    fn dilation_grows_a_pixel_to_3x3() {
        let mut m = vec![0u8; 7 * 7];
        m[3 * 7 + 3] = 1;
        let d: Vec<u8> = mat_to_vec(&dilate_3x3(&mat_from(7, 7, &m).unwrap()).unwrap()).unwrap();
        for r in 0..7 {
            for c in 0..7 {
                let want = u8::from((2..=4).contains(&r) && (2..=4).contains(&c));
                assert_eq!(d[r * 7 + c], want, "({r},{c})");
            }
        }
    }

    #[test]
    fn inpaint_fills_a_nan_hole_in_a_ramp() {
        // A plane tilted along u; a 6x6 NaN hole must come back close to the plane.
        let d = plane_depth(40, 40, |u, v| {
            if (15..21).contains(&u) && (15..21).contains(&v) {
                f32::NAN
            } else {
                0.5 + 0.002 * u as f32
            }
        });
        let depth = mat_from(40, 40, &d.data_m).unwrap();
        let mask = dilate_3x3(&mat_from(40, 40, &invalid_mask(&d.data_m)).unwrap()).unwrap();
        let filled: Vec<f32> = mat_to_vec(&inpaint_ns(&depth, &mask, 1.0).unwrap()).unwrap();
        for v in 14..22 {
            for u in 14..22 {
                let got = filled[v * 40 + u];
                let want = 0.5 + 0.002 * u as f32;
                assert!(
                    got.is_finite() && (got - want).abs() < 0.01,
                    "({u},{v}) {got} vs {want}"
                );
            }
        }
        // Unmasked pixels are untouched.
        assert!((filled[5 * 40 + 5] - (0.5 + 0.01)).abs() < 1e-6);
    }

    #[test]
    fn border_is_stripped_and_area_resize_averages_blocks() {
        // A 4×4 ramp inside a border of −1s.
        let bordered: Vec<f32> = (0..36)
            .map(|i| {
                let (r, c) = (i / 6, i % 6);
                if (1..5).contains(&r) && (1..5).contains(&c) {
                    ((r - 1) * 4 + c - 1) as f32
                } else {
                    -1.0
                }
            })
            .collect();
        let m = mat_from(6, 6, &bordered).unwrap();
        let same: Vec<f32> = strip_border_resized(&m, 4, imgproc::INTER_AREA).unwrap();
        assert_eq!(same, (0..16).map(|i| i as f32).collect::<Vec<_>>());
        // Mean of each 2x2 block.
        let half: Vec<f32> = strip_border_resized(&m, 2, imgproc::INTER_AREA).unwrap();
        assert_eq!(half, vec![2.5, 4.5, 10.5, 12.5]);
    }

    #[test]
    fn normalise_subtracts_mean_and_clips() {
        let out = normalise_input(&[0.0, 1.0, 2.0, 5.0]);
        // mean 2: [-2, -1, 0, 3] clipped.
        assert_eq!(out, vec![-1.0, -1.0, 0.0, 1.0]);
    }

    #[test]
    fn preprocess_rejects_all_invalid_and_bad_buffers() {
        let d = DepthImage::new(320, 320);
        assert!(matches!(
            preprocess(&d, &PreprocessConfig::default()),
            Err(GraspError::NoValidDepth)
        ));
        let mut bad = plane_depth(320, 320, |_, _| 0.5);
        bad.data_m.pop();
        assert!(matches!(
            preprocess(&bad, &PreprocessConfig::default()),
            Err(GraspError::InvalidInput(_))
        ));
    }

    #[test]
    fn preprocess_valid_frame_is_plain_mean_subtraction() {
        let d = plane_depth(640, 480, |u, v| {
            0.4 + 0.0005 * (u as f32) + 0.0002 * (v as f32)
        });
        let p = preprocess(&d, &PreprocessConfig::default()).unwrap();
        assert!(p.invalid_mask.iter().all(|&m| m == 0));
        let c = p.crop;
        let mut mean = 0.0f64;
        for r in 0..300 {
            for col in 0..300 {
                let want = d.at((c.x0_px + col) as u32, (c.y0_px + r) as u32);
                assert!((p.depth_m[r as usize * 300 + col as usize] - want).abs() < 1e-6);
                mean += want as f64;
            }
        }
        mean /= 90000.0;
        let want = d.at(c.x0_px as u32, c.y0_px as u32) - mean as f32;
        assert!((p.input[0] - want).abs() < 1e-5);
    }
}
