//! The ROS 2 messages an import reads, as serde structs decoded from CDR by `cdr-encoding`, the
//! check of a bag's stored `ros2msg` schema against them, and the conversion of image messages
//! to gray frames.
//!
//! Units as ROS has them (REP 103): positions in metres, angles in radians, times as
//! `sec`/`nanosec`. The importer converts to the session's millimetres and degrees.

use byteorder::{BigEndian, LittleEndian};
use image::{DynamicImage, GrayImage, ImageBuffer, Luma, RgbImage};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;

use super::write::FrameImage;

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

impl Time {
    /// Seconds as `f64`; `None` for the zero stamp (unset).
    pub fn seconds(&self) -> Option<f64> {
        (self.sec != 0 || self.nanosec != 0).then(|| f64::from(self.sec) + f64::from(self.nanosec) * 1e-9)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Deserialize)]
pub struct Header {
    /// Time stamp.
    pub stamp: Time,
    /// Frame id.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point` and `Vector3` (m).
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Xyz {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Quat {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Pose` and `Transform` (same layout: a position and a rotation).
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Pose {
    /// Position (m).
    pub position: Xyz,
    /// Orientation.
    pub orientation: Quat,
}

impl Pose {
    /// The isometry, positions scaled by `mm_per_unit`; `Err` for a quaternion that is not unit
    /// (norm off by more than 1e-3) or not finite.
    pub fn isometry(&self, mm_per_unit: f64) -> Result<Isometry3<f64>, String> {
        let Quat { x, y, z, w } = self.orientation;
        let p = self.position;
        let n = (x * x + y * y + z * z + w * w).sqrt();
        if !(n.is_finite()
            && (n - 1.0).abs() <= 1e-3
            && p.x.is_finite()
            && p.y.is_finite()
            && p.z.is_finite())
        {
            return Err(format!(
                "pose ({}, {}, {}) / quaternion ({x}, {y}, {z}, {w}) is not finite or not unit",
                p.x, p.y, p.z
            ));
        }
        Ok(Isometry3::from_parts(
            Translation3::new(p.x * mm_per_unit, p.y * mm_per_unit, p.z * mm_per_unit),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        ))
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Deserialize)]
pub struct PoseStamped {
    /// Header.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` (parent) `_T_` `child_frame_id`.
#[derive(Debug, Clone, Deserialize)]
pub struct TransformStamped {
    /// Header (the parent frame id).
    pub header: Header,
    /// The child frame id.
    pub child_frame_id: String,
    /// The transform (translation, rotation: the layout of a Pose).
    pub transform: Pose,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, Deserialize)]
pub struct Image<'a> {
    /// Header.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`mono8`, `mono16`, `rgb8`, `bgr8`, ...).
    pub encoding: String,
    /// Whether 16-bit data is big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixels.
    #[serde(borrow)]
    pub data: &'a [u8],
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, Deserialize)]
pub struct CompressedImage<'a> {
    /// Header.
    pub header: Header,
    /// `png`, `jpeg`, or image_transport's `mono8; png compressed ...`.
    pub format: String,
    /// The compressed bytes.
    #[serde(borrow)]
    pub data: &'a [u8],
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Deserialize)]
pub struct JointState {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (m or rad).
    pub position: Vec<f64>,
    /// Velocities (unused).
    pub velocity: Vec<f64>,
    /// Efforts (unused).
    pub effort: Vec<f64>,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

/// Decodes a CDR message with its 4-byte encapsulation header (CDR little or big endian).
pub fn decode<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, String> {
    let (head, body) = bytes
        .split_at_checked(4)
        .ok_or_else(|| format!("{} bytes: shorter than the CDR encapsulation header", bytes.len()))?;
    let r = match (head[0], head[1]) {
        (0, 1) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (0, 0) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (a, b) => {
            return Err(format!(
                "CDR encapsulation {a:#04x} {b:#04x} is not plain CDR (little or big endian)"
            ))
        }
    };
    r.map(|(v, _)| v)
        .map_err(|e| format!("not a valid CDR message of this type: {e}"))
}

/// The message types an import reads, with the top-level fields of their ROS 2 definitions.
pub const TYPES: [(&str, &[&str]); 7] = [
    ("geometry_msgs/msg/PoseStamped", &["Header header", "Pose pose"]),
    ("tf2_msgs/msg/TFMessage", &["TransformStamped[] transforms"]),
    (
        "sensor_msgs/msg/Image",
        &[
            "Header header",
            "uint32 height",
            "uint32 width",
            "string encoding",
            "uint8 is_bigendian",
            "uint32 step",
            "uint8[] data",
        ],
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        &["Header header", "string format", "uint8[] data"],
    ),
    (
        "sensor_msgs/msg/JointState",
        &[
            "Header header",
            "string[] name",
            "float64[] position",
            "float64[] velocity",
            "float64[] effort",
        ],
    ),
    ("std_msgs/msg/String", &["string data"]),
    (
        "std_msgs/msg/Header",
        &["builtin_interfaces/Time stamp", "string frame_id"],
    ),
];

/// Checks a stored `ros2msg` schema of type `name` against the fields the struct decodes:
/// same field names and base types, in order (package prefixes and comments ignored).
pub fn check_schema(name: &str, text: &str) -> Result<(), String> {
    let Some((_, fields)) = TYPES.iter().find(|(t, _)| *t == name) else {
        return Err(format!("type {name} is not one truscal reads"));
    };
    let norm = |ty: &str| ty.rsplit('/').next().unwrap_or(ty).to_string();
    let found: Vec<(String, String)> = text
        .lines()
        .take_while(|l| !l.starts_with("===="))
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            let ty = it.next()?;
            let field = it.next()?;
            // constants (`uint8 X=1`, `uint8 X = 1`) are no fields
            (!field.contains('=') && !it.next().is_some_and(|t| t.starts_with('=')))
                .then(|| (norm(ty), field.to_string()))
        })
        .collect();
    let want: Vec<(String, String)> = fields
        .iter()
        .map(|f| {
            let (ty, n) = f.split_once(' ').unwrap_or((f, ""));
            (norm(ty), n.to_string())
        })
        .collect();
    if found == want {
        Ok(())
    } else {
        let show = |v: &[(String, String)]| {
            v.iter()
                .map(|(t, n)| format!("{t} {n}"))
                .collect::<Vec<_>>()
                .join("; ")
        };
        Err(format!(
            "its stored definition has fields [{}], truscal reads [{}]",
            show(&found),
            show(&want)
        ))
    }
}

