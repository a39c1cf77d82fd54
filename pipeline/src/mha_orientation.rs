//! `UltrasoundImageOrientation` of a PLUS sequence: every value PLUS defines (its enum
//! `US_IMAGE_ORIENTATION`), and the reorientation of a stored frame to PLUS's reference `MF`.
//!
//! Two letters name the transducer axes along the image x and y axes: `M`arked / `U`nmarked
//! side, `F`ar from / `N`ear to the transducer. A third letter (`A`scending / `D`escending)
//! orders the slices of a volume and leaves a 2-D frame as it is. `FM`, `FU`, `NM`, `NU` (RF
//! frames) put the beam along x: they are transposed to MF, so the MF frame's width is the stored
//! height and its height the stored width. `AMF` puts the slice axis along x: only a one-slice
//! volume (`DimSize = 1 M F`) is a B-mode frame (the header reader checks that).

/// `UltrasoundImageOrientation` of the stored frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Orientation {
    /// x toward the marked side, y away from the transducer (PLUS's reference orientation; also
    /// `MFA`, `MFD`).
    MF,
    /// x toward the marked side, y toward the transducer (vertical flip to MF; also `MNA`, `MND`).
    MN,
    /// x toward the unmarked side, y away from the transducer (horizontal flip; also `UFA`, `UFD`).
    UF,
    /// x toward the unmarked side, y toward the transducer (both flips; also `UNA`, `UND`).
    UN,
    /// x away from the transducer, y toward the marked side (RF lines in rows; a transpose).
    FM,
    /// x away from the transducer, y toward the unmarked side (a transpose and a flip).
    FU,
    /// x toward the transducer, y toward the marked side (a transpose and a flip).
    NM,
    /// x toward the transducer, y toward the unmarked side (a transpose and both flips).
    NU,
    /// x along the slices (ascending), y toward the marked side, z away from the transducer: a
    /// volume. A one-slice volume `1 x M x F` is read as one MF frame of M x F pixels.
    AMF,
}

/// The values [`Orientation::parse`] accepts, for messages.
pub(crate) const ACCEPTED: &str = "MF, MN, UF, UN (optionally followed by A or D), FM, FU, NM, NU, or AMF";

impl Orientation {
    /// Parses PLUS's spelling (case-insensitive); `None` for `XX` (undefined) and anything else.
    pub fn parse(s: &str) -> Option<Orientation> {
        let s = s.trim().to_ascii_uppercase();
        let plane = match s.len() {
            2 => s.as_str(),
            3 if s == "AMF" => return Some(Orientation::AMF),
            3 if s.ends_with('A') || s.ends_with('D') => match &s[..2] {
                p @ ("MF" | "MN" | "UF" | "UN") => p,
                _ => return None,
            },
            _ => return None,
        };
        Some(match plane {
            "MF" => Orientation::MF,
            "MN" => Orientation::MN,
            "UF" => Orientation::UF,
            "UN" => Orientation::UN,
            "FM" => Orientation::FM,
            "FU" => Orientation::FU,
            "NM" => Orientation::NM,
            "NU" => Orientation::NU,
            _ => return None,
        })
    }

    /// Whether the stored x axis runs along the beam (the MF frame is the transposed frame).
    pub fn is_transposed(self) -> bool {
        matches!(
            self,
            Orientation::FM | Orientation::FU | Orientation::NM | Orientation::NU
        )
    }

    /// The MF frame's (width, height) in pixels for a stored `width x height` frame.
    pub fn mf_size(self, width: u32, height: u32) -> (u32, u32) {
        if self.is_transposed() {
            (height, width)
        } else {
            (width, height)
        }
    }

    /// (flip x, flip y) of the MF frame after any transpose: the MF axis that runs the other way
    /// from the stored one.
    fn flips(self) -> (bool, bool) {
        match self {
            Orientation::MF | Orientation::AMF | Orientation::FM => (false, false),
            Orientation::MN | Orientation::NM => (false, true),
            Orientation::UF | Orientation::FU => (true, false),
            Orientation::UN | Orientation::NU => (true, true),
        }
    }

    /// Maps a pixel (column, row; pixel centres at integers) of a stored `width x height` frame to
    /// the MF frame. For the two-letter M/U orientations the mapping is its own inverse.
    pub fn to_mf_px(self, u: f64, v: f64, width: u32, height: u32) -> (f64, f64) {
        let (u, v) = if self.is_transposed() { (v, u) } else { (u, v) };
        let (w, h) = self.mf_size(width, height);
        let (fx, fy) = self.flips();
        let u = if fx { f64::from(w) - 1.0 - u } else { u };
        let v = if fy { f64::from(h) - 1.0 - v } else { v };
        (u, v)
    }

