//! What this process has used, read from Linux's `/proc/self`: the benchmarks' peak memory and
//! CPU time. Each reads NaN where the files are not there.

#![allow(dead_code)]

/// Peak resident memory (`VmHWM` of `/proc/self/status`), MiB.
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find_map(|l| l.strip_prefix("VmHWM:"))?.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

/// User plus system CPU seconds of this process (fields 14 and 15 of `/proc/self/stat`, the
/// 12th and 13th after the command name, in USER_HZ = 1/100 s on every common configuration).
pub fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    match (f.get(11).and_then(|v| v.parse::<f64>().ok()), f.get(12).and_then(|v| v.parse::<f64>().ok())) {
        (Some(u), Some(s)) => (u + s) / 100.0,
        _ => f64::NAN,
    }
}
