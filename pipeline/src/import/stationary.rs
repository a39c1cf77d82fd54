//! Stationary-window selection: the robot stops at each state, so a state is a time window in
//! which both flanges (and the motors, where recorded) stay still. Its pose is the mean over the
//! window, its images the frames inside it (the one nearest its middle, or all of them).
//!
//! A signal is still from a sample on while every later sample stays within the spread limits
//! of that first sample (mm and deg for flanges, mm and deg for motors) with no gap longer than
//! `max_sample_gap_s`; a stillness shorter than `min_still_s` is no state. The windows are the
//! overlaps of every signal's stillness that last `min_still_s` or more. Frames that fall in no
//! window (widened by `frame_tolerance_s`) are left out and reported, never assigned to the
//! nearest state.

use nalgebra::Isometry3;
use serde::Serialize;
use truscal_geometry::Plane;

use super::map::{FramesPerState, StationaryOptions};
use super::recording::{
    check_stage_name, mean_pose, pose_distance, FrameId, FrameStamp, MotorSample, PoseSample, Recording,
};
use crate::session::StageKind;

/// A frame kept for a state (pose clock).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameRef {
    /// The importer's id of the frame.
    pub id: FrameId,
    /// Its time on the pose clock, s.
    pub time_s: f64,
}

/// One row of a state in `poses.csv`: the S and T frames it names.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StateRow {
    /// The S-plane frame.
    pub s: Option<FrameRef>,
    /// The T-plane frame.
    pub t: Option<FrameRef>,
}

/// Largest deviation of a signal from the state's mean.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Spread {
    /// Position, mm.
    pub mm: f64,
    /// Rotation, deg.
    pub deg: f64,
}

/// A selected state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct State {
    /// Stage folder.
    pub stage: String,
    /// Start of the window, s (pose clock).
    pub start_s: f64,
    /// End of the window, s.
    pub end_s: f64,
    /// Mean `B_T_L` over the window (mm).
    #[serde(skip)]
    pub left: Option<Isometry3<f64>>,
    /// Mean `B_T_R` over the window (mm).
    #[serde(skip)]
    pub right: Option<Isometry3<f64>>,
    /// Mean motor values `[d_n mm, d_p mm, theta deg]`.
    pub motors: [Option<f64>; 3],
    /// Samples averaged: left, right, motors.
    pub samples: [usize; 3],
    /// Spread of the left and right flange poses about their means.
    pub spread: [Spread; 2],
    /// The rows of `poses.csv` (one; several with `frames = "all"`).
    pub rows: Vec<StateRow>,
}

/// A frame that is in no state, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LeftOut {
    /// The frame's plane.
    pub plane: Plane,
    /// Its time on the pose clock, s.
    pub time_s: f64,
    /// Why it was left out.
    pub reason: String,
}

/// The result of the selection.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Selected {
    /// States in time order.
    pub states: Vec<State>,
    /// Frames in no state.
    pub left_out: Vec<LeftOut>,
    /// States dropped or written without an image, and why.
    pub notes: Vec<String>,
}

/// A closed time interval `(start, end)`, s.
pub type Span = (f64, f64);

/// Still intervals of a signal, and the longest stillness found (for messages).
fn still_spans<T>(
    samples: &[T],
    time: impl Fn(&T) -> f64,
    within: impl Fn(&T, &T) -> bool,
    opts: &StationaryOptions,
) -> (Vec<Span>, Span) {
    let mut out = Vec::new();
    let mut longest = (0.0, 0.0);
    let mut i = 0;
    while i < samples.len() {
        let mut j = i;
        while j + 1 < samples.len()
            && time(&samples[j + 1]) - time(&samples[j]) <= opts.max_sample_gap_s
            && within(&samples[i], &samples[j + 1])
        {
            j += 1;
        }
        let span = (time(&samples[i]), time(&samples[j]));
        if span.1 - span.0 > longest.1 - longest.0 {
            longest = span;
        }
        if span.1 - span.0 >= opts.min_still_s {
            out.push(span);
            i = j + 1;
        } else {
            i += 1;
        }
    }
    (out, longest)
}

