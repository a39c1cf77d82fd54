//! Deterministic xorshift noise for the detectors' unit tests.

/// xorshift64 generator; `next` gives uniform noise in `[0, 1)`. Seed must be non-zero.
pub(crate) struct Rng(pub u64);

impl Rng {
    /// The next value in `[0, 1)`.
    pub fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Coarse test speckle over a `w x h` frame: uniform noise in `[-0.5, 0.5)` (drawn from `rng`
/// row by row) summed over the 5 x 3 neighbourhood of a pixel (cut at the borders).
pub(crate) struct Grain {
    w: usize,
    h: usize,
    white: Vec<f64>,
}

impl Grain {
    /// Draws the frame's noise (`w * h` values of `rng`).
    pub fn new(w: usize, h: usize, rng: &mut Rng) -> Self {
        let white = (0..w * h).map(|_| rng.next() - 0.5).collect();
        Grain { w, h, white }
    }

    /// The speckle at pixel `(x, y)`.
    pub fn at(&self, x: usize, y: usize) -> f64 {
        let mut acc = 0.0;
        for yy in y.saturating_sub(1)..=(y + 1).min(self.h - 1) {
            for xx in x.saturating_sub(2)..=(x + 2).min(self.w - 1) {
                acc += self.white[yy * self.w + xx];
            }
        }
        acc
    }
}
