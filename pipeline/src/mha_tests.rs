//! Tests of [`super`], kept apart to keep `mha.rs` short.

#![allow(clippy::unwrap_used)]

use super::*;
use flate2::write::ZlibEncoder;
use flate2::Compression;
use std::io::Write;

const W: u32 = 5;
const H: u32 = 4;
const N: usize = 3;

fn pixels() -> Vec<u8> {
    (0..W as usize * H as usize * N)
        .map(|i| (i * 7 % 251) as u8)
        .collect()
}

fn header(orient: &str, compressed: Option<usize>) -> String {
    let mut s = String::from("ObjectType = Image\nNDims = 3\nBinaryData = True\n");
    match compressed {
        Some(n) => s += &format!("CompressedData = True\nCompressedDataSize = {n}\n"),
        None => s += "CompressedData = False\n",
    }
    for i in 0..N {
        s += &format!(
            "Seq_Frame{i:04}_ProbeToReferenceTransform = 1 0 0 {}.5 0 1 0 0 0 0 1 0 0 0 0 1 \n",
            i
        );
        s += &format!(
            "Seq_Frame{i:04}_ProbeToReferenceTransformStatus = {}\n",
            ["OK", "INVALID", "OK"][i]
        );
        s += &format!("Seq_Frame{i:04}_ProbeRotation = {} \n", i as f64 * -0.5);
        s += &format!("Seq_Frame{i:04}_Timestamp = 00{i}.1\r\n");
    }
    s += &format!("UltrasoundImageOrientation = {orient}\nDimSize = {W} {H} {N}   \n");
    s += "ElementType = MET_UCHAR\nElementDataFile = LOCAL\n";
    s
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn zlib(data: &[u8]) -> Vec<u8> {
    let mut e = ZlibEncoder::new(Vec::new(), Compression::default());
    e.write_all(data).unwrap();
    e.finish().unwrap()
}

fn file_px(f: usize, x: u32, y: u32) -> u8 {
    pixels()[f * (W * H) as usize + (y * W + x) as usize]
}

#[test]
fn raw_mf_round_trip_and_fields() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = header("MF", None).into_bytes();
    bytes.extend_from_slice(&pixels());
    let p = write(dir.path(), "a.seq.mha", &bytes);
    let s = read_sequence(&p).unwrap();
    assert_eq!((s.width, s.height, s.frames.len()), (W, H, N));
    assert_eq!(s.orientation, Orientation::MF);
    for f in 0..N {
        for y in 0..H {
            for x in 0..W {
                assert_eq!(s.frames[f].get_pixel(x, y)[0], file_px(f, x, y));
            }
        }
    }
    let t = s.transform(2, "ProbeToReference").unwrap().unwrap();
    assert_eq!(t[3], 2.5);
    assert_eq!(t[15], 1.0);
    assert_eq!(
        s.transform_ok(0, "ProbeToReferenceTransform").unwrap(),
        Some(true)
    );
    assert_eq!(s.transform_ok(1, "ProbeToReference").unwrap(), Some(false));
    assert_eq!(s.number(2, "ProbeRotation").unwrap(), Some(-1.0));
    assert_eq!(s.timestamp_s(1).unwrap(), Some(1.1));
    assert_eq!(s.number(0, "Nope").unwrap(), None);
    assert!(matches!(
        s.number(9, "Timestamp"),
        Err(MhaError::FrameOutOfRange { .. })
    ));
    assert_eq!(s.header.keys.get("DimSize").map(String::as_str), Some("5 4 3"));
    assert!(!s.header.keys.keys().any(|k| k.starts_with("Seq_Frame")));
}

#[test]
fn zlib_and_orientations_flip_to_mf() {
    let dir = tempfile::tempdir().unwrap();
    let z = zlib(&pixels());
    for (o, fx, fy) in [
        ("MN", false, true),
        ("UF", true, false),
        ("UN", true, true),
        ("MF", false, false),
        // PLUS's three-letter spellings: the third letter orders a volume's slices only
        ("MFA", false, false),
        ("MND", false, true),
        ("UFA", true, false),
        ("und", true, true),
    ] {
        let mut bytes = header(o, Some(z.len())).into_bytes();
        bytes.extend_from_slice(&z);
        let p = write(dir.path(), &format!("{o}.igs.mha"), &bytes);
        let s = read_sequence(&p).unwrap();
        assert_eq!(s.frames.len(), N);
        for f in 0..N {
            for y in 0..H {
                for x in 0..W {
                    let xf = if fx { W - 1 - x } else { x };
                    let yf = if fy { H - 1 - y } else { y };
                    assert_eq!(
                        s.frames[f].get_pixel(x, y)[0],
                        file_px(f, xf, yf),
                        "{o} {f} {x} {y}"
                    );
                }
            }
        }
        let (u, v) = s.orientation.to_mf_px(1.0, 0.0, W, H);
        assert_eq!((u, v), (if fx { 3.0 } else { 1.0 }, if fy { 3.0 } else { 0.0 }));
    }
}

