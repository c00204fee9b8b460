//! Approach: PBVS on the synthesised grasp while depth is valid (paper §III-A), recording the
//! object's features Θ with depth on the frames close to the handover range (eq. (3)).

use super::jaw_vote::JawVote;
use super::object_track::ObjectTrack;
use super::{
    AbortReason, Ctx, Decision, FrameInput, FrameLog, GraspLog, Handover, OpenLoop, Outcome, Phase,
    Step,
};
use crate::config::{ControllerConfig, ControllerKind};
use crate::control::depth_validity::{depth_validity, too_near_in_view, DepthValidity};
use crate::control::goal_footprint;
use crate::control::hand_fit::{fit_hand, searches, HeightMap};
use crate::control::pbvs::{desired_camera_pose, grasp_pose, pbvs_camera_velocity};
use crate::control::table_height::estimate_table_height_m;
use crate::control::vertical_depth::{depth_along_normal, point_from_normal_depth};
use crate::profile::Section;
use hal::{Intrinsics, Twist};
use nalgebra::{Isometry3, Point2, Unit, Vector3};
use perception::features::{extract_features, ExtractionInput, FeatureSet, MaskRule};
use perception::grasp::{Focus, Grasp, GraspTracker};

/// Share of the jaw votes kept per frame (a time constant of ~10 frames, 0.3 s).
const JAW_VOTE_DECAY: f64 = 0.9;

/// The last frame with valid depth: what Handover needs (paper: Θᶠ and ⁰ξ_cᶠ).
pub(crate) struct ValidDepthFrame {
    pub feature_set: FeatureSet,
    pub base_T_cam: Isometry3<f64>,
    pub base_T_grasp: Isometry3<f64>,
    pub width_m: f64,
    pub intrinsics: Intrinsics,
}

/// The grasp the approach steers to: fused over frames in the base frame, with its jaw opening
/// and where it was last seen in the image (the synthesiser's focus, the depth check).
#[derive(Debug, Clone, Copy)]
struct TrackedGrasp {
    base_T_grasp: Isometry3<f64>,
    width_m: f64,
    image_uv_px: Point2<f64>,
    /// When its frame was taken (s).
    seen_s: f64,
    /// Whether the open hand was fitted over it (or it is a fit carried on).
    fitted: bool,
}

pub struct Approach {
    tracker: GraspTracker,
    last_valid: Option<ValidDepthFrame>,
    /// The grasp being approached, once there is one.
    tracked: Option<TrackedGrasp>,
    range_m: f64,
    last_twist: Twist,
    no_grasp_since_s: Option<f64>,
    track: ObjectTrack,
    /// The jaw directions proposed lately, and the approached one as a doubled-angle vector
    /// (direction modulo π) with when it was last updated (s).
    jaw_vote: JawVote,
    jaw_doubled: Option<(nalgebra::Vector2<f64>, f64)>,
    /// Quality of the grasp being approached (fades while a jump is refused).
    grasp_quality: f64,
    /// Whether the configured table height has been checked against the depth image.
    table_checked: bool,
    /// [`image_yaw_of_base_x`] on the first frame: the synthesiser's window keeps the
    /// orientation on the table it had then.
    start_image_yaw_rad: Option<f64>,
    /// The last grasp the hand fitted and when (s): of two equal turns, the one towards its jaw
    /// is taken, so the fit does not flip between them; it stands in for grasps the map cannot
    /// judge or finds no fit for.
    last_fit: Option<LastFit>,
    /// Frames the height map judged and found no fit on while none had fitted yet.
    unfitted_judged_frames: u32,
}

/// A grasp the open hand fitted: its surface point and jaw direction in the base frame, and
/// the lowest TCP height at which the hand body clears the object ([`HandFit::min_tcp_z_m`]).
#[derive(Debug, Clone, Copy)]
struct LastFit {
    base_P_s: nalgebra::Point3<f64>,
    jaw_yaw_rad: f64,
    min_tcp_z_m: f64,
    t_s: f64,
}

/// What the hand fit did to this frame's grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FitOutcome {
    Off,
    Kept,
    Moved,
    /// Not judged or no fit this frame: the last fit, moved with the object's estimated motion.
    Carried,
    /// Nothing near the synthesiser's grasp fits; a fit found where the last one is predicted.
    /// Where it lies is the prediction's as much as the object's (on an object larger than
    /// the hand a fit is found wherever the prediction goes), so it is no measurement.
    Refitted,
    /// Nothing near it fits and nothing fitted before: the synthesiser's grasp is kept.
    NoFit,
}

/// The grasp's surface point in the base frame and its image jaw axis carried onto the
/// horizontal plane through it (a tilted camera foreshortens image angles, so the axis is
/// intersected, not rotated).
fn jaw_on_table(
    g: &Grasp,
    base_T_cam: &Isometry3<f64>,
    intr: &Intrinsics,
) -> Option<(nalgebra::Point3<f64>, Vector3<f64>)> {
    let base_P_s = base_T_cam * g.cam_P_s;
    let axis = g.cam_jaw_axis();
    let uv2 = g.image_uv_px + nalgebra::Vector2::new(axis.x, axis.y) * 10.0;
    let ray = base_T_cam.rotation * intr.pixel_ray(uv2.x, uv2.y);
    if ray.z.abs() < 1e-9 {
        return None;
    }
    let t = (base_P_s.z - base_T_cam.translation.z) / ray.z;
    let base_P_2 = base_T_cam.translation.vector + ray * t;
    Some((base_P_s, base_P_2 - base_P_s.coords))
}

/// The TCP height the hand is fitted at: where [`grasp_pose`] will put it for the surface point
/// `base_P_s`.
fn fit_tcp_z_m(base_P_s: &nalgebra::Point3<f64>, cfg: &ControllerConfig) -> f64 {
    (base_P_s.z - cfg.approach.grasp_depth_below_surface_m).max(cfg.shaper.workspace.floor_z_m)
}

