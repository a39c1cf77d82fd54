//! Options of a simulated session: sizes, spacings, noise, stage sizes, hard cases.
//!
//! Every struct has a documented [`Default`] with realistic values; change fields with
//! struct update syntax, e.g. `SimOptions { seed: 7, ..SimOptions::default() }`.

use serde::{Deserialize, Serialize};

use crate::appearance::AppearanceMode;
use crate::render::RenderOptions;

/// The sagittal plane's linear array image (S): rectangular, beams down the columns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinearPlane {
    /// Image width in pixels (columns, `u`, along the probe shaft). Default 800.
    pub width_px: u32,
    /// Image height in pixels (rows, `v`, depth). Default 600.
    pub height_px: u32,
    /// `[sx, sy]` in mm per pixel. Default `[0.10, 0.10]`.
    pub spacing_mm: [f64; 2],
}

impl Default for LinearPlane {
    fn default() -> Self {
        Self {
            width_px: 800,
            height_px: 600,
            spacing_mm: [0.10, 0.10],
        }
    }
}

/// The transverse plane's convex array image (T): a fan of radial beams from the apex.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConvexPlane {
    /// Image width in pixels. Default 640.
    pub width_px: u32,
    /// Image height in pixels. Default 480.
    pub height_px: u32,
    /// `[sx, sy]` in mm per pixel. Default `[0.12, 0.12]`.
    pub spacing_mm: [f64; 2],
    /// Fan apex (centre of the array's curvature) in pixels `(u, v)`; may lie above the
    /// image (negative `v`). Default `[320, -80]`.
    pub apex_px: [f64; 2],
    /// Array radius of curvature in mm: beams start this far from the apex. Default 10.
    pub radius_mm: f64,
    /// Half-angle of the fan in degrees, measured from the `+v` axis. Default 65.
    pub half_angle_deg: f64,
}

impl Default for ConvexPlane {
    fn default() -> Self {
        Self {
            width_px: 640,
            height_px: 480,
            spacing_mm: [0.12, 0.12],
            apex_px: [320.0, -80.0],
            radius_mm: 10.0,
            half_angle_deg: 65.0,
        }
    }
}

/// Noise added to the *recorded* poses and motor values (images and labels use the truth).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseOptions {
    /// Standard deviation per axis of recorded flange translations, mm. Default 0.05.
    pub pose_translation_mm: f64,
    /// Standard deviation per axis of recorded flange rotations (small-angle), degrees. Default 0.01.
    pub pose_rotation_deg: f64,
    /// Standard deviation of recorded `needle_mm` / `probe_mm`, mm. Default 0.01.
    pub motor_mm: f64,
    /// Standard deviation of recorded `probe_deg`, degrees. Default 0.01.
    pub motor_deg: f64,
}

impl Default for NoiseOptions {
    fn default() -> Self {
        Self {
            pose_translation_mm: 0.05,
            pose_rotation_deg: 0.01,
            motor_mm: 0.01,
            motor_deg: 0.01,
        }
    }
}

impl NoiseOptions {
    /// No noise at all (recorded values equal the truth).
    pub fn none() -> Self {
        Self {
            pose_translation_mm: 0.0,
            pose_rotation_deg: 0.0,
            motor_mm: 0.0,
            motor_deg: 0.0,
        }
    }
}

/// How far the true mechanism deviates from its nominal design (seeded).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PerturbationOptions {
    /// Largest axis misalignment (rotation of image planes, `v_p`, `n`, `v_n`), degrees. Default 1.
    pub angle_deg: f64,
    /// Largest offset per axis of the image origins and of `c0`, mm. Default 1.5.
    pub offset_mm: f64,
}

impl Default for PerturbationOptions {
    fn default() -> Self {
        Self {
            angle_deg: 1.0,
            offset_mm: 1.5,
        }
    }
}

/// A motor sweep `start, start + step, ..., end` (inclusive, in mm or degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// First value.
    pub start: f64,
    /// Last value (included when it lies on the grid).
    pub end: f64,
    /// Step, positive.
    pub step: f64,
}

