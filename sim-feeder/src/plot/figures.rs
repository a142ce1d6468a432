//! The figures, drawn once per backend (PNG through the bitmap backend, SVG).

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::data::{Band, BatchBands, FieldSnapshot, Recording, VehicleAt};
use crate::metrics::{CRITICAL_M, WARNING_M, corners};

/// DejaVu Sans (Bitstream Vera licence, `assets/DejaVuSans-LICENSE.txt`): text renders
/// the same on every machine, no system font needed.
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Registers the embedded font as plotters' `sans-serif` (once per process).
pub fn register_font() -> Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!(
            "the embedded font assets/DejaVuSans.ttf does not parse"
        ))
    }
}

fn font(size: u32) -> TextStyle<'static> {
    TextStyle::from(("sans-serif", size).into_font())
}

const HOST: RGBColor = RGBColor(214, 39, 40);
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];
const STYLE_COLOURS: [(&str, RGBColor); 3] = [
    ("conservative", RGBColor(31, 119, 180)),
    ("aggressive", RGBColor(255, 127, 14)),
    ("cooperative", RGBColor(44, 160, 44)),
];
/// Up to this many surrounding vehicles get a colour each; more are coloured by style.
const PER_VEHICLE: usize = 8;

/// How vehicles are coloured in every figure of a recording.
#[derive(Debug)]
pub struct Colours {
    per_vehicle: Vec<(u32, String, RGBColor)>,
    by_style: bool,
}

impl Colours {
    /// For the vehicles of `rec`.
    pub fn of(rec: &Recording) -> Self {
        let first = rec.steps.first().map_or(&[][..], |s| &s.vehicles[..]);
        let others: Vec<&VehicleAt> = first.iter().filter(|v| !v.host).collect();
        let by_style = others.len() > PER_VEHICLE;
        let per_vehicle = others
            .iter()
            .enumerate()
            .map(|(i, v)| (v.id, v.style.clone(), PALETTE[i % PALETTE.len()]))
            .collect();
        Self {
            per_vehicle,
            by_style,
        }
    }

    fn style_colour(style: &str) -> RGBColor {
        STYLE_COLOURS
            .iter()
            .find(|(s, _)| *s == style)
            .map_or(RGBColor(127, 127, 127), |c| c.1)
    }

    /// The colour of vehicle `v`.
    pub fn of_vehicle(&self, v: &VehicleAt) -> RGBColor {
        if v.host {
            return HOST;
        }
        if self.by_style {
            return Self::style_colour(&v.style);
        }
        self.per_vehicle
            .iter()
            .find(|(id, _, _)| *id == v.id)
            .map_or_else(|| Self::style_colour(&v.style), |c| c.2)
    }

    /// Legend entries: label and colour.
    pub fn key(&self, host_style: &str) -> Vec<(String, RGBColor)> {
        let mut out = vec![(format!("host ({host_style})"), HOST)];
        if self.by_style {
            for (s, c) in STYLE_COLOURS {
                out.push((s.to_string(), c));
            }
        } else {
            for (id, style, c) in &self.per_vehicle {
                out.push((format!("vehicle {id} ({style})"), *c));
            }
        }
        out
    }
}

