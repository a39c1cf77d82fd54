//! Tests of [`super`] (the S-plane tip detector), kept apart to keep the module short.

use super::*;

use crate::test_rng::Rng;

/// Bright line from the left edge to `tip` at `angle_deg`, over uniform noise, with the
/// needle's first reverberation (half as bright, 12 px = one diameter deeper along `+v`).
fn render(tip: (f64, f64), angle_deg: f64, noise: f64, seed: u64) -> GrayImage {
    let mut rng = Rng(seed | 1);
    let (s, c) = angle_deg.to_radians().sin_cos();
    GrayImage::from_fn(400, 300, |x, y| {
        let echo = |dv0: f64| {
            let (du, dv) = (x as f64 - tip.0, y as f64 - dv0 - tip.1);
            let along = du * c + dv * s; // <= 0 on the shaft
            let across = -du * s + dv * c;
            let shaft = 0.5 * (1.0 - crate::subpixel::erf(along / (std::f64::consts::SQRT_2 * 1.5)));
            shaft * (-across * across / (2.0 * 1.2 * 1.2)).exp()
        };
        let val = 40.0 + 160.0 * echo(0.0) + 80.0 * echo(12.0) + noise * (rng.next() - 0.5);
        image::Luma([val.clamp(0.0, 255.0) as u8])
    })
}

#[test]
fn finds_tip_of_a_bright_line() {
    let mut sc = SScratch::default();
    for (i, &(tip, ang)) in [
        ((250.3, 140.6), 5.0),
        ((300.0, 100.2), -10.0),
        ((180.7, 200.0), 0.0),
    ]
    .iter()
    .enumerate()
    {
        let f = render(tip, ang, 40.0, i as u64 + 1);
        // linear gray levels; the axis is one radius along the line's normal toward +v
        let opts = STipOptions {
            axis_offset_px: 6.0,
            display_range_db: 0.0,
            ..Default::default()
        };
        let d = detect_s_tip(&f, &opts, &mut sc).expect("found");
        let (s, c) = ang.to_radians().sin_cos();
        let want = (tip.0 - 6.0 * s, tip.1 + 6.0 * c);
        assert!(
            (d.u - want.0).abs() < 0.7 && (d.v - want.1).abs() < 0.5,
            "{d:?} vs {want:?}"
        );
        assert!(d.score >= 0.3, "{d:?}");
    }
}

#[test]
fn tip_end_is_automatic_for_needles_entering_from_either_side() {
    let mut sc = SScratch::default();
    let tip = (250.3, 140.6);
    let f = render(tip, 5.0, 40.0, 4);
    let mirrored = image::imageops::flip_horizontal(&f);
    let want = ((f.width() - 1) as f64 - tip.0, tip.1);
    let opts = STipOptions {
        display_range_db: 0.0,
        ..Default::default()
    };
    assert_eq!(opts.tip_toward_positive_u, None);
    let d = detect_s_tip(&f, &opts, &mut sc).expect("found");
    assert!((d.u - tip.0).abs() < 0.7 && (d.v - tip.1).abs() < 0.5, "{d:?}");
    let d = detect_s_tip(&mirrored, &opts, &mut sc).expect("found");
    assert!(
        (d.u - want.0).abs() < 0.7 && (d.v - want.1).abs() < 0.5,
        "{d:?} vs {want:?}"
    );
    // forcing the wrong end does not report the tip
    let wrong = STipOptions {
        tip_toward_positive_u: Some(true),
        ..opts.clone()
    };
    let d = detect_s_tip(&mirrored, &wrong, &mut sc);
    assert!(d.is_none_or(|d| (d.u - want.0).abs() > 5.0), "{d:?}");
    let right = STipOptions {
        tip_toward_positive_u: Some(false),
        ..opts
    };
    let d = detect_s_tip(&mirrored, &right, &mut sc).expect("found");
    assert!((d.u - want.0).abs() < 0.7, "{d:?}");
}

