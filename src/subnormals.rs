//! Flush-to-zero for the update of the networks: subnormal floats (|x| < 2^-126 in f32)
//! are read and written as 0 while a [`FlushSubnormals`] guard lives (x86-64's MXCSR
//! FTZ and DAZ bits, restored when the guard drops; elsewhere the guard does nothing).
//!
//! Why: a ReLU unit that stops firing gets gradient 0 from then on, and its Adam moments
//! decay through the subnormal range (m for ~150 steps, v for ~16,000 at β2 = 0.999); a
//! near-deterministic policy's probabilities and gradients go subnormal too. Intel CPUs
//! take a microcode assist on every subnormal operand, which made the backward pass and
//! the optimiser most of an actor-critic update's time (docs/performance.md, "Subnormal
//! floats flushed to zero").
//!
//! Why it does not change results that matter: flushing perturbs a gradient entry by less
//! than 2^-126 times the backward pass's multipliers. Adam turns a gradient perturbation
//! e into a parameter change of at most about e·c/ε̂·lr (c = √(1−β2^t)/(1−β1^t), ε̂ =
//! ε·√(1−β2^t)); with ε̂ ≥ [`MIN_ADAM_EPSILON`], a subnormal v leaves √v + ε̂ the same
//! bits (√v < 2^-63 is below half an ulp of ε̂) and the change rounds away unless the
//! parameter itself is below about 2^-60·lr. SGD moves a parameter by e·lr. So the guard
//! is used only when every run's Adam satisfies the bound ([`crate::optim::NetOptimizer::flush_is_harmless`]);
//! the returns and losses of the shipped configs are the same bit for bit with and without
//! it (only the gradient-norm diagnostic moves in its last bits where entries were
//! subnormal; docs/performance.md), and tests/lean_update.rs checks the
//! host-side gradients against Burn's graph without it. `optim::tests` checks 20,000 Adam
//! steps whose moments go subnormal against the exact loop bit for bit.
//!
//! Gradient-norm clipping (`max_grad_norm`) runs under the guard too. Its norm is summed in
//! f64, where a flushed entry's square (< 2^-252) cannot move a norm above ~2^-99, let alone
//! the bound it is compared with; the clipped entries are again perturbed by less than
//! 2^-126 where the flush drops them, which the argument above covers.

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
