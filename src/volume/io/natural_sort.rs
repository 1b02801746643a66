//! Natural order of file names: runs of digits compare as numbers, so `slice_2` comes before
//! `slice_10`; other characters compare case-insensitively, and the plain byte order breaks ties.

use std::cmp::Ordering;

/// A run of a name: digits (leading zeros stripped) or other characters.
#[derive(Debug, PartialEq, Eq)]
enum Run<'a> {
    Digits(&'a str),
    Text(&'a str),
}

fn runs(s: &str) -> Vec<Run<'_>> {
    let mut out = Vec::new();
    let mut start = 0;
    let bytes = s.as_bytes();
    while start < bytes.len() {
        let digit = bytes[start].is_ascii_digit();
        let mut end = start + 1;
        while end < bytes.len() && bytes[end].is_ascii_digit() == digit {
            end += 1;
        }
        // Digits are ASCII, so `start..end` falls on character boundaries.
        let run = &s[start..end];
        out.push(if digit { Run::Digits(run) } else { Run::Text(run) });
        start = end;
    }
    out
}

/// Compares two digit runs as whole numbers of any length.
fn cmp_digits(a: &str, b: &str) -> Ordering {
    let a = a.trim_start_matches('0');
    let b = b.trim_start_matches('0');
    a.len().cmp(&b.len()).then_with(|| a.cmp(b))
}

/// The natural order of `a` and `b`.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (ra, rb) = (runs(a), runs(b));
    for (x, y) in ra.iter().zip(&rb) {
        let o = match (x, y) {
            (Run::Digits(x), Run::Digits(y)) => cmp_digits(x, y),
            (Run::Text(x), Run::Text(y)) => x.to_lowercase().cmp(&y.to_lowercase()),
            (Run::Digits(_), Run::Text(_)) => Ordering::Less,
            (Run::Text(_), Run::Digits(_)) => Ordering::Greater,
        };
        if o != Ordering::Equal {
            return o;
        }
    }
    ra.len().cmp(&rb.len()).then_with(|| a.cmp(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_sort_by_value() {
        let mut names =
            vec!["slice_10.tif", "slice_2.tif", "slice_1.tif", "Slice_3.tif", "slice_002a.tif", "slice_0.tif"];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            ["slice_0.tif", "slice_1.tif", "slice_2.tif", "slice_002a.tif", "Slice_3.tif", "slice_10.tif"]
        );
    }

    #[test]
    fn long_digit_runs_and_ties() {
        assert_eq!(natural_cmp("a123456789012345678901", "a99"), Ordering::Greater);
        assert_eq!(natural_cmp("img007", "img7"), Ordering::Less, "ties fall back to byte order");
        assert_eq!(natural_cmp("x", "x"), Ordering::Equal);
        assert_eq!(natural_cmp("x9y", "x10"), Ordering::Less);
    }
}
