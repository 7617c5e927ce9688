//! A step-height sweep (`hwlv sweep`) as a Rerun recording: for each height climbed, whether it
//! succeeded, the climb time, the least margin of stability and the largest support-load
//! deviation, plotted against the step height (the `step_height_mm` timeline), beside the table
//! as a document.

use std::path::Path;

use crate::record::{rerun_err, RecordError, APP_ID};

/// The timeline of a sweep: the step height, mm.
pub const STEP_HEIGHT_TIMELINE: &str = "step_height_mm";

/// One height of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepPoint {
    pub height_m: f64,
    pub success: bool,
    /// From the first step detection to the end of the last leg's climb, s of sim time.
    pub climb_time_s: Option<f64>,
    pub min_mos_m: Option<f64>,
    pub max_load_imbalance: Option<f64>,
}

/// Entity paths of the plotted series.
pub const SWEEP_SUCCESS: &str = "sweep/climbed";
pub const SWEEP_CLIMB_TIME: &str = "sweep/climb_time_s";
pub const SWEEP_MIN_MOS: &str = "sweep/min_mos_m";
pub const SWEEP_LOAD: &str = "sweep/max_load_imbalance";
pub const SWEEP_TABLE: &str = "sweep/table";

/// Writes the sweep to `path`: first beside it, then renamed, so the file is either the whole
/// recording or not there.
pub fn record_sweep(path: &Path, points: &[SweepPoint], table_md: &str) -> Result<(), RecordError> {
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
    let written = (|| -> Result<(), RecordError> {
        send_blueprint(&rec)?;
        for (entity, name) in [
            (SWEEP_SUCCESS, "climbed (1) or not (0)"),
            (SWEEP_CLIMB_TIME, "climb time (s of sim time)"),
            (SWEEP_MIN_MOS, "least MoS on three legs (m)"),
            (SWEEP_LOAD, "largest support-load deviation from W/3"),
        ] {
            rec.log_static(entity, &rerun::SeriesPoints::new().with_names([name]))
                .map_err(rerun_err)?;
        }
        rec.log_static(SWEEP_TABLE, &rerun::TextDocument::from_markdown(table_md))
            .map_err(rerun_err)?;
        for p in points {
            rec.set_time_sequence(STEP_HEIGHT_TIMELINE, (p.height_m * 1e3).round() as i64);
            let success = if p.success { 1.0 } else { 0.0 };
            rec.log(SWEEP_SUCCESS, &rerun::Scalars::single(success))
                .map_err(rerun_err)?;
            for (entity, v) in [
                (SWEEP_CLIMB_TIME, p.climb_time_s),
                (SWEEP_MIN_MOS, p.min_mos_m),
                (SWEEP_LOAD, p.max_load_imbalance),
            ] {
                if let Some(v) = v {
                    rec.log(entity, &rerun::Scalars::single(v))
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

fn send_blueprint(rec: &rerun::RecordingStream) -> Result<(), RecordError> {
    use rerun::blueprint::{
        Blueprint, BlueprintActivation, Horizontal, TextDocumentView, TimeSeriesView, Vertical,
    };
    let plot = |title: &str, entity: &str| {
        TimeSeriesView::new(title)
            .with_contents([format!("+ {entity}")])
            .into()
    };
    Blueprint::new(Horizontal::new([
        Vertical::new([
            plot("climbed, by step height (mm)", SWEEP_SUCCESS),
            plot("climb time (s)", SWEEP_CLIMB_TIME),
            plot("least MoS (m)", SWEEP_MIN_MOS),
            plot("support-load deviation", SWEEP_LOAD),
        ])
        .into(),
        TextDocumentView::new("sweep")
            .with_origin(SWEEP_TABLE)
            .into(),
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
