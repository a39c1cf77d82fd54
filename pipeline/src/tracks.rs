//! Pixel tracks: the needle's axis points per stage, frame and plane, the single
//! in-memory form the calibration consumes, whether they come from a detector
//! (`tracks.csv`) or from labels (`<stage>/labels.csv`).
//!
//! Pixels `(u, v)` are (column, row) with pixel centres at integers, in the labels'
//! convention (points on the needle axis, not the brightest wall echo).
//!
//! Files read as tracks ([`read_tracks_file`]) are CSV with the columns
//! `image, plane, u, v` and optionally `stage, frame, score, chosen`:
//! - with a `stage` column (a `tracks.csv`: `stage,frame,plane,image,u,v,score,chosen`) each row
//!   names its stage;
//! - without one (a labels file) the file must be a stage folder's file of the session
//!   (e.g. `probe-rotation/labels.csv`) and belongs to that stage; to use every stage's
//!   own `labels.csv` at once, see [`Tracks::from_session_labels`];
//! - without a `frame` column the frame id is found from the image path in the stage's
//!   `poses.csv` (`s_image` for plane S, `t_image` for plane T).

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};

use truscal_geometry::Plane;

use crate::associate::Chosen;
use crate::atomic::write_atomic;
use crate::error::{PipelineError, Warning};
use crate::session::{read_csv, relative_path, CsvRow, CsvTable, Session, Stage};

/// The header of a `tracks.csv`: the spec's columns, then `chosen` (how the point was chosen
/// among the frame's candidates, see [`Chosen`]).
pub const TRACKS_HEADER: [&str; 8] = ["stage", "frame", "plane", "image", "u", "v", "score", "chosen"];

/// The `/`-separated text of an image path relative to a stage folder, as used in tracks.
pub fn image_key(rel: &Path) -> String {
    let parts: Vec<String> = rel.iter().map(|c| c.to_string_lossy().into_owned()).collect();
    parts.join("/")
}

/// One row of a `labels.csv`: the needle axis point in one image, or its absence.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// 1-based line in the labels file (the header is line 1).
    pub line: usize,
    /// The image, relative to the stage folder (normalised).
    pub image: PathBuf,
    /// The plane the point is in.
    pub plane: Plane,
    /// `(u, v)` in pixels; `None`: not visible in that frame.
    pub uv: Option<(f64, f64)>,
}

/// A stage's `labels.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    /// The labels file.
    pub file: PathBuf,
    /// Its rows in file order; at most one per (image, plane).
    pub labels: Vec<Label>,
}

impl Labels {
    /// The label of `image` (relative to the stage folder) in `plane`.
    pub fn get(&self, image: &Path, plane: Plane) -> Option<&Label> {
        self.labels.iter().find(|l| l.plane == plane && l.image == image)
    }
}

/// Parses the bytes of a `labels.csv` (`image,plane,u,v`); `file` only names it in messages.
pub fn parse_labels(bytes: &[u8], file: &Path) -> Result<(Labels, Vec<Warning>), PipelineError> {
    let table = read_csv(bytes, file)?;
    for col in ["image", "plane", "u", "v"] {
        table.require(col, "in a labels file")?;
    }
    let warnings = table.unknown_columns(&["image", "plane", "u", "v"]);
    let mut labels = Vec::with_capacity(table.records.len());
    let mut seen: HashMap<(PathBuf, Plane), usize> = HashMap::new();
    for row in table.rows() {
        let image = row.rel_path("image")?.ok_or_else(|| row.missing("image"))?;
        let plane = plane_of(&row)?;
        if let Some(first) = seen.insert((image.clone(), plane), row.line) {
            return Err(PipelineError::BadRow {
                path: file.to_path_buf(),
                line: row.line,
                message: format!(
                    "image {} plane {plane} already labelled on line {first}",
                    image_key(&image)
                ),
            });
        }
        labels.push(Label {
            line: row.line,
            image,
            plane,
            uv: uv_of(&row)?,
        });
    }
    Ok((
        Labels {
            file: file.to_path_buf(),
            labels,
        },
        warnings,
    ))
}

