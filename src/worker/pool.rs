//! The training threads: dedicated OS threads at a lower scheduling priority than the
//! threads that answer requests.
//!
//! Training is CPU-bound and can wait; a decision cannot. On a small machine a retrain
//! running flat out on one core would otherwise take that core's share from the decision
//! path (measured by `benches/load/perf.sh mixed`). At nice 19, the lowest priority, a
//! training thread also moves to Linux's idle scheduling class: it gets the CPU the request
//! threads leave idle, still all of it when they are idle, and gives it up the moment one
//! of them wakes.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};

use prometheus_client::metrics::gauge::Gauge;
use tokio::sync::oneshot;

/// How much lower than the request threads the training threads run (Linux nice value) in a
/// process that serves requests too. A worker-only process keeps the normal priority: there
/// training competes only with its own database work, and renicing slows it down
/// (`perf.sh retrain`). 19 rather than 10: beside full decision load a continual retrain
/// takes less from decisions (`perf.sh mixed`), and on an idle core a thread at nice 19
/// still runs flat out.
pub const TRAINING_NICE: i32 = 19;

type Job = Box<dyn FnOnce() + Send>;

/// Why a training produced no result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TrainingFailed {
    /// The training code panicked.
    #[error("training panicked")]
    Panicked,
    /// The pool stopped before the job ran.
    #[error("training was cancelled")]
    Cancelled,
}

/// A fixed number of training threads taking jobs in order.
pub struct TrainingPool {
    jobs: mpsc::Sender<Job>,
    running: Gauge,
}

impl TrainingPool {
    /// Starts `threads` threads (at least one) at `nice` below the caller's priority; they
    /// stop when the pool is dropped. `running` counts the jobs running on them, not those
    /// queued for a free thread.
    pub fn new(threads: usize, nice: i32, running: Gauge) -> std::io::Result<Self> {
        let (jobs, queue) = mpsc::channel::<Job>();
        let queue = Arc::new(Mutex::new(queue));
        for i in 0..threads.max(1) {
            let queue = Arc::clone(&queue);
            std::thread::Builder::new()
                .name(format!("tactician-train-{i}"))
                .spawn(move || {
                    if nice > 0 {
                        lower_priority(nice);
                    }
                    loop {
                        // The lock is held only while waiting for the next job.
                        let next = queue.lock().unwrap_or_else(|p| p.into_inner()).recv();
                        match next {
                            Ok(job) => job(),
                            Err(_) => return,
                        }
                    }
                })?;
        }
        Ok(Self { jobs, running })
    }

    /// Runs `work` on a training thread and waits for its result.
    pub async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, TrainingFailed> {
        let (done, result) = oneshot::channel();
        let running = self.running.clone();
        // Counted while on a thread; the count comes down (a panic is caught) before the
        // result is sent, so whoever awaits it never sees the job still running.
        let job: Job = Box::new(move || {
            running.inc();
            let outcome =
                catch_unwind(AssertUnwindSafe(work)).map_err(|_| TrainingFailed::Panicked);
            running.dec();
            let _ = done.send(outcome);
        });
        self.jobs.send(job).map_err(|_| TrainingFailed::Cancelled)?;
        result.await.unwrap_or(Err(TrainingFailed::Cancelled))
    }
}

/// Renices the calling thread by `nice` from where it stands (on Linux the nice value is per
/// thread) and, once that reaches 19, moves it to `SCHED_IDLE`. Under nice 19 alone, a
/// request thread that wakes may wait for the training thread's time slice; an idle-class
/// thread is preempted at once. Measured beside full decision load with a continual retrain
/// (`perf.sh mixed`, five alternating pairs): decisions kept a median 0.78× of their solo
/// figure, against 0.75× at nice 19 only. Failing to lower the priority is not an error worth
/// stopping for: training then merely competes at a higher one.
#[cfg_attr(not(target_os = "linux"), allow(unused_variables))]
fn lower_priority(nice: i32) {
    #[cfg(target_os = "linux")]
    {
        let me = Some(rustix::thread::gettid());
        let lowered = rustix::process::getpriority_process(me).and_then(|now| {
            let target = (now + nice).min(19);
            if target == 19 {
                // First: the call sets a nice value of its own, which the next line replaces.
                enter_idle_class();
            }
            rustix::process::setpriority_process(me, target)
        });
        if let Err(e) = lowered {
            tracing::warn!(error = %e, "cannot lower the training thread's priority");
        }
    }
}