/// Whether the open hand fits over the synthesiser's grasp `g` (as it stands, or turned or
/// shifted a little, [`fit_hand`]; shifted further while nothing has fitted, `unfitted`,
/// [`searches`]); `cam_down` given when `g` came from depth along the normal.
fn hand_fits(
    g: &Grasp,
    map: &HeightMap,
    unfitted: bool,
    base_T_cam: &Isometry3<f64>,
    intr: &Intrinsics,
    cam_down: Option<&Vector3<f64>>,
    cfg: &ControllerConfig,
) -> bool {
    let mut g = *g;
    if let Some(down) = cam_down {
        match point_from_normal_depth(&g.cam_P_s, down) {
            Some(p) => g.cam_P_s = p,
            None => return false,
        }
    }
    let Some((base_P_s, axis)) = jaw_on_table(&g, base_T_cam, intr) else {
        return false;
    };
    let centre = nalgebra::Vector2::new(base_P_s.x, base_P_s.y);
    let fit_cfg = &cfg.approach.hand_fit;
    let tcp_z_m = fit_tcp_z_m(&base_P_s, cfg);
    // What the map cannot judge, it does not refuse.
    !map.can_judge(&centre, fit_cfg)
        || searches(fit_cfg, unfitted)
            .any(|c| fit_hand(map, &centre, axis.y.atan2(axis.x), tcp_z_m, None, &c).is_some())
}

impl Approach {
    pub fn new(cfg: &ControllerConfig) -> Self {
        Self::with_track(cfg, ObjectTrack::new(cfg))
    }

    /// After a re-acquisition: the grasp detected afresh, the object's motion estimate kept (the
    /// table was checked on the first approach).
    pub(crate) fn resume(cfg: &ControllerConfig, track: ObjectTrack) -> Self {
        Self {
            table_checked: true,
            ..Self::with_track(cfg, track)
        }
    }

    /// After a grasp that closed on nothing: everything detected afresh (the object has likely
    /// moved), the table check kept.
    pub(crate) fn after_regrasp(cfg: &ControllerConfig) -> Self {
        Self {
            table_checked: true,
            ..Self::new(cfg)
        }
    }

    fn with_track(cfg: &ControllerConfig, track: ObjectTrack) -> Self {
        Self {
            tracker: GraspTracker::new(cfg.approach.grasp_tracker),
            last_valid: None,
            tracked: None,
            range_m: f64::INFINITY,
            last_twist: Twist::ZERO,
            no_grasp_since_s: None,
            track,
            jaw_vote: JawVote::new(JAW_VOTE_DECAY),
            jaw_doubled: None,
            grasp_quality: 0.0,
            table_checked: false,
            start_image_yaw_rad: None,
            last_fit: None,
            unfitted_judged_frames: 0,
        }
    }

