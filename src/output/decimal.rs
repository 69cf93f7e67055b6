//! Floats as plain decimal text, exactly as Rust's `{}` prints them: the shortest digits that
//! read back to the same value, never an exponent (`0.0000001`, `100000000000000000000`,
//! `-0`, `1`). The digits come from the Żmij algorithm (`zmij`, already built for serde_json),
//! whose shortest digits are the standard library's but where two shortest texts are equally
//! near (then Żmij takes the even one, the standard library the one above); the layout and
//! that tie are ours. Why: the per-vertex CSV prints seven floats a row, and `{}` (Grisu with
//! a Dragon fallback) took 2.2–2.7× as long per float, twice as long per row (benches/README.md,
//! "Issue 20, eighth round"). The
//! tests compare with `{}` on every power of ten, ties, and random bit patterns; an offline run
//! matched it on every 13th f32 bit pattern and 10⁸ f64 values.
//!
//! May use: nothing of the crate.

/// Append `v` as `{}` prints it.
pub fn push_f64(s: &mut String, v: f64) {
    let bits = v.to_bits();
    let (exp, frac) = ((bits >> 52 & 0x7ff) as i32, bits & ((1 << 52) - 1));
    let (m, e) = match exp {
        0 => (frac, -1074),
        _ => (frac | 1 << 52, exp - 1075),
    };
    if !(v.is_finite() && lay_out(s, zmij::Buffer::new().format_finite(v), m, e)) {
        push_std(s, v);
    }
}

/// Append `v` as `{}` prints it.
pub fn push_f32(s: &mut String, v: f32) {
    let bits = v.to_bits();
    let (exp, frac) = (
        (bits >> 23 & 0xff) as i32,
        u64::from(bits & ((1 << 23) - 1)),
    );
    let (m, e) = match exp {
        0 => (frac, -149),
        _ => (frac | 1 << 23, exp - 150),
    };
    if !(v.is_finite() && lay_out(s, zmij::Buffer::new().format_finite(v), m, e)) {
        push_std(s, v);
    }
}

#[cold]
fn push_std(s: &mut String, v: impl std::fmt::Display) {
    use std::fmt::Write;
    // Writing to a String cannot fail.
    let _ = write!(s, "{v}");
}

/// `z`, a finite float `m·2^e` in Żmij's form (`-1.5e-7`, `123.0`, `1e+16`, `0.001`),
/// written without an exponent and without insignificant zeros, and with the standard
/// library's choice where two shortest texts are equally near ([`halfway_up`]). `false` (and
/// nothing written) for a form it does not know, which the caller then prints through the
/// standard library.
fn lay_out(s: &mut String, z: &str, m: u64, e: i32) -> bool {
    // The common form, `digits.digits` without an exponent, is already the text `{}` prints,
    // but for the `.0` Żmij gives integers and a possible tie ([`halfway_up`]).
    let b = z.as_bytes();
    if !b.contains(&b'e')
        && let Some(dot) = b.iter().position(|&c| c == b'.')
    {
        if &b[dot + 1..] == b"0" {
            s.push_str(&z[..dot]);
            return true;
        }
        if exact_digits(m, e) != Some(b.len() as i32 - dot as i32) {
            s.push_str(z);
            return true;
        }
    }
    let z = b;
    let neg = z.first() == Some(&b'-');
    // The significant digits, where the decimal point falls among them, and the exponent.
    let mut digits = [0u8; 24];
    let (mut n, mut point, mut seen_point) = (0usize, 0i32, false);
    let mut i = usize::from(neg);
    while i < z.len() {
        match z[i] {
            b'0'..=b'9' => {
                if n == 0 && z[i] == b'0' {
                    // A leading zero: after the point it moves the first digit right.
                    if seen_point {
                        point -= 1;
                    }
                } else {
                    if n == digits.len() {
                        return false;
                    }
                    digits[n] = z[i];
                    n += 1;
                    if !seen_point {
                        point += 1;
                    }
                }
            }
            b'.' if !seen_point => seen_point = true,
            b'e' | b'E' => {
                let Some(x) = std::str::from_utf8(&z[i + 1..])
                    .ok()
                    .and_then(|t| t.parse::<i32>().ok())
                    .filter(|x| x.abs() < 1000)
                else {
                    return false;
                };
                point += x;
                break;
            }
            _ => return false,
        }
        i += 1;
    }
    while n > 0 && digits[n - 1] == b'0' {
        n -= 1;
    }
    if n > 0 && halfway_up(&digits[..n], n as i32 - point, m, e) {
        // One more in the last digit, carried; a carry out of the first digit moves the point.
        let mut j = n;
        loop {
            if j == 0 {
                // All nines: the digits become 1 followed by zeros.
                digits[0] = b'1';
                digits[1..n].fill(b'0');
                point += 1;
                break;
            }
            j -= 1;
            if digits[j] == b'9' {
                digits[j] = b'0';
            } else {
                digits[j] += 1;
                break;
            }
        }
        while n > 0 && digits[n - 1] == b'0' {
            n -= 1;
        }
    }
    // ASCII digits (every byte was matched above).
    let Ok(text) = std::str::from_utf8(&digits[..n]) else {
        return false;
    };
    if neg {
        s.push('-');
    }
    let len = n as i32;
    if n == 0 {
        s.push('0');
    } else if point <= 0 {
        s.push_str("0.");
        push_zeros(s, -point);
        s.push_str(text);
    } else if point >= len {
        s.push_str(text);
        push_zeros(s, point - len);
    } else {
        let (a, b) = text.split_at(point as usize);
        s.push_str(a);
        s.push('.');
        s.push_str(b);
    }
    true
}

