//! `truscal import mcap`: a ROS 2 bag (MCAP, rosbag2's default storage) to a session folder.
//!
//! The bag is read twice with the `mcap` crate's streaming reader, so memory stays flat in the
//! bag's length: the first pass decodes poses, TF, motor values and stage marks (CDR through
//! `cdr-encoding`) and notes each image's time without decoding it; the stationary windows are
//! then selected; the second pass decodes and writes only the images kept. Each channel's stored
//! schema is checked against the message struct before its first message is decoded.
//!
//! A bag that ends early (truncated, or a corrupt chunk) keeps what was read before the break;
//! `import.json` says where it stopped.

use std::cell::Cell;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;
use std::rc::Rc;
use std::sync::Arc;

use mcap::sans_io::LinearReaderOptions;
use truscal_geometry::Plane;

use super::error::ImportError;
use super::map::{
    ImportMap, PoseSource, DEFAULT_LEFT_TOPIC, DEFAULT_MOTOR_TOPIC, DEFAULT_RIGHT_TOPIC, DEFAULT_STAGE_TOPIC,
};
use super::recording::{
    check_stage_name, spans_from_marks, FrameId, FrameStamp, MotorSample, PoseSample, Recording,
};
use super::report::{ClockReport, SourceInfo, StreamUse, Truncation};
use super::ros_msgs::{self, CompressedImage, Image, JointState, PoseStamped, StringMsg, TfMessage};
use super::tf::TfBuffer;
use super::write::{FrameImage, SessionWriter};
use super::{finish_import, load_stage_csv, ImportOptions, ImportSummary, Provenance};

/// Largest record the reader accepts, bytes (guards allocations against corrupt lengths).
const MAX_RECORD_BYTES: usize = 1 << 30;

/// What a topic is read for.
#[derive(Debug, Clone, PartialEq)]
enum Role {
    /// PoseStamped of the left (`true`) or right flange.
    Pose(bool),
    /// TFMessage (static or moving).
    Tf(bool),
    /// Images of these planes (both when one capture holds both).
    Image(Vec<Plane>),
    /// JointState of the motors.
    Motors,
    /// String stage marks.
    Stage,
}

impl Role {
    fn types(&self) -> &'static [&'static str] {
        match self {
            Role::Pose(_) => &["geometry_msgs/msg/PoseStamped"],
            Role::Tf(_) => &["tf2_msgs/msg/TFMessage"],
            Role::Image(_) => &["sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"],
            Role::Motors => &["sensor_msgs/msg/JointState"],
            Role::Stage => &["std_msgs/msg/String"],
        }
    }

    fn describe(&self) -> String {
        match self {
            Role::Pose(true) => "left flange pose B_T_L".into(),
            Role::Pose(false) => "right flange pose B_T_R".into(),
            Role::Tf(true) => "static TF".into(),
            Role::Tf(false) => "TF".into(),
            Role::Image(p) => format!(
                "{} images",
                p.iter().map(|p| p.as_str()).collect::<Vec<_>>().join("+")
            ),
            Role::Motors => "motor values (JointState)".into(),
            Role::Stage => "stage marks".into(),
        }
    }
}

/// A topic the map asks for: role, MAP.toml key, and whether it must be in the bag.
#[derive(Debug, Clone)]
struct Wanted {
    roles: Vec<Role>,
    key: String,
    required: bool,
}

