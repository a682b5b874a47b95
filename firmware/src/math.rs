//! The one place that does arithmetic beyond `+ - *`: the [`Real`] number trait the
//! controllers are written against, with two implementations.
//!
//! * `f32`, through `libm` (correctly rounded; called by name, so host tests and targets
//!   compute the same numbers: std's inherent methods never get a say).
//! * [`Fx`], Q16.16 fixed point on `i32` with `i64` intermediates: integer instructions
//!   only, so on a Cortex-M0 it links no soft-float routine. Every operation saturates
//!   instead of overflowing, a zero divisor saturates, and nothing panics.
//!
//! Accuracy of [`Fx`] (tested against std's `f64` below): sqrt within 2⁻¹⁶ relative plus
//! one LSB, atan2 within 5e-5 rad, sin/cos within 5e-5.

use core::ops::{Add, Div, Mul, Neg, Sub};

/// A real number type the controllers can be written against.
pub trait Real:
    Copy
    + PartialOrd
    + core::fmt::Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// π.
    const PI: Self;
    /// Make a number from thousandths (`from_milli(1500)` is 1.5).
    fn from_milli(v: i32) -> Self;
    /// Make a number from an integer.
    fn from_int(v: i32) -> Self;
    /// Return the number in thousandths, rounded to nearest, saturating.
    fn to_milli(self) -> i32;
    /// Return an `f64` (for tests and reports).
    fn to_f64(self) -> f64;
    /// Square root; 0 for negative input.
    fn sqrt(self) -> Self;
    /// Four-quadrant arctangent of `self / x`, in (−π, π].
    fn atan2(self, x: Self) -> Self;
    /// Sine.
    fn sin(self) -> Self;
    /// Cosine.
    fn cos(self) -> Self;

    /// Absolute value.
    fn abs(self) -> Self {
        if self < Self::ZERO { -self } else { self }
    }
    /// The smaller of two.
    fn min(self, o: Self) -> Self {
        if o < self { o } else { self }
    }
    /// The larger of two.
    fn max(self, o: Self) -> Self {
        if o > self { o } else { self }
    }
    /// Clamp into `[lo, hi]`.
    fn clamp(self, lo: Self, hi: Self) -> Self {
        self.max(lo).min(hi)
    }
    /// Wrap an angle into (−π, π].
    fn wrap_angle(self) -> Self {
        let two_pi = Self::PI + Self::PI;
        let mut a = self;
        // At most a few iterations for any angle the controllers produce; bounded anyway.
        for _ in 0..64 {
            if a > Self::PI {
                a = a - two_pi;
            } else if a <= -Self::PI {
                a = a + two_pi;
            } else {
                break;
            }
        }
        a
    }
    /// `a·b + c·d`: for [`Fx`] each product rounded as `*` rounds it and the sum
    /// saturated once (the same value as `a * b + c * d` whenever both products are in
    /// range), for the dot products of the navigator's inner loops.
    #[inline]
    fn dot(a: Self, b: Self, c: Self, d: Self) -> Self {
        a * b + c * d
    }
    /// `a·b − c·d`, as [`Self::dot`] (not `dot` with a factor negated: a product's
    /// rounding is not symmetric about zero).
    #[inline]
    fn cross(a: Self, b: Self, c: Self, d: Self) -> Self {
        a * b - c * d
    }
    /// `a + (b - a) t`.
    fn lerp(a: Self, b: Self, t: Self) -> Self {
        a + (b - a) * t
    }
    /// Hypotenuse.
    fn hypot(self, y: Self) -> Self {
        (self * self + y * y).sqrt()
    }
}

// f32 sine and cosine in f32 arithmetic only: libm's sinf/cosf evaluate in f64, which a
// Cortex-M4F (single-precision FPU) runs in software, about 1 200 instructions a call.
// Cody–Waite reduction by π/2 (three-part π/2, the first two parts short enough that k·part
// is exact for |k| < 2^12), then Cephes' minimax polynomials on [−π/4, π/4]; error within
// about 1e-7 for the angles a robot meets (|x| below a few thousand radians).

/// π/2 in three parts.
const PIO2_1: f32 = 1.570_312_5;
const PIO2_2: f32 = 4.837_513e-4;
const PIO2_3: f32 = 7.549_79e-8;

/// `x = k·π/2 + r`, |r| <= π/4 (about).
fn reduce_half_pi(x: f32) -> (i32, f32) {
    let t = x * core::f32::consts::FRAC_2_PI;
    // Round to nearest; `as` saturates (and maps NaN to 0), a hardware conversion.
    let k = (t + if t >= 0.0 { 0.5 } else { -0.5 }) as i32;
    let kf = k as f32;
    (k, ((x - kf * PIO2_1) - kf * PIO2_2) - kf * PIO2_3)
}

fn sin_kernel(r: f32) -> f32 {
    let z = r * r;
    ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r
}

