//! Filling a sweep's detection gaps from its neighbouring frames.
//!
//! In a sweep (needle advance, probe translation or rotation, validation sweeps) the needle
//! moves a little from frame to frame, so a frame whose detector found nothing, but whose
//! neighbours on both sides did, has a predicted position: the neighbours' positions
//! interpolated at its frame id. A weak echo (a needle at -16 dB, out of the plane, in heavy
//! speckle) that scored below the detector's threshold over the whole frame is taken if it is
//! the best candidate within a small window around that prediction and still scores at least
//! [`SweepOptions::min_score`]: the sweep is the extra evidence. Only steady motion predicts:
//! the neighbours at most [`SweepOptions::max_step_px`] apart per frame, and a third found frame
//! next to them on their line (within the window); random poses such as the probe-init stage's
//! do not. The first or last frame of a run of found frames is predicted too, by extrapolating
//! the next two by one frame (a third further on checking their line); one-sided, that is
//! weaker evidence, so its candidate must score at least
//! [`SweepOptions::min_score_extrapolated`]. Multi-spot T detection (wire phantoms) is left
//! alone.

use truscal_geometry::Plane;

/// Options of the gap filling (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOptions {
    /// Fill gaps at all (default true).
    pub enabled: bool,
    /// Largest motion of the needle point between consecutive frames for the neighbours to
    /// predict, pixels per frame (default 80: a 5 mm probe step at 0.1 mm/px is 50 px; random
    /// poses jump by hundreds).
    pub max_step_px: f64,
    /// Half-size of the search window around the prediction, pixels: at least this, or a
    /// quarter of the neighbours' step if larger (default 8).
    pub window_px: f64,
    /// Lowest score a candidate near the prediction may have (default 0.1; the detectors' own
    /// threshold, for a whole frame, is 0.3).
    pub min_score: f64,
    /// Lowest score a candidate near an extrapolated prediction (the first or last frame of a
    /// run of found frames) may have (default 0.2: halfway from [`SweepOptions::min_score`] to
    /// the detectors' own 0.3).
    pub min_score_extrapolated: f64,
    /// Neighbours looked for on each side, frames (default 2).
    pub max_gap_frames: usize,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            enabled: true,
            max_step_px: 80.0,
            window_px: 8.0,
            min_score: 0.1,
            min_score_extrapolated: 0.2,
            max_gap_frames: 2,
        }
    }
}

/// One frame of a sweep as the gap filling sees it.
#[derive(Debug, Clone)]
pub struct SweepFrame<'a> {
    /// Stage folder (frames of one stage and plane form a sweep).
    pub stage: &'a str,
    /// Plane of the image.
    pub plane: Plane,
    /// Frame id (the sweep's order and spacing).
    pub frame: i64,
    /// The detection, pixels; `None` if not found.
    pub found: Option<(f64, f64)>,
    /// Whether the frame was read (unreadable frames predict nothing and are not searched).
    pub readable: bool,
}

/// A gap to search: the frame's index in the input, the predicted position and the window's
/// half-size (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapSearch {
    /// Index into the frames given to [`gap_searches`].
    pub index: usize,
    /// Predicted needle point `(u, v)`, pixels.
    pub predicted: (f64, f64),
    /// Half-size of the search window, pixels.
    pub radius_px: f64,
    /// Lowest score a candidate may have (interpolated or extrapolated prediction).
    pub min_score: f64,
}

