//! `occugrasp train --plot`: the loss curves of a run directory as a PNG, and
//! the final losses a model card quotes.

use std::path::{Path, PathBuf};

use super::log::read_series;
use super::loss::LossValues;
use super::plot::{self, Series};

/// Training terms drawn (the rest of the CSV columns are bookkeeping).
const PLOTTED: [&str; 9] = LossValues::COLUMNS;

/// Reads `dir/losses.csv` (and `dir/validation.csv` when present), draws the
/// smoothed loss terms and the validation figures, and writes `out`
/// (default `dir/curves.png`). Returns the path written.
pub fn plot_run(dir: &Path, out: Option<&Path>) -> anyhow::Result<PathBuf> {
    let losses = read_series(&dir.join("losses.csv"))?;
    let steps = losses.first().map_or(0, |s| s.points.len());
    let window = (steps / 50).clamp(1, 200);
    let plotted: Vec<Series> = losses
        .into_iter()
        .filter(|s| PLOTTED.contains(&s.name.as_str()))
        .filter(|s| s.points.iter().any(|p| p.1 > 0.0))
        .map(|s| Series {
            points: plot::smooth(&s.points, window),
            name: s.name,
        })
        .collect();
    let validation_path = dir.join("validation.csv");
    let validation = if validation_path.exists() {
        read_series(&validation_path)?
    } else {
        Vec::new()
    };
    let title = format!(
        "{} (mean of {window} steps)",
        dir.file_name()
            .map_or("run".into(), |n| n.to_string_lossy())
    );
    let canvas = plot::render(&plotted, &validation, &title);
    let out = out.map_or_else(|| dir.join("curves.png"), Path::to_path_buf);
    canvas.save_png(&out)?;
    Ok(out)
}

/// Steps the final losses average over.
pub const FINAL_LOSS_STEPS: usize = 50;

/// Loss terms averaged over the last rows of a run's log.
pub struct FinalLosses {
    pub first_step: f64,
    pub last_step: f64,
    /// `(term, mean)` for each plotted term.
    pub means: Vec<(String, f64)>,
}

/// The plotted loss terms of `dir/losses.csv` averaged over its last `steps` rows.
pub fn final_losses(dir: &Path, steps: usize) -> anyhow::Result<FinalLosses> {
    let losses = read_series(&dir.join("losses.csv"))?;
    let mut out = FinalLosses {
        first_step: f64::NAN,
        last_step: f64::NAN,
        means: Vec::new(),
    };
    for s in losses.iter().filter(|s| PLOTTED.contains(&s.name.as_str())) {
        let tail = &s.points[s.points.len().saturating_sub(steps)..];
        anyhow::ensure!(!tail.is_empty(), "{}: no loss rows", dir.display());
        (out.first_step, out.last_step) = (tail[0].0, tail[tail.len() - 1].0);
        let mean = tail.iter().map(|p| p.1).sum::<f64>() / tail.len() as f64;
        out.means.push((s.name.clone(), mean));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::log::CsvLog;
    use crate::train::trainer::loss_header;

    #[test]
    fn plots_a_run_directory() {
        let dir = std::env::temp_dir().join(format!("occugrasp-curves-{}", std::process::id()));
        let mut log = CsvLog::open(&dir.join("losses.csv"), &loss_header(true), None).unwrap();
        for step in 1..=30u64 {
            let total = 10.0 / step as f64;
            log.row(
                step,
                &[
                    0.0, 1e-3, 1.2, total, 0.5, 0.7, 0.2, 0.01, 0.0, 0.1, 0.05, 0.3,
                ],
            )
            .unwrap();
        }
        let mut validation =
            CsvLog::open(&dir.join("validation.csv"), &["step", "ap", "iou"], None).unwrap();
        validation.row(30, &[0.1, 0.3]).unwrap();
        let out = plot_run(&dir, None).unwrap();
        assert_eq!(out, dir.join("curves.png"));
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
        let last4 = final_losses(&dir, 4).unwrap();
        assert_eq!((last4.first_step, last4.last_step), (27.0, 30.0));
        let means = last4.means;
        let total = means.iter().find(|(n, _)| n == "total").unwrap().1;
        let expected = (27..=30).map(|s| 10.0 / s as f64).sum::<f64>() / 4.0;
        assert!((total - expected).abs() < 1e-6, "{total} vs {expected}");
        assert_eq!(means.len(), PLOTTED.len());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
