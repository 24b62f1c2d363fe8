//! Figures of closed-loop runs (SVG, drawn with `plotters`' SVG backend: no fonts or system
//! libraries, text is left to the viewer).
//!
//! [`run_figure`]: first the regime each run's model implies against the plant's, then for each
//! run the path on the track coloured by the cross-track error (a race: by the speed, from the
//! slowest to the fastest driven), beside them the figures a person needs first (off-track
//! samples, laps or RMSE, the implied regime at the end), and below the time series: tracking,
//! the cross-track error with the borders marked and the speed; racing, the lap times lap by lap,
//! the speed and the room to the border (the border and the margin kept marked); then the
//! adaptive runs' blend weights (stacked, labelled by regime). Every time series shares one time
//! axis (the same key width beside each), so the shift line sits at one x in every row.

use glassbox::simulation::Run;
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

/// A chart with `f64` axes on the SVG backend.
type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The series legend of a chart, boxed, at `position`, with labels of `size` px.
fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
    size: u32,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", size))
        .draw()
        .map_err(|e| e.to_string())
}

/// A table cell: the mean, its 95% interval where it has width, and the no-shift mean in
/// parentheses.
pub fn cell(
    e: &glassbox::experiments::study::Estimate,
    noshift: Option<&glassbox::experiments::study::Estimate>,
) -> String {
    let mut s = if e.ci95[0] == e.ci95[1] {
        format!("{:.4}", e.mean)
    } else {
        format!("{:.4} [{:.4}, {:.4}]", e.mean, e.ci95[0], e.ci95[1])
    };
    if let Some(n) = noshift {
        s.push_str(&format!(" ({:.4})", n.mean));
    }
    s
}

/// The track (centre line grey, borders black), axes in metres, and, with a run, its path
/// coloured by |cross-track error| and the shift marked.
/// What colours a run's path: the |cross-track| error (tracking, from 0 to its top) or the
/// speed (racing, from the slowest to the fastest speed driven: no stop the car never made).
#[derive(Clone, Copy)]
enum PathColour {
    CrossTrack(f64),
    Speed(f64, f64),
}

impl PathColour {
    fn value(self, s: &glassbox::simulation::Sample) -> f64 {
        match self {
            PathColour::CrossTrack(_) => s.cross_track.abs(),
            PathColour::Speed(..) => s.x[3].hypot(s.x[4]),
        }
    }

    /// The bottom and top of the colour scale.
    fn range(self) -> (f64, f64) {
        match self {
            PathColour::CrossTrack(m) => (0.0, m),
            PathColour::Speed(lo, hi) => (lo, hi),
        }
    }

    fn colour(self, v: f64) -> RGBColor {
        let (lo, hi) = self.range();
        error_colour(v - lo, hi - lo)
    }

    fn label(self, v: f64) -> String {
        match self {
            PathColour::CrossTrack(_) => format!("|cross-track| {v:.3} m"),
            PathColour::Speed(..) => format!("speed {v:.2} m/s"),
        }
    }
}

/// The extent of a track's centre line and borders, m: `(x0, x1, y0, y1)`, padded.
fn track_extent(track: &Track) -> (f64, f64, f64, f64) {
    let mut pts: Vec<[f64; 2]> = track.points().to_vec();
    if let Some(b) = track.borders() {
        pts.extend(b.iter().flatten());
    }
    let (x0, x1) = finite_range(pts.iter().map(|p| p[0]));
    let (y0, y1) = finite_range(pts.iter().map(|p| p[1]));
    (x0, x1, y0, y1)
}

/// What a map draws over the track: segments coloured by a value, and a marked point.
struct Overlay {
    segments: Vec<([f64; 2], [f64; 2], f64)>,
    colour: PathColour,
    mark: Option<([f64; 2], String)>,
    /// A racing line drawn under the path (`simulate --line`).
    line: Option<Vec<[f64; 2]>>,
}

impl Overlay {
    /// A run's path, coloured by `colour`, its shift marked.
    fn of_run(run: &Run, colour: PathColour) -> Self {
        let segments = run
            .samples
            .windows(2)
            .filter(|w| w[0].x[0].is_finite() && w[1].x[0].is_finite())
            .map(|w| ([w[0].x[0], w[0].x[1]], [w[1].x[0], w[1].x[1]], colour.value(&w[0])))
            .collect();
        let mark = run.summary.shift_at_s.and_then(|at| {
            run.samples.iter().find(|m| m.t >= at).map(|m| ([m.x[0], m.x[1]], format!("shift at {at:.1} s")))
        });
        Overlay { segments, colour, mark, line: None }
    }
}

fn track_panel(
    area: &Area<'_>,
    track: &Track,
    caption: &str,
    overlay: Option<Overlay>,
) -> Result<(), String> {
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
    let Some(overlay) = overlay else { return Ok(()) };
    if let Some(line) = &overlay.line {
        let mut path: Vec<(f64, f64)> = line.iter().map(|p| (p[0], p[1])).collect();
        if let Some(&first) = path.first() {
            path.push(first);
        }
        chart
            .draw_series(LineSeries::new(path, ShapeStyle::from(&RGBColor(40, 40, 40)).stroke_width(1)))
            .map_err(e)?
            .label("racing line")
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(40, 40, 40).stroke_width(1))
            });
    }
    let colour = overlay.colour;
    chart
        .draw_series(overlay.segments.iter().map(|(a, b, v)| {
            PathElement::new(vec![(a[0], a[1]), (b[0], b[1])], colour.colour(*v).stroke_width(3))
        }))
        .map_err(e)?;
    if let Some((p, label)) = overlay.mark {
        chart
            .draw_series(std::iter::once(Circle::new((p[0], p[1]), 6, BLACK.stroke_width(2))))
            .map_err(e)?
            .label(label)
            .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.stroke_width(2)));
    }
    let (lo, hi) = colour.range();
    for f in [0.0, 0.5, 1.0] {
        let v = lo + f * (hi - lo);
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(e)?
            .label(colour.label(v))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.colour(v).stroke_width(4))
            });
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft, 12)?;
    Ok(())
}

