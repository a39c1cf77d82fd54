//! Files of a session folder: `session.toml`, `truth.json`, per stage `poses.csv` (recorded,
//! noisy), `labels.csv` (true axis pixels) and `truth/<stage>/poses.csv` (noise-free).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use truscal_geometry::calibration::Calibration;
use truscal_geometry::frames::isometry_to_ros;
use truscal_geometry::{MotorState, Plane};

use crate::appearance::Appearance;
use crate::options::{NoiseOptions, SimOptions};
use crate::plan::StagePlan;
use crate::scene::derive_seed;
use crate::SimError;

/// The columns of `poses.csv` in the spec's order.
pub const POSE_COLUMNS: [&str; 21] = [
    "frame",
    "time_s",
    "needle_mm",
    "probe_mm",
    "probe_deg",
    "right_x",
    "right_y",
    "right_z",
    "right_qx",
    "right_qy",
    "right_qz",
    "right_qw",
    "left_x",
    "left_y",
    "left_z",
    "left_qx",
    "left_qy",
    "left_qz",
    "left_qw",
    "s_image",
    "t_image",
];

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn create_dir(path: &Path) -> Result<(), SimError> {
    fs::create_dir_all(path).map_err(io_err(path))
}

fn write_text(path: &Path, text: &str) -> Result<(), SimError> {
    let mut f = fs::File::create(path).map_err(io_err(path))?;
    f.write_all(text.as_bytes()).map_err(io_err(path))
}

/// The relative image path of a frame, e.g. `S/0003.png`.
pub fn image_path(plane: Plane, frame: u32) -> String {
    format!("{}/{:04}.png", plane.as_str(), frame)
}

/// Writes `session.toml` (spacings, T fan apex, needle diameter of `opts`) into `dir`.
pub fn write_session_toml(dir: &Path, opts: &SimOptions) -> Result<(), SimError> {
    write_session_toml_apex(dir, opts, true)
}

/// [`write_session_toml`], the T fan's `apex_px` only when `with_apex` (it is optional in the
/// spec: without it, detection has to find the fan).
pub fn write_session_toml_apex(dir: &Path, opts: &SimOptions, with_apex: bool) -> Result<(), SimError> {
    let s = opts.s_plane.spacing_mm;
    let t = opts.t_plane.spacing_mm;
    let a = opts.t_plane.apex_px;
    let apex = if with_apex {
        format!("apex_px = [{:?}, {:?}]\n", a[0], a[1])
    } else {
        String::new()
    };
    let text = format!(
        "format = \"session/1\"\n\n[planes.S]\nspacing_mm = [{:?}, {:?}]\n\n[planes.T]\nspacing_mm = [{:?}, {:?}]\n\
         {apex}\n[needle]\ndiameter_mm = {:?}\n",
        s[0], s[1], t[0], t[1], opts.needle_diameter_mm
    );
    write_text(&dir.join("session.toml"), &text)
}

/// Writes `appearance.json`: what the random appearance drew ([`Appearance`]).
pub(crate) fn write_appearance_json(dir: &Path, appearance: &Appearance) -> Result<(), SimError> {
    let text = serde_json::to_string_pretty(appearance).map_err(|e| SimError::Serialise {
        what: "appearance.json",
        why: e.to_string(),
    })?;
    write_text(&dir.join("appearance.json"), &text)
}

