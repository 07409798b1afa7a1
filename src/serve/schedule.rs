//! The order in which the server computes: one request at a time, sessions in turn, a session's waiting
//! deformations coalesced to its newest.
//!
//! Why one at a time: a request is already parallel inside (the networks and the refinement run on the rayon
//! pool), so requests computing at once only share the same cores, side by side in the caches and with more
//! runnable threads than cores (the preview solvers are threads of their own): each takes about as long as all
//! of them (3–6× its time alone with six editors, benches/README.md). In turn, each costs what it costs alone,
//! and the wait of the others is a queue whose order this module decides.
//!
//! Why in turn: requests wait in one queue per key (a session, or all uploads together), and the keys are
//! served round robin, one request each, so an editor that sends more cannot push the others back.
//!
//! Coalescing: a deformation waiting in its session's queue is *superseded* when a newer deformation of the
//! same session joins the queue behind it. It does not run; it is answered with the newer one's result
//! ([`Turn::Superseded`]), which is the answer its sender would ask for next. The page never has two requests
//! in flight, so it never sees one; an API client that sends without waiting gets every request answered, the
//! waiting ones with its newest.

use std::collections::{HashMap, VecDeque};
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::{Condvar, Mutex, MutexGuard};

/// How a request's turn ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Turn<T> {
    /// The request ran: its own result.
    Ran(T),
    /// A newer request of the same key superseded it before it ran: that request's result.
    Superseded(T),
}

impl<T> Turn<T> {
    /// The result, whoever computed it.
    pub(crate) fn into_inner(self) -> T {
        match self {
            Turn::Ran(value) | Turn::Superseded(value) => value,
        }
    }
}

/// One waiting request.
struct Ticket {
    id: u64,
    /// Whether a newer coalescing request of the same key may supersede it.
    coalesce: bool,
    /// The requests this one answers besides itself (those it superseded).
    covers: Vec<u64>,
}

struct State<T> {
    /// Whether a request is computing.
    busy: bool,
    next_id: u64,
    /// The keys with waiting requests, in the order they are served, each with its requests (oldest first).
    queues: VecDeque<(String, VecDeque<Ticket>)>,
    /// The superseded requests still waiting for their answer: `None` until the request that covers them ends.
    answers: HashMap<u64, Option<T>>,
}

/// Runs jobs one at a time, keys in turn (the module's doc says why).
pub(crate) struct Scheduler<T> {
    state: Mutex<State<T>>,
    changed: Condvar,
    /// The answer of the requests a job that panicked had superseded.
    panicked: T,
}

impl<T: Clone> Scheduler<T> {
    /// A scheduler whose superseded requests are answered `panicked` when the job that superseded them panics.
    pub(crate) fn new(panicked: T) -> Scheduler<T> {
        Scheduler {
            state: Mutex::new(State { busy: false, next_id: 0, queues: VecDeque::new(), answers: HashMap::new() }),
            changed: Condvar::new(),
            panicked,
        }
    }

