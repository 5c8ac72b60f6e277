//! The bad-input battery, run against the built binary: every case is a bad file or
//! flag given to a command, and each must end with a non-zero exit, no panic or abort, a
//! message naming the file or flag at fault — and no output left under its final name or as a
//! temporary file. Cases that must succeed (pycocotools-compatible input, negative numbers
//! reaching their flag's own check) and the determinism and resume checks follow the table.

use fusionseg::align::calibration::{Calibration, CameraParams};
use fusionseg::nn::models::{ModelConfig, ModelKind};
use fusionseg::nn::weights::{self, Precision};
use fusionseg::Tensor;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

/// A scratch folder unique to this process and `name`.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusionseg-battery-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets")
}

fn run(args: Vec<String>) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fusionseg"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// One bad input: the arguments, the strings the error must contain, and files that must not
/// exist afterwards.
struct Case {
    args: Vec<String>,
    want: Vec<String>,
    absent: Vec<PathBuf>,
}

/// One argument as a string (words and paths alike).
fn arg(a: &dyn AsRef<std::ffi::OsStr>) -> String {
    a.as_ref().to_string_lossy().into_owned()
}

/// A command line from words and paths.
macro_rules! args {
    ($($a:expr),* $(,)?) => { vec![$(arg(&$a)),*] };
}

/// `track` on `backend` from precomputed confidence `maps`.
fn track_args(
    backend: &str,
    cam: &Path,
    ins: &Path,
    poses: &Path,
    maps: &Path,
    out: &Path,
) -> Vec<String> {
    args![
        "track",
        "--backend",
        backend,
        "--camera",
        cam,
        "--instrument",
        ins,
        "--poses",
        poses,
        "--confidence",
        maps,
        "--out",
        out
    ]
}

/// `detect` on `backend` over `pairs` with the usual test settings (50 correspondences suffice).
fn detect_args(
    backend: &str,
    pairs: &Path,
    calib: &Path,
    weights: &Path,
    out: &Path,
) -> Vec<String> {
    args![
        "detect",
        "--backend",
        backend,
        "--pairs",
        pairs,
        "--calib",
        calib,
        "--weights",
        weights,
        "--min-correspondences",
        "50",
        "--out",
        out
    ]
}

/// `base` followed by `extra`; a `--backend` in `extra` replaces the one in `base`.
fn with_extra(mut base: Vec<String>, extra: &[&str]) -> Vec<String> {
    if extra.contains(&"--backend") {
        if let Some(i) = base.iter().position(|a| a == "--backend") {
            base.drain(i..i + 2);
        }
    }
    base.extend(extra.iter().map(|s| s.to_string()));
    base
}

/// A case: the arguments and the strings its error message must contain.
fn case(args: Vec<String>, want: &[&str]) -> Case {
    Case {
        args,
        want: want.iter().map(|s| s.to_string()).collect(),
        absent: Vec::new(),
    }
}

impl Case {
    fn absent(mut self, p: &Path) -> Self {
        self.absent.push(p.to_path_buf());
        self
    }
}

/// Temporary siblings (`.NAME.PID.partial.EXT`) anywhere under `dir`.
fn partials(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().contains(".partial.") {
                out.push(p);
            }
        }
    }
    out
}

/// Runs every case; fails listing each case that exited 0, panicked, aborted, gave a message
/// without the wanted strings or left a file behind.
fn check_all(dir: &Path, cases: Vec<Case>) -> usize {
    let mut failures = Vec::new();
    let n = cases.len();
    for c in cases {
        let out = run(c.args.clone());
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        let line = c.args.join(" ");
        let code = out.status.code();
        if out.status.success() {
            failures.push(format!("{line}\n    exited 0; stderr: {err}"));
        } else if code.is_none() || code == Some(101) || err.contains("panicked") {
            failures.push(format!("{line}\n    crashed ({code:?}): {err}"));
        } else if let Some(w) = c.want.iter().find(|w| !err.contains(w.as_str())) {
            failures.push(format!("{line}\n    message lacks {w:?}: {err}"));
        } else if let Some(p) = c.absent.iter().find(|p| p.exists()) {
            failures.push(format!("{line}\n    left {}", p.display()));
        }
    }
    let left = partials(dir);
    assert!(left.is_empty(), "temporary files left: {left:?}");
    assert!(
        failures.is_empty(),
        "{} of {n} cases failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    n
}

/// A `.npy` file with a hand-written header dict and `body` bytes of data.
fn npy(path: &Path, dict: &str, body: usize) {
    let mut header = dict.to_string();
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend(std::iter::repeat_n(0u8, body));
    std::fs::write(path, bytes).unwrap();
}

fn f4(shape: &str) -> String {
    format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}")
}

/// Tiny weights of `kind` (every width `w`), with model and widths metadata.
fn tiny_weights(path: &Path, kind: ModelKind, w: usize) {
    let widths = vec![w; kind.default_widths().len()];
    let graph = kind
        .build(&ModelConfig {
            widths: Some(widths.clone()),
            seed: 1,
        })
        .unwrap();
    let meta = weights::model_metadata(kind.name(), &widths);
    weights::save(&graph, path, &meta, Precision::F32).unwrap();
}

fn camera_params(width: u32, height: u32, fx: f64) -> CameraParams {
    CameraParams {
        width,
        height,
        fx,
        fy: fx.abs(),
        cx: width as f64 / 2.0 - 0.5,
        cy: height as f64 / 2.0 - 0.5,
        yaw_deg: 0.0,
        pitch_deg: 0.0,
        roll_deg: 0.0,
        dist: None,
    }
}

fn write_calib(path: &Path, thermal: CameraParams, rgb: CameraParams) {
    let c = Calibration { thermal, rgb };
    std::fs::write(path, serde_json::to_string_pretty(&c).unwrap()).unwrap();
}

fn gray_png(path: &Path, w: u32, h: u32) {
    let img = image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 7 + y * 13) % 256) as u8]));
    img.save(path).unwrap();
}

fn rgb_png(path: &Path, w: u32, h: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 5 % 256) as u8,
            (y * 9 % 256) as u8,
            ((x + y) % 256) as u8,
        ])
    });
    img.save(path).unwrap();
}

/// Writes `text` to `dir/name` and returns the path.
fn file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `.npy` files that are broken in every way the reader must catch, by name.
fn bad_npys(d: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    let mut add = |name: &str, make: &dyn Fn(&Path)| {
        let p = d.join(name);
        make(&p);
        v.push(p);
    };
    add("overflow64.npy", &|p| {
        npy(p, &f4("(1, 1, 4294967296, 4294967296)"), 64)
    });
    add("overflow32.npy", &|p| {
        npy(p, &f4("(1, 1, 2147483648, 2147483648)"), 64)
    });
    add("huge.npy", &|p| npy(p, &f4("(65536, 65536)"), 64));
    add("truncated.npy", &|p| npy(p, &f4("(1, 1, 8, 8)"), 100));
    add("int.npy", &|p| {
        npy(
            p,
            "{'descr': '<i4', 'fortran_order': False, 'shape': (8, 8), }",
            256,
        )
    });
    add("fortran.npy", &|p| {
        npy(
            p,
            "{'descr': '<f4', 'fortran_order': True, 'shape': (8, 8), }",
            256,
        )
    });
    add("rank5.npy", &|p| npy(p, &f4("(1, 1, 1, 8, 8)"), 256));
    add("baddim.npy", &|p| npy(p, &f4("(8, -8)"), 256));
    add("noshape.npy", &|p| {
        npy(p, "{'descr': '<f4', 'fortran_order': False, }", 256)
    });
    add("magic.npy", &|p| {
        std::fs::write(p, b"PNG not a numpy file").unwrap()
    });
    add("empty.npy", &|p| std::fs::write(p, b"").unwrap());
    add("header.npy", &|p| {
        std::fs::write(p, b"\x93NUMPY\x01\x00\xff\x00{'descr'").unwrap()
    });
    v
}