fn cos_kernel(r: f32) -> f32 {
    let z = r * r;
    ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const ONE: f32 = 1.0;
    const PI: f32 = core::f32::consts::PI;
    fn from_milli(v: i32) -> f32 {
        v as f32 / 1000.0
    }
    fn from_int(v: i32) -> f32 {
        v as f32
    }
    fn to_milli(self) -> i32 {
        // `as` saturates and maps NaN to 0.
        libm::roundf(self * 1000.0) as i32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    fn sqrt(self) -> f32 {
        if self > 0.0 { libm::sqrtf(self) } else { 0.0 }
    }
    fn atan2(self, x: f32) -> f32 {
        libm::atan2f(self, x)
    }
    fn sin(self) -> f32 {
        let (k, r) = reduce_half_pi(self);
        match k & 3 {
            0 => sin_kernel(r),
            1 => cos_kernel(r),
            2 => -sin_kernel(r),
            _ => -cos_kernel(r),
        }
    }
    fn cos(self) -> f32 {
        let (k, r) = reduce_half_pi(self);
        match k & 3 {
            0 => cos_kernel(r),
            1 => -sin_kernel(r),
            2 => -cos_kernel(r),
            _ => sin_kernel(r),
        }
    }
}

/// Q16.16 fixed point: the value is `bits / 65536`.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Fx(pub i32);

const FRAC: u32 = 16;
const ONE_BITS: i64 = 1 << FRAC;

/// The exact product of two `i32` as `i64`. On a 64-bit host (the simulator) that is the
/// machine's multiply; elsewhere it is [`wide_mul_halves`].
#[inline]
pub fn wide_mul(a: i32, b: i32) -> i64 {
    #[cfg(target_pointer_width = "64")]
    {
        i64::from(a) * i64::from(b)
    }
    #[cfg(not(target_pointer_width = "64"))]
    {
        wide_mul_halves(a, b)
    }
}

/// The exact product of two `i32` as `i64`, from 16-bit halves and 32-bit multiplies: a
/// Cortex-M0 has no 32 × 32 → 64 multiply, and the compiler's `i64 × i64` is a library
/// call (`__aeabi_lmul`) several times longer.
#[inline]
pub fn wide_mul_halves(a: i32, b: i32) -> i64 {
    let (ua, ub) = (a.unsigned_abs(), b.unsigned_abs());
    let (ah, al) = (ua >> 16, ua & 0xFFFF);
    let (bh, bl) = (ub >> 16, ub & 0xFFFF);
    // ah, bh <= 2^15 and al, bl < 2^16: no partial product overflows 32 bits.
    let mid = u64::from(ah * bl) + u64::from(al * bh);
    let mag = (u64::from(ah * bh) << 32) + (mid << 16) + u64::from(al * bl);
    // mag <= 2^62.
    if (a < 0) != (b < 0) {
        -(mag as i64)
    } else {
        mag as i64
    }
}

// The basic operations are marked inline for 64-bit hosts only (the `cfg_attr`s): there
// the simulator runs a thousand robots' ticks, and inlining them makes its Q16.16 runs a
// fifth cheaper; on the Cortex-M parts it would cost flash (+10 % on the M0).
#[cfg_attr(target_pointer_width = "64", inline)]
fn sat(v: i64) -> Fx {
    #[cfg(target_pointer_width = "64")]
    {
        Fx(v.clamp(i64::from(i32::MIN + 1), i64::from(i32::MAX)) as i32)
    }
    #[cfg(not(target_pointer_width = "64"))]
    {
        sat_words(v)
    }
}

/// [`sat`] as 32-bit words see it: a value whose high word is its low word's sign is in
/// range (one compare, where a 32-bit core compares a 64-bit value with each bound in
/// two); the rest, and `i32::MIN`, go to the nearer bound. On the M0 it makes the basic
/// operations smaller in flash for a few more instructions per tick (the compiler then
/// inlines fewer multiplies).
#[cfg(any(test, not(target_pointer_width = "64")))]
#[inline]
fn sat_words(v: i64) -> Fx {
    let lo = v as i32;
    if i64::from(lo) == v && lo != i32::MIN {
        Fx(lo)
    } else if v < 0 {
        Fx(i32::MIN + 1)
    } else {
        Fx(i32::MAX)
    }
}

impl core::fmt::Debug for Fx {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        // Integer formatting only: thousandths.
        let m = self.to_milli();
        let sign = if m < 0 { "-" } else { "" };
        let m = m.unsigned_abs();
        write!(f, "{sign}{}.{:03}", m / 1000, m % 1000)
    }
}

impl Add for Fx {
    type Output = Fx;
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn add(self, o: Fx) -> Fx {
        sat(i64::from(self.0) + i64::from(o.0))
    }
}
impl Sub for Fx {
    type Output = Fx;
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn sub(self, o: Fx) -> Fx {
        sat(i64::from(self.0) - i64::from(o.0))
    }
}
impl Mul for Fx {
    type Output = Fx;
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn mul(self, o: Fx) -> Fx {
        // (a·b + 2^15) >> 16, rounding to nearest: on a 64-bit host with the machine's
        // multiply (|a·b| <= 2^62, so nothing overflows), elsewhere from halves.
        #[cfg(target_pointer_width = "64")]
        {
            sat((i64::from(self.0) * i64::from(o.0) + 0x8000) >> FRAC)
        }
        #[cfg(not(target_pointer_width = "64"))]
        {
            sat(mul_halves(self.0, o.0))
        }
    }
}

