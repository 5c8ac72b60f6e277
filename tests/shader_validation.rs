//! Every `.wgsl` under `shaders/` is parsed and validated by naga, composed as at run time: each
//! kernel of `backend::gpu::kernels::ALL` gets its declared preludes prepended from the files
//! (checked against the source the engine compiles; a file that several kernels compose with
//! different preludes is validated in each composition), every other file is validated as it is.
//! Every kernel's uniform block is then compared with the Rust struct its `Kernel` impl names
//! (the one the GPU plan can bind to it): same struct name, field names, types, offsets and
//! size as naga's layouter computes them. Both tables come from the kernels' declarations. The
//! tests fail when they find no shader at all (a check that checks nothing must not pass).

use fusionseg::backend::gpu::kernels::{self, Kernel, KernelInfo};
use std::path::{Path, PathBuf};

/// The declarations of the kernels built from `file`.
fn kernels_of(file: &str) -> Vec<&'static KernelInfo> {
    kernels::ALL.iter().filter(|k| k.file == file).collect()
}

/// Files some kernel composes in front of itself (preludes have no entry point).
fn is_prelude(file: &str) -> bool {
    kernels::ALL.iter().any(|k| k.preludes.contains(&file))
}

fn shader_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders")
}

fn read(file: &str) -> String {
    let path = shader_dir().join(file);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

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

/// Every shader file's name relative to `shaders/`, sorted; never empty.
fn all_shaders() -> Vec<String> {
    let dir = shader_dir();
    let mut files = Vec::new();
    wgsl_files(&dir, &mut files);
    let mut names: Vec<String> = files
        .iter()
        .map(|p| {
            let rel = p.strip_prefix(&dir).expect("under shaders/");
            rel.to_string_lossy().into_owned()
        })
        .collect();
    names.sort();
    assert!(!names.is_empty(), "no .wgsl files under {}", dir.display());
    names
}

/// `file` composed from the files behind `preludes`, as the engine compiles a kernel.
fn compose(preludes: &[&str], file: &str) -> String {
    let mut src: String = preludes.iter().map(|p| read(p)).collect();
    src.push_str(&read(file));
    src
}

/// `file` as the engine compiles it: once per kernel built from it, with that kernel's
/// preludes, or as it is when no kernel is.
fn compositions(file: &str) -> Vec<String> {
    let kernels = kernels_of(file);
    if kernels.is_empty() {
        return vec![read(file)];
    }
    kernels.iter().map(|k| compose(k.preludes, file)).collect()
}

fn parse_and_validate(name: &str, src: &str) -> Result<naga::Module, String> {
    let module = naga::front::wgsl::parse_str(src)
        .map_err(|e| format!("{name}: {}", e.emit_to_string(src)))?;
    // Subgroup operations only in `*_subgroup.wgsl` kernels, which the host compiles only on
    // devices with wgpu's SUBGROUP feature; any other file using them fails validation.
    let subgroups = name.ends_with("_subgroup.wgsl");
    let capabilities = if subgroups {
        naga::valid::Capabilities::default() | naga::valid::Capabilities::SUBGROUP
    } else {
        naga::valid::Capabilities::default()
    };
    let mut validator =
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), capabilities);
    if subgroups {
        validator
            .subgroup_stages(naga::valid::ShaderStages::COMPUTE)
            .subgroup_operations(naga::valid::SubgroupOperationSet::all());
    }
    validator
        .validate(&module)
        .map_err(|e| format!("{name}: {}", e.emit_to_string(src)))?;
    Ok(module)
}

#[test]
fn every_shader_parses_and_validates() {
    let files = all_shaders();
    let mut failures = Vec::new();
    for file in &files {
        let is_prelude = is_prelude(file);
        for src in compositions(file) {
            match parse_and_validate(file, &src) {
                Ok(module) if module.entry_points.is_empty() != is_prelude => failures.push(
                    format!("{file}: a prelude must have no entry point, a kernel at least one"),
                ),
                Ok(_) => {}
                Err(e) => failures.push(e),
            }
        }
    }
    assert!(
        failures.is_empty(),
        "invalid shaders:\n{}",
        failures.join("\n")
    );
    // The run-time sources are exactly the composition validated above, of files that exist.
    for k in kernels::ALL {
        assert!(
            files.iter().any(|f| f == k.file),
            "{}: no such shader",
            k.file
        );
        assert_eq!(k.source, compose(k.preludes, k.file), "{}", k.file);
    }
    eprintln!("validated {} shaders", files.len());
}

/// A uniform struct's layout as the test compares it: name, `(field, type, offset)`, size.
struct Layout {
    name: String,
    fields: Vec<(String, String, u32)>,
    size: u32,
}

/// The uniform struct kernel `k` declares, as a [`Layout`].
fn declared_layout(k: &KernelInfo) -> Layout {
    Layout {
        name: k.uniform.to_string(),
        fields: k
            .uniform_fields
            .iter()
            .map(|&(n, t, o)| (n.to_string(), t.to_string(), o as u32))
            .collect(),
        size: k.uniform_size as u32,
    }
}

