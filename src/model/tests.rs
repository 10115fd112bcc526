//! Whole-network tests on the `tiny` preset: batching, determinism, weight
//! files, and a finite-difference check of the full training-mode forward.

use candle_core::{DType, Device, Tensor};

use super::synthetic::table_scene;
use super::{Config, GraspNet, Inference, Mode, Readout, Variant};
use crate::geometry::{Matrix3, Point3};
use crate::grasp::views::{fibonacci_view, rotation_from_approach};

/// An edit applied to the (name, tensor) list before a file is rewritten.
type Edit<'a> = dyn Fn(&mut Vec<(String, Tensor)>) + 'a;

fn clouds(n: usize) -> Vec<Vec<Point3>> {
    (0..n)
        .map(|i| table_scene(Config::tiny().num_points, 100 + i as u64))
        .collect()
}

fn assert_same(a: &Inference, b: &Inference, tol: f32) {
    assert_eq!(a.grasps.len(), b.grasps.len());
    for (x, y) in a.grasps.iter().zip(&b.grasps) {
        assert!(
            (x.score - y.score).abs() <= tol,
            "score {} vs {}",
            x.score,
            y.score
        );
        assert!((x.width - y.width).abs() <= tol);
        assert_eq!(x.depth, y.depth);
        assert!((x.rotation - y.rotation).norm() <= tol);
        assert_eq!(x.translation, y.translation);
    }
    match (&a.occupancy, &b.occupancy) {
        (Some(x), Some(y)) => {
            assert_eq!(x.centres, y.centres);
            for (p, q) in x.probability.iter().zip(&y.probability) {
                assert!((p - q).abs() <= tol);
            }
        }
        (None, None) => {}
        _ => panic!("occupancy present in one result only"),
    }
}

#[test]
fn batch_of_four_equals_four_single_runs() -> anyhow::Result<()> {
    let configs = [
        Config::tiny(),
        tiny_with_grasp_crop(),
        tiny_with_group_all_at_origin(),
        Config::tiny().with_variant(Variant::NoOccupancy),
    ];
    for config in configs {
        let variant = config.variant;
        let net = GraspNet::new(config, 5)?;
        let cs = clouds(4);
        let refs: Vec<&[Point3]> = cs.iter().map(Vec::as_slice).collect();
        let batched = net.infer(&refs, 7)?;
        assert_eq!(batched.len(), 4);
        for (i, c) in refs.iter().enumerate() {
            let single = net.infer(&[c], 7)?;
            assert_same(&batched[i], &single[0], 1e-4);
            let m = net.config().num_grasp_points;
            assert_eq!(single[0].grasp_points, m);
            assert_eq!(single[0].grasps.len(), m * net.grasps_per_point());
            assert_eq!(single[0].occupancy.is_some(), variant == Variant::Full);
        }
    }
    Ok(())
}

#[test]
fn inference_is_deterministic_and_seed_dependent() -> anyhow::Result<()> {
    let net = GraspNet::new(Config::tiny(), 1)?;
    let c = &clouds(1)[0];
    let a = net.infer(&[c], 3)?;
    let b = net.infer(&[c], 3)?;
    assert_same(&a[0], &b[0], 0.0);
    // Same weights seed → same network; another seed → other weights.
    let again = GraspNet::new(Config::tiny(), 1)?;
    assert_same(&again.infer(&[c], 3)?[0], &a[0], 0.0);
    let other = GraspNet::new(Config::tiny(), 2)?;
    assert_ne!(
        other.infer(&[c], 3)?[0].grasps[0].score,
        a[0].grasps[0].score
    );
    Ok(())
}

