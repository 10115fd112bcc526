//! Local occupancy IoU and F1 (the paper's occupancy metrics): a query voxel is
//! predicted occupied when p > 0.5 and compared with exact ground truth at its
//! centre. Counts are pooled over all scored views of a split.

/// Confusion counts over query voxels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OccupancyCounts {
    /// Predicted occupied and occupied.
    pub true_positive: u64,
    /// Predicted occupied, free.
    pub false_positive: u64,
    /// Predicted free, occupied.
    pub false_negative: u64,
    /// Predicted free and free.
    pub true_negative: u64,
}

impl OccupancyCounts {
    /// Adds one voxel.
    pub fn add(&mut self, probability: f32, occupied: bool) {
        match (probability > 0.5, occupied) {
            (true, true) => self.true_positive += 1,
            (true, false) => self.false_positive += 1,
            (false, true) => self.false_negative += 1,
            (false, false) => self.true_negative += 1,
        }
    }

    /// Adds another set of counts.
    pub fn merge(&mut self, other: &Self) {
        self.true_positive += other.true_positive;
        self.false_positive += other.false_positive;
        self.false_negative += other.false_negative;
        self.true_negative += other.true_negative;
    }

    /// Voxels counted.
    pub fn total(&self) -> u64 {
        self.true_positive + self.false_positive + self.false_negative + self.true_negative
    }

    /// TP / (TP + FP + FN); 0 when nothing is occupied in either.
    pub fn iou(&self) -> f64 {
        let d = self.true_positive + self.false_positive + self.false_negative;
        if d == 0 {
            0.0
        } else {
            self.true_positive as f64 / d as f64
        }
    }

    /// The IoU of the trivial predictor that calls every query voxel
    /// occupied: the occupied fraction of the regions. A model's IoU means
    /// something only above this.
    pub fn all_occupied_iou(&self) -> f64 {
        let occupied = self.true_positive + self.false_negative;
        if self.total() == 0 {
            0.0
        } else {
            occupied as f64 / self.total() as f64
        }
    }

    /// 2TP / (2TP + FP + FN); 0 when nothing is occupied in either.
    pub fn f1(&self) -> f64 {
        let d = 2 * self.true_positive + self.false_positive + self.false_negative;
        if d == 0 {
            0.0
        } else {
            2.0 * self.true_positive as f64 / d as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_and_f1_by_hand() {
        let mut c = OccupancyCounts::default();
        for (p, occ) in [
            (0.9, true),
            (0.6, true),
            (0.7, false),
            (0.2, true),
            (0.1, false),
            (0.5, true),
        ] {
            c.add(p, occ);
        }
        // TP 2, FP 1, FN 2 (0.2 and exactly 0.5 are "free"), TN 1.
        assert_eq!(
            (
                c.true_positive,
                c.false_positive,
                c.false_negative,
                c.true_negative
            ),
            (2, 1, 2, 1)
        );
        assert!((c.iou() - 2.0 / 5.0).abs() < 1e-12);
        assert!((c.f1() - 4.0 / 7.0).abs() < 1e-12);
        // 4 of the 6 voxels are occupied.
        assert!((c.all_occupied_iou() - 4.0 / 6.0).abs() < 1e-12);
    }
}
