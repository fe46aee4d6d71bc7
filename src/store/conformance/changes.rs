//! [`ChangeFeed`](crate::store::ChangeFeed): every committed change logged in commit order
//! for the other processes, read in pieces, forgotten after a while, with the newest seq
//! still known once every row is gone.

use super::fixtures::{demonstration, event, gate_run, job_for, user};
use super::{Subject, conformance};
use crate::domain::timestamp::Timestamp;
use crate::learn::gate::Verdict;
use crate::store::changes::ChangeKind;

/// A publication, an erasure and changed demonstrations are logged in the order they
/// committed, one seq after another; a read takes at most its limit; an erasure leaves no
/// earlier row naming the user; forgetting keeps the newest seq known.
async fn committed_changes_are_logged_in_order_for_the_other_processes(s: Subject) {
    let start = s.store.changes_since(0, 100).await.unwrap();
    assert_eq!((start.newest, start.changes.len()), (0, 0));
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    let job = job_for(&*s.store, "u").await;
    s.store
        .record_gate(gate_run(job, Verdict::Passed, Some(0.5)))
        .await
        .unwrap();
    s.store
        .append_demonstration(demonstration("v", "d1", 20))
        .await
        .unwrap();
    let read = s.store.changes_since(0, 100).await.unwrap();
    let kinds: Vec<ChangeKind> = read.changes.iter().map(|c| c.kind.clone()).collect();
    assert_eq!(
        kinds,
        [
            ChangeKind::Published {
                user_id: user("u"),
                version: 1
            },
            ChangeKind::Demonstrations(user("v")),
        ]
    );
    let seqs: Vec<i64> = read.changes.iter().map(|c| c.seq).collect();
    assert_eq!(seqs[1], seqs[0] + 1);
    assert_eq!((read.newest, read.oldest), (seqs[1], seqs[0]));
    let first = s.store.changes_since(0, 1).await.unwrap();
    assert_eq!(first.changes.len(), 1);
    let rest = s.store.changes_since(seqs[0], 100).await.unwrap();
    assert_eq!(rest.changes, read.changes[1..]);

    assert!(s.store.erase_user(&user("u")).await.unwrap());
    let after = s.store.changes_since(0, 100).await.unwrap();
    let naming_u: Vec<&ChangeKind> = after
        .changes
        .iter()
        .map(|c| &c.kind)
        .filter(|k| k.columns().1 == Some("u"))
        .collect();
    assert_eq!(naming_u, [&ChangeKind::Erased(user("u"))]);
    assert_eq!(after.newest, seqs[1] + 1);

    let other = s.reopen().await;
    assert_eq!(
        other.changes_since(0, 100).await.unwrap(),
        after,
        "any process reads it"
    );
    s.store
        .forget_changes(Timestamp::unix_ms_now() + 1_000)
        .await
        .unwrap();
    let forgotten = s.store.changes_since(0, 100).await.unwrap();
    assert!(forgotten.changes.is_empty());
    assert_eq!((forgotten.newest, forgotten.oldest), (after.newest, 0));
}

conformance!(committed_changes_are_logged_in_order_for_the_other_processes);