/// Width of the key beside every time-series panel, px: the same in every row, so that the rows
/// share one time axis (the shift line at one x).
const KEY_W: i32 = 230;

/// The time axis every time-series panel of a figure shares: to the last sample of any run.
fn t_end(runs: &[(&str, &Run)]) -> f64 {
    runs.iter().filter_map(|(_, r)| r.samples.last().map(|s| s.t)).fold(0.02, f64::max)
}

/// A horizontal line across a time-series chart, labelled in the key.
struct Level {
    y: f64,
    label: String,
    style: ShapeStyle,
}

/// One time-series panel: `series(run)` for every run, the shift and `levels` marked, the key
/// beside it.
fn series_panel(
    area: &Area<'_>,
    runs: &[(&str, &Run)],
    y_desc: &str,
    caption: &str,
    f: &dyn Fn(&glassbox::simulation::Sample) -> f64,
    levels: &[Level],
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let t_end = t_end(runs);
    let (plot, key) = area.split_horizontally(area.dim_in_pixel().0 as i32 - KEY_W);
    let (lo, hi) = finite_range(
        runs.iter().flat_map(|(_, r)| r.samples.iter().map(f)).chain(levels.iter().map(|l| l.y)),
    );
    let mut chart = ChartBuilder::on(&plot)
        .caption(caption, ("sans-serif", 14))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(e)?;
    chart.configure_mesh().x_desc("t [s]").y_desc(y_desc).light_line_style(WHITE).draw().map_err(e)?;
    let mut entries: Vec<(String, ShapeStyle)> = Vec::new();
    for l in levels {
        chart
            .draw_series(std::iter::once(PathElement::new(vec![(0.0, l.y), (t_end, l.y)], l.style)))
            .map_err(e)?;
        entries.push((l.label.clone(), l.style));
    }
    if let Some(at) = runs.iter().find_map(|(_, r)| r.summary.shift_at_s) {
        let style = BLACK.stroke_width(2);
        chart.draw_series(std::iter::once(PathElement::new(vec![(at, lo), (at, hi)], style))).map_err(e)?;
        entries.push((format!("regime shift ({at:.1} s)"), style));
    }
    for (i, (name, run)) in runs.iter().enumerate() {
        let c = RUN_COLOURS[i % RUN_COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                run.samples.iter().map(|s| (s.t, f(s))).filter(|p| p.1.is_finite()),
                c.stroke_width(1),
            ))
            .map_err(e)?;
        entries.push((name.to_string(), c.stroke_width(2)));
    }
    key_column(&key, &entries)
}

/// The speed along the last full lap of every run against the racing line's (`simulate
/// --line`), over the centre line's arc length from where the car started (as its laps count),
/// with the lap's time against the line's in the key.
fn line_speed_panel(
    area: &Area<'_>,
    track: &Track,
    runs: &[(&str, &Run)],
    line: &glassbox::track::raceline::RacingLine,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let length = track.length();
    let (plot, key) = area.split_horizontally(area.dim_in_pixel().0 as i32 - KEY_W);
    // each run's (arc length from its start, speed) over its last full lap
    let mut laps: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut start = 0.0;
    for (name, run) in runs {
        let n = run.summary.lap_times_s.len();
        let samples: Vec<&glassbox::simulation::Sample> =
            run.samples.iter().filter(|s| s.x[0].is_finite()).collect();
        let progress = track.project_path(samples.iter().map(|s| [s.x[0], s.x[1]]));
        let mut pts = Vec::new();
        if let Some(first) = progress.first() {
            start = first.s;
        }
        for (s, pr) in samples.iter().zip(&progress) {
            let along = pr.s - start - (n.max(1) - 1) as f64 * length;
            if n > 0 && (0.0..=length).contains(&along) {
                pts.push((along, s.x[3].hypot(s.x[4])));
            }
        }
        let lap = run.summary.lap_times_s.last().map_or("no full lap".to_string(), |t| {
            format!("{name}: lap {n} {t:.2} s ({:+.2} s)", t - line.info.lap_time_s)
        });
        laps.push((lap, pts));
    }
    // the line's speed at the same arc lengths (its points' s are the centre line's)
    let mut line_pts: Vec<(f64, f64)> =
        line.points.iter().map(|p| ((p.s - start).rem_euclid(length), p.v)).collect();
    line_pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (lo, hi) =
        finite_range(line_pts.iter().map(|p| p.1).chain(laps.iter().flat_map(|l| l.1.iter().map(|p| p.1))));
    let mut chart = ChartBuilder::on(&plot)
        .caption("speed along the last full lap against the racing line's", ("sans-serif", 14))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..length, lo..hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("arc length from the start [m]")
        .y_desc("speed [m/s]")
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    let grey = RGBColor(40, 40, 40).stroke_width(2);
    chart.draw_series(LineSeries::new(line_pts, grey)).map_err(e)?;
    let mut entries = vec![(format!("racing line: {:.2} s", line.info.lap_time_s), grey)];
    for (i, (label, pts)) in laps.into_iter().enumerate() {
        let c = RUN_COLOURS[i % RUN_COLOURS.len()];
        chart.draw_series(LineSeries::new(pts, c.stroke_width(1))).map_err(e)?;
        entries.push((label, c.stroke_width(2)));
    }
    key_column(&key, &entries)
}

