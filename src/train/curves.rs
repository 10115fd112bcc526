//! `occugrasp train --plot`: the loss curves of a run directory as a PNG.

use std::path::{Path, PathBuf};

use super::log::read_series;
use super::plot::{self, Series};

/// Training terms drawn (the rest of the CSV columns are bookkeeping).
const PLOTTED: [&str; 8] = [
    "total",
    "occupancy",
    "objectness",
    "graspness",
    "view",
    "view_refined",
    "score",
    "width",
];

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::log::CsvLog;
    use crate::train::trainer::loss_header;

    #[test]
    fn plots_a_run_directory() {
        let dir = std::env::temp_dir().join(format!("occugrasp-curves-{}", std::process::id()));
        let mut log = CsvLog::open(&dir.join("losses.csv"), &loss_header(), None).unwrap();
        for step in 1..=30u64 {
            let total = 10.0 / step as f64;
            log.row(
                step,
                &[0.0, 1e-3, 1.2, total, 0.5, 0.7, 0.2, 0.01, 0.0, 0.1, 0.05],
            )
            .unwrap();
        }
        let mut validation =
            CsvLog::open(&dir.join("validation.csv"), &["step", "ap", "iou"], None).unwrap();
        validation.row(30, &[0.1, 0.3]).unwrap();
        let out = plot_run(&dir, None).unwrap();
        assert_eq!(out, dir.join("curves.png"));
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
