//! The command line's error: what failed, and the exit status it maps to.

/// A failure with the exit status it maps to.
#[derive(Debug)]
pub struct CliError {
    pub error: anyhow::Error,
    /// 2: bad input (config, arguments); 1: the job itself failed.
    pub status: u8,
}

impl<E: Into<anyhow::Error>> From<E> for CliError {
    fn from(e: E) -> Self {
        CliError {
            error: e.into(),
            status: 1,
        }
    }
}

/// A failure of the input (configuration, arguments): exit status 2.
pub fn bad_input(e: impl Into<anyhow::Error>) -> CliError {
    CliError {
        error: e.into(),
        status: 2,
    }
}
