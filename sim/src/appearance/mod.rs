//! Randomised appearance: per session, every factor of how the frames look is drawn from a
//! wide, physically motivated range, so that detection can be measured on images that look
//! like neither simulator (`truscal simulate --appearance random`).
//!
//! What is drawn (ranges in [`ranges`], each with its physical meaning):
//! - per plane (S and T apart: a biplane probe's two arrays differ in frequency, aperture and
//!   focus), the B-mode renderer's [`RenderOptions`]: needle echo, reverberations (count,
//!   decay, spacing), acoustic shadow, far-wall echo, comet tail, specular directivity, pulse
//!   wavelength and axial / lateral PSF widths, focus, elevation beam, speckle grain, display
//!   dynamic range and gain, attenuation and its time-gain compensation, electronic noise
//!   (as a signal-to-noise ratio at the image's bottom);
//! - per session: the needle's bevel (tip fall-off, the same needle in both planes), the T
//!   fan's geometry (apex, array radius, half-angle) and whether `session.toml` gives the
//!   apex, whether the S image is embedded in a larger black frame (a screen capture) and
//!   where, and the rates of tissue clutter;
//! - tissue clutter fixed in the robot base (it moves in the image as the probe moves, as
//!   tissue does): curved specular boundaries (spherical caps) at 0.2-0.6 of the needle's echo,
//!   some through the needle's path, anechoic cysts with posterior enhancement on and near the
//!   path, calcifications with and without shadows, and weak compact spots 1.5-3 times the local
//!   speckle's 99th percentile (see [`world`]);
//! - needle-free frames carry, on top, specular segments and compact echoes as strong as the
//!   needle's.
//!
//! Everything drawn is written to the session's `appearance.json` ([`Appearance`]).

pub(crate) mod cut;
pub mod screen;
pub mod world;

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use truscal_geometry::Plane;

use crate::options::{ConvexPlane, SimOptions};
use crate::render::{FarWall, RenderOptions};
use crate::scene::derive_seed;
pub use screen::ScreenFrame;
pub use world::WorldClutter;

/// How a session's frames look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AppearanceMode {
    /// The fixed look of [`RenderOptions::default`] (and the fixed T fan): byte-identical to
    /// sessions simulated before appearance randomisation existed.
    #[default]
    Clean,
    /// Every factor drawn per session from [`ranges`].
    Random,
}

impl AppearanceMode {
    /// Whether this is [`AppearanceMode::Clean`].
    pub fn is_clean(&self) -> bool {
        *self == AppearanceMode::Clean
    }
}

impl fmt::Display for AppearanceMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            AppearanceMode::Clean => "clean",
            AppearanceMode::Random => "random",
        })
    }
}

impl FromStr for AppearanceMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "clean" => Ok(AppearanceMode::Clean),
            "random" => Ok(AppearanceMode::Random),
            other => Err(format!("{other:?}: expected clean or random")),
        }
    }
}

