//! Whether the open hand fits over a grasp, checked on the height map of the depth frame.
//!
//! Not in the paper: GG-CNN scores a grasp by the local shape of the depth image and knows
//! nothing of the hand. A Franka Hand's fingers are 8 mm thick and open to 80 mm; a finger that
//! comes down on the object knocks it away, and a jaw laid along an object's long side closes on
//! nothing. Before a grasp is approached, the hand is laid over the height map: the fingers must
//! come down beside the object (with clearance, and a few millimetres lower than the goal, where
//! the servo's descent may dip; the grasp is raised a little where they need it), the hand body
//! must clear it, the object's chord between the fingers must be centred, and the faces the pads
//! close on must lie within the friction cone. Where GG-CNN's grasp fails that, the nearest jaw
//! direction (and a small sideways shift) that passes is taken, one whose faces are squarer to
//! the jaw first; where none does, GG-CNN's grasp is kept as it is.
//!
//! Limits: the map holds the top surface seen from the camera, so overhangs and undercut walls
//! are not seen, and what the camera cannot see (the shadow beside a tall object) counts as
//! table.

use crate::control::flying_pixels::flying_pixel_mask;
use hal::panda::{
    FINGER_LENGTH_M, FINGER_THICKNESS_M, FINGER_WIDTH_M, HAND_BODY_SIZE_M, HAND_MAX_WIDTH_M,
};
use hal::{DepthImage, Intrinsics};
use nalgebra::{Isometry3, Point3, Vector2};
use serde::{Deserialize, Serialize};

/// How the hand is fitted over a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandFitConfig {
    /// Check (and mend) each grasp against the hand; off: GG-CNN's grasp as it is.
    pub enabled: bool,
    /// Room each finger needs between its pad and the object, and around its other sides (m).
    pub clearance_m: f64,
    /// Where nothing fits with `clearance_m`, the search is repeated with this smaller room (at
    /// most `clearance_m`): an object barely narrower than the open hand (a 7 cm wallet in the
    /// 8 cm hand) fits only within a few degrees of across it, where a tight fit still beats the
    /// synthesiser's unchecked grasp, which may lie along it.
    pub tight_clearance_m: f64,
    /// How far below its goal the servo's descent may take the hand before it settles (m): the
    /// fingers and the hand body must clear what lies under them that much lower (on the tuning
    /// meshes the descent dipped 2–4 mm, and a finger or the body came down on a wider or
    /// taller part beside the grasp).
    pub descent_dip_m: f64,
    /// Where the fingers or the body need the grasp higher than the synthesiser's depth puts
    /// it, the grasp is raised by up to this (m), the pads' faces checked at the raised height.
    pub max_raise_m: f64,
    /// Cell of the height map (m).
    pub cell_m: f64,
    /// Largest turn of the jaw away from the synthesiser's direction tried, and the step (rad).
    pub max_turn_rad: f64,
    pub turn_step_rad: f64,
    /// Where no turn a `turn_step_rad` apart fits, the jaw is turned in these finer steps
    /// within one coarse step of the direction whose chord is narrowest (rad).
    pub fine_turn_step_rad: f64,
    /// Largest shift of the grasp across the jaw tried (m), in steps of a third of it.
    pub max_side_shift_m: f64,
    /// Until the hand has fitted on some frame, where nothing fits near the synthesiser's
    /// grasp the search is made once more with shifts across the jaw up to this (m, at least
    /// `max_side_shift_m`, in steps of a third of it) before the frame counts towards a
    /// refusal: on a long bar GG-CNN's peak can sit by an end, where the 20 mm pads find no
    /// face, with a fit a couple of centimetres along it ([`searches`]).
    pub unfitted_side_shift_m: f64,
    /// Steepest face the pads may close on, as a slope against the jaw's normal plane (below the
    /// friction coefficient, 0.4 for the Franka Hand's pads, to leave a margin for the map's
    /// noise).
    pub max_face_slope: f64,
    /// Faces within this slope (at most `max_face_slope`) are looked for first, over every
    /// turn, shift and clearance, and only where none is found those within `max_face_slope`:
    /// the map sees only the faces' tops, so a margin on them is some margin for what the pads
    /// meet below (tuning meshes, static: 82 → 85 of 100 grasped; the report meshes 79 → 78
    /// of 99, docs/meshes.md).
    pub preferred_face_slope: f64,
    /// Least share of the open hand's square (of half side [`open_reach_m`]) seen in the depth
    /// frame for the map to judge a grasp.
    pub min_seen_fraction: f64,
    /// The height map covers what the camera sees within this of it horizontally (m).
    pub map_reach_m: f64,
    /// A pixel this much (m) in depth from the surfaces beside it (on both sides, or on one with
    /// no depth on the other) is a flying pixel and left out of the map; a surface is flat to
    /// half of it (above the D415's noise and 1 mm steps).
    pub flying_jump_m: f64,
    /// Far up, the hand is tried on this many of the synthesiser's strongest peaks (≥ 1).
    pub candidates: usize,
    /// Where the map judged this many frames and found no fit on any (and none ever fitted),
    /// the approach ends refused at the handover instead of closing where the open hand cannot
    /// go (on a finger of it, or knocking the object); 0 never refuses.
    pub refuse_after_frames: u32,
}

