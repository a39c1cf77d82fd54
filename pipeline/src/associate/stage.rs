//! One stage's frames in one plane: the robust search for its model, and the decision per
//! frame (the candidate the model explains, or none; the frame's own detection left out where
//! the model contradicts it).

use truscal_geometry::{PixelSpacing, Plane};

use super::kinematics::{At, Known};
use super::ransac::{search, Found, Observation, SearchOptions, StageModel};
use super::{Association, AssociationOptions, Candidate, Chosen, Pick, StageAssociation};
use crate::error::Warning;
use crate::session::{PoseRow, Stage};

/// One stage's frames in one plane: the jobs' indices with their rows.
pub(crate) struct StageFrames<'a> {
    pub stage: &'a Stage,
    pub plane: Plane,
    /// The session's spacing of the plane, when given.
    pub spacing: Option<PixelSpacing>,
    /// The detector's own threshold in this plane: a candidate scoring this much is usable
    /// whatever its contrast.
    pub own_score: f64,
    pub jobs: Vec<(usize, &'a PoseRow)>,
}

impl StageFrames<'_> {
    /// Frames with a detection of their own.
    fn detected(&self, out: &Association) -> usize {
        self.jobs
            .iter()
            .filter(|(j, _)| out.picks[*j].uv.is_some())
            .count()
    }

    /// The figures of this stage before any decision.
    fn figures(&self, model: &'static str, out: &Association) -> StageAssociation {
        StageAssociation {
            stage: self.stage.name.clone(),
            plane: self.plane,
            model,
            frames: self.jobs.len(),
            detected: self.detected(out),
            explained: 0,
            rms_px: f64::NAN,
            changed: 0,
            contradicted: 0,
            gate_px: f64::NAN,
            note: None,
        }
    }
}

/// The search settings for one stage (the seed from its name, so runs repeat).
fn search_options(o: &AssociationOptions, stage: &str, plane: Plane) -> SearchOptions {
    let seed = stage
        .bytes()
        .chain(plane.as_str().bytes())
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
        });
    SearchOptions {
        gate_px: o.gate_px,
        max_hypotheses: o.max_hypotheses,
        draw_from: o.draw_from,
        seed,
    }
}

/// Whether a model may take `c` in `plane`: it scores the detector's own threshold
/// `own_score`, or at least [`AssociationOptions::min_score`] with the plane's least contrast
/// ([`AssociationOptions::min_spot_contrast`], [`AssociationOptions::min_shaft_contrast`]).
fn may_take(c: &Candidate, plane: Plane, own_score: f64, o: &AssociationOptions) -> bool {
    let min_contrast = match plane {
        Plane::S => o.min_shaft_contrast,
        Plane::T => o.min_spot_contrast,
    };
    c.score >= own_score || (c.score >= o.min_score && c.contrast >= min_contrast)
}

/// The candidates a model may take in a frame (see [`may_take`]), highest contrast first (the
/// order hypotheses draw from: a needle without the signs a frame alone asks for scores low,
/// not its contrast).
fn usable(c: &Option<Vec<Candidate>>, sf: &StageFrames<'_>, o: &AssociationOptions) -> Vec<Candidate> {
    let mut out: Vec<Candidate> = c
        .iter()
        .flatten()
        .filter(|c| may_take(c, sf.plane, sf.own_score, o))
        .copied()
        .collect();
    out.sort_by(|a, b| b.contrast.total_cmp(&a.contrast));
    out
}

/// A stage's search: per job (in `sf.jobs` order) its index among the observations (`None`
/// without an input), the model found, and the observations.
pub(crate) struct Fitted<M: StageModel> {
    pub at: Vec<Option<usize>>,
    pub found: Option<Found<M>>,
    pub obs: Vec<Observation<M::Input>>,
}

