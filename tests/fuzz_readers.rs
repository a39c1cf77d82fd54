//! Never a panic on bad input: seeded property-based fuzzing (deterministic in CI) of every
//! reader of untrusted bytes and of both detectors. Each must return an error (or `None` /
//! nothing found) and never panic:
//!
//! - CSV: `poses.csv` (`session::parse_poses`, every stage kind), `labels.csv`
//!   (`tracks::parse_labels`), `tracks.csv` (`Tracks::parse`): random bytes, CSV-like text
//!   and mutations (bit flips, byte edits, truncation, line shuffles) of a simulated session's files;
//! - TOML: `SessionConfig::parse` on random text and mutations of a real `session.toml`;
//! - PLUS `.mha`: `SequenceReader` / `read_sequence` on the real fixture truncated and
//!   bit-flipped, and on small synthetic files (raw or zlib) with random and mutated headers;
//! - frames: `session::load_frame` on mutated 8- and 16-bit PNGs;
//! - detectors: `detect_s_tip`, `detect_t_spots` on random images of random sizes (0x0, 1x1,
//!   1xN, Nx1, ...) with random options, including NaN, infinities and huge counts.
//!
//! Each test prints its executions and time (`cargo test --test fuzz_readers -- --nocapture`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;
use std::time::Instant;

use image::{GrayImage, ImageBuffer, Luma};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use truscal_detect::{detect_s_tip, detect_t_spots, SScratch, STipOptions, TScratch, TSpotOptions};
use truscal_pipeline::mha::{read_sequence, SequenceReader};
use truscal_pipeline::session::{load_frame, load_session, parse_poses, Session, SessionConfig, StageKind};
use truscal_pipeline::tracks::{parse_labels, Tracks};
use truscal_sim::SimOptions;

/// A fixed seed per test: the same cases on every run.
fn config(cases: u32, seed: u64) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        max_shrink_iters: 2000,
        ..Config::default()
    }
}

/// Counts executions of one test and prints them with the elapsed time when dropped.
struct Tally {
    name: &'static str,
    count: &'static AtomicUsize,
    started: Instant,
}

impl Tally {
    fn new(name: &'static str, count: &'static AtomicUsize) -> Self {
        Self {
            name,
            count,
            started: Instant::now(),
        }
    }
}

impl Drop for Tally {
    fn drop(&mut self) {
        eprintln!(
            "fuzz {}: {} executions in {:.2} s",
            self.name,
            self.count.load(Ordering::Relaxed),
            self.started.elapsed().as_secs_f64()
        );
    }
}

/// An edit of a byte string; positions are taken modulo the length.
#[derive(Debug, Clone)]
enum Edit {
    FlipBit(usize, u8),
    SetByte(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Truncate(usize),
    /// Duplicates the line containing the position.
    DupLine(usize),
    /// Inserts one of a few troublesome tokens.
    Token(usize, usize),
}

const TOKENS: [&str; 16] = [
    "NaN", "inf", "-inf", "1e309", "-0", "\"", ",", "\n", "\r\n", "\u{feff}", "=", "[", "]", "..", "/",
    "\u{0}",
];

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(p, b)| Edit::FlipBit(p, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, v)| Edit::SetByte(p, v)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, v)| Edit::Insert(p, v)),
        any::<usize>().prop_map(Edit::Delete),
        any::<usize>().prop_map(Edit::Truncate),
        any::<usize>().prop_map(Edit::DupLine),
        (any::<usize>(), 0..TOKENS.len()).prop_map(|(p, t)| Edit::Token(p, t)),
    ];
    prop::collection::vec(edit, 1..6)
}

fn mutate(base: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = base.to_vec();
    for e in edits {
        let n = b.len().max(1);
        match *e {
            Edit::FlipBit(p, bit) if !b.is_empty() => b[p % n] ^= 1 << bit,
            Edit::SetByte(p, v) if !b.is_empty() => b[p % n] = v,
            Edit::Insert(p, v) => b.insert(p % (b.len() + 1), v),
            Edit::Delete(p) if !b.is_empty() => {
                b.remove(p % n);
            }
            Edit::Truncate(p) => b.truncate(p % (b.len() + 1)),
            Edit::DupLine(p) if !b.is_empty() => {
                let p = p % n;
                let start = b[..p].iter().rposition(|&c| c == b'\n').map_or(0, |i| i + 1);
                let end = b[p..]
                    .iter()
                    .position(|&c| c == b'\n')
                    .map_or(b.len(), |i| p + i + 1);
                let line = b[start..end].to_vec();
                b.splice(end..end, line);
            }
            Edit::Token(p, t) => {
                let p = p % (b.len() + 1);
                b.splice(p..p, TOKENS[t].bytes());
            }
            _ => {}
        }
    }
    b
}

