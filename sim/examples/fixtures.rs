//! Writes a small labelled set of simulated S and T frames, including hard cases.
//!
//! `cargo run -p truscal-sim --example fixtures --release -- fixtures/sim [seed]`
//!
//! Output: `S/<case>_NN.png`, `T/<case>_NN.png`, `labels.csv` (spec labels format:
//! `image,plane,u,v`, true needle-axis pixels, empty where not visible), `cases.csv`
//! (case, elevation and direction of each frame) and `README.md`.
//!
//! In `OUT` the T needles cross the plane (the tip 3-8 mm past it), as in a sweep, except in
//! the out-of-plane case. The same T scenes with the tip placed exactly in the plane, as the
//! calibration's probe-init stage does, go to the sibling folder `OUT-tip-in-plane` (T frames
//! only): there the elevation beam sees the shaft on one side of the plane only, and the echo
//! sits `sqrt(2/pi) sigma tan(tilt)` toward the shaft, a bias that set is kept to measure.

use std::fmt::Write as _;
use std::path::PathBuf;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use truscal_sim::{
    derive_seed, render_s_frame, render_t_frame, ConvexPlane, Decoy, FrameSpec, LinearPlane, PlaneNeedle,
    RenderOptions, RenderedFrame, TissueMap,
};

const CASES: [(&str, usize); 6] = [
    ("clean", 4),
    ("no-needle", 3),
    ("decoys", 4),
    ("low-contrast", 3),
    ("heavy-speckle", 3),
    ("out-of-plane", 3),
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().unwrap_or_else(|| "fixtures/sim".into()));
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(2024);
    let set_name = out.file_name().and_then(|n| n.to_str()).unwrap_or("sim");
    let out_tip = out.with_file_name(format!("{set_name}-tip-in-plane"));
    std::fs::create_dir_all(out.join("S"))?;
    std::fs::create_dir_all(out.join("T"))?;
    std::fs::create_dir_all(out_tip.join("T"))?;
    let s_plane = LinearPlane::default();
    let t_plane = ConvexPlane::default();
    let opts = RenderOptions::default();
    let diameter = 1.27;
    let mut main_set = FixtureSet::new(&out);
    let mut tip_set = FixtureSet::new(&out_tip);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s_ext = [80.0, 60.0];
    let t_ext = [76.8, 57.6];
    let apex = [t_plane.apex_px[0] * 0.12, t_plane.apex_px[1] * 0.12];
    let mut index = 0u64;
    for (case, n) in CASES {
        for k in 0..n {
            for plane in ["S", "T"] {
                index += 1;
                let frame_seed = derive_seed(seed, "fixtures", index);
                let mut frng = ChaCha8Rng::seed_from_u64(frame_seed ^ 0x5eed);
                let tissue = if plane == "S" {
                    TissueMap::random_prostate(s_ext, [40.0, 30.0], &mut frng)
                } else {
                    TissueMap::random_prostate(t_ext, [apex[0], apex[1] + 36.0], &mut frng)
                };
                let elevation = match case {
                    "out-of-plane" => {
                        let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                        sign * [1.0, 1.7, 2.6][k % 3]
                    }
                    _ => 0.0,
                };
                let needle = if plane == "S" {
                    let a = rng.random_range(-10.0f64..10.0).to_radians();
                    let b = rng.random_range(-2.0f64..2.0).to_radians();
                    let d = Vector3::new(a.cos() * b.cos(), a.sin() * b.cos(), b.sin());
                    let tip = [rng.random_range(200.0..700.0), rng.random_range(100.0..500.0)];
                    PlaneNeedle::from_pixel(tip, elevation, d, s_plane.spacing_mm, diameter)
                } else {
                    let rho = rng.random_range(16.0..55.0);
                    let phi = rng.random_range(-45.0f64..45.0).to_radians();
                    let tip = [
                        (apex[0] + rho * phi.sin()) / 0.12,
                        (apex[1] + rho * phi.cos()) / 0.12,
                    ];
                    let (a, b) = (
                        rng.random_range(-15.0f64..15.0).to_radians(),
                        rng.random_range(-15.0f64..15.0).to_radians(),
                    );
                    let d = Vector3::new(a.tan(), b.tan(), 1.0);
                    PlaneNeedle::from_pixel(tip, elevation, d, t_plane.spacing_mm, diameter)
                };
                let mut spec = FrameSpec {
                    needle: (case != "no-needle").then_some(needle),
                    decoys: Vec::new(),
                    tissue,
                    needle_gain_db: 0.0,
                    tissue_gain_db: 0.0,
                };
                match case {
                    "decoys" => {
                        let ext = if plane == "S" { s_ext } else { t_ext };
                        for i in 0..3 {
                            spec.decoys.push(Decoy::random(ext, 4.0, i == 2, &mut frng));
                        }
                    }
                    "low-contrast" => spec.needle_gain_db = -16.0,
                    "heavy-speckle" => spec.tissue_gain_db = 9.0,
                    _ => {}
                }
                let name = format!("{plane}/{case}_{k:02}.png");
                if plane == "S" {
                    let frame = render_s_frame(&s_plane, &opts, &spec, frame_seed);
                    main_set.add(&name, case, elevation, &needle, &frame)?;
                    continue;
                }
                if spec.needle.is_some() && case != "out-of-plane" {
                    // The scene as drawn: the tip in the plane.
                    let frame = render_t_frame(&t_plane, &opts, &spec, frame_seed);
                    tip_set.add(&name, case, 0.0, &needle, &frame)?;
                    // The same scene with the needle advanced 3-8 mm past the plane, so that its
                    // axis crosses the plane where the tip was (an own generator: the other
                    // frames stay as they were).
                    let mut crng = ChaCha8Rng::seed_from_u64(frame_seed ^ 0x0c40_55ed);
                    let depth = crng.random_range(3.0..8.0);
                    let d = needle.direction.into_inner();
                    let tip = [
                        needle.tip_mm.x / t_plane.spacing_mm[0] + depth * d.x / d.z / t_plane.spacing_mm[0],
                        needle.tip_mm.y / t_plane.spacing_mm[1] + depth * d.y / d.z / t_plane.spacing_mm[1],
                    ];
                    let crossing = PlaneNeedle::from_pixel(tip, depth, d, t_plane.spacing_mm, diameter);
                    spec.needle = Some(crossing);
                    let frame = render_t_frame(&t_plane, &opts, &spec, frame_seed);
                    main_set.add(&name, case, depth, &crossing, &frame)?;
                } else {
                    let frame = render_t_frame(&t_plane, &opts, &spec, frame_seed);
                    main_set.add(&name, case, elevation, &needle, &frame)?;
                }
            }
        }
    }
    main_set.write()?;
    // Spacing, fan apex and needle diameter, so detectors can shift echoes to the axis.
    let session = truscal_sim::SimOptions {
        s_plane,
        t_plane,
        needle_diameter_mm: diameter,
        ..truscal_sim::SimOptions::default()
    };
    truscal_sim::write::write_session_toml(&out, &session)?;
    truscal_sim::write::write_session_toml(&out_tip, &session)?;
    tip_set.write()?;
    let readme = format!(
        "# Simulated TRUS frames with true labels\n\n\
         Made by `cargo run -p truscal-sim --example fixtures --release -- fixtures/sim {seed}`\n\
         (crate `truscal-sim`, default `RenderOptions`, needle 18 G = 1.27 mm).\n\n\
         - `S/*.png`: sagittal plane, linear array, 800x600 px at 0.10 mm/px, beams down the columns,\n  \
           row 0 at the probe surface.\n\
         - `T/*.png`: transverse plane, convex array, 640x480 px at 0.12 mm/px, fan apex at pixel\n  \
           (320, -80), array radius 10 mm, half-angle 65 deg; black outside the fan.\n\
         - `labels.csv`: `image,plane,u,v` in the session spec's labels format: the TRUE needle-axis\n  \
           pixel (S: the tip; T: where the axis crosses the plane). The bright echo is the wall\n  \
           nearest the transducer, half a diameter (about 6 px in S, 5 px in T) toward the array.\n  \
           Empty `u,v`: not visible (no needle, or the tip too far out of plane).\n\
         - `session.toml`: spacings, fan apex and needle diameter (for the echo-to-axis shift).\n\
         - `cases.csv`: the case of each frame, the tip's elevation off the plane (mm) and the\n  \
           needle direction in the plane frame (x along u, y along v, z elevation).\n\n\
         Cases (S and T each): clean 4, no-needle 3, decoys 4 (two calcifications with shadows and a\n\
         second straight reflector), low-contrast 3 (needle echo -16 dB), heavy-speckle 3 (tissue\n\
         +9 dB), out-of-plane 3 (tip 1.0, 1.7, 2.6 mm off the plane; elevation beam sigma 1 mm; S\n\
         labels empty below 10 % sensitivity at the tip; in T a tip past the plane still shows the\n\
         shaft's cross-section, labelled where the axis crosses the plane). In the other T cases the\n\
         needle crosses the plane, its tip 3-8 mm past it (`elevation_mm`), as in a sweep.\n\n\
         The same T scenes with the tip exactly in the plane (the calibration's probe-init frames)\n\
         are in `../{set_name}-tip-in-plane/`.\n"
    );
    std::fs::write(out.join("README.md"), readme)?;
    let tip_readme = format!(
        "# Simulated T frames with the needle tip in the plane\n\n\
         Made with `../{set_name}/` by\n\
         `cargo run -p truscal-sim --example fixtures --release -- fixtures/{set_name} {seed}`:\n\
         the T scenes of `../{set_name}/` that have a needle, except the out-of-plane case, with\n\
         the tip placed exactly in the plane (`elevation_mm` 0) instead of 3-8 mm past it.\n\
         Labels, spacings and `cases.csv` as there.\n\n\
         This is how the calibration's probe-init stage images the tip. The elevation beam (sigma\n\
         1 mm) then sees only the shaft behind the tip, so the echo's centre lies\n\
         `sqrt(2/pi) sigma tan(tilt)` toward the shaft (0.4-2.0 px here; the needles are tilted up\n\
         to ~20 deg from the plane normal). A single frame does not show the tilt, so a detector\n\
         reports that biased centre; `truscal calibrate` estimates sigma and removes the bias with\n\
         the needle direction it knows. The set measures that bias.\n"
    );
    std::fs::write(out_tip.join("README.md"), tip_readme)?;
    println!(
        "wrote {index} frames to {} and the tip-in-plane T frames to {}",
        out.display(),
        out_tip.display()
    );
    Ok(())
}

