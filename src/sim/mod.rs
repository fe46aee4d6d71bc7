//! Simulated users and the replays of `tactician reproduce`.
//!
//! - [`subjects`]: the paper's subjects and protocol (feedback session, designated test set).
//! - [`reproduce`]: the paper's protocol over many seeds through the real gate and trainer.
//! - [`drivers`]: a fleet of simulated drivers beyond the paper: continuous contexts, rule
//!   families, unreliable answerers, changing tastes.
//! - [`fleet`], [`drift`], [`online`]: the fleet, drift and online protocols.

pub mod drift;
pub mod drivers;
pub mod fleet;
pub mod online;
pub mod reproduce;
pub mod subjects;

/// `f` over `items` on every core, results in the items' order.
pub(crate) fn parallel_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let chunk = items.len().div_ceil(threads).max(1);
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().map(f).collect::<Vec<R>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    })
}