impl Sweep {
    /// The values of the sweep (empty when the step is not positive or the range is reversed).
    pub fn values(&self) -> Vec<f64> {
        let valid =
            self.step > 0.0 && self.end >= self.start && self.start.is_finite() && self.end.is_finite();
        if !valid {
            return Vec::new();
        }
        let n = ((self.end - self.start) / self.step + 1e-9).floor() as usize;
        (0..=n).map(|i| self.start + i as f64 * self.step).collect()
    }
}

/// Sizes of the stages (procedures and validation sweeps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StageOptions {
    /// Right-arm poses of the pivot stage. Default 30.
    pub pivot_poses: usize,
    /// Largest rotation of the pivot poses from their mean attitude, degrees. Default 30.
    pub pivot_spread_deg: f64,
    /// probe-init states with the tip in the S plane (S frames). Default 30.
    pub probe_init_s: usize,
    /// probe-init states with the tip in the T plane (T frames). Default 30.
    pub probe_init_t: usize,
    /// Largest left-arm attitude change between probe-init states, degrees. Default 20.
    pub probe_init_spread_deg: f64,
    /// Needle translation sweep `d_n`, mm. Default 0..55 step 5.
    pub needle_sweep_mm: Sweep,
    /// Probe translation sweep `d_p`, mm. Default 0..65 step 5.
    pub probe_sweep_mm: Sweep,
    /// Probe rotation sweep `theta`, degrees. Default -48..48 step 3.
    pub rotation_sweep_deg: Sweep,
    /// Distance of the tip from the shaft axis in probe-rotation, mm (a few mm are added at random). Default 25.
    pub rotation_radius_mm: f64,
    /// Write the validation stages. Default true.
    pub validation: bool,
    /// Mixed states of `validation/combined`. Default 16.
    pub combined_states: usize,
    /// Time between recorded states (`time_s` column), s. Default 0.5.
    pub frame_interval_s: f64,
}

impl Default for StageOptions {
    fn default() -> Self {
        Self {
            pivot_poses: 30,
            pivot_spread_deg: 30.0,
            probe_init_s: 30,
            probe_init_t: 30,
            probe_init_spread_deg: 20.0,
            needle_sweep_mm: Sweep {
                start: 0.0,
                end: 55.0,
                step: 5.0,
            },
            probe_sweep_mm: Sweep {
                start: 0.0,
                end: 65.0,
                step: 5.0,
            },
            rotation_sweep_deg: Sweep {
                start: -48.0,
                end: 48.0,
                step: 3.0,
            },
            rotation_radius_mm: 25.0,
            validation: true,
            combined_states: 16,
            frame_interval_s: 0.5,
        }
    }
}

impl StageOptions {
    /// The default stages at about `scale` times their frames (0.05-1): fewer probe-init
    /// poses and validation states, sweeps over the same range in longer steps; the pivot
    /// stage (no frames) is kept. For quick sessions in tests and benchmarks.
    pub fn scaled(scale: f64) -> Self {
        let d = Self::default();
        let f = if scale.is_finite() {
            scale.clamp(0.05, 1.0)
        } else {
            1.0
        };
        let n = |x: usize| ((x as f64 * f).round() as usize).max(6);
        let sweep = |s: Sweep| Sweep {
            step: s.step / f,
            ..s
        };
        Self {
            probe_init_s: n(d.probe_init_s),
            probe_init_t: n(d.probe_init_t),
            needle_sweep_mm: sweep(d.needle_sweep_mm),
            probe_sweep_mm: sweep(d.probe_sweep_mm),
            rotation_sweep_deg: sweep(d.rotation_sweep_deg),
            combined_states: n(d.combined_states),
            ..d
        }
    }
}

