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

/// Okabe and Ito's colour-blind-safe set (yellow left out: too faint on white), then
/// plotters' 99 for further curves.
const CURVE_COLORS: [(u8, u8, u8); 7] = [
    (0, 114, 178),
    (213, 94, 0),
    (0, 158, 115),
    (204, 121, 167),
    (86, 180, 233),
    (230, 159, 0),
    (0, 0, 0),
];

fn curve_color(i: usize) -> RGBAColor {
    match CURVE_COLORS.get(i) {
        Some(&(r, g, b)) => RGBColor(r, g, b).to_rgba(),
        None => Palette99::pick(i).to_rgba(),
    }
}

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
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let text = if path.extension().is_some_and(|e| e == "gz") {
            let mut text = String::new();
            flate2::read::GzDecoder::new(&bytes[..])
                .read_to_string(&mut text)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            text
        } else {
            String::from_utf8(bytes).map_err(|e| format!("{}: {e}", path.display()))?
        };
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

/// The table: per metric, row and env, the summary over seeds and its marks.
#[derive(Clone, Debug, PartialEq)]
pub struct TableCell {
    pub summary: Option<Summary>,
    pub bold: bool,
    pub thesis: Option<[f64; 2]>,
    /// Welch's two-sided p of ours against the thesis' mean +- std over the experiment's
    /// `thesis_runs` (default: its `seeds`).
    pub thesis_p: Option<f64>,
    /// Seeds above the metric's `above` threshold.
    pub above: Option<usize>,
}

pub struct Table {
    pub rows: Vec<String>,
    pub envs: Vec<String>,
    /// Per metric of the experiment, `[row][env]`.
    pub cells: Vec<Vec<Vec<TableCell>>>,
    /// The course of the runs, laid out as `cells` (empty where the metric asks for none).
    pub course: Vec<Vec<Vec<Course>>>,
}

/// A cell's runs over their course, as the metric's `at`, `window` and `first_above` ask.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Course {
    /// Per `at` iteration, over the seeds that got there.
    pub at: Vec<Option<Summary>>,
    /// Each seed's mean over its last `window` iterations, summarised over seeds.
    pub window: Option<Summary>,
    /// The first iteration above `first_above` of each seed that got there, and how many
    /// seeds there are.
    pub first_above: Option<(Vec<u64>, usize)>,
}

impl Course {
    fn of(metric: &MetricSpec, series: &[&Vec<f64>]) -> Self {
        let at = metric
            .at
            .iter()
            .map(|&it| {
                let values: Vec<f64> = series
                    .iter()
                    .filter_map(|s| s.get(it as usize).copied())
                    .collect();
                (!values.is_empty()).then(|| summarize(&values))
            })
            .collect();
        let window = metric.window.and_then(|w| {
            let means: Vec<f64> = series
                .iter()
                .filter(|s| !s.is_empty())
                .map(|s| {
                    let tail = &s[s.len().saturating_sub(w as usize)..];
                    tail.iter().sum::<f64>() / tail.len() as f64
                })
                .collect();
            (!means.is_empty()).then(|| summarize(&means))
        });
        let first_above = metric.first_above.map(|x| {
            let firsts = series
                .iter()
                .filter_map(|s| s.iter().position(|&v| v > x).map(|i| i as u64))
                .collect();
            (firsts, series.len())
        });
        Self {
            at,
            window,
            first_above,
        }
    }
}

