//! `--appearance clean` keeps the simulator's look byte for byte: frames and a whole small
//! session hash to the digests the renderer gave before appearance randomisation existed
//! (computed with this file on commit 047fd0c, the last one without it).

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use truscal_sim::{
    render_s_frame, render_t_frame, simulate_session, ConvexPlane, Decoy, FrameSpec, HardCaseOptions,
    LinearPlane, PlaneNeedle, RenderOptions, SimOptions, TissueMap,
};

mod common;
use common::small_options;

/// FNV-1a, 64 bit.
fn fnv(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

const FNV0: u64 = 0xcbf2_9ce4_8422_2325;

/// The frames: S and T, a needle over a prostate-like map, with decoys, weak, in heavy speckle.
fn frame_digests() -> Vec<u64> {
    let s_plane = LinearPlane::default();
    let t_plane = ConvexPlane::default();
    let opts = RenderOptions::default();
    let mut out = Vec::new();
    for case in 0..4u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + case);
        let s_tissue = TissueMap::random_prostate([80.0, 60.0], [40.0, 30.0], &mut rng);
        let t_tissue = TissueMap::random_prostate([76.8, 57.6], [38.4, 26.4], &mut rng);
        let mut s_spec = FrameSpec {
            needle: Some(PlaneNeedle::from_pixel(
                [420.0 + 10.0 * case as f64, 300.5],
                0.2,
                Vector3::new(1.0, 0.05, 0.01),
                s_plane.spacing_mm,
                1.27,
            )),
            decoys: Vec::new(),
            tissue: s_tissue,
            needle_gain_db: 0.0,
            tissue_gain_db: 0.0,
        };
        let mut t_spec = FrameSpec {
            needle: Some(PlaneNeedle::from_pixel(
                [300.0, 220.0 + 5.0 * case as f64],
                1.5,
                Vector3::new(0.1, -0.05, 1.0),
                t_plane.spacing_mm,
                1.27,
            )),
            decoys: Vec::new(),
            tissue: t_tissue,
            needle_gain_db: 0.0,
            tissue_gain_db: 0.0,
        };
        match case {
            1 => {
                for i in 0..3 {
                    s_spec
                        .decoys
                        .push(Decoy::random([80.0, 60.0], 4.0, i == 2, &mut rng));
                    t_spec
                        .decoys
                        .push(Decoy::random([76.8, 57.6], 4.0, i == 2, &mut rng));
                }
            }
            2 => {
                s_spec.needle_gain_db = -16.0;
                t_spec.needle_gain_db = -16.0;
            }
            3 => {
                s_spec.tissue_gain_db = 9.0;
                t_spec.tissue_gain_db = 9.0;
            }
            _ => {}
        }
        out.push(fnv(
            render_s_frame(&s_plane, &opts, &s_spec, 7 + case).image.as_raw(),
            FNV0,
        ));
        out.push(fnv(
            render_t_frame(&t_plane, &opts, &t_spec, 7 + case).image.as_raw(),
            FNV0,
        ));
    }
    out
}

fn file_bytes(dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
    for e in std::fs::read_dir(dir).expect("read_dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            file_bytes(&p, out);
        } else {
            out.insert(p.to_string_lossy().into_owned(), std::fs::read(&p).expect("read"));
        }
    }
}

/// A small session with every hard case, all its files (paths relative to the session).
fn session_digest() -> u64 {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = SimOptions {
        hard: HardCaseOptions::mixed(0.3),
        t_frames_in_translation: true,
        ..small_options(31)
    };
    simulate_session(&opts, dir.path()).expect("simulate");
    let mut files = BTreeMap::new();
    file_bytes(dir.path(), &mut files);
    let root = dir.path().to_string_lossy().into_owned();
    files.iter().fold(FNV0, |h, (path, bytes)| {
        let rel = path.strip_prefix(&root).unwrap_or(path);
        fnv(bytes, fnv(rel.as_bytes(), h))
    })
}

/// Digests of the renderer at 047fd0c (before appearance randomisation).
const FRAMES_BEFORE: [u64; 8] = [
    0x23b4_90da_419d_3de1,
    0xff9a_7ce8_dfd2_5df8,
    0x5411_d2a7_c11f_846c,
    0x7dcd_2a4b_9975_e94c,
    0x1114_b113_ae87_7d34,
    0xc840_1130_4275_ba3e,
    0x35c0_f20f_7d22_b68f,
    0x05d7_1021_540c_46a6,
];
const SESSION_BEFORE: u64 = 0xabd0_717d_f9b4_037d;

#[test]
fn clean_frames_and_sessions_are_unchanged() {
    let frames = frame_digests();
    let session = session_digest();
    println!("frames {frames:#018x?}\nsession {session:#018x}");
    assert_eq!(frames, FRAMES_BEFORE, "clean frames changed");
    assert_eq!(session, SESSION_BEFORE, "clean session files changed");
}
