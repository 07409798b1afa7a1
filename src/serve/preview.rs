//! Drag previews: a solver thread per session keeps the refinement's factorisation while the handle set stays
//! the same (a drag changes only the targets), so a preview costs the refinement's iterations alone. The
//! result is [`Canonical::finish`]'s, bit for bit: the same solver, built once instead of per request.

use std::sync::mpsc::{channel, Receiver, SendError, Sender};
use std::sync::{Arc, Mutex};

use nsdp_geom::{Arap, ArapOptions, Point3};

use crate::error::Error;
use crate::handles::VertexHandles;
use crate::pipeline::{Canonical, Deformation};
use crate::refine::{arap_solve, handle_mask, Refine};

/// One refinement for the solver thread: the handles (targets and rotations per vertex), the prediction y
/// (model space), where to answer.
struct Job {
    handles: VertexHandles,
    y: Vec<Point3>,
    reply: Sender<Result<Vec<Point3>, Error>>,
}

/// The preview solver of one session.
pub(crate) struct Previewer {
    canonical: Arc<Canonical>,
    refine: Refine,
    /// The solver thread's queue; `None` until the first preview.
    jobs: Mutex<Option<Sender<Job>>>,
}

impl Previewer {
    pub(crate) fn new(canonical: Arc<Canonical>, refine: Refine) -> Previewer {
        Previewer { canonical, refine, jobs: Mutex::new(None) }
    }

    /// `y` (model space) refined toward `handles`: what `canonical.finish(handles, y, refine)` returns.
    pub(crate) fn finish(&self, handles: &VertexHandles, y: Vec<Point3>) -> Result<Deformation, Error> {
        let before = handles.miss(&y);
        let x = match self.refine {
            Refine::None => y,
            Refine::Arap { .. } => self.solve(handles.clone(), y)?,
        };
        let after = handles.miss(&x);
        Ok(Deformation { vertices: self.canonical.to_model().inverse_all(&x), before, after })
    }

    fn solve(&self, handles: VertexHandles, y: Vec<Point3>) -> Result<Vec<Point3>, Error> {
        let (reply, answer) = channel();
        {
            let mut jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner());
            let sender = jobs.get_or_insert_with(|| self.spawn());
            if let Err(SendError(job)) = sender.send(Job { handles, y, reply }) {
                // The thread is gone (it panicked on an earlier job): a new one.
                let fresh = self.spawn();
                let _ = fresh.send(job);
                *jobs = Some(fresh);
            }
        }
        answer.recv().map_err(|_| Error::Internal("the preview solver stopped".into()))?
    }

    fn spawn(&self) -> Sender<Job> {
        let (sender, jobs) = channel();
        let (canonical, refine) = (self.canonical.clone(), self.refine);
        // Ends when the session (and with it the sender) is dropped.
        let _ = std::thread::Builder::new().name("nsdp-preview".into()).spawn(move || serve(&canonical, refine, jobs));
        sender
    }
}

fn serve(canonical: &Canonical, refine: Refine, jobs: Receiver<Job>) {
    let Refine::Arap { lambda, iterations, energy } = refine else { return };
    let surface = canonical.surface_for(refine);
    let mut solver: Option<(Vec<bool>, Arap<'_>)> = None;
    let internal = |e: nsdp_geom::GeomError| Error::Internal(e.to_string());
    while let Ok(job) = jobs.recv() {
        let mask = handle_mask(&job.handles);
        if solver.as_ref().is_none_or(|(m, _)| *m != mask) {
            solver = match Arap::with_options(surface, &mask, lambda, ArapOptions { energy, ..ArapOptions::default() })
            {
                Ok(arap) => Some((mask, arap)),
                Err(e) => {
                    let _ = job.reply.send(Err(internal(e)));
                    None
                }
            };
        }
        if let Some((_, arap)) = &solver {
            let _ = job.reply.send(arap_solve(arap, &job.handles, Some(&job.y), iterations));
        }
    }
}
