//! The learning curves `report operators --out` writes: success rate and mean expert steps
//! per episode against round, one line per operator (plotters on an RGB buffer, encoded as
//! PNG; the font is DejaVu Sans, embedded, so no system font is needed).

use collab_curate::operators::{OperatorReport, OperatorsReport};
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

const SIZE: (u32, u32) = (800, 500);
const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped by the dejavu crate.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// `success_by_round.png` and `expert_steps_by_round.png` in `dir`.
pub fn learning_curves(r: &OperatorsReport, dir: &Path) -> anyhow::Result<()> {
    register_font();
    let series =
        |f: fn(&collab_curate::operators::RoundRow) -> f64| -> Vec<(String, Vec<(i64, f64)>)> {
            r.operators
                .iter()
                .map(|op: &OperatorReport| {
                    let pts = op.rounds.iter().map(|row| (row.round, f(row))).collect();
                    (op.operator.clone(), pts)
                })
                .collect()
        };
    chart(
        &dir.join("success_by_round.png"),
        "Success rate by round",
        "success rate",
        &series(|row| row.totals.success_rate),
        Some(1.0),
    )?;
    chart(
        &dir.join("expert_steps_by_round.png"),
        "Expert steps per episode by round",
        "expert steps / episode",
        &series(|row| row.totals.mean_expert_steps),
        None,
    )
}

fn chart(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[(String, Vec<(i64, f64)>)],
    y_max: Option<f64>,
) -> anyhow::Result<()> {
    let pts = series.iter().flat_map(|(_, p)| p.iter());
    let (mut x0, mut x1, mut y1) = (i64::MAX, i64::MIN, 0.0f64);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1) = (0, 1);
    }
    let y_top = y_max.unwrap_or((y1 * 1.1).max(1.0));
    let mut buf = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut c = ChartBuilder::on(&root)
            .caption(title, (FONT, 24))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(60)
            // Rounds are whole numbers: one tick each, a round of margin either side.
            .build_cartesian_2d((x0 - 1)..(x1 + 1), 0.0..y_top)
            .map_err(draw_err)?;
        c.configure_mesh()
            .x_labels((x1 - x0 + 3) as usize)
            .x_desc("round")
            .y_desc(y_label)
            .label_style((FONT, 14))
            .draw()
            .map_err(draw_err)?;
        for (i, (name, p)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            c.draw_series(LineSeries::new(p.iter().copied(), color.stroke_width(2)))
                .map_err(draw_err)?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
            c.draw_series(p.iter().map(|&xy| Circle::new(xy, 4, color.filled())))
                .map_err(draw_err)?;
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    image::RgbImage::from_raw(SIZE.0, SIZE.1, buf)
        .ok_or_else(|| anyhow::anyhow!("plot buffer size"))?
        .save(path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing a plot: {e:?}")
}
