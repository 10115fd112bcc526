//! Each request option, over HTTP JSON (the core is shared, so this covers
//! every transport): max_grasps, min_score, max_opening, width_margin, approach cone,
//! workspace crop, camera_to_base, target mask (cloud labels and depth
//! instance mask), collision_check reporting.

use serde_json::{Value, json};

use occugrasp::service::json::PlanResponse;

use crate::common::{self, json_points, scene};

async fn plan(body: Value) -> PlanResponse {
    let response = reqwest::Client::new()
        .post(common::shared().url("/v1/grasps"))
        .json(&body)
        .send()
        .await
        .unwrap();
    let status = response.status();
    let text = response.text().await.unwrap();
    assert_eq!(status, 200, "{text}");
    serde_json::from_str(&text).unwrap()
}

/// Every candidate is returned or counted once, by the stage that removed it.
fn assert_accounted(answer: &PlanResponse) {
    let removed: usize = answer
        .removed
        .iter()
        .filter(|(stage, _)| stage.as_str() != "candidates")
        .map(|(_, n)| *n as usize)
        .sum();
    assert_eq!(
        answer.removed["candidates"] as usize,
        answer.grasps.len() + removed,
        "{:?}",
        answer.removed
    );
}

fn base(extra: Value) -> Value {
    // The model's own widths (no margin), so that filters compare with them.
    let mut body = json!({"cloud": {"points": json_points(&scene(0))}, "seed": 3, "collision_check": false, "max_grasps": 1024, "width_margin": 0.0});
    for (key, value) in extra.as_object().unwrap() {
        body[key] = value.clone();
    }
    body
}

#[tokio::test(flavor = "multi_thread")]
async fn max_grasps_min_score_and_max_opening_filter_and_count() {
    let all = plan(base(json!({}))).await;
    assert!(all.grasps.len() > 5, "{}", all.grasps.len());
    assert_accounted(&all);
    let few = plan(base(json!({"max_grasps": 3}))).await;
    assert_eq!(few.grasps, all.grasps[..3].to_vec());
    assert_accounted(&few);
    assert!(few.removed["top_k"] > all.removed["top_k"]);
    // A grasp below the bar only ever suppresses grasps below it too: the
    // answer is the head of the unfiltered one.
    // (Seeded weights give many points no graspness, so many scores are 0.)
    let positive: Vec<f32> = all
        .grasps
        .iter()
        .map(|g| g.score)
        .filter(|&s| s > 0.0)
        .collect();
    assert!(positive.len() > 5, "{}", positive.len());
    let median = positive[positive.len() / 2];
    let good = plan(base(json!({"min_score": median}))).await;
    let above: Vec<_> = all
        .grasps
        .iter()
        .filter(|g| g.score >= median)
        .cloned()
        .collect();
    assert_eq!(good.grasps, above);
    assert_accounted(&good);
    assert!(good.removed["min_score"] > 0);
    let mut widths: Vec<f32> = all.grasps.iter().map(|g| g.width).collect();
    widths.sort_by(f32::total_cmp);
    // Untrained weights predict many zero widths; the option must be positive.
    let opening = widths[widths.len() / 2].max(0.001);
    let narrow = plan(base(json!({"max_opening": opening}))).await;
    assert!(!narrow.grasps.is_empty() && narrow.grasps.iter().all(|g| g.width <= opening));
    assert_accounted(&narrow);
    assert!(narrow.removed["max_opening"] > 0);
}

