//! Writing a whole simulated session folder (the session/1 format).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use truscal_geometry::calibration::Calibration;
use truscal_geometry::{ImageToFlange, Plane};

use crate::appearance::cut::{self, FrameView};
use crate::appearance::world::{self, FrameGeom};
use crate::appearance::{ranges, Appearance, ScreenFrame};
use crate::labels::{s_axis_label, t_axis_label};
use crate::options::SimOptions;
use crate::plan::{plan_session, HardFlags, StagePlan, State};
use crate::render::{render_s_frame, render_t_frame, Decoy, FrameSpec, RenderOptions, TissueMap};
use crate::scene::{derive_seed, Scene};
use crate::write::{self, LabelRow};
use crate::SimError;

/// What was written for one stage.
#[derive(Debug, Clone, PartialEq)]
pub struct StageReport {
    /// Stage folder relative to the session, e.g. `validation/combined`.
    pub name: String,
    /// Recorded states (rows of `poses.csv`).
    pub states: usize,
    /// S frames (images when `write_images`, else labels only).
    pub s_frames: usize,
    /// T frames.
    pub t_frames: usize,
    /// Frames whose label is not empty.
    pub labelled: usize,
}

/// The result of [`simulate_session`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimReport {
    /// The session folder.
    pub out_dir: PathBuf,
    /// Per-stage counts, in folder order.
    pub stages: Vec<StageReport>,
    /// PNG files written.
    pub images_written: usize,
    /// Wall time of the whole call.
    pub elapsed: Duration,
    /// Wall time spent rendering and encoding frames.
    pub render_elapsed: Duration,
    /// The true calibration (also in `truth.json`; of the written frames, so with a
    /// screen frame the S plane's pixel (0, 0) is the frame's corner).
    pub truth: Calibration,
    /// What the random appearance drew (also in `appearance.json`); `None` for a clean session.
    pub appearance: Option<Appearance>,
}

impl SimReport {
    /// Total frames (S + T) over all stages.
    pub fn frames(&self) -> usize {
        self.stages.iter().map(|s| s.s_frames + s.t_frames).sum()
    }
}

fn check(opts: &SimOptions) -> Result<(), SimError> {
    let bad = |what: &'static str, why: String| Err(SimError::BadOption { what, why });
    let pos = |v: f64| v.is_finite() && v > 0.0;
    if opts.s_plane.width_px < 2 || opts.s_plane.height_px < 2 {
        return bad("s_plane", "image must be at least 2x2 pixels".into());
    }
    if opts.t_plane.width_px < 2 || opts.t_plane.height_px < 2 {
        return bad("t_plane", "image must be at least 2x2 pixels".into());
    }
    if !opts
        .s_plane
        .spacing_mm
        .iter()
        .chain(&opts.t_plane.spacing_mm)
        .all(|v| pos(*v))
    {
        return bad("spacing_mm", "spacings must be finite and positive".into());
    }
    if !(opts.needle_diameter_mm.is_finite() && opts.needle_diameter_mm >= 0.0) {
        return bad(
            "needle_diameter_mm",
            format!("{} is not a diameter", opts.needle_diameter_mm),
        );
    }
    let r = &opts.render;
    if !pos(r.axial_sigma_mm)
        || !pos(r.lateral_sigma_mm)
        || !pos(r.wavelength_mm)
        || !pos(r.elevation_sigma_mm)
    {
        return bad(
            "render",
            "PSF widths, wavelength and elevation sigma must be positive".into(),
        );
    }
    if !pos(r.dynamic_range_db) {
        return bad("render.dynamic_range_db", "must be positive".into());
    }
    if !(opts.t_plane.half_angle_deg > 0.0 && opts.t_plane.half_angle_deg < 89.0) {
        return bad("t_plane.half_angle_deg", "must be in (0, 89)".into());
    }
    Ok(())
}

/// How the session's frames look: the options' own renderer, or a drawn appearance.
struct Look {
    clean: RenderOptions,
    appearance: Option<Appearance>,
}

impl Look {
    fn render(&self, plane: Plane) -> &RenderOptions {
        match &self.appearance {
            Some(a) => a.render(plane),
            None => &self.clean,
        }
    }

    /// The S image's screen frame, if any.
    fn screen(&self) -> Option<&ScreenFrame> {
        self.appearance.as_ref().and_then(|a| a.s_screen.as_ref())
    }

    /// The truth of the written frames (the S plane's origin at the screen frame's corner).
    fn written_truth(&self, scene: &Scene, opts: &SimOptions) -> Calibration {
        let mut truth = scene.truth.clone();
        if let (Some(sc), Some(pc)) = (self.screen(), truth.planes.get_mut(&Plane::S)) {
            pc.image_to_flange =
                ImageToFlange(sc.image_to_flange(&pc.image_to_flange.0, opts.s_plane.spacing_mm));
        }
        truth
    }
}

