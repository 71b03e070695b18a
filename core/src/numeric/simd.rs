//! Which compiled form of a hot loop runs: one detection per process, one dispatch
//! macro for every loop that has wider forms.
//!
//! The bond sweep and the LPS breaking pass (crate::pd::force, crate::pd::lps) have a
//! hand-written kernel for AVX2 with FMA and one for AVX-512 beside the portable one,
//! all computing the same bits (crate::pd::force::stretch); the linearised bond forces
//! and the other LPS passes are one body compiled for the baseline, AVX2 + FMA and
//! AVX-512; the FEM element stencil (crate::fem) and the explicit kicks
//! (crate::solver::explicit) for the baseline and AVX2. An [`Isa`] value names one of
//! them; a model's bonds carry the one they run (the best this CPU has unless a caller
//! limits it), so that a test can run the portable form beside the wide ones without a
//! process-wide switch.

use std::sync::OnceLock;

/// An instruction set a hot loop is compiled for, from the narrowest up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// The target's baseline: plain Rust, auto-vectorised at SSE2 on x86-64.
    Portable,
    /// AVX2 with FMA (four lanes of f64).
    Avx2,
    /// AVX-512 F, DQ, BW and VL with FMA and POPCNT (eight lanes).
    Avx512,
}

impl Isa {
    /// The widest set this CPU runs, detected once per process.
    pub fn detected() -> Isa {
        static BEST: OnceLock<Isa> = OnceLock::new();
        *BEST.get_or_init(detect)
    }

    /// `cap` or narrower, never more than the CPU has: the only way a caller chooses,
    /// so a value of this type never names a set the CPU lacks (the dispatch's
    /// `unsafe` relies on it).
    pub fn at_most(cap: Isa) -> Isa {
        cap.min(Isa::detected())
    }

    /// Lower-case name, as `pdfem bench` prints it.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}

/// The CPU as `vendor:family:model` (CPUID's vendor string and its display family and
/// model, in decimal: `AuthenticAMD:25:1` is a Zen 3 EPYC), or the target architecture
/// elsewhere: what a benchmark figure names as its machine.
pub fn cpu() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__cpuid, CpuidResult};
        // `__cpuid` is a safe function from Rust 1.87 on and `unsafe` before: the block
        // keeps older compilers (the README's 1.89 and earlier) building.
        #[allow(unused_unsafe)]
        // SAFETY: CPUID exists on every x86-64 CPU; leaves 0 and 1 always do.
        let leaf = |n: u32| -> CpuidResult { unsafe { __cpuid(n) } };
        let l0 = leaf(0);
        let vendor: Vec<u8> = [l0.ebx, l0.edx, l0.ecx]
            .iter()
            .flat_map(|r| r.to_le_bytes())
            .collect();
        let eax = leaf(1).eax;
        let (base_family, base_model) = ((eax >> 8) & 0xf, (eax >> 4) & 0xf);
        let family = base_family
            + if base_family == 0xf {
                (eax >> 20) & 0xff
            } else {
                0
            };
        let model = match base_family {
            0x6 | 0xf => (((eax >> 16) & 0xf) << 4) | base_model,
            _ => base_model,
        };
        format!("{}:{family}:{model}", String::from_utf8_lossy(&vendor))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH.to_string()
    }
}