/// Half the span of the fully open hand, outer face to outer face (m).
pub fn open_reach_m() -> f64 {
    HAND_MAX_WIDTH_M / 2.0 + FINGER_THICKNESS_M
}

impl Default for HandFitConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            clearance_m: 0.004,
            tight_clearance_m: 0.002,
            descent_dip_m: 0.004,
            max_raise_m: 0.01,
            cell_m: 0.001,
            max_turn_rad: std::f64::consts::FRAC_PI_2,
            turn_step_rad: 10f64.to_radians(),
            fine_turn_step_rad: 1f64.to_radians(),
            max_side_shift_m: 0.006,
            unfitted_side_shift_m: 0.03,
            max_face_slope: 0.3,
            preferred_face_slope: 0.2,
            min_seen_fraction: 0.7,
            map_reach_m: 0.4,
            flying_jump_m: 0.004,
            candidates: 10,
            refuse_after_frames: 5,
        }
    }
}

/// Height of a part that the fingers may brush without it counting as in the way (m).
const GRAZE_M: f64 = 0.001;
/// How far up the pads must overlap the object at the contacts (m).
const PAD_OVERLAP_M: f64 = 0.008;
/// Offsets across the jaw at which the pads' contact faces are sampled (m): the middle, and
/// 3 mm apart out to a millimetre inside the 20 mm finger's sides.
const FACE_OFFSETS_M: [f64; 7] = [0.0, -0.003, 0.003, -0.006, 0.006, -0.009, 0.009];

/// The highest surface point seen in each cell of a horizontal grid in the base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightMap {
    /// Base-frame x, y of the grid's first cell corner (m).
    origin_xy_m: Vector2<f64>,
    cell_m: f64,
    /// Cells along base x and y.
    nx: usize,
    ny: usize,
    /// Highest z per cell (m), row-major in y, NaN where nothing was seen.
    z_m: Vec<f32>,
    /// The height of what was not seen: the table (m).
    floor_z_m: f64,
}

impl HeightMap {
    /// The grid of `cfg.cell_m` cells over what `depth` sees within `cfg.map_reach_m`
    /// (horizontally) of the camera, filled from every valid pixel but the flying ones
    /// ([`flying_pixel_mask`] at `cfg.flying_jump_m`) lifted to the base frame; cells nothing
    /// fell in read as `floor_z_m`.
    pub fn from_depth(
        depth: &DepthImage,
        intr: &Intrinsics,
        base_T_cam: &Isometry3<f64>,
        cfg: &HandFitConfig,
        floor_z_m: f64,
    ) -> Self {
        let (reach_m, cell_m) = (cfg.map_reach_m, cfg.cell_m);
        let w = depth.width as usize;
        let cam_xy = base_T_cam.translation.vector.xy();
        let flying = flying_pixel_mask(depth, cfg.flying_jump_m as f32);
        let points = || {
            depth
                .data_m
                .iter()
                .enumerate()
                .filter(|(i, d)| d.is_finite() && **d > 0.0 && !flying[*i])
                .map(move |(i, &d)| {
                    let ray = intr.pixel_ray((i % w) as f64, (i / w) as f64);
                    base_T_cam * Point3::from(ray * d as f64)
                })
        };
        let (mut lo, mut hi) = (cam_xy, cam_xy);
        for p in points() {
            lo = lo.inf(&p.coords.xy());
            hi = hi.sup(&p.coords.xy());
        }
        let lo = lo.sup(&(cam_xy - Vector2::repeat(reach_m)));
        let hi = hi.inf(&(cam_xy + Vector2::repeat(reach_m)));
        let nx = (((hi.x - lo.x) / cell_m).ceil() as usize).max(1);
        let ny = (((hi.y - lo.y) / cell_m).ceil() as usize).max(1);
        let mut map = Self {
            origin_xy_m: lo,
            cell_m,
            nx,
            ny,
            z_m: vec![f32::NAN; nx * ny],
            floor_z_m,
        };
        for p in points() {
            if let Some(i) = map.cell(&p.coords.xy()) {
                let cell = &mut map.z_m[i];
                // NaN (nothing yet) or lower: this point is the cell's highest so far.
                if cell.is_nan() || *cell < p.z as f32 {
                    *cell = p.z as f32;
                }
            }
        }
        map
    }

    fn cell(&self, xy_m: &Vector2<f64>) -> Option<usize> {
        let c = (xy_m - self.origin_xy_m) / self.cell_m;
        let (cx, cy) = (c.x.floor(), c.y.floor());
        (cx >= 0.0 && cy >= 0.0 && cx < self.nx as f64 && cy < self.ny as f64)
            .then(|| cy as usize * self.nx + cx as usize)
    }

    /// The share of the cells within `half_m` (Chebyshev) of `xy_m` that something was seen
    /// in: below [`HandFitConfig::min_seen_fraction`] the map cannot judge a grasp there (a
    /// top nearer the camera than its depth range reads as nothing, i.e. as table).
    pub fn seen_fraction(&self, xy_m: &Vector2<f64>, half_m: f64) -> f64 {
        let (mut seen, mut all) = (0usize, 0usize);
        for dy in samples(-half_m, half_m, self.cell_m) {
            for dx in samples(-half_m, half_m, self.cell_m) {
                all += 1;
                let i = self.cell(&(xy_m + Vector2::new(dx, dy)));
                seen += usize::from(i.is_some_and(|i| !self.z_m[i].is_nan()));
            }
        }
        seen as f64 / all.max(1) as f64
    }

