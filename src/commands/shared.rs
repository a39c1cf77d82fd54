//! The options `calibrate`, `detect` and `evaluate` share, with one meaning in each.

use truscal_pipeline::session::ReadOptions;

/// Output folder, session reading, figures and verbosity.
#[derive(Debug, clap::Args)]
pub struct SharedArgs {
    /// Replace an existing non-empty output folder (every file of an earlier run in it goes).
    #[arg(long)]
    pub force: bool,
    /// Take an unknown session.toml key that looks like a typo of a known one (`spacng_mm`)
    /// as any unknown key: ignored with a warning instead of an error.
    #[arg(long)]
    pub allow_unknown_keys: bool,
    /// Print frames/s, the time shares of decode and of S and T detection, each plane's
    /// detection time per frame against a plain copy of the frame (the memory-bandwidth floor),
    /// and the shares of each detector's stages.
    #[arg(long)]
    pub stats: bool,
    /// No progress and no tables: only the warnings, the result and the warning count.
    #[arg(long, short)]
    pub quiet: bool,
}

impl SharedArgs {
    /// How strictly the session is read.
    pub fn read(&self) -> ReadOptions {
        ReadOptions {
            allow_unknown_keys: self.allow_unknown_keys,
        }
    }
}
