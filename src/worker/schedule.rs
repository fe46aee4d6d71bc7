//! The retrain schedule: which users wait for a retrain and when each falls due
//! (`docs/retraining.md`), kept in memory and fed from the feedback log.
//!
//! The durable mark is the stored event itself: a user waits exactly while it has feedback
//! above the seq its latest gate run covered (migration 0004). So the append writes nothing
//! but the event, and the worker folds each event it reads from the log into one entry per
//! user here. After a restart the schedule is rebuilt from the log above the watermark, the
//! seq below which everything has been trained on; an event's receipt time is stored with
//! it, so a rebuilt entry falls due exactly when the lost one would have. What a restart does
//! forget is a failing user's back-off: it is retried once at once, then backs off again.

use std::collections::hash_map::Entry;
use std::collections::{BTreeSet, HashMap};

use super::RetrainTiming;
use crate::domain::ids::UserId;
use crate::store::feedback::{LogRead, RetrainJob, UntrainedEvent};

/// What [`Schedule::claim`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Claim {
    /// A job that is due now; its user is busy until the job is settled.
    Job(RetrainJob),
    /// Nothing due; the next user falls due at this time (ms), if any waits.
    Idle(Option<i64>),
}

/// One waiting user.
#[derive(Debug, Clone)]
struct Waiting {
    incarnation: i64,
    /// Every event of the user at or below this seq has been trained on.
    trained_below: i64,
    /// The newest event's seq.
    last_seq: i64,
    /// When the oldest untrained event arrived, ms (or the last claim, if later).
    first_ms: i64,
    /// When the newest arrived, ms.
    last_ms: i64,
    attempts: i64,
    retry_at_ms: i64,
    /// A job for the user is running; it is out of `by_due` until that job is settled.
    busy: bool,
}

impl Waiting {
    fn new(e: &UntrainedEvent, busy: bool) -> Self {
        Self {
            incarnation: e.incarnation,
            trained_below: e.seq - 1,
            last_seq: e.seq,
            first_ms: e.received_ms,
            last_ms: e.received_ms,
            attempts: 0,
            retry_at_ms: 0,
            busy,
        }
    }

    /// Due a debounce after the last event, but no later than the max delay after the
    /// first; never before a failed attempt's retry time.
    fn due(&self, timing: &RetrainTiming) -> i64 {
        let debounced = self.last_ms.saturating_add(timing.debounce_ms);
        let capped = self.first_ms.saturating_add(timing.max_delay_ms);
        debounced.min(capped).max(self.retry_at_ms)
    }
}

/// The users waiting for a retrain, by due time.
#[derive(Debug)]
pub struct Schedule {
    timing: RetrainTiming,
    waiting: HashMap<UserId, Waiting>,
    /// The waiting users that are not busy, soonest due first (ties by user id).
    by_due: BTreeSet<(i64, UserId)>,
    /// Every event up to this seq has been folded in.
    read_through: i64,
}

impl Schedule {
    /// An empty schedule that reads the log after `watermark`.
    pub fn new(timing: RetrainTiming, watermark: i64) -> Self {
        Self {
            timing,
            waiting: HashMap::new(),
            by_due: BTreeSet::new(),
            read_through: watermark,
        }
    }

    /// Where the next read of the log starts.
    pub fn read_through(&self) -> i64 {
        self.read_through
    }

    /// The seq at or below which every event has been trained on: just below the oldest
    /// untrained event, or all that was read when no one waits.
    pub fn watermark(&self) -> i64 {
        self.waiting
            .values()
            .map(|w| w.trained_below)
            .min()
            .unwrap_or(self.read_through)
    }

    /// Folds in a read of the log. Reads must follow one another: each starts where the
    /// previous one ended.
    pub fn add(&mut self, read: &LogRead) {
        let after = self.read_through;
        for e in read.events.iter().filter(|e| e.seq > after) {
            self.add_event(e);
        }
        self.read_through = self.read_through.max(read.read_through);
    }

    fn add_event(&mut self, e: &UntrainedEvent) {
        let timing = self.timing;
        let w = match self.waiting.entry(e.user_id.clone()) {
            Entry::Occupied(entry) => {
                let w = entry.into_mut();
                if !w.busy {
                    self.by_due.remove(&(w.due(&timing), e.user_id.clone()));
                }
                if w.incarnation == e.incarnation {
                    w.last_seq = w.last_seq.max(e.seq);
                    w.last_ms = w.last_ms.max(e.received_ms);
                } else {
                    // Erased and back: the old life's events are gone. A job for it may still
                    // run, and the user stays busy until it is settled.
                    *w = Waiting::new(e, w.busy);
                }
                w
            }
            Entry::Vacant(entry) => entry.insert(Waiting::new(e, false)),
        };
        if !w.busy {
            self.by_due.insert((w.due(&timing), e.user_id.clone()));
        }
    }

