//! Figures of closed-loop runs (SVG, drawn with `plotters`' SVG backend: no fonts or system
//! libraries, text is left to the viewer).
//!
//! [`run_figure`]: for each run the path on the track coloured by the cross-track error, and below
//! the time series of the cross-track error, the speed and the blend weights, the shift marked.

use glassbox::sim::Run;
use glassbox::track::Track;
use plotters::prelude::*;

/// Colours of the runs in the time series.
const RUN_COLOURS: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189)];

/// Colours of the weights (tab10).
const WEIGHT_COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Error colour map: from blue (0) through yellow to red (`max`).
fn error_colour(e: f64, max: f64) -> RGBColor {
    let f = (e / max.max(1e-12)).clamp(0.0, 1.0);
    let lerp = |a: u8, b: u8, t: f64| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
    if f < 0.5 {
        let t = f / 0.5;
        RGBColor(lerp(49, 250, t), lerp(54, 200, t), lerp(149, 30, t))
    } else {
        let t = (f - 0.5) / 0.5;
        RGBColor(lerp(250, 200, t), lerp(200, 20, t), lerp(30, 20, t))
    }
}

fn finite_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

/// The path of `run` on `track`, coloured by |cross-track error|, axes in metres.
fn track_panel(area: &Area<'_>, track: &Track, name: &str, run: &Run, e_max: f64) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let n = 8 * track.points().len();
    let centre: Vec<(f64, f64)> = (0..=n)
        .map(|k| {
            let p = track.position(track.length() * k as f64 / n as f64);
            (p[0], p[1])
        })
        .collect();
    let mut pts: Vec<(f64, f64)> = centre.clone();
    if let Some(b) = track.borders() {
        pts.extend(b.iter().flatten().map(|p| (p[0], p[1])));
    }
    let (x0, x1) = finite_range(pts.iter().map(|p| p.0));
    let (y0, y1) = finite_range(pts.iter().map(|p| p.1));
    // equal axis scaling: widen the shorter range to the panel's aspect
    let (w, h) = area.dim_in_pixel();
    let (pw, ph) = ((w as f64 - 70.0).max(10.0), (h as f64 - 70.0).max(10.0));
    let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (hx, hy) = (0.5 * scale * pw, 0.5 * scale * ph);
    let s = &run.summary;
    let caption = format!(
        "{name}: post-shift position RMSE {:.4} m, max |e| {:.3} m",
        s.post_shift.rmse.position, s.max_abs_cross_track_m
    );
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(cx - hx..cx + hx, cy - hy..cy + hy)
        .map_err(e)?;
    chart.configure_mesh().disable_mesh().x_desc("X [m]").y_desc("Y [m]").draw().map_err(e)?;
    chart
        .draw_series(LineSeries::new(centre, ShapeStyle::from(&RGBColor(170, 170, 170)).stroke_width(1)))
        .map_err(e)?;
    if let Some(b) = track.borders() {
        for side in b {
            let mut line: Vec<(f64, f64)> = side.iter().map(|p| (p[0], p[1])).collect();
            if let Some(&first) = line.first() {
                line.push(first);
            }
            chart.draw_series(LineSeries::new(line, &BLACK)).map_err(e)?;
        }
    }
    let segs = run.samples.windows(2).filter(|w| w[0].x[0].is_finite() && w[1].x[0].is_finite());
    chart
        .draw_series(segs.map(|w| {
            let c = error_colour(w[0].cross_track.abs(), e_max);
            PathElement::new(vec![(w[0].x[0], w[0].x[1]), (w[1].x[0], w[1].x[1])], c.stroke_width(3))
        }))
        .map_err(e)?;
    // where the shift happened
    if let Some(at) = s.shift_at_s {
        if let Some(m) = run.samples.iter().find(|m| m.t >= at) {
            chart
                .draw_series(std::iter::once(Circle::new((m.x[0], m.x[1]), 6, BLACK.stroke_width(2))))
                .map_err(e)?
                .label(format!("shift at {at:.1} s"))
                .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.stroke_width(2)));
        }
    }
    for (i, f) in [0.0, 0.5, 1.0].iter().enumerate() {
        let v = f * e_max;
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(e)?
            .label(format!("|cross-track| {v:.3} m"))
            .legend(move |(x, y)| {
                let _ = i;
                PathElement::new(vec![(x, y), (x + 20, y)], error_colour(v, e_max).stroke_width(4))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(e)?;
    Ok(())
}

/// One time-series panel: `series(run)` for every run, with the shift marked.
fn series_panel(
    area: &Area<'_>,
    runs: &[(&str, &Run)],
    y_desc: &str,
    caption: &str,
    f: &dyn Fn(&glassbox::sim::Sample) -> f64,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let t_end = runs.iter().filter_map(|(_, r)| r.samples.last().map(|s| s.t)).fold(0.02, f64::max);
    let (lo, hi) = finite_range(runs.iter().flat_map(|(_, r)| r.samples.iter().map(f)));
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 14))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(e)?;
    chart.configure_mesh().x_desc("t [s]").y_desc(y_desc).light_line_style(WHITE).draw().map_err(e)?;
    shift_line(&mut chart, runs, lo, hi)?;
    for (i, (name, run)) in runs.iter().enumerate() {
        let c = RUN_COLOURS[i % RUN_COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                run.samples.iter().map(|s| (s.t, f(s))).filter(|p| p.1.is_finite()),
                c.stroke_width(1),
            ))
            .map_err(e)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(e)?;
    Ok(())
}

