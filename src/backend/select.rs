//! Backend selection for every CLI `--backend` flag: `cpu`, `gpu`, or `auto` (a hardware GPU
//! when one opens, else the CPU; see [`auto_choice`]).

use crate::backend::cpu::CpuBackend;
use crate::backend::gpu::{choose_adapter, AdapterSummary, GpuBackend, GpuContext, ADAPTER_ENV};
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
    /// The GPU context when the GPU was chosen, so other kernels (the particle likelihood)
    /// share the device the plans run on.
    pub context: Option<GpuContext>,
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

/// What `--backend auto` does with the adapters wgpu found.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AutoChoice {
    /// Open the adapter at this index.
    Gpu(usize),
    /// Use the CPU backend, for this reason.
    Cpu(String),
}

/// The decision of `--backend auto`. With `wanted` (the value of `FUSIONSEG_ADAPTER`) the
/// adapter it names is used whatever its type, as with `--backend gpu`. Otherwise the best
/// hardware adapter of [`choose_adapter`]'s ranking is used, and an adapter whose device type is
/// CPU (llvmpipe/lavapipe, SwiftShader, WARP) never is: those rasterize in software and are
/// several times slower than the CPU backend, which is chosen instead.
pub fn auto_choice(adapters: &[AdapterSummary], wanted: Option<&str>) -> AutoChoice {
    if wanted.is_some_and(|w| !w.trim().is_empty()) {
        return match choose_adapter(adapters, wanted) {
            Ok(i) => AutoChoice::Gpu(i),
            Err(e) => AutoChoice::Cpu(format!("auto: {e}; using the CPU")),
        };
    }
    let hardware: Vec<usize> = (0..adapters.len())
        .filter(|&i| !adapters[i].is_software())
        .collect();
    let candidates: Vec<AdapterSummary> = hardware.iter().map(|&i| adapters[i].clone()).collect();
    if let Ok(j) = choose_adapter(&candidates, None) {
        return AutoChoice::Gpu(hardware[j]);
    }
    let software: Vec<String> = adapters
        .iter()
        .filter(|a| a.is_software() && a.compute)
        .map(|a| format!("'{}'", a.name))
        .collect();
    AutoChoice::Cpu(if software.is_empty() {
        match choose_adapter(adapters, None) {
            Err(e) => format!("auto: {e}; using the CPU"),
            Ok(_) => "auto: no hardware GPU adapter; using the CPU".into(),
        }
    } else {
        format!(
            "auto: no hardware GPU, only the software rasterizer {} (slower than the CPU \
             backend); using the CPU (--backend gpu or {ADAPTER_ENV} selects it)",
            software.join(", ")
        )
    })
}

/// The GPU context `--backend auto` runs on: the adapter of [`auto_choice`] (honouring
/// `FUSIONSEG_ADAPTER`). The error says why the CPU should be used instead.
pub fn auto_context() -> Result<GpuContext> {
    let wanted = std::env::var(ADAPTER_ENV).ok();
    GpuContext::open(|adapters| match auto_choice(adapters, wanted.as_deref()) {
        AutoChoice::Gpu(i) => Ok(i),
        AutoChoice::Cpu(why) => Err(Error::Gpu(why)),
    })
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
            context: None,
        }),
        "gpu" => {
            let gpu = GpuBackend::new()?;
            let reason = format!("--backend gpu: {}", gpu.context().describe());
            Ok(Selection {
                context: Some(gpu.context().clone()),
                backend: Box::new(gpu),
                kind: "gpu",
                reason,
            })
        }
        "auto" => Ok(match auto_context() {
            Ok(ctx) => {
                let gpu = GpuBackend::from_context(ctx);
                let reason = format!("auto: GPU adapter {}", gpu.context().describe());
                Selection {
                    context: Some(gpu.context().clone()),
                    backend: Box::new(gpu),
                    kind: "gpu",
                    reason,
                }
            }
            Err(e) => Selection {
                backend: Box::new(CpuBackend::new()),
                kind: "cpu",
                reason: match e {
                    Error::Gpu(why) if why.starts_with("auto:") => why,
                    e => format!("auto: {e}; using the CPU"),
                },
                context: None,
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
        match auto_context() {
            Ok(ctx) => {
                assert_eq!(s.kind, "gpu");
                let wanted = std::env::var(ADAPTER_ENV).is_ok_and(|w| !w.trim().is_empty());
                assert!(wanted || ctx.info().device_type != wgpu::DeviceType::Cpu);
            }
            Err(_) => assert_eq!(s.kind, "cpu"),
        }
    }

    fn adapter(name: &str, device_type: &str, backend: &str) -> AdapterSummary {
        AdapterSummary {
            name: name.into(),
            backend: backend.into(),
            device_type: device_type.into(),
            driver: String::new(),
            driver_info: String::new(),
            compute: true,
        }
    }

    #[test]
    fn auto_never_picks_a_software_rasterizer() {
        let lavapipe = adapter("llvmpipe (LLVM 15.0.6, 256 bits)", "Cpu", "Vulkan");
        let AutoChoice::Cpu(why) = auto_choice(std::slice::from_ref(&lavapipe), None) else {
            panic!("lavapipe alone must give the CPU");
        };
        assert!(
            why.contains("llvmpipe") && why.contains("software") && why.contains(ADAPTER_ENV),
            "{why}"
        );
        let swiftshader = adapter("SwiftShader Device", "Cpu", "Vulkan");
        assert!(matches!(
            auto_choice(&[lavapipe.clone(), swiftshader], None),
            AutoChoice::Cpu(_)
        ));
        // Any hardware adapter wins, whatever its rank, wherever it is listed.
        let rtx = adapter("NVIDIA H100", "DiscreteGpu", "Vulkan");
        let other = adapter("mystery accelerator", "Other", "Vulkan");
        assert_eq!(
            auto_choice(&[lavapipe.clone(), rtx.clone()], None),
            AutoChoice::Gpu(1)
        );
        assert_eq!(
            auto_choice(&[lavapipe.clone(), other.clone(), rtx], None),
            AutoChoice::Gpu(2)
        );
        assert_eq!(
            auto_choice(&[lavapipe.clone(), other], None),
            AutoChoice::Gpu(1)
        );
    }

    #[test]
    fn auto_honours_an_explicit_adapter_and_explains_a_missing_one() {
        let lavapipe = adapter("llvmpipe (LLVM 15.0.6, 256 bits)", "Cpu", "Vulkan");
        let rtx = adapter("NVIDIA H100", "DiscreteGpu", "Vulkan");
        let both = [rtx, lavapipe];
        assert_eq!(auto_choice(&both, Some("LLVMPIPE")), AutoChoice::Gpu(1));
        assert_eq!(auto_choice(&both, Some(" ")), AutoChoice::Gpu(0));
        let AutoChoice::Cpu(why) = auto_choice(&both, Some("no-such-gpu")) else {
            panic!("an unmatched FUSIONSEG_ADAPTER gives the CPU");
        };
        assert!(
            why.contains("no-such-gpu") && why.contains("using the CPU"),
            "{why}"
        );
        let AutoChoice::Cpu(why) = auto_choice(&[], None) else {
            panic!("no adapters give the CPU");
        };
        assert!(why.contains("no adapters found"), "{why}");
        let mut gl = adapter("old gl", "IntegratedGpu", "Gl");
        gl.compute = false;
        assert!(matches!(auto_choice(&[gl], None), AutoChoice::Cpu(_)));
    }
}
