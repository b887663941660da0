//! Flush-to-zero for the update of the networks: subnormal floats (|x| < 2^-126 in f32)
//! are read and written as 0 while a [`FlushSubnormals`] guard lives (x86-64's MXCSR
//! FTZ and DAZ bits, restored when the guard drops; elsewhere the guard does nothing).
//!
//! Why: a ReLU unit that stops firing gets gradient 0 from then on, and its Adam moments
//! decay through the subnormal range (m for ~150 steps, v for ~16,000 at β2 = 0.999); a
//! near-deterministic policy's probabilities and gradients go subnormal too. Intel CPUs
//! take a microcode assist on every subnormal operand, which made the backward pass and
//! the optimiser most of an actor-critic update's time (BENCHMARKS.md, session 6).
//!
//! Why it does not change results that matter: flushing perturbs a gradient entry by less
//! than 2^-126 times the backward pass's multipliers. Adam turns a gradient perturbation
//! e into a parameter change of at most about e·c/ε̂·lr (c = √(1−β2^t)/(1−β1^t), ε̂ =
//! ε·√(1−β2^t)); with ε̂ ≥ [`MIN_ADAM_EPSILON`], a subnormal v leaves √v + ε̂ the same
//! bits (√v < 2^-63 is below half an ulp of ε̂) and the change rounds away unless the
//! parameter itself is below about 2^-60·lr. SGD moves a parameter by e·lr. So the guard
//! is used only when every run's Adam satisfies the bound ([`crate::optim::NetOptimizer::flush_is_harmless`]);
//! the returns, losses and gradient norms of the shipped configs are the same bit for bit
//! with and without it (BENCHMARKS.md, session 6), and tests/lean_update.rs checks the
//! host-side gradients against Burn's graph without it.

/// The smallest effective Adam ε (ε·√(1−β2), its value at the first step) for which
/// flushing is harmless (see the module comment).
pub const MIN_ADAM_EPSILON: f64 = 1.0 / (1u64 << 36) as f64;

/// While it lives, this thread's SSE arithmetic flushes subnormals to zero.
#[must_use = "the flags are restored when the guard drops"]
pub struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

/// MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6).
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = 0x8040;

impl FlushSubnormals {
    /// Sets FTZ and DAZ; the previous control word comes back on drop.
    pub fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let saved = read_mxcsr();
            write_mxcsr(saved | FTZ_DAZ);
            Self { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Self {}
    }
}

impl Default for FlushSubnormals {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        write_mxcsr(self.saved);
    }
}

/// The `asm!` blocks have no `nomem`: the compiler may not move loads and stores across
/// them, so the arithmetic of the guarded code (which reads and writes tensors' memory)
/// stays inside the guard.
#[cfg(target_arch = "x86_64")]
pub fn read_mxcsr() -> u32 {
    let mut word: u32 = 0;
    // SAFETY: stmxcsr stores the 32-bit control/status word into `word`.
    unsafe { std::arch::asm!("stmxcsr [{}]", in(reg) &mut word, options(nostack)) };
    word
}

#[cfg(target_arch = "x86_64")]
fn write_mxcsr(word: u32) {
    // SAFETY: ldmxcsr loads a control word read by `read_mxcsr` with only the FTZ/DAZ
    // control bits (valid on every x86-64 CPU with SSE2) possibly added.
    unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &word, options(nostack)) };
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::optim::{AdamHyper, Moments, adam_update};

    /// Half the units' gradients stop after 50 steps (a ReLU that no longer fires), the
    /// rest shrink geometrically: over 20,000 Adam steps the moments go subnormal, the
    /// guarded update flushes them (its v is 0 where the exact v is subnormal) and still
    /// gives the exact update's parameters bit for bit; the controls come back on drop.
    #[test]
    fn flushing_leaves_adam_parameters_exact() {
        let hyper = AdamHyper {
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        };
        let n = 37;
        let init: Vec<f32> = (0..n).map(|i| (i as f32 - 18.0) * 0.037 + 0.01).collect();
        let (mut p_fast, mut m_fast, mut v_fast) = (init.clone(), vec![0.0; n], vec![0.0; n]);
        let (mut p_exact, mut m_exact, mut v_exact) = (init, vec![0.0; n], vec![0.0; n]);
        let mut flushed_somewhere = false;
        let controls = |word: u32| word & !0x3f; // the low six bits are sticky flags
        let before = read_mxcsr();
        for step in 1..=20_000usize {
            let g: Vec<f32> = (0..n)
                .map(|i| match (i % 2, step) {
                    (0, s) if s > 50 => 0.0,
                    (0, s) => ((i + s) as f32).sin() * 1e-15,
                    _ => ((i * 3 + step) as f32).cos() * 0.5f32.powi((step / 400) as i32),
                })
                .collect();
            let moments = |m, v| match step {
                1 => Moments::Init { m, v },
                _ => Moments::Update { m, v },
            };
            {
                let _flush = FlushSubnormals::new();
                assert_eq!(controls(read_mxcsr()), controls(before) | FTZ_DAZ);
                let fast = moments(&mut m_fast, &mut v_fast);
                adam_update(&hyper, 1e-3, step, &mut p_fast, &g, fast);
            }
            let exact = moments(&mut m_exact, &mut v_exact);
            adam_update(&hyper, 1e-3, step, &mut p_exact, &g, exact);
            let bits = |x: &[f32]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&p_fast), bits(&p_exact), "step {step}");
            flushed_somewhere |= v_exact
                .iter()
                .zip(&v_fast)
                .any(|(e, f)| e.is_subnormal() && *f == 0.0);
        }
        assert!(
            flushed_somewhere,
            "the test never reached subnormal moments"
        );
        assert_eq!(
            controls(read_mxcsr()),
            controls(before),
            "controls restored"
        );
    }
}
