//! The arm's recent states from the 1 kHz side to the 30 Hz side: a fixed ring written by one
//! thread (the control callback) and read by any, without locks or allocation. The camera side
//! needs the pose at each frame's exposure, which lies tens of milliseconds back and may be read
//! long after (perception takes longer than a frame), so a single "latest" slot is not enough.
//!
//! Each slot is a seqlock over atomics: the writer marks it odd while writing and even when
//! done; a reader keeps a sample only if it saw the same even mark before and after.

use hal::arm::DOF;
use hal::panda;
use nalgebra::Isometry3;
use std::sync::atomic::{fence, AtomicU64, Ordering};

/// Slots kept: 1 s of history at 1 kHz.
pub const RING_LEN: usize = 1024;

/// One sampled state on the run's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    pub t_s: f64,
    pub q_rad: [f64; DOF],
    pub dq_rad_s: [f64; DOF],
}

impl StateSample {
    /// End-effector pose from the project's kinematics (as [`hal::panda_backend`] reports it).
    pub fn base_T_ee(&self) -> Isometry3<f64> {
        panda::base_T_ee(&self.q_rad)
    }
}

const FIELDS: usize = 1 + 2 * DOF;

struct Slot {
    seq: AtomicU64,
    fields: [AtomicU64; FIELDS],
}

/// Single-writer, many-reader ring of [`StateSample`]s. Allocate once (it is ~130 KB), share by
/// reference; only one thread may call [`StateRing::push`].
pub struct StateRing {
    slots: Box<[Slot]>,
    /// Samples pushed so far; the newest is at `(written - 1) % RING_LEN`.
    written: AtomicU64,
}

impl Default for StateRing {
    fn default() -> Self {
        Self::new()
    }
}

impl StateRing {
    pub fn new() -> Self {
        let slots = (0..RING_LEN)
            .map(|_| Slot {
                seq: AtomicU64::new(0),
                fields: std::array::from_fn(|_| AtomicU64::new(0)),
            })
            .collect();
        Self {
            slots,
            written: AtomicU64::new(0),
        }
    }

    /// Record a sample. Writer thread only; never blocks or allocates.
    pub fn push(&self, s: &StateSample) {
        let n = self.written.load(Ordering::Relaxed);
        let slot = &self.slots[(n % RING_LEN as u64) as usize];
        let seq = slot.seq.load(Ordering::Relaxed);
        slot.seq.store(seq + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        let values = std::iter::once(s.t_s)
            .chain(s.q_rad.iter().copied())
            .chain(s.dq_rad_s.iter().copied());
        for (f, v) in slot.fields.iter().zip(values) {
            f.store(v.to_bits(), Ordering::Relaxed);
        }
        slot.seq.store(seq + 2, Ordering::Release);
        self.written.store(n + 1, Ordering::Release);
    }

    /// Samples pushed so far.
    pub fn len(&self) -> u64 {
        self.written.load(Ordering::Acquire)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `k`-th sample ever pushed, if it is still in the ring and was not being overwritten.
    fn read(&self, k: u64) -> Option<StateSample> {
        let slot = &self.slots[(k % RING_LEN as u64) as usize];
        let before = slot.seq.load(Ordering::Acquire);
        if before % 2 == 1 {
            return None;
        }
        let mut v = [0.0; FIELDS];
        for (out, f) in v.iter_mut().zip(slot.fields.iter()) {
            *out = f64::from_bits(f.load(Ordering::Relaxed));
        }
        fence(Ordering::Acquire);
        let after = slot.seq.load(Ordering::Relaxed);
        // The slot's k-th use has seq 2(k / RING_LEN + 1) once written.
        let expected = 2 * (k / RING_LEN as u64 + 1);
        (before == after && before == expected).then(|| StateSample {
            t_s: v[0],
            q_rad: std::array::from_fn(|i| v[1 + i]),
            dq_rad_s: std::array::from_fn(|i| v[1 + DOF + i]),
        })
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<StateSample> {
        let n = self.len();
        (n > 0).then(|| self.read(n - 1)).flatten()
    }

    /// The retained sample closest in time to `t_s` (the arm pose at a frame's exposure).
    pub fn nearest(&self, t_s: f64) -> Option<StateSample> {
        let n = self.len();
        let oldest = n.saturating_sub(RING_LEN as u64 - 1);
        // Samples are pushed in time order: walk back from the newest while it gets closer.
        let mut best: Option<StateSample> = None;
        for k in (oldest..n).rev() {
            let Some(s) = self.read(k) else { continue };
            match best {
                Some(b) if (s.t_s - t_s).abs() > (b.t_s - t_s).abs() => break,
                _ => best = Some(s),
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64) -> StateSample {
        StateSample {
            t_s,
            q_rad: [t_s; DOF],
            dq_rad_s: [-t_s; DOF],
        }
    }

    #[test]
    fn keeps_the_last_second_and_finds_the_sample_nearest_in_time() {
        let ring = StateRing::new();
        assert!(ring.latest().is_none() && ring.nearest(0.0).is_none());
        for k in 0..3000 {
            ring.push(&sample(k as f64 * 0.001));
        }
        assert_eq!(ring.latest(), Some(sample(2.999)));
        assert_eq!(ring.nearest(2.5004).unwrap().t_s, 2.5);
        assert_eq!(ring.nearest(2.5006).unwrap().t_s, 2.501);
        // Older than the ring: the oldest retained sample.
        let oldest = ring.nearest(0.0).unwrap().t_s;
        assert!((oldest - (2.999 - (RING_LEN - 2) as f64 * 0.001)).abs() < 1e-9);
        assert_eq!(ring.nearest(10.0).unwrap().t_s, 2.999);
    }

    #[test]
    fn a_reader_racing_the_writer_never_sees_a_torn_sample() {
        // The writer runs until the reader has checked enough samples, so the race happens
        // whatever the scheduler does (a fixed write count can finish before the reader starts).
        let ring = StateRing::new();
        let stop = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| {
                let mut k = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    ring.push(&sample(k as f64));
                    k += 1;
                }
            });
            // Torn samples are collected, not asserted on the spot, so a failure still stops
            // the writer instead of hanging the scope.
            let (mut torn, mut distinct, mut last_t_s) = (Vec::new(), 0u64, f64::NAN);
            while distinct < 2_000 && torn.is_empty() {
                // The oldest samples (in the slots the writer overwrites next), each of which
                // must be the very sample asked for, and the newest.
                let n = ring.len();
                let oldest = n.saturating_sub(RING_LEN as u64);
                let reads = (oldest..(oldest + 4).min(n)).map(|k| (Some(k), ring.read(k)));
                for (k, x) in reads.chain([(None, ring.latest())]) {
                    let Some(x) = x else { continue };
                    let whole = x.q_rad.iter().all(|q| *q == x.t_s)
                        && x.dq_rad_s.iter().all(|v| *v == -x.t_s)
                        && k.is_none_or(|k| x.t_s == k as f64);
                    if !whole {
                        torn.push(x);
                    }
                    if x.t_s != last_t_s {
                        distinct += 1;
                        last_t_s = x.t_s;
                    }
                }
            }
            stop.store(true, Ordering::Relaxed);
            assert!(torn.is_empty(), "torn samples: {torn:?}");
        });
    }
}
