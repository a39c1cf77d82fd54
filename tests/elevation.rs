//! The elevation-beam correction of T-plane detections, end to end with the detector on
//! simulated sessions (seeds not used during development), checked against the simulator's
//! truth rather than against the registration residual its estimate minimises:
//! - with the Gaussian beam it inverts: the estimated sigma within 25 % of the simulated one;
//!   the corrected probe-init T pixels at most 0.4 times as far from the true axis pixels
//!   (labels) as the detections, median over the frames; the T-plane field of view and the
//!   system error against the truth at least as good as without the correction (stated
//!   margins); the true sigma, given, corrects as well; the true labels (axis crossings,
//!   nothing to correct) are left alone by the estimate;
//! - with a beam of another shape (`sinc^2`, side lobes, same half-maximum width): the
//!   correction must not make things worse, in the pixels or against the truth.

mod truth_common;

use truscal_geometry::Plane;
use truscal_pipeline::calibrate::{calibrate, CalibrateOptions, CalibrationRun};
use truscal_pipeline::detection::{detect_jobs, session_jobs, DetectOptions, NoProgress};
use truscal_pipeline::elevation::ElevationBeam;
use truscal_pipeline::run::plane_sizes;
use truscal_pipeline::session::{load_session, Session};
use truscal_pipeline::tracks::Tracks;
use truscal_pipeline::truth::{compare, load_truth};
use truscal_sim::{ElevationProfile, RenderOptions, SimOptions};
use truth_common::{image_mae_mm, validation_against_truth};

/// A simulated session with its detections and true labels.
struct Case {
    sim: SimOptions,
    session: Session,
    detections: Tracks,
    labels: Tracks,
    _dir: tempfile::TempDir,
}

impl Case {
    fn new(seed: u64, render: RenderOptions) -> Case {
        let dir = tempfile::tempdir().expect("tempdir");
        let sim = SimOptions {
            seed,
            render,
            ..SimOptions::default()
        };
        truscal_sim::simulate_session(&sim, dir.path()).expect("simulate");
        let session = load_session(dir.path()).expect("load");
        let jobs = session_jobs(&session, None);
        let (detections, _, _) =
            detect_jobs(&jobs, &DetectOptions::for_session(&session.config), &NoProgress);
        let (labels, _) = Tracks::from_session_labels(&session);
        Case {
            sim,
            session,
            detections,
            labels,
            _dir: dir,
        }
    }

    fn run(&self, tracks: &Tracks, elevation: ElevationBeam) -> CalibrationRun {
        let opts = CalibrateOptions {
            elevation,
            cross_validate: false,
            ..CalibrateOptions::default()
        };
        calibrate(&self.session, tracks, &opts).expect("calibrate")
    }

    /// Per probe-init T frame the solver saw: the distance (px) of the pixel it used (the
    /// corrected one when the correction was applied) from the true axis pixel.
    fn probe_init_t_errors_px(&self, run: &CalibrationRun) -> Vec<f64> {
        let stage = run
            .stages
            .iter()
            .find(|s| s.name == "probe-init/T")
            .expect("probe-init/T");
        stage
            .observations
            .iter()
            .filter_map(|o| {
                let (u, v) = o.uv?;
                let (lu, lv) = self
                    .labels
                    .at_frame("probe-init", o.frame, Plane::T)
                    .find_map(|p| p.uv)?;
                Some((u - lu).hypot(v - lv))
            })
            .collect()
    }

    /// Against the truth: (T-plane field-of-view mean error, mm; image side of the system
    /// error, MAE mm).
    fn vs_truth(&self, run: &CalibrationRun) -> (f64, f64) {
        let truth = load_truth(&self.session.root.join("truth.json")).expect("truth");
        let t = compare(&run.calibration, &truth, &plane_sizes(&self.session));
        let e = validation_against_truth(&self.sim, &self.session, run);
        (t.planes[&Plane::T].fov_mean_mm, image_mae_mm(&e))
    }
}

/// What the tests compare between runs with and without the correction.
#[derive(Debug, Clone, Copy)]
struct Figures {
    /// Median distance of the probe-init T pixels used from the true axis pixels, px.
    px: f64,
    /// T-plane field-of-view mean error against the truth, mm.
    fov: f64,
    /// The system error's image side against the truth, MAE mm.
    sys: f64,
    /// The reported system error, MAE mm.
    mae: f64,
}

impl Figures {
    fn of(case: &Case, run: &CalibrationRun) -> Figures {
        let (fov, sys) = case.vs_truth(run);
        Figures {
            px: median(case.probe_init_t_errors_px(run)),
            fov,
            sys,
            mae: run.overall_validation().mae_mm,
        }
    }

