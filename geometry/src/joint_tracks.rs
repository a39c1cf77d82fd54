//! The tracks of the joint refinement: the [`ImagePoint::TrackTip`](crate::joint::ImagePoint::TrackTip) and
//! [`ImagePoint::TrackCrossing`](crate::joint::ImagePoint::TrackCrossing) observations of one group and plane share an unknown elevation
//! offset, eliminated exactly by taking each elevation residual relative to the track's
//! weighted mean.

use nalgebra::{DMatrix, DVector};

use crate::frames::Plane;
use crate::joint::{white_norm, JointOptions};

/// The elevation row of one [`ImagePoint::TrackTip`](crate::joint::ImagePoint::TrackTip) observation before its track's mean
/// is removed.
pub(crate) struct TrackRow {
    pub(crate) track: usize,
    pub(crate) row: usize,
    pub(crate) obs: usize,
    /// IRLS weight.
    pub(crate) weight: f64,
    pub(crate) elevation_mm: f64,
    /// The row's sigma, mm ([`JointOptions::track_sigma_mm`]).
    pub(crate) sigma_mm: f64,
    /// d elevation / d parameters (mm per parameter unit), when the Jacobian is requested.
    pub(crate) jac: Option<nalgebra::RowDVector<f64>>,
}

/// The tracks of [`ImagePoint::TrackTip`](crate::joint::ImagePoint::TrackTip) observations (one per group and plane).
#[derive(Default)]
pub(crate) struct Tracks {
    keys: Vec<(String, Plane)>,
    pub(crate) rows: Vec<TrackRow>,
}

impl Tracks {
    pub(crate) fn index(&mut self, group: &str, plane: Plane) -> usize {
        if let Some(i) = self.keys.iter().position(|(g, p)| g == group && *p == plane) {
            return i;
        }
        self.keys.push((group.to_string(), plane));
        self.keys.len() - 1
    }

    /// Replaces each track row's elevation residual (and Jacobian row) by its deviation from
    /// the track's weighted mean: the exact elimination of a per-track elevation offset.
    pub(crate) fn remove_means(
        &self,
        r: &mut DVector<f64>,
        mut j: Option<&mut DMatrix<f64>>,
        per_obs: &mut [(f64, f64, f64)],
        sqrt_w: &[f64],
        opts: &JointOptions,
    ) {
        for t in 0..self.keys.len() {
            let rows: Vec<&TrackRow> = self.rows.iter().filter(|tr| tr.track == t).collect();
            let wsum: f64 = rows.iter().map(|tr| tr.weight).sum();
            if wsum <= 0.0 {
                continue;
            }
            let mean = rows.iter().map(|tr| tr.weight * tr.elevation_mm).sum::<f64>() / wsum;
            let mean_jac = j.as_ref().and_then(|_| {
                rows.iter()
                    .filter_map(|tr| tr.jac.as_ref().map(|jr| jr * (tr.weight / wsum)))
                    .reduce(|a, b| a + b)
            });
            for tr in &rows {
                let sw = sqrt_w[tr.obs];
                let se = sw / tr.sigma_mm;
                let ez = tr.elevation_mm - mean;
                r[tr.row] = ez * se;
                if let (Some(j), Some(jr), Some(mj)) = (j.as_mut(), tr.jac.as_ref(), mean_jac.as_ref()) {
                    for c in 0..j.ncols() {
                        j[(tr.row, c)] = (jr[c] - mj[c]) * se;
                    }
                }
                let ip = per_obs[tr.obs].0;
                per_obs[tr.obs] = (
                    ip,
                    ez.abs(),
                    white_norm(ip, ez, opts.in_plane_sigma_mm, tr.sigma_mm),
                );
            }
        }
    }
}
