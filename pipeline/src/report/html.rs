//! HTML text helpers: escaping, number formatting, table rows, base64.

use std::fmt::Write as _;

/// `text` with `& < > " '` escaped for HTML content and attribute values.
pub fn esc(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A value with `decimals` decimals, `–` when not finite (a minus sign for negatives).
pub fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        let s = format!("{v:.decimals$}");
        // "-0.000" reads as a sign error; show it as 0.
        if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
            s[1..].to_string()
        } else {
            s
        }
    } else {
        "–".to_string()
    }
}

/// Millimetres as shown in every table of the report: 3 decimals (`format!("{:.3}")`).
pub fn mm(v: f64) -> String {
    num(v, 3)
}

/// A dimensionless ratio (proportions): 4 decimals.
pub fn ratio(v: f64) -> String {
    num(v, 4)
}

/// Degrees: 3 decimals.
pub fn deg(v: f64) -> String {
    num(v, 3)
}

/// A 3-vector as `(x, y, z)` with `decimals` decimals.
pub fn vec3(v: &[f64; 3], decimals: usize) -> String {
    format!(
        "({}, {}, {})",
        num(v[0], decimals),
        num(v[1], decimals),
        num(v[2], decimals)
    )
}

/// One table row: `<tr>` with `<th>` for the first cell and `<td class="n">` for the rest
/// (the cells are HTML, already escaped).
pub fn row(out: &mut String, cells: &[String]) {
    out.push_str("<tr>");
    for (i, c) in cells.iter().enumerate() {
        if i == 0 {
            let _ = write!(out, "<th scope=\"row\">{c}</th>");
        } else {
            let _ = write!(out, "<td>{c}</td>");
        }
    }
    out.push_str("</tr>\n");
}

/// A header row of `<th>` cells (HTML, already escaped).
pub fn head(out: &mut String, cells: &[&str]) {
    out.push_str("<thead><tr>");
    for c in cells {
        let _ = write!(out, "<th scope=\"col\">{c}</th>");
    }
    out.push_str("</tr></thead>\n");
}

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Standard base64 (RFC 4648, with `=` padding) of `bytes`.
pub fn base64(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        let sextet = |shift: u32| char::from(B64[((n >> shift) & 63) as usize]);
        out.push(sextet(18));
        out.push(sextet(12));
        out.push(if chunk.len() > 1 { sextet(6) } else { '=' });
        out.push(if chunk.len() > 2 { sextet(0) } else { '=' });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (input, expected) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(input.as_bytes()), expected, "input {input:?}");
        }
        assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
    }

    #[test]
    fn escaping_and_numbers() {
        assert_eq!(esc("<a href=\"x\">&'"), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;");
        assert_eq!(mm(0.12345), "0.123");
        assert_eq!(mm(-0.0001), "0.000");
        assert_eq!(mm(-1.5), "-1.500");
        assert_eq!(mm(f64::NAN), "–");
        assert_eq!(vec3(&[1.0, -2.0, 0.5], 1), "(1.0, -2.0, 0.5)");
    }
}
