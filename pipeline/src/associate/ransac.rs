//! A robust search over the candidates of a stage's frames: hypotheses from minimal sets of
//! frames (one candidate each), scored by the truncated squared distance (MSAC) of every
//! frame's nearest candidate to the hypothesis' prediction, the best refined by least squares
//! on the candidates it explains.

use super::Candidate;

/// A stage's model of where the needle point lies in the image, given a frame's input (a
/// motor value, or the tip in the flange frame), pixels.
pub(crate) trait StageModel: Sized {
    /// What the model predicts from (per frame).
    type Input: Copy;
    /// Frames in a minimal set.
    const MINIMAL: usize;
    /// The model through the pairs (a minimal set, or more: least squares); `None` if they are
    /// degenerate.
    fn fit(pairs: &[(Self::Input, (f64, f64))]) -> Option<Self>;
    /// The predicted needle point, pixels; `None` where the model says it is not in the image
    /// (e.g. the tip predicted far from the plane).
    fn predict(&self, input: Self::Input) -> Option<(f64, f64)>;
    /// Whether two frames' candidates can belong to one model at all (checked before a
    /// minimal set of three is fitted: e.g. their distance in the image against the robot's);
    /// `gate_px` is the search's gate. Default: always.
    fn pair_consistent(_a: (Self::Input, (f64, f64)), _b: (Self::Input, (f64, f64)), _gate_px: f64) -> bool {
        true
    }
}

/// One frame as the search sees it: its input and its candidates (best first).
#[derive(Debug, Clone)]
pub(crate) struct Observation<I> {
    pub input: I,
    pub candidates: Vec<Candidate>,
}

/// Options of [`search`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct SearchOptions {
    /// Largest distance of a candidate that the model explains, pixels.
    pub gate_px: f64,
    /// Hypotheses drawn at most (pairs are enumerated when fewer).
    pub max_hypotheses: usize,
    /// Candidates per frame a hypothesis may draw from (the strongest).
    pub draw_from: usize,
    /// Seed of the draws (the search is deterministic).
    pub seed: u64,
}

/// The outcome of [`search`]: the refined model and, per frame, the index of the candidate it
/// explains (the nearest within the gate) with its distance, pixels.
#[derive(Debug, Clone)]
pub(crate) struct Found<M> {
    pub model: M,
    pub picks: Vec<Option<(usize, f64)>>,
    /// The refined model's MSAC cost (see [`search`]), pixels squared.
    pub cost: f64,
    /// The gate the picks were made with, pixels (see `data_gate`).
    pub gate_px: f64,
}

/// SplitMix64: a small deterministic generator for the draws.
pub(crate) struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// Each frame's nearest candidate to `model`'s prediction within `gate` (index, distance).
pub(crate) fn nearest<M: StageModel>(
    model: &M,
    obs: &[Observation<M::Input>],
    gate: f64,
) -> Vec<Option<(usize, f64)>> {
    obs.iter()
        .map(|o| {
            let p = model.predict(o.input)?;
            o.candidates
                .iter()
                .enumerate()
                .map(|(j, c)| (j, c.distance_px(p)))
                .filter(|&(_, d)| d <= gate)
                .min_by(|a, b| a.1.total_cmp(&b.1))
        })
        .collect()
}

/// The MSAC cost of `model`: per frame with candidates, the squared distance of its nearest
/// candidate, truncated at `gate^2`.
fn cost<M: StageModel>(model: &M, obs: &[Observation<M::Input>], gate: f64) -> f64 {
    cost_below(model, obs, gate, f64::INFINITY).unwrap_or(f64::INFINITY)
}

/// [`cost`] if it is below `bound`, else `None`, as soon as the partial sum reaches `bound`
/// (the terms are not negative: the same sum, in the same order, where it is below).
fn cost_below<M: StageModel>(model: &M, obs: &[Observation<M::Input>], gate: f64, bound: f64) -> Option<f64> {
    let g2 = gate * gate;
    // a sequential sum from -0 (as `Iterator::sum`)
    let mut sum = -0.0;
    for o in obs.iter().filter(|o| !o.candidates.is_empty()) {
        sum += match model.predict(o.input) {
            Some(p) => o
                .candidates
                .iter()
                .map(|c| {
                    let d = c.distance_px(p);
                    d * d
                })
                .fold(g2, f64::min),
            None => g2,
        };
        if sum >= bound {
            return None;
        }
    }
    Some(sum)
}

/// The gate the data ask for: three robust standard deviations of the distances of the
/// candidates `model` explains within `wide` (1.4826 times their median distance over 0.6745,
/// the median of a 2-D Gaussian's radius being 1.1774 sigma), at least `gate` and at most `wide`.
fn data_gate<M: StageModel>(model: &M, obs: &[Observation<M::Input>], gate: f64, wide: f64) -> f64 {
    let mut d: Vec<f64> = nearest(model, obs, wide)
        .into_iter()
        .flatten()
        .map(|p| p.1)
        .collect();
    if d.len() < 3 {
        return gate;
    }
    d.sort_by(f64::total_cmp);
    let sigma = d[d.len() / 2] / 1.1774;
    (3.0 * sigma).clamp(gate, wide)
}