    pub fn step(mut self, input: &FrameInput<'_>, ctx: &mut Ctx, log: &mut FrameLog) -> Step<Self> {
        let frame = input.frame;
        if frame.validate().is_err() {
            return self.no_grasp(input, ctx);
        }
        let base_T_cam = input.base_T_cam(&ctx.ee_T_cam);
        if !self.table_checked {
            if let Some(abort) = self.check_table(input, ctx, &base_T_cam) {
                return Step::Go(Phase::Done(abort));
            }
        }
        let intr = frame.intrinsics;
        // Depth at the previous grasp first: once it is invalid the synthesiser's output is
        // meaningless and the grasp from the last valid frame is what counts.
        if let Some(tracked) = self.tracked {
            let v = self.validity(input, ctx, &tracked.image_uv_px);
            log.object_depth_m = v.object_depth_m;
            if !v.valid {
                return self.depth_lost(input, ctx, log);
            }
        }
        let cam_down = base_T_cam.rotation.inverse() * Vector3::new(0.0, 0.0, -1.0);
        let normal_depth;
        let synth_depth = if ctx.cfg.approach.synthesizer_depth_along_normal {
            normal_depth = depth_along_normal(&frame.depth, &intr, &cam_down);
            &normal_depth
        } else {
            &frame.depth
        };
        let image_yaw_rad = image_yaw_of_base_x(&base_T_cam);
        let start_yaw_rad = *self.start_image_yaw_rad.get_or_insert(image_yaw_rad);
        ctx.synthesizer.focus(&Focus {
            image_px: self.tracked.map(|t| t.image_uv_px),
            range_m: Some(self.range_m).filter(|r| r.is_finite()),
            window_rotation_rad: if ctx.cfg.approach.synthesizer_window_fixed_on_table {
                image_yaw_rad - start_yaw_rad
            } else {
                0.0
            },
        });
        // The authors switch from the global maximum to tracking by the gripper's height.
        let tcp_height_m = input.base_T_ee.translation.z - ctx.cfg.table_height_m;
        let height_map = ctx.cfg.approach.hand_fit.enabled.then(|| {
            HeightMap::from_depth(
                &frame.depth,
                &intr,
                &base_T_cam,
                &ctx.cfg.approach.hand_fit,
                ctx.cfg.table_height_m,
            )
        });
        let maps = crate::profile::timed(Section::Grasp, || {
            ctx.synthesizer.grasp_maps(synth_depth, &intr)
        })
        .ok();
        let along_normal = ctx
            .cfg
            .approach
            .synthesizer_depth_along_normal
            .then_some(&cam_down);
        let grasp = maps.and_then(|maps| {
            match &height_map {
                Some(map) => {
                    let candidates = ctx.cfg.approach.hand_fit.candidates;
                    let unfitted = self.last_fit.is_none();
                    self.tracker
                        .track_fitting(&maps, &intr, tcp_height_m, candidates, |g| {
                            hand_fits(g, map, unfitted, &base_T_cam, &intr, along_normal, &ctx.cfg)
                        })
                }
                None => self.tracker.track(&maps, &intr, tcp_height_m),
            }
            .ok()
            .flatten()
        });
        let usable = |g: &Grasp| {
            g.quality >= ctx.cfg.approach.min_grasp_quality
                && g.cam_P_s.coords.iter().all(|c| c.is_finite())
        };
        let grasp = grasp.filter(usable).and_then(|mut g| {
            if ctx.cfg.approach.synthesizer_depth_along_normal {
                g.cam_P_s = point_from_normal_depth(&g.cam_P_s, &cam_down)?;
            }
            Some(g)
        });
        let Some(grasp) = grasp else {
            let nothing_seen = self.tracked.is_none() && self.last_valid.is_none();
            let fraction = ctx.cfg.approach.too_near_no_depth_fraction;
            if nothing_seen && too_near_in_view(&frame.depth, fraction) {
                return self.too_near_to_start(input, ctx, log);
            }
            return self.no_grasp(input, ctx);
        };
        let v = self.validity(input, ctx, &grasp.image_uv_px);
        log.object_depth_m = v.object_depth_m;
        if !v.valid {
            return self.depth_lost(input, ctx, log);
        }
        self.no_grasp_since_s = None;
        self.range_m = grasp.cam_P_s.z;
        let Some((raw_T_grasp, fit)) =
            self.base_T_grasp(&grasp, &base_T_cam, input, ctx, height_map.as_ref())
        else {
            return self.no_grasp(input, ctx);
        };
        log.note = match fit {
            FitOutcome::Moved => Some("grasp moved to where the open hand fits"),
            FitOutcome::Carried => Some("the last hand fit carried over"),
            FitOutcome::Refitted => Some("the hand fitted where the last fit is carried"),
            FitOutcome::NoFit => Some("the open hand fits no grasp near the synthesiser's"),
            FitOutcome::Kept | FitOutcome::Off => None,
        };
        let near = v
            .object_depth_m
            .is_some_and(|d| d <= ctx.cfg.approach.feature_range_m);
        let fitted = matches!(
            fit,
            FitOutcome::Kept | FitOutcome::Moved | FitOutcome::Refitted | FitOutcome::Carried
        );
        let raw = SeenGrasp {
            pose: raw_T_grasp,
            quality: grasp.quality,
            fitted,
        };
        // The kept grasp moved on with the object's estimated motion first: smoothing a moving
        // grasp against where it was would leave it behind (at 15 cm/s, a frame's 5 mm and more
        // as the quality fades near the handover).
        let (base_T_grasp, kept_quality) = match self.tracked {
            Some(prev) => fuse_grasp(
                &SeenGrasp {
                    pose: self
                        .track
                        .carried_forward(&prev.base_T_grasp, prev.seen_s, input.now_s),
                    quality: self.grasp_quality,
                    fitted: prev.fitted,
                },
                &raw,
                near,
                ctx.cfg.approach.grasp_smoothing,
                ctx.cfg.approach.max_grasp_jump_m,
            ),
            None => (raw_T_grasp, grasp.quality),
        };
        // Smoothed with lower grasps of earlier frames, the grasp is still kept above the
        // height the hand body clears the object at.
        let mut base_T_grasp = base_T_grasp;
        let lowest_z_m = self.lowest_tcp_z_m(&ctx.cfg);
        let z = &mut base_T_grasp.translation.vector.z;
        *z = z.max(lowest_z_m);
        self.grasp_quality = kept_quality;
        self.tracked = Some(TrackedGrasp {
            base_T_grasp,
            width_m: grasp.width_m,
            image_uv_px: grasp.image_uv_px,
            seen_s: input.now_s,
            fitted,
        });
        let g = base_T_grasp.translation.vector;
        log.grasp = Some(GraspLog {
            uv_px: [grasp.image_uv_px.x, grasp.image_uv_px.y],
            theta_rad: grasp.theta_rad,
            width_m: grasp.width_m,
            quality: grasp.quality,
            base_goal_m: [g.x, g.y, g.z],
            base_goal_yaw_rad: yaw_of_y(&base_T_grasp),
            base_hand_yaw_rad: yaw_of_y(&input.base_T_ee),
        });
        let base_P_s = base_T_cam * grasp.cam_P_s;
        let mut twist = pbvs_camera_velocity(
            &input.base_T_ee,
            &ctx.ee_T_cam,
            &base_T_grasp,
            &base_P_s,
            &ctx.cfg.approach.pbvs_gains,
        );
        // A grasp on an object cut by the image border is a guess: centre the object first,
        // chasing it at its estimated motion, and keep the guess out of the motion estimate
        // (as more of the object comes into view the guess jumps, which reads as motion: on a
        // 15 cm/s tuning trial, wallet seed 7003, the constant-acceleration filter's velocity
        // reached 0.19 m/s on them).
        let centring = object_view(input, ctx)
            .filter(|o| o.touches_border)
            .and_then(|view| acquire_twist(input, ctx, &view));
        match centring {
            Some(mut t) => {
                t.linear_m_s += self.track.kalman_feed_forward(input.decided_s);
                twist = t;
                log.note = Some("centring a partly visible object");
            }
            // A carried fit (or one found where it is carried) is the motion estimate's own
            // prediction: fed back as a measurement it confirms whatever velocity the estimate
            // holds (on tuning trials a static wallet's carried grasp so drifted 20 cm in a
            // second, wallet seed 7008, and a static mesh's refitted one 15 cm, `random:30`
            // seed 1001).
            None if matches!(fit, FitOutcome::Carried | FitOutcome::Refitted) => {
                twist.linear_m_s += self.track.feed_forward(&ctx.cfg, input.decided_s);
            }
            None => {
                twist.linear_m_s += self.track.see_grasp(
                    input.now_s,
                    base_T_grasp.translation.vector,
                    &ctx.cfg,
                    input.decided_s,
                );
            }
        }
        if v.object_depth_m
            .is_some_and(|d| d <= ctx.cfg.approach.feature_range_m)
        {
            self.record_features(input, ctx, &base_T_cam, &base_T_grasp, grasp.width_m);
        }
        self.last_twist = twist;
        Step::Stay(self, Decision::moving(twist))
    }

    fn validity(&self, input: &FrameInput<'_>, ctx: &Ctx, uv: &Point2<f64>) -> DepthValidity {
        let c = &ctx.cfg;
        depth_validity(
            &input.frame.depth,
            uv,
            c.handover.depth_window_px,
            c.handover.min_valid_range_m,
            c.handover.max_invalid_depth_fraction,
        )
    }

    /// The grasp as an end-effector pose in the base frame: its surface point and jaw on the
    /// table ([`jaw_on_table`]), the jaw direction voted and smoothed over frames, then moved to
    /// where the open hand fits ([`Approach::apply_hand_fit`]).
    fn base_T_grasp(
        &mut self,
        g: &Grasp,
        base_T_cam: &Isometry3<f64>,
        input: &FrameInput<'_>,
        ctx: &Ctx,
        height_map: Option<&HeightMap>,
    ) -> Option<(Isometry3<f64>, FitOutcome)> {
        let (base_P_s, seen_axis) = jaw_on_table(g, base_T_cam, &input.frame.intrinsics)?;
        let base_axis = self.smooth_jaw(
            &seen_axis,
            g.quality,
            ctx.cfg.approach.jaw_smoothing,
            ctx.cfg.approach.max_jaw_rate_rad_s,
            input.now_s,
        );
        let depth_below_m = ctx.cfg.approach.grasp_depth_below_surface_m;
        let (mut base_P_s, mut base_axis) = (base_P_s, base_axis);
        let outcome = match height_map {
            Some(map) => {
                self.apply_hand_fit(map, &mut base_P_s, &mut base_axis, input.now_s, &ctx.cfg)
            }
            None => FitOutcome::Off,
        };
        let pose = grasp_pose(
            &base_P_s,
            &base_axis,
            &input.base_T_ee,
            depth_below_m,
            self.lowest_tcp_z_m(&ctx.cfg),
        )?;
        Some((pose, outcome))
    }