/// One output folder of frames with its `labels.csv` and `cases.csv` rows.
struct FixtureSet {
    dir: PathBuf,
    labels: String,
    cases: String,
}

impl FixtureSet {
    fn new(dir: &std::path::Path) -> Self {
        FixtureSet {
            dir: dir.to_path_buf(),
            labels: String::from("image,plane,u,v\n"),
            cases: String::from("image,plane,case,elevation_mm,dir_x,dir_y,dir_z\n"),
        }
    }

    /// Writes `frame` as `name` (`<plane>/<case>_NN.png`) and appends its rows: the label, the
    /// case, the tip's elevation (mm) and the needle's direction.
    fn add(
        &mut self,
        name: &str,
        case: &str,
        elevation_mm: f64,
        needle: &PlaneNeedle,
        frame: &RenderedFrame,
    ) -> Result<(), Box<dyn std::error::Error>> {
        save_png(&self.dir.join(name), &frame.image)?;
        let plane = &name[..1];
        match frame.axis_px {
            Some([u, v]) => writeln!(self.labels, "{name},{plane},{u:.4},{v:.4}")?,
            None => writeln!(self.labels, "{name},{plane},,")?,
        }
        let d = needle.direction;
        writeln!(
            self.cases,
            "{name},{plane},{case},{elevation_mm:.3},{:.6},{:.6},{:.6}",
            d.x, d.y, d.z
        )?;
        Ok(())
    }

    /// Writes `labels.csv` and `cases.csv` into the folder.
    fn write(&self) -> std::io::Result<()> {
        std::fs::write(self.dir.join("labels.csv"), &self.labels)?;
        std::fs::write(self.dir.join("cases.csv"), &self.cases)
    }
}

/// Best PNG compression (speckle compresses poorly; keeps the set small).
fn save_png(path: &std::path::Path, img: &image::GrayImage) -> Result<(), Box<dyn std::error::Error>> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let w = std::io::BufWriter::new(std::fs::File::create(path)?);
    PngEncoder::new_with_quality(w, CompressionType::Best, FilterType::Adaptive).write_image(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::L8,
    )?;
    Ok(())
}