/// The rendered image's extent `(width, height)` of a plane, mm.
fn extent_mm(opts: &SimOptions, plane: Plane) -> [f64; 2] {
    match plane {
        Plane::S => [
            opts.s_plane.width_px as f64 * opts.s_plane.spacing_mm[0],
            opts.s_plane.height_px as f64 * opts.s_plane.spacing_mm[1],
        ],
        Plane::T => [
            opts.t_plane.width_px as f64 * opts.t_plane.spacing_mm[0],
            opts.t_plane.height_px as f64 * opts.t_plane.spacing_mm[1],
        ],
    }
}

/// Every imaged frame's geometry, for placing the world clutter.
fn frame_geoms(scene: &Scene, opts: &SimOptions, plan: &[StagePlan], look: &Look) -> Vec<FrameGeom> {
    let mut out = Vec::new();
    for stage in plan {
        for state in &stage.states {
            for &plane in &state.planes {
                let render = look.render(plane);
                let b = scene.plane_to_base(plane, &state.left, &state.motors);
                let n = scene.needle_in_plane(
                    plane,
                    &state.right,
                    &state.left,
                    &state.motors,
                    opts.needle_diameter_mm,
                );
                let spec = FrameSpec::with_needle((!state.hard.no_needle).then_some(n));
                let seen = label_of(opts, render, plane, &spec).is_some();
                // S: the tip; T: where the axis crosses the plane (the tip when it stops short)
                let at = match plane {
                    Plane::T if n.direction.z.abs() > 1e-9 && n.tip_mm.z / n.direction.z >= 0.0 => {
                        n.axis_point(n.tip_mm.z / n.direction.z)
                    }
                    _ => n.tip_mm,
                };
                out.push(FrameGeom {
                    plane,
                    plane_to_base: b,
                    extent_mm: extent_mm(opts, plane),
                    fan: (plane == Plane::T).then_some(opts.t_plane),
                    render: *render,
                    needle: seen.then(|| (b * at, b.rotation * n.direction.into_inner())),
                });
            }
        }
    }
    out
}

/// One frame to render.
struct FrameJob {
    path: PathBuf,
    plane: Plane,
    spec: FrameSpec,
    seed: u64,
}

fn tissue_for(opts: &SimOptions, stage: &str, plane: Plane) -> TissueMap {
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, stage, 10 + plane as u64));
    match plane {
        Plane::S => {
            let p = &opts.s_plane;
            let ext = [
                p.width_px as f64 * p.spacing_mm[0],
                p.height_px as f64 * p.spacing_mm[1],
            ];
            TissueMap::random_prostate(ext, [0.5 * ext[0], 0.5 * ext[1]], &mut rng)
        }
        Plane::T => {
            let p = &opts.t_plane;
            let ext = [
                p.width_px as f64 * p.spacing_mm[0],
                p.height_px as f64 * p.spacing_mm[1],
            ];
            let apex = [p.apex_px[0] * p.spacing_mm[0], p.apex_px[1] * p.spacing_mm[1]];
            TissueMap::random_prostate(ext, [apex[0], apex[1] + p.radius_mm + 26.0], &mut rng)
        }
    }
}

/// The frame content of one state in one plane (needle from the true geometry; with a drawn
/// appearance, the world clutter the plane cuts, and on a needle-free frame clutter as strong
/// as the needle).
fn frame_spec(
    scene: &Scene,
    opts: &SimOptions,
    stage: &str,
    state: &State,
    plane: Plane,
    tissue: &TissueMap,
    look: &Look,
) -> FrameSpec {
    let h: HardFlags = state.hard;
    let needle = (!h.no_needle).then(|| {
        scene.needle_in_plane(
            plane,
            &state.right,
            &state.left,
            &state.motors,
            opts.needle_diameter_mm,
        )
    });
    let mut decoys = Vec::new();
    if h.decoys {
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, stage, 1000 + state.frame as u64 * 2));
        let ext = extent_mm(opts, plane);
        for i in 0..3 {
            decoys.push(Decoy::random(ext, 4.0, i == 2, &mut rng));
        }
    }
    let mut spec = FrameSpec {
        needle,
        decoys,
        tissue: tissue.clone(),
        needle_gain_db: if h.low_contrast {
            -opts.hard.low_contrast_db
        } else {
            0.0
        },
        tissue_gain_db: if h.heavy_speckle {
            opts.hard.heavy_speckle_db
        } else {
            0.0
        },
    };
    if let Some(a) = &look.appearance {
        // The drawn needle echo already spans weak needles: a hard case lowers the contrast
        // down to the weakest the ranges allow, not below (a needle labelled visible stays so).
        let floor_db = ranges::NEEDLE_ECHO_DB.0 - a.render(plane).needle_echo_db + spec.tissue_gain_db;
        spec.needle_gain_db = spec.needle_gain_db.max(floor_db);
        let b: Isometry3<f64> = scene.plane_to_base(plane, &state.left, &state.motors);
        let view = FrameView {
            plane_to_base: &b,
            plane,
            render: a.render(plane),
            extent_mm: extent_mm(opts, plane),
            fan: (plane == Plane::T).then_some(&opts.t_plane),
            tissue_gain_db: spec.tissue_gain_db,
        };
        let (clutter, cysts) = cut::project(&a.world, &view, &spec.tissue);
        spec.decoys.extend(clutter);
        spec.tissue.regions.extend(cysts);
        if h.no_needle {
            let seed = derive_seed(opts.seed, stage, 3000 + 2 * state.frame as u64 + plane as u64);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            spec.decoys.extend(cut::needle_free_clutter(&mut rng, &view));
        }
    }
    spec
}

