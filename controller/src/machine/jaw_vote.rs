//! The jaw direction to approach with, as the strongest of the directions the synthesiser has
//! proposed lately. GG-CNN's angle at the tracked grasp flips between modes from frame to frame
//! (on a wallet between across and along it, on a cube between its two face pairs); those modes
//! lie 90° apart, where an average of doubled angles cancels to the diagonal between them, the
//! one direction that grasps neither. A vote keeps the mode the frames agree on.

use std::f64::consts::PI;

/// Bins over the directions modulo π.
const BINS: usize = 36;

/// A decaying, quality-weighted histogram of jaw directions (radians modulo π).
#[derive(Debug, Clone, PartialEq)]
pub struct JawVote {
    votes: [f64; BINS],
    /// Share of the old votes kept per new one.
    decay: f64,
}

impl JawVote {
    pub fn new(decay: f64) -> Self {
        Self {
            votes: [0.0; BINS],
            decay,
        }
    }

    /// Adds direction `phi_rad` (any multiple of π apart is the same) with `weight`, split
    /// linearly between the two nearest bin centres; older votes fade by `decay`.
    pub fn add(&mut self, phi_rad: f64, weight: f64) {
        if !(phi_rad.is_finite() && weight.is_finite() && weight > 0.0) {
            return;
        }
        self.votes.iter_mut().for_each(|v| *v *= self.decay);
        let x = phi_rad.rem_euclid(PI) / PI * BINS as f64 - 0.5;
        let lo = x.floor();
        let frac = x - lo;
        let lo = (lo as i64).rem_euclid(BINS as i64) as usize;
        self.votes[lo] += weight * (1.0 - frac);
        self.votes[(lo + 1) % BINS] += weight * frac;
    }

    /// The strongest direction in [0, π): the circular mean (of doubled angles) of the
    /// strongest bin and its two neighbours on each side. `None` before any vote.
    pub fn mode(&self) -> Option<f64> {
        let (best, &w) = self
            .votes
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))?;
        if w <= 0.0 {
            return None;
        }
        let (mut c, mut s) = (0.0, 0.0);
        for k in -2i64..=2 {
            let i = (best as i64 + k).rem_euclid(BINS as i64) as usize;
            let doubled = 2.0 * (i as f64 + 0.5) * PI / BINS as f64;
            c += self.votes[i] * doubled.cos();
            s += self.votes[i] * doubled.sin();
        }
        Some((s.atan2(c) / 2.0).rem_euclid(PI))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        let d = (a - b).rem_euclid(PI);
        // Within 0.5°: the mode is read off 5° bins.
        d.min(PI - d) < 0.5f64.to_radians()
    }

    #[test]
    fn two_modes_ninety_degrees_apart_give_the_stronger_not_the_diagonal() {
        let mut v = JawVote::new(0.9);
        // Alternating 0.3 rad (quality 0.9) and 0.3 + π/2 (quality 0.6).
        for k in 0..20 {
            if k % 2 == 0 {
                v.add(0.3, 0.9);
            } else {
                v.add(0.3 + PI / 2.0, 0.6);
            }
        }
        let m = v.mode().unwrap();
        assert!((m - 0.3).abs() < 0.03, "{m}");
    }

    #[test]
    fn directions_are_modulo_pi_and_votes_fade() {
        let mut v = JawVote::new(0.5);
        assert_eq!(v.mode(), None);
        v.add(-0.2 + PI, 1.0); // the same as −0.2
        let m = v.mode().unwrap();
        assert!(close(m, -0.2), "{m}");
        // A direction seen repeatedly later takes over as the old votes fade.
        for _ in 0..4 {
            v.add(1.2, 0.4);
        }
        assert!(close(v.mode().unwrap(), 1.2), "{:?}", v.mode());
        // Non-finite input and non-positive weights are ignored.
        let before = v.clone();
        v.add(f64::NAN, 1.0);
        v.add(0.5, 0.0);
        assert_eq!(v, before);
    }
}