/// A simulated session without images, loaded (its files are the mutation bases).
fn sim_session() -> &'static Session {
    static S: OnceLock<Session> = OnceLock::new();
    S.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-session");
        let _ = std::fs::remove_dir_all(&dir);
        let opts = SimOptions {
            seed: 3,
            write_images: false,
            ..SimOptions::default()
        };
        truscal_sim::simulate_session(&opts, &dir).expect("simulate");
        load_session(&dir).expect("load")
    })
}

fn session_file(rel: &str) -> Vec<u8> {
    std::fs::read(sim_session().root.join(rel)).expect("read session file")
}

const KINDS: [StageKind; 6] = [
    StageKind::Pivot,
    StageKind::ProbeInit,
    StageKind::NeedleTranslation,
    StageKind::ProbeTranslation,
    StageKind::ProbeRotation,
    StageKind::Validation,
];

// ---------------------------------------------------------------- CSV and TOML

static POSES: AtomicUsize = AtomicUsize::new(0);
static LABELS: AtomicUsize = AtomicUsize::new(0);
static TRACKS: AtomicUsize = AtomicUsize::new(0);
static TOML: AtomicUsize = AtomicUsize::new(0);

fn poses_case(bytes: &[u8]) {
    POSES.fetch_add(1, Ordering::Relaxed);
    for kind in KINDS {
        let _ = parse_poses(bytes, Path::new("poses.csv"), kind);
    }
}

fn tracks_case(bytes: &[u8]) {
    TRACKS.fetch_add(1, Ordering::Relaxed);
    let s = sim_session();
    let f = Path::new("tracks.csv");
    let _ = Tracks::parse(bytes, f, Some(s), None);
    let _ = Tracks::parse(bytes, f, Some(s), Some("probe-init"));
    let _ = Tracks::parse(bytes, f, None, Some("nowhere"));
}

#[test]
fn csv_and_toml_readers_never_panic() {
    let _t = (
        Tally::new("poses.csv", &POSES),
        Tally::new("labels.csv", &LABELS),
        Tally::new("tracks.csv", &TRACKS),
        Tally::new("session.toml", &TOML),
    );
    let poses: Vec<Vec<u8>> = [
        "pivot",
        "probe-init",
        "needle-translation",
        "probe-rotation",
        "validation/combined",
    ]
    .iter()
    .map(|s| session_file(&format!("{s}/poses.csv")))
    .collect();
    let labels = session_file("probe-init/labels.csv");
    let (tracks, _) = Tracks::from_session_labels(sim_session());
    let tracks = tracks.to_csv().into_bytes();
    let toml = session_file("session.toml");
    // The bases parse: mutations start from valid files.
    assert!(parse_poses(&poses[1], Path::new("p"), StageKind::ProbeInit).is_ok());
    assert!(Tracks::parse(&tracks, Path::new("t"), Some(sim_session()), None).is_ok());
    assert!(SessionConfig::parse(std::str::from_utf8(&toml).expect("utf8"), Path::new("s")).is_ok());

    let mut runner = proptest::test_runner::TestRunner::new(config(500, 0x5eed_0001));
    runner
        .run(&((0..poses.len()), edits()), |(i, e)| {
            poses_case(&mutate(&poses[i], &e));
            Ok(())
        })
        .expect("mutated poses.csv");
    let mut runner = proptest::test_runner::TestRunner::new(config(200, 0x5eed_0002));
    runner
        .run(&prop::collection::vec(any::<u8>(), 0..300), |b| {
            poses_case(&b);
            Ok(())
        })
        .expect("random poses.csv");
    let header = "frame,needle_mm,probe_mm,probe_deg,right_x,right_y,right_z,right_qx,right_qy,right_qz,\
right_qw,left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,s_image,t_image\n";
    let mut runner = proptest::test_runner::TestRunner::new(config(200, 0x5eed_0003));
    runner
        .run(
            &"(-?[0-9]{1,4}(\\.[0-9]{0,3})?|1e308|NaN|inf|S/0001\\.png|\\.\\./x|/abs|,|,,|\n|\"|\"\"| ){0,80}",
            |body| {
                poses_case(format!("{header}{body}").as_bytes());
                Ok(())
            },
        )
        .expect("CSV-like poses.csv");

    let mut runner = proptest::test_runner::TestRunner::new(config(250, 0x5eed_0004));
    runner
        .run(
            &(any::<bool>(), edits(), prop::collection::vec(any::<u8>(), 0..200)),
            |(random, e, raw)| {
                LABELS.fetch_add(1, Ordering::Relaxed);
                let b = if random { raw } else { mutate(&labels, &e) };
                let _ = parse_labels(&b, Path::new("labels.csv"));
                Ok(())
            },
        )
        .expect("labels.csv");

    let mut runner = proptest::test_runner::TestRunner::new(config(250, 0x5eed_0005));
    runner
        .run(
            &(any::<bool>(), edits(), prop::collection::vec(any::<u8>(), 0..200)),
            |(random, e, raw)| {
                tracks_case(&if random { raw } else { mutate(&tracks, &e) });
                Ok(())
            },
        )
        .expect("tracks.csv");

    let mut runner = proptest::test_runner::TestRunner::new(config(400, 0x5eed_0006));
    runner
        .run(&(0u8..3, edits(), "\\PC{0,120}"), |(mode, e, random)| {
            TOML.fetch_add(1, Ordering::Relaxed);
            let text = match mode {
                0 => random,
                _ => String::from_utf8_lossy(&mutate(&toml, &e)).into_owned(),
            };
            let _ = SessionConfig::parse(&text, Path::new("session.toml"));
            Ok(())
        })
        .expect("session.toml");
}