/// `(a·b + 2^15) >> 16` from 16-bit halves: with a = ah·2^16 + al (ah signed, al
/// unsigned), a·b + 2^15 = 2^16 (ah·bh·2^16 + ah·bl + al·bh) + (al·bl + 2^15), and the last
/// term is non-negative, so the shift distributes. Each product fits 32 bits (a Cortex-M0
/// MULS); only additions are 64-bit.
#[cfg_attr(target_pointer_width = "64", allow(dead_code))]
#[inline]
fn mul_halves(a: i32, b: i32) -> i64 {
    let (ah, al) = (a >> FRAC, (a as u32) & 0xFFFF);
    let (bh, bl) = (b >> FRAC, (b as u32) & 0xFFFF);
    let low = (al * bl + 0x8000) >> FRAC;
    let cross = i64::from(ah * bl as i32) + i64::from(al as i32 * bh);
    (i64::from(ah * bh) << FRAC) + cross + i64::from(low)
}

impl Div for Fx {
    type Output = Fx;
    fn div(self, o: Fx) -> Fx {
        if o.0 == 0 {
            return sat(if self.0 >= 0 { i64::MAX } else { i64::MIN });
        }
        sat((i64::from(self.0) << FRAC) / i64::from(o.0))
    }
}
impl Neg for Fx {
    type Output = Fx;
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn neg(self) -> Fx {
        sat(-i64::from(self.0))
    }
}

/// Integer square root of a u64 (floor).
pub const fn isqrt_u64(n: u64) -> u64 {
    if n < 2 {
        return n;
    }
    // Bit-by-bit method: no division, no float.
    let mut x = n;
    let mut result = 0u64;
    let mut bit = 1u64 << 62;
    while bit > n {
        bit >>= 2;
    }
    while bit != 0 {
        if x >= result + bit {
            x -= result + bit;
            result = (result >> 1) + bit;
        } else {
            result >>= 1;
        }
        bit >>= 2;
    }
    result
}

/// [`sqrt_q16`] as this target computes it best: on a 64-bit host (the simulator) from the
/// FPU's correctly rounded square root, then corrected to the exact floor (so the result is
/// the same; tested against each other near every square); elsewhere digit by digit.
#[inline]
fn sqrt_q16_here(v: u32) -> u32 {
    #[cfg(target_pointer_width = "64")]
    {
        let x = u64::from(v) << FRAC;
        // x < 2^48 is exact as an f64 and its rounded root is within one of the floor.
        let mut r = libm::sqrt(x as f64) as u64;
        while r * r > x {
            r -= 1;
        }
        while (r + 1) * (r + 1) <= x {
            r += 1;
        }
        r as u32
    }
    #[cfg(not(target_pointer_width = "64"))]
    {
        sqrt_q16(v)
    }
}

/// Up to this magnitude [`from_milli_words`] needs no 64-bit product.
#[cfg(any(test, not(target_pointer_width = "64")))]
const FROM_MILLI_WORDS_MAX: u32 = 61_000;

/// [`Real::from_milli`] of [`Fx`] on 32-bit words: 4294967 = 65 · 2^16 + 35127, so
/// `(v · 4294967 + 2^15) >> 16` is `65 v + ((35127 v + 2^15) >> 16)` exactly (the first
/// part is a multiple of 2^16), and for |v| up to 61 000 both products fit an `i32`: two
/// multiplies instead of the 64-bit product a Cortex-M0 builds from four. Larger values
/// take that product.
#[cfg(any(test, not(target_pointer_width = "64")))]
fn from_milli_words(v: i32) -> Fx {
    if v.unsigned_abs() <= FROM_MILLI_WORDS_MAX {
        Fx(v * 65 + ((v * 35_127 + (1 << 15)) >> FRAC))
    } else {
        sat((wide_mul(v, 4_294_967) + (1 << 15)) >> FRAC)
    }
}

/// `floor(√(v · 2^16))`, the Q16.16 square root of the Q16.16 `v`, digit by digit on
/// 32-bit words: two bits of the radicand come in per step, the remainder stays below
/// 2 · root + 1 < 2^25, so nothing is 64-bit (same result as `isqrt_u64(v << 16)`).
pub const fn sqrt_q16(v: u32) -> u32 {
    if v == 0 {
        return 0;
    }
    // The radicand v · 2^16: v's two-bit digits, then eight zero ones. `v` is shifted so
    // that its leading digit sits in bits 31–30 (its leading zero digits skipped), and
    // each step takes the top digit off.
    let shift = v.leading_zeros() & !1;
    let mut x = v << shift;
    let (mut rem, mut root) = (0u32, 0u32);
    let mut k = (32 - shift) / 2;
    while k > 0 {
        k -= 1;
        rem = (rem << 2) | (x >> 30);
        x <<= 2;
        (rem, root) = sqrt_digit(rem, root);
    }
    let mut k = 0;
    while k < 8 {
        k += 1;
        (rem, root) = sqrt_digit(rem << 2, root);
    }
    root
}

