//! Grasp non-maximum suppression exactly as graspnetAPI / `grasp_nms` runs it
//! before evaluation (graspnet-spec §5 step 2): sort by score (descending),
//! then each surviving grasp removes every later grasp that is both closer
//! than 0.03 m in translation and closer than 30° in rotation, with strict
//! inequalities and the trace clipped to [−1, 3].

use super::Grasp;

/// NMS thresholds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NmsConfig {
    /// Translation threshold (m); suppress when `|t_i − t_j| < translation`.
    pub translation: f32,
    /// Rotation threshold (rad); suppress when the relative angle is `< rotation`.
    pub rotation: f32,
}

impl Default for NmsConfig {
    /// The evaluation's 0.03 m and 30° (π/6).
    fn default() -> Self {
        Self {
            translation: 0.03,
            rotation: std::f32::consts::FRAC_PI_6,
        }
    }
}

/// Relative rotation angle between two grasps:
/// `arccos((tr(R_a R_bᵀ) − 1) / 2)` with the trace clipped to [−1, 3].
#[inline]
pub fn rotation_angle_between(a: &Grasp, b: &Grasp) -> f32 {
    // tr(R_a R_bᵀ) is the sum of the element-wise products.
    let trace = a.rotation.component_mul(&b.rotation).sum().clamp(-1.0, 3.0);
    ((trace - 1.0) / 2.0).acos()
}

/// Indices of the grasps kept by NMS, best score first. Scores compare with
/// `total_cmp` (a NaN score sorts above +∞, as `total_cmp` orders it); equal
/// scores keep their input order.
pub fn grasp_nms(grasps: &[Grasp], config: &NmsConfig) -> Vec<usize> {
    select(grasps, config, usize::MAX, |_| true).kept
}

/// What [`select`] did with each grasp.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Selection {
    /// Kept, best first.
    pub kept: Vec<usize>,
    /// Within the thresholds of a kept grasp (never shown to `accept`).
    pub suppressed: usize,
    /// Refused by `accept`.
    pub refused: usize,
    /// Not visited: `max_kept` grasps were kept before them.
    pub unvisited: usize,
}

/// NMS among the grasps `accept` takes, stopping at `max_kept`: best score
/// first (the order of [`grasp_nms`]), a grasp within the thresholds of a
/// kept one is suppressed, any other is kept if `accept` takes it. The kept
/// grasps are those of "drop what `accept` refuses, then NMS, then the best
/// `max_kept`", but `accept` (e.g. a collision check) runs only on grasps
/// that NMS would keep and only until `max_kept` are kept.
pub fn select(
    grasps: &[Grasp],
    config: &NmsConfig,
    max_kept: usize,
    mut accept: impl FnMut(&Grasp) -> bool,
) -> Selection {
    let mut order: Vec<usize> = (0..grasps.len()).collect();
    order.sort_by(|&i, &j| grasps[j].score.total_cmp(&grasps[i].score));
    let mut selection = Selection::default();
    let t2 = config.translation * config.translation;
    'candidates: for (visited, &j) in order.iter().enumerate() {
        if selection.kept.len() >= max_kept {
            selection.unvisited = order.len() - visited;
            break;
        }
        let g = &grasps[j];
        for &i in &selection.kept {
            let k = &grasps[i];
            if (k.translation - g.translation).norm_squared() < t2
                && rotation_angle_between(k, g) < config.rotation
            {
                selection.suppressed += 1;
                continue 'candidates;
            }
        }
        if accept(g) {
            selection.kept.push(j);
        } else {
            selection.refused += 1;
        }
    }
    selection
}