// ---------------------------------------------------------------- PLUS .mha

static MHA: AtomicUsize = AtomicUsize::new(0);

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/plus/USTC_FrameGrabber_ProbeRotationData.igs.mha")
}

/// The fixture cut after its header and the first 64 KB of compressed pixels (about 2 frames),
/// and the header's length in bytes.
fn fixture_prefix() -> &'static (Vec<u8>, usize) {
    static P: OnceLock<(Vec<u8>, usize)> = OnceLock::new();
    P.get_or_init(|| {
        let bytes = std::fs::read(fixture()).expect("fixture");
        let key = b"ElementDataFile = LOCAL";
        let at = bytes
            .windows(key.len())
            .position(|w| w == key)
            .expect("data line");
        let header_end = at + bytes[at..].iter().position(|&b| b == b'\n').expect("eol") + 1;
        (
            bytes[..(header_end + (64 << 10)).min(bytes.len())].to_vec(),
            header_end,
        )
    })
}

/// A zlib stream of stored (uncompressed) deflate blocks.
fn zlib_stored(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0x78, 0x01];
    let chunks: Vec<&[u8]> = if data.is_empty() {
        vec![&[]]
    } else {
        data.chunks(65535).collect()
    };
    for (i, c) in chunks.iter().enumerate() {
        out.push(u8::from(i + 1 == chunks.len()));
        let len = c.len() as u16;
        out.extend(len.to_le_bytes());
        out.extend((!len).to_le_bytes());
        out.extend_from_slice(c);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &x in data {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    out.extend(((b << 16) | a).to_be_bytes());
    out
}

/// Reads `bytes` as a sequence file both ways; returns whether every frame read.
fn read_mha(dir: &Path, bytes: &[u8]) -> bool {
    MHA.fetch_add(1, Ordering::Relaxed);
    let p = dir.join("case.mha");
    std::fs::File::create(&p)
        .and_then(|mut f| f.write_all(bytes))
        .expect("write case");
    let streamed = match SequenceReader::open(&p) {
        Ok(r) => {
            let (w, h) = (r.header.width, r.header.height);
            let mut ok = true;
            for f in r {
                match f {
                    Ok(img) => assert_eq!(img.dimensions(), (w, h), "frame size"),
                    Err(e) => {
                        assert!(e.to_string().contains("case.mha"), "error names the file: {e}");
                        ok = false;
                    }
                }
            }
            ok
        }
        Err(e) => {
            // Names the file (or, for an external data file, that one, also in `dir`).
            let msg = e.to_string();
            assert!(
                msg.contains(dir.to_string_lossy().as_ref()),
                "error names the file: {msg}"
            );
            false
        }
    };
    assert_eq!(
        read_sequence(&p).is_ok(),
        streamed,
        "read_sequence agrees with the streaming reader"
    );
    streamed
}

/// A small synthetic sequence: header lines (some replaced or dropped), then the pixels.
#[derive(Debug, Clone)]
struct Synthetic {
    w: u64,
    h: u64,
    n: u64,
    compressed: bool,
    orientation: &'static str,
    /// (line index, replacement value) applied to the header's values.
    odd_values: Vec<(usize, String)>,
    drop_line: Option<usize>,
    /// Pixel bytes kept (fraction of the right amount, x1000; > 1000 adds bytes).
    data_permille: u32,
    edits: Vec<Edit>,
}

fn synthetic() -> impl Strategy<Value = Synthetic> {
    let dim = prop_oneof![
        Just(0u64),
        Just(1),
        1u64..40,
        Just(u64::from(u32::MAX) + 1),
        Just(100_000)
    ];
    let value = prop_oneof![
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("18446744073709551615".to_string()),
        Just("True".to_string()),
        Just("MET_USHORT".to_string()),
        Just("LIST".to_string()),
        Just("missing.raw".to_string()),
        Just("1 2 3 4".to_string()),
        Just(String::new()),
        "[ -~]{0,12}",
    ];
    (
        (dim.clone(), dim, prop_oneof![Just(0u64), 1u64..5, Just(1 << 40)]),
        any::<bool>(),
        prop::sample::select(vec!["MF", "MN", "UF", "UN", "FM", "NU", "AMF", "XX"]),
        prop::collection::vec((0usize..12, value), 0..3),
        prop::option::of(0usize..12),
        prop_oneof![Just(1000u32), 0u32..1000, 1000u32..1500],
        prop::option::of(edits()).prop_map(Option::unwrap_or_default),
    )
        .prop_map(
            |((w, h, n), compressed, orientation, odd_values, drop_line, data_permille, edits)| Synthetic {
                w,
                h,
                n,
                compressed,
                orientation,
                odd_values,
                drop_line,
                data_permille,
                edits,
            },
        )
}

fn synthetic_bytes(s: &Synthetic) -> Vec<u8> {
    // Pixels only for small sizes (the huge ones must fail on the header or the data).
    let size = s.w.saturating_mul(s.h).saturating_mul(s.n);
    let pixels: Vec<u8> = if size <= 1 << 16 {
        (0..size).map(|i| (i * 7 % 251) as u8).collect()
    } else {
        vec![7; 1000]
    };
    let keep = (pixels.len() as u64 * u64::from(s.data_permille) / 1000) as usize;
    let mut pixels = pixels;
    pixels.resize(keep, 1);
    let data = if s.compressed {
        zlib_stored(&pixels)
    } else {
        pixels
    };
    let mut lines: Vec<(String, String)> = vec![
        ("ObjectType".into(), "Image".into()),
        ("NDims".into(), if s.n == 0 { "2".into() } else { "3".into() }),
        (
            "DimSize".into(),
            if s.n == 0 {
                format!("{} {}", s.w, s.h)
            } else {
                format!("{} {} {}", s.w, s.h, s.n)
            },
        ),
        ("ElementType".into(), "MET_UCHAR".into()),
        ("ElementNumberOfChannels".into(), "1".into()),
        (
            "CompressedData".into(),
            if s.compressed { "True" } else { "False" }.into(),
        ),
        ("CompressedDataSize".into(), data.len().to_string()),
        ("UltrasoundImageOrientation".into(), s.orientation.into()),
        (
            "Seq_Frame0000_ProbeToReferenceTransform".into(),
            "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1".into(),
        ),
        ("Seq_Frame0000_Timestamp".into(), "0.5".into()),
        ("Seq_Frame0002_ProbeRotation".into(), "3".into()),
        ("ElementDataFile".into(), "LOCAL".into()),
    ];
    for (i, v) in &s.odd_values {
        lines[*i].1 = v.clone();
    }
    if let Some(i) = s.drop_line {
        lines.remove(i);
    }
    let mut bytes: Vec<u8> = lines
        .iter()
        .flat_map(|(k, v)| format!("{k} = {v}\n").into_bytes())
        .collect();
    let header_len = bytes.len();
    bytes.extend(data);
    // Edits hit the header (its first bytes) more often than the pixels.
    let edited = mutate(&bytes[..header_len], &s.edits);
    [edited, bytes[header_len..].to_vec()].concat()
}

#[test]
fn mha_reader_never_panics() {
    let _t = Tally::new(".mha", &MHA);
    let tmp = tempfile::tempdir().expect("tempdir");
    let (prefix, header_len) = fixture_prefix();
    // The untouched prefix parses, then runs out of pixel data: an error, not a panic.
    assert!(!read_mha(tmp.path(), prefix));
    // A valid small synthetic file reads all its frames.
    let valid = Synthetic {
        w: 5,
        h: 3,
        n: 4,
        compressed: true,
        orientation: "UN",
        odd_values: Vec::new(),
        drop_line: None,
        data_permille: 1000,
        edits: Vec::new(),
    };
    assert!(read_mha(tmp.path(), &synthetic_bytes(&valid)));
    assert!(read_mha(
        tmp.path(),
        &synthetic_bytes(&Synthetic {
            compressed: false,
            ..valid.clone()
        })
    ));

    let mut runner = proptest::test_runner::TestRunner::new(config(300, 0x5eed_0011));
    runner
        .run(
            &(any::<bool>(), edits(), any::<usize>()),
            |(in_header, e, cut)| {
                // Mutate the header (or the pixels), sometimes cut the file anywhere.
                let mut b = if in_header {
                    [mutate(&prefix[..*header_len], &e), prefix[*header_len..].to_vec()].concat()
                } else {
                    [prefix[..*header_len].to_vec(), mutate(&prefix[*header_len..], &e)].concat()
                };
                if cut % 3 == 0 {
                    b.truncate(cut % (b.len() + 1));
                }
                read_mha(tmp.path(), &b);
                Ok(())
            },
        )
        .expect("mutated fixture");

    let mut runner = proptest::test_runner::TestRunner::new(config(400, 0x5eed_0012));
    runner
        .run(&synthetic(), |s| {
            let bytes = synthetic_bytes(&s);
            let ok = read_mha(tmp.path(), &bytes);
            // A file whose header and pixels were left intact must read.
            let intact = s.odd_values.is_empty()
                && s.drop_line.is_none()
                && s.edits.is_empty()
                && s.data_permille >= 1000
                && !matches!(s.orientation, "XX" | "AMF") // AMF: only one-slice volumes read
                && s.w > 0
                && s.h > 0
                && s.w.saturating_mul(s.h).saturating_mul(s.n.max(1)) <= 1 << 16
                && s.n >= 3; // per-frame fields name frame 2
            prop_assert!(!intact || ok, "intact synthetic file failed: {s:?}");
            Ok(())
        })
        .expect("synthetic");
}

/// A header that claims huge frames over a few bytes of data fails with an error, even with
/// little memory (the pixels are not allocated before they are read).
#[test]
fn mha_claiming_huge_frames_fails_cleanly_with_little_memory() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let p = tmp.path().join("huge.mha");
    // 90000 x 90000 x 1 = 8.1e9 bytes: under the reader's 8 GiB payload limit.
    for (compressed, data) in [(false, vec![9u8; 4096]), (true, zlib_stored(&[9u8; 4096]))] {
        let header = format!(
            "NDims = 3\nDimSize = 90000 90000 1\nElementType = MET_UCHAR\nCompressedData = {}\nElementDataFile = LOCAL\n",
            if compressed { "True" } else { "False" }
        );
        std::fs::write(&p, [header.into_bytes(), data].concat()).expect("write");
        let out = tmp.path().join("out");
        // `truscal detect` streams the sequence; 2 GB of address space is far below 8.1 GB.
        let o = std::process::Command::new("sh")
            .arg("-c")
            .arg(format!(
                "ulimit -v 2000000 && exec \"{}\" detect \"{}\" --plane T --out \"{}\"",
                env!("CARGO_BIN_EXE_truscal"),
                p.display(),
                out.display()
            ))
            .output()
            .expect("run");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "compressed {compressed}: {stderr}");
        assert!(
            stderr.contains("huge.mha") && stderr.contains("truncated"),
            "compressed {compressed}: {stderr}"
        );
        assert!(!stderr.contains("memory allocation"), "{stderr}");
    }
}

