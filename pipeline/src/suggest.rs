//! "Did you mean ...?": the known name an unknown key or column was most likely meant to be.

/// Optimal string alignment distance (Levenshtein with adjacent transpositions), in characters.
fn distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    // rows i-2, i-1 and i of the table
    let mut prev2 = vec![0; b.len() + 1];
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for i in 1..=a.len() {
        cur[0] = i;
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            let mut d = (prev[j] + 1).min(cur[j - 1] + 1).min(prev[j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                d = d.min(prev2[j - 2] + 1);
            }
            cur[j] = d;
        }
        std::mem::swap(&mut prev2, &mut prev);
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// The name of `known` that `unknown` is a likely misspelling of: the same name in another
/// case or with `-` for `_`, the name without its unit suffix (`spacing` for `spacing_mm`), or,
/// for names of 4 characters or more, one within 1 edit (2 edits from 7 characters on; an edit
/// is a character inserted, deleted, replaced or two swapped). `None` when no name is that
/// close, or when two are equally close.
pub(crate) fn closest<'a>(unknown: &str, known: &[&'a str]) -> Option<&'a str> {
    let norm = |s: &str| s.to_ascii_lowercase().replace('-', "_");
    let u = norm(unknown);
    if let Some(k) = known.iter().find(|k| norm(k) == u) {
        return Some(k);
    }
    if let Some(k) = known
        .iter()
        .find(|k| k.rsplit_once('_').is_some_and(|(stem, _)| stem == u))
    {
        return Some(k);
    }
    let mut best: Option<(usize, &str)> = None;
    let mut tie = false;
    for k in known {
        let chars = k.chars().count();
        if chars < 4 {
            continue;
        }
        let limit = if chars >= 7 { 2 } else { 1 };
        let d = distance(&u, &norm(k));
        if d > limit {
            continue;
        }
        match best {
            Some((b, _)) if d > b => {}
            Some((b, _)) if d == b => tie = true,
            _ => {
                best = Some((d, k));
                tie = false;
            }
        }
    }
    best.filter(|_| !tie).map(|(_, k)| k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_counts_edits_and_swaps() {
        assert_eq!(distance("spacng_mm", "spacing_mm"), 1);
        assert_eq!(distance("spacnig_mm", "spacing_mm"), 1);
        assert_eq!(distance("abc", "abc"), 0);
        assert_eq!(distance("", "abc"), 3);
        assert_eq!(distance("kitten", "sitting"), 3);
    }

    #[test]
    fn close_names_are_suggested_far_ones_not() {
        let plane = ["spacing_mm", "roi_px", "apex_px"];
        assert_eq!(closest("spacng_mm", &plane), Some("spacing_mm"));
        assert_eq!(closest("spacing", &plane), Some("spacing_mm"));
        assert_eq!(closest("Spacing-MM", &plane), Some("spacing_mm"));
        assert_eq!(closest("apex", &plane), Some("apex_px"));
        assert_eq!(closest("apx_px", &plane), Some("apex_px"));
        assert_eq!(closest("gain_db", &plane), None);
        assert_eq!(closest("depth_mm", &plane), None);
        // single letters: only another case of the same letter
        assert_eq!(closest("s", &["S", "T"]), Some("S"));
        assert_eq!(closest("X", &["S", "T"]), None);
        assert_eq!(closest("plane", &["format", "planes", "needle"]), Some("planes"));
        assert_eq!(closest("neddle", &["format", "planes", "needle"]), Some("needle"));
        assert_eq!(closest("probe", &["format", "planes", "needle"]), None);
        assert_eq!(closest("s_img", &["s_image", "t_image"]), Some("s_image"));
        assert_eq!(closest("img", &["s_image", "t_image"]), None);
        assert_eq!(closest("s_imge", &["s_image", "t_image"]), Some("s_image"));
    }
}
