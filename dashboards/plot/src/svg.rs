//! A small SVG writer: elements with escaped attributes, linear scales with round ticks, axes,
//! legends and the colour scales every figure shares.

use std::fmt::Write as _;

/// The font stack of every label (DejaVu Sans is what `make setup` installs for PNGs).
pub const FONT: &str = "DejaVu Sans, Helvetica, Arial, sans-serif";

/// Colours for up to seven joints (Tableau 10, which stays apart for common colour blindness).
pub const JOINT_COLOURS: [&str; 7] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1",
];

/// Dash patterns telling policies (backbone + calibrator) apart on one chart.
pub const POLICY_DASHES: [&str; 4] = ["", "7 4", "2 3", "9 3 2 3"];

/// An SVG document being written.
pub struct Svg {
    out: String,
    open: Vec<&'static str>,
}

/// Attribute values: written escaped, numbers in their shortest round-trip form.
pub enum Attr<'a> {
    /// Text.
    S(&'a str),
    /// Owned text.
    O(String),
    /// A number (shortest form that parses back to the same `f64`).
    N(f64),
}

impl From<&'static str> for Attr<'static> {
    fn from(s: &'static str) -> Self {
        Attr::S(s)
    }
}

impl From<String> for Attr<'static> {
    fn from(s: String) -> Self {
        Attr::O(s)
    }
}

impl From<f64> for Attr<'static> {
    fn from(v: f64) -> Self {
        Attr::N(v)
    }
}

/// Escapes `s` for text and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A pixel coordinate, rounded to 0.01 px (keeps files small; data values stay exact in the
/// `data-*` attributes).
fn px(v: f64) -> String {
    let r = (v * 100.0).round() / 100.0;
    format!("{r}")
}

impl Svg {
    /// A `width × height` document whose root carries `attrs` (e.g. `data-figure`).
    pub fn new(width: f64, height: f64, attrs: &[(&str, Attr)]) -> Svg {
        let mut svg = Svg {
            out: String::new(),
            open: Vec::new(),
        };
        let _ = write!(
            svg.out,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="{FONT}""#,
            w = px(width),
            h = px(height)
        );
        svg.attrs(attrs);
        svg.out.push_str(">\n");
        svg.elem(
            "rect",
            &[
                ("width", width.into()),
                ("height", height.into()),
                ("fill", "#ffffff".into()),
            ],
        );
        svg
    }

    fn attrs(&mut self, attrs: &[(&str, Attr)]) {
        for (k, v) in attrs {
            let v = match v {
                Attr::S(s) => escape(s),
                Attr::O(s) => escape(s),
                Attr::N(n) if is_coordinate(k) => px(*n),
                Attr::N(n) => format!("{n}"),
            };
            let _ = write!(self.out, r#" {k}="{v}""#);
        }
    }

    /// An empty element.
    pub fn elem(&mut self, tag: &str, attrs: &[(&str, Attr)]) {
        let _ = write!(self.out, "<{tag}");
        self.attrs(attrs);
        self.out.push_str("/>\n");
    }

    /// Opens `tag` (closed by [`Svg::close`]).
    pub fn open(&mut self, tag: &'static str, attrs: &[(&str, Attr)]) {
        let _ = write!(self.out, "<{tag}");
        self.attrs(attrs);
        self.out.push_str(">\n");
        self.open.push(tag);
    }

    /// Closes the innermost open element.
    pub fn close(&mut self) {
        let tag = self.open.pop().expect("BUG: close() without open()");
        let _ = writeln!(self.out, "</{tag}>");
    }

    /// A `<title>` (the browser's hover text) for the enclosing element.
    pub fn title(&mut self, text: &str) {
        let _ = writeln!(self.out, "<title>{}</title>", escape(text));
    }

    /// Text at (x, y) with `anchor` (`start`, `middle`, `end`) and font size `size`.
    pub fn text(&mut self, x: f64, y: f64, size: f64, anchor: &'static str, text: &str) {
        self.text_with(x, y, size, anchor, text, &[]);
    }

    /// [`Svg::text`] with extra attributes (class, rotation, weight).
    pub fn text_with(
        &mut self,
        x: f64,
        y: f64,
        size: f64,
        anchor: &'static str,
        text: &str,
        extra: &[(&str, Attr)],
    ) {
        let _ = write!(
            self.out,
            r#"<text x="{}" y="{}" font-size="{}" text-anchor="{anchor}""#,
            px(x),
            px(y),
            px(size)
        );
        self.attrs(extra);
        let _ = writeln!(self.out, ">{}</text>", escape(text));
    }

    /// A straight line.
    pub fn line(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64), extra: &[(&str, Attr)]) {
        let mut attrs: Vec<(&str, Attr)> = vec![
            ("x1", x1.into()),
            ("y1", y1.into()),
            ("x2", x2.into()),
            ("y2", y2.into()),
        ];
        attrs.extend(extra.iter().map(|(k, v)| (*k, v.clone_ref())));
        self.elem("line", &attrs);
    }