// ---------------------------------------------------------------- frames (PNG)

static PNG: AtomicUsize = AtomicUsize::new(0);

#[test]
fn frame_reader_never_panics() {
    let _t = Tally::new("PNG frames", &PNG);
    let tmp = tempfile::tempdir().expect("tempdir");
    let g8 = GrayImage::from_fn(40, 30, |x, y| Luma([((x * 7 + y * 13) % 256) as u8]));
    let g16: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_fn(40, 30, |x, y| Luma([(x * 1000 + y * 77) as u16]));
    let (p8, p16) = (tmp.path().join("a.png"), tmp.path().join("b.png"));
    g8.save(&p8).expect("save");
    g16.save(&p16).expect("save");
    let bases = [
        std::fs::read(&p8).expect("read"),
        std::fs::read(&p16).expect("read"),
    ];
    let case = tmp.path().join("case.png");
    let mut runner = proptest::test_runner::TestRunner::new(config(300, 0x5eed_0021));
    runner
        .run(&(any::<bool>(), edits()), |(sixteen, e)| {
            PNG.fetch_add(1, Ordering::Relaxed);
            std::fs::write(&case, mutate(&bases[usize::from(sixteen)], &e)).expect("write");
            if let Err(err) = load_frame(&case) {
                prop_assert!(err.to_string().contains("case.png"), "{err}");
            }
            Ok(())
        })
        .expect("mutated PNG");
}

