//! Writing a file so that a crash at any instant leaves either the old
//! content or the new, whole, never a mix: the bytes go to a temporary file
//! in the target's directory, which is fsynced, then renamed into place, and
//! the directory is fsynced so the new name survives a power cut too. The
//! one place the station's files (run manifest, reports, calibration files,
//! configuration and exports) are written this way.

use crate::{Result, io_err};
use std::fs::File;
use std::io::Write;
use std::path::Path;
use tempfile::NamedTempFile;

/// The directory a file goes in (`.` for a bare file name).
fn dir_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// The bytes in a synced temporary file beside `path`.
fn synced_temp(path: &Path, bytes: &[u8]) -> Result<NamedTempFile> {
    let dir = dir_of(path);
    let mut tmp = tempfile::Builder::new()
        .prefix(".tmp-")
        .tempfile_in(dir)
        .map_err(io_err(dir, "create a temporary file in"))?;
    tmp.write_all(bytes).map_err(io_err(tmp.path(), "write"))?;
    tmp.as_file()
        .sync_all()
        .map_err(io_err(tmp.path(), "fsync"))?;
    Ok(tmp)
}

/// Make the directory's new entry durable. A platform that cannot open a
/// directory as a file has nothing to sync.
fn sync_dir(dir: &Path) -> Result<()> {
    match File::open(dir) {
        Ok(d) => d.sync_all().map_err(io_err(dir, "fsync")),
        Err(_) => Ok(()),
    }
}

/// Write `bytes` to `path`, replacing it atomically if it exists.
pub fn write_replacing(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = synced_temp(path, bytes)?;
    tmp.persist(path)
        .map_err(|e| io_err(path, "replace")(e.error))?;
    sync_dir(dir_of(path))
}

/// Write `bytes` to `path` only if nothing is there yet: `Ok(false)` (and
/// nothing written) when `path` exists. Never replaces a file, even when two
/// writers race for the same name.
pub fn write_new(path: &Path, bytes: &[u8]) -> Result<bool> {
    let tmp = synced_temp(path, bytes)?;
    match tmp.persist_noclobber(path) {
        Ok(_) => {
            sync_dir(dir_of(path))?;
            Ok(true)
        }
        Err(e) if e.error.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(io_err(path, "create")(e.error)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_and_leaves_no_temporary_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.toml");
        write_replacing(&p, b"one").unwrap();
        write_replacing(&p, b"two, longer").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two, longer");
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.toml")]);
    }

    #[test]
    fn write_new_never_replaces() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("cal.toml");
        assert!(write_new(&p, b"first").unwrap());
        assert!(!write_new(&p, b"second").unwrap());
        assert_eq!(std::fs::read(&p).unwrap(), b"first");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn errors_name_the_path() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("missing-dir").join("x.toml");
        let e = write_replacing(&p, b"x").unwrap_err().to_string();
        assert!(e.contains("missing-dir"), "{e}");
        let e = write_new(&p, b"x").unwrap_err().to_string();
        assert!(e.contains("missing-dir"), "{e}");
    }
}
