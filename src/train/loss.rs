//! The training loss of the paper (graspnet-spec §6) and its building blocks.
//!
//! L = L_o + 10·L_a + 100·L_v + 10·(L_w + L_s), with
//! - L_o: binary cross-entropy (with logits) on the sampled query voxels;
//! - L_a: objectness 2-class cross-entropy + point graspness smooth-L1 on
//!   object points, as GSNet does it (spec §2.9; the paper calls the pair
//!   "affordance");
//! - L_v: view graspness smooth-L1, averaged over the views before and after
//!   direction refinement;
//! - L_s: grasp score smooth-L1 over all 12×4 bins; L_w: width smooth-L1 on
//!   10·width only where the score target is positive.
//!
//! Beside the paper's terms, an optional listwise ranking term L_r
//! ([`listwise_rank`], weight `LossWeights::rank`, 0 = the paper's loss):
//! the AP ranks a view's grasps by score × graspness, which the regressions
//! only learn indirectly.
//!
//! Every function here is composed from candle ops whose backward is correct
//! on CPU (candle-notes §3): no fused softmax / log-softmax, no scatter. The
//! finite-difference tests below check each one in f64.

use candle_core::{D, DType, Result, Tensor};

/// Smooth-L1 (Huber with β): 0.5·d²/β for |d| < β, |d| − 0.5·β otherwise,
/// elementwise. Written as c·(d − c/2)/β with c = min(d, β), which has the
/// right derivative on both sides of β.
pub fn smooth_l1(pred: &Tensor, target: &Tensor, beta: f64) -> Result<Tensor> {
    let d = (pred - target)?.abs()?;
    let c = d.clamp(0.0, beta)?;
    (&c * (d - (&c * 0.5)?)?)? / beta
}

/// Binary cross-entropy with logits, elementwise, in the stable form
/// max(x, 0) − x·y + ln(1 + e^−|x|).
pub fn bce_with_logits(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    let softplus = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    (logits.relu()? - (logits * target)?)? + softplus
}

/// Log-softmax over the last dimension, composed (max-shifted log-sum-exp),
/// so the gradient flows; the shift is detached as it cancels analytically.
pub fn log_softmax_last(logits: &Tensor) -> Result<Tensor> {
    let shift = logits.max_keepdim(D::Minus1)?.detach();
    let shifted = logits.broadcast_sub(&shift)?;
    let log_sum = shifted.exp()?.sum_keepdim(D::Minus1)?.log()?;
    shifted.broadcast_sub(&log_sum)
}

/// Cross-entropy per row of `logits` (N, C) against class ids `labels` (N,)
/// (u32), mean over rows.
pub fn cross_entropy(logits: &Tensor, labels: &Tensor) -> Result<Tensor> {
    let n = logits.dim(0)?;
    if n == 0 {
        return Tensor::zeros((), logits.dtype(), logits.device());
    }
    let picked = log_softmax_last(logits)?.gather(&labels.unsqueeze(1)?, 1)?;
    picked.neg()?.mean_all()
}

/// Σ(values·mask) / max(Σmask, 1): the mean over the masked entries (0 when
/// none). `mask` is 0/1 of the same shape and dtype as `values`.
pub fn masked_mean(values: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let count = mask.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    (values * mask)?.sum_all()? / count.max(1.0)
}

/// Loss weights (spec §6: λ1 = 10 on L_a, λ2 = 100 on L_v, λ3 = 10 on L_w + L_s).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossWeights {
    pub occupancy: f64,
    pub affordance: f64,
    pub view: f64,
    pub grasp: f64,
    /// Weight of the ranking term L_r (not the paper's; 0 = off, and then
    /// left out of a run's identity, so earlier runs keep theirs).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub rank: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            occupancy: 1.0,
            affordance: 10.0,
            view: 100.0,
            grasp: 10.0,
            rank: 0.0,
        }
    }
}

/// The unweighted loss terms of one step (the tensors the total is built
/// from). `occupancy` and `view_refined` are `None` for the `no_occupancy`
/// variant, which has neither.
pub struct LossParts {
    pub occupancy: Option<Tensor>,
    pub objectness: Tensor,
    pub graspness: Tensor,
    pub view: Tensor,
    pub view_refined: Option<Tensor>,
    pub score: Tensor,
    pub width: Tensor,
    /// L_r; `None` when the view has no positive score target.
    pub rank: Option<Tensor>,
}

