//! When the group-commit writer closes a batch: the commit window, and the gathering of
//! writes while it is open.

use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;

/// When the writer closes a batch and commits it. Every commit costs an fsync and the
/// kernel's work behind it, whatever the batch's size, and beside decision load that work
/// takes the decisions' cores: a stream of writes that each paid for a commit of their own
/// would cost the most. So a batch stays open while writes keep coming, and closes at the
/// first of: it holds `enough` writes; no write arrived for `quiet`; `longest` has passed
/// since the previous commit started. Short of `enough`, it never closes sooner than
/// `spacing` after that start.
///
/// A busy writer, whose commits take longer than `longest`, never waits, and neither does a
/// write after a quiet spell. Clients that wait for their answer before they write again (a
/// closed loop) are told apart from a stream by what happens while their batch commits: no
/// one else writes. When all of them are back the batch closes (at the spacing), and
/// `enough` of them at once. PostgreSQL's `commit_delay` with `commit_siblings` is the same
/// idea.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommitWindow {
    /// The least time from one commit's start to the next one's.
    pub spacing: Duration,
    /// A batch this large closes at once.
    pub enough: usize,
    /// A gap between arrivals this long closes the batch.
    pub quiet: Duration,
    /// The most time from one commit's start to the next one's, unless the commit itself
    /// took longer.
    pub longest: Duration,
}

impl CommitWindow {
    /// Chosen with `benches/load/perf.sh mixed` (decisions beside a steady feedback stream)
    /// and closed loops of 1 to 64 clients: shorter spacing costs decisions their cores,
    /// longer costs feedback latency.
    const SPACING: Duration = Duration::from_millis(2);
    const ENOUGH: usize = 16;
    /// tokio's timers tick in whole milliseconds, so this is 1–2 ms in practice.
    const QUIET: Duration = Duration::from_millis(1);

    /// The window whose batches wait at most `longest` after the previous commit's start;
    /// zero commits as soon as the writer is free.
    pub fn new(longest: Duration) -> Self {
        Self {
            spacing: Self::SPACING.min(longest),
            enough: Self::ENOUGH,
            quiet: Self::QUIET.min(longest),
            longest,
        }
    }

    /// When a batch of `len` writes closes, the latest having arrived at `last_arrival`;
    /// `None` when it closes now.
    pub fn closes_at(&self, len: usize, since: Since, last_arrival: Instant) -> Option<Instant> {
        if len >= self.enough {
            return None;
        }
        let earliest = since.last_commit_start + self.spacing;
        if since.closed_loop.is_some_and(|writers| len >= writers) {
            return Some(earliest);
        }
        let latest = (since.last_commit_start + self.longest).max(earliest);
        Some((last_arrival + self.quiet).clamp(earliest, latest))
    }
}

/// What the writer knows of the commit before the batch it gathers.
#[derive(Debug, Clone, Copy)]
pub struct Since {
    /// When it started.
    pub last_commit_start: Instant,
    /// How many writes it answered, when no other write arrived while it ran.
    pub closed_loop: Option<usize>,
}