#[test]
fn given_occupancy_replaces_the_prediction_in_the_features_and_the_output() -> anyhow::Result<()> {
    let net = GraspNet::new(Config::tiny(), 1)?;
    let c = &clouds(1)[0];
    let predicted = net.infer(&[c], 3)?.remove(0);
    // Occupied where the prediction says free and free where it says occupied.
    let flipped: Vec<f32> = predicted
        .occupancy
        .as_ref()
        .unwrap()
        .probability
        .iter()
        .map(|&p| if p > 0.5 { 0.0 } else { 1.0 })
        .collect();
    let given = |b: usize, centres: &[Point3]| {
        assert_eq!((b, centres.len()), (0, flipped.len()));
        flipped.clone()
    };
    let out = net.infer_given_occupancy(&[c], 3, &given)?.remove(0);
    let occupancy = out.occupancy.as_ref().unwrap();
    assert_eq!(occupancy.probability, flipped);
    assert_eq!(
        occupancy.centres,
        predicted.occupancy.as_ref().unwrap().centres
    );
    // The shape features read the given occupancy, so the scores move.
    let moved = out
        .grasps
        .iter()
        .zip(&predicted.grasps)
        .filter(|(a, b)| a.score != b.score)
        .count();
    assert!(moved > 0, "no score changed");
    // The predicted occupancy given back reproduces plain inference.
    let own = predicted.occupancy.as_ref().unwrap().probability.clone();
    let same = net
        .infer_given_occupancy(&[c], 3, &|_, _| own.clone())?
        .remove(0);
    assert_same(&same, &predicted, 0.0);
    // A wrong count is an error; the ablation has no occupancy to replace.
    assert!(
        net.infer_given_occupancy(&[c], 3, &|_, _| vec![1.0])
            .is_err()
    );
    let ablation = GraspNet::new(Config::tiny().with_variant(Variant::NoOccupancy), 1)?;
    assert!(ablation.infer_given_occupancy(&[c], 3, &given).is_err());
    Ok(())
}

#[test]
fn empty_or_bad_clouds_are_errors_not_panics() -> anyhow::Result<()> {
    let net = GraspNet::new(Config::tiny(), 1)?;
    assert!(net.infer(&[], 0).is_err());
    assert!(net.infer(&[&[]], 0).is_err());
    assert!(net.infer(&[&[Point3::new(f32::NAN, 0.0, 0.0)]], 0).is_err());
    // A single point: fewer points than grasp points, nothing graspable.
    let out = net.infer(&[&[Point3::new(0.0, 0.0, 0.5)]], 0)?;
    assert_eq!(out[0].grasp_points, net.config().num_grasp_points);
    assert!(
        net.clone()
            .with_readout(Readout {
                candidates_per_point: 0,
                ..Readout::PAPER
            })
            .is_err()
    );
    Ok(())
}

#[test]
fn every_readout_starts_each_point_with_its_arg_max_bin() -> anyhow::Result<()> {
    let net = GraspNet::new(Config::tiny(), 4)?;
    let c = &clouds(1)[0];
    let paper = net
        .clone()
        .with_readout(Readout::PAPER)?
        .infer(&[c], 2)?
        .remove(0);
    let m = net.config().num_grasp_points;
    assert_eq!(paper.grasps.len(), m);
    let k = 3;
    let unweighted = Readout {
        candidates_per_point: k,
        graspness_weighted: false,
    };
    let many = net
        .clone()
        .with_readout(unweighted)?
        .infer(&[c], 2)?
        .remove(0);
    let weighted = Readout {
        graspness_weighted: true,
        ..unweighted
    };
    let scaled = net.with_readout(weighted)?.infer(&[c], 2)?.remove(0);
    assert_eq!(many.grasps.len(), m * k);
    let mut differ = 0;
    for (j, point) in many.grasps.chunks(k).enumerate() {
        assert_eq!(point[0], paper.grasps[j], "point {j}");
        assert!(
            point.windows(2).all(|w| w[0].score >= w[1].score),
            "point {j}"
        );
        assert!(point.iter().all(|g| g.translation == point[0].translation));
        // Weighting scales a point's scores by one factor: the order stays.
        let own = &scaled.grasps[j * k..(j + 1) * k];
        assert!(
            own.windows(2).all(|w| w[0].score >= w[1].score),
            "point {j}"
        );
        differ += usize::from(own[0].score != point[0].score);
    }
    assert!(differ > 0, "graspness weighting changed no score");
    Ok(())
}