/// The ranges the random appearance draws from: `(low, high)`, uniform unless said otherwise.
pub mod ranges {
    /// Needle wall echo over background tissue (echogenicity 1) for a beam perpendicular to
    /// the needle, dB. A smooth steel tube gives up to about 25 dB; a steep insertion, a thin
    /// needle or a high-frequency array far less.
    pub const NEEDLE_ECHO_DB: (f64, f64) = (6.0, 25.0);
    /// Reverberation lines behind the wall echo (sound bouncing across the lumen), count.
    pub const REVERB_COUNT: (u32, u32) = (0, 4);
    /// Loss of each reverberation line relative to the previous one, dB.
    pub const REVERB_DECAY_DB: (f64, f64) = (3.0, 12.0);
    /// Spacing of the reverberation lines, needle diameters (the lumen's apparent depth).
    pub const REVERB_SPACING_DIAMETERS: (f64, f64) = (0.6, 1.0);
    /// Fraction of the tissue echo removed in the needle's acoustic shadow (under the shaft
    /// in S, behind the cross-section in T).
    pub const SHADOW: (f64, f64) = (0.0, 0.8);
    /// Probability that the far (back) wall of the needle echoes.
    pub const FAR_WALL_PROBABILITY: f64 = 0.5;
    /// Far-wall echo relative to the near wall, dB.
    pub const FAR_WALL_DB: (f64, f64) = (-12.0, -3.0);
    /// Far-wall echo behind the near wall, needle diameters (the inner diameter plus the
    /// walls' apparent thickness).
    pub const FAR_WALL_OFFSET_DIAMETERS: (f64, f64) = (0.6, 0.9);
    /// Bevel: length over which the echo fades to nothing at the tip, mm (one draw per
    /// session, the same needle in both planes).
    pub const TIP_FALLOFF_MM: (f64, f64) = (0.0, 1.5);
    /// Probability of a comet tail (ring-down), drawn independently of the shadow.
    pub const COMET_TAIL_PROBABILITY: f64 = 0.5;
    /// Ring-down level just behind the wall echo, dB relative to it.
    pub const RING_DOWN_DB: (f64, f64) = (-30.0, -12.0);
    /// Ring-down decay length along the beam, mm.
    pub const RING_DOWN_MM: (f64, f64) = (0.5, 3.0);
    /// Specular directivity exponent of the needle (smooth steel high, an echogenic or
    /// scratched surface lower).
    pub const SPECULAR_EXPONENT: (f64, f64) = (2.0, 8.0);
    /// Pulse centre wavelength, mm (10 MHz to 5 MHz in tissue).
    pub const WAVELENGTH_MM: (f64, f64) = (0.15, 0.31);
    /// Axial PSF standard deviation in wavelengths (pulse length: 1-3 cycles).
    pub const AXIAL_SIGMA_WAVELENGTHS: (f64, f64) = (0.5, 1.2);
    /// Lateral PSF standard deviation at the focus in wavelengths (F-number about 1.5-4).
    pub const LATERAL_SIGMA_WAVELENGTHS: (f64, f64) = (1.2, 3.0);
    /// Convex array focus depth, mm.
    pub const FOCUS_DEPTH_MM: (f64, f64) = (20.0, 45.0);
    /// Elevation beam standard deviation, mm (the lens' slice thickness).
    pub const ELEVATION_SIGMA_MM: (f64, f64) = (0.7, 1.5);
    /// Probability of fully developed speckle (scatterer fraction 1).
    pub const FULL_SPECKLE_PROBABILITY: f64 = 0.5;
    /// Otherwise the scatterer fraction (speckle grain), drawn log-uniformly.
    pub const SCATTERER_FRACTION: (f64, f64) = (0.05, 0.5);
    /// Displayed dynamic range, dB.
    pub const DYNAMIC_RANGE_DB: (f64, f64) = (45.0, 75.0);
    /// Gray level of background tissue (overall gain).
    pub const TISSUE_GRAY: (f64, f64) = (50.0, 110.0);
    /// Signal-to-noise ratio of background tissue at the image's deepest point, dB: the
    /// electronic noise (added before TGC) sits this far under the tissue echo attenuated over
    /// the image's depth (an operator sets frequency and depth so that the region imaged is not
    /// lost in noise; the default look has 13 dB at the S image's bottom).
    pub const BOTTOM_SNR_DB: (f64, f64) = (6.0, 30.0);
    /// Round-trip attenuation, dB/mm.
    pub const ATTENUATION_DB_PER_MM: (f64, f64) = (0.4, 1.0);
    /// Time-gain compensation minus attenuation, dB/mm (negative: the image darkens with depth).
    pub const TGC_MINUS_ATTENUATION_DB_PER_MM: (f64, f64) = (-0.15, 0.05);
    /// T fan: array radius of curvature, mm (endocavity micro-convex arrays).
    pub const FAN_RADIUS_MM: (f64, f64) = (7.0, 14.0);
    /// T fan: half-angle, degrees (110-150 degree fields of view).
    pub const FAN_HALF_ANGLE_DEG: (f64, f64) = (55.0, 75.0);
    /// T fan: depth of the array surface's top below the image's first row, mm.
    pub const FAN_TOP_MM: (f64, f64) = (0.3, 8.0);
    /// T fan: apex column off the image centre, pixels.
    pub const FAN_APEX_SHIFT_PX: (f64, f64) = (-40.0, 40.0);
    /// Probability that `session.toml` gives the T fan's `apex_px`.
    pub const APEX_GIVEN_PROBABILITY: f64 = 0.5;
    /// Probability that the S image sits in a larger black frame (a screen capture).
    pub const SCREEN_FRAME_PROBABILITY: f64 = 0.4;
    /// Black margins of a screen frame: left and right, pixels.
    pub const SCREEN_MARGIN_SIDE_PX: (u32, u32) = (0, 160);
    /// Black margins of a screen frame: top, pixels.
    pub const SCREEN_MARGIN_TOP_PX: (u32, u32) = (4, 100);
    /// Black margins of a screen frame: bottom, pixels.
    pub const SCREEN_MARGIN_BOTTOM_PX: (u32, u32) = (0, 100);
    /// Curved tissue boundaries seen per frame (mean).
    pub const BOUNDARIES_PER_FRAME: (f64, f64) = (0.5, 3.0);
    /// Boundary echo as a fraction of the needle's echo amplitude.
    pub const BOUNDARY_ECHO_FRACTION: (f64, f64) = (0.2, 0.6);
    /// Boundaries placed through the needle's path (touching or crossing it), per session.
    pub const ANCHORED_BOUNDARIES: (u32, u32) = (2, 6);
    /// Anechoic cysts seen per frame (mean).
    pub const CYSTS_PER_FRAME: (f64, f64) = (0.2, 1.0);
    /// Cysts placed on or near the needle's path, per session.
    pub const ANCHORED_CYSTS: (u32, u32) = (1, 3);
    /// Cyst radius, mm.
    pub const CYST_RADIUS_MM: (f64, f64) = (1.5, 6.0);
    /// Calcifications seen per frame (mean).
    pub const CALCIFICATIONS_PER_FRAME: (f64, f64) = (0.2, 1.5);
    /// Calcification echo over tissue, dB.
    pub const CALCIFICATION_ECHO_DB: (f64, f64) = (12.0, 30.0);
    /// Probability that a calcification casts a shadow.
    pub const CALCIFICATION_SHADOW_PROBABILITY: f64 = 0.5;
    /// Shadow of a shadowing calcification.
    pub const CALCIFICATION_SHADOW: (f64, f64) = (0.4, 0.95);
    /// Weak compact spots seen per frame (mean).
    pub const SPOTS_PER_FRAME: (f64, f64) = (1.0, 6.0);
    /// Weak spot peak above the local speckle median, in units of the speckle's own 99th
    /// percentile above its median (log-compressed gray levels).
    pub const SPOT_P99_MULTIPLE: (f64, f64) = (1.5, 3.0);
    /// Needle-free frames: specular segments and compact echoes added, count of each.
    pub const NEEDLE_FREE_CLUTTER: (u32, u32) = (1, 3);
    /// Needle-free frames: their level around the needle's, dB.
    pub const NEEDLE_FREE_LEVEL_DB: (f64, f64) = (-3.0, 3.0);
}

