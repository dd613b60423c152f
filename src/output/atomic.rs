use std::io::Write;
use std::path::Path;

/// Writes `bytes` to a temporary file beside `path`, syncs it, and renames it into place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    let tmp = dir.join(temporary_name(&name));
    let written = std::fs::File::create(&tmp).and_then(|mut f| f.write_all(bytes).and_then(|_| f.sync_all())).and_then(|_| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    // The new name lasts a crash once the folder's entry is on disk too.
    if let Ok(folder) = std::fs::File::open(dir) {
        let _ = folder.sync_all();
    }
    Ok(())
}

/// Where `write_atomic` writes `name` before the rename: `.<name>.pipeflow-tmp-<pid>`.
pub fn temporary_name(name: &str) -> String {
    format!(".{name}{TEMPORARY_MARK}{}", std::process::id())
}

const TEMPORARY_MARK: &str = ".pipeflow-tmp-";

/// Whether `name` is a temporary of `write_atomic` (of any process): only those are ours to
/// remove from an output folder.
pub fn is_temporary_name(name: &str) -> bool {
    match name.strip_prefix('.').and_then(|n| n.rsplit_once(TEMPORARY_MARK)) {
        Some((file, pid)) => !file.is_empty() && !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("pipeflow-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.txt");
        super::write_atomic(&p, b"one").unwrap();
        super::write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        // A failed write (the target is a folder) leaves the old files and no temporary.
        std::fs::create_dir(dir.join("b")).unwrap();
        assert!(super::write_atomic(&dir.join("b"), b"three").is_err());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_this_programs_temporaries_count_as_temporaries() {
        assert!(super::is_temporary_name(&super::temporary_name("run.pvd")));
        assert!(super::is_temporary_name(".run_000010.vtu.pipeflow-tmp-4711"));
        for user in [".notes.tmp-backup", ".x.tmp-123", ".pipeflow-tmp-12", ".a.pipeflow-tmp-", ".a.pipeflow-tmp-12x", "a.pipeflow-tmp-12"] {
            assert!(!super::is_temporary_name(user), "{user}");
        }
    }
}
