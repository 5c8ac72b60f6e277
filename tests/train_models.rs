//! The real architectures train: a few steps of the FCAE, the ToolNet-C segmentor (extractor
//! frozen) and WNet-S / UNet-S4 on tiny inputs, each asserting that the loss falls.

use fusionseg::detect::rgbt_input::RgbtTensors;
use fusionseg::nn::graph::Op;
use fusionseg::nn::models::{ModelConfig, ModelKind};
use fusionseg::train::fcae::EXTRACTOR;
use fusionseg::train::fit::{fit, FitIo};
use fusionseg::train::toolnet;
use fusionseg::train::wnet::{self, AlignedPair};
use fusionseg::Tensor;

/// A bright disc (the "instrument") on a darker textured background.
fn frame(i: u64, h: usize, w: usize) -> (Tensor, Tensor) {
    let mut x = Tensor::random([1, 3, h, w], i, 20.0, 90.0);
    let mut m = Tensor::zeros([1, 1, h, w]);
    let (cy, cx, r) = (
        (h / 2) as f32 + (i % 5) as f32 - 2.0,
        (w / 3) as f32 + (i % 7) as f32,
        h as f32 / 4.0,
    );
    for y in 0..h {
        for xx in 0..w {
            if ((y as f32 - cy).powi(2) + (xx as f32 - cx).powi(2)).sqrt() < r {
                m.data_mut()[y * w + xx] = 1.0;
                for c in 0..3 {
                    x.data_mut()[(c * h + y) * w + xx] += 120.0 + 10.0 * c as f32;
                }
            }
        }
    }
    (x, m)
}

fn small_toolnet(seed: u64) -> fusionseg::nn::Graph {
    ModelKind::ToolNetC
        .build(&ModelConfig {
            widths: Some(vec![4, 6, 8, 8]),
            seed,
        })
        .unwrap()
}

#[test]
fn fcae_then_segmentor_losses_fall_with_the_extractor_frozen() {
    let frames: Vec<Tensor> = (0..8).map(|i| frame(i, 32, 32).0).collect();
    let data = toolnet::unlabelled("frames", frames).unwrap();
    let cfg = toolnet::fcae_config(4, 4, 5e-3, 1);
    let t = small_toolnet(1);
    let fcae = toolnet::train_fcae(&t, &data, None, &cfg, &FitIo::default(), 2).unwrap();
    let h = &fcae.progress.history;
    assert!(
        h.last().unwrap().train_loss < h[0].train_loss,
        "FCAE loss did not fall: {h:?}"
    );

    let lab: Vec<_> = (10..16).map(|i| frame(i, 32, 32)).collect();
    let val: Vec<_> = (20..23).map(|i| frame(i, 32, 32)).collect();
    let train = toolnet::labelled("train", lab).unwrap();
    let val = toolnet::labelled("val", val).unwrap();
    let cfg = toolnet::segmentor_config(4, 3e-3, 3);
    let out =
        toolnet::train_segmentor(t, &fcae.best, &train, &val, &cfg, &FitIo::default()).unwrap();
    let h = &out.progress.history;
    assert!(
        h.last().unwrap().train_loss < h[0].train_loss,
        "segmentor loss did not fall: {h:?}"
    );
    // The extractor is exactly the FCAE's (frozen: weights and BatchNorm statistics).
    for n in out
        .last
        .nodes
        .iter()
        .filter(|n| n.name.starts_with(EXTRACTOR))
    {
        let src = fcae.best.nodes.iter().find(|m| m.name == n.name).unwrap();
        assert_eq!(n.op, src.op, "{} changed while frozen", n.name);
    }
    // Max-norm holds on the classifier filters.
    let cls = out
        .last
        .nodes
        .iter()
        .find(|n| n.name == toolnet::CLASSIFIER)
        .unwrap();
    let Op::Conv2d(c) = &cls.op else { panic!() };
    let per = c.weight.len() / c.out_channels();
    for f in c.weight.data().chunks(per) {
        assert!(f.iter().map(|v| v * v).sum::<f32>().sqrt() <= toolnet::MAX_NORM + 1e-4);
    }
}