/// Refits `model` on the candidates it explains until the picks settle (at most a few rounds),
/// the gate widened to the spread the data show (see [`data_gate`], at most 2.5 times `gate`:
/// a detector's bias that varies over the frames, e.g. a bevelled tip's).
fn refine<M: StageModel>(model: M, obs: &[Observation<M::Input>], gate: f64) -> Found<M> {
    let mut model = model;
    let gate = data_gate(&model, obs, gate, 2.5 * gate);
    let mut picks = nearest(&model, obs, gate);
    for _ in 0..5 {
        let pairs: Vec<(M::Input, (f64, f64))> = obs
            .iter()
            .zip(&picks)
            .filter_map(|(o, p)| p.map(|(j, _)| (o.input, o.candidates[j].uv)))
            .collect();
        let Some(m) = M::fit(&pairs) else { break };
        let next = nearest(&m, obs, gate);
        let same = next
            .iter()
            .map(|p| p.map(|x| x.0))
            .eq(picks.iter().map(|p| p.map(|x| x.0)));
        model = m;
        picks = next;
        if same {
            break;
        }
    }
    let cost = cost(&model, obs, gate);
    Found {
        model,
        picks,
        cost,
        gate_px: gate,
    }
}

/// The model that explains the most of `obs`' candidates (least MSAC cost) among those `accept`
/// takes (e.g. the ones through the point the kinematics predict), refined; `None` if fewer than
/// [`StageModel::MINIMAL`] frames have candidates or no minimal set gives an accepted model.
pub(crate) fn search<M: StageModel>(
    obs: &[Observation<M::Input>],
    opts: &SearchOptions,
    accept: &dyn Fn(&M) -> bool,
) -> Option<Found<M>> {
    let with: Vec<usize> = (0..obs.len())
        .filter(|&i| !obs[i].candidates.is_empty())
        .collect();
    let m = M::MINIMAL;
    if with.len() < m {
        return None;
    }
    let draw = |i: usize| obs[i].candidates.len().min(opts.draw_from.max(1));
    let mut best: Option<(f64, M)> = None;
    let consider = |set: &[(usize, usize)], best: &mut Option<(f64, M)>| {
        let pairs: Vec<(M::Input, (f64, f64))> = set
            .iter()
            .map(|&(i, j)| (obs[i].input, obs[i].candidates[j].uv))
            .collect();
        if let Some(model) = M::fit(&pairs).filter(|m| accept(m)) {
            let bound = best.as_ref().map_or(f64::INFINITY, |(b, _)| *b);
            // only a model cheaper than the best so far counts: its cost is summed until it
            // reaches the best's
            if let Some(c) = cost_below(&model, obs, opts.gate_px, bound) {
                *best = Some((c, model));
            }
        }
    };
    // every pair of frames and candidates when that is few enough, else random draws
    let pair_count: usize = if m == 2 {
        let mut n = 0usize;
        for (a, &i) in with.iter().enumerate() {
            for &k in &with[a + 1..] {
                n = n.saturating_add(draw(i) * draw(k));
            }
        }
        n
    } else {
        usize::MAX
    };
    if pair_count <= opts.max_hypotheses {
        for (a, &i) in with.iter().enumerate() {
            for &k in &with[a + 1..] {
                for ji in 0..draw(i) {
                    for jk in 0..draw(k) {
                        consider(&[(i, ji), (k, jk)], &mut best);
                    }
                }
            }
        }
    } else if m == 3 {
        // minimal sets of three from pairs consistent with each other (see
        // [`StageModel::pair_consistent`]), the first node in a shuffled order
        let nodes: Vec<(usize, usize)> = with
            .iter()
            .flat_map(|&i| (0..draw(i)).map(move |j| (i, j)))
            .collect();
        let at = |n: (usize, usize)| (obs[n.0].input, obs[n.0].candidates[n.1].uv);
        let adj: Vec<Vec<usize>> = (0..nodes.len())
            .map(|a| {
                (0..nodes.len())
                    .filter(|&b| {
                        nodes[b].0 != nodes[a].0
                            && M::pair_consistent(at(nodes[a]), at(nodes[b]), opts.gate_px)
                    })
                    .collect()
            })
            .collect();
        let mut order: Vec<usize> = (0..nodes.len()).collect();
        let mut rng = SplitMix(opts.seed);
        for k in (1..order.len()).rev() {
            order.swap(k, rng.below(k + 1));
        }
        let mut tried = 0usize;
        'outer: for &a in &order {
            for &b in adj[a].iter().filter(|&&b| b > a) {
                for &c in adj[b].iter().filter(|&&c| c > b && nodes[c].0 != nodes[a].0) {
                    if adj[a].binary_search(&c).is_err() {
                        continue;
                    }
                    consider(&[nodes[a], nodes[b], nodes[c]], &mut best);
                    tried += 1;
                    if tried >= opts.max_hypotheses {
                        break 'outer;
                    }
                }
            }
        }
    } else {
        let mut rng = SplitMix(opts.seed);
        let mut set: Vec<(usize, usize)> = Vec::with_capacity(m);
        for _ in 0..opts.max_hypotheses {
            set.clear();
            while set.len() < m {
                let i = with[rng.below(with.len())];
                if set.iter().all(|&(f, _)| f != i) {
                    set.push((i, rng.below(draw(i))));
                }
            }
            consider(&set, &mut best);
        }
    }
    let (_, model) = best?;
    let found = refine(model, obs, opts.gate_px);
    // (the refinement must keep the model acceptable)
    accept(&found.model).then_some(found)
}