#[tokio::test(flavor = "multi_thread")]
async fn the_width_margin_opens_each_grasp_up_to_the_maximum_opening() {
    let raw = plan(base(json!({}))).await;
    let margin = 0.02;
    let wide = plan(base(json!({ "width_margin": margin }))).await;
    // Same grasps, same order; only the widths change.
    assert_eq!(wide.grasps.len(), raw.grasps.len());
    for (r, w) in raw.grasps.iter().zip(&wide.grasps) {
        assert_eq!(
            (r.score, &r.translation, &r.rotation),
            (w.score, &w.translation, &w.rotation)
        );
        let expected = (r.width + margin).min(occugrasp::grasp::MAX_WIDTH.max(r.width));
        assert!(
            (w.width - expected).abs() < 1e-6,
            "{} -> {}",
            r.width,
            w.width
        );
    }
    // With a maximum opening, grasps the gripper cannot make are dropped on
    // the model's width (the same grasps as without the margin) and the rest
    // open at most to it.
    let mut widths: Vec<f32> = raw.grasps.iter().map(|g| g.width).collect();
    widths.sort_by(f32::total_cmp);
    let opening = widths[widths.len() / 2].max(0.001);
    let narrow = plan(base(json!({ "max_opening": opening }))).await;
    let capped = plan(base(
        json!({ "width_margin": margin, "max_opening": opening }),
    ))
    .await;
    assert_eq!(capped.removed, narrow.removed);
    assert_eq!(capped.grasps.len(), narrow.grasps.len());
    for (r, c) in narrow.grasps.iter().zip(&capped.grasps) {
        assert_eq!((r.score, &r.translation), (c.score, &c.translation));
        assert!((c.width - (r.width + margin).min(opening)).abs() < 1e-6);
    }
    // Without the field the server's default applies.
    let mut body = base(json!({}));
    body.as_object_mut().unwrap().remove("width_margin");
    let default = plan(body).await;
    let expected = plan(base(
        json!({ "width_margin": occugrasp::planner::DEFAULT_WIDTH_MARGIN }),
    ))
    .await;
    assert_eq!(default.grasps, expected.grasps);
}

fn approach(g: &occugrasp::service::json::Grasp) -> [f32; 3] {
    [g.rotation[0], g.rotation[3], g.rotation[6]]
}

#[tokio::test(flavor = "multi_thread")]
async fn the_approach_cone_keeps_grasps_near_its_direction() {
    let all = plan(base(json!({}))).await;
    let direction = approach(&all.grasps[0]);
    let cone = plan(base(
        json!({"approach_cone": {"direction": direction, "max_angle": 0.3}}),
    ))
    .await;
    assert!(!cone.grasps.is_empty());
    for g in &cone.grasps {
        let a = approach(g);
        let cos = a[0] * direction[0] + a[1] * direction[1] + a[2] * direction[2];
        assert!(cos.clamp(-1.0, 1.0).acos() <= 0.3 + 1e-4, "{a:?}");
    }
    assert_accounted(&cone);
    assert!(cone.removed["approach_cone"] > 0);
}

