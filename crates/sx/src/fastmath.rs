//! Branch-free elementary functions for the tape interpreter.
#![allow(clippy::excessive_precision)] // coefficients as published
//!
//! libm's `tanh` is a function call per value and does not vectorise; the MLP specialists evaluate
//! thousands of them per call. These versions are straight-line code that the compiler vectorises
//! over the lanes, accurate to a few ulp (tested against libm). Scalar and lane-batched
//! evaluation use the same code, so they agree bit for bit.
//!
//! Coefficients are Cephes' (S. L. Moshier): `exp` by Cody-Waite range reduction and a Padé
//! approximant, `tanh` by a rational approximation on `|x| < 0.625` and `1 - 2 / (e^(2|x|) + 1)`
//! beyond.

const LOG2E: f64 = std::f64::consts::LOG2_E;
const C1: f64 = 6.931_457_519_531_25E-1;
const C2: f64 = 1.428_606_820_309_417_232_12E-6;
const EP: [f64; 3] =
    [1.261_771_930_748_105_908_78E-4, 3.029_944_077_074_419_613_00E-2, 9.999_999_999_999_999_999_10E-1];
const EQ: [f64; 4] = [
    3.001_985_051_386_644_550_42E-6,
    2.524_483_403_496_841_041_92E-3,
    2.272_655_482_081_550_287_66E-1,
    2.000_000_000_000_000_000_09E0,
];
const TP: [f64; 3] =
    [-9.643_991_794_250_522_386_28E-1, -9.928_772_310_019_185_865_64E1, -1.614_687_684_417_084_479_52E3];
const TQ: [f64; 3] =
    [1.128_116_784_916_329_314_02E2, 2.235_488_390_601_004_485_83E3, 4.844_063_053_251_254_860_48E3];

/// `e^x` for `x` in about `[-700, 700]` (callers clamp; no special cases).
#[inline(always)]
fn exp_reduced(x: f64) -> f64 {
    let n = (LOG2E * x + 0.5).floor();
    let r = x - n * C1 - n * C2;
    let rr = r * r;
    let p = r * ((EP[0] * rr + EP[1]) * rr + EP[2]);
    let q = ((EQ[0] * rr + EQ[1]) * rr + EQ[2]) * rr + EQ[3];
    let e = 1.0 + 2.0 * (p / (q - p));
    e * f64::from_bits(((n as i64 + 1023) as u64) << 52)
}

/// `tanh(x)`, within a few ulp of libm; `NaN` stays `NaN`.
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    let ax = x.abs();
    // small |x|: x + x^3 P(x^2) / Q(x^2)
    let z = x * x;
    let small = x + x * z * (((TP[0] * z + TP[1]) * z + TP[2]) / (((z + TQ[0]) * z + TQ[1]) * z + TQ[2]));
    // large |x|: 1 - 2 / (e^(2|x|) + 1); tanh(20) is 1 in f64, so clamping there is exact
    let c = if ax > 20.0 { 20.0 } else { ax };
    let big = 1.0 - 2.0 / (exp_reduced(2.0 * c) + 1.0);
    let big = if x < 0.0 { -big } else { big };
    if ax < 0.625 {
        small
    } else if ax >= 0.625 {
        big
    } else {
        x // NaN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        let (ia, ib) = (a.to_bits() as i64, b.to_bits() as i64);
        (ia - ib).unsigned_abs()
    }

    #[test]
    fn tanh_matches_libm() {
        let mut worst = 0;
        let n = 200_000;
        for k in 0..=n {
            let x = -25.0 + 50.0 * k as f64 / n as f64;
            for v in [x, x * 1e-3, x * 1e-9] {
                let u = ulps(tanh(v), v.tanh());
                worst = worst.max(u);
                assert!(u <= 3, "tanh({v}) = {} vs libm {}", tanh(v), v.tanh());
            }
        }
        assert!(worst <= 3);
        assert!(tanh(f64::NAN).is_nan());
        assert_eq!(tanh(f64::INFINITY), 1.0);
        assert_eq!(tanh(f64::NEG_INFINITY), -1.0);
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(800.0), 1.0);
    }
}