    /// Whether enough of the open hand's square about `xy_m` was seen for the map to judge a
    /// grasp there ([`HandFitConfig::min_seen_fraction`]).
    pub fn can_judge(&self, xy_m: &Vector2<f64>, cfg: &HandFitConfig) -> bool {
        self.seen_fraction(xy_m, open_reach_m()) >= cfg.min_seen_fraction
    }

    /// The surface height at base-frame `xy_m`: the cell's highest point, or the floor where
    /// nothing was seen (or outside the grid).
    pub fn z_at(&self, xy_m: &Vector2<f64>) -> f64 {
        match self.cell(xy_m).map(|i| self.z_m[i]) {
            Some(z) if !z.is_nan() => z as f64,
            _ => self.floor_z_m,
        }
    }
}

/// A vertical grasp the open hand fits over: its centre (base x, y), its jaw direction (the
/// angle of the jaw axis from base x, rad, modulo π), the object's chord between the fingers,
/// and the lowest TCP height at which the fingers and the hand body clear what the map holds
/// under them with [`HandFitConfig::descent_dip_m`] to spare (the grasp's height is smoothed
/// over frames, and the descent may dip below it: neither may come down on a wider or taller
/// part beside the grasp); above the synthesiser's height where they need it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandFit {
    pub centre_xy_m: Vector2<f64>,
    pub jaw_yaw_rad: f64,
    pub chord_m: f64,
    pub min_tcp_z_m: f64,
}

/// The fit nearest the grasp at `centre_xy_m` with jaw direction `jaw_yaw_rad` and the TCP at
/// `tcp_z_m`: jaw turns in order of size (of equal ones, the one nearer `prefer_yaw_rad`, e.g.
/// last frame's fit, first), then sideways shifts, each centred on the object's chord; all with
/// the full clearance first, then with the tight one; then the same with finer turns about the
/// narrowest chord; `None` if nothing tried fits. The whole search is made with faces within
/// `preferred_face_slope` first, then within `max_face_slope`.
pub fn fit_hand(
    map: &HeightMap,
    centre_xy_m: &Vector2<f64>,
    jaw_yaw_rad: f64,
    tcp_z_m: f64,
    prefer_yaw_rad: Option<f64>,
    cfg: &HandFitConfig,
) -> Option<HandFit> {
    let fit = |cfg: &HandFitConfig| {
        fit_hand_within(map, centre_xy_m, jaw_yaw_rad, tcp_z_m, prefer_yaw_rad, cfg)
    };
    let square = HandFitConfig {
        max_face_slope: cfg.preferred_face_slope.min(cfg.max_face_slope),
        ..*cfg
    };
    fit(&square).or_else(|| (square.max_face_slope < cfg.max_face_slope).then(|| fit(cfg))?)
}

/// The settings [`fit_hand`] is tried with, in order: `cfg`, and where nothing has fitted yet
/// (`unfitted`), `cfg` with shifts across the jaw up to `unfitted_side_shift_m`.
pub fn searches(cfg: &HandFitConfig, unfitted: bool) -> impl Iterator<Item = HandFitConfig> {
    let wide = HandFitConfig {
        max_side_shift_m: cfg.unfitted_side_shift_m,
        ..*cfg
    };
    let wider = unfitted && wide.max_side_shift_m > cfg.max_side_shift_m;
    std::iter::once(*cfg).chain(wider.then_some(wide))
}