#[test]
fn streaming_reader_yields_frames() {
    let dir = tempfile::tempdir().unwrap();
    let z = zlib(&pixels());
    let mut bytes = header("MN", Some(z.len())).into_bytes();
    bytes.extend_from_slice(&z);
    let p = write(dir.path(), "s.mha", &bytes);
    let r = SequenceReader::open(&p).unwrap();
    assert_eq!(r.header.frame_count, N);
    let frames: Vec<_> = r.collect::<Result<_, _>>().unwrap();
    assert_eq!(frames.len(), N);
    assert_eq!(frames[1].get_pixel(0, 0)[0], file_px(1, 0, H - 1));
    let h = read_header(&p).unwrap();
    assert!(h.is_compressed());
    assert_eq!(h.fields.len(), N);
}

/// A zlib stream whose checksum is wrong, over frames larger than the decoder's buffers: the
/// frames before the end come out, then one `Err` naming the file (with the last frame, or
/// after it: where the decoder meets the checksum), then nothing; `read_sequence` fails on
/// it. Raw pixels cut inside the second frame yield the first frame, then the error, then
/// nothing.
#[test]
fn a_bad_stream_tail_comes_after_the_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h, n) = (256usize, 256usize, 3usize);
    let mut x = 1u32;
    let px: Vec<u8> = (0..w * h * n)
        .map(|_| {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (x >> 24) as u8
        })
        .collect();
    let mut z = zlib(&px);
    let last = z.len() - 1;
    z[last] ^= 0xff; // the Adler-32 checksum's last byte
    let head = format!(
        "NDims = 3\nCompressedData = True\nCompressedDataSize = {}\nDimSize = {w} {h} {n}\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
        z.len()
    );
    let p = write(dir.path(), "c.mha", &[head.into_bytes(), z].concat());
    let items: Vec<_> = SequenceReader::open(&p).unwrap().collect();
    let errors: Vec<String> = items
        .iter()
        .filter_map(|r| r.as_ref().err().map(ToString::to_string))
        .collect();
    assert!(items.len() == n || items.len() == n + 1, "{errors:?}");
    assert!(items[..n - 1].iter().all(Result::is_ok), "{errors:?}");
    assert!(items.last().is_some_and(Result::is_err), "{errors:?}");
    assert!(errors.len() == 1 && errors[0].contains("c.mha"), "{errors:?}");
    assert!(matches!(read_sequence(&p), Err(MhaError::Data { .. })));
    // raw pixels, cut inside frame 1
    let mut raw = header("MF", None).into_bytes();
    raw.extend_from_slice(&pixels()[..(W * H) as usize + 3]);
    let p = write(dir.path(), "r.mha", &raw);
    let items: Vec<_> = SequenceReader::open(&p).unwrap().collect();
    assert_eq!(items.len(), 2);
    assert!(items[0].is_ok() && items[1].is_err());
}

#[test]
fn truncated_raw_and_zlib_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut raw = header("MF", None).into_bytes();
    raw.extend_from_slice(&pixels()[..(W * H) as usize + 3]);
    let p = write(dir.path(), "t.mha", &raw);
    let e = read_sequence(&p).unwrap_err();
    assert!(matches!(e, MhaError::Data { .. }), "{e}");
    assert!(e.to_string().contains("t.mha"), "{e}");

    let z = zlib(&pixels());
    for cut in [0, 1, 5, z.len() / 2, z.len() - 1] {
        let mut bytes = header("MF", Some(z.len())).into_bytes();
        bytes.extend_from_slice(&z[..cut]);
        let p = write(dir.path(), "tz.mha", &bytes);
        assert!(
            matches!(read_sequence(&p), Err(MhaError::Data { .. })),
            "cut {cut}"
        );
    }
    // header cut before ElementDataFile
    let h = header("MF", None);
    let p = write(dir.path(), "th.mha", &h.as_bytes()[..h.len() - 30]);
    assert!(matches!(read_sequence(&p), Err(MhaError::Header { .. })));
}

#[test]
fn garbage_headers_name_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("NDims = 3\nno equals sign here\n", 2),
        ("DimSize = 5 x 3\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n", 1),
        ("DimSize = 5 4 1\nElementType = MET_FLOAT\nElementDataFile = LOCAL\n", 2),
        ("DimSize = 5 4 1\nUltrasoundImageOrientation = XY\n", 2),
        ("DimSize = 99999999 99999999 99999\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n", 1),
        ("DimSize = 5 4 1\nSeq_Frame0007_Timestamp = 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n", 2),
        ("NDims = 2\nDimSize = 5 4 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n", 1),
    ];
    for (i, (text, line)) in cases.iter().enumerate() {
        let p = write(dir.path(), &format!("g{i}.mha"), text.as_bytes());
        match read_sequence(&p) {
            Err(MhaError::Header { line: l, path, .. }) => {
                assert_eq!(l, *line, "case {i}");
                assert_eq!(path, p);
            }
            other => panic!("case {i}: {other:?}"),
        }
    }
    let p = write(dir.path(), "m.mha", b"NDims = 3\nElementDataFile = LOCAL\n");
    assert!(matches!(
        read_sequence(&p),
        Err(MhaError::MissingKey { key: "DimSize", .. })
    ));
    let p = write(dir.path(), "bin.mha", &[0xff, 0xfe, 0x00, b'\n', 1, 2, 3]);
    assert!(matches!(read_sequence(&p), Err(MhaError::Header { line: 1, .. })));
    assert!(matches!(
        read_sequence(&dir.path().join("none.mha")),
        Err(MhaError::Io { .. })
    ));
}