/// One step of [`sqrt_q16`]: the next root bit from the remainder with its new digit in.
#[inline(always)]
const fn sqrt_digit(rem: u32, root: u32) -> (u32, u32) {
    let trial = (root << 2) | 1;
    if rem >= trial {
        (rem - trial, (root << 1) | 1)
    } else {
        (rem, root << 1)
    }
}

/// π/2 in Q16.16.
const HALF_PI: i64 = 102_944;
/// π in Q16.16.
const PI_BITS: i64 = 205_887;

/// atan(z) for z in [0, 1], Q16.16 in and out (minimax polynomial evaluated in Q30,
/// error below 1.5e-5 rad).
fn atan_unit(z: i64) -> i64 {
    // atan(z) ≈ z (c1 + z² (c3 + z² (c5 + z² (c7 + z² c9)))), coefficients × 2^30.
    const C: [i64; 5] = [
        1_073_597_986,
        -354_656_245,
        193_425_538,
        -91_410_947,
        22_371_463,
    ];
    // z <= 1.0, so z30 <= 2^30, and |acc| stays below c1 < 2^31: every product is of two
    // i32 values.
    let z30 = (z << 14) as i32;
    let z2 = (wide_mul(z30, z30) >> 30) as i32;
    let mut acc = C[4];
    for &c in C[..4].iter().rev() {
        acc = c + (wide_mul(acc as i32, z2) >> 30);
    }
    // Back to Q16 with rounding.
    ((wide_mul(acc as i32, z30) >> 30) + (1 << 13)) >> 14
}

/// sin(x) for x in [−π/2, π/2], Q16.16 (Taylor to x⁹ in Q30, error < 4e-6).
fn sin_half(x: i64) -> i64 {
    // |x| <= π/2: x30 < 2^31, x²/k < 2^31 for k >= 6 and 0 < t <= 2^30, so every
    // product is of two i32 values.
    let x30 = (x << 14) as i32; // Q30
    let x2 = wide_mul(x30, x30) >> 30;
    // x (1 - x²/6 (1 - x²/20 (1 - x²/42 (1 - x²/72))))
    let one = 1i64 << 30;
    // 0 <= x² < 2^32: the divisions by constants are 32-bit ones, by multiply-high.
    let x2 = x2 as u32;
    let step = |q: u32, t: i64| one - (wide_mul(q as i32, t as i32) >> 30);
    // (A 64-bit host divides by a constant with its own multiply-high.)
    let div = |k: u32, by_mul: fn(u32) -> u32| {
        if cfg!(target_pointer_width = "64") {
            x2 / k
        } else {
            by_mul(x2)
        }
    };
    let mut t = one - i64::from(div(72, div72));
    t = step(div(42, div42), t);
    t = step(div(20, div20), t);
    t = step(div(6, div6), t);
    (wide_mul(x30, t as i32) >> 30) >> 14
}

// `x / k` for the constant divisors of `sin_half`, exact for every u32 `x`, without a
// division (a Cortex-M0 has none: each would be a library call of about 130
// instructions). Each is floor(x' · m / 2^s) for x' = x >> j, k = 2^j · d, m = ⌈2^s / d⌉:
// x' · m / 2^s = x' / d + x' · e / (d · 2^s) with e = m · d − 2^s, so the floor is
// exact while x' · e < 2^s, that is for every x' below 2^(32 − j) when
// e ≤ 2^(s + j − 32).
/// x / 72 = (x / 8) / 9: m = ⌈2^35 / 9⌉ (m · 9 − 2^35 = 4).
fn div72(x: u32) -> u32 {
    mul_hi(x >> 3, 3_817_748_708) >> 3
}
/// x / 42 = (x / 2) / 21: m = ⌈2^36 / 21⌉ (m · 21 − 2^36 = 20).
fn div42(x: u32) -> u32 {
    mul_hi(x >> 1, 3_272_356_036) >> 4
}
/// x / 20 = (x / 4) / 5: m = ⌈2^34 / 5⌉ (m · 5 − 2^34 = 1).
fn div20(x: u32) -> u32 {
    mul_hi(x >> 2, 3_435_973_837) >> 2
}
/// x / 6: m = ⌈2^34 / 6⌉ (m · 6 − 2^34 = 2).
fn div6(x: u32) -> u32 {
    mul_hi(x, 2_863_311_531) >> 2
}

/// The high 32 bits of the 64-bit product: the machine's multiply on a 64-bit host,
/// elsewhere from 16-bit halves (32-bit multiplies only).
#[inline]
fn mul_hi(a: u32, b: u32) -> u32 {
    #[cfg(target_pointer_width = "64")]
    {
        ((u64::from(a) * u64::from(b)) >> 32) as u32
    }
    #[cfg(not(target_pointer_width = "64"))]
    {
        mul_hi_halves(a, b)
    }
}