/// Writes `truth.json`: the calibration/1 document of `truth` plus `pivot_point_mm`
/// (in `B`) and `simulator` (seed, options; with a random appearance also
/// `"appearance": "appearance.json"`).
pub(crate) fn write_truth_json(
    dir: &Path,
    truth: &Calibration,
    pivot_point_mm: &Point3<f64>,
    opts: &SimOptions,
) -> Result<(), SimError> {
    let mut j = truth.to_json();
    let p = pivot_point_mm;
    j.extra
        .insert("pivot_point_mm".into(), serde_json::json!([p.x, p.y, p.z]));
    let options = serde_json::to_value(opts).map_err(|e| SimError::Serialise {
        what: "options",
        why: e.to_string(),
    })?;
    let mut simulator = serde_json::json!({
        "crate": "truscal-sim",
        "version": env!("CARGO_PKG_VERSION"),
        "seed": opts.seed,
        "labels": "true needle-axis pixels: S the tip, T the axis crossing the plane",
        "options": options,
    });
    if !opts.appearance.is_clean() {
        simulator["appearance"] = serde_json::json!("appearance.json");
    }
    j.extra.insert("simulator".into(), simulator);
    let text = serde_json::to_string_pretty(&j).map_err(|e| SimError::Serialise {
        what: "truth.json",
        why: e.to_string(),
    })?;
    write_text(&dir.join("truth.json"), &text)
}

struct Noise {
    rng: ChaCha8Rng,
    t: Option<Normal<f64>>,
    r: Option<Normal<f64>>,
    mm: Option<Normal<f64>>,
    deg: Option<Normal<f64>>,
}

impl Noise {
    fn new(seed: u64, n: &NoiseOptions) -> Self {
        let mk = |s: f64| {
            (s > 0.0 && s.is_finite())
                .then(|| Normal::new(0.0, s).ok())
                .flatten()
        };
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            t: mk(n.pose_translation_mm),
            r: mk(n.pose_rotation_deg.to_radians()),
            mm: mk(n.motor_mm),
            deg: mk(n.motor_deg),
        }
    }

    fn draw(&mut self, d: Option<Normal<f64>>) -> f64 {
        d.map(|d| d.sample(&mut self.rng)).unwrap_or(0.0)
    }

    fn pose(&mut self, p: &Isometry3<f64>) -> Isometry3<f64> {
        let dt = Vector3::new(self.draw(self.t), self.draw(self.t), self.draw(self.t));
        let dr = Vector3::new(self.draw(self.r), self.draw(self.r), self.draw(self.r));
        Isometry3::from_parts(
            Translation3::from(p.translation.vector + dt),
            p.rotation * UnitQuaternion::from_scaled_axis(dr),
        )
    }

    fn motors(&mut self, m: &MotorState) -> MotorState {
        MotorState {
            needle_mm: m.needle_mm + self.draw(self.mm),
            probe_mm: m.probe_mm + self.draw(self.mm),
            probe_deg: m.probe_deg + self.draw(self.deg),
        }
    }
}

fn pose_fields(p: &Isometry3<f64>, exact: bool) -> Vec<String> {
    let (t, q) = isometry_to_ros(p);
    let mut v: Vec<String> = t
        .iter()
        .map(|x| {
            if exact {
                format!("{x:?}")
            } else {
                format!("{x:.4}")
            }
        })
        .collect();
    v.extend(q.iter().map(|x| {
        if exact {
            format!("{x:?}")
        } else {
            format!("{x:.9}")
        }
    }));
    v
}

fn csv_writer(path: &Path) -> Result<csv::Writer<fs::File>, SimError> {
    csv::Writer::from_path(path).map_err(|source| SimError::Csv {
        path: path.to_path_buf(),
        source,
    })
}

fn csv_row(w: &mut csv::Writer<fs::File>, path: &Path, row: &[String]) -> Result<(), SimError> {
    w.write_record(row).map_err(|source| SimError::Csv {
        path: path.to_path_buf(),
        source,
    })
}

fn csv_flush(mut w: csv::Writer<fs::File>, path: &Path) -> Result<(), SimError> {
    w.flush().map_err(io_err(path))
}

/// The plane-frame elevation (mm) of the true tip at a state, per imaged plane.
pub(crate) type Elevations = Vec<(Plane, f64)>;

