//! Association of each frame's candidates over a stage, using the robot.
//!
//! The frames of a stage are not independent: the robot moves the needle or the probe in a
//! known way, so the needle point of every frame lies where one stage model puts it. Each
//! detector returns its candidates per frame (best first, whatever their score); for every
//! stage and plane, one model is fitted robustly to the candidates (hypotheses from minimal
//! sets of frames, one candidate each; the one explaining most candidates wins, refined by
//! least squares) and each frame takes the candidate it explains, or none:
//! - probe-init: one image-to-flange registration maps the points onto the tip positions that
//!   the pivot's tip and the flange poses give in `L` (a registration model); a frame
//!   whose tip the registration puts far from the plane shows no needle;
//! - needle-translation and probe-translation (and validation states where only that motor
//!   moves): the point moves on a straight line in proportion to the command
//!   (a line model);
//! - probe-rotation (and validation states where only the rotation moves), T plane: the point
//!   where the needle crosses the plane turns about the axis' image in proportion to the angle
//!   (a circle model).
//!
//! Tissue is still in the base as the needle is: while the probe translates or turns, every
//! echo of the tissue moves in the image just as the needle does. So the stages are taken in
//! the calibration's order and each model must also pass where the kinematics known so far put
//! the needle at the stage's zero command (within
//! [`AssociationOptions::anchor_px`]): probe-init first (random poses, which tissue does not
//! follow), giving the image-to-flange transforms; then the needle translation (the tip at
//! `d_n = 0`), giving the needle's direction; then the probe's sweeps; then a calibration of
//! what was chosen, whose predictions anchor the validation states' models and pick the point
//! of states where several motors move (nearest candidate within the gate). A probe sweep that
//! nothing anchors takes its identity from the frames' evidence: trusted only if the detector
//! takes at least half of its points by their own score. Labelled folders
//! and sequences without poses keep each frame's own best candidate.
//!
//! A frame's own detection that the fitted model contradicts (no candidate within the gate) is
//! left out with a warning naming the frame and its distance from the model; a frame without a
//! detection of its own takes a weaker candidate the model explains, judged by its contrast
//! over the local speckle ([`AssociationOptions::min_spot_contrast`],
//! [`AssociationOptions::min_shaft_contrast`]) rather than by the frame-alone score, which asks
//! for signs (a comet tail, entry from the border) a needle may lack; where no candidate is near,
//! the frame is searched again around the prediction (T: from lower local maxima; S: the
//! candidate lines' ends read near it). A model is
//! only trusted when it explains enough frames ([`AssociationOptions::min_inliers`]); else the
//! stage keeps its frames' own detections. Multi-spot T detection (wire phantoms) is left alone.

pub(crate) mod kinematics;
pub(crate) mod models;
pub(crate) mod ransac;
mod stage;

use truscal_geometry::Plane;

use crate::calibrate::{
    calibrate_tracks, run_needle_translation, run_pivot, run_probe_init, CalibrateOptions, Motor,
    MOTOR_ZERO_TOLERANCE,
};
use crate::detection::DetectJob;
use crate::elevation::ElevationBeam;
use crate::error::Warning;
use crate::session::{PoseRow, Session, StageKind};
use crate::tracks::{image_key, TrackPoint, Tracks};
use kinematics::{At, Known};
use models::{Angle, MotorCircle, MotorLine, TipInFlange, TipRegistration};
use ransac::StageModel;
pub use stage::Research;
use stage::{decide, fit_stage, judged_alone, Identity, StageFrames};

/// One candidate needle point of a frame: the axis point, pixels, the detector's score and the
/// echo's contrast over its surroundings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// `(u, v)`, pixels (pixel centres at integers).
    pub uv: (f64, f64),
    /// The detector's score in `[0, 1]`.
    pub score: f64,
    /// The echo over the local speckle, noise levels (S: the shaft's median level; T: the
    /// spot's peak).
    pub contrast: f64,
    /// Where the point is less certain along one direction than across it (S: along the
    /// needle, where the echo's end lies), that direction and how much less; `None`: equally
    /// certain every way (T).
    pub along: Option<Along>,
}

/// A candidate's direction of lesser certainty: distances along `dir_px` count `1 / factor` of
/// their length (see [`Candidate::distance_px`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Along {
    /// Unit vector in the image, `(u, v)`.
    pub dir_px: (f64, f64),
    /// How many times less certain the point is along `dir_px` than across it (at least 1).
    pub factor: f64,
}

