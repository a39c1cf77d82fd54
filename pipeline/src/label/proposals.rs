//! The detector's proposal for every frame, and the order of the frames worth a look.

use crate::detection::{detect_jobs, detect_session_jobs, DetectJob, DetectStats, Progress};
use crate::error::Warning;
use crate::tracks::Tracks;

use super::{LabelState, LabelStore, Proposal};

/// A label and a proposal closer than this agree, pixels: the frame is not worth a second
/// look for their difference (about the spread of careful hand labels on the fixtures).
pub const AGREE_PX: f64 = 3.0;

impl LabelStore {
    /// Runs the detector on every frame that can be shown, as `truscal detect` does (a
    /// session's frames associated over their stage with the robot's kinematics; the frames of
    /// a folder, or labelled frames in no `poses.csv` row, each alone), and keeps its answer as
    /// each frame's proposal. Returns the detection's warnings (frames it could not read) and
    /// figures.
    pub fn propose(&mut self, progress: &dyn Progress) -> (Vec<Warning>, DetectStats) {
        let opts = self.detect_options();
        let job = |store: &Self, i: usize| {
            let f = &store.frames[i];
            DetectJob {
                stage: f.stage.clone(),
                frame: f.frame_id.unwrap_or(i64::try_from(i).unwrap_or(i64::MAX)),
                plane: f.plane,
                image: f.image.clone().into(),
                path: f.path.clone(),
                poses_line: f.listed_at.clone(),
            }
        };
        let shown: Vec<usize> = (0..self.frames.len())
            .filter(|&i| self.frames[i].refused.is_none())
            .collect();
        let (posed, alone): (Vec<usize>, Vec<usize>) = shown
            .into_iter()
            .partition(|&i| self.session.is_some() && self.frames[i].frame_id.is_some());
        let mut warnings = Vec::new();
        let mut stats = DetectStats::default();
        for (group, with_session) in [(posed, true), (alone, false)] {
            if group.is_empty() {
                continue;
            }
            let jobs: Vec<DetectJob> = group.iter().map(|&i| job(self, i)).collect();
            let (tracks, w, st) = match (&self.session, with_session) {
                (Some(s), true) => detect_session_jobs(s, &jobs, &opts, progress),
                _ => {
                    let mut alone_opts = opts.clone();
                    alone_opts.associate.enabled = false;
                    detect_jobs(&jobs, &alone_opts, progress)
                }
            };
            warnings.extend(w);
            stats.frames += st.frames;
            stats.found += st.found;
            stats.wall_s += st.wall_s;
            for (&i, j) in group.iter().zip(&jobs) {
                self.frames[i].proposal = proposal_of(&tracks, j);
            }
        }
        for w in &mut warnings {
            // (an image found in S/ or T/ has no line)
            if w.line == Some(0) {
                w.line = None;
            }
        }
        (warnings, stats)
    }

    /// How far frame `i`'s label is from its proposal, pixels: infinite when one says
    /// "needle" and the other "none", 0 when both say "none"; `None` for a frame without a
    /// label or a proposal.
    pub fn disagreement_px(&self, i: usize) -> Option<f64> {
        let p = self.frames.get(i)?.proposal?;
        match (self.label(i), p.uv) {
            (LabelState::Absent, _) => None,
            (LabelState::Point { u_px, v_px }, Some((u, v))) => Some((u_px - u).hypot(v_px - v)),
            (LabelState::NoNeedle, None) => Some(0.0),
            _ => Some(f64::INFINITY),
        }
    }

    /// The frames in the order they are worth a look: first the labelled frames whose label
    /// disagrees with the proposal by more than [`AGREE_PX`] (or on whether there is a needle),
    /// largest disagreement first; then the unlabelled frames, lowest proposal score first
    /// (frames the detector could not read at score 0); then the labelled frames that agree,
    /// largest difference first; frames that cannot be shown last. Frame order among equals.
    pub fn look_order(&self) -> Vec<usize> {
        let key = |i: usize| -> (u8, f64) {
            let f = &self.frames[i];
            if f.refused.is_some() {
                return (3, 0.0);
            }
            match (self.label(i), self.disagreement_px(i)) {
                (LabelState::Absent, _) => (1, f.proposal.map_or(0.0, |p| p.score)),
                (_, Some(d)) if d > AGREE_PX => (0, -d),
                (_, Some(d)) => (2, -d),
                // labelled, but no proposal to compare with
                (_, None) => (2, 0.0),
            }
        };
        let mut order: Vec<usize> = (0..self.frames.len()).collect();
        order.sort_by(|&a, &b| {
            let (ka, kb) = (key(a), key(b));
            ka.0.cmp(&kb.0).then(ka.1.total_cmp(&kb.1))
        });
        order
    }
}

/// The first point the tracks give for `job`'s frame (its best), with its score; `None` when
/// the detector could not read the frame.
fn proposal_of(tracks: &Tracks, job: &DetectJob) -> Option<Proposal> {
    let key = crate::tracks::image_key(&job.image);
    let p = tracks.at_image(&job.stage, &key, job.plane).next()?;
    Some(Proposal {
        uv: p.uv,
        score: p.score?,
    })
}
