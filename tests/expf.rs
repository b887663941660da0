//! pgrl's eight-lane `exp` against the C library's `expf`, bit for bit: a strided sample of
//! all 2³² f32 bit patterns by default, every one of them with `--ignored` (~30 s).

use pgrl::expf::{exp_in_place, fast_path_matches};

/// Checks the inputs `start, start + stride, …` below 2³², in slices of 4096.
fn check(stride: u64) -> u64 {
    let mut checked = 0;
    let mut buffer = Vec::with_capacity(4096);
    let mut bits = 0u64;
    while bits < 1 << 32 {
        buffer.clear();
        while buffer.len() < 4096 && bits < 1 << 32 {
            buffer.push(f32::from_bits(bits as u32));
            bits += stride;
        }
        let want: Vec<u32> = buffer.iter().map(|x| x.exp().to_bits()).collect();
        exp_in_place(&mut buffer);
        for (x, w) in buffer.iter().zip(&want) {
            // NaN payloads may differ between two NaN results; both must be NaN.
            let same = x.to_bits() == *w || (x.is_nan() && f32::from_bits(*w).is_nan());
            assert!(same, "exp differs: got {:#x}, library {w:#x}", x.to_bits());
        }
        checked += buffer.len() as u64;
    }
    checked
}

#[test]
fn a_strided_sample_of_every_f32_has_the_library_bits() {
    assert_eq!(check(997), (1u64 << 32).div_ceil(997));
}

#[test]
#[ignore = "all 2^32 inputs: ~30 s in release"]
fn every_f32_has_the_library_bits() {
    assert_eq!(check(1), 1 << 32);
}

#[test]
fn the_kernel_runs_where_it_can() {
    // On x86-64 with AVX2 and FMA and glibc, the kernel must be in use (else this
    // machine's speed figures do not measure it).
    let glibc_x86_fma = cfg!(all(target_arch = "x86_64", target_env = "gnu"))
        && std::env::consts::OS == "linux"
        && is_x86_fma();
    if glibc_x86_fma {
        assert!(
            fast_path_matches(),
            "the kernel differs from this glibc's expf"
        );
    }
}

fn is_x86_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