/// The WGSL spelling of a scalar type, or its debug form for anything else.
fn wgsl_type(module: &naga::Module, ty: naga::Handle<naga::Type>) -> String {
    match module.types[ty].inner {
        naga::TypeInner::Scalar(naga::Scalar { kind, width: 4 }) => match kind {
            naga::ScalarKind::Uint => "u32".into(),
            naga::ScalarKind::Sint => "i32".into(),
            naga::ScalarKind::Float => "f32".into(),
            other => format!("{other:?}"),
        },
        ref other => format!("{other:?}"),
    }
}

/// The uniform block of `module` (its one uniform struct), as a [`Layout`]; an error unless
/// there is exactly one. Uniform arrays (the pointwise GEMM's weight windows) hold data.
fn wgsl_uniform(module: &naga::Module) -> Result<Layout, String> {
    let is_struct = |ty| matches!(module.types[ty].inner, naga::TypeInner::Struct { .. });
    let uniforms: Vec<_> = module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == naga::AddressSpace::Uniform && is_struct(g.ty))
        .collect();
    let [(_, global)] = uniforms[..] else {
        return Err(format!("{} uniform structs, expected 1", uniforms.len()));
    };
    let ty = &module.types[global.ty];
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        unreachable!("filtered to structs");
    };
    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .map_err(|e| format!("layout: {e}"))?;
    Ok(Layout {
        name: ty.name.clone().unwrap_or_default(),
        fields: members
            .iter()
            .map(|m| {
                let name = m.name.clone().unwrap_or_default();
                (name, wgsl_type(module, m.ty), m.offset)
            })
            .collect(),
        size: layouter[global.ty].size,
    })
}

/// How the uniform block of `src` differs from `rust` (empty when they agree).
fn uniform_mismatches(file: &str, src: &str, rust: &Layout) -> Vec<String> {
    let wgsl = match parse_and_validate(file, src).and_then(|m| wgsl_uniform(&m)) {
        Ok(l) => l,
        Err(e) => return vec![format!("{file}: {e}")],
    };
    let mut out = Vec::new();
    if wgsl.name != rust.name {
        out.push(format!(
            "{file}: WGSL struct {} bound as Rust {}",
            wgsl.name, rust.name
        ));
    }
    if wgsl.fields != rust.fields {
        out.push(format!(
            "{file}: {} fields (name, type, offset) differ:\n  WGSL {:?}\n  Rust {:?}",
            rust.name, wgsl.fields, rust.fields
        ));
    }
    if wgsl.size != rust.size {
        out.push(format!(
            "{file}: {} is {} bytes in WGSL, {} in Rust",
            rust.name, wgsl.size, rust.size
        ));
    }
    out
}

#[test]
fn every_uniform_matches_its_rust_struct() {
    let mut failures = Vec::new();
    for k in kernels::ALL {
        failures.extend(uniform_mismatches(k.file, k.source, &declared_layout(k)));
    }
    // Every shader with a uniform block is a declared kernel, or a prelude of some (its block
    // is then checked above, in the sources of the kernels that compose it).
    for file in all_shaders() {
        let module = parse_and_validate(&file, &compositions(&file)[0]).expect("validated");
        let has_uniform = module
            .global_variables
            .iter()
            .any(|(_, g)| g.space == naga::AddressSpace::Uniform);
        if has_uniform && kernels_of(&file).is_empty() && !is_prelude(&file) {
            failures.push(format!("{file}: uniform block without a declared kernel"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    eprintln!("checked {} uniform blocks", kernels::ALL.len());
}

#[test]
fn a_drifted_uniform_is_reported() {
    let rust = declared_layout(&KernelInfo::of::<kernels::Resize>());
    assert!(uniform_mismatches("resize.wgsl", kernels::Resize::SOURCE, &rust).is_empty());
    // Two fields swapped: same size, different order.
    let swapped = kernels::Resize::SOURCE.replacen(
        "    scale_h: f32,   // ih / oh ((ih − 1)/(oh − 1) for mode 2)\n    scale_w: f32,",
        "    scale_w: f32,\n    scale_h: f32,",
        1,
    );
    assert_ne!(swapped, kernels::Resize::SOURCE);
    let found = uniform_mismatches("resize.wgsl", &swapped, &rust);
    assert!(found.len() == 1 && found[0].contains("fields"), "{found:?}");
    // An f32 where Rust has a u32 (an unused padding field, so the shader stays valid).
    let retyped = kernels::Softmax::SOURCE.replacen("_pad: u32,", "_pad: f32,", 1);
    assert_ne!(retyped, kernels::Softmax::SOURCE);
    let found = uniform_mismatches(
        "softmax.wgsl",
        &retyped,
        &declared_layout(&KernelInfo::of::<kernels::Softmax>()),
    );
    assert!(found.len() == 1 && found[0].contains("f32"), "{found:?}");
    // One more field: the WGSL struct grows to 36 bytes.
    let grown =
        kernels::Resize::SOURCE.replacen("    mode: u32,", "    mode: u32,\n    extra: u32,", 1);
    let found = uniform_mismatches("resize.wgsl", &grown, &rust);
    assert!(
        found
            .iter()
            .any(|m| m.contains("36 bytes in WGSL, 32 in Rust")),
        "{found:?}"
    );
    // The Rust struct of another kernel.
    let found = uniform_mismatches(
        "resize.wgsl",
        kernels::Resize::SOURCE,
        &declared_layout(&KernelInfo::of::<kernels::Slice>()),
    );
    assert!(found[0].contains("bound as Rust SliceParams"), "{found:?}");
}