    /// The finished document.
    pub fn finish(mut self) -> String {
        while !self.open.is_empty() {
            self.close();
        }
        self.out.push_str("</svg>\n");
        self.out
    }
}

impl Attr<'_> {
    fn clone_ref(&self) -> Attr<'_> {
        match self {
            Attr::S(s) => Attr::S(s),
            Attr::O(s) => Attr::S(s),
            Attr::N(n) => Attr::N(*n),
        }
    }
}

fn is_coordinate(name: &str) -> bool {
    matches!(
        name,
        "x" | "y"
            | "x1"
            | "y1"
            | "x2"
            | "y2"
            | "cx"
            | "cy"
            | "r"
            | "width"
            | "height"
            | "stroke-width"
    )
}

/// A linear map from data `[lo, hi]` to pixels `[p0, p1]`.
#[derive(Debug, Clone, Copy)]
pub struct Scale {
    /// Data low end.
    pub lo: f64,
    /// Data high end.
    pub hi: f64,
    /// Pixel of `lo`.
    pub p0: f64,
    /// Pixel of `hi`.
    pub p1: f64,
}

impl Scale {
    /// The pixel of `v`.
    pub fn at(&self, v: f64) -> f64 {
        let span = if self.hi > self.lo {
            self.hi - self.lo
        } else {
            1.0
        };
        self.p0 + (v - self.lo) / span * (self.p1 - self.p0)
    }

    /// Round tick values covering `[lo, hi]`, about `target` of them (steps of 1, 2 or 5 × 10^k).
    pub fn ticks(&self, target: usize) -> Vec<f64> {
        let span = (self.hi - self.lo).abs();
        if span == 0.0 || !span.is_finite() {
            return vec![self.lo];
        }
        let raw = span / target.max(1) as f64;
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .into_iter()
            .map(|m| m * mag)
            .find(|s| *s >= raw)
            .unwrap_or(10.0 * mag);
        let first = (self.lo / step).ceil() as i64;
        let last = (self.hi / step + 1e-9).floor() as i64;
        (first..=last).map(|k| k as f64 * step).collect()
    }
}

/// A tick label: integers without a decimal point, others with up to 3 significant decimals.
pub fn tick_label(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round() as i64)
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

/// Draws a left axis at `x` for `y` with gridlines to `x_end`, ticks as percentages when
/// `percent`, and a rotated `label`.
pub fn y_axis(svg: &mut Svg, y: Scale, x: f64, x_end: f64, percent: bool, label: &str) {
    for t in y.ticks(5) {
        let py = y.at(t);
        svg.line((x, py), (x_end, py), &[("stroke", "#e6e9ee".into())]);
        let text = if percent {
            format!("{}%", tick_label(t * 100.0))
        } else {
            tick_label(t)
        };
        svg.text(x - 6.0, py + 4.0, 11.0, "end", &text);
    }
    svg.line((x, y.p0), (x, y.p1), &[("stroke", "#1d2430".into())]);
    let mid = (y.p0 + y.p1) / 2.0;
    svg.text_with(
        x - 44.0,
        mid,
        12.0,
        "middle",
        label,
        &[(
            "transform",
            format!("rotate(-90 {} {})", px(x - 44.0), px(mid)).into(),
        )],
    );
}

