//! Benchmark fixture: writes N users' feedback and trained, published models straight into a
//! database file through the store layer (no HTTP), training on all cores.
//!
//! `cargo run --release --example fixture -- PATH [USERS] [EVENTS_PER_USER] [paper|selected]`
//! (defaults 100 000, 36 and `paper`). Users are `user-1` … `user-N`; each follows one of the
//! paper panel's consistent subjects, seeded by its number. `paper` trains each user's own
//! paper network with a 2 000-step cap; `selected` gives users models of the service's default
//! shape: every learner cross-validated, blended with a population model as prior, with 8
//! bootstrap members; [`DISTINCT`] of them are trained and dealt out in turn, each user's
//! stored as its own copy.

use std::sync::Arc;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tactician::domain::ids::{EventId, UserId};
use tactician::domain::timestamp::Timestamp;
use tactician::learn::Feedback;
use tactician::learn::hyperparams::{Hyperparams, ValidHyperparams};
use tactician::learn::learner::Fitted;
use tactician::learn::model::Model;
use tactician::learn::selection::Prior;
use tactician::learn::selection::select;
use tactician::learn::split::split_feedback;
use tactician::learn::trainer::TrainingReport;
use tactician::learn::trainer::train;
use tactician::sim::subjects::{PANEL, run_protocol};
use tactician::store::sqlite::{SqliteSettings, SqliteStore};
use tactician::store::users::UserImport;
use tactician::store::{Change, ChangeSink, Store};

/// Models trained by the default selection, dealt out to the users in turn: 100 000
/// selections would take an hour, and the memory figure needs their shape, not each its own.
const DISTINCT: u64 = 64;

struct Ignore;
impl ChangeSink for Ignore {
    fn apply(&self, _: &Change) {}
}

fn session_of(i: u64, events: usize) -> Vec<(String, Feedback)> {
    let session = run_protocol(&PANEL[(i % 3) as usize], &mut ChaCha8Rng::seed_from_u64(i));
    session.feedback[..events.min(session.feedback.len())].to_vec()
}

/// How users get their models.
enum Models {
    /// Each its own paper network.
    Paper(ValidHyperparams),
    /// One of these, by the user's number.
    Selected(Vec<Fitted>),
}

impl Models {
    /// [`DISTINCT`] users' models by the default selection, with a population model over
    /// 300 users' events as their prior.
    fn selected(events: usize, hp: ValidHyperparams) -> Result<Self, Box<dyn std::error::Error>> {
        let mut settings = tactician::sim::fleet::defaults(hp);
        let pooled: Vec<_> = (1..=300).flat_map(|i| session_of(i, events)).collect();
        let population = select(&pooled, &settings, 0, None)?;
        let prior = Prior {
            model: population.model,
            version: 1,
        };
        settings.ensemble_members = 8;
        let models = (1..=DISTINCT)
            .map(|i| select(&session_of(i, events), &settings, i, Some(&prior)))
            .collect::<Result<_, _>>()?;
        Ok(Self::Selected(models))
    }

    fn model(&self, i: u64, kept: &[(String, Feedback)]) -> Option<(Model, TrainingReport)> {
        match self {
            Self::Paper(hp) => {
                let (training, validation) = split_feedback(kept, 0.2);
                train(&training, &validation, hp, i)
                    .ok()
                    .map(|t| (Model::paper(t.policy), t.report))
            }
            Self::Selected(models) => {
                let fitted = &models[(i % DISTINCT) as usize];
                Some((fitted.model.clone(), fitted.report.clone()))
            }
        }
    }
}

fn user(i: u64, events: usize, models: &Models) -> UserImport {
    let kept = session_of(i, events);
    UserImport {
        user_id: UserId::parse(&format!("user-{i}")).expect("valid id"),
        model: models.model(i, &kept),
        feedback: kept
            .iter()
            .map(|(id, f)| (EventId::parse(id).expect("valid id"), *f))
            .collect(),
        at: Timestamp::now(),
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or("usage: fixture PATH [USERS] [EVENTS_PER_USER] [paper|selected]")?;
    let users: u64 = args.next().map_or(Ok(100_000), |s| s.parse())?;
    let events: usize = args.next().map_or(Ok(36), |s| s.parse())?;
    let kind = args.next().unwrap_or_else(|| "paper".into());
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
    let models = Arc::new(match kind.as_str() {
        "paper" => Models::Paper(hp),
        "selected" => Models::selected(events, Hyperparams::default().validate()?)?,
        other => return Err(format!("models {other:?}: paper or selected").into()),
    });

    let (tx, mut rx) = tokio::sync::mpsc::channel::<UserImport>(1024);
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()) as u64;
    let mut trainers = Vec::new();
    for t in 0..threads {
        let (tx, models) = (tx.clone(), Arc::clone(&models));
        trainers.push(std::thread::spawn(move || {
            let mut i = 1 + t;
            while i <= users {
                if tx.blocking_send(user(i, events, &models)).is_err() {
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
    // The readers first, so that the writer's close is the last one, which folds the
    // write-ahead log into the file: the fixture is then the one file.
    store.close().await;
    drop(store);
    writer.await?;
    println!(
        "fixture: {written} users × {events} events with models in {:.1} s → {path}",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
