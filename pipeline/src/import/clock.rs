//! The offset between a video's clock and the robot's, from the data alone: the image changes
//! while the robot moves and stays the same while it stands still, so the offset is the one that
//! puts the least image change inside the log's still windows (and the most outside them).
//!
//! The change of frame `k` is the mean absolute difference of its gray pixels against frame
//! `k - 1` (on a coarse grid), placed halfway between the two frames' times. For a candidate
//! offset `d` (pose time = video time + d) the score is the correlation of the change with
//! "outside every still window": highest when no changing frame falls inside a window and as many
//! frames as can be do. The best `d` on a grid of half a frame interval is refined on a grid ten
//! times finer. Holds of uneven length make the peak unique.

/// `(offset s, correlation)` of the best offset in `[lo, hi]`, or `None` when no candidate puts
/// frames both inside and outside the windows (or the images never change).
pub fn offset_by_motion(
    times: &[f64],
    change: &[f64],
    windows: &[(f64, f64)],
    (lo, hi): (f64, f64),
) -> Option<(f64, f64)> {
    if times.len() < 3
        || windows.is_empty()
        || change.len() != times.len()
        || hi.is_nan()
        || lo.is_nan()
        || hi < lo
    {
        return None;
    }
    let mut dts: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    dts.sort_by(f64::total_cmp);
    let dt = *dts.get(dts.len() / 2)?;
    let mids: Vec<(f64, f64)> = (1..times.len())
        .map(|k| (0.5 * (times[k] + times[k - 1]), change[k]))
        .collect();
    let n = mids.len() as f64;
    let mean_c = mids.iter().map(|m| m.1).sum::<f64>() / n;
    let sd_c = (mids.iter().map(|m| (m.1 - mean_c).powi(2)).sum::<f64>() / n).sqrt();
    let score = |d: f64| -> Option<f64> {
        let (mut sum_co, mut n_o) = (0.0, 0usize);
        for &(t, c) in &mids {
            let t = t + d;
            let i = windows.partition_point(|w| w.1 < t);
            if !windows.get(i).is_some_and(|w| w.0 <= t) {
                sum_co += c;
                n_o += 1;
            }
        }
        let p = n_o as f64 / n;
        let sd_o = (p * (1.0 - p)).sqrt();
        (sd_o > 0.0 && sd_c > 0.0).then(|| (sum_co / n - mean_c * p) / (sd_c * sd_o))
    };
    let search = |lo: f64, hi: f64, step: f64| -> Option<(f64, f64)> {
        let n = ((hi - lo) / step).ceil().min(2e6) as usize;
        (0..=n)
            .map(|i| lo + i as f64 * step)
            .filter_map(|d| score(d).map(|s| (d, s)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    };
    let coarse = search(lo, hi, dt / 2.0)?;
    search(coarse.0 - dt / 2.0, coarse.0 + dt / 2.0, dt / 20.0).or(Some(coarse))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames every 0.1 s that change only while the robot moves; still windows of uneven length
    /// on a clock 1000.35 s ahead: the offset comes back within a frame interval.
    #[test]
    fn the_offset_puts_still_frames_in_still_windows() {
        let truth = 1000.35;
        let mut windows = Vec::new();
        let mut t = 0.0;
        for k in 0..12 {
            let hold = 0.8 + 0.15 * f64::from(k % 5);
            windows.push((truth + t, truth + t + hold));
            t += hold + 0.5;
        }
        let times: Vec<f64> = (0..(t / 0.1) as usize).map(|k| k as f64 * 0.1).collect();
        let change: Vec<f64> = times
            .iter()
            .map(|&v| {
                if windows.iter().any(|w| w.0 <= v + truth && v + truth <= w.1) {
                    0.0
                } else {
                    5.0
                }
            })
            .collect();
        let (d, s) = offset_by_motion(&times, &change, &windows, (990.0, 1010.0)).expect("estimate");
        assert!((d - truth).abs() <= 0.1, "{d}");
        assert!(s > 0.9, "{s}");
    }
}
