//! `exp` over f32 slices, eight lanes at a time, with the same bits as the C library's
//! `expf`.
//!
//! Why: the networks' tanh is built on `exp` (`layers::activate`), and Burn's CPU devices
//! call the C library's scalar `expf` per element, which made it the largest single cost of
//! a PPO update (docs/performance.md, "The update at the speed of its arithmetic").
//!
//! Why these bits: every shipped figure was measured with glibc's `expf` (glibc ≥ 2.28 on
//! x86-64 picks `__expf_fma` on CPUs with FMA). Its algorithm (Szabolcs Nagy's, from ARM's
//! optimized-routines) evaluates in double precision with a 32-entry table and a degree-3
//! polynomial; [`exp_lanes`] performs the same double-precision operations in the same order,
//! with the same fused multiply-adds as glibc's FMA build, so it rounds identically. Lanes
//! with |x| ≥ 88 (overflow, underflow, infinities, NaN) go to the library itself.
//!
//! Why it is safe elsewhere: on first use the kernel is compared with the library's `expf`
//! on a spread of inputs ([`fast_path_matches`]); on a CPU without AVX2 + FMA, on another C
//! library, or on any mismatch, every element goes to the library's `expf`, so results are
//! the library's bits on every platform. tests/expf.rs checks the kernel against the
//! library over all 2³² inputs (ignored by default: ~30 s) and a strided sample of them.

use std::sync::OnceLock;

/// glibc's `__exp2f_data.tab`: 2^(i/32) as the bits of a double, less i << 47.
const TABLE: [u64; 32] = [
    0x3ff0000000000000,
    0x3fefd9b0d3158574,
    0x3fefb5586cf9890f,
    0x3fef9301d0125b51,
    0x3fef72b83c7d517b,
    0x3fef54873168b9aa,
    0x3fef387a6e756238,
    0x3fef1e9df51fdee1,
    0x3fef06fe0a31b715,
    0x3feef1a7373aa9cb,
    0x3feedea64c123422,
    0x3feece086061892d,
    0x3feebfdad5362a27,
    0x3feeb42b569d4f82,
    0x3feeab07dd485429,
    0x3feea47eb03a5585,
    0x3feea09e667f3bcd,
    0x3fee9f75e8ec5f74,
    0x3feea11473eb0187,
    0x3feea589994cce13,
    0x3feeace5422aa0db,
    0x3feeb737b0cdc5e5,
    0x3feec49182a3f090,
    0x3feed503b23e255d,
    0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47,
    0x3fef199bdd85529c,
    0x3fef3720dcef9069,
    0x3fef5818dcfba487,
    0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da,
    0x3fefd0765b6e4540,
];
/// 32 / ln 2 (`invln2_scaled`).
const INV_LN2_N: u64 = 0x40471547652b82fe;
/// 1.5 · 2^52: adding it rounds to an integer (`shift`).
const SHIFT: u64 = 0x4338000000000000;
/// The polynomial's coefficients (`poly_scaled`), highest degree first.
const C: [u64; 3] = [0x3ebc6af84b912394, 0x3f2ebfce50fac4f3, 0x3f962e42ff0c52d6];
/// `top12` of 88.0: from here on (and for infinities and NaN) the library decides.
const SPECIAL_TOP12: u32 = 0x42a;

/// e^x for every element of `xs`, in place, with the C library's `expf` bits.
pub fn exp_in_place(xs: &mut [f32]) {
    if !fast_path() {
        xs.iter_mut().for_each(|x| *x = x.exp());
        return;
    }
    // SAFETY: `fast_path` found AVX2 and FMA.
    unsafe { exp_slice(xs) };
}

/// The kernel over a slice: eight lanes at a time, the rest by the library.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx2,fma"))]
unsafe fn exp_slice(xs: &mut [f32]) {
    let mut chunks = xs.chunks_exact_mut(8);
    for chunk in &mut chunks {
        let lanes: &mut [f32; 8] = chunk.try_into().expect("chunks of 8");
        // SAFETY: the caller's CPU has AVX2 and FMA.
        unsafe { exp_lanes(lanes) };
    }
    for x in chunks.into_remainder() {
        *x = x.exp();
    }
}

/// Whether the eight-lane kernel runs: AVX2 and FMA present, and the kernel matching the
/// library on the check inputs.
fn fast_path() -> bool {
    static FAST: OnceLock<bool> = OnceLock::new();
    *FAST.get_or_init(|| has_simd() && fast_path_matches())
}

