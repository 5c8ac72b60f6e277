//! Every `.wgsl` under `shaders/` is parsed and validated by naga, composed as at run time: the
//! kernels of [`composed_kernels`] get their preludes prepended in the order
//! `backend::gpu::kernels` concatenates them (checked against its constants too), every other
//! file is validated as it is. Every kernel's uniform block is then compared with its Rust
//! `backend::gpu::uniforms` struct: same struct name, field names, types, offsets and size as
//! naga's layouter computes them. The tests fail when they find no shader at all (a check that
//! checks nothing must not pass).

use fusionseg::backend::gpu::kernels;
use fusionseg::backend::gpu::uniforms::*;
use fusionseg::gbdt::gpu::GABOR_WGSL;
use fusionseg::tracking::gpu_likelihood::LIKELIHOOD_WGSL;
use std::path::{Path, PathBuf};

/// Files that are preludes (no entry point), composed in front of the kernels that use them.
const PRELUDES: [&str; 2] = ["activate.wgsl", "conv_params.wgsl"];

/// The kernels built from preludes: the run-time source, its preludes in order, its file.
fn composed_kernels() -> [(&'static str, &'static [&'static str], &'static str); 6] {
    const CONV: &[&str] = &["activate.wgsl", "conv_params.wgsl"];
    [
        (kernels::ELEMENTWISE, &["activate.wgsl"], "elementwise.wgsl"),
        (kernels::CONV_GENERIC, CONV, "conv2d_generic.wgsl"),
        (kernels::CONV_DENSE, CONV, "conv2d_dense.wgsl"),
        (kernels::CONV_POINTWISE, CONV, "conv2d_pointwise.wgsl"),
        (kernels::CONV_DEPTHWISE, CONV, "conv2d_depthwise.wgsl"),
        (kernels::CONV_TRANSPOSE, CONV, "conv_transpose2d.wgsl"),
    ]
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

/// `file` as the engine compiles it: with its preludes when it has some.
fn composed_source(file: &str) -> String {
    match composed_kernels().iter().find(|(_, _, f)| *f == file) {
        Some((_, preludes, _)) => {
            let mut src: String = preludes.iter().map(|p| read(p)).collect();
            src.push_str(&read(file));
            src
        }
        None => read(file),
    }
}

fn parse_and_validate(name: &str, src: &str) -> Result<naga::Module, String> {
    let module = naga::front::wgsl::parse_str(src)
        .map_err(|e| format!("{name}: {}", e.emit_to_string(src)))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::default(),
    )
    .validate(&module)
    .map_err(|e| format!("{name}: {}", e.emit_to_string(src)))?;
    Ok(module)
}

#[test]
fn every_shader_parses_and_validates() {
    let files = all_shaders();
    let mut failures = Vec::new();
    for file in &files {
        let is_prelude = PRELUDES.contains(&file.as_str());
        match parse_and_validate(file, &composed_source(file)) {
            Ok(module) if module.entry_points.is_empty() != is_prelude => failures.push(format!(
                "{file}: a prelude must have no entry point, a kernel at least one"
            )),
            Ok(_) => {}
            Err(e) => failures.push(e),
        }
    }
    assert!(
        failures.is_empty(),
        "invalid shaders:\n{}",
        failures.join("\n")
    );
    assert_eq!(read("activate.wgsl"), kernels::ACTIVATE_PRELUDE);
    assert_eq!(read("conv_params.wgsl"), kernels::CONV_PARAMS_PRELUDE);
    // The run-time constants are exactly the composition validated above.
    for (constant, _, file) in composed_kernels() {
        assert_eq!(constant, composed_source(file), "{file}");
    }
    eprintln!("validated {} shaders", files.len());
}

/// A uniform struct's layout as the test compares it: name, `(field, type, offset)`, size.
struct Layout {
    name: String,
    fields: Vec<(String, String, u32)>,
    size: u32,
}

fn layout<U: Uniform>() -> Layout {
    Layout {
        name: U::WGSL_STRUCT.to_string(),
        fields: U::FIELDS
            .iter()
            .map(|&(n, t, o)| (n.to_string(), t.to_string(), o as u32))
            .collect(),
        size: std::mem::size_of::<U>() as u32,
    }
}

/// Each kernel's run-time source (before tiling constants are substituted, which leaves
/// uniform blocks alone) and the Rust struct its host code binds as the uniform.
fn uniform_kernels() -> Vec<(&'static str, &'static str, Layout)> {
    vec![
        (
            "attention.wgsl",
            kernels::ATTENTION,
            layout::<AttentionParams>(),
        ),
        (
            "broadcast.wgsl",
            kernels::BROADCAST,
            layout::<BroadcastParams>(),
        ),
        (
            "channel_attention.wgsl",
            kernels::CHANNEL_ATTENTION,
            layout::<ChannelAttentionParams>(),
        ),
        (
            "channel_max.wgsl",
            kernels::CHANNEL_MAX,
            layout::<ChannelMaxParams>(),
        ),
        ("concat.wgsl", kernels::CONCAT, layout::<ConcatParams>()),
        (
            "conv2d_dense.wgsl",
            kernels::CONV_DENSE,
            layout::<ConvParams>(),
        ),
        (
            "conv2d_depthwise.wgsl",
            kernels::CONV_DEPTHWISE,
            layout::<ConvParams>(),
        ),
        (
            "conv2d_generic.wgsl",
            kernels::CONV_GENERIC,
            layout::<ConvParams>(),
        ),
        (
            "conv2d_pointwise.wgsl",
            kernels::CONV_POINTWISE,
            layout::<ConvParams>(),
        ),
        (
            "conv_transpose2d.wgsl",
            kernels::CONV_TRANSPOSE,
            layout::<ConvParams>(),
        ),
        (
            "elementwise.wgsl",
            kernels::ELEMENTWISE,
            layout::<ElementwiseParams>(),
        ),
        ("gabor.wgsl", GABOR_WGSL, layout::<GaborParams>()),
        ("gelu.wgsl", kernels::GELU, layout::<GeluParams>()),
        (
            "global_pool.wgsl",
            kernels::GLOBAL_POOL,
            layout::<GlobalPoolParams>(),
        ),
        (
            "layer_norm.wgsl",
            kernels::LAYER_NORM,
            layout::<LayerNormParams>(),
        ),
        (
            "likelihood.wgsl",
            LIKELIHOOD_WGSL,
            layout::<LikelihoodParams>(),
        ),
        (
            "max_pool2d.wgsl",
            kernels::MAX_POOL2D,
            layout::<MaxPool2dParams>(),
        ),
        ("resize.wgsl", kernels::RESIZE, layout::<ResizeParams>()),
        (
            "sinkhorn.wgsl",
            kernels::SINKHORN,
            layout::<SinkhornParams>(),
        ),
        ("slice.wgsl", kernels::SLICE, layout::<SliceParams>()),
        ("softmax.wgsl", kernels::SOFTMAX, layout::<SoftmaxParams>()),
        (
            "zero_pad2d.wgsl",
            kernels::ZERO_PAD2D,
            layout::<ZeroPad2dParams>(),
        ),
    ]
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

/// The uniform block of `module`, as a [`Layout`]; an error unless there is
/// exactly one and it is a struct.
fn wgsl_uniform(module: &naga::Module) -> Result<Layout, String> {
    let uniforms: Vec<_> = module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == naga::AddressSpace::Uniform)
        .collect();
    let [(_, global)] = uniforms[..] else {
        return Err(format!("{} uniform bindings, expected 1", uniforms.len()));
    };
    let ty = &module.types[global.ty];
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        return Err(format!("the uniform is not a struct: {:?}", ty.inner));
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
    let kernels = uniform_kernels();
    let mut failures = Vec::new();
    for (file, src, rust) in &kernels {
        failures.extend(uniform_mismatches(file, src, rust));
    }
    // Every shader with a uniform block is in the table above.
    for file in all_shaders() {
        let module = parse_and_validate(&file, &composed_source(&file)).expect("validated");
        let has_uniform = module
            .global_variables
            .iter()
            .any(|(_, g)| g.space == naga::AddressSpace::Uniform);
        if has_uniform && !kernels.iter().any(|(f, _, _)| *f == file) {
            failures.push(format!("{file}: uniform block without a Rust struct check"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    eprintln!("checked {} uniform blocks", kernels.len());
}

#[test]
fn a_drifted_uniform_is_reported() {
    let rust = layout::<ResizeParams>();
    assert!(uniform_mismatches("resize.wgsl", kernels::RESIZE, &rust).is_empty());
    // Two fields swapped: same size, different order.
    let swapped = kernels::RESIZE.replacen(
        "    scale_h: f32,   // ih / oh ((ih − 1)/(oh − 1) for mode 2)\n    scale_w: f32,",
        "    scale_w: f32,\n    scale_h: f32,",
        1,
    );
    assert_ne!(swapped, kernels::RESIZE);
    let found = uniform_mismatches("resize.wgsl", &swapped, &rust);
    assert!(found.len() == 1 && found[0].contains("fields"), "{found:?}");
    // An f32 where Rust has a u32 (an unused padding field, so the shader stays valid).
    let retyped = kernels::SOFTMAX.replacen("_pad: u32,", "_pad: f32,", 1);
    assert_ne!(retyped, kernels::SOFTMAX);
    let found = uniform_mismatches("softmax.wgsl", &retyped, &layout::<SoftmaxParams>());
    assert!(found.len() == 1 && found[0].contains("f32"), "{found:?}");
    // One more field: the WGSL struct grows to 36 bytes.
    let grown = kernels::RESIZE.replacen("    mode: u32,", "    mode: u32,\n    extra: u32,", 1);
    let found = uniform_mismatches("resize.wgsl", &grown, &rust);
    assert!(
        found
            .iter()
            .any(|m| m.contains("36 bytes in WGSL, 32 in Rust")),
        "{found:?}"
    );
    // The Rust struct of another kernel.
    let found = uniform_mismatches("resize.wgsl", kernels::RESIZE, &layout::<SliceParams>());
    assert!(found[0].contains("bound as Rust SliceParams"), "{found:?}");
}
