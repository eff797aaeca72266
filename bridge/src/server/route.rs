//! The serving thread's part: route each request by its key.

use super::*;
use crate::wire::BodyTag;

/// The serving thread's whole part of a request: look at its key and size, answer a
/// ping, start an instance's worker, or queue the frame for its instance's worker.
pub(super) fn route(
    shared: &Arc<Shared>,
    base: &str,
    query: zenoh::query::Query,
    workers: &Mutex<Vec<JoinHandle<()>>>,
) {
    shared.stats.requests.fetch_add(1, Ordering::Relaxed);
    let key = query.key_expr().as_str().to_string();
    let bytes = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let enc = wire::encoding_of(&bytes);
    // A refusal echoes the seq of the frame's header (bounded to read: see wire::header).
    let no = |kind, m: String| {
        let r = shared.refusal("", wire::seq_hint(&bytes), kind, m);
        shared.answer(&query, &r, enc)
    };
    if bytes.len() > shared.opts.limits.max_frame {
        // Refused by its size before it is read: seq 0.
        let m = format!(
            "a frame of {} bytes, at most {}",
            bytes.len(),
            shared.opts.limits.max_frame
        );
        return shared.answer(&query, &shared.refusal("", 0, ErrorKind::Limit, m), enc);
    }
    let rest = key
        .strip_prefix(base)
        .and_then(|r| r.strip_prefix('/'))
        .unwrap_or("");
    match rest {
        "ping" => {
            let reply = match wire::decode::<Request>(&bytes) {
                Ok((_, env)) if matches!(env.body, Request::Ping) => shared.envelope(
                    &env.instance,
                    env.seq,
                    Reply::Pong {
                        model_identifier: shared.model_identifier.clone(),
                        model_name: shared.model_name.clone(),
                    },
                ),
                Ok((_, env)) => shared.refusal(
                    &env.instance,
                    env.seq,
                    ErrorKind::Malformed,
                    "the `ping` key takes Ping only".into(),
                ),
                Err(e) => shared.refusal("", wire::seq_hint(&bytes), e.kind, e.message),
            };
            shared.answer(&query, &reply, enc);
        }
        "open" => {
            let max = shared.opts.limits.max_instances as u64;
            if shared.count.fetch_add(1, Ordering::SeqCst) >= max {
                shared.count.fetch_sub(1, Ordering::SeqCst);
                return no(
                    ErrorKind::Limit,
                    format!("{max} instances open, the server's limit (--max-instances)"),
                );
            }
            let id = match secret() {
                Ok(id) => id,
                Err(e) => {
                    shared.count.fetch_sub(1, Ordering::SeqCst);
                    return no(ErrorKind::Fmu, format!("{e:#}"));
                }
            };
            let sh = shared.clone();
            match std::thread::Builder::new()
                .name(format!("bridge-{}", &id[..8]))
                .spawn(move || Worker::open(sh, id, query, bytes))
            {
                Ok(h) => workers.lock().unwrap_or_else(|p| p.into_inner()).push(h),
                Err(e) => {
                    shared.count.fetch_sub(1, Ordering::SeqCst);
                    eprintln!("bridge server: no thread for an instance: {e}");
                }
            }
        }
        id if is_instance_key(id) => {
            let slot = shared
                .table
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get(id)
                .map(|s| {
                    (
                        s.tx.clone(),
                        s.queued.clone(),
                        s.token.clone(),
                        s.overtaken.clone(),
                    )
                });
            // Refused here, the reply still echoes the key's instance and the frame's
            // sequence number (read from its header only).
            let to = |kind, m: String| {
                let r = shared.refusal(id, wire::seq_hint(&bytes), kind, m);
                shared.answer(&query, &r, enc)
            };
            let Some((tx, queued, token, overtaken)) = slot else {
                return to(
                    ErrorKind::NoInstance,
                    format!("no instance {id} on this server (closed, expired, or the server restarted)"),
                );
            };
            // The owner's token before anything else: another client's frames never
            // take the owner's queue or its worker's time (nor renew its lease). The
            // header is read without the body, in time bounded by the header.
            let h = match wire::header(&bytes) {
                Err(e) => return to(e.kind, e.message),
                Ok(h) if !same_secret(&h.token, &token) => {
                    return to(
                        ErrorKind::Forbidden,
                        format!("instance {id} belongs to another client (wrong token)"),
                    )
                }
                Ok(h) => h,
            };
            // The owner's Close or Reset overtakes the steps queued before it: they are
            // answered Stale without running, so the Close is answered at once rather
            // than after the queue. The header's body tag says which it is.
            if h.guid == shared.guid && h.instance == id {
                match h.body {
                    Some(BodyTag::Close) => {
                        overtaken.fetch_max(u64::MAX, Ordering::SeqCst);
                    }
                    Some(BodyTag::Reset) => {
                        overtaken.fetch_max(h.seq, Ordering::SeqCst);
                    }
                    _ => {}
                }
            }
            let n = bytes.len() as u64;
            if queued.fetch_add(n, Ordering::Relaxed) + n > QUEUE_BYTES as u64 {
                queued.fetch_sub(n, Ordering::Relaxed);
                return to(
                    ErrorKind::Limit,
                    format!("{QUEUE_BYTES} bytes already queued for instance {id}"),
                );
            }
            match tx.try_send(Job::Request(query, bytes)) {
                Ok(()) => {}
                Err(mpsc::TrySendError::Full(Job::Request(q, b))) => {
                    queued.fetch_sub(b.len() as u64, Ordering::Relaxed);
                    shared.answer(
                    &q,
                    &shared.refusal(
                        id,
                        wire::seq_hint(&b),
                        ErrorKind::Limit,
                        format!("{QUEUE} requests already queued for instance {id}"),
                    ),
                    enc,
                    )
                }
                Err(mpsc::TrySendError::Disconnected(Job::Request(q, b))) => shared.answer(
                    &q,
                    &shared.refusal(
                        id,
                        wire::seq_hint(&b),
                        ErrorKind::NoInstance,
                        format!("instance {id} was just freed"),
                    ),
                    enc,
                ),
                Err(_) => {}
            }
        }
        _ => no(
            ErrorKind::Malformed,
            format!("key {key:?} names nothing this server serves (ping, open, or an instance id of 32 hex digits)"),
        ),
    }
}