/// Lap times, lap by lap, of every run of a race (the first from the standing start), the first
/// lap after the shift marked.
fn laps_panel(area: &Area<'_>, runs: &[(&str, &Run)]) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let (plot, key) = area.split_horizontally(area.dim_in_pixel().0 as i32 - KEY_W);
    let most = runs.iter().map(|(_, r)| r.summary.lap_times_s.len()).max().unwrap_or(0).max(1);
    let (lo, hi) = finite_range(runs.iter().flat_map(|(_, r)| r.summary.lap_times_s.iter().copied()));
    let mut chart = ChartBuilder::on(&plot)
        .caption("lap times (lap 1 from the standing start)", ("sans-serif", 14))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.5..most as f64 + 0.5, lo..hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("lap")
        .y_desc("lap time [s]")
        .x_labels(most.min(20) + 1)
        .x_label_formatter(&|x| if x.fract().abs() < 1e-9 { format!("{x:.0}") } else { String::new() })
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    let mut entries: Vec<(String, ShapeStyle)> = Vec::new();
    for (i, (name, run)) in runs.iter().enumerate() {
        let c = RUN_COLOURS[i % RUN_COLOURS.len()];
        let laps = &run.summary.lap_times_s;
        let pts: Vec<(f64, f64)> = laps.iter().enumerate().map(|(k, t)| ((k + 1) as f64, *t)).collect();
        chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(1))).map_err(e)?;
        chart.draw_series(pts.iter().map(|p| Circle::new(*p, 4, c.filled()))).map_err(e)?;
        let text: Vec<String> = laps.iter().map(|t| format!("{t:.2}")).collect();
        let text = if text.is_empty() { "no lap completed".into() } else { format!("{} s", text.join(", ")) };
        entries.push((format!("{name}: {text}"), c.stroke_width(2)));
        if let Some(first_post) = run.summary.race.as_ref().map(|r| laps.len() - r.laps_post_shift_s.len()) {
            if i == 0 && first_post < laps.len() && run.summary.shift_at_s.is_some() {
                let x = first_post as f64 + 0.5;
                let style = BLACK.stroke_width(2);
                chart
                    .draw_series(std::iter::once(PathElement::new(vec![(x, lo), (x, hi)], style)))
                    .map_err(e)?;
                entries.push(("regime shift (laps after it: right)".into(), style));
            }
        }
    }
    key_column(&key, &entries)
}

/// The figures a person needs first, beside the maps: did it stay on the track, how it drove,
/// what its model believes at the end.
fn figures_panel(area: &Area<'_>, runs: &[(&str, &Run)]) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let mut y = 40;
    let mut line = |text: String, size: u32| -> Result<(), String> {
        area.draw(&Text::new(text, (10, y), ("sans-serif", size))).map_err(e)?;
        y += size as i32 + 6;
        Ok(())
    };
    for (name, run) in runs {
        let s = &run.summary;
        line(name.to_string(), 16)?;
        let half = s.track_half_width_m.map_or(String::new(), |h| format!(" (half-width {h:.3} m)"));
        line(format!("off-track samples: {}{half}", s.off_track_steps), 13)?;
        match &s.race {
            Some(r) => {
                let laps: Vec<String> = s.lap_times_s.iter().map(|t| format!("{t:.2}")).collect();
                line(
                    format!("laps: {} s", if laps.is_empty() { "none".into() } else { laps.join(", ") }),
                    13,
                )?;
                if let Some(m) = r.lap_post_shift_mean_s {
                    line(format!("mean lap after the shift: {m:.2} s"), 13)?;
                }
                line(format!("top speed: {:.2} m/s", s.speed_max_mps.unwrap_or(f64::NAN)), 13)?;
            }
            None => {
                line(format!("post-shift position RMSE: {:.4} m", s.post_shift.rmse.position), 13)?;
                line(format!("max |cross-track|: {:.3} m", s.max_abs_cross_track_m), 13)?;
            }
        }
        if let Some(last) = run.samples.last() {
            let b = last.belief;
            if b.iter().all(|v| v.is_finite()) {
                line(format!("implied at the end: mu {:.2}, mass {:.2}, drag {:.2}", b[0], b[1], b[2]), 13)?;
            }
        }
        line(String::new(), 4)?; // a gap before the next run
    }
    Ok(())
}

/// The regime each run's model implies (`sum_i w_i theta_i`: mu, mass, drag) against the plant's,
/// the shift marked: what the Governor learned, the first thing to look at.
fn belief_panel(area: &Area<'_>, runs: &[(&str, &Run)]) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let t_end = t_end(runs);
    let (plot, key) = area.split_horizontally(area.dim_in_pixel().0 as i32 - KEY_W);
    let mut chart = ChartBuilder::on(&plot)
        .caption("implied regime sum_i w_i theta_i against the plant's", ("sans-serif", 15))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, 0.3..1.6)
        .map_err(e)?;
    chart.configure_mesh().x_desc("t [s]").y_desc("scale").light_line_style(WHITE).draw().map_err(e)?;
    let names = ["mu", "mass", "drag"];
    let mut entries: Vec<(String, ShapeStyle)> = Vec::new();
    for (d, name) in names.iter().enumerate() {
        // the plant: black (mu), grey (mass), light grey (drag)
        let g = [0u8, 110, 170][d];
        let style = RGBColor(g, g, g).stroke_width(if d == 0 { 3 } else { 2 });
        chart.draw_series(LineSeries::new(run_points(runs, |s| s.truth[d]), style)).map_err(e)?;
        entries.push((format!("plant: {name}"), style));
    }
    for (i, (run_name, run)) in runs.iter().enumerate() {
        let c = RUN_COLOURS[i % RUN_COLOURS.len()];
        for (d, name) in names.iter().enumerate() {
            let style = c.mix([1.0, 0.6, 0.35][d]).stroke_width(if d == 0 { 2 } else { 1 });
            chart
                .draw_series(LineSeries::new(
                    run.samples.iter().map(|s| (s.t, s.belief[d])).filter(|p| p.1.is_finite()),
                    style,
                ))
                .map_err(e)?;
            entries.push((format!("{run_name}: {name}"), style));
        }
    }
    if let Some(at) = runs.iter().find_map(|(_, r)| r.summary.shift_at_s) {
        chart
            .draw_series(std::iter::once(PathElement::new(vec![(at, 0.3), (at, 1.6)], BLACK.stroke_width(1))))
            .map_err(e)?;
        entries.push((format!("regime shift ({at:.1} s)"), BLACK.stroke_width(1)));
    }
    key_column(&key, &entries)
}