/// A `sensor_msgs/msg/Image` as a gray frame: `mono8`/`8UC1` and `mono16`/`16UC1` as they are,
/// `rgb8`/`bgr8`/`rgba8`/`bgra8` converted to luma.
pub fn image_frame(img: &Image<'_>) -> Result<FrameImage, String> {
    let (w, h) = (img.width as usize, img.height as usize);
    let bpp = match img.encoding.as_str() {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        other => {
            return Err(format!(
                "image encoding {other:?} cannot be decoded (mono8, mono16, rgb8, bgr8, rgba8, bgra8 can): \
                 republish the images in one of those, or as CompressedImage png"
            ))
        }
    };
    let step = img.step as usize;
    let row = w.checked_mul(bpp).ok_or("image width overflows")?;
    if step < row || step.checked_mul(h).is_none_or(|n| n > img.data.len()) || w == 0 || h == 0 {
        return Err(format!(
            "{w} x {h} {} image with step {step} needs {} bytes, has {}",
            img.encoding,
            step.saturating_mul(h),
            img.data.len()
        ));
    }
    let rows = img.data.chunks_exact(step).take(h);
    Ok(match bpp {
        1 => FrameImage::Gray8(
            GrayImage::from_raw(
                img.width,
                img.height,
                rows.flat_map(|r| &r[..row]).copied().collect(),
            )
            .ok_or("bad size")?,
        ),
        2 => {
            let px: Vec<u16> = rows
                .flat_map(|r| r[..row].chunks_exact(2))
                .map(|b| {
                    if img.is_bigendian != 0 {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    }
                })
                .collect();
            FrameImage::Gray16(
                ImageBuffer::<Luma<u16>, _>::from_raw(img.width, img.height, px).ok_or("bad size")?,
            )
        }
        _ => {
            let bgr = img.encoding.starts_with("bgr");
            let px: Vec<u8> = rows
                .flat_map(|r| r[..row].chunks_exact(bpp))
                .flat_map(|p| {
                    if bgr {
                        [p[2], p[1], p[0]]
                    } else {
                        [p[0], p[1], p[2]]
                    }
                })
                .collect();
            let rgb = RgbImage::from_raw(img.width, img.height, px).ok_or("bad size")?;
            FrameImage::Gray8(DynamicImage::ImageRgb8(rgb).to_luma8())
        }
    })
}

