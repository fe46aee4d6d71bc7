//! Benchmark fixture: writes N users' feedback and trained, published models straight into a
//! database file through the store layer (no HTTP), training on all cores.
//!
//! `cargo run --release --example fixture -- PATH [USERS] [EVENTS_PER_USER]`
//! (defaults 100 000 and 36). Users are `user-1` … `user-N`; each follows one of the paper
//! panel's consistent subjects, seeded by its number, and is trained with a 2 000-step cap.

use std::sync::Arc;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tactician::domain::ids::{EventId, UserId};
use tactician::domain::timestamp::Timestamp;
use tactician::learn::hyperparams::Hyperparams;
use tactician::learn::model::Model;
use tactician::learn::split::split_feedback;
use tactician::learn::trainer::train;
use tactician::sim::subjects::{PANEL, run_protocol};
use tactician::store::sqlite::{SqliteSettings, SqliteStore};
use tactician::store::users::UserImport;
use tactician::store::{Change, ChangeSink, Store};

struct Ignore;
impl ChangeSink for Ignore {
    fn apply(&self, _: &Change) {}
}

fn user(i: u64, events: usize, hp: &tactician::learn::hyperparams::ValidHyperparams) -> UserImport {
    let session = run_protocol(&PANEL[(i % 3) as usize], &mut ChaCha8Rng::seed_from_u64(i));
    let kept = &session.feedback[..events.min(session.feedback.len())];
    let (training, validation) = split_feedback(kept, 0.2);
    let model = train(&training, &validation, hp, i)
        .ok()
        .map(|t| (Model::Paper(t.policy), t.report));
    UserImport {
        user_id: UserId::parse(&format!("user-{i}")).expect("valid id"),
        feedback: kept
            .iter()
            .map(|(id, f)| (EventId::parse(id).expect("valid id"), *f))
            .collect(),
        model,
        at: Timestamp::now(),
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or("usage: fixture PATH [USERS] [EVENTS_PER_USER]")?;
    let users: u64 = args.next().map_or(Ok(100_000), |s| s.parse())?;
    let events: usize = args.next().map_or(Ok(36), |s| s.parse())?;
    let settings = SqliteSettings {
        url: format!("sqlite://{path}"),
        max_batch: 512,
        readers: 1,
        batch_wait: std::time::Duration::from_millis(10),
    };
    let (store, writer) = SqliteStore::open(&settings, Arc::new(Ignore), Arc::new(|_| {})).await?;
    let store: Arc<dyn Store> = Arc::new(store);
    // A 2 000-step cap keeps 100 000 trainings to about a minute; the benchmarks need real
    // models of the right shape, not the best ones.
    let hp = Hyperparams {
        step_cap: 2000,
        ..Hyperparams::default()
    }
    .validate()?;
    let started = Instant::now();

    let (tx, mut rx) = tokio::sync::mpsc::channel::<UserImport>(1024);
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()) as u64;
    let mut trainers = Vec::new();
    for t in 0..threads {
        let tx = tx.clone();
        trainers.push(std::thread::spawn(move || {
            let mut i = 1 + t;
            while i <= users {
                if tx.blocking_send(user(i, events, &hp)).is_err() {
                    return;
                }
                i += threads;
            }
        }));
    }
    drop(tx);
    let mut in_flight = tokio::task::JoinSet::new();
    let mut written = 0u64;
    while let Some(import) = rx.recv().await {
        let store = Arc::clone(&store);
        in_flight.spawn(async move { store.import_user(import).await });
        while in_flight.len() >= 512 {
            if let Some(done) = in_flight.join_next().await {
                done??;
                written += 1;
            }
        }
        if written > 0 && written.is_multiple_of(10_000) {
            eprintln!(
                "{written} users written ({:.0} s)",
                started.elapsed().as_secs_f64()
            );
        }
    }
    while let Some(done) = in_flight.join_next().await {
        done??;
        written += 1;
    }
    for t in trainers {
        t.join().map_err(|_| "a trainer thread panicked")?;
    }
    drop(store);
    writer.await?;
    println!(
        "fixture: {written} users × {events} events with models in {:.1} s → {path}",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