fn plane_of(row: &CsvRow<'_>) -> Result<Plane, PipelineError> {
    let s = row.text("plane").ok_or_else(|| row.missing("plane"))?;
    match s {
        "S" | "s" => Ok(Plane::S),
        "T" | "t" => Ok(Plane::T),
        _ => Err(row.bad_field("plane", format!("{s:?} is not a plane (S or T)"))),
    }
}

fn uv_of(row: &CsvRow<'_>) -> Result<Option<(f64, f64)>, PipelineError> {
    match (row.f64("u")?, row.f64("v")?) {
        (Some(u), Some(v)) => Ok(Some((u, v))),
        (None, None) => Ok(None),
        (Some(_), None) => Err(row.bad_field("v", "empty while u is set (both or neither)".into())),
        (None, Some(_)) => Err(row.bad_field("u", "empty while v is set (both or neither)".into())),
    }
}

/// One detection (or label): the needle's axis point in one image of one stage.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackPoint {
    /// The stage folder relative to the session, e.g. `"validation/combined"`.
    pub stage: String,
    /// The frame id (for a PLUS sequence, the frame index).
    pub frame: i64,
    /// The plane the point is in.
    pub plane: Plane,
    /// The image, relative to the stage folder, `/`-separated (see [`image_key`]).
    pub image: String,
    /// `(u, v)` in pixels; `None`: nothing found.
    pub uv: Option<(f64, f64)>,
    /// Detector confidence (higher is better), `None` for labels.
    pub score: Option<f64>,
    /// How the point was chosen among the frame's candidates (`None` for labels and files
    /// without a `chosen` column).
    pub chosen: Option<Chosen>,
}

/// A collection of track points with lookup by (stage, frame, plane) and (stage, image, plane).
///
/// Several points may share a frame (multi-spot mode); lookups return them in insertion order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tracks {
    points: Vec<TrackPoint>,
    by_frame: BTreeMap<String, BTreeMap<(i64, Plane), Vec<usize>>>,
    by_image: BTreeMap<String, BTreeMap<String, [Vec<usize>; 2]>>,
}

fn plane_index(p: Plane) -> usize {
    match p {
        Plane::S => 0,
        Plane::T => 1,
    }
}

impl Tracks {
    /// No points.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a point.
    pub fn push(&mut self, p: TrackPoint) {
        let i = self.points.len();
        let frames = self.by_frame.entry(p.stage.clone()).or_default();
        frames.entry((p.frame, p.plane)).or_default().push(i);
        let images = self.by_image.entry(p.stage.clone()).or_default();
        images.entry(p.image.clone()).or_default()[plane_index(p.plane)].push(i);
        self.points.push(p);
    }

    /// Sets every point of `stage`, frame id `frame`, `plane` to `uv` (pixels) with `score`;
    /// returns whether there was such a point.
    pub fn set_found(&mut self, stage: &str, frame: i64, plane: Plane, uv: (f64, f64), score: f64) -> bool {
        let Some(idx) = self.by_frame.get(stage).and_then(|m| m.get(&(frame, plane))) else {
            return false;
        };
        for &i in idx {
            if let Some(p) = self.points.get_mut(i) {
                p.uv = Some(uv);
                p.score = Some(score);
            }
        }
        !idx.is_empty()
    }

    /// All points in insertion order.
    pub fn points(&self) -> &[TrackPoint] {
        &self.points
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn pick<'a>(&'a self, idx: Option<&'a Vec<usize>>) -> impl Iterator<Item = &'a TrackPoint> + 'a {
        idx.into_iter().flatten().filter_map(|&i| self.points.get(i))
    }