    /// Moves the grasp (surface point `base_P_s`, jaw axis `base_axis`) to the nearest one the
    /// open hand fits on `map` ([`fit_hand`]); where this frame cannot judge (too little seen: a
    /// top nearer than the depth range) or finds no fit near the synthesiser's grasp (which
    /// jumps between peaks on a round top), the last fit stands in, moved on at the object's
    /// estimated velocity (what `switching`'s filter feeds forward; none without it).
    fn apply_hand_fit(
        &mut self,
        map: &HeightMap,
        base_P_s: &mut nalgebra::Point3<f64>,
        base_axis: &mut Vector3<f64>,
        now_s: f64,
        cfg: &ControllerConfig,
    ) -> FitOutcome {
        let fit_cfg = &cfg.approach.hand_fit;
        let centre = nalgebra::Vector2::new(base_P_s.x, base_P_s.y);
        let yaw = base_axis.y.atan2(base_axis.x);
        let unseen = !map.can_judge(&centre, fit_cfg);
        let tcp_z_m = fit_tcp_z_m(base_P_s, cfg);
        let prefer = self.last_fit.map(|f| f.jaw_yaw_rad);
        let near = (!unseen)
            .then(|| {
                searches(fit_cfg, self.last_fit.is_none())
                    .find_map(|c| fit_hand(map, &centre, yaw, tcp_z_m, prefer, &c))
            })
            .flatten();
        // Nothing near the synthesiser's grasp (on a long box its peak wanders to the ends):
        // the hand tried again where the last fit is predicted.
        let refit = || {
            let last = self.last_fit?;
            let at = self.carried_fit(&last, now_s);
            let at = nalgebra::Vector2::new(at.x, at.y);
            if unseen || !map.can_judge(&at, fit_cfg) {
                return None;
            }
            fit_hand(map, &at, last.jaw_yaw_rad, tcp_z_m, prefer, fit_cfg)
        };
        let (fresh, outcome) = match near {
            Some(fit) if fit.jaw_yaw_rad == yaw && fit.centre_xy_m == centre => {
                (Some(fit), FitOutcome::Kept)
            }
            Some(fit) => (Some(fit), FitOutcome::Moved),
            None => match refit() {
                Some(fit) => (Some(fit), FitOutcome::Refitted),
                None if self.last_fit.is_some() => (None, FitOutcome::Carried),
                None => {
                    self.unfitted_judged_frames += u32::from(!unseen);
                    (None, FitOutcome::NoFit)
                }
            },
        };
        match fresh {
            Some(fit) => {
                base_P_s.x = fit.centre_xy_m.x;
                base_P_s.y = fit.centre_xy_m.y;
                self.last_fit = Some(LastFit {
                    base_P_s: *base_P_s,
                    jaw_yaw_rad: fit.jaw_yaw_rad,
                    min_tcp_z_m: fit.min_tcp_z_m,
                    t_s: now_s,
                });
            }
            None => {
                if let Some(last) = self.last_fit {
                    *base_P_s = self.carried_fit(&last, now_s);
                }
            }
        }
        if let Some(last) = self.last_fit {
            *base_axis = Vector3::new(last.jaw_yaw_rad.cos(), last.jaw_yaw_rad.sin(), 0.0);
        }
        outcome
    }

    /// Whether the grasp to be handed over is one the hand never fitted though the map judged
    /// `hand_fit.refuse_after_frames` frames: the synthesiser's grasp where the open hand
    /// cannot go (with the hand fit off no frame is judged, so never).
    fn refuses_unfitted(&self, ctx: &Ctx) -> bool {
        let after = ctx.cfg.approach.hand_fit.refuse_after_frames;
        after > 0 && self.last_fit.is_none() && self.unfitted_judged_frames >= after
    }

    /// The lowest the TCP may go: the workspace floor, and while a hand fit stands, where the
    /// hand body clears the object by the clearance.
    fn lowest_tcp_z_m(&self, cfg: &ControllerConfig) -> f64 {
        let floor = cfg.shaper.workspace.floor_z_m;
        self.last_fit.map_or(floor, |f| f.min_tcp_z_m.max(floor))
    }

    /// The surface point of the fit `last` moved on to `now_s` at the object's estimated
    /// velocity (none without the Kalman filter's feed-forward).
    fn carried_fit(&self, last: &LastFit, now_s: f64) -> nalgebra::Point3<f64> {
        last.base_P_s + self.track.kalman_feed_forward(now_s) * (now_s - last.t_s)
    }

    /// The jaw direction on the table plane: the strongest of the directions proposed lately
    /// ([`JawVote`], each weighted by its grasp's `quality`), approached by exponential
    /// smoothing that turns at most `max_rate_rad_s`. The direction is defined modulo π, so the
    /// doubled angle is averaged (as a unit vector) and limited.
    fn smooth_jaw(
        &mut self,
        base_axis: &Vector3<f64>,
        quality: f64,
        weight: f64,
        max_rate_rad_s: f64,
        now_s: f64,
    ) -> Vector3<f64> {
        let seen = base_axis.y.atan2(base_axis.x);
        self.jaw_vote.add(seen, quality);
        let phi = self.jaw_vote.mode().unwrap_or(seen);
        let z = nalgebra::Vector2::new((2.0 * phi).cos(), (2.0 * phi).sin());
        let s = match self.jaw_doubled {
            Some((prev, t_prev)) => {
                let s = prev * (1.0 - weight) + z * weight;
                // Doubled angles turn twice as fast as the jaw.
                let max_step = 2.0 * max_rate_rad_s * (now_s - t_prev).max(0.0);
                let turn = (prev.x * s.y - prev.y * s.x).atan2(prev.dot(&s));
                let turn = turn.clamp(-max_step, max_step);
                let a = prev.y.atan2(prev.x) + turn;
                nalgebra::Vector2::new(a.cos(), a.sin())
            }
            None => z,
        };
        self.jaw_doubled = Some((s, now_s));
        let phi_s = s.y.atan2(s.x) / 2.0;
        Vector3::new(phi_s.cos(), phi_s.sin(), 0.0)
    }