/// Draws a bottom axis at `y` for `x` with round ticks and a `label` below.
pub fn x_axis(svg: &mut Svg, x: Scale, y: f64, label: &str, ticks: &[f64]) {
    svg.line((x.p0, y), (x.p1, y), &[("stroke", "#1d2430".into())]);
    for &t in ticks {
        let px_ = x.at(t);
        svg.line((px_, y), (px_, y + 4.0), &[("stroke", "#1d2430".into())]);
        svg.text(px_, y + 17.0, 11.0, "middle", &tick_label(t));
    }
    svg.text((x.p0 + x.p1) / 2.0, y + 36.0, 12.0, "middle", label);
}

/// One legend entry.
pub struct LegendEntry {
    /// The label.
    pub label: String,
    /// Line or fill colour.
    pub colour: String,
    /// Dash pattern (empty: solid); `None` draws a filled square.
    pub dash: Option<String>,
}

/// Draws a legend box with its top-left corner at (x, y).
pub fn legend(svg: &mut Svg, x: f64, y: f64, entries: &[LegendEntry]) {
    svg.open("g", &[("class", "legend".into())]);
    for (i, e) in entries.iter().enumerate() {
        let ey = y + 18.0 * i as f64;
        match &e.dash {
            Some(dash) => svg.line(
                (x, ey + 6.0),
                (x + 24.0, ey + 6.0),
                &[
                    ("stroke", Attr::O(e.colour.clone())),
                    ("stroke-width", 2.0.into()),
                    ("stroke-dasharray", Attr::O(dash.clone())),
                ],
            ),
            None => svg.elem(
                "rect",
                &[
                    ("x", (x + 6.0).into()),
                    ("y", ey.into()),
                    ("width", 12.0.into()),
                    ("height", 12.0.into()),
                    ("fill", Attr::O(e.colour.clone())),
                ],
            ),
        }
        svg.text_with(
            x + 30.0,
            ey + 10.0,
            11.0,
            "start",
            &e.label,
            &[("class", "legend-label".into())],
        );
    }
    svg.close();
}

/// Red (0) → yellow (0.5) → green (1), the dashboard's heatmap scale; light grey for no data.
pub fn rate_colour(rate: Option<f64>) -> String {
    let Some(r) = rate else {
        return "#fafbfc".into();
    };
    let stops = [
        [215.0, 48.0, 39.0],
        [254.0, 224.0, 139.0],
        [26.0, 152.0, 80.0],
    ];
    let t = r.clamp(0.0, 1.0) * 2.0;
    let (a, b, f) = if t <= 1.0 {
        (stops[0], stops[1], t)
    } else {
        (stops[1], stops[2], t - 1.0)
    };
    let c: Vec<u8> = (0..3)
        .map(|i| (a[i] + (b[i] - a[i]) * f).round() as u8)
        .collect();
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let s = |lo, hi| Scale {
            lo,
            hi,
            p0: 0.0,
            p1: 100.0,
        };
        let labels =
            |lo, hi| -> Vec<String> { s(lo, hi).ticks(5).into_iter().map(tick_label).collect() };
        assert_eq!(labels(0.0, 1.0), ["0", "0.2", "0.4", "0.6", "0.8", "1"]);
        assert_eq!(labels(0.0, 315.0), ["0", "100", "200", "300"]);
        assert_eq!(labels(1.0, 88.0), ["20", "40", "60", "80"]);
    }

    #[test]
    fn text_and_attributes_are_escaped() {
        let mut svg = Svg::new(10.0, 10.0, &[("data-name", "a\"<b>&".into())]);
        svg.text(1.0, 2.0, 3.0, "start", "<script>");
        let out = svg.finish();
        assert!(
            out.contains(r#"data-name="a&quot;&lt;b&gt;&amp;""#),
            "{out}"
        );
        assert!(out.contains("&lt;script&gt;"), "{out}");
    }

    #[test]
    fn the_colour_scale_runs_red_yellow_green() {
        assert_eq!(rate_colour(Some(0.0)), "#d73027");
        assert_eq!(rate_colour(Some(0.5)), "#fee08b");
        assert_eq!(rate_colour(Some(1.0)), "#1a9850");
    }
}
