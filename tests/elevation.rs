//! The elevation-beam correction of T-plane detections, end to end with the detector on a
//! simulated session (seed not used during development): the beam's standard deviation is
//! estimated within 40 % of the simulator's, the probe-init/T registration RMS drops by at
//! least a fifth, and the calibration is at least as good against the truth (T-plane field of
//! view error, system error) as without the correction, within stated margins; a given sigma is
//! applied as given; the true labels (axis crossings, nothing to correct) are left alone by the
//! estimate.

use truscal_geometry::Plane;
use truscal_pipeline::calibrate::{calibrate, CalibrateOptions, CalibrationRun};
use truscal_pipeline::detection::{detect_jobs, session_jobs, DetectOptions, NoProgress};
use truscal_pipeline::elevation::ElevationBeam;
use truscal_pipeline::run::plane_sizes;
use truscal_pipeline::session::load_session;
use truscal_pipeline::tracks::Tracks;
use truscal_pipeline::truth::{compare, load_truth};
use truscal_sim::SimOptions;

#[test]
fn estimated_beam_lowers_the_t_registration_residual_and_keeps_the_accuracy() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sim = SimOptions {
        seed: 303,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
    let session = load_session(tmp.path()).expect("load");
    let jobs = session_jobs(&session, None);
    let (tracks, _, _) = detect_jobs(&jobs, &DetectOptions::for_session(&session.config), &NoProgress);
    let truth = load_truth(&tmp.path().join("truth.json")).expect("truth");
    let sizes = plane_sizes(&session);
    let run_on = |tracks: &Tracks, elevation: ElevationBeam| -> CalibrationRun {
        let opts = CalibrateOptions {
            elevation,
            cross_validate: false,
            ..CalibrateOptions::default()
        };
        calibrate(&session, tracks, &opts).expect("calibrate")
    };
    let run_with = |elevation: ElevationBeam| run_on(&tracks, elevation);
    let (on, off) = (run_with(ElevationBeam::Estimate), run_with(ElevationBeam::Off));
    assert!(off.elevation.is_none());
    let e = on.elevation.as_ref().expect("the correction ran");
    let true_sigma = sim.render.elevation_sigma_mm;
    assert!(e.estimated && e.applied, "{e:?}");
    assert!(
        (e.sigma_mm - true_sigma).abs() <= 0.4 * true_sigma,
        "sigma {:.3} mm, simulated {true_sigma} mm",
        e.sigma_mm
    );
    let [before, after] = e.fixed_set_rms_mm;
    assert!(
        after <= 0.8 * before,
        "probe-init/T RMS {before:.3} -> {after:.3} mm"
    );
    assert!(
        e.f_statistic >= 15.0 && e.points > 0 && e.max_shift_px < 10.0,
        "{e:?}"
    );
    let rms = |r: &CalibrationRun| {
        r.stages
            .iter()
            .find(|s| s.name == "probe-init/T")
            .map(|s| s.rms_mm)
            .expect("probe-init/T")
    };
    assert!(
        rms(&on) < 0.9 * rms(&off),
        "the stage ran on the corrected tracks: {:.3} vs {:.3} mm",
        rms(&on),
        rms(&off)
    );
    let (t_on, t_off) = (
        compare(&on.calibration, &truth, &sizes),
        compare(&off.calibration, &truth, &sizes),
    );
    let fov = |t: &truscal_pipeline::truth::TruthComparison| t.planes[&Plane::T].fov_mean_mm;
    assert!(
        fov(&t_on) <= fov(&t_off) + 0.01,
        "T FOV {:.3} vs {:.3} mm",
        fov(&t_on),
        fov(&t_off)
    );
    let (mae_on, mae_off) = (on.overall_validation().mae_mm, off.overall_validation().mae_mm);
    assert!(
        mae_on <= mae_off + 0.005,
        "system MAE {mae_on:.3} vs {mae_off:.3} mm"
    );
    // a given sigma is used as given
    let given = run_with(ElevationBeam::SigmaMm(true_sigma));
    let g = given.elevation.as_ref().expect("the correction ran");
    assert!(g.applied && !g.estimated && g.sigma_mm == true_sigma, "{g:?}");
    assert!(rms(&given) < rms(&off));
    // true labels are axis crossings: the estimate finds nothing to correct
    let (labels, _) = Tracks::from_session_labels(&session);
    let l = run_on(&labels, ElevationBeam::Estimate);
    let le = l.elevation.as_ref().expect("the estimate ran");
    assert!(!le.applied && le.sigma_mm < 0.3, "{le:?}");
    eprintln!(
        "sigma {:.3} mm (simulated {true_sigma}); probe-init/T RMS {before:.3} -> {after:.3} mm; T FOV mean {:.3} -> {:.3} mm; system MAE {mae_off:.3} -> {mae_on:.3} mm",
        e.sigma_mm,
        fov(&t_off),
        fov(&t_on)
    );
}
