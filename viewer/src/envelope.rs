//! An envelope (a robustness sweep over the product of several axes) as a Rerun recording: for
//! each pair of axes a map of where the robot climbed, failed safe or fell; for each axis the
//! pass rate and the figures against its level (the `{axis}_level` timeline); the table as a
//! document.

use std::collections::BTreeMap;
use std::path::Path;

use crate::record::{rerun_err, RecordError, APP_ID};

/// One axis of an envelope: its name and the label of each level, in order.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvelopeAxis {
    pub name: String,
    pub levels: Vec<String>,
}

/// How one case ended, judged on ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Climbed,
    FailedSafe,
    Fell,
}

/// One case: the level index on each axis (same order as the axes), its outcome and its figures.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvelopeCase {
    pub levels: Vec<usize>,
    pub outcome: Outcome,
    pub figures: Vec<(&'static str, Option<f64>)>,
}

const TABLE: &str = "envelope/table";
/// The series of the fraction of cases climbed, logged beside the cases' own figures.
const PASS_RATE: &str = "pass_rate";
/// The blueprint lays out this many maps at most (all are recorded).
const MAPS_SHOWN: usize = 6;
const CELL_RADIUS: f32 = 0.3;

/// Writes the envelope to `path` (first beside it as `.<name>.partial`, then renamed, so the
/// file is the whole recording or absent; on error the partial file is removed), with
/// `table_md` as a markdown document.
pub fn record_envelope(
    path: &Path,
    axes: &[EnvelopeAxis],
    cases: &[EnvelopeCase],
    table_md: &str,
) -> Result<(), RecordError> {
    let file_err = |reason: String| RecordError::File {
        path: path.to_path_buf(),
        reason,
    };
    let name = path
        .file_name()
        .ok_or_else(|| file_err("not a file name".into()))?;
    let tmp = path.with_file_name(format!(".{}.partial", name.to_string_lossy()));
    let rec = rerun::RecordingStreamBuilder::new(APP_ID)
        .default_enabled(true)
        .save(&tmp)
        .map_err(|e| file_err(e.to_string()))?;
    let names: Vec<String> = axes.iter().map(|a| sanitize(&a.name)).collect();
    let written = (|| -> Result<(), RecordError> {
        send_blueprint(&rec, axes, &names)?;
        rec.log_static(TABLE, &rerun::TextDocument::from_markdown(table_md))
            .map_err(rerun_err)?;
        for (i, j) in pairs(axes.len()) {
            let entity = map_entity(&names[i], &names[j]);
            let cells = cell_summary(cases, i, j);
            rec.log_static(
                entity.as_str(),
                &rerun::Points2D::new(cells.iter().map(|c| [c.at.0 as f32, c.at.1 as f32]))
                    .with_colors(cells.iter().map(Cell::rgb))
                    .with_labels(cells.iter().map(Cell::label))
                    .with_radii([CELL_RADIUS])
                    .with_show_labels(true),
            )
            .map_err(rerun_err)?;
            let legend = format!("x: {}\n\ny: {}", axis_text(&axes[i]), axis_text(&axes[j]));
            rec.log_static(format!("{entity}/axes"), &rerun::TextDocument::new(legend))
                .map_err(rerun_err)?;
        }
        let mut figures = vec![PASS_RATE];
        figures.extend(
            cases
                .first()
                .into_iter()
                .flat_map(|c| c.figures.iter().map(|f| f.0)),
        );
        for (i, name) in names.iter().enumerate() {
            // Each axis has its own timeline: drop the previous axis's level.
            rec.reset_time();
            let timeline = rerun::TimelineName::try_new(format!("{name}_level")).map_err(|e| {
                RecordError::File {
                    path: path.to_path_buf(),
                    reason: e.to_string(),
                }
            })?;
            for &figure in &figures {
                let entity = format!("envelope/by/{name}/{}", sanitize(figure));
                let legend = if figure == PASS_RATE {
                    "pass rate (climbed / cases)"
                } else {
                    figure
                };
                let series = rerun::SeriesPoints::new().with_names([legend]);
                rec.log_static(entity.as_str(), &series)
                    .map_err(rerun_err)?;
                for (level, v) in by_level(cases, i, figure) {
                    let level = i64::try_from(level).unwrap_or(i64::MAX);
                    rec.set_time_sequence(timeline, level);
                    rec.log(entity.as_str(), &rerun::Scalars::single(v))
                        .map_err(rerun_err)?;
                }
            }
        }
        rec.flush_blocking().map_err(rerun_err)?;
        rec.disconnect();
        Ok(())
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| file_err(e.to_string()))
}

/// The blueprint: the first maps, beside one plot per axis and the table.
fn send_blueprint(
    rec: &rerun::RecordingStream,
    axes: &[EnvelopeAxis],
    names: &[String],
) -> Result<(), RecordError> {
    use rerun::blueprint::{
        Blueprint, BlueprintActivation, ContainerLike, Horizontal, Spatial2DView, TextDocumentView,
        TimeSeriesView, Vertical,
    };
    let maps = pairs(axes.len()).take(MAPS_SHOWN).map(|(i, j)| {
        ContainerLike::from(
            Spatial2DView::new(format!("{} (x) by {} (y)", axes[i].name, axes[j].name))
                .with_origin(map_entity(&names[i], &names[j])),
        )
    });
    let plots = axes.iter().zip(names).map(|(axis, name)| {
        ContainerLike::from(
            TimeSeriesView::new(format!("by {} (timeline {name}_level)", axis.name))
                .with_contents([format!("+ envelope/by/{name}/**")]),
        )
    });
    Blueprint::new(Horizontal::new([
        Vertical::new(maps).into(),
        Vertical::new(plots).into(),
        TextDocumentView::new("envelope").with_origin(TABLE).into(),
    ]))
    .send(
        rec,
        BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )
    .map_err(rerun_err)
}

/// An axis name as one entity-path part: anything but `[A-Za-z0-9_]` becomes `_`.
fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

fn map_entity(x: &str, y: &str) -> String {
    format!("envelope/map/{x}__{y}")
}

/// Every pair of axes `(i, j)` with `i < j`, in order.
fn pairs(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).flat_map(move |i| (i + 1..n).map(move |j| (i, j)))
}

