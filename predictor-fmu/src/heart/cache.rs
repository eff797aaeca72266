//! One immutable copy per record file and rate, shared by every instance and tool that
//! plays it (200 FMU instances of one record hold it once), and kept while nothing
//! holds it only for the record used last.

use super::{DataError, HeartData};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, Weak};

/// What else tells a rewritten file from the one cached: on Unix its inode and its
/// status-change time, which no one can set back (a file rewritten at the same size
/// with its modification time restored played the old copy).
type FileId = (u64, i64, i64);

fn file_id(meta: &std::fs::Metadata) -> FileId {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt as _;
        (meta.ino(), meta.ctime(), meta.ctime_nsec())
    }
    #[cfg(not(unix))]
    {
        let _ = meta;
        (0, 0, 0)
    }
}

impl HeartData {
    /// The record at `path`, shared: every caller that reads the same unchanged file
    /// (same path, size and modification time) while another still holds it gets the
    /// same immutable copy, so 200 FMU instances of one record hold it once.
    pub fn shared(path: &Path) -> Result<Arc<Self>, DataError> {
        Self::shared_at(path, None)
    }

    /// As [`HeartData::shared`], brought to `rate` Hz by [`HeartData::resampled`] (a
    /// record already at that rate is the same shared copy): what a 2 kHz loop plays
    /// of a record at any rate.
    pub fn shared_at_rate(path: &Path, rate: f64) -> Result<Arc<Self>, DataError> {
        Self::shared_at(path, Some(rate))
    }

    fn shared_at(path: &Path, rate: Option<f64>) -> Result<Arc<Self>, DataError> {
        /// The record used last stays in memory while no instance holds it, so a reset
        /// and a new start (or a restored state) do not read and resample it again.
        fn keep_recent(d: Arc<HeartData>) -> Arc<HeartData> {
            static RECENT: Mutex<Option<Arc<HeartData>>> = Mutex::new(None);
            *RECENT.lock().unwrap_or_else(|p| p.into_inner()) = Some(d.clone());
            d
        }
        type Key = (
            PathBuf,
            u64,
            Option<std::time::SystemTime>,
            FileId,
            Option<u64>,
        );
        static CACHE: Mutex<Option<HashMap<Key, Weak<HeartData>>>> = Mutex::new(None);
        let meta = super::read::check_file(path)?;
        let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        let key = |r: Option<f64>| {
            (
                canonical.clone(),
                meta.len(),
                meta.modified().ok(),
                file_id(&meta),
                r.map(f64::to_bits),
            )
        };
        let lookup = |k: &Key| -> Option<Arc<HeartData>> {
            let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
            let map = cache.get_or_insert_with(HashMap::new);
            map.retain(|_, w| w.strong_count() > 0);
            map.get(k).and_then(Weak::upgrade)
        };
        let store = |k: Key, d: &Arc<HeartData>| {
            let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
            cache
                .get_or_insert_with(HashMap::new)
                .insert(k, Arc::downgrade(d));
        };
        if let Some(d) = lookup(&key(rate)) {
            return Ok(keep_recent(d));
        }
        let original = match lookup(&key(None)) {
            Some(d) => d,
            None => {
                let d = Arc::new(Self::read_csv(path)?);
                store(key(None), &d);
                d
            }
        };
        let Some(r) = rate else {
            return Ok(keep_recent(original));
        };
        if (original.sample_rate - r).abs() <= 1e-9 * r {
            return Ok(keep_recent(original));
        }
        let d = Arc::new(original.resampled(r).map_err(|m| DataError {
            file: path.to_path_buf(),
            line: None,
            field: None,
            message: format!("resampling to {r} Hz: {m}"),
        })?);
        store(key(rate), &d);
        Ok(keep_recent(d))
    }
}
