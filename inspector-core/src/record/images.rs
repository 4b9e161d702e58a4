//! Source-state images, rendered and PNG-encoded off the training thread.
//!
//! The env renderers reproduce Gymnasium's anti-aliased frames (Pendulum 500×500), which takes
//! milliseconds a frame (measured: docs/recordings.md, "Cost"), and an initialisation changes
//! every prototype's source at once. A worker thread at the lowest scheduling priority (Linux
//! `SCHED_IDLE`) renders them from a queue, so it runs when a core is idle and yields at once to
//! training (and to its OpenMP workers); the [`super::FanOut`] hands finished images to the
//! sinks and waits for the rest when it finishes.

use super::SourceImage;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::thread::JoinHandle;

/// Renders an observation to PNG bytes (`None`: no image for this state).
pub type Render = Box<dyn FnMut(&[f32]) -> Option<Vec<u8>> + Send>;

struct Job {
    step: u64,
    index: usize,
    source_step: u64,
    state: Vec<f32>,
}

pub struct ImageWorker {
    /// `None` once finishing.
    jobs: Option<Sender<Job>>,
    done: Receiver<(u64, SourceImage)>,
    handle: Option<JoinHandle<()>>,
}

impl ImageWorker {
    pub fn spawn(mut render: Render) -> std::io::Result<Self> {
        let (jobs, queue) = channel::<Job>();
        let (finished, done) = channel();
        let handle = std::thread::Builder::new().name("record-images".into()).spawn(move || {
            lowest_priority();
            for job in queue {
                if let Some(png) = render(&job.state) {
                    let image = SourceImage { index: job.index, source_step: job.source_step, png };
                    if finished.send((job.step, image)).is_err() {
                        break;
                    }
                }
            }
        })?;
        Ok(Self { jobs: Some(jobs), done, handle: Some(handle) })
    }

    /// Queues an image of prototype `index`'s new source `state`, recorded at `step`.
    pub fn request(&self, step: u64, index: usize, source_step: u64, state: &[f32]) {
        if let Some(jobs) = &self.jobs {
            // A worker that died (a panic in the renderer) just records no more images.
            let _ = jobs.send(Job { step, index, source_step, state: state.to_vec() });
        }
    }

    /// Images finished so far, as (step, image); never blocks.
    pub fn ready(&self) -> Vec<(u64, SourceImage)> {
        self.done.try_iter().collect()
    }

    /// Waits for the queued images and returns those not yet taken.
    pub fn finish(&mut self) -> Vec<(u64, SourceImage)> {
        drop(self.jobs.take());
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
        self.ready()
    }
}

/// Runs the calling thread only when a CPU would otherwise idle.
fn lowest_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a valid parameter; a
    // failure leaves the normal priority.
    unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, libc::SCHED_IDLE, &param);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_every_request_and_finish_waits_for_them() {
        let render: Render = Box::new(|s: &[f32]| (s[0] >= 0.0).then(|| vec![s[0] as u8; 3]));
        let mut w = ImageWorker::spawn(render).unwrap();
        for k in 0..20 {
            w.request(k, k as usize % 3, 100 + k, &[k as f32]);
        }
        w.request(99, 0, 0, &[-1.0]); // no image for this state
        let mut got = w.finish();
        got.sort_by_key(|(step, _)| *step);
        assert_eq!(got.len(), 20);
        for (k, (step, img)) in got.iter().enumerate() {
            assert_eq!((*step, img.index, img.source_step), (k as u64, k % 3, 100 + k as u64));
            assert_eq!(img.png, vec![k as u8; 3]);
        }
        // Requests after finishing are ignored.
        w.request(1, 0, 0, &[1.0]);
        assert!(w.finish().is_empty());
    }
}