impl Candidate {
    /// A candidate equally certain every way (see [`Candidate::along`]).
    pub fn at(uv: (f64, f64), score: f64, contrast: f64) -> Self {
        Candidate {
            uv,
            score,
            contrast,
            along: None,
        }
    }

    /// The distance of the candidate from a predicted point `p` (pixels) that the association's
    /// gates compare: the Euclidean distance, its component along [`Candidate::along`]'s
    /// direction divided by that factor.
    pub fn distance_px(&self, p: (f64, f64)) -> f64 {
        let (du, dv) = (self.uv.0 - p.0, self.uv.1 - p.1);
        match self.along {
            Some(Along {
                dir_px: (a, b),
                factor,
            }) if factor > 1.0 => {
                let t = du * a + dv * b;
                let n = dv * a - du * b;
                n.hypot(t / factor)
            }
            _ => du.hypot(dv),
        }
    }
}

/// How a frame's point was chosen (`tracks.csv`'s `chosen` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Chosen {
    /// The frame's own best candidate (scoring at least the detector's threshold), judged alone.
    Frame,
    /// The candidate the stage's model explains (the frame's own best, or a weaker one).
    Model,
    /// Nothing: no candidate scored enough, or none lies where the model puts the needle.
    None,
    /// The frame's own detection lies far from where the stage's model puts the needle, and no
    /// candidate is near there: left out.
    Contradicts,
}

impl Chosen {
    /// The column's text.
    pub fn as_str(self) -> &'static str {
        match self {
            Chosen::Frame => "frame",
            Chosen::Model => "model",
            Chosen::None => "none",
            Chosen::Contradicts => "contradicts",
        }
    }

    /// Parses [`Chosen::as_str`]'s text.
    pub fn parse(s: &str) -> Option<Chosen> {
        match s {
            "frame" => Some(Chosen::Frame),
            "model" => Some(Chosen::Model),
            "none" => Some(Chosen::None),
            "contradicts" => Some(Chosen::Contradicts),
            _ => None,
        }
    }
}

/// Options of the association (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct AssociationOptions {
    /// Associate at all (default true; `false`: every frame judged alone).
    pub enabled: bool,
    /// Largest distance of a candidate from the model's prediction that the model explains,
    /// pixels (default 6: detection error and the model's approximations, e.g. a needle not
    /// quite parallel to the rotation axis); widened, up to 2.5 times, to three robust standard
    /// deviations of the distances the fitted model shows.
    pub gate_px: f64,
    /// Lowest score of a candidate a model may take (default 0: the score is a frame-alone
    /// confidence, which asks for signs such as a comet tail that a needle may not show; near
    /// where the model puts the needle its contrast is the evidence, see `min_spot_contrast`,
    /// `min_shaft_contrast`; the detectors' own threshold, for a whole frame, is 0.3).
    pub min_score: f64,
    /// Lowest contrast of a T-plane candidate (its peak over the local speckle) a model may
    /// take, noise levels (default 2.5: within the gate's disc a few speckle maxima fall, and
    /// the brightest of them reaches this in a few percent of frames).
    pub min_spot_contrast: f64,
    /// Lowest contrast of an S-plane candidate (its shaft's median level over the surroundings)
    /// a model may take, noise levels (default 1: a median over a shaft of hundreds of pixels;
    /// a straight run of speckle barely rises above its surroundings).
    pub min_shaft_contrast: f64,
    /// Least number of frames a model must explain to be trusted (default 6: a registration's
    /// minimal set is 3 frames, and a candidate lies within the gate of a wrong model's
    /// prediction by chance in well under 1 % of frames, so 3 more are beyond chance).
    pub min_inliers: usize,
    /// Probe-init: largest distance of the predicted tip from the plane at which a frame is
    /// expected to show it, mm (default 2: the elevation beam's sensitivity is small beyond).
    pub max_elevation_mm: f64,
    /// Largest distance of a sweep's model, at the stage's zero command, from where the
    /// kinematics known so far put the needle there, pixels (default 20: the registration's
    /// error over the plane and the gate).
    pub anchor_px: f64,
    /// Candidates per frame that a hypothesis draws from, highest contrast first (default 8).
    pub draw_from: usize,
    /// Hypotheses per search at most (default 20000).
    pub max_hypotheses: usize,
    /// How many times farther from the prediction an S-plane candidate may lie along its
    /// needle line than across it, within the gate (default 3: across the needle the whole
    /// shaft fixes the line to about a pixel; along it the echo's end is where the tip's bevel
    /// fades, up to 1.5 mm, 15 px at 0.1 mm, before the tip, and a weak echo's end spreads over
    /// several pixels). 1: a round gate.
    pub s_along_factor: f64,
}

