//! Accuracy of the S and T detectors against ground truth: synthetic B-mode frames
//! (tests/common), and simulator fixtures (`fixtures/sim/**/labels.csv`) when they exist.
//!
//! Targets: median axis-point error <= 0.7 px and p95 <= 2 px, >= 98 % of needles found, <= 2 %
//! false positives on needle-free frames (which carry decoys: a straight reflector,
//! calcifications, a bright curved boundary, an anechoic region, screen text).

mod common;

use std::path::{Path, PathBuf};

use common::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use truscal_detect::{detect_s_tip, detect_t_spots, SScratch, STipOptions, TScratch, TSpotOptions};

fn s_opts() -> STipOptions {
    STipOptions { axis_offset_px: S_RADIUS_PX, ..STipOptions::default() }
}

fn t_opts() -> TSpotOptions {
    TSpotOptions { axis_offset_px: T_RADIUS_PX, apex_px: Some(APEX), ..TSpotOptions::default() }
}

struct Tally {
    errs: Vec<f64>,
    needles: usize,
    found: usize,
    empty: usize,
    false_pos: usize,
}

impl Tally {
    fn new() -> Tally {
        Tally { errs: Vec::new(), needles: 0, found: 0, empty: 0, false_pos: 0 }
    }

    fn add(&mut self, label: Option<(f64, f64)>, det: Option<(f64, f64)>) {
        if std::env::var_os("DETECT_VERBOSE").is_some() {
            let err = label.zip(det).map(|(l, d)| (d.0 - l.0).hypot(d.1 - l.1));
            if err.is_none_or(|e| e > 2.0) && (label.is_some() || det.is_some()) {
                eprintln!("  label {label:?} detection {det:?} error {err:?}");
            }
        }
        match (label, det) {
            (Some(l), d) => {
                self.needles += 1;
                if let Some(d) = d {
                    self.found += 1;
                    self.errs.push((d.0 - l.0).hypot(d.1 - l.1));
                }
            }
            (None, d) => {
                self.empty += 1;
                self.false_pos += usize::from(d.is_some());
            }
        }
    }

    fn check(mut self, name: &str) {
        let (med, p95) = median_p95(&mut self.errs);
        let found = self.found as f64 / self.needles.max(1) as f64;
        let fp = self.false_pos as f64 / self.empty.max(1) as f64;
        eprintln!(
            "{name}: {} needles, found {:.1} %, median {med:.3} px, p95 {p95:.3} px; {} empty, false positives {:.1} %",
            self.needles,
            100.0 * found,
            self.empty,
            100.0 * fp
        );
        assert!(found >= 0.98, "{name}: found {found}");
        assert!(med <= 0.7, "{name}: median {med}");
        assert!(p95 <= 2.0, "{name}: p95 {p95}");
        assert!(fp <= 0.02, "{name}: false positives {fp}");
    }
}

/// Needle frames (half with decoys) and needle-free frames with decoys.
fn scenes(n_needle: usize, n_empty: usize, s_plane: bool) -> Vec<(Scene, u64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(if s_plane { 11 } else { 12 });
    let mut out = Vec::new();
    for i in 0..n_needle + n_empty {
        let needle = i < n_needle;
        let decoys = !needle || i % 2 == 0;
        let sc = if s_plane { random_s_scene(&mut rng, needle, decoys) } else { random_t_scene(&mut rng, needle, decoys) };
        out.push((sc, 1000 + i as u64));
    }
    out
}

#[test]
fn s_plane_synthetic_accuracy() {
    let opts = s_opts();
    let results: Vec<_> = scenes(60, 50, true)
        .into_par_iter()
        .map_init(SScratch::default, |sc, (scene, seed)| {
            let (img, label) = s_frame(&scene, seed);
            (label, detect_s_tip(&img, &opts, sc).map(|d| (d.u, d.v)))
        })
        .collect();
    let mut t = Tally::new();
    for (l, d) in results {
        t.add(l, d);
    }
    t.check("S synthetic");
}

#[test]
fn t_plane_synthetic_accuracy() {
    let opts = t_opts();
    let results: Vec<_> = scenes(60, 50, false)
        .into_par_iter()
        .map_init(TScratch::default, |sc, (scene, seed)| {
            let (img, label) = t_frame(&scene, seed);
            (label, detect_t_spots(&img, &opts, sc).first().map(|d| (d.u, d.v)))
        })
        .collect();
    let mut t = Tally::new();
    for (l, d) in results {
        t.add(l, d);
    }
    t.check("T synthetic");
}

