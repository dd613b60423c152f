//! Tables of figures written into the docs by the command that measured them: each table sits
//! between `<!-- generated: COMMAND -->` and `<!-- end generated -->` in its page, stamped with
//! the commit, the date and the machine, and replaced whole (atomically) by the next run.

pub mod stability;
pub mod validation;

use anyhow::{bail, Context, Result};
use std::path::Path;

/// Where, when and on what a table was measured: `commit abc1234, 2026-12-25 04:57 UTC,
/// CPU model (N cores)`.
pub fn stamp() -> String {
    // The commit the binary was built from, and whether the code here differs from it now.
    let commit = env!("PIPEFLOW_COMMIT");
    let dirty = std::process::Command::new("git").args(["diff", "--quiet", commit, "--", "src", "shaders", "build.rs", "Cargo.toml", "Cargo.lock"]).status().is_ok_and(|s| !s.success());
    let date = std::process::Command::new("date").args(["-u", "+%Y-%m-%d %H:%M UTC"]).output().ok().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string()).unwrap_or_default();
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find_map(|l| l.strip_prefix("model name").map(|m| m.trim_start_matches([' ', '\t', ':']).to_string())))
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    format!("commit {commit}{}, {date}, {cpu} ({cores} cores)", if dirty { " with local changes" } else { "" })
}

/// Replaces the generated block of `command` in `page` by `table` (stamped), atomically.
pub fn write_block(page: &Path, command: &str, table: &str) -> Result<()> {
    let text = std::fs::read_to_string(page).with_context(|| format!("{}: cannot read the page to write the table into", page.display()))?;
    let open = format!("<!-- generated: {command} -->");
    let close = "<!-- end generated -->";
    let Some(start) = text.find(&open) else { bail!("{}: no `{open}` marker for this table", page.display()) };
    let after = start + open.len();
    let Some(end) = text[after..].find(close).map(|e| after + e) else { bail!("{}: the `{open}` block has no `{close}`", page.display()) };
    let body = format!("\n_Measured by `{command}`: {}._\n\n{}\n", stamp(), table.trim_end());
    let new = format!("{}{body}{}", &text[..after], &text[end..]);
    crate::output::write_atomic(page, new.as_bytes()).with_context(|| format!("{}: cannot write", page.display()))
}

/// A number for a table: four significant digits, scientific beyond [1e-3, 1e5).
pub fn cell(v: f64) -> String {
    if !v.is_finite() {
        return if v.is_nan() { "–".into() } else { format!("{v}") };
    }
    if v == 0.0 || (1e-3..1e5).contains(&v.abs()) {
        let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 6) as usize;
        format!("{v:.digits$}")
    } else {
        format!("{v:.3e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_block_is_replaced_between_its_markers_and_the_rest_stays() {
        let dir = std::env::temp_dir().join(format!("pipeflow-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let page = dir.join("page.md");
        std::fs::write(&page, "# Page\n\n<!-- generated: pipeflow x --markdown -->\nold table\n<!-- end generated -->\n\ntail\n").unwrap();
        write_block(&page, "pipeflow x --markdown", "| a |\n| --- |\n| 1 |").unwrap();
        let text = std::fs::read_to_string(&page).unwrap();
        assert!(text.starts_with("# Page\n\n<!-- generated: pipeflow x --markdown -->\n_Measured by `pipeflow x --markdown`: commit "), "{text}");
        assert!(text.contains("| 1 |\n<!-- end generated -->\n\ntail\n") && !text.contains("old table"), "{text}");
        assert!(write_block(&page, "pipeflow y --markdown", "t").is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cells_keep_four_digits() {
        assert_eq!(cell(5.579865), "5.580");
        assert_eq!(cell(0.0112130), "0.01121");
        assert_eq!(cell(1.5e-7), "1.500e-7");
        assert_eq!(cell(f64::NAN), "–");
    }
}