    /// The most overdue user that is not busy, as a job covering its events read so far;
    /// the user is busy until the job is [settled](Schedule::settle).
    pub fn claim(&mut self, now_ms: i64) -> Claim {
        let Some((due, user)) = self.by_due.first().cloned() else {
            return Claim::Idle(None);
        };
        if due > now_ms {
            return Claim::Idle(Some(due));
        }
        self.by_due.remove(&(due, user.clone()));
        let Some(w) = self.waiting.get_mut(&user) else {
            // by_due holds waiting users only, so this cannot be; the next one is claimed.
            return self.claim(now_ms);
        };
        w.busy = true;
        Claim::Job(RetrainJob {
            user_id: user,
            incarnation: w.incarnation,
            covered_seq: w.last_seq,
            claimed_ms: now_ms,
            attempts: w.attempts,
        })
    }

    /// Settles a claimed job: the user waits on only for what the job did not cover.
    pub fn settle(&mut self, job: &RetrainJob, outcome: Settled) {
        let Some(w) = self.waiting.get_mut(&job.user_id) else {
            return;
        };
        w.busy = false;
        // A job of an erased life settles nothing of the new one's.
        if w.incarnation == job.incarnation {
            match outcome {
                Settled::Gone => {
                    self.waiting.remove(&job.user_id);
                    return;
                }
                Settled::Trained if w.last_seq <= job.covered_seq => {
                    self.waiting.remove(&job.user_id);
                    return;
                }
                // Feedback came during the job: it waits on, due from the claim at the
                // earliest (no later event is older than that).
                Settled::Trained => {
                    w.trained_below = job.covered_seq;
                    w.first_ms = w.first_ms.max(job.claimed_ms);
                    w.attempts = 0;
                    w.retry_at_ms = 0;
                }
                Settled::Failed { retry_at_ms } => {
                    w.attempts = job.attempts.saturating_add(1);
                    w.retry_at_ms = retry_at_ms;
                }
                Settled::Elsewhere { retry_at_ms } => w.retry_at_ms = retry_at_ms,
            }
        }
        self.by_due
            .insert((w.due(&self.timing), job.user_id.clone()));
    }
}

