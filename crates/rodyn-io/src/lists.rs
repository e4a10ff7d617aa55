//! TUM list files (`timestamp path`) and timestamp association.

use crate::{IoError, Result};
use std::path::Path;

/// Reads a text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| IoError::read(path, e))
}

/// Non-comment lines of a TUM text file as (1-based line number, fields). Handles `#`
/// comments, blank lines, CRLF endings, and commas as separators.
pub(crate) fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.trim_end_matches('\r').trim();
        if line.is_empty() || line.starts_with('#') {
            return None;
        }
        let fields: Vec<&str> = line.split(|c: char| c.is_whitespace() || c == ',').filter(|f| !f.is_empty()).collect();
        Some((i + 1, fields))
    })
}

/// Parses a finite float, naming the file, line and field on failure.
pub(crate) fn parse_f64(path: &Path, line: usize, field: &str, what: &str) -> Result<f64> {
    let v: f64 = field.parse().map_err(|_| IoError::parse(path, line, format!("{what} `{field}` is not a number")))?;
    if !v.is_finite() {
        return Err(IoError::parse(path, line, format!("{what} is {field}; expected a finite number")));
    }
    Ok(v)
}

/// Reads a `timestamp path` list (rgb.txt, depth.txt).
pub(crate) fn read_list(path: &Path) -> Result<Vec<(f64, String)>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (line, fields) in data_lines(&text) {
        if fields.len() != 2 {
            return Err(IoError::parse(
                path,
                line,
                format!("expected `timestamp filename`, found {} fields", fields.len()),
            ));
        }
        let t = parse_f64(path, line, fields[0], "timestamp")?;
        out.push((t, fields[1].to_string()));
    }
    Ok(out)
}

/// Associates two sorted timestamp lists one-to-one, as the TUM benchmark's `associate.py`
/// does: every pair closer than `max_diff_s` is a candidate, candidates are taken closest first,
/// each stamp used at most once. Returns index pairs `(i_a, i_b)` sorted by `i_a`.
///
/// `a` and `b` must be sorted ascending.
pub fn associate(a: &[f64], b: &[f64], max_diff_s: f64) -> Vec<(usize, usize)> {
    let mut candidates = Vec::new();
    for (i, &ta) in a.iter().enumerate() {
        let start = b.partition_point(|&tb| tb < ta - max_diff_s);
        for (j, &tb) in b.iter().enumerate().skip(start) {
            if tb > ta + max_diff_s {
                break;
            }
            let d = (ta - tb).abs();
            if d <= max_diff_s {
                candidates.push((d, i, j));
            }
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    let mut used_a = vec![false; a.len()];
    let mut used_b = vec![false; b.len()];
    let mut pairs = Vec::new();
    for (_, i, j) in candidates {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            pairs.push((i, j));
        }
    }
    pairs.sort_unstable();
    pairs
}

/// Index of the stamp in sorted `b` nearest to `t`, if within `max_diff_s`.
pub(crate) fn nearest(b: &[f64], t: f64, max_diff_s: f64) -> Option<usize> {
    let k = b.partition_point(|&x| x < t);
    let mut best: Option<(usize, f64)> = None;
    for j in [k.wrapping_sub(1), k] {
        if let Some(&x) = b.get(j) {
            let d = (x - t).abs();
            if d <= max_diff_s && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((j, d));
            }
        }
    }
    best.map(|(j, _)| j)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn association_is_one_to_one_and_closest_first() {
        let a = [0.0, 0.033, 0.066, 0.5];
        let b = [0.001, 0.03, 0.031, 0.07, 0.9];
        let pairs = associate(&a, &b, 0.02);
        assert_eq!(pairs, vec![(0, 0), (1, 2), (2, 3)]);
    }

    #[test]
    fn nearest_respects_tolerance() {
        let b = [0.0, 1.0, 2.0];
        assert_eq!(nearest(&b, 1.01, 0.02), Some(1));
        assert_eq!(nearest(&b, 1.5, 0.02), None);
        assert_eq!(nearest(&b, -0.01, 0.02), Some(0));
        assert_eq!(nearest(&b, 2.01, 0.02), Some(2));
        assert_eq!(nearest(&[], 2.01, 0.02), None);
    }

    #[test]
    fn data_lines_skip_comments_blank_and_crlf() {
        let text = "# comment\r\n\r\n1.0 rgb/a.png\r\n  2.0\trgb/b.png  \n";
        let lines: Vec<_> = data_lines(text).collect();
        assert_eq!(lines, vec![(3, vec!["1.0", "rgb/a.png"]), (4, vec!["2.0", "rgb/b.png"])]);
    }
}