fn find_labels(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            find_labels(&p, out);
        } else if p.file_name().is_some_and(|n| n == "labels.csv") {
            out.push(p);
        }
    }
}

/// Reads `[planes.T] apex_px` and the spacings from a session.toml by hand (no toml dependency).
fn session_hint(session: &Path, plane: &str, key: &str) -> Option<Vec<f64>> {
    let text = std::fs::read_to_string(session.join("session.toml")).ok()?;
    let mut in_plane = false;
    for line in text.lines() {
        let l = line.trim();
        if l.starts_with('[') {
            in_plane = l == format!("[planes.{plane}]");
        } else if in_plane && l.starts_with(key) {
            let v = l.split('=').nth(1)?;
            let v = v.split('#').next()?.trim().trim_start_matches('[').trim_end_matches(']');
            return v.split(',').map(|x| x.trim().parse().ok()).collect();
        }
    }
    None
}

/// Simulator fixtures: every `labels.csv` under fixtures/sim (skipped, with a note, if none).
#[test]
fn sim_fixture_accuracy() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sim");
    let mut files = Vec::new();
    find_labels(&root, &mut files);
    if files.is_empty() {
        eprintln!("no simulator fixtures under {}: skipped", root.display());
        return;
    }
    let (mut ts, mut tt) = (Tally::new(), Tally::new());
    for f in files {
        let stage = f.parent().expect("stage dir").to_path_buf();
        // the session folder is the first ancestor with a session.toml
        let session = stage.ancestors().find(|a| a.join("session.toml").exists()).map(Path::to_path_buf);
        let spacing = |p: &str| session.as_ref().and_then(|s| session_hint(s, p, "spacing_mm")).and_then(|v| v.get(1).copied());
        let diameter = session.as_ref().and_then(|s| {
            let text = std::fs::read_to_string(s.join("session.toml")).ok()?;
            let line = text.lines().find(|l| l.trim().starts_with("diameter_mm"))?;
            line.split('=').nth(1)?.split('#').next()?.trim().parse::<f64>().ok()
        });
        let d = diameter.unwrap_or(1.27);
        let so = STipOptions { axis_offset_px: 0.5 * d / spacing("S").unwrap_or(0.1), ..STipOptions::default() };
        let apex = session.as_ref().and_then(|s| session_hint(s, "T", "apex_px")).map(|v| (v[0], v[1]));
        let to = TSpotOptions {
            axis_offset_px: 0.5 * d / spacing("T").unwrap_or(0.12),
            apex_px: apex.or(Some(APEX)),
            ..TSpotOptions::default()
        };
        let text = std::fs::read_to_string(&f).expect("labels.csv");
        let rows: Vec<(String, String, Option<(f64, f64)>)> = text
            .lines()
            .skip(1)
            .filter_map(|l| {
                let c: Vec<&str> = l.split(',').collect();
                if c.len() < 4 {
                    return None;
                }
                let uv = match (c[2].trim().parse::<f64>(), c[3].trim().parse::<f64>()) {
                    (Ok(u), Ok(v)) => Some((u, v)),
                    _ => None,
                };
                Some((c[0].to_string(), c[1].trim().to_string(), uv))
            })
            .collect();
        let res: Vec<(String, Option<(f64, f64)>, Option<(f64, f64)>)> = rows
            .par_iter()
            .map_init(
                || (SScratch::default(), TScratch::default()),
                |(ss, tsc), (img, plane, label)| {
                    let Ok(im) = image::open(stage.join(img)) else { return (plane.clone(), *label, None) };
                    let g = im.to_luma8();
                    let d = if plane == "S" {
                        detect_s_tip(&g, &so, ss).map(|d| (d.u, d.v))
                    } else {
                        detect_t_spots(&g, &to, tsc).first().map(|d| (d.u, d.v))
                    };
                    (plane.clone(), *label, d)
                },
            )
            .collect();
        for (plane, l, d) in res {
            if plane == "S" {
                ts.add(l, d);
            } else {
                tt.add(l, d);
            }
        }
    }
    if ts.needles + ts.empty > 0 {
        ts.check("S sim fixtures");
    }
    if tt.needles + tt.empty > 0 {
        tt.check("T sim fixtures");
    }
}