/// [`mul_hi`] from 16-bit halves: every partial product and sum fits 32 bits.
#[cfg_attr(target_pointer_width = "64", allow(dead_code))]
#[inline]
fn mul_hi_halves(a: u32, b: u32) -> u32 {
    let (ah, al) = (a >> 16, a & 0xFFFF);
    let (bh, bl) = (b >> 16, b & 0xFFFF);
    let (ll, lh, hl, hh) = (al * bl, al * bh, ah * bl, ah * bh);
    let mid = (ll >> 16) + (lh & 0xFFFF) + (hl & 0xFFFF);
    hh + (lh >> 16) + (hl >> 16) + (mid >> 16)
}

impl Real for Fx {
    const ZERO: Fx = Fx(0);
    const ONE: Fx = Fx(1 << FRAC);
    const PI: Fx = Fx(PI_BITS as i32);
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn dot(a: Fx, b: Fx, c: Fx, d: Fx) -> Fx {
        #[cfg(target_pointer_width = "64")]
        {
            let p = |x: Fx, y: Fx| (i64::from(x.0) * i64::from(y.0) + 0x8000) >> FRAC;
            sat(p(a, b) + p(c, d))
        }
        #[cfg(not(target_pointer_width = "64"))]
        {
            sat(mul_halves(a.0, b.0) + mul_halves(c.0, d.0))
        }
    }
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn cross(a: Fx, b: Fx, c: Fx, d: Fx) -> Fx {
        #[cfg(target_pointer_width = "64")]
        {
            let p = |x: Fx, y: Fx| (i64::from(x.0) * i64::from(y.0) + 0x8000) >> FRAC;
            sat(p(a, b) - p(c, d))
        }
        #[cfg(not(target_pointer_width = "64"))]
        {
            sat(mul_halves(a.0, b.0) - mul_halves(c.0, d.0))
        }
    }
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn from_milli(v: i32) -> Fx {
        // v × 65.536 by multiply and shift (2^32 / 1000 = 4294967.296): no 64-bit
        // division, which a Cortex-M0 does in software. Within half an LSB of exact for
        // |v| up to 10^6. On 32-bit targets the same value from 32-bit words where it can.
        #[cfg(target_pointer_width = "64")]
        {
            sat((wide_mul(v, 4_294_967) + (1 << 15)) >> FRAC)
        }
        #[cfg(not(target_pointer_width = "64"))]
        {
            from_milli_words(v)
        }
    }
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn from_int(v: i32) -> Fx {
        sat(i64::from(v) * ONE_BITS)
    }
    fn to_milli(self) -> i32 {
        let n = wide_mul(self.0, 1000);
        let r = if n >= 0 {
            (n + (ONE_BITS >> 1)) >> FRAC
        } else {
            -((-n + (ONE_BITS >> 1)) >> FRAC)
        };
        r.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
    }
    fn to_f64(self) -> f64 {
        f64::from(self.0) / ONE_BITS as f64
    }
    fn sqrt(self) -> Fx {
        if self.0 <= 0 {
            return Fx(0);
        }
        Fx(sqrt_q16_here(self.0 as u32) as i32)
    }
    fn atan2(self, x: Fx) -> Fx {
        let (y, x) = (i64::from(self.0), i64::from(x.0));
        if x == 0 && y == 0 {
            return Fx(0);
        }
        let (ay, ax) = (y.unsigned_abs(), x.unsigned_abs());
        // Angle of (ax, ay) in [0, π/2] from the ratio that is at most 1, taken in 32 bits
        // (no 64-bit division on a Cortex-M0): both scaled below 2¹⁶ first (rounding),
        // which keeps the ratio to about 2⁻¹⁶, as fine as a Q16.16 angle.
        let (lo, hi) = if ay <= ax { (ay, ax) } else { (ax, ay) };
        let shift = 64 - hi.leading_zeros();
        let shift = shift.saturating_sub(16);
        let half = (1u64 << shift) >> 1;
        let (lo, hi) = (
            ((lo + half) >> shift).min(0xFFFF) as u32,
            ((hi + half) >> shift).min(0xFFFF) as u32,
        );
        let ratio = i64::from((lo << FRAC).checked_div(hi).unwrap_or(0));
        let a = if ay <= ax {
            atan_unit(ratio)
        } else {
            HALF_PI - atan_unit(ratio)
        };
        let a = if x < 0 { PI_BITS - a } else { a };
        Fx((if y < 0 { -a } else { a }) as i32)
    }
    fn wrap_angle(self) -> Fx {
        // 2π rounded to the nearest LSB (π + π would be 0.8 LSB short).
        const TWO_PI: i32 = 411_775;
        const PI: i32 = PI_BITS as i32;
        // Already in (−π, π] (the common case): as it is, no division.
        if self.0 > -PI && self.0 <= PI {
            return self;
        }
        let mut a = self.0.rem_euclid(TWO_PI);
        if a > PI {
            a -= TWO_PI;
        }
        Fx(a)
    }
    fn sin(self) -> Fx {
        // Reduce to (−π, π], then fold into [−π/2, π/2].
        let a = i64::from(self.wrap_angle().0);
        let folded = if a > HALF_PI {
            PI_BITS - a
        } else if a < -HALF_PI {
            -PI_BITS - a
        } else {
            a
        };
        sat(sin_half(folded))
    }
    fn cos(self) -> Fx {
        (self + Fx(HALF_PI as i32)).sin()
    }
}