/// A figure that can be drawn on any backend.
pub trait Figure {
    /// File stem.
    fn name(&self) -> &'static str;
    /// Size in pixels.
    fn size(&self) -> (u32, u32);
    /// Draws onto `root` (already white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

/// Writes `dir/<name>.png` and `dir/<name>.svg`.
pub fn save<F: Figure>(f: &F, dir: &Path) -> Result<Vec<PathBuf>> {
    let png = dir.join(format!("{}.png", f.name()));
    let svg = dir.join(format!("{}.svg", f.name()));
    {
        let root = BitMapBackend::new(&png, f.size()).into_drawing_area();
        root.fill(&WHITE)?;
        f.draw(&root)?;
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", png.display()))?;
    }
    {
        let root = SVGBackend::new(&svg, f.size()).into_drawing_area();
        root.fill(&WHITE)?;
        f.draw(&root)?;
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", svg.display()))?;
    }
    Ok(vec![png, svg])
}

/// A tick label on an axis spanning `span`: 0 for rounding noise around zero.
fn tick(v: f64, span: f64) -> String {
    if v.abs() <= span.abs() * 1e-6 {
        return "0".into();
    }
    sig(v)
}

/// A whole number for a tick label (metres, seconds).
fn whole(v: &f64) -> String {
    let r = v.round();
    if (v - r).abs() < 1e-6 {
        format!("{r:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// A number for a tick label: 3 significant digits, scientific when small or large.
fn sig(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-2..1e4).contains(&a) {
        format!("{v:.2e}")
    } else {
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    }
}

/// A title strip: the title and, optionally, a colour key of the vehicles.
fn title_strip<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    key: &[(String, RGBColor)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    area.draw(&Text::new(title.to_string(), (16, 10), font(26)))?;
    let mut x = 16;
    for (label, c) in key {
        area.draw(&Rectangle::new([(x, 48), (x + 24, 60)], c.filled()))?;
        area.draw(&Rectangle::new(
            [(x, 48), (x + 24, 60)],
            BLACK.stroke_width(1),
        ))?;
        area.draw(&Text::new(label.clone(), (x + 30, 45), font(17)))?;
        let (w, _) = area.estimate_text_size(label, &font(17))?;
        x += 30 + w as i32 + 28;
    }
    Ok(())
}

fn value_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo <= 1e-12 * lo.abs().max(1e-12) {
        let pad = lo.abs().max(1e-9) * 0.1;
        return (lo - pad, hi + pad);
    }
    (lo, hi)
}

fn padded((lo, hi): (f64, f64), frac: f64) -> (f64, f64) {
    let p = (hi - lo) * frac;
    (lo - p, hi + p)
}

/// One heat map of a field snapshot, with the road and (optionally) the vehicles.
fn heatmap<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    snap: &FieldSnapshot,
    grid: &[f64],
    range: (f64, f64),
    caption: &str,
    rec: &Recording,
    colours: &Colours,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (ns, nd) = (snap.ns, snap.nd);
    let (s_lo, s_hi) = window(snap, rec);
    let d_lo = snap.d0 - 0.5 * snap.dd;
    let d_hi = snap.d0 + (nd as f64 - 0.5) * snap.dd;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, font(20))
        .margin(6)
        .margin_right(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(s_lo..s_hi, d_lo..d_hi)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("s (m)")
        .y_desc("d (m)")
        .x_label_formatter(&whole)
        .y_label_formatter(&whole)
        .label_style(font(15))
        .axis_desc_style(font(17))
        .draw()?;
    let (lo, hi) = range;
    let (i0, i1) = (
        ((s_lo - snap.s0) / snap.ds).round().max(0.0) as usize,
        (((s_hi - snap.s0) / snap.ds).round() as usize).min(ns - 1),
    );
    chart.draw_series(
        (0..nd)
            .flat_map(|j| (i0..=i1).map(move |i| (i, j)))
            .map(|(i, j)| {
                let s = snap.s0 + i as f64 * snap.ds;
                let d = snap.d0 + j as f64 * snap.dd;
                let c = ViridisRGB::get_color_normalized(grid[j * ns + i].clamp(lo, hi), lo, hi);
                Rectangle::new(
                    [
                        (s - 0.5 * snap.ds, d - 0.5 * snap.dd),
                        (s + 0.5 * snap.ds, d + 0.5 * snap.dd),
                    ],
                    c.filled(),
                )
            }),
    )?;
    draw_lanes(
        &mut chart,
        rec,
        (s_lo, s_hi),
        (10, 8),
        WHITE.mix(0.8),
        WHITE.into(),
    )?;
    if let Some(st) = rec.steps.iter().find(|s| s.step == snap.step) {
        for v in &st.vehicles {
            let c = corners(&v.state, &v.body);
            let inside = c
                .iter()
                .all(|p| (s_lo..s_hi).contains(&p[0]) && (d_lo..d_hi).contains(&p[1]));
            if !inside {
                continue;
            }
            let pts: Vec<(f64, f64)> = c.iter().map(|p| (p[0], p[1])).collect();
            let mut closed = pts.clone();
            closed.push(pts[0]);
            chart.draw_series(std::iter::once(Polygon::new(
                pts,
                colours.of_vehicle(v).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                closed,
                WHITE.stroke_width(if v.host { 3 } else { 2 }),
            )))?;
        }
    }
    Ok(())
}

/// A plotters chart over two `f64` axes.
type Chart2d<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A batch's 5-95 % band, shaded in `colour`, with its legend entry.
fn draw_band<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    band: &Band,
    colour: RGBColor,
    label: String,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .draw_series(
            band_polygons(band)
                .into_iter()
                .map(|p| Polygon::new(p, colour.mix(0.22).filled())),
        )?
        .label(label)
        .legend(move |(x, y)| {
            Rectangle::new([(x, y - 6), (x + 24, y + 6)], colour.mix(0.22).filled())
        });
    Ok(())
}