/// Rates of the tissue clutter of a session (see [`world`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClutterRates {
    /// Curved specular boundaries seen per frame, mean.
    pub boundaries_per_frame: f64,
    /// Boundaries through the needle's path.
    pub anchored_boundaries: u32,
    /// Anechoic cysts seen per frame, mean.
    pub cysts_per_frame: f64,
    /// Cysts on or near the needle's path.
    pub anchored_cysts: u32,
    /// Calcifications seen per frame, mean.
    pub calcifications_per_frame: f64,
    /// Weak compact spots seen per frame, mean.
    pub spots_per_frame: f64,
}

/// Everything the random appearance drew for one session (`appearance.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Appearance {
    /// Always [`AppearanceMode::Random`] (a clean session writes no `appearance.json`).
    pub mode: AppearanceMode,
    /// The session's seed (every draw derives from it).
    pub seed: u64,
    /// The S plane's renderer (field meanings: [`RenderOptions`]).
    pub s_render: RenderOptions,
    /// The T plane's renderer.
    pub t_render: RenderOptions,
    /// The T fan as drawn (apex, array radius, half-angle; size and spacing as the options').
    pub t_plane: ConvexPlane,
    /// Whether `session.toml` gives `[planes.T] apex_px` (otherwise detection must find the fan).
    pub apex_in_session_toml: bool,
    /// The S image's black screen frame, if any: labels, truth and image sizes are of the
    /// framed image.
    pub s_screen: Option<ScreenFrame>,
    /// Clutter rates.
    pub clutter: ClutterRates,
    /// The clutter objects, in the robot base `B` (mm).
    pub world: WorldClutter,
}

