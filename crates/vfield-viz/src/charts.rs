//! Charts: curves (PR curves, one line per series) and grouped bars with error bars (AP per row and domain).

use plotters::prelude::*;

use crate::{Image, VizError, draw_err, draw_legend, ensure_font};

/// Series colours, in order (colour-blind-safe Okabe-Ito, then greys).
const PALETTE: [RGBColor; 10] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 94, 240),
    RGBColor(0, 0, 0),
    RGBColor(120, 120, 120),
    RGBColor(180, 180, 60),
];

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// One line of a [`curve_figure`]: its legend label and its `(x, y)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// Points, in drawing order.
    pub points: Vec<(f64, f64)>,
}

/// Lines on `[0, 1] x [0, 1]` axes (a PR curve: recall on x, precision on y), with axis labels and a legend.
///
/// # Errors
/// [`VizError::Input`] for no curve or a non-finite point, [`VizError::Draw`].
pub fn curve_figure(
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: &[Curve],
    width: u32,
    height: u32,
) -> Result<Image, VizError> {
    const FIG: &str = "curve figure";
    ensure_font()?;
    if curves.is_empty() {
        return Err(VizError::Input { figure: FIG, message: "no curve to draw".into() });
    }
    if curves.iter().flat_map(|c| &c.points).any(|(x, y)| !x.is_finite() || !y.is_finite()) {
        return Err(VizError::Input { figure: FIG, message: "a point is not finite".into() });
    }
    let mut img = Image::blank(width, height);
    {
        let root = BitMapBackend::with_buffer(&mut img.rgb, (width, height)).into_drawing_area();
        let e = draw_err(FIG);
        root.fill(&WHITE).map_err(&e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..1.0, 0.0..1.02)
            .map_err(&e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 238))
            .draw()
            .map_err(&e)?;
        for (i, c) in curves.iter().enumerate() {
            let style = colour(i).stroke_width(2);
            chart
                .draw_series(LineSeries::new(c.points.iter().copied(), style))
                .map_err(&e)?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerLeft).map_err(&e)?;
        root.present().map_err(&e)?;
    }
    Ok(img)
}

/// One bar of a [`bar_figure`]: its height and, when known, the error bar's ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bar {
    /// The value.
    pub value: f64,
    /// The error bar, `(low, high)`.
    pub error: Option<(f64, f64)>,
}

