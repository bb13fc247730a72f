//! Running COLMAP's command-line stages: its output goes to a log file,
//! and the lines that count work (`Processed file [i/N]`, `Matching block
//! [a/A, b/B]`, `Matching image [i/N]`, `Registering image #id (n)`) become
//! progress events; a stop request kills the stage.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use super::{CaptureError, Event, Stage};

/// The install hint shown when COLMAP is missing.
pub const INSTALL_HINT: &str = "install it (Debian/Ubuntu: `apt-get install colmap`; macOS: `brew install colmap`) or give its path with --colmap BIN";

/// A COLMAP binary that answered.
pub struct Colmap {
    /// The binary.
    pub bin: PathBuf,
    /// Whether it was built with CUDA (its SIFT can use the GPU).
    pub cuda: bool,
}

impl Colmap {
    /// Finds `bin` (or `colmap` on PATH) and asks it for its build.
    pub fn find(bin: Option<&Path>) -> Result<Self, CaptureError> {
        let bin = bin.map_or_else(|| PathBuf::from("colmap"), Path::to_path_buf);
        let out = Command::new(&bin).arg("help").env("QT_QPA_PLATFORM", "offscreen").output();
        let missing = |why: String| CaptureError::ColmapMissing { bin: bin.clone(), why };
        let out = out.map_err(|e| missing(e.to_string()))?;
        let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        if !text.contains("COLMAP") {
            return Err(missing("it does not answer `help` as COLMAP does".into()));
        }
        let cuda = text.contains("with CUDA") && !text.contains("without CUDA");
        Ok(Self { bin, cuda })
    }

    /// Runs `colmap ARGS` as `stage` of `total` work items, appending its
    /// output to `log`; `stop` kills it.
    pub fn run(
        &self,
        stage: Stage,
        args: &[String],
        log: &Path,
        total: u64,
        stop: Option<&AtomicBool>,
        on: &mut dyn FnMut(Event),
    ) -> Result<(), CaptureError> {
        let io = |e: std::io::Error| CaptureError::Io { path: log.to_path_buf(), reason: e.to_string() };
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(log).map_err(io)?;
        writeln!(file, "\n=== {} {}", self.bin.display(), args.join(" ")).map_err(io)?;
        let mut child = Command::new(&self.bin)
            .args(args)
            .env("QT_QPA_PLATFORM", "offscreen")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(file.try_clone().map_err(io)?))
            .spawn()
            .map_err(|e| CaptureError::ColmapMissing { bin: self.bin.clone(), why: e.to_string() })?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, rx) = mpsc::channel();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        on(Event::Progress { stage, done: 0, total });
        loop {
            if stop.is_some_and(|s| s.load(Ordering::SeqCst)) {
                let _ = child.kill();
                let _ = child.wait();
                return Err(CaptureError::Interrupted);
            }
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(line) => {
                    writeln!(file, "{line}").map_err(io)?;
                    if let Some(done) = progress(stage, &line) {
                        on(Event::Progress { stage, done: done.min(total), total });
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        let _ = reader.join();
        let status = child.wait().map_err(io)?;
        if !status.success() {
            return Err(CaptureError::Colmap { stage, status: status.to_string(), tail: tail(log, 6) });
        }
        Ok(())
    }
}

/// The work done so far that `line` reports for `stage`, if it reports any.
pub fn progress(stage: Stage, line: &str) -> Option<u64> {
    let inside = |open: char, close: char| -> Option<&str> {
        let a = line.find(open)? + 1;
        Some(&line[a..a + line[a..].find(close)?])
    };
    let first_of = |s: &str| s.split('/').next()?.trim().parse::<u64>().ok();
    match stage {
        Stage::Features if line.starts_with("Processed file [") => first_of(inside('[', ']')?),
        Stage::Matching if line.starts_with("Matching block [") => {
            // "Matching block [a/A, b/B]": block (a, b) of A x B.
            let s = inside('[', ']')?;
            let (i, j) = s.split_once(',')?;
            let (a, j_total) = (first_of(i)?, j.split('/').nth(1)?.trim().parse::<u64>().ok()?);
            Some((a - 1) * j_total + first_of(j)?)
        }
        Stage::Matching if line.starts_with("Matching image [") => first_of(inside('[', ']')?),
        Stage::Mapping if line.starts_with("Registering image #") => inside('(', ')')?.trim().parse().ok(),
        Stage::Mapping if line.starts_with("Initializing with image pair") => Some(2),
        _ => None,
    }
}

/// The last `n` non-empty lines of `log`, joined.
pub fn tail(log: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colmap_progress_lines_are_read() {
        assert_eq!(progress(Stage::Features, "Processed file [12/50]"), Some(12));
        assert_eq!(progress(Stage::Matching, "Matching block [2/5, 3/5] in 1.2s"), Some(8));
        assert_eq!(progress(Stage::Matching, "Matching image [7/40] in 0.3s"), Some(7));
        assert_eq!(progress(Stage::Mapping, "Registering image #17 (9)"), Some(9));
        assert_eq!(progress(Stage::Mapping, "Processed file [12/50]"), None);
        assert_eq!(progress(Stage::Features, "  Features:        1692"), None);
    }

    #[test]
    fn a_missing_colmap_is_one_clear_error() {
        let e = Colmap::find(Some(Path::new("/nonexistent/colmap"))).err().unwrap();
        let m = e.to_string();
        assert!(m.contains("/nonexistent/colmap") && m.contains("apt-get install colmap"), "{m}");
    }
}