fn uniform(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..=r.1)
    } else {
        r.0
    }
}

fn count(rng: &mut ChaCha8Rng, r: (u32, u32)) -> u32 {
    rng.random_range(r.0..=r.1.max(r.0))
}

fn log_uniform(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    uniform(rng, (r.0.ln(), r.1.ln())).exp()
}

/// One plane's renderer drawn around `base` (fields not drawn keep `base`'s values), for an
/// image reaching `depth_mm` below the array.
fn draw_render(
    rng: &mut ChaCha8Rng,
    base: &RenderOptions,
    tip_falloff_mm: f64,
    depth_mm: f64,
) -> RenderOptions {
    use ranges::*;
    let wavelength = uniform(rng, WAVELENGTH_MM);
    let attenuation = uniform(rng, ATTENUATION_DB_PER_MM);
    let far = rng.random_bool(FAR_WALL_PROBABILITY);
    let far_wall = FarWall {
        level_db: uniform(rng, FAR_WALL_DB),
        offset_diameters: uniform(rng, FAR_WALL_OFFSET_DIAMETERS),
    };
    let full_speckle = rng.random_bool(FULL_SPECKLE_PROBABILITY);
    let fraction = log_uniform(rng, SCATTERER_FRACTION);
    RenderOptions {
        needle_echo_db: uniform(rng, NEEDLE_ECHO_DB),
        reverb_count: count(rng, REVERB_COUNT),
        reverb_decay_db: uniform(rng, REVERB_DECAY_DB),
        reverb_spacing_diameters: uniform(rng, REVERB_SPACING_DIAMETERS),
        shadow_strength: uniform(rng, SHADOW),
        far_wall: far.then_some(far_wall),
        tip_falloff_mm,
        comet_tail: rng.random_bool(COMET_TAIL_PROBABILITY),
        ring_down_db: uniform(rng, RING_DOWN_DB),
        ring_down_mm: uniform(rng, RING_DOWN_MM),
        specular_exponent: uniform(rng, SPECULAR_EXPONENT),
        wavelength_mm: wavelength,
        axial_sigma_mm: wavelength * uniform(rng, AXIAL_SIGMA_WAVELENGTHS),
        lateral_sigma_mm: wavelength * uniform(rng, LATERAL_SIGMA_WAVELENGTHS),
        focus_depth_mm: uniform(rng, FOCUS_DEPTH_MM),
        elevation_sigma_mm: uniform(rng, ELEVATION_SIGMA_MM),
        scatterer_fraction: if full_speckle { 1.0 } else { fraction },
        dynamic_range_db: uniform(rng, DYNAMIC_RANGE_DB),
        tissue_gray: uniform(rng, TISSUE_GRAY),
        noise_floor_db: -attenuation * depth_mm - uniform(rng, BOTTOM_SNR_DB),
        attenuation_db_per_mm: attenuation,
        tgc_db_per_mm: attenuation + uniform(rng, TGC_MINUS_ATTENUATION_DB_PER_MM),
        ..*base
    }
}

