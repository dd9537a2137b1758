//! A small SVG plot of point trajectories in the image (the paper's Figs. 11f and 17f):
//! one polyline per point, the desired positions marked. Written by hand: it is a few
//! elements of SVG, not worth a plotting dependency.

use std::fmt::Write;

const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
];

/// Renders `tracks[i]` (pixel positions of point i over time) in a `width`×`height` image,
/// with `desired[i]` marked. `title` goes on top.
pub fn image_trajectories(
    width: f64,
    height: f64,
    tracks: &[Vec<(f64, f64)>],
    desired: &[(f64, f64)],
    title: &str,
) -> String {
    let margin = 40.0;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="{vx} {vy} {w} {h}" font-family="sans-serif" font-size="12">"#,
        w = width + 2.0 * margin,
        h = height + 2.0 * margin,
        vx = -margin,
        vy = -margin
    );
    let _ = write!(
        s,
        r##"<rect x="0" y="0" width="{width}" height="{height}" fill="#fafafa" stroke="#333"/>"##
    );
    let _ = write!(s, r#"<text x="0" y="-14">{}</text>"#, escape(title));
    let _ = write!(
        s,
        r#"<text x="{}" y="{}" text-anchor="end">u (px) → ; v (px) ↓</text>"#,
        width,
        height + 24.0
    );
    for (i, track) in tracks.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        if track.len() > 1 {
            let pts: Vec<String> = track.iter().map(|(u, v)| format!("{u:.1},{v:.1}")).collect();
            let _ = write!(
                s,
                r#"<polyline fill="none" stroke="{color}" stroke-width="1.5" points="{}"/>"#,
                pts.join(" ")
            );
        }
        if let Some((u, v)) = track.first() {
            let _ = write!(s, r#"<circle cx="{u:.1}" cy="{v:.1}" r="3" fill="{color}"/>"#);
        }
    }
    for (i, (u, v)) in desired.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let _ = write!(
            s,
            r#"<path d="M{a:.1},{v:.1}H{b:.1}M{u:.1},{c:.1}V{d:.1}" stroke="{color}" stroke-width="2"/><text x="{tx:.1}" y="{ty:.1}" fill="{color}">{i}</text>"#,
            a = u - 6.0,
            b = u + 6.0,
            c = v - 6.0,
            d = v + 6.0,
            tx = u + 7.0,
            ty = v - 7.0
        );
    }
    let _ = write!(
        s,
        r#"<text x="0" y="{}">dot: start · line: trajectory · cross: desired position</text>"#,
        height + 24.0
    );
    s.push_str("</svg>\n");
    s
}

/// A line chart of `series` (name, (x, y) points) against a shared x axis, in the style of
/// the paper's Figs. 12a–e and 17e: one coloured line per component, a zero line, the y
/// range and a legend.
pub fn time_series(title: &str, x_label: &str, series: &[(String, Vec<(f64, f64)>)]) -> String {
    let (w, h, margin) = (640.0, 300.0, 50.0);
    let finite = |v: f64| v.is_finite();
    let all = || {
        series
            .iter()
            .flat_map(|(_, p)| p.iter())
            .filter(|p| finite(p.0) && finite(p.1))
    };
    let (x0, x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (mut y0, mut y1) = all().fold((0.0f64, 0.0f64), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    if y1 - y0 < 1e-12 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let sx = |x: f64| (x - x0) / (x1 - x0) * w;
    let sy = |y: f64| h - (y - y0) / (y1 - y0) * h;
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{tw}" height="{th}" viewBox="{vx} {vy} {tw} {th}" font-family="sans-serif" font-size="12"><rect x="0" y="0" width="{w}" height="{h}" fill="#fafafa" stroke="#333"/>"##,
        tw = w + 2.0 * margin + 90.0,
        th = h + 2.0 * margin,
        vx = -margin,
        vy = -margin
    );
    let _ = write!(s, r#"<text x="0" y="-14">{}</text>"#, escape(title));
    let _ = write!(
        s,
        r##"<line x1="0" x2="{w}" y1="{z:.1}" y2="{z:.1}" stroke="#999" stroke-dasharray="4 3"/>"##,
        z = sy(0.0)
    );
    let _ = write!(
        s,
        r#"<text x="-6" y="10" text-anchor="end">{y1:.3}</text><text x="-6" y="{h}" text-anchor="end">{y0:.3}</text><text x="0" y="{ly}">{x0:.0}</text><text x="{w}" y="{ly}" text-anchor="end">{x1:.0} {xl}</text>"#,
        ly = h + 16.0,
        xl = escape(x_label)
    );
    for (i, (name, pts)) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let line: Vec<String> = pts
            .iter()
            .filter(|p| finite(p.0) && finite(p.1))
            .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        if line.len() > 1 {
            let _ = write!(
                s,
                r#"<polyline fill="none" stroke="{color}" stroke-width="1.3" points="{}"/>"#,
                line.join(" ")
            );
        }
        let _ = write!(
            s,
            r#"<text x="{lx}" y="{ly}" fill="{color}">{}</text>"#,
            escape(name),
            lx = w + 10.0,
            ly = 14.0 + 16.0 * i as f64
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plot_has_one_polyline_per_moving_point_and_a_mark_per_desired_point() {
        let svg = image_trajectories(
            640.0,
            480.0,
            &[vec![(1.0, 2.0), (3.0, 4.0)], vec![(5.0, 6.0)]],
            &[(3.0, 4.0), (5.0, 6.0)],
            "a < b",
        );
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert_eq!(svg.matches("<path").count(), 2);
        assert!(svg.contains("a &lt; b") && svg.ends_with("</svg>\n"));
    }

    #[test]
    fn a_time_series_has_one_line_and_one_legend_entry_per_series() {
        let svg = time_series(
            "e",
            "iterations",
            &[
                ("x".into(), vec![(0.0, 1.0), (1.0, 0.5), (2.0, f64::NAN)]),
                ("y".into(), vec![(0.0, -1.0), (2.0, 0.0)]),
            ],
        );
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains(">x</text>") && svg.contains(">y</text>") && !svg.contains("NaN"));
    }
}
