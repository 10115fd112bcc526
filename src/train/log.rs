//! CSV logs of a run (one row per step for the losses, one per validation),
//! resumable: reopening a log at step s drops the rows after s, which a run
//! killed after its last checkpoint had written, so the file always matches
//! the checkpoint it continues from.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::plot::Series;

/// An append-only CSV with a fixed header whose first column is the step.
pub struct CsvLog {
    path: PathBuf,
    writer: BufWriter<File>,
    columns: usize,
}

impl CsvLog {
    /// Opens `path` for appending rows after `resume_step` (rows with a larger
    /// step are dropped), creating it with `header` when it does not exist.
    /// `resume_step` = None starts a fresh file.
    pub fn open(path: &Path, header: &[&str], resume_step: Option<u64>) -> anyhow::Result<Self> {
        anyhow::ensure!(
            header.first() == Some(&"step"),
            "the first column must be `step`"
        );
        let header_line = header.join(",");
        let mut kept = vec![header_line.clone()];
        if let (Some(limit), true) = (resume_step, path.exists()) {
            let file = File::open(path).with_context(|| format!("reading {}", path.display()))?;
            let mut lines = BufReader::new(file).lines();
            let existing = lines.next().transpose()?.unwrap_or_default();
            anyhow::ensure!(
                existing == header_line,
                "{} has header `{existing}`, expected `{header_line}`",
                path.display()
            );
            for line in lines {
                let line = line?;
                let step: Option<u64> = line.split(',').next().and_then(|s| s.parse().ok());
                if step.is_some_and(|s| s <= limit) {
                    kept.push(line);
                }
            }
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let mut text = kept.join("\n");
        text.push('\n');
        super::checkpoint::write_atomically(path, |tmp| Ok(std::fs::write(tmp, text)?))?;
        let file = OpenOptions::new().append(true).open(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            columns: header.len(),
        })
    }

    /// Appends one row (step first) and flushes it.
    pub fn row(&mut self, step: u64, values: &[f64]) -> anyhow::Result<()> {
        anyhow::ensure!(
            values.len() + 1 == self.columns,
            "{}: row of {} values",
            self.path.display(),
            values.len()
        );
        let mut line = step.to_string();
        for v in values {
            line.push(',');
            line.push_str(&format!("{v:.6e}"));
        }
        writeln!(self.writer, "{line}")?;
        self.writer.flush()?;
        Ok(())
    }
}

/// Reads a CSV written by [`CsvLog`] as one series per column (x = step).
pub fn read_series(path: &Path) -> anyhow::Result<Vec<Series>> {
    let file = File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = BufReader::new(file).lines();
    let header = lines
        .next()
        .transpose()?
        .with_context(|| format!("{} is empty", path.display()))?;
    let mut series: Vec<Series> = header
        .split(',')
        .skip(1)
        .map(|name| Series {
            name: name.to_string(),
            points: Vec::new(),
        })
        .collect();
    for (number, line) in lines.enumerate() {
        let line = line?;
        let mut fields = line.split(',');
        let step: f64 = fields
            .next()
            .and_then(|s| s.parse().ok())
            .with_context(|| format!("{} line {}: bad step", path.display(), number + 2))?;
        for (s, field) in series.iter_mut().zip(fields) {
            if let Ok(v) = field.parse::<f64>() {
                s.points.push((step, v));
            }
        }
    }
    Ok(series)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resuming_drops_rows_after_the_checkpoint_step() {
        let path = std::env::temp_dir().join(format!("occugrasp-log-{}.csv", std::process::id()));
        let header = ["step", "a", "b"];
        let mut log = CsvLog::open(&path, &header, None).unwrap();
        for step in 1..=5 {
            log.row(step, &[step as f64, 2.0 * step as f64]).unwrap();
        }
        drop(log);
        let mut log = CsvLog::open(&path, &header, Some(3)).unwrap();
        log.row(4, &[40.0, 80.0]).unwrap();
        drop(log);
        let series = read_series(&path).unwrap();
        assert_eq!(series.len(), 2);
        assert_eq!(
            series[0].points,
            vec![(1.0, 1.0), (2.0, 2.0), (3.0, 3.0), (4.0, 40.0)]
        );
        assert!(
            CsvLog::open(&path, &["step", "other"], Some(3)).is_err(),
            "header mismatch is an error"
        );
        std::fs::remove_file(path).unwrap();
    }
}