/// The samples' `f` of the first run (the plant is the same in every run of a figure).
fn run_points(runs: &[(&str, &Run)], f: impl Fn(&glassbox::simulation::Sample) -> f64) -> Vec<(f64, f64)> {
    runs.first().map_or(Vec::new(), |(_, r)| {
        r.samples.iter().map(|s| (s.t, f(s))).filter(|p| p.1.is_finite()).collect()
    })
}

/// A legend drawn beside a chart, outside the data: one line per entry.
fn key_column(area: &Area<'_>, entries: &[(String, ShapeStyle)]) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    for (k, (label, style)) in entries.iter().enumerate() {
        let y = 30 + 17 * k as i32;
        area.draw(&PathElement::new(vec![(6, y), (30, y)], *style)).map_err(e)?;
        area.draw(&Text::new(label.clone(), (36, y - 7), ("sans-serif", 12))).map_err(e)?;
    }
    Ok(())
}

/// The blend weights of `run` over time, stacked (they sum to 1), each specialist labelled by its
/// regime and coloured by its friction (blue: wet 0.5, green: 1, orange: 1.25), the legend beside
/// the chart, on the figure's time axis `0..t_end`.
fn weights_panel(area: &Area<'_>, name: &str, run: &Run, t_end: f64) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let nw = run.n_weights;
    let (plot, key) = area.split_horizontally(area.dim_in_pixel().0 as i32 - KEY_W);
    let mut chart = ChartBuilder::on(&plot)
        .caption(format!("{name}: blend weights of the {nw} specialists, stacked"), ("sans-serif", 14))
        .margin(6)
        .x_label_area_size(28)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, 0.0..1.0)
        .map_err(e)?;
    chart.configure_mesh().x_desc("t [s]").y_desc("weight").light_line_style(WHITE).draw().map_err(e)?;
    // stack in the order of friction, then mass: specialists of one grip sit together
    let mut order: Vec<usize> = (0..nw).collect();
    let regime = |i: usize| run.regimes.get(i).copied();
    order.sort_by(|&a, &b| match (regime(a), regime(b)) {
        (Some(x), Some(y)) => {
            (x.mu, x.mass, x.drag).partial_cmp(&(y.mu, y.mass, y.drag)).unwrap_or(a.cmp(&b))
        }
        _ => a.cmp(&b),
    });
    let mut entries = Vec::new();
    let n = run.samples.len();
    let mut lower = vec![0.0; n];
    for (rank, &i) in order.iter().enumerate() {
        let colour = match regime(i) {
            Some(r) => {
                // hue by friction, shade by position within that friction
                let base = if r.mu < 0.75 {
                    RGBColor(31, 119, 180)
                } else if r.mu < 1.1 {
                    RGBColor(44, 160, 44)
                } else {
                    RGBColor(255, 127, 14)
                };
                let same = order[..rank]
                    .iter()
                    .filter(|&&j| regime(j).is_some_and(|q| (q.mu - r.mu).abs() < 1e-9))
                    .count();
                base.mix(1.0 - 0.22 * same as f64)
            }
            None => WEIGHT_COLOURS[i % WEIGHT_COLOURS.len()].mix(1.0),
        };
        let upper: Vec<f64> = (0..n).map(|k| lower[k] + run.weights[k * nw + i]).collect();
        if upper.iter().zip(&lower).any(|(u, l)| u > l) {
            let pts: Vec<(f64, f64)> = run
                .samples
                .iter()
                .zip(&upper)
                .map(|(s, u)| (s.t, *u))
                .chain(run.samples.iter().zip(&lower).rev().map(|(s, l)| (s.t, *l)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(pts, colour.filled()))).map_err(e)?;
        }
        let label = match regime(i) {
            Some(r) => format!("w{i}: mu {}, mass {}, drag {}", r.mu, r.mass, r.drag),
            None => format!("w{i}"),
        };
        entries.push((label, colour.stroke_width(6)));
        lower = upper;
    }
    if let Some(at) = run.summary.shift_at_s {
        chart
            .draw_series(std::iter::once(PathElement::new(vec![(at, 0.0), (at, 1.0)], BLACK.stroke_width(2))))
            .map_err(e)?;
        entries.push((format!("regime shift ({at:.1} s)"), BLACK.stroke_width(2)));
    }
    key_column(&key, &entries)
}

/// The report figure of one or more runs on the same track (module docs).
pub fn run_figure(track: &Track, runs: &[(&str, &Run)], title: &str) -> String {
    run_figure_with_line(track, runs, title, None)
}