    /// Waits for this request's turn among those of every key, then runs `job`; with `coalesce`, a newer
    /// coalescing request of `key` that arrives while this one waits supersedes it (and `job` never runs).
    /// A job that panics frees the turn for the others and answers the requests it superseded with
    /// `panicked`; then the panic goes on in this thread.
    pub(crate) fn run(&self, key: &str, coalesce: bool, job: impl FnOnce() -> T) -> Turn<T> {
        let mut state = self.lock();
        let (id, superseded) = state.enqueue(key, coalesce);
        if superseded {
            self.changed.notify_all();
        }
        let covers = loop {
            if let Some(answer) = state.answers.get_mut(&id) {
                if let Some(result) = answer.take() {
                    state.answers.remove(&id);
                    return Turn::Superseded(result);
                }
            } else if !state.busy && state.queues.front().and_then(|(_, q)| q.front()).is_some_and(|t| t.id == id) {
                let (key, mut queue) = state.queues.pop_front().expect("a front queue");
                let mine = queue.pop_front().expect("this request");
                if !queue.is_empty() {
                    state.queues.push_back((key, queue));
                }
                state.busy = true;
                break mine.covers;
            }
            state = self.changed.wait(state).unwrap_or_else(|p| p.into_inner());
        };
        drop(state);
        let result = catch_unwind(AssertUnwindSafe(job));
        let mut state = self.lock();
        state.busy = false;
        let answer = result.as_ref().unwrap_or(&self.panicked);
        for c in covers {
            state.answers.insert(c, Some(answer.clone()));
        }
        drop(state);
        self.changed.notify_all();
        match result {
            Ok(value) => Turn::Ran(value),
            Err(panic) => resume_unwind(panic),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl<T> State<T> {
    /// A new request of `key` at the end of its queue: its id, and whether it superseded the one before it.
    fn enqueue(&mut self, key: &str, coalesce: bool) -> (u64, bool) {
        let id = self.next_id;
        self.next_id += 1;
        let mut ticket = Ticket { id, coalesce, covers: Vec::new() };
        let at = self.queues.iter().position(|(k, _)| k == key).unwrap_or_else(|| {
            self.queues.push_back((key.to_string(), VecDeque::new()));
            self.queues.len() - 1
        });
        let queue = &mut self.queues[at].1;
        let superseded = coalesce && queue.back().is_some_and(|last| last.coalesce);
        if superseded {
            let older = queue.pop_back().expect("the queue has a last request");
            ticket.covers = older.covers;
            ticket.covers.push(older.id);
            // The superseded request learns it from here: an answer slot of its own.
            self.answers.insert(older.id, None);
        }
        queue.push_back(ticket);
        (id, superseded)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::channel;
    use std::sync::Arc;
    use std::thread::{self, JoinHandle};
    use std::time::{Duration, Instant};

    impl<T> Scheduler<T> {
        /// Requests waiting for their turn or for the answer of the request that superseded them.
        fn waiting(&self) -> usize {
            let state = self.state.lock().unwrap();
            state.queues.iter().map(|(_, q)| q.len()).sum::<usize>() + state.answers.len()
        }
    }

    type Log = Arc<Mutex<Vec<String>>>;

    /// A scheduler kept busy by a job until `release` is dropped, and an empty log.
    struct Occupied {
        scheduler: Arc<Scheduler<String>>,
        log: Log,
        release: std::sync::mpsc::Sender<()>,
        holder: JoinHandle<Turn<String>>,
    }

    fn occupied() -> Occupied {
        let scheduler = Arc::new(Scheduler::new("panicked".to_string()));
        let (release, wait) = channel::<()>();
        let s = scheduler.clone();
        let holder = thread::spawn(move || {
            s.run("holder", false, || {
                let _ = wait.recv();
                "held".to_string()
            })
        });
        let start = Instant::now();
        while !scheduler.state.lock().unwrap().busy {
            assert!(start.elapsed() < Duration::from_secs(10), "the holder never ran");
            thread::yield_now();
        }
        Occupied { scheduler, log: Log::default(), release, holder }
    }

    /// Sends request `name` of `key` from a thread of its own, returning once it waits in the scheduler.
    fn send(
        scheduler: &Arc<Scheduler<String>>,
        log: &Log,
        key: &str,
        name: &str,
        coalesce: bool,
    ) -> JoinHandle<Turn<String>> {
        let before = scheduler.waiting();
        let (s, log, key, name) = (scheduler.clone(), log.clone(), key.to_string(), name.to_string());
        let handle = thread::spawn(move || {
            s.run(&key, coalesce, || {
                log.lock().unwrap().push(name.clone());
                name
            })
        });
        let start = Instant::now();
        // A superseding request counts too: it takes the older one's place and the older one waits for an answer.
        while scheduler.waiting() == before && !handle.is_finished() {
            assert!(start.elapsed() < Duration::from_secs(10), "the request never queued");
            thread::yield_now();
        }
        handle
    }

    #[test]
    fn sessions_are_served_in_turn() {
        let Occupied { scheduler, log, release, holder } = occupied();
        let requests: Vec<_> = [("a", "a1"), ("a", "a2"), ("a", "a3"), ("b", "b1"), ("c", "c1"), ("b", "b2")]
            .iter()
            .map(|(key, name)| send(&scheduler, &log, key, name, false))
            .collect();
        drop(release);
        assert_eq!(holder.join().unwrap(), Turn::Ran("held".into()));
        let turns: Vec<_> = requests.into_iter().map(|r| r.join().unwrap()).collect();
        assert!(turns.iter().all(|t| matches!(t, Turn::Ran(_))));
        // One request per session per round, sessions in the order they first asked.
        assert_eq!(*log.lock().unwrap(), ["a1", "b1", "c1", "a2", "b2", "a3"]);
    }

    #[test]
    fn waiting_deformations_of_a_session_are_answered_with_the_newest() {
        let Occupied { scheduler, log, release, holder } = occupied();
        let a1 = send(&scheduler, &log, "a", "a1", true);
        let b1 = send(&scheduler, &log, "b", "b1", true);
        let a2 = send(&scheduler, &log, "a", "a2", true);
        let a3 = send(&scheduler, &log, "a", "a3", true);
        // An export (not coalescing) is answered by itself and keeps what is before it.
        let export = send(&scheduler, &log, "b", "b-export", false);
        let b2 = send(&scheduler, &log, "b", "b2", true);
        drop(release);
        holder.join().unwrap();
        let got: Vec<_> = [a1, a2, a3, b1, export, b2].into_iter().map(|r| r.join().unwrap()).collect();
        assert_eq!(
            got,
            [
                Turn::Superseded("a3".into()),
                Turn::Superseded("a3".into()),
                Turn::Ran("a3".into()),
                Turn::Ran("b1".into()),
                Turn::Ran("b-export".into()),
                Turn::Ran("b2".into()),
            ]
        );
        assert_eq!(*log.lock().unwrap(), ["a3", "b1", "b-export", "b2"]);
        assert_eq!(scheduler.waiting(), 0);
    }

    #[test]
    fn a_panicking_job_frees_the_turn_and_answers_what_it_superseded() {
        let Occupied { scheduler, log, release, holder } = occupied();
        let a1 = send(&scheduler, &log, "a", "a1", true);
        let s = scheduler.clone();
        let before = scheduler.waiting();
        let a2 = thread::spawn(move || catch_unwind(AssertUnwindSafe(|| s.run("a", true, || panic!("a2 fails")))));
        while scheduler.waiting() == before {
            thread::yield_now();
        }
        let b1 = send(&scheduler, &log, "b", "b1", false);
        drop(release);
        holder.join().unwrap();
        assert_eq!(a1.join().unwrap(), Turn::Superseded("panicked".into()));
        assert!(a2.join().unwrap().is_err(), "the panic goes on in its own thread");
        assert_eq!(b1.join().unwrap(), Turn::Ran("b1".into()));
    }
}