/// Builds the table of `experiment` from the curves of its finished runs.
pub fn table(experiment: &Experiment, runs: &[(Cell, Curves)]) -> Table {
    let rows = experiment.rows();
    let envs = experiment.envs.clone();
    let cells = experiment
        .metrics
        .iter()
        .map(|metric| {
            let mut grid: Vec<Vec<TableCell>> = rows
                .iter()
                .map(|row| {
                    envs.iter()
                        .map(|env| {
                            let finals: Vec<f64> = runs
                                .iter()
                                .filter(|(c, _)| c.row() == *row && c.env == *env)
                                .filter_map(|(_, curves)| curves.last(&metric.name))
                                .collect();
                            let summary = (!finals.is_empty()).then(|| summarize(&finals));
                            let thesis = experiment.thesis_value(row, env, &metric.name);
                            let thesis_p = summary.zip(thesis).and_then(|(ours, [mean, std])| {
                                let runs = experiment.thesis_runs() as usize;
                                welch(&ours, &Summary { n: runs, mean, std }).map(|w| w.p)
                            });
                            TableCell {
                                summary,
                                bold: false,
                                thesis,
                                thesis_p,
                                above: metric
                                    .above
                                    .map(|x| finals.iter().filter(|&&v| v > x).count()),
                            }
                        })
                        .collect()
                })
                .collect();
            if metric.best == Best::Max {
                for e in 0..envs.len() {
                    let column: Vec<Option<Summary>> = grid.iter().map(|r| r[e].summary).collect();
                    for (r, bold) in bold_marks(&column, 0.05).into_iter().enumerate() {
                        grid[r][e].bold = bold;
                    }
                }
            }
            grid
        })
        .collect();
    let course = experiment
        .metrics
        .iter()
        .map(|metric| {
            if !metric.follows_course() {
                return Vec::new();
            }
            rows.iter()
                .map(|row| {
                    envs.iter()
                        .map(|env| {
                            let series: Vec<&Vec<f64>> = runs
                                .iter()
                                .filter(|(c, _)| c.row() == *row && c.env == *env)
                                .filter_map(|(_, curves)| curves.columns.get(&metric.name))
                                .collect();
                            Course::of(metric, &series)
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    Table {
        rows,
        envs,
        cells,
        course,
    }
}

/// The course tables of one metric, one per env: a column per `at` iteration, then the
/// window's mean, then the first iteration above the threshold.
fn course_markdown(metric: &MetricSpec, table: &Table, course: &[Vec<Course>]) -> String {
    let mut head: Vec<String> = metric.at.iter().map(|it| format!("it. {it}")).collect();
    if let Some(w) = metric.window {
        head.push(format!("last {w} its."));
    }
    if let Some(x) = metric.first_above {
        head.push(format!("first above {x}"));
    }
    let mut out = String::new();
    for (e, env) in table.envs.iter().enumerate() {
        let window = if metric.window.is_some() {
            "; last iterations: mean ± std of each seed's mean"
        } else {
            ""
        };
        out.push_str(&format!(
            "\n### {} over the run, {env} (mean over seeds{window})\n\n",
            metric.label()
        ));
        out.push_str(&format!("| | {} |\n", head.join(" | ")));
        out.push_str(&format!("|---|{}\n", "---|".repeat(head.len())));
        for (row, cells) in table.rows.iter().zip(course) {
            let c = &cells[e];
            let mut texts: Vec<String> =
                c.at.iter()
                    .map(|s| s.map_or("–".into(), |s| format!("{:.2}", s.mean)))
                    .collect();
            if metric.window.is_some() {
                texts.push(c.window.map_or("–".into(), |s| {
                    if s.n == 1 {
                        format!("{:.2} (1 seed)", s.mean)
                    } else {
                        format!("{:.2} ± {:.2}", s.mean, s.std)
                    }
                }));
            }
            if let Some((firsts, n)) = &c.first_above {
                texts.push(first_above_text(firsts, *n));
            }
            out.push_str(&format!("| {row} | {} |\n", texts.join(" | ")));
        }
    }
    out
}

/// `it. 30-35`, `it. 40, 1 of 5 never`, `never`; `–` without runs.
fn first_above_text(firsts: &[u64], seeds: usize) -> String {
    let (Some(lo), Some(hi)) = (firsts.iter().min(), firsts.iter().max()) else {
        return if seeds == 0 {
            "–".into()
        } else {
            "never".into()
        };
    };
    let mut text = if lo == hi {
        format!("it. {lo}")
    } else {
        format!("it. {lo}-{hi}")
    };
    if firsts.len() < seeds {
        text.push_str(&format!(", {} of {seeds} never", seeds - firsts.len()));
    }
    text
}

fn format_cell(c: &TableCell) -> String {
    let mut text = match c.summary {
        None => "–".to_string(),
        Some(s) => {
            let core = if s.n == 1 {
                format!("{:.2} (1 seed)", s.mean)
            } else {
                format!("{:.2} ± {:.2}", s.mean, s.std)
            };
            if c.bold { format!("**{core}**") } else { core }
        }
    };
    if let (Some(k), Some(s)) = (c.above, c.summary) {
        text.push_str(&format!(" ({k}/{} above)", s.n));
    }
    if let Some([m, sd]) = c.thesis {
        let p = match c.thesis_p {
            Some(p) if p < 0.001 => ", p < 0.001".to_string(),
            Some(p) => format!(", p {p:.3}"),
            None => String::new(),
        };
        text.push_str(&format!(" [thesis {m:.2} ± {sd:.2}{p}]"));
    }
    text
}

/// `table.md`.
pub fn markdown(experiment: &Experiment, table: &Table, iterations: u64) -> String {
    let seeds: Vec<usize> = table
        .cells
        .iter()
        .flatten()
        .flatten()
        .filter_map(|c| c.summary.map(|s| s.n))
        .collect();
    let (lo, hi) = (
        seeds.iter().min().copied().unwrap_or(0),
        seeds.iter().max().copied().unwrap_or(0),
    );
    let mut out = format!("# {}\n\n", experiment.title);
    out.push_str(&format!(
        "{} iterations, {} per cell; each cell: mean ± std (n - 1) over seeds of the last \
         iteration's value. Bold: the best mean and every result not significantly different \
         from it (Welch's t-test, p < 0.05; cells of one seed take no part), as the thesis \
         marks its tables.",
        iterations,
        match (lo, hi) {
            (1, 1) => "1 seed".to_string(),
            (lo, hi) if lo == hi => format!("{lo} seeds"),
            (lo, hi) => format!("{lo}-{hi} seeds"),
        }
    ));
    if !experiment.thesis.is_empty() {
        out.push_str(&format!(
            " [thesis m ± s, p]: the thesis' value (its mean over {} runs) and Welch's p of \
             ours against it (p < 0.05: we differ beyond the error bars).",
            experiment.thesis_runs()
        ));
    }
    out.push('\n');
    for (metric, grid) in experiment.metrics.iter().zip(&table.cells) {
        out.push_str(&format!("\n## {} (`{}`)\n\n", metric.label(), metric.name));
        out.push_str(&format!("| | {} |\n", table.envs.join(" | ")));
        out.push_str(&format!("|---|{}\n", "---|".repeat(table.envs.len())));
        for (row, cells) in table.rows.iter().zip(grid) {
            let texts: Vec<String> = cells.iter().map(format_cell).collect();
            out.push_str(&format!("| {row} | {} |\n", texts.join(" | ")));
        }
    }
    for (metric, course) in experiment.metrics.iter().zip(&table.course) {
        if metric.follows_course() {
            out.push_str(&course_markdown(metric, table, course));
        }
    }
    out
}

/// A CSV field, quoted when it holds a comma or a quote (grid variants' names do).
fn field(text: &str) -> String {
    if text.contains([',', '"', '\n']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// `table.csv`: one line per metric, row and env.
pub fn csv(experiment: &Experiment, table: &Table) -> String {
    let mut out =
        String::from("metric,row,env,seeds,mean,std,bold,thesis_mean,thesis_std,thesis_p,above\n");
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for (metric, grid) in experiment.metrics.iter().zip(&table.cells) {
        for (row, cells) in table.rows.iter().zip(grid) {
            for (env, c) in table.envs.iter().zip(cells) {
                out.push_str(&format!(
                    "{},{},{},{},{},{},{},{},{},{},{}\n",
                    field(&metric.name),
                    field(row),
                    field(env),
                    c.summary.map_or(0, |s| s.n),
                    opt(c.summary.map(|s| s.mean)),
                    opt(c.summary.map(|s| s.std)),
                    u8::from(c.bold),
                    opt(c.thesis.map(|t| t[0])),
                    opt(c.thesis.map(|t| t[1])),
                    opt(c.thesis_p),
                    c.above.map_or(String::new(), |k| k.to_string()),
                ));
            }
        }
    }
    out
}

/// One line of a figure: its label and, per iteration, mean and std over its runs.
#[derive(Clone, Debug)]
pub struct Band {
    pub label: String,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// The palette index: a row keeps its colour in every panel and figure, whichever rows
    /// have runs yet.
    pub color: usize,
}

/// Mean and std over runs at every iteration all of them reached.
pub fn band(label: &str, runs: &[&Curves], metric: &str) -> Option<Band> {
    let series: Vec<&Vec<f64>> = runs.iter().filter_map(|c| c.columns.get(metric)).collect();
    let len = series.iter().map(|s| s.len()).min()?;
    let (mut mean, mut std) = (Vec::with_capacity(len), Vec::with_capacity(len));
    for t in 0..len {
        let values: Vec<f64> = series
            .iter()
            .map(|s| s[t])
            .filter(|v| v.is_finite())
            .collect();
        if values.is_empty() {
            mean.push(f64::NAN);
            std.push(f64::NAN);
            continue;
        }
        let s = summarize(&values);
        mean.push(s.mean);
        std.push(s.std);
    }
    Some(Band {
        label: label.to_string(),
        mean,
        std,
        color: 0,
    })
}

/// `sign(y) log10(1 + |y|)`: a log scale for large negative returns that stays defined at 0.
fn symlog(y: f64) -> f64 {
    y.signum() * (1.0 + y.abs()).log10()
}

/// How a figure's y axis shows its values.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct YScale {
    /// The thesis' return axis (its Figure 3.7): a log scale below 0 (`-log10(1 + |y|)`), a
    /// linear one above, so that both a start near -400 and the differences between final
    /// returns near 200 show.
    pub log: bool,
    /// Values below this are drawn at it: the axis starts there, so that one algorithm far
    /// below the others does not flatten their curves.
    pub floor: Option<f64>,
}

/// One panel's map from values to drawn heights.
#[derive(Clone, Copy, Debug, PartialEq)]
struct YMap {
    scale: YScale,
    /// Drawn height of one unit of a positive value (log scale only): the positive range is
    /// drawn as tall as the negative range's decades.
    unit: f64,
}

impl YMap {
    /// The map for a panel whose values (mean +- std) span `lo..=hi`.
    fn new(scale: YScale, lo: f64, hi: f64) -> Self {
        let lo = scale.floor.map_or(lo, |f| lo.max(f));
        let unit = if scale.log && lo < 0.0 && hi > 0.0 {
            (1.0 + lo.abs()).log10() / hi
        } else {
            1.0
        };
        Self { scale, unit }
    }

    fn height(&self, y: f64) -> f64 {
        let y = self.scale.floor.map_or(y, |f| y.max(f));
        match self.scale.log {
            true if y < 0.0 => symlog(y),
            true => y * self.unit,
            false => y,
        }
    }

    /// Tick values (log scale): 0, the negative decades -1, -10, ... down to `lo`, and
    /// round steps of 1, 2 or 5 times a power of ten up to `hi`.
    fn ticks(lo: f64, hi: f64) -> Vec<f64> {
        let mut ticks = vec![0.0];
        let mut decade = 1.0;
        while -decade >= lo {
            ticks.push(-decade);
            decade *= 10.0;
        }
        if hi > 0.0 {
            let raw = hi / 5.0;
            let power = 10f64.powf(raw.log10().floor());
            let step = [1.0, 2.0, 5.0]
                .into_iter()
                .map(|m| m * power)
                .find(|&s| s >= raw)
                .unwrap_or(10.0 * power);
            // Rounded to the step's decimals, so that 3 x 0.2 is written 0.6.
            let decimals = (-step.log10().floor()).max(0.0) as i32;
            let round = |v: f64| (v * 10f64.powi(decimals)).round() / 10f64.powi(decimals);
            let mut k = 1.0;
            while k * step <= hi * (1.0 + 1e-9) {
                ticks.push(round(k * step));
                k += 1.0;
            }
        }
        ticks
    }
}

/// The place in a panel (a corner, the middle of a side, or the centre) whose legend box
/// (`box_w` x `box_h`, as fractions of the plot) covers the fewest stretches of the curves.
/// `curves` are polylines in the plot's unit square, x rightwards and y upwards. Ties go to
/// the corners first, the lower right first of all.
fn legend_corner(curves: &[Vec<(f64, f64)>], box_w: f64, box_h: f64) -> SeriesLabelPosition {
    use SeriesLabelPosition as P;
    let (w, h) = (box_w.clamp(0.0, 1.0), box_h.clamp(0.0, 1.0));
    let (left, middle_x, right) = ((0.0, w), (0.5 - w / 2.0, 0.5 + w / 2.0), (1.0 - w, 1.0));
    let (low, middle_y, up) = ((0.0, h), (0.5 - h / 2.0, 0.5 + h / 2.0), (1.0 - h, 1.0));
    // (x range, y range) of each place's box.
    let corners = [
        (P::LowerRight, right, low),
        (P::UpperRight, right, up),
        (P::UpperLeft, left, up),
        (P::LowerLeft, left, low),
        (P::MiddleRight, right, middle_y),
        (P::MiddleLeft, left, middle_y),
        (P::UpperMiddle, middle_x, up),
        (P::LowerMiddle, middle_x, low),
        (P::MiddleMiddle, middle_x, middle_y),
    ];
    // A segment counts once per box it enters; a steep jump through a box is sampled finely
    // enough to be seen.
    const SAMPLES: usize = 16;
    let covered = |(x0, x1): (f64, f64), (y0, y1): (f64, f64)| {
        curves
            .iter()
            .flat_map(|c| c.windows(2))
            .filter(|s| {
                (0..=SAMPLES).any(|k| {
                    let t = k as f64 / SAMPLES as f64;
                    let x = s[0].0 + t * (s[1].0 - s[0].0);
                    let y = s[0].1 + t * (s[1].1 - s[0].1);
                    (x0..=x1).contains(&x) && (y0..=y1).contains(&y)
                })
            })
            .count()
    };
    corners
        .into_iter()
        .map(|(corner, xs, ys)| (covered(xs, ys), corner))
        .min_by_key(|(count, _)| *count)
        .map(|(_, corner)| corner)
        .unwrap_or(SeriesLabelPosition::LowerRight)
}

/// Draws one SVG: a panel per `(title, bands)`, `columns` panels a line (all on one line
/// when 0), each band a line with a shaded +- std area.
pub fn figure(
    path: &Path,
    y_label: &str,
    panels: &[(String, Vec<Band>)],
    columns: usize,
    scale: YScale,
) -> Result<(), String> {
    let n_panels = panels.len().max(1);
    let columns = if columns == 0 {
        n_panels
    } else {
        columns.min(n_panels)
    };
    let lines = n_panels.div_ceil(columns);
    let (width, height) = (480 * columns as u32, 380 * lines as u32);
    let root = SVGBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((lines, columns));
    for (area, (title, bands)) in areas.iter().zip(panels) {
        if bands.is_empty() {
            // A cell without runs yet (a sweep under way): its title and a note, no axes.
            let (w, h) = area.dim_in_pixel();
            let caption = TextStyle::from(("sans-serif", 18).into_font())
                .pos(Pos::new(HPos::Center, VPos::Top));
            area.draw(&Text::new(title.clone(), (w as i32 / 2, 10), caption))
                .map_err(|e| e.to_string())?;
            let grey = BLACK.mix(0.5);
            let note = TextStyle::from(("sans-serif", 14).into_font())
                .color(&grey)
                .pos(Pos::new(HPos::Center, VPos::Center));
            area.draw(&Text::new(
                "no runs yet",
                (w as i32 / 2, h as i32 / 2),
                note,
            ))
            .map_err(|e| e.to_string())?;
            continue;
        }
        let n = bands.iter().map(|b| b.mean.len()).max().unwrap_or(1).max(2);
        let (mut lo_raw, mut hi_raw) = (f64::INFINITY, f64::NEG_INFINITY);
        for b in bands {
            for (m, s) in b.mean.iter().zip(&b.std) {
                if m.is_finite() {
                    let s = if s.is_finite() { *s } else { 0.0 };
                    lo_raw = lo_raw.min(m - s);
                    hi_raw = hi_raw.max(m + s);
                }
            }
        }
        if !lo_raw.is_finite() || !hi_raw.is_finite() {
            (lo_raw, hi_raw) = (0.0, 1.0);
        }
        let map = YMap::new(scale, lo_raw, hi_raw);
        let (lo, mut hi) = (map.height(lo_raw), map.height(hi_raw));
        if hi - lo < 1e-9 {
            hi = lo + 1.0;
        }
        let pad = 0.05 * (hi - lo);
        let mut y_desc = if scale.log {
            format!("{y_label} (log below 0, linear above)")
        } else {
            y_label.to_string()
        };
        if let Some(f) = scale.floor {
            y_desc = format!("{y_desc}, cut at {f}");
        }
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0f64..(n - 1) as f64, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        // Whole iterations, except on an empty panel's 0..1.
        let x_label = |x: &f64| {
            if n > 10 {
                format!("{x:.0}")
            } else {
                format!("{x}")
            }
        };
        let mut mesh = chart.configure_mesh();
        // One light line between labelled ones: plotters' default of nine is a busy grid.
        mesh.x_desc("iteration")
            .y_desc(y_desc)
            .x_label_formatter(&x_label)
            .max_light_lines(1);
        if scale.log {
            // plotters would put its ticks at round heights, which are not round values.
            mesh.disable_y_mesh().y_labels(0);
        }
        mesh.draw().map_err(|e| e.to_string())?;
        if scale.log {
            let floor = scale.floor.unwrap_or(f64::NEG_INFINITY);
            let x_end = (n - 1) as f64;
            let mut drawn: Vec<f64> = Vec::new();
            for t in YMap::ticks(lo_raw.max(floor), hi_raw) {
                let h = map.height(t);
                // -1 sits just under 0 when the negative decades are few and tall.
                if drawn.iter().any(|d| (d - h).abs() < 0.06 * (hi - lo)) {
                    continue;
                }
                drawn.push(h);
                let grid = if t == 0.0 {
                    BLACK.mix(0.5)
                } else {
                    BLACK.mix(0.15)
                };
                chart
                    .draw_series(LineSeries::new([(0.0, h), (x_end, h)], grid))
                    .map_err(|e| e.to_string())?;
                let (x, y) = chart.backend_coord(&(0.0, h));
                let style = TextStyle::from(("sans-serif", 12).into_font())
                    .pos(Pos::new(HPos::Right, VPos::Center));
                root.draw(&Text::new(format!("{t}"), (x - 6, y), style))
                    .map_err(|e| e.to_string())?;
            }
        }
        for b in bands {
            let color = curve_color(b.color);
            let points: Vec<(f64, f64, f64)> = b
                .mean
                .iter()
                .zip(&b.std)
                .enumerate()
                .filter(|(_, (m, _))| m.is_finite())
                .map(|(t, (m, s))| {
                    let s = if s.is_finite() { *s } else { 0.0 };
                    (t as f64, map.height(m - s), map.height(m + s))
                })
                .collect();
            let mut outline: Vec<(f64, f64)> = points.iter().map(|&(t, _, up)| (t, up)).collect();
            outline.extend(points.iter().rev().map(|&(t, down, _)| (t, down)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(LineSeries::new(
                    b.mean
                        .iter()
                        .enumerate()
                        .filter(|(_, m)| m.is_finite())
                        .map(|(t, m)| (t as f64, map.height(*m))),
                    color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?
                .label(&b.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        // The legend goes where it hides the least of the mean curves. Its size is estimated
        // from plotters' layout: a row of about 14 px per band and 7 px per character.
        let (x_end, y0, y_span) = ((n - 1) as f64, lo - pad, hi - lo + 2.0 * pad);
        let unit_curves: Vec<Vec<(f64, f64)>> = bands
            .iter()
            .map(|b| {
                b.mean
                    .iter()
                    .enumerate()
                    .filter(|(_, m)| m.is_finite())
                    .map(|(t, m)| (t as f64 / x_end, (map.height(*m) - y0) / y_span))
                    .collect()
            })
            .collect();
        let (plot_w, plot_h) = chart.plotting_area().dim_in_pixel();
        let longest = bands
            .iter()
            .map(|b| b.label.chars().count())
            .max()
            .unwrap_or(0);
        let box_w = (40.0 + 7.0 * longest as f64) / plot_w.max(1) as f64;
        let box_h = (10.0 + 14.0 * bands.len() as f64) / plot_h.max(1) as f64;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(legend_corner(&unit_curves, box_w, box_h))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// A file name for a metric: `rollout/disc_return_mean` -> `rollout-disc_return_mean`.
pub fn metric_file(metric: &str) -> String {
    metric.replace('/', "-")
}

/// The experiment's figures into `dir`, one SVG per figure metric; returns their paths.
pub fn experiment_figures(
    experiment: &Experiment,
    runs: &[(Cell, Curves)],
    dir: &Path,
) -> Result<Vec<PathBuf>, String> {
    let mut written = Vec::new();
    for metric in &experiment.figure.metrics {
        let (panels, columns) = figure_panels(experiment, runs, metric);
        let path = dir.join(format!("{}.svg", metric_file(metric)));
        let returns = metric.contains("return");
        let scale = YScale {
            log: experiment.figure.symlog && returns,
            floor: experiment.figure.return_floor.filter(|_| returns),
        };
        figure(&path, metric, &panels, columns, scale)?;
        written.push(path);
    }
    Ok(written)
}

/// The panels of `metric`'s figure as the experiment lays them out, and the panels per line.
/// A curve's colour is its row's (or, in per-variant panels, its algorithm's) place in the
/// experiment, so it is the same in every panel.
pub fn figure_panels(
    experiment: &Experiment,
    runs: &[(Cell, Curves)],
    metric: &str,
) -> (Vec<(String, Vec<Band>)>, usize) {
    let band_of = |label: &str, color: usize, pick: &dyn Fn(&Cell) -> bool| {
        let curves: Vec<&Curves> = runs
            .iter()
            .filter(|(c, _)| pick(c))
            .map(|(_, curves)| curves)
            .collect();
        band(label, &curves, metric).map(|b| Band { color, ..b })
    };
    match experiment.figure.panels {
        Panels::Env => {
            let rows = experiment.rows();
            let panels = experiment
                .envs
                .iter()
                .map(|env| {
                    let bands = rows
                        .iter()
                        .enumerate()
                        .filter_map(|(i, row)| {
                            band_of(row, i, &|c| c.env == *env && c.row() == *row)
                        })
                        .collect();
                    (env.clone(), bands)
                })
                .collect();
            (panels, 0)
        }
        Panels::EnvVariant => {
            let variants: Vec<String> = experiment.variants().into_iter().map(|v| v.name).collect();
            let mut panels = Vec::new();
            for env in &experiment.envs {
                for variant in &variants {
                    let bands = experiment
                        .algos
                        .iter()
                        .enumerate()
                        .filter_map(|(i, algo)| {
                            band_of(algo, i, &|c| {
                                c.env == *env && c.algo == *algo && c.variant == *variant
                            })
                        })
                        .collect();
                    let title = if variant.is_empty() {
                        env.clone()
                    } else {
                        format!("{env}: {variant}")
                    };
                    panels.push((title, bands));
                }
            }
            (panels, variants.len())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curves(values: &[(&str, &[f64])]) -> Curves {
        Curves {
            columns: values
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_vec()))
                .collect(),
        }
    }

    /// One Pocman panel of `bands` on the thesis' return axis, as SVG text.
    fn pocman_figure(dir: &Path, bands: Vec<Band>) -> String {
        let path = dir.join("f.svg");
        let scale = YScale {
            log: true,
            floor: None,
        };
        figure(&path, "return", &[("pocman".into(), bands)], 0, scale).unwrap();
        std::fs::read_to_string(&path).unwrap()
    }

    #[test]
    fn the_p_against_the_thesis_counts_the_thesis_runs_not_ours() {
        // Five seeds of cops-cg on fvrs-5-5-full (mean 2.0) against Table 3.1's 2.14 +- 0.08,
        // which is a mean over 10 runs.
        let metric = "rollout/disc_return_mean";
        let finals = [1.9, 2.0, 2.1, 1.95, 2.05];
        let runs: Vec<_> = finals
            .iter()
            .enumerate()
            .map(|(seed, v)| {
                let cell = Cell {
                    env: "fvrs-5-5-full".into(),
                    algo: "cops-cg".into(),
                    variant: String::new(),
                    seed: seed as u64 + 1,
                };
                (cell, curves(&[(metric, &[0.0, *v])]))
            })
            .collect();
        let p_of = |e: &Experiment| {
            let t = table(e, &runs);
            let r = t.rows.iter().position(|x| x == "cops-cg").unwrap();
            t.cells[0][r][0].thesis_p.unwrap()
        };
        let mut e = Experiment::load("table-3.1").unwrap();
        assert_eq!(
            e.thesis_runs,
            Some(10),
            "the file says the thesis' run count"
        );
        // Without it, the thesis' runs count as the experiment's seeds.
        (e.seeds, e.thesis_runs) = (5, None);
        let as_ours = p_of(&e);
        e.thesis_runs = Some(10);
        let as_thesis = p_of(&e);
        let ours = summarize(&finals);
        let thesis_over = |n| Summary {
            n,
            mean: 2.14,
            std: 0.08,
        };
        assert_eq!(as_ours, welch(&ours, &thesis_over(5)).unwrap().p);
        assert_eq!(as_thesis, welch(&ours, &thesis_over(10)).unwrap().p);
        // Counting 10 runs as 5 inflates the thesis' error of the mean: p comes out too large.
        assert!(as_thesis < as_ours, "{as_thesis} {as_ours}");
        assert!(markdown(&e, &table(&e, &runs), 600).contains("its mean over 10 runs"));
    }

    #[test]
    fn the_table_marks_the_best_and_the_indistinguishable_and_shows_the_thesis() {
        let e = Experiment::load("table-3.1").unwrap();
        let metric = "rollout/disc_return_mean";
        let mut runs = Vec::new();
        // On fvrs-5-5-full: cops-cg about 2.0, trpo about 1.98 (same spread), tnpg 1.0.
        for (algo, values) in [
            ("cops-cg", [2.1, 1.9, 2.0]),
            ("trpo", [2.05, 1.85, 2.05]),
            ("tnpg", [1.0, 1.1, 0.9]),
        ] {
            for (seed, v) in values.iter().enumerate() {
                let cell = Cell {
                    env: "fvrs-5-5-full".into(),
                    algo: algo.into(),
                    variant: String::new(),
                    seed: seed as u64 + 1,
                };
                runs.push((
                    cell,
                    curves(&[(metric, &[0.0, *v]), ("policy/entropy", &[1.0, 0.5])]),
                ));
            }
        }
        let t = table(&e, &runs);
        let at = |row: &str| {
            let r = t.rows.iter().position(|x| x == row).unwrap();
            &t.cells[0][r][0]
        };
        assert!(at("cops-cg").bold && at("trpo").bold && !at("tnpg").bold);
        assert!(at("trpo-ent").summary.is_none());
        // Against the thesis' 10 runs: cops-cg t = -2.22 on 2.8 df (p about 0.12, within the
        // error bars), tnpg t = -4.07 on 10.1 df (p about 0.002, beyond them).
        let (cops, tnpg) = (
            at("cops-cg").thesis_p.unwrap(),
            at("tnpg").thesis_p.unwrap(),
        );
        assert!((0.08..0.2).contains(&cops), "{cops}");
        assert!((0.001..0.005).contains(&tnpg), "{tnpg}");
        let md = markdown(&e, &t, 600);
        assert!(
            md.contains(&format!(
                "| cops-cg | **2.00 ± 0.10** [thesis 2.14 ± 0.08, p {cops:.3}] |"
            )),
            "{md}"
        );
        assert!(
            md.contains(&format!(
                "| tnpg | 1.00 ± 0.10 [thesis 1.43 ± 0.28, p {tnpg:.3}] |"
            )),
            "{md}"
        );
        let csv = csv(&e, &t);
        assert!(
            csv.contains("rollout/disc_return_mean,tnpg,fvrs-5-5-full,3,"),
            "{csv}"
        );
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("plain"), "plain");
        // Entropy is reported but never bold.
        assert!(t.cells[1].iter().flatten().all(|c| !c.bold));
    }

    #[test]
    fn the_legend_goes_to_the_corner_the_curves_leave_free() {
        let line = |from: (f64, f64), to: (f64, f64)| -> Vec<(f64, f64)> {
            (0..=50)
                .map(|k| {
                    let t = k as f64 / 50.0;
                    (from.0 + t * (to.0 - from.0), from.1 + t * (to.1 - from.1))
                })
                .collect()
        };
        let corner = |curves: &[Vec<(f64, f64)>]| legend_corner(curves, 0.3, 0.3);
        // A rising return leaves the lower right free; a falling entropy the upper right.
        assert_eq!(
            corner(&[line((0.0, 0.0), (1.0, 1.0))]),
            SeriesLabelPosition::LowerRight
        );
        assert_eq!(
            corner(&[line((0.0, 1.0), (1.0, 0.0))]),
            SeriesLabelPosition::UpperRight
        );
        // Flat along the bottom, then one steep jump at the end: only the upper left is free,
        // and the jump, two points far apart, still counts where it passes.
        let late = vec![(0.0, 0.02), (0.95, 0.02), (1.0, 0.98)];
        assert_eq!(corner(&[late]), SeriesLabelPosition::UpperLeft);
        // An X crosses every corner: the middle of a side is free.
        let x = [line((0.0, 0.0), (1.0, 1.0)), line((0.0, 1.0), (1.0, 0.0))];
        assert_eq!(corner(&x), SeriesLabelPosition::MiddleRight);
        // Where every place is crossed, the one crossed least: a level curve through the
        // middle and the X leave the upper right the least crossed of the places.
        let mut crowded = x.to_vec();
        crowded.push(line((0.0, 0.5), (1.0, 0.5)));
        crowded.push(line((0.0, 0.1), (1.0, 0.1)));
        crowded.push(line((0.0, 0.8), (0.6, 0.8)));
        assert_eq!(corner(&crowded), SeriesLabelPosition::UpperRight);
    }

    #[test]
    fn the_course_table_gives_means_at_iterations_the_last_window_and_the_first_passing() {
        let e: Experiment = toml::from_str(
            "title = \"t\"\nseeds = 2\niterations = 5\nenvs = [\"pocman\"]\n\
             algos = [\"cops-cg\", \"trpo\"]\n[[metrics]]\nname = \"r\"\nlabel = \"return\"\n\
             at = [1, 3]\nwindow = 2\nfirst_above = 0.0\n[[metrics]]\nname = \"h\"\n",
        )
        .unwrap();
        let run = |algo: &str, seed, values: &[f64]| {
            let cell = Cell {
                env: "pocman".into(),
                algo: algo.into(),
                variant: String::new(),
                seed,
            };
            (
                cell,
                curves(&[("r", values), ("h", &vec![1.0; values.len()])]),
            )
        };
        let runs = [
            run("cops-cg", 1, &[-5.0, -3.0, 1.0, 2.0, 4.0]),
            run("cops-cg", 2, &[-5.0, -1.0, -2.0, 3.0, 5.0]),
            // One seed never passes 0; one stopped after 2 iterations (only at 1 counts it).
            run("trpo", 1, &[-5.0, -4.0, -3.0, -2.0, -1.0]),
            run("trpo", 2, &[1.0, 2.0]),
        ];
        let md = markdown(&e, &table(&e, &runs), 5);
        assert!(md.contains("### return over the run, pocman"), "{md}");
        assert!(
            md.contains("| | it. 1 | it. 3 | last 2 its. | first above 0 |"),
            "{md}"
        );
        assert!(
            md.contains("| cops-cg | -2.00 | 2.50 | 3.50 ± 0.71 | it. 2-3 |"),
            "{md}"
        );
        assert!(
            md.contains("| trpo | -1.00 | -2.00 | 0.00 ± 2.12 | it. 0, 1 of 2 never |"),
            "{md}"
        );
        // A metric that asks for no course gets no course table.
        assert!(!md.contains("h over the run"), "{md}");
        assert_eq!(first_above_text(&[], 3), "never");
        assert_eq!(first_above_text(&[], 0), "–");
        assert_eq!(first_above_text(&[7, 7], 2), "it. 7");
    }

    #[test]
    fn a_figure_is_a_valid_svg_with_a_band_per_row() {
        let dir = std::env::temp_dir().join(format!("cops-fig-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = curves(&[("r", &[-500.0, -100.0, 10.0])]);
        let b = curves(&[("r", &[-400.0, -50.0, 30.0])]);
        let bands = vec![band("cops-cg", &[&a, &b], "r").unwrap()];
        assert_eq!(bands[0].mean, vec![-450.0, -75.0, 20.0]);
        let text = pocman_figure(&dir, bands);
        assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"));
        assert!(text.contains("cops-cg") && text.contains("pocman"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn figure_panels_keep_each_curve_s_colour_whichever_rows_have_runs() {
        let mut e = Experiment::load("figure-3.7").unwrap();
        let cell = |env: &str, algo: &str, variant: &str| Cell {
            env: env.into(),
            algo: algo.into(),
            variant: variant.into(),
            seed: 1,
        };
        let r = curves(&[("r", &[1.0, 2.0])]);
        // Only TRPO with the linear baseline on the MLP, and COPS-CG with none on the CNN.
        let runs = vec![
            (cell("pocman", "trpo", "linear"), r.clone()),
            (cell("pocman-cnn", "cops-cg", "none"), r.clone()),
        ];
        let summary = |panels: &[(String, Vec<Band>)]| -> Vec<(String, Vec<(String, usize)>)> {
            panels
                .iter()
                .map(|(title, bands)| {
                    let bands = bands.iter().map(|b| (b.label.clone(), b.color)).collect();
                    (title.clone(), bands)
                })
                .collect()
        };
        // By env: a curve per row, coloured by the row's place (algos x variants).
        e.figure.panels = Panels::Env;
        let (panels, columns) = figure_panels(&e, &runs, "r");
        assert_eq!(columns, 0);
        assert_eq!(
            summary(&panels),
            [
                ("pocman".to_string(), vec![("trpo/linear".to_string(), 4)]),
                (
                    "pocman-cnn".to_string(),
                    vec![("cops-cg/none".to_string(), 0)]
                ),
            ]
        );
        // By env and variant: a line of three panels per env, a curve per algorithm.
        e.figure.panels = Panels::EnvVariant;
        let (panels, columns) = figure_panels(&e, &runs, "r");
        assert_eq!(columns, 3);
        let titles: Vec<&str> = panels.iter().map(|(t, _)| t.as_str()).collect();
        assert_eq!(
            titles,
            [
                "pocman: none",
                "pocman: linear",
                "pocman: compatible",
                "pocman-cnn: none",
                "pocman-cnn: linear",
                "pocman-cnn: compatible"
            ]
        );
        assert_eq!(summary(&panels)[1].1, [("trpo".to_string(), 1)]);
        assert_eq!(summary(&panels)[3].1, [("cops-cg".to_string(), 0)]);
        assert!(panels[0].1.is_empty() && panels[5].1.is_empty());
        // The grid is drawn: two lines of three panels.
        let dir = std::env::temp_dir().join(format!("cops-grid-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("g.svg");
        figure(&path, "r", &panels, columns, YScale::default()).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.contains("width=\"1440\"") && svg.contains("height=\"760\""));
        assert!(titles.iter().all(|t| svg.contains(t)));
        assert_eq!(
            svg.matches("no runs yet").count(),
            4,
            "the four empty panels"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_cell_of_one_seed_says_so_and_is_not_bold() {
        let e = Experiment::load("table-3.1").unwrap();
        let metric = "rollout/disc_return_mean";
        let cell = |algo: &str, seed| Cell {
            env: "fvrs-5-5-full".into(),
            algo: algo.into(),
            variant: String::new(),
            seed,
        };
        let point = |v: f64| curves(&[(metric, &[0.0, v]), ("policy/entropy", &[1.0, 0.5])]);
        // TRPO's single seed is the highest value, but it has no spread to test against.
        let runs = vec![
            (cell("cops-cg", 1), point(2.1)),
            (cell("cops-cg", 2), point(1.9)),
            (cell("trpo", 1), point(2.5)),
        ];
        let t = table(&e, &runs);
        let md = markdown(&e, &t, 600);
        assert!(md.contains("| trpo | 2.50 (1 seed)"), "{md}");
        assert!(md.contains("| cops-cg | **2.00 ± 0.14**"), "{md}");
        assert!(md.contains("600 iterations, 1-2 seeds per cell"), "{md}");
    }

    #[test]
    fn the_thesis_axis_is_log_below_zero_and_linear_above() {
        let map = YMap::new(
            YScale {
                log: true,
                floor: None,
            },
            -422.0,
            236.0,
        );
        // Continuous at 0, log below, linear above, and the positive range as tall as the
        // negative one.
        assert_eq!(map.height(0.0), 0.0);
        assert!((map.height(-99.0) + 2.0).abs() < 1e-12);
        assert!((map.height(-9.0) + 1.0).abs() < 1e-12);
        let (h100, h200) = (map.height(100.0), map.height(200.0));
        assert!((h200 - 2.0 * h100).abs() < 1e-12 && h100 > 0.0);
        assert!((map.height(236.0) + map.height(-422.0)).abs() < 1e-12);
        // Without negative values it is the plain linear axis.
        let positive = YMap::new(
            YScale {
                log: true,
                floor: None,
            },
            3.0,
            236.0,
        );
        assert_eq!(positive.height(150.0), 150.0);
        assert_eq!(
            YMap::ticks(-422.0, 236.0),
            [0.0, -1.0, -10.0, -100.0, 50.0, 100.0, 150.0, 200.0]
        );
        assert_eq!(YMap::ticks(-0.5, 0.65), [0.0, 0.2, 0.4, 0.6]);
    }

    #[test]
    fn the_thesis_axis_labels_values_not_heights() {
        let dir = std::env::temp_dir().join(format!("cops-symlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let values: Vec<f64> = (0..50)
            .map(|t| -420.0 + 630.0 * f64::from(t) / 49.0)
            .collect();
        let run = curves(&[("r", &values)]);
        let svg = pocman_figure(&dir, vec![band("cops-cg", &[&run], "r").unwrap()]);
        let labels: Vec<f64> = svg.lines().filter_map(|l| l.trim().parse().ok()).collect();
        for value in [-100.0, -10.0, 0.0, 100.0, 200.0] {
            assert!(labels.contains(&value), "no tick {value} in {labels:?}");
        }
        // No label is a drawn height such as 2.3 (= log10(1 + 200)).
        assert!(labels.iter().all(|v| v.fract() == 0.0), "{labels:?}");
        assert!(svg.contains("log below 0, linear above"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_floor_starts_the_axis_there_and_says_so() {
        let dir = std::env::temp_dir().join(format!("cops-floor-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = curves(&[("r", &[-15.0, 1.0, 2.0])]);
        let bad = curves(&[("r", &[-40.0, -41.0, -40.0])]);
        let bands = vec![
            band("trpo", &[&good], "r").unwrap(),
            band("cem", &[&bad], "r").unwrap(),
        ];
        let draw = |floor| {
            let path = dir.join("f.svg");
            let scale = YScale { log: false, floor };
            figure(&path, "return", &[("fvrs".into(), bands.clone())], 0, scale).unwrap();
            std::fs::read_to_string(&path).unwrap()
        };
        // The lowest tick label (plotters writes each label's text on a line of its own).
        let lowest = |svg: &str| {
            svg.lines()
                .filter_map(|l| l.trim().parse::<f64>().ok())
                .fold(f64::INFINITY, f64::min)
        };
        // Without a floor the axis reaches down to CEM's -41; with one it stops at -12.
        let full = draw(None);
        assert!(lowest(&full) <= -40.0 && !full.contains("cut at"));
        let cut = draw(Some(-12.0));
        assert!(cut.contains("cut at -12"), "no axis note");
        assert!((-12.0..=-10.0).contains(&lowest(&cut)), "{}", lowest(&cut));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
