//! Options of the T-plane spot detector ([`crate::t_spot::detect_t_spots`]), each with its
//! unit and default.

/// Largest gain of the contrast over the box-mean background over the contrast over the ring,
/// noise levels (see [`TSpotOptions::background_contrast_weight`]).
pub const BACKGROUND_CONTRAST_CAP: f64 = 1.5;

/// Options of [`crate::t_spot::detect_t_spots`].
#[derive(Debug, Clone, PartialEq)]
pub struct TSpotOptions {
    /// Shift from the echo centre to the needle axis, radially away from the apex, pixels (the
    /// needle radius in pixels). Default 0 (report the echo centre; right for thin wires).
    pub axis_offset_px: f64,
    /// Fan apex `(u, v)` in pixels (often above the image, `v < 0`). `None` (default): beams are
    /// taken as running along `+v` (the shift and the tail direction are then vertical).
    pub apex_px: Option<(f64, f64)>,
    /// Spots returned at most, best first (default 1; e.g. 6 for a wire phantom).
    pub max_spots: usize,
    /// Spots closer than this to a better one are suppressed, pixels (default 10).
    pub min_separation_px: f64,
    /// Spots scoring below this are not returned (default 0.3).
    pub min_score: f64,
    /// Gaussian matched to the spot size, pixels (default 1.5).
    pub spot_sigma_px: f32,
    /// Half-size of the box giving the local background, pixels (default 12; near the frame's
    /// borders the box is cut to the frame).
    pub background_radius_px: usize,
    /// Half-size of the window a spot's region must fit in, pixels (default 16).
    pub max_spot_radius_px: usize,
    /// Regions more elongated than this (ratio of principal axes at 20 % height) are rejected
    /// (default 6).
    pub max_elongation: f64,
    /// Local maxima examined per frame, strongest first (default 64).
    pub max_candidates: usize,
    /// Echoes are blurred by the point-spread function, screen graphics are crisp: spots whose
    /// peak over background after the spot-scale blur is below this fraction of the raw peak's are
    /// penalised (linearly down to 0 at 0.15 below; default 0.65). Log-compressed echoes are at
    /// least ~2 px thick; set lower for linear displays of very fine point-spread functions.
    pub min_blur_ratio: f64,
    /// The centre is the intensity-weighted centroid of the pixels above this fraction of the
    /// peak's height over the local background (default 0.8: close to the peak, which stays on
    /// the crossing when a tilted needle's cross-section smears to one side; still a centroid
    /// for saturated spots).
    pub core_level: f64,
    /// The centroid uses pixels within this distance of the peak along the beam, pixels
    /// (default 4: keeps reverberations one diameter deeper out of the centre).
    pub core_half_depth_px: f64,
    /// Weight of the near-wall arc correction (default 1): the echo of a needle's near wall is an
    /// arc of radius `axis_offset_px` curving away from the apex, so the centre's radial shift is
    /// reduced by `arc_correction * (lateral variance of the core) / (2 axis_offset_px)`, pixels.
    /// 0 disables it; no effect when `axis_offset_px` is 0.
    pub arc_correction: f64,
    /// Tail factor floor for compact, clean spots without a shadow below (default 0.8): the
    /// score's comet-tail factor runs from 0.2 (no reverberations one diameter apart) to 1; a
    /// weak needle echo lost in speckle shows no reverberations either, so spots whose low-level
    /// region has a major standard deviation of at most `compact_radius_px` and whose radial
    /// segment below is not darker than the surroundings (no shadow: calcifications have one)
    /// get at least this factor. 0.2 or less disables it; only used when `axis_offset_px > 0`.
    pub weak_tail_floor: f64,
    /// Largest major standard deviation of a spot's low-level region for the weak-tail floor,
    /// pixels (default 2.4: a needle echo after the spot-scale blur; larger blobs are tissue).
    pub compact_radius_px: f64,
    /// Clutter (annulus samples around the spot above half its height, outside the tail sector)
    /// beyond this fraction zeroes the score, linearly from 0 (default 0.1).
    pub max_clutter: f64,
    /// Clutter samples must also exceed the background by this many noise levels (default 3):
    /// around a weak echo, half its height is reached by plain speckle.
    pub clutter_noise_levels: f64,
    /// Weight of the contrast over the box-mean background against the contrast over the ring
    /// around the spot, in `[0, 1]` (default 0.5; the former is capped at the latter plus
    /// [`BACKGROUND_CONTRAST_CAP`]).
    pub background_contrast_weight: f64,
    /// Contrast (noise levels) at which the contrast factor of the score is 0.5; it rises
    /// toward 1 as `z^2 / (z^2 + this^2)` (default 4.8).
    pub half_score_contrast: f64,
    /// Weight of the needle's acoustic shadow as evidence for weak echoes, noise levels of
    /// contrast per noise level of shadow (default 1; 0 disables; used when `axis_offset_px`, the
    /// needle radius, is at least 1). Below a needle a dark streak one diameter wide runs
    /// radially; for a weak echo in speckle it is often plainer than the echo. A spot that is
    /// compact (`compact_radius_px`), thin along the beam (`max_shadowed_axial_sd_px`) and not
    /// bright (`max_shadowed_contrast`), at the top of such a streak (`min_shadow_contrast`),
    /// may score with `contrast + shadow_weight * shadow` as its contrast and no comet-tail or
    /// blur factor (the shadow is the needle's evidence below the echo; screen graphics cast none).
    pub shadow_weight: f64,
    /// Least shadow, noise levels (default 1.2): the darker of two bands two to three radii
    /// beside the beam through the spot minus a band within half a radius of it, averaged over
    /// three depth sections of the window (each at least half this: a long streak, not a round
    /// dark region), less the same darkening above the spot or in its comet tail just below
    /// (the streak must start at the spot).
    pub min_shadow_contrast: f64,
    /// Spots more than this many noise levels over the box-mean background get no shadow
    /// evidence (default 6.5: bright enough to score on their own; a bright spot over a shadow
    /// is more likely a calcification).
    pub max_shadowed_contrast: f64,
    /// Largest standard deviation along the beam of a spot's low-level region for the shadow
    /// evidence, pixels (default 1.5, about the spot-scale blur: a specular wall echo is one pulse
    /// long; calcifications are clusters of scatterers, thicker along the beam).
    pub max_shadowed_axial_sd_px: f64,
    /// Start of the shadow window below the echo centre along the beam, needle radii (default 6:
    /// past the far wall, two radii down, and the first reverberations and ring-down of the comet
    /// tail, which fill the top of the shadow).
    pub shadow_start_radii: f64,
    /// Length of the shadow window along the beam, needle radii (default 12).
    pub shadow_length_radii: f64,
    /// A spot whose low-level region joins a line-like structure (it runs out of its window or
    /// is too elongated: a reflector ending at the needle, or running through it) is looked at
    /// again at this fraction of its height over the local background, where a spot brighter
    /// than the line separates from it (default 0.8). There the region must be compact
    /// (`compact_radius_px`, half `max_elongation`), the line at most `max_line_height` of the
    /// spot's height and `min_line_margin` noise levels below its peak, and the comet tail's
    /// reverberations at least `min_line_tail`; the ring contrast and the clutter then leave out
    /// the line's directions, and neither the weak-tail floor nor the shadow evidence applies.
    /// A spot that fails these keeps a tenth of its score (it stays a candidate; see
    /// [`crate::t_spot::spot_score`]). 0 (or 1 and above) disables the split.
    pub line_split_level: f64,
    /// Least margin of a spot's peak over the brightest sample of the line beside it (at one
    /// and 1.5 ring radii), noise levels (default 1.5; see `line_split_level`).
    pub min_line_margin: f64,
    /// Largest height of the line beside a spot over the local background, fraction of the
    /// spot's height (default 0.75; see `line_split_level`).
    pub max_line_height: f64,
    /// Widest crossing of the ring around a spot by the line, ring angles of 1/32 turn (default
    /// 5: a line a few pixels wide; wider runs are a blob or a bright neighbourhood).
    pub max_line_width_angles: usize,
    /// Least comet-tail evidence of a spot on a line (the larger of the reverberations'
    /// brightness over the ring and their modulation, noise levels; default 2.5): a bright
    /// speckle on a boundary has none.
    pub min_line_tail: f64,
    /// Least regular modulation of a bright tail, noise levels (default 2.2): a tail above half
    /// the spot's height over most of its first 20 pixels is taken for a radial line (comet
    /// factor 0.3) unless its first two reverberations, one and two diameters (`2 axis_offset_px`)
    /// below, each stand this far above the troughs half a diameter before and after them (a
    /// strong needle echo's comb; the comet factor then follows that modulation). 0 disables;
    /// only used when `axis_offset_px > 0`.
    pub min_comb_modulation: f64,
}

impl Default for TSpotOptions {
    fn default() -> Self {
        TSpotOptions {
            axis_offset_px: 0.0,
            apex_px: None,
            max_spots: 1,
            min_separation_px: 10.0,
            min_score: 0.3,
            spot_sigma_px: 1.5,
            background_radius_px: 12,
            max_spot_radius_px: 16,
            max_elongation: 6.0,
            max_candidates: 64,
            core_half_depth_px: 4.0,
            core_level: 0.8,
            min_blur_ratio: 0.65,
            arc_correction: 1.0,
            weak_tail_floor: 0.8,
            compact_radius_px: 2.4,
            max_clutter: 0.1,
            clutter_noise_levels: 3.0,
            background_contrast_weight: 0.5,
            half_score_contrast: 4.8,
            shadow_weight: 1.0,
            min_shadow_contrast: 1.2,
            max_shadowed_contrast: 6.5,
            max_shadowed_axial_sd_px: 1.5,
            shadow_start_radii: 6.0,
            shadow_length_radii: 12.0,
            line_split_level: 0.8,
            min_line_margin: 1.5,
            max_line_height: 0.75,
            max_line_width_angles: 5,
            min_line_tail: 2.5,
            min_comb_modulation: 2.2,
        }
    }
}
