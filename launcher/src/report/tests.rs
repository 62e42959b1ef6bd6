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

#[test]
fn a_trailing_mean_skips_missing_values_and_starts_with_what_there_is() {
    let nan = f64::NAN;
    assert_eq!(
        trailing_mean(&[1.0, 2.0, nan, 4.0, 6.0], 2),
        [1.0, 1.5, 2.0, 4.0, 5.0]
    );
    assert!(
        trailing_mean(&[nan, nan, 1.0], 2)[..2]
            .iter()
            .all(|v| v.is_nan())
    );
    assert_eq!(trailing_mean(&[3.0, 1.0], 1), [3.0, 1.0]);
}

#[test]
fn a_figure_shows_only_its_rows_each_smoothed_before_the_band_over_seeds() {
    let mut e = Experiment::load("figure-3.7").unwrap();
    let cell = |algo: &str, variant: &str, seed: u64| Cell {
        env: "pocman".into(),
        algo: algo.into(),
        variant: variant.into(),
        seed,
    };
    // Two seeds whose noise is out of phase: smoothed, both are flat at 1 and 3.
    let runs = vec![
        (
            cell("trpo", "linear", 1),
            curves(&[("r", &[0.0, 2.0, 0.0, 2.0])]),
        ),
        (
            cell("trpo", "linear", 2),
            curves(&[("r", &[4.0, 2.0, 4.0, 2.0])]),
        ),
        (
            cell("cops-cg", "none", 1),
            curves(&[("r", &[1.0, 1.0, 1.0, 1.0])]),
        ),
    ];
    e.figure.panels = Panels::Env;
    e.figure.rows = Some(vec!["trpo/linear".into()]);
    e.figure.smooth = Some(2);
    let (panels, _) = figure_panels(&e, &runs, "r");
    let bands = &panels[0].1;
    assert_eq!(bands.len(), 1, "cops-cg/none is not among the rows");
    assert_eq!(
        (bands[0].label.as_str(), bands[0].color),
        ("trpo/linear", 4)
    );
    assert_eq!(bands[0].mean, [2.0, 2.0, 2.0, 2.0]);
    // The band is the seeds' spread (1 against 3), not the iterations' (0 against 2).
    let spread = std::f64::consts::SQRT_2;
    assert!(bands[0].std[1..].iter().all(|s| (s - spread).abs() < 1e-12));
    // Unsmoothed, the same seeds' curves cross.
    e.figure.smooth = None;
    let (panels, _) = figure_panels(&e, &runs, "r");
    assert_eq!(panels[0].1[0].std[0], 2.0 * spread);
}