#[cfg(test)]
mod tests {
    use super::super::models::MotorLine;
    use super::*;

    /// Frames of a sweep: the needle on `truth` (within 0.5 px) among clutter candidates that
    /// score higher, and some frames with no needle candidate at all.
    fn sweep(truth: &MotorLine, seed: u64) -> Vec<Observation<f64>> {
        let mut rng = SplitMix(seed);
        let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (0..14)
            .map(|k| {
                let d = 5.0 * k as f64;
                let mut candidates: Vec<Candidate> = (0..5)
                    .map(|_| Candidate::at((800.0 * unit(), 600.0 * unit()), 0.5 + 0.5 * unit(), 5.0))
                    .collect();
                if k % 5 != 3 {
                    let p = truth.predict(d).unwrap_or_default();
                    candidates.push(Candidate::at((p.0 + unit() - 0.5, p.1 + unit() - 0.5), 0.2, 3.0));
                }
                Observation { input: d, candidates }
            })
            .collect()
    }

    fn opts() -> SearchOptions {
        SearchOptions {
            gate_px: 6.0,
            max_hypotheses: 5000,
            draw_from: 8,
            seed: 1,
        }
    }

    #[test]
    fn the_line_through_the_needle_wins_over_brighter_clutter() {
        let truth = MotorLine {
            a: (100.0, 300.0),
            b: (10.0, 0.3),
        };
        for seed in 1..20 {
            let obs = sweep(&truth, seed);
            let f = search::<MotorLine>(&obs, &opts(), &|_| true).expect("a line");
            // every frame with a needle candidate picks it, the others nothing near
            for (o, p) in obs.iter().zip(&f.picks) {
                let want = truth.predict(o.input).unwrap_or_default();
                match p {
                    Some((j, _)) => {
                        let c = o.candidates[*j].uv;
                        assert!(
                            (c.0 - want.0).hypot(c.1 - want.1) < 1.0,
                            "seed {seed}: {c:?} vs {want:?}"
                        );
                    }
                    None => assert!(o.candidates.len() == 5, "seed {seed}: a needle frame unexplained"),
                }
            }
            assert!((f.model.b.0 - 10.0).abs() < 0.1, "seed {seed}: {:?}", f.model);
        }
    }

    #[test]
    fn an_acceptance_test_excludes_models() {
        let truth = MotorLine {
            a: (100.0, 300.0),
            b: (10.0, 0.3),
        };
        let obs = sweep(&truth, 3);
        // only lines through a point far from the needle's at d = 0: the needle's line is out
        let away = |l: &MotorLine| {
            l.predict(0.0)
                .is_some_and(|p| (p.0 - 100.0).hypot(p.1 - 300.0) > 50.0)
        };
        if let Some(f) = search::<MotorLine>(&obs, &opts(), &away) {
            assert!(away(&f.model));
            let explained = f.picks.iter().filter(|p| p.is_some()).count();
            assert!(explained < 6, "clutter explains {explained} frames");
        }
        assert!(search::<MotorLine>(&obs[..1], &opts(), &|_| true).is_none());
    }

    #[test]
    fn the_gate_follows_the_data() {
        let truth = MotorLine {
            a: (100.0, 300.0),
            b: (10.0, 0.3),
        };
        // the needle's candidates scattered by about 4 px: the gate widens to take them
        let mut rng = SplitMix(9);
        let obs: Vec<Observation<f64>> = (0..20)
            .map(|k| {
                let d = 3.0 * k as f64;
                let p = truth.predict(d).unwrap_or_default();
                let (a, b) = (rng.next_u64() % 1000, rng.next_u64() % 1000);
                let off = |x: u64| 8.0 * (x as f64 / 1000.0 - 0.5);
                Observation {
                    input: d,
                    candidates: vec![Candidate::at((p.0 + off(a), p.1 + off(b)), 0.5, 4.0)],
                }
            })
            .collect();
        let f = search::<MotorLine>(&obs, &opts(), &|_| true).expect("a line");
        assert!(f.gate_px > 6.0 && f.gate_px <= 15.0, "{}", f.gate_px);
        assert_eq!(f.picks.iter().filter(|p| p.is_some()).count(), 20);
    }
}