impl Default for AssociationOptions {
    fn default() -> Self {
        AssociationOptions {
            enabled: true,
            gate_px: 6.0,
            min_score: 0.0,
            min_spot_contrast: 2.5,
            min_shaft_contrast: 1.0,
            min_inliers: 6,
            max_elevation_mm: 2.0,
            anchor_px: 20.0,
            draw_from: 8,
            max_hypotheses: 20000,
            s_along_factor: 3.0,
        }
    }
}

/// A frame's chosen point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pick {
    /// The point, pixels; `None`: not found (or left out).
    pub uv: Option<(f64, f64)>,
    /// Its score (the best candidate's score where nothing was chosen); `None` where the frame
    /// could not be read.
    pub score: Option<f64>,
    /// How it was chosen.
    pub chosen: Chosen,
}

/// What the association did in one stage and plane.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StageAssociation {
    /// Stage folder, e.g. `probe-rotation`.
    pub stage: String,
    /// Plane.
    pub plane: Plane,
    /// The model fitted (`line`, `circle`, `registration`, `kinematics`: the calibration's
    /// prediction), or `none` (frames judged alone).
    pub model: &'static str,
    /// Frames of the stage in the plane.
    pub frames: usize,
    /// Frames with a detection of their own.
    pub detected: usize,
    /// Frames the model explains (a candidate within the gate).
    pub explained: usize,
    /// RMS distance of the chosen candidates from the model, pixels.
    pub rms_px: f64,
    /// Frames given a candidate other than their own detection (or one where they had none).
    pub changed: usize,
    /// Frames whose own detection the model contradicts (left out).
    pub contradicted: usize,
    /// The gate the frames were decided with, pixels (the data's spread, see
    /// [`AssociationOptions::gate_px`]; NaN without a model).
    pub gate_px: f64,
    /// Why no model was used, where none was.
    pub note: Option<String>,
}

/// The association's result: one pick per job (in job order), what each stage did, and the
/// warnings for the frames left out.
#[derive(Debug, Clone, Default)]
pub struct Association {
    /// One per job, in job order.
    pub picks: Vec<Pick>,
    /// Per stage and plane with frames.
    pub stages: Vec<StageAssociation>,
    /// One per contradicted frame (names the frame, its detection and its distance).
    pub warnings: Vec<Warning>,
}

/// Every job's own best candidate where it scores at least `min_score` of its plane (the
/// frame judged alone).
pub fn independent_picks(cands: &[Option<Vec<Candidate>>], min_score: impl Fn(usize) -> f64) -> Vec<Pick> {
    cands
        .iter()
        .enumerate()
        .map(|(i, c)| match c {
            None => Pick {
                uv: None,
                score: None,
                chosen: Chosen::None,
            },
            Some(c) => match c.first() {
                Some(b) if b.score >= min_score(i) => Pick {
                    uv: Some(b.uv),
                    score: Some(b.score),
                    chosen: Chosen::Frame,
                },
                b => Pick {
                    uv: None,
                    score: Some(b.map_or(0.0, |b| b.score)),
                    chosen: Chosen::None,
                },
            },
        })
        .collect()
}

/// What a stage's frames in one plane are fitted with.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fit {
    Line(Motor),
    Circle,
    Registration,
    /// Several motors move (or none): the calibration's prediction.
    Kinematics,
}

/// The motors that move over a stage's rows (a spread beyond the zero tolerance).
fn moving(rows: &[&PoseRow]) -> Vec<Motor> {
    [Motor::Needle, Motor::ProbeTranslation, Motor::ProbeRotation]
        .into_iter()
        .filter(|m| {
            let (lo, hi) = rows.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), r| {
                let x = m.value(r);
                (l.min(x), h.max(x))
            });
            hi - lo > MOTOR_ZERO_TOLERANCE
        })
        .collect()
}