/// A run's values over time as a line of `width` px in `colour` (broken where a value is
/// undefined), with its legend entry.
fn draw_run<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    run: &[(f64, Option<f64>)],
    colour: RGBColor,
    width: u32,
    label: String,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .draw_series(
            segments(run)
                .into_iter()
                .map(|s| PathElement::new(s, colour.stroke_width(width))),
        )?
        .label(label)
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(width)));
    Ok(())
}

/// Lane lines (dashed, `dash` = (size, spacing) px) and road edges (solid) over `s`.
fn draw_lanes<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    rec: &Recording,
    (s_lo, s_hi): (f64, f64),
    (size, spacing): (u32, u32),
    lane: RGBAColor,
    edge: RGBAColor,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let half = f64::from(rec.road.half_width());
    let w = f64::from(rec.road.lane_width);
    for k in 1..rec.road.lanes {
        let d = -half + f64::from(k) * w;
        chart.draw_series(DashedLineSeries::new(
            [(s_lo, d), (s_hi, d)],
            size,
            spacing,
            lane.stroke_width(1),
        ))?;
    }
    for d in [-half, half] {
        chart.draw_series(LineSeries::new(
            [(s_lo, d), (s_hi, d)],
            edge.stroke_width(2),
        ))?;
    }
    Ok(())
}

/// The s-window of a snapshot's map: the grid cropped to the vehicles in it (50 m behind
/// the last, 80 m ahead of the first, at least 150 m), so that cars and the structure
/// around them are visible; the whole grid is in the file.
fn window(snap: &FieldSnapshot, rec: &Recording) -> (f64, f64) {
    let g_lo = snap.s0 - 0.5 * snap.ds;
    let g_hi = snap.s0 + (snap.ns as f64 - 0.5) * snap.ds;
    let Some(st) = rec.steps.iter().find(|s| s.step == snap.step) else {
        return (g_lo, g_hi);
    };
    let d_hi = snap.d0 + (snap.nd as f64 - 0.5) * snap.dd;
    let inside = |v: &&VehicleAt| {
        let (s, d) = (f64::from(v.state[0]), f64::from(v.state[1]));
        (g_lo..g_hi).contains(&s) && d.abs() <= d_hi
    };
    let (lo, hi) = value_range(
        st.vehicles
            .iter()
            .filter(inside)
            .map(|v| f64::from(v.state[0])),
    );
    if lo > hi || st.vehicles.iter().filter(inside).count() == 0 {
        return (g_lo, g_hi);
    }
    let (mut a, mut b) = (lo - 50.0, hi + 80.0);
    if b - a < 150.0 {
        let mid = 0.5 * (a + b);
        (a, b) = (mid - 75.0, mid + 75.0);
    }
    (a.max(g_lo), b.min(g_hi))
}

/// A vertical colour bar for `range`.
fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    range: (f64, f64),
    label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (lo, hi) = range;
    let mut chart = ChartBuilder::on(area)
        .margin_top(34)
        .margin_bottom(50)
        .margin_right(8)
        .y_label_area_size(96)
        .build_cartesian_2d(0.0..1.0, lo..hi)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(label)
        .y_labels(6)
        .y_label_formatter(&|v| tick(*v, hi - lo))
        .label_style(font(14))
        .axis_desc_style(font(16))
        .draw()?;
    let n = 128;
    chart.draw_series((0..n).map(|k| {
        let a = lo + (hi - lo) * k as f64 / n as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / n as f64;
        let c = ViridisRGB::get_color_normalized(0.5 * (a + b), lo, hi);
        Rectangle::new([(0.0, a), (1.0, b)], c.filled())
    }))?;
    Ok(())
}