#[test]
fn a_trained_toolnet_c_file_lends_its_extractor_to_a_new_segmentor() {
    use fusionseg::nn::weights::{self, Precision};
    use fusionseg::train::dcgan_job::load_feature_model;
    let dir = std::env::temp_dir().join(format!("fusionseg-reuse-f-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("toolnet-c.safetensors");
    let widths = vec![4, 6, 8, 8];
    let donor = small_toolnet(7);
    weights::save(
        &donor,
        &path,
        &weights::model_metadata(ModelKind::ToolNetC.name(), &widths),
        Precision::F32,
    )
    .unwrap();
    let (features, read_widths) = load_feature_model(&path).unwrap();
    assert_eq!(read_widths, widths);
    let lab: Vec<_> = (30..34).map(|i| frame(i, 24, 24)).collect();
    let val: Vec<_> = (40..42).map(|i| frame(i, 24, 24)).collect();
    let train = toolnet::labelled("train", lab).unwrap();
    let val = toolnet::labelled("val", val).unwrap();
    let cfg = toolnet::segmentor_config(2, 3e-3, 3);
    let out = toolnet::train_segmentor(
        small_toolnet(9),
        &features,
        &train,
        &val,
        &cfg,
        &FitIo::default(),
    )
    .unwrap();
    let extractor: Vec<_> = out
        .last
        .nodes
        .iter()
        .filter(|n| n.name.starts_with(EXTRACTOR))
        .collect();
    assert!(!extractor.is_empty());
    for n in extractor {
        let src = donor.nodes.iter().find(|m| m.name == n.name).unwrap();
        assert_eq!(n.op, src.op, "{} is not the donor's", n.name);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn wnet_s_and_unet_s4_losses_fall() {
    let pairs: Vec<AlignedPair> = (0..8)
        .map(|i| {
            let (x, m) = frame(100 + i, 32, 32);
            let rgb = Tensor::new(x.shape(), x.data().iter().map(|v| v / 255.0).collect()).unwrap();
            let thermal = Tensor::new(
                m.shape(),
                m.data()
                    .iter()
                    .zip(rgb.data())
                    .map(|(m, r)| 0.2 + 0.5 * m + 0.2 * r)
                    .collect(),
            )
            .unwrap();
            AlignedPair {
                inputs: RgbtTensors {
                    rgb,
                    thermal16: thermal.clone(),
                    thermal,
                },
                mask: m,
                trip: i as usize / 2,
            }
        })
        .collect();
    for kind in [ModelKind::WNetS, ModelKind::UNetS4] {
        let data = wnet::dataset(kind, "pairs", &pairs).unwrap();
        let (train, val) = data.split_by_group(0.25).unwrap();
        let g = kind
            .build(&ModelConfig {
                widths: Some(vec![4, 4, 8, 8, 8]),
                seed: 4,
            })
            .unwrap();
        let cfg = wnet::config(kind, 4, 2, 5e-3, wnet::scaled_milestones(4), 5);
        let out = fit(g, &train, Some(&val), &cfg, &FitIo::default()).unwrap();
        let h = &out.progress.history;
        assert!(
            h.last().unwrap().train_loss < h[0].train_loss,
            "{kind:?} loss did not fall: {h:?}"
        );
        assert!(h.iter().all(|r| (0.0..=1.0).contains(&r.val_miou)));
    }
}

/// `train wnet --init-thermal UNET --full-resolution` end to end on tiny synthetic trips: the
/// written WNet-S records its full-resolution output, loads back into that graph, and starts
/// from the UNet-S (its decoder's last block equals the UNet-S one until training moves it).
#[test]
fn full_resolution_wnet_s_starts_from_a_unet_s_and_its_file_loads_back() {
    use fusionseg::nn::models::{load_model, OutputResolution};
    use fusionseg::nn::weights::{self, Precision, META_OUTPUT_RESOLUTION};
    use fusionseg::train::commands::{run_wnet, JobOutput, WnetJob};
    use fusionseg::train::sources::Source;
    let dir = std::env::temp_dir().join(format!("fusionseg-wnet-init-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let widths = vec![4, 4, 8, 8, 8];
    let unet = ModelKind::UNetS
        .build(&ModelConfig {
            widths: Some(widths.clone()),
            seed: 6,
        })
        .unwrap();
    let unet_path = dir.join("unet-s.safetensors");
    weights::save(
        &unet,
        &unet_path,
        &weights::model_metadata("unet-s", &widths),
        Precision::F32,
    )
    .unwrap();
    let job = WnetJob {
        source: Source::Synth { seed: 5 },
        model: ModelKind::WNetS,
        widths: Some(widths.clone()),
        size: (32, 32),
        trips: 4,
        test_trips: 1,
        frames: 1,
        epochs: 1,
        batch: 2,
        lr: 0.0,
        modality_dropout: 0.0,
        rgb_weather: 0.0,
        output_resolution: OutputResolution::Full,
        init_thermal: Some(unet_path),
        seed: 1,
    };
    let out = dir.join("wnet-s.safetensors");
    let o = JobOutput {
        out: out.clone(),
        precision: Precision::F32,
        curves: None,
        io: FitIo::default(),
        command: "test".into(),
    };
    run_wnet(&job, &o).unwrap();
    let meta = weights::read_metadata(&out).unwrap();
    assert_eq!(meta[META_OUTPUT_RESOLUTION], "full");
    let (kind, g) = load_model(&out, None).unwrap();
    assert_eq!(kind, ModelKind::WNetS);
    assert!(g.nodes.iter().any(|n| n.name == "dec.3.cat"));
    // At learning rate 0 the decoder and head are UNet-S's (BatchNorm statistics aside).
    let param = |g: &fusionseg::nn::Graph, name: &str| {
        weights::named_tensors(g)
            .into_iter()
            .find(|t| t.name == name)
            .unwrap()
            .data
    };
    for name in [
        "head.weight",
        "dec.3.convs.1.pw.weight",
        "enc_t.2.convs.0.dw.weight",
    ] {
        let src = name.replace("enc_t.", "enc.");
        assert_eq!(param(&g, name), param(&unet, &src), "{name}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
