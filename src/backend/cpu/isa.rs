//! Which vector instructions the CPU kernels use: the widest this CPU has, unless the
//! environment caps it with `FUSIONSEG_CPU_ISA` (`avx512`, `avx2` or `baseline`), as
//! oneDNN's `ONEDNN_MAX_CPU_ISA` does.
//!
//! A cap runs the AVX2 or scalar kernels on an AVX-512 machine: to compare them on one
//! machine, to reproduce what an older CPU computes, and so CI covers every path on whichever
//! machine it gets (`.ci/run` runs the CPU tests again under `FUSIONSEG_CPU_ISA=avx2`). Every
//! kernel choice goes through [`level`]; the cap is read once per process.

use std::sync::OnceLock;

/// The environment variable that caps the instruction set.
pub const CPU_ISA_VAR: &str = "FUSIONSEG_CPU_ISA";

/// A level of vector instructions, ordered from least to most.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Isa {
    /// None of the engine's own vector kernels: what the build targets (the `gemm` crate
    /// still picks its own kernels at run time).
    Baseline,
    /// AVX2 with FMA (8 lanes).
    Avx2,
    /// AVX-512F (16 lanes).
    Avx512,
}

impl Isa {
    /// The widest level this CPU supports.
    pub fn detected() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        Isa::Baseline
    }

    /// The level a `FUSIONSEG_CPU_ISA` value names, or an error naming the accepted values.
    pub fn parse(value: &str) -> Result<Self, String> {
        match value.trim().to_ascii_lowercase().as_str() {
            "avx512" => Ok(Isa::Avx512),
            "avx2" => Ok(Isa::Avx2),
            "baseline" => Ok(Isa::Baseline),
            other => Err(format!(
                "{CPU_ISA_VAR}={other:?}: expected avx512, avx2 or baseline"
            )),
        }
    }
}

/// The cap the environment sets, if any: `Err` for a value [`Isa::parse`] rejects (the CLI
/// reports it at start-up).
pub fn requested() -> Result<Option<Isa>, String> {
    match std::env::var(CPU_ISA_VAR) {
        Ok(v) => Isa::parse(&v).map(Some),
        Err(std::env::VarError::NotPresent) => Ok(None),
        Err(std::env::VarError::NotUnicode(_)) => Err(format!("{CPU_ISA_VAR} is not UTF-8")),
    }
}

/// The level the CPU kernels use: [`Isa::detected`], capped by `FUSIONSEG_CPU_ISA` (an
/// unreadable value is ignored with a warning on stderr, once).
pub fn level() -> Isa {
    static LEVEL: OnceLock<Isa> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let cap = requested().unwrap_or_else(|e| {
            eprintln!("warning: {e}; using the CPU's own instruction set");
            None
        });
        let detected = Isa::detected();
        cap.map_or(detected, |cap| cap.min(detected))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_levels_and_names_the_accepted_values() {
        assert_eq!(Isa::parse("avx512"), Ok(Isa::Avx512));
        assert_eq!(Isa::parse(" AVX2 "), Ok(Isa::Avx2));
        assert_eq!(Isa::parse("baseline"), Ok(Isa::Baseline));
        let err = Isa::parse("sse9").unwrap_err();
        assert!(err.contains(CPU_ISA_VAR) && err.contains("avx2"), "{err}");
        assert!(Isa::Baseline < Isa::Avx2 && Isa::Avx2 < Isa::Avx512);
    }

    #[test]
    fn the_level_never_exceeds_the_cpu() {
        assert!(level() <= Isa::detected());
    }
}
