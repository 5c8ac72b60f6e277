//! Every `.wgsl` under `shaders/` is parsed and validated by naga, composed as at run time: a
//! kernel that calls `activate` gets the `activate.wgsl` prelude prepended, as
//! `backend::gpu::kernels` does (checked against its constants too). The test fails when it
//! finds no shader at all (a check that checks nothing must not pass).

use fusionseg::backend::gpu::kernels;
use std::path::{Path, PathBuf};

/// Files that are preludes (no entry point), composed in front of the kernels that use them.
const PRELUDES: [&str; 1] = ["activate.wgsl"];

fn wgsl_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            wgsl_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "wgsl") {
            out.push(path);
        }
    }
}

#[test]
fn every_shader_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files = Vec::new();
    wgsl_files(&dir, &mut files);
    files.sort();
    assert!(!files.is_empty(), "no .wgsl files under {}", dir.display());
    let mut failures = Vec::new();
    let prelude = std::fs::read_to_string(dir.join("activate.wgsl")).expect("read prelude");
    assert_eq!(prelude, kernels::ACTIVATE_PRELUDE);
    for path in &files {
        let raw = std::fs::read_to_string(path).expect("read shader");
        let is_prelude = PRELUDES.iter().any(|p| path.ends_with(p));
        let src = if !is_prelude && raw.contains("activate(") && !raw.contains("fn activate(") {
            format!("{prelude}{raw}")
        } else {
            raw
        };
        let module = match naga::front::wgsl::parse_str(&src) {
            Ok(m) => m,
            Err(e) => {
                failures.push(format!("{}: {}", path.display(), e.emit_to_string(&src)));
                continue;
            }
        };
        let mut validator = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default(),
        );
        if let Err(e) = validator.validate(&module) {
            failures.push(format!("{}: {}", path.display(), e.emit_to_string(&src)));
        }
        if module.entry_points.is_empty() != is_prelude {
            failures.push(format!(
                "{}: a prelude must have no entry point, a kernel at least one",
                path.display()
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "invalid shaders:\n{}",
        failures.join("\n")
    );
    // The run-time constants are exactly the composition validated above.
    for (constant, file) in [
        (kernels::ELEMENTWISE, "elementwise.wgsl"),
        (kernels::CONV_GENERIC, "conv2d_generic.wgsl"),
        (kernels::CONV_DENSE, "conv2d_dense.wgsl"),
        (kernels::CONV_POINTWISE, "conv2d_pointwise.wgsl"),
        (kernels::CONV_DEPTHWISE, "conv2d_depthwise.wgsl"),
        (kernels::CONV_TRANSPOSE, "conv_transpose2d.wgsl"),
    ] {
        let raw = std::fs::read_to_string(dir.join(file)).expect("read shader");
        assert_eq!(constant, format!("{prelude}{raw}"), "{file}");
    }
    eprintln!("validated {} shaders", files.len());
}