// ---------------------------------------------------------------- detectors

static S_DET: AtomicUsize = AtomicUsize::new(0);
static T_DET: AtomicUsize = AtomicUsize::new(0);

/// Any `f64`, with NaN, infinities and extremes often.
fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-1.0),
        Just(1e-300),
        Just(1e300),
        -100.0..100.0f64,
    ]
}

/// A "plausible" `f64` of a tuning option (what code, not a user, sets): NaN, 0, negative
/// and values in `[-lim, lim]`, but no infinities or extremes.
fn tuning_f64(lim: f64) -> impl Strategy<Value = f64> {
    prop_oneof![Just(f64::NAN), Just(0.0), Just(-1.0), -lim..lim]
}

/// A sigma of a tuning option: NaN, 0, negative, tiny, or up to 10 pixels.
fn tuning_sigma() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(f32::NAN),
        Just(0.0f32),
        Just(-1.0f32),
        Just(1e-30f32),
        0.1..10.0f32
    ]
}

/// Any `f32`, with NaN, infinity and extremes often.
fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![Just(f32::INFINITY), Just(1e30f32), tuning_sigma()]
}

/// Any count, with 0, 1 and huge values often.
fn any_count() -> impl Strategy<Value = usize> {
    prop_oneof![
        Just(0usize),
        Just(1),
        Just(usize::MAX),
        Just(usize::MAX / 2),
        Just(1 << 40),
        0usize..100
    ]
}