/// How a claimed job ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Settled {
    /// Its gate run is recorded: the events it covered are trained on.
    Trained,
    /// The user was erased meanwhile; nothing of the old life is left to train.
    Gone,
    /// It failed; retry at this time, ms.
    Failed {
        /// When.
        retry_at_ms: i64,
    },
    /// Another worker holds the user's lease; look again at this time, ms (by then that
    /// worker's gate run covers the events, or its lease ran out).
    Elsewhere {
        /// When.
        retry_at_ms: i64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMING: RetrainTiming = RetrainTiming {
        debounce_ms: 1_000,
        max_delay_ms: 5_000,
    };

    fn event(seq: i64, user: &str, incarnation: i64, received_ms: i64) -> UntrainedEvent {
        UntrainedEvent {
            seq,
            user_id: UserId::parse(user).unwrap(),
            incarnation,
            received_ms,
        }
    }

    fn read(events: Vec<UntrainedEvent>) -> LogRead {
        let read_through = events.iter().map(|e| e.seq).max().unwrap_or(0);
        LogRead {
            events,
            read_through,
            more: false,
        }
    }

    fn job(claim: Claim) -> RetrainJob {
        match claim {
            Claim::Job(job) => job,
            other => panic!("expected a job, got {other:?}"),
        }
    }

    fn claimed(claim: Claim) -> String {
        match claim {
            Claim::Job(job) => job.user_id.to_string(),
            Claim::Idle(due) => format!("idle {due:?}"),
        }
    }

    /// The two rules of `docs/retraining.md` and the retry time: the earliest due user is
    /// claimed, whichever rule makes it due, and a claimed user is not claimed again until
    /// its job is settled.
    #[test]
    fn the_earliest_due_user_is_claimed_by_either_rule_and_retries_wait() {
        let mut s = Schedule::new(TIMING, 0);
        assert_eq!(s.claim(0), Claim::Idle(None));
        // "steady" has posted since t=0 (due at first + 5 000 = 5 000 even though it keeps
        // posting); "quiet" posted once at t=4 500 (due at 5 500); "late" at t=4 800.
        let mut events: Vec<UntrainedEvent> = (0..=4_900)
            .step_by(700)
            .zip(1..)
            .map(|(t, seq)| event(seq, "steady", 1, t))
            .collect();
        events.push(event(9, "quiet", 2, 4_500));
        events.push(event(10, "late", 3, 4_800));
        s.add(&read(events));
        assert_eq!(claimed(s.claim(4_999)), "idle Some(5000)");
        let steady = job(s.claim(5_000));
        assert_eq!(
            steady,
            RetrainJob {
                user_id: UserId::parse("steady").unwrap(),
                incarnation: 1,
                covered_seq: 8,
                claimed_ms: 5_000,
                attempts: 0,
            }
        );
        // Busy users are skipped: next by the debounce rule.
        let quiet = job(s.claim(5_500));
        assert_eq!(quiet.user_id.as_str(), "quiet");
        assert_eq!(claimed(s.claim(5_500)), "idle Some(5800)");
        // A failed user waits for its retry time, then is due again with one more attempt.
        s.settle(&steady, Settled::Failed { retry_at_ms: 9_000 });
        let late = job(s.claim(5_800));
        assert_eq!(late.user_id.as_str(), "late");
        assert_eq!(claimed(s.claim(6_000)), "idle Some(9000)");
        let again = job(s.claim(9_000));
        assert_eq!((again.user_id.as_str(), again.attempts), ("steady", 1));
        // Trained users leave the schedule.
        for j in [&quiet, &late, &again] {
            s.settle(j, Settled::Trained);
        }
        assert_eq!(s.claim(i64::MAX), Claim::Idle(None));
        assert_eq!(s.watermark(), 10);
    }

    /// Feedback that arrives while a user trains is not covered by the job: the user waits
    /// on for it, due from the claim at the earliest, with attempts reset.
    #[test]
    fn feedback_during_a_job_keeps_the_user_waiting_for_it() {
        let mut s = Schedule::new(TIMING, 0);
        s.add(&read(vec![event(1, "u", 1, 0)]));
        let first = job(s.claim(1_000));
        assert_eq!(first.covered_seq, 1);
        s.add(&read(vec![event(2, "u", 1, 800), event(3, "v", 2, 900)]));
        // u is busy: v is the only one to claim, and not before its own debounce.
        assert_eq!(claimed(s.claim(1_500)), "idle Some(1900)");
        s.settle(&first, Settled::Trained);
        // Due at min(last + debounce, max(first, claim) + max delay) = min(1 800, 6 000).
        assert_eq!(claimed(s.claim(1_799)), "idle Some(1800)");
        let second = job(s.claim(1_800));
        assert_eq!((second.user_id.as_str(), second.covered_seq), ("u", 2));
        // The watermark stays below the oldest untrained event: v's seq 3; u's 2 is claimed.
        assert_eq!(s.watermark(), 1);
        s.settle(&second, Settled::Trained);
        assert_eq!(s.watermark(), 2);
    }

    /// A user erased and back is a new life: a job of the old one settles nothing of it, and
    /// an erased user's entry leaves with its job.
    #[test]
    fn a_job_of_an_erased_life_settles_nothing_of_the_new_one() {
        let mut s = Schedule::new(TIMING, 0);
        s.add(&read(vec![event(1, "u", 1, 0), event(2, "w", 2, 0)]));
        let old = job(s.claim(1_000));
        assert_eq!(old.user_id.as_str(), "u");
        // u is erased and posts again as incarnation 3 while the old job runs: still busy.
        s.add(&read(vec![event(5, "u", 3, 1_100)]));
        let w = job(s.claim(2_000));
        assert_eq!(w.user_id.as_str(), "w");
        assert_eq!(claimed(s.claim(2_000)), "idle None");
        s.settle(&old, Settled::Gone);
        let new = job(s.claim(2_100));
        assert_eq!((new.incarnation, new.covered_seq), (3, 5));
        s.settle(&new, Settled::Trained);
        s.settle(&w, Settled::Gone);
        assert_eq!(s.claim(i64::MAX), Claim::Idle(None));
        assert_eq!(s.watermark(), 5);
    }

    /// Reads follow one another: an event at or below what was read is not folded in twice,
    /// and a read with no untrained events still moves the schedule on.
    #[test]
    fn reads_move_the_schedule_on_and_fold_each_event_once() {
        let mut s = Schedule::new(TIMING, 10);
        s.add(&read(vec![event(9, "old", 1, 0)]));
        assert_eq!(s.claim(i64::MAX), Claim::Idle(None));
        assert_eq!(s.read_through(), 10);
        s.add(&LogRead {
            events: vec![event(12, "u", 1, 0)],
            read_through: 20,
            more: false,
        });
        assert_eq!((s.read_through(), s.watermark()), (20, 11));
        assert_eq!(claimed(s.claim(0)), "idle Some(1000)");
    }
}
