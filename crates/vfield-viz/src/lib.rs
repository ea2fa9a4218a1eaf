//! # vfield-viz
//!
//! The figures a reader would rather look at than read, drawn with plotters' bitmap backend into an RGB buffer
//! (PNG by the `png` crate, written atomically), text in an embedded DejaVu Sans (no system fonts):
//!
//! | function | figure |
//! |---|---|
//! | [`field_figure`] | one object before and after a field, in its own frame, points coloured by their displacement along the view ray, in cm (the paper's Figs. 1 and 4) |
//! | [`bev_figure`] | a frame from above: points coloured by height, ground truth and predicted boxes, the sensor |
//! | [`curve_figure`] | lines on unit axes with a legend (PR curves) |
//! | [`bar_figure`] | grouped bars with error bars (AP per training row and domain) |
//! | [`Image::save_png`] | the PNG file |
//!
//! and the colour maps they share ([`diverging`], [`sequential`]), which `vfield render` also writes into PLY
//! files (`crashd_io::ply`) so that a viewer shows the same colours.

use std::path::Path;
use std::sync::Once;

use crashd_io::IoError;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use vfield_geom::Box3;

mod charts;
pub use charts::{Bar, Curve, bar_figure, curve_figure};

/// DejaVu Sans (Bitstream Vera licence, `fonts/LICENSE-DejaVu.txt`).
static FONT: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Why a figure could not be made.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// plotters refused to draw (the message is plotters').
    #[error("drawing {figure}: {message}")]
    Draw {
        /// Which figure.
        figure: &'static str,
        /// plotters' error.
        message: String,
    },
    /// The input cannot be drawn (no points, a non-finite coordinate...).
    #[error("{figure}: {message}")]
    Input {
        /// Which figure.
        figure: &'static str,
        /// What is wrong.
        message: String,
    },
    /// Encoding or writing the file.
    #[error("{}: {message}", path.display())]
    Encode {
        /// The file.
        path: std::path::PathBuf,
        /// The encoder's error.
        message: String,
    },
    /// The file system.
    #[error(transparent)]
    Io(#[from] IoError),
}

/// An RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    fn blank(width: u32, height: u32) -> Self {
        Self { width, height, rgb: vec![255; width as usize * height as usize * 3] }
    }

    /// The PNG file's bytes.
    ///
    /// # Errors
    /// [`VizError::Encode`].
    pub fn png_bytes(&self, path: &Path) -> Result<Vec<u8>, VizError> {
        let enc_err = |e: png::EncodingError| VizError::Encode { path: path.into(), message: e.to_string() };
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.width, self.height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().map_err(enc_err)?;
            w.write_image_data(&self.rgb).map_err(enc_err)?;
        }
        Ok(out)
    }

    /// Writes the PNG atomically.
    ///
    /// # Errors
    /// [`VizError::Encode`] or [`VizError::Io`].
    pub fn save_png(&self, path: &Path) -> Result<(), VizError> {
        crashd_io::write_atomic(path, &self.png_bytes(path)?)?;
        Ok(())
    }
}

fn draw_err<E: std::error::Error + Send + Sync>(figure: &'static str) -> impl Fn(DrawingAreaErrorKind<E>) -> VizError {
    move |e| VizError::Draw { figure, message: e.to_string() }
}

fn ensure_font() -> Result<(), VizError> {
    let mut result = Ok(());
    REGISTER.call_once(|| {
        if register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            result = Err(VizError::Draw { figure: "font", message: "the embedded font does not parse".into() });
        }
    });
    result
}

/// Blue (negative) - white - red (positive) for `t` in `[-1, 1]`.
#[must_use]
pub fn diverging(t: f64) -> [u8; 3] {
    let t = if t.is_finite() { t.clamp(-1.0, 1.0) } else { 0.0 };
    let (from, to) = if t < 0.0 {
        ([247.0, 247.0, 247.0], [33.0, 102.0, 172.0])
    } else {
        ([247.0, 247.0, 247.0], [178.0, 24.0, 43.0])
    };
    let a = t.abs();
    std::array::from_fn(|i| (from[i] + (to[i] - from[i]) * a).round() as u8)
}

