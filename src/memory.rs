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
