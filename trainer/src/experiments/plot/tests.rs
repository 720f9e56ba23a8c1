use super::*;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sfcomp-plot-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// What `draw` returns when it draws on an in-memory bitmap of `size`.
fn in_memory<T>(size: (u32, u32), draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> T) -> T {
    let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
    font().unwrap();
    let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
    draw(&root)
}

fn heat_figure() -> HeatFigure {
    let map = |title: &str, scale: f64| HeatMap {
        title: title.into(),
        n: 4,
        extent: 20.0,
        values: (0..16).map(|v| scale * f64::from(v)).collect(),
    };
    HeatFigure {
        title: "kappa".into(),
        axes: ("dx (m)".into(), "dy (m)".into()),
        rows: vec![
            HeatRow {
                label: "action".into(),
                scale: Scale::Fixed(-1.0, 1.0),
                maps: vec![map("a", 0.2), map("b", -0.01)],
            },
            HeatRow {
                label: "kappa".into(),
                scale: Scale::ZeroToMax,
                maps: vec![map("k1", 0.5), map("k2", 0.1)],
            },
        ],
    }
}

fn transfer_figure() -> CurveFigure {
    let curve = |label: &str, off: f64| Curve {
        label: label.into(),
        seeds: 5,
        x: vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0],
        mean: vec![
            -5000.0 + off,
            -3000.0 + off,
            -2000.0 + off,
            -1900.0,
            -1800.0,
            -1700.0,
        ],
        lower: vec![
            -5500.0 + off,
            -3600.0 + off,
            -2500.0 + off,
            -2000.0,
            -1900.0,
            -1800.0,
        ],
        upper: vec![
            -4500.0 + off,
            -2400.0 + off,
            -1500.0 + off,
            -1000.0,
            -900.0,
            -800.0,
        ],
    };
    let panel = |title: &str| CurvePanel {
        title: title.into(),
        x_label: "episode".into(),
        y_label: "return".into(),
        curves: vec![curve("dacgpi", 0.0), curve("sac", -1000.0)],
        reference: Some(("uniform random actions".into(), -5100.0)),
    };
    CurveFigure {
        title: "Transfer".into(),
        columns: 3,
        panels: vec![panel("a"), panel("b"), panel("c")],
    }
}

#[test]
fn ticks_are_round_and_labelled_without_needless_decimals() {
    assert_eq!(tick_label(-1000.0), "-1000");
    assert_eq!(tick_label(1.0), "1");
    assert_eq!(tick_label(-0.0), "0");
    assert_eq!(tick_label(0.5), "0.5");
    assert_eq!(tick_label(0.1 + 0.2), "0.3");
    assert_eq!(tick_label(2.25), "2.25");
    // Episodes and metres: whole numbers only, however short the axis.
    for (lo, hi) in [
        (0.0, 10.0),
        (0.0, 2.0),
        (0.0, 1.0),
        (0.0, 100.0),
        (-20.0, 20.0),
    ] {
        let t = nice_ticks(lo, hi, 11, true);
        assert!(t.len() >= 2 && t.len() <= 11, "{lo}..{hi}: {t:?}");
        for v in &t {
            assert!(
                v.fract() == 0.0 && *v >= lo && *v <= hi,
                "{lo}..{hi}: {t:?}"
            );
            assert!(!tick_label(*v).contains('.'));
        }
    }
    assert_eq!(
        nice_ticks(0.0, 10.0, 11, true),
        (0..=10).map(f64::from).collect::<Vec<_>>()
    );
    // The heat maps: about five ticks a side.
    assert_eq!(
        nice_ticks(-20.0, 20.0, 5, true),
        vec![-20.0, -10.0, 0.0, 10.0, 20.0]
    );
    // Returns: round thousands or halves, never "-1000.0".
    let y = nice_ticks(-6200.0, -800.0, 8, false);
    assert!(y.len() >= 4 && y.len() <= 8, "{y:?}");
    assert!(y.iter().all(|v| v % 500.0 == 0.0), "{y:?}");
    assert_eq!(
        nice_ticks(-1.0, 1.0, 6, false),
        vec![-1.0, -0.5, 0.0, 0.5, 1.0]
    );
}

#[test]
fn a_curve_figure_has_one_legend_outside_every_plot() {
    let fig = transfer_figure();
    let (w, h) = fig.size();
    let layout = in_memory((w, h), |root| fig.draw_layout(root).unwrap());
    assert_eq!(layout.plots.len(), 3);
    assert_eq!(layout.legends.len(), 1, "one legend per figure");
    let legend = layout.legends[0];
    assert!(
        legend.2 <= w as i32 && legend.3 <= h as i32,
        "{legend:?} in {w}x{h}"
    );
    for p in &layout.plots {
        assert!(!overlaps(*p, legend), "legend {legend:?} over plot {p:?}");
    }
    // Each label once; the random baseline dashed, as in the plot.
    assert_eq!(
        layout.entries,
        vec![
            ("dacgpi (n=5)".to_string(), false),
            ("sac (n=5)".to_string(), false),
            ("uniform random actions".to_string(), true),
        ]
    );
}

