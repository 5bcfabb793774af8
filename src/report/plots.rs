//! SVG plots for the report (plotters' SVG backend: text stays `<text>`, so no font files
//! are needed to draw and the browser renders the labels).

use anyhow::{Result, anyhow};
use plotters::prelude::*;

const SIZE: (u32, u32) = (560, 320);
const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One named line.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

fn bounds(series: &[Series]) -> Option<((f64, f64), (f64, f64))> {
    let pts = series
        .iter()
        .flat_map(|s| &s.points)
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let mut b: Option<((f64, f64), (f64, f64))> = None;
    for &(x, y) in pts {
        b = Some(match b {
            None => ((x, x), (y, y)),
            Some(((x0, x1), (y0, y1))) => ((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))),
        });
    }
    b.map(|((x0, x1), (y0, y1))| {
        let pad = |a: f64, b: f64| {
            if b - a < 1e-12 {
                (a - 0.5, b + 0.5)
            } else {
                (a, b)
            }
        };
        let (y0, y1) = pad(y0, y1);
        let m = 0.05 * (y1 - y0);
        (pad(x0, x1), (y0 - m, y1 + m))
    })
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plot: {e:?}")
}

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// One chart with a caption, axes and descriptions; `draw` adds the series. A legend is
/// drawn when `legend` is set.
fn chart(
    title: &str,
    (x, y): ((f64, f64), (f64, f64)),
    (x_desc, y_desc): (&str, &str),
    legend: bool,
    draw: impl FnOnce(&mut Chart<'_, '_>) -> Result<()>,
) -> Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut c = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        draw(&mut c)?;
        if legend {
            c.configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .draw()
                .map_err(err)?;
        }
        root.present().map_err(err)?;
    }
    Ok(svg)
}

/// Lines over a shared x axis; `None` when no series has a finite point.
pub fn lines(title: &str, x_label: &str, series: &[Series]) -> Result<Option<String>> {
    let Some(range) = bounds(series) else {
        return Ok(None);
    };
    let svg = chart(title, range, (x_label, ""), series.len() > 1, |c| {
        for (k, s) in series.iter().enumerate() {
            let col = COLORS[k % COLORS.len()];
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite());
            c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
                .map_err(err)?
                .label(s.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2))
                });
            // Sparse series (Figure 2's few alphas) also get markers: one point is no line.
            if s.points.len() <= 24 {
                c.draw_series(pts.map(|p| Circle::new(p, 4, col.filled())))
                    .map_err(err)?;
            }
        }
        Ok(())
    })?;
    Ok(Some(svg))
}

/// A mean line with a shaded band around it (a family's runs over seeds).
pub struct Band {
    pub name: String,
    /// (x, mean, low, high).
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// Bands over a shared x axis, each a mean line over its low-high area; `None` when no
/// band has a finite point.
pub fn bands(title: &str, x_label: &str, bands: &[Band]) -> Result<Option<String>> {
    let finite = |p: &&(f64, f64, f64, f64)| {
        p.0.is_finite() && p.1.is_finite() && p.2.is_finite() && p.3.is_finite()
    };
    // The extent is the bands' edges: the low and high lines bound every mean.
    let edges: Vec<Series> = bands
        .iter()
        .map(|b| Series {
            name: b.name.clone(),
            points: b
                .points
                .iter()
                .filter(finite)
                .flat_map(|p| [(p.0, p.2), (p.0, p.3)])
                .collect(),
        })
        .collect();
    let Some(range) = bounds(&edges) else {
        return Ok(None);
    };
    let svg = chart(title, range, (x_label, ""), true, |c| {
        for (k, b) in bands.iter().enumerate() {
            let col = COLORS[k % COLORS.len()];
            let pts: Vec<_> = b.points.iter().filter(finite).copied().collect();
            let mut area: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.2)).collect();
            area.extend(pts.iter().rev().map(|p| (p.0, p.3)));
            c.draw_series(std::iter::once(Polygon::new(area, col.mix(0.2).filled())))
                .map_err(err)?;
            c.draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                col.stroke_width(2),
            ))
            .map_err(err)?
            .label(b.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
        }
        Ok(())
    })?;
    Ok(Some(svg))
}

/// Overlaid histograms on shared bin edges, each normalized to a density (A.4's
/// extreme-against-normal state distributions).
pub fn histograms(title: &str, edges: &[f64], sets: &[(&str, &[u64])]) -> Result<Option<String>> {
    if edges.len() < 2 || sets.iter().all(|(_, c)| c.iter().all(|v| *v == 0)) {
        return Ok(None);
    }
    let (lo, hi) = (edges[0], edges[edges.len() - 1]);
    let width = (hi - lo) / (edges.len() - 1) as f64;
    let density: Vec<Vec<f64>> = sets
        .iter()
        .map(|(_, c)| {
            let n = c.iter().sum::<u64>().max(1) as f64;
            c.iter().map(|v| *v as f64 / n / width.max(1e-12)).collect()
        })
        .collect();
    let top = density.iter().flatten().fold(0.0f64, |a, b| a.max(*b)) * 1.1;
    let svg = chart(
        title,
        ((lo, hi), (0.0, top.max(1e-9))),
        ("", "density"),
        true,
        |c| {
            for (k, ((name, _), d)) in sets.iter().zip(&density).enumerate() {
                let col = COLORS[k % COLORS.len()].mix(0.45).filled();
                let bars = d
                    .iter()
                    .enumerate()
                    .map(|(i, v)| Rectangle::new([(edges[i], 0.0), (edges[i + 1], *v)], col));
                c.draw_series(bars)
                    .map_err(err)?
                    .label(name.to_string())
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], col));
            }
            Ok(())
        },
    )?;
    Ok(Some(svg))
}

/// Horizontal bars, one labelled bar per entry (retargeting's per-keypoint errors);
/// `None` when no value is finite.
pub fn bars(title: &str, x_desc: &str, entries: &[(String, f64)]) -> Result<Option<String>> {
    let top = entries
        .iter()
        .map(|(_, v)| *v)
        .filter(|v| v.is_finite())
        .fold(f64::NAN, f64::max);
    if !top.is_finite() {
        return Ok(None);
    }
    let n = entries.len();
    let label = |y: &f64| {
        let i = y.round();
        let near = (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n;
        if near {
            entries[i as usize].0.clone()
        } else {
            String::new()
        }
    };
    let mut svg = String::new();
    {
        let size = (SIZE.0, 70 + 20 * n as u32);
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut c = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(110)
            .build_cartesian_2d(0.0..(top.max(1e-9) * 1.1), -0.5..(n as f64 - 0.5))
            .map_err(err)?;
        c.configure_mesh()
            .x_desc(x_desc)
            .y_labels(2 * n)
            .y_label_formatter(&label)
            .disable_y_mesh()
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        let col = COLORS[0].mix(0.8).filled();
        let rects = entries
            .iter()
            .enumerate()
            .filter(|(_, e)| e.1.is_finite())
            .map(|(i, e)| {
                let y = i as f64;
                Rectangle::new([(0.0, y - 0.35), (e.1, y + 0.35)], col)
            });
        c.draw_series(rects).map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(Some(svg))
}