/// [`run_figure`] with a racing line drawn under each path (`simulate --line`).
pub fn run_figure_with_line(
    track: &Track,
    runs: &[(&str, &Run)],
    title: &str,
    line: Option<&glassbox::track::raceline::RacingLine>,
) -> String {
    let mut svg = String::new();
    let result = draw(&mut svg, track, runs, title, line);
    svg_or_error(svg, result)
}

/// The track alone (`glassbox track plot`): centre line and borders, axes in metres.
pub fn track_figure(track: &Track, title: &str) -> String {
    let mut svg = String::new();
    let result = (|| {
        // 800 px on the longer side, the other as the track's aspect needs (axes and captions
        // take 70 px)
        let (x0, x1, y0, y1) = track_extent(track);
        let aspect = (x1 - x0) / (y1 - y0);
        let size = if aspect >= 1.0 {
            (800, ((730.0 / aspect) + 70.0).clamp(250.0, 800.0) as u32)
        } else {
            (((730.0 * aspect) + 70.0).clamp(250.0, 800.0) as u32, 800)
        };
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        track_panel(&root, track, title, None)?;
        root.present().map_err(|e| e.to_string())
    })();
    svg_or_error(svg, result)
}

/// A racing line (`glassbox track line`): the map with the line coloured by speed and its
/// start marked, beside it the line's figures, below the speed along the line against the
/// cornering limit `sqrt(a_lat / |kappa|)`.
pub fn line_figure(track: &Track, line: &glassbox::track::raceline::RacingLine, title: &str) -> String {
    let mut svg = String::new();
    let result = (|| {
        let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
        let (w, top, row) = (1200u32, 640u32, 300u32);
        let root = SVGBackend::with_string(&mut svg, (w, top + row + 40)).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(title, ("sans-serif", 20)).map_err(e)?;
        let (upper, lower) = root.split_vertically(top);
        let (x0, x1, y0, y1) = track_extent(track);
        let map_w = (((x1 - x0) / (y1 - y0)) * (top as f64 - 70.0) + 70.0).clamp(250.0, 900.0);
        let (map, rest) = upper.split_horizontally(map_w as i32);
        let pts = &line.points;
        let (lo, hi) = (line.info.min_speed_mps, line.info.top_speed_mps.max(line.info.min_speed_mps + 1e-3));
        let colour = PathColour::Speed(lo, hi);
        let m = pts.len();
        let segments = (0..m)
            .map(|i| ([pts[i].x, pts[i].y], [pts[(i + 1) % m].x, pts[(i + 1) % m].y], pts[i].v))
            .collect();
        let mark = pts.first().map(|p| ([p.x, p.y], "start".to_string()));
        track_panel(
            &map,
            track,
            "racing line coloured by speed",
            Some(Overlay { segments, colour, mark, line: None }),
        )?;
        let i = &line.info;
        let mut y = 40;
        for (text, size) in [
            (format!("lap {:.3} s", i.lap_time_s), 18),
            (format!("centre line at the same envelope: {:.3} s", i.centre_lap_time_s), 13),
            (format!("minimum-curvature path: {:.3} s", i.min_curvature_lap_time_s), 13),
            (format!("length {:.2} m (centre line {:.2} m)", i.length_m, track.length()), 13),
            (format!("speed {:.2} to {:.2} m/s", i.min_speed_mps, i.top_speed_mps), 13),
            (format!("lateral limit {:.2} m/s^2", i.a_lat_mps2), 13),
            (format!("tightest radius {:.3} m", 1.0 / i.max_curvature.max(1e-12)), 13),
            (format!("{} iterations, {:?}", i.iterations, i.status), 13),
        ] {
            rest.draw(&Text::new(text, (10, y), ("sans-serif", size))).map_err(e)?;
            y += size + 8;
        }
        // the speed along the line
        let mut dist = Vec::with_capacity(m + 1);
        let mut acc = 0.0;
        for k in 0..=m {
            dist.push(acc);
            let (a, b) = (&pts[k % m], &pts[(k + 1) % m]);
            acc += (b.x - a.x).hypot(b.y - a.y);
        }
        let limit =
            |p: &glassbox::track::raceline::LinePoint| (i.a_lat_mps2 / p.kappa.abs().max(1e-12)).sqrt();
        let y_hi = 1.15 * i.top_speed_mps.max(1e-3);
        let (plot, key) = lower.split_horizontally(w as i32 - KEY_W);
        let mut chart = ChartBuilder::on(&plot)
            .caption("speed along the line", ("sans-serif", 14))
            .margin(6)
            .x_label_area_size(28)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..acc, 0.0..y_hi)
            .map_err(e)?;
        chart.configure_mesh().x_desc("distance along the line [m]").y_desc("v [m/s]").draw().map_err(e)?;
        let grey = RGBColor(150, 150, 150).stroke_width(1);
        chart
            .draw_series(LineSeries::new((0..m).map(|k| (dist[k], limit(&pts[k]).min(y_hi))), grey))
            .map_err(e)?;
        let blue = RUN_COLOURS[0].stroke_width(2);
        chart.draw_series(LineSeries::new((0..=m).map(|k| (dist[k], pts[k % m].v)), blue)).map_err(e)?;
        key_column(
            &key,
            &[("line's speed".to_string(), blue), ("cornering limit sqrt(a_lat/|kappa|)".to_string(), grey)],
        )?;
        root.present().map_err(e)
    })();
    svg_or_error(svg, result)
}

/// The figure, or a one-line SVG that says why it failed.
fn svg_or_error(svg: String, result: Result<(), String>) -> String {
    match result {
        Ok(()) => svg,
        Err(e) => format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"600\" height=\"40\"><text x=\"10\" y=\"25\">figure failed: {}</text></svg>",
            e.replace('<', "&lt;")
        ),
    }
}