fn describe(rec: &Recording) -> String {
    format!(
        "{}, planner {}, seed {}",
        rec.scenario, rec.planner, rec.seed
    )
}

fn host_style(rec: &Recording) -> String {
    rec.steps
        .first()
        .and_then(|s| s.vehicles.iter().find(|v| v.host))
        .map_or("?".into(), |v| v.style.clone())
}

/// (a) The unified potential at every snapshot, one colour scale.
#[derive(Debug)]
pub struct FieldSnapshots<'a> {
    /// The recording.
    pub rec: &'a Recording,
}

impl Figure for FieldSnapshots<'_> {
    fn name(&self) -> &'static str {
        "a_field_snapshots"
    }
    fn size(&self) -> (u32, u32) {
        (1600, 80 + 300 * self.rec.snapshots.len().clamp(1, 6) as u32)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let rec = self.rec;
        let colours = Colours::of(rec);
        let (top, body) = root.split_vertically(80);
        title_strip(
            &top,
            &format!(
                "(a) Unified potential Φ of the host's view over s and d: {}",
                describe(rec)
            ),
            &colours.key(&host_style(rec)),
        )?;
        let (maps, bar) = body.split_horizontally(1600 - 150);
        let snaps: Vec<&FieldSnapshot> = rec.snapshots.iter().take(6).collect();
        let range = value_range(snaps.iter().flat_map(|s| s.potential.iter().copied()));
        let rows = maps.split_evenly((snaps.len().max(1), 1));
        for (area, snap) in rows.iter().zip(&snaps) {
            heatmap(
                area,
                snap,
                &snap.potential,
                range,
                &format!(
                    "t = {:.1} s (grid s = {:.0}..{:.0} m, shown cropped to the vehicles)",
                    snap.t_s,
                    snap.s0,
                    snap.s0 + (snap.ns - 1) as f64 * snap.ds
                ),
                rec,
                &colours,
            )?;
        }
        colour_bar(&bar, range, "Φ (dimensionless)")
    }
}

/// (b) Benefit, risk and unified potential at one snapshot.
#[derive(Debug)]
pub struct FieldLayers<'a> {
    /// The recording.
    pub rec: &'a Recording,
    /// The snapshot.
    pub snap: &'a FieldSnapshot,
}

impl Figure for FieldLayers<'_> {
    fn name(&self) -> &'static str {
        "b_field_layers"
    }
    fn size(&self) -> (u32, u32) {
        (1600, 80 + 3 * 300)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let (rec, snap) = (self.rec, self.snap);
        let colours = Colours::of(rec);
        let (top, body) = root.split_vertically(80);
        title_strip(
            &top,
            &format!(
                "(b) The three layers at t = {:.1} s: {}",
                snap.t_s,
                describe(rec)
            ),
            &colours.key(&host_style(rec)),
        )?;
        let layers: [(&str, &str, &[f64]); 3] = [
            ("benefit field B*", "B (dimensionless)", &snap.benefit),
            ("risk field R*", "R (dimensionless)", &snap.risk),
            (
                "unified potential Φ (phase-field fusion)",
                "Φ (dimensionless)",
                &snap.potential,
            ),
        ];
        for (area, (title, unit, grid)) in body.split_evenly((3, 1)).iter().zip(layers) {
            let (map, bar) = area.split_horizontally(1600 - 150);
            let range = value_range(grid.iter().copied());
            heatmap(&map, snap, grid, range, title, rec, &colours)?;
            colour_bar(&bar, range, unit)?;
        }
        Ok(())
    }
}

/// Splits a series with gaps into its runs of defined values.
fn segments(points: &[(f64, Option<f64>)]) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur = Vec::new();
    for &(t, v) in points {
        match v.filter(|v| v.is_finite()) {
            Some(v) => cur.push((t, v)),
            None if !cur.is_empty() => out.push(std::mem::take(&mut cur)),
            None => {}
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The polygons of a band (one per run of defined steps).
fn band_polygons(band: &Band) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur: Vec<(f64, f64, f64)> = Vec::new();
    let mut flush = |cur: &mut Vec<(f64, f64, f64)>| {
        if cur.len() >= 2 {
            let mut poly: Vec<(f64, f64)> = cur.iter().map(|p| (p.0, p.2)).collect();
            poly.extend(cur.iter().rev().map(|p| (p.0, p.1)));
            out.push(poly);
        }
        cur.clear();
    };
    for &(t, v) in &band.points {
        match v {
            Some((lo, hi)) => cur.push((t, lo, hi)),
            None => flush(&mut cur),
        }
    }
    flush(&mut cur);
    out
}

fn band_values(band: Option<&Band>) -> impl Iterator<Item = f64> + '_ {
    band.into_iter()
        .flat_map(|b| b.points.iter())
        .filter_map(|p| p.1)
        .flat_map(|(a, b)| [a, b])
}