fn shift_line(
    chart: &mut ChartContext<
        '_,
        SVGBackend<'_>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    runs: &[(&str, &Run)],
    lo: f64,
    hi: f64,
) -> Result<(), String> {
    if let Some(at) = runs.iter().find_map(|(_, r)| r.summary.shift_at_s) {
        chart
            .draw_series(std::iter::once(PathElement::new(vec![(at, lo), (at, hi)], BLACK.stroke_width(2))))
            .map_err(|e| e.to_string())?
            .label(format!("regime shift ({at:.1} s)"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    }
    Ok(())
}

/// The blend weights of `run` over time.
fn weights_panel(area: &Area<'_>, name: &str, run: &Run) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let nw = run.n_weights;
    let t_end = run.samples.last().map_or(0.02, |s| s.t.max(0.02));
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{name}: blend weights of the {nw} specialists"), ("sans-serif", 14))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, 0.0..1.0)
        .map_err(e)?;
    chart.configure_mesh().x_desc("t [s]").y_desc("weight").light_line_style(WHITE).draw().map_err(e)?;
    shift_line(&mut chart, &[(name, run)], 0.0, 1.0)?;
    for i in 0..nw {
        let c = WEIGHT_COLOURS[i % WEIGHT_COLOURS.len()];
        let pts = run.samples.iter().enumerate().map(|(k, s)| (s.t, run.weights[k * nw + i]));
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(e)?
            .label(format!("w{i}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 11))
        .draw()
        .map_err(e)?;
    Ok(())
}

/// The report figure of one or more runs on the same track (module docs).
pub fn run_figure(track: &Track, runs: &[(&str, &Run)], title: &str) -> String {
    let mut svg = String::new();
    let result = draw(&mut svg, track, runs, title);
    match result {
        Ok(()) => svg,
        Err(e) => format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"600\" height=\"40\"><text x=\"10\" y=\"25\">figure failed: {}</text></svg>",
            e.replace('<', "&lt;")
        ),
    }
}

fn draw(svg: &mut String, track: &Track, runs: &[(&str, &Run)], title: &str) -> Result<(), String> {
    let ensembles: Vec<&(&str, &Run)> = runs.iter().filter(|(_, r)| r.n_weights > 0).collect();
    let n_series = 2 + ensembles.len();
    let (w, top, row) = (1200u32, 520u32, 230u32);
    let h = top + row * n_series as u32 + 40;
    let root = SVGBackend::with_string(svg, (w, h)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(e)?;
    let (upper, lower) = root.split_vertically(top);
    let e_max = runs
        .iter()
        .flat_map(|(_, r)| r.samples.iter().map(|s| s.cross_track.abs()))
        .filter(|v| v.is_finite())
        .fold(1e-3, f64::max);
    let panels = upper.split_evenly((1, runs.len().max(1)));
    for (area, (name, run)) in panels.iter().zip(runs) {
        track_panel(area, track, name, run, e_max)?;
    }
    let rows = lower.split_evenly((n_series, 1));
    series_panel(&rows[0], runs, "cross-track [m]", "cross-track position error", &|s| s.cross_track)?;
    series_panel(&rows[1], runs, "vx [m/s]", "forward speed", &|s| s.x[3])?;
    for (area, (name, run)) in rows[2..].iter().zip(ensembles) {
        weights_panel(area, name, run)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