fn draw(
    svg: &mut String,
    track: &Track,
    runs: &[(&str, &Run)],
    title: &str,
    line: Option<&glassbox::track::raceline::RacingLine>,
) -> Result<(), String> {
    // a frozen run's weights are flat: it needs no weights panel
    let ensembles: Vec<&(&str, &Run)> = runs
        .iter()
        .filter(|(_, r)| {
            r.n_weights > 0
                && r.samples.iter().any(|s| s.governor == glassbox::adaptation::GovernorStatus::Updated)
        })
        .collect();
    let racing = runs.iter().any(|(_, r)| r.summary.race.is_some());
    let line_row = racing && line.is_some();
    let n_series = 2 + usize::from(racing) + usize::from(line_row) + ensembles.len();
    let (w, belief_h, top, row) = (1200u32, 280u32, 520u32, 230u32);
    let h = belief_h + top + row * n_series as u32 + 40;
    let root = SVGBackend::with_string(svg, (w, h)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(e)?;
    let (first, root) = root.split_vertically(belief_h);
    belief_panel(&first, runs)?;
    let (upper, lower) = root.split_vertically(top);
    let finite = |f: &dyn Fn(&glassbox::simulation::Sample) -> f64| {
        runs.iter().flat_map(|(_, r)| r.samples.iter().map(f)).filter(|v| v.is_finite()).collect::<Vec<f64>>()
    };
    let colour = if racing {
        let v = finite(&|s| s.x[3].hypot(s.x[4]));
        let (lo, hi) =
            (v.iter().copied().fold(f64::INFINITY, f64::min), v.iter().copied().fold(1e-3, f64::max));
        PathColour::Speed(if lo < hi { lo } else { 0.0 }, hi)
    } else {
        PathColour::CrossTrack(finite(&|s| s.cross_track.abs()).into_iter().fold(1e-3, f64::max))
    };
    // each map as wide as the track's aspect needs at the panel's height; the width left over
    // holds the figures a person needs first
    let (x0, x1, y0, y1) = track_extent(track);
    let map_w = (((x1 - x0) / (y1 - y0)) * (top as f64 - 70.0) + 70.0).clamp(250.0, w as f64);
    let n = runs.len().max(1);
    let maps_w = ((map_w * n as f64).min(w as f64)) as i32;
    let (maps, rest) = upper.split_horizontally(maps_w);
    let panels = maps.split_evenly((1, n));
    for (area, (name, run)) in panels.iter().zip(runs) {
        let s = &run.summary;
        let caption = if racing {
            format!("{name}: path coloured by speed")
        } else {
            format!("{name}: post-shift position RMSE {:.4} m", s.post_shift.rmse.position)
        };
        let mut overlay = Overlay::of_run(run, colour);
        overlay.line = line.map(|l| l.points.iter().map(|p| [p.x, p.y]).collect());
        track_panel(area, track, &caption, Some(overlay))?;
    }
    if rest.dim_in_pixel().0 >= 250 {
        figures_panel(&rest, runs)?;
    }
    let rows = lower.split_evenly((n_series, 1));
    let half = runs.iter().find_map(|(_, r)| r.summary.track_half_width_m);
    let t_end = t_end(runs);
    let next = if racing {
        // a racer leaves the centre line on purpose: what counts is the room to the border
        let mut levels = Vec::new();
        if half.is_some() {
            levels.push(Level { y: 0.0, label: "the border".into(), style: RED.stroke_width(2) });
        }
        if let Some(m) = runs.iter().find_map(|(_, r)| r.summary.race.as_ref().and_then(|r| r.margin_m)) {
            levels.push(Level {
                y: m,
                label: format!("margin kept ({m:.3} m)"),
                style: RED.mix(0.5).stroke_width(1),
            });
        }
        let h = half.unwrap_or(f64::NAN);
        laps_panel(&rows[0], runs)?;
        series_panel(&rows[1], runs, "speed [m/s]", "speed |v|", &|s| s.x[3].hypot(s.x[4]), &[])?;
        series_panel(
            &rows[2],
            runs,
            "to the border [m]",
            &format!("room to the nearer border: half-width {h:.3} m - |cross-track|"),
            &|s| h - s.cross_track.abs(),
            &levels,
        )?;
        match line {
            Some(l) if line_row => {
                line_speed_panel(&rows[3], track, runs, l)?;
                4
            }
            _ => 3,
        }
    } else {
        let levels: Vec<Level> = half
            .into_iter()
            .flat_map(|h| [h, -h])
            .map(|y| Level { y, label: format!("border ({:+.3} m)", y), style: RED.stroke_width(1) })
            .collect();
        series_panel(
            &rows[0],
            runs,
            "cross-track [m]",
            "cross-track position error",
            &|s| s.cross_track,
            &levels,
        )?;
        series_panel(&rows[1], runs, "vx [m/s]", "forward speed", &|s| s.x[3], &[])?;
        2
    };
    for (area, (name, run)) in rows[next..].iter().zip(ensembles) {
        weights_panel(area, name, run, t_end)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Escapes text for HTML.
pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The label of a bar chart's category at `x` (categories sit at 0, 1, ...; between them, none).
fn category(labels: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
        labels[i as usize].clone()
    } else {
        String::new()
    }
}

/// A chart into a `<figure>`, or a line that says why it failed.
fn push_figure(h: &mut String, chart: Result<String, String>) {
    use std::fmt::Write;
    let _ = writeln!(h, "<figure>");
    match chart {
        Ok(svg) => h.push_str(&svg),
        Err(e) => {
            let _ = write!(h, "<p>chart failed: {}</p>", esc(&e));
        }
    }
    let _ = writeln!(h, "</figure>");
}

/// Racing study: the mean lap before and after the shift of every tier and controller, one panel
/// per scenario, the axis from just below the fastest lap (the laps differ by percent).
fn lap_chart(table: &glassbox::experiments::study::Table) -> Result<String, String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let mut scenarios: Vec<glassbox::experiments::scenario::Scenario> =
        table.race.iter().map(|r| r.scenario).collect();
    scenarios.dedup();
    let mut svg = String::new();
    {
        let most = scenarios
            .iter()
            .map(|sc| table.race.iter().filter(|r| r.scenario == *sc).count())
            .max()
            .unwrap_or(1)
            .max(1);
        let pw = (90 * most as u32 + 120).max(420);
        let root =
            SVGBackend::with_string(&mut svg, (pw * scenarios.len().max(1) as u32, 380)).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let panels = root.split_evenly((1, scenarios.len().max(1)));
        for (area, sc) in panels.iter().zip(&scenarios) {
            let here: Vec<&glassbox::experiments::study::RaceRow> =
                table.race.iter().filter(|r| r.scenario == *sc).collect();
            let labels: Vec<String> = here
                .iter()
                .map(|r| match r.tier {
                    Some(t) => format!("{} {}", t.name(), r.controller.name()),
                    None => r.controller.name().to_string(),
                })
                .collect();
            let laps: Vec<f64> = here
                .iter()
                .flat_map(|r| [r.lap_pre_s, r.lap_post_s])
                .flatten()
                .filter(|v| v.is_finite())
                .collect();
            let (lo, hi) = finite_range(laps.iter().copied());
            let (lo, hi) = (lo - 0.5 * (hi - lo), hi + 0.6 * (hi - lo)); // headroom for the legend
            let n = here.len() as f64;
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{}: mean lap time", sc.name()), ("sans-serif", 15))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(55)
                .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
                .map_err(e)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(here.len().max(1))
                .x_label_formatter(&|x| category(&labels, *x))
                .y_desc("lap [s]")
                .draw()
                .map_err(e)?;
            for (k, (name, colour)) in
                // opaque colours: the grid must not show through the bars
                [("before the shift", RGBColor(158, 202, 225)), ("after the shift", RUN_COLOURS[0])]
                        .into_iter()
                        .enumerate()
            {
                let off = if k == 0 { -0.2 } else { 0.2 };
                let bars: Vec<(f64, f64)> = here
                    .iter()
                    .enumerate()
                    .filter_map(|(i, r)| {
                        Some((i as f64 + off, if k == 0 { r.lap_pre_s } else { r.lap_post_s }?))
                    })
                    .filter(|(_, v)| v.is_finite())
                    .collect();
                chart
                    .draw_series(
                        bars.iter()
                            .map(|(x, v)| Rectangle::new([(x - 0.17, lo), (x + 0.17, *v)], colour.filled())),
                    )
                    .map_err(e)?
                    .label(name)
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], colour.filled()));
                chart
                    .draw_series(bars.iter().map(|(x, v)| {
                        Text::new(format!("{v:.2}"), (x - 0.17, *v + 0.02 * (hi - lo)), ("sans-serif", 10))
                    }))
                    .map_err(e)?;
                // a lap that was not completed (off the track, or the run ended first) is said
                let missing = here.iter().enumerate().filter(|(_, r)| {
                    !(if k == 0 { r.lap_pre_s } else { r.lap_post_s }).is_some_and(f64::is_finite)
                });
                chart
                    .draw_series(missing.map(|(i, _)| {
                        Text::new(
                            "no lap",
                            (i as f64 + off - 0.17, lo + 0.03 * (hi - lo)),
                            ("sans-serif", 10),
                        )
                    }))
                    .map_err(e)?;
            }
            legend(&mut chart, SeriesLabelPosition::UpperLeft, 12)?;
        }
        root.present().map_err(e)?;
    }
    Ok(svg)
}