fn t_range(rec: &Recording) -> (f64, f64) {
    let t1 = rec.steps.last().map_or(1.0, |s| s.t_s).max(0.1);
    (0.0, t1)
}

/// One panel of (c): name, colour, the value of a plan, its band.
type HostRow<'a> = (
    &'static str,
    RGBColor,
    fn(&super::data::HostFields) -> f64,
    Option<&'a Band>,
);

/// (c) B, R and Phi at the host over time, with the batch's bands.
#[derive(Debug)]
pub struct HostFieldsOverTime<'a> {
    /// The recording.
    pub rec: &'a Recording,
    /// Bands from a batch.
    pub bands: Option<&'a BatchBands>,
}

impl Figure for HostFieldsOverTime<'_> {
    fn name(&self) -> &'static str {
        "c_host_fields"
    }
    fn size(&self) -> (u32, u32) {
        (1400, 80 + 3 * 300)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let rec = self.rec;
        let (top, body) = root.split_vertically(80);
        let note = match self.bands {
            Some(b) => format!(
                "line: seed {}, shaded: 5-95 % of {} seeds",
                rec.seed, b.phi.seeds
            ),
            None => format!("seed {} (no --batch: no band)", rec.seed),
        };
        title_strip(
            &top,
            &format!(
                "(c) B, R and Φ at the host: {}, planner {}; {note}",
                rec.scenario, rec.planner
            ),
            &[],
        )?;
        let rows: [HostRow<'_>; 3] = [
            (
                "benefit B at the host",
                RGBColor(44, 160, 44),
                |h| h.b,
                self.bands.map(|b| &b.b),
            ),
            (
                "risk R at the host",
                RGBColor(214, 39, 40),
                |h| h.r,
                self.bands.map(|b| &b.r),
            ),
            (
                "unified potential Φ at the host",
                RGBColor(148, 103, 189),
                |h| h.phi,
                self.bands.map(|b| &b.phi),
            ),
        ];
        let (t0, t1) = t_range(rec);
        for (area, (name, colour, value, band)) in body.split_evenly((3, 1)).iter().zip(rows) {
            let symbol = name
                .split_whitespace()
                .find(|w| ["B", "R", "Φ"].contains(w))
                .unwrap_or(name);
            let run: Vec<(f64, Option<f64>)> =
                rec.plans.iter().map(|h| (h.t_s, Some(value(h)))).collect();
            let range = padded(
                value_range(run.iter().filter_map(|p| p.1).chain(band_values(band))),
                0.06,
            );
            let mut chart = ChartBuilder::on(area)
                .caption(name, font(18))
                .margin(6)
                .margin_right(24)
                .x_label_area_size(44)
                .y_label_area_size(100)
                .build_cartesian_2d(t0..t1, range.0..range.1)?;
            chart
                .configure_mesh()
                .light_line_style(BLACK.mix(0.06))
                .bold_line_style(BLACK.mix(0.15))
                .x_desc("t (s)")
                .y_desc(format!("{symbol} (dimensionless)"))
                .x_label_formatter(&whole)
                .y_label_formatter(&|v| tick(*v, range.1 - range.0))
                .label_style(font(15))
                .axis_desc_style(font(16))
                .draw()?;
            if let Some(band) = band {
                draw_band(
                    &mut chart,
                    band,
                    colour,
                    format!("5-95 % over {} seeds", band.seeds),
                )?;
            }
            draw_run(
                &mut chart,
                &run,
                colour,
                2,
                format!("{name}, seed {}", rec.seed),
            )?;
        }
        Ok(())
    }
}