/// A random image: size (including empty and one-pixel-wide), then noise, a constant, or a
/// bright horizontal bar (a needle-like shape).
fn any_image() -> impl Strategy<Value = GrayImage> {
    let side = prop_oneof![
        1 => prop::sample::select(vec![0u32, 1, 2, 7, 8, 15, 16, 17]),
        2 => 1u32..320,
    ];
    (side.clone(), side, 0u8..3, any::<u64>()).prop_map(|(w, h, kind, seed)| {
        GrayImage::from_fn(w, h, |x, y| {
            let r = (u64::from(x) * 0x9e37_79b9 + u64::from(y) * 0x85eb_ca6b + seed)
                .wrapping_mul(0x2545_f491_4f6c_dd1d)
                >> 56;
            Luma([match kind {
                0 => r as u8,
                1 => (seed % 256) as u8,
                _ => {
                    if y.abs_diff(h / 2) < 2 && x < w * 2 / 3 {
                        250
                    } else {
                        (r / 4) as u8
                    }
                }
            }])
        })
    })
}

/// A rendered frame with a needle (`fixtures/sim/<plane>/clean_00.png`), so that options also
/// act on real detections.
fn fixture_frame(plane: &str) -> GrayImage {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/sim/{plane}/clean_00.png"));
    load_frame(&p).expect("fixture frame")
}

fn image_or_frame(
    frame: &'static OnceLock<GrayImage>,
    plane: &'static str,
) -> impl Strategy<Value = GrayImage> {
    prop_oneof![
        3 => any_image(),
        1 => Just(()).prop_map(move |()| frame.get_or_init(|| fixture_frame(plane)).clone()),
    ]
}

static S_FRAME: OnceLock<GrayImage> = OnceLock::new();
static T_FRAME: OnceLock<GrayImage> = OnceLock::new();

fn check_detection(d: &truscal_detect::Detection, what: &str) -> Result<(), TestCaseError> {
    prop_assert!(
        d.u.is_finite() && d.v.is_finite(),
        "{what}: non-finite detection {d:?}"
    );
    Ok(())
}