fn wanted_topics(map: &ImportMap, has_stage_file: bool) -> BTreeMap<String, Wanted> {
    let mut w: BTreeMap<String, Wanted> = BTreeMap::new();
    let mut add = |topic: String, role: Role, key: &str, required: bool| {
        let e = w.entry(topic).or_insert_with(|| Wanted {
            roles: Vec::new(),
            key: key.to_string(),
            required: false,
        });
        e.required |= required;
        if let (Role::Image(p), Some(Role::Image(have))) =
            (&role, e.roles.iter_mut().find(|r| matches!(r, Role::Image(_))))
        {
            have.extend(p);
        } else if !e.roles.contains(&role) {
            e.roles.push(role);
        }
    };
    for (left, name) in [(true, "left"), (false, "right")] {
        match map.pose_source(left) {
            PoseSource::PoseStamped { topic } => add(topic, Role::Pose(left), &format!("{name}.topic"), true),
            PoseSource::Tf {
                topic, static_topic, ..
            } => {
                add(topic, Role::Tf(false), &format!("{name}.topic"), false);
                add(
                    static_topic,
                    Role::Tf(true),
                    &format!("{name}.tf_static_topic"),
                    false,
                );
            }
        }
    }
    for (plane, key) in [(Plane::S, "planes.S.topic"), (Plane::T, "planes.T.topic")] {
        add(
            map.image_topic(plane),
            Role::Image(vec![plane]),
            key,
            map.plane(plane).topic.is_some(),
        );
    }
    if !map.motors.topic.is_empty() {
        add(
            map.motors.topic.clone(),
            Role::Motors,
            "motors.topic",
            map.motors.topic != DEFAULT_MOTOR_TOPIC,
        );
    }
    if !has_stage_file {
        let t = map
            .stages
            .topic
            .clone()
            .unwrap_or_else(|| DEFAULT_STAGE_TOPIC.into());
        add(t, Role::Stage, "stages.topic", true);
    }
    w
}

/// Counts the bytes read from the file (where a broken bag stopped).
struct Counting<R> {
    inner: R,
    count: Rc<Cell<u64>>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.set(self.count.get() + n as u64);
        Ok(n)
    }
}

type Messages = mcap::io::MessageReader<Counting<BufReader<File>>>;

fn open(path: &Path) -> Result<(Messages, Rc<Cell<u64>>), ImportError> {
    let file = File::open(path).map_err(|e| ImportError::io(path, "read", e))?;
    let count = Rc::new(Cell::new(0));
    let src = Counting {
        inner: BufReader::with_capacity(1 << 16, file),
        count: count.clone(),
    };
    let opts = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(MAX_RECORD_BYTES);
    Ok((mcap::io::MessageReader::new_with_options(src, opts), count))
}

