//! A white mark's centre of gravity in a window around its predicted position, with its
//! own grey levels (as ViSP's vpDot2 chooses them): the dark level is the window's lower
//! quartile, the threshold half-way to its brightest (3×3 mean), then three quarters when
//! the mark ran into the window's edge. The mark is the connected component (8-connected)
//! nearest the prediction, of about the expected area; its centre is the grey moment of the
//! component grown by a pixel, the dark level subtracted, so that a pixel half covered by
//! the mark counts half.

/// A grey image, row-major, one byte a pixel, rows `width` bytes apart.
#[derive(Clone, Copy)]
pub struct Grey<'a> {
    pub data: &'a [u8],
    pub width: usize,
    pub height: usize,
}

/// A mark found: its centre of gravity (pixels) and its component's area (pixels at the
/// threshold).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mark {
    pub u: f64,
    pub v: f64,
    pub area: f64,
}

/// Why no mark was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Miss {
    Outside,
    NoContrast,
    NoneNear,
    AtBorder,
    Merged,
}

impl Miss {
    /// The words the tracker reports (the Python side's contract).
    pub fn reason(self) -> &'static str {
        match self {
            Miss::Outside => "outside the image",
            Miss::NoContrast => "no contrast",
            Miss::NoneNear => "no mark near the prediction",
            Miss::AtBorder => "touches its window or the image's border",
            Miss::Merged => "merged with another mark in the image",
        }
    }
}

/// The least contrast (grey levels, brightest less dark) a window must have to hold a mark.
const MIN_CONTRAST: f64 = 30.0;

/// Component statistics: bounding box, pixel count and the sum of its pixels' coordinates.
#[derive(Clone, Copy)]
struct Component {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    count: usize,
    sum_x: f64,
    sum_y: f64,
}

/// The mark nearest `near` in the window of half-size `half` around it, of about `area`
/// pixels when known (0.5–1.5×). A component that also holds one of `others` (the other
/// marks' predicted positions) is two marks merged in the image: neither.
pub fn centroid(img: Grey, near: [f64; 2], half: i64, area: Option<f64>, others: &[[f64; 2]]) -> Result<Mark, Miss> {
    let (w, h) = (img.width as i64, img.height as i64);
    if !(near[0].is_finite() && near[1].is_finite()) || img.data.len() < img.width * img.height {
        return Err(Miss::Outside);
    }
    // Python's round (half to even): the window is the one the tracker always used.
    let (cx, cy) = (near[0].round_ties_even() as i64, near[1].round_ties_even() as i64);
    let (x0, y0) = ((cx - half).max(0), (cy - half).max(0));
    let (x1, y1) = ((cx + half + 1).min(w), (cy + half + 1).min(h));
    if x1 - x0 < 5 || y1 - y0 < 5 || !(x0 <= cx && cx < x1 && y0 <= cy && cy < y1) {
        return Err(Miss::Outside);
    }
    let (x0, y0, ww, wh) = (x0 as usize, y0 as usize, (x1 - x0) as usize, (y1 - y0) as usize);
    // The window, copied once: every pass below reads it in order.
    let mut roi = Vec::with_capacity(ww * wh);
    for y in y0..y0 + wh {
        roi.extend_from_slice(&img.data[y * img.width + x0..y * img.width + x0 + ww]);
    }

    let dark = lower_quartile(&roi);
    let bright = brightest_mean(&roi, ww, wh);
    if bright - dark < MIN_CONTRAST {
        return Err(Miss::NoContrast);
    }
    let mut labels = vec![0u32; ww * wh];
    let mut inside = vec![false; ww * wh];
    let mut stack = Vec::new();
    let mut comps: Vec<Component> = Vec::new();
    let mut why = Miss::NoneNear;
    let mut best = None;
    for level in [0.5, 0.75] {
        // The image is compared in single precision, as numpy compares a float32 window.
        let threshold = (dark + level * (bright - dark)) as f32;
        for (b, &p) in inside.iter_mut().zip(&roi) {
            *b = p as f32 > threshold;
        }
        label(&mut labels, &mut stack, &mut comps, ww, wh, &inside);
        let mut best_d = f64::INFINITY;
        for (j, c) in comps.iter().enumerate() {
            if let Some(a) = area {
                if !(0.5..=1.5).contains(&(c.count as f64 / a)) {
                    continue;
                }
            }
            if c.x0 == 0 || c.y0 == 0 || c.x1 + 1 >= ww || c.y1 + 1 >= wh {
                why = Miss::AtBorder;
                continue;
            }
            let n = c.count as f64;
            let d = (c.sum_x / n + x0 as f64 - near[0]).hypot(c.sum_y / n + y0 as f64 - near[1]);
            if d < best_d {
                best = Some(j);
                best_d = d;
            }
        }
        if best.is_some() {
            break;
        }
    }
    let Some(best) = best else {
        return Err(why);
    };
    let id = best as u32 + 1;
    for o in others {
        let (ox, oy) = (o[0].round_ties_even() - x0 as f64, o[1].round_ties_even() - y0 as f64);
        if ox >= 0.0 && oy >= 0.0 && ox < ww as f64 && oy < wh as f64 && labels[oy as usize * ww + ox as usize] == id {
            return Err(Miss::Merged);
        }
    }
    // The component grown by a pixel (it does not touch the window's edge, so its growth
    // stays inside), weighted by the grey level above the dark one.
    let c = comps[best];
    let (mut total, mut sum_x, mut sum_y) = (0.0, 0.0, 0.0);
    for y in c.y0 - 1..=c.y1 + 1 {
        for x in c.x0 - 1..=c.x1 + 1 {
            let grown = (y - 1..=y + 1).any(|ny| (x - 1..=x + 1).any(|nx| labels[ny * ww + nx] == id));
            if grown {
                let wgt = (roi[y * ww + x] as f64 - dark).max(0.0);
                total += wgt;
                sum_x += wgt * x as f64;
                sum_y += wgt * y as f64;
            }
        }
    }
    Ok(Mark {
        u: sum_x / total + x0 as f64,
        v: sum_y / total + y0 as f64,
        area: c.count as f64,
    })
}

