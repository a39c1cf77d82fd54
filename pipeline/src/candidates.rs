//! A detector's candidate as the association takes it: its point, score and contrast over the
//! local speckle, and (S) its lesser certainty along the needle.

use truscal_detect::{STipCandidate, SpotCandidate};

use crate::associate::{Along, Candidate};

/// An S-plane candidate as the association takes it (its contrast: the shaft's level; less
/// certain along its line by `along_factor`, see
/// [`crate::associate::AssociationOptions::s_along_factor`]).
pub(crate) fn s_candidate(c: &STipCandidate, along_factor: f64) -> Candidate {
    let a = c.angle_deg.to_radians();
    Candidate {
        along: Some(Along {
            dir_px: (a.cos(), a.sin()),
            factor: along_factor.max(1.0),
        }),
        ..Candidate::at((c.tip.u, c.tip.v), c.tip.score, c.evidence.z_shaft)
    }
}

/// A T-plane candidate as the association takes it (its contrast: the spot's peak, plus the
/// needle's acoustic shadow below it, which for a weak echo is the plainer evidence).
pub(crate) fn t_candidate(c: &SpotCandidate, shadow_weight: f64) -> Candidate {
    let e = &c.evidence;
    let contrast = e.z_contrast + shadow_weight.max(0.0) * e.z_shadow_below;
    Candidate::at((c.spot.u, c.spot.v), c.spot.score, contrast)
}
