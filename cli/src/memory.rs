//! The memory a command may use (`--memory-limit`), whether a clip's frames fit in it, and
//! what the process used.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// An encode holds about this many times the frames' size (the clip, the fit's compressed
/// data and iterates, the quantiser's and measuring decoder's weights: 2.7-2.9x measured at
/// 677k and 2.7M vertices, less for long clips). Frames that large are mapped when this much
/// would not fit.
pub const ENCODE_FACTOR: u64 = 3;

/// `--memory-limit`: a size, `auto` (the machine's) or `none`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// The memory available now: `MemAvailable`, or the process's control group limit when
    /// lower (Linux); no limit where the system does not say.
    Auto,
    /// Never map the frames.
    Off,
    /// This many bytes.
    Bytes(u64),
}

/// Parses `auto`, `none`/`off`, or a size in bytes with an optional binary suffix (`K`, `M`,
/// `G`, `T`, with or without `iB`/`B`: `512M`, `1.5GiB`, `8g`).
pub fn parse(s: &str) -> Result<Limit, String> {
    let t = s.trim().to_ascii_lowercase();
    match t.as_str() {
        "auto" => return Ok(Limit::Auto),
        "none" | "off" => return Ok(Limit::Off),
        _ => {}
    }
    let digits = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, suffix) = t.split_at(digits);
    let scale: u64 = match suffix.trim() {
        "" | "b" => 1,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        "t" | "tb" | "tib" => 1 << 40,
        other => {
            return Err(format!(
                "unknown size unit {other:?} in {s:?}: give e.g. 512M, 8G, auto or none"
            ));
        }
    };
    let value: f64 = number
        .parse()
        .map_err(|_| format!("{s:?} is not a size: give e.g. 512M, 8G, auto or none"))?;
    let bytes = value * scale as f64;
    if !(bytes.is_finite() && bytes >= 0.0 && bytes < u64::MAX as f64) {
        return Err(format!("{s:?} is not a size this machine can have"));
    }
    Ok(Limit::Bytes(bytes as u64))
}

/// The limit in bytes and where it came from, for messages; `None`: no limit.
pub fn resolve(limit: Limit) -> Option<(u64, &'static str)> {
    match limit {
        Limit::Off => None,
        Limit::Bytes(b) => Some((b, "--memory-limit")),
        Limit::Auto => {
            let available = available_memory().map(|b| (b, "the memory available"));
            let group = control_group_limit().map(|b| (b, "the control group's limit"));
            match (available, group) {
                (Some(a), Some(g)) => Some(if g.0 < a.0 { g } else { a }),
                (a, g) => a.or(g),
            }
        }
    }
}

/// `MemAvailable` of /proc/meminfo, in bytes.
fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The memory limit of the process's control group (v2 `memory.max`, v1
/// `memory.limit_in_bytes`), when one is set.
fn control_group_limit() -> Option<u64> {
    let groups = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let mut limits = Vec::new();
    for line in groups.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        let path = path.trim_start_matches('/');
        let file = if controllers.is_empty() {
            Path::new("/sys/fs/cgroup").join(path).join("memory.max")
        } else if controllers.split(',').any(|c| c == "memory") {
            Path::new("/sys/fs/cgroup/memory")
                .join(path)
                .join("memory.limit_in_bytes")
        } else {
            continue;
        };
        if let Ok(text) = std::fs::read_to_string(file)
            && let Ok(bytes) = text.trim().parse::<u64>()
            // v1 says "no limit" with a huge number.
            && bytes < 1 << 60
        {
            limits.push(bytes);
        }
    }
    limits.into_iter().min()
}

/// True when `path` lies on a file system kept in memory (tmpfs, ramfs), by the longest
/// mount point of `mounts` (the text of /proc/self/mounts) that holds it.
pub fn in_memory_file_system(path: &Path, mounts: &str) -> bool {
    mounts
        .lines()
        .filter_map(|line| {
            let mut fields = line.split_whitespace();
            let (_, point, kind) = (fields.next()?, fields.next()?, fields.next()?);
            // Spaces in mount points are written as \040.
            let point = point.replace("\\040", " ");
            path.starts_with(&point)
                .then_some((point.len(), kind == "tmpfs" || kind == "ramfs"))
        })
        .max_by_key(|&(len, _)| len)
        .is_some_and(|(_, memory)| memory)
}

/// [`in_memory_file_system`] for this machine's mounts (false where the system does not say).
pub fn is_in_memory(path: &Path) -> bool {
    let path = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    std::fs::read_to_string("/proc/self/mounts").is_ok_and(|m| in_memory_file_system(&path, &m))
}

/// The process's resident memory now, split as (anonymous, file-backed) bytes (Linux:
/// `RssAnon`, `RssFile` of /proc/self/status).
fn resident() -> Option<(u64, u64)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = status.lines().find(|l| l.starts_with(name))?;
        Some(line.split_whitespace().nth(1)?.parse::<u64>().ok()? * 1024)
    };
    Some((field("RssAnon:")?, field("RssFile:")?))
}

/// Samples the process's anonymous resident memory every 100 ms and keeps its peak: with the
/// frames mapped, the kernel's peak (`VmHWM`) also counts the file's pages it kept, which it
/// may drop when memory runs short, so this is the memory the command needed.
pub struct AnonymousPeak {
    peak: Arc<AtomicU64>,
}

impl AnonymousPeak {
    /// Starts sampling (a thread that ends with the process).
    pub fn start() -> AnonymousPeak {
        let peak = Arc::new(AtomicU64::new(0));
        let shared = Arc::clone(&peak);
        std::thread::spawn(move || {
            while let Some((anonymous, _)) = resident() {
                shared.fetch_max(anonymous, Ordering::Relaxed);
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
        });
        AnonymousPeak { peak }
    }

    /// The peak so far in MiB (with the memory now), `None` where the system does not say.
    pub fn mib(&self) -> Option<u64> {
        let now = resident().map_or(0, |r| r.0);
        let peak = self.peak.fetch_max(now, Ordering::Relaxed).max(now);
        (peak > 0).then(|| peak.div_ceil(1 << 20))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_units() {
        assert_eq!(parse("512M"), Ok(Limit::Bytes(512 << 20)));
        assert_eq!(parse("1.5GiB"), Ok(Limit::Bytes(3 << 29)));
        assert_eq!(parse("8g"), Ok(Limit::Bytes(8 << 30)));
        assert_eq!(parse("100"), Ok(Limit::Bytes(100)));
        assert_eq!(parse("auto"), Ok(Limit::Auto));
        assert_eq!(parse("None"), Ok(Limit::Off));
        assert!(parse("12 parsecs").unwrap_err().contains("unit"));
        assert!(parse("lots").is_err());
        assert!(parse("-1G").is_err());
    }

    #[test]
    fn temporary_folders_in_memory_are_found_by_their_mount() {
        let mounts = "/dev/vda / ext4 rw 0 0\n\
                      tmpfs /tmp tmpfs rw 0 0\n\
                      /dev/vdb /tmp/disk ext4 rw 0 0\n\
                      tmpfs /run/my\\040space tmpfs rw 0 0\n";
        assert!(in_memory_file_system(Path::new("/tmp"), mounts));
        assert!(in_memory_file_system(Path::new("/tmp/x"), mounts));
        assert!(!in_memory_file_system(Path::new("/tmp/disk/x"), mounts));
        assert!(!in_memory_file_system(Path::new("/tmpfoo"), mounts));
        assert!(!in_memory_file_system(Path::new("/work"), mounts));
        assert!(in_memory_file_system(Path::new("/run/my space/s"), mounts));
    }
}
