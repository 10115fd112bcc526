//! GraspNet AP bookkeeping (spec §5 steps 4 and 7, "Aggregate"): the per-object
//! top-10 / pooled top-50 selection, precision@k with denominator k, and the
//! mean over views, k = 1..50 and μ ∈ {0.2, …, 1.2}.

/// Friction coefficients of the force-closure test, ascending.
pub const FRICTION_STEPS: [f32; 6] = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2];
/// Precision is measured at k = 1..=TOP_K.
pub const TOP_K: usize = 50;
/// At most this many grasps per object enter the ranking.
pub const PER_OBJECT: usize = 10;

/// Quality of a grasp that collides, is empty or is not force closure at 1.2.
pub const FAILED: f32 = -1.0;

/// Indices of the grasps that enter the ranking, best first.
///
/// `scores` and `objects` describe grasps after NMS. Per object the 10 best
/// are kept; then s50 is the score at rank min(50, n) of that pooled set, and
/// every kept grasp with score ≥ s50 stays (ties can give more than 50).
pub fn select_ranked(scores: &[f32], objects: &[u16]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut per_object = std::collections::HashMap::<u16, usize>::new();
    let kept: Vec<usize> = order
        .into_iter()
        .filter(|&i| {
            let n = per_object.entry(objects[i]).or_insert(0);
            *n += 1;
            *n <= PER_OBJECT
        })
        .collect();
    if kept.is_empty() {
        return kept;
    }
    let s50 = scores[kept[kept.len().min(TOP_K) - 1]];
    kept.into_iter().filter(|&i| scores[i] >= s50).collect()
}

/// Precision@k for k = 1..=50 at each μ of [`FRICTION_STEPS`], for one view.
/// `qualities` are the ranked grasps' qualities, best score first.
pub fn view_precision(qualities: &[f32]) -> [[f32; FRICTION_STEPS.len()]; TOP_K] {
    let mut out = [[0.0; FRICTION_STEPS.len()]; TOP_K];
    for (m, &mu) in FRICTION_STEPS.iter().enumerate() {
        let mut good = 0usize;
        for k in 1..=TOP_K {
            if let Some(&q) = qualities.get(k - 1)
                && q > 0.0
                && q <= mu + 1e-6
            {
                good += 1;
            }
            out[k - 1][m] = good as f32 / k as f32;
        }
    }
    out
}

/// Running mean of view precisions: AP, AP_μ.
#[derive(Clone, Debug)]
pub struct ApAccumulator {
    sum: [[f64; FRICTION_STEPS.len()]; TOP_K],
    views: usize,
}

impl Default for ApAccumulator {
    fn default() -> Self {
        Self {
            sum: [[0.0; FRICTION_STEPS.len()]; TOP_K],
            views: 0,
        }
    }
}

impl ApAccumulator {
    /// Adds one view's precision table.
    pub fn add(&mut self, precision: &[[f32; FRICTION_STEPS.len()]; TOP_K]) {
        for (row, add) in self.sum.iter_mut().zip(precision) {
            for (s, p) in row.iter_mut().zip(add) {
                *s += *p as f64;
            }
        }
        self.views += 1;
    }

    /// Merges another accumulator.
    pub fn merge(&mut self, other: &Self) {
        for (row, add) in self.sum.iter_mut().zip(&other.sum) {
            for (s, p) in row.iter_mut().zip(add) {
                *s += p;
            }
        }
        self.views += other.views;
    }

    /// Views added so far.
    pub fn views(&self) -> usize {
        self.views
    }

    /// AP at one friction coefficient (percent), mean over views and k.
    pub fn ap_at(&self, mu: f32) -> f64 {
        let Some(m) = FRICTION_STEPS.iter().position(|&f| (f - mu).abs() < 1e-6) else {
            return f64::NAN;
        };
        if self.views == 0 {
            return 0.0;
        }
        let total: f64 = self.sum.iter().map(|row| row[m]).sum();
        100.0 * total / (self.views * TOP_K) as f64
    }

    /// AP (percent): the mean over all six μ as well.
    pub fn ap(&self) -> f64 {
        FRICTION_STEPS.iter().map(|&mu| self.ap_at(mu)).sum::<f64>() / FRICTION_STEPS.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_most_ten_per_object_then_top_fifty_with_ties() {
        // Object 1 has 15 grasps scored 100..86, object 2 has 3 scored 50..48.
        let mut scores: Vec<f32> = (0..15).map(|i| 100.0 - i as f32).collect();
        scores.extend([50.0, 49.0, 48.0]);
        let mut objects = vec![1u16; 15];
        objects.extend([2, 2, 2]);
        let ranked = select_ranked(&scores, &objects);
        assert_eq!(ranked.len(), 13);
        assert_eq!(&ranked[..10], &(0..10).collect::<Vec<_>>()[..]);
        assert_eq!(&ranked[10..], &[15, 16, 17]);
        // 60 objects with one grasp each, and two tied at rank 50: 51 survive.
        let mut scores: Vec<f32> = (0..60).map(|i| 100.0 - i as f32).collect();
        scores[50] = scores[49];
        let objects: Vec<u16> = (0..60).map(|i| i as u16).collect();
        assert_eq!(select_ranked(&scores, &objects).len(), 51);
    }

    #[test]
    fn ap_of_a_hand_made_view() {
        // Three ranked grasps: q = 0.2 (good everywhere), failed, q = 0.8.
        let p = view_precision(&[0.2, FAILED, 0.8]);
        // μ = 0.2: one good grasp, precision@k = 1/k for every k.
        assert_eq!(p[0][0], 1.0);
        assert_eq!(p[1][0], 0.5);
        assert!((p[49][0] - 1.0 / 50.0).abs() < 1e-7);
        // μ = 0.8: good at ranks 1 and 3: precision@3 = 2/3, @50 = 2/50.
        assert!((p[2][3] - 2.0 / 3.0).abs() < 1e-6);
        assert!((p[49][3] - 0.04).abs() < 1e-7);
        let mut acc = ApAccumulator::default();
        acc.add(&p);
        // Hand computation: AP_0.2 = mean_k 1/k; AP_0.8 = (1 + 1/2 + Σ_{k≥3} 2/k)/50.
        let h: f64 = (1..=50).map(|k| 1.0 / k as f64).sum();
        assert!((acc.ap_at(0.2) - 100.0 * h / 50.0).abs() < 1e-4);
        let ap08 = (1.0 + 0.5 + (3..=50).map(|k| 2.0 / k as f64).sum::<f64>()) / 50.0;
        assert!((acc.ap_at(0.8) - 100.0 * ap08).abs() < 1e-4);
        // A second, empty view halves everything.
        acc.add(&view_precision(&[]));
        assert!((acc.ap_at(0.8) - 50.0 * ap08).abs() < 1e-4);
        assert_eq!(acc.views(), 2);
    }
}