    /// The points of `stage`, frame id `frame`, `plane`.
    pub fn at_frame<'a>(
        &'a self,
        stage: &str,
        frame: i64,
        plane: Plane,
    ) -> impl Iterator<Item = &'a TrackPoint> + 'a {
        self.pick(self.by_frame.get(stage).and_then(|m| m.get(&(frame, plane))))
    }

    /// The points of `stage`, image `image` (relative to the stage folder), `plane`.
    pub fn at_image<'a>(
        &'a self,
        stage: &str,
        image: &str,
        plane: Plane,
    ) -> impl Iterator<Item = &'a TrackPoint> + 'a {
        let key = relative_path(image)
            .map(|p| image_key(&p))
            .unwrap_or_else(|_| image.to_string());
        let idx = self
            .by_image
            .get(stage)
            .and_then(|m| m.get(&key))
            .map(|v| &v[plane_index(plane)]);
        self.pick(idx)
    }

    /// The points of `stage` in insertion order.
    pub fn of_stage<'a>(&'a self, stage: &'a str) -> impl Iterator<Item = &'a TrackPoint> + 'a {
        self.points.iter().filter(move |p| p.stage == stage)
    }

    /// The stages that have points, sorted.
    pub fn stages(&self) -> impl Iterator<Item = &str> {
        self.by_frame.keys().map(String::as_str)
    }

    /// The points as a `tracks.csv` (header [`TRACKS_HEADER`], insertion order).
    ///
    /// Numbers are written in Rust's shortest round-trip form, so reading back is exact.
    pub fn to_csv(&self) -> String {
        let mut w = csv::WriterBuilder::new()
            .terminator(csv::Terminator::Any(b'\n'))
            .from_writer(Vec::new());
        // Writing records to a Vec cannot fail.
        let _ = w.write_record(TRACKS_HEADER);
        let num = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
        for p in &self.points {
            let (u, v) = p.uv.unzip();
            let rec = [
                p.stage.clone(),
                p.frame.to_string(),
                p.plane.to_string(),
                p.image.clone(),
                num(u),
                num(v),
                num(p.score),
                p.chosen.map(|c| c.as_str().to_string()).unwrap_or_default(),
            ];
            let _ = w.write_record(&rec);
        }
        let bytes = w.into_inner().unwrap_or_default();
        String::from_utf8_lossy(&bytes).into_owned()
    }

    /// Writes the points as a `tracks.csv` to `path`, atomically.
    pub fn write_file(&self, path: &Path) -> Result<(), PipelineError> {
        write_atomic(path, self.to_csv().as_bytes())
    }

    /// Parses tracks from CSV bytes (see the module docs for the accepted columns).
    ///
    /// `default_stage` is the stage of rows without a `stage` value; `session` maps images to
    /// frame ids where there is no `frame` value. `file` only names the file in messages.
    pub fn parse(
        bytes: &[u8],
        file: &Path,
        session: Option<&Session>,
        default_stage: Option<&str>,
    ) -> Result<Self, PipelineError> {
        let table = read_csv(bytes, file)?;
        parse_tracks(&table, session, default_stage)
    }

    /// Track points from one stage's labels (no scores); labels whose image is in no row of the
    /// stage's `poses.csv` (`s_image` for S, `t_image` for T) are skipped with a warning.
    pub fn from_stage_labels(stage: &Stage) -> (Self, Vec<Warning>) {
        let mut tracks = Tracks::new();
        let mut warnings = Vec::new();
        let Some(labels) = &stage.labels else {
            return (tracks, warnings);
        };
        let index = frame_index(stage);
        for l in &labels.labels {
            let key = image_key(&l.image);
            match index.get(&(key.clone(), l.plane)) {
                Some(&frame) => tracks.push(TrackPoint {
                    stage: stage.name.clone(),
                    frame,
                    plane: l.plane,
                    image: key,
                    uv: l.uv,
                    score: None,
                    chosen: None,
                }),
                None => warnings.push(Warning::new(
                    &labels.file,
                    Some(l.line),
                    format!(
                        "image {key} (plane {}) is not in {}: label skipped",
                        l.plane,
                        poses_column(stage, l.plane)
                    ),
                )),
            }
        }
        (tracks, warnings)
    }

    /// Track points from every stage's own `labels.csv` (stages without one contribute none).
    pub fn from_session_labels(session: &Session) -> (Self, Vec<Warning>) {
        let mut tracks = Tracks::new();
        let mut warnings = Vec::new();
        for stage in &session.stages {
            let (t, w) = Tracks::from_stage_labels(stage);
            tracks.extend(t.points);
            warnings.extend(w);
        }
        (tracks, warnings)
    }
}

impl Extend<TrackPoint> for Tracks {
    fn extend<I: IntoIterator<Item = TrackPoint>>(&mut self, iter: I) {
        for p in iter {
            self.push(p);
        }
    }
}