    /// Asserts that the calibration of `self` is no worse than that of `base`, against the
    /// truth and as reported (margins 0.01 mm in the T field of view, 0.005 mm in the
    /// system error).
    fn assert_no_worse_than(&self, base: &Figures) {
        assert!(
            self.fov <= base.fov + 0.01,
            "T FOV {:.3} vs {:.3} mm",
            self.fov,
            base.fov
        );
        assert!(
            self.sys <= base.sys + 0.005,
            "system error against the truth (image side) {:.3} vs {:.3} mm",
            self.sys,
            base.sys
        );
        assert!(
            self.mae <= base.mae + 0.005,
            "system MAE {:.3} vs {:.3} mm",
            self.mae,
            base.mae
        );
    }

    /// `off -> on` of each figure.
    fn change(off: &Figures, on: &Figures) -> String {
        format!(
            "probe-init T pixels from the truth, median {:.3} -> {:.3} px; T FOV mean {:.3} -> {:.3} mm; \
             system error against the truth {:.3} -> {:.3} mm, reported MAE {:.3} -> {:.3} mm",
            off.px, on.px, off.fov, on.fov, off.sys, on.sys, off.mae, on.mae
        )
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn estimated_beam_moves_the_t_detections_to_the_truth() {
    let case = Case::new(303, RenderOptions::default());
    let true_sigma = case.sim.render.elevation_sigma_mm;
    let (on, off) = (
        case.run(&case.detections, ElevationBeam::Estimate),
        case.run(&case.detections, ElevationBeam::Off),
    );
    assert!(off.elevation.is_none());
    let e = on.elevation.as_ref().expect("the correction ran");
    let (f_on, f_off) = (Figures::of(&case, &on), Figures::of(&case, &off));
    let [before, after] = e.fixed_set_rms_mm;
    eprintln!(
        "Gaussian beam: sigma {:.3} mm (simulated {true_sigma}); {}; probe-init/T RMS {before:.3} -> {after:.3} mm",
        e.sigma_mm,
        Figures::change(&f_off, &f_on)
    );
    assert!(e.estimated && e.applied, "{e:?}");
    assert!(
        (e.sigma_mm - true_sigma).abs() <= 0.25 * true_sigma,
        "sigma {:.3} mm, simulated {true_sigma} mm",
        e.sigma_mm
    );
    // the pixels: the corrected ones lie nearer the true axis pixels than the detections
    assert!(
        f_on.px <= 0.4 * f_off.px,
        "probe-init T pixels from the truth, median: corrected {:.3} px, detected {:.3} px",
        f_on.px,
        f_off.px
    );
    // the calibration, against the truth
    f_on.assert_no_worse_than(&f_off);
    // the true sigma, given, moves the pixels to the truth as well
    let given = case.run(&case.detections, ElevationBeam::SigmaMm(true_sigma));
    let g = given.elevation.as_ref().expect("the correction ran");
    assert!(g.applied && !g.estimated, "{g:?}");
    let px_given = median(case.probe_init_t_errors_px(&given));
    eprintln!("with the true sigma given: probe-init T pixels from the truth, median {px_given:.3} px");
    assert!(
        px_given <= 0.4 * f_off.px,
        "with the true sigma: {px_given:.3} px, detected {:.3} px",
        f_off.px
    );
    // true labels are axis crossings: the estimate finds nothing to correct
    let l = case.run(&case.labels, ElevationBeam::Estimate);
    let le = l.elevation.as_ref().expect("the estimate ran");
    assert!(!le.applied && le.sigma_mm < 0.3, "{le:?}");
}

/// Frames rendered with a `sinc^2` elevation beam (side lobes at -13 dB; the same width at
/// half maximum as the default Gaussian): the correction's Gaussian model does not hold, and
/// whatever it estimates must not make things worse than no correction, within stated margins
/// (0.05 px in the median pixel error, 0.01 mm T field of view, 0.005 mm system error).
#[test]
fn another_beam_shape_is_not_made_worse() {
    let render = RenderOptions {
        elevation_profile: ElevationProfile::SincSquared,
        ..RenderOptions::default()
    };
    let case = Case::new(304, render);
    let (on, off) = (
        case.run(&case.detections, ElevationBeam::Estimate),
        case.run(&case.detections, ElevationBeam::Off),
    );
    let e = on.elevation.as_ref().expect("the estimate ran");
    let (f_on, f_off) = (Figures::of(&case, &on), Figures::of(&case, &off));
    eprintln!(
        "sinc^2 beam: sigma {:.3} mm (applied {}, {:?}); {}",
        e.sigma_mm,
        e.applied,
        e.reason,
        Figures::change(&f_off, &f_on)
    );
    assert!(
        f_on.px <= f_off.px + 0.05,
        "probe-init T pixels from the truth, median: corrected {:.3} px, detected {:.3} px",
        f_on.px,
        f_off.px
    );
    f_on.assert_no_worse_than(&f_off);
}
