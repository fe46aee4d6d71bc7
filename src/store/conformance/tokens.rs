//! [`Tokens`](crate::store::Tokens): API tokens stored, replaced, revoked and listed, and
//! the version counter every process polls.

use super::fixtures::{event, token, user};
use super::{Subject, conformance};
use crate::domain::role::Role;
use crate::store::Store;
use crate::store::tokens::{NewToken, TokenRecord};

/// The record a new token is stored as.
fn record(t: &NewToken) -> TokenRecord {
    TokenRecord {
        id: t.id.clone(),
        name: t.name.clone(),
        role: t.role,
        user_id: t.user_id.clone(),
        secret_hash: t.secret_hash.to_vec(),
        created_at: t.created_at,
        revoked_at: None,
    }
}

/// Every token of `store`, sorted by id.
async fn listed(store: &dyn Store) -> Vec<TokenRecord> {
    let mut tokens = store.list_tokens().await.unwrap();
    tokens.sort_by(|a, b| a.id.cmp(&b.id));
    tokens
}

/// Tokens are stored as created (only the secret's hash), listed with the revoked ones,
/// revoked once (`false` for a revoked or unknown id), and a token with a used id replaces
/// the old one, revocation included; another store on the database lists the same.
async fn tokens_are_created_replaced_revoked_and_listed(s: Subject) {
    assert!(s.store.list_tokens().await.unwrap().is_empty());
    let admin = token("admin", Role::Admin, None, 1);
    let hmi = token("hmi-u", Role::Hmi, Some("u"), 2);
    let fleet = token("fleet", Role::Fleet, None, 3);
    for t in [&admin, &hmi, &fleet] {
        assert_eq!(s.store.create_token(t.clone()).await.unwrap(), record(t));
    }
    assert_eq!(
        listed(&*s.store).await,
        [record(&admin), record(&fleet), record(&hmi)]
    );

    assert!(s.store.revoke_token("hmi-u").await.unwrap());
    assert!(
        !s.store.revoke_token("hmi-u").await.unwrap(),
        "revoked already"
    );
    assert!(!s.store.revoke_token("nobody").await.unwrap());
    let tokens = listed(&*s.store).await;
    assert!(tokens[2].revoked_at.is_some(), "revoked ones are listed");
    assert_eq!((tokens[0].revoked_at, tokens[1].revoked_at), (None, None));

    let replacement = NewToken {
        name: "rotated".into(),
        secret_hash: [9; 32],
        created_at: crate::domain::timestamp::Timestamp::from_unix_ms(
            admin.created_at.unix_ms() + 60_000,
        ),
        ..admin.clone()
    };
    let stored = s.store.create_token(replacement.clone()).await.unwrap();
    assert_eq!(stored, record(&replacement));
    assert_eq!(
        listed(&*s.store).await[0],
        record(&replacement),
        "listed as it was replaced, its new creation time included"
    );
    let again = token("hmi-u", Role::Hmi, Some("u"), 4);
    s.store.create_token(again.clone()).await.unwrap();
    let tokens = listed(&*s.store).await;
    assert_eq!(tokens.len(), 3, "replaced, not added");
    let fields = |t: &TokenRecord| {
        let user = t.user_id.clone();
        (
            t.id.clone(),
            t.name.clone(),
            t.role,
            user,
            t.secret_hash.clone(),
            t.revoked_at,
        )
    };
    assert_eq!(fields(&tokens[0]), fields(&record(&replacement)));
    assert_eq!(fields(&tokens[2]), fields(&record(&again)), "active again");
    assert_eq!(tokens[2].user_id, Some(user("u")));
    assert_eq!(listed(&*s.reopen().await).await, tokens);
}

/// The version moves on every token change (a creation, a replacement, a revocation, the
/// revocations of an erasure) whichever store on the database makes it, and every store
/// reads the same value.
async fn the_tokens_version_moves_on_every_change_whichever_store_makes_it(s: Subject) {
    let other = s.reopen().await;
    let mut seen = vec![s.store.tokens_version().await.unwrap()];
    let mut moved = async |what: &str| {
        let now = s.store.tokens_version().await.unwrap();
        assert!(
            !seen.contains(&now),
            "{what}: {now} was seen before: {seen:?}"
        );
        assert_eq!(other.tokens_version().await.unwrap(), now, "{what}");
        seen.push(now);
    };
    s.store
        .create_token(token("a", Role::Admin, None, 1))
        .await
        .unwrap();
    moved("created").await;
    s.store
        .create_token(token("a", Role::Admin, None, 2))
        .await
        .unwrap();
    moved("replaced").await;
    other
        .create_token(token("hmi-u", Role::Hmi, Some("u"), 3))
        .await
        .unwrap();
    moved("created by another store").await;
    assert!(s.store.revoke_token("a").await.unwrap());
    moved("revoked").await;
    s.store.append_feedback(event("u", "e1", 10)).await.unwrap();
    assert!(s.store.erase_user(&user("u")).await.unwrap());
    moved("revoked by an erasure").await;
}

conformance!(
    tokens_are_created_replaced_revoked_and_listed,
    the_tokens_version_moves_on_every_change_whichever_store_makes_it,
);
