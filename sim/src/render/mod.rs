//! B-mode rendering of single S (linear) and T (convex) frames.
//!
//! Pipeline per frame, in beam space (lateral beam index, range sample): tissue
//! scatterers (complex Gaussian, scaled by the echogenicity map and by the acoustic
//! shadows of strong reflectors), plus coherent specular echoes (needle wall with
//! reverberations, decoys); convolution with a separable point-spread function
//! (Gaussian-modulated axially, Gaussian laterally); envelope; depth attenuation minus
//! time-gain compensation plus electronic noise; log compression to 8 bit. S beams run
//! down the columns; T is rendered in polar `(beam angle, range)` and scan-converted.
//!
//! Every frame is a pure function of its inputs and a `u64` seed.

mod clutter;
mod compress;
mod decoys;
mod grid;
mod needle;
mod scan;
mod speckle;
mod tissue;

use image::GrayImage;
use nalgebra::{Point3, Unit, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::labels::{s_axis_label, t_axis_label};
use crate::options::{ConvexPlane, LinearPlane};
pub use decoys::Decoy;
pub use tissue::{Ellipse, TissueMap};

/// Shape of the elevation beam's sensitivity across the image plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum ElevationProfile {
    /// Gaussian of standard deviation [`RenderOptions::elevation_sigma_mm`] (the default).
    #[default]
    Gaussian,
    /// `sinc^2`, the focal profile of an unapodised aperture, with the full width at half
    /// maximum of that Gaussian (2.355 sigma): first zeros at +-2.66 sigma, first side lobes
    /// (-13.3 dB) at +-3.8 sigma. A beam the Gaussian model of the calibration's
    /// elevation correction does not describe.
    SincSquared,
}

impl ElevationProfile {
    fn is_gaussian(&self) -> bool {
        *self == ElevationProfile::Gaussian
    }
}

/// `sinc^2(x)` (with `sinc(x) = sin(pi x) / (pi x)`) at `x = 0.4429` is one half: the width
/// scale of [`ElevationProfile::SincSquared`] is `FWHM / (2 * 0.4429)`.
const SINC2_HALF_MAX_X: f64 = 0.442_946_470_689_452_3;

/// Physical and display parameters of the B-mode renderer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderOptions {
    /// Axial PSF: standard deviation of the Gaussian envelope, mm. Default 0.15.
    pub axial_sigma_mm: f64,
    /// Lateral PSF standard deviation at the focus, mm. Default 0.40.
    pub lateral_sigma_mm: f64,
    /// Convex array: depth (from the array surface) where the lateral PSF equals
    /// `lateral_sigma_mm`; the beam widens in proportion to range. Default 30.
    pub focus_depth_mm: f64,
    /// Centre wavelength of the pulse, mm (modulation of the axial PSF). Default 0.24.
    pub wavelength_mm: f64,
    /// Elevation beam profile: standard deviation of the Gaussian sensitivity across the plane, mm. Default 1.0.
    pub elevation_sigma_mm: f64,
    /// Shape of the elevation beam (its width set by `elevation_sigma_mm`). Default Gaussian
    /// (left out of serialised options when Gaussian).
    #[serde(default, skip_serializing_if = "ElevationProfile::is_gaussian")]
    pub elevation_profile: ElevationProfile,
    /// Round-trip attenuation, dB per mm of depth. Default 0.65 (0.5 dB/cm/MHz at 6.5 MHz).
    pub attenuation_db_per_mm: f64,
    /// Time-gain compensation, dB per mm of depth (slightly under the attenuation). Default 0.60.
    pub tgc_db_per_mm: f64,
    /// Electronic noise before TGC, dB relative to the tissue level. Default -52.
    pub noise_floor_db: f64,
    /// Displayed dynamic range of the log compression, dB. Default 60.
    pub dynamic_range_db: f64,
    /// Gray level of the RMS tissue speckle amplitude (echogenicity 1). Default 75.
    pub tissue_gray: f64,
    /// Tissue brightness, dB (negative infinity: water, no tissue). Default 0.
    pub tissue_gain_db: f64,
    /// Echo of the needle wall facing the transducer, dB over tissue, for a beam
    /// perpendicular to the needle. Default 30.
    pub needle_echo_db: f64,
    /// Specular falloff: the wall echo scales with `sin(beam, needle)^specular_exponent`. Default 4.
    pub specular_exponent: f64,
    /// Reverberation lines below the needle wall echo (spaced one diameter). Default 4.
    pub reverb_count: u32,
    /// Loss of each reverberation relative to the previous line, dB. Default 7.
    pub reverb_decay_db: f64,
    /// Ring-down (comet tail) behind the needle wall: level of the continuum just below the
    /// wall echo, dB relative to the wall echo. Default -20.
    pub ring_down_db: f64,
    /// Decay length of the ring-down along the beam, mm (amplitude falls by 1/e). Default 2.0.
    pub ring_down_mm: f64,
    /// Fraction of the tissue echo removed in the needle's acoustic shadow. Default 0.8.
    pub shadow_strength: f64,
    /// Elevation sensitivity below which a tip (T: cross-section) counts as not visible
    /// and its label is left empty. Default 0.1.
    pub visibility_threshold: f64,
    /// Spacing of the reverberation lines along the beam, in needle diameters (sound
    /// bouncing across the lumen; an 18 G needle's inner diameter is 0.66 of its outer).
    /// Default 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub reverb_spacing_diameters: f64,
    /// The echo of the needle's far (back) wall, behind the near-wall echo; `None`: not
    /// seen. Default `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub far_wall: Option<FarWall>,
    /// Bevel: over this length behind the tip (mm, along the axis) the needle's echoes and
    /// its shadow fall linearly to zero at the tip (less metal in the beam toward the bevel's
    /// point). The label stays at the true tip. Default 0 (a blunt echo up to the tip).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub tip_falloff_mm: f64,
    /// Whether the needle rings down (the comet tail of `ring_down_db`, `ring_down_mm`).
    /// Default true.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub comet_tail: bool,
    /// Speckle grain: fraction of beam-space samples (axial step x beam spacing) holding a
    /// scatterer, at the same mean power. 1: fully developed speckle (many scatterers per
    /// resolution cell, Rayleigh statistics); below about 0.1 the speckle turns sparse and
    /// grainy (few scatterers per cell, heavier tails). Default 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub scatterer_fraction: f64,
}