/// A perceptually ordered dark-blue - teal - yellow map (viridis' end points and middle) for `t` in `[0, 1]`.
#[must_use]
pub fn sequential(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] =
        [[68.0, 1.0, 84.0], [59.0, 82.0, 139.0], [33.0, 145.0, 140.0], [94.0, 201.0, 98.0], [253.0, 231.0, 37.0]];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 } * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    std::array::from_fn(|c| (STOPS[i][c] + (STOPS[i + 1][c] - STOPS[i][c]) * f).round() as u8)
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// One object before and after a deformation.
#[derive(Debug, Clone)]
pub struct FieldView<'a> {
    /// The object's box.
    pub object: Box3,
    /// Its points before (LiDAR frame, the points inside the box).
    pub before: &'a [[f32; 4]],
    /// The same points after, same order.
    pub after: &'a [[f32; 4]],
    /// The sensor origin the rays start from.
    pub origin: [f64; 3],
    /// Title line (bank, group, variant, frame).
    pub title: String,
    /// The colour scale's half range in cm (the field's eps, so figures of one bank compare).
    pub scale_cm: f64,
}

/// The signed displacement of each point along its view ray, cm (positive: away from the sensor).
#[must_use]
pub fn along_ray_cm(before: &[[f32; 4]], after: &[[f32; 4]], origin: [f64; 3]) -> Vec<f32> {
    before
        .iter()
        .zip(after)
        .map(|(b, a)| {
            let r = [f64::from(b[0]) - origin[0], f64::from(b[1]) - origin[1], f64::from(b[2]) - origin[2]];
            let len = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt().max(1e-9);
            let d: f64 = (0..3).map(|i| (f64::from(a[i]) - f64::from(b[i])) * r[i] / len).sum();
            (d * 100.0) as f32
        })
        .collect()
}

/// A point in the object's frame: `(along the heading, up, left)`, the axes of plotters' 3D chart `(x, y, z)`.
fn local(b: &Box3, p: &[f32; 4]) -> (f64, f64, f64) {
    let (s, c) = b.yaw.sin_cos();
    let d = [f64::from(p[0]) - b.center.x, f64::from(p[1]) - b.center.y, f64::from(p[2]) - b.center.z];
    (c * d[0] + s * d[1], d[2], -s * d[0] + c * d[1])
}

/// The figure of [`FieldView`]: the object before (grey) and after (coloured by [`along_ray_cm`]) side by side,
/// seen from the same viewpoint in its own frame, its box as a wireframe, and the colour bar in cm.
///
/// # Errors
/// [`VizError::Input`] for no points or mismatched lists, [`VizError::Draw`].
pub fn field_figure(view: &FieldView<'_>, width: u32, height: u32) -> Result<Image, VizError> {
    const FIG: &str = "field figure";
    ensure_font()?;
    if view.before.len() != view.after.len() {
        return Err(VizError::Input { figure: FIG, message: "before and after differ in length".into() });
    }
    if view.before.is_empty() {
        return Err(VizError::Input { figure: FIG, message: "the object has no points".into() });
    }
    let d_cm = along_ray_cm(view.before, view.after, view.origin);
    let scale = if view.scale_cm > 0.0 { view.scale_cm } else { 1.0 };
    let mut img = Image::blank(width, height);
    {
        let root = BitMapBackend::with_buffer(&mut img.rgb, (width, height)).into_drawing_area();
        let e = draw_err(FIG);
        root.fill(&WHITE).map_err(&e)?;
        let (title, body) = root.split_vertically(34);
        title
            .draw(&Text::new(view.title.clone(), (10, 8), ("sans-serif", 18).into_font().color(&BLACK)))
            .map_err(&e)?;
        let bar_w = 90;
        let (panels, bar) = body.split_horizontally(width.saturating_sub(bar_w));
        let halves = panels.split_evenly((1, 2));
        let before: Vec<_> = view.before.iter().map(|p| (local(&view.object, p), rgb([110, 110, 120]))).collect();
        let after: Vec<_> = view
            .after
            .iter()
            .zip(&d_cm)
            .map(|(p, d)| (local(&view.object, p), rgb(diverging(f64::from(*d) / scale))))
            .collect();
        object_panel(&halves[0], &view.object, &before, "before").map_err(&e)?;
        object_panel(&halves[1], &view.object, &after, "after (colour: displacement along the ray)").map_err(&e)?;
        colour_bar(&bar, scale).map_err(&e)?;
        root.present().map_err(&e)?;
    }
    Ok(img)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult<'a> = Result<(), DrawingAreaErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>>;

fn object_panel<'a>(
    area: &Area<'a>,
    b: &Box3,
    points: &[((f64, f64, f64), RGBColor)],
    caption: &str,
) -> DrawResult<'a> {
    let (l, h, w) = (b.size.x * 0.5 + 0.3, b.size.z * 0.5 + 0.3, b.size.y * 0.5 + 0.3);
    let half = l.max(w).max(h);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 15))
        .margin(8)
        .margin_bottom(24)
        .build_cartesian_3d(-half..half, -half..half, -half..half)?;
    chart.with_projection(|mut pb| {
        pb.yaw = 0.75;
        pb.pitch = 0.35;
        pb.scale = 0.95;
        pb.into_matrix()
    });
    chart
        .configure_axes()
        .axis_panel_style(RGBColor(246, 246, 248).filled())
        .bold_grid_style(RGBColor(215, 215, 220))
        .light_grid_style(RGBColor(235, 235, 238))
        .max_light_lines(1)
        .label_style(("sans-serif", 11))
        .draw()?;
    // The box: its 12 edges.
    let (hl, hh, hw) = (b.size.x * 0.5, b.size.z * 0.5, b.size.y * 0.5);
    let corner = |i: u8| {
        (if i & 1 == 0 { -hl } else { hl }, if i & 2 == 0 { -hh } else { hh }, if i & 4 == 0 { -hw } else { hw })
    };
    for (a, c) in [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)] {
        chart.draw_series(LineSeries::new([corner(a), corner(c)], RGBColor(60, 60, 60).stroke_width(1)))?;
    }
    // The heading: an arrow from the centre to the front face.
    chart.draw_series(LineSeries::new([(0.0, 0.0, 0.0), (hl, 0.0, 0.0)], RGBColor(0, 140, 0).stroke_width(2)))?;
    chart.draw_series(points.iter().map(|(p, c)| Circle::new(*p, 2, c.filled())))?;
    Ok(())
}

