//! Writes a full simulated session with default options and prints the report.
//!
//! `cargo run -p truscal-sim --example session --release -- OUT_DIR [seed]`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "sim-session".into()));
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let opts = truscal_sim::SimOptions {
        seed,
        ..truscal_sim::SimOptions::default()
    };
    let r = truscal_sim::simulate_session(&opts, &out)?;
    for s in &r.stages {
        println!(
            "{:32} states {:3}  S {:3}  T {:3}  labelled {:3}",
            s.name, s.states, s.s_frames, s.t_frames, s.labelled
        );
    }
    println!(
        "{} images in {:.2} s (rendering {:.2} s) -> {}",
        r.images_written,
        r.elapsed.as_secs_f64(),
        r.render_elapsed.as_secs_f64(),
        r.out_dir.display()
    );
    Ok(())
}