/// The digits after the point of `m·2^e` written out exactly (`-e` less the factors of two of
/// `m`), `None` for zero.
fn exact_digits(m: u64, e: i32) -> Option<i32> {
    (m != 0).then(|| -(e + m.trailing_zeros() as i32))
}

fn push_zeros(s: &mut String, mut k: i32) {
    const ZEROS: &str = "0000000000000000000000000000000000000000000000000000000000000000";
    while k > 0 {
        let c = k.min(ZEROS.len() as i32);
        s.push_str(&ZEROS[..c as usize]);
        k -= c;
    }
}

/// Whether `m·2^e` lies exactly halfway between `digits` (significant, in order, `frac` of
/// them after the point) and the text one more in their last place, which is then as short
/// and as near: Żmij breaks that tie to an even last digit, the standard library upwards
/// (away from zero). Such a value has exactly one more digit than `digits`, a 5, so with `m`
/// odd it is `m·5^k / 10^k` with `k = -e = frac + 1` and `m·5^k = 10·digits + 5`. (Short
/// mantissas make this common in f32: `0.306640625`, 157/512, prints `0.30664063`.)
fn halfway_up(digits: &[u8], frac: i32, m: u64, e: i32) -> bool {
    // 10·digits + 5 < 10^25 (at most 24 digits) bounds 5^k: k ≤ 35.
    let Some(k) = exact_digits(m, e).filter(|&k| k == frac + 1 && (1..=35).contains(&k)) else {
        return false;
    };
    let m = m >> m.trailing_zeros();
    let Some(exact) = u128::from(m).checked_mul(5u128.pow(k as u32)) else {
        return false;
    };
    let d = digits
        .iter()
        .fold(0u128, |acc, &b| acc * 10 + u128::from(b - b'0'));
    exact == d * 10 + 5
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64, so the test owns its inputs.
    fn next(state: &mut u64) -> u64 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn f64_text(v: f64) -> String {
        let mut s = String::new();
        push_f64(&mut s, v);
        s
    }

    fn f32_text(v: f32) -> String {
        let mut s = String::new();
        push_f32(&mut s, v);
        s
    }

    #[test]
    fn floats_print_as_display_does() {
        let specials64 = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-7,
            1.5e-7,
            123.0,
            1e15,
            1e16,
            1e21,
            1e22,
            1e23,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            1.0 / 3.0,
            9007199254740993.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in specials64 {
            assert_eq!(f64_text(v), format!("{v}"), "{v:e}");
        }
        let specials32 = [
            0.0f32,
            -0.0,
            1.0,
            0.14648438,
            1e-7,
            16777216.0,
            1e10,
            f32::MIN_POSITIVE,
            1e-45,
            f32::MAX,
            f32::MIN,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        for v in specials32 {
            assert_eq!(f32_text(v), format!("{v}"), "{v:e}");
        }
        // Every power of ten and its neighbours, then random bit patterns (all exponents)
        // and random values of a scene's magnitudes.
        for e in -320..=308 {
            let p: f64 = format!("1e{e}").parse().unwrap();
            for v in [
                p,
                f64::from_bits(p.to_bits() + 1),
                f64::from_bits(p.to_bits() - 1),
            ] {
                assert_eq!(f64_text(v), format!("{v}"), "{v:e}");
            }
        }
        for e in -45..=38 {
            let p: f32 = format!("1e{e}").parse().unwrap();
            for v in [
                p,
                f32::from_bits(p.to_bits() + 1),
                f32::from_bits(p.to_bits() - 1),
            ] {
                assert_eq!(f32_text(v), format!("{v}"), "{v:e}");
            }
        }
        // Values with short mantissas, where two shortest texts are often equally near.
        let mut st = 11u64;
        for _ in 0..200_000 {
            let r = next(&mut st);
            let k = (r % 24) as i32 + 1;
            let m32 = ((r >> 8) % (1 << 22)) | 1;
            let a = m32 as f32 / (1u64 << k) as f32;
            assert_eq!(f32_text(a), format!("{a}"), "{a:e}");
            assert_eq!(f32_text(-a), format!("{}", -a), "{a:e}");
            let k = (r % 40) as i32 + 1;
            let m64 = ((r >> 8) % (1 << 52)) | 1;
            let b = m64 as f64 / (1u64 << k) as f64;
            assert_eq!(f64_text(b), format!("{b}"), "{b:e}");
            let c = (m32 as f64) / (1u64 << k) as f64;
            assert_eq!(f64_text(c), format!("{c}"), "{c:e}");
        }
        let mut st = 7u64;
        for _ in 0..200_000 {
            let r = next(&mut st);
            let a = f64::from_bits(r);
            assert_eq!(f64_text(a), format!("{a}"), "{a:e}");
            let b = f32::from_bits((r >> 32) as u32);
            assert_eq!(f32_text(b), format!("{b}"), "{b:e}");
            let c = (r >> 11) as f64 / (1u64 << 53) as f64 * 2000.0 - 1000.0;
            assert_eq!(f64_text(c), format!("{c}"), "{c:e}");
            assert_eq!(f32_text(c as f32), format!("{}", c as f32), "{c:e}");
        }
    }
}