#[test]
fn the_average_of_networks_is_their_element_wise_mean() -> anyhow::Result<()> {
    let nets = [
        GraspNet::new(Config::tiny(), 1)?,
        GraspNet::new(Config::tiny(), 2)?,
    ];
    let mean = GraspNet::average(&nets, DType::F32)?;
    for (name, var) in mean.vars() {
        let (a, b) = (
            nets[0].vars()[name].as_tensor(),
            nets[1].vars()[name].as_tensor(),
        );
        let diff = (var.as_tensor() - ((a + b)? / 2.0)?)?
            .abs()?
            .max_all()?
            .to_scalar::<f32>()?;
        assert!(diff < 1e-6, "{name}: {diff}");
    }
    // The mean of one network is that network, inference folds included.
    let alone = GraspNet::average(&nets[..1], DType::F32)?;
    let c = &clouds(1)[0];
    assert_same(&nets[0].infer(&[c], 1)?[0], &alone.infer(&[c], 1)?[0], 0.0);
    let other = Config::tiny().with_variant(Variant::NoOccupancy);
    let mixed = [GraspNet::new(Config::tiny(), 1)?, GraspNet::new(other, 1)?];
    let err = GraspNet::average(&mixed, DType::F32).unwrap_err();
    assert!(err.to_string().contains("another config"), "{err}");
    assert!(GraspNet::average(&[], DType::F32).is_err());
    Ok(())
}

#[test]
fn grasp_crop_widens_the_grasp_head_and_survives_a_weight_file() -> anyhow::Result<()> {
    let plain = GraspNet::new(Config::tiny(), 9)?;
    let net = GraspNet::new(tiny_with_grasp_crop(), 9)?;
    let crop_width = net.config().crop_channels();
    let head_in = |n: &GraspNet| n.vars()["grasp.0.weight"].as_tensor().dims()[0];
    assert_eq!(head_in(&net), head_in(&plain) + crop_width);
    assert!(net.vars().contains_key("crop.0.weight"));
    assert!(!plain.vars().contains_key("crop.0.weight"));
    // The refinement head reads the paper's shape feature either way.
    let refine_in = |n: &GraspNet| n.vars()["refine.0.weight"].as_tensor().dims()[0];
    assert_eq!(refine_in(&net), refine_in(&plain));

    check_full_variant_flag(&net, "grasp_crop", |c| c.grasp_crop)
}

#[test]
fn group_all_at_origin_keeps_the_weights_and_survives_a_weight_file() -> anyhow::Result<()> {
    let plain = GraspNet::new(Config::tiny(), 9)?;
    let net = GraspNet::new(tiny_with_group_all_at_origin(), 9)?;
    let shapes = |n: &GraspNet| -> Vec<(String, Vec<usize>)> {
        n.vars()
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().dims().to_vec()))
            .collect()
    };
    assert_eq!(
        shapes(&net),
        shapes(&plain),
        "same tensors: a run can switch"
    );

    check_full_variant_flag(&net, "group_all_at_origin", |c| c.group_all_at_origin)
}

/// A full-variant-only model flag that is on in `net`: it passes
/// [`check_model_flag`], and `no_occupancy` refuses it by name.
fn check_full_variant_flag(
    net: &GraspNet,
    name: &str,
    flag: fn(&Config) -> bool,
) -> anyhow::Result<()> {
    check_model_flag(net, name, flag)?;
    let mut bad = serde_json::to_value(Config::tiny().with_variant(Variant::NoOccupancy))?;
    bad[name] = serde_json::Value::Bool(true);
    let bad: Config = serde_json::from_value(bad)?;
    assert!(flag(&bad));
    let err = GraspNet::new(bad, 0).unwrap_err().to_string();
    assert!(err.contains(name), "{err}");
    Ok(())
}

/// A model flag that is on in `net`: a weight file keeps it (same results
/// after loading), and configs without the field (every file written before
/// it) read as off.
fn check_model_flag(net: &GraspNet, name: &str, flag: fn(&Config) -> bool) -> anyhow::Result<()> {
    assert!(flag(net.config()));
    let dir = std::env::temp_dir().join(format!(
        "occugrasp-{name}-{}-test-{}",
        net.config().variant,
        std::process::id()
    ));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("flag.safetensors");
    net.save(&path)?;
    let loaded = GraspNet::load(&path)?;
    assert!(flag(loaded.config()));
    let c = &clouds(1)[0];
    assert_same(&net.infer(&[c], 1)?[0], &loaded.infer(&[c], 1)?[0], 0.0);
    std::fs::remove_dir_all(&dir)?;

    let json = serde_json::to_value(Config::tiny())?;
    assert!(json.get(name).is_none());
    let parsed: Config = serde_json::from_value(json)?;
    assert!(!flag(&parsed));
    Ok(())
}