/// The echo of the needle's far wall (the back of the lumen).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FarWall {
    /// Level relative to the near-wall echo at the same axis point, dB (negative: weaker).
    pub level_db: f64,
    /// Distance behind the near-wall echo along the beam, in needle diameters.
    pub offset_diameters: f64,
}

fn one() -> f64 {
    1.0
}

fn yes() -> bool {
    true
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_true(x: &bool) -> bool {
    *x
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            axial_sigma_mm: 0.15,
            lateral_sigma_mm: 0.40,
            focus_depth_mm: 30.0,
            wavelength_mm: 0.24,
            elevation_sigma_mm: 1.0,
            elevation_profile: ElevationProfile::Gaussian,
            attenuation_db_per_mm: 0.65,
            tgc_db_per_mm: 0.60,
            noise_floor_db: -52.0,
            dynamic_range_db: 60.0,
            tissue_gray: 75.0,
            tissue_gain_db: 0.0,
            needle_echo_db: 30.0,
            specular_exponent: 4.0,
            reverb_count: 4,
            reverb_decay_db: 7.0,
            ring_down_db: -20.0,
            ring_down_mm: 2.0,
            shadow_strength: 0.8,
            visibility_threshold: 0.1,
            reverb_spacing_diameters: 1.0,
            far_wall: None,
            tip_falloff_mm: 0.0,
            comet_tail: true,
            scatterer_fraction: 1.0,
        }
    }
}

impl RenderOptions {
    /// Relative elevation sensitivity at `elevation_mm` off the plane (1 in plane).
    pub fn elevation_weight(&self, elevation_mm: f64) -> f64 {
        let s = self.elevation_sigma_mm.max(1e-6);
        match self.elevation_profile {
            ElevationProfile::Gaussian => (-0.5 * (elevation_mm / s).powi(2)).exp(),
            ElevationProfile::SincSquared => {
                let x = std::f64::consts::PI * elevation_mm / self.sinc2_scale_mm();
                if x.abs() < 1e-9 {
                    1.0
                } else {
                    (x.sin() / x).powi(2)
                }
            }
        }
    }

    /// Elevation (mm, either side) beyond which the beam's sensitivity is neglected: 4 sigma
    /// (Gaussian), the third zero (`sinc^2`, two side lobes included).
    pub fn elevation_extent_mm(&self) -> f64 {
        match self.elevation_profile {
            ElevationProfile::Gaussian => 4.0 * self.elevation_sigma_mm,
            ElevationProfile::SincSquared => 3.0 * self.sinc2_scale_mm(),
        }
    }

    /// The first zero of the `sinc^2` profile, mm.
    fn sinc2_scale_mm(&self) -> f64 {
        let fwhm = 2.0 * (2.0 * std::f64::consts::LN_2).sqrt() * self.elevation_sigma_mm.max(1e-6);
        fwhm / (2.0 * SINC2_HALF_MAX_X)
    }
}

/// The needle as seen by one image plane, in that plane's metric frame
/// (`x = u * sx`, `y = v * sy`, `z` = elevation, mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneNeedle {
    /// The tip on the needle axis, mm, plane frame.
    pub tip_mm: Point3<f64>,
    /// Unit direction the tip advances (from the shaft toward the tip), plane frame.
    pub direction: Unit<Vector3<f64>>,
    /// Outer diameter, mm.
    pub diameter_mm: f64,
}

