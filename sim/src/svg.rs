//! Plots as SVG through plotters: the points' image trajectories (the paper's Figs. 11f and
//! 17f), line charts of time series (Figs. 12a–e, 17e) and, in `latency`, servo-bench's
//! percentile plot. Axes with ticks and units, a legend per series.

use plotters::prelude::*;

/// The series' colours, in order (plotters' own palette).
pub fn color(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// Renders `tracks[i]` (pixel positions of point i over time) in a `width`×`height` image,
/// with the start of each track as a dot and `desired[i]` as a cross. `title` goes on top.
pub fn image_trajectories(
    width: f64,
    height: f64,
    tracks: &[Vec<(f64, f64)>],
    desired: &[(f64, f64)],
    title: &str,
) -> String {
    let mut out = String::new();
    {
        let size = (
            (width as u32).clamp(320, 1600) + 120,
            (height as u32).clamp(240, 1200) + 110,
        );
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        let _ = root.fill(&WHITE);
        // v grows downwards, as in the image.
        if let Ok(mut chart) = ChartBuilder::on(&root)
            .caption(format!("{title} — dot: start, cross: desired"), ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..width, height..0.0)
        {
            let _ = chart
                .configure_mesh()
                .x_desc("u (px)")
                .y_desc("v (px)")
                .light_line_style(RGBColor(235, 235, 235))
                .draw();
            for (i, track) in tracks.iter().enumerate() {
                let c = color(i);
                let points: Vec<(f64, f64)> = track
                    .iter()
                    .copied()
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .collect();
                let start = points.first().copied();
                labelled_line(&mut chart, points, i, &format!("point {i}"));
                if let Some(p) = start {
                    let _ = chart.draw_series(std::iter::once(Circle::new(p, 3, c.filled())));
                }
            }
            for (i, &p) in desired.iter().enumerate() {
                let _ = chart.draw_series(std::iter::once(Cross::new(p, 6, color(i).stroke_width(2))));
            }
            legend(&mut chart, SeriesLabelPosition::UpperRight);
        }
        let _ = root.present();
    }
    out_or_empty(out)
}

/// A line chart of `series` (name, (x, y) points) against a shared x axis labelled
/// `x_label`: one coloured line per series, a dashed zero line, a legend.
pub fn time_series(title: &str, x_label: &str, series: &[(String, Vec<(f64, f64)>)]) -> String {
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let all = || series.iter().flat_map(|(_, p)| p.iter()).filter(finite);
    let (x0, x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (mut y0, mut y1) = all().fold((0.0f64, 0.0f64), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    if y1 - y0 < 1e-12 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0, x1)
    } else {
        (0.0, 1.0)
    };
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (820, 380)).into_drawing_area();
        let _ = root.fill(&WHITE);
        if let Ok(mut chart) = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        {
            let _ = chart
                .configure_mesh()
                .x_desc(x_label)
                .light_line_style(RGBColor(235, 235, 235))
                .draw();
            let _ = chart.draw_series(DashedLineSeries::new(
                vec![(x0, 0.0), (x1, 0.0)],
                4,
                3,
                BLACK.mix(0.4).stroke_width(1),
            ));
            for (i, (name, pts)) in series.iter().enumerate() {
                labelled_line(&mut chart, pts.iter().filter(finite).copied().collect(), i, name);
            }
            legend(&mut chart, SeriesLabelPosition::UpperRight);
        }
        let _ = root.present();
    }
    out_or_empty(out)
}

/// Series `i`'s line through `points`, with its legend entry `name`.
pub fn labelled_line<X, Y>(
    chart: &mut ChartContext<'_, SVGBackend<'_>, Cartesian2d<X, Y>>,
    points: Vec<(f64, f64)>,
    i: usize,
    name: &str,
) where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let c = color(i);
    if let Ok(a) = chart.draw_series(LineSeries::new(points, c.stroke_width(2))) {
        a.label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
    }
}

/// The legend of the chart's labelled series, boxed, at `position`.
pub fn legend<'a, 'b: 'a, X, Y>(
    chart: &mut ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>,
    position: SeriesLabelPosition,
) where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let _ = chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(position)
        .draw();
}

/// plotters' SVG ends without a newline; files end with one.
pub fn out_or_empty(mut s: String) -> String {
    if !s.ends_with('\n') {
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether the SVG has a text element reading `t` (plotters puts it on a line of its own).
    fn has_text(svg: &str, t: &str) -> bool {
        svg.contains(&format!(">\n{t}\n</text>"))
    }

    #[test]
    fn the_plot_has_a_legend_entry_per_point_and_escapes_its_title() {
        let svg = image_trajectories(
            640.0,
            480.0,
            &[vec![(1.0, 2.0), (3.0, 4.0)], vec![(5.0, 6.0)]],
            &[(3.0, 4.0), (5.0, 6.0)],
            "a < b",
        );
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert!(svg.contains("a &lt; b") && !svg.contains("a < b"), "title not escaped");
        assert!(has_text(&svg, "point 0") && has_text(&svg, "point 1"), "legend missing");
        assert!(
            has_text(&svg, "u (px)") && has_text(&svg, "v (px)"),
            "axis units missing"
        );
    }

    #[test]
    fn a_time_series_has_a_legend_entry_per_series_and_skips_non_finite_points() {
        let svg = time_series(
            "e",
            "iterations",
            &[
                ("x".into(), vec![(0.0, 1.0), (1.0, 0.5), (2.0, f64::NAN)]),
                ("y".into(), vec![(0.0, -1.0), (2.0, 0.0)]),
            ],
        );
        assert!(has_text(&svg, "x") && has_text(&svg, "y") && has_text(&svg, "iterations"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
    }
}