/// [`fit_hand`] with faces within `cfg.max_face_slope`.
fn fit_hand_within(
    map: &HeightMap,
    centre_xy_m: &Vector2<f64>,
    jaw_yaw_rad: f64,
    tcp_z_m: f64,
    prefer_yaw_rad: Option<f64>,
    cfg: &HandFitConfig,
) -> Option<HandFit> {
    let steps = (cfg.max_turn_rad / cfg.turn_step_rad).round() as i64;
    let mut turns: Vec<f64> = (-steps..=steps)
        .map(|k| k as f64 * cfg.turn_step_rad)
        .collect();
    let off_preferred = |t: f64| {
        prefer_yaw_rad.map_or(0.0, |p| {
            let d = (jaw_yaw_rad + t - p).rem_euclid(std::f64::consts::PI);
            d.min(std::f64::consts::PI - d)
        })
    };
    turns.sort_by(|a, b| {
        let key = |t: f64| {
            (
                ((t.abs() / cfg.turn_step_rad).round()) as i64,
                off_preferred(t),
            )
        };
        let (ka, kb) = (key(*a), key(*b));
        ka.0.cmp(&kb.0).then(ka.1.total_cmp(&kb.1))
    });
    let yaws: Vec<f64> = turns.iter().map(|t| jaw_yaw_rad + t).collect();
    first_fit(map, centre_xy_m, &yaws, tcp_z_m, cfg).or_else(|| {
        // An object barely narrower than the open hand fits only within a few degrees of
        // square across it, which the coarse steps can step over: finer turns within a coarse
        // step of the coarse jaw direction whose chord is narrowest, narrowest chord first.
        let width = |turn: f64| {
            let yaw = jaw_yaw_rad + turn;
            let jaw = Vector2::new(yaw.cos(), yaw.sin());
            let across = Vector2::new(-jaw.y, jaw.x);
            chord(map, centre_xy_m, &jaw, &across, tcp_z_m, cfg).map(|(lo, hi)| hi - lo)
        };
        let narrowest = turns
            .iter()
            .filter_map(|&turn| Some((turn, width(turn)?)))
            .min_by(|a, b| a.1.total_cmp(&b.1))?
            .0;
        let fine = (cfg.turn_step_rad / cfg.fine_turn_step_rad).ceil() as i64;
        let mut fine_turns: Vec<(f64, f64)> = (1..fine)
            .flat_map(|k| [k, -k])
            .map(|k| narrowest + k as f64 * cfg.fine_turn_step_rad)
            .filter(|turn| turn.abs() <= cfg.max_turn_rad)
            .filter_map(|turn| Some((turn, width(turn)?)))
            .collect();
        // Stable: of equal chords, the turn nearer the narrowest coarse one first.
        fine_turns.sort_by(|a, b| a.1.total_cmp(&b.1));
        let fine_yaws: Vec<f64> = fine_turns.iter().map(|(t, _)| jaw_yaw_rad + t).collect();
        first_fit(map, centre_xy_m, &fine_yaws, tcp_z_m, cfg)
    })
}

/// The first of `yaws` (each with sideways shifts) the open hand fits over with the full
/// clearance, else the first with the tight one.
fn first_fit(
    map: &HeightMap,
    centre_xy_m: &Vector2<f64>,
    yaws: &[f64],
    tcp_z_m: f64,
    cfg: &HandFitConfig,
) -> Option<HandFit> {
    let shift = cfg.max_side_shift_m / 3.0;
    let sides = [
        0.0,
        shift,
        -shift,
        2.0 * shift,
        -2.0 * shift,
        3.0 * shift,
        -3.0 * shift,
    ];
    let tight = (cfg.tight_clearance_m < cfg.clearance_m).then_some(cfg.tight_clearance_m);
    for clearance_m in std::iter::once(cfg.clearance_m).chain(tight) {
        for &yaw in yaws {
            let jaw = Vector2::new(yaw.cos(), yaw.sin());
            let across = Vector2::new(-jaw.y, jaw.x);
            for side in sides {
                let start = centre_xy_m + across * side;
                let Some((lo, hi)) = chord(map, &start, &jaw, &across, tcp_z_m, cfg) else {
                    continue;
                };
                let centre = start + jaw * ((lo + hi) / 2.0);
                if hi - lo + 2.0 * clearance_m > HAND_MAX_WIDTH_M {
                    continue;
                }
                // The descent may dip below the goal: the fingers and the body clear what is
                // under them that much lower, the grasp raised where they need it. What stands
                // above the synthesiser's height (the chord) stands above the raised one too.
                let fingers_z_m = finger_room_top_z(map, &centre, &jaw, &across, clearance_m, cfg);
                let body_z_m = body_top_z(map, &centre, &jaw, &across, cfg);
                let min_tcp_z_m = (fingers_z_m - GRAZE_M)
                    .max(body_z_m - FINGER_LENGTH_M + clearance_m)
                    + cfg.descent_dip_m;
                let fit_z_m = tcp_z_m.max(min_tcp_z_m);
                if fit_z_m - tcp_z_m <= cfg.max_raise_m
                    && faces_hold(map, &centre, &jaw, &across, fit_z_m, cfg)
                {
                    return Some(HandFit {
                        centre_xy_m: centre,
                        jaw_yaw_rad: yaw,
                        chord_m: hi - lo,
                        min_tcp_z_m,
                    });
                }
            }
        }
    }
    None
}

/// Samples from `a` to `b` (inclusive) a map cell apart.
fn samples(a: f64, b: f64, step: f64) -> impl Iterator<Item = f64> {
    let n = ((b - a) / step).ceil().max(0.0) as usize;
    (0..=n).map(move |k| a + (b - a) * k as f64 / n.max(1) as f64)
}

/// The extent along the jaw (from `centre`) of what stands higher than the TCP plus a graze
/// within the open hand's reach, over the finger's width; `None` if nothing does.
fn chord(
    map: &HeightMap,
    centre: &Vector2<f64>,
    jaw: &Vector2<f64>,
    across: &Vector2<f64>,
    tcp_z_m: f64,
    cfg: &HandFitConfig,
) -> Option<(f64, f64)> {
    let reach = HAND_MAX_WIDTH_M / 2.0 + FINGER_THICKNESS_M;
    let mut extent: Option<(f64, f64)> = None;
    for t in samples(-FINGER_WIDTH_M / 2.0, FINGER_WIDTH_M / 2.0, cfg.cell_m) {
        for s in samples(-reach, reach, cfg.cell_m) {
            if map.z_at(&(centre + jaw * s + across * t)) > tcp_z_m + GRAZE_M {
                extent = Some(extent.map_or((s, s), |(lo, hi)| (lo.min(s), hi.max(s))));
            }
        }
    }
    extent
}

