//! Results of a sweep as the thesis shows them: `table.md` and `table.csv` (mean +- std over
//! seeds of each named metric's last value, the best and the indistinguishable in bold, the
//! thesis' value beside ours) and learning-curve SVGs (mean with a +- std band over seeds,
//! one panel per env).

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::experiment::{Best, Cell, Experiment, MetricSpec, Panels};
use crate::stats::{Summary, bold_marks, summarize, welch};

mod figure;
mod table;

pub use figure::*;
pub use table::*;

/// One run's metrics.csv, column by column.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Curves {
    pub columns: BTreeMap<String, Vec<f64>>,
}

impl Curves {
    /// Parses metrics.csv text (its header names the columns).
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().ok_or("empty metrics")?.split(',').collect();
        let mut columns: Vec<Vec<f64>> = vec![Vec::new(); header.len()];
        for (i, line) in lines.enumerate() {
            let values: Vec<&str> = line.split(',').collect();
            if values.len() != header.len() {
                return Err(format!(
                    "row {}: {} values, header {}",
                    i + 1,
                    values.len(),
                    header.len()
                ));
            }
            for (c, v) in columns.iter_mut().zip(values) {
                c.push(v.parse().unwrap_or(f64::NAN));
            }
        }
        Ok(Self {
            columns: header.into_iter().map(String::from).zip(columns).collect(),
        })
    }

    pub fn read(path: &Path) -> Result<Self, String> {
        let text = read_text(path)?;
        Self::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    pub fn last(&self, column: &str) -> Option<f64> {
        self.columns.get(column)?.last().copied()
    }

    pub fn len(&self) -> usize {
        self.columns.values().next().map_or(0, Vec::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A metrics file as text: `metrics.csv`, or a sweep's gzip-compressed `metrics.csv.gz`.
pub fn read_text(path: &Path) -> Result<String, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if path.extension().is_some_and(|e| e == "gz") {
        let mut text = String::new();
        flate2::read::GzDecoder::new(&bytes[..])
            .read_to_string(&mut text)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(text)
    } else {
        String::from_utf8(bytes).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// Writes `metrics.csv` gzip-compressed.
pub fn gzip_file(from: &Path, to: &Path) -> std::io::Result<()> {
    let text = std::fs::read(from)?;
    let tmp = to.with_extension("gz.tmp");
    let mut encoder =
        flate2::write::GzEncoder::new(std::fs::File::create(&tmp)?, flate2::Compression::best());
    encoder.write_all(&text)?;
    encoder.finish()?.sync_all()?;
    std::fs::rename(tmp, to)
}

#[cfg(test)]
mod tests;
