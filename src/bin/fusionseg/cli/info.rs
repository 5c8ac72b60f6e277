//! `fusionseg info`: the GPU adapters wgpu finds and the one the GPU backend would use, and
//! the vector instructions the CPU backend's kernels use.

use fusionseg::backend::cpu::isa;
use fusionseg::backend::gpu::{self, AdapterSummary};
use fusionseg::error::Result;

/// Arguments of `fusionseg info`.
#[derive(clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// What `info` reports.
#[derive(serde::Serialize)]
struct Report {
    adapters: Vec<AdapterSummary>,
    /// Index into `adapters` of the one [`gpu::GpuContext::new`] opens.
    selected: Option<usize>,
    /// Why none is selected, when none is.
    error: Option<String>,
    /// The `FUSIONSEG_ADAPTER` value in effect.
    adapter_env: Option<String>,
    /// The instruction set the CPU kernels use ([`isa::level`]) and the widest this CPU has.
    cpu_isa: isa::Isa,
    cpu_isa_detected: isa::Isa,
}

/// Runs `fusionseg info`.
pub fn run(args: Args) -> Result<()> {
    let adapters = gpu::list_adapters();
    let adapter_env = std::env::var(gpu::ADAPTER_ENV).ok();
    let (selected, error) = match gpu::choose_adapter(&adapters, adapter_env.as_deref()) {
        Ok(i) => (Some(i), None),
        Err(e) => (None, Some(e.to_string())),
    };
    let report = Report {
        adapters,
        selected,
        error,
        adapter_env,
        cpu_isa: isa::level(),
        cpu_isa_detected: isa::Isa::detected(),
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("report serialises")
        );
        return Ok(());
    }
    if report.adapters.is_empty() {
        println!("no GPU adapters found (the CPU backend is used)");
    }
    for (i, a) in report.adapters.iter().enumerate() {
        let mark = if Some(i) == report.selected { "*" } else { " " };
        println!(
            "{mark} [{i}] {} — {} {}, driver {} {}{}",
            a.name,
            a.backend,
            a.device_type,
            a.driver,
            a.driver_info,
            if a.compute { "" } else { " (no compute)" }
        );
    }
    match (&report.selected, &report.error) {
        (Some(i), _) => println!("GPU backend uses [{i}] {}", report.adapters[*i].name),
        (None, Some(e)) => println!("GPU backend unavailable: {e}"),
        (None, None) => {}
    }
    if let Some(v) = &report.adapter_env {
        println!("({} = '{v}')", gpu::ADAPTER_ENV);
    }
    if report.cpu_isa == report.cpu_isa_detected {
        println!("CPU backend kernels: {:?}", report.cpu_isa);
    } else {
        println!(
            "CPU backend kernels: {:?} (capped by {}; this CPU has {:?})",
            report.cpu_isa,
            isa::CPU_ISA_VAR,
            report.cpu_isa_detected
        );
    }
    Ok(())
}