fn name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

#[test]
fn npy_inputs_are_refused_with_the_file_named() {
    let d = scratch("npy");
    let w = d.join("unet-s.safetensors");
    tiny_weights(&w, ModelKind::UNetS, 4);
    let (out, json) = (d.join("out.npy"), d.join("boxes.json"));
    let mut cases = Vec::new();
    for bad in bad_npys(&d) {
        let n = name(&bad);
        cases.push(
            case(
                args![
                    "infer",
                    "--model",
                    "unet-s",
                    "--backend",
                    "cpu",
                    "--weights",
                    w,
                    "--input",
                    bad,
                    "--out",
                    out
                ],
                &[&n],
            )
            .absent(&out),
        );
        cases.push(case(args!["boxes", "--conf", bad, "--out", json], &[&n]).absent(&json));
    }
    assert_eq!(check_all(&d, cases), 24);
    let _ = std::fs::remove_dir_all(&d);
}

/// The weight and input files of the `infer` cases, written under one scratch folder.
struct InferFiles {
    /// UNet-S weights (width 4).
    good: PathBuf,
    /// ToolNet-C weights (width 4).
    toolnet: PathBuf,
    /// Not a safetensors file.
    garbage: PathBuf,
    /// The first half of `good`.
    truncated: PathBuf,
    /// UNet-S weights whose metadata claims widths of 200000.
    wide: PathBuf,
    /// A 1×1×16×16 input.
    x: PathBuf,
    /// `x` with a NaN.
    nan: PathBuf,
    /// `x` with an infinity.
    inf: PathBuf,
    /// A three-channel input for the one-channel UNet-S.
    three: PathBuf,
    /// Where `infer` would write.
    out: PathBuf,
}

/// Writes the [`InferFiles`] under `d`.
fn infer_files(d: &Path) -> InferFiles {
    let good = d.join("unet-s.safetensors");
    tiny_weights(&good, ModelKind::UNetS, 4);
    let toolnet = d.join("toolnet.safetensors");
    tiny_weights(&toolnet, ModelKind::ToolNetC, 4);
    let garbage = file(d, "garbage.safetensors", "this is not a safetensors file");
    let bytes = std::fs::read(&good).unwrap();
    let truncated = d.join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    // Metadata claiming absurd widths over small tensors: refused before anything is allocated.
    let wide = d.join("wide.safetensors");
    let graph = ModelKind::UNetS
        .build(&ModelConfig {
            widths: Some(vec![4; 5]),
            seed: 1,
        })
        .unwrap();
    let meta = weights::model_metadata("unet-s", &[200_000; 5]);
    weights::save(&graph, &wide, &meta, Precision::F32).unwrap();
    let x = d.join("x.npy");
    Tensor::random([1, 1, 16, 16], 1, 0.0, 1.0)
        .write_npy(&x)
        .unwrap();
    let nan = d.join("nan.npy");
    let mut t = Tensor::random([1, 1, 16, 16], 1, 0.0, 1.0);
    t.data_mut()[17] = f32::NAN;
    t.write_npy(&nan).unwrap();
    let inf = d.join("inf.npy");
    t.data_mut()[17] = f32::INFINITY;
    t.write_npy(&inf).unwrap();
    let three = d.join("three.npy");
    Tensor::zeros([1, 3, 16, 16]).write_npy(&three).unwrap();
    InferFiles {
        good,
        toolnet,
        garbage,
        truncated,
        wide,
        x,
        nan,
        inf,
        three,
        out: d.join("y.npy"),
    }
}

/// An `infer --backend <backend>` case: `extra` flags, the strings its error must contain, and
/// no output left behind.
fn infer_case(
    f: &InferFiles,
    backend: &str,
    (weights, model, input): (&Path, &str, &Path),
    extra: &[&str],
    out: &Path,
    want: &[&str],
) -> Case {
    let a = args![
        "infer",
        "--backend",
        backend,
        "--model",
        model,
        "--weights",
        weights,
        "--input",
        input,
        "--out",
        out
    ];
    case(with_extra(a, extra), want).absent(&f.out)
}

/// The `infer` cases whose weights or input, as given to the backend, are bad (the other
/// architecture's or truncated weights, absurd widths, non-finite values, the wrong channels).
fn backend_infer_cases(f: &InferFiles, backend: &str) -> Vec<Case> {
    let c = |w: &Path, model: &str, x: &Path, want: &[&str]| {
        infer_case(f, backend, (w, model, x), &[], &f.out, want)
    };
    vec![
        c(&f.garbage, "unet-s", &f.x, &["garbage.safetensors"]),
        c(&f.truncated, "unet-s", &f.x, &["truncated.safetensors"]),
        c(
            &f.toolnet,
            "unet-s",
            &f.x,
            &["toolnet.safetensors", "toolnet-c"],
        ),
        c(&f.wide, "unet-s", &f.x, &["wide.safetensors", "4096"]),
        c(&f.good, "unet-s", &f.nan, &["nan.npy", "non-finite"]),
        c(&f.good, "unet-s", &f.inf, &["inf.npy", "non-finite"]),
        c(&f.good, "unet-s", &f.three, &["[1, 3, 16, 16]"]),
        c(&f.good, "wnet-s", &f.x, &["unet-s", "wnet-s"]),
    ]
}

#[test]
fn weights_and_infer_refuse_bad_files_and_flags() {
    let d = scratch("weights");
    let f = infer_files(&d);
    let (good, toolnet, x, out) = (&f.good, &f.toolnet, &f.x, &f.out);
    let corrupt = file(&d, "corrupt.png", "not a png");
    let out_dir = d.join("outdir.npy");
    std::fs::create_dir(&out_dir).unwrap();
    let missing = d.join("missing.npy");
    let infer = |w: &Path, model: &str, x: &Path, extra: &[&str], o: &Path, want: &[&str]| {
        infer_case(&f, "cpu", (w, model, x), extra, o, want)
    };
    let init = |model: &str, extra: &[&str], o: &Path, want: &[&str]| {
        let mut a = args!["weights", "init", "--model", model, "--out", o];
        a.extend(extra.iter().map(|s| s.to_string()));
        case(a, want).absent(out)
    };
    let mut cases = backend_infer_cases(&f, "cpu");
    cases.extend([
        infer(&missing, "unet-s", x, &[], out, &["missing.npy"]),
        infer(good, "unet-x", x, &[], out, &["unet-x"]),
        infer(good, "unet-s", &missing, &[], out, &["missing.npy"]),
        infer(good, "unet-s", &corrupt, &[], out, &["corrupt.png"]),
        infer(good, "unet-s", x, &["--thermal", "t.png"], out, &["t.png"]),
        infer(
            good,
            "unet-s",
            x,
            &[],
            &out_dir,
            &["outdir.npy", "directory"],
        ),
        infer(good, "unet-s", x, &["--backend", "tpu"], out, &["tpu"]),
        infer(toolnet, "toolnet-c", x, &["--logits"], out, &["--logits"]),
        init(
            "toolnet-c",
            &["--widths", "200000,8,8,8"],
            out,
            &["--widths", "4096"],
        ),
        init("toolnet-c", &["--widths", "8,8,8"], out, &["--widths"]),
        init("toolnet-c", &["--widths", "8,0,8,8"], out, &["--widths"]),
        init("toolnet-c", &["--widths", "8,x,8,8"], out, &["--widths"]),
        init("resnet", &[], out, &["resnet"]),
        init(
            "toolnet-c",
            &["--widths", "4,4,4,4"],
            &out_dir,
            &["outdir.npy", "directory"],
        ),
        init("toolnet-c", &["--seed", "-3"], out, &["--seed"]),
    ]);
    assert_eq!(check_all(&d, cases), 23);
    let _ = std::fs::remove_dir_all(&d);
}