/// A user-facing `f64` (`axis_offset_px`, `apex_px`): a value within +-1000 px when `non_finite`
/// is false (the pipeline derives them from checked session.toml values), else also NaN,
/// infinities and +-1e300.
fn user_f64(non_finite: bool) -> BoxedStrategy<f64> {
    if non_finite {
        any_f64().boxed()
    } else {
        prop_oneof![Just(0.0), Just(-1.0), Just(1e-300), -1000.0..1000.0f64].boxed()
    }
}

/// Options of the S detector: user-facing fields from [`user_f64`], counts anything; the tuning
/// fields plausible, or anything when `extreme`.
fn s_options(non_finite: bool, extreme: bool) -> impl Strategy<Value = STipOptions> {
    let t = |lim| {
        if extreme {
            any_f64().boxed()
        } else {
            tuning_f64(lim).boxed()
        }
    };
    let sigma = || {
        if extreme {
            any_f32().boxed()
        } else {
            tuning_sigma().boxed()
        }
    };
    (
        (user_f64(non_finite), (t(90.0), t(90.0)), t(2.0), sigma(), sigma()),
        (t(1000.0), prop::option::of(any::<bool>()), any_count(), t(100.0)),
    )
        .prop_map(|(a, b)| {
            let mut o = STipOptions::default();
            (
                o.axis_offset_px,
                o.angle_range_deg,
                o.min_score,
                o.smooth_sigma_px,
                o.ridge_sigma_px,
            ) = a;
            (
                o.min_length_px,
                o.tip_toward_positive_u,
                o.max_candidates,
                o.display_range_db,
            ) = b;
            o
        })
}

/// Options of the T detector (see [`s_options`]).
fn t_options(non_finite: bool, extreme: bool) -> impl Strategy<Value = TSpotOptions> {
    let t = |lim| {
        if extreme {
            any_f64().boxed()
        } else {
            tuning_f64(lim).boxed()
        }
    };
    let sigma = if extreme {
        any_f32().boxed()
    } else {
        tuning_sigma().boxed()
    };
    let radius = || {
        if extreme {
            any_count().boxed()
        } else {
            (0usize..64).boxed()
        }
    };
    (
        (
            user_f64(non_finite),
            prop::option::of((user_f64(non_finite), user_f64(non_finite))),
            any_count(),
            t(100.0),
            t(2.0),
        ),
        (sigma, radius(), radius(), t(20.0), any_count()),
        (t(2.0), t(2.0), t(20.0)),
    )
        .prop_map(|(a, b, c)| {
            let mut o = TSpotOptions::default();
            (
                o.axis_offset_px,
                o.apex_px,
                o.max_spots,
                o.min_separation_px,
                o.min_score,
            ) = a;
            (
                o.spot_sigma_px,
                o.background_radius_px,
                o.max_spot_radius_px,
                o.max_elongation,
                o.max_candidates,
            ) = b;
            (o.min_blur_ratio, o.core_level, o.core_half_depth_px) = c;
            o
        })
}

/// Runs `detect` on another thread: a case that takes longer than 20 s is a hang and fails.
fn within_time_limit<T: Send + 'static>(what: String, detect: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(detect)));
    });
    match rx.recv_timeout(std::time::Duration::from_secs(20)) {
        Ok(Ok(v)) => v,
        Ok(Err(panic)) => std::panic::resume_unwind(panic),
        Err(_) => panic!("{what}: still running after 20 s"),
    }
}

fn s_case(img: &GrayImage, o: &STipOptions) -> Result<(), TestCaseError> {
    S_DET.fetch_add(1, Ordering::Relaxed);
    let what = format!("detect_s_tip on {}x{} with {o:?}", img.width(), img.height());
    let (img, opts) = (img.clone(), o.clone());
    let found = within_time_limit(what.clone(), move || {
        detect_s_tip(&img, &opts, &mut SScratch::default())
    });
    if let Some(d) = found {
        check_detection(&d, &what)?;
    }
    Ok(())
}

fn t_case(img: &GrayImage, o: &TSpotOptions) -> Result<(), TestCaseError> {
    T_DET.fetch_add(1, Ordering::Relaxed);
    let what = format!("detect_t_spots on {}x{} with {o:?}", img.width(), img.height());
    let (img, opts) = (img.clone(), o.clone());
    let found = within_time_limit(what.clone(), move || {
        detect_t_spots(&img, &opts, &mut TScratch::default())
    });
    prop_assert!(found.len() <= o.max_spots, "{what}: {} spots", found.len());
    for d in &found {
        check_detection(d, &what)?;
    }
    Ok(())
}