impl Fx {
    /// Make a value from an `f64` (tests and host tools only; rounds to nearest).
    pub fn from_f64(v: f64) -> Fx {
        let r = v * ONE_BITS as f64;
        let r = if r >= 0.0 { r + 0.5 } else { r - 0.5 };
        sat(r as i64)
    }
}

#[cfg(test)]
mod test {
    use super::*;

    /// The divisors of `sin_half` and their multiply-high versions (what a Cortex-M0 runs).
    type Div = fn(u32) -> u32;
    const DIVS: [(u32, Div); 4] = [(72, div72), (42, div42), (20, div20), (6, div6)];

    /// A small deterministic generator for the exhaustive-ish tests below.
    fn xorshift64(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    fn xorshift(state: &mut u64) -> u32 {
        (xorshift64(state) >> 16) as u32
    }

    #[test]
    fn constant_divisions_are_exact() {
        let mut st = 0x9E37_79B9_7F4A_7C15;
        for (k, div) in DIVS {
            let mut xs = vec![
                0,
                1,
                k - 1,
                k,
                u32::MAX,
                u32::MAX - 1,
                1 << 31,
                (1 << 31) - 1,
            ];
            for _ in 0..200_000 {
                let x = xorshift(&mut st);
                // The numbers themselves, and the multiples of k about them.
                let q = x / k;
                xs.extend([
                    x,
                    q * k,
                    (q * k).wrapping_sub(1),
                    q.saturating_add(1).saturating_mul(k) - 1,
                ]);
            }
            for x in xs {
                assert_eq!(div(x), x / k, "{x} / {k}");
            }
        }
    }

    #[test]
    fn mul_hi_halves_is_the_high_word() {
        let mut st = 0x2545_F491_4F6C_DD1D;
        let edges = [0, 1, 0xFFFF, 0x1_0000, u32::MAX, u32::MAX - 1, 1 << 31];
        let mut pairs: Vec<(u32, u32)> =
            edges.iter().flat_map(|&a| edges.map(|b| (a, b))).collect();
        pairs.extend((0..500_000).map(|_| (xorshift(&mut st), xorshift(&mut st))));
        for (a, b) in pairs {
            let want = ((u64::from(a) * u64::from(b)) >> 32) as u32;
            assert_eq!(mul_hi_halves(a, b), want, "{a} * {b}");
            assert_eq!(mul_hi(a, b), want, "{a} * {b}");
        }
    }

    #[test]
    fn the_divisions_are_exact_for_every_square_sin_half_meets() {
        // Every angle in sin_half's domain, and the x² it divides (as it works it out).
        for x in -HALF_PI..=HALF_PI {
            let x30 = (x << 14) as i32;
            let x2 = (wide_mul(x30, x30) >> 30) as u32;
            for (k, div) in DIVS {
                assert_eq!(div(x2), x2 / k, "{x2} / {k} (x = {x})");
            }
        }
    }

    fn fx(v: f64) -> Fx {
        Fx::from_f64(v)
    }

    #[test]
    fn fx_arithmetic_saturates_and_never_panics() {
        assert_eq!((fx(1.5) * fx(2.0)).to_milli(), 3000);
        assert_eq!((fx(3.0) / fx(2.0)).to_milli(), 1500);
        assert_eq!((fx(1.0) / Fx(0)).0, i32::MAX);
        assert_eq!((fx(-1.0) / Fx(0)).0, i32::MIN + 1);
        assert_eq!((Fx(i32::MAX) + Fx(i32::MAX)).0, i32::MAX);
        assert_eq!((-Fx(i32::MIN)).0, i32::MAX);
        assert_eq!((Fx(i32::MAX) * Fx(i32::MAX)).0, i32::MAX);
        assert_eq!(Fx::from_milli(-1500).to_milli(), -1500);
        assert_eq!(Fx::from_int(7).to_milli(), 7000);
        assert_eq!(format!("{:?}", fx(-2.25)), "-2.250");
    }

    #[test]
    fn isqrt_exact() {
        for n in [0u64, 1, 2, 3, 4, 15, 16, 17, 1 << 40, u64::MAX] {
            let r = isqrt_u64(n);
            assert!(
                r * r <= n && (r + 1).checked_mul(r + 1).is_none_or(|s| s > n),
                "{n}"
            );
        }
    }

    #[test]
    fn sqrt_accuracy() {
        // micromath's sqrt(25) is 5.125; ours must be close to std for every input.
        for i in 1..4000 {
            let v = i as f64 * 0.0137;
            let want = v.sqrt();
            let got_fx = fx(v).sqrt().to_f64();
            let got_f32 = (v as f32).sqrt_via_real();
            assert!(
                (got_fx - want).abs() <= want * 2e-5 + 3e-5,
                "fx sqrt({v}) = {got_fx}"
            );
            assert!((got_f32 - want).abs() <= want * 1e-6, "f32 sqrt({v})");
        }
        assert_eq!(fx(-4.0).sqrt(), Fx(0));
        assert_eq!(Real::sqrt(-4.0f32), 0.0);
    }

    trait SqrtViaReal {
        fn sqrt_via_real(self) -> f64;
    }
    impl SqrtViaReal for f32 {
        fn sqrt_via_real(self) -> f64 {
            f64::from(<f32 as Real>::sqrt(self))
        }
    }

    #[test]
    fn fx_mul_and_sqrt_match_their_64_bit_definitions() {
        let mut x = 0x0bad_cafe_dead_beefu64;
        let edges = [
            0,
            1,
            -1,
            0x7FFF,
            0x8000,
            0xFFFF,
            0x1_0000,
            -0x1_0000,
            i32::MAX,
            i32::MIN + 1,
        ];
        let mut cases: std::vec::Vec<(i32, i32)> = std::vec::Vec::new();
        for &a in &edges {
            for &b in &edges {
                cases.push((a, b));
            }
        }
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // Mostly the magnitudes the controllers use, some anywhere.
            let shift = (x >> 60) as u32;
            cases.push(((x as i32) >> shift, ((x >> 32) as i32) >> shift));
        }
        for (a, b) in cases {
            let want = sat((i64::from(a) * i64::from(b) + (ONE_BITS >> 1)) >> FRAC);
            assert_eq!(Fx(a) * Fx(b), want, "{a} × {b}");
            let v = a.unsigned_abs() >> 1;
            assert_eq!(
                u64::from(sqrt_q16(v)),
                isqrt_u64(u64::from(v) << FRAC),
                "√{v}"
            );
            assert_eq!(sqrt_q16_here(v), sqrt_q16(v), "√{v}");
        }
    }