/// Per channel: checked once; `Err` is the message for an unusable channel.
fn check_channel(path: &Path, ch: &mcap::Channel<'_>, roles: &[Role]) -> Result<&'static str, ImportError> {
    let (name, enc, data) = match &ch.schema {
        Some(s) => (s.name.as_str(), s.encoding.as_str(), s.data.as_ref()),
        None => ("", "", &[][..]),
    };
    let mut found = None;
    for role in roles {
        let unknown = |why: String| {
            ImportError::UnknownMessageType {
            path: path.to_path_buf(),
            topic: ch.topic.clone(),
            detail: format!(
                "message type {name:?} (encoding {:?}) cannot be used as {}; expected {} with CDR encoding{why}",
                ch.message_encoding,
                role.describe(),
                role.types().join(" or ")
            ),
        }
        };
        let Some(ty) = role.types().iter().find(|t| **t == name) else {
            return Err(unknown(String::new()));
        };
        if ch.message_encoding != "cdr" {
            return Err(unknown(String::new()));
        }
        if enc == "ros2msg" {
            let text = String::from_utf8_lossy(data);
            ros_msgs::check_schema(ty, &text).map_err(|e| unknown(format!(" ({e})")))?;
        }
        found = Some(*ty);
    }
    let Some(ty) = found else {
        return Err(ImportError::content(path, format!("topic {}: no role", ch.topic)));
    };
    Ok(ty)
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// What the first pass gathered.
struct FirstPass {
    rec: Recording,
    streams: Vec<StreamUse>,
    truncated: Option<Truncation>,
    /// Per image topic: its planes, and (log - stamp) values.
    image_lag: BTreeMap<String, Vec<f64>>,
    /// Per pose topic: (log - stamp) values.
    pose_lag: BTreeMap<String, Vec<f64>>,
    frame_ids: BTreeMap<Plane, String>,
}

fn time_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn first_pass(
    path: &Path,
    map: &ImportMap,
    wanted: &BTreeMap<String, Wanted>,
) -> Result<FirstPass, ImportError> {
    let (reader, count) = open(path)?;
    let mut rec = Recording::default();
    let mut tf = TfBuffer::default();
    let mut marks = Vec::new();
    let mut checked: HashMap<u16, &'static str> = HashMap::new();
    let mut counts: BTreeMap<String, (String, usize)> = BTreeMap::new();
    let mut ordinals: HashMap<String, u64> = HashMap::new();
    let mut image_lag: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut pose_lag: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut frame_ids = BTreeMap::new();
    let mut truncated = None;
    let mut last_log = None;
    let motor_scale = if map.motors.units == "si" {
        (1000.0, 1.0f64.to_degrees())
    } else {
        (1.0, 1.0)
    };
    for msg in reader {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                truncated = Some(Truncation {
                    at_byte: count.get(),
                    last_time_s: last_log,
                    message: e.to_string(),
                });
                break;
            }
        };
        let ch: Arc<mcap::Channel<'static>> = msg.channel.clone();
        let Some(w) = wanted.get(&ch.topic) else { continue };
        let ty = match checked.get(&ch.id) {
            Some(t) => *t,
            None => {
                let t = check_channel(path, &ch, &w.roles)?;
                checked.insert(ch.id, t);
                t
            }
        };
        let log = time_s(msg.log_time);
        last_log = Some(log);
        let entry = counts
            .entry(ch.topic.clone())
            .or_insert_with(|| (ty.to_string(), 0));
        entry.1 += 1;
        let bad = |message: String| ImportError::Decode {
            path: path.to_path_buf(),
            topic: ch.topic.clone(),
            time_s: log,
            message,
        };
        let data = msg.data.as_ref();
        for role in &w.roles {
            match role {
                Role::Pose(left) => {
                    let m: PoseStamped = ros_msgs::decode(data).map_err(bad)?;
                    let t = m.header.stamp.seconds().unwrap_or(log);
                    pose_lag.entry(ch.topic.clone()).or_default().push(log - t);
                    let pose = m.pose.isometry(map.position_scale_mm(*left)).map_err(bad)?;
                    let s = PoseSample { t_s: t, pose };
                    if *left {
                        rec.left.push(s)
                    } else {
                        rec.right.push(s)
                    }
                }
                Role::Tf(is_static) => {
                    let m: TfMessage = ros_msgs::decode(data).map_err(bad)?;
                    for tr in &m.transforms {
                        let t = tr.header.stamp.seconds().unwrap_or(log);
                        // kept in the bag's unit; each side's chain is scaled to mm below
                        let pose = tr.transform.isometry(1.0).map_err(bad)?;
                        tf.add(&tr.header.frame_id, &tr.child_frame_id, t, pose, *is_static);
                        if !is_static {
                            pose_lag.entry(ch.topic.clone()).or_default().push(log - t);
                        }
                    }
                }
                Role::Image(planes) => {
                    // header only: the pixels are decoded in the second pass, for kept frames
                    let header: ros_msgs::Header = ros_msgs::decode(data).map_err(bad)?;
                    let t = header.stamp.seconds().unwrap_or(log);
                    image_lag.entry(ch.topic.clone()).or_default().push(log - t);
                    let n = ordinals.entry(ch.topic.clone()).or_insert(0);
                    for p in planes {
                        frame_ids.entry(*p).or_insert_with(|| header.frame_id.clone());
                        rec.frames.push(FrameStamp {
                            plane: *p,
                            t_s: t,
                            id: FrameId(*n * 2 + u64::from(*p == Plane::T)),
                        });
                    }
                    *n += 1;
                }
                Role::Motors => {
                    let m: JointState = ros_msgs::decode(data).map_err(bad)?;
                    let t = m.header.stamp.seconds().unwrap_or(log);
                    let get = |name: &str| {
                        m.name
                            .iter()
                            .position(|n| n == name)
                            .and_then(|i| m.position.get(i).copied())
                    };
                    rec.motors.push(MotorSample {
                        t_s: t,
                        needle_mm: get(&map.motors.needle).map(|v| v * motor_scale.0),
                        probe_mm: get(&map.motors.probe_translation).map(|v| v * motor_scale.0),
                        probe_deg: get(&map.motors.probe_rotation).map(|v| v * motor_scale.1),
                    });
                }
                Role::Stage => {
                    let m: StringMsg = ros_msgs::decode(data).map_err(bad)?;
                    let name = m.data.trim();
                    if !(name.is_empty() || name == "-") {
                        check_stage_name(name)
                            .map_err(|e| bad(format!("{e}: publish one of these names")))?;
                    }
                    marks.push((log, name.to_string()));
                }
            }
        }
    }
    for (topic, w) in wanted {
        if counts.contains_key(topic) || w.roles.iter().any(|r| matches!(r, Role::Tf(_))) {
            continue;
        }
        if w.required {
            let available = counts_or_channels(path)?;
            return Err(ImportError::MissingTopic {
                path: path.to_path_buf(),
                topic: topic.clone(),
                detail: format!(
                    "({}) is not in the bag; it has: {available}. Name the right topic in MAP.toml ({})",
                    w.roles.iter().map(Role::describe).collect::<Vec<_>>().join(", "),
                    w.key
                ),
            });
        }
    }
    for (left, side) in [(true, "left"), (false, "right")] {
        if let PoseSource::Tf { parent, child, .. } = map.pose_source(left) {
            let samples = tf.chain(&parent, &child).map_err(|e| ImportError::Content {
                path: path.to_path_buf(),
                message: format!("{side} flange: {e}; set {side}.tf_parent / {side}.tf_child in MAP.toml"),
            })?;
            let scale = map.position_scale_mm(left);
            let samples = samples
                .into_iter()
                .map(|mut p| {
                    p.pose.translation.vector *= scale;
                    p
                })
                .collect();
            if left {
                rec.left = samples
            } else {
                rec.right = samples
            }
        }
    }
    rec.stages = spans_from_marks(marks);
    let streams = counts
        .into_iter()
        .map(|(topic, (ty, n))| StreamUse {
            role: wanted
                .get(&topic)
                .map(|w| w.roles.iter().map(Role::describe).collect::<Vec<_>>().join(", "))
                .unwrap_or_default(),
            name: topic,
            message_type: ty,
            messages: n,
        })
        .collect();
    Ok(FirstPass {
        rec,
        streams,
        truncated,
        image_lag,
        pose_lag,
        frame_ids,
    })
}