/// The gaps of every sweep in `frames` (in job order: a stage's frames of one plane, in
/// frame order) that their neighbours predict (see the module docs).
pub fn gap_searches(frames: &[SweepFrame<'_>], opts: &SweepOptions) -> Vec<GapSearch> {
    let mut out = Vec::new();
    if !opts.enabled {
        return out;
    }
    // the frames of one stage and plane, in input order
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        match groups
            .iter_mut()
            .find(|g| frames[g[0]].stage == f.stage && frames[g[0]].plane == f.plane)
        {
            Some(g) => g.push(i),
            None => groups.push(vec![i]),
        }
    }
    for g in &mut groups {
        g.sort_by_key(|&i| frames[i].frame);
        let found = |q: usize| frames[g[q]].found.map(|p| (frames[g[q]].frame, p));
        // the nearest found frame within `max_gap_frames` positions before / after position k
        let before = |k: usize| {
            (k.saturating_sub(opts.max_gap_frames)..k)
                .rev()
                .find(|&q| found(q).is_some())
        };
        let after = |k: usize| {
            (k + 1..(k + 1).saturating_add(opts.max_gap_frames).min(g.len())).find(|&q| found(q).is_some())
        };
        // the position predicted at `frame` by the found pair (qa, qb) on the line through them,
        // checked by a third found frame `q3` (a sweep moves steadily; random poses do not)
        let predict = |frame: i64, qa: usize, qb: usize, q3: usize| -> Option<((f64, f64), f64)> {
            let ((fa, pa), (fb, pb), (f3, p3)) = (found(qa)?, found(qb)?, found(q3)?);
            let span = (fb - fa) as f64;
            if span <= 0.0 {
                return None;
            }
            let step = (pb.0 - pa.0).hypot(pb.1 - pa.1) / span;
            // (NaN positions predict nothing)
            if step.is_nan() || step > opts.max_step_px {
                return None;
            }
            let at = |frame: i64| {
                let x = (frame - fa) as f64 / span;
                (pa.0 + x * (pb.0 - pa.0), pa.1 + x * (pb.1 - pa.1))
            };
            let radius_px = opts.window_px.max(0.25 * step);
            let q = at(f3);
            let off = (p3.0 - q.0).hypot(p3.1 - q.1);
            (!off.is_nan() && off <= radius_px).then(|| (at(frame), radius_px))
        };
        for (k, &i) in g.iter().enumerate() {
            let f = &frames[i];
            if f.found.is_some() || !f.readable {
                continue;
            }
            let prediction = match (before(k), after(k)) {
                // between found neighbours: interpolated, the third next to the pair
                (Some(ka), Some(kb)) => before(ka)
                    .or_else(|| after(kb))
                    .and_then(|q3| predict(f.frame, ka, kb, q3))
                    .map(|p| (p, opts.min_score)),
                // the first or last frame of a run, found frames next to it on one side only:
                // extrapolated by one frame from the next two, the third further on checking
                (None, Some(kb)) if kb == k + 1 => after(kb)
                    .and_then(|kc| Some((kc, after(kc)?)))
                    .and_then(|(kc, kd)| predict(f.frame, kb, kc, kd))
                    .map(|p| (p, opts.min_score_extrapolated)),
                (Some(ka), None) if ka + 1 == k => before(ka)
                    .and_then(|kc| Some((kc, before(kc)?)))
                    .and_then(|(kc, kd)| predict(f.frame, kc, ka, kd))
                    .map(|p| (p, opts.min_score_extrapolated)),
                _ => None,
            };
            if let Some(((predicted, radius_px), min_score)) = prediction {
                out.push(GapSearch {
                    index: i,
                    predicted,
                    radius_px,
                    min_score,
                });
            }
        }
    }
    out.sort_by_key(|g| g.index);
    out
}

