//! Memory use as the operating system counts it: this process's peak resident set.

/// The peak resident set of this process in bytes (Linux's VmHWM), None where it is not known.
/// On a software adapter the device's buffers are in it too.
pub fn host_peak_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Bytes as GB with three digits, for reports.
pub fn gigabytes(bytes: u64) -> String {
    format!("{:.3} GB", bytes as f64 / 1e9)
}

/// Bytes this process can still allocate: the kernel's MemAvailable plus free swap, capped by
/// its cgroup's limit less the cgroup's anonymous memory (v2 `memory.max` and `anon`, v1
/// `memory.limit_in_bytes` and `total_rss`; the page cache they also count is reclaimed under
/// the limit, so it is left out); None where /proc/meminfo cannot be read.
pub fn available_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let read = |path: &str| std::fs::read_to_string(path).ok().and_then(|s| s.trim().parse::<u64>().ok());
    let stat = |path: &str, key: &str| std::fs::read_to_string(path).ok().and_then(|s| s.lines().find_map(|l| l.strip_prefix(key)?.strip_prefix(' ')?.trim().parse::<u64>().ok()));
    let cgroup = match read("/sys/fs/cgroup/memory.max").zip(stat("/sys/fs/cgroup/memory.stat", "anon")) {
        Some(v2) => Some(v2),
        None => read("/sys/fs/cgroup/memory/memory.limit_in_bytes").zip(stat("/sys/fs/cgroup/memory/memory.stat", "total_rss")),
    };
    available_from(&meminfo, cgroup)
}

/// `available_bytes` from the text of /proc/meminfo and a cgroup's (limit, anonymous usage) in
/// bytes.
pub fn available_from(meminfo: &str, cgroup: Option<(u64, u64)>) -> Option<u64> {
    let kib = |key: &str| meminfo.lines().find_map(|l| l.strip_prefix(key)?.strip_prefix(':')?.split_whitespace().next()?.parse::<u64>().ok());
    let system = (kib("MemAvailable")? + kib("SwapFree").unwrap_or(0)) * 1024;
    Some(match cgroup {
        Some((limit, used)) => system.min(limit.saturating_sub(used)),
        None => system,
    })
}

/// An error where `need` bytes exceed `available` (nothing is checked where that is unknown).
pub fn check_fits(need: u64, available: Option<u64>, what: &str, instead: &str) -> anyhow::Result<()> {
    match available {
        Some(free) if need > free => {
            anyhow::bail!("{what} needs about {} but this machine has {} available (MemAvailable and free swap, within the cgroup's limit); {instead}", gigabytes(need), gigabytes(free))
        }
        _ => Ok(()),
    }
}

/// What a state holds per unknown (measured), and what to tell a user where it cannot fit.
pub struct Footprint {
    pub bytes_per_unknown: u64,
    pub what: &'static str,
    pub instead: &'static str,
}

impl Footprint {
    /// An error where `unknowns` of it exceed `available` bytes.
    pub fn check(&self, unknowns: usize, available: Option<u64>) -> anyhow::Result<()> {
        check_fits(self.bytes_per_unknown * unknowns as u64, available, &format!("{} for {unknowns} unknowns", self.what), self.instead)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MEMINFO: &str = "MemTotal:       24683716 kB\nMemFree:         1000000 kB\nMemAvailable:   21715212 kB\nSwapTotal:       2000000 kB\nSwapFree:        1000000 kB\n";

    #[test]
    fn available_memory_is_memavailable_and_swap_within_the_cgroup() {
        assert_eq!(available_from(MEMINFO, None), Some((21_715_212 + 1_000_000) * 1024));
        // A cgroup's limit less its usage caps it; an unlimited one (v1's huge limit) does not.
        assert_eq!(available_from(MEMINFO, Some((8_000_000_000, 3_000_000_000))), Some(5_000_000_000));
        assert_eq!(available_from(MEMINFO, Some((9_223_372_036_854_771_712, 4_761_444_352))), Some((21_715_212 + 1_000_000) * 1024));
        assert_eq!(available_from(MEMINFO, Some((1_000, 2_000))), Some(0));
        assert_eq!(available_from("MemTotal: 1 kB\n", None), None);
        assert_eq!(available_from("MemAvailable: 5 kB\n", None), Some(5 * 1024));
    }

    #[test]
    fn a_need_beyond_the_available_memory_is_an_error_naming_both() {
        let e = check_fits(3_000_000_000, Some(2_000_000_000), "the factor", "use a coarser mesh").unwrap_err().to_string();
        assert!(e.contains("the factor needs about 3.000 GB") && e.contains("2.000 GB available") && e.contains("use a coarser mesh"), "{e}");
        assert!(check_fits(2_000_000_000, Some(2_000_000_000), "x", "y").is_ok());
        assert!(check_fits(u64::MAX, None, "x", "y").is_ok());
    }
}
