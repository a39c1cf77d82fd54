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
//! do not. Multi-spot T detection (wire phantoms) is left alone.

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
        for (k, &i) in g.iter().enumerate() {
            let f = &frames[i];
            if f.found.is_some() || !f.readable {
                continue;
            }
            let (Some(ka), Some(kb)) = (before(k), after(k)) else {
                continue;
            };
            let (Some((fa, pa)), Some((fb, pb))) = (found(ka), found(kb)) else {
                continue;
            };
            let span = (fb - fa) as f64;
            if span <= 0.0 {
                continue;
            }
            let step = (pb.0 - pa.0).hypot(pb.1 - pa.1) / span;
            // (NaN positions predict nothing)
            if step.is_nan() || step > opts.max_step_px {
                continue;
            }
            let at = |frame: i64| {
                let x = (frame - fa) as f64 / span;
                (pa.0 + x * (pb.0 - pa.0), pa.1 + x * (pb.1 - pa.1))
            };
            let radius_px = opts.window_px.max(0.25 * step);
            // a sweep moves steadily: a third found frame next to the pair must lie on the
            // pair's line (random poses do not; without a third frame nothing is predicted)
            let Some((f3, p3)) = before(ka).or_else(|| after(kb)).and_then(found) else {
                continue;
            };
            let q = at(f3);
            let off = (p3.0 - q.0).hypot(p3.1 - q.1);
            if off.is_nan() || off > radius_px {
                continue;
            }
            out.push(GapSearch {
                index: i,
                predicted: at(f.frame),
                radius_px,
            });
        }
    }
    out.sort_by_key(|g| g.index);
    out
}

/// The best of `candidates` `(u, v, score)` (pixels) within the search's window that scores at
/// least `min_score`.
pub fn pick_near(
    candidates: &[(f64, f64, f64)],
    search: &GapSearch,
    min_score: f64,
) -> Option<(f64, f64, f64)> {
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
    fn the_best_candidate_in_the_window_above_the_floor_wins() {
        let s = GapSearch {
            index: 0,
            predicted: (100.0, 50.0),
            radius_px: 8.0,
        };
        let c = [
            (300.0, 50.0, 0.9),  // strong but far: a decoy elsewhere
            (103.0, 52.0, 0.15), // near, weak
            (98.0, 49.0, 0.25),  // near, better
            (101.0, 50.0, 0.05), // near, below the floor
        ];
        assert_eq!(pick_near(&c, &s, 0.1), Some((98.0, 49.0, 0.25)));
        assert_eq!(pick_near(&c, &s, 0.3), None);
        assert_eq!(pick_near(&[], &s, 0.1), None);
    }
}