/// Bar chart: post-shift position RMSE per tier, frozen and adaptive side by side, with the 95%
/// intervals as whiskers, one panel per scenario.
fn bar_chart(table: &glassbox::experiments::study::Table) -> Result<String, String> {
    let e = |e: DrawingAreaErrorKind<std::io::Error>| e.to_string();
    let rows: Vec<&glassbox::experiments::study::Row> =
        table.rows.iter().filter(|r| r.metric == "position").collect();
    let mut scenarios: Vec<glassbox::experiments::scenario::Scenario> =
        rows.iter().map(|r| r.scenario).collect();
    scenarios.dedup();
    let tiers = &table.settings.tiers;
    let mut svg = String::new();
    {
        let w = 420 * scenarios.len().max(1) as u32;
        let root = SVGBackend::with_string(&mut svg, (w, 360)).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let panels = root.split_evenly((1, scenarios.len().max(1)));
        for (area, sc) in panels.iter().zip(&scenarios) {
            let here: Vec<&&glassbox::experiments::study::Row> =
                rows.iter().filter(|r| r.scenario == *sc).collect();
            let top = here
                .iter()
                .flat_map(|r| {
                    [r.post_frozen.ci95[1], r.post_adaptive.ci95[1], r.post_frozen.mean, r.post_adaptive.mean]
                })
                .filter(|v| v.is_finite())
                .fold(1e-3, f64::max)
                * 1.5; // headroom for the legend above the bars
            let n = tiers.len() as f64;
            let labels: Vec<String> = tiers.iter().map(|t| format!("tier {}", t.name())).collect();
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{}: post-shift position RMSE", sc.name()), ("sans-serif", 15))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(55)
                .build_cartesian_2d(-0.5..n - 0.5, 0.0..top)
                .map_err(e)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(tiers.len())
                .x_label_formatter(&|x| category(&labels, *x))
                .y_desc("RMSE [m]")
                .draw()
                .map_err(e)?;
            for (k, (name, colour)) in
                [("frozen (B)", RUN_COLOURS[1]), ("adaptive (A)", RUN_COLOURS[0])].iter().enumerate()
            {
                let off = if k == 0 { -0.2 } else { 0.2 };
                let bars: Vec<(f64, glassbox::experiments::study::Estimate)> = here
                    .iter()
                    .filter_map(|r| {
                        let i = tiers.iter().position(|t| *t == r.tier)? as f64;
                        Some((i + off, if k == 0 { r.post_frozen } else { r.post_adaptive }))
                    })
                    .collect();
                let c = *colour;
                chart
                    .draw_series(
                        bars.iter().map(|(x, est)| {
                            Rectangle::new([(x - 0.17, 0.0), (x + 0.17, est.mean)], c.filled())
                        }),
                    )
                    .map_err(e)?
                    .label(*name)
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], c.filled()));
                chart
                    .draw_series(bars.iter().map(|(x, est)| {
                        PathElement::new(vec![(*x, est.ci95[0]), (*x, est.ci95[1])], BLACK.stroke_width(2))
                    }))
                    .map_err(e)?;
            }
            legend(&mut chart, SeriesLabelPosition::UpperLeft, 12)?;
        }
        root.present().map_err(e)?;
    }
    Ok(svg)
}