/// The bag's channels as `topic (type)`, for a missing-topic message.
fn counts_or_channels(path: &Path) -> Result<String, ImportError> {
    let (reader, _) = open(path)?;
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    for msg in reader {
        let Ok(m) = msg else { break };
        seen.entry(m.channel.topic.clone()).or_insert_with(|| {
            m.channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default()
        });
    }
    Ok(if seen.is_empty() {
        "no messages".into()
    } else {
        seen.iter()
            .map(|(t, ty)| format!("{t} ({ty})"))
            .collect::<Vec<_>>()
            .join(", ")
    })
}

/// The image-to-pose clock offset: given, or estimated from the header stamps against the log
/// times (`median(log - stamp)` of the pose topics minus that of the image topics).
fn clock(map: &ImportMap, fp: &mut FirstPass) -> ClockReport {
    let mut per_stream = BTreeMap::new();
    let mut img = Vec::new();
    let mut pose = Vec::new();
    for (t, v) in fp.image_lag.iter_mut() {
        if let Some(m) = median(v) {
            per_stream.insert(t.clone(), m);
            img.push(m);
        }
    }
    for (t, v) in fp.pose_lag.iter_mut() {
        if let Some(m) = median(v) {
            per_stream.insert(t.clone(), m);
            pose.push(m);
        }
    }
    let estimate = match (median(&mut img), median(&mut pose)) {
        (Some(i), Some(p)) => Some(i - p),
        _ => None,
    };
    let (method, applied) = match (map.clock.image_offset_s, estimate) {
        (Some(x), _) => ("given in MAP.toml ([clock] image_offset_s)".to_string(), x),
        (None, Some(e)) if e.abs() >= map.clock.min_offset_s => (
            format!(
                "estimated from header stamps against the recorder's log times (|{e:.3}| s >= min_offset_s {} s: applied)",
                map.clock.min_offset_s
            ),
            e,
        ),
        (None, Some(e)) => (
            format!(
                "estimated from header stamps against the recorder's log times ({e:.4} s < min_offset_s {} s: latency, not applied)",
                map.clock.min_offset_s
            ),
            0.0,
        ),
        (None, None) => ("no estimate (no stamped image and pose messages)".to_string(), 0.0),
    };
    ClockReport {
        method,
        estimated_offset_s: estimate,
        applied_offset_s: applied,
        per_stream_s: per_stream,
    }
}

