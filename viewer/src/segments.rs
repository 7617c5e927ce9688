//! A recording as a set of segment files: `climb.rrd`, then `climb.1.rrd`, `climb.2.rrd`, … which
//! a restarted logger writes beside it under the first one's Rerun recording id, so that nothing
//! written before the restart is replaced. The viewer shows the set as one recording
//! (`rerun climb.rrd climb.1.rrd`) and [`crate::inspect`] reads it as one.

use std::path::{Path, PathBuf};

/// The `n`th segment of the set that starts at `first` (`n = 0` is `first` itself):
/// `climb.rrd` → `climb.1.rrd`.
pub fn segment_path(first: &Path, n: usize) -> PathBuf {
    if n == 0 {
        return first.to_path_buf();
    }
    let stem = first.file_stem().map_or_else(
        || "recording".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    let name = match first.extension() {
        Some(ext) => format!("{stem}.{n}.{}", ext.to_string_lossy()),
        None => format!("{stem}.{n}"),
    };
    first.with_file_name(name)
}

/// The segments of the set that starts at `first` that exist, in order: `first`, then each
/// numbered one up to the first missing number. Empty when `first` does not exist.
pub fn segment_paths(first: &Path) -> Vec<PathBuf> {
    (0..)
        .map(|n| segment_path(first, n))
        .take_while(|p| p.exists())
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn segments_are_numbered_before_the_extension() {
        let first = Path::new("/runs/climb.rrd");
        assert_eq!(segment_path(first, 0), first);
        assert_eq!(segment_path(first, 1), Path::new("/runs/climb.1.rrd"));
        assert_eq!(segment_path(first, 12), Path::new("/runs/climb.12.rrd"));
        assert_eq!(segment_path(Path::new("log"), 2), Path::new("log.2"));
    }

    #[test]
    fn the_set_is_the_first_file_and_the_numbers_that_follow_it() {
        let dir = std::env::temp_dir().join(format!("hwlv-segments-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let first = dir.join("climb.rrd");
        assert!(segment_paths(&first).is_empty());
        for n in [0, 1, 2, 4] {
            std::fs::write(segment_path(&first, n), b"x").unwrap();
        }
        // climb.3.rrd is missing: climb.4.rrd is not part of the set.
        assert_eq!(
            segment_paths(&first),
            vec![
                first.clone(),
                dir.join("climb.1.rrd"),
                dir.join("climb.2.rrd")
            ]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