/// Both training-mode stages on `cloud`, every grasp point at the identity
/// rotation (refined to it as well).
fn stage2_at_identity(
    net: &GraspNet,
    cloud: &[Point3],
) -> anyhow::Result<(crate::model::Stage1, crate::model::Stage2)> {
    let s1 = net.forward_stage1(&[cloud], 4, Mode::Train)?;
    let rotations = vec![Matrix3::identity(); s1.grasp_points[0].len()];
    let region = net.local_region(&s1.grasp_points[0], &rotations);
    let s2 = net.forward_stage2(&[cloud], &s1, &rotations, &[region], Some(&rotations), None)?;
    Ok((s1, s2))
}

/// The tiny preset with live heads and, for the full variant, residual refinement.
fn tiny_live(variant: Variant) -> Config {
    Config {
        live_heads: true,
        residual_refinement: variant == Variant::Full,
        ..Config::tiny().with_variant(variant)
    }
}

fn max_abs(net: &GraspNet, name: &str) -> anyhow::Result<f32> {
    Ok(net.vars()[name]
        .as_tensor()
        .abs()?
        .max_all()?
        .to_scalar::<f32>()?)
}

#[test]
fn live_heads_start_at_zero_and_survive_a_weight_file() -> anyhow::Result<()> {
    for variant in [Variant::Full, Variant::NoOccupancy] {
        let net = GraspNet::new(
            Config {
                live_heads: true,
                ..Config::tiny().with_variant(variant)
            },
            9,
        )?;
        let mut outputs = vec!["view.out.weight", "view.out.bias", "grasp.1.weight"];
        if variant == Variant::Full {
            outputs.push("refine.1.weight");
        }
        for name in outputs {
            assert_eq!(max_abs(&net, name)?, 0.0, "{variant}: {name}");
        }
        for name in ["view.hidden.weight", "grasp.0.weight"] {
            assert!(max_abs(&net, name)? > 0.0, "{variant}: {name}");
        }
        // Same tensors as without the flag: only their starting values differ.
        let plain = GraspNet::new(Config::tiny().with_variant(variant), 9)?;
        let shapes = |n: &GraspNet| -> Vec<(String, Vec<usize>)> {
            n.vars()
                .iter()
                .map(|(k, v)| (k.clone(), v.as_tensor().dims().to_vec()))
                .collect()
        };
        assert_eq!(shapes(&net), shapes(&plain));
        let c = &clouds(1)[0];
        let out = net.infer(&[c], 1)?;
        assert!(out[0].grasps.iter().all(|g| g.score == 0.0));
        check_model_flag(&net, "live_heads", |c| c.live_heads)?;
    }
    Ok(())
}

#[test]
fn residual_refinement_adds_the_refinement_to_the_first_views() -> anyhow::Result<()> {
    let net = GraspNet::new(tiny_live(Variant::Full), 9)?;
    check_full_variant_flag(&net, "residual_refinement", |c| c.residual_refinement)?;
    let n_views = net.config().num_views;
    // Non-trivial first views and a known correction: refined = first + 0.25.
    let ramp: Vec<f32> = (0..n_views).map(|i| (i % 7) as f32 * 0.1).collect();
    net.vars()["view.out.bias"].set(&Tensor::new(ramp.as_slice(), &Device::Cpu)?)?;
    net.vars()["refine.1.bias"].set(&Tensor::full(0.25f32, n_views, &Device::Cpu)?)?;
    let cloud = &clouds(1)[0];
    let (s1, s2) = stage2_at_identity(&net, cloud)?;
    let refined = s2.refined_view_scores.expect("full variant");
    let diff = ((refined - (&s1.view_scores + 0.25)?)?.abs()?)
        .max_all()?
        .to_scalar::<f32>()?;
    assert!(diff < 1e-6, "refined − (first + 0.25) = {diff}");
    Ok(())
}

