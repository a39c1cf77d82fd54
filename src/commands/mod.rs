//! One module per subcommand.

pub mod association;
pub mod assumed;
pub mod bench_robustness;
pub mod calibrate;
pub mod demo;
pub mod detect;
pub mod evaluate;
pub mod export;
pub mod import;
pub mod label;
pub mod passes;
pub mod plan;
pub mod progress;
pub mod shared;
pub mod simulate;
pub mod summary;
