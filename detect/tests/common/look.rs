//! The appearance of a synthetic frame: [`Look::CLEAN`] is this helper's fixed look;
//! [`Look::random`] draws every factor from the same ranges as the simulator's random
//! appearance (`truscal_sim::appearance::ranges`, restated here: this image model stays
//! independent of the simulator's):
//! - needle echo 6-25 dB over tissue (the scene's `needle_db`), 0-4 reverberations (3-12 dB
//!   apart, 0.6-1 diameters), shadow 0-0.8, far-wall echo (half the looks; -12..-3 dB,
//!   0.6-0.9 diameters), bevel 0-1.5 mm, comet tail (half the looks, independently of the
//!   shadow; -30..-12 dB, 0.5-3 mm);
//! - PSF from a wavelength of 0.15-0.31 mm: axial 0.5-1.2, lateral 1.2-3 wavelengths; speckle
//!   grain (half the looks sparse: 5-50 % of the pixels hold a scatterer); dynamic range
//!   45-75 dB, tissue gray 50-110;
//! - T fan: array radius 7-14 mm, half-angle 55-75 deg, its top 0.3-8 mm below the first row,
//!   the apex up to 40 px off centre;
//! - S: in 40 % of the looks the image inside a larger black frame (margins 0-160 px at the
//!   sides, 4-100 px on top, 0-100 px below);
//! - clutter: 1-3 bright curved boundaries at 0.2-0.6 of the needle's echo (half the looks one of
//!   them through the needle's axis), 0-2 anechoic cysts with posterior enhancement (half the
//!   looks one on or within 2 mm of the needle), 0-2 calcifications (half of them shadowing,
//!   0.4-0.95), 1-6 weak spots 1.5-3 times the speckle's 99th percentile; a frame without the
//!   needle carries 1-3 specular segments and 1-3 compact echoes as strong as the needle's.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Pixel size of the S frames (mm).
pub const S_MM_PER_PX: f64 = 0.1;
/// Pixel size of the T frames (mm).
pub const T_MM_PER_PX: f64 = 0.12;

/// The T fan: apex (pixels), array radius (pixels) and half-angle (degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fan {
    /// Apex `(u, v)`, pixels.
    pub apex: (f64, f64),
    /// Beams start this far from the apex, pixels.
    pub radius_px: f64,
    /// Half-angle from `+v`, degrees.
    pub half_angle_deg: f64,
}

impl Fan {
    /// Whether `(u, v)` lies in the fan.
    pub fn contains(&self, u: f64, v: f64) -> bool {
        let (du, dv) = (u - self.apex.0, v - self.apex.1);
        let r = du.hypot(dv);
        r >= self.radius_px && du.atan2(dv).abs() <= self.half_angle_deg.to_radians()
    }

    /// Unit beam direction through `(u, v)` (away from the apex).
    pub fn radial(&self, u: f64, v: f64) -> (f64, f64) {
        let (du, dv) = (u - self.apex.0, v - self.apex.1);
        let n = du.hypot(dv).max(1e-9);
        (du / n, dv / n)
    }
}

/// Where an S image sits in a larger black frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Screen {
    /// Frame pixel of the image's `(0, 0)`.
    pub offset: (u32, u32),
    /// Frame size `(width, height)`.
    pub size: (u32, u32),
}

/// Clutter counts of a random look (all zero in the clean look).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clutter {
    /// Curved boundaries.
    pub boundaries: u32,
    /// One boundary goes through the needle's axis.
    pub boundary_on_needle: bool,
    /// Cysts.
    pub cysts: u32,
    /// One cyst lies on or next to the needle.
    pub cyst_on_needle: bool,
    /// Calcifications.
    pub calcifications: u32,
    /// Weak compact spots.
    pub spots: u32,
}

/// Everything that sets how a frame looks (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// Lateral and axial PSF standard deviations, pixels (`None`: the plane's fixed PSF).
    pub psf_px: Option<(f64, f64)>,
    /// Displayed dynamic range, dB.
    pub range_db: f64,
    /// Gray level of the tissue reference amplitude.
    pub tissue_gray: f64,
    /// Reverberation lines behind the wall echo.
    pub reverbs: u32,
    /// Loss of each reverberation line, dB.
    pub reverb_decay_db: f64,
    /// Spacing of the reverberation lines, needle diameters.
    pub reverb_spacing: f64,
    /// Fraction of the tissue echo removed in the needle's shadow.
    pub shadow: f64,
    /// Far-wall echo: level relative to the wall (dB), offset (diameters).
    pub far_wall: Option<(f64, f64)>,
    /// Bevel length, mm: the echo fades to nothing at the tip over it.
    pub bevel_mm: f64,
    /// T: the plane cuts the needle this far behind its tip, mm (the bevel weakens the echo
    /// there; the elevation beam still sees about 1 mm of shaft behind).
    pub t_behind_tip_mm: f64,
    /// Comet tail: level just behind the wall (dB relative to it), decay length (mm).
    pub comet: Option<(f64, f64)>,
    /// Fraction of the pixels holding a scatterer (1: fully developed speckle).
    pub scatterer_fraction: f64,
    /// The T fan.
    pub fan: Fan,
    /// The S image's black screen frame.
    pub screen: Option<Screen>,
    /// Clutter.
    pub clutter: Clutter,
    /// Whether this is a drawn look (its clutter and extras rendered); false: the clean look.
    pub random: bool,
}