/// The label of a frame in the rendered image's pixels (before any screen frame).
fn label_of(opts: &SimOptions, render: &RenderOptions, plane: Plane, spec: &FrameSpec) -> Option<[f64; 2]> {
    let n = spec.needle.as_ref()?;
    match plane {
        Plane::S => s_axis_label(&opts.s_plane, render, n),
        Plane::T => t_axis_label(&opts.t_plane, render, n),
    }
}

fn prepare_stage(
    scene: &Scene,
    opts: &SimOptions,
    look: &Look,
    out_dir: &Path,
    stage: &StagePlan,
    jobs: &mut Vec<FrameJob>,
) -> Result<StageReport, SimError> {
    let dir = out_dir.join(&stage.name);
    write::create_dir(&dir)?;
    let mut report = StageReport {
        name: stage.name.clone(),
        states: stage.states.len(),
        s_frames: 0,
        t_frames: 0,
        labelled: 0,
    };
    let tissues = [Plane::S, Plane::T].map(|p| tissue_for(opts, &stage.name, p));
    let mut labels = Vec::new();
    let mut elevations = Vec::new();
    for state in &stage.states {
        let mut elev = Vec::new();
        for &plane in &state.planes {
            let spec = frame_spec(
                scene,
                opts,
                &stage.name,
                state,
                plane,
                &tissues[plane as usize],
                look,
            );
            let z = scene
                .needle_in_plane(
                    plane,
                    &state.right,
                    &state.left,
                    &state.motors,
                    opts.needle_diameter_mm,
                )
                .tip_mm
                .z;
            elev.push((plane, z));
            let image = write::image_path(plane, state.frame);
            let axis_px = label_of(opts, look.render(plane), plane, &spec).map(|uv| match look.screen() {
                Some(sc) if plane == Plane::S => sc.to_frame(uv),
                _ => uv,
            });
            report.labelled += axis_px.is_some() as usize;
            match plane {
                Plane::S => report.s_frames += 1,
                Plane::T => report.t_frames += 1,
            }
            labels.push(LabelRow {
                image: image.clone(),
                plane,
                axis_px,
            });
            if opts.write_images {
                write::create_dir(&dir.join(plane.as_str()))?;
                jobs.push(FrameJob {
                    path: dir.join(&image),
                    plane,
                    seed: derive_seed(
                        opts.seed,
                        &stage.name,
                        100 + 2 * state.frame as u64 + plane as u64,
                    ),
                    spec,
                });
            }
        }
        elevations.push(elev);
    }
    write::write_poses(out_dir, stage, opts, &elevations)?;
    if !labels.is_empty() {
        write::write_labels(&dir, &labels)?;
    }
    Ok(report)
}

