//! [`FanOut`]: several sinks behind one [`Recorder`]. A sink that fails (an error or a panic)
//! is dropped with one warning on stderr; the others and training go on. It also owns the
//! [`ImageWorker`] that renders source-state images off the training thread.

use super::images::{ImageWorker, Render};
use super::{
    AgentEvent, EpisodeRecord, Evaluation, PrototypeSnapshot, RecordError, Recorder, SourceImage,
    UpdateRecord,
};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

pub struct FanOut {
    sinks: Vec<Box<dyn Recorder>>,
    /// Sinks stopped after a failure: (name, why).
    failed: Vec<(String, String)>,
    flush_interval: Duration,
    next_flush: Instant,
    finished: bool,
    images: Option<ImageWorker>,
}

impl FanOut {
    pub fn new(sinks: Vec<Box<dyn Recorder>>, flush_interval: Duration) -> Self {
        Self {
            sinks,
            failed: Vec::new(),
            flush_interval,
            next_flush: Instant::now() + flush_interval,
            finished: false,
            images: None,
        }
    }

    /// Renders the states given to [`Self::source_state`] with `render` on a worker thread.
    pub fn render_sources_with(&mut self, render: Render) {
        if self.sinks.is_empty() {
            return;
        }
        match ImageWorker::spawn(render) {
            Ok(worker) => self.images = Some(worker),
            Err(e) => eprintln!("warning: recording no source-state images: {e}"),
        }
    }

    /// Records an image of prototype `index`'s new source `state` (seen at env step
    /// `source_step`) at `step`, once the worker has rendered it.
    pub fn source_state(&mut self, step: u64, index: usize, source_step: u64, state: &[f32]) {
        if let (Some(worker), false) = (&self.images, self.sinks.is_empty()) {
            worker.request(step, index, source_step, state);
        }
    }

    /// Hands rendered images to the sinks; with `wait`, first waits for all queued ones.
    fn take_images(&mut self, wait: bool) {
        let Some(worker) = self.images.as_mut() else { return };
        let ready = if wait { worker.finish() } else { worker.ready() };
        for (step, image) in ready {
            self.each(|s| s.source_image(step, &image));
        }
    }

    /// Whether any sink still records (callers skip building records otherwise).
    pub fn is_active(&self) -> bool {
        !self.sinks.is_empty()
    }

    /// Names of the sinks still recording.
    pub fn names(&self) -> Vec<String> {
        self.sinks.iter().map(|s| s.name()).collect()
    }

    /// Sinks stopped after a failure, with the reason.
    pub fn failed(&self) -> &[(String, String)] {
        &self.failed
    }

    /// Records rendered images and flushes when the flush interval has passed; cheap enough
    /// to call every env step.
    pub fn tick(&mut self) {
        if self.sinks.is_empty() {
            return;
        }
        self.take_images(false);
        if Instant::now() >= self.next_flush {
            self.each(|s| s.flush());
            self.next_flush = Instant::now() + self.flush_interval;
        }
    }