/// Runs the search for `sf` with inputs from `input` (frames without an input take no part),
/// among the models `accept` takes.
pub(crate) fn fit_stage<M: StageModel>(
    sf: &StageFrames<'_>,
    cands: &[Option<Vec<Candidate>>],
    input: impl Fn(&PoseRow) -> Option<M::Input>,
    accept: &dyn Fn(&M) -> bool,
    opts: &AssociationOptions,
) -> Fitted<M> {
    let (at, obs) = {
        let mut at = Vec::new();
        let mut obs = Vec::new();
        for &(j, row) in &sf.jobs {
            match input(row) {
                Some(x) => {
                    at.push(Some(obs.len()));
                    obs.push(Observation {
                        input: x,
                        candidates: usable(&cands[j], sf, opts),
                    });
                }
                None => at.push(None),
            }
        }
        (at, obs)
    };
    let found = search::<M>(&obs, &search_options(opts, &sf.stage.name, sf.plane), accept);
    Fitted { at, found, obs }
}

/// The figures of a stage whose frames are judged alone.
pub(crate) fn judged_alone(sf: &StageFrames<'_>, out: &Association, why: &str) -> StageAssociation {
    let mut f = sf.figures("none", out);
    f.note = Some(why.to_string());
    f
}

/// Per frame of `sf` (in order): the candidate chosen with its distance from the prediction
/// (pixels), and the prediction.
type Decisions = Vec<(Option<(Candidate, f64)>, Option<(f64, f64)>)>;

/// A second look at a frame where the model puts the needle and no candidate is near: job
/// index, predicted point and search radius (pixels) to the candidates found there.
pub type Research<'a> = dyn Fn(usize, (f64, f64), f64) -> Vec<Candidate> + Sync + 'a;

/// Whether `c` lies within `gate` of the prediction `p` (pixels) only by its tolerance along
/// the needle (see [`Candidate::along`]), farther than `gate` in the image.
fn taken_along_only(c: &Candidate, p: (f64, f64), gate: f64) -> bool {
    c.along.is_some() && (c.uv.0 - p.0).hypot(c.uv.1 - p.1) > gate
}

/// Of a frame's first pick and its second look's, the one nearer the prediction (the first on
/// a tie), or whichever there is.
fn nearer(first: Option<(Candidate, f64)>, again: Option<(Candidate, f64)>) -> Option<(Candidate, f64)> {
    match (first, again) {
        (Some(a), Some(b)) if b.1 < a.1 => Some(b),
        (a, b) => a.or(b),
    }
}