/// The window's grey level of rank n/4 (numpy's `partition` at n // 4), from its histogram.
fn lower_quartile(roi: &[u8]) -> f64 {
    let mut hist = [0usize; 256];
    for &p in roi {
        hist[p as usize] += 1;
    }
    let rank = roi.len() / 4;
    let mut below = 0;
    for (level, &n) in hist.iter().enumerate() {
        below += n;
        if below > rank {
            return level as f64;
        }
    }
    255.0
}

/// The window's brightest 3×3 mean (the window's edges mirrored without repeating the edge
/// pixel, as OpenCV's blur does by default): a single hot pixel is not the mark's level.
/// Sums of three along each row, then of three such rows.
fn brightest_mean(roi: &[u8], ww: usize, wh: usize) -> f64 {
    let mirror = |i: usize, n: usize| -> usize {
        match i {
            0 => 1,
            i if i > n => n - 2,
            i => i - 1,
        }
    };
    // rows[y * ww + x]: the sum of pixels x−1, x, x+1 of row y (indices shifted by one so
    // that −1 and n fall to the mirror).
    let mut rows = vec![0u16; ww * wh];
    for y in 0..wh {
        let r = &roi[y * ww..(y + 1) * ww];
        let out = &mut rows[y * ww..(y + 1) * ww];
        for x in 0..ww {
            out[x] = r[mirror(x, ww)] as u16 + r[x] as u16 + r[mirror(x + 2, ww)] as u16;
        }
    }
    let mut best = 0u16;
    for y in 0..wh {
        let (a, b, c) = (mirror(y, wh), y, mirror(y + 2, wh));
        let (ra, rb, rc) = (
            &rows[a * ww..(a + 1) * ww],
            &rows[b * ww..(b + 1) * ww],
            &rows[c * ww..(c + 1) * ww],
        );
        for x in 0..ww {
            best = best.max(ra[x] + rb[x] + rc[x]);
        }
    }
    (best as f64 / 9.0) as f32 as f64
}

