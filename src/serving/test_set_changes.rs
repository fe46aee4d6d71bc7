//! Which users' demonstrations (their test sets) changed, by the cache generation of the
//! change: an evaluation computed at one generation reads again only those users' test sets
//! rather than every user's, which for 200 users is the larger part of its cost.
//!
//! A mark carries the generation read when it is recorded, before the change's own bump of
//! the generation; an evaluation reads the generation before its test sets. So a change an
//! evaluation's read may have missed has a mark at or after that evaluation's generation,
//! and [`TestSetChanges::since`] answers every mark at or after it (a change the read did
//! see may be read again: harmless).

use std::collections::{HashSet, VecDeque};
use std::sync::Mutex;

use crate::domain::ids::UserId;

/// Marks kept; past them, the oldest are forgotten and an evaluation older than the
/// forgotten ones reads every test set again.
const KEPT: usize = 4_096;

/// The recent test-set changes.
#[derive(Debug, Default)]
pub struct TestSetChanges {
    marks: Mutex<Marks>,
}

#[derive(Debug, Default)]
struct Marks {
    /// Evaluations at or before this generation may have missed a forgotten change.
    unknown_through: Option<u64>,
    recent: VecDeque<(u64, UserId)>,
}

impl TestSetChanges {
    /// `user`'s test set changed; `generation` is the generation before the change's bump.
    pub fn record(&self, generation: u64, user: &UserId) {
        let mut marks = self.marks.lock().unwrap_or_else(|p| p.into_inner());
        if marks.recent.len() == KEPT
            && let Some((forgotten, _)) = marks.recent.pop_front()
        {
            marks.forget_through(forgotten);
        }
        marks.recent.push_back((generation, user.clone()));
    }

    /// Any test set may have changed (the change log was skipped); `generation` as for
    /// [`record`](Self::record).
    pub fn record_all(&self, generation: u64) {
        let mut marks = self.marks.lock().unwrap_or_else(|p| p.into_inner());
        marks.recent.clear();
        marks.forget_through(generation);
    }

    /// The users whose test sets may have changed since an evaluation at `generation`, or
    /// `None` when that is not known.
    pub fn since(&self, generation: u64) -> Option<HashSet<UserId>> {
        let marks = self.marks.lock().unwrap_or_else(|p| p.into_inner());
        if marks.unknown_through.is_some_and(|g| g >= generation) {
            return None;
        }
        Some(
            marks
                .recent
                .iter()
                .filter(|(g, _)| *g >= generation)
                .map(|(_, u)| u.clone())
                .collect(),
        )
    }
}

impl Marks {
    fn forget_through(&mut self, generation: u64) {
        self.unknown_through = Some(
            self.unknown_through
                .map_or(generation, |g| g.max(generation)),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn user(id: &str) -> UserId {
        UserId::parse(id).unwrap()
    }

    #[test]
    fn an_evaluation_learns_the_users_changed_at_or_after_its_generation() {
        let changes = TestSetChanges::default();
        changes.record(3, &user("a"));
        changes.record(5, &user("b"));
        changes.record(5, &user("a"));
        assert_eq!(changes.since(6), Some(HashSet::new()));
        assert_eq!(
            changes.since(5),
            Some(HashSet::from([user("a"), user("b")]))
        );
        assert_eq!(changes.since(4), changes.since(5));
        assert_eq!(changes.since(3), changes.since(5));
    }

    #[test]
    fn a_skipped_log_or_forgotten_marks_make_older_evaluations_read_everything() {
        let changes = TestSetChanges::default();
        changes.record(2, &user("a"));
        changes.record_all(4);
        assert_eq!(changes.since(4), None);
        assert_eq!(changes.since(5), Some(HashSet::new()));
        for g in 10..10 + KEPT as u64 {
            changes.record(g, &user("b"));
        }
        assert_eq!(changes.since(9), Some(HashSet::from([user("b")])));
        changes.record(20_000, &user("c"));
        assert_eq!(changes.since(10), None, "the mark at 10 is forgotten");
        assert_eq!(
            changes.since(11),
            Some(HashSet::from([user("b"), user("c")]))
        );
    }
}