#[test]
fn the_contact_head_starts_at_zero_and_then_corrects_each_bins_score_and_width()
-> anyhow::Result<()> {
    let plain = GraspNet::new(tiny_live(Variant::Full), 9)?;
    let mut net = GraspNet::new(
        Config {
            contact_features: true,
            ..tiny_live(Variant::Full)
        },
        9,
    )?;
    let cloud = &clouds(1)[0];
    // The head is built last and outputs zero: the same model as without it.
    assert_same(
        &plain.infer(&[cloud], 1)?[0],
        &net.infer(&[cloud], 1)?[0],
        0.0,
    );
    // A bias on its output shifts every bin's score and width by that much.
    net.vars()["contact.1.bias"].set(&Tensor::new(&[0.5f32, -0.25], &Device::Cpu)?)?;
    let (a, b) = (
        stage2_at_identity(&plain, cloud)?.1,
        stage2_at_identity(&net, cloud)?.1,
    );
    let shift = |x: &Tensor, y: &Tensor, by: f64| -> anyhow::Result<f32> {
        Ok(((y - x)? - by)?.abs()?.max_all()?.to_scalar::<f32>()?)
    };
    assert!(shift(&a.grasp_scores, &b.grasp_scores, 0.5)? < 1e-5);
    assert!(shift(&a.grasp_widths, &b.grasp_widths, -0.25)? < 1e-5);
    // Its weights read the features: bins differ once they are not zero.
    let (rows, cols) = net.vars()["contact.1.weight"].as_tensor().dims2()?;
    let ramp: Vec<f32> = (0..rows * cols).map(|i| (i % 5) as f32 * 0.3).collect();
    net.vars()["contact.1.weight"].set(&Tensor::from_vec(ramp, (rows, cols), &Device::Cpu)?)?;
    let spread = stage2_at_identity(&net, cloud)?
        .1
        .grasp_scores
        .flatten_all()?;
    let spread = (spread.max(0)? - spread.min(0)?)?.to_scalar::<f32>()?;
    let before = a.grasp_scores.flatten_all()?;
    let before = (before.max(0)? - before.min(0)?)?.to_scalar::<f32>()?;
    assert!(spread > before + 1e-3, "{spread} vs {before}");
    net.refresh_inference_weights()?;
    check_model_flag(&net, "contact_features", |c| c.contact_features)?;
    // Zeroing its output layer gives back the network without it (fresh
    // nets: the training-mode forwards above moved the batch-norm statistics).
    let trained = GraspNet::new(net.config().clone(), 9)?;
    let ramp: Vec<f32> = (0..rows * cols).map(|i| (i % 5) as f32 * 0.3).collect();
    trained.vars()["contact.1.weight"].set(&Tensor::from_vec(ramp, (rows, cols), &Device::Cpu)?)?;
    let fresh = GraspNet::new(tiny_live(Variant::Full), 9)?;
    assert_same(
        &fresh.infer(&[cloud], 1)?[0],
        &trained.without_contact_correction()?.infer(&[cloud], 1)?[0],
        0.0,
    );
    assert!(fresh.without_contact_correction().is_err());
    Ok(())
}

#[test]
fn without_occupancy_the_contact_heads_read_the_observed_points() -> anyhow::Result<()> {
    let plain = GraspNet::new(tiny_live(Variant::NoOccupancy), 9)?;
    let config = Config {
        contact_features: true,
        contact_profile: true,
        ..tiny_live(Variant::NoOccupancy)
    };
    let net = GraspNet::new(config, 9)?;
    assert!(net.reads_local_region() && !plain.reads_local_region());
    let cloud = &clouds(1)[0];
    // Zero at the start: the ablation it warm-starts from.
    let before = net.infer(&[cloud], 1)?;
    assert_same(&plain.infer(&[cloud], 1)?[0], &before[0], 0.0);
    assert!(before[0].occupancy.is_none(), "it predicts no occupancy");
    // Weights that read the features move the scores: the slabs over the
    // observed points are not empty.
    let (rows, cols) = net.vars()["contact.1.weight"].as_tensor().dims2()?;
    let ramp: Vec<f32> = (0..rows * cols).map(|i| (i % 5) as f32 * 0.3).collect();
    net.vars()["contact.1.weight"].set(&Tensor::from_vec(ramp, (rows, cols), &Device::Cpu)?)?;
    let after = net.infer(&[cloud], 1)?;
    let moved = (before[0].grasps.iter().zip(&after[0].grasps))
        .any(|(a, b)| (a.score - b.score).abs() > 1e-4);
    assert!(moved, "the contact head left every score as it was");
    check_model_flag(&net, "contact_profile", |c| c.contact_profile)?;
    Ok(())
}

