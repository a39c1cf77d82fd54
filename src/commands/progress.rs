//! A terminal progress bar with frames/s for the pipeline's long work.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicUsize, Ordering};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use truscal_pipeline::detection::Progress;

/// An indicatif bar; hidden when stderr is not a terminal or when quiet. Optionally also
/// prints each step and finished frame as a plain `step: ...` line on stderr.
pub struct Bar {
    bar: ProgressBar,
    steps: bool,
    total: AtomicUsize,
    done: AtomicUsize,
}

impl Bar {
    /// A bar labelled `what`, shown on stderr when it is a terminal and `quiet` is false.
    pub fn new(what: &str, quiet: bool) -> Self {
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::hidden());
        if !quiet && std::io::stderr().is_terminal() {
            bar.set_draw_target(ProgressDrawTarget::stderr());
        }
        let style =
            ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} frames, {per_sec} ({eta} left)")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(what.to_string());
        Self {
            bar,
            steps: false,
            total: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
        }
    }

    /// The bar that also prints `step: NAME` as each step begins and `step: frame K/N` as
    /// each frame finishes, on stderr (whether a terminal or not).
    pub fn with_steps(self, steps: bool) -> Self {
        Self { steps, ..self }
    }
}

impl Progress for Bar {
    fn start(&self, total: usize) {
        self.bar.set_length(total as u64);
        self.bar.set_position(0);
        self.total.store(total, Ordering::Relaxed);
        self.done.store(0, Ordering::Relaxed);
    }
    fn tick(&self) {
        self.bar.inc(1);
        if self.steps {
            let k = self.done.fetch_add(1, Ordering::Relaxed) + 1;
            eprintln!("step: frame {k}/{}", self.total.load(Ordering::Relaxed));
        }
    }
    fn finish(&self) {
        self.bar.finish_and_clear();
    }
    fn step(&self, name: &str) {
        if self.steps {
            eprintln!("step: {name}");
        }
    }
}