/// The T fan drawn around `base` (its size and spacing kept).
fn draw_fan(rng: &mut ChaCha8Rng, base: &ConvexPlane) -> ConvexPlane {
    use ranges::*;
    let radius_mm = uniform(rng, FAN_RADIUS_MM);
    let top_mm = uniform(rng, FAN_TOP_MM);
    let shift_px = uniform(rng, FAN_APEX_SHIFT_PX);
    ConvexPlane {
        apex_px: [
            0.5 * base.width_px as f64 + shift_px,
            (top_mm - radius_mm) / base.spacing_mm[1],
        ],
        radius_mm,
        half_angle_deg: uniform(rng, FAN_HALF_ANGLE_DEG),
        ..*base
    }
}

/// The deepest range of a fan's image below its array, mm (the farthest image corner).
fn fan_depth_mm(p: &ConvexPlane) -> f64 {
    let [sx, sy] = p.spacing_mm;
    let (w, h) = (p.width_px as f64 * sx, p.height_px as f64 * sy);
    let (ax, ay) = (p.apex_px[0] * sx, p.apex_px[1] * sy);
    [(0.0, h), (w, h)]
        .iter()
        .map(|(x, y)| (x - ax).hypot(y - ay))
        .fold(0.0, f64::max)
        - p.radius_mm
}

impl Appearance {
    /// The session-level draw for `opts` (its seed, planes and base renderer); the world
    /// clutter is placed later, once the session's poses are known (by `simulate_session`).
    pub fn draw(opts: &SimOptions) -> Self {
        use ranges::*;
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, "appearance", 0));
        let tip_falloff_mm = uniform(&mut rng, TIP_FALLOFF_MM);
        let t_plane = draw_fan(&mut rng, &opts.t_plane);
        let s_depth = opts.s_plane.height_px as f64 * opts.s_plane.spacing_mm[1];
        let s_render = draw_render(&mut rng, &opts.render, tip_falloff_mm, s_depth);
        let t_render = draw_render(&mut rng, &opts.render, tip_falloff_mm, fan_depth_mm(&t_plane));
        let apex_in_session_toml = rng.random_bool(APEX_GIVEN_PROBABILITY);
        let framed = rng.random_bool(SCREEN_FRAME_PROBABILITY);
        let screen = ScreenFrame::draw(&mut rng, &opts.s_plane);
        let clutter = ClutterRates {
            boundaries_per_frame: uniform(&mut rng, BOUNDARIES_PER_FRAME),
            anchored_boundaries: count(&mut rng, ANCHORED_BOUNDARIES),
            cysts_per_frame: uniform(&mut rng, CYSTS_PER_FRAME),
            anchored_cysts: count(&mut rng, ANCHORED_CYSTS),
            calcifications_per_frame: uniform(&mut rng, CALCIFICATIONS_PER_FRAME),
            spots_per_frame: uniform(&mut rng, SPOTS_PER_FRAME),
        };
        Self {
            mode: AppearanceMode::Random,
            seed: opts.seed,
            s_render,
            t_render,
            t_plane,
            apex_in_session_toml,
            s_screen: framed.then_some(screen),
            clutter,
            world: WorldClutter::default(),
        }
    }

    /// The renderer of `plane`.
    pub fn render(&self, plane: Plane) -> &RenderOptions {
        match plane {
            Plane::S => &self.s_render,
            Plane::T => &self.t_render,
        }
    }

    /// Peak echo of the needle in `plane` over background tissue, dB: S the wall line's
    /// (`needle_echo_db`); T a cross-section's, where the elevation beam integrates the wall
    /// over its thickness, about `needle_echo_db + 20 log10(elevation sigma / lateral sigma)`.
    pub fn needle_peak_db(&self, plane: Plane) -> f64 {
        needle_peak_db(self.render(plane), plane)
    }
}

/// See [`Appearance::needle_peak_db`].
pub(crate) fn needle_peak_db(r: &RenderOptions, plane: Plane) -> f64 {
    match plane {
        Plane::S => r.needle_echo_db,
        Plane::T => r.needle_echo_db + 20.0 * (r.elevation_sigma_mm / r.lateral_sigma_mm.max(1e-3)).log10(),
    }
}