    /// Runs `f` on every sink; a sink whose call fails or panics is warned about once and dropped.
    fn each(&mut self, mut f: impl FnMut(&mut dyn Recorder) -> Result<(), RecordError>) {
        let mut k = 0;
        while k < self.sinks.len() {
            let sink = &mut self.sinks[k];
            let result = match catch_unwind(AssertUnwindSafe(|| f(sink.as_mut()))) {
                Ok(r) => r,
                Err(panic) => Err(RecordError::Panicked(panic_message(&panic))),
            };
            match result {
                Ok(()) => k += 1,
                Err(e) => {
                    let sink = self.sinks.remove(k);
                    let name = sink.name();
                    eprintln!("warning: stopped recording {name}: {e}; training goes on without it");
                    self.failed.push((name, e.to_string()));
                    // Dropping may try to finish the file; it must not take training down.
                    let _ = catch_unwind(AssertUnwindSafe(move || drop(sink)));
                }
            }
        }
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

impl Recorder for FanOut {
    fn name(&self) -> String {
        self.names().join(", ")
    }
    fn episode(&mut self, step: u64, e: &EpisodeRecord) -> Result<(), RecordError> {
        self.each(|s| s.episode(step, e));
        Ok(())
    }
    fn update(&mut self, step: u64, u: &UpdateRecord) -> Result<(), RecordError> {
        self.each(|s| s.update(step, u));
        Ok(())
    }
    fn eval(&mut self, step: u64, e: &Evaluation) -> Result<(), RecordError> {
        self.each(|s| s.eval(step, e));
        Ok(())
    }
    fn prototypes(&mut self, step: u64, p: &PrototypeSnapshot) -> Result<(), RecordError> {
        self.each(|s| s.prototypes(step, p));
        Ok(())
    }
    fn prototype_event(&mut self, step: u64, e: &AgentEvent) -> Result<(), RecordError> {
        self.each(|s| s.prototype_event(step, e));
        Ok(())
    }
    fn source_image(&mut self, step: u64, img: &SourceImage) -> Result<(), RecordError> {
        self.each(|s| s.source_image(step, img));
        Ok(())
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        self.take_images(false);
        self.each(|s| s.flush());
        Ok(())
    }
    /// Waits for the queued images, then finishes every sink (MCAP summary and footer, .rrd
    /// footer).
    fn finish(&mut self) -> Result<(), RecordError> {
        if !self.finished {
            self.finished = true;
            self.take_images(true);
            self.each(|s| s.finish());
        }
        Ok(())
    }
}

impl Drop for FanOut {
    /// Error paths of the trainer return early: the files are still completed.
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::rc::Rc;

    /// Counts calls; fails (or panics) from the `fail_at`-th episode on.
    struct Fake {
        name: &'static str,
        calls: Rc<RefCell<Vec<String>>>,
        fail_at: Option<usize>,
        panic: bool,
        episodes: usize,
    }

    impl Recorder for Fake {
        fn name(&self) -> String {
            self.name.into()
        }
        fn episode(&mut self, step: u64, _e: &EpisodeRecord) -> Result<(), RecordError> {
            self.episodes += 1;
            if self.fail_at.is_some_and(|k| self.episodes >= k) {
                if self.panic {
                    panic!("boom");
                }
                return Err(RecordError::Rerun("disk full".into()));
            }
            self.calls.borrow_mut().push(format!("{} episode {step}", self.name));
            Ok(())
        }
        fn update(&mut self, _: u64, _: &UpdateRecord) -> Result<(), RecordError> {
            Ok(())
        }
        fn eval(&mut self, _: u64, _: &Evaluation) -> Result<(), RecordError> {
            Ok(())
        }
        fn prototypes(&mut self, _: u64, _: &PrototypeSnapshot) -> Result<(), RecordError> {
            Ok(())
        }
        fn prototype_event(&mut self, _: u64, _: &AgentEvent) -> Result<(), RecordError> {
            Ok(())
        }
        fn source_image(&mut self, _: u64, _: &SourceImage) -> Result<(), RecordError> {
            Ok(())
        }
        fn flush(&mut self) -> Result<(), RecordError> {
            Ok(())
        }
        fn finish(&mut self) -> Result<(), RecordError> {
            self.calls.borrow_mut().push(format!("{} finish", self.name));
            Ok(())
        }
    }

    fn fake(
        name: &'static str,
        calls: &Rc<RefCell<Vec<String>>>,
        fail_at: Option<usize>,
        panic: bool,
    ) -> Box<Fake> {
        Box::new(Fake { name, calls: calls.clone(), fail_at, panic, episodes: 0 })
    }

    #[test]
    fn a_failing_sink_is_dropped_once_and_the_others_go_on() {
        let calls = Rc::new(RefCell::new(Vec::new()));
        let sinks: Vec<Box<dyn Recorder>> = vec![
            fake("a", &calls, Some(2), false),
            fake("b", &calls, None, false),
            fake("c", &calls, Some(3), true),
        ];
        let mut f = FanOut::new(sinks, Duration::from_secs(60));
        let e = EpisodeRecord { ret: -1.0, length: 200 };
        for step in 1..=4 {
            f.episode(step, &e).unwrap();
        }
        assert_eq!(f.names(), vec!["b".to_string()]);
        assert_eq!(f.failed().len(), 2);
        assert_eq!(f.failed()[0].0, "a");
        assert!(f.failed()[1].1.contains("panicked"), "{:?}", f.failed());
        f.finish().unwrap();
        f.finish().unwrap();
        drop(f);
        let calls = calls.borrow();
        let count = |s: &str| calls.iter().filter(|c| c.as_str() == s).count();
        assert_eq!(count("a episode 1"), 1);
        assert_eq!(count("b episode 4"), 1);
        assert_eq!(count("c episode 2"), 1);
        assert_eq!(count("c episode 3"), 0);
        // Finished exactly once, only the sink still alive.
        assert_eq!(count("b finish"), 1);
        assert_eq!(count("a finish"), 0);
    }
}
