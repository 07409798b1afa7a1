//! Atomic file output: every mesh file nsdp writes goes to a temporary file in the same folder, is synced,
//! then renamed over the destination, so a reader never sees a partial file and a failure leaves none.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::GeomError;

/// `dir/.name.<pid>.<n>.tmp`: same directory, so the rename cannot cross file systems; unique per process
/// and call, so concurrent writers never share a temporary file.
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.{}.{n}.tmp", std::process::id()))
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, synced, then renamed over
/// `path`, so a reader never sees a partial file and a failure leaves no output.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), GeomError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] for a writer that streams its output.
pub(crate) fn write_atomic_with(
    path: &Path,
    body: impl FnOnce(&mut (dyn Write + Send)) -> std::io::Result<()>,
) -> Result<(), GeomError> {
    let temp = temp_path(path);
    let result = (|| {
        let mut writer = std::io::BufWriter::with_capacity(1 << 16, fs::File::create(&temp)?);
        body(&mut writer)?;
        let file = writer.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        fs::rename(&temp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&temp);
    }
    result.map_err(|source| GeomError::Io { path: path.to_path_buf(), source })
}
