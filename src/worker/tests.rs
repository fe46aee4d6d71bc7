use super::*;
use crate::store::FeedbackLog;
use crate::store::sqlite::test_support::{event, temp_store};
use tokio::time::Instant;

fn timing(debounce_ms: i64, max_delay_ms: i64) -> RetrainTiming {
    RetrainTiming {
        debounce_ms,
        max_delay_ms,
    }
}

#[test]
fn a_worker_only_process_runs_a_spare_loop_beside_its_training_threads() {
    use crate::config::{ProcessRole, ServeArgs};
    for (role, threads, loops) in [
        (ProcessRole::All, 1, 1),
        (ProcessRole::All, 3, 3),
        (ProcessRole::Worker, 1, 2),
        (ProcessRole::Worker, 3, 4),
    ] {
        let mut args = ServeArgs::defaults();
        args.role = role;
        args.training_threads = threads;
        let settings = args.worker().unwrap();
        assert_eq!(
            loop_count(&settings),
            loops,
            "{role:?} with {threads} threads"
        );
    }
}

fn worker_on(store: &Arc<crate::store::sqlite::SqliteStore>) -> Worker {
    let mut args = crate::config::ServeArgs::defaults();
    args.retrain_debounce_ms = 0;
    args.population_interval_secs = 3_600;
    let store: Arc<dyn Store> = store.clone();
    Worker::new(store, args.worker().unwrap(), Arc::new(Metrics::default())).unwrap()
}

fn retrained(step: Step) -> String {
    match step {
        Step::Retrained { user_id, .. } => user_id.to_string(),
        other => format!("{other:?}"),
    }
}

/// A restarted worker (a new one on the same database) rebuilds its schedule from the
/// log: it retrains what was waiting and nothing that was trained, and the watermark it
/// stores moves up to the events it has seen trained.
#[tokio::test]
async fn a_new_worker_retrains_what_waited_and_nothing_trained() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _writer) = temp_store(&dir).await;
    let store = Arc::new(store);
    for (user, id, ms) in [("a", "1", 1_000), ("b", "1", 2_000), ("a", "2", 3_000)] {
        store.append_feedback(event(user, id, ms)).await.unwrap();
    }
    // Without a debounce the user whose last event is oldest is due first.
    let first = worker_on(&store);
    assert_eq!(retrained(first.retrain_next().await.unwrap()), "b");
    assert_eq!(store.pending_retrains().await.unwrap(), 1);
    drop(first);

    // a waited when the first worker stopped and b did not: only a is retrained.
    let second = worker_on(&store);
    assert_eq!(retrained(second.retrain_next().await.unwrap()), "a");
    assert_eq!(second.retrain_next().await.unwrap(), Step::Idle(None));
    // New feedback is read from the log as it comes.
    store.append_feedback(event("b", "2", 4_000)).await.unwrap();
    assert_eq!(retrained(second.retrain_next().await.unwrap()), "b");
    assert_eq!(second.retrain_next().await.unwrap(), Step::Idle(None));
    assert_eq!(store.pending_retrains().await.unwrap(), 0);
    // The watermark is stored at most once a second: the next claim after that stores
    // the end of the log, as everything in it is trained.
    tokio::time::sleep(Duration::from_millis(1_100)).await;
    assert_eq!(second.retrain_next().await.unwrap(), Step::Idle(None));
    assert_eq!(store.retrain_watermark().await.unwrap(), 4);
}

#[test]
fn a_new_mark_falls_due_a_debounce_or_the_max_delay_from_now_whichever_is_sooner() {
    assert_eq!(timing(250, 5000).soonest_due(), Duration::from_millis(250));
    assert_eq!(
        timing(8000, 5000).soonest_due(),
        Duration::from_millis(5000)
    );
    assert_eq!(timing(-1, 5000).soonest_due(), Duration::ZERO);
}

#[test]
fn feedback_shortens_the_sleep_to_half_the_soonest_due_time_never_lengthens_it() {
    let now = Instant::now();
    let later = now + Duration::from_secs(1);
    let t = timing(250, 5000);
    assert_eq!(
        after_feedback(now, later, &t),
        now + Duration::from_millis(125)
    );
    let sooner = now + Duration::from_millis(40);
    assert_eq!(after_feedback(now, sooner, &t), sooner);
    // Without a debounce a notification wakes the loop at once, as it always did.
    assert_eq!(after_feedback(now, later, &timing(0, 5000)), now);
}