    /// Θ with depth on the object (pixels above the table), with a quota inside the goal view's
    /// footprint so the features that will be seen at the goal are among those kept.
    fn record_features(
        &mut self,
        input: &FrameInput<'_>,
        ctx: &mut Ctx,
        base_T_cam: &Isometry3<f64>,
        base_T_grasp: &Isometry3<f64>,
        width_m: f64,
    ) {
        let intr = input.frame.intrinsics;
        let cam_T_base = base_T_cam.inverse();
        let up = Unit::new_normalize(cam_T_base.rotation * Vector3::z());
        let table_point = cam_T_base * nalgebra::Point3::new(0.0, 0.0, ctx.cfg.table_height_m);
        let mask = MaskRule::AboveTable {
            cam_normal: up,
            offset_m: up.dot(&table_point.coords),
            min_height_m: 0.004,
        };
        let cam_T_grasp = cam_T_base * base_T_grasp;
        let cam_T_goal = desired_camera_pose(&cam_T_grasp, &ctx.ee_T_cam);
        let footprint = goal_footprint(&intr, &cam_T_goal, cam_T_grasp.translation.z.max(0.05));
        let input_x = ExtractionInput {
            image: &input.frame.color,
            depth: Some(&input.frame.depth),
            intrinsics: &intr,
            mask,
            roi: None,
            scale: 1.0,
            goal_footprint: footprint.as_ref().map(|q| &q[..]),
        };
        if let Ok((feature_set, _)) = crate::profile::timed(Section::Perception, || {
            extract_features(
                ctx.detector.as_mut(),
                &ctx.cfg.approach.extraction,
                &input_x,
            )
        }) {
            let with_depth = feature_set
                .features
                .iter()
                .filter(|f| f.z_m.is_some())
                .count();
            if with_depth >= ctx.cfg.servo.min_features {
                self.last_valid = Some(ValidDepthFrame {
                    feature_set,
                    base_T_cam: *base_T_cam,
                    base_T_grasp: *base_T_grasp,
                    width_m,
                    intrinsics: intr,
                });
            }
        }
    }

    /// Depth became invalid: hand over to IBVS (or, for the baseline, freeze the grasp); before
    /// any grasp was seen with depth, back off ([`Approach::too_near_to_start`]); where the
    /// open hand fitted no grasp ([`Approach::refuses_unfitted`]), stop, nothing closed.
    fn depth_lost(mut self, input: &FrameInput<'_>, ctx: &Ctx, log: &mut FrameLog) -> Step<Self> {
        let baseline = ctx.cfg.controller == ControllerKind::PbvsOpenLoop;
        if self.refuses_unfitted(ctx) {
            tracing::warn!(
                "the open hand fitted no grasp on {} depth frames: not closing (the object is \
                 wider than the 80 mm hand at every yaw seen, too flat, or its faces too steep \
                 for the pads)",
                self.unfitted_judged_frames
            );
            return Step::Go(Phase::Done(Outcome::Aborted(AbortReason::NoGraspFits)));
        }
        Step::Go(match (self.last_valid.take(), self.tracked) {
            (None, None) => return self.too_near_to_start(input, ctx, log),
            (Some(valid), _) if !baseline => {
                Phase::Handover(Handover::new(valid, self.last_twist, self.track))
            }
            (_, Some(tracked)) => {
                let why = if baseline {
                    "depth-only baseline"
                } else {
                    "no features were recorded with depth"
                };
                Phase::OpenLoop(OpenLoop::new(tracked.base_T_grasp, tracked.width_m, why))
            }
            (Some(valid), None) => Phase::OpenLoop(OpenLoop::new(
                valid.base_T_grasp,
                valid.width_m,
                "depth-only baseline",
            )),
        })
    }

    /// The first grasp is already nearer than depth is valid, or no grasp is seen and the
    /// object fills the view without depth ([`too_near_in_view`]): the arm started low over the
    /// object, and nothing was recorded to hand over or to reach. Back off up the approach axis at
    /// `reacquire.back_off_speed_m_s` until depth at the grasp is valid, within the
    /// `approach.no_grasp_timeout_s` a missing grasp has, then approach as from any start.
    fn too_near_to_start(
        mut self,
        input: &FrameInput<'_>,
        ctx: &Ctx,
        log: &mut FrameLog,
    ) -> Step<Self> {
        let since = *self.no_grasp_since_s.get_or_insert(input.now_s);
        if input.now_s - since >= ctx.cfg.approach.no_grasp_timeout_s {
            return Step::Go(Phase::Done(Outcome::Aborted(AbortReason::NoGrasp)));
        }
        log.note = Some("too near for depth before any grasp was seen: backing off");
        let approach_axis = input.base_T_ee.rotation * Vector3::z();
        let twist = Twist::new(
            -approach_axis * ctx.cfg.reacquire.back_off_speed_m_s,
            Vector3::zeros(),
        );
        self.last_twist = twist;
        Step::Stay(self, Decision::moving(twist))
    }

    /// On the first frame where the table dominates the view, the configured table height
    /// against the one seen ([`estimate_table_height_m`]): the aborted outcome when they differ
    /// by more than `table_height_tolerance_m`.
    fn check_table(
        &mut self,
        input: &FrameInput<'_>,
        ctx: &Ctx,
        base_T_cam: &Isometry3<f64>,
    ) -> Option<Outcome> {
        let frame = input.frame;
        let seen_m = estimate_table_height_m(&frame.depth, &frame.intrinsics, base_T_cam)?;
        self.table_checked = true;
        let configured_m = ctx.cfg.table_height_m;
        ((seen_m - configured_m).abs() > ctx.cfg.approach.table_height_tolerance_m).then(|| {
            tracing::error!(
                "the table is seen at {seen_m:.3} m but table_height_m is {configured_m:.3} m: \
                 set table_height_m to the table's height in the base frame"
            );
            Outcome::Aborted(AbortReason::TableHeightMismatch {
                configured_mm: (configured_m * 1e3).round() as i64,
                seen_mm: (seen_m * 1e3).round() as i64,
            })
        })
    }

    /// No usable grasp this frame: centre what is seen, or abort once that lasted too long.
    fn no_grasp(mut self, input: &FrameInput<'_>, ctx: &Ctx) -> Step<Self> {
        let since = *self.no_grasp_since_s.get_or_insert(input.now_s);
        if input.now_s - since >= ctx.cfg.approach.no_grasp_timeout_s {
            return Step::Go(Phase::Done(Outcome::Aborted(AbortReason::NoGrasp)));
        }
        // Something stands on the table but no grasp fits in view (an object at the edge of
        // the image): move the camera over it, keeping the height, until one does.
        let twist = object_view(input, ctx)
            .and_then(|view| acquire_twist(input, ctx, &view))
            .unwrap_or(Twist::ZERO);
        self.last_twist = twist;
        Step::Stay(self, Decision::moving(twist))
    }
}