/// The nearest of `cands` to `p` within `gate` that a model may take.
fn nearest_usable(
    cands: Vec<Candidate>,
    p: (f64, f64),
    gate: f64,
    sf: &StageFrames<'_>,
    o: &AssociationOptions,
) -> Option<(Candidate, f64)> {
    cands
        .into_iter()
        .filter(|c| may_take(c, sf.plane, sf.own_score, o))
        .map(|c| (c, c.distance_px(p)))
        .filter(|&(_, d)| d <= gate)
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Applies the decisions to the frames: the explained candidate is taken (where none is, the
/// frame is searched again where the model puts the needle, see [`Research`]); a frame whose
/// own detection is still not explained is left out with a warning naming it and its distance.
fn apply(
    sf: &StageFrames<'_>,
    decisions: Decisions,
    (model, gate): (&'static str, f64),
    opts: &AssociationOptions,
    research: &Research<'_>,
    out: &mut Association,
) -> StageAssociation {
    let mut figures = sf.figures(model, out);
    figures.gate_px = gate;
    let mut sq = 0.0;
    // the second looks, in parallel (each reads its frame again)
    let again: Vec<Option<(Candidate, f64)>> = {
        use rayon::prelude::*;
        sf.jobs
            .par_iter()
            .zip(decisions.par_iter())
            .with_max_len(1)
            .map(|(&(j, _), (pick, predicted))| match (pick, predicted) {
                (None, Some(p)) => nearest_usable(research(j, *p, gate), *p, gate, sf, opts),
                // a point taken by its tolerance along the needle only: the end read again
                // where the model puts it (the echo's fall nearest there, if there is one)
                (Some((c, _)), Some(p)) if taken_along_only(c, *p, gate) => {
                    nearest_usable(research(j, *p, gate), *p, gate, sf, opts)
                }
                _ => None,
            })
            .collect()
    };
    for ((&(j, row), (pick, predicted)), second) in sf.jobs.iter().zip(decisions).zip(again) {
        let own = out.picks[j];
        let pick = nearer(pick, second);
        if let Some((cand, d)) = pick {
            sq += d * d;
            figures.explained += 1;
            if own.uv != Some(cand.uv) {
                figures.changed += 1;
            }
            out.picks[j] = Pick {
                uv: Some(cand.uv),
                score: Some(cand.score),
                chosen: Chosen::Model,
            };
            continue;
        }
        // no candidate where the model puts the needle: the frame's own detection, if any,
        // contradicts it
        let Some(uv) = own.uv else { continue };
        figures.contradicted += 1;
        out.picks[j] = Pick {
            uv: None,
            score: own.score,
            chosen: Chosen::Contradicts,
        };
        let why = match predicted {
            Some(p) => format!(
                "{:.1} px from where the stage's {model} puts the needle ({:.1}, {:.1}), with no \
                 candidate within {:.1} px of that",
                (uv.0 - p.0).hypot(uv.1 - p.1),
                p.0,
                p.1,
                gate
            ),
            None => format!(
                "where the stage's {model} puts no needle (the tip more than {} mm from the plane)",
                opts.max_elevation_mm
            ),
        };
        out.warnings.push(Warning::new(
            sf.stage.poses_file(),
            Some(row.line),
            format!(
                "frame {} ({}): the detection at ({:.1}, {:.1}) px (score {:.2}) lies {why}: left out",
                row.frame,
                sf.plane,
                uv.0,
                uv.1,
                own.score.unwrap_or(0.0),
            ),
        ));
    }
    figures.rms_px = (sq / figures.explained.max(1) as f64).sqrt();
    figures
}

/// Whether a stage's model carries the needle's identity, or only its motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Identity {
    /// The model is anchored where the kinematics put the needle, or only the needle moves
    /// that way (the needle's own translation, a registration of the tip).
    FromModel,
    /// Every static reflector moves the same way (the probe moves, nothing anchors the
    /// model): the needle's identity must come from the frames' own evidence.
    FromEvidence,
}

/// How many of a model's picks (per observation: the candidate's index and distance) are
/// candidates scoring the detector's own threshold `own_score`.
fn own_detections<I>(picks: &[Option<(usize, f64)>], obs: &[Observation<I>], own_score: f64) -> usize {
    picks
        .iter()
        .zip(obs)
        .filter(|(p, o)| p.is_some_and(|(c, _)| o.candidates[c].score >= own_score))
        .count()
}

/// Applies a fitted model's picks to the stage's frames, or keeps the frames' own detections
/// where the model is not trusted (it explains too few frames, or, with
/// [`Identity::FromEvidence`], fewer than half of the frames it explains hold a candidate the
/// detector takes by its own threshold); returns the stage's figures.
pub(crate) fn decide<M: StageModel>(
    sf: &StageFrames<'_>,
    fitted: Fitted<M>,
    (model, identity): (&'static str, Identity),
    opts: &AssociationOptions,
    research: &Research<'_>,
    out: &mut Association,
) -> StageAssociation {
    let Fitted { at, found, obs } = fitted;
    let Some(found) = found else {
        return judged_alone(sf, out, &format!("no {model} through the candidates"));
    };
    let explained = found.picks.iter().filter(|p| p.is_some()).count();
    let need = opts.min_inliers;
    if explained < need {
        return judged_alone(
            sf,
            out,
            &format!("the best {model} explains {explained} frames, fewer than {need}: frames judged alone"),
        );
    }
    if identity == Identity::FromEvidence {
        // a static reflector seen by a moving probe traces the same model: without an anchor,
        // the track is the needle's only if the detector takes most of its points by itself
        let own = own_detections(&found.picks, &obs, sf.own_score);
        if 2 * own < explained {
            return judged_alone(
                sf,
                out,
                &format!(
                    "not anchored, and the best {model} ({explained} frames) holds {own} \
                     detections of the frames' own: static reflectors move so too; frames judged alone"
                ),
            );
        }
    }
    let decisions: Decisions = at
        .iter()
        .map(|o| match o {
            Some(i) => (
                found.picks[*i].map(|(c, d)| (obs[*i].candidates[c], d)),
                found.model.predict(obs[*i].input),
            ),
            None => (None, None),
        })
        .collect();
    apply(sf, decisions, (model, found.gate_px), opts, research, out)
}

/// Every frame takes the candidate nearest to where the calibration so far puts the needle
/// (within twice the gate: the prediction carries the calibration's error), or none.
pub(crate) fn by_kinematics(
    sf: &StageFrames<'_>,
    cands: &[Option<Vec<Candidate>>],
    known: &Known,
    opts: &AssociationOptions,
    research: &Research<'_>,
    out: &mut Association,
) -> StageAssociation {
    if known.probe.is_none() {
        return judged_alone(sf, out, "no calibration to predict this stage from");
    }
    let gate = 2.0 * opts.gate_px;
    let decisions: Decisions = sf
        .jobs
        .iter()
        .map(|&(j, row)| {
            let p = known.predict(
                sf.plane,
                row,
                &At::row_with_zero(row, None),
                opts.max_elevation_mm,
            );
            let pick =
                p.and_then(|p| nearest_usable(cands[j].clone().unwrap_or_default(), p, gate, sf, opts));
            (pick, p)
        })
        .collect();
    apply(sf, decisions, ("kinematics", gate), opts, research, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(score: f64) -> Candidate {
        Candidate::at((0.0, 0.0), score, 3.0)
    }

    /// A point 15 px along its needle from the prediction is within a 6 px gate only by its
    /// tolerance along the needle, and is read again; one 5 px off, or a T spot, is not; the
    /// second look's point replaces the first only when nearer the prediction.
    #[test]
    fn points_taken_along_the_needle_only_are_read_again_and_the_nearer_kept() {
        let along = Some(super::super::Along {
            dir_px: (1.0, 0.0),
            factor: 3.0,
        });
        let s = |u: f64| Candidate {
            along,
            ..Candidate::at((u, 50.0), 0.2, 2.0)
        };
        let p = (100.0, 50.0);
        assert!(taken_along_only(&s(85.0), p, 6.0));
        assert!(!taken_along_only(&s(95.0), p, 6.0));
        assert!(!taken_along_only(&Candidate::at((85.0, 50.0), 0.2, 2.0), p, 6.0));
        let first = Some((s(85.0), 5.0));
        let again = Some((s(98.0), 2.0));
        assert_eq!(nearer(first, again), again);
        assert_eq!(nearer(again, first), again);
        assert_eq!(nearer(first, None), first);
        assert_eq!(nearer(None, again), again);
        assert_eq!(nearer(first, Some((s(115.0), 5.0))), first);
    }

    /// A track counts the frames whose picked candidate the detector takes by itself, not
    /// the frames that merely hold such a candidate.
    #[test]
    fn own_detections_count_the_picked_candidates() {
        let obs = vec![
            Observation {
                input: 0.0,
                candidates: vec![cand(0.9), cand(0.1)],
            },
            Observation {
                input: 1.0,
                candidates: vec![cand(0.9), cand(0.2)],
            },
            Observation {
                input: 2.0,
                candidates: vec![cand(0.6)],
            },
        ];
        // a static reflector's track: the weak second candidates, and nothing in frame 3
        let reflector = [Some((1, 0.5)), Some((1, 1.0)), None];
        assert_eq!(own_detections(&reflector, &obs, 0.5), 0);
        // the needle's: the frames' own detections
        let needle = [Some((0, 0.5)), Some((0, 0.4)), Some((0, 2.0))];
        assert_eq!(own_detections(&needle, &obs, 0.5), 3);
        assert_eq!(own_detections(&needle, &obs, 0.7), 2);
    }
}