/// A `sensor_msgs/msg/CompressedImage` (png or jpeg) as a gray frame (16-bit png stays 16-bit).
pub fn compressed_frame(img: &CompressedImage<'_>) -> Result<FrameImage, String> {
    let fmt = img.format.to_ascii_lowercase();
    let kind = if fmt.contains("png") {
        image::ImageFormat::Png
    } else if fmt.contains("jpeg") || fmt.contains("jpg") {
        image::ImageFormat::Jpeg
    } else {
        return Err(format!(
            "compressed format {:?} cannot be decoded (png and jpeg can)",
            img.format
        ));
    };
    let d = image::load_from_memory_with_format(img.data, kind)
        .map_err(|e| format!("{:?} data does not decode: {e}", img.format))?;
    Ok(match d {
        DynamicImage::ImageLuma8(g) => FrameImage::Gray8(g),
        DynamicImage::ImageLuma16(g) => FrameImage::Gray16(g),
        other => FrameImage::Gray8(other.to_luma8()),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn schema_check_accepts_ros_definitions_and_names_a_mismatch() {
        let pose = "# A Pose with reference coordinate frame and timestamp\n\nstd_msgs/Header header\nPose pose\n\
                    ================================================================================\nMSG: std_msgs/Header\n";
        assert!(check_schema("geometry_msgs/msg/PoseStamped", pose).is_ok());
        let img = "uint8 BIG=1 # a constant\nstd_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
                   uint8 is_bigendian\nuint32 step\nuint8[] data\n";
        assert!(check_schema("sensor_msgs/msg/Image", img).is_ok());
        let e = check_schema(
            "geometry_msgs/msg/PoseStamped",
            "Header header\nPoseWithCovariance pose\n",
        )
        .unwrap_err();
        assert!(e.contains("PoseWithCovariance pose"), "{e}");
    }

    #[test]
    fn cdr_header_and_truncation_are_errors() {
        assert!(decode::<StringMsg>(&[0, 1]).unwrap_err().contains("shorter"));
        assert!(decode::<StringMsg>(&[0, 3, 0, 0, 1, 0, 0, 0])
            .unwrap_err()
            .contains("encapsulation"));
        // "hi": length 3 (with the terminator), little endian
        let ok = [0u8, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0];
        assert_eq!(decode::<StringMsg>(&ok).unwrap().data, "hi");
        assert!(decode::<StringMsg>(&ok[..9]).is_err());
    }

    #[test]
    fn image_encodings_convert_to_gray() {
        let header = Header {
            stamp: Time { sec: 1, nanosec: 0 },
            frame_id: "f".into(),
        };
        let data = [10u8, 20, 30, 0, 40, 50, 60, 0];
        let img = Image {
            header: header.clone(),
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 4,
            data: &data,
        };
        let FrameImage::Gray8(g) = image_frame(&img).unwrap() else {
            panic!("8-bit")
        };
        assert_eq!(g.as_raw(), &[10, 20, 30, 40, 50, 60]);
        let be = [1u8, 2, 3, 4];
        let img16 = Image {
            encoding: "mono16".into(),
            is_bigendian: 1,
            width: 2,
            height: 1,
            step: 4,
            data: &be,
            header: header.clone(),
        };
        let FrameImage::Gray16(g) = image_frame(&img16).unwrap() else {
            panic!("16-bit")
        };
        assert_eq!(g.as_raw(), &[0x0102, 0x0304]);
        let bgr = [0u8, 0, 255, 255, 0, 0];
        let rgb = [255u8, 0, 0, 0, 0, 255];
        let as_gray = |enc: &str, d: &[u8]| match image_frame(&Image {
            encoding: enc.into(),
            width: 2,
            height: 1,
            step: 6,
            data: d,
            is_bigendian: 0,
            header: header.clone(),
        }) {
            Ok(FrameImage::Gray8(g)) => g.into_raw(),
            other => panic!("{other:?}"),
        };
        assert_eq!(as_gray("bgr8", &bgr), as_gray("rgb8", &rgb));
        let bad = Image {
            encoding: "yuv422".into(),
            ..img.clone()
        };
        assert!(image_frame(&bad).unwrap_err().contains("yuv422"));
        let short = Image { step: 40, ..img };
        assert!(image_frame(&short).unwrap_err().contains("needs 80 bytes"));
    }
}