/// The image angle of the base frame's x axis (counter-clockwise as displayed, rad): it changes
/// by the wrist's yaw. GG-CNN is not rotation equivariant, and on a square top its jaw angle
/// follows the window's axes; a window fixed to the image turns with the wrist, and so did the
/// grasp the wrist was turning towards, with nothing to stop it. Turning the window by this
/// angle since the first frame keeps its orientation on the table.
fn image_yaw_of_base_x(base_T_cam: &Isometry3<f64>) -> f64 {
    let cam_x = base_T_cam.rotation.inverse() * Vector3::x();
    (-cam_x.y).atan2(cam_x.x)
}

/// The above-table pixels seen in this frame: their centroid (base frame) and whether they
/// reach the image border (the object is partly out of view).
struct ObjectView {
    centroid: Vector3<f64>,
    touches_border: bool,
}

fn object_view(input: &FrameInput<'_>, ctx: &Ctx) -> Option<ObjectView> {
    let frame = input.frame;
    let intr = frame.intrinsics;
    let base_T_cam = input.base_T_cam(&ctx.ee_T_cam);
    let (w, h) = (intr.width_px as usize, intr.height_px as usize);
    let (mut sum, mut n, mut border) = (Vector3::zeros(), 0usize, false);
    const STEP: usize = 4;
    // Every 4th pixel is plenty for a centroid.
    for v in (0..h).step_by(STEP) {
        for u in (0..w).step_by(STEP) {
            let z = frame.depth.data_m[v * w + u];
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let p =
                base_T_cam * nalgebra::Point3::from(intr.pixel_ray(u as f64, v as f64) * z as f64);
            if p.z - ctx.cfg.table_height_m > 0.01 {
                sum += p.coords;
                n += 1;
                border |= u < STEP || v < STEP || u + 2 * STEP > w || v + 2 * STEP > h;
            }
        }
    }
    (n >= 20).then(|| ObjectView {
        centroid: sum / n as f64,
        touches_border: border,
    })
}

/// Lateral camera motion that brings the object's centroid under the optical axis, keeping the
/// height: a proportional planar translation, capped at the approach speed.
fn acquire_twist(input: &FrameInput<'_>, ctx: &Ctx, view: &ObjectView) -> Option<Twist> {
    let gains = &ctx.cfg.approach.pbvs_gains;
    centring_velocity(
        &input.base_T_cam(&ctx.ee_T_cam),
        &view.centroid,
        gains.linear_per_s[0],
        gains.max_linear_m_s,
    )
    .map(|v| Twist::new(v, Vector3::zeros()))
}

/// The planar velocity (base frame) that brings the point `base_p` under the optical axis:
/// `gain_per_s` times its offset from where the axis meets the point's height, capped at
/// `max_m_s`. None when the camera looks less than ~6° below the horizon.
pub(crate) fn centring_velocity(
    base_T_cam: &Isometry3<f64>,
    base_p: &Vector3<f64>,
    gain_per_s: f64,
    max_m_s: f64,
) -> Option<Vector3<f64>> {
    let axis = base_T_cam.rotation * Vector3::z();
    if axis.z > -0.1 {
        return None;
    }
    // Where the optical axis meets the point's height.
    let t = (base_p.z - base_T_cam.translation.z) / axis.z;
    let seen = base_T_cam.translation.vector + axis * t;
    let mut v = (base_p - seen) * gain_per_s;
    v.z = 0.0;
    if v.norm() > max_m_s {
        v *= max_m_s / v.norm();
    }
    Some(v)
}

/// Heading of a frame's y axis (the closing axis) in the base x–y plane.
fn yaw_of_y(t: &Isometry3<f64>) -> f64 {
    let y = t.rotation * Vector3::y();
    y.y.atan2(y.x)
}

/// A grasp as the fusion sees it: its pose, quality, and whether the open hand was fitted over
/// it (or it is a fit carried on).
#[derive(Debug, Clone, Copy)]
pub(crate) struct SeenGrasp {
    pub pose: Isometry3<f64>,
    pub quality: f64,
    pub fitted: bool,
}