impl Look {
    /// The helper's fixed look (5 reverberation lines one diameter apart, 5 dB each, shadow 0.8,
    /// 55 dB over 0..255 with tissue at gray 70, fan apex (320, -80) px, 83 px radius, 65 deg).
    pub const CLEAN: Look = Look {
        psf_px: None,
        range_db: 55.0,
        tissue_gray: 70.0,
        reverbs: 5,
        reverb_decay_db: 5.0,
        reverb_spacing: 1.0,
        shadow: 0.8,
        far_wall: None,
        bevel_mm: 0.0,
        t_behind_tip_mm: 0.0,
        comet: None,
        scatterer_fraction: 1.0,
        fan: Fan {
            apex: (320.0, -80.0),
            radius_px: 83.0,
            half_angle_deg: 65.0,
        },
        screen: None,
        clutter: Clutter {
            boundaries: 0,
            boundary_on_needle: false,
            cysts: 0,
            cyst_on_needle: false,
            calcifications: 0,
            spots: 0,
        },
        random: false,
    };

    /// A look drawn from the module doc's ranges; `mm_per_px` is the plane's pixel size (S 0.1,
    /// T 0.12), `s_size` the S image size for the screen frame.
    pub fn random(rng: &mut ChaCha8Rng, mm_per_px: f64, s_size: (u32, u32)) -> Look {
        let wavelength = rng.random_range(0.15..=0.31);
        let lateral = wavelength * rng.random_range(1.2..=3.0) / mm_per_px;
        let axial = wavelength * rng.random_range(0.5..=1.2) / mm_per_px;
        let far = rng.random_bool(0.5);
        let far_wall = (rng.random_range(-12.0..=-3.0), rng.random_range(0.6..=0.9));
        let comet = rng.random_bool(0.5);
        let comet_tail = (rng.random_range(-30.0..=-12.0), rng.random_range(0.5..=3.0));
        let sparse = rng.random_bool(0.5);
        let fraction = rng.random_range(0.05f64.ln()..=0.5f64.ln()).exp();
        let radius_mm = rng.random_range(7.0..=14.0);
        let top_mm = rng.random_range(0.3..=8.0);
        let fan = Fan {
            apex: (
                320.0 + rng.random_range(-40.0..=40.0),
                (top_mm - radius_mm) / T_MM_PER_PX,
            ),
            radius_px: radius_mm / T_MM_PER_PX,
            half_angle_deg: rng.random_range(55.0..=75.0),
        };
        let framed = rng.random_bool(0.4);
        let (l, r) = (rng.random_range(0..=160u32), rng.random_range(0..=160u32));
        let (t, b) = (rng.random_range(4..=100u32), rng.random_range(0..=100u32));
        Look {
            psf_px: Some((lateral, axial)),
            range_db: rng.random_range(45.0..=75.0),
            tissue_gray: rng.random_range(50.0..=110.0),
            reverbs: rng.random_range(0..=4),
            reverb_decay_db: rng.random_range(3.0..=12.0),
            reverb_spacing: rng.random_range(0.6..=1.0),
            shadow: rng.random_range(0.0..=0.8),
            far_wall: far.then_some(far_wall),
            bevel_mm: rng.random_range(0.0..=1.5),
            t_behind_tip_mm: rng.random_range(0.0..=3.0),
            comet: comet.then_some(comet_tail),
            scatterer_fraction: if sparse { fraction } else { 1.0 },
            fan,
            screen: framed.then_some(Screen {
                offset: (l, t),
                size: (s_size.0 + l + r, s_size.1 + t + b),
            }),
            clutter: Clutter {
                boundaries: rng.random_range(1..=3),
                boundary_on_needle: rng.random_bool(0.5),
                cysts: rng.random_range(0..=2),
                cyst_on_needle: rng.random_bool(0.5),
                calcifications: rng.random_range(0..=2),
                spots: rng.random_range(1..=6),
            },
            random: true,
        }
    }

    /// The gray level per dB of the display.
    pub fn gray_per_db(&self) -> f64 {
        255.0 / self.range_db
    }

    /// The bevel's echo fraction at `behind_mm` behind the tip.
    pub fn bevel(&self, behind_mm: f64) -> f64 {
        if self.bevel_mm > 0.0 {
            (behind_mm / self.bevel_mm).min(1.0)
        } else {
            1.0
        }
    }
}

/// Median of Rayleigh speckle over its RMS, dB: `10 log10(ln 2)`.
pub const SPECKLE_MEDIAN_DB: f64 = -1.592;
/// The speckle's 99th percentile over its median, dB: `10 log10(ln 100 / ln 2)`.
pub const SPECKLE_P99_OVER_MEDIAN_DB: f64 = 8.225;