#[test]
fn the_profile_head_starts_at_zero_and_then_corrects_each_angles_depths() -> anyhow::Result<()> {
    let contact = Config {
        contact_features: true,
        ..tiny_live(Variant::Full)
    };
    let plain = GraspNet::new(contact.clone(), 9)?;
    let mut net = GraspNet::new(
        Config {
            contact_profile: true,
            ..contact
        },
        9,
    )?;
    let cloud = &clouds(1)[0];
    assert_same(
        &plain.infer(&[cloud], 1)?[0],
        &net.infer(&[cloud], 1)?[0],
        0.0,
    );
    // Its output is (score, width) per depth: a bias on depth 1's score
    // shifts that depth's scores only, at every angle.
    let depths = net.config().num_depths;
    let mut bias = vec![0.0f32; 2 * depths];
    bias[2] = 0.5;
    net.vars()["contact_profile.2.bias"].set(&Tensor::new(bias.as_slice(), &Device::Cpu)?)?;
    let (a, b) = (
        stage2_at_identity(&plain, cloud)?.1,
        stage2_at_identity(&net, cloud)?.1,
    );
    let shift = (&b.grasp_scores - &a.grasp_scores)?;
    for d in 0..depths {
        let at = shift.narrow(2, d, 1)?.flatten_all()?.to_vec1::<f32>()?;
        let want = if d == 1 { 0.5 } else { 0.0 };
        assert!(
            at.iter().all(|v| (v - want).abs() < 1e-5),
            "depth {d}: {at:?}"
        );
    }
    let widths = ((&b.grasp_widths - &a.grasp_widths)?.abs()?.max_all()?).to_scalar::<f32>()?;
    assert!(widths < 1e-5, "{widths}");
    net.refresh_inference_weights()?;
    check_full_variant_flag(&net, "contact_profile", |c| c.contact_profile)?;
    // Without contact_features it has no grid to read.
    let lone = Config {
        contact_profile: true,
        ..tiny_live(Variant::Full)
    };
    let err = GraspNet::new(lone, 9).unwrap_err().to_string();
    assert!(err.contains("contact_features"), "{err}");
    // Zeroing the correction zeroes both heads.
    let fresh = GraspNet::new(tiny_live(Variant::Full), 9)?;
    let trained = GraspNet::new(net.config().clone(), 9)?;
    trained.vars()["contact_profile.2.bias"].set(&Tensor::new(bias.as_slice(), &Device::Cpu)?)?;
    assert_same(
        &fresh.infer(&[cloud], 1)?[0],
        &trained.without_contact_correction()?.infer(&[cloud], 1)?[0],
        0.0,
    );
    Ok(())
}

#[test]
fn weights_round_trip_and_mismatches_name_the_tensor() -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("occugrasp-model-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("tiny.safetensors");
    let net = GraspNet::new(Config::tiny(), 9)?;
    net.save(&path)?;
    let loaded = GraspNet::load(&path)?;
    assert_eq!(loaded.config(), net.config());
    let c = &clouds(1)[0];
    assert_same(&net.infer(&[c], 1)?[0], &loaded.infer(&[c], 1)?[0], 0.0);

    // Rewrite the file with edits: f16 storage loads; a reshaped, missing or
    // extra tensor fails with its name.
    let bytes = std::fs::read(&path)?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)?;
    let meta = meta.metadata().clone();
    let write = |edit: &Edit<'_>, name: &str| -> anyhow::Result<std::path::PathBuf> {
        let mut tensors: Vec<(String, Tensor)> = net
            .vars()
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        edit(&mut tensors);
        let p = dir.join(name);
        safetensors::serialize_to_file(tensors, meta.clone(), &p)?;
        Ok(p)
    };
    let half = write(
        &|t| {
            t.iter_mut()
                .for_each(|(_, x)| *x = x.to_dtype(DType::F16).unwrap())
        },
        "f16.safetensors",
    )?;
    let from_half = GraspNet::load(&half)?;
    let (a, b) = (&net.infer(&[c], 1)?[0], &from_half.infer(&[c], 1)?[0]);
    assert_eq!(a.grasps.len(), b.grasps.len());

    let target = "backbone.enc2.block.conv1.weight";
    let reshaped = write(
        &|t| {
            let e = t.iter_mut().find(|(n, _)| n == target).unwrap();
            e.1 = Tensor::zeros((2, 2), DType::F32, &Device::Cpu).unwrap();
        },
        "reshaped.safetensors",
    )?;
    let err = format!("{:#}", GraspNet::load(&reshaped).unwrap_err());
    assert!(err.contains(target) && err.contains("shape"), "{err}");
    let missing = write(
        &|t| t.retain(|(n, _)| n != "grasp.1.bias"),
        "missing.safetensors",
    )?;
    let err = format!("{:#}", GraspNet::load(&missing).unwrap_err());
    assert!(err.contains("missing tensor `grasp.1.bias`"), "{err}");
    let extra = write(
        &|t| {
            t.push((
                "zzz.extra".into(),
                Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap(),
            ))
        },
        "extra.safetensors",
    )?;
    let err = format!("{:#}", GraspNet::load(&extra).unwrap_err());
    assert!(err.contains("unexpected tensor `zzz.extra`"), "{err}");
    let ints = write(
        &|t| {
            let e = t.iter_mut().find(|(n, _)| n == target).unwrap();
            e.1 = e.1.to_dtype(DType::U32).unwrap();
        },
        "ints.safetensors",
    )?;
    let err = format!("{:#}", GraspNet::load(&ints).unwrap_err());
    assert!(err.contains(target) && err.contains("dtype"), "{err}");
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}