/// The study report: one self-contained XHTML page (inline SVG, no network): the table, the bar
/// chart, and for the first seed of every tier x scenario the adaptive and frozen runs' figure.
pub fn study_html(
    table: &glassbox::experiments::study::Table,
    records: &[glassbox::experiments::study::RunRecord],
    track: Option<&Track>,
) -> String {
    use glassbox::experiments::scenario::ControllerKind;
    use std::fmt::Write;
    let st = &table.settings;
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html xmlns=\"http://www.w3.org/1999/xhtml\" lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n<title>glassbox study: {}</title>\n<style>body {{ font-family: sans-serif; margin: 2em; }} table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #bbb; padding: 3px 8px; text-align: right; }} th {{ background: #eee; }} figure {{ margin: 1em 0; }}</style>\n</head>\n<body>\n",
        esc(&st.track)
    );
    let _ = writeln!(
        h,
        "<h1>Phase II: closed-loop plasticity</h1>\n<p>Car {}, track {}, tiers {}, scenarios {}, {} seed(s) where the configuration is random, solver {}, Governor {}, v_ref {} m/s, shift at {} s of {} s; {} runs.</p>",
        esc(&st.car),
        esc(&st.track),
        st.tiers.iter().map(|t| t.name()).collect::<Vec<_>>().join(", "),
        st.scenarios.iter().map(|s| s.name()).collect::<Vec<_>>().join(", "),
        st.seeds,
        esc(st.solver.name()),
        st.governor.name(),
        st.v_ref,
        st.shift_at,
        st.duration,
        table.runs
    );
    let _ = writeln!(h, "<h2>Table</h2>\n<p>Post-shift RMSE: B frozen, A adaptive, (no shift) from the nominal scenario, 95% bootstrap intervals in brackets; mitigation standardised to the Tier 1 pre-shift value; Wilcoxon signed-rank p-value of the paired differences.</p>");
    h.push_str(&super::table::study_table(table).html());
    if !table.references.is_empty() {
        let _ = writeln!(h, "<h2>References</h2>");
        h.push_str(&super::table::references_table(table).html());
    }
    if !table.race.is_empty() {
        let _ = writeln!(h, "<h2>Racing</h2>\n<p>Mean lap times before and after the shift (the first lap from the standing start), off-track samples, the deepest excursion beyond the half-width, the share of solves whose plan used a slack (docs/racing.md).</p>");
        h.push_str(&super::table::race_table(table).html());
        push_figure(&mut h, lap_chart(table));
    }
    if !table.incidents.is_empty() {
        let _ = writeln!(h, "<h2>Runs that left the track</h2>\n<ul>");
        for i in &table.incidents {
            let _ = writeln!(h, "<li>{}</li>", esc(i));
        }
        let _ = writeln!(h, "</ul>");
    }
    let _ = writeln!(h, "<h2>Post-shift position RMSE</h2>");
    push_figure(&mut h, bar_chart(table));
    if let Some(track) = track {
        let _ = writeln!(h, "<h2>Runs (first seed)</h2>");
        for &sc in &st.scenarios {
            for &tier in &st.tiers {
                let find = |c| {
                    records.iter().find(|r| {
                        r.key.tier == Some(tier)
                            && r.key.scenario == sc
                            && r.key.controller == c
                            && r.trace.is_some()
                    })
                };
                let (Some(a), Some(f)) = (find(ControllerKind::Adaptive), find(ControllerKind::Frozen))
                else {
                    continue;
                };
                let (Some(ra), Some(rf)) = (a.as_run(), f.as_run()) else { continue };
                let title =
                    format!("{}, tier {}, seed {}: adaptive vs frozen", sc.name(), tier.name(), a.key.seed);
                let _ = writeln!(h, "<h3>{}</h3>\n<figure>", esc(&title));
                h.push_str(&run_figure(track, &[("adaptive", &ra), ("frozen", &rf)], &title));
                let _ = writeln!(h, "</figure>");
            }
        }
    }
    h.push_str("</body>\n</html>\n");
    h
}