    #[test]
    fn sat_words_is_the_clamp() {
        let clamp = |v: i64| Fx(v.clamp(i64::from(i32::MIN + 1), i64::from(i32::MAX)) as i32);
        let mut vs = vec![i64::MIN, i64::MAX, 0, -1, 1];
        for edge in [
            i64::from(i32::MIN),
            i64::from(i32::MAX),
            1 << 32,
            -(1 << 32),
        ] {
            vs.extend(edge - 3..=edge + 3);
        }
        let mut st = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..100_000 {
            let x = xorshift64(&mut st);
            vs.push(x as i64 >> (x >> 58));
        }
        for v in vs {
            assert_eq!(sat_words(v), clamp(v), "{v}");
        }
    }

    #[test]
    fn from_milli_words_is_the_wide_product() {
        let wide = |v: i32| sat((i64::from(v) * 4_294_967 + (1 << 15)) >> FRAC);
        let edge = FROM_MILLI_WORDS_MAX as i32;
        // Every value of the 32-bit path and past its ends, then some anywhere.
        let mut vs: Vec<i32> = (-edge - 1000..=edge + 1000).collect();
        vs.extend([i32::MIN, i32::MIN + 1, i32::MAX, -1_000_000, 1_000_000]);
        let mut st = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..100_000 {
            let x = xorshift64(&mut st);
            vs.push(x as i32 >> (x >> 59));
        }
        for v in vs {
            assert_eq!(from_milli_words(v), wide(v), "{v}");
        }
        // The bound is the largest magnitude whose products cannot overflow.
        assert!(i64::from(FROM_MILLI_WORDS_MAX) * 35_127 + (1 << 15) <= i64::from(i32::MAX));
    }

    #[test]
    fn host_sqrt_is_the_digit_by_digit_sqrt_near_every_square() {
        // Where a floor could go wrong: radicands just below, at and above k², for k
        // across the whole range (v · 2^16 = k² needs k² to be a multiple of 2^16).
        let mut k: u64 = 1;
        while k * k < (1u64 << 48) {
            for x in [k * k - 1, k * k, k * k + 1] {
                for v in [(x >> FRAC) as u32, ((x + 0xFFFF) >> FRAC) as u32] {
                    assert_eq!(sqrt_q16_here(v), sqrt_q16(v), "√{v}");
                }
            }
            k += 1 + k / 64;
        }
        for v in [0, 1, 2, 3, u32::MAX, u32::MAX - 1, 1 << 31, (1 << 31) - 1] {
            assert_eq!(sqrt_q16_here(v), sqrt_q16(v), "√{v}");
        }
    }

