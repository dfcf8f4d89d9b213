//! The progress bar of a run on a terminal: how far the sources have got through their files,
//! and how many samples they have read. Never drawn into a log file.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// One source's share of its input sent, written by its thread and read by the bar.
#[derive(Debug)]
pub(crate) struct Share(AtomicU64);

impl Default for Share {
    fn default() -> Self {
        Share(AtomicU64::new(f64::NAN.to_bits()))
    }
}

impl Share {
    pub fn set(&self, share: Option<f64>) {
        let value = share.map_or(f64::NAN, |s| s.clamp(0.0, 1.0));
        self.0.store(value.to_bits(), Ordering::Relaxed);
    }

    fn get(&self) -> Option<f64> {
        let value = f64::from_bits(self.0.load(Ordering::Relaxed));
        (!value.is_nan()).then_some(value)
    }
}

/// How far the run is: the least advanced source that knows, or `None` when none does.
fn done(shares: &[Arc<Share>]) -> Option<f64> {
    shares
        .iter()
        .filter_map(|s| s.get())
        .min_by(|a, b| a.total_cmp(b))
}

/// Draws the bar until dropped.
pub(crate) struct Bar {
    task: tokio::task::JoinHandle<()>,
    bar: indicatif::ProgressBar,
}

impl Bar {
    /// Starts drawing on stderr: a bar once a source knows its share, a counter until then;
    /// `samples_read` counts what the sources have sent.
    pub fn start(shares: Vec<Arc<Share>>, samples_read: impl Fn() -> u64 + Send + 'static) -> Bar {
        const STEPS: u64 = 1000;
        let style = |template: &str| {
            indicatif::ProgressStyle::with_template(template).expect("a valid template")
        };
        let (bar_style, counter_style) = (
            style("{bar:30} {percent:>3}% {msg} ({elapsed}, about {eta} left)"),
            style("{spinner} {msg} ({elapsed})"),
        );
        let bar = indicatif::ProgressBar::new(STEPS);
        bar.set_style(counter_style.clone());
        let drawn = bar.clone();
        let task = tokio::spawn(async move {
            // Until a source says how far it is (after its first batch), a counter.
            let mut as_bar = false;
            loop {
                match done(&shares) {
                    Some(share) => {
                        if !as_bar {
                            as_bar = true;
                            drawn.set_style(bar_style.clone());
                        }
                        drawn.set_position((share * STEPS as f64) as u64);
                    }
                    None => drawn.tick(),
                }
                drawn.set_message(format!("{} samples read", samples_read()));
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        Bar { task, bar }
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.task.abort();
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_run_is_as_far_as_its_least_advanced_source() {
        let shares: Vec<Arc<Share>> = (0..3).map(|_| Arc::default()).collect();
        assert_eq!(done(&shares), None);
        shares[0].set(Some(0.5));
        shares[1].set(Some(0.25));
        shares[2].set(None);
        assert_eq!(done(&shares), Some(0.25));
        shares[1].set(Some(7.0));
        assert_eq!(done(&shares), Some(0.5));
    }
}
