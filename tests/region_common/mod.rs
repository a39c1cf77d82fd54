//! What the imaging-region tests share: the PLUS fixtures, PLUS's wire points, and a simulated
//! session's regions estimated as if `session.toml` gave no T apex.

use std::path::{Path, PathBuf};

use truscal_geometry::Plane;
use truscal_pipeline::detection::{session_jobs, DetectOptions};
use truscal_pipeline::region::{prepare_regions, RegionEstimateOptions, RegionReport};
use truscal_pipeline::session::{load_session, Session};

/// A file of fixtures/plus.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/plus")
        .join(name)
}

/// PLUS's segmented wire points per frame index (MF pixels), from a baseline's
/// `...FrameIndex="i"` and the `SegmentationPoints` that follow it (frames without points are
/// not in it).
pub fn wire_points(baseline: &str) -> Vec<(usize, Vec<(f64, f64)>)> {
    let xml = std::fs::read_to_string(fixture(baseline)).expect("read the baseline");
    let (index_key, key) = ("FrameIndex=\"", "SegmentationPoints=\"");
    xml.split(index_key)
        .skip(1)
        .filter_map(|chunk| {
            let index = chunk[..chunk.find('"')?].parse().ok()?;
            let rest = &chunk[chunk.find(key)? + key.len()..];
            let nums: Vec<f64> = rest[..rest.find('"')?]
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            Some((index, nums.chunks_exact(2).map(|c| (c[0], c[1])).collect()))
        })
        .collect()
}

/// The simulated session in `dir` (frames of `plane`, or both), its detector options with the
/// T apex taken away (and whether `session.toml` gave one), then the regions estimated into
/// those options.
pub fn regions_without_apex(
    dir: &Path,
    plane: Option<Plane>,
) -> (Session, DetectOptions, bool, RegionReport) {
    estimated_regions(dir, plane, false)
}

/// The session in `dir` (frames of `plane`, or both), its detector options (the T apex of
/// `session.toml` kept or taken away, and whether it gave one), then the regions estimated into
/// those options.
pub fn estimated_regions(
    dir: &Path,
    plane: Option<Plane>,
    keep_apex: bool,
) -> (Session, DetectOptions, bool, RegionReport) {
    let session = load_session(dir).expect("load");
    let jobs = session_jobs(&session, plane);
    let mut opts = DetectOptions::for_session(&session.config);
    let in_toml = opts.t.apex_px.is_some();
    if !keep_apex {
        opts.t.apex_px = None;
    }
    let report = prepare_regions(
        &jobs,
        &mut opts,
        dir,
        &RegionEstimateOptions::default(),
        &mut Vec::new(),
    )
    .expect("estimated");
    (session, opts, in_toml, report)
}