fn pose_spans(samples: &[PoseSample], opts: &StationaryOptions) -> (Vec<Span>, Span) {
    still_spans(
        samples,
        |s| s.t_s,
        |a, b| {
            let (mm, deg) = pose_distance(&a.pose, &b.pose);
            mm <= opts.max_spread_mm && deg <= opts.max_spread_deg
        },
        opts,
    )
}

fn motor_spans(samples: &[MotorSample], opts: &StationaryOptions) -> (Vec<Span>, Span) {
    let limits = [
        opts.max_motor_spread_mm,
        opts.max_motor_spread_mm,
        opts.max_motor_spread_deg,
    ];
    still_spans(
        samples,
        |s| s.t_s,
        |a, b| {
            a.values()
                .iter()
                .zip(b.values())
                .zip(limits)
                .all(|((x, y), lim)| match (x, y) {
                    (Some(x), Some(y)) => (x - y).abs() <= lim,
                    (None, None) => true,
                    _ => false,
                })
        },
        opts,
    )
}

/// The overlaps of two interval lists (each sorted, not overlapping).
fn intersect(a: &[Span], b: &[Span]) -> Vec<Span> {
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < a.len() && j < b.len() {
        let lo = a[i].0.max(b[j].0);
        let hi = a[i].1.min(b[j].1);
        if lo <= hi {
            out.push((lo, hi));
        }
        if a[i].1 < b[j].1 {
            i += 1;
        } else {
            j += 1;
        }
    }
    out
}

/// Samples of a signal with time in `[lo, hi]` (the signal sorted by time).
fn in_span<T>(samples: &[T], time: impl Fn(&T) -> f64, (lo, hi): Span) -> &[T] {
    let a = samples.partition_point(|s| time(s) < lo);
    let b = samples.partition_point(|s| time(s) <= hi);
    &samples[a..b.max(a)]
}

fn mean_and_spread(samples: &[PoseSample]) -> (Option<Isometry3<f64>>, Spread) {
    let poses: Vec<Isometry3<f64>> = samples.iter().map(|s| s.pose).collect();
    let mean = mean_pose(&poses);
    let mut spread = Spread::default();
    if let Some(m) = &mean {
        for p in &poses {
            let (mm, deg) = pose_distance(m, p);
            spread.mm = spread.mm.max(mm);
            spread.deg = spread.deg.max(deg);
        }
    }
    (mean, spread)
}

fn mean_motors(samples: &[MotorSample]) -> [Option<f64>; 3] {
    let mut out = [None; 3];
    for (k, slot) in out.iter_mut().enumerate() {
        let v: Vec<f64> = samples.iter().filter_map(|s| s.values()[k]).collect();
        if !v.is_empty() {
            *slot = Some(v.iter().sum::<f64>() / v.len() as f64);
        }
    }
    out
}

fn describe_longest(name: &str, longest: Span) -> String {
    format!(
        "{name} stays still for at most {:.2} s (t = {:.3}-{:.3} s)",
        longest.1 - longest.0,
        longest.0,
        longest.1
    )
}

/// The windows (s, pose clock) in which both flanges and the motors stay still for
/// `min_still_s` or more, and the longest stillness of the left, right and motor signals.
pub fn still_windows(rec: &Recording, opts: &StationaryOptions) -> (Vec<Span>, [Span; 3]) {
    let (left, left_long) = pose_spans(&rec.left, opts);
    let (right, right_long) = pose_spans(&rec.right, opts);
    let mut windows = match (rec.left.is_empty(), rec.right.is_empty()) {
        (false, false) => intersect(&left, &right),
        (false, true) => left,
        (true, false) => right,
        (true, true) => Vec::new(),
    };
    let mut motor_long = (0.0, 0.0);
    if !rec.motors.is_empty() {
        let (m, long) = motor_spans(&rec.motors, opts);
        windows = intersect(&windows, &m);
        motor_long = long;
    }
    windows.retain(|w| w.1 - w.0 >= opts.min_still_s);
    (windows, [left_long, right_long, motor_long])
}