fn colour_bar<'a>(area: &Area<'a>, scale_cm: f64) -> DrawResult<'a> {
    let (_, h) = area.dim_in_pixel();
    let (top, bottom) = (40i32, h as i32 - 40);
    let (x0, x1) = (10i32, 30i32);
    let span = (bottom - top).max(1);
    for y in top..=bottom {
        let t = 1.0 - 2.0 * f64::from(y - top) / f64::from(span);
        area.draw(&Rectangle::new([(x0, y), (x1, y + 1)], rgb(diverging(t)).filled()))?;
    }
    area.draw(&Rectangle::new([(x0, top), (x1, bottom)], BLACK.stroke_width(1)))?;
    let font = ("sans-serif", 12).into_font().color(&BLACK);
    for k in 0..=4 {
        let t = 1.0 - f64::from(k) / 2.0;
        let y = top + span * k / 4;
        area.draw(&PathElement::new(vec![(x1, y), (x1 + 4, y)], BLACK))?;
        area.draw(&Text::new(format!("{:+.0}", t * scale_cm), (x1 + 7, y - 6), font.clone()))?;
    }
    area.draw(&Text::new("cm", (x0, top - 28), font.clone()))?;
    area.draw(&Text::new("away", (x0, top - 14), ("sans-serif", 10).into_font().color(&BLACK)))?;
    area.draw(&Text::new("toward", (x0, bottom + 4), ("sans-serif", 10).into_font().color(&BLACK)))?;
    Ok(())
}

/// A box drawn in a [`bev_figure`].
#[derive(Debug, Clone, PartialEq)]
pub struct BevBox {
    /// The box.
    pub object: Box3,
    /// Class, shown beside predictions.
    pub label: String,
    /// Score for predictions, `None` for ground truth.
    pub score: Option<f64>,
}

/// A frame from above.
#[derive(Debug, Clone)]
pub struct BevView<'a> {
    /// The frame's points.
    pub points: &'a [[f32; 4]],
    /// Ground truth.
    pub ground_truth: &'a [BevBox],
    /// Predictions.
    pub predictions: &'a [BevBox],
    /// `[x_min, x_max, y_min, y_max]` in metres (x forward, y left).
    pub range: [f64; 4],
    /// Title line.
    pub title: String,
}