/// The vectorised split statistics are the scalar formula's, bit for bit.
#[test]
fn split_stats_equal_the_formula() {
    let mut rng = Rng(7);
    let n = 301;
    let mut pre = vec![0.0f64];
    for _ in 0..n {
        let x = if rng.next() < 0.1 { 0.0 } else { 200.0 * rng.next() };
        pre.push(pre[pre.len() - 1] + x);
    }
    let counts: Vec<f64> = (0..=n).map(|k| k as f64).collect();
    let mut out = Vec::new();
    for (hi, ks) in [(n, 40..n - 5), (n, 1..n), (120, 5..80), (10, 5..10), (n, 0..4)] {
        split_stats(&pre, &counts, hi, ks.clone(), &mut out);
        let want: Vec<f64> = ks
            .clone()
            .filter(|&k| k >= 1 && k < hi)
            .map(|k| {
                let (nl, nr) = (k as f64, (hi - k) as f64);
                let ml = (pre[k] - pre[0]) / nl;
                let mr = (pre[hi] - pre[k]) / nr;
                (ml - mr) * (nl * nr / (nl + nr)).sqrt()
            })
            .collect();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&out), bits(&want), "hi {hi} ks {ks:?}");
    }
}

#[test]
fn noise_only_is_not_found() {
    let mut sc = SScratch::default();
    let mut rng = Rng(99);
    let f = GrayImage::from_fn(400, 300, |_, _| image::Luma([(60.0 + 80.0 * rng.next()) as u8]));
    let d = s_tip_candidate(&f, &STipOptions::default(), &mut sc);
    assert!(d.is_none_or(|d| d.score < 0.3), "{d:?}");
    assert!(detect_s_tip(&f, &STipOptions::default(), &mut sc).is_none());
    assert!(detect_s_tip(&GrayImage::new(8, 8), &STipOptions::default(), &mut sc).is_none());
}

/// A tissue boundary running on from the tip along the needle's line (0.6 of its echo, no
/// reverberation): the second look near the expected tip reads the echo's own fall there.
#[test]
fn second_look_reads_the_end_near_the_expected_tip() {
    let mut sc = SScratch::default();
    let opts = STipOptions {
        axis_offset_px: 6.0,
        display_range_db: 0.0,
        ..Default::default()
    };
    for (i, &(tip, ang)) in [((200.3, 140.6), 4.0), ((170.0, 120.2), -6.0)].iter().enumerate() {
        let f = render(tip, ang, 40.0, 20 + i as u64);
        let (s, c) = ang.to_radians().sin_cos();
        // the boundary: from the tip on to 150 px beyond it, on the echo's line
        let f = GrayImage::from_fn(f.width(), f.height(), |x, y| {
            let (du, dv) = (x as f64 - tip.0, y as f64 - tip.1);
            let (along, across) = (du * c + dv * s, -du * s + dv * c);
            let on = if (0.0..150.0).contains(&along) { 1.0 } else { 0.0 };
            let add = 96.0 * on * (-across * across / (2.0 * 1.2 * 1.2)).exp();
            image::Luma([(f64::from(f.get_pixel(x, y)[0]) + add).min(255.0) as u8])
        });
        let want = (tip.0 - 6.0 * s, tip.1 + 6.0 * c);
        let whole = s_tip_candidate(&f, &opts, &mut sc).expect("a candidate");
        let near = s_tip_candidates_near(&f, &opts, &mut sc, (want.0 + 4.0, want.1 - 1.0), 12.0);
        let d = near.first().expect("found near the expected tip").tip;
        eprintln!(
            "case {i}: whole frame {:.1} px from the tip, second look {:.2} px",
            (whole.u - want.0).hypot(whole.v - want.1),
            (d.u - want.0).hypot(d.v - want.1)
        );
        assert!((d.u - want.0).hypot(d.v - want.1) < 1.5, "{d:?} vs {want:?}");
        for c in &near {
            assert!(
                (c.tip.u - want.0 - 4.0).hypot(c.tip.v - want.1 + 1.0) <= 12.0,
                "{c:?}"
            );
        }
    }
    // nothing expected where no line passes
    let f = render((200.3, 140.6), 4.0, 40.0, 3);
    assert!(s_tip_candidates_near(&f, &opts, &mut sc, (300.0, 40.0), 12.0).is_empty());
}