/// Selects the states of `rec` (frames already on the pose clock). `Err` holds a message for
/// [`super::ImportError::NeverSettles`] when a stage has no state at all.
pub fn select_windows(rec: &Recording, opts: &StationaryOptions) -> Result<Selected, String> {
    let (windows, longest) = still_windows(rec, opts);
    let [left_long, right_long] = [longest[0], longest[1]];
    let motor_long = (!rec.motors.is_empty()).then_some(longest[2]);
    let mut sel = Selected::default();
    for w in &windows {
        let mid = 0.5 * (w.0 + w.1);
        let Some(stage) = rec.stage_at(mid) else {
            sel.notes.push(format!(
                "state at t = {:.3}-{:.3} s is in no stage: left out",
                w.0, w.1
            ));
            continue;
        };
        let l = in_span(&rec.left, |s| s.t_s, *w);
        let r = in_span(&rec.right, |s| s.t_s, *w);
        let m = in_span(&rec.motors, |s| s.t_s, *w);
        let (left_mean, ls) = mean_and_spread(l);
        let (right_mean, rs) = mean_and_spread(r);
        sel.states.push(State {
            stage: stage.to_string(),
            start_s: w.0,
            end_s: w.1,
            left: left_mean,
            right: right_mean,
            motors: mean_motors(m),
            samples: [l.len(), r.len(), m.len()],
            spread: [ls, rs],
            rows: Vec::new(),
        });
    }
    // Every stage span must hold a state.
    for span in &rec.stages {
        if sel.states.iter().any(|s| s.stage == span.stage) {
            continue;
        }
        let clip = |sp: Span| (sp.0.max(span.start_s), sp.1.min(span.end_s));
        let mut why = vec![
            describe_longest("the left flange", clip(left_long)),
            describe_longest("the right flange", clip(right_long)),
        ];
        if let Some(m) = motor_long {
            why.push(describe_longest("the motors", clip(m)));
        }
        return Err(format!(
            "stage {} (t = {:.3}-{:.3} s): the poses never settle: no window of {} s in which both \
             flanges stay within {} mm / {} deg and the motors within {} mm / {} deg ({}). Check \
             that the robot stops at each state, or raise [stationary] max_spread_mm / \
             max_spread_deg or lower min_still_s in MAP.toml",
            span.stage,
            span.start_s,
            span.end_s.min(rec.left.last().map_or(span.start_s, |s| s.t_s)),
            opts.min_still_s,
            opts.max_spread_mm,
            opts.max_spread_deg,
            opts.max_motor_spread_mm,
            opts.max_motor_spread_deg,
            why.join("; ")
        ));
    }
    if sel.states.is_empty() {
        return Err(format!(
            "no stationary state in the whole recording ({}; {})",
            describe_longest("the left flange", left_long),
            describe_longest("the right flange", right_long)
        ));
    }
    assign_frames(&mut sel, &rec.frames, opts);
    Ok(sel)
}

/// Every frame is a state: its pose is the sample nearest in time (within the frame tolerance).
pub fn select_every_frame(rec: &Recording, opts: &StationaryOptions) -> Selected {
    let mut sel = Selected::default();
    let nearest = |samples: &[PoseSample], t: f64| {
        let i = samples.partition_point(|s| s.t_s < t);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| samples.get(k))
            .min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs()))
            .filter(|s| (s.t_s - t).abs() <= opts.frame_tolerance_s)
            .map(|s| s.pose)
    };
    for f in &rec.frames {
        let Some(stage) = rec.stage_at(f.t_s) else {
            sel.left_out.push(LeftOut {
                plane: f.plane,
                time_s: f.t_s,
                reason: "no stage: the frame is in no stage span".into(),
            });
            continue;
        };
        let left = nearest(&rec.left, f.t_s);
        if left.is_none() && !rec.left.is_empty() {
            sel.left_out.push(LeftOut {
                plane: f.plane,
                time_s: f.t_s,
                reason: format!("no pose: no valid left pose within {} s", opts.frame_tolerance_s),
            });
            continue;
        }
        let m = rec
            .motors
            .iter()
            .find(|m| (m.t_s - f.t_s).abs() <= opts.frame_tolerance_s)
            .map_or([None; 3], MotorSample::values);
        let r = FrameRef {
            id: f.id,
            time_s: f.t_s,
        };
        let row = match f.plane {
            Plane::S => StateRow { s: Some(r), t: None },
            Plane::T => StateRow { s: None, t: Some(r) },
        };
        sel.states.push(State {
            stage: stage.to_string(),
            start_s: f.t_s,
            end_s: f.t_s,
            left,
            right: nearest(&rec.right, f.t_s),
            motors: m,
            samples: [usize::from(left.is_some()), 0, 0],
            spread: [Spread::default(); 2],
            rows: vec![row],
        });
    }
    sel
}