impl FromIterator<TrackPoint> for Tracks {
    fn from_iter<I: IntoIterator<Item = TrackPoint>>(iter: I) -> Self {
        let mut t = Tracks::new();
        t.extend(iter);
        t
    }
}

fn poses_column(stage: &Stage, plane: Plane) -> String {
    let col = match plane {
        Plane::S => "s_image",
        Plane::T => "t_image",
    };
    format!("{} column {col}", stage.poses_file().display())
}

/// (image key, plane) -> frame id of one stage.
type FrameIndex = HashMap<(String, Plane), i64>;

/// (image key, plane) -> frame id, from a stage's `poses.csv` rows.
fn frame_index(stage: &Stage) -> FrameIndex {
    let mut index = HashMap::new();
    for r in &stage.rows {
        for plane in Plane::ALL {
            if let Some(img) = r.image(plane) {
                index.entry((image_key(img), plane)).or_insert(r.frame);
            }
        }
    }
    index
}

fn parse_tracks(
    table: &CsvTable,
    session: Option<&Session>,
    default_stage: Option<&str>,
) -> Result<Tracks, PipelineError> {
    for col in ["image", "plane", "u", "v"] {
        table.require(col, "in a tracks or labels file")?;
    }
    let mut indexes: HashMap<String, Option<FrameIndex>> = HashMap::new();
    let mut tracks = Tracks::new();
    for row in table.rows() {
        let stage = match (row.text("stage"), default_stage) {
            (Some(s), _) => s.trim_matches('/').to_string(),
            (None, Some(d)) => d.to_string(),
            (None, None) if table.has("stage") => return Err(row.missing("stage")),
            (None, None) => {
                return Err(PipelineError::NoStage {
                    path: table.path.clone(),
                })
            }
        };
        let plane = plane_of(&row)?;
        let raw_image = row.text("image").unwrap_or("");
        // Images relative to the stage folder are normalised; other names (a PLUS file) kept as is.
        let image = relative_path(raw_image)
            .map(|p| image_key(&p))
            .unwrap_or_else(|_| raw_image.to_string());
        let frame = match row.i64("frame")? {
            Some(f) => f,
            None => {
                if raw_image.is_empty() {
                    return Err(row.missing("frame"));
                }
                let index = indexes
                    .entry(stage.clone())
                    .or_insert_with(|| session.and_then(|s| s.stage(&stage)).map(frame_index));
                let Some(index) = index else {
                    return Err(PipelineError::BadRow {
                        path: table.path.clone(),
                        line: row.line,
                        message: format!(
                            "stage {stage:?} is not in the session: cannot find the frame of {image}"
                        ),
                    });
                };
                let found = index.get(&(image.clone(), plane)).copied();
                found.ok_or_else(|| PipelineError::BadRow {
                    path: table.path.clone(),
                    line: row.line,
                    message: format!(
                        "image {image} (plane {plane}) is in no row of stage {stage}'s poses.csv: cannot find its frame"
                    ),
                })?
            }
        };
        let score = row.f64("score")?;
        let chosen = match row.text("chosen") {
            None | Some("") => None,
            Some(t) => Some(Chosen::parse(t).ok_or_else(|| {
                row.bad_field(
                    "chosen",
                    format!("{t:?} is not a choice (frame, model, none or contradicts)"),
                )
            })?),
        };
        tracks.push(TrackPoint {
            stage,
            frame,
            plane,
            image,
            uv: uv_of(&row)?,
            score,
            chosen,
        });
    }
    Ok(tracks)
}