/// Loss = Σ of every training output weighted by fixed pseudo-random tensors,
/// through stage 1 and stage 2 in training mode.
fn training_loss(net: &GraspNet, cloud: &[Point3], weights_seed: u64) -> anyhow::Result<Tensor> {
    let s1 = net.forward_stage1(&[cloud], 4, Mode::Train)?;
    let rotations: Vec<Matrix3> = {
        let n = net.config().num_views;
        let views: Vec<_> = (0..n).map(|i| fibonacci_view(i, n)).collect();
        let best = s1
            .view_scores
            .argmax(candle_core::D::Minus1)?
            .to_vec1::<u32>()?;
        best.iter()
            .map(|&v| rotation_from_approach(&-views[v as usize], 0.0))
            .collect()
    };
    let region = net.local_region(&s1.grasp_points[0], &rotations);
    let s2 = net.forward_stage2(&[cloud], &s1, &rotations, &[region], Some(&rotations), None)?;
    let mut terms = vec![
        s1.objectness.clone(),
        s1.graspness.clone(),
        s1.view_scores.clone(),
    ];
    terms.push(s2.occupancy_logits.clone().unwrap());
    terms.push(s2.refined_view_scores.clone().unwrap());
    terms.push(s2.grasp_scores.clone());
    terms.push(s2.grasp_widths.clone());
    let mut loss = Tensor::zeros((), DType::F64, &Device::Cpu)?;
    for (i, t) in terms.iter().enumerate() {
        // Fixed weights derived from the position (no RNG needed).
        let n = t.elem_count();
        let det: Vec<f64> = (0..n)
            .map(|j| {
                ((j * 7919 + i * 104_729) as u64 + weights_seed).rem_euclid(1000) as f64 / 500.0
                    - 1.0
            })
            .collect();
        let w = Tensor::from_vec(det, t.shape(), &Device::Cpu)?;
        loss = (loss + (t * w)?.sum_all()?)?;
    }
    Ok(loss)
}

/// The tiny full variant with GSNet's crop in the grasp feature.
fn tiny_with_grasp_crop() -> Config {
    Config {
        grasp_crop: true,
        ..Config::tiny()
    }
}

/// The tiny full variant whose shape encoder groups all about the grasp point.
fn tiny_with_group_all_at_origin() -> Config {
    Config {
        group_all_at_origin: true,
        ..Config::tiny()
    }
}

#[test]
fn full_training_forward_gradients_match_finite_differences() -> anyhow::Result<()> {
    let probes = [
        "backbone.stem.weight",
        "backbone.enc3.block.conv2.weight",
        "backbone.dec1.block.conv1.weight",
        "backbone.head.weight",
        "view.hidden.weight",
        "triplane.encoder0.stem.weight",
        "triplane.encoder2.block1.conv2.weight",
        "triplane.fuse_global.1.weight",
        "occupancy.position.0.weight",
        "occupancy.decoder.0.weight",
        "shape.sa1.0.weight",
        "shape.sa4.0.weight",
        "refine.0.weight",
        "grasp.1.bias",
    ];
    check_gradients(Config::tiny(), &probes)
}