#[cfg(target_os = "linux")]
fn enter_idle_class() {
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let idle = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle);
    if let Err(e) = set_thread_priority_and_policy(thread_native_id(), ThreadPriority::Min, idle) {
        tracing::warn!(error = ?e, "cannot move the training thread to SCHED_IDLE");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn jobs_return_their_results_and_a_panic_is_reported_not_propagated() {
        let pool = TrainingPool::new(2, 0, Gauge::default()).unwrap();
        assert_eq!(pool.run(|| 6 * 7).await, Ok(42));
        let panicked = pool.run(|| -> u32 { panic!("bad training") }).await;
        assert_eq!(panicked, Err(TrainingFailed::Panicked));
        // The thread that caught the panic still takes jobs.
        let results: Vec<_> = run_in_order(&pool).await;
        assert_eq!(results, vec![Ok(0), Ok(1), Ok(2), Ok(3)]);
    }

    #[tokio::test]
    async fn only_jobs_on_a_thread_count_as_running_not_those_queued_for_one() {
        let running = Gauge::default();
        let pool = Arc::new(TrainingPool::new(1, 0, running.clone()).unwrap());
        let (release, hold) = mpsc::channel::<()>();
        let first = tokio::spawn({
            let pool = Arc::clone(&pool);
            async move { pool.run(move || hold.recv().is_ok()).await }
        });
        let second = tokio::spawn({
            let pool = Arc::clone(&pool);
            async move { pool.run(|| true).await }
        });
        // Both are submitted; the one thread runs the first, the second waits in the queue.
        while running.get() == 0 {
            tokio::time::sleep(std::time::Duration::from_millis(1)).await;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        assert_eq!(running.get(), 1);
        assert!(!second.is_finished());
        release.send(()).unwrap();
        assert_eq!(first.await.unwrap(), Ok(true));
        assert_eq!(second.await.unwrap(), Ok(true));
        assert_eq!(running.get(), 0);
    }

    async fn run_in_order(pool: &TrainingPool) -> Vec<Result<i32, TrainingFailed>> {
        let mut out = Vec::new();
        for i in 0..4 {
            out.push(pool.run(move || i).await);
        }
        out
    }

    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn training_threads_run_below_the_caller_priority() {
        let pool = TrainingPool::new(1, TRAINING_NICE, Gauge::default()).unwrap();
        let mine = rustix::process::getpriority_process(Some(rustix::thread::gettid())).unwrap();
        let theirs = pool
            .run(|| rustix::process::getpriority_process(Some(rustix::thread::gettid())))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(theirs, (mine + TRAINING_NICE).min(19));
    }

    /// The calling thread's scheduling policy, from field 41 of `/proc/thread-self/stat`.
    #[cfg(target_os = "linux")]
    fn scheduling_policy() -> u32 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        // Fields after the command name, which is in parentheses, start at field 3.
        let (_, rest) = stat.rsplit_once(") ").unwrap();
        rest.split(' ').nth(41 - 3).unwrap().parse().unwrap()
    }

    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn at_nice_19_training_threads_are_in_the_idle_class() {
        const SCHED_IDLE: u32 = 5;
        assert_ne!(scheduling_policy(), SCHED_IDLE);
        let lowest = TrainingPool::new(1, TRAINING_NICE, Gauge::default()).unwrap();
        assert_eq!(lowest.run(scheduling_policy).await, Ok(SCHED_IDLE));
        let normal = TrainingPool::new(1, 0, Gauge::default()).unwrap();
        assert_ne!(normal.run(scheduling_policy).await, Ok(SCHED_IDLE));
    }
}