/// Two-frame confidence-map folders under `d`: 160×120 maps of 0.5 (half the 320×240 test
/// camera), the same with a NaN, and 16×12 maps.
fn confidence_dirs(d: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let dirs = ["conf", "nan_maps", "small_maps"].map(|n| d.join(n));
    for dir in &dirs {
        std::fs::create_dir_all(dir).unwrap();
    }
    let [conf, nan_maps, small_maps] = dirs;
    for f in 0..2 {
        Tensor::full([1, 1, 120, 160], 0.5)
            .write_npy(conf.join(format!("frame_{f:06}.npy")))
            .unwrap();
        let mut t = Tensor::full([1, 1, 120, 160], 0.5);
        t.data_mut()[5] = f32::NAN;
        t.write_npy(nan_maps.join(format!("frame_{f:06}.npy")))
            .unwrap();
        Tensor::full([1, 1, 12, 16], 0.5)
            .write_npy(small_maps.join(format!("frame_{f:06}.npy")))
            .unwrap();
    }
    (conf, nan_maps, small_maps)
}

#[test]
fn track_refuses_bad_flags_cameras_poses_and_maps() {
    let d = scratch("track");
    let cam = assets().join("camera/endoscope_320x240.json");
    let ins = assets().join("instrument/debrider_4mm.json");
    let cam_text = std::fs::read_to_string(&cam).unwrap();
    let huge_cam = file(
        &d,
        "huge_cam.json",
        &cam_text
            .replace("\"width\": 320", "\"width\": 1000000")
            .replace("\"height\": 240", "\"height\": 1000000"),
    );
    let neg_cam = file(
        &d,
        "neg_cam.json",
        &cam_text.replace("\"fx\": 280.0", "\"fx\": -280.0"),
    );
    let bad_json = file(&d, "bad_cam.json", "{\"width\": 320,");
    let row = "0,40,0,0,1,0,0,0";
    let header = fusionseg::geometry::poses_file::CAM_HEADER;
    let poses = file(
        &d,
        "poses.csv",
        &format!("{header}\n{row}\n1,40,0,0,1,0,0,0\n"),
    );
    let gap = file(
        &d,
        "poses_gap.csv",
        &format!("{header}\n{row}\n1000000000000000000,40,0,0,1,0,0,0\n"),
    );
    let nan = file(
        &d,
        "poses_nan.csv",
        &format!("{header}\n0,NaN,0,0,1,0,0,0\n"),
    );
    let twice = file(&d, "poses_twice.csv", &format!("{header}\n{row}\n{row}\n"));
    let empty = file(&d, "poses_empty.csv", &format!("{header}\n"));
    let short = file(&d, "poses_short.csv", &format!("{header}\n0,1,2\n"));
    let (conf, nan_maps, small_maps) = confidence_dirs(&d);
    let empty_dir = d.join("empty");
    std::fs::create_dir_all(&empty_dir).unwrap();
    let w = d.join("toolnet.safetensors");
    tiny_weights(&w, ModelKind::ToolNetC, 4);
    let out = d.join("out");
    let results = out.join("results.json");
    let track = |cam: &Path, poses: &Path, maps: &Path, extra: &[&str], want: &[&str]| {
        let a = track_args("cpu", cam, &ins, poses, maps, &out);
        case(with_extra(a, extra), want).absent(&results)
    };
    let flags = |extra: &[&str], want: &[&str]| track(&cam, &poses, &conf, extra, want);
    let mut cases = vec![
        flags(&["--particles", "20000000"], &["--particles", "100000"]),
        flags(&["--particles", "0"], &["--particles"]),
        flags(&["--kernel", "0"], &["--kernel"]),
        flags(&["--kernel", "4"], &["--kernel"]),
        flags(&["--covariance", "-1"], &["covariance"]),
        flags(&["--covariance", "NaN"], &["covariance"]),
        flags(&["--discount", "2"], &["discount"]),
        flags(&["--discount", "-0.5"], &["discount"]),
        flags(&["--persistence", "0"], &["persistence"]),
        flags(&["--persistence", "-1"], &["persistence"]),
        flags(&["--threshold", "NaN"], &["threshold"]),
        flags(&["--mode", "bogus"], &["bogus"]),
        flags(&["--shard", "1/2"], &["--shard"]),
        flags(&["--backend", "tpu"], &["tpu"]),
        flags(&["--particles", "many"], &["--particles"]),
        track(
            &huge_cam,
            &poses,
            &conf,
            &[],
            &["huge_cam.json", "1000000×1000000"],
        ),
        track(&neg_cam, &poses, &conf, &[], &["neg_cam.json", "fx"]),
        track(&bad_json, &poses, &conf, &[], &["bad_cam.json"]),
        track(&d.join("nocam.json"), &poses, &conf, &[], &["nocam.json"]),
        track(
            &cam,
            &gap,
            &conf,
            &[],
            &["poses_gap.csv", "missing", "999999999999999999"],
        ),
        track(&cam, &nan, &conf, &[], &["poses_nan.csv", "frame 0"]),
        track(&cam, &twice, &conf, &[], &["poses_twice.csv", "twice"]),
        track(&cam, &empty, &conf, &[], &["poses_empty.csv"]),
        track(&cam, &short, &conf, &[], &["poses_short.csv", "line 2"]),
        track(&cam, &d.join("nope.csv"), &conf, &[], &["nope.csv"]),
        track(
            &cam,
            &poses,
            &empty_dir,
            &[],
            &["empty", "no confidence maps"],
        ),
        track(&cam, &poses, &d.join("nodir"), &[], &["nodir"]),
        track(&cam, &poses, &nan_maps, &[], &["nan_maps", "non-finite"]),
        track(&cam, &poses, &small_maps, &[], &["frame 0", "16"]),
    ];
    let with_weights = |extra: Vec<String>, want: &[&str]| {
        let mut a = args![
            "track",
            "--backend",
            "cpu",
            "--camera",
            cam,
            "--instrument",
            ins,
            "--poses",
            poses,
            "--weights",
            w,
            "--out",
            out
        ];
        a.extend(extra);
        case(a, want).absent(&results)
    };
    cases.push(with_weights(
        args!["--frames", empty_dir],
        &["empty", "no images"],
    ));
    cases.push(with_weights(vec![], &["--frames"]));
    cases.push(with_weights(
        args!["--frames", empty_dir, "--kernel", "2"],
        &["--kernel"],
    ));
    cases.push(case(
        args![
            "track",
            "--camera",
            cam,
            "--instrument",
            ins,
            "--poses",
            poses,
            "--out",
            out
        ],
        &["--weights", "--confidence"],
    ));
    cases.push(case(
        args![
            "track",
            "--backend",
            "cpu",
            "--sequences",
            empty_dir,
            "--out",
            out
        ],
        &["empty", "pose file"],
    ));
    cases.push(case(
        args![
            "track",
            "--backend",
            "cpu",
            "--sequences",
            empty_dir,
            "--shard",
            "2/2",
            "--out",
            out
        ],
        &["--shard"],
    ));
    check_all(&d, cases);
    let _ = std::fs::remove_dir_all(&d);
}

