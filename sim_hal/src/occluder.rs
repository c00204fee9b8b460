//! Partial occlusion of the object: an opaque card that appears over it mid-trial, as a hand or
//! a tool reaching over the object would. It is seen (colour and depth), never touched: the
//! fingers and the object's motion ignore it.

use crate::objects::{Object, Shape};
use crate::texture::{self, TextureStyle};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How far the card reaches past the object's outline on the covered side and across (m).
const OVERHANG_M: f64 = 0.01;
const THICKNESS_M: f64 = 0.002;

/// The card and where it sits relative to the object.
#[derive(Debug, Clone)]
pub struct Occluder {
    /// Frames exposed from this time on (s) see the card …
    pub from_s: f64,
    /// … until this time (s; infinite: it stays).
    pub until_s: f64,
    pub card: Object,
    pub obj_T_card: Isometry3<f64>,
}

impl Occluder {
    /// A card `height_m` above `object`'s top hiding `cover_fraction` of its footprint, measured
    /// from one of its four sides (chosen by `seed`) inwards along the object's x or y axis.
    pub fn new(
        object: &Object,
        from_s: f64,
        cover_fraction: f64,
        height_m: f64,
        seed: u64,
    ) -> Result<Self, String> {
        if !(from_s.is_finite() && from_s >= 0.0) {
            return Err(format!("occluder_from_s = {from_s} must be a time ≥ 0 s"));
        }
        if !(cover_fraction > 0.0 && cover_fraction <= 1.0) {
            return Err(format!(
                "occluder_cover_fraction = {cover_fraction} must be in (0, 1]"
            ));
        }
        if !(height_m.is_finite() && height_m > 0.0 && height_m <= 0.2) {
            return Err(format!(
                "occluder_height_m = {height_m} must be in (0, 0.2] m above the object"
            ));
        }
        let [lo, hi] = object.shape.local_aabb_m();
        let half = [lo.x.abs().max(hi.x.abs()), lo.y.abs().max(hi.y.abs())];
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0cc1_0de5);
        let axis = rng.gen_range(0..2usize);
        let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        let other = 1 - axis;
        let mut size_m = [0.0; 3];
        let mut centre_m = [0.0; 3];
        size_m[axis] = 2.0 * half[axis] * cover_fraction + OVERHANG_M;
        centre_m[axis] = sign * (half[axis] * (1.0 - cover_fraction) + 0.5 * OVERHANG_M);
        size_m[other] = 2.0 * (half[other] + OVERHANG_M);
        size_m[2] = THICKNESS_M;
        centre_m[2] = object.shape.height_m() + height_m;
        let t = |k: u64, w: f64, h: f64| {
            texture::generate(TextureStyle::Plain, w, h, 2000.0, seed ^ (k << 40))
        };
        let card = Object::new(
            "occluder",
            Shape::Box { size_m },
            vec![
                t(1, size_m[0], size_m[1]),
                t(2, size_m[1], size_m[2]),
                t(3, size_m[1], size_m[2]),
                t(4, size_m[0], size_m[2]),
                t(5, size_m[0], size_m[2]),
            ],
            false,
        );
        Ok(Self {
            from_s,
            until_s: f64::INFINITY,
            card,
            obj_T_card: Isometry3::translation(centre_m[0], centre_m[1], centre_m[2]),
        })
    }

    /// Whether a frame exposed at `t_s` sees the card.
    pub fn active_at(&self, t_s: f64) -> bool {
        t_s >= self.from_s && t_s < self.until_s
    }

    /// The card taken away `for_s` after it appeared.
    pub fn lasting(mut self, for_s: Option<f64>) -> Result<Self, String> {
        if let Some(d) = for_s {
            if !(d.is_finite() && d > 0.0) {
                return Err(format!("occluder_for_s = {d} must be a positive time in s"));
            }
            self.until_s = self.from_s + d;
        }
        Ok(self)
    }
}
