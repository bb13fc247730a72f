//! Large parameter-sized buffers. On Linux they are backed by transparent
//! huge pages where the kernel allows it (`madvise`): the hash tables are
//! read at random, and 2 MiB pages cut the TLB misses of every lookup.

/// A zeroed vector of `n` floats, huge-page backed where possible.
pub(crate) fn zeroed_f32(n: usize) -> Vec<f32> {
    let v = vec![0f32; n];
    advise_huge(&v);
    v
}

/// Asks the kernel for huge pages over the whole 2 MiB pages inside `v`.
/// Best before the pages are first touched (as after `vec![0; n]`).
pub(crate) fn advise_huge(v: &[f32]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = v.as_ptr() as usize;
        let end = start + std::mem::size_of_val(v);
        let a = start.div_ceil(HUGE) * HUGE;
        let b = end / HUGE * HUGE;
        if b > a {
            // SAFETY: [a, b) lies inside the allocation of `v`; MADV_HUGEPAGE
            // only changes how the kernel backs it, never its contents.
            unsafe {
                libc::madvise(a as *mut libc::c_void, b - a, libc::MADV_HUGEPAGE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

/// Peak resident set size of this process (Linux `VmHWM`), in bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Bytes of memory this process may still use: `NGP_MEMORY_LIMIT` (bytes,
/// or with a K/M/G suffix) when set, else the kernel's `MemAvailable`
/// capped by a cgroup v2 limit (a container's); `None` where neither is
/// known (then nothing is refused).
pub fn available_bytes() -> Option<u64> {
    if let Some(v) = std::env::var_os("NGP_MEMORY_LIMIT") {
        return parse_size(&v.to_string_lossy());
    }
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        let line = s.lines().find(|l| l.starts_with("MemAvailable:"))?;
        line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
    });
    let read = |f: &str| std::fs::read_to_string(format!("/sys/fs/cgroup/{f}")).ok()?.trim().parse::<u64>().ok();
    let cgroup = read("memory.max").map(|max| max.saturating_sub(read("memory.current").unwrap_or(0)));
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Memory a CPU training run of `n_params` parameters holds: the
/// parameters, Adam's two moments and one gradient buffer per worker thread.
pub fn training_bytes(n_params: usize) -> u64 {
    n_params as u64 * 4 * (3 + rayon::current_num_threads() as u64)
}

/// Refuses a CPU training run of `n_params` parameters that would not fit
/// in memory ([`check_fits`]).
pub fn check_training(n_params: usize) -> crate::Result<()> {
    let what = format!("training {n_params} parameters (with Adam's moments and a gradient per thread)");
    check_fits(&what, training_bytes(n_params)).map_err(crate::NgpError::InvalidConfig)
}

/// `123`, `64K`, `512M`, `2G` (powers of 1024) as bytes.
pub fn parse_size(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, mult) = match s.char_indices().last()? {
        (i, 'K' | 'k') => (&s[..i], 1u64 << 10),
        (i, 'M' | 'm') => (&s[..i], 1 << 20),
        (i, 'G' | 'g') => (&s[..i], 1 << 30),
        _ => (s, 1),
    };
    num.trim().parse::<f64>().ok().filter(|x| x.is_finite() && *x >= 0.0).map(|x| (x * mult as f64) as u64)
}

/// `1.5 GiB`, `12.0 MiB`, `500.0 KiB`.
pub fn fmt_size(bytes: u64) -> String {
    let (unit, name) = match bytes {
        b if b >= 1 << 30 => (1u64 << 30, "GiB"),
        b if b >= 1 << 20 => (1 << 20, "MiB"),
        _ => (1 << 10, "KiB"),
    };
    format!("{:.1} {name}", bytes as f64 / unit as f64)
}

/// Refuses, before any of the work, `what` that would need `bytes` of
/// memory when [`available_bytes`] says there is less: the message names
/// both sizes.
pub fn check_fits(what: &str, bytes: u64) -> Result<(), String> {
    match available_bytes() {
        Some(limit) if bytes > limit => Err(format!(
            "{what} would need {} of memory, more than the {} available{}",
            fmt_size(bytes),
            fmt_size(limit),
            if std::env::var_os("NGP_MEMORY_LIMIT").is_some() { " (NGP_MEMORY_LIMIT)" } else { "" }
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_print() {
        assert_eq!(parse_size("123"), Some(123));
        assert_eq!(parse_size("64K"), Some(65536));
        assert_eq!(parse_size(" 1.5G"), Some(3 << 29));
        assert_eq!(parse_size("2m"), Some(2 << 20));
        assert_eq!(parse_size("lots"), None);
        assert_eq!(parse_size("-1"), None);
        assert_eq!(fmt_size(3 << 29), "1.5 GiB");
        assert_eq!(fmt_size(12 << 20), "12.0 MiB");
        assert_eq!(fmt_size(512_000), "500.0 KiB");
        // This machine has some memory, and a terabyte is more than that.
        if std::env::var_os("NGP_MEMORY_LIMIT").is_none() && available_bytes().is_some() {
            let e = check_fits("a test", 1 << 50).unwrap_err();
            assert!(e.contains("a test would need 1048576.0 GiB of memory, more than the"), "{e}");
            assert!(check_fits("a test", 1).is_ok());
        }
    }
}