/// `name: 0 = label, 1 = label, …`: the map's coordinates are level indices.
fn axis_text(axis: &EnvelopeAxis) -> String {
    let levels: Vec<String> = axis
        .levels
        .iter()
        .enumerate()
        .map(|(k, l)| format!("{k} = {l}"))
        .collect();
    format!("{}: {}", axis.name, levels.join(", "))
}

/// The cases at level `at.0` of one axis and `at.1` of another.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Cell {
    at: (usize, usize),
    n: usize,
    climbed: usize,
    fell: usize,
}

impl Cell {
    /// Red if any case fell, green if all climbed, amber otherwise.
    fn rgb(&self) -> [u8; 3] {
        if self.fell > 0 {
            [220, 40, 40]
        } else if self.climbed == self.n {
            [40, 180, 70]
        } else {
            [240, 170, 30]
        }
    }

    fn label(&self) -> String {
        let climbed = format!("{}/{}", self.climbed, self.n);
        if self.fell > 0 {
            format!("{climbed} fell {}", self.fell)
        } else {
            climbed
        }
    }
}

/// The non-empty cells of axes `i` by `j`, in level order.
fn cell_summary(cases: &[EnvelopeCase], i: usize, j: usize) -> Vec<Cell> {
    let mut cells: BTreeMap<(usize, usize), Cell> = BTreeMap::new();
    for case in cases {
        let (Some(&a), Some(&b)) = (case.levels.get(i), case.levels.get(j)) else {
            continue;
        };
        let cell = cells.entry((a, b)).or_insert(Cell {
            at: (a, b),
            ..Cell::default()
        });
        cell.n += 1;
        cell.climbed += usize::from(case.outcome == Outcome::Climbed);
        cell.fell += usize::from(case.outcome == Outcome::Fell);
    }
    cells.into_values().collect()
}

/// `figure` at each level of `axis` that has a value: the pass rate, or over the cases at that
/// level the least (`min_…`), the largest (`max_…`) or the median of the figure.
fn by_level(cases: &[EnvelopeCase], axis: usize, figure: &str) -> Vec<(usize, f64)> {
    let mut at: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for case in cases {
        let Some(&level) = case.levels.get(axis) else {
            continue;
        };
        let value = if figure == PASS_RATE {
            Some(f64::from(u8::from(case.outcome == Outcome::Climbed)))
        } else {
            case.figures
                .iter()
                .find(|f| f.0 == figure)
                .and_then(|f| f.1)
        };
        if let Some(v) = value {
            at.entry(level).or_default().push(v);
        }
    }
    at.into_iter()
        .map(|(level, mut values)| {
            let v = if figure == PASS_RATE {
                values.iter().sum::<f64>() / values.len() as f64
            } else if figure.starts_with("min_") {
                values.iter().copied().fold(f64::INFINITY, f64::min)
            } else if figure.starts_with("max_") {
                values.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            } else {
                // The middle value, or the mean of the middle two.
                values.sort_by(f64::total_cmp);
                let n = values.len();
                (values[(n - 1) / 2] + values[n / 2]) / 2.0
            };
            (level, v)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case(
        levels: [usize; 2],
        outcome: Outcome,
        mos: Option<f64>,
        time: Option<f64>,
    ) -> EnvelopeCase {
        EnvelopeCase {
            levels: levels.to_vec(),
            outcome,
            figures: vec![("min_mos_m", mos), ("climb_time_s", time)],
        }
    }

    fn cases() -> Vec<EnvelopeCase> {
        vec![
            case([0, 0], Outcome::Climbed, Some(0.05), Some(3.0)),
            case([0, 0], Outcome::FailedSafe, Some(0.03), None),
            case([0, 1], Outcome::Climbed, Some(0.02), Some(5.0)),
            case([1, 0], Outcome::Fell, None, None),
        ]
    }

    #[test]
    fn cells_count_and_colour_their_cases() {
        let cells = cell_summary(&cases(), 0, 1);
        let at: Vec<_> = cells
            .iter()
            .map(|c| (c.at, c.n, c.climbed, c.fell))
            .collect();
        assert_eq!(
            at,
            [((0, 0), 2, 1, 0), ((0, 1), 1, 1, 0), ((1, 0), 1, 0, 1)]
        );
        let labels: Vec<_> = cells.iter().map(Cell::label).collect();
        assert_eq!(labels, ["1/2", "1/1", "0/1 fell 1"]);
        let colours: Vec<_> = cells.iter().map(Cell::rgb).collect();
        assert_eq!(colours, [[240, 170, 30], [40, 180, 70], [220, 40, 40]]);
    }

    #[test]
    fn levels_reduce_by_figure_kind() {
        let cases = cases();
        assert_eq!(by_level(&cases, 0, PASS_RATE), [(0, 2.0 / 3.0), (1, 0.0)]);
        // The fall has no MoS: its level is skipped.
        assert_eq!(by_level(&cases, 0, "min_mos_m"), [(0, 0.02)]);
        assert_eq!(by_level(&cases, 0, "climb_time_s"), [(0, 4.0)]);
        assert_eq!(by_level(&cases, 1, "climb_time_s"), [(0, 3.0), (1, 5.0)]);
        assert!(by_level(&cases, 2, PASS_RATE).is_empty());
    }
}