/// The logged values of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossValues {
    pub total: f32,
    pub occupancy: f32,
    pub objectness: f32,
    pub graspness: f32,
    pub view: f32,
    pub view_refined: f32,
    pub score: f32,
    pub width: f32,
    pub rank: f32,
}

impl LossValues {
    /// Column names in CSV order (after `step`). A run without the ranking
    /// term logs all but the last (see `trainer::loss_header`).
    pub const COLUMNS: [&'static str; 9] = [
        "total",
        "occupancy",
        "objectness",
        "graspness",
        "view",
        "view_refined",
        "score",
        "width",
        "rank",
    ];

    /// The values in [`Self::COLUMNS`] order.
    pub fn to_array(&self) -> [f32; 9] {
        [
            self.total,
            self.occupancy,
            self.objectness,
            self.graspness,
            self.view,
            self.view_refined,
            self.score,
            self.width,
            self.rank,
        ]
    }

    /// The values from [`Self::to_array`] order.
    pub fn from_array(m: [f32; 9]) -> Self {
        Self {
            total: m[0],
            occupancy: m[1],
            objectness: m[2],
            graspness: m[3],
            view: m[4],
            view_refined: m[5],
            score: m[6],
            width: m[7],
            rank: m[8],
        }
    }
}

impl LossParts {
    /// The weighted total L = L_o + λ1·L_a + λ2·L_v + λ3·(L_w + L_s) + λ_r·L_r,
    /// with L_v the mean of the views before and after refinement when both
    /// exist.
    pub fn total(&self, w: &LossWeights) -> Result<Tensor> {
        let affordance = (&self.objectness + &self.graspness)?;
        let view = match &self.view_refined {
            Some(refined) => ((&self.view + refined)? * 0.5)?,
            None => self.view.clone(),
        };
        let grasp = (&self.score + &self.width)?;
        let mut total = ((affordance * w.affordance)? + (view * w.view)?)?;
        total = (total + (grasp * w.grasp)?)?;
        if let Some(occupancy) = &self.occupancy {
            total = (total + (occupancy * w.occupancy)?)?;
        }
        if let Some(rank) = &self.rank
            && w.rank > 0.0
        {
            total = (total + (rank * w.rank)?)?;
        }
        Ok(total)
    }

    /// Scalar values for logging (`total` is the weighted sum).
    pub fn values(&self, total: &Tensor) -> Result<LossValues> {
        let scalar = |t: &Tensor| -> Result<f32> { t.to_dtype(DType::F32)?.to_scalar::<f32>() };
        let optional = |t: &Option<Tensor>| -> Result<f32> { t.as_ref().map_or(Ok(0.0), scalar) };
        Ok(LossValues {
            total: scalar(total)?,
            occupancy: optional(&self.occupancy)?,
            objectness: scalar(&self.objectness)?,
            graspness: scalar(&self.graspness)?,
            view: scalar(&self.view)?,
            view_refined: optional(&self.view_refined)?,
            score: scalar(&self.score)?,
            width: scalar(&self.width)?,
            rank: optional(&self.rank)?,
        })
    }
}

/// Temperature of the ranking target on score targets in [0, 1]: a view's
/// best grasp weighs e^(1/0.25) ≈ 55 times its worst positive one.
pub const RANK_TARGET_TEMPERATURE: f32 = 0.25;

/// Temperature of the prediction on ranking values (score × graspness, both
/// regressed towards [0, 1]): a lead of 0.05 is a factor e.
pub const RANK_VALUE_TEMPERATURE: f64 = 0.05;