#[test]
fn a_plane_figure_has_square_equal_panels_and_one_legend_outside_them() {
    let panel = |title: &str, label: &str| PlanePanel {
        title: title.into(),
        paths: vec![(label.into(), vec![(0.0, 0.0), (6.0, -4.0), (3.0, -18.0)])],
        points: vec![
            ("end positions".into(), 4, vec![(3.0, -18.0)]),
            ("goal".into(), 7, vec![(6.0, -4.0)]),
        ],
    };
    let fig = PlaneFigure {
        title: "Primitives".into(),
        panels: vec![
            panel("x", "x-primitive"),
            panel("y", "y-primitive"),
            panel("both", "composite"),
        ],
    };
    let (w, h) = fig.size();
    let layout = in_memory((w, h), |root| fig.draw_layout(root).unwrap());
    assert_eq!(layout.plots.len(), 3);
    let legend = layout.legend;
    assert!(legend.2 <= w as i32 && legend.3 <= h as i32);
    for p in &layout.plots {
        assert!(!overlaps(*p, legend), "legend {legend:?} over plot {p:?}");
        let (pw, ph) = (p.2 - p.0, p.3 - p.1);
        // Square within a few pixels: a metre is as long across as up.
        assert!(
            f64::from((pw - ph).abs()) <= 0.05 * f64::from(pw),
            "plot {pw}x{ph}"
        );
        let first = layout.plots[0];
        assert_eq!((pw, ph), (first.2 - first.0, first.3 - first.1));
    }
    // Each label once: three paths, then the points.
    let labels: Vec<String> = fig.entries().into_iter().map(|e| e.label).collect();
    assert_eq!(
        labels,
        [
            "x-primitive",
            "y-primitive",
            "composite",
            "end positions",
            "goal"
        ]
    );
}

#[test]
fn a_heat_figure_has_one_scale_and_one_bar_per_row() {
    let fig = heat_figure();
    let (w, h) = fig.size();
    let layout = in_memory((w, h), |root| fig.draw_layout(root).unwrap());
    assert_eq!(layout.bars.len(), 2, "one bar per row");
    // Actions on [-1, 1] whatever the values; kappa from 0 to the row's largest value.
    assert_eq!(layout.bars[0].1, (-1.0, 1.0));
    assert_eq!(layout.bars[1].1, (0.0, 7.5));
    for ((maps, (bar, _)), labels) in layout.maps.iter().zip(&layout.bars).zip(&layout.bar_labels) {
        let last = maps.last().unwrap();
        // The bar is beside its row's last map, as tall as the maps, its labels inside the figure.
        assert!(
            bar.0 >= last.2 && bar.0 - last.2 < 40,
            "{bar:?} far from {last:?}"
        );
        assert_eq!((bar.1, bar.3), (last.1, last.3));
        assert!(labels.2 <= w as i32 && labels.0 >= bar.2 && labels.2 - labels.0 >= 60);
        for m in maps {
            assert!(!overlaps(*m, *bar));
        }
    }
}

#[test]
fn curves_read_back_from_csv() {
    let csv = "experiment,figure,panel,curve,measure,episode,robot_steps,seeds,mean,sd,two_sd,lower,upper,wall_s
t,transfer,p1,dac,eval_return,0,0,5,-10.000,1,2,-12.000,-8.000,0.5
t,transfer,p1,dac,eval_return,2,128000,5,-5.000,1,2,-7.000,-3.000,9.5
t,other,p9,dac,eval_return,0,0,5,-1.000,1,2,-3.000,1.000,0.5
t,transfer,p1,random,eval_return,0,0,1,-20.000,0,0,-20.000,-20.000,0
";
    let p = curves_from_csv(csv, "transfer").unwrap();
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].id, "p1");
    assert_eq!(p[0].random, Some(-20.0));
    assert_eq!(p[0].robot_steps_per_episode, Some(64000.0));
    let c = &p[0].curves[0];
    assert_eq!((c.label.as_str(), c.seeds), ("dac", 5));
    assert_eq!(
        (c.x.clone(), c.mean.clone()),
        (vec![0.0, 2.0], vec![-10.0, -5.0])
    );
    assert_eq!((c.lower[1], c.upper[1]), (-7.0, -3.0));
}

#[test]
fn every_figure_kind_writes_png_and_svg() {
    let d = tmp("kinds");
    let curve = |label: &str, off: f64| Curve {
        label: label.into(),
        seeds: 3,
        x: vec![0.0, 2.0, 4.0],
        mean: vec![-5000.0 + off, -3000.0 + off, -2000.0 + off],
        lower: vec![-5500.0 + off, -3600.0 + off, -2500.0 + off],
        upper: vec![-4500.0 + off, -2400.0 + off, -1500.0 + off],
    };
    let fig = CurveFigure {
        title: "Transfer".into(),
        columns: 2,
        panels: vec![CurvePanel {
            title: "Pointmass2D".into(),
            x_label: "episode".into(),
            y_label: "return".into(),
            curves: vec![curve("dacgpi", 0.0), curve("sac", -1000.0)],
            reference: Some(("random".into(), -5100.0)),
        }],
    };
    let plane = PlaneFigure {
        title: "Primitives".into(),
        panels: vec![PlanePanel {
            title: "x".into(),
            paths: vec![("dacgpi".into(), vec![(0.0, 0.0), (1.0, 2.0)])],
            points: vec![("end".into(), 4, vec![(1.0, 2.0)])],
        }],
    };
    let heat = heat_figure();
    let mut files = save(&fig, &d.join("curves")).unwrap();
    files.extend(save(&plane, &d.join("plane")).unwrap());
    files.extend(save(&heat, &d.join("heat")).unwrap());
    for f in files {
        let bytes = std::fs::read(&f).unwrap();
        assert!(
            bytes.len() > 1000,
            "{} is {} bytes",
            f.display(),
            bytes.len()
        );
        if f.extension().is_some_and(|e| e == "png") {
            assert_eq!(&bytes[1..4], b"PNG");
        } else {
            let text = String::from_utf8(bytes).unwrap();
            assert!(text.contains("<svg") && text.trim_end().ends_with("</svg>"));
            if f.ends_with("curves.svg") {
                // Text stays text: legends and captions are searchable.
                assert!(text.contains("dacgpi (n=3)") && text.contains("Pointmass2D"));
            }
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}
