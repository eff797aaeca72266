//! The hosted FMU's own words for a refusal: what it sends its logger while serving a
//! request, kept per thread (each instance has its worker thread, and an FMU logs on
//! the thread that called it), so a remote client hears why a call failed ("history
//! 10 s at 2000 Hz is 20000 samples: at most 4000") and not a bare "Error".
//!
//! The host process feeds [`record`] from its logger (armc's `fmu_log`); a server
//! calls [`clear`] before a request and [`explain`] on an FMU's refusal.

use std::cell::RefCell;

/// The most messages kept for one request, and the characters kept of each.
pub const KEEP: usize = 4;
pub const CHARS: usize = 400;

thread_local! {
    static SEEN: RefCell<Vec<String>> = const { RefCell::new(Vec::new()) };
}

/// A warning or error the FMU logged on this thread.
pub fn record(message: &str) {
    SEEN.with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < KEEP {
            let mut m: String = message.chars().take(CHARS).collect();
            if m.len() < message.len() {
                m.push_str("...");
            }
            s.push(m);
        }
    });
}

/// Forget what was logged before (call before serving a request).
pub fn clear() {
    SEEN.with(|s| s.borrow_mut().clear());
}

/// `m` with what the FMU logged since [`clear`] (and forget it).
pub fn explain(m: String) -> String {
    let said = SEEN.with(|s| std::mem::take(&mut *s.borrow_mut()));
    if said.is_empty() {
        m
    } else {
        format!("{m}; the FMU said: {}", said.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_carries_what_this_thread_logged_and_no_more() {
        clear();
        record("history 10 s at 2000 Hz is 20000 samples: at most 4000");
        std::thread::spawn(|| record("another instance's trouble"))
            .join()
            .unwrap();
        let m = explain("fmi2ExitInitializationMode: Error".into());
        assert_eq!(
            m,
            "fmi2ExitInitializationMode: Error; the FMU said: history 10 s at 2000 Hz is \
             20000 samples: at most 4000"
        );
        assert_eq!(explain("again".into()), "again");
        for _ in 0..10 {
            record(&"x".repeat(1000));
        }
        let m = explain(String::new());
        assert_eq!(m.matches("; ").count(), KEEP - 1 + 1);
        assert!(m.len() < KEEP * (CHARS + 10) + 20);
    }
}