/// Grouped bars: one group per category along x (e.g. a domain), one bar per series within it (e.g. a training
/// row), with error bars and a legend of the series. `bars[s][g]` is series `s` in group `g`; `None` leaves the
/// slot empty.
///
/// # Errors
/// [`VizError::Input`] for no group or series, a series of another length than the groups, a non-finite value;
/// [`VizError::Draw`].
pub fn bar_figure(
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[String],
    bars: &[Vec<Option<Bar>>],
    width: u32,
    height: u32,
) -> Result<Image, VizError> {
    const FIG: &str = "bar figure";
    ensure_font()?;
    if groups.is_empty() || series.is_empty() || bars.len() != series.len() {
        return Err(VizError::Input { figure: FIG, message: "no group, no series, or one bar list per series".into() });
    }
    if bars.iter().any(|b| b.len() != groups.len()) {
        return Err(VizError::Input { figure: FIG, message: "every series needs one slot per group".into() });
    }
    let all = bars.iter().flatten().flatten();
    if all.clone().any(|b| !b.value.is_finite() || b.error.is_some_and(|(l, h)| !l.is_finite() || !h.is_finite())) {
        return Err(VizError::Input { figure: FIG, message: "a value is not finite".into() });
    }
    let top = all.map(|b| b.error.map_or(b.value, |(_, h)| h.max(b.value))).fold(1.0f64, f64::max) * 1.08;
    let n_g = groups.len() as f64;
    let n_s = series.len() as f64;
    let mut img = Image::blank(width, height);
    {
        let root = BitMapBackend::with_buffer(&mut img.rgb, (width, height)).into_drawing_area();
        let e = draw_err(FIG);
        root.fill(&WHITE).map_err(&e)?;
        // The legend is as wide as its longest label (at most half the figure), so that no label is cut off.
        let font = ("sans-serif", 12).into_font();
        let mut text_w = 0;
        for name in series {
            let (w, _) = font.box_size(name).map_err(|err| VizError::Draw { figure: FIG, message: err.to_string() })?;
            text_w = text_w.max(w);
        }
        let legend_w = (text_w + 40).clamp(150, width / 2);
        let (plot, legend) = root.split_horizontally(width.saturating_sub(legend_w));
        let names = groups.to_vec();
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..n_g, 0.0..top)
            .map_err(&e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len() * 2 + 1)
            .x_label_formatter(&move |x: &f64| {
                let k = x - 0.5;
                if (k - k.round()).abs() < 1e-6 && k >= 0.0 {
                    names.get(k.round() as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(y_label)
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 238))
            .draw()
            .map_err(&e)?;
        let slot = 0.8 / n_s;
        for (s, row) in bars.iter().enumerate() {
            let c = colour(s);
            for (g, bar) in row.iter().enumerate() {
                let Some(b) = bar else { continue };
                let x0 = g as f64 + 0.1 + slot * s as f64;
                let x1 = x0 + slot * 0.9;
                chart
                    .draw_series(std::iter::once(Rectangle::new([(x0, 0.0), (x1, b.value)], c.filled())))
                    .map_err(&e)?;
                if let Some((lo, hi)) = b.error {
                    let xm = 0.5 * (x0 + x1);
                    let w = slot * 0.25;
                    let black = BLACK.stroke_width(1);
                    for seg in [[(xm, lo), (xm, hi)], [(xm - w, lo), (xm + w, lo)], [(xm - w, hi), (xm + w, hi)]] {
                        chart.draw_series(std::iter::once(PathElement::new(seg.to_vec(), black))).map_err(&e)?;
                    }
                }
            }
        }
        let font = font.color(&BLACK);
        for (s, name) in series.iter().enumerate() {
            let y = 40 + 20 * s as i32;
            legend.draw(&Rectangle::new([(8, y), (22, y + 12)], colour(s).filled())).map_err(&e)?;
            legend.draw(&Text::new(name.clone(), (28, y), font.clone())).map_err(&e)?;
        }
        root.present().map_err(&e)?;
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(img: &Image, c: RGBColor) -> usize {
        img.rgb.chunks(3).filter(|p| p == &[c.0, c.1, c.2]).count()
    }

    #[test]
    fn curves_draw_each_series_in_its_colour() {
        let down: Vec<(f64, f64)> = (0..=40).map(|i| (f64::from(i) / 40.0, 1.0 - f64::from(i) / 80.0)).collect();
        let flat: Vec<(f64, f64)> = (0..=40).map(|i| (f64::from(i) / 40.0, 0.3)).collect();
        let curves = [Curve { label: "easy 80.0".into(), points: down }, Curve { label: "hard".into(), points: flat }];
        let img = curve_figure("Car 3D", "recall", "precision", &curves, 480, 360).unwrap();
        assert_eq!((img.width, img.height, img.rgb.len()), (480, 360, 480 * 360 * 3));
        assert!(count(&img, PALETTE[0]) > 200 && count(&img, PALETTE[1]) > 200);
        let bad = [Curve { label: "x".into(), points: vec![(0.0, f64::NAN)] }];
        assert!(matches!(curve_figure("t", "x", "y", &bad, 100, 100), Err(VizError::Input { .. })));
        assert!(matches!(curve_figure("t", "x", "y", &[], 100, 100), Err(VizError::Input { .. })));
    }

    #[test]
    fn bars_have_heights_in_proportion_and_error_bars() {
        let groups = vec!["KITTI".to_string(), "CrashD".to_string()];
        let series = vec!["standard".to_string(), "3D-VField".to_string()];
        let b = |v: f64| Some(Bar { value: v, error: Some((v - 2.0, v + 2.0)) });
        let bars = vec![vec![b(60.0), b(20.0)], vec![b(30.0), None]];
        let img = bar_figure("AP", "AP R40", &groups, &series, &bars, 640, 360).unwrap();
        // Series 0 has twice the area of series 1 in the first group and a bar in the second; series 1 one bar.
        let (a0, a1) = (count(&img, PALETTE[0]), count(&img, PALETTE[1]));
        assert!(a0 > a1 && a1 > 100, "{a0} {a1}");
        assert!(matches!(
            bar_figure("AP", "y", &groups, &series, &[vec![b(1.0)]], 100, 100),
            Err(VizError::Input { .. })
        ));
    }

    #[test]
    fn a_long_legend_label_is_not_cut_off_at_the_edge() {
        let groups = vec!["KITTI".to_string()];
        let long = "3D-VField, pooled bank (every seed's), a label longer than 210 pixels".to_string();
        let b = Some(Bar { value: 50.0, error: None });
        let ink_at_right_edge = |series: Vec<String>| {
            let (w, h) = (1280u32, 360u32);
            let bars = vec![vec![b]; series.len()];
            let img = bar_figure("AP", "AP R40", &groups, &series, &bars, w, h).unwrap();
            let (w, h) = (w as usize, h as usize);
            (0..h)
                .flat_map(|y| (w - 6..w).map(move |x| 3 * (y * w + x)))
                .filter(|&i| img.rgb[i..i + 3] != [255; 3])
                .count()
        };
        // A short label ends far from the edge; the long one reaches it unless the legend grows to fit it.
        assert_eq!(ink_at_right_edge(vec!["standard".into()]), 0);
        assert_eq!(ink_at_right_edge(vec!["standard".into(), long]), 0);
    }
}