/// The tracked grasp after a new detection: the kept grasp `prev` (its quality fading while no
/// better one comes) fused with the frame's `raw` grasp.
///
/// Frame to frame the grasp moves by millimetres (a 15 cm/s object: 5 mm). A jump of more than
/// `max_jump_m` is, near the handover (`near`), the synthesiser losing part of the object at the
/// image border as the view narrows; farther away it is a better view if the new grasp is nearly
/// as good. Either way a grasp twice as good as the kept one is taken: the first lock may have
/// been a poor one; and so is one the hand fits over a kept one it was not checked to fit (a
/// tuning mesh's first fit came 5.5 cm from GG-CNN's grasp; refused as a jump, it left the
/// hand body to come down on the object, `random:17` seed 1001). Small moves are smoothed with
/// a weight scaled by the new grasp's share of the kept quality, so frames that see less of the
/// object (quality falling) barely drag the grasp.
pub(crate) fn fuse_grasp(
    prev: &SeenGrasp,
    raw: &SeenGrasp,
    near: bool,
    smoothing: f64,
    max_jump_m: f64,
) -> (Isometry3<f64>, f64) {
    let (prev_q, q) = (prev.quality, raw.quality);
    if raw.fitted && !prev.fitted {
        return (raw.pose, q);
    }
    let jump = (raw.pose.translation.vector - prev.pose.translation.vector).norm();
    if jump > max_jump_m {
        let much_better = q >= 2.0 * prev_q;
        let better = q >= 0.8 * prev_q;
        return if much_better || (better && !near) {
            (raw.pose, q)
        } else {
            (prev.pose, 0.9 * prev_q)
        };
    }
    let w = if prev_q > 0.0 {
        smoothing * (q / prev_q).min(1.0)
    } else {
        smoothing
    };
    let p = prev.pose.translation.vector * (1.0 - w) + raw.pose.translation.vector * w;
    (
        Isometry3::from_parts(p.into(), raw.pose.rotation),
        q.max(0.9 * prev_q),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn angle_mod_pi(v: &Vector3<f64>) -> f64 {
        v.y.atan2(v.x).rem_euclid(std::f64::consts::PI)
    }

    /// The window's axis, turned by `image_yaw_of_base_x`, is the image of the base x axis:
    /// checked against projecting a point and the point 1 cm along base x, for a camera looking
    /// straight down and one tilted 15° as on the wrist, at several wrist yaws. So the window
    /// keeps its orientation on the table however the wrist turns.
    #[test]
    fn window_turn_follows_the_base_x_axis_in_the_image() {
        use nalgebra::{Point3, Translation3, UnitQuaternion};
        let intr = Intrinsics::d415_640x480();
        for tilt_rad in [0.0, 0.26] {
            for yaw_rad in [-2.0f64, -0.5, 0.0, 0.4, 1.3, 3.0] {
                let base_T_cam = Isometry3::from_parts(
                    Translation3::new(0.45, 0.0, 0.4),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad)
                        * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
                        * UnitQuaternion::from_euler_angles(tilt_rad, 0.0, 0.0),
                );
                let cam_T_base = base_T_cam.inverse();
                let p = Point3::new(0.45, 0.0, 0.0);
                let uv0 = intr.project(&(cam_T_base * p)).unwrap();
                let uv1 = intr
                    .project(&(cam_T_base * (p + Vector3::x() * 0.01)))
                    .unwrap();
                let projected = (-(uv1.y - uv0.y)).atan2(uv1.x - uv0.x);
                let a = image_yaw_of_base_x(&base_T_cam);
                let diff = (a - projected + std::f64::consts::PI)
                    .rem_euclid(2.0 * std::f64::consts::PI)
                    - std::f64::consts::PI;
                // Straight down: exact; tilted: perspective bends it a little off the centre.
                let tol = if tilt_rad == 0.0 { 1e-9 } else { 0.1 };
                assert!(
                    diff.abs() < tol,
                    "tilt {tilt_rad} yaw {yaw_rad}: {a} vs {projected}"
                );
            }
        }
        // A wrist yaw of δ turns the window by δ (the sign depends on the view, the size not).
        let at = |yaw: f64| {
            image_yaw_of_base_x(&Isometry3::from_parts(
                Translation3::new(0.45, 0.0, 0.4),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                    * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            ))
        };
        assert!(((at(0.3) - at(0.0)).abs() - 0.3).abs() < 1e-9);
    }

    #[test]
    fn jaw_direction_turns_no_faster_than_the_bound() {
        let mut a = Approach::new(&ControllerConfig::default());
        let first = a.smooth_jaw(&Vector3::x(), 0.5, 1.0, 0.4, 0.0);
        let a0 = angle_mod_pi(&first);
        assert!(a0.min(std::f64::consts::PI - a0) < 1e-9, "{a0}");
        // A jaw seen at 60° a tenth of a second later turns only 0.04 rad.
        let dir = Vector3::new(0.5, 0.75f64.sqrt(), 0.0);
        let next = a.smooth_jaw(&dir, 0.9, 1.0, 0.4, 0.1);
        let a1 = angle_mod_pi(&next);
        assert!((a1 - 0.04).abs() < 1e-6, "{next:?}");
        // Modulo π: a jaw at 179° is 1° the other way from the first vote; with both it is the
        // strongest direction (0° and 179° share a bin), well within the bound (0.06 rad/0.15 s
        // from 0.04 rad), so it is followed to within the vote's mean of the two.
        let back = Vector3::new(179f64.to_radians().cos(), 179f64.to_radians().sin(), 0.0);
        let v = a.smooth_jaw(&back, 0.9, 1.0, 0.4, 0.25);
        let turned = angle_mod_pi(&v);
        assert!(
            (turned - 179.5f64.to_radians()).abs() < 0.6f64.to_radians(),
            "{}",
            turned.to_degrees()
        );
    }

    /// A jaw along a 40 × 120 mm box's long side is turned across it; on a later frame the map
    /// cannot judge (nothing seen) and the synthesiser's grasp has jumped 20 mm along the box:
    /// the last fit stands in where it was (the object is not moving: nothing fed forward),
    /// not the last frame's correction added to the jumped grasp.
    #[test]
    fn the_last_fit_stands_in_where_the_map_cannot_judge() {
        use crate::control::hand_fit::test_views::map_of;
        // The table at z = 0, as in the views.
        let cfg = ControllerConfig::default();
        assert_eq!(cfg.table_height_m, 0.0);
        let mut a = Approach::new(&cfg);
        let map = map_of(&[(0.5, 0.0, 0.02, 0.06, 0.05, 0.0)]);
        let (mut p, mut axis) = (nalgebra::Point3::new(0.5, 0.004, 0.05), Vector3::y());
        let outcome = a.apply_hand_fit(&map, &mut p, &mut axis, 0.0, &cfg);
        assert_eq!(outcome, FitOutcome::Moved);
        let across = angle_mod_pi(&axis);
        // The smallest turn (10° steps) that fits: within 25° of across.
        assert!(
            across.min(std::f64::consts::PI - across) < 25f64.to_radians(),
            "{axis:?}"
        );
        let fitted = (p, axis);
        let unseen = HeightMap::from_depth(
            &hal::DepthImage::new(640, 480),
            &Intrinsics::d415_640x480(),
            &Isometry3::translation(0.5, 0.0, 0.3),
            &cfg.approach.hand_fit,
            0.0,
        );
        let (mut p, mut axis) = (nalgebra::Point3::new(0.5, 0.024, 0.05), Vector3::y());
        let outcome = a.apply_hand_fit(&unseen, &mut p, &mut axis, 0.033, &cfg);
        assert_eq!(outcome, FitOutcome::Carried);
        assert_eq!((p, axis), fitted);
    }

    /// Where nothing near the synthesiser's grasp fits (its peak has wandered past the box's
    /// end) the hand is tried again where the last fit is predicted: a fresh fit there, not the
    /// old one carried (and, found where the prediction put it, not a measurement).
    #[test]
    fn the_hand_is_fitted_again_where_the_last_fit_is_predicted() {
        use crate::control::hand_fit::test_views::map_of;
        let cfg = ControllerConfig::default();
        let mut a = Approach::new(&cfg);
        let map = map_of(&[(0.5, 0.0, 0.02, 0.06, 0.05, 0.0)]);
        let (mut p, mut axis) = (nalgebra::Point3::new(0.5, 0.004, 0.05), Vector3::y());
        let outcome = a.apply_hand_fit(&map, &mut p, &mut axis, 0.0, &cfg);
        assert_eq!(outcome, FitOutcome::Moved);
        let fitted = (p, axis);
        let (mut p, mut axis) = (nalgebra::Point3::new(0.5, 0.09, 0.05), Vector3::y());
        let outcome = a.apply_hand_fit(&map, &mut p, &mut axis, 0.033, &cfg);
        assert_eq!(outcome, FitOutcome::Refitted);
        // The chord is sampled in map cells from where the search starts: the same fit to
        // within one.
        let cell_m = cfg.approach.hand_fit.cell_m;
        assert!((p - fitted.0).norm() <= cell_m, "{p} vs {}", fitted.0);
        assert!((axis - fitted.1).norm() < 1e-9);
    }

    /// The synthesiser's grasp across a 40 × 120 mm box 2 mm past its end, before any fit:
    /// the usual 6 mm shifts find no face for the pads there, the wider ones move the grasp
    /// onto the box, and without them the frame counts towards a refusal. Once a fit stands,
    /// a grasp there is refitted where the fit is, not searched for widely.
    #[test]
    fn an_unfitted_grasp_past_a_bars_end_is_shifted_onto_it() {
        use crate::control::hand_fit::test_views::map_of;
        let cfg = ControllerConfig::default();
        let map = map_of(&[(0.5, 0.0, 0.02, 0.06, 0.05, 0.0)]);
        let past_end = || (nalgebra::Point3::new(0.5, 0.062, 0.05), Vector3::x());
        let mut a = Approach::new(&cfg);
        let (mut p, mut axis) = past_end();
        let outcome = a.apply_hand_fit(&map, &mut p, &mut axis, 0.0, &cfg);
        assert_eq!(outcome, FitOutcome::Moved);
        assert_eq!(a.unfitted_judged_frames, 0);
        // The pads' 20 mm (sampled a millimetre inside their sides) on the box.
        assert!(p.y <= 0.06 - 0.009 && p.y >= 0.03, "{p}");
        assert!((p.x - 0.5).abs() < 0.002, "{p}");
        let mut narrow = cfg.clone();
        narrow.approach.hand_fit.unfitted_side_shift_m = cfg.approach.hand_fit.max_side_shift_m;
        let mut b = Approach::new(&narrow);
        let (mut q, mut axis) = past_end();
        let outcome = b.apply_hand_fit(&map, &mut q, &mut axis, 0.0, &narrow);
        assert_eq!(outcome, FitOutcome::NoFit);
        assert_eq!(b.unfitted_judged_frames, 1);
        let (mut q, mut axis) = past_end();
        let outcome = a.apply_hand_fit(&map, &mut q, &mut axis, 0.033, &cfg);
        assert_eq!(outcome, FitOutcome::Refitted);
        assert!((q - p).norm() <= cfg.approach.hand_fit.cell_m, "{q} vs {p}");
    }

    fn at(x: f64) -> Isometry3<f64> {
        Isometry3::translation(x, 0.0, 0.0)
    }

    /// A grasp on an object moving at 15 cm/s, seen every 33 ms: smoothed against where it
    /// was, it trails the object by a frame's travel (`v·dt·(1 − w)/w` at weight w = 0.5); moved
    /// on by the Kalman filter's estimate first, it does not.
    #[test]
    fn a_grasp_carried_forward_with_the_object_does_not_trail_it() {
        let cfg = ControllerConfig::default();
        let mut track = ObjectTrack::new(&cfg);
        let dt = 1.0 / 30.0;
        let at = |t: f64| Isometry3::translation(0.4 + 0.15 * t, 0.05, 0.1);
        let fuse =
            |prev: &Isometry3<f64>, t: f64| fused(&seen(prev, 0.5), &seen(&at(t), 0.5), false).0;
        let (mut carried, mut trailing) = (at(0.0), at(0.0));
        track.see_grasp(0.0, carried.translation.vector, &cfg, 0.0);
        let mut t = 0.0;
        for k in 1..=60 {
            t = k as f64 * dt;
            carried = fuse(&track.carried_forward(&carried, t - dt, t), t);
            trailing = fuse(&trailing, t);
            track.see_grasp(t, carried.translation.vector, &cfg, t);
        }
        let behind = |g: &Isometry3<f64>| at(t).translation.x - g.translation.x;
        assert!(
            (behind(&trailing) - 0.15 * dt).abs() < 1e-4,
            "{}",
            behind(&trailing)
        );
        assert!(behind(&carried).abs() < 5e-4, "{}", behind(&carried));
    }

    /// [`fuse_grasp`] with the default smoothing (0.5) and largest jump (2 cm).
    fn fused(prev: &SeenGrasp, raw: &SeenGrasp, near: bool) -> (Isometry3<f64>, f64) {
        fuse_grasp(prev, raw, near, 0.5, 0.02)
    }

    fn seen(pose: &Isometry3<f64>, quality: f64) -> SeenGrasp {
        SeenGrasp {
            pose: *pose,
            quality,
            fitted: false,
        }
    }

    #[test]
    fn grasp_fusion_smooths_small_moves_by_quality() {
        // Equal quality: the configured smoothing.
        let (g, q) = fused(&seen(&at(0.0), 0.8), &seen(&at(0.01), 0.8), true);
        assert!((g.translation.x - 0.005).abs() < 1e-12 && (q - 0.8).abs() < 1e-12);
        // A quarter of the kept quality: a quarter of the weight, the kept quality fading.
        let (g, q) = fused(&seen(&at(0.0), 0.8), &seen(&at(0.01), 0.2), true);
        assert!((g.translation.x - 0.00125).abs() < 1e-12, "{g}");
        assert!((q - 0.72).abs() < 1e-12);
    }

    #[test]
    fn grasp_fusion_rejects_jumps_near_unless_much_better() {
        // Near the handover a jump to a similar grasp is a truncated view: kept, quality fading.
        let (g, q) = fused(&seen(&at(0.0), 0.5), &seen(&at(0.05), 0.6), true);
        assert_eq!(g, at(0.0));
        assert!((q - 0.45).abs() < 1e-12);
        // Farther away the same jump is a better view.
        let (g, _) = fused(&seen(&at(0.0), 0.5), &seen(&at(0.05), 0.6), false);
        assert_eq!(g, at(0.05));
        // Far and much worse: kept.
        let (g, _) = fused(&seen(&at(0.0), 0.5), &seen(&at(0.05), 0.3), false);
        assert_eq!(g, at(0.0));
        // A poor first lock does not freeze the grasp: twice as good is taken even near.
        let (g, q) = fused(&seen(&at(0.0), 0.03), &seen(&at(0.03), 0.25), true);
        assert_eq!(g, at(0.03));
        assert_eq!(q, 0.25);
        // A grasp the hand fits replaces one it was not checked to fit, however far and poor;
        // once fitted, the rules above hold again.
        let fitted = |x: f64, quality: f64| SeenGrasp {
            fitted: true,
            ..seen(&at(x), quality)
        };
        let (g, _) = fused(&seen(&at(0.0), 0.5), &fitted(0.055, 0.3), true);
        assert_eq!(g, at(0.055));
        let (g, _) = fused(&fitted(0.0, 0.5), &fitted(0.05, 0.6), true);
        assert_eq!(g, at(0.0));
        let (g, _) = fused(&fitted(0.0, 0.5), &seen(&at(0.05), 0.6), true);
        assert_eq!(g, at(0.0));
    }
}