/// Runs a detector property; a failure reports the options and image size, not the pixels.
fn run_detector<O: std::fmt::Debug + Clone + 'static>(
    seed: u64,
    cases: u32,
    strategy: impl Strategy<Value = (GrayImage, O)>,
    case: fn(&GrayImage, &O) -> Result<(), TestCaseError>,
) {
    let mut runner = proptest::test_runner::TestRunner::new(Config {
        max_shrink_iters: 200,
        ..config(cases, seed)
    });
    match runner.run(&strategy, |(img, o)| case(&img, &o)) {
        Ok(()) => {}
        Err(proptest::test_runner::TestError::Fail(reason, (img, o))) => {
            panic!(
                "{reason}\n(minimal case: {}x{} image, {o:?})",
                img.width(),
                img.height()
            )
        }
        Err(e) => panic!("{e:?}"),
    }
}

/// Random images with the default options and with options whose user-reachable fields
/// (`axis_offset_px`, `apex_px`, `max_spots`, counts) take any value.
#[test]
fn s_detector_never_panics() {
    let _t = Tally::new("detect_s_tip", &S_DET);
    let opts = prop_oneof![Just(STipOptions::default()), s_options(false, false)];
    run_detector(0x5eed_0031, 400, (image_or_frame(&S_FRAME, "S"), opts), s_case);
}

/// See [`s_detector_never_panics`].
#[test]
fn t_detector_never_panics() {
    let _t = Tally::new("detect_t_spots", &T_DET);
    let opts = prop_oneof![Just(TSpotOptions::default()), t_options(false, false)];
    run_detector(0x5eed_0032, 400, (image_or_frame(&T_FRAME, "T"), opts), t_case);
}

/// Non-finite or huge user-facing options (`truscal detect --axis-offset-px inf`, `1e300`,
/// `--apex NaN,0`) and extreme tuning options (infinite or 1e30 sigmas, +-1e300 angles, radii
/// of `usize::MAX`). Fails today in truscal-detect: `detect_t_spots` does not return (20 s+)
/// with `axis_offset_px = inf` or `1e300`;
/// `detect_s_tip` returns NaN pixels with `axis_offset_px = NaN`; integer overflow panics in
/// `filters::gaussian_kernel` (sigma inf), `filters::box_blur` (radius near `usize::MAX`) and
/// `hough::hough_lines` (angle range +-1e300).
#[test]
fn detectors_never_panic_on_non_finite_or_extreme_options() {
    run_detector(
        0x5eed_0033,
        300,
        (image_or_frame(&S_FRAME, "S"), s_options(true, true)),
        s_case,
    );
    run_detector(
        0x5eed_0034,
        300,
        (image_or_frame(&T_FRAME, "T"), t_options(true, true)),
        t_case,
    );
}

/// One scratch reused across frames of every size gives the same detections as a fresh one.
#[test]
fn detector_scratch_reuse_across_sizes() {
    let (s, t) = (
        S_FRAME.get_or_init(|| fixture_frame("S")),
        T_FRAME.get_or_init(|| fixture_frame("T")),
    );
    let (so, to) = (STipOptions::default(), TSpotOptions::default());
    let fresh = (
        detect_s_tip(s, &so, &mut SScratch::default()),
        detect_t_spots(t, &to, &mut TScratch::default()),
    );
    assert!(
        fresh.0.is_some() && !fresh.1.is_empty(),
        "the fixture frames show the needle"
    );
    let (mut ss, mut ts) = (SScratch::default(), TScratch::default());
    for (w, h) in [
        (0, 0),
        (1, 1),
        (1, 500),
        (500, 1),
        (16, 16),
        (17, 300),
        (2000, 20),
        (0, 7),
    ] {
        let img = GrayImage::from_fn(w, h, |x, y| Luma([((x * 31 + y * 17) % 256) as u8]));
        let _ = detect_s_tip(&img, &so, &mut ss);
        let _ = detect_t_spots(&img, &to, &mut ts);
        assert_eq!(detect_s_tip(s, &so, &mut ss), fresh.0, "after {w}x{h}");
        assert_eq!(detect_t_spots(t, &to, &mut ts), fresh.1, "after {w}x{h}");
    }
}