fn second_pass(path: &Path, map: &ImportMap, writer: &mut SessionWriter) -> Result<(), ImportError> {
    let image_topics: BTreeMap<String, Vec<Plane>> =
        [Plane::S, Plane::T]
            .into_iter()
            .fold(BTreeMap::new(), |mut m, p| {
                m.entry(map.image_topic(p)).or_insert_with(Vec::new).push(p);
                m
            });
    let (reader, _) = open(path)?;
    let mut ordinals: HashMap<String, u64> = HashMap::new();
    let mut left = writer.planned();
    for msg in reader {
        if left == 0 {
            break;
        }
        let Ok(msg) = msg else { break };
        let Some(planes) = image_topics.get(&msg.channel.topic) else {
            continue;
        };
        let n = ordinals.entry(msg.channel.topic.clone()).or_insert(0);
        let ids: Vec<FrameId> = planes
            .iter()
            .map(|p| FrameId(*n * 2 + u64::from(*p == Plane::T)))
            .filter(|id| writer.wants(*id))
            .collect();
        *n += 1;
        if ids.is_empty() {
            continue;
        }
        let bad = |message: String| ImportError::Decode {
            path: path.to_path_buf(),
            topic: msg.channel.topic.clone(),
            time_s: time_s(msg.log_time),
            message,
        };
        let is_raw = msg
            .channel
            .schema
            .as_ref()
            .is_some_and(|s| s.name == "sensor_msgs/msg/Image");
        let frame: FrameImage = if is_raw {
            let m: Image<'_> = ros_msgs::decode(&msg.data).map_err(bad)?;
            ros_msgs::image_frame(&m).map_err(bad)?
        } else {
            let m: CompressedImage<'_> = ros_msgs::decode(&msg.data).map_err(bad)?;
            ros_msgs::compressed_frame(&m).map_err(bad)?
        };
        for id in ids {
            writer.put(id, &frame).map_err(bad)?;
            left -= 1;
        }
    }
    Ok(())
}

/// Imports the bag `bag` into the session folder `out`.
pub fn import_mcap(bag: &Path, opts: &ImportOptions) -> Result<ImportSummary, ImportError> {
    let map = ImportMap::load(opts.map.as_deref())?;
    let stage_file = map.stages.csv.is_some() || map.stages.all.is_some();
    let wanted = wanted_topics(&map, stage_file);
    let mut fp = first_pass(bag, &map, &wanted)?;
    if stage_file {
        fp.rec.stages = load_stage_csv(&map, &fp.rec)?;
    }
    let clock = clock(&map, &mut fp);
    for f in &mut fp.rec.frames {
        f.t_s += clock.applied_offset_s;
    }
    fp.rec.sort();
    if fp.rec.left.is_empty() || fp.rec.right.is_empty() {
        let which = if fp.rec.left.is_empty() { "left" } else { "right" };
        let default = if which == "left" {
            DEFAULT_LEFT_TOPIC
        } else {
            DEFAULT_RIGHT_TOPIC
        };
        return Err(ImportError::content(
            bag,
            format!(
                "no {which} flange poses read ({}; default {default}): name the source in MAP.toml [{which}]",
                map.pose_source(which == "left").describe()
            ),
        ));
    }
    let source = SourceInfo {
        truncated: fp.truncated.clone(),
        ..SourceInfo::of("mcap", &[bag])
    };
    let frame_ids = std::mem::take(&mut fp.frame_ids);
    let provenance = Provenance {
        source,
        streams: fp.streams.clone(),
        clock,
        frame_ids,
    };
    finish_import(bag, &map, opts, &fp.rec, provenance, |w| {
        second_pass(bag, &map, w)
    })
}