/// The grasps kept by NMS, best first.
pub fn nms_grasps(grasps: &[Grasp], config: &NmsConfig) -> Vec<Grasp> {
    grasp_nms(grasps, config)
        .into_iter()
        .map(|i| grasps[i])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vector3;
    use crate::grasp::views::rotation_from_approach;

    fn grasp(score: f32, t: [f32; 3], angle_deg: f32) -> Grasp {
        Grasp {
            score,
            translation: Vector3::from(t),
            rotation: rotation_from_approach(&Vector3::z(), angle_deg.to_radians()),
            ..Grasp::default()
        }
    }

    #[test]
    fn keeps_the_right_grasps_on_a_hand_made_case() {
        let grasps = [
            grasp(0.5, [0.0, 0.0, 0.5], 0.0), // 0: suppressed by 1 (close, same rotation)
            grasp(0.9, [0.01, 0.0, 0.5], 0.0), // 1: best, kept
            grasp(0.8, [0.01, 0.0, 0.5], 45.0), // 2: same place but 45° away: kept
            grasp(0.7, [0.05, 0.0, 0.5], 0.0), // 3: 4 cm from 1: kept
            grasp(0.6, [0.03, 0.0, 0.5], 40.0), // 4: 2 cm from 2 and 5° from it: suppressed by 2
            grasp(0.4, [0.045, 0.0, 0.5], 0.0), // 5: 3.5 cm from 1 but 0.5 cm from 3: suppressed by 3
            grasp(0.3, [0.01, 0.02, 0.5], 90.0), // 6: 2 cm from 1 and 2 but 90° / 45° away: kept
        ];
        let kept = grasp_nms(&grasps, &NmsConfig::default());
        assert_eq!(&kept[..4], &[1, 2, 3, 6]);
        assert_eq!(kept.len(), 4);
        assert_eq!(nms_grasps(&grasps, &NmsConfig::default())[0].score, 0.9);
    }

    #[test]
    fn select_equals_refusing_first_then_nms_then_the_best_few() {
        let grasps: Vec<Grasp> = (0..40)
            .map(|i| {
                let f = i as f32;
                grasp(
                    (f * 0.37).sin(),
                    [0.01 * (f % 7.0), 0.008 * (f % 5.0), 0.5],
                    13.0 * f,
                )
            })
            .collect();
        let refuses = |g: &Grasp| g.translation.x > 0.035;
        let config = NmsConfig::default();
        let accepted: Vec<usize> = (0..grasps.len())
            .filter(|&i| !refuses(&grasps[i]))
            .collect();
        let subset: Vec<Grasp> = accepted.iter().map(|&i| grasps[i]).collect();
        let reference: Vec<usize> = grasp_nms(&subset, &config)
            .into_iter()
            .map(|i| accepted[i])
            .collect();
        assert!(reference.len() > 6, "{}", reference.len());
        for max_kept in [1, 6, usize::MAX] {
            let mut asked = 0;
            let got = select(&grasps, &config, max_kept, |g| {
                asked += 1;
                !refuses(g)
            });
            let expected = &reference[..reference.len().min(max_kept)];
            assert_eq!(got.kept, expected, "max_kept {max_kept}");
            assert_eq!(asked, got.kept.len() + got.refused);
            let total = got.kept.len() + got.suppressed + got.refused + got.unvisited;
            assert_eq!(total, grasps.len());
        }
        // Stopping early asks about fewer grasps.
        let mut asked = 0;
        select(&grasps, &config, 1, |_| {
            asked += 1;
            true
        });
        assert_eq!(asked, 1);
    }

    #[test]
    fn thresholds_are_strict() {
        // Exactly 30° apart at the same point: not suppressed (strict <).
        let a = grasp(1.0, [0.0, 0.0, 0.5], 0.0);
        let b = Grasp {
            score: 0.5,
            rotation: a.rotation
                * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 30.0f32.to_radians())
                    .into_inner(),
            ..a
        };
        let angle = rotation_angle_between(&a, &b);
        assert!((angle - std::f32::consts::FRAC_PI_6).abs() < 1e-3);
        let just_inside = NmsConfig {
            rotation: angle + 1e-4,
            ..NmsConfig::default()
        };
        let just_outside = NmsConfig {
            rotation: angle,
            ..NmsConfig::default()
        };
        assert_eq!(grasp_nms(&[a, b], &just_inside), vec![0]);
        assert_eq!(grasp_nms(&[a, b], &just_outside), vec![0, 1]);
    }
}