/// (d) Safety distance (C17) over time, the critical and warning lines, the batch's band.
#[derive(Debug)]
pub struct SafetyOverTime<'a> {
    /// The recording.
    pub rec: &'a Recording,
    /// Bands from a batch.
    pub bands: Option<&'a BatchBands>,
}

impl Figure for SafetyOverTime<'_> {
    fn name(&self) -> &'static str {
        "d_safety_distance"
    }
    fn size(&self) -> (u32, u32) {
        (1400, 760)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let rec = self.rec;
        let (top, body) = root.split_vertically(80);
        title_strip(
            &top,
            &format!(
                "(d) Safety distance (model.md C17) over time: {}",
                describe(rec)
            ),
            &[],
        )?;
        body.draw(&Text::new(
            "C17: centre distance to the nearest vehicle in conflict (lateral centre separation < the half widths + 1 m); a gap = none in conflict",
            (16, 0),
            font(15),
        ))?;
        let body = body.margin(24, 0, 0, 0);
        let safety = rec.safety();
        let run: Vec<(f64, Option<f64>)> = safety.iter().map(|p| (p.0, p.1)).collect();
        let centre: Vec<(f64, Option<f64>)> = safety.iter().map(|p| (p.0, p.2)).collect();
        let band = self.bands.map(|b| &b.safety);
        let (_, hi) = value_range(
            run.iter()
                .chain(&centre)
                .filter_map(|p| p.1)
                .chain(band_values(band)),
        );
        // Headroom for the legend above the data.
        let y_hi = (hi * 1.4).max(f64::from(WARNING_M) * 2.0);
        let (t0, t1) = t_range(rec);
        let mut chart = ChartBuilder::on(&body)
            .margin(8)
            .margin_right(24)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(t0..t1, 0.0..y_hi)?;
        chart
            .configure_mesh()
            .light_line_style(BLACK.mix(0.06))
            .bold_line_style(BLACK.mix(0.15))
            .x_desc("t (s)")
            .y_desc("distance (m)")
            .x_label_formatter(&whole)
            .y_label_formatter(&whole)
            .label_style(font(16))
            .axis_desc_style(font(18))
            .draw()?;
        let (crit, warn) = (f64::from(CRITICAL_M), f64::from(WARNING_M));
        chart.draw_series(std::iter::once(Rectangle::new(
            [(t0, 0.0), (t1, crit)],
            RED.mix(0.10).filled(),
        )))?;
        chart.draw_series(std::iter::once(Rectangle::new(
            [(t0, crit), (t1, warn)],
            RGBColor(255, 165, 0).mix(0.14).filled(),
        )))?;
        let blue = RGBColor(31, 119, 180);
        if let Some(band) = band {
            let label = format!(
                "safety distance, 5-95 % over the {} seeds (of those in conflict at t)",
                band.seeds
            );
            draw_band(&mut chart, band, blue, label)?;
        }
        let grey = RGBColor(90, 90, 90);
        let mut dashed = Vec::new();
        for seg in segments(&centre) {
            dashed.extend(DashedLineSeries::new(seg, 7, 5, grey.stroke_width(1)));
        }
        chart
            .draw_series(dashed)?
            .label("centre distance to the nearest vehicle, any lane")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 10, y)], grey.stroke_width(1)));
        let label = format!("safety distance, seed {}", rec.seed);
        draw_run(&mut chart, &run, blue, 3, label)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                [(t0, crit), (t1, crit)],
                RED.stroke_width(2),
            )))?
            .label("critical 8 m")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 24, y)], RED.stroke_width(2)));
        let orange = RGBColor(230, 120, 0);
        chart
            .draw_series(std::iter::once(PathElement::new(
                [(t0, warn), (t1, warn)],
                orange.stroke_width(2),
            )))?
            .label("warning 15 m (warning zone 8-15 m shaded)")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], orange.stroke_width(2)));
        if run.iter().all(|p| p.1.is_none()) {
            chart.draw_series(std::iter::once(Text::new(
                "no vehicle in conflict in this run: the safety distance is undefined throughout",
                (t0 + 0.03 * (t1 - t0), y_hi * 0.93),
                font(17),
            )))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(font(15))
            .background_style(WHITE.mix(0.88))
            .border_style(BLACK.mix(0.5))
            .draw()?;
        Ok(())
    }
}

