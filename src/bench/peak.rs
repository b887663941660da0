//! One core's floating-point peak, measured: independent chains of fused multiply-adds on
//! the widest vectors the CPU has (AVX + FMA on x86-64, else scalar `mul_add`), enough
//! chains to cover the FMA units' latency. It is the yardstick of `pgrl bench`'s update FLOP
//! rate; measured rather than read from the CPU model, because a VM's clock and vector units
//! are what they are, not what the model's name promises.

use std::time::Instant;

/// The measured peak.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Peak {
    /// f32 FLOPs per second (a fused multiply-add counts two), in units of 10⁹.
    pub gflops: f64,
    /// What was measured: `"avx2-fma"` (8 lanes) or `"scalar"`.
    pub kind: &'static str,
}

/// Independent accumulator chains: FMA latency (4–5 cycles) × units (2), rounded up.
const CHAINS: usize = 12;

/// Runs the kernel for about `seconds` and returns the best rate of five slices.
pub fn measure(seconds: f64) -> Peak {
    let (kernel, lanes, kind): (fn(u64) -> f32, usize, _) = kernel();
    let flops_per_iteration = (CHAINS * lanes * 2) as f64;
    // Calibrate: double until a run takes a fiftieth of the time; a slice is ten of those.
    let mut iterations = 1u64 << 10;
    while iterations < 1 << 40 {
        let start = Instant::now();
        std::hint::black_box(kernel(iterations));
        if start.elapsed().as_secs_f64() > seconds / 50.0 {
            break;
        }
        iterations *= 2;
    }
    let slice = 10 * iterations;
    let best = (0..5)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(kernel(slice));
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    Peak {
        gflops: flops_per_iteration * slice as f64 / best / 1e9,
        kind,
    }
}

/// The widest kernel this CPU runs, its lanes and its name.
fn kernel() -> (fn(u64) -> f32, usize, &'static str) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the features the kernel is compiled for were just detected.
        return (|n| unsafe { fma_chains_avx(n) }, 8, "avx2-fma");
    }
    (fma_chains_scalar, 1, "scalar")
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,fma")]
fn fma_chains_avx(iterations: u64) -> f32 {
    use std::arch::x86_64::{__m256, _mm256_add_ps, _mm256_fmadd_ps, _mm256_set1_ps};
    let a = _mm256_set1_ps(std::hint::black_box(0.999_999));
    let b = _mm256_set1_ps(std::hint::black_box(1e-7));
    let mut acc: [__m256; CHAINS] = [_mm256_set1_ps(1.0); CHAINS];
    for _ in 0..iterations {
        for x in &mut acc {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let sum = acc
        .iter()
        .fold(_mm256_set1_ps(0.0), |s, &x| _mm256_add_ps(s, x));
    let lanes: [f32; 8] = unsafe { std::mem::transmute(sum) };
    lanes.iter().sum()
}

fn fma_chains_scalar(iterations: u64) -> f32 {
    let (a, b) = (
        std::hint::black_box(0.999_999f32),
        std::hint::black_box(1e-7f32),
    );
    let mut acc = [1.0f32; CHAINS];
    for _ in 0..iterations {
        for x in &mut acc {
            *x = x.mul_add(a, b);
        }
    }
    acc.iter().sum()
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_peak_is_a_positive_rate() {
        let peak = super::measure(0.05);
        assert!(peak.gflops.is_finite() && peak.gflops > 0.0, "{peak:?}");
    }
}
