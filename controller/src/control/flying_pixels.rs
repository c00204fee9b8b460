//! Flying pixels: at a depth step, stereo matching mixes the two surfaces and a pixel or two
//! take a depth between them. Lifted to 3-D they hang along the occluding ray, a veil from an
//! object's far edge down to the table behind it, up to `height · tan(view angle)` outside the
//! object (5–8 mm on a 30 mm box seen from 0.38 m: a 70 mm wallet read 75–78 mm wide on the
//! height map and the open 80 mm hand fitted nowhere).
//!
//! Not in the paper (its GG-CNN input is inpainted and smoothed as a whole). A pixel is flying
//! when, along its row or column, it lies more than `jump_m` in depth from the surfaces on both
//! sides (each within two pixels, each flat over its next pixel to within half of `jump_m`): a
//! mix between two surfaces; or from the surface on one side with no depth on the other (the
//! stereo shadow beside an object hides the surface it mixed with). A slope is never flying
//! (its neighbours are not flat to half the step that two pixels make); a real edge pixel is
//! as deep as its own side.

use hal::DepthImage;

/// Which pixels of `depth` are flying (row-major, as `depth.data_m`); invalid pixels are not.
pub fn flying_pixel_mask(depth: &DepthImage, jump_m: f32) -> Vec<bool> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let d = &depth.data_m;
    let at = |u: isize, v: isize| -> Option<f32> {
        (u >= 0 && v >= 0 && (u as usize) < w && (v as usize) < h)
            .then(|| d[v as usize * w + u as usize])
            .filter(|z| z.is_finite() && *z > 0.0)
    };
    // The surface `k` = 1 or 2 pixels from (u, v) along (du, dv): its depth, if flat over the
    // pixel beyond it.
    let side = |u: isize, v: isize, du: isize, dv: isize, k: isize| -> Option<f32> {
        let near = at(u + k * du, v + k * dv)?;
        let beyond = at(u + (k + 1) * du, v + (k + 1) * dv)?;
        ((near - beyond).abs() <= jump_m / 2.0).then_some(near)
    };
    let mut mask = vec![false; w * h];
    for v in 0..h as isize {
        for u in 0..w as isize {
            let Some(z) = at(u, v) else { continue };
            mask[v as usize * w + u as usize] = [(1, 0), (0, 1)].iter().any(|&(du, dv)| {
                let deeper = |s: f32| s > z + jump_m;
                let nearer = |s: f32| s < z - jump_m;
                // Every clause below needs a pixel within two that is off by the jump: most
                // pixels (on a surface) have none and are done here.
                let off_near = [-2, -1, 1, 2]
                    .iter()
                    .any(|&k| at(u + k * du, v + k * dv).is_some_and(|s| deeper(s) || nearer(s)));
                if !off_near {
                    return false;
                }
                let a = [1, 2].map(|k| side(u, v, -du, -dv, k));
                let b = [1, 2].map(|k| side(u, v, du, dv, k));
                let any = |sides: &[Option<f32>; 2], f: &dyn Fn(f32) -> bool| {
                    sides.iter().flatten().any(|&s| f(s))
                };
                // No depth on a side within two pixels (the stereo shadow beside an object):
                // that side cannot vouch for the pixel either.
                let blind =
                    |k: isize| (1..=2).all(|j| at(u + k * j * du, v + k * j * dv).is_none());
                let off = |s: &[Option<f32>; 2]| any(s, &nearer) || any(s, &deeper);
                (any(&a, &nearer) && any(&b, &deeper))
                    || (any(&a, &deeper) && any(&b, &nearer))
                    || (off(&a) && blind(1))
                    || (off(&b) && blind(-1))
            });
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(depths: &[f32]) -> DepthImage {
        DepthImage {
            width: depths.len() as u32,
            height: 1,
            data_m: depths.to_vec(),
        }
    }

    fn flying(depths: &[f32]) -> Vec<usize> {
        flying_pixel_mask(&row(depths), 0.004)
            .iter()
            .enumerate()
            .filter_map(|(i, &f)| f.then_some(i))
            .collect()
    }

    #[test]
    fn a_mixed_pixel_at_a_step_is_flying_and_the_step_is_not() {
        // A 30 mm step: top at 0.35 m, table at 0.38 m.
        let step = [0.35, 0.35, 0.35, 0.35, 0.38, 0.38, 0.38, 0.38];
        assert!(flying(&step).is_empty());
        // One pixel mixed halfway; then two (both sides of the step).
        let one = [0.35, 0.35, 0.35, 0.35, 0.365, 0.38, 0.38, 0.38];
        assert_eq!(flying(&one), vec![4]);
        let two = [0.35, 0.35, 0.35, 0.357, 0.371, 0.38, 0.38, 0.38];
        assert_eq!(flying(&two), vec![3, 4]);
        // Mixed beside the stereo shadow (no depth on the other side), on either side of it.
        let shadow = [
            0.35,
            0.35,
            0.35,
            0.365,
            f32::NAN,
            f32::NAN,
            0.372,
            0.38,
            0.38,
        ];
        assert_eq!(flying(&shadow), vec![3, 6]);
        // A mix within the threshold of its own surface stays (and lies on it).
        let slight = [0.35, 0.35, 0.35, 0.35, 0.353, 0.38, 0.38, 0.38];
        assert!(flying(&slight).is_empty());
        // Along a column as along a row.
        let col = DepthImage {
            width: 1,
            height: 8,
            data_m: one.to_vec(),
        };
        assert_eq!(
            flying_pixel_mask(&col, 0.004)
                .iter()
                .filter(|&&f| f)
                .count(),
            1
        );
    }

    #[test]
    fn a_slope_noise_and_holes_are_not_flying() {
        // A surface seen at a grazing angle: 3 mm deeper each pixel, never flat.
        let slope: Vec<f32> = (0..10).map(|i| 0.30 + 0.003 * i as f32).collect();
        assert!(flying(&slope).is_empty());
        // A gentle slope with 1 mm steps (quantisation) and noise.
        let noisy = [0.300, 0.301, 0.301, 0.302, 0.303, 0.303, 0.304, 0.305];
        assert!(flying(&noisy).is_empty());
        // A step across a hole.
        let holes = [0.35, 0.35, 0.35, f32::NAN, 0.38, 0.38, 0.38];
        assert!(flying(&holes).is_empty());
        assert!(flying(&[]).is_empty());
    }
}
