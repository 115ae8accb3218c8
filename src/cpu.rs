//! Runtime choice of the instruction set for the per-pixel kernels.
//!
//! The row kernels are written as plain loops that the compiler vectorises. Built for the
//! baseline x86-64 target they only get SSE2, which has no 8-wide lanes, no widening loads of
//! the 16-bit layer ids and no fused multiply-add; most CPUs of the last decade have AVX2. So
//! each hot kernel is compiled twice, the second time with the x86-64-v3 features enabled, and
//! the wider copy runs when the CPU reports those features. Both copies are the same source:
//! Rust does not contract `a * b + c` into a fused multiply-add on its own, so they round
//! alike and produce the same bits (`tests/pipeline/transfer.rs` checks the renders agree).
//!
//! On other architectures, or with `RUSTFLAGS="-C target-cpu=..."` that already enables the
//! features, the one copy built runs.

use std::sync::atomic::{AtomicBool, Ordering};

/// Set by [`set_baseline_kernels`].
static BASELINE: AtomicBool = AtomicBool::new(false);

/// Runs the baseline (SSE2) copies of the kernels from now on (`true`), or the AVX2 copies
/// again where the CPU has them (`false`, the default): to measure what the wide copies bring.
/// Both give the same bits. Process-wide.
pub fn set_baseline_kernels(baseline: bool) {
    BASELINE.store(baseline, Ordering::Relaxed);
}

/// Whether the AVX2 copies of the kernels may run on this CPU. `std` caches the CPUID query, so
/// this costs a load. Setting the environment variable `IBR_NO_AVX2` (read once) keeps the
/// baseline copies, to compare the two.
#[inline]
pub(crate) fn wide() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::OnceLock;
        static WIDE: OnceLock<bool> = OnceLock::new();
        !BASELINE.load(Ordering::Relaxed)
            && *WIDE.get_or_init(|| {
                std::env::var_os("IBR_NO_AVX2").is_none()
                    && std::is_x86_feature_detected!("avx2")
                    && std::is_x86_feature_detected!("fma")
                    && std::is_x86_feature_detected!("bmi1")
                    && std::is_x86_feature_detected!("bmi2")
                    && std::is_x86_feature_detected!("lzcnt")
                    && std::is_x86_feature_detected!("popcnt")
            })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Defines `$wide`, a copy of the method `$body` compiled with the x86-64-v3 features, and
/// `$name`, which runs it when [`wide`] says the CPU has them and `$body` otherwise. `$body`
/// must be `#[inline(always)]` so that its code (and what it inlines) is generated with the
/// features of each caller. `$name` is not inlined: the kernels run a row or a band a call,
/// and a body inlined into a large caller can lose its vectorisation.
macro_rules! dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $wide:ident = $body:ident(&self $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
        fn $wide(&self $(, $arg: $ty)*) $(-> $ret)? {
            self.$body($($arg),*)
        }

        $(#[$meta])*
        #[inline(never)]
        $vis fn $name(&self $(, $arg: $ty)*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if $crate::cpu::wide() {
                // SAFETY: `wide()` checked that this CPU has every feature `$wide` is
                // compiled with, which is the only requirement of calling it.
                return unsafe { self.$wide($($arg),*) };
            }
            self.$body($($arg),*)
        }
    };
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $wide:ident = $body:ident(&mut self $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
        fn $wide(&mut self $(, $arg: $ty)*) $(-> $ret)? {
            self.$body($($arg),*)
        }

        $(#[$meta])*
        #[inline(never)]
        $vis fn $name(&mut self $(, $arg: $ty)*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if $crate::cpu::wide() {
                // SAFETY: as above.
                return unsafe { self.$wide($($arg),*) };
            }
            self.$body($($arg),*)
        }
    };
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $wide:ident = $body:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
        #[allow(clippy::too_many_arguments)]
        fn $wide($($arg: $ty),*) $(-> $ret)? {
            $body($($arg),*)
        }

        $(#[$meta])*
        #[inline(never)]
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if $crate::cpu::wide() {
                // SAFETY: as above.
                return unsafe { $wide($($arg),*) };
            }
            $body($($arg),*)
        }
    };
}

pub(crate) use dispatch;

/// Asks the CPU to bring `s[i]` into its caches (no effect where `i` is out of bounds, or on
/// other architectures): for loops whose loads are scattered over buffers larger than the
/// caches, issued some iterations ahead so that the load later finds its line there. It
/// changes no value.
#[inline(always)]
pub(crate) fn prefetch<T>(s: &[T], i: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(v) = s.get(i) {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: SSE, the only feature `_mm_prefetch` needs, is part of the x86-64 baseline;
        // a prefetch reads nothing the program sees and never faults.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((v as *const T).cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (s, i);
}