    /// Reorients the pixels of one stored `width x height` frame (row-major, 8-bit) to MF; the
    /// result is [`Self::mf_size`] pixels, row-major.
    pub fn reorient(self, pixels: Vec<u8>, width: u32, height: u32) -> Vec<u8> {
        let (w, h) = (width as usize, height as usize);
        let mut pixels = if self.is_transposed() {
            // MF (x, y) = stored (y, x): MF rows are the stored columns.
            let mut t = vec![0u8; pixels.len()];
            for (y, row) in pixels.chunks_exact(w.max(1)).enumerate() {
                for (x, &p) in row.iter().enumerate() {
                    t[x * h + y] = p;
                }
            }
            t
        } else {
            pixels
        };
        let (mw, mh) = self.mf_size(width, height);
        let (mw, mh) = (mw as usize, mh as usize);
        let (fx, fy) = self.flips();
        if fy {
            for r in 0..mh / 2 {
                let (top, bottom) = pixels.split_at_mut((mh - 1 - r) * mw);
                top[r * mw..(r + 1) * mw].swap_with_slice(&mut bottom[..mw]);
            }
        }
        if fx && mw > 0 {
            for row in pixels.chunks_exact_mut(mw) {
                row.reverse();
            }
        }
        pixels
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Orientation; 9] = [
        Orientation::MF,
        Orientation::MN,
        Orientation::UF,
        Orientation::UN,
        Orientation::FM,
        Orientation::FU,
        Orientation::NM,
        Orientation::NU,
        Orientation::AMF,
    ];

    #[test]
    fn every_plus_spelling_parses() {
        for (s, o) in [
            ("MF", Orientation::MF),
            ("mfa", Orientation::MF),
            ("MFD", Orientation::MF),
            ("MNA", Orientation::MN),
            ("MND", Orientation::MN),
            ("UFA", Orientation::UF),
            ("UFD", Orientation::UF),
            ("UNA", Orientation::UN),
            ("UND", Orientation::UN),
            ("FM", Orientation::FM),
            ("FU", Orientation::FU),
            ("NM", Orientation::NM),
            ("NU", Orientation::NU),
            ("AMF", Orientation::AMF),
        ] {
            assert_eq!(Orientation::parse(s), Some(o), "{s}");
        }
        for bad in ["XX", "", "M", "FMA", "MFX", "AMFD", "MM"] {
            assert_eq!(Orientation::parse(bad), None, "{bad}");
        }
    }

    /// Each stored pixel lands where `to_mf_px` says, for every orientation, on a frame whose
    /// width and height differ (a transpose that swapped them wrongly would fail).
    #[test]
    fn reorient_agrees_with_to_mf_px() {
        let (w, h) = (5u32, 3u32);
        let stored: Vec<u8> = (0..w * h).map(|i| i as u8).collect();
        for o in ALL {
            let mf = o.reorient(stored.clone(), w, h);
            let (mw, mh) = o.mf_size(w, h);
            assert_eq!(mf.len(), (mw * mh) as usize);
            for y in 0..h {
                for x in 0..w {
                    let (u, v) = o.to_mf_px(f64::from(x), f64::from(y), w, h);
                    let (u, v) = (u as usize, v as usize);
                    assert!(u < mw as usize && v < mh as usize, "{o:?}");
                    assert_eq!(
                        mf[v * mw as usize + u],
                        stored[(y * w + x) as usize],
                        "{o:?} ({x}, {y})"
                    );
                }
            }
        }
    }

    /// The transposed orientations against PLUS's axis definitions: in FU the stored x runs
    /// away from the transducer (MF's y) and the stored y toward the unmarked side (MF's -x).
    #[test]
    fn transposed_axes_follow_plus() {
        let (w, h) = (6u32, 4u32); // stored: 6 samples along the beam, 4 lines
                                   // the first sample (nearest the transducer) of the first line
        assert_eq!(Orientation::FM.to_mf_px(0.0, 0.0, w, h), (0.0, 0.0));
        assert_eq!(Orientation::FU.to_mf_px(0.0, 0.0, w, h), (3.0, 0.0));
        assert_eq!(Orientation::NM.to_mf_px(0.0, 0.0, w, h), (0.0, 5.0));
        assert_eq!(Orientation::NU.to_mf_px(0.0, 0.0, w, h), (3.0, 5.0));
        assert_eq!(Orientation::FM.mf_size(w, h), (4, 6));
    }
}
