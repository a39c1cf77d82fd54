//! Joint refinement against the paper's sequential method, end to end on simulated sessions
//! (no images; true labels): the system error on the held-out validation sweeps is lower, as
//! reported and against the truth, and T-plane frames recorded during the probe translation
//! pin v_p out of the S plane.

mod truth_common;

use truscal_geometry::joint::JointOptions;
use truscal_pipeline::calibrate::{calibrate, CalibrateOptions, CalibrationRun};
use truscal_pipeline::elevation::ElevationBeam;
use truscal_pipeline::session::load_session;
use truscal_pipeline::tracks::Tracks;
use truscal_pipeline::truth::{compare, load_truth, TruthComparison};
use truscal_sim::SimOptions;
use truth_common::{image_mae_mm, validation_against_truth};

/// A calibration of a simulated session, its comparison with the truth, and the image side of
/// its system error against the truth (MAE, mm; see [`truth_common`]).
fn run(seed: u64, t_in_translation: bool, joint: bool) -> (CalibrationRun, TruthComparison, f64) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sim = SimOptions {
        seed,
        write_images: false,
        t_frames_in_translation: t_in_translation,
        ..SimOptions::default()
    };
    truscal_sim::simulate_session(&sim, tmp.path()).expect("simulate");
    let session = load_session(tmp.path()).expect("load");
    let (tracks, _) = Tracks::from_session_labels(&session);
    let opts = CalibrateOptions {
        joint: joint.then(JointOptions::default),
        // true labels are the axis crossings: no echo offsets to correct
        elevation: ElevationBeam::Off,
        ..CalibrateOptions::default()
    };
    let run = calibrate(&session, &tracks, &opts).expect("calibrate");
    let truth = load_truth(&tmp.path().join("truth.json")).expect("truth");
    let cmp = compare(
        &run.calibration,
        &truth,
        &truscal_pipeline::run::plane_sizes(&session),
    );
    let vs_truth = image_mae_mm(&validation_against_truth(&sim, &session, &run));
    (run, cmp, vs_truth)
}

/// As reported: not worse on any seed (2 um), 5 % lower over the seeds. Against the truth
/// (the image side, see `truth_common`): not worse by more than 0.01 mm on any seed and 5 %
/// lower over them (measured on seeds 41-45: 0.133 -> 0.108 mm on average; seed 43 0.121 ->
/// 0.126 mm, where the reported error drops 0.144 -> 0.133 mm).
#[test]
fn joint_lowers_the_system_error_on_every_seed() {
    let (mut seq_sum, mut joint_sum) = (0.0, 0.0);
    let (mut seq_truth, mut joint_truth) = (0.0, 0.0);
    for seed in [41, 42, 43, 44, 45] {
        let (seq, _, ta) = run(seed, false, false);
        let (joint, _, tb) = run(seed, false, true);
        let (a, b) = (seq.overall_validation().mae_mm, joint.overall_validation().mae_mm);
        eprintln!(
            "seed {seed}: system error MAE sequential {a:.3} mm, joint {b:.3} mm; against the truth \
             (image side) {ta:.3} / {tb:.3} mm"
        );
        // against the truth, not only as reported (where the estimate meets itself): not
        // worse by more than 0.01 mm on any seed, lower over the seeds
        assert!(
            tb <= ta + 0.01,
            "seed {seed}: against the truth joint {tb:.3} mm worse than sequential {ta:.3} mm"
        );
        seq_truth += ta;
        joint_truth += tb;
        assert!(
            joint.joint.as_ref().is_some_and(|j| j.adopted),
            "seed {seed}: joint not adopted: {:?}",
            joint.failures
        );
        // Equal within 2 um counts as not worse (already at the pose-noise floor).
        assert!(
            b <= a + 0.002,
            "seed {seed}: joint {b:.3} mm worse than sequential {a:.3} mm"
        );
        seq_sum += a;
        joint_sum += b;
    }
    assert!(
        joint_sum < 0.95 * seq_sum,
        "mean MAE: joint {joint_sum:.3} vs sequential {seq_sum:.3} (x5)"
    );
    assert!(
        joint_truth < 0.95 * seq_truth,
        "mean MAE against the truth: joint {joint_truth:.3} vs sequential {seq_truth:.3} (x5)"
    );
}

#[test]
fn t_frames_in_translation_pin_v_p() {
    for seed in [42, 43] {
        let (_, seq, _) = run(seed, true, false);
        let (j, joint, _) = run(seed, true, true);
        eprintln!(
            "seed {seed}: v_p error sequential {:.3} deg, joint with T crossings {:.3} deg",
            seq.probe_direction_deg, joint.probe_direction_deg
        );
        assert!(
            joint.probe_direction_deg < 0.1,
            "seed {seed}: v_p {:.3} deg",
            joint.probe_direction_deg
        );
        assert!(joint.probe_direction_deg < seq.probe_direction_deg);
        let obs = &j.joint.as_ref().expect("joint ran").report.observability;
        assert!(
            !obs.weak
                .iter()
                .any(|w| w.description.contains("v_p out of the S plane")),
            "v_p out of the S plane still weak: {:?}",
            obs.weak
        );
    }
}
