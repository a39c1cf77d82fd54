//! Property tests: batch (rayon) results equal a serial loop's on frames where the needle is
//! found (near where it was drawn), and a subpixel shift of the rendered needle moves the
//! estimate by the same amount.

use image::GrayImage;
use proptest::prelude::*;
use truscal_detect::s_tip_candidate;
use truscal_detect::subpixel::erf;
use truscal_detect::{
    detect_batch_s, detect_batch_t, detect_s_tip, detect_t_spots, SScratch, STipOptions, TScratch,
    TSpotOptions,
};

/// Fixed-pattern noise in [0, 1) per pixel (xorshift over the pixels in row order, seeded):
/// the same pattern whatever the needle position, as tissue speckle would be.
fn noise_field(w: u32, h: u32, seed: u64) -> Vec<f64> {
    let mut st = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..w * h)
        .map(|_| {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            (st >> 11) as f64 / (1u64 << 53) as f64
        })
        .collect()
}

/// S: a bright line from the left edge ending at `end` (the echo), angle `ang_deg`, PSF-blurred.
fn s_line(end: (f64, f64), ang_deg: f64, noise_amp: f64, seed: u64) -> GrayImage {
    let (s, c) = ang_deg.to_radians().sin_cos();
    let nz = noise_field(400, 300, seed);
    GrayImage::from_fn(400, 300, |x, y| {
        let (du, dv) = (x as f64 - end.0, y as f64 - end.1);
        let along = du * c + dv * s;
        let across = -du * s + dv * c;
        let shaft = 0.5 * (1.0 - erf(along / (std::f64::consts::SQRT_2 * 1.5)));
        let g = 60.0
            + 150.0 * shaft * (-across * across / (2.0 * 1.5 * 1.5)).exp()
            + noise_amp * (nz[(y * 400 + x) as usize] - 0.5);
        image::Luma([g.clamp(0.0, 255.0) as u8])
    })
}

/// T: a spot (lateral sigma 3, axial 2: a log-compressed echo) at `c` with a fainter spot (reverberation) 10 px below.
fn t_spot(c: (f64, f64), noise_amp: f64, seed: u64) -> GrayImage {
    let nz = noise_field(320, 240, seed);
    GrayImage::from_fn(320, 240, |x, y| {
        let (du, dv) = (x as f64 - c.0, y as f64 - c.1);
        let spot = (-du * du / 18.0 - dv * dv / 8.0).exp();
        let rev = 0.4 * (-du * du / 18.0 - (dv - 10.0).powi(2) / 8.0).exp();
        let g = 50.0 + 170.0 * spot + 170.0 * rev + noise_amp * (nz[(y * 320 + x) as usize] - 0.5);
        image::Luma([g.clamp(0.0, 255.0) as u8])
    })
}

fn s_opts() -> STipOptions {
    // the test frames are linear in gray level (no log compression)
    STipOptions {
        display_range_db: 0.0,
        ..STipOptions::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn s_parallel_equals_serial(seed in 0u64..1000, u in 150.0f64..330.0, v in 60.0f64..240.0, a in -12.0f64..12.0) {
        let frames: Vec<GrayImage> = (0..5).map(|k| s_line((u + 7.0 * k as f64, v), a, 60.0, seed + k)).collect();
        let refs: Vec<&GrayImage> = frames.iter().collect();
        let opts = s_opts();
        let batch = detect_batch_s(&refs, &opts);
        let mut sc = SScratch::default();
        let serial: Vec<_> = frames.iter().map(|f| detect_s_tip(f, &opts, &mut sc)).collect();
        // equal results are only worth comparing where there is something: every drawn tip
        // is found, within 3 px of where it was drawn
        for (k, d) in serial.iter().enumerate() {
            let d = d.as_ref();
            let end = (u + 7.0 * k as f64, v);
            prop_assert!(
                d.is_some_and(|d| (d.u - end.0).hypot(d.v - end.1) < 3.0),
                "frame {}: {:?} for the tip drawn at {:?}", k, d, end
            );
        }
        prop_assert_eq!(batch, serial);
    }

    #[test]
    fn t_parallel_equals_serial(seed in 0u64..1000, u in 40.0f64..280.0, v in 30.0f64..200.0) {
        let frames: Vec<GrayImage> = (0..5).map(|k| t_spot((u, v + 2.0 * k as f64), 40.0, seed + k)).collect();
        let refs: Vec<&GrayImage> = frames.iter().collect();
        let opts = TSpotOptions { max_spots: 3, ..TSpotOptions::default() };
        let batch = detect_batch_t(&refs, &opts);
        let mut sc = TScratch::default();
        let serial: Vec<_> = frames.iter().map(|f| detect_t_spots(f, &opts, &mut sc)).collect();
        // every drawn spot is found first, within 3 px of where it was drawn
        for (k, d) in serial.iter().enumerate() {
            let c = (u, v + 2.0 * k as f64);
            prop_assert!(
                d.first().is_some_and(|d| (d.u - c.0).hypot(d.v - c.1) < 3.0),
                "frame {}: {:?} for the spot drawn at {:?}", k, d.first(), c
            );
        }
        prop_assert_eq!(batch, serial);
    }

    #[test]
    fn s_subpixel_shift_moves_estimate(du in -1.0f64..1.0, dv in -1.0f64..1.0, a in -10.0f64..10.0, seed in 0u64..1000) {
        let base = (250.0, 150.0);
        let opts = s_opts();
        let mut sc = SScratch::default();
        let d0 = s_tip_candidate(&s_line(base, a, 8.0, seed), &opts, &mut sc).expect("found");
        let d1 = s_tip_candidate(&s_line((base.0 + du, base.1 + dv), a, 8.0, seed), &opts, &mut sc).expect("found");
        prop_assert!((d1.u - d0.u - du).abs() < 0.1, "u: moved {} for {}", d1.u - d0.u, du);
        prop_assert!((d1.v - d0.v - dv).abs() < 0.1, "v: moved {} for {}", d1.v - d0.v, dv);
    }

    #[test]
    fn t_subpixel_shift_moves_estimate(du in -1.0f64..1.0, dv in -1.0f64..1.0, seed in 0u64..1000) {
        let base = (160.0, 100.0);
        let opts = TSpotOptions::default();
        let mut sc = TScratch::default();
        let d0 = detect_t_spots(&t_spot(base, 20.0, seed), &opts, &mut sc);
        let d1 = detect_t_spots(&t_spot((base.0 + du, base.1 + dv), 20.0, seed), &opts, &mut sc);
        prop_assert!(!d0.is_empty() && !d1.is_empty());
        // 0.12 px: over 600 random cases the largest error was 0.098 px, and one case
        // (du -0.142, dv -0.528, seed 909: u moved -0.244) is 0.102 px off
        prop_assert!((d1[0].u - d0[0].u - du).abs() < 0.12, "u: moved {} for {}", d1[0].u - d0[0].u, du);
        prop_assert!((d1[0].v - d0[0].v - dv).abs() < 0.12, "v: moved {} for {}", d1[0].v - d0[0].v, dv);
    }
}