#[cfg(target_arch = "x86_64")]
fn detect() -> Isa {
    use std::arch::is_x86_feature_detected as has;
    // Every feature the AVX-512 forms are compiled with (`target_feature(enable)`).
    if has!("avx512f")
        && has!("avx512dq")
        && has!("avx512bw")
        && has!("avx512vl")
        && has!("avx2")
        && has!("fma")
        && has!("popcnt")
    {
        Isa::Avx512
    } else if has!("avx2") && has!("fma") {
        Isa::Avx2
    } else {
        Isa::Portable
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> Isa {
    Isa::Portable
}

/// Runs the form of a loop that `isa` (an [`Isa`]) names:
/// `by_isa!(isa, avx512: call_a(..), avx2: call_b(..), portable: call_c(..))`, or
/// without the `avx512:` arm for a loop whose AVX2 form also serves AVX-512 CPUs. The
/// wide forms are `#[target_feature]` functions (safe ones where their body is safe
/// code, `unsafe fn`s where it takes raw pointers); calling either from code compiled
/// without those features is unsafe, and an [`Isa`] value never names a set the CPU
/// lacks ([`Isa::at_most`]), which is what makes the calls sound.
macro_rules! by_isa {
    ($isa:expr, avx512: $wide:expr, avx2: $avx2:expr, portable: $portable:expr $(,)?) => {
        match $isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the value came from Isa::detected or Isa::at_most, so the CPU has
            // every feature the AVX-512 form is compiled for.
            $crate::numeric::simd::Isa::Avx512 => unsafe { $wide },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX2.
            $crate::numeric::simd::Isa::Avx2 => unsafe { $avx2 },
            _ => $portable,
        }
    };
    ($isa:expr, avx2: $avx2:expr, portable: $portable:expr $(,)?) => {
        match $isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: Isa::Avx512 implies AVX2 (Isa::detected), and the value never
            // names a set the CPU lacks.
            $crate::numeric::simd::Isa::Avx512 | $crate::numeric::simd::Isa::Avx2 => unsafe {
                $avx2
            },
            _ => $portable,
        }
    };
}
pub(crate) use by_isa;

/// Defines `fn NAME` from its body, once, and runs the body in the form the [`Isa`]
/// expression `ISA` names: compiled again with AVX2, and for AVX-512 either compiled
/// again with the listed features (`avx512: recompiled("…")`) or a hand-written
/// function with the same parameters (`avx512: name`); without an `avx512:` the AVX2
/// form serves AVX-512 CPUs too. The recompiled forms compute the body's bits: it has
/// no FMA, and Rust never contracts on its own.
///
/// ```ignore
/// isa_forms! {
///     /// Doc of the function.
///     fn theta_run<const D: usize>(bonds: &BondSystem<D>, q: &mut [f64]);
///     isa: bonds.isa, avx512: recompiled("avx512f,avx512vl,avx2");
///     { /* the body */ }
/// }
/// ```
macro_rules! isa_forms {
    (
        $(#[$attr:meta])*
        fn $name:ident<const D: usize>($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?;
        isa: $isa:expr, avx512: recompiled($features:literal);
        $body:block
    ) => {
        $crate::numeric::simd::isa_forms!(@forms [$(#[$attr])*] $name ($($arg: $ty),*) ($($ret)?) $body {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = $features)]
            fn avx512<const D: usize>($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            $crate::numeric::simd::by_isa!($isa,
                avx512: avx512($($arg),*),
                avx2: avx2($($arg),*),
                portable: body($($arg),*),
            )
        });
    };
    (
        $(#[$attr:meta])*
        fn $name:ident<const D: usize>($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?;
        isa: $isa:expr, avx512: $wide:ident;
        $body:block
    ) => {
        $crate::numeric::simd::isa_forms!(@forms [$(#[$attr])*] $name ($($arg: $ty),*) ($($ret)?) $body {
            $crate::numeric::simd::by_isa!($isa,
                avx512: $wide($($arg),*),
                avx2: avx2($($arg),*),
                portable: body($($arg),*),
            )
        });
    };
    (
        $(#[$attr:meta])*
        fn $name:ident<const D: usize>($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?;
        isa: $isa:expr;
        $body:block
    ) => {
        $crate::numeric::simd::isa_forms!(@forms [$(#[$attr])*] $name ($($arg: $ty),*) ($($ret)?) $body {
            $crate::numeric::simd::by_isa!($isa,
                avx2: avx2($($arg),*),
                portable: body($($arg),*),
            )
        });
    };
    // What every rule makes: the function, its body once, the AVX2 form; then `$dispatch`.
    (
        @forms [$($attr:tt)*] $name:ident ($($arg:ident: $ty:ty),*) ($($ret:ty)?) $body:block
        { $($dispatch:tt)* }
    ) => {
        $($attr)*
        fn $name<const D: usize>($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body<const D: usize>($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn avx2<const D: usize>($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            $($dispatch)*
        }
    };
}
pub(crate) use isa_forms;