#[test]
fn grasp_crop_training_forward_gradients_match_finite_differences() -> anyhow::Result<()> {
    let probes = [
        "backbone.head.weight",
        "occupancy.decoder.0.weight",
        "shape.sa4.0.weight",
        "refine.0.weight",
        "crop.0.weight",
        "crop.0.bias",
        "grasp.0.weight",
    ];
    check_gradients(tiny_with_grasp_crop(), &probes)
}

#[test]
fn group_all_at_origin_training_forward_gradients_match_finite_differences() -> anyhow::Result<()> {
    let probes = [
        "shape.sa1.0.weight",
        "shape.sa4.0.weight",
        "shape.sa4.0.bias",
        "refine.0.weight",
        "grasp.0.weight",
    ];
    check_gradients(tiny_with_group_all_at_origin(), &probes)
}

#[test]
fn live_heads_training_forward_gradients_match_finite_differences() -> anyhow::Result<()> {
    let probes = [
        "view.hidden.weight",
        "view.out.weight",
        "view.out.bias",
        "refine.0.weight",
        "refine.1.weight",
        "grasp.0.weight",
        "grasp.1.weight",
    ];
    // Zeroed output layers would pass no gradient to the hidden layers (the
    // leaky path): give them seeded non-zero values first. Without residual
    // refinement: its stopped gradient is by design not the finite difference.
    let config = Config {
        residual_refinement: false,
        ..tiny_live(Variant::Full)
    };
    let net = GraspNet::new_with_dtype(config, 3, DType::F64)?;
    for (i, name) in ["view.out.weight", "refine.1.weight", "grasp.1.weight"]
        .into_iter()
        .enumerate()
    {
        let var = &net.vars()[name];
        let values: Vec<f64> = (0..var.elem_count())
            .map(|j| ((j * 7919 + i * 104_729) % 1000) as f64 / 5000.0 - 0.1)
            .collect();
        var.set(&Tensor::from_vec(
            values,
            var.as_tensor().shape(),
            &Device::Cpu,
        )?)?;
    }
    check_gradients_of(&net, &probes)
}

/// Backward against central finite differences on three elements of each probe.
fn check_gradients(config: Config, probes: &[&str]) -> anyhow::Result<()> {
    check_gradients_of(&GraspNet::new_with_dtype(config, 3, DType::F64)?, probes)
}

fn check_gradients_of(net: &GraspNet, probes: &[&str]) -> anyhow::Result<()> {
    let cloud = table_scene(net.config().num_points, 42);
    let loss = training_loss(net, &cloud, 1)?;
    let grads = loss.backward()?;
    let eps = 1e-7;
    let mut checked = 0;
    let mut failures = Vec::new();
    for &name in probes {
        let var = net
            .vars()
            .get(name)
            .unwrap_or_else(|| panic!("no parameter {name}"));
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let gv = g.flatten_all()?.to_vec1::<f64>()?;
        let base = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        // The element with the largest gradient and two fixed ones.
        let largest = gv
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .map(|(i, _)| i)
            .unwrap();
        for idx in [largest, 0, base.len() / 2] {
            let eval = |delta: f64| -> anyhow::Result<f64> {
                let mut v = base.clone();
                v[idx] += delta;
                var.set(&Tensor::from_vec(v, var.as_tensor().shape(), &Device::Cpu)?)?;
                Ok(training_loss(net, &cloud, 1)?.to_scalar::<f64>()?)
            };
            let fd = (eval(eps)? - eval(-eps)?) / (2.0 * eps);
            var.set(&Tensor::from_vec(
                base.clone(),
                var.as_tensor().shape(),
                &Device::Cpu,
            )?)?;
            let tol = 1e-4 * (1.0 + gv[idx].abs());
            if (fd - gv[idx]).abs() > tol {
                failures.push(format!(
                    "{name}[{idx}]: finite difference {fd} vs backward {}",
                    gv[idx]
                ));
            }
            checked += 1;
        }
    }
    assert_eq!(checked, probes.len() * 3);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    Ok(())
}

#[test]
fn the_network_can_be_shared_across_threads() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<GraspNet>();
}