/// Adds the items that arrive before the batch closes to `batch`, up to `max_batch`.
pub async fn gather<T>(
    rx: &mut mpsc::Receiver<T>,
    batch: &mut Vec<T>,
    max_batch: usize,
    window: &CommitWindow,
    since: Since,
) {
    let mut last_arrival = Instant::now();
    while batch.len() < max_batch {
        let Some(close) = window.closes_at(batch.len(), since, last_arrival) else {
            return;
        };
        if Instant::now() >= close {
            return;
        }
        let room = max_batch - batch.len();
        match tokio::time::timeout_at(close, rx.recv_many(batch, room)).await {
            Ok(0) | Err(_) => return,
            Ok(_) => last_arrival = Instant::now(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn after(start: Instant) -> Since {
        Since {
            last_commit_start: start,
            closed_loop: None,
        }
    }

    #[test]
    fn a_batch_closes_when_enough_quiet_or_the_longest_wait_is_reached() {
        let w = CommitWindow::new(ms(10));
        let start = Instant::now();
        let since = after(start);
        // Enough writes: at once.
        assert_eq!(w.closes_at(w.enough, since, start + ms(1)), None);
        // Writes that keep arriving keep it open one quiet gap past the latest…
        assert_eq!(
            w.closes_at(3, since, start + ms(4)),
            Some(start + ms(4) + w.quiet)
        );
        // …but not sooner than the spacing after the previous commit's start…
        assert_eq!(w.closes_at(1, since, start), Some(start + w.spacing));
        // …nor later than the longest wait.
        assert_eq!(
            w.closes_at(3, since, start + ms(9) + ms(1) / 2),
            Some(start + ms(10))
        );
        // A write after a quiet spell: the close is already past.
        let close = w.closes_at(1, since, start + ms(1000));
        assert!(close.is_some_and(|c| c < start + ms(1000)));
    }

    #[test]
    fn a_closed_loop_closes_at_the_spacing_once_all_its_writers_are_back() {
        let w = CommitWindow::new(ms(10));
        let start = Instant::now();
        let since = Since {
            last_commit_start: start,
            closed_loop: Some(3),
        };
        assert_eq!(w.closes_at(3, since, start), Some(start + w.spacing));
        // One is still missing: the quiet gap applies.
        assert_eq!(
            w.closes_at(2, since, start + ms(3)),
            Some(start + ms(3) + w.quiet)
        );
    }

    #[test]
    fn no_wait_commits_as_soon_as_the_writer_is_free() {
        let w = CommitWindow::new(Duration::ZERO);
        let start = Instant::now();
        assert_eq!(w.closes_at(1, after(start), start), Some(start));
        assert_eq!(w.spacing, Duration::ZERO);
        assert_eq!(w.quiet, Duration::ZERO);
    }

    /// Gathers after a first write (already received), the previous commit having just
    /// started and having had company.
    async fn gathered(rx: &mut mpsc::Receiver<()>, window: CommitWindow) -> (usize, Duration) {
        let started = Instant::now();
        let mut batch = vec![()];
        gather(rx, &mut batch, 512, &window, after(started)).await;
        (batch.len(), started.elapsed())
    }

    /// Gathers as [`gathered`] does while a write arrives every `every`. Paused time moves in
    /// tokio's whole-millisecond ticks, so the tests keep every gap at one or more of them.
    async fn gathered_from_stream(every: Duration, window: CommitWindow) -> (usize, Duration) {
        let (tx, mut rx) = mpsc::channel(64);
        let writes = tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                if tx.send(()).await.is_err() {
                    return;
                }
            }
        });
        let gathered = gathered(&mut rx, window).await;
        writes.abort();
        gathered
    }

    #[tokio::test(start_paused = true)]
    async fn a_steady_stream_shares_a_commit_until_enough_writes_are_in() {
        let window = CommitWindow {
            quiet: ms(3),
            longest: ms(40),
            ..CommitWindow::new(ms(10))
        };
        let (len, waited) = gathered_from_stream(ms(1), window).await;
        assert_eq!(len, window.enough);
        assert!(waited < ms(20), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_few_clients_in_a_closed_loop_wait_one_quiet_gap_only() {
        let (tx, mut rx) = mpsc::channel(64);
        for _ in 0..3 {
            tx.send(()).await.ok();
        }
        let window = CommitWindow::new(ms(10));
        let (len, waited) = gathered(&mut rx, window).await;
        assert_eq!(len, 4);
        // The spacing (2 ms) is the longer of it and one quiet gap after the last arrival.
        assert!(waited >= window.spacing && waited < ms(4), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_slow_stream_commits_at_the_longest_wait() {
        let window = CommitWindow {
            quiet: ms(3),
            ..CommitWindow::new(ms(10))
        };
        // Never quiet for a gap, never enough before the longest wait.
        let (len, waited) = gathered_from_stream(ms(2), window).await;
        assert!(len > 3 && len < window.enough, "{len}");
        assert!(waited >= ms(10) && waited < ms(12), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn writes_after_a_quiet_gap_are_left_for_the_next_batch() {
        let window = CommitWindow::new(ms(10));
        // Only the first write is in when the batch closes (the spacing after its start).
        let (len, waited) = gathered_from_stream(ms(5), window).await;
        assert_eq!(len, 1);
        assert!(waited >= window.spacing && waited < ms(5), "{waited:?}");
    }
}