/// Puts each frame into the state whose widened window holds it; reports the rest.
fn assign_frames(sel: &mut Selected, frames: &[FrameStamp], opts: &StationaryOptions) {
    let tol = opts.frame_tolerance_s;
    let mut per_state: Vec<[Vec<FrameRef>; 2]> = vec![[Vec::new(), Vec::new()]; sel.states.len()];
    for f in frames {
        let k = sel.states.partition_point(|s| s.end_s + tol < f.t_s);
        let hit = sel.states.get(k).filter(|s| s.start_s - tol <= f.t_s);
        match hit {
            Some(s) if check_stage_name(&s.stage) == Ok(StageKind::Pivot) => sel.left_out.push(LeftOut {
                plane: f.plane,
                time_s: f.t_s,
                reason: "pivot: the pivot stage takes no images".into(),
            }),
            Some(_) => per_state[k][usize::from(f.plane == Plane::T)].push(FrameRef {
                id: f.id,
                time_s: f.t_s,
            }),
            None => {
                let miss = |s: &State| (s.start_s - f.t_s).max(f.t_s - s.end_s);
                let near = [k.checked_sub(1), Some(k)]
                    .into_iter()
                    .flatten()
                    .filter_map(|i| sel.states.get(i))
                    .min_by(|a, b| miss(a).total_cmp(&miss(b)));
                let reason = match near {
                    Some(s) => format!(
                        "between states: the robot was moving, {:.3} s from the nearest state ({} at t = {:.3}-{:.3} s; tolerance {tol} s)",
                        miss(s),
                        s.stage,
                        s.start_s,
                        s.end_s
                    ),
                    None => "between states: no state".into(),
                };
                sel.left_out.push(LeftOut {
                    plane: f.plane,
                    time_s: f.t_s,
                    reason,
                });
            }
        }
    }
    let mut keep = Vec::with_capacity(sel.states.len());
    for (mut state, [s, t]) in std::mem::take(&mut sel.states).into_iter().zip(per_state) {
        let mid = 0.5 * (state.start_s + state.end_s);
        let nearest = |v: &[FrameRef]| {
            v.iter()
                .min_by(|a, b| (a.time_s - mid).abs().total_cmp(&(b.time_s - mid).abs()))
                .copied()
        };
        state.rows = match opts.frames {
            FramesPerState::Middle => vec![StateRow {
                s: nearest(&s),
                t: nearest(&t),
            }],
            FramesPerState::All => (0..s.len().max(t.len()).max(1))
                .map(|i| StateRow {
                    s: s.get(i).copied(),
                    t: t.get(i).copied(),
                })
                .collect(),
        };
        if opts.frames == FramesPerState::Middle {
            for (plane, v) in [(Plane::S, &s), (Plane::T, &t)] {
                for f in v.iter().filter(|f| Some(**f) != nearest(v)) {
                    sel.left_out.push(LeftOut {
                        plane,
                        time_s: f.time_s,
                        reason: format!(
                            "not the middle frame: another frame of the state at t = {:.3}-{:.3} s is nearer its middle (frames = \"middle\")",
                            state.start_s, state.end_s
                        ),
                    });
                }
            }
        }
        let kind = check_stage_name(&state.stage).ok();
        let has_image = state.rows.iter().any(|r| r.s.is_some() || r.t.is_some());
        let needs_image = matches!(kind, Some(StageKind::ProbeInit | StageKind::Validation));
        if needs_image && !has_image {
            sel.notes.push(format!(
                "state of {} at t = {:.3}-{:.3} s has no frame within {tol} s: left out (it needs an image)",
                state.stage, state.start_s, state.end_s
            ));
            continue;
        }
        if kind != Some(StageKind::Pivot) && !has_image {
            sel.notes.push(format!(
                "state of {} at t = {:.3}-{:.3} s has no frame within {tol} s: written without images",
                state.stage, state.start_s, state.end_s
            ));
        }
        keep.push(state);
    }
    sel.states = keep;
    sel.left_out.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
}

#[cfg(test)]
#[path = "stationary_tests.rs"]
mod tests;