/// The highest surface where the fingers of the fully open hand come down beside the object,
/// `clearance_m` around them (m).
fn finger_room_top_z(
    map: &HeightMap,
    centre: &Vector2<f64>,
    jaw: &Vector2<f64>,
    across: &Vector2<f64>,
    clearance_m: f64,
    cfg: &HandFitConfig,
) -> f64 {
    let c = clearance_m;
    let half_open = HAND_MAX_WIDTH_M / 2.0;
    samples(
        -FINGER_WIDTH_M / 2.0 - c,
        FINGER_WIDTH_M / 2.0 + c,
        cfg.cell_m,
    )
    .flat_map(|t| {
        samples(
            half_open - c,
            half_open + FINGER_THICKNESS_M + c,
            cfg.cell_m,
        )
        .flat_map(move |s| [s, -s])
        .map(move |s| map.z_at(&(centre + jaw * s + across * t)))
    })
    .fold(map.floor_z_m, f64::max)
}

/// The highest surface under the hand body's footprint (m).
fn body_top_z(
    map: &HeightMap,
    centre: &Vector2<f64>,
    jaw: &Vector2<f64>,
    across: &Vector2<f64>,
    cfg: &HandFitConfig,
) -> f64 {
    let step = 2.0 * cfg.cell_m;
    let (half_across, half_along) = (HAND_BODY_SIZE_M[0] / 2.0, HAND_BODY_SIZE_M[1] / 2.0);
    samples(-half_across, half_across, step)
        .flat_map(|t| {
            samples(-half_along, half_along, step)
                .map(move |s| map.z_at(&(centre + jaw * s + across * t)))
        })
        .fold(map.floor_z_m, f64::max)
}

/// Whether the faces the pads close on reach the pads' overlap above the TCP and lie within
/// `max_face_slope` of square to the jaw, both across it (the chord's ends over the pad's
/// width) and upwards (the ends at the TCP's height against the pads' overlap above it).
fn faces_hold(
    map: &HeightMap,
    centre: &Vector2<f64>,
    jaw: &Vector2<f64>,
    across: &Vector2<f64>,
    tcp_z_m: f64,
    cfg: &HandFitConfig,
) -> bool {
    let reach = HAND_MAX_WIDTH_M / 2.0;
    // The chord's ends along the line `t` across the jaw, of what stands above `z`.
    let ends = |t: f64, z: f64| {
        samples(-reach, reach, cfg.cell_m)
            .filter(|&s| map.z_at(&(centre + jaw * s + across * t)) > z)
            .fold(None, |e: Option<(f64, f64)>, s| {
                Some(e.map_or((s, s), |(lo, hi)| (lo.min(s), hi.max(s))))
            })
    };
    let low = tcp_z_m + GRAZE_M;
    let high = tcp_z_m + PAD_OVERLAP_M;
    let mut rows = Vec::with_capacity(FACE_OFFSETS_M.len());
    for &t in &FACE_OFFSETS_M {
        match (ends(t, low), ends(t, high)) {
            (Some(l), Some(h)) => rows.push((t, l, h)),
            _ => return false,
        }
    }
    // Upwards: a face leaning away from the pad narrows the chord higher up.
    let rise = PAD_OVERLAP_M - GRAZE_M;
    let upright = rows.iter().all(|(_, l, h)| {
        (h.0 - l.0) <= cfg.max_face_slope * rise + cfg.cell_m
            && (l.1 - h.1) <= cfg.max_face_slope * rise + cfg.cell_m
    });
    // Across: each end at the pad's sides against its middle (one map cell of slack).
    let Some((mid, sides)) = rows.split_first() else {
        return false;
    };
    let square = sides.iter().all(|r| {
        let allowed = cfg.max_face_slope * r.0.abs() + cfg.cell_m;
        (r.1 .0 - mid.1 .0).abs() <= allowed && (r.1 .1 - mid.1 .1).abs() <= allowed
    });
    upright && square
}

