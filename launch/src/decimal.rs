//! Writes an `f64` as Rust's `Display` does (the shortest digits that read back to the same
//! value, in plain positional notation, never an exponent), several times faster.
//!
//! The recorder formats some 40 numbers per telemetry row, and at N = 64 `Display` was the
//! largest part of its CPU (docs/performance.md). `zmij` (Schubfach) finds the shortest
//! round-trip digits fast; this module lays them out as `Display` does: `1e16` becomes
//! `10000000000000000`, `1.5e-7` becomes `0.00000015`, `100.0` becomes `100`.
//!
//! The one difference from `Display`: when two shortest candidates are exactly as close to
//! the value (a decimal tie, e.g. 9502165996657.0625 between `...657.062` and `...657.063`),
//! `zmij` takes the even last digit and `Display` the upper one. Both read back to the same
//! `f64`, so every reader of `telemetry.csv` gets the same numbers; the property tests check
//! the round trip, the length and the layout against `Display` on random bit patterns.

/// Appends the shortest round-trip text of `v` to `out`, in `Display`'s layout.
pub fn push_f64(out: &mut Vec<u8>, v: f64) {
    if !v.is_finite() {
        // NaN, inf, -inf: rare, and Display's spelling.
        use std::io::Write;
        let _ = write!(out, "{v}");
        return;
    }
    let mut buf = zmij::Buffer::new();
    let text = buf.format_finite(v).as_bytes();
    // Most telemetry values come without an exponent, already in Display's layout but for
    // the `.0` of an integral value (`100.0`, `-0.0`): shortest digits have no other trailing
    // zero.
    if !text.contains(&b'e') {
        out.extend_from_slice(text.strip_suffix(b".0").unwrap_or(text));
        return;
    }
    let (negative, text) = match text.split_first() {
        Some((b'-', rest)) => (true, rest),
        _ => (false, text),
    };
    let (mantissa, exponent) = match text.iter().position(|&c| c == b'e') {
        Some(i) => (&text[..i], parse_exponent(&text[i + 1..])),
        None => (text, 0),
    };
    // The digits without the point, and where the point goes: value = 0.DIGITS x 10^point.
    let mut digits = [0u8; 40];
    let mut len = 0;
    let mut point = mantissa.len() as i32;
    for &c in mantissa {
        if c == b'.' {
            point = len as i32;
        } else {
            digits[len] = c;
            len += 1;
        }
    }
    point += exponent;
    let mut first = 0;
    while first < len && digits[first] == b'0' {
        first += 1;
        point -= 1;
    }
    while len > first && digits[len - 1] == b'0' {
        len -= 1;
    }
    if negative {
        out.push(b'-');
    }
    let digits = &digits[first..len];
    if digits.is_empty() {
        out.push(b'0');
    } else if point <= 0 {
        out.extend_from_slice(b"0.");
        out.extend(std::iter::repeat_n(b'0', point.unsigned_abs() as usize));
        out.extend_from_slice(digits);
    } else if point as usize >= digits.len() {
        out.extend_from_slice(digits);
        out.extend(std::iter::repeat_n(b'0', point as usize - digits.len()));
    } else {
        let (int, frac) = digits.split_at(point as usize);
        out.extend_from_slice(int);
        out.push(b'.');
        out.extend_from_slice(frac);
    }
}

/// `+16`, `-7`, `308` as written by `zmij`.
fn parse_exponent(text: &[u8]) -> i32 {
    let (sign, digits) = match text.split_first() {
        Some((b'-', rest)) => (-1, rest),
        Some((b'+', rest)) => (1, rest),
        _ => (1, text),
    };
    sign * digits.iter().fold(0i32, |acc, &c| acc * 10 + i32::from(c - b'0'))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fast(v: f64) -> String {
        let mut out = Vec::new();
        push_f64(&mut out, v);
        String::from_utf8(out).unwrap()
    }

    /// `Display`'s text up to a tie in the last digit: the same length and layout, the same
    /// digits but the last, and the text reads back to `v` exactly.
    fn check(v: f64) -> Result<(), String> {
        let (got, want) = (fast(v), format!("{v}"));
        if got == want {
            return Ok(());
        }
        let reads_back = got.parse::<f64>().is_ok_and(|r| r.to_bits() == v.to_bits());
        let (gl, wl) = (got.as_bytes(), want.as_bytes());
        let tie = gl.len() == wl.len()
            && gl[..gl.len() - 1] == wl[..wl.len() - 1]
            && gl[gl.len() - 1].abs_diff(wl[wl.len() - 1]) == 1;
        if reads_back && tie {
            Ok(())
        } else {
            Err(format!("{v:e}: {got} against Display's {want}"))
        }
    }

    #[test]
    fn matches_display_at_the_edges() {
        let edges = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            100.0,
            0.1,
            0.3,
            1e15,
            1e16,
            1e17,
            1e21,
            1e22,
            1e23,
            1.5e-7,
            1e-5,
            1e-4,
            123.456,
            2.0f64.powi(53),
            2.0f64.powi(53) + 2.0,
            f64::MIN_POSITIVE,
            f64::MIN_POSITIVE / 3.0,
            f64::from_bits(1),
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            std::f64::consts::PI,
            std::f64::consts::TAU,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in edges {
            assert_eq!(fast(v), format!("{v}"), "{v:e}");
        }
    }

    #[test]
    fn a_decimal_tie_takes_the_even_digit_and_reads_back() {
        // 9502165996657.0625, exactly representable (a multiple of its ulp, 2^-9).
        let v = 9_502_165_996_657.0 + 1.0 / 16.0;
        assert_eq!(format!("{v}"), "9502165996657.063");
        assert_eq!(fast(v), "9502165996657.062");
        check(v).unwrap();
    }

    #[test]
    fn appends() {
        let mut out = b"x,".to_vec();
        push_f64(&mut out, 2.5);
        assert_eq!(out, b"x,2.5");
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(20_000))]

        #[test]
        fn is_display_up_to_ties_on_any_bit_pattern(bits in proptest::prelude::any::<u64>()) {
            let v = f64::from_bits(bits);
            if let Err(e) = check(v) {
                proptest::prop_assert!(false, "{}", e);
            }
        }

        #[test]
        fn is_display_up_to_ties_on_telemetry_like_values(v in -1e7f64..1e7, scale in -12i32..12) {
            let v = v * 10f64.powi(scale);
            if let Err(e) = check(v) {
                proptest::prop_assert!(false, "{}", e);
            }
        }
    }
}