fn fit_for(sf: &StageFrames<'_>) -> Fit {
    if sf.stage.kind == StageKind::ProbeInit {
        return Fit::Registration;
    }
    let rows: Vec<&PoseRow> = sf.jobs.iter().map(|j| j.1).collect();
    match moving(&rows).as_slice() {
        [] => Fit::Kinematics,
        [Motor::ProbeRotation] if sf.plane == Plane::T => Fit::Circle,
        [Motor::ProbeRotation] => Fit::Kinematics,
        [m] => Fit::Line(*m),
        _ => Fit::Kinematics,
    }
}

/// The calibration options the association's own calibrations run with (no cross-validation,
/// no elevation-beam correction, poor stages accepted: they only predict).
fn quick_calibration() -> CalibrateOptions {
    CalibrateOptions {
        cross_validate: false,
        accept_poor: true,
        elevation: ElevationBeam::Off,
        ..CalibrateOptions::default()
    }
}

/// The tracks of the current picks (single-needle frames).
fn picked_tracks(jobs: &[DetectJob], picks: &[Pick]) -> Tracks {
    let mut t = Tracks::new();
    for (j, p) in jobs.iter().zip(picks) {
        t.push(TrackPoint {
            stage: j.stage.clone(),
            frame: j.frame,
            plane: j.plane,
            image: image_key(&j.image),
            uv: p.uv,
            score: p.score,
            chosen: Some(p.chosen),
        });
    }
    t
}

