//! Learning-curve SVGs: mean with a +- std band over seeds, one panel per env, in
//! colour-blind-safe colours, the legend where it hides the least.

use super::*;

/// Okabe and Ito's colour-blind-safe set (yellow left out: too faint on white), then
/// plotters' 99 for further curves.
pub(super) const CURVE_COLORS: [(u8, u8, u8); 7] = [
    (0, 114, 178),
    (213, 94, 0),
    (0, 158, 115),
    (204, 121, 167),
    (86, 180, 233),
    (230, 159, 0),
    (0, 0, 0),
];

pub(super) fn curve_color(i: usize) -> RGBAColor {
    match CURVE_COLORS.get(i) {
        Some(&(r, g, b)) => RGBColor(r, g, b).to_rgba(),
        None => Palette99::pick(i).to_rgba(),
    }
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

/// At each iteration, the mean of the finite values among the last `window` (NaN where
/// there are none): one run's curve without its iteration-to-iteration noise.
pub fn trailing_mean(values: &[f64], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let (mut sum, mut count) = (0.0, 0usize);
    let mut out = Vec::with_capacity(values.len());
    for (t, &v) in values.iter().enumerate() {
        if v.is_finite() {
            sum += v;
            count += 1;
        }
        if t >= window && values[t - window].is_finite() {
            sum -= values[t - window];
            count -= 1;
        }
        out.push(if count == 0 {
            f64::NAN
        } else {
            sum / count as f64
        });
    }
    out
}

/// `sign(y) log10(1 + |y|)`: a log scale for large negative returns that stays defined at 0.
pub(super) fn symlog(y: f64) -> f64 {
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
pub(super) struct YMap {
    scale: YScale,
    /// Drawn height of one unit of a positive value (log scale only): the positive range is
    /// drawn as tall as the negative range's decades.
    unit: f64,
}

impl YMap {
    /// The map for a panel whose values (mean +- std) span `lo..=hi`.
    pub(super) fn new(scale: YScale, lo: f64, hi: f64) -> Self {
        let lo = scale.floor.map_or(lo, |f| lo.max(f));
        let unit = if scale.log && lo < 0.0 && hi > 0.0 {
            (1.0 + lo.abs()).log10() / hi
        } else {
            1.0
        };
        Self { scale, unit }
    }

    pub(super) fn height(&self, y: f64) -> f64 {
        let y = self.scale.floor.map_or(y, |f| y.max(f));
        match self.scale.log {
            true if y < 0.0 => symlog(y),
            true => y * self.unit,
            false => y,
        }
    }

    /// Tick values (log scale): 0, the negative decades -1, -10, ... down to `lo`, and
    /// round steps of 1, 2 or 5 times a power of ten up to `hi`.
    pub(super) fn ticks(lo: f64, hi: f64) -> Vec<f64> {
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
pub(super) fn legend_corner(
    curves: &[Vec<(f64, f64)>],
    box_w: f64,
    box_h: f64,
) -> SeriesLabelPosition {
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
            empty_panel(area, title)?;
        } else {
            panel(&root, area, title, bands, y_label, scale)?;
        }
    }
    root.present().map_err(|e| e.to_string())
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;
type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// A cell without runs yet (a sweep under way): its title and a note, no axes.
fn empty_panel(area: &Area<'_>, title: &str) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let caption =
        TextStyle::from(("sans-serif", 18).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    area.draw(&Text::new(title.to_string(), (w as i32 / 2, 10), caption))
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
    .map_err(|e| e.to_string())
}

/// The lowest and highest `mean -+ std` of the bands ((0, 1) when none is finite).
fn band_range(bands: &[Band]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for b in bands {
        for (m, s) in b.mean.iter().zip(&b.std) {
            if m.is_finite() {
                let s = if s.is_finite() { *s } else { 0.0 };
                lo = lo.min(m - s);
                hi = hi.max(m + s);
            }
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    (lo, hi)
}

/// One panel: axes, the bands with their mean curves, and the legend.
fn panel(
    root: &Area<'_>,
    area: &Area<'_>,
    title: &str,
    bands: &[Band],
    y_label: &str,
    scale: YScale,
) -> Result<(), String> {
    let n = bands.iter().map(|b| b.mean.len()).max().unwrap_or(1).max(2);
    let (lo_raw, hi_raw) = band_range(bands);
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
        log_ticks(root, &mut chart, &map, scale, (lo_raw, hi_raw), hi - lo, n)?;
    }
    for b in bands {
        draw_band(&mut chart, b, &map)?;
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
        .map_err(|e| e.to_string())
}

/// The y ticks of the symmetric log scale at round values, with their grid lines; labels
/// too close to one already drawn are left out.
fn log_ticks(
    root: &Area<'_>,
    chart: &mut Chart<'_, '_>,
    map: &YMap,
    scale: YScale,
    (lo_raw, hi_raw): (f64, f64),
    height: f64,
    n: usize,
) -> Result<(), String> {
    let floor = scale.floor.unwrap_or(f64::NEG_INFINITY);
    let x_end = (n - 1) as f64;
    let mut drawn: Vec<f64> = Vec::new();
    for t in YMap::ticks(lo_raw.max(floor), hi_raw) {
        let h = map.height(t);
        // -1 sits just under 0 when the negative decades are few and tall.
        if drawn.iter().any(|d| (d - h).abs() < 0.06 * height) {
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
    Ok(())
}

/// A band: the `mean -+ std` area, the mean curve over it, and its legend entry.
fn draw_band(chart: &mut Chart<'_, '_>, b: &Band, map: &YMap) -> Result<(), String> {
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
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    Ok(())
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
        let y_label = match experiment.figure.smooth {
            Some(w) if w > 1 => format!("{metric} ({w}-it. mean)"),
            _ => metric.clone(),
        };
        figure(&path, &y_label, &panels, columns, scale)?;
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
    let shown = |c: &Cell| {
        let row = c.row();
        experiment
            .figure
            .rows
            .as_ref()
            .is_none_or(|rows| rows.contains(&row))
    };
    let smooth = experiment.figure.smooth.unwrap_or(1);
    let band_of = |label: &str, color: usize, pick: &dyn Fn(&Cell) -> bool| {
        let picked: Vec<&Curves> = runs
            .iter()
            .filter(|(c, _)| shown(c) && pick(c))
            .map(|(_, curves)| curves)
            .collect();
        let smoothed: Vec<Curves> = picked
            .iter()
            .filter(|_| smooth > 1)
            .filter_map(|curves| {
                let values = trailing_mean(curves.columns.get(metric)?, smooth);
                Some(Curves {
                    columns: [(metric.to_string(), values)].into_iter().collect(),
                })
            })
            .collect();
        let curves: Vec<&Curves> = if smooth > 1 {
            smoothed.iter().collect()
        } else {
            picked
        };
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