#[test]
fn bad_field_values_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let text = "DimSize = 2 2 1\nSeq_Frame0000_XTransform = 1 2 3\nSeq_Frame0000_R = abc\n\
                ElementType = MET_UCHAR\nElementDataFile = LOCAL\n";
    let mut bytes = text.as_bytes().to_vec();
    bytes.extend_from_slice(&[1, 2, 3, 4]);
    let p = write(dir.path(), "f.mha", &bytes);
    let s = read_sequence(&p).unwrap();
    assert!(matches!(s.transform(0, "X"), Err(MhaError::Field { .. })));
    assert!(matches!(s.number(0, "R"), Err(MhaError::Field { .. })));
    assert_eq!(s.frames[0].as_raw(), &vec![1, 2, 3, 4]);
}

#[test]
fn random_garbage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let z = zlib(&pixels());
    let mut good = header("MN", Some(z.len())).into_bytes();
    good.extend_from_slice(&z);
    let mut state = 12345u64;
    for k in 0..200 {
        let mut b = good.clone();
        for _ in 0..(1 + k % 8) {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let i = (state >> 33) as usize % b.len();
            b[i] = (state >> 13) as u8;
        }
        let cut = (state >> 20) as usize % (b.len() + 1);
        let p = write(dir.path(), "r.mha", &b[..cut.max(b.len() * (k % 2))]);
        let _ = read_sequence(&p);
    }
}

/// The RF orientations (x along the beam) come back transposed to MF: an `FU` file of 5 x 4
/// frames gives 4 x 5 MF frames with MF (x, y) = stored (H - 1 - y, x).
#[test]
fn transposed_orientations_read_as_mf() {
    let dir = tempfile::tempdir().unwrap();
    for (o, flip_u, flip_v) in [
        ("FM", false, false),
        ("FU", true, false),
        ("NM", false, true),
        ("NU", true, true),
    ] {
        let mut bytes = header(o, None).into_bytes();
        bytes.extend_from_slice(&pixels());
        let p = write(dir.path(), &format!("{o}.mha"), &bytes);
        let s = read_sequence(&p).unwrap();
        assert_eq!((s.width, s.height, s.frames.len()), (H, W, N), "{o}");
        for f in 0..N {
            assert_eq!(s.frames[f].dimensions(), (H, W), "{o}");
            for v in 0..W {
                for u in 0..H {
                    let y = if flip_u { H - 1 - u } else { u };
                    let x = if flip_v { W - 1 - v } else { v };
                    assert_eq!(
                        s.frames[f].get_pixel(u, v)[0],
                        file_px(f, x, y),
                        "{o} {f} ({u}, {v})"
                    );
                }
            }
        }
    }
}

/// `AMF` (x across the slices): a one-slice volume `1 x M x F` is one M x F frame; frames of
/// more slices, or 2-D `AMF` frames, are refused with a message saying why.
#[test]
fn amf_reads_one_slice_and_refuses_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (m, f) = (W, H * N as u32);
    let text = format!(
        "ObjectType = Image\nNDims = 3\nCompressedData = False\nUltrasoundImageOrientation = AMF\n\
         DimSize = 1 {m} {f}\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"
    );
    let mut bytes = text.into_bytes();
    bytes.extend_from_slice(&pixels());
    let p = write(dir.path(), "amf.mha", &bytes);
    let s = read_sequence(&p).unwrap();
    assert_eq!((s.width, s.height, s.frames.len()), (m, f, 1));
    assert_eq!(s.orientation, Orientation::AMF);
    // voxel (0, j, k) of the volume is MF pixel (j, k)
    assert_eq!(s.frames[0].get_pixel(3, 7)[0], pixels()[7 * m as usize + 3]);

    let mut bytes = header("AMF", None).into_bytes();
    bytes.extend_from_slice(&pixels());
    let p = write(dir.path(), "amf-frames.mha", &bytes);
    let e = read_sequence(&p).unwrap_err().to_string();
    assert!(e.contains("amf-frames.mha:"), "{e}");
    assert!(e.contains("AMF") && e.contains("not a 2-D B-mode"), "{e}");
}