/// Listwise ranking loss of one view's grasps, KL(p ‖ q) ≥ 0 (ListNet): the
/// target p_i ∝ exp(t_i / τ_t) over the entries with a positive score target
/// t_i (0 elsewhere), the prediction q = softmax(r / τ_r) over all entries of
/// the ranking values r the read-out sorts by. It rewards putting the view's
/// good grasps on top, as the AP counts them, where the score regression
/// weighs every bin alike. `None` when no target is positive (nothing to
/// rank).
pub fn listwise_rank(values: &Tensor, targets: &[f32]) -> Result<Option<Tensor>> {
    let best = targets.iter().copied().fold(0f32, f32::max);
    if best <= 0.0 {
        return Ok(None);
    }
    let mut p: Vec<f64> = targets
        .iter()
        .map(|&t| {
            if t > 0.0 {
                (((t - best) / RANK_TARGET_TEMPERATURE) as f64).exp()
            } else {
                0.0
            }
        })
        .collect();
    let sum: f64 = p.iter().sum();
    p.iter_mut().for_each(|x| *x /= sum);
    let entropy: f64 = p.iter().filter(|&&x| x > 0.0).map(|x| x * x.ln()).sum();
    let p = Tensor::from_vec(p, values.dims(), values.device())?.to_dtype(values.dtype())?;
    let log_q = log_softmax_last(&(values / RANK_VALUE_TEMPERATURE)?)?;
    let cross = (&p * log_q)?.sum_all()?;
    (cross.neg()? + entropy).map(Some)
}

/// Score and width targets of a batch of seeds at their chosen views
/// (spec §3.6), flat `(seeds, 48)`.
#[derive(Clone, Debug, PartialEq)]
pub struct GraspTargets {
    /// s = ln(u_max/μ) / (ln(u_max/u_min) + 1e-6) for valid μ > 0, else 0.
    pub score: Vec<f32>,
    /// 10·width (the network regresses ten times the width).
    pub width: Vec<f32>,
    /// 1 where the score target is positive (the width loss mask).
    pub width_mask: Vec<f32>,
}

