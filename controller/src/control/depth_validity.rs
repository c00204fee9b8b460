//! When is range data valid (paper §III-C)? The D415 returns NaN below its ~16 cm minimum range;
//! rather than count NaNs and pick a threshold, the paper deems depth invalid as soon as the
//! object is sensed within 25 cm. Here that test is made around the current grasp point, and a
//! mostly-NaN neighbourhood (the object already too close, or a dropout) counts as invalid too.

use hal::DepthImage;
use nalgebra::Point2;

/// The verdict for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthValidity {
    pub valid: bool,
    /// A low percentile (the near side) of the valid depths around the grasp point.
    pub object_depth_m: Option<f64>,
    /// Share of pixels in the window without valid depth.
    pub invalid_fraction: f64,
}

/// Paper §III-C: depth is valid when the object, sensed in a `radius_px` window around
/// `grasp_px`, is farther than `min_valid_range_m` (25 cm) and at most `max_invalid_fraction` of
/// the window is NaN. The object distance is the 10th percentile of the window's valid depths,
/// so a few far background pixels do not hide a near object.
pub fn depth_validity(
    depth: &DepthImage,
    grasp_px: &Point2<f64>,
    radius_px: u32,
    min_valid_range_m: f64,
    max_invalid_fraction: f64,
) -> DepthValidity {
    let invalid = DepthValidity {
        valid: false,
        object_depth_m: None,
        invalid_fraction: 1.0,
    };
    if !(grasp_px.x.is_finite() && grasp_px.y.is_finite()) || depth.width == 0 || depth.height == 0
    {
        return invalid;
    }
    let (w, h) = (depth.width as i64, depth.height as i64);
    let (cu, cv, r) = (
        grasp_px.x.round() as i64,
        grasp_px.y.round() as i64,
        radius_px as i64,
    );
    let mut vals = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    let mut total = 0usize;
    for v in (cv - r).max(0)..=(cv + r).min(h - 1) {
        for u in (cu - r).max(0)..=(cu + r).min(w - 1) {
            total += 1;
            let d = depth.data_m[(v * w + u) as usize];
            if d.is_finite() && d > 0.0 {
                vals.push(d as f64);
            }
        }
    }
    if total == 0 {
        return invalid;
    }
    let invalid_fraction = 1.0 - vals.len() as f64 / total as f64;
    if vals.is_empty() {
        return DepthValidity {
            invalid_fraction,
            ..invalid
        };
    }
    vals.sort_by(f64::total_cmp);
    let near = vals[vals.len() / 10];
    DepthValidity {
        valid: near >= min_valid_range_m && invalid_fraction <= max_invalid_fraction,
        object_depth_m: Some(near),
        invalid_fraction,
    }
}

/// Whether something fills the view nearer than the camera measures (the arm started low over
/// an object: no depth on it, so no grasp either): at least `fraction` of the image's centre
/// (the middle half of its width and height) has no depth, while at least half of the rest
/// does. A frame with no depth anywhere (a failed depth stream) is not this: nothing says
/// which way is away.
pub fn too_near_in_view(depth: &DepthImage, fraction: f64) -> bool {
    let (w, h) = (depth.width as usize, depth.height as usize);
    if depth.data_m.len() != w * h || w < 4 || h < 4 {
        return false;
    }
    let centre =
        |u: usize, v: usize| (w / 4..w - w / 4).contains(&u) && (h / 4..h - h / 4).contains(&v);
    // [centre, rest] × [pixels, pixels without depth]; every other pixel is plenty.
    let mut counts = [[0usize; 2]; 2];
    for v in (0..h).step_by(2) {
        for u in (0..w).step_by(2) {
            let z = depth.data_m[v * w + u];
            let c = &mut counts[usize::from(!centre(u, v))];
            c[0] += 1;
            c[1] += usize::from(!(z.is_finite() && z > 0.0));
        }
    }
    let share = |c: [usize; 2]| c[1] as f64 / c[0].max(1) as f64;
    share(counts[0]) >= fraction && share(counts[1]) <= 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(f: impl Fn(u32, u32) -> f32) -> DepthImage {
        let mut d = DepthImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                d.data_m[(v * 64 + u) as usize] = f(u, v);
            }
        }
        d
    }

    #[test]
    fn far_object_is_valid_near_object_is_not() {
        let c = Point2::new(32.0, 24.0);
        let far = depth_validity(&image(|_, _| 0.3), &c, 5, 0.25, 0.5);
        assert!(far.valid && far.object_depth_m == Some(0.3f32 as f64));
        let near = depth_validity(&image(|_, _| 0.22), &c, 5, 0.25, 0.5);
        assert!(!near.valid);
        // A near object patch on a far table: the low percentile sees the object.
        let patch = depth_validity(
            &image(|u, _| if u < 30 { 0.2 } else { 0.5 }),
            &c,
            5,
            0.25,
            0.5,
        );
        assert!(!patch.valid, "{patch:?}");
    }

    #[test]
    fn mostly_nan_or_bad_input_is_invalid() {
        let c = Point2::new(32.0, 24.0);
        let holes = depth_validity(
            &image(|u, v| if (u + v) % 4 == 0 { 0.3 } else { f32::NAN }),
            &c,
            5,
            0.25,
            0.5,
        );
        assert!(!holes.valid && holes.invalid_fraction > 0.7);
        assert!(
            !depth_validity(
                &image(|_, _| 0.3),
                &Point2::new(f64::NAN, 1.0),
                5,
                0.25,
                0.5
            )
            .valid
        );
        assert!(
            !depth_validity(&image(|_, _| 0.3), &Point2::new(500.0, 500.0), 5, 0.25, 0.5).valid
        );
    }

    #[test]
    fn an_object_filling_the_centre_without_depth_is_too_near_a_dead_stream_is_not() {
        // A 40 x 30 hole in the middle of a 64 x 48 table: the centre (32 x 24) has no depth.
        let object = |u: u32, v: u32| (12..52).contains(&u) && (9..39).contains(&v);
        let near = image(|u, v| if object(u, v) { f32::NAN } else { 0.2 });
        assert!(too_near_in_view(&near, 0.5));
        // The same object seen (with depth), a small hole, no depth anywhere, zeros as no depth.
        assert!(!too_near_in_view(
            &image(|u, v| if object(u, v) { 0.13 } else { 0.2 }),
            0.5
        ));
        let small = |u: u32, v: u32| (28..36).contains(&u) && (20..28).contains(&v);
        assert!(!too_near_in_view(
            &image(|u, v| if small(u, v) { f32::NAN } else { 0.2 }),
            0.5
        ));
        assert!(!too_near_in_view(&image(|_, _| f32::NAN), 0.5));
        assert!(too_near_in_view(
            &image(|u, v| if object(u, v) { 0.0 } else { 0.2 }),
            0.5
        ));
        // Half the centre: too near at 0.5, not at 0.6.
        let half = image(|u, v| {
            if object(u, v) && u < 32 {
                f32::NAN
            } else {
                0.2
            }
        });
        assert!(too_near_in_view(&half, 0.5) && !too_near_in_view(&half, 0.6));
        assert!(!too_near_in_view(&DepthImage::new(0, 0), 0.5));
    }
}