/// Writes the stage's recorded `poses.csv` (noisy) and `truth/<stage>/poses.csv` (exact,
/// plus `s_elevation_mm`, `t_elevation_mm`, `hard`).
pub(crate) fn write_poses(
    session: &Path,
    stage: &StagePlan,
    opts: &SimOptions,
    elevations: &[Elevations],
) -> Result<(), SimError> {
    let rec_path = session.join(&stage.name).join("poses.csv");
    let truth_dir = session.join("truth").join(&stage.name);
    create_dir(&truth_dir)?;
    let true_path = truth_dir.join("poses.csv");
    let mut noise = Noise::new(derive_seed(opts.seed, &stage.name, 2), &opts.noise);
    let mut rec = csv_writer(&rec_path)?;
    let mut tru = csv_writer(&true_path)?;
    let header: Vec<String> = POSE_COLUMNS.iter().map(|s| s.to_string()).collect();
    csv_row(&mut rec, &rec_path, &header)?;
    let mut th = header.clone();
    th.extend(["s_elevation_mm", "t_elevation_mm", "hard"].map(String::from));
    csv_row(&mut tru, &true_path, &th)?;
    for (k, s) in stage.states.iter().enumerate() {
        let time = s.frame as f64 * opts.stages.frame_interval_s;
        let img = |p: Plane| {
            if s.planes.contains(&p) {
                image_path(p, s.frame)
            } else {
                String::new()
            }
        };
        let row = |m: &MotorState, right: &Isometry3<f64>, left: &Isometry3<f64>, exact: bool| {
            let f = |x: f64, p: usize| {
                if exact {
                    format!("{x:?}")
                } else {
                    format!("{x:.p$}")
                }
            };
            let mut r = vec![
                s.frame.to_string(),
                format!("{time:.3}"),
                f(m.needle_mm, 4),
                f(m.probe_mm, 4),
                f(m.probe_deg, 4),
            ];
            r.extend(pose_fields(right, exact));
            r.extend(pose_fields(left, exact));
            r.push(img(Plane::S));
            r.push(img(Plane::T));
            r
        };
        let mut t = row(&s.motors, &s.right, &s.left, true);
        let elev = |p: Plane| {
            elevations
                .get(k)
                .and_then(|e| e.iter().find(|(q, _)| *q == p))
                .map(|(_, z)| format!("{z:?}"))
                .unwrap_or_default()
        };
        t.push(elev(Plane::S));
        t.push(elev(Plane::T));
        t.push(s.hard.names());
        csv_row(&mut tru, &true_path, &t)?;
        let m = noise.motors(&s.motors);
        let (r, l) = (noise.pose(&s.right), noise.pose(&s.left));
        csv_row(&mut rec, &rec_path, &row(&m, &r, &l, false))?;
    }
    csv_flush(rec, &rec_path)?;
    csv_flush(tru, &true_path)
}

/// One row of `labels.csv`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LabelRow {
    pub image: String,
    pub plane: Plane,
    pub axis_px: Option<[f64; 2]>,
}

/// Writes `labels.csv` (`image,plane,u,v`; empty `u, v` where not visible).
pub(crate) fn write_labels(dir: &Path, rows: &[LabelRow]) -> Result<PathBuf, SimError> {
    let path = dir.join("labels.csv");
    let mut w = csv_writer(&path)?;
    csv_row(&mut w, &path, &["image", "plane", "u", "v"].map(String::from))?;
    for r in rows {
        let (u, v) = match r.axis_px {
            Some([u, v]) => (format!("{u:?}"), format!("{v:?}")),
            None => (String::new(), String::new()),
        };
        csv_row(
            &mut w,
            &path,
            &[r.image.clone(), r.plane.as_str().to_string(), u, v],
        )?;
    }
    csv_flush(w, &path)?;
    Ok(path)
}

/// Writes one frame as an 8-bit grayscale PNG (fast compression).
pub(crate) fn write_png(path: &Path, img: &image::GrayImage) -> Result<(), SimError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let f = fs::File::create(path).map_err(io_err(path))?;
    let w = std::io::BufWriter::new(f);
    PngEncoder::new_with_quality(w, CompressionType::Fast, FilterType::Sub)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::L8,
        )
        .map_err(|source| SimError::Image {
            path: path.to_path_buf(),
            source,
        })
}
