//! What the launcher shows while it works: one progress bar on a terminal, plain lines in a
//! log file (a run's iterations, a sweep's finished runs with the time left).

use std::io::IsTerminal;

use learner::metrics::ProgressLine;

/// A sweep's progress: one bar on a terminal; otherwise (a log file, CI) one line per
/// finished run with the time left, so a long sweep is never silent. The time left comes
/// from the iterations done so far across all jobs, not from whole runs, which finish in
/// bursts when several run at once.
pub struct SweepLog {
    started: std::time::Instant,
    bar: std::sync::OnceLock<indicatif::ProgressBar>,
    runs: std::sync::atomic::AtomicUsize,
    iterations: std::sync::atomic::AtomicU64,
    done: std::sync::atomic::AtomicUsize,
    iterations_done: std::sync::atomic::AtomicU64,
}

impl SweepLog {
    pub fn new(started: std::time::Instant) -> Self {
        Self {
            started,
            bar: std::sync::OnceLock::new(),
            runs: 0.into(),
            iterations: 0.into(),
            done: 0.into(),
            iterations_done: 0.into(),
        }
    }

    pub fn finish(&self) {
        if let Some(b) = self.bar.get() {
            b.abandon();
        }
    }
}

impl crate::sweep::SweepProgress for SweepLog {
    fn start(&self, runs: usize, iterations: u64) {
        self.runs.store(runs, std::sync::atomic::Ordering::Relaxed);
        self.iterations
            .store(iterations, std::sync::atomic::Ordering::Relaxed);
        if std::io::stdout().is_terminal() {
            let b = indicatif::ProgressBar::new(iterations);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} iterations of the sweep  [{elapsed_precise} < {eta}]",
                )
                .expect("a valid template"),
            );
            let _ = self.bar.set(b);
        }
    }

    fn iteration(&self) {
        self.iterations_done
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if let Some(b) = self.bar.get() {
            b.inc(1);
        }
    }

    fn resumed(&self, iterations: u64) {
        // Done before this sweep started: neither work left nor this sweep's pace.
        let _ = self.iterations.fetch_update(
            std::sync::atomic::Ordering::Relaxed,
            std::sync::atomic::Ordering::Relaxed,
            |total| Some(total.saturating_sub(iterations)),
        );
        if let Some(b) = self.bar.get() {
            b.dec_length(iterations);
        }
    }

    fn run_done(&self, name: &str, seconds: f64) {
        if self.bar.get().is_some() {
            return;
        }
        let done = self.done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        let runs = self.runs.load(std::sync::atomic::Ordering::Relaxed);
        let total = self.iterations.load(std::sync::atomic::Ordering::Relaxed);
        let so_far = self
            .iterations_done
            .load(std::sync::atomic::Ordering::Relaxed)
            .max(1);
        let left = self.started.elapsed().as_secs_f64() / so_far as f64
            * total.saturating_sub(so_far) as f64;
        protocol::say!(
            "run {done} of {runs} done: {name} in {}; about {} left",
            duration(seconds),
            duration(left)
        );
    }
}

/// `42 s`, `9.4 min` or `2.3 h`.
pub fn duration(seconds: f64) -> String {
    if seconds < 90.0 {
        format!("{seconds:.0} s")
    } else if seconds < 5400.0 {
        format!("{:.1} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// The progress bar on a terminal, one plain line per iteration otherwise (logs, pipes).
pub struct Reporter {
    iterations: u64,
    done: u64,
    terminal: bool,
    /// Made at the first iteration, so that what comes before it (the learner's greeting,
    /// a resume) is not drawn over.
    bar: std::cell::OnceCell<indicatif::ProgressBar>,
}

impl Reporter {
    pub fn new(iterations: u64, done: u64) -> Self {
        Self {
            iterations,
            done,
            terminal: std::io::stdout().is_terminal(),
            bar: std::cell::OnceCell::new(),
        }
    }

    fn bar(&self) -> &indicatif::ProgressBar {
        self.bar.get_or_init(|| {
            let bar = indicatif::ProgressBar::new(self.iterations);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} iterations  {msg}  [{elapsed_precise} < {eta}]",
                )
                .expect("a valid template"),
            );
            bar.set_position(self.done);
            bar
        })
    }

    pub fn report(&self, p: &ProgressLine) {
        if !self.terminal {
            protocol::say!("{}", p.text());
            return;
        }
        let bar = self.bar();
        bar.set_message(format!(
            "steps {}  return {:.3}  disc {:.3}  entropy {:.3}  {:.0} steps/s",
            p.env_steps, p.return_mean, p.disc_return_mean, p.entropy, p.steps_per_s
        ));
        bar.set_position(p.iteration + 1);
    }

    /// A line above the bar (a bar drawn over by plain output leaves stale copies behind);
    /// without a bar, on stdout or (a notice) stderr.
    pub fn line(&self, line: &str, notice: bool) {
        match self.bar.get() {
            Some(bar) => bar.println(line),
            None if notice => protocol::tell!("{line}"),
            None => protocol::say!("{line}"),
        }
    }

    /// Leaves the bar's last state on screen, once.
    pub fn finish(&self) {
        if let Some(bar) = self.bar.get() {
            bar.abandon();
        }
    }
}