/// Top-down trajectories of all vehicles.
#[derive(Debug)]
pub struct Trajectories<'a> {
    /// The recording.
    pub rec: &'a Recording,
}

impl Figure for Trajectories<'_> {
    fn name(&self) -> &'static str {
        "trajectories"
    }
    fn size(&self) -> (u32, u32) {
        (1600, 640)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let rec = self.rec;
        let colours = Colours::of(rec);
        let (top, body) = root.split_vertically(80);
        title_strip(
            &top,
            &format!(
                "Trajectories, top-down (s: along the road, d: lateral, left positive): {}",
                describe(rec)
            ),
            &colours.key(&host_style(rec)),
        )?;
        body.draw(&Text::new(
            "● start   ▪ position every 5 s   box: the vehicle's body at the end; s and d are drawn at different scales",
            (16, 0),
            font(15),
        ))?;
        let body = body.margin(24, 0, 0, 0);
        let (s_lo, s_hi) = padded(
            value_range(
                rec.steps
                    .iter()
                    .flat_map(|s| s.vehicles.iter().map(|v| f64::from(v.state[0]))),
            ),
            0.02,
        );
        let half = f64::from(rec.road.half_width());
        let mut chart = ChartBuilder::on(&body)
            .margin(8)
            .margin_right(24)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(s_lo..s_hi, (-half - 1.0)..(half + 1.0))?;
        chart
            .configure_mesh()
            .light_line_style(BLACK.mix(0.05))
            .bold_line_style(BLACK.mix(0.12))
            .x_desc("s (m)")
            .y_desc("d (m)")
            .x_label_formatter(&whole)
            .y_label_formatter(&whole)
            .label_style(font(16))
            .axis_desc_style(font(18))
            .draw()?;
        chart.draw_series(std::iter::once(Rectangle::new(
            [(s_lo, -half), (s_hi, half)],
            BLACK.mix(0.05).filled(),
        )))?;
        draw_lanes(
            &mut chart,
            rec,
            (s_lo, s_hi),
            (12, 10),
            BLACK.mix(0.45),
            BLACK.into(),
        )?;
        let first = rec.steps.first().map_or(&[][..], |s| &s.vehicles[..]);
        let mut ids: Vec<&VehicleAt> = first.iter().collect();
        // The host last, on top.
        ids.sort_by_key(|v| v.host);
        let every = rec.steps.get(1).map_or(1, |s1| {
            ((5.0 / (s1.t_s - rec.steps[0].t_s)).round() as usize).max(1)
        });
        for v0 in ids {
            let c = colours.of_vehicle(v0);
            let track: Vec<(usize, [f32; 6])> = rec
                .steps
                .iter()
                .filter_map(|st| {
                    st.vehicles
                        .iter()
                        .find(|v| v.id == v0.id)
                        .map(|v| (st.step, v.state))
                })
                .collect();
            let pts: Vec<(f64, f64)> = track
                .iter()
                .map(|(_, x)| (f64::from(x[0]), f64::from(x[1])))
                .collect();
            let width = if v0.host { 3 } else { 2 };
            chart.draw_series(std::iter::once(PathElement::new(
                pts.clone(),
                c.stroke_width(width),
            )))?;
            if let Some(p) = pts.first() {
                chart.draw_series(std::iter::once(Circle::new(*p, 5, c.filled())))?;
            }
            for ((k, _), p) in track.iter().zip(&pts) {
                if *k > 0 && k % every == 0 {
                    chart.draw_series(std::iter::once(
                        EmptyElement::at(*p)
                            + plotters::element::Rectangle::new([(-4, -4), (4, 4)], c.filled()),
                    ))?;
                }
            }
            if let Some((_, x)) = track.last() {
                let corners = corners(x, &v0.body);
                let mut poly: Vec<(f64, f64)> = corners.iter().map(|p| (p[0], p[1])).collect();
                chart.draw_series(std::iter::once(Polygon::new(
                    poly.clone(),
                    c.mix(0.6).filled(),
                )))?;
                poly.push(poly[0]);
                chart.draw_series(std::iter::once(PathElement::new(poly, c.stroke_width(2))))?;
            }
        }
        Ok(())
    }
}
