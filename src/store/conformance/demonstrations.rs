//! [`Demonstrations`](crate::store::Demonstrations): idempotent appends of the users' test
//! sets, and reading them back per user.

use super::fixtures::{changes, demonstration, event, user};
use super::{Subject, conformance};
use crate::domain::ids::UserId;
use crate::domain::timestamp::Timestamp;
use crate::learn::Demonstration;
use crate::store::demonstrations::{NewDemonstration, StoredDemonstration};
use crate::store::users::UserPrefix;
use crate::store::{Appended, Change};

/// The demonstration as the store should return it, from what was sent.
fn as_stored(d: &NewDemonstration) -> StoredDemonstration {
    StoredDemonstration {
        event_id: d.event_id.to_string(),
        user_id: d.user_id.to_string(),
        context: d.context,
        action: d.action,
        occurred_at: d.occurred_at,
        received_at: d.received_at,
    }
}

/// What the test set keeps of a demonstration.
fn kept(d: &NewDemonstration) -> Demonstration {
    Demonstration {
        context: d.context,
        action: d.action,
    }
}

/// The users whose demonstrations changed, as reported, in order.
fn changed(s: &Subject) -> Vec<String> {
    changes(s)
        .into_iter()
        .filter_map(|c| match c {
            Change::DemonstrationsChanged(u) => Some(u.to_string()),
            _ => None,
        })
        .collect()
}

/// A demonstration is stored once as sent and reported as `Change::DemonstrationsChanged`;
/// a retry (the same or a legacy fingerprint) is a duplicate of the stored one and changes
/// nothing, other fields under the same id are a conflict, and the id is free for another
/// user. Storing one makes its user a user.
async fn a_demonstration_is_stored_once_and_a_retry_is_a_duplicate(s: Subject) {
    let first = demonstration("u", "d1", 100);
    let answer = s.store.append_demonstration(first.clone()).await.unwrap();
    assert_eq!(answer, Appended::Created(as_stored(&first)));
    assert_eq!(changed(&s), ["u"]);

    let retry = NewDemonstration {
        received_at: Timestamp::from_unix_ms(9_000),
        ..first.clone()
    };
    let answer = s.store.append_demonstration(retry).await.unwrap();
    assert_eq!(answer, Appended::Duplicate(as_stored(&first)));
    let signed_before = NewDemonstration {
        fingerprint: [7; 32],
        legacy_fingerprints: vec![first.fingerprint],
        ..first.clone()
    };
    let answer = s.store.append_demonstration(signed_before).await.unwrap();
    assert_eq!(answer, Appended::Duplicate(as_stored(&first)));
    let other_fields = NewDemonstration {
        fingerprint: [9; 32],
        ..demonstration("u", "d1", 201)
    };
    let answer = s.store.append_demonstration(other_fields).await.unwrap();
    assert!(
        matches!(&answer, Appended::Conflict(why) if why.contains("d1")),
        "{answer:?}"
    );
    assert_eq!(changed(&s), ["u"], "nothing changed since");

    let theirs = demonstration("v", "d1", 300);
    let answer = s.store.append_demonstration(theirs.clone()).await.unwrap();
    assert_eq!(answer, Appended::Created(as_stored(&theirs)));
    assert_eq!(changed(&s), ["u", "v"]);

    let shown = s
        .store
        .user_model(&user("u"))
        .await
        .unwrap()
        .expect("a user");
    assert_eq!(shown.demonstrations, [kept(&first)]);
    assert_eq!(shown.feedback_events, 0);
    let listed: Vec<String> = s
        .store
        .users(None, &UserPrefix::any(), 10)
        .await
        .unwrap()
        .iter()
        .map(|r| r.user_id.to_string())
        .collect();
    assert_eq!(listed, ["u", "v"]);
}

/// Each listed user's demonstrations come back in stored order, none for a user without
/// any, the same through the model endpoint and through another store on the database.
async fn demonstrations_are_read_per_user_in_stored_order(s: Subject) {
    let sent = [
        demonstration("a", "d2", 10),
        demonstration("b", "d1", 21),
        demonstration("a", "d1", 30),
        demonstration("b", "d9", 41),
        demonstration("a", "d3", 50),
    ];
    for d in &sent {
        s.store.append_demonstration(d.clone()).await.unwrap();
    }
    let a = vec![kept(&sent[0]), kept(&sent[2]), kept(&sent[4])];
    let b = vec![kept(&sent[1]), kept(&sent[3])];
    let asked = [user("b"), user("nobody"), user("a")];
    for store in [s.store.clone(), s.reopen().await] {
        let read = store.demonstrations(&asked).await.unwrap();
        assert_eq!(read.len(), 3, "{read:?}");
        let of = |u: &str| -> Vec<Demonstration> {
            let found = read.iter().find(|(id, _)| id.as_str() == u);
            found.expect("every listed user").1.clone()
        };
        assert_eq!(
            (of("a"), of("b"), of("nobody")),
            (a.clone(), b.clone(), Vec::new())
        );
    }
    let shown = s.store.user_model(&user("a")).await.unwrap().unwrap();
    assert_eq!(shown.demonstrations, a);
    assert!(s.store.demonstrations(&[]).await.unwrap().is_empty());
}

/// The users with demonstrations are listed once each, sorted, at most `limit`, without the
/// users who only gave feedback.
async fn users_with_demonstrations_are_sorted_and_bounded(s: Subject) {
    assert!(
        s.store
            .users_with_demonstrations(10)
            .await
            .unwrap()
            .is_empty()
    );
    for (u, id) in [
        ("c", "d1"),
        ("a", "d1"),
        ("c", "d2"),
        ("b", "d1"),
        ("a", "d2"),
    ] {
        s.store
            .append_demonstration(demonstration(u, id, 10))
            .await
            .unwrap();
    }
    s.store
        .append_feedback(event("aa", "e1", 10))
        .await
        .unwrap();
    let ids = |users: Vec<UserId>| users.iter().map(|u| u.to_string()).collect::<Vec<_>>();
    let all = s.store.users_with_demonstrations(10).await.unwrap();
    assert_eq!(ids(all), ["a", "b", "c"]);
    let first = s.store.users_with_demonstrations(2).await.unwrap();
    assert_eq!(ids(first), ["a", "b"]);
}

conformance!(
    a_demonstration_is_stored_once_and_a_retry_is_a_duplicate,
    demonstrations_are_read_per_user_in_stored_order,
    users_with_demonstrations_are_sorted_and_bounded,
);
