//! `table.md` and `table.csv`: each named metric's last value, mean +- std over seeds,
//! marked as the thesis marks its tables, with the thesis' values beside ours; and the
//! course of a metric over a run (`at`, `window`, `first_above`).

use super::*;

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
pub(super) fn course_markdown(
    metric: &MetricSpec,
    table: &Table,
    course: &[Vec<Course>],
) -> String {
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
pub(super) fn first_above_text(firsts: &[u64], seeds: usize) -> String {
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

pub(super) fn format_cell(c: &TableCell) -> String {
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
    let shorter: Vec<String> = experiment
        .variants()
        .iter()
        .filter_map(|v| {
            let it = v.iterations?.min(iterations);
            (it < iterations).then(|| format!("{}: {it}", v.name))
        })
        .collect();
    let shorter = if shorter.is_empty() {
        String::new()
    } else {
        format!(" ({})", shorter.join(", "))
    };
    out.push_str(&format!(
        "{} iterations{shorter}, {} per cell; each cell: mean ± std (n - 1) over seeds of the \
         last iteration's value. Bold: the best mean and every result not significantly \
         different from it (Welch's t-test, p < 0.05; cells of one seed take no part), as the \
         thesis marks its tables.",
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
pub fn field(text: &str) -> String {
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
