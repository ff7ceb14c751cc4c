//! Message age: how long after its frame was captured a message goes out.
//!
//! The capture stamps each frame with the wall clock (`StreamHeader::capture_ns`). Every later
//! stage publishes what it made of a frame under that frame's sensor stamp, so the kit passes
//! the capture time on by itself: each subscriber notes the capture time of the stamps it
//! takes in ([`note_input`]), and a publisher whose message has none yet takes the one noted
//! for its stamp ([`capture_time_of`]), or now if the process is where the frame begins (a
//! capture source, a replay). No service has to carry it by hand.

use std::collections::VecDeque;
use std::sync::Mutex;

/// Frames a process may hold in flight between taking one in and publishing for it: the
/// matcher waits for up to 128 (its pairing of tracks and maps by stamp).
const REMEMBERED_FRAMES: usize = 256;

/// Capture times of the frames this process took in, by sensor stamp, newest last.
static INPUTS: Mutex<VecDeque<(u64, u64)>> = Mutex::new(VecDeque::new());

/// A subscriber took a message of frame `stamp_ns`, captured at `capture_ns`.
pub(crate) fn note_input(stamp_ns: u64, capture_ns: u64) {
    if capture_ns == 0 {
        return;
    }
    let mut inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
    // Several topics of one frame (tracks, detections, maps) arrive one after another.
    if inputs.iter().rev().take(8).any(|&(s, _)| s == stamp_ns) {
        return;
    }
    if inputs.len() == REMEMBERED_FRAMES {
        inputs.pop_front();
    }
    inputs.push_back((stamp_ns, capture_ns));
}

/// When the frame of `stamp_ns` was captured, if this process took it in.
pub(crate) fn capture_time_of(stamp_ns: u64) -> Option<u64> {
    let inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
    inputs
        .iter()
        .rev()
        .find(|&&(s, _)| s == stamp_ns)
        .map(|&(_, c)| c)
}

/// Ages of the messages published over the last `window_ns`, for percentiles on `health`.
#[derive(Debug, Clone)]
pub struct AgeWindow {
    window_ns: u64,
    /// (published at, age), oldest first.
    samples: VecDeque<(u64, u64)>,
}

impl AgeWindow {
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns,
            samples: VecDeque::new(),
        }
    }

    /// A message published at `now_ns`, `age_ns` after its frame was captured.
    pub fn push(&mut self, now_ns: u64, age_ns: u64) {
        self.forget_before(now_ns);
        self.samples.push_back((now_ns, age_ns));
    }

    fn forget_before(&mut self, now_ns: u64) {
        let oldest = now_ns.saturating_sub(self.window_ns);
        while self.samples.front().is_some_and(|&(t, _)| t < oldest) {
            self.samples.pop_front();
        }
    }

    /// The `q`-quantiles (0 ≤ q ≤ 1, nearest rank) of the ages within the window that ends
    /// at `now_ns`; `None` when nothing was published in it.
    pub fn quantiles<const N: usize>(&self, now_ns: u64, q: [f64; N]) -> Option<[u64; N]> {
        let oldest = now_ns.saturating_sub(self.window_ns);
        let mut ages: Vec<u64> = self
            .samples
            .iter()
            .filter(|&&(t, _)| t >= oldest)
            .map(|&(_, a)| a)
            .collect();
        if ages.is_empty() {
            return None;
        }
        ages.sort_unstable();
        Some(q.map(|q| ages[nearest_rank(q, ages.len())]))
    }
}

/// Index of the nearest-rank `q`-quantile of `n` sorted values.
pub fn nearest_rank(q: f64, n: usize) -> usize {
    let rank = (q.clamp(0.0, 1.0) * n as f64).ceil() as usize;
    rank.clamp(1, n) - 1
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn quantiles_of_one_to_hundred_milliseconds() {
        let mut w = AgeWindow::new(1000 * MS);
        for i in 1..=100 {
            w.push(10_000 * MS + i * MS, i * MS);
        }
        let [p50, p99, max] = w.quantiles(10_100 * MS, [0.5, 0.99, 1.0]).unwrap();
        assert_eq!((p50, p99, max), (50 * MS, 99 * MS, 100 * MS));
    }

    #[test]
    fn the_window_forgets_what_is_older_than_a_second() {
        let mut w = AgeWindow::new(1000 * MS);
        w.push(0, 500 * MS);
        w.push(1500 * MS, 2 * MS);
        assert_eq!(w.quantiles(1500 * MS, [1.0]), Some([2 * MS]));
        assert_eq!(w.quantiles(3000 * MS, [0.5]), None);
    }

    #[test]
    fn nearest_rank_stays_in_bounds() {
        assert_eq!(nearest_rank(0.0, 5), 0);
        assert_eq!(nearest_rank(0.5, 5), 2);
        assert_eq!(nearest_rank(1.0, 5), 4);
        assert_eq!(nearest_rank(0.99, 1), 0);
    }

    #[test]
    fn a_frame_keeps_its_capture_time_through_the_process() {
        // Stamps far from any other test's (the table is process-wide).
        let base = 9_000_000_000_000;
        note_input(base, 77);
        note_input(base, 99); // another topic of the same frame: the first time stands
        note_input(base + 1, 0); // unknown: not noted
        assert_eq!(capture_time_of(base), Some(77));
        assert_eq!(capture_time_of(base + 1), None);
        for i in 0..REMEMBERED_FRAMES as u64 {
            note_input(base + 10 + i, 1 + i);
        }
        assert_eq!(
            capture_time_of(base),
            None,
            "forgotten after 256 newer frames"
        );
        assert_eq!(capture_time_of(base + 10 + 255), Some(256));
    }
}