/// A pairs folder `trip_000/0000_{rgb,thermal}.png` of `w×h` images.
/// The cases above whose weights, inputs or confidence maps reach the backend, run with
/// `--backend gpu`: `infer` with bad weights or inputs, `track` with bad maps (scored by the GPU
/// likelihood), `detect` with another model's weights. Skipped without an adapter unless
/// `FUSIONSEG_REQUIRE_GPU` is set.
#[test]
fn gpu_backend_refuses_bad_weights_inputs_and_maps() {
    if common::gpu_context(module_path!()).is_none() {
        return;
    }
    let d = scratch("gpu");
    let f = infer_files(&d);
    let mut cases = backend_infer_cases(&f, "gpu");

    let cam = assets().join("camera/endoscope_320x240.json");
    let ins = assets().join("instrument/debrider_4mm.json");
    let header = fusionseg::geometry::poses_file::CAM_HEADER;
    let poses = file(
        &d,
        "poses.csv",
        &format!("{header}\n0,40,0,0,1,0,0,0\n1,40,0,0,1,0,0,0\n"),
    );
    let (_, nan_maps, small_maps) = confidence_dirs(&d);
    let track_out = d.join("track");
    for (maps, want) in [
        (&nan_maps, &["nan_maps", "non-finite"][..]),
        (&small_maps, &["frame 0", "16"][..]),
    ] {
        let a = track_args("gpu", &cam, &ins, &poses, maps, &track_out);
        cases.push(case(a, want).absent(&track_out.join("results.json")));
    }

    let pairs = pairs_dir(&d, 32, 24);
    let calib = d.join("calib.json");
    let params = camera_params(32, 24, 40.0);
    write_calib(&calib, params.clone(), params);
    for (k, (w, extra, want)) in [
        (
            &f.toolnet,
            &[][..],
            &["toolnet.safetensors", "toolnet-c"][..],
        ),
        (
            &f.good,
            &["--model", "wnet-s"][..],
            &["unet-s", "wnet-s"][..],
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let out = d.join(format!("detect{k}"));
        let a = detect_args("gpu", &pairs, &calib, w, &out);
        cases.push(case(with_extra(a, extra), want).absent(&out.join("detections.json")));
    }
    assert_eq!(check_all(&d, cases), 12);
    let _ = std::fs::remove_dir_all(&d);
}

fn pairs_dir(d: &Path, w: u32, h: u32) -> PathBuf {
    let pairs = d.join("pairs");
    let trip = pairs.join("trip_000");
    std::fs::create_dir_all(&trip).unwrap();
    rgb_png(&trip.join("0000_rgb.png"), w, h);
    gray_png(&trip.join("0000_thermal.png"), w, h);
    pairs
}

#[test]
fn detect_refuses_bad_pairs_calibrations_weights_and_flags() {
    let d = scratch("detect");
    let pairs = pairs_dir(&d, 32, 24);
    let calib = d.join("calib.json");
    write_calib(
        &calib,
        camera_params(32, 24, 40.0),
        camera_params(32, 24, 40.0),
    );
    let neg = d.join("neg_calib.json");
    write_calib(
        &neg,
        camera_params(32, 24, 40.0),
        camera_params(32, 24, -40.0),
    );
    let huge = d.join("huge_calib.json");
    write_calib(
        &huge,
        camera_params(1_000_000, 1_000_000, 40.0),
        camera_params(32, 24, 40.0),
    );
    let other = d.join("other_calib.json");
    write_calib(
        &other,
        camera_params(64, 48, 40.0),
        camera_params(64, 48, 40.0),
    );
    let nan_calib = file(
        &d,
        "nan_calib.json",
        &std::fs::read_to_string(&calib)
            .unwrap()
            .replacen("40.0", "NaN", 1),
    );
    let broken_calib = file(&d, "broken_calib.json", "{\"thermal\": {");
    let w = d.join("unet-s.safetensors");
    tiny_weights(&w, ModelKind::UNetS, 4);
    let toolnet = d.join("toolnet.safetensors");
    tiny_weights(&toolnet, ModelKind::ToolNetC, 4);
    let trip = pairs.join("trip_000");
    let (rgb, thermal) = (trip.join("0000_rgb.png"), trip.join("0000_thermal.png"));
    let empty_manifest = file(&d, "empty.txt", "# nothing here\n\n");
    let missing_line = file(&d, "missing.txt", "t,nope_rgb.png,nope_thermal.png\n");
    let malformed = file(&d, "malformed.txt", "t,only_two_fields.png\n");
    let escaping = file(
        &d,
        "escaping.txt",
        &format!("../up,{},{}\n", rgb.display(), thermal.display()),
    );
    let twice = file(
        &d,
        "twice.txt",
        &format!("t,{0},{1}\nt,{0},{1}\n", rgb.display(), thermal.display()),
    );
    let swapped = file(
        &d,
        "swapped.txt",
        &format!("t,{},{}\n", thermal.display(), rgb.display()),
    );
    let unpaired = d.join("unpaired");
    std::fs::create_dir_all(&unpaired).unwrap();
    rgb_png(&unpaired.join("0000_rgb.png"), 32, 24);
    let empty_dir = d.join("empty_dir");
    std::fs::create_dir_all(&empty_dir).unwrap();
    let out_file = file(&d, "out_file", "x");
    // Each case writes into a folder of its own.
    let runs = std::cell::Cell::new(0);
    let detect = |pairs: &Path, calib: &Path, w: &Path, extra: &[&str], want: &[&str]| {
        runs.set(runs.get() + 1);
        let out = d.join(format!("out{}", runs.get()));
        let a = detect_args("cpu", pairs, calib, w, &out);
        case(with_extra(a, extra), want).absent(&out.join("detections.json"))
    };
    let cases = vec![
        detect(&rgb, &calib, &w, &[], &["0000_rgb.png", "--pairs"]),
        detect(&empty_manifest, &calib, &w, &[], &["empty.txt", "no pair"]),
        detect(
            &missing_line,
            &calib,
            &w,
            &[],
            &["missing.txt", "nope_rgb.png"],
        ),
        detect(&malformed, &calib, &w, &[], &["malformed.txt", "line 1"]),
        detect(&escaping, &calib, &w, &[], &["escaping.txt", "../up"]),
        detect(&twice, &calib, &w, &[], &["twice.txt", "0000"]),
        detect(&swapped, &calib, &w, &[], &["channels"]),
        detect(
            &unpaired,
            &calib,
            &w,
            &[],
            &["unpaired", "0000_thermal.png"],
        ),
        detect(&empty_dir, &calib, &w, &[], &["empty_dir"]),
        detect(&d.join("nowhere"), &calib, &w, &[], &["nowhere"]),
        detect(&pairs, &neg, &w, &[], &["neg_calib.json", "rgb", "> 0"]),
        detect(
            &pairs,
            &huge,
            &w,
            &[],
            &["huge_calib.json", "1000000×1000000"],
        ),
        detect(
            &pairs,
            &nan_calib,
            &w,
            &[],
            &["nan_calib.json", "non-finite"],
        ),
        detect(&pairs, &broken_calib, &w, &[], &["broken_calib.json"]),
        detect(&pairs, &d.join("nocalib.json"), &w, &[], &["nocalib.json"]),
        detect(
            &pairs,
            &other,
            &w,
            &[],
            &["0000_rgb.png", "calibration", "64×48"],
        ),
        detect(
            &pairs,
            &calib,
            &toolnet,
            &[],
            &["toolnet.safetensors", "toolnet-c"],
        ),
        detect(
            &pairs,
            &calib,
            &d.join("now.safetensors"),
            &[],
            &["now.safetensors"],
        ),
        detect(
            &pairs,
            &calib,
            &w,
            &["--model", "wnet-s"],
            &["unet-s", "wnet-s"],
        ),
        detect(&pairs, &calib, &w, &["--threshold", "-1"], &["--threshold"]),
        detect(&pairs, &calib, &w, &["--threshold", "2"], &["--threshold"]),
        detect(&pairs, &calib, &w, &["--shard", "3/3"], &["--shard"]),
        detect(&pairs, &calib, &w, &["--shard", "x"], &["--shard"]),
        detect(&pairs, &calib, &w, &["--backend", "tpu"], &["tpu"]),
        detect(
            &pairs,
            &calib,
            &w,
            &["--min-pixels", "-2"],
            &["--min-pixels"],
        ),
        case(
            args![
                "detect",
                "--backend",
                "cpu",
                "--pairs",
                pairs,
                "--calib",
                calib,
                "--weights",
                w,
                "--out",
                out_file
            ],
            &["out_file"],
        ),
    ];
    check_all(&d, cases);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn detect_resume_refuses_other_settings_and_clears_stale_partials() {
    let d = scratch("resume");
    let pairs = pairs_dir(&d, 32, 24);
    let calib = d.join("calib.json");
    write_calib(
        &calib,
        camera_params(32, 24, 40.0),
        camera_params(32, 24, 40.0),
    );
    let (w, w2) = (d.join("a.safetensors"), d.join("b.safetensors"));
    tiny_weights(&w, ModelKind::UNetS, 4);
    tiny_weights(&w2, ModelKind::UNetS, 5);
    let out = d.join("out");
    let detect = |w: &Path, threshold: &str| {
        run(args![
            "detect",
            "--backend",
            "cpu",
            "--pairs",
            pairs,
            "--calib",
            calib,
            "--weights",
            w,
            "--min-correspondences",
            "50",
            "--threshold",
            threshold,
            "--out",
            out
        ])
    };
    let first = detect(&w, "0.5");
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(out.join("detect_config.json").exists());
    // A killed run's temporary file (its process is gone) is removed by the next run.
    let stale = out.join("trip_000/.0001_mask.png.4194305.partial.png");
    std::fs::write(&stale, b"").unwrap();
    let same = detect(&w, "0.5");
    assert!(
        same.status.success(),
        "{}",
        String::from_utf8_lossy(&same.stderr)
    );
    assert!(!stale.exists());
    for (weights, threshold, what) in [(&w, "0.3", "threshold"), (&w2, "0.5", "weights")] {
        let r = detect(weights, threshold);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success(), "{err}");
        assert!(
            err.contains("detect_config.json") && err.contains(what),
            "{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn warp_models_train_and_synth_refuse_bad_sizes_before_writing() {
    let d = scratch("warp");
    let img = d.join("img.png");
    gray_png(&img, 16, 12);
    let reference = d.join("ref.png");
    gray_png(&reference, 20, 10);
    let h = file(&d, "h.json", "[[1,0,0],[0,1,0],[0,0,1]]");
    let h_nan = file(&d, "h_nan.json", "[[1,0,0],[0,1,0],[0,0,null]]");
    let h_bad = file(&d, "h_bad.json", "[[1,0],[0,1]]");
    let h_singular = file(&d, "h_singular.json", "[[0,0,0],[0,0,0],[0,0,0]]");
    let corrupt = file(&d, "corrupt.png", "not a png");
    let out = d.join("w.png");
    let ov = d.join("ov.png");
    let out_dir = d.join("dir.png");
    std::fs::create_dir(&out_dir).unwrap();
    let warp = |image: &Path, h: &Path, extra: Vec<String>, want: &[&str]| {
        let mut a = args!["warp", "--image", image, "--homography", h, "--out", out];
        a.extend(extra);
        case(a, want).absent(&out).absent(&ov)
    };
    let tr = d.join("train");
    let mut cases = vec![
        warp(
            &img,
            &h,
            args!["--width", "1000000", "--height", "1000000"],
            &["--width/--height", "1000000×1000000"],
        ),
        warp(&img, &h, args!["--width", "0"], &["--width/--height"]),
        warp(&img, &h, args!["--width", "-4"], &["--width"]),
        warp(
            &img,
            &h,
            args!["--overlay", ov],
            &["--overlay", "--reference"],
        ),
        warp(
            &img,
            &h,
            args!["--overlay", ov, "--reference", reference, "--width", "16"],
            &["--overlay", "20x10"],
        ),
        warp(
            &img,
            &h,
            args!["--reference", d.join("noref.png")],
            &["noref.png"],
        ),
        warp(&d.join("noimg.png"), &h, vec![], &["noimg.png"]),
        warp(&corrupt, &h, vec![], &["corrupt.png"]),
        warp(&img, &d.join("noh.json"), vec![], &["noh.json"]),
        warp(&img, &h_nan, vec![], &["h_nan.json"]),
        warp(&img, &h_bad, vec![], &["h_bad.json"]),
        warp(&img, &h_singular, vec![], &["singular"]),
        case(
            args!["warp", "--image", img, "--homography", h, "--out", out_dir],
            &["--out", "dir.png"],
        ),
        case(
            args!["models", "--height", "100000000"],
            &["--width/--height", "100000000"],
        ),
        case(args!["models", "--width", "0"], &["--width/--height"]),
        case(args!["models", "--height", "-5"], &["--height"]),
        case(
            args!["train", "fcae", "--size", "0x0", "--out", tr],
            &["--size", "0×0"],
        ),
        case(
            args!["train", "fcae", "--size", "100000x100000", "--out", tr],
            &["--size", "100000×100000"],
        ),
        case(
            args!["train", "fcae", "--size", "big", "--out", tr],
            &["--size"],
        ),
        case(
            args!["train", "fcae", "--widths", "8,x", "--out", tr],
            &["--widths"],
        ),
        case(
            args!["train", "wnet", "--size", "1x0", "--out", tr],
            &["--size"],
        ),
        case(
            args!["train", "wnet", "--model", "toolnet-x", "--out", tr],
            &["toolnet-x"],
        ),
        case(
            args!["train", "wnet", "--model", "toolnet-h", "--out", tr],
            &["toolnet-h", "train toolnet-h"],
        ),
        case(
            args![
                "train",
                "segmentor",
                "--fcae",
                d.join("nofcae.safetensors"),
                "--out",
                tr
            ],
            &["nofcae.safetensors"],
        ),
        case(
            args!["train", "fcae", "--epochs", "-1", "--out", tr],
            &["--epochs"],
        ),
        case(
            args!["synth", "endoscope", "--frames", "0", "--out", d.join("s")],
            &["frames"],
        ),
        case(
            args!["synth", "endoscope", "--frames", "-3", "--out", d.join("s")],
            &["--frames"],
        ),
        case(
            args![
                "synth",
                "endoscope",
                "--pose-error",
                "-1",
                "--out",
                d.join("pe")
            ],
            &["--pose-error -1"],
        )
        .absent(&d.join("pe")),
        case(
            args![
                "demo",
                "--tracking-only",
                "--pose-error",
                "nan",
                "--out",
                d.join("pd")
            ],
            &["--pose-error NaN"],
        )
        .absent(&d.join("pd")),
        case(
            args![
                "synth",
                "endoscope",
                "--scene-variety",
                "-0.5",
                "--out",
                d.join("sv")
            ],
            &["--scene-variety -0.5"],
        )
        .absent(&d.join("sv")),
        case(
            args!["synth", "maritime", "--scale", "0", "--out", d.join("m")],
            &["scale"],
        ),
        case(
            args!["synth", "maritime", "--trips", "0", "--out", d.join("m")],
            &["trips"],
        ),
    ];
    cases.push(case(args!["bench", "ops", "--backend", "tpu"], &["tpu"]));
    cases.push(case(
        args!["bench", "models", "--case", "resnet", "--backend", "cpu"],
        &["--case 'resnet' matches no case"],
    ));
    cases.push(case(
        args!["bench", "models", "--case", "gbdt", "--profile", "3"],
        &["--case picks only the GBDT map"],
    ));
    check_all(&d, cases);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn eval_boxes_calibrate_and_align_refuse_bad_files() {
    let d = scratch("eval");
    let gt = file(
        &d,
        "gt.json",
        r#"{"images":[{"id":1,"width":10,"height":10}],
        "annotations":[{"id":1,"image_id":1,"category_id":1,"bbox":[1,1,4,4],"area":16,"iscrowd":0}],
        "categories":[{"id":1,"name":"boat"}]}"#,
    );
    let dt = file(
        &d,
        "dt.json",
        r#"[{"image_id":1,"category_id":1,"bbox":[1,1,4,4],"score":0.9}]"#,
    );
    let dt_bad = file(
        &d,
        "dt_bad.json",
        r#"[{"image_id":1,"category_id":1,"bbox":[1,1,4],"score":0.9}]"#,
    );
    let dt_unknown = file(
        &d,
        "dt_unknown.json",
        r#"[{"image_id":7,"category_id":1,"bbox":[1,1,4,4],"score":0.9}]"#,
    );
    let dt_nan = file(
        &d,
        "dt_nan.json",
        r#"[{"image_id":1,"category_id":1,"bbox":[1,1,4,4],"score":null}]"#,
    );
    let gt_bad = file(&d, "gt_bad.json", r#"{"images":[{"id":1}]}"#);
    let (pred, truth) = (d.join("pred"), d.join("truth"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&truth).unwrap();
    let mut t = Tensor::full([1, 1, 6, 8], 0.5);
    t.data_mut()[3] = f32::NAN;
    t.write_npy(pred.join("a.npy")).unwrap();
    gray_png(&truth.join("a.png"), 8, 6);
    let (pred_ok, truth_small) = (d.join("pred_ok"), d.join("truth_small"));
    std::fs::create_dir_all(&pred_ok).unwrap();
    std::fs::create_dir_all(&truth_small).unwrap();
    Tensor::full([1, 1, 6, 8], 0.5)
        .write_npy(pred_ok.join("a.npy"))
        .unwrap();
    gray_png(&truth_small.join("a.png"), 4, 3);
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let conf = d.join("conf.npy");
    Tensor::full([1, 1, 6, 8], 0.7).write_npy(&conf).unwrap();
    let conf3 = d.join("conf3.npy");
    Tensor::full([1, 3, 6, 8], 0.7).write_npy(&conf3).unwrap();
    let conf_nan = d.join("conf_nan.npy");
    t.write_npy(&conf_nan).unwrap();
    let boxes_out = d.join("boxes.json");
    let out_dir = d.join("dir.json");
    std::fs::create_dir(&out_dir).unwrap();
    let points_bad = file(&d, "points.json", "{\"points\": [");
    let img = d.join("img.png");
    gray_png(&img, 32, 24);
    let rgb = d.join("rgb.png");
    rgb_png(&rgb, 32, 24);
    let neg = d.join("neg_calib.json");
    write_calib(
        &neg,
        camera_params(32, 24, -40.0),
        camera_params(32, 24, 40.0),
    );
    let coco = |gt: &Path, dt: &Path, want: &[&str]| {
        case(args!["eval", "coco", "--gt", gt, "--dt", dt], want)
    };
    let seg = |p: &Path, g: &Path, extra: Vec<String>, want: &[&str]| {
        let mut a = args!["eval", "seg", "--pred", p, "--gt", g];
        a.extend(extra);
        case(a, want)
    };
    let boxes = |c: &Path, extra: Vec<String>, o: &Path, want: &[&str]| {
        let mut a = args!["boxes", "--conf", c, "--out", o];
        a.extend(extra);
        case(a, want).absent(&boxes_out)
    };
    let cases = vec![
        coco(&d.join("nogt.json"), &dt, &["nogt.json"]),
        coco(&gt, &d.join("nodt.json"), &["nodt.json"]),
        coco(&gt_bad, &dt, &["gt_bad.json"]),
        coco(&gt, &dt_bad, &["dt_bad.json"]),
        coco(&gt, &dt_unknown, &["dt_unknown.json", "7"]),
        coco(&gt, &dt_nan, &["dt_nan.json"]),
        coco(&dt, &dt, &["dt.json"]),
        seg(&pred, &truth, vec![], &["a.npy", "non-finite"]),
        seg(&pred_ok, &truth_small, vec![], &["a"]),
        seg(&empty, &truth, vec![], &["empty"]),
        seg(&d.join("nopred"), &truth, vec![], &["nopred"]),
        seg(&pred_ok, &d.join("notruth"), vec![], &["notruth"]),
        seg(
            &pred_ok,
            &truth,
            args!["--threshold", "-0.5"],
            &["--threshold"],
        ),
        seg(
            &pred_ok,
            &truth,
            args!["--threshold", "2"],
            &["--threshold"],
        ),
        seg(
            &pred_ok,
            &truth,
            args!["--protocol", "seed999"],
            &["seed999"],
        ),
        boxes(
            &conf,
            args!["--threshold", "-5"],
            &boxes_out,
            &["--threshold", "-5"],
        ),
        boxes(
            &conf,
            args!["--threshold", "2"],
            &boxes_out,
            &["--threshold"],
        ),
        boxes(&conf3, vec![], &boxes_out, &["conf3.npy", "channels"]),
        boxes(
            &conf_nan,
            vec![],
            &boxes_out,
            &["conf_nan.npy", "non-finite"],
        ),
        boxes(&d.join("noconf.npy"), vec![], &boxes_out, &["noconf.npy"]),
        boxes(&conf, vec![], &out_dir, &["dir.json", "directory"]),
        boxes(
            &img,
            args!["--min-pixels", "-1"],
            &boxes_out,
            &["--min-pixels"],
        ),
        case(
            args!["calibrate", "pnp", "--points", d.join("nopoints.json")],
            &["nopoints.json"],
        ),
        case(
            args!["calibrate", "pnp", "--points", points_bad],
            &["points.json"],
        ),
        case(
            args![
                "align",
                "pair",
                "--rgb",
                d.join("norgb.png"),
                "--thermal",
                img
            ],
            &["norgb.png"],
        ),
        case(
            args![
                "align",
                "pair",
                "--rgb",
                rgb,
                "--thermal",
                img,
                "--calib",
                neg
            ],
            &["neg_calib.json", "> 0"],
        ),
        case(
            args![
                "align",
                "pair",
                "--rgb",
                rgb,
                "--thermal",
                img,
                "--calib",
                d.join("no.json")
            ],
            &["no.json"],
        ),
        case(
            args!["align", "trip", "--dir", d.join("notrip")],
            &["notrip"],
        ),
        case(args!["align", "trip", "--dir", empty], &["empty"]),
    ];
    check_all(&d, cases);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn accepted_inputs_that_were_refused() {
    let d = scratch("accepted");
    // Ground truth without `images[].file_name`, as pycocotools accepts it.
    let gt = file(
        &d,
        "gt.json",
        r#"{"images":[{"id":1,"width":10,"height":10}],
        "annotations":[{"id":1,"image_id":1,"category_id":1,"bbox":[1,1,4,4],"area":16,"iscrowd":0}],
        "categories":[{"id":1,"name":"boat"}]}"#,
    );
    let dt = file(
        &d,
        "dt.json",
        r#"[{"image_id":1,"category_id":1,"bbox":[1,1,4,4],"score":0.9}]"#,
    );
    let r = run(args!["eval", "coco", "--gt", gt, "--dt", dt]);
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    // pycocotools' summary lines, character for character.
    assert!(
        text.contains(
            " Average Precision  (AP) @[ IoU=0.50:0.95 | area=   all | maxDets=100 ] = 1.000"
        ),
        "{text}"
    );
    assert!(
        text.contains(
            " Average Precision  (AP) @[ IoU=0.50      | area=   all | maxDets=100 ] = 1.000"
        ),
        "{text}"
    );
    assert!(
        text.contains(
            " Average Recall     (AR) @[ IoU=0.50:0.95 | area=   all | maxDets=  1 ] = 1.000"
        ),
        "{text}"
    );
    // No large ground truth: that size class shows "-", not -100.00.
    assert!(!text.contains("-100"), "{text}");
    let r = run(args!["eval", "coco", "--gt", gt, "--dt", dt, "--json"]);
    let json = String::from_utf8_lossy(&r.stdout);
    assert!(json.contains("\"fn\"") && !json.contains("fn_"), "{json}");
    // Identical weights give identical bytes (sorted safetensors metadata).
    let (a, b) = (d.join("a.safetensors"), d.join("b.safetensors"));
    for p in [&a, &b] {
        let r = run(args![
            "weights",
            "init",
            "--model",
            "unet-s",
            "--widths",
            "4,4,4,4,4",
            "--out",
            p
        ]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn merge_joins_shards_and_refuses_overlaps_gaps_and_mixed_settings() {
    let d = scratch("merge");
    let pairs = pairs_dir(&d, 32, 24);
    let trip = pairs.join("trip_000");
    for k in 1..3 {
        rgb_png(&trip.join(format!("000{k}_rgb.png")), 32, 24);
        gray_png(&trip.join(format!("000{k}_thermal.png")), 32, 24);
    }
    let calib = d.join("calib.json");
    write_calib(
        &calib,
        camera_params(32, 24, 40.0),
        camera_params(32, 24, 40.0),
    );
    let w = d.join("a.safetensors");
    tiny_weights(&w, ModelKind::UNetS, 4);
    let detect = |shard: &str, threshold: &str, out: &Path| {
        let r = run(args![
            "detect",
            "--backend",
            "cpu",
            "--pairs",
            pairs,
            "--calib",
            calib,
            "--weights",
            w,
            "--min-correspondences",
            "50",
            "--threshold",
            threshold,
            "--shard",
            shard,
            "--out",
            out
        ]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    };
    let (s0, s1, s1b) = (d.join("s0"), d.join("s1"), d.join("s1_other"));
    detect("0/2", "0.5", &s0);
    detect("1/2", "0.5", &s1);
    detect("1/2", "0.4", &s1b);
    let all = d.join("all");
    detect("0/1", "0.5", &all);
    let merged = d.join("merged");
    let r = run(args!["merge", s1, s0, "--out", merged]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let images: serde_json::Value =
        serde_json::from_slice(&std::fs::read(merged.join("images.json")).unwrap()).unwrap();
    let ids: Vec<u64> = images
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, vec![0, 1, 2]);
    // The merge of the shards is what one unsharded run gives.
    let read = |p: &Path| std::fs::read_to_string(p.join("detections.json")).unwrap();
    assert_eq!(read(&merged), read(&all));
    // A shard whose pair failed or is unfinished: its dets file is gone and images.json lacks it.
    let gap = d.join("s0_gap");
    std::fs::create_dir_all(&gap).unwrap();
    for f in ["shard.json", "detect_config.json", "detections.json"] {
        std::fs::copy(s0.join(f), gap.join(f)).unwrap();
    }
    let mut im: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(s0.join("images.json")).unwrap()).unwrap();
    im.retain(|v| v["id"] != 2);
    std::fs::write(gap.join("images.json"), serde_json::to_vec(&im).unwrap()).unwrap();
    let out = d.join("bad_merge");
    let dets = out.join("detections.json");
    let cases = vec![
        case(args!["merge", s0, "--out", out], &["1/2", "missing"]).absent(&dets),
        case(args!["merge", s0, s0, "--out", out], &["s0", "overlap"]).absent(&dets),
        case(
            args!["merge", s0, s1b, "--out", out],
            &["s1_other", "settings"],
        )
        .absent(&dets),
        case(args!["merge", s0, all, "--out", out], &["all", "0/1"]).absent(&dets),
        case(
            args!["merge", gap, s1, "--out", out],
            &["no results", "2 (shard 0/2)"],
        )
        .absent(&dets),
        case(
            args!["merge", s0, d.join("nowhere"), "--out", out],
            &["nowhere", "shard.json"],
        )
        .absent(&dets),
        case(
            args!["merge", pairs, "--out", out],
            &["pairs", "shard.json"],
        )
        .absent(&dets),
        case(args!["merge", "--out", out], &["SHARDS"]).absent(&dets),
    ];
    check_all(&d, cases);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn track_reads_8_and_16_bit_png_confidence_maps() {
    let d = scratch("pngmaps");
    let header = fusionseg::geometry::poses_file::CAM_HEADER;
    let poses = file(
        &d,
        "poses.csv",
        &format!("{header}\n0,0,0,45,1,0,0,0\n1,0,0,45,1,0,0,0\n"),
    );
    let maps = d.join("maps");
    std::fs::create_dir_all(&maps).unwrap();
    image::GrayImage::from_pixel(160, 120, image::Luma([128u8]))
        .save(maps.join("frame_000000.png"))
        .unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(160, 120, image::Luma([30000u16]))
        .save(maps.join("frame_000001.png"))
        .unwrap();
    let out = d.join("out");
    let r = run(args![
        "track",
        "--backend",
        "cpu",
        "--camera",
        assets().join("camera/endoscope_320x240.json"),
        "--instrument",
        assets().join("instrument/debrider_4mm.json"),
        "--poses",
        poses,
        "--confidence",
        maps,
        "--out",
        out
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(results["frames"].as_array().unwrap().len(), 2, "{results}");
    let _ = std::fs::remove_dir_all(&d);
}

#[cfg(unix)]
#[test]
fn non_utf8_file_names_are_reported_not_merged() {
    use std::os::unix::ffi::OsStrExt;
    let d = scratch("utf8");
    let pairs = d.join("pairs");
    std::fs::create_dir_all(&pairs).unwrap();
    // Two stems that the lossy conversion would both turn into "�".
    for stem in [&b"\xff"[..], &b"\xfe"[..]] {
        let name =
            |suffix: &[u8]| pairs.join(std::ffi::OsStr::from_bytes(&[stem, suffix].concat()));
        rgb_png(&name(b"_rgb.png"), 32, 24);
        gray_png(&name(b"_thermal.png"), 32, 24);
    }
    let calib = d.join("calib.json");
    write_calib(
        &calib,
        camera_params(32, 24, 40.0),
        camera_params(32, 24, 40.0),
    );
    let w = d.join("a.safetensors");
    tiny_weights(&w, ModelKind::UNetS, 4);
    let out = d.join("out");
    let n = check_all(
        &d,
        vec![case(
            args![
                "detect",
                "--backend",
                "cpu",
                "--pairs",
                pairs,
                "--calib",
                calib,
                "--weights",
                w,
                "--out",
                out
            ],
            &[
                "no complete RGB–thermal pair",
                "4 problem(s)",
                "not valid UTF-8",
            ],
        )
        .absent(&out.join("detections.json"))],
    );
    assert_eq!(n, 1);
    let _ = std::fs::remove_dir_all(&d);
}

/// A DCGAN weight file (both networks, untrained) for 40×32 frames and widths 3,4,5,6; with
/// `poison`, one generator weight is NaN.
fn dcgan_file(path: &Path, poison: bool) {
    use fusionseg::nn::models::dcgan::combine;
    use fusionseg::train::dcgan_job::{networks, DCGAN_MODEL, META_SIZE, META_Z_DIM};
    let widths = [3, 4, 5, 6];
    let (mut gen, disc) = networks(&widths, 5, (40, 32), 1).unwrap();
    if poison {
        set_first_weight(&mut gen, f32::NAN);
    }
    let mut meta = weights::model_metadata(DCGAN_MODEL, &widths);
    meta.insert(META_Z_DIM.into(), "5".into());
    meta.insert(META_SIZE.into(), "40x32".into());
    weights::save(&combine(&disc, &gen).unwrap(), path, &meta, Precision::F32).unwrap();
}

fn set_first_weight(g: &mut fusionseg::nn::graph::Graph, v: f32) {
    for n in &mut g.nodes {
        if let fusionseg::nn::graph::Op::ConvTranspose2d(c) = &mut n.op {
            c.weight.data_mut()[0] = v;
            return;
        }
    }
}

/// A DCGAN checkpoint of `cfg` (untrained networks of `widths`, 40×32 frames, one epoch row).
fn dcgan_checkpoint(
    path: &Path,
    widths: &[usize],
    cfg: &fusionseg::train::dcgan::DcganConfig,
    poison: bool,
) {
    use fusionseg::train::dcgan::{GanRow, GanState};
    use fusionseg::train::optim::Optimizer;
    let (mut gen, disc) =
        fusionseg::train::dcgan_job::networks(widths, cfg.z_dim, (40, 32), 1).unwrap();
    if poison {
        set_first_weight(&mut gen, f32::INFINITY);
    }
    let st = GanState {
        gen,
        disc,
        opt_g: Optimizer::new(cfg.optimizer),
        opt_d: Optimizer::new(cfg.optimizer),
        history: vec![GanRow {
            epoch: 1,
            lr: cfg.lr,
            d_loss: 1.0,
            g_loss: 1.0,
            d_real: 0.5,
            d_fake: 0.5,
            seconds: 1.0,
        }],
    };
    fusionseg::train::dcgan_job::save_checkpoint(path, &st, cfg).unwrap();
}

#[test]
fn dcgan_and_gbdt_files_refuse_truncation_other_models_and_non_finite_values() {
    let d = scratch("dcgan-gbdt");
    // DCGAN weight files, as `train segmentor --dcgan` reads them.
    let good = d.join("dcgan.safetensors");
    dcgan_file(&good, false);
    let bytes = std::fs::read(&good).unwrap();
    let truncated = d.join("dcgan-truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let nan = d.join("dcgan-nan.safetensors");
    dcgan_file(&nan, true);
    let toolnet = d.join("toolnet.safetensors");
    tiny_weights(&toolnet, ModelKind::ToolNetC, 4);
    let unet = d.join("unet.safetensors");
    tiny_weights(&unet, ModelKind::UNetS, 4);
    let seg_out = d.join("seg.safetensors");
    let segmentor = |w: &Path| {
        args![
            "train",
            "segmentor",
            "--dcgan",
            w,
            "--size",
            "40x32",
            "--epochs",
            "1",
            "--quiet",
            "--out",
            seg_out
        ]
    };
    // DCGAN checkpoints, as `train dcgan --resume` reads them (the same settings as the run).
    let cfg = fusionseg::train::dcgan::DcganConfig {
        epochs: 2,
        batch_size: 4,
        lr: 5e-4,
        z_dim: 5,
        optimizer: fusionseg::train::toolnet::adam(),
        augment: fusionseg::train::augment::AugmentConfig::flip_scale_rotate(),
        seed: 0,
    };
    let ckpt = d.join("dcgan.ckpt");
    dcgan_checkpoint(&ckpt, &[3, 4, 5, 6], &cfg, false);
    let ckpt_bytes = std::fs::read(&ckpt).unwrap();
    let ckpt_truncated = d.join("truncated.ckpt");
    std::fs::write(&ckpt_truncated, &ckpt_bytes[..ckpt_bytes.len() / 2]).unwrap();
    let ckpt_inf = d.join("inf.ckpt");
    dcgan_checkpoint(&ckpt_inf, &[3, 4, 5, 6], &cfg, true);
    let ckpt_widths = d.join("widths.ckpt");
    dcgan_checkpoint(&ckpt_widths, &[3, 4, 5, 7], &cfg, false);
    let gan_out = d.join("gan.safetensors");
    let resume = |c: &Path, extra: &[&str]| {
        with_extra(
            args![
                "train",
                "dcgan",
                "--frames",
                "4",
                "--size",
                "40x32",
                "--widths",
                "3,4,5,6",
                "--epochs",
                "2",
                "--batch",
                "4",
                "--z-dim",
                "5",
                "--quiet",
                "--checkpoint",
                c,
                "--resume",
                "--out",
                gan_out
            ],
            extra,
        )
    };
    // GBDT model files, as `gbdt infer`, `infer --model gbdt` and `track --weights` read them.
    let gbdt = std::fs::read_to_string(assets().join("models/gbdt.json")).unwrap();
    let gbdt_truncated = file(&d, "gbdt-truncated.json", &gbdt[..gbdt.len() / 2]);
    let gbdt_other = file(
        &d,
        "other.json",
        r#"{"format": "fusionseg-forest", "trees": []}"#,
    );
    let init = gbdt.find("\"init\":").expect("the model file has an init");
    let end = init + gbdt[init..].find([',', '}']).unwrap();
    let gbdt_inf = file(
        &d,
        "gbdt-inf.json",
        &format!("{}\"init\":1e999{}", &gbdt[..init], &gbdt[end..]),
    );
    let img = d.join("frame.png");
    rgb_png(&img, 40, 32);
    let map = d.join("map.npy");
    let gbdt_infer = |m: &Path| args!["gbdt", "infer", "--model", m, "--input", img, "--out", map];
    let infer = |m: &Path| {
        args![
            "infer",
            "--backend",
            "cpu",
            "--model",
            "gbdt",
            "--weights",
            m,
            "--input",
            img,
            "--out",
            map
        ]
    };
    let n = check_all(
        &d,
        vec![
            case(segmentor(&truncated), &["dcgan-truncated.safetensors"]).absent(&seg_out),
            case(segmentor(&nan), &["dcgan-nan.safetensors", "non-finite"]).absent(&seg_out),
            case(
                segmentor(&unet),
                &[
                    "unet.safetensors",
                    "neither an FCAE, a DCGAN nor a ToolNet-C",
                ],
            )
            .absent(&seg_out),
            case(resume(&ckpt_truncated, &[]), &["truncated.ckpt"]).absent(&gan_out),
            case(resume(&ckpt_inf, &[]), &["inf.ckpt", "non-finite"]).absent(&gan_out),
            case(resume(&ckpt_widths, &[]), &["widths.ckpt"]).absent(&gan_out),
            case(
                resume(&toolnet, &[]),
                &["toolnet.safetensors", "not a DCGAN checkpoint"],
            )
            .absent(&gan_out),
            case(
                resume(&ckpt, &["--lr", "1e-3"]),
                &["dcgan.ckpt", "different configuration"],
            )
            .absent(&gan_out),
            case(
                gbdt_infer(&gbdt_truncated),
                &["gbdt-truncated.json", "truncated"],
            )
            .absent(&map),
            case(
                gbdt_infer(&gbdt_other),
                &["other.json", "not a GBDT model file"],
            )
            .absent(&map),
            case(gbdt_infer(&gbdt_inf), &["gbdt-inf.json"]).absent(&map),
            case(
                gbdt_infer(&toolnet),
                &["toolnet.safetensors", "not a GBDT model file"],
            )
            .absent(&map),
            case(
                infer(&gbdt_truncated),
                &["gbdt-truncated.json", "truncated"],
            )
            .absent(&map),
            case(infer(&gbdt_inf), &["gbdt-inf.json"]).absent(&map),
        ],
    );
    assert_eq!(n, 14);
    let _ = std::fs::remove_dir_all(&d);
}

/// A misspelt `FUSIONSEG_CPU_ISA` stops a command before it starts, naming the variable and
/// the accepted values; a valid cap runs and `info` reports it.
#[test]
fn a_bad_cpu_isa_cap_is_refused_at_start_up() {
    let info = |isa: &str| {
        Command::new(env!("CARGO_BIN_EXE_fusionseg"))
            .arg("info")
            .env("FUSIONSEG_CPU_ISA", isa)
            .output()
            .expect("the binary runs")
    };
    let bad = info("sse9");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success(), "a bad cap must fail");
    assert!(
        err.contains("FUSIONSEG_CPU_ISA") && err.contains("\"sse9\"") && err.contains("avx2"),
        "{err}"
    );
    let good = info("baseline");
    let out = String::from_utf8_lossy(&good.stdout);
    assert!(
        good.status.success(),
        "{}",
        String::from_utf8_lossy(&good.stderr)
    );
    assert!(out.contains("CPU backend kernels: Baseline"), "{out}");
}
