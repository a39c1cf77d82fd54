//! Temporary dev harness: per-case stats over labelled folders.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use truscal_detect::*;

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
fn hint(session: &Path, sect: &str, key: &str) -> Option<Vec<f64>> {
    let text = std::fs::read_to_string(session.join("session.toml")).ok()?;
    let mut inside = false;
    for line in text.lines() {
        let l = line.trim();
        if l.starts_with('[') {
            inside = l == format!("[{sect}]");
        } else if inside && l.starts_with(key) {
            let v = l
                .split('=')
                .nth(1)?
                .split('#')
                .next()?
                .trim()
                .trim_start_matches('[')
                .trim_end_matches(']');
            return v.split(',').map(|x| x.trim().parse().ok()).collect();
        }
    }
    None
}
#[derive(Default)]
struct St {
    errs: Vec<f64>,
    du: f64,
    dv: f64,
    n: usize,
    found: usize,
    empty: usize,
    fp: usize,
    miss_scores: Vec<f64>,
}
fn main() {
    let verbose = std::env::var_os("V").is_some();
    let mut stats: BTreeMap<String, St> = BTreeMap::new();
    let t0 = std::time::Instant::now();
    let mut nframes = 0;
    for root in std::env::args().skip(1) {
        let mut files = Vec::new();
        find_labels(Path::new(&root), &mut files);
        for f in files {
            let stage = f.parent().unwrap().to_path_buf();
            let session = stage
                .ancestors()
                .find(|a| a.join("session.toml").exists())
                .unwrap()
                .to_path_buf();
            let d = hint(&session, "needle", "diameter_mm")
                .map(|v| v[0])
                .unwrap_or(1.27);
            let ss = hint(&session, "planes.S", "spacing_mm").unwrap();
            let ts = hint(&session, "planes.T", "spacing_mm").unwrap();
            let apex = hint(&session, "planes.T", "apex_px").map(|v| (v[0], v[1]));
            let so = STipOptions {
                axis_offset_px: 0.5 * d / ss[1],
                ..Default::default()
            };
            let to = TSpotOptions {
                axis_offset_px: 0.5 * d / (0.5 * (ts[0] + ts[1])),
                apex_px: apex,
                ..Default::default()
            };
            let cases: BTreeMap<String, String> = std::fs::read_to_string(stage.join("cases.csv"))
                .map(|t| {
                    t.lines()
                        .skip(1)
                        .filter_map(|l| {
                            let c: Vec<&str> = l.split(',').collect();
                            Some((c.first()?.to_string(), c.get(2)?.to_string()))
                        })
                        .collect()
                })
                .unwrap_or_default();
            let sname = stage.file_name().unwrap().to_string_lossy().to_string();
            let text = std::fs::read_to_string(&f).unwrap();
            let (mut s1, mut t1) = (SScratch::default(), TScratch::default());
            for l in text.lines().skip(1) {
                let c: Vec<&str> = l.split(',').collect();
                if c.len() < 4 {
                    continue;
                }
                let label = match (c[2].trim().parse::<f64>(), c[3].trim().parse::<f64>()) {
                    (Ok(u), Ok(v)) => Some((u, v)),
                    _ => None,
                };
                let plane = c[1].trim();
                let Ok(im) = image::open(stage.join(c[0])) else {
                    continue;
                };
                let g = im.to_luma8();
                nframes += 1;
                let (det, cand) = if plane == "S" {
                    let cd = s_tip_candidate(&g, &so, &mut s1);
                    (cd.filter(|d| d.score >= so.min_score), cd)
                } else {
                    let cs = t_spot_candidates(&g, &to, &mut t1);
                    let cd = cs.first().copied();
                    (cd.filter(|d| d.score >= to.min_score), cd)
                };
                let case = cases.get(c[0]).cloned().unwrap_or_else(|| sname.clone());
                for key in [format!("{plane} ALL"), format!("{plane} {case}")] {
                    let st = stats.entry(key).or_default();
                    match label {
                        Some(lb) => {
                            st.n += 1;
                            if let Some(d) = det {
                                st.found += 1;
                                st.errs.push((d.u - lb.0).hypot(d.v - lb.1));
                                st.du += d.u - lb.0;
                                st.dv += d.v - lb.1;
                            } else {
                                st.miss_scores.push(cand.map_or(-1.0, |c| c.score));
                            }
                        }
                        None => {
                            st.empty += 1;
                            st.fp += usize::from(det.is_some());
                        }
                    }
                }
                if verbose {
                    let e = label.zip(det).map(|(l, d)| (d.u - l.0).hypot(d.v - l.1));
                    if e.is_none_or(|e| e > 1.5) && (label.is_some() || det.is_some()) {
                        println!(
                            "  {}/{} label {:?} cand {:?} err {:?}",
                            sname,
                            c[0],
                            label,
                            cand.map(|c| (c.u as f32, c.v as f32, c.score as f32)),
                            e
                        );
                    }
                }
            }
        }
    }
    for (k, mut s) in stats {
        s.errs.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if s.errs.is_empty() {
                f64::NAN
            } else {
                s.errs[((p * (s.errs.len() - 1) as f64).round()) as usize]
            }
        };
        let nf = s.found.max(1) as f64;
        println!("{k:28} n {:3} found {:5.1}% med {:.3} p95 {:.3} max {:.2} bias ({:+.2},{:+.2}) fp {}/{} miss {:?}", s.n, 100.0*s.found as f64/s.n.max(1) as f64, q(0.5), q(0.95), q(1.0), s.du/nf, s.dv/nf, s.fp, s.empty, s.miss_scores.iter().map(|x| (x*100.0).round()/100.0).collect::<Vec<_>>());
    }
    println!(
        "{nframes} frames {:.1} ms/frame",
        t0.elapsed().as_secs_f64() * 1e3 / nframes as f64
    );
}