/// The bird's-eye view of [`BevView`]: x (forward) up, y (left) to the left, points coloured by height
/// (`sequential` over -2.5..1 m), ground truth in green, predictions in red with their scores, the sensor at
/// the origin, and a legend.
///
/// # Errors
/// [`VizError::Input`] for an empty or non-finite range, [`VizError::Draw`].
pub fn bev_figure(view: &BevView<'_>, width: u32, height: u32) -> Result<Image, VizError> {
    const FIG: &str = "bird's-eye view";
    ensure_font()?;
    let [x0, x1, y0, y1] = view.range;
    if !(view.range.iter().all(|v| v.is_finite()) && x1 > x0 && y1 > y0) {
        return Err(VizError::Input { figure: FIG, message: format!("range {:?} is empty", view.range) });
    }
    let mut img = Image::blank(width, height);
    {
        let root = BitMapBackend::with_buffer(&mut img.rgb, (width, height)).into_drawing_area();
        let e = draw_err(FIG);
        root.fill(&WHITE).map_err(&e)?;
        // Plot coordinates: u = -y (left on the left), v = x (forward up).
        let mut chart = ChartBuilder::on(&root)
            .caption(view.title.clone(), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(-y1..-y0, x0..x1)
            .map_err(&e)?;
        chart
            .configure_mesh()
            .x_desc("y (m, positive to the left)")
            .y_desc("x (m, forward)")
            .x_label_formatter(&|u| format!("{:.0}", 0.0 - u))
            .light_line_style(RGBColor(240, 240, 240))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(&e)?;
        let inside = |p: &[f32; 4]| {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            x > x0 && x < x1 && y > y0 && y < y1
        };
        let colour = |z: f32| rgb(sequential((f64::from(z) + 2.5) / 3.5));
        chart
            .draw_series(
                view.points
                    .iter()
                    .filter(|p| inside(p))
                    .map(|p| Pixel::new((-f64::from(p[1]), f64::from(p[0])), colour(p[2]))),
            )
            .map_err(&e)?;
        let green = RGBColor(0, 160, 60).stroke_width(2);
        let red = RGBColor(220, 30, 30).stroke_width(1);
        draw_boxes(&mut chart, view.ground_truth, green, "ground truth").map_err(&e)?;
        draw_boxes(&mut chart, view.predictions, red, "prediction (score)").map_err(&e)?;
        chart
            .draw_series(std::iter::once(TriangleMarker::new((0.0, 0.0f64.max(x0)), 6, BLACK.filled())))
            .map_err(&e)?
            .label("sensor")
            .legend(|(x, y)| TriangleMarker::new((x + 9, y), 5, BLACK.filled()));
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight).map_err(&e)?;
        root.present().map_err(&e)?;
    }
    Ok(img)
}

/// A 2D chart on f64 axes (the bird's-eye view, the curves).
type Chart2d<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The legend of the series labelled so far, in the figures' one style.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart2d<'a, 'b>, position: SeriesLabelPosition) -> DrawResult<'b> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .label_font(("sans-serif", 12))
        .draw()
}

/// Boxes as footprints with their heading (centre to the front face), the first one labelled for the legend,
/// scores beside those that have one.
fn draw_boxes<'b>(chart: &mut Chart2d<'_, 'b>, boxes: &[BevBox], style: ShapeStyle, legend: &str) -> DrawResult<'b> {
    for (i, b) in boxes.iter().enumerate() {
        let o = &b.object;
        let c = o.bev_corners();
        // Plot coordinates (u, v) = (-y, x).
        let mut poly: Vec<(f64, f64)> = c.iter().map(|p| (-p.y, p.x)).collect();
        poly.push(poly[0]);
        let front = ((c[0].x + c[3].x) * 0.5, (c[0].y + c[3].y) * 0.5);
        let series = chart.draw_series(LineSeries::new(poly, style))?;
        if i == 0 {
            series.label(legend).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        }
        chart.draw_series(LineSeries::new([(-o.center.y, o.center.x), (-front.1, front.0)], style))?;
        if let Some(sc) = b.score {
            let at = (-o.center.y + o.size.y * 0.6, o.center.x);
            let font = ("sans-serif", 11).into_font().color(&style.color);
            chart.draw_series(std::iter::once(Text::new(format!("{sc:.2}"), at, font)))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_maps_hit_their_ends() {
        assert_eq!(diverging(0.0), [247, 247, 247]);
        assert_eq!(diverging(-1.0), [33, 102, 172]);
        assert_eq!(diverging(5.0), [178, 24, 43]);
        assert_eq!(diverging(f64::NAN), [247, 247, 247]);
        assert_eq!(sequential(0.0), [68, 1, 84]);
        assert_eq!(sequential(1.0), [253, 231, 37]);
        assert_eq!(sequential(0.5), [33, 145, 140]);
    }

    #[test]
    fn along_ray_is_signed() {
        let before = [[10.0f32, 0.0, 0.0, 0.0], [10.0, 0.0, 0.0, 0.0]];
        let after = [[10.1f32, 0.0, 0.0, 0.0], [9.95, 0.0, 0.0, 0.0]];
        let d = along_ray_cm(&before, &after, [0.0; 3]);
        assert!((d[0] - 10.0).abs() < 1e-3 && (d[1] + 5.0).abs() < 1e-3, "{d:?}");
    }
}
