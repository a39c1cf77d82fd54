//! Shared by the session tests.

use truscal_sim::{SimOptions, StageOptions, Sweep};

/// A session of a few frames per stage (3 probe-init poses per plane, sweeps of 2-3 states,
/// 2 combined states) from `seed`, the clean look.
pub fn small_options(seed: u64) -> SimOptions {
    SimOptions {
        seed,
        stages: StageOptions {
            pivot_poses: 6,
            probe_init_s: 3,
            probe_init_t: 3,
            needle_sweep_mm: Sweep {
                start: 0.0,
                end: 10.0,
                step: 5.0,
            },
            probe_sweep_mm: Sweep {
                start: 0.0,
                end: 10.0,
                step: 5.0,
            },
            rotation_sweep_deg: Sweep {
                start: -6.0,
                end: 6.0,
                step: 6.0,
            },
            combined_states: 2,
            ..StageOptions::default()
        },
        ..SimOptions::default()
    }
}