/// 8-connected components of the pixels `inside`, labelled 1, 2, … in the order their
/// first pixel comes in a raster scan (OpenCV's order).
fn label(
    labels: &mut [u32],
    stack: &mut Vec<(usize, usize)>,
    comps: &mut Vec<Component>,
    ww: usize,
    wh: usize,
    inside: &[bool],
) {
    labels.fill(0);
    comps.clear();
    for sy in 0..wh {
        for sx in 0..ww {
            if labels[sy * ww + sx] != 0 || !inside[sy * ww + sx] {
                continue;
            }
            let id = comps.len() as u32 + 1;
            let mut c = Component {
                x0: sx,
                y0: sy,
                x1: sx,
                y1: sy,
                count: 0,
                sum_x: 0.0,
                sum_y: 0.0,
            };
            labels[sy * ww + sx] = id;
            stack.push((sx, sy));
            while let Some((x, y)) = stack.pop() {
                c.x0 = c.x0.min(x);
                c.y0 = c.y0.min(y);
                c.x1 = c.x1.max(x);
                c.y1 = c.y1.max(y);
                c.count += 1;
                c.sum_x += x as f64;
                c.sum_y += y as f64;
                for ny in y.saturating_sub(1)..(y + 2).min(wh) {
                    for nx in x.saturating_sub(1)..(x + 2).min(ww) {
                        let k = ny * ww + nx;
                        if labels[k] == 0 && inside[k] {
                            labels[k] = id;
                            stack.push((nx, ny));
                        }
                    }
                }
            }
            comps.push(c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc of grey `fg` on `bg`, each pixel the mean of a 16×16 grid of samples inside it
    /// (a camera integrates light over its pixels); pixel (x, y) covers [x−½, x+½].
    fn disc(w: usize, h: usize, discs: &[(f64, f64, f64)], bg: f64, fg: f64) -> Vec<u8> {
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut inside = 0;
                for sy in 0..16 {
                    for sx in 0..16 {
                        let (px, py) = (
                            x as f64 - 0.5 + (sx as f64 + 0.5) / 16.0,
                            y as f64 - 0.5 + (sy as f64 + 0.5) / 16.0,
                        );
                        inside += discs.iter().any(|&(cx, cy, r)| (px - cx).hypot(py - cy) <= r) as u32;
                    }
                }
                img[y * w + x] = (bg + (fg - bg) * inside as f64 / 256.0).round() as u8;
            }
        }
        img
    }

    fn grey(data: &[u8], width: usize, height: usize) -> Grey<'_> {
        Grey { data, width, height }
    }

    #[test]
    fn an_area_sampled_discs_centroid_is_its_centre() {
        // Centres off the pixel grid by arbitrary fractions; the centroid of a disc is its
        // centre, so the error is the sampling's and the grey levels' rounding.
        for (k, &(cx, cy, r)) in [(40.3, 37.71, 6.0), (41.77, 44.2, 3.5), (38.5, 39.5, 9.25)]
            .iter()
            .enumerate()
        {
            let img = disc(80, 80, &[(cx, cy, r)], 20.0, 230.0);
            let m = centroid(grey(&img, 80, 80), [cx + 1.4, cy - 0.8], 30, None, &[]).unwrap();
            let e = (m.u - cx).hypot(m.v - cy);
            assert!(
                e < 0.02,
                "disc {k}: centroid {:?} is {e:.4} px from ({cx}, {cy})",
                (m.u, m.v)
            );
            let truth = std::f64::consts::PI * r * r;
            assert!(
                (m.area / truth - 1.0).abs() < 0.15,
                "disc {k}: area {} against {truth:.1}",
                m.area
            );
        }
    }

    #[test]
    fn the_component_nearest_the_prediction_of_the_expected_area_is_the_mark() {
        let img = disc(
            100,
            60,
            &[(30.2, 30.1, 5.0), (60.6, 29.4, 5.0), (80.0, 30.0, 2.0)],
            10.0,
            240.0,
        );
        let g = grey(&img, 100, 60);
        let m = centroid(g, [55.0, 30.0], 40, None, &[]).unwrap();
        assert!((m.u - 60.6).abs() < 0.05 && (m.v - 29.4).abs() < 0.05, "{m:?}");
        // The small disc is nearer, but a quarter of the expected area.
        let m = centroid(g, [72.0, 30.0], 20, Some(78.5), &[]).unwrap();
        assert!((m.u - 60.6).abs() < 0.05, "{m:?}");
    }

    #[test]
    fn no_mark_is_reported_where_there_is_none_and_each_miss_says_why() {
        let img = disc(80, 80, &[(40.0, 40.0, 6.0)], 20.0, 230.0);
        let g = grey(&img, 80, 80);
        assert_eq!(centroid(g, [200.0, 40.0], 20, None, &[]), Err(Miss::Outside));
        assert_eq!(centroid(g, [f64::NAN, 40.0], 20, None, &[]), Err(Miss::Outside));
        let flat = vec![90u8; 80 * 80];
        assert_eq!(
            centroid(grey(&flat, 80, 80), [40.0, 40.0], 20, None, &[]),
            Err(Miss::NoContrast)
        );
        // A disc cut by the image's edge (leaving the view).
        let cut = disc(80, 80, &[(3.0, 40.0, 6.0)], 20.0, 230.0);
        assert_eq!(
            centroid(grey(&cut, 80, 80), [5.0, 40.0], 20, None, &[]),
            Err(Miss::AtBorder)
        );
        // Another mark's prediction on the same blob.
        assert_eq!(centroid(g, [40.0, 40.0], 20, None, &[[38.0, 41.0]]), Err(Miss::Merged));
        assert!(centroid(g, [40.0, 40.0], 20, None, &[[60.0, 60.0]]).is_ok());
        // A disc of another size than the one expected.
        assert_eq!(centroid(g, [40.0, 40.0], 20, Some(400.0), &[]), Err(Miss::NoneNear));
    }

    #[test]
    fn the_brightest_mean_mirrors_the_windows_edges() {
        // A bright pixel in a corner: its 3×3 mean counts it once, and its mirrored
        // neighbours (row 1 and column 1) as their own values.
        let mut roi = vec![0u8; 6 * 5];
        roi[0] = 90;
        roi[1] = 9;
        roi[6] = 18;
        // Around (0, 0): rows −1 and 1 are both row 1, columns −1 and 1 both column 1.
        let corner = (90.0 + 2.0 * 9.0 + 2.0 * 18.0) / 9.0;
        assert!((brightest_mean(&roi, 6, 5) - corner).abs() < 1e-4);
    }

    #[test]
    fn the_lower_quartile_is_numpys_partition_at_a_quarter() {
        // 5×5 window of the levels 0..25 shuffled: rank 25 // 4 = 6 is level 6.
        let data: Vec<u8> = (0..25u8).map(|i| (i * 7) % 25).collect();
        assert_eq!(lower_quartile(&data), 6.0);
    }
}