/// The best of `candidates` `(u, v, score)` (pixels) within the search's window that scores at
/// least the search's `min_score`.
pub fn pick_near(candidates: &[(f64, f64, f64)], search: &GapSearch) -> Option<(f64, f64, f64)> {
    let min_score = search.min_score;
    candidates
        .iter()
        .copied()
        .filter(|&(u, v, s)| {
            s >= min_score && (u - search.predicted.0).hypot(v - search.predicted.1) <= search.radius_px
        })
        .max_by(|a, b| a.2.total_cmp(&b.2))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep<'a>(stage: &'a str, found: &[Option<(f64, f64)>]) -> Vec<SweepFrame<'a>> {
        found
            .iter()
            .enumerate()
            .map(|(i, &p)| SweepFrame {
                stage,
                plane: Plane::S,
                frame: i as i64,
                found: p,
                readable: true,
            })
            .collect()
    }

    #[test]
    fn gaps_between_found_neighbours_are_predicted_by_interpolation() {
        let f = sweep(
            "needle-translation",
            &[
                Some((90.0, 49.0)),
                Some((100.0, 50.0)),
                None,
                Some((120.0, 52.0)),
                None,
                None,
                Some((150.0, 55.0)),
            ],
        );
        let g = gap_searches(&f, &SweepOptions::default());
        assert_eq!(
            g.iter().map(|g| g.index).collect::<Vec<_>>(),
            vec![2, 4, 5],
            "{g:?}"
        );
        assert!((g[0].predicted.0 - 110.0).abs() < 1e-9 && (g[0].predicted.1 - 51.0).abs() < 1e-9);
        assert!((g[0].radius_px - 8.0).abs() < 1e-12);
        // two missing in a row: interpolated at 1/3 and 2/3 between frames 3 and 6
        assert!((g[1].predicted.0 - 130.0).abs() < 1e-9 && (g[1].predicted.1 - 53.0).abs() < 1e-9);
        assert!((g[2].predicted.0 - 140.0).abs() < 1e-9);
    }

    #[test]
    fn random_poses_edges_unreadable_frames_and_other_stages_predict_nothing() {
        // neighbours 300 px apart per frame: not a sweep
        let f = sweep("probe-init", &[Some((100.0, 50.0)), None, Some((700.0, 400.0))]);
        assert!(gap_searches(&f, &SweepOptions::default()).is_empty());
        // no neighbour after the gap
        let f = sweep(
            "probe-translation",
            &[Some((100.0, 50.0)), Some((110.0, 50.0)), None],
        );
        assert!(gap_searches(&f, &SweepOptions::default()).is_empty());
        // neighbours at most 2 frames away (max_gap_frames): of three missing frames only the
        // middle one has a found frame within 2 on both sides
        let f = sweep(
            "s",
            &[
                Some((98.0, 50.0)),
                Some((100.0, 50.0)),
                None,
                None,
                None,
                Some((104.0, 50.0)),
            ],
        );
        let g = gap_searches(&f, &SweepOptions::default());
        assert_eq!(g.iter().map(|g| g.index).collect::<Vec<_>>(), vec![3], "{g:?}");
        // a pair without a third found frame, or with one off their line, predicts nothing
        let f = sweep("s", &[Some((100.0, 50.0)), None, Some((104.0, 50.0))]);
        assert!(gap_searches(&f, &SweepOptions::default()).is_empty());
        let f = sweep(
            "s",
            &[
                Some((160.0, 90.0)),
                Some((100.0, 50.0)),
                None,
                Some((104.0, 50.0)),
            ],
        );
        assert!(gap_searches(&f, &SweepOptions::default()).is_empty());
        let mut f = sweep(
            "s",
            &[Some((98.0, 50.0)), Some((100.0, 50.0)), None, Some((104.0, 50.0))],
        );
        assert_eq!(gap_searches(&f, &SweepOptions::default()).len(), 1);
        f[2].readable = false;
        assert!(gap_searches(&f, &SweepOptions::default()).is_empty());
        // frames of another stage in between do not count as neighbours
        let mut f = sweep(
            "a",
            &[Some((98.0, 50.0)), Some((100.0, 50.0)), None, Some((104.0, 50.0))],
        );
        f[1].stage = "b";
        assert!(gap_searches(&f, &SweepOptions::default()).is_empty());
        let off = SweepOptions {
            enabled: false,
            ..SweepOptions::default()
        };
        let f = sweep(
            "s",
            &[Some((98.0, 50.0)), Some((100.0, 50.0)), None, Some((104.0, 50.0))],
        );
        assert!(gap_searches(&f, &off).is_empty());
    }

    #[test]
    fn the_ends_of_a_run_are_extrapolated_by_one_frame_with_the_stricter_floor() {
        let opts = SweepOptions::default();
        // first and last frames missing, three found in between moving 10 px per frame
        let f = sweep(
            "needle-translation",
            &[
                None,
                Some((110.0, 50.0)),
                Some((120.0, 51.0)),
                Some((130.0, 52.0)),
                None,
            ],
        );
        let g = gap_searches(&f, &opts);
        assert_eq!(g.iter().map(|g| g.index).collect::<Vec<_>>(), vec![0, 4], "{g:?}");
        assert!((g[0].predicted.0 - 100.0).abs() < 1e-9 && (g[0].predicted.1 - 49.0).abs() < 1e-9);
        assert!((g[1].predicted.0 - 140.0).abs() < 1e-9 && (g[1].predicted.1 - 53.0).abs() < 1e-9);
        assert!(g.iter().all(|g| g.min_score == opts.min_score_extrapolated));
        // only one frame beyond the run: two missing frames, the nearer one is searched
        let f = sweep(
            "s",
            &[
                None,
                None,
                Some((110.0, 50.0)),
                Some((120.0, 50.0)),
                Some((130.0, 50.0)),
            ],
        );
        let g = gap_searches(&f, &opts);
        assert_eq!(g.iter().map(|g| g.index).collect::<Vec<_>>(), vec![1], "{g:?}");
        // a third frame off the pair's line predicts nothing
        let f = sweep(
            "s",
            &[
                None,
                Some((110.0, 50.0)),
                Some((120.0, 50.0)),
                Some((160.0, 90.0)),
            ],
        );
        assert!(gap_searches(&f, &opts).is_empty());
        // interpolated gaps keep the gap floor
        let f = sweep(
            "s",
            &[Some((98.0, 50.0)), Some((100.0, 50.0)), None, Some((104.0, 50.0))],
        );
        let g = gap_searches(&f, &opts);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].min_score, opts.min_score);
    }

    #[test]
    fn the_best_candidate_in_the_window_above_the_floor_wins() {
        let s = GapSearch {
            index: 0,
            predicted: (100.0, 50.0),
            radius_px: 8.0,
            min_score: 0.1,
        };
        let c = [
            (300.0, 50.0, 0.9),  // strong but far: a decoy elsewhere
            (103.0, 52.0, 0.15), // near, weak
            (98.0, 49.0, 0.25),  // near, better
            (101.0, 50.0, 0.05), // near, below the floor
        ];
        assert_eq!(pick_near(&c, &s), Some((98.0, 49.0, 0.25)));
        let strict = GapSearch { min_score: 0.3, ..s };
        assert_eq!(pick_near(&c, &strict), None);
        assert_eq!(pick_near(&[], &s), None);
    }
}