/// Associates the candidates of every stage of `session` (see the module docs). `jobs` and
/// `cands` run in parallel (`None`: the frame could not be read, or takes no part);
/// `min_score(i)` is the detector's own threshold for job `i`; `research` looks at a frame again
/// where a model puts the needle and no candidate is near (see [`Research`]).
pub fn associate_session(
    session: &Session,
    jobs: &[DetectJob],
    cands: &[Option<Vec<Candidate>>],
    min_score: impl Fn(usize) -> f64,
    research: &Research<'_>,
    opts: &AssociationOptions,
) -> Association {
    let mut out = Association {
        picks: independent_picks(cands, &min_score),
        ..Association::default()
    };
    if !opts.enabled {
        return out;
    }
    let cal = quick_calibration();
    let mut known = Known {
        tip_mm: run_pivot(session, &cal).ok().map(|t| t.0),
        ..Known::default()
    };
    let mut groups: Vec<(StageFrames<'_>, Fit)> = Vec::new();
    for stage in &session.stages {
        for plane in Plane::ALL {
            let sf = StageFrames {
                stage,
                plane,
                spacing: session.config.spacing(plane),
                own_score: f64::INFINITY,
                jobs: jobs
                    .iter()
                    .enumerate()
                    .filter(|(i, j)| j.stage == stage.name && j.plane == plane && cands[*i].is_some())
                    .filter_map(|(i, j)| stage.row(j.frame).map(|r| (i, r)))
                    .collect(),
            };
            if let Some(&(j, _)) = sf.jobs.first() {
                let fit = fit_for(&sf);
                groups.push((
                    StageFrames {
                        own_score: min_score(j),
                        ..sf
                    },
                    fit,
                ));
            }
        }
    }
    let mut results: Vec<Option<StageAssociation>> = vec![None; groups.len()];
    let kinds = |k: StageKind| move |g: &(StageFrames<'_>, Fit)| g.0.stage.kind == k;
    // 1. probe-init: the registration, then the image-to-flange transforms
    let step = |pick: &dyn Fn(&(StageFrames<'_>, Fit)) -> bool, results: &[Option<StageAssociation>]| {
        (0..groups.len())
            .filter(|&i| results[i].is_none() && pick(&groups[i]))
            .collect::<Vec<usize>>()
    };
    let ctx = StepContext {
        cands,
        opts,
        research,
    };
    let at = step(&kinds(StageKind::ProbeInit), &results);
    run_step(&at, &groups, &known, &ctx, &mut out, &mut results);
    if let Some(tip) = known.tip_mm {
        let tracks = picked_tracks(jobs, &out.picks);
        for plane in Plane::ALL {
            if let Ok((pc, _)) = run_probe_init(session, &tracks, plane, &tip, &cal, &mut Vec::new()) {
                known.planes.insert(plane, pc);
            }
        }
    }
    // 2. the needle translation, then the needle's direction
    let at = step(&kinds(StageKind::NeedleTranslation), &results);
    run_step(&at, &groups, &known, &ctx, &mut out, &mut results);
    if let (Some(tip), Some(s)) = (known.tip_mm, known.planes.get(&Plane::S).copied()) {
        let tracks = picked_tracks(jobs, &out.picks);
        if let Ok((v_n, _)) = run_needle_translation(session, &tracks, &s, &tip, &cal, &mut Vec::new()) {
            known.needle_direction = Some(v_n);
        }
    }
    // 3. the probe's sweeps
    let sweep = |g: &(StageFrames<'_>, Fit)| {
        matches!(
            g.0.stage.kind,
            StageKind::ProbeTranslation | StageKind::ProbeRotation
        )
    };
    let at = step(&sweep, &results);
    run_step(&at, &groups, &known, &ctx, &mut out, &mut results);
    // 4. a calibration of what was chosen: the validation states
    if let Ok(run) = calibrate_tracks(session, &picked_tracks(jobs, &out.picks), &cal) {
        let c = &run.calibration;
        known.needle_direction = Some(c.needle.direction);
        known.planes = c.planes.clone();
        known.probe = Some(c.probe);
    }
    let at = step(&|_| true, &results);
    run_step(&at, &groups, &known, &ctx, &mut out, &mut results);
    out.stages = results.into_iter().flatten().collect();
    out
}

/// What every stage of a step is associated with.
struct StepContext<'a, 'r> {
    cands: &'a [Option<Vec<Candidate>>],
    opts: &'a AssociationOptions,
    research: &'a Research<'r>,
}

/// Associates the groups `at` of one step, in parallel (within a step the known kinematics do
/// not change, and each group picks only for its own frames), their picks, figures and
/// warnings merged in group order: the same result as one after the other.
fn run_step(
    at: &[usize],
    groups: &[(StageFrames<'_>, Fit)],
    known: &Known,
    ctx: &StepContext<'_, '_>,
    out: &mut Association,
    results: &mut [Option<StageAssociation>],
) {
    use rayon::prelude::*;
    let runs: Vec<(usize, StageAssociation, Association)> = at
        .par_iter()
        .with_max_len(1)
        .map(|&i| {
            let mut own = Association {
                picks: out.picks.clone(),
                stages: Vec::new(),
                warnings: Vec::new(),
            };
            let (sf, fit) = &groups[i];
            let r = run_group(sf, *fit, ctx.cands, known, ctx.opts, ctx.research, &mut own);
            (i, r, own)
        })
        .collect();
    for (i, r, own) in runs {
        for &(j, _) in &groups[i].0.jobs {
            out.picks[j] = own.picks[j];
        }
        out.warnings.extend(own.warnings);
        results[i] = Some(r);
    }
}

/// Associates one stage's frames in one plane with its model (anchored where the kinematics
/// known so far predict its zero command).
fn run_group(
    sf: &StageFrames<'_>,
    fit: Fit,
    cands: &[Option<Vec<Candidate>>],
    known: &Known,
    opts: &AssociationOptions,
    research: &Research<'_>,
    out: &mut Association,
) -> StageAssociation {
    let spacing = known.planes.get(&sf.plane).map(|p| p.spacing).or(sf.spacing);
    let scale = spacing.map_or((1.0, 1.0), |s| (s.sx_mm, s.sy_mm));
    // where the kinematics put the needle at the stage's zero command (the row nearest it)
    let anchor = |m: Motor| -> Option<(f64, (f64, f64))> {
        let row = sf
            .jobs
            .iter()
            .map(|j| j.1)
            .min_by(|a, b| m.value(a).abs().total_cmp(&m.value(b).abs()))?;
        let at = At::row_with_zero(row, Some(m));
        Some((0.0, known.predict(sf.plane, row, &at, opts.max_elevation_mm)?))
    };
    let near = |p: (f64, f64), q: (f64, f64)| (p.0 - q.0).hypot(p.1 - q.1) <= opts.anchor_px;
    let mut r = match fit {
        Fit::Registration => match known.tip_mm {
            Some(tip) => {
                let input = |r: &PoseRow| {
                    let at_zero = [Motor::Needle, Motor::ProbeTranslation, Motor::ProbeRotation]
                        .iter()
                        .all(|m| m.value(r).abs() <= MOTOR_ZERO_TOLERANCE);
                    let (right, left) = (r.right?, r.left?);
                    at_zero.then(|| TipInFlange {
                        tip_mm: left.0.inverse_transform_point(&(right.0 * tip)),
                        spacing: sf.spacing,
                        max_elevation_mm: opts.max_elevation_mm,
                    })
                };
                let fitted = fit_stage::<TipRegistration>(sf, cands, input, &|_| true, opts);
                decide(
                    sf,
                    fitted,
                    ("registration", Identity::FromModel),
                    opts,
                    research,
                    out,
                )
            }
            None => judged_alone(sf, out, "no pivot tip (pivot stage missing or failed)"),
        },
        Fit::Line(m) => {
            let a = anchor(m);
            let accept = |l: &MotorLine| a.is_none_or(|(d, p)| l.predict(d).is_some_and(|q| near(q, p)));
            let fitted = fit_stage::<MotorLine>(sf, cands, |r| Some(m.value(r)), &accept, opts);
            // tissue moves along the probe's translation as the needle does; not along the
            // needle's own
            let identity = if a.is_none() && m != Motor::Needle {
                Identity::FromEvidence
            } else {
                Identity::FromModel
            };
            let mut r = decide(sf, fitted, ("line", identity), opts, research, out);
            if a.is_none() && r.model != "none" {
                r.note = Some("not anchored: the kinematics known so far do not predict this stage".into());
            }
            r
        }
        Fit::Circle => {
            let a = anchor(Motor::ProbeRotation);
            let run = |sign: f64| {
                let accept = |c: &MotorCircle| {
                    a.is_none_or(|(d, p)| {
                        c.predict(Angle { deg: d, scale, sign })
                            .is_some_and(|q| near(q, p))
                    })
                };
                let input = |r: &PoseRow| {
                    Some(Angle {
                        deg: Motor::ProbeRotation.value(r),
                        scale,
                        sign,
                    })
                };
                fit_stage::<MotorCircle>(sf, cands, input, &accept, opts)
            };
            let (p, n) = (run(1.0), run(-1.0));
            let cost = |x: &stage::Fitted<MotorCircle>| x.found.as_ref().map_or(f64::INFINITY, |f| f.cost);
            let fitted = if cost(&p) <= cost(&n) { p } else { n };
            let identity = if a.is_none() {
                Identity::FromEvidence
            } else {
                Identity::FromModel
            };
            let mut r = decide(sf, fitted, ("circle", identity), opts, research, out);
            if a.is_none() && r.model != "none" {
                r.note = Some("not anchored: the kinematics known so far do not predict this stage".into());
            }
            r
        }
        Fit::Kinematics => stage::by_kinematics(sf, cands, known, opts, research, out),
    };
    // a sweep whose own model is not trusted, after the calibration of what was chosen (the
    // validation states): that calibration still predicts every frame, which beats judging
    // them alone
    if r.model == "none" && known.probe.is_some() && fit != Fit::Kinematics {
        let why = r.note.take().unwrap_or_default();
        let mut k = stage::by_kinematics(sf, cands, known, opts, research, out);
        k.note = Some(format!("{why}; by the calibration's prediction instead"));
        return k;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candidate_is_farther_across_its_needle_than_along_it() {
        // a needle at 30 degrees: along it (cos 30, sin 30), across it (-sin 30, cos 30)
        let a = 30f64.to_radians();
        let (t, n) = ((a.cos(), a.sin()), (-a.sin(), a.cos()));
        let s = Candidate {
            along: Some(Along {
                dir_px: t,
                factor: 3.0,
            }),
            ..Candidate::at((100.0, 50.0), 0.5, 2.0)
        };
        let from = |k: f64, d: (f64, f64)| (100.0 - k * d.0, 50.0 - k * d.1);
        assert!((s.distance_px(from(15.0, t)) - 5.0).abs() < 1e-9);
        assert!((s.distance_px(from(5.0, n)) - 5.0).abs() < 1e-9);
        // 9 px along and 4 across: hypot(3, 4)
        let p = (100.0 - 9.0 * t.0 - 4.0 * n.0, 50.0 - 9.0 * t.1 - 4.0 * n.1);
        assert!((s.distance_px(p) - 5.0).abs() < 1e-9);
        // equally certain every way (T), or a factor of 1: the Euclidean distance
        let round = Candidate { along: None, ..s };
        assert!((round.distance_px(from(15.0, t)) - 15.0).abs() < 1e-9);
        let one = Candidate {
            along: Some(Along {
                dir_px: t,
                factor: 1.0,
            }),
            ..s
        };
        assert!((one.distance_px(from(15.0, t)) - 15.0).abs() < 1e-9);
    }
}
