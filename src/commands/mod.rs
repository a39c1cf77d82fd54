//! One module per subcommand.

pub mod calibrate;
pub mod demo;
pub mod detect;
pub mod evaluate;
pub mod export;
pub mod import;
pub mod plan;
pub mod progress;
pub mod simulate;
pub mod summary;