#[tokio::test(flavor = "multi_thread")]
async fn camera_to_base_adds_base_poses_and_pre_grasps() {
    // Camera 1 m above the base origin looking straight down: base = (x, -y, 1 - z).
    let camera_to_base = [
        1.0, 0.0, 0.0, 0.2, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, 1.0f32,
    ];
    let answer = plan(base(
        json!({"camera_to_base": camera_to_base, "max_grasps": 10}),
    ))
    .await;
    assert!(!answer.grasps.is_empty());
    for g in &answer.grasps {
        let b = g.base.as_ref().expect("a base pose");
        let t = &g.translation;
        let expected = [t[0] + 0.2, -t[1], 1.0 - t[2]];
        for (got, want) in b.translation.iter().zip(expected) {
            assert!((got - want).abs() < 1e-5);
        }
        let approach_base = [b.rotation[0], b.rotation[3], b.rotation[6]];
        for ((pre, t), a) in b
            .pre_grasp_translation
            .iter()
            .zip(&b.translation)
            .zip(approach_base)
        {
            assert!((pre - (t - 0.1 * a)).abs() < 1e-5, "pre-grasp 0.1 m back");
        }
    }
    // A top-down cone in the base frame: approach close to -z_base.
    let cone = json!({"direction": [0.0, 0.0, -1.0], "max_angle": 0.6});
    let top_down = plan(base(
        json!({"camera_to_base": camera_to_base, "approach_cone": cone}),
    ))
    .await;
    for g in &top_down.grasps {
        let z = g.base.as_ref().unwrap().rotation[6];
        assert!(-z >= 0.6f32.cos() - 1e-4, "approach z in base {z}");
    }
    assert!(
        plan(base(json!({})))
            .await
            .grasps
            .iter()
            .all(|g| g.base.is_none())
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn the_workspace_crop_limits_where_grasps_are() {
    let workspace = json!({"min": [-0.12, -0.1, 0.45], "max": [0.0, 0.05, 0.65]});
    let answer = plan(base(json!({"workspace": workspace}))).await;
    assert!(!answer.grasps.is_empty());
    for g in &answer.grasps {
        let t = &g.translation;
        assert!(
            t[0] >= -0.17 && t[0] <= 0.05 && t[1] >= -0.15 && t[1] <= 0.1,
            "grasp at {t:?} far outside"
        );
    }
    let empty = json!({"min": [5.0, 5.0, 5.0], "max": [6.0, 6.0, 6.0]});
    let response = reqwest::Client::new()
        .post(common::shared().url("/v1/grasps"))
        .json(&base(json!({"workspace": empty})))
        .send()
        .await
        .unwrap();
    assert_eq!(
        response.status(),
        400,
        "an empty workspace is the caller's error"
    );
}

/// Whether any of `points` lies between the jaws of `g` (palm face to fingertips).
fn closes_on(g: &occugrasp::service::json::Grasp, points: &[[f32; 3]]) -> bool {
    let r = &g.rotation;
    points.iter().any(|p| {
        let d = [
            p[0] - g.translation[0],
            p[1] - g.translation[1],
            p[2] - g.translation[2],
        ];
        let local: Vec<f32> = (0..3)
            .map(|c| r[c] * d[0] + r[3 + c] * d[1] + r[6 + c] * d[2])
            .collect();
        local[0] >= -0.02
            && local[0] <= g.depth
            && local[1].abs() <= g.width / 2.0
            && local[2].abs() <= g.height / 2.0
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn a_target_label_keeps_only_grasps_closing_on_the_target() {
    let points = json_points(&scene(0));
    // Label 2: the first box (x < -0.04 above the table).
    let labels: Vec<u32> = points
        .iter()
        .map(|p| u32::from(p[2] < 0.595 && p[0] < -0.04) * 2)
        .collect();
    let target: Vec<[f32; 3]> = points
        .iter()
        .zip(&labels)
        .filter(|(_, l)| **l == 2)
        .map(|(p, _)| *p)
        .collect();
    let body = json!({"cloud": {"points": points, "labels": labels}, "seed": 3, "collision_check": false,
                      "max_grasps": 1024, "target_label": 2});
    let answer = plan(body).await;
    assert!(!answer.grasps.is_empty());
    assert!(answer.grasps.iter().all(|g| closes_on(g, &target)));
    assert_accounted(&answer);
    assert!(
        answer.removed["target"] > 0,
        "grasps elsewhere were removed"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_depth_image_with_an_instance_mask_targets_one_object() {
    use base64::Engine;
    let (width, height, f) = (64usize, 48usize, 60.0f32);
    let mut depth = vec![0u16; width * height];
    let mut mask = vec![0u32; width * height];
    for v in 0..height {
        for u in 0..width {
            let on_box = (20..34).contains(&u) && (16..30).contains(&v);
            depth[v * width + u] = if on_box { 540 } else { 600 };
            mask[v * width + u] = if on_box { 7 } else { 0 };
        }
    }
    let data: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let image = json!({"width": width, "height": height, "encoding": "u16",
        "data_b64": base64::engine::general_purpose::STANDARD.encode(&data), "depth_scale": 0.001,
        "intrinsics": {"fx": f, "fy": f, "cx": 32.0, "cy": 24.0}, "instance_mask": mask});
    let everything = plan(
        json!({"depth": image.clone(), "seed": 1, "collision_check": false, "max_grasps": 1024}),
    )
    .await;
    assert!(!everything.grasps.is_empty());
    let answer = plan(json!({"depth": image, "seed": 1, "collision_check": false, "max_grasps": 1024, "target_label": 7})).await;
    // The box top spans pixels 20..34 x 16..30 at 0.54 m.
    let box_points: Vec<[f32; 3]> = (16..30)
        .flat_map(|v| {
            (20..34).map(move |u| {
                [
                    (u as f32 - 32.0) * 0.54 / f,
                    (v as f32 - 24.0) * 0.54 / f,
                    0.54,
                ]
            })
        })
        .collect();
    assert!(answer.grasps.iter().all(|g| closes_on(g, &box_points)));
    assert!(answer.grasps.len() < everything.grasps.len());
}

#[tokio::test(flavor = "multi_thread")]
async fn the_collision_check_is_on_by_default_and_counts_what_it_removes() {
    let mut body = base(json!({}));
    body.as_object_mut().unwrap().remove("collision_check");
    let answer = plan(body).await;
    assert_eq!(
        answer.collision_check, "applied",
        "collision_check defaults to on"
    );
    let unchecked = plan(base(json!({}))).await;
    assert_eq!(unchecked.collision_check, "not_requested");
    assert_eq!(unchecked.removed["collision"], 0);
    assert_accounted(&answer);
    assert!(answer.removed["collision"] > 0, "{:?}", answer.removed);
}
