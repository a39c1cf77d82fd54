//! Wall time each stage of a detector takes, summed over the frames one scratch detected (for
//! `truscal detect --stats`): a few clock reads per frame, nothing per pixel.
//!
//! The S detector's stages are [`S_STAGES`], the T detector's [`T_STAGES`]; a scratch's clock
//! is read and reset with `SScratch::take_stage_ns` / `TScratch::take_stage_ns`.

use std::time::Instant;

/// Most stages a detector has.
pub const MAX_STAGES: usize = 4;

/// Stages of the S detector, in order: the frame's blur and its half-resolution plane; the line
/// search (ridge filter, Hough transforms, shadow-edge candidates); the readings of the
/// candidate lines (column peaks, line fits, edge fits, evidence).
pub const S_STAGES: [&str; 3] = ["smoothing", "line search", "readings"];

/// Stages of the T detector, in order: the frame's blur; the background (integral image and
/// noise level); the local maxima; the evaluation of the candidates.
pub const T_STAGES: [&str; 4] = ["smoothing", "background", "peaks", "candidates"];

/// Nanoseconds per stage since the last [`StageClock::take`].
#[derive(Debug, Clone, Default)]
pub(crate) struct StageClock {
    ns: [u64; MAX_STAGES],
    last: Option<Instant>,
}

impl StageClock {
    /// Starts timing the first stage.
    pub(crate) fn start(&mut self) {
        self.last = Some(Instant::now());
    }

    /// Ends stage `stage` (the time since the last `start` or `lap` goes to it) and starts the
    /// next.
    pub(crate) fn lap(&mut self, stage: usize) {
        let now = Instant::now();
        if let (Some(t), Some(ns)) = (self.last, self.ns.get_mut(stage)) {
            *ns = ns.saturating_add(u64::try_from((now - t).as_nanos()).unwrap_or(u64::MAX));
        }
        self.last = Some(now);
    }

    /// The sums so far, reset to zero.
    pub(crate) fn take(&mut self) -> [u64; MAX_STAGES] {
        self.last = None;
        std::mem::take(&mut self.ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laps_add_to_their_stage_and_take_resets() {
        let mut c = StageClock::default();
        // a lap before any start counts nothing
        c.lap(0);
        c.start();
        std::thread::sleep(std::time::Duration::from_millis(2));
        c.lap(1);
        c.lap(MAX_STAGES); // out of range: ignored
        let ns = c.take();
        assert_eq!(ns[0], 0);
        assert!(ns[1] >= 2_000_000, "{ns:?}");
        assert_eq!(c.take(), [0; MAX_STAGES]);
    }
}
