//! Secrets and leases: the tokens an Open hands out, and the two ways an instance is
//! freed without a Close (its owner's liveliness token gone, or no request for the
//! lease).

use super::*;

/// 128 bits from the operating system's generator, as 32 hex digits.
pub(super) fn secret() -> Result<String> {
    let mut b = [0u8; 16];
    getrandom::fill(&mut b).map_err(|e| anyhow!("the system's random generator: {e}"))?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Whether a liveliness query's replies hold a token on exactly `key`, waiting at most
/// 400 ms and reading at most 64 replies. A token on a wildcard (`lease/**`, declared
/// by any session) intersects every key and answers every query: it must not keep
/// another's instance alive.
pub(super) fn token_on_exactly(
    replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
    key: &str,
) -> bool {
    let deadline = Instant::now() + Duration::from_millis(400);
    for _ in 0..64 {
        let left = deadline.saturating_duration_since(Instant::now());
        match replies.recv_timeout(left) {
            Ok(Some(r)) => {
                if r.result().is_ok_and(|s| s.key_expr().as_str() == key) {
                    return true;
                }
            }
            _ => return false,
        }
    }
    false
}

/// Compare secrets in time independent of where they differ.
pub(super) fn same_secret(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

pub(super) fn is_instance_key(s: &str) -> bool {
    s.len() == 32
        && s.bytes()
            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
}

/// The owners' sessions that went away: free their instances once zenoh confirms that
/// no token of that key remains (another session declaring the same key cannot free
/// an instance it does not own).
pub(super) fn sweep_liveliness(
    shared: &Shared,
    session: &zenoh::Session,
    leases: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) {
    while let Ok(Some(sample)) = leases.try_recv() {
        if sample.kind() != zenoh::sample::SampleKind::Delete {
            continue;
        }
        let key = sample.key_expr().as_str().to_string();
        let mut parts = key.rsplit('/');
        let (tag, id) = (
            parts.next().unwrap_or("").to_string(),
            parts.next().unwrap_or("").to_string(),
        );
        // Only the key the owner was told frees it: another session's token (a
        // guessed tag, or the bare id) going away is no news of the owner.
        let owners = shared
            .table
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&id)
            .is_some_and(|s| same_secret(&s.lease, &tag));
        if !owners {
            continue;
        }
        let alive = session
            .liveliness()
            .get(&key)
            .timeout(Duration::from_millis(200))
            .wait()
            .ok()
            .is_some_and(|replies| token_on_exactly(&replies, &key));
        if !alive {
            shared.free(&id, "its client's session ended (liveliness token gone)");
        }
    }
}

/// Free the instances without a request for `lease`.
pub(super) fn sweep_idle(shared: &Shared, lease: Duration) {
    let lease_ms = lease.as_millis() as u64;
    let now = shared.now_ms();
    let idle: Vec<String> = shared
        .table
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .iter()
        .filter(|(_, s)| now.saturating_sub(s.active.load(Ordering::Relaxed)) > lease_ms)
        .map(|(id, _)| id.clone())
        .collect();
    for id in idle {
        shared.free(&id, &format!("no request for the lease of {:?}", lease));
    }
}
