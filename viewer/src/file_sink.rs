//! The recording's file: Rerun's own encoder writing into a file this crate holds, so that a write
//! that fails (a full disk, a removed directory) is known at the next flush, with the path and the
//! OS error. Rerun's `FileSink` writes from a thread of its own and only says, when the recording
//! closes, that the thread "shut down prematurely".

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rerun::external::re_log_encoding::{self, rrd::CrateVersion, rrd::EncodingOptions, Encoder};
use rerun::external::re_log_types::LogMsg;
use rerun::sink::{LogSink, SinkFlushError};

use crate::record::RecordError;

/// The first write error of a file, shared between the sink and its recorder.
pub(crate) type Failure = Arc<Mutex<Option<String>>>;

/// An .rrd file that records its first write error instead of dropping the rest silently.
pub(crate) struct CheckedFile {
    path: PathBuf,
    encoder: Mutex<Option<Encoder<BufWriter<File>>>>,
    failure: Failure,
}

impl CheckedFile {
    /// Writes the stream header into `file`, opened for `path`.
    pub(crate) fn new(path: &Path, file: File) -> Result<(CheckedFile, Failure), RecordError> {
        let encoder = Encoder::new_eager(
            CrateVersion::LOCAL,
            EncodingOptions::PROTOBUF_COMPRESSED,
            BufWriter::new(file),
        )
        .map_err(|e| RecordError::File {
            path: path.into(),
            reason: e.to_string(),
        })?;
        let failure = Failure::default();
        Ok((
            CheckedFile {
                path: path.into(),
                encoder: Mutex::new(Some(encoder)),
                failure: failure.clone(),
            },
            failure,
        ))
    }

    /// Runs `f` on the encoder unless a write failed before; records its error.
    fn with_encoder(
        &self,
        f: impl FnOnce(&mut Encoder<BufWriter<File>>) -> Result<(), re_log_encoding::EncodeError>,
    ) -> Result<(), String> {
        let mut failure = self.failure.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(why) = failure.as_ref() {
            return Err(why.clone());
        }
        let mut encoder = self.encoder.lock().unwrap_or_else(|e| e.into_inner());
        let Some(e) = encoder.as_mut() else {
            return Ok(());
        };
        f(e).map_err(|err| {
            let why = err.to_string();
            *failure = Some(why.clone());
            // Nothing more goes into a file that failed; what it holds stays readable up to
            // its last whole message (`hwlv inspect --partial`).
            if let Some(e) = encoder.take() {
                let _ = e.into_inner();
            }
            why
        })
    }
}

impl LogSink for CheckedFile {
    fn send(&self, msg: LogMsg) {
        let _ = self.with_encoder(|e| e.append(&msg).map(|_| ()));
    }

    fn flush_blocking(&self, _timeout: std::time::Duration) -> Result<(), SinkFlushError> {
        self.with_encoder(|e| e.flush_blocking())
            .map_err(|why| SinkFlushError::failed(format!("{}: {why}", self.path.display())))
    }

    fn defers_finalization_to_shutdown(&self) -> bool {
        true
    }
}

impl Drop for CheckedFile {
    /// Writes the footer (the recording is complete) unless a write failed before.
    fn drop(&mut self) {
        let _ = self.with_encoder(|e| {
            e.finish()?;
            e.flush_blocking()
        });
    }
}