/// Reads a tracks file: a `tracks.csv` (with a `stage` column) or a labels-style file
/// (`image,plane,u,v`, no `stage` column) that is one stage folder's file of `session`.
///
/// A labels file outside every stage folder cannot tell its stage and is refused
/// ([`PipelineError::NoStage`]); use [`Tracks::from_session_labels`] for every stage's labels.
pub fn read_tracks_file(path: &Path, session: &Session) -> Result<Tracks, PipelineError> {
    let bytes = fs::read(path).map_err(|e| PipelineError::io(path, "read", e))?;
    let table = read_csv(&bytes, path)?;
    if table.has("stage") {
        return parse_tracks(&table, Some(session), None);
    }
    let canon = |p: &Path| fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let parent = canon(path.parent().unwrap_or(Path::new(".")));
    let stage = session.stages.iter().find(|s| canon(&s.dir) == parent);
    match stage {
        Some(s) => parse_tracks(&table, Some(session), Some(&s.name)),
        None => Err(PipelineError::NoStage {
            path: path.to_path_buf(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::load_session;

    fn session_dir() -> tempfile::TempDir {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path();
        fs::write(root.join("session.toml"), "format = \"session/1\"\n").expect("toml");
        let header = "frame,probe_deg,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,\
left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,t_image\n";
        let dir = root.join("probe-rotation");
        fs::create_dir_all(&dir).expect("mkdir");
        let mut poses = header.to_string();
        for (frame, img) in [(10, "T/a.png"), (11, "T/b.png"), (12, "")] {
            poses.push_str(&format!("{frame},1,0,0,0,0,0,0,1,0,0,0,0,0,0,1,{img}\n"));
        }
        fs::write(dir.join("poses.csv"), poses).expect("poses");
        fs::write(
            dir.join("labels.csv"),
            "image,plane,u,v\nT/b.png,T,3.5,4.25\nT/a.png,T,,\nT/zzz.png,T,1,1\n",
        )
        .expect("labels");
        tmp
    }

    fn point(
        stage: &str,
        frame: i64,
        plane: Plane,
        image: &str,
        uv: Option<(f64, f64)>,
        score: Option<f64>,
    ) -> TrackPoint {
        TrackPoint {
            stage: stage.into(),
            frame,
            plane,
            image: image.into(),
            uv,
            score,
            chosen: None,
        }
    }

    #[test]
    fn tracks_csv_round_trip_is_exact_and_lookups_work() {
        let tracks: Tracks = [
            point(
                "needle-translation",
                3,
                Plane::S,
                "S/0003.png",
                Some((412.81, 300.27)),
                Some(0.93),
            ),
            point(
                "needle-translation",
                3,
                Plane::S,
                "S/0003.png",
                Some((0.1 + 0.2, -1e-300)),
                Some(0.5),
            ),
            point("probe-rotation", 7, Plane::T, "T/0007.png", None, Some(0.02)),
            point(
                "validation/combined",
                -1,
                Plane::T,
                "a, \"quoted\".png",
                Some((1.0, 2.0)),
                None,
            ),
        ]
        .into_iter()
        .collect();
        let text = tracks.to_csv();
        assert!(text.starts_with(
            "stage,frame,plane,image,u,v,score,chosen\nneedle-translation,3,S,S/0003.png,412.81,300.27,0.93,\n"
        ));
        assert!(text.contains("probe-rotation,7,T,T/0007.png,,,0.02,\n"), "{text}");
        let back = Tracks::parse(text.as_bytes(), Path::new("tracks.csv"), None, None).expect("parse");
        assert_eq!(back.points(), tracks.points());
        assert_eq!(back.at_frame("needle-translation", 3, Plane::S).count(), 2);
        assert_eq!(back.at_frame("needle-translation", 3, Plane::T).count(), 0);
        let p = back
            .at_image("probe-rotation", "./T/0007.png", Plane::T)
            .next()
            .expect("by image");
        assert_eq!((p.frame, p.uv, p.score), (7, None, Some(0.02)));
        assert_eq!(
            back.stages().collect::<Vec<_>>(),
            ["needle-translation", "probe-rotation", "validation/combined"]
        );

        let tmp = tempfile::tempdir().expect("tempdir");
        let path = tmp.path().join("tracks.csv");
        tracks.write_file(&path).expect("write");
        let s = session_dir();
        let session = load_session(s.path()).expect("session");
        assert_eq!(
            read_tracks_file(&path, &session).expect("read").points(),
            tracks.points()
        );
    }

    #[test]
    fn labels_map_to_frames_through_poses() {
        let tmp = session_dir();
        let session = load_session(tmp.path()).expect("session");
        let (tracks, warnings) = Tracks::from_session_labels(&session);
        assert_eq!(tracks.len(), 2);
        let b = tracks
            .at_frame("probe-rotation", 11, Plane::T)
            .next()
            .expect("frame 11");
        assert_eq!(
            (b.image.as_str(), b.uv, b.score),
            ("T/b.png", Some((3.5, 4.25)), None)
        );
        let a = tracks
            .at_image("probe-rotation", "T/a.png", Plane::T)
            .next()
            .expect("a");
        assert_eq!((a.frame, a.uv), (10, None));
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        let w = warnings[0].to_string();
        assert!(
            w.contains("probe-rotation/labels.csv:4: image T/zzz.png (plane T) is not in"),
            "{w}"
        );

        // The same labels file read as a tracks file: strict, the unknown image is an error.
        let labels = tmp.path().join("probe-rotation/labels.csv");
        let e = read_tracks_file(&labels, &session)
            .expect_err("unknown image")
            .to_string();
        assert!(
            e.contains("probe-rotation/labels.csv:4: image T/zzz.png (plane T) is in no row"),
            "{e}"
        );
        fs::write(&labels, "image,plane,u,v\nT/b.png,T,3.5,4.25\n").expect("write");
        let t = read_tracks_file(&labels, &session).expect("labels as tracks");
        assert_eq!(
            t.points(),
            &[point(
                "probe-rotation",
                11,
                Plane::T,
                "T/b.png",
                Some((3.5, 4.25)),
                None
            )]
        );

        // A labels file outside every stage folder cannot tell its stage.
        let outside = tmp.path().join("labels.csv");
        fs::write(&outside, "image,plane,u,v\nT/b.png,T,1,2\n").expect("write");
        let e = read_tracks_file(&outside, &session)
            .expect_err("no stage")
            .to_string();
        assert!(e.contains("labels.csv: no stage column"), "{e}");
        // With a stage column but no frame column, frames come from poses.csv.
        fs::write(&outside, "stage,image,plane,u,v\nprobe-rotation,T/a.png,T,1,2\n").expect("write");
        assert_eq!(
            read_tracks_file(&outside, &session)
                .expect("stage column")
                .points()[0]
                .frame,
            10
        );
        fs::write(&outside, "stage,image,plane,u,v\nnope,T/a.png,T,1,2\n").expect("write");
        let e = read_tracks_file(&outside, &session)
            .expect_err("unknown stage")
            .to_string();
        assert!(
            e.contains("labels.csv:2: stage \"nope\" is not in the session"),
            "{e}"
        );
    }

    #[test]
    fn bad_tracks_name_file_line_and_column() {
        let parse = |text: &str| {
            Tracks::parse(text.as_bytes(), Path::new("out/tracks.csv"), None, None)
                .expect_err("bad")
                .to_string()
        };
        let h = "stage,frame,plane,image,u,v,score\n";
        let e = parse(&format!("{h}s,1,S,a.png,1,2,0.5\ns,x,S,a.png,1,2,0.5\n"));
        assert!(
            e.contains("out/tracks.csv:3: column frame: \"x\" is not an integer"),
            "{e}"
        );
        let e = parse(&format!("{h}s,1,S,a.png,nan,2,0.5\n"));
        assert!(
            e.contains("out/tracks.csv:2: column u: \"nan\" is not a finite number"),
            "{e}"
        );
        let e = parse(&format!("{h}s,1,Q,a.png,1,2,0.5\n"));
        assert!(
            e.contains("out/tracks.csv:2: column plane: \"Q\" is not a plane"),
            "{e}"
        );
        let e = parse(&format!("{h}s,1,S,a.png,,2,0.5\n"));
        assert!(
            e.contains("out/tracks.csv:2: column u: empty while v is set"),
            "{e}"
        );
        let e = parse(&format!("{h},1,S,a.png,1,2,0.5\n"));
        assert!(e.contains("out/tracks.csv:2: column stage: empty"), "{e}");
        let e = parse(&format!("{h}s,,S,,1,2,0.5\n"));
        assert!(e.contains("out/tracks.csv:2: column frame: empty"), "{e}");
        let e = parse("stage,frame,plane,image,u\ns,1,S,a.png,1\n");
        assert!(e.contains("out/tracks.csv:1: missing column v"), "{e}");
    }
}