/// Top-down views of boxes on a table, for the tests here and in the approach.
#[cfg(test)]
pub(crate) mod test_views {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// A camera 0.3 m above a table at z = 0 looking straight down at (0.5, 0), and the depth it
    /// sees of boxes given as (centre x, y, half x, y, height, yaw) in the base frame.
    fn view(boxes: &[(f64, f64, f64, f64, f64, f64)]) -> (DepthImage, Intrinsics, Isometry3<f64>) {
        let intr = Intrinsics::d415_640x480();
        let base_T_cam = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, 0.3),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        let mut depth = DepthImage::new(intr.width_px, intr.height_px);
        for v in 0..intr.height_px {
            for u in 0..intr.width_px {
                let ray = base_T_cam.rotation * intr.pixel_ray(u as f64, v as f64);
                let o = base_T_cam.translation.vector;
                // Nearest hit among the boxes' tops and the table (tops only: a top-down view).
                let mut best = o.z / -ray.z;
                for &(x, y, hx, hy, h, yaw) in boxes {
                    let t = (o.z - h) / -ray.z;
                    let p = o + ray * t - Vector3::new(x, y, 0.0);
                    let (s, c) = (-yaw).sin_cos();
                    let (lx, ly) = (c * p.x - s * p.y, s * p.x + c * p.y);
                    if lx.abs() <= hx && ly.abs() <= hy && t < best {
                        best = t;
                    }
                }
                // Depth is z in the camera frame: the ray has unit camera z.
                depth.data_m[(v * intr.width_px + u) as usize] = best as f32;
            }
        }
        (depth, intr, base_T_cam)
    }

    /// The height map of [`view`] (1 mm cells, the table at z = 0).
    pub(crate) fn map_of(boxes: &[(f64, f64, f64, f64, f64, f64)]) -> HeightMap {
        let (depth, intr, base_T_cam) = view(boxes);
        let cfg = HandFitConfig {
            map_reach_m: 0.5,
            ..HandFitConfig::default()
        };
        HeightMap::from_depth(&depth, &intr, &base_T_cam, &cfg, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::test_views::map_of;
    use super::*;

    /// The TCP height of a grasp on the 50 mm tall boxes of these tests (18 mm below the top).
    const TCP_Z_M: f64 = 0.05 - 0.018;

    /// A 50 mm cube at (0.5, 0), square to base x.
    fn cube_50mm() -> HeightMap {
        map_of(&[(0.5, 0.0, 0.025, 0.025, 0.05, 0.0)])
    }

    #[test]
    fn the_map_holds_the_tops_seen() {
        let map = map_of(&[(0.5, 0.0, 0.02, 0.03, 0.05, 0.0)]);
        assert!((map.z_at(&Vector2::new(0.5, 0.0)) - 0.05).abs() < 1e-4);
        assert!((map.z_at(&Vector2::new(0.51, 0.02)) - 0.05).abs() < 1e-4);
        assert!(map.z_at(&Vector2::new(0.5, 0.06)).abs() < 1e-4);
        // Outside the grid: the floor.
        assert_eq!(map.z_at(&Vector2::new(2.0, 0.0)), 0.0);
    }

    /// A 40 × 120 mm box, 50 mm tall: a jaw along its long side does not fit and is turned to
    /// across it; one across it, off-centre by 15 mm, is centred; the same jaw over a box
    /// 90 mm wide both ways fits nowhere.
    #[test]
    fn a_jaw_along_the_long_side_is_turned_across_and_centred() {
        let cfg = HandFitConfig::default();
        let map = map_of(&[(0.5, 0.0, 0.02, 0.06, 0.05, 0.0)]);
        // Jaw along y (the 120 mm side).
        let fit = fit_hand(&map, &Vector2::new(0.5, 0.0), 1.5, TCP_Z_M, None, &cfg).unwrap();
        let d = fit.jaw_yaw_rad.rem_euclid(std::f64::consts::PI);
        assert!(
            d.min(std::f64::consts::PI - d) < 0.3,
            "turned to across: {d}"
        );
        // The chord over the finger's 20 mm width, of a jaw turned d from across.
        let d = d.min(std::f64::consts::PI - d);
        let expect = 0.04 / d.cos() + 0.02 * d.tan();
        assert!(
            (fit.chord_m - expect).abs() < 0.003,
            "{} vs {expect}",
            fit.chord_m
        );
        assert!((fit.centre_xy_m - Vector2::new(0.5, 0.0)).norm() < 0.002);
        // Across it, 15 mm off-centre: centred, not turned.
        let fit = fit_hand(&map, &Vector2::new(0.515, 0.01), 0.0, TCP_Z_M, None, &cfg).unwrap();
        assert_eq!(fit.jaw_yaw_rad, 0.0);
        assert!(
            (fit.centre_xy_m.x - 0.5).abs() < 0.002,
            "{}",
            fit.centre_xy_m
        );
        // 90 mm square: too wide at every yaw.
        let wide = map_of(&[(0.5, 0.0, 0.045, 0.045, 0.05, 0.0)]);
        assert!(fit_hand(&wide, &Vector2::new(0.5, 0.0), 0.0, TCP_Z_M, None, &cfg).is_none());
    }

    /// A 74 × 120 mm box (a wallet) leaves under 4 mm beside each finger of the 80 mm hand:
    /// without the tight clearance nothing fits and the jaw along it would stand; with it the
    /// jaw is turned across, within the few degrees where the chord still fits.
    #[test]
    fn a_box_barely_narrower_than_the_hand_fits_tightly_across() {
        let map = map_of(&[(0.5, 0.0, 0.037, 0.06, 0.05, 0.0)]);
        let along = 1.5;
        let loose = HandFitConfig {
            tight_clearance_m: HandFitConfig::default().clearance_m,
            ..HandFitConfig::default()
        };
        assert!(fit_hand(&map, &Vector2::new(0.5, 0.0), along, TCP_Z_M, None, &loose).is_none());
        let cfg = HandFitConfig::default();
        let fit = fit_hand(&map, &Vector2::new(0.5, 0.0), along, TCP_Z_M, None, &cfg).unwrap();
        let d = fit.jaw_yaw_rad.rem_euclid(std::f64::consts::PI);
        let d = d.min(std::f64::consts::PI - d);
        // The chord with the tight room each side must fit the opening.
        assert!(
            fit.chord_m + 2.0 * cfg.tight_clearance_m <= HAND_MAX_WIDTH_M,
            "{}",
            fit.chord_m
        );
        assert!(d < 0.1, "turned across: {d}");
    }

    /// That box fits the hand only within a few degrees of square across it: from a
    /// synthesiser's jaw 5° off, the coarse 10° turns all miss that window (each lands 5° or
    /// more off square); the finer turns about the narrowest chord find it, nearly square.
    #[test]
    fn a_fit_between_the_coarse_turns_is_found_by_the_fine_ones() {
        let map = map_of(&[(0.5, 0.0, 0.037, 0.06, 0.05, 0.0)]);
        let off = 5f64.to_radians();
        let cfg = HandFitConfig::default();
        let coarse_only = HandFitConfig {
            fine_turn_step_rad: cfg.turn_step_rad,
            ..cfg
        };
        let centre = Vector2::new(0.5, 0.0);
        assert!(fit_hand(&map, &centre, off, TCP_Z_M, None, &coarse_only).is_none());
        let fit = fit_hand(&map, &centre, off, TCP_Z_M, None, &cfg).unwrap();
        assert!(
            fit.jaw_yaw_rad.abs() < 1.5f64.to_radians(),
            "{}",
            fit.jaw_yaw_rad
        );
        assert!(fit.chord_m + 2.0 * cfg.tight_clearance_m <= HAND_MAX_WIDTH_M);
        // The fine turns stay within the largest turn allowed.
        let no_turn = HandFitConfig {
            max_turn_rad: 0.0,
            ..cfg
        };
        assert!(fit_hand(&map, &centre, off, TCP_Z_M, None, &no_turn).is_none());
    }

    /// A jaw across a box's diagonal closes on its corners (faces at 45° to the jaw, outside the
    /// friction cone): it is turned square to the faces. A finger that would come down on a
    /// taller neighbour beside the object makes that grasp fail.
    #[test]
    fn corners_and_neighbours_are_refused() {
        let cfg = HandFitConfig::default();
        let cube = cube_50mm();
        let diagonal = std::f64::consts::FRAC_PI_4;
        let fit = fit_hand(
            &cube,
            &Vector2::new(0.5, 0.0),
            diagonal,
            TCP_Z_M,
            None,
            &cfg,
        )
        .unwrap();
        let d = fit.jaw_yaw_rad.rem_euclid(std::f64::consts::FRAC_PI_2);
        assert!(d.min(std::f64::consts::FRAC_PI_2 - d) < 0.3, "square: {d}");
        let no_turn = HandFitConfig {
            max_turn_rad: 0.0,
            ..cfg
        };
        assert!(fit_hand(
            &cube,
            &Vector2::new(0.5, 0.0),
            diagonal,
            TCP_Z_M,
            None,
            &no_turn
        )
        .is_none());
        // A 30 mm cube with a taller box 45 mm away along the jaw: the finger lands on it.
        let pair = map_of(&[
            (0.5, 0.0, 0.015, 0.015, 0.05, 0.0),
            (0.545, 0.0, 0.01, 0.05, 0.08, 0.0),
        ]);
        assert!(fit_hand(&pair, &Vector2::new(0.5, 0.0), 0.0, TCP_Z_M, None, &no_turn).is_none());
        // Turned a quarter, the jaw runs along the neighbour, clear of it.
        assert!(fit_hand(&pair, &Vector2::new(0.5, 0.0), 0.0, TCP_Z_M, None, &cfg).is_some());
    }

    /// A 30 mm cube with a taller part 75 mm along the jaw, past the finger but under the hand
    /// body (204 mm along the jaw): the fit says how low the TCP may go with the body the
    /// clearance above that part after a `descent_dip_m` dip; a part that needs the grasp
    /// raised by more than `max_raise_m` is refused, and one a little taller than the body
    /// allows at the synthesiser's height raises the grasp (the cube's faces still under the
    /// pads).
    #[test]
    fn the_hand_body_keeps_its_clearance_above_a_taller_part() {
        let cfg = HandFitConfig {
            max_turn_rad: 0.0,
            ..HandFitConfig::default()
        };
        let with_part = |top_m: f64| {
            map_of(&[
                (0.5, 0.0, 0.015, 0.015, 0.05, 0.0),
                (0.575, 0.0, 0.01, 0.01, top_m, 0.0),
            ])
        };
        let centre = Vector2::new(0.5, 0.0);
        let body_z = TCP_Z_M + FINGER_LENGTH_M;
        let room_m = cfg.clearance_m + cfg.descent_dip_m;
        let min_tcp_for = |top_m: f64| top_m - FINGER_LENGTH_M + room_m;
        let too_tall = body_z + cfg.max_raise_m - room_m + 0.002;
        assert!(fit_hand(&with_part(too_tall), &centre, 0.0, TCP_Z_M, None, &cfg).is_none());
        for top_m in [body_z - 0.012, body_z - 0.004] {
            let fit = fit_hand(&with_part(top_m), &centre, 0.0, TCP_Z_M, None, &cfg).unwrap();
            let expect = min_tcp_for(top_m);
            assert!(
                (fit.min_tcp_z_m - expect).abs() < 2e-4,
                "{top_m}: {} vs {expect}",
                fit.min_tcp_z_m
            );
        }
        assert!(
            min_tcp_for(body_z - 0.004) > TCP_Z_M,
            "the second part raises the grasp"
        );
        // Without the part, only the cube (50 mm) is under the body.
        let alone = with_part(0.0);
        let fit = fit_hand(&alone, &centre, 0.0, TCP_Z_M, None, &cfg).unwrap();
        let expect = min_tcp_for(0.05);
        assert!(
            (fit.min_tcp_z_m - expect).abs() < 2e-4,
            "{}",
            fit.min_tcp_z_m
        );
    }

    /// Raised by the body, the grasp's pads are checked where they will close: where the raise
    /// leaves less than the pads' overlap of the object above the TCP, nothing fits.
    #[test]
    fn a_raised_grasp_still_needs_the_pads_on_the_object() {
        let cfg = HandFitConfig {
            max_turn_rad: 0.0,
            max_raise_m: 0.05,
            ..HandFitConfig::default()
        };
        let centre = Vector2::new(0.5, 0.0);
        let body_z = TCP_Z_M + FINGER_LENGTH_M;
        // The part lifts the lowest TCP to 4 mm under the cube's top (50 mm).
        let top_m = 0.05 - 0.004 + FINGER_LENGTH_M - cfg.clearance_m - cfg.descent_dip_m;
        assert!(top_m > body_z);
        let map = map_of(&[
            (0.5, 0.0, 0.015, 0.015, 0.05, 0.0),
            (0.575, 0.0, 0.01, 0.01, top_m, 0.0),
        ]);
        assert!(fit_hand(&map, &centre, 0.0, TCP_Z_M, None, &cfg).is_none());
    }

    /// A 30 mm cube on a wider plate that reaches under the fingers: a plate well below the TCP
    /// leaves the grasp where it is; one less than the descent's dip below it raises the grasp
    /// so that the dipping fingertips still clear it.
    #[test]
    fn the_fingers_clear_a_wider_base_after_the_descent_dips() {
        let cfg = HandFitConfig {
            max_turn_rad: 0.0,
            ..HandFitConfig::default()
        };
        let centre = Vector2::new(0.5, 0.0);
        let on_plate = |plate_m: f64| {
            map_of(&[
                (0.5, 0.0, 0.06, 0.03, plate_m, 0.0),
                (0.5, 0.0, 0.015, 0.015, 0.05, 0.0),
            ])
        };
        let low = fit_hand(&on_plate(TCP_Z_M - 0.01), &centre, 0.0, TCP_Z_M, None, &cfg).unwrap();
        assert!(low.min_tcp_z_m < TCP_Z_M, "{}", low.min_tcp_z_m);
        let plate_m = TCP_Z_M - 0.002;
        let near = fit_hand(&on_plate(plate_m), &centre, 0.0, TCP_Z_M, None, &cfg).unwrap();
        let expect = plate_m - GRAZE_M + cfg.descent_dip_m;
        assert!(
            (near.min_tcp_z_m - expect).abs() < 2e-4 && expect > TCP_Z_M,
            "{} vs {expect}",
            near.min_tcp_z_m
        );
    }

    /// Of two equal turns, the one nearer the preferred direction comes first: from the
    /// diagonal, 40° either way is the smallest turn (10° steps) with faces within the
    /// preferred slope.
    #[test]
    fn equal_turns_go_to_the_preferred_side() {
        let cfg = HandFitConfig::default();
        let cube = cube_50mm();
        let diagonal = std::f64::consts::FRAC_PI_4;
        for (prefer, expect) in [(0.0, 5f64), (std::f64::consts::FRAC_PI_2, 85.0)] {
            let fit = fit_hand(
                &cube,
                &Vector2::new(0.5, 0.0),
                diagonal,
                TCP_Z_M,
                Some(prefer),
                &cfg,
            )
            .unwrap();
            let got = fit.jaw_yaw_rad.to_degrees();
            assert!((got - expect).abs() < 1e-6, "{prefer}: {got}");
        }
    }

    /// A jaw 17° off square to a 50 mm cube's faces closes on them within the friction cone's
    /// margin (slope tan 17° = 0.31 against 0.3, with the map's one-cell slack): with the
    /// preferred slope at the largest the jaw is kept; with the default 0.2 it is turned 10°
    /// to 7° off square, where the faces are within 0.2.
    #[test]
    fn squarer_faces_are_preferred_where_a_turn_finds_them() {
        let cube = cube_50mm();
        let cfg = HandFitConfig::default();
        let one_pass = HandFitConfig {
            preferred_face_slope: cfg.max_face_slope,
            ..cfg
        };
        let (centre, jaw) = (Vector2::new(0.5, 0.0), 17f64.to_radians());
        let kept = fit_hand(&cube, &centre, jaw, TCP_Z_M, None, &one_pass).unwrap();
        assert_eq!(kept.jaw_yaw_rad, jaw);
        let turned = fit_hand(&cube, &centre, jaw, TCP_Z_M, None, &cfg).unwrap();
        assert!(
            (turned.jaw_yaw_rad.to_degrees() - 7.0).abs() < 1e-6,
            "{}",
            turned.jaw_yaw_rad.to_degrees()
        );
    }
}