/// Writes a complete simulated session into `out_dir` (created if missing): `session.toml`,
/// `truth.json`, every stage folder with `poses.csv`, `labels.csv` and PNG frames, and
/// the noise-free poses under `truth/<stage>/poses.csv`.
///
/// Frames are rendered in parallel with rayon; each frame's RNG is seeded from
/// `(seed, stage, frame, plane)`, so the bytes do not depend on the thread count.
///
/// With [`crate::AppearanceMode::Random`] the look is drawn from the seed
/// ([`Appearance::draw`]): the T fan replaces `opts.t_plane`, each plane renders with its own
/// drawn [`RenderOptions`] (`opts.render` is then only the base of that draw), clutter is placed
/// in the robot base around the session's frames, `session.toml` may leave out the fan's apex,
/// the S frames may sit in a larger black frame (labels and `truth.json` follow its offset), and
/// `appearance.json` records every draw.
pub fn simulate_session(opts: &SimOptions, out_dir: &Path) -> Result<SimReport, SimError> {
    let start = Instant::now();
    check(opts)?;
    let mut appearance = (!opts.appearance.is_clean()).then(|| Appearance::draw(opts));
    let opts = &match &appearance {
        Some(a) => SimOptions {
            t_plane: a.t_plane,
            ..opts.clone()
        },
        None => opts.clone(),
    };
    check(opts)?;
    let scene = Scene::new(opts)?;
    let plan = plan_session(&scene, opts);
    if let Some(a) = appearance.as_mut() {
        let drawn = Look {
            clean: opts.render,
            appearance: Some(a.clone()),
        };
        let frames = frame_geoms(&scene, opts, &plan, &drawn);
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, "clutter", 0));
        a.world = world::place(&mut rng, &frames, &a.clutter);
    }
    let look = Look {
        clean: opts.render,
        appearance,
    };
    let truth = look.written_truth(&scene, opts);
    write::create_dir(out_dir)?;
    let apex = look.appearance.as_ref().is_none_or(|a| a.apex_in_session_toml);
    write::write_session_toml_apex(out_dir, opts, apex)?;
    write::write_truth_json(out_dir, &truth, &scene.pivot_point_mm, opts)?;
    if let Some(a) = &look.appearance {
        write::write_appearance_json(out_dir, a)?;
    }
    let mut jobs = Vec::new();
    let mut stages = Vec::new();
    for stage in &plan {
        stages.push(prepare_stage(&scene, opts, &look, out_dir, stage, &mut jobs)?);
    }
    let t_render = Instant::now();
    jobs.par_iter().try_for_each(|job| {
        let render = look.render(job.plane);
        let frame = match job.plane {
            Plane::S => render_s_frame(&opts.s_plane, render, &job.spec, job.seed),
            Plane::T => render_t_frame(&opts.t_plane, render, &job.spec, job.seed),
        };
        match look.screen() {
            Some(sc) if job.plane == Plane::S => {
                write::write_png(&job.path, &sc.embed(&frame.image, opts.s_plane.spacing_mm))
            }
            _ => write::write_png(&job.path, &frame.image),
        }
    })?;
    Ok(SimReport {
        out_dir: out_dir.to_path_buf(),
        stages,
        images_written: jobs.len(),
        elapsed: start.elapsed(),
        render_elapsed: t_render.elapsed(),
        truth,
        appearance: look.appearance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::AppearanceMode;

    /// Each frame sees the drawn rate of each clutter kind not anchored on the needle: the
    /// thinning makes the mean over frames equal the rate in expectation; pooled over twelve
    /// sessions, within 35 % (a cyst or boundary seen by a whole sweep counts many times).
    #[test]
    fn frames_see_about_the_drawn_clutter_rates() {
        let (mut seen, mut want) = ([0.0f64; 4], [0.0f64; 4]);
        for seed in 1..=12 {
            let opts = SimOptions {
                seed,
                appearance: AppearanceMode::Random,
                ..SimOptions::default()
            };
            let mut a = Appearance::draw(&opts);
            let opts = SimOptions {
                t_plane: a.t_plane,
                ..opts
            };
            let scene = Scene::new(&opts).expect("scene");
            let plan = plan_session(&scene, &opts);
            let look = Look {
                clean: opts.render,
                appearance: Some(a.clone()),
            };
            let frames = frame_geoms(&scene, &opts, &plan, &look);
            let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, "clutter", 0));
            a.world = world::place(&mut rng, &frames, &a.clutter);
            a.world.boundaries.retain(|b| !b.anchored);
            a.world.cysts.retain(|c| !c.anchored);
            for f in &frames {
                let (decoys, _) = cut::project(&a.world, &f.view(), &TissueMap::uniform(1.0));
                for d in decoys {
                    let k = match d {
                        Decoy::Boundary { .. } => 0,
                        Decoy::Cyst { .. } => 1,
                        Decoy::Echo { scatterers: 1, .. } => 3,
                        _ => 2,
                    };
                    seen[k] += 1.0 / frames.len() as f64;
                }
            }
            let c = a.clutter;
            for (w, r) in want.iter_mut().zip([
                c.boundaries_per_frame,
                c.cysts_per_frame,
                c.calcifications_per_frame,
                c.spots_per_frame,
            ]) {
                *w += r;
            }
        }
        for (kind, (got, rate)) in ["boundaries", "cysts", "calcifications", "spots"]
            .iter()
            .zip(seen.iter().zip(want))
        {
            assert!(
                (got / rate - 1.0).abs() < 0.35,
                "{kind}: {got:.2} seen per frame over 12 sessions, drawn rates {rate:.2}"
            );
        }
    }
}
