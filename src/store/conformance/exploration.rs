//! [`ExplorationSwitch`](crate::store::ExplorationSwitch): the fleet-wide switch, kept in
//! the database for every process.

use super::{Subject, conformance};

/// Exploration is on in a new database until switched off; the switch is durable and every
/// store on the database sees it, whichever store set it, and setting it twice is as once.
async fn exploration_is_on_until_switched_off_and_every_store_sees_the_switch(s: Subject) {
    assert!(s.store.exploration_enabled().await.unwrap());
    s.store.set_exploration_enabled(false).await.unwrap();
    assert!(!s.store.exploration_enabled().await.unwrap());
    s.store.set_exploration_enabled(false).await.unwrap();
    assert!(!s.store.exploration_enabled().await.unwrap());
    let other = s.reopen().await;
    assert!(
        !other.exploration_enabled().await.unwrap(),
        "seen by another store"
    );
    other.set_exploration_enabled(true).await.unwrap();
    assert!(other.exploration_enabled().await.unwrap());
    assert!(
        s.store.exploration_enabled().await.unwrap(),
        "set by another store"
    );
}

conformance!(exploration_is_on_until_switched_off_and_every_store_sees_the_switch);
