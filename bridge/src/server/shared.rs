//! What the router and the workers share: the hosted FMU, its catalog, the table of
//! live instances and the turns to open one.

use super::*;

/// Turns to open an instance: at most [`OPENING`] at once.
pub(super) struct Turns {
    pub(super) busy: Mutex<usize>,
    pub(super) freed: std::sync::Condvar,
}

/// One turn; given back when dropped.
pub(super) struct Turn<'a>(&'a Turns);

impl Turns {
    pub(super) fn take(&self, wait: Duration) -> Option<Turn<'_>> {
        let busy = self.busy.lock().unwrap_or_else(|p| p.into_inner());
        let (mut busy, _) = self
            .freed
            .wait_timeout_while(busy, wait, |b| *b >= OPENING)
            .unwrap_or_else(|p| p.into_inner());
        if *busy >= OPENING {
            return None;
        }
        *busy += 1;
        Some(Turn(self))
    }
}

impl Drop for Turn<'_> {
    fn drop(&mut self) {
        *self.0.busy.lock().unwrap_or_else(|p| p.into_inner()) -= 1;
        self.0.freed.notify_one();
    }
}

/// What the workers share.
pub(super) struct Shared {
    pub(super) import: Fmi2Import,
    pub(super) catalog: Catalog,
    pub(super) guid: String,
    pub(super) model_identifier: String,
    pub(super) model_name: String,
    pub(super) opts: ServerOptions,
    pub(super) stats: Arc<ServerStats>,
    /// The live instances, by id.
    pub(super) table: Mutex<HashMap<String, Slot>>,
    /// Instances open or being opened (the `max_instances` count).
    pub(super) count: AtomicU64,
    /// Opens being decoded and instantiated.
    pub(super) turns: Turns,
    pub(super) t0: Instant,
}

impl Shared {
    pub(super) fn now_ms(&self) -> u64 {
        self.t0.elapsed().as_millis() as u64
    }

    pub(super) fn envelope(&self, instance: &str, seq: u64, body: Reply) -> Envelope<Reply> {
        Envelope {
            version: wire::VERSION,
            guid: self.guid.clone(),
            instance: instance.to_string(),
            token: String::new(),
            seq,
            body,
        }
    }

    pub(super) fn refusal(
        &self,
        instance: &str,
        seq: u64,
        kind: ErrorKind,
        m: String,
    ) -> Envelope<Reply> {
        self.envelope(instance, seq, Reply::Error { kind, message: m })
    }

    /// Send a reply, counting and logging refusals.
    pub(super) fn answer(&self, q: &zenoh::query::Query, reply: &Envelope<Reply>, enc: Encoding) {
        if let Reply::Error { kind, message } = &reply.body {
            self.stats.errors.fetch_add(1, Ordering::Relaxed);
            if *kind == ErrorKind::Forbidden {
                self.stats.forbidden.fetch_add(1, Ordering::Relaxed);
            }
            eprintln!(
                "bridge server {}: refused a request on {}: {kind:?}: {}",
                self.opts.name,
                log_text(q.key_expr().as_str()),
                log_text(message)
            );
        }
        if let Err(e) = q
            .reply(q.key_expr().clone(), wire::encode(reply, enc))
            .wait()
        {
            eprintln!("bridge server {}: reply failed: {e}", self.opts.name);
        }
    }

    pub(super) fn free(&self, id: &str, why: &str) {
        let slot = self
            .table
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(id);
        if let Some(s) = slot {
            self.stats.expired.fetch_add(1, Ordering::Relaxed);
            eprintln!(
                "bridge server {}: freed instance {id}: {why}",
                self.opts.name
            );
            let _ = s.tx.try_send(Job::Expire);
        }
    }
}

/// A live instance as the router sees it.
pub(super) struct Slot {
    pub(super) tx: mpsc::SyncSender<Job>,
    /// The last part of the owner's liveliness key `<base>/lease/<id>/<lease>`: a
    /// second secret of the Open's reply, so no one who has not been told it can
    /// declare (and undeclare) that key to free the instance.
    pub(super) lease: String,
    /// When its last request arrived (ms since the server started).
    pub(super) active: Arc<AtomicU64>,
    /// Bytes of the frames waiting for the worker.
    pub(super) queued: Arc<AtomicU64>,
    /// The owner's secret: a frame without it is refused before it is queued.
    pub(super) token: String,
    /// The worker's [`super::worker::Worker::overtaken`]: raised by an owner's Close
    /// (to every step) or Reset (to the steps before it) as the router queues it.
    pub(super) overtaken: Arc<AtomicU64>,
}

pub(super) enum Job {
    Request(zenoh::query::Query, Vec<u8>),
    Expire,
}

/// An FMU instance moved to its worker thread. The FMI 2.0 functions of one instance
/// are only ever called from that thread, one call at a time; different instances run
/// on different threads, as FMI 3 requires of every FMU and this project's FMUs allow.
pub(super) struct Owned(pub(super) InstanceCS);
// SAFETY: see above; the instance holds its own handle of the library.
unsafe impl Send for Owned {}
