//! Backend selection for every CLI `--backend` flag: `cpu`, `gpu`, or `auto` (the GPU when an
//! adapter opens, else the CPU).

use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::GpuBackend;
use crate::backend::Backend;
use crate::error::{Error, Result};

/// A chosen backend with the reason it was chosen, for messages.
pub struct Selection {
    /// The backend to compile plans with.
    pub backend: Box<dyn Backend>,
    /// `"cpu"` or `"gpu"`.
    pub kind: &'static str,
    /// Why this backend was chosen (e.g. `auto: no GPU adapter (…); using the CPU`).
    pub reason: String,
}

impl std::fmt::Debug for Selection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Selection")
            .field("backend", &self.backend.name())
            .field("kind", &self.kind)
            .field("reason", &self.reason)
            .finish()
    }
}

/// The backend named by `kind` (`cpu`, `gpu` or `auto`, case-insensitive). `gpu` fails when no
/// adapter opens; `auto` then falls back to the CPU.
pub fn select(kind: &str) -> Result<Box<dyn Backend>> {
    Ok(select_with_reason(kind)?.backend)
}

/// [`select`], also saying which backend was chosen and why.
pub fn select_with_reason(kind: &str) -> Result<Selection> {
    match kind.trim().to_ascii_lowercase().as_str() {
        "cpu" => Ok(Selection {
            backend: Box::new(CpuBackend::new()),
            kind: "cpu",
            reason: "--backend cpu".into(),
        }),
        "gpu" => {
            let gpu = GpuBackend::new()?;
            let reason = format!("--backend gpu: {}", gpu.context().describe());
            Ok(Selection {
                backend: Box::new(gpu),
                kind: "gpu",
                reason,
            })
        }
        "auto" => Ok(match GpuBackend::new() {
            Ok(gpu) => {
                let reason = format!("auto: GPU adapter {}", gpu.context().describe());
                Selection {
                    backend: Box::new(gpu),
                    kind: "gpu",
                    reason,
                }
            }
            Err(e) => Selection {
                backend: Box::new(CpuBackend::new()),
                kind: "cpu",
                reason: format!("auto: {e}; using the CPU"),
            },
        }),
        other => Err(Error::Invalid(format!(
            "--backend '{other}': expected cpu, gpu or auto"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_and_unknown_kinds() {
        let s = select_with_reason("CPU").unwrap();
        assert_eq!(s.kind, "cpu");
        assert!(s.backend.name().starts_with("cpu"));
        let err = select("tpu")
            .err()
            .expect("unknown kind rejected")
            .to_string();
        assert!(
            err.contains("tpu") && err.contains("cpu, gpu or auto"),
            "{err}"
        );
    }

    #[test]
    fn auto_always_yields_a_backend() {
        let s = select_with_reason("auto").unwrap();
        assert!(s.reason.starts_with("auto"), "{}", s.reason);
        match GpuBackend::new() {
            Ok(_) => assert_eq!(s.kind, "gpu"),
            Err(_) => assert_eq!(s.kind, "cpu"),
        }
    }
}