/// Builds [`GraspTargets`] from μ and widths (m) at the chosen view of every
/// seed of the batch. μ = 0 means no force closure; entries with width above
/// `max_width` are invalidated first, as GSNet does.
pub fn grasp_targets(mu: &[f32], width: &[f32], max_width: f32) -> GraspTargets {
    let valid = |m: f32, w: f32| m > 0.0 && w <= max_width;
    let mut u_max = 0f32;
    let mut u_min = f32::INFINITY;
    for (&m, &w) in mu.iter().zip(width) {
        if valid(m, w) {
            u_max = u_max.max(m);
            u_min = u_min.min(m);
        }
    }
    let denominator = if u_max > 0.0 {
        (u_max / u_min).ln() + 1e-6
    } else {
        1.0
    };
    let mut targets = GraspTargets {
        score: vec![0.0; mu.len()],
        width: vec![0.0; mu.len()],
        width_mask: vec![0.0; mu.len()],
    };
    for (i, (&m, &w)) in mu.iter().zip(width).enumerate() {
        targets.width[i] = 10.0 * w;
        if valid(m, w) {
            let s = (u_max / m).ln() / denominator;
            targets.score[i] = s;
            if s > 0.0 {
                targets.width_mask[i] = 1.0;
            }
        }
    }
    targets
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Central finite differences of `f` (returning a scalar) at `x`, compared
    /// with the autograd gradient; f64 throughout.
    fn check_gradient(x: &[f64], f: impl Fn(&Tensor) -> Result<Tensor>) {
        let var = Var::from_slice(x, x.len(), &Device::Cpu).unwrap();
        let loss = f(var.as_tensor()).unwrap();
        let grads = loss.backward().unwrap();
        let analytic = grads
            .get(var.as_tensor())
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let eps = 1e-6;
        for i in 0..x.len() {
            let eval = |delta: f64| {
                let mut y = x.to_vec();
                y[i] += delta;
                let t = Tensor::from_slice(&y, y.len(), &Device::Cpu).unwrap();
                f(&t).unwrap().to_scalar::<f64>().unwrap()
            };
            let numeric = (eval(eps) - eval(-eps)) / (2.0 * eps);
            let tolerance = 1e-6 * (1.0 + analytic[i].abs());
            assert!(
                (numeric - analytic[i]).abs() <= tolerance,
                "element {i}: autograd {} vs numeric {numeric}",
                analytic[i]
            );
        }
    }

    fn tensor(values: &[f64]) -> Tensor {
        Tensor::from_slice(values, values.len(), &Device::Cpu).unwrap()
    }

    #[test]
    fn smooth_l1_values_match_the_definition() {
        let pred = tensor(&[0.0, 0.5, 2.0, -3.0]);
        let target = tensor(&[0.0, 0.0, 0.0, 0.0]);
        let got = smooth_l1(&pred, &target, 1.0)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        assert_eq!(got, vec![0.0, 0.125, 1.5, 2.5]);
    }

    #[test]
    fn smooth_l1_gradient_matches_finite_differences() {
        // Points on both sides of β, positive and negative differences.
        let target = tensor(&[0.1, -0.4, 0.0, 1.0, 0.3]);
        check_gradient(&[0.3, 1.2, -2.5, 0.2, 0.31], |x| {
            (smooth_l1(x, &target, 1.0)? * tensor(&[1.0, 2.0, -1.0, 0.5, 3.0]))?.sum_all()
        });
    }

    #[test]
    fn bce_with_logits_matches_the_sigmoid_form_and_is_stable() {
        let xs = [-2.0, 0.0, 3.0, 40.0, -40.0];
        let ys = [0.0, 1.0, 1.0, 0.0, 0.0];
        let got = bce_with_logits(&tensor(&xs), &tensor(&ys))
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        for i in 0..3 {
            let p = 1.0 / (1.0 + (-xs[i]).exp());
            let expected = -(ys[i] * p.ln() + (1.0 - ys[i]) * (1.0 - p).ln());
            assert!(
                (got[i] - expected).abs() < 1e-9 * (1.0 + expected),
                "{i}: {} vs {expected}",
                got[i]
            );
        }
        // Where the sigmoid form overflows: −ln(1 − σ(40)) ≈ 40, −ln(1 − σ(−40)) ≈ e^−40.
        assert!((got[3] - 40.0).abs() < 1e-12);
        assert!((0.0..1e-15).contains(&got[4]));
    }

    #[test]
    fn bce_with_logits_gradient_matches_finite_differences() {
        let target = tensor(&[0.0, 1.0, 1.0, 0.0, 1.0]);
        check_gradient(&[-2.0, 0.3, 3.0, 0.7, -1.1], |x| {
            bce_with_logits(x, &target)?.sum_all()
        });
    }

    #[test]
    fn cross_entropy_matches_the_closed_form() {
        let logits = Tensor::from_slice(&[1.0f64, 2.0, 0.5, -0.5], (2, 2), &Device::Cpu).unwrap();
        let labels = Tensor::from_slice(&[1u32, 0], 2, &Device::Cpu).unwrap();
        let got = cross_entropy(&logits, &labels)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        let row = |a: f64, b: f64, label: usize| {
            let z = [a, b];
            let lse = (a.exp() + b.exp()).ln();
            lse - z[label]
        };
        let expected = (row(1.0, 2.0, 1) + row(0.5, -0.5, 0)) / 2.0;
        assert!((got - expected).abs() < 1e-12);
    }

    #[test]
    fn cross_entropy_gradient_matches_finite_differences() {
        let labels = Tensor::from_slice(&[1u32, 0, 0], 3, &Device::Cpu).unwrap();
        check_gradient(&[1.0, 2.0, 0.5, -0.5, 30.0, -2.0], |x| {
            cross_entropy(&x.reshape((3, 2))?, &labels)
        });
    }

    #[test]
    fn listwise_rank_is_zero_when_the_values_match_the_target_and_grows_when_misordered() {
        let targets = [0.9f32, 0.5, 0.0, 0.2];
        let loss = |values: &[f64]| {
            listwise_rank(&tensor(values), &targets)
                .unwrap()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        // r/τ_r = t/τ_t + c on the positive entries, far below elsewhere: KL = 0.
        let ratio = RANK_VALUE_TEMPERATURE / RANK_TARGET_TEMPERATURE as f64;
        let matching: Vec<f64> = targets
            .iter()
            .map(|&t| {
                if t > 0.0 {
                    ratio * t as f64 + 0.1
                } else {
                    -10.0
                }
            })
            .collect();
        assert!(loss(&matching).abs() < 1e-9, "{}", loss(&matching));
        let ordered = loss(&[0.9, 0.5, 0.0, 0.2]);
        let reversed = loss(&[0.2, 0.5, 0.9, 0.0]);
        assert!(
            ordered > 0.0 && ordered < reversed,
            "{ordered} vs {reversed}"
        );
        // Only differences count: shifting every value changes nothing.
        assert!((loss(&[1.9, 1.5, 1.0, 1.2]) - ordered).abs() < 1e-9);
        assert!(
            listwise_rank(&tensor(&[0.3, 0.1]), &[0.0, 0.0])
                .unwrap()
                .is_none(),
            "no positive target, nothing to rank"
        );
    }

    #[test]
    fn listwise_rank_gradient_matches_finite_differences() {
        let targets = [0.9f32, 0.0, 0.4, 0.05, 0.0];
        check_gradient(&[0.2, 0.7, 0.05, 0.3, -0.4], |x| {
            Ok(listwise_rank(x, &targets)?.unwrap())
        });
    }

    #[test]
    fn masked_mean_ignores_masked_entries_and_handles_empty_masks() {
        let v = tensor(&[1.0, 2.0, 3.0, 4.0]);
        let m = tensor(&[1.0, 0.0, 1.0, 0.0]);
        assert_eq!(
            masked_mean(&v, &m).unwrap().to_scalar::<f64>().unwrap(),
            2.0
        );
        let none = tensor(&[0.0; 4]);
        assert_eq!(
            masked_mean(&v, &none).unwrap().to_scalar::<f64>().unwrap(),
            0.0
        );
    }

    #[test]
    fn total_applies_the_paper_weights() {
        let s = |v: f64| Tensor::new(v, &Device::Cpu).unwrap();
        let parts = LossParts {
            occupancy: Some(s(0.5)),
            objectness: s(0.1),
            graspness: s(0.2),
            view: s(0.01),
            view_refined: Some(s(0.03)),
            score: s(0.04),
            width: s(0.06),
            rank: Some(s(2.0)),
        };
        let total = parts
            .total(&LossWeights::default())
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        let expected = 0.5 + 10.0 * 0.3 + 100.0 * 0.02 + 10.0 * 0.1;
        assert!((total - expected).abs() < 1e-12, "{total} vs {expected}");
        let ranked = LossWeights {
            rank: 0.05,
            ..LossWeights::default()
        };
        let total = parts.total(&ranked).unwrap().to_scalar::<f64>().unwrap();
        assert!((total - (expected + 0.05 * 2.0)).abs() < 1e-12, "{total}");
        let ablation = LossParts {
            occupancy: None,
            view_refined: None,
            ..parts
        };
        let total = ablation
            .total(&LossWeights::default())
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((total - (10.0 * 0.3 + 100.0 * 0.01 + 10.0 * 0.1)).abs() < 1e-12);
    }

    #[test]
    fn an_unweighted_ranking_term_leaves_the_written_weights_as_before() {
        // A run's identity holds its weights: the earlier runs' must still match.
        let paper = serde_json::to_value(LossWeights::default()).unwrap();
        assert_eq!(
            paper,
            serde_json::json!({"occupancy": 1.0, "affordance": 10.0, "view": 100.0, "grasp": 10.0})
        );
        let back: LossWeights = serde_json::from_value(paper).unwrap();
        assert_eq!(back, LossWeights::default());
        let ranked = LossWeights {
            rank: 0.05,
            ..LossWeights::default()
        };
        assert_eq!(serde_json::to_value(ranked).unwrap()["rank"], 0.05);
    }

    #[test]
    fn grasp_targets_follow_the_normalised_log_form() {
        // μ 0.2 is the best (smallest) valid value, 0.8 the largest; 0.5 with
        // a too-wide opening and μ = 0 are invalid.
        let mu = [0.2, 0.8, 0.4, 0.0, 0.5];
        let width = [0.05, 0.04, 0.03, 0.02, 0.11];
        let t = grasp_targets(&mu, &width, 0.1);
        let d = (0.8f32 / 0.2).ln() + 1e-6;
        assert!((t.score[0] - (4.0f32).ln() / d).abs() < 1e-6);
        assert_eq!(t.score[1], 0.0, "μ = u_max gets score 0");
        assert!((t.score[2] - (2.0f32).ln() / d).abs() < 1e-6);
        assert_eq!(t.score[3], 0.0);
        assert_eq!(t.score[4], 0.0, "too wide is invalid");
        assert_eq!(t.width_mask, vec![1.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(t.width[0], 0.5);
        let empty = grasp_targets(&[0.0; 3], &[0.01; 3], 0.1);
        assert!(
            empty
                .score
                .iter()
                .chain(&empty.width_mask)
                .all(|&v| v == 0.0)
        );
    }
}
