//! The status page at `/`: one server-rendered HTML document (inline CSS and SVG, no script,
//! no external asset) from a plain [`StatusView`] that the route fills in. Pure: no I/O, no
//! clock; every text taken from the view is HTML-escaped here.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Everything the page shows, gathered by the route.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusView {
    pub generated_at: String,
    pub service_version: String,
    pub datasets: Vec<DatasetRow>,
    pub models: Vec<ModelStatus>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DatasetRow {
    pub name: String,
    pub version: Option<u64>,
    pub episodes: u64,
    pub frames: u64,
    pub expert_frames: u64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelStatus {
    pub name: String,
    pub dataset: String,
    /// `collecting`, `training`, `evaluating`, `promoted` or `rejected`.
    pub phase: String,
    pub rounds: u64,
    pub buffer: BufferRow,
    pub production: Option<i64>,
    pub jobs: Vec<JobRow>,
    pub versions: Vec<VersionRow>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BufferRow {
    pub expert_frames: u64,
    pub expert_episodes: u64,
    pub need_frames: u64,
    pub need_episodes: u64,
    pub since_version: Option<u64>,
    pub head_version: Option<u64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JobRow {
    pub id: String,
    pub kind: String,
    pub state: String,
    pub attempt: u32,
    /// 0..1 when the job reports progress.
    pub fraction: Option<f64>,
    pub elapsed_s: f64,
    pub detail: Option<String>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VersionRow {
    pub version: i64,
    pub created_at: String,
    /// `name@7`.
    pub dataset: String,
    pub aliases: Vec<String>,
    pub success: Option<SuccessRow>,
    pub decision: Option<DecisionRow>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SuccessRow {
    /// e.g. `MT10/eval-v1/policy`.
    pub setting: String,
    pub rate: f64,
    /// Wilson interval.
    pub lo: f64,
    pub hi: f64,
    pub episodes: u64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionRow {
    pub id: i64,
    /// `pass`, `fail` or `refused`.
    pub outcome: String,
    pub reasons: Vec<String>,
    pub p_value: Option<f64>,
}

/// The chart shows at most this many versions (the newest).
pub const CHART_MAX_VERSIONS: usize = 40;

/// Seconds between the page's own reloads (`<meta http-equiv="refresh">`).
pub const REFRESH_S: u32 = 5;

const CSS: &str = r#"
:root { color-scheme: light; --fg: #1b1f24; --muted: #5b6570; --line: #d5dae0; --bg: #f6f7f9;
  --card: #ffffff; --accent: #2f6fde; --ok: #1f8a4c; --bad: #c0392b; --warn: #b7791f; }
* { box-sizing: border-box; }
body { margin: 0; font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: var(--fg);
  background: var(--bg); }
header { padding: 14px 24px; background: #17202b; color: #f2f4f7; display: flex; gap: 16px;
  align-items: baseline; flex-wrap: wrap; }
header h1 { margin: 0; font-size: 20px; }
header .meta { color: #aeb8c4; font-size: 13px; }
main { padding: 16px 24px 40px; max-width: 1200px; }
section.card { background: var(--card); border: 1px solid var(--line); border-radius: 8px;
  padding: 14px 18px; margin: 0 0 18px; }
h2 { margin: 0 0 10px; font-size: 17px; display: flex; gap: 10px; align-items: center; flex-wrap: wrap; }
h3 { margin: 14px 0 6px; font-size: 14px; color: var(--muted); text-transform: uppercase;
  letter-spacing: .04em; }
table { border-collapse: collapse; width: 100%; }
th, td { text-align: left; padding: 5px 8px; border-bottom: 1px solid var(--line); vertical-align: top; }
th { font-weight: 600; color: var(--muted); font-size: 12px; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.production td { background: #eef4ff; }
tr.empty td { color: var(--muted); font-style: italic; }
.muted { color: var(--muted); }
.badge, .phase, .alias, .outcome, .state { display: inline-block; padding: 1px 8px; border-radius: 10px;
  font-size: 12px; font-weight: 600; background: #e8ebef; color: #38414b; }
.phase-collecting { background: #e3ecfb; color: #1d4fa8; }
.phase-training { background: #fdf0d9; color: #8a5a0c; }
.phase-evaluating { background: #efe5fb; color: #5b2b9a; }
.phase-promoted { background: #dff3e7; color: #17693a; }
.phase-rejected { background: #f9e0dd; color: #9c2a1f; }
.alias-production { background: #2f6fde; color: #fff; }
.outcome-pass { background: #dff3e7; color: #17693a; }
.outcome-fail { background: #f9e0dd; color: #9c2a1f; }
.outcome-refused { background: #fdf0d9; color: #8a5a0c; }
.state-running { background: #e3ecfb; color: #1d4fa8; }
.state-succeeded { background: #dff3e7; color: #17693a; }
.state-retrying { background: #fdf0d9; color: #8a5a0c; }
.state-failed, .state-cancelled, .state-timed_out { background: #f9e0dd; color: #9c2a1f; }
.buffer { display: grid; grid-template-columns: max-content minmax(160px, 360px) max-content; gap: 4px 12px;
  align-items: center; }
progress { width: 100%; height: 14px; accent-color: var(--accent); }
.job-progress { display: flex; gap: 8px; align-items: center; min-width: 160px; }
.job-progress progress { flex: 1; }
.job-progress span { min-width: 3.2em; text-align: right; font-variant-numeric: tabular-nums; }
h2 .muted { font-size: 13px; font-weight: 400; }
td.nowrap { white-space: nowrap; }
ul.reasons { margin: 2px 0 0; padding-left: 18px; color: var(--muted); font-size: 12px; }
figure.chart { margin: 8px 0 0; overflow-x: auto; }
figure.chart svg { display: block; max-width: 100%; height: auto; }
figcaption { color: var(--muted); font-size: 12px; }
"#;

/// The whole HTML5 document; it reloads itself every [`REFRESH_S`] seconds.
pub fn render(view: &StatusView) -> String {
    render_with_refresh(view, Some(REFRESH_S))
}

/// [`render`] with another reload period, or none (`None`, `Some(0)`): for a browser test that
/// must not see the page navigate under it (e.g. a route's `/?refresh=0`).
pub fn render_with_refresh(view: &StatusView, refresh_s: Option<u32>) -> String {
    let refresh_s = refresh_s.filter(|&s| s > 0);
    let mut h = String::with_capacity(16 * 1024);
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    if let Some(s) = refresh_s {
        let _ = writeln!(h, "<meta http-equiv=\"refresh\" content=\"{s}\">");
    }
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    // No favicon request: a 401/404 for it would be a console error on every load.
    h.push_str("<link rel=\"icon\" href=\"data:,\">\n<title>collab status</title>\n<style>");
    h.push_str(CSS);
    h.push_str("</style>\n</head>\n<body>\n<header><h1>collab status</h1>");
    let refresh = refresh_s.map_or_else(String::new, |s| format!(" · refreshes every {s} s"));
    let _ = write!(
        h,
        "<span class=\"meta\">collabd {} · generated {}{refresh}</span></header>\n<main>\n",
        esc(&view.service_version),
        esc(&view.generated_at)
    );
    datasets_section(&mut h, &view.datasets);
    if view.models.is_empty() {
        h.push_str("<section class=\"card\" id=\"models\"><h2>Models</h2><p class=\"muted\">No models are scheduled yet.</p></section>\n");
    }
    for m in &view.models {
        model_section(&mut h, m);
    }
    h.push_str("</main>\n</body>\n</html>\n");
    h
}

fn datasets_section(h: &mut String, datasets: &[DatasetRow]) {
    h.push_str("<section class=\"card\" id=\"datasets\"><h2>Datasets</h2>\n<table>\n<thead><tr><th>dataset</th><th class=\"num\">version</th><th class=\"num\">episodes</th><th class=\"num\">frames</th><th class=\"num\">expert frames</th></tr></thead>\n<tbody>\n");
    if datasets.is_empty() {
        h.push_str("<tr class=\"empty\"><td colspan=\"5\">No datasets yet.</td></tr>\n");
    }
    for d in datasets {
        let version = d.version.map_or_else(|| "—".to_string(), |v| v.to_string());
        let share = if d.frames > 0 {
            format!(
                " <span class=\"muted\">({:.1}%)</span>",
                100.0 * d.expert_frames as f64 / d.frames as f64
            )
        } else {
            String::new()
        };
        let _ = writeln!(
            h,
            "<tr class=\"dataset\" id=\"dataset-{n}\"><td>{n}</td><td class=\"num\">{version}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}{share}</td></tr>",
            d.episodes,
            d.frames,
            d.expert_frames,
            n = esc(&d.name),
        );
    }
    h.push_str("</tbody>\n</table>\n</section>\n");
}

fn model_section(h: &mut String, m: &ModelStatus) {
    let name = esc(&m.name);
    let production = m
        .production
        .map_or_else(|| "none".to_string(), |v| format!("v{v}"));
    let _ = writeln!(
        h,
        "<section class=\"card model\" id=\"model-{name}\">\n<h2>{name} <span class=\"phase phase-{}\">{}</span> <span class=\"muted\">dataset {} · round {} · production {production}</span></h2>",
        class_token(&m.phase),
        esc(&m.phase),
        esc(&m.dataset),
        m.rounds,
    );

    // Buffer fill.
    let b = &m.buffer;
    let versions = match (b.since_version, b.head_version) {
        (Some(s), Some(hd)) => format!("expert data committed after @{s}, up to @{hd}"),
        (None, Some(hd)) => format!("expert data up to @{hd}"),
        (Some(s), None) => format!("expert data committed after @{s}"),
        (None, None) => "no commits yet".to_string(),
    };
    let _ = writeln!(
        h,
        "<h3>Expert-data buffer</h3>\n<div class=\"buffer\" id=\"buffer-{name}\">"
    );
    buffer_bar(h, "frames", b.expert_frames, b.need_frames);
    buffer_bar(h, "episodes", b.expert_episodes, b.need_episodes);
    let _ = writeln!(h, "</div>\n<p class=\"muted\">{}</p>", esc(&versions));

    // Jobs.
    let _ = writeln!(
        h,
        "<h3>Jobs</h3>\n<table id=\"jobs-{name}\" class=\"jobs\">\n<thead><tr><th>job</th><th>kind</th><th>state</th><th class=\"num\">attempt</th><th>progress</th><th class=\"num\">elapsed</th><th>detail</th></tr></thead>\n<tbody>"
    );
    if m.jobs.is_empty() {
        h.push_str("<tr class=\"empty\"><td colspan=\"7\">No jobs.</td></tr>\n");
    }
    for j in &m.jobs {
        let progress = match j.fraction.and_then(unit) {
            Some(f) => format!(
                "<div class=\"job-progress\"><progress max=\"1\" value=\"{f:.4}\"></progress><span>{:.0}%</span></div>",
                f * 100.0
            ),
            None => "<span class=\"muted\">—</span>".to_string(),
        };
        let _ = writeln!(
            h,
            "<tr class=\"job\" data-job=\"{id}\"><td><code>{id}</code></td><td>{}</td><td><span class=\"state state-{}\">{}</span></td><td class=\"num\">{}</td><td>{progress}</td><td class=\"num\">{}</td><td>{}</td></tr>",
            esc(&j.kind),
            class_token(&j.state),
            esc(&j.state),
            j.attempt,
            duration(j.elapsed_s),
            j.detail.as_deref().map(esc).unwrap_or_default(),
            id = esc(&j.id),
        );
    }
    h.push_str("</tbody>\n</table>\n");

    // Versions.
    let _ = writeln!(
        h,
        "<h3>Versions</h3>\n<table id=\"versions-{name}\" class=\"versions\">\n<thead><tr><th class=\"num\">version</th><th>created</th><th>dataset</th><th>aliases</th><th>success</th><th>gate</th></tr></thead>\n<tbody>"
    );
    if m.versions.is_empty() {
        h.push_str("<tr class=\"empty\"><td colspan=\"6\">No versions registered.</td></tr>\n");
    }
    for v in &m.versions {
        let is_production = m.production == Some(v.version) || is_production(v);
        let aliases: String = v
            .aliases
            .iter()
            .map(|a| {
                format!(
                    "<span class=\"alias alias-{}\">{}</span> ",
                    class_token(a),
                    esc(a)
                )
            })
            .collect();
        let success = match &v.success {
            Some(s) => success_text(s),
            None => "<span class=\"muted\">not evaluated</span>".to_string(),
        };
        let gate = match &v.decision {
            Some(d) => decision_html(d),
            None => "<span class=\"muted\">—</span>".to_string(),
        };
        let _ = writeln!(
            h,
            "<tr class=\"version{}\" data-version=\"{}\"><td class=\"num\">v{}</td><td class=\"nowrap\">{}</td><td><code>{}</code></td><td>{aliases}</td><td>{success}</td><td>{gate}</td></tr>",
            if is_production { " production" } else { "" },
            v.version,
            v.version,
            esc(&v.created_at),
            esc(&v.dataset),
        );
    }
    h.push_str("</tbody>\n</table>\n");

    // Chart.
    let caption = if m.versions.iter().any(|v| v.success.is_some()) {
        "<figcaption>Success rate with its Wilson interval; the production version is drawn larger, in blue.</figcaption>\n"
    } else {
        ""
    };
    let _ = writeln!(
        h,
        "<h3>Success per version</h3>\n<figure class=\"chart\" id=\"chart-{name}\">\n{}{caption}</figure>\n</section>",
        success_chart_svg(&m.versions)
    );
}

fn buffer_bar(h: &mut String, what: &str, have: u64, need: u64) {
    // <progress> needs max > 0; with no threshold the bar shows full.
    let (value, max) = if need == 0 {
        (1, 1)
    } else {
        (have.min(need), need)
    };
    let _ = writeln!(
        h,
        "<span>{what}</span><progress class=\"fill fill-{what}\" max=\"{max}\" value=\"{value}\"></progress><span class=\"fill-text\">{have} / {need} {what}</span>"
    );
}

fn success_text(s: &SuccessRow) -> String {
    let pct = |x: f64| unit(x).map_or_else(|| "n/a".to_string(), |x| format!("{:.1}%", x * 100.0));
    format!(
        "<span class=\"rate\">{}</span> <span class=\"muted\">[{}, {}] · {} episodes · {}</span>",
        pct(s.rate),
        pct(s.lo),
        pct(s.hi),
        s.episodes,
        esc(&s.setting)
    )
}

fn decision_html(d: &DecisionRow) -> String {
    let mut out = format!(
        "<span class=\"outcome outcome-{}\">{}</span> <span class=\"muted\">#{}",
        class_token(&d.outcome),
        esc(&d.outcome),
        d.id
    );
    if let Some(p) = d.p_value.filter(|p| p.is_finite()) {
        if p != 0.0 && p.abs() < 1e-3 {
            let _ = write!(out, " · p = {p:.1e}");
        } else {
            let _ = write!(out, " · p = {p:.3}");
        }
    }
    out.push_str("</span>");
    if !d.reasons.is_empty() {
        out.push_str("<ul class=\"reasons\">");
        for r in &d.reasons {
            let _ = write!(out, "<li>{}</li>", esc(r));
        }
        out.push_str("</ul>");
    }
    out
}

fn is_production(v: &VersionRow) -> bool {
    v.aliases.iter().any(|a| a == "production")
}

/// Success rate per version as an inline SVG: one point per evaluated version with its
/// interval as a whisker, the y axis 0..1 with ticks, a label per version, the production
/// version (alias `production`) highlighted; a text instead when no version has a success.
/// Versions are drawn in version order, the newest [`CHART_MAX_VERSIONS`]. Rates and bounds
/// are clamped to 0..1 (a NaN rate draws no point), so the SVG never holds a NaN or an
/// out-of-range coordinate.
pub fn success_chart_svg(versions: &[VersionRow]) -> String {
    let mut vs: Vec<&VersionRow> = versions.iter().collect();
    vs.sort_by_key(|v| v.version);
    let shown = &vs[vs.len().saturating_sub(CHART_MAX_VERSIONS)..];
    let evaluated = shown
        .iter()
        .filter(|v| v.success.as_ref().is_some_and(|s| unit(s.rate).is_some()))
        .count();
    if evaluated == 0 {
        return "<svg class=\"success-chart empty\" xmlns=\"http://www.w3.org/2000/svg\" width=\"360\" height=\"60\" viewBox=\"0 0 360 60\" role=\"img\" aria-label=\"no evaluated versions\"><rect x=\"0.5\" y=\"0.5\" width=\"359\" height=\"59\" rx=\"6\" fill=\"#fafbfc\" stroke=\"#d5dae0\"/><text class=\"empty-state\" x=\"180\" y=\"35\" text-anchor=\"middle\" font-size=\"13\" fill=\"#5b6570\">No evaluated versions yet</text></svg>\n".to_string();
    }

    const LEFT: f64 = 48.0;
    const RIGHT: f64 = 16.0;
    const TOP: f64 = 14.0;
    const PLOT_H: f64 = 180.0;
    const BOTTOM: f64 = 36.0;
    const STEP: f64 = 56.0;
    let n = shown.len();
    let width = (LEFT + RIGHT + STEP * n as f64).max(320.0);
    let height = TOP + PLOT_H + BOTTOM;
    let plot_w = width - LEFT - RIGHT;
    let x_at = |i: usize| LEFT + plot_w * (i as f64 + 0.5) / n as f64;
    let y_at = |r: f64| TOP + PLOT_H * (1.0 - r);

    let mut s = String::with_capacity(4096);
    let _ = writeln!(
        s,
        "<svg class=\"success-chart\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" role=\"img\" aria-label=\"success rate per version\" font-family=\"system-ui, sans-serif\" font-size=\"11\">"
    );
    // Axis, ticks and grid.
    for k in 0..=4 {
        let r = k as f64 / 4.0;
        let y = y_at(r);
        let _ = writeln!(
            s,
            "<line class=\"grid\" x1=\"{LEFT:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e6e9ed\"/><line class=\"tick\" x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{LEFT:.1}\" y2=\"{y:.1}\" stroke=\"#5b6570\"/><text class=\"tick-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" fill=\"#5b6570\">{}%</text>",
            width - RIGHT,
            LEFT - 4.0,
            LEFT - 7.0,
            y + 4.0,
            k * 25
        );
    }
    let _ = writeln!(
        s,
        "<line class=\"axis\" x1=\"{LEFT:.1}\" y1=\"{TOP:.1}\" x2=\"{LEFT:.1}\" y2=\"{:.1}\" stroke=\"#5b6570\"/><line class=\"axis\" x1=\"{LEFT:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#5b6570\"/>",
        TOP + PLOT_H,
        TOP + PLOT_H,
        width - RIGHT,
        TOP + PLOT_H
    );
    let _ = writeln!(
        s,
        "<text class=\"axis-title\" transform=\"translate(12 {:.1}) rotate(-90)\" text-anchor=\"middle\" fill=\"#5b6570\">success rate</text>",
        TOP + PLOT_H / 2.0
    );

    // A faint line through the points, in version order.
    let path: Vec<String> = shown
        .iter()
        .enumerate()
        .filter_map(|(i, v)| {
            let r = unit(v.success.as_ref()?.rate)?;
            Some(format!("{:.1},{:.1}", x_at(i), y_at(r)))
        })
        .collect();
    if path.len() > 1 {
        let _ = writeln!(
            s,
            "<polyline class=\"trend\" points=\"{}\" fill=\"none\" stroke=\"#9db7e6\" stroke-width=\"1.5\"/>",
            path.join(" ")
        );
    }

    for (i, v) in shown.iter().enumerate() {
        let x = x_at(i);
        let production = is_production(v);
        let _ = writeln!(
            s,
            "<text class=\"version-label{}\" x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"{}\"{}>v{}</text>",
            if production { " production" } else { "" },
            TOP + PLOT_H + 16.0,
            if production { "#2f6fde" } else { "#38414b" },
            if production { " font-weight=\"700\"" } else { "" },
            v.version
        );
        if production {
            let _ = writeln!(
                s,
                "<text class=\"production-label\" x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"#2f6fde\" font-size=\"10\">production</text>",
                TOP + PLOT_H + 29.0
            );
        }
        let Some(sr) = &v.success else { continue };
        let Some(rate) = unit(sr.rate) else { continue };
        let lo = unit(sr.lo).unwrap_or(rate).min(rate);
        let hi = unit(sr.hi).unwrap_or(rate).max(rate);
        let (color, r) = if production {
            ("#2f6fde", 7.0)
        } else {
            ("#38414b", 5.0)
        };
        let _ = writeln!(
            s,
            "<g class=\"version-point{}\" data-version=\"{}\"><title>v{}: {:.1}% [{:.1}, {:.1}] · {} episodes · {}</title><line class=\"whisker\" x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"{color}\" stroke-width=\"1.5\"/><line class=\"cap\" x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{color}\"/><line class=\"cap\" x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{color}\"/><circle class=\"point{}\" cx=\"{x:.1}\" cy=\"{:.1}\" r=\"{r:.0}\" fill=\"{color}\" stroke=\"#fff\" stroke-width=\"1.5\"/></g>",
            if production { " production" } else { "" },
            v.version,
            v.version,
            rate * 100.0,
            lo * 100.0,
            hi * 100.0,
            sr.episodes,
            esc(&sr.setting),
            y_at(lo),
            y_at(hi),
            x - 4.0,
            y_at(lo),
            x + 4.0,
            y_at(lo),
            x - 4.0,
            y_at(hi),
            x + 4.0,
            y_at(hi),
            if production { " production" } else { "" },
            y_at(rate),
        );
    }
    s.push_str("</svg>\n");
    s
}

/// A rate in 0..1: NaN has none; anything else is clamped (±inf included).
fn unit(x: f64) -> Option<f64> {
    (!x.is_nan()).then(|| x.clamp(0.0, 1.0))
}

fn duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "—".to_string();
    }
    let t = s.round() as u64;
    match t {
        0..60 => format!("{t} s"),
        60..3600 => format!("{}m {:02}s", t / 60, t % 60),
        _ => format!("{}h {:02}m", t / 3600, (t % 3600) / 60),
    }
}

/// Text for HTML content and double- or single-quoted attribute values.
pub fn esc(s: &str) -> String {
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

/// A value as one class-name token: anything but A-Z a-z 0-9 _ - becomes `-`.
fn class_token(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '-'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn version(v: i64, rate: Option<f64>, aliases: &[&str]) -> VersionRow {
        VersionRow {
            version: v,
            created_at: format!("2025-01-0{v}T10:00:00Z"),
            dataset: format!("demos@{}", v * 3),
            aliases: aliases.iter().map(|a| a.to_string()).collect(),
            success: rate.map(|r| SuccessRow {
                setting: "MT10/eval-v1/policy".into(),
                rate: r,
                lo: (r - 0.1).max(0.0),
                hi: (r + 0.1).min(1.0),
                episodes: 40,
            }),
            decision: None,
        }
    }

    /// A representative view: one model mid-training with jobs, versions, decisions; one
    /// model with nothing evaluated yet.
    fn sample_view() -> StatusView {
        let mut v1 = version(1, Some(0.45), &[]);
        v1.decision = Some(DecisionRow {
            id: 1,
            outcome: "pass".into(),
            reasons: vec!["bootstrap: no incumbent".into()],
            p_value: None,
        });
        let mut v2 = version(2, Some(0.625), &["production", "stable"]);
        v2.decision = Some(DecisionRow {
            id: 2,
            outcome: "pass".into(),
            reasons: vec!["success 62.5% vs 45.0% on 40 paired episodes".into()],
            p_value: Some(0.0123),
        });
        let mut v3 = version(3, Some(0.55), &["candidate"]);
        v3.decision = Some(DecisionRow {
            id: 3,
            outcome: "fail".into(),
            reasons: vec![
                "not better than production (p = 0.71 > 0.05)".into(),
                "success fell on task pick-place".into(),
            ],
            p_value: Some(0.71),
        });
        let v4 = version(4, None, &[]);
        StatusView {
            generated_at: "2025-01-04T12:00:00Z".into(),
            service_version: "0.1.0".into(),
            datasets: vec![
                DatasetRow {
                    name: "demos".into(),
                    version: Some(12),
                    episodes: 180,
                    frames: 36_000,
                    expert_frames: 9_400,
                },
                DatasetRow {
                    name: "empty".into(),
                    version: None,
                    ..Default::default()
                },
            ],
            models: vec![
                ModelStatus {
                    name: "mt10-vla".into(),
                    dataset: "demos".into(),
                    phase: "training".into(),
                    rounds: 3,
                    buffer: BufferRow {
                        expert_frames: 1_250,
                        expert_episodes: 7,
                        need_frames: 2_000,
                        need_episodes: 10,
                        since_version: Some(9),
                        head_version: Some(12),
                    },
                    production: Some(2),
                    jobs: vec![
                        JobRow {
                            id: "train-mt10-vla-4".into(),
                            kind: "train".into(),
                            state: "running".into(),
                            attempt: 1,
                            fraction: Some(0.42),
                            elapsed_s: 754.0,
                            detail: Some("step 2100 / 5000, loss 0.31".into()),
                        },
                        JobRow {
                            id: "eval-mt10-vla-3".into(),
                            kind: "evaluate".into(),
                            state: "succeeded".into(),
                            attempt: 2,
                            fraction: Some(1.0),
                            elapsed_s: 3_725.0,
                            detail: None,
                        },
                    ],
                    versions: vec![v1, v2, v3, v4],
                },
                ModelStatus {
                    name: "fresh".into(),
                    dataset: "empty".into(),
                    phase: "collecting".into(),
                    buffer: BufferRow {
                        need_frames: 500,
                        need_episodes: 5,
                        ..Default::default()
                    },
                    ..Default::default()
                },
            ],
        }
    }

    /// Writes the sample page to $COLLAB_STATUS_SAMPLE_OUT when set (tests/test_status_page_render.py
    /// opens it in Chromium); passes either way. Without the self-reload, so that the browser
    /// test never sees the page navigate under it; `refresh` checks the reload.
    #[test]
    fn sample() {
        let html = render_with_refresh(&sample_view(), None);
        assert!(html.starts_with("<!DOCTYPE html>"));
        assert!(!html.contains("http-equiv"));
        if let Some(path) = std::env::var_os("COLLAB_STATUS_SAMPLE_OUT") {
            std::fs::write(&path, &html).expect("write COLLAB_STATUS_SAMPLE_OUT");
        }
    }

    #[test]
    fn refresh() {
        let view = sample_view();
        let html = render(&view);
        assert!(html.contains("<meta http-equiv=\"refresh\" content=\"5\">"));
        assert!(html.contains("refreshes every 5 s"));
        let once = render_with_refresh(&view, Some(0));
        assert!(!once.contains("http-equiv") && !once.contains("refreshes every"));
        assert_eq!(once, render_with_refresh(&view, None));
        assert!(render_with_refresh(&view, Some(30)).contains("content=\"30\""));
    }

    #[test]
    fn escapes_every_text() {
        let mut view = sample_view();
        let evil = "<script>alert(1)</script>";
        view.service_version = evil.into();
        view.generated_at = evil.into();
        view.datasets[0].name = evil.into();
        let m = &mut view.models[0];
        m.name = evil.into();
        m.dataset = evil.into();
        m.phase = evil.into();
        m.jobs[0].id = evil.into();
        m.jobs[0].kind = evil.into();
        m.jobs[0].state = evil.into();
        m.jobs[0].detail = Some(evil.into());
        m.versions[1].aliases.push(evil.into());
        m.versions[1].created_at = evil.into();
        m.versions[1].dataset = evil.into();
        m.versions[1].success.as_mut().unwrap().setting = evil.into();
        let d = m.versions[1].decision.as_mut().unwrap();
        d.outcome = evil.into();
        d.reasons.push(evil.into());
        let html = render(&view);
        assert!(!html.contains("<script"), "raw <script> in the page");
        assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
        assert!(html.contains("id=\"model-&lt;script&gt;"));
        // The class token keeps only safe characters.
        assert!(html.contains("class=\"phase phase--script-alert-1---script-\""));
        assert_eq!(esc("a&b\"c'd"), "a&amp;b&quot;c&#39;d");
    }

    #[test]
    fn stable_ids_and_classes() {
        let html = render(&sample_view());
        for needle in [
            "id=\"datasets\"",
            "id=\"model-mt10-vla\"",
            "class=\"phase phase-training\"",
            "id=\"buffer-mt10-vla\"",
            "id=\"jobs-mt10-vla\"",
            "id=\"versions-mt10-vla\"",
            "id=\"chart-mt10-vla\"",
            "id=\"model-fresh\"",
            "class=\"phase phase-collecting\"",
            "1250 / 2000 frames",
            "7 / 10 episodes",
            "<meta http-equiv=\"refresh\" content=\"5\">",
        ] {
            assert!(html.contains(needle), "missing {needle}");
        }
    }

    #[test]
    fn a_row_per_job_and_version() {
        let view = sample_view();
        let html = render(&view);
        let m = &view.models[0];
        assert_eq!(html.matches("<tr class=\"job\"").count(), m.jobs.len());
        for j in &m.jobs {
            assert!(html.contains(&format!("data-job=\"{}\"", j.id)));
        }
        assert_eq!(
            html.matches("<tr class=\"version").count(),
            m.versions.len()
        );
        for v in &m.versions {
            assert!(html.contains(&format!("data-version=\"{}\"><td", v.version)));
        }
        assert_eq!(html.matches("<tr class=\"version production\"").count(), 1);
        assert_eq!(html.matches("<tr class=\"dataset\"").count(), 2);
        // Job progress bars: one per job with a fraction.
        assert_eq!(html.matches("<div class=\"job-progress\">").count(), 2);
        // The model with nothing yet says so.
        assert!(html.contains("No jobs."));
        assert!(html.contains("No versions registered."));
        assert!(html.contains("outcome outcome-fail"));
        assert!(html.contains("not better than production"));
        assert!(html.contains("p = 0.012"));
    }

    #[test]
    fn chart_has_a_point_per_evaluated_version() {
        let view = sample_view();
        let svg = success_chart_svg(&view.models[0].versions);
        // v4 is not evaluated.
        assert_eq!(svg.matches("<circle").count(), 3);
        assert_eq!(svg.matches("class=\"whisker\"").count(), 3);
        assert_eq!(svg.matches("<circle class=\"point production\"").count(), 1);
        for v in 1..=4 {
            assert!(svg.contains(&format!(">v{v}</text>")), "label v{v}");
        }
        for t in ["0%", "25%", "50%", "75%", "100%"] {
            assert!(svg.contains(&format!(">{t}</text>")), "tick {t}");
        }
        assert!(!svg.contains("empty-state"));
        // In version order whatever the input order.
        let mut reversed = view.models[0].versions.clone();
        reversed.reverse();
        assert_eq!(success_chart_svg(&reversed), svg);
    }

    #[test]
    fn chart_empty_state() {
        for versions in [vec![], vec![version(1, None, &["production"])]] {
            let svg = success_chart_svg(&versions);
            assert!(svg.contains("No evaluated versions yet"));
            assert!(!svg.contains("<circle"));
            assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        }
    }

    #[test]
    fn chart_clamps_bad_rates() {
        let mut versions = vec![
            version(1, Some(f64::NAN), &[]),
            version(2, Some(1.7), &[]),
            version(3, Some(-0.3), &[]),
            version(4, Some(f64::INFINITY), &["production"]),
            version(5, Some(0.5), &[]),
        ];
        let s = versions[4].success.as_mut().unwrap();
        s.lo = f64::NAN;
        s.hi = f64::NEG_INFINITY;
        let s = versions[1].success.as_mut().unwrap();
        s.lo = 2.0;
        s.hi = -1.0;
        let svg = success_chart_svg(&versions);
        let lower = svg.to_ascii_lowercase();
        assert!(!lower.contains("nan") && !lower.contains("inf"), "{svg}");
        // A NaN rate draws no point.
        assert_eq!(svg.matches("<circle").count(), 4);
        // Every y coordinate lies inside the plot (TOP 14 .. TOP + PLOT_H 194).
        for attr in ["cy=\"", "y1=\"", "y2=\""] {
            for part in svg.split(attr).skip(1) {
                let y: f64 = part.split('"').next().unwrap().parse().unwrap();
                assert!((14.0..=194.0).contains(&y), "{attr}{y}");
            }
        }
        // The table side prints n/a rather than NaN.
        let model = ModelStatus {
            name: "m".into(),
            versions,
            ..Default::default()
        };
        let html = render(&StatusView {
            models: vec![model],
            ..Default::default()
        });
        assert!(html.contains("<span class=\"rate\">n/a</span>"));
        assert!(!html.contains("NaN"));
    }

    #[test]
    fn odd_numbers_render() {
        assert_eq!(duration(5.4), "5 s");
        assert_eq!(duration(754.0), "12m 34s");
        assert_eq!(duration(3_725.0), "1h 02m");
        assert_eq!(duration(f64::NAN), "—");
        let job = JobRow {
            id: "j".into(),
            fraction: Some(f64::NAN),
            elapsed_s: -1.0,
            ..Default::default()
        };
        let model = ModelStatus {
            name: "m".into(),
            jobs: vec![job],
            ..Default::default()
        };
        let html = render(&StatusView {
            models: vec![model],
            ..Default::default()
        });
        assert!(!html.contains("NaN"));
        assert!(!html.contains("<progress max=\"1\""));
        // need 0: a full bar, never max="0".
        assert!(!html.contains("max=\"0\""));
    }

    #[test]
    fn view_round_trips_through_json() {
        let view = sample_view();
        let json = serde_json::to_string(&view).unwrap();
        let back: StatusView = serde_json::from_str(&json).unwrap();
        assert_eq!(back, view);
    }
}