    #[test]
    fn wide_mul_and_mul_by_halves_are_the_exact_products() {
        let edges = [
            0,
            1,
            -1,
            2,
            0xFFFF,
            0x1_0000,
            -0x1_0000,
            i32::MAX,
            i32::MIN,
            i32::MIN + 1,
        ];
        for &a in &edges {
            for &b in &edges {
                assert_eq!(wide_mul(a, b), i64::from(a) * i64::from(b), "{a} × {b}");
                assert_eq!(wide_mul_halves(a, b), wide_mul(a, b), "{a} × {b}");
                let want = (i64::from(a) * i64::from(b) + 0x8000) >> FRAC;
                assert_eq!(mul_halves(a, b), want, "{a} · {b}");
            }
        }
        let mut x = 0x1234_5678_9abc_def0u64;
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let (a, b) = (x as i32, (x >> 32) as i32);
            assert_eq!(wide_mul(a, b), i64::from(a) * i64::from(b), "{a} × {b}");
            assert_eq!(wide_mul_halves(a, b), wide_mul(a, b), "{a} × {b}");
            let want = (i64::from(a) * i64::from(b) + 0x8000) >> FRAC;
            assert_eq!(mul_halves(a, b), want, "{a} · {b}");
        }
    }

    #[test]
    fn atan2_accuracy() {
        let mut worst: f64 = 0.0;
        for i in 0..720 {
            let a = i as f64 * core::f64::consts::PI / 360.0 - core::f64::consts::PI + 1e-3;
            for r in [0.01, 0.3, 1.0, 7.0, 300.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let want = y.atan2(x);
                let got = fx(y).atan2(fx(x)).to_f64();
                let d = (got - want).abs();
                // Inputs are rounded to 2⁻¹⁶; tiny vectors lose angle resolution.
                let tol = 5e-5 + 2.0 / (r * 65536.0);
                assert!(d <= tol, "atan2({y}, {x}) = {got}, want {want}");
                if r >= 7.0 {
                    worst = worst.max(d);
                }
                let f = f64::from(Real::atan2(y as f32, x as f32));
                assert!((f - want).abs() < 1e-6);
            }
        }
        assert!(worst < 5e-5, "{worst}");
        assert_eq!(Fx(0).atan2(Fx(0)), Fx(0));
        assert_eq!(fx(0.0).atan2(fx(-1.0)).to_milli(), 3142);
    }

    #[test]
    fn sin_cos_accuracy() {
        for i in -2000..2000 {
            let a = i as f64 * 0.005;
            let (s, c) = (fx(a).sin().to_f64(), fx(a).cos().to_f64());
            assert!((s - a.sin()).abs() < 5e-5, "sin({a}) = {s}");
            assert!((c - a.cos()).abs() < 5e-5, "cos({a}) = {c}");
            let (sf, cf) = (Real::sin(a as f32), Real::cos(a as f32));
            assert!((f64::from(sf) - a.sin()).abs() < 1e-6);
            assert!((f64::from(cf) - a.cos()).abs() < 1e-6);
        }
    }

    #[test]
    fn f32_sin_cos_match_std_over_many_turns() {
        let mut worst = 0f64;
        for i in -200_000..200_000 {
            let a = i as f32 * 0.000_5;
            let x = f64::from(a);
            let (s, c) = (f64::from(Real::sin(a)), f64::from(Real::cos(a)));
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
        }
        assert!(worst < 2e-7, "worst {worst}");
    }

    #[test]
    fn wrap_angle_both_types() {
        assert!((Real::wrap_angle(7.0f32) - (7.0 - 2.0 * core::f32::consts::PI)).abs() < 1e-6);
        assert_eq!(fx(4.0).wrap_angle().to_milli(), (4000 - 6283));
        assert_eq!(Fx::PI.wrap_angle(), Fx::PI);
        assert_eq!((-Fx::PI).wrap_angle().to_milli().abs(), 3142);
    }

    #[test]
    fn dot_and_cross_are_the_plain_expressions_in_range() {
        // Bit patterns that round both ways, ties (an odd product of halves) and signs.
        let vals: [i32; 12] = [
            0, 1, -1, 0x8000, -0x8000, 0x1_8001, -0x1_7FFF, 196_608, -327_680, 65_535, -65_536,
            12_345,
        ];
        for &a in &vals {
            for &b in &vals {
                for &c in &vals {
                    for &d in &vals {
                        let (a, b, c, d) = (Fx(a), Fx(b), Fx(c), Fx(d));
                        assert_eq!(
                            Fx::dot(a, b, c, d),
                            a * b + c * d,
                            "{a:?} {b:?} {c:?} {d:?}"
                        );
                        assert_eq!(
                            Fx::cross(a, b, c, d),
                            a * b - c * d,
                            "{a:?} {b:?} {c:?} {d:?}"
                        );
                        assert_eq!(
                            mul_halves(a.0, b.0),
                            (i64::from(a.0) * i64::from(b.0) + 0x8000) >> FRAC
                        );
                    }
                }
            }
        }
        assert_eq!(Real::dot(1.5f32, 2.0, -0.5, 4.0), 1.0);
        assert_eq!(Real::cross(1.5f32, 2.0, -0.5, 4.0), 5.0);
    }
}