fn has_simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Compares the kernel with the library's `expf` on every 4093rd f32 below the special range
/// (about a million inputs, both signs, all binades): any difference means this library is
/// not glibc's algorithm, and the library is used for everything.
pub fn fast_path_matches() -> bool {
    if !has_simd() {
        return false;
    }
    let mut inputs: Vec<f32> = (0..(SPECIAL_TOP12 << 20))
        .step_by(4093)
        .flat_map(|bits| [f32::from_bits(bits), -f32::from_bits(bits)])
        .collect();
    inputs.truncate(inputs.len() / 8 * 8);
    let want: Vec<u32> = inputs.iter().map(|x| x.exp().to_bits()).collect();
    for chunk in inputs.chunks_exact_mut(8) {
        let lanes: &mut [f32; 8] = chunk.try_into().expect("chunks of 8");
        // SAFETY: `has_simd` found AVX2 and FMA.
        unsafe { exp_lanes(lanes) };
    }
    inputs.iter().zip(&want).all(|(x, &w)| x.to_bits() == w)
}

/// The kernel on eight lanes (glibc's `__expf_fma`, instruction for instruction in double
/// precision; lanes in the special range are left to the library).
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn exp_lanes(lanes: &mut [f32; 8]) {
    use std::arch::x86_64::*;
    let x = unsafe { _mm256_loadu_ps(lanes.as_ptr()) };
    let bits = _mm256_castps_si256(x);
    let top12 = _mm256_and_si256(_mm256_srli_epi32(bits, 20), _mm256_set1_epi32(0x7ff));
    let special = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(
        top12,
        _mm256_set1_epi32(SPECIAL_TOP12 as i32),
    )));
    let halves = [
        _mm256_cvtps_pd(_mm256_castps256_ps128(x)),
        _mm256_cvtps_pd(_mm256_extractf128_ps(x, 1)),
    ];
    let out = [exp_half(halves[0]), exp_half(halves[1])];
    let y = _mm256_set_m128(out[1], out[0]);
    let input = *lanes;
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), y) };
    if special != 0 {
        for (i, out) in lanes.iter_mut().enumerate() {
            if special & (1 << i) != 0 {
                *out = input[i].exp();
            }
        }
    }
}

/// Four lanes in double precision, rounded to f32 (the special range is the caller's).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp_half(xd: std::arch::x86_64::__m256d) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    let d = |bits: u64| _mm256_set1_pd(f64::from_bits(bits));
    let (inv_ln2_n, shift, one) = (d(INV_LN2_N), d(SHIFT), _mm256_set1_pd(1.0));
    let (c0, c1, c2) = (d(C[0]), d(C[1]), d(C[2]));
    // z = x·N/ln2 = k + r: kd = round(z) by the shift, r = z − kd unrounded.
    let kd = _mm256_fmadd_pd(inv_ln2_n, xd, shift);
    let ki = _mm256_castpd_si256(kd);
    let kd = _mm256_sub_pd(kd, shift);
    let r = _mm256_fmsub_pd(inv_ln2_n, xd, kd);
    // s = 2^(k/N): the table's entry for k mod N, with k / N added to its exponent.
    let index = _mm256_and_si256(ki, _mm256_set1_epi64x(31));
    // SAFETY: every index is in 0..32.
    let t = unsafe { _mm256_i64gather_epi64::<8>(TABLE.as_ptr().cast(), index) };
    let s = _mm256_castsi256_pd(_mm256_add_epi64(t, _mm256_slli_epi64(ki, 47)));
    // exp(x) ≈ s · (C0 r³ + C1 r² + C2 r + 1), in glibc's order of operations.
    let z = _mm256_fmadd_pd(r, c0, c1);
    let r2 = _mm256_mul_pd(r, r);
    let y = _mm256_fmadd_pd(r, c2, one);
    let y = _mm256_fmadd_pd(z, r2, y);
    _mm256_cvtpd_ps(_mm256_mul_pd(y, s))
}

/// Without x86-64 there is no kernel ([`fast_path`] is false).
///
/// # Safety
/// Never called.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn exp_lanes(lanes: &mut [f32; 8]) {
    lanes.iter_mut().for_each(|x| *x = x.exp());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_of_any_length_get_the_library_bits() {
        let mut xs: Vec<f32> = (0..1003).map(|i| (i as f32 - 500.0) * 0.2137).collect();
        xs.extend([
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            88.8,
            -104.0,
            -0.0,
            1e-40,
        ]);
        let want: Vec<u32> = xs.iter().map(|x| x.exp().to_bits()).collect();
        exp_in_place(&mut xs);
        let got: Vec<u32> = xs.iter().map(|x| x.to_bits()).collect();
        assert_eq!(got, want);
    }
}
