//! Progress on stderr for long work (`animate`, `batch`): one line redrawn in place, at most ten times a
//! second, only when stderr is a terminal and `-q` is not given; nothing otherwise, so logs and pipes get
//! only the summary lines.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

pub struct Progress {
    label: String,
    total: usize,
    done: usize,
    start: Instant,
    last: Option<Instant>,
    enabled: bool,
}

impl Progress {
    /// A counter of `total` steps named `label`; drawn only if `show` and stderr is a terminal.
    pub fn new(label: impl Into<String>, total: usize, show: bool) -> Progress {
        Progress {
            label: label.into(),
            total,
            done: 0,
            start: Instant::now(),
            last: None,
            enabled: show && std::io::stderr().is_terminal(),
        }
    }

    /// One more step done.
    pub fn step(&mut self) {
        self.done += 1;
        if !self.enabled {
            return;
        }
        let now = Instant::now();
        if self.done < self.total && self.last.is_some_and(|t| now - t < Duration::from_millis(100)) {
            return;
        }
        self.last = Some(now);
        let elapsed = self.start.elapsed().as_secs_f64();
        let left = if self.done > 0 { elapsed / self.done as f64 * (self.total - self.done) as f64 } else { 0.0 };
        let width = 30;
        let filled = (self.done * width).checked_div(self.total).unwrap_or(width);
        let mut err = std::io::stderr().lock();
        let _ = write!(
            err,
            "\r\x1b[2Knsdp: {} [{}{}] {}/{} {:.1} s, ~{:.0} s left",
            self.label,
            "#".repeat(filled),
            " ".repeat(width - filled),
            self.done,
            self.total,
            elapsed,
            left
        );
        let _ = err.flush();
    }

    /// Clears the line (the caller prints its summary next).
    pub fn finish(&mut self) {
        if self.enabled && self.last.is_some() {
            let _ = write!(std::io::stderr(), "\r\x1b[2K");
        }
        self.enabled = false;
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// A line that shows what is running and for how long (`nsdp: canonicalising … 3.2 s`), redrawn by a
/// thread every 200 ms until dropped; only on a terminal and without `-q`. For single long steps (the
/// backward network on a large mesh) that have no count to show.
pub struct Spinner {
    stop: Option<std::sync::mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Spinner {
    pub fn new(label: impl Into<String>, show: bool) -> Spinner {
        if !(show && std::io::stderr().is_terminal()) {
            return Spinner { stop: None, thread: None };
        }
        let label = label.into();
        let (stop, stopped) = std::sync::mpsc::channel::<()>();
        let thread = std::thread::spawn(move || {
            let start = Instant::now();
            let frames = ['|', '/', '-', '\\'];
            let mut i = 0;
            // Quick steps never draw: the first line appears after half a second.
            let mut wait = Duration::from_millis(500);
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = stopped.recv_timeout(wait) {
                let _ = write!(
                    std::io::stderr(),
                    "\r\x1b[2Knsdp: {label} {} {:.1} s",
                    frames[i % 4],
                    start.elapsed().as_secs_f64()
                );
                i += 1;
                wait = Duration::from_millis(200);
            }
            if i > 0 {
                let _ = write!(std::io::stderr(), "\r\x1b[2K");
            }
        });
        Spinner { stop: Some(stop), thread: Some(thread) }
    }
}

impl Drop for Spinner {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
