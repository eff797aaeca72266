//! Independent closed-loop runs on all cores. Each run loads its own FMU instances
//! (the importer unpacks each into a folder of its own) and shares nothing with the
//! others, so the figures are those of the runs one after another, bit for bit; only
//! the wall-clock column changes.

use anyhow::Result;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Runs at once when `--jobs` is not given: one per core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `f` over `jobs` on at most `workers` threads; the results in the jobs' order, or the
/// error of the first job (in that order) that failed.
pub fn map<J: Sync, R: Send>(
    jobs: &[J],
    workers: usize,
    f: impl Fn(&J) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let workers = workers.clamp(1, jobs.len().max(1));
    if workers == 1 {
        return jobs.iter().map(&f).collect();
    }
    let next = AtomicUsize::new(0);
    let done: Vec<Mutex<Option<Result<R>>>> = jobs.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                let r = f(job);
                let failed = r.is_err();
                *done[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                if failed {
                    // The jobs after it are not started (their results would be dropped).
                    next.store(jobs.len(), Ordering::Relaxed);
                }
            });
        }
    });
    let mut out = Vec::with_capacity(jobs.len());
    for d in done {
        match d.into_inner().unwrap_or_else(|e| e.into_inner()) {
            Some(r) => out.push(r?),
            None => anyhow::bail!("a run was not started after an earlier one failed"),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_keep_the_jobs_order_and_the_first_error_wins() {
        let jobs: Vec<u64> = (0..50).collect();
        let got = map(&jobs, 4, |j| Ok(j * j)).unwrap();
        assert_eq!(got, jobs.iter().map(|j| j * j).collect::<Vec<_>>());
        let e = map(&jobs, 3, |&j| {
            if j == 7 || j == 30 {
                anyhow::bail!("job {j}")
            }
            Ok(j)
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "job 7");
        assert_eq!(map(&Vec::<u8>::new(), 4, |_| Ok(())).unwrap().len(), 0);
    }
}