/// Hard cases, each applied to a random fraction of the image frames (seeded).
///
/// Default: all fractions 0 (a clean session). Frames with hard cases are flagged in
/// `truth/<stage>/poses.csv` (`hard` column).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HardCaseOptions {
    /// Fraction of frames rendered without the needle (labels empty). Default 0.
    pub no_needle: f64,
    /// Fraction of frames with bright decoys: calcifications (bright spots with shadows)
    /// and a second straight reflector. Default 0.
    pub decoys: f64,
    /// Fraction of frames with a weak needle echo (see `low_contrast_db`). Default 0.
    pub low_contrast: f64,
    /// Fraction of frames with bright, heavy speckle (see `heavy_speckle_db`). Default 0.
    pub heavy_speckle: f64,
    /// Fraction of frames whose needle is shifted out of the imaged plane by up to
    /// `out_of_plane_mm` (the true pose moves; labels follow the truth). Default 0.
    pub out_of_plane: f64,
    /// Largest elevation shift of an out-of-plane frame, mm. Default 1.5.
    pub out_of_plane_mm: f64,
    /// Needle echo reduction of a low-contrast frame, dB. Default 16.
    pub low_contrast_db: f64,
    /// Tissue brightness increase of a heavy-speckle frame, dB. Default 9.
    pub heavy_speckle_db: f64,
}

impl Default for HardCaseOptions {
    fn default() -> Self {
        Self {
            no_needle: 0.0,
            decoys: 0.0,
            low_contrast: 0.0,
            heavy_speckle: 0.0,
            out_of_plane: 0.0,
            out_of_plane_mm: 1.5,
            low_contrast_db: 16.0,
            heavy_speckle_db: 9.0,
        }
    }
}

impl HardCaseOptions {
    /// A mix of every hard case, each on about `fraction` of the frames.
    pub fn mixed(fraction: f64) -> Self {
        Self {
            no_needle: fraction,
            decoys: fraction,
            low_contrast: fraction,
            heavy_speckle: fraction,
            out_of_plane: fraction,
            ..Self::default()
        }
    }
}

/// Everything [`crate::simulate_session`] needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimOptions {
    /// Seed of the truth, the poses, the noise and every frame. Default 1.
    pub seed: u64,
    /// S plane (linear array). Default 800x600 px at 0.10 mm/px.
    pub s_plane: LinearPlane,
    /// T plane (convex array). Default 640x480 px at 0.12 mm/px, apex (320, -80), 65 deg half-angle.
    pub t_plane: ConvexPlane,
    /// Needle outer diameter, mm. Default 1.27 (18 G).
    pub needle_diameter_mm: f64,
    /// Noise of the recorded poses and motors.
    pub noise: NoiseOptions,
    /// Deviation of the true mechanism from nominal.
    pub perturbation: PerturbationOptions,
    /// Stage sizes.
    pub stages: StageOptions,
    /// Hard cases (default none).
    pub hard: HardCaseOptions,
    /// B-mode rendering parameters.
    pub render: RenderOptions,
    /// Also record T frames during probe-translation; the needle then points the other
    /// way (toward `-z_L`) so that its shaft crosses the T plane. Default false.
    pub t_frames_in_translation: bool,
    /// Write PNG frames (false: poses and labels only, for fast tests). Default true.
    pub write_images: bool,
    /// How the frames look: [`AppearanceMode::Clean`] (default) or a look drawn per session
    /// from the seed ([`AppearanceMode::Random`], see [`crate::appearance`]).
    #[serde(default, skip_serializing_if = "AppearanceMode::is_clean")]
    pub appearance: AppearanceMode,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            seed: 1,
            s_plane: LinearPlane::default(),
            t_plane: ConvexPlane::default(),
            needle_diameter_mm: 1.27,
            noise: NoiseOptions::default(),
            perturbation: PerturbationOptions::default(),
            stages: StageOptions::default(),
            hard: HardCaseOptions::default(),
            render: RenderOptions::default(),
            t_frames_in_translation: false,
            write_images: true,
            appearance: AppearanceMode::Clean,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_values_are_inclusive() {
        let s = Sweep {
            start: -48.0,
            end: 48.0,
            step: 3.0,
        };
        let v = s.values();
        assert_eq!(v.len(), 33);
        assert!((v[32] - 48.0).abs() < 1e-12);
        let bad = Sweep {
            start: 0.0,
            end: 1.0,
            step: 0.0,
        };
        assert!(bad.values().is_empty());
    }
}