impl PlaneNeedle {
    /// A needle from its tip pixel `(u, v)`, the tip's elevation off the plane (mm) and a
    /// direction in the plane frame (normalised here; a zero vector becomes `+x`).
    pub fn from_pixel(
        tip_px: [f64; 2],
        elevation_mm: f64,
        direction: Vector3<f64>,
        spacing_mm: [f64; 2],
        diameter_mm: f64,
    ) -> Self {
        Self {
            tip_mm: Point3::new(tip_px[0] * spacing_mm[0], tip_px[1] * spacing_mm[1], elevation_mm),
            direction: Unit::try_new(direction, 1e-12).unwrap_or(Vector3::x_axis()),
            diameter_mm,
        }
    }

    /// The axis point `s` mm behind the tip (plane frame).
    pub fn axis_point(&self, s_mm: f64) -> Point3<f64> {
        self.tip_mm - self.direction.into_inner() * s_mm
    }
}

/// What one frame shows.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSpec {
    /// The needle, or `None` for a frame without it.
    pub needle: Option<PlaneNeedle>,
    /// Bright decoys (calcifications, straight reflectors).
    pub decoys: Vec<Decoy>,
    /// Tissue echogenicity regions in the plane frame.
    pub tissue: TissueMap,
    /// Needle echo change, dB (negative for low contrast).
    pub needle_gain_db: f64,
    /// Tissue brightness change, dB (positive for heavy speckle).
    pub tissue_gain_db: f64,
}

impl FrameSpec {
    /// A frame with just the needle over uniform tissue.
    pub fn with_needle(needle: Option<PlaneNeedle>) -> Self {
        Self {
            needle,
            decoys: Vec::new(),
            tissue: TissueMap::uniform(1.0),
            needle_gain_db: 0.0,
            tissue_gain_db: 0.0,
        }
    }
}

/// A rendered frame and the true needle-axis pixel (the label; `None`: not visible).
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    /// 8-bit grayscale B-mode image.
    pub image: GrayImage,
    /// The label: S the tip, T where the axis crosses the plane, pixels `(u, v)`.
    pub axis_px: Option<[f64; 2]>,
}

fn render_in_grid(
    grid: &grid::BeamGrid,
    opts: &RenderOptions,
    spec: &FrameSpec,
    spacing_mm: [f64; 2],
    seed: u64,
) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let kernels = speckle::Kernels::new(grid, opts);
    let reference = kernels.tissue_rms();
    let mut field = speckle::Field::zeros(grid.n_lat, grid.n_ax);
    let mut transmission = vec![1.0f32; grid.n_lat * grid.n_ax];
    let mut specular = speckle::Field::zeros(grid.n_lat, grid.n_ax);
    let levels = needle::Levels {
        reference,
        lateral_sum: kernels.lateral_sum(),
        axial_sum: kernels.axial_sum(),
        step_mm: 0.25 * spacing_mm[0].min(spacing_mm[1]),
    };
    if let Some(n) = &spec.needle {
        needle::render_needle(
            &mut specular,
            &mut transmission,
            grid,
            opts,
            n,
            &levels,
            spec.needle_gain_db,
        );
    }
    for d in &spec.decoys {
        decoys::render_decoy(&mut specular, &mut transmission, grid, opts, d, &levels, &mut rng);
    }
    let tissue_gain = 10f64.powf((opts.tissue_gain_db + spec.tissue_gain_db) / 20.0);
    speckle::fill_tissue(
        &mut field,
        &transmission,
        grid,
        &spec.tissue,
        tissue_gain,
        opts.scatterer_fraction,
        &mut rng,
    );
    field.add(&specular);
    let field = kernels.convolve(&field);
    compress::to_gray(&field, grid, opts, reference, &mut rng)
}

/// Renders an S (linear array) frame: beams down the columns, pixel (0, 0) at the probe surface.
pub fn render_s_frame(
    plane: &LinearPlane,
    opts: &RenderOptions,
    spec: &FrameSpec,
    seed: u64,
) -> RenderedFrame {
    let grid = grid::BeamGrid::linear(plane).with_lateral_sigma(opts);
    let gray = render_in_grid(&grid, opts, spec, plane.spacing_mm, seed);
    let image = scan::linear_image(&gray, plane);
    let axis_px = spec.needle.as_ref().and_then(|n| s_axis_label(plane, opts, n));
    RenderedFrame { image, axis_px }
}

/// Renders a T (convex array) frame: polar rendering scan-converted to the fan, black outside.
pub fn render_t_frame(
    plane: &ConvexPlane,
    opts: &RenderOptions,
    spec: &FrameSpec,
    seed: u64,
) -> RenderedFrame {
    let grid = grid::BeamGrid::convex(plane, opts).with_lateral_sigma(opts);
    let gray = render_in_grid(&grid, opts, spec, plane.spacing_mm, seed);
    let image = scan::convex_image(&gray, &grid, plane);
    let axis_px = spec.needle.as_ref().and_then(|n| t_axis_label(plane, opts, n));
    RenderedFrame { image, axis_px }
}
