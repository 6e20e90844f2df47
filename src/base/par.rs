//! The crate's one way of running work in parallel: persistent worker pools (rayon thread
//! pools) created once and reused, never threads spawned per call. A [`Pool`] runs work
//! beside its caller ([`Pool::join`]: one closure on the calling thread, the other on a worker)
//! or over an index range ([`Pool::map`], [`Pool::for_each_chunk_mut`]); [`shared`] is the
//! crate-wide pool of one plain thread per core for batch work (rendering, regions). Workers
//! can be pinned to cores and given SCHED_FIFO when they start ([`PoolConfig`]), with the
//! outcome kept in words ([`RtStatus`]).

use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// Errors of the parallel facility.
#[derive(Debug, thiserror::Error)]
pub enum ParError {
    /// The pool's worker threads could not be started.
    #[error("cannot start the {name} worker pool: {detail}")]
    Start {
        /// Pool name.
        name: String,
        /// What the OS or rayon said.
        detail: String,
    },
    /// Work run on a worker panicked.
    #[error("work on the {name} worker panicked")]
    Panicked {
        /// Pool name.
        name: String,
    },
}

/// What a thread got of its real-time request: each field says what happened in words.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RtStatus {
    /// Pinning outcome (`pinned to core 1` or why not).
    pub affinity: String,
    /// Scheduling outcome (`SCHED_FIFO priority 50` or why not).
    pub scheduling: String,
}

impl RtStatus {
    /// True if something was asked for and refused (not pinned or no SCHED_FIFO).
    pub fn refused(&self) -> bool {
        self.affinity.starts_with("not pinned:") || self.scheduling.contains("not permitted")
    }
}

/// Pins the calling thread to `core`.
pub fn pin_current_thread(core: usize) -> Result<(), String> {
    let ncpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    if core >= libc::CPU_SETSIZE as usize {
        return Err(format!("core {core} is beyond CPU_SETSIZE"));
    }
    // SAFETY: cpu_set_t is a plain bit set; zeroed is its empty value, CPU_SET writes inside it
    // (core < CPU_SETSIZE checked above), and sched_setaffinity(0, ..) reads it for this thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "sched_setaffinity(core {core} of {ncpu}) failed: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Asks for SCHED_FIFO at `priority` (1..=99) for the calling thread.
pub fn request_fifo(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is always valid for the calling thread and `param` outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_FIFO priority {priority} not permitted ({}); running at normal priority \
             (grant CAP_SYS_NICE or an rtprio limit to get it)",
            std::io::Error::from_raw_os_error(rc)
        ))
    }
}

/// Pins the calling thread (if `core` is given) and asks for SCHED_FIFO (if `fifo_priority` is).
pub fn make_realtime(core: Option<usize>, fifo_priority: Option<i32>) -> RtStatus {
    let affinity = match core {
        None => "not pinned (not asked)".to_string(),
        Some(c) => match pin_current_thread(c) {
            Ok(()) => format!("pinned to core {c}"),
            Err(e) => format!("not pinned: {e}"),
        },
    };
    let scheduling = match fifo_priority {
        None => "normal scheduling (SCHED_FIFO not asked)".to_string(),
        Some(p) => match request_fifo(p) {
            Ok(()) => format!("SCHED_FIFO priority {p}"),
            Err(e) => e,
        },
    };
    RtStatus {
        affinity,
        scheduling,
    }
}

/// How a pool's workers are made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PoolConfig {
    /// Thread name prefix (workers are `<name>-0`, `<name>-1`, ...).
    pub name: String,
    /// Worker threads (at least 1).
    pub workers: usize,
    /// Cores to pin the workers to, worker k to `cores[k % len]` (empty: not pinned).
    pub cores: Vec<usize>,
    /// SCHED_FIFO priority for the workers (None: normal scheduling).
    pub fifo_priority: Option<i32>,
}

impl PoolConfig {
    /// `workers` plain threads (not pinned, normal scheduling).
    pub fn plain(name: &str, workers: usize) -> PoolConfig {
        PoolConfig {
            name: name.to_string(),
            workers,
            cores: Vec::new(),
            fifo_priority: None,
        }
    }
}

/// A persistent pool of worker threads, started once (see the module doc).
pub struct Pool {
    inner: rayon::ThreadPool,
    config: PoolConfig,
    started: Arc<AtomicUsize>,
    rt: Arc<Mutex<Vec<Option<RtStatus>>>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("config", &self.config)
            .field("started", &self.started.load(Ordering::Relaxed))
            .finish()
    }
}

impl Pool {
    /// Starts the pool's workers (pinned and SCHED_FIFO as configured, each on its start).
    pub fn new(config: PoolConfig) -> Result<Pool, ParError> {
        let workers = config.workers.max(1);
        let started = Arc::new(AtomicUsize::new(0));
        let rt = Arc::new(Mutex::new(vec![None; workers]));
        let asks_rt = !config.cores.is_empty() || config.fifo_priority.is_some();
        let (cores, fifo) = (config.cores.clone(), config.fifo_priority);
        let name = config.name.clone();
        let (st, rts) = (started.clone(), rt.clone());
        let inner = rayon::ThreadPoolBuilder::new()
            .num_threads(workers)
            .thread_name(move |k| format!("{name}-{k}"))
            .start_handler(move |k| {
                if asks_rt {
                    let core = (!cores.is_empty()).then(|| cores[k % cores.len()]);
                    let status = make_realtime(core, fifo);
                    if let Ok(mut v) = rts.lock() {
                        if let Some(slot) = v.get_mut(k) {
                            *slot = Some(status);
                        }
                    }
                }
                st.fetch_add(1, Ordering::SeqCst);
            })
            .build()
            .map_err(|e| ParError::Start {
                name: config.name.clone(),
                detail: e.to_string(),
            })?;
        Ok(Pool {
            inner,
            config: PoolConfig { workers, ..config },
            started,
            rt,
        })
    }

    /// The configuration the pool was made with.
    pub fn config(&self) -> &PoolConfig {
        &self.config
    }

    /// Worker threads of the pool.
    pub fn workers(&self) -> usize {
        self.config.workers
    }

    /// Worker threads started so far (each exactly once over the pool's life).
    pub fn threads_started(&self) -> usize {
        self.started.load(Ordering::SeqCst)
    }

    /// Real-time outcome per worker (None where none was asked or it has not started yet).
    pub fn rt_status(&self) -> Vec<Option<RtStatus>> {
        self.rt.lock().map(|v| v.clone()).unwrap_or_default()
    }

    /// Waits (at most `timeout`) until every worker has started and applied its real-time
    /// request; true if they all did.
    pub fn wait_started(&self, timeout: std::time::Duration) -> bool {
        let t0 = std::time::Instant::now();
        while self.threads_started() < self.config.workers {
            if t0.elapsed() > timeout {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
        true
    }

    /// Runs `a` on the calling thread and `b` on a worker at the same time; both results, or
    /// an error in place of `b`'s if it panicked (a panic of `a` propagates as usual).
    pub fn join<A, B, RA, RB>(&self, a: A, b: B) -> (RA, Result<RB, ParError>)
    where
        A: FnOnce() -> RA,
        B: FnOnce() -> RB + Send,
        RB: Send,
    {
        let mut rb = None;
        let ra = self.inner.in_place_scope(|s| {
            s.spawn(|_| {
                rb = Some(std::panic::catch_unwind(std::panic::AssertUnwindSafe(b)));
            });
            a()
        });
        let rb = match rb {
            Some(Ok(v)) => Ok(v),
            _ => Err(ParError::Panicked {
                name: self.config.name.clone(),
            }),
        };
        (ra, rb)
    }

    /// `f(0) .. f(n - 1)` computed on the pool's workers (the caller waits), in order.
    pub fn map<T, F>(&self, n: usize, f: F) -> Vec<T>
    where
        T: Send,
        F: Fn(usize) -> T + Sync + Send,
    {
        self.inner
            .install(|| (0..n).into_par_iter().map(&f).collect())
    }

    /// `f(k, chunk)` for each `chunk_len`-long chunk k of `data`, on the pool's workers.
    pub fn for_each_chunk_mut<T, F>(&self, data: &mut [T], chunk_len: usize, f: F)
    where
        T: Send,
        F: Fn(usize, &mut [T]) + Sync + Send,
    {
        let chunk_len = chunk_len.max(1);
        self.inner.install(|| {
            data.par_chunks_mut(chunk_len)
                .enumerate()
                .for_each(|(k, c)| f(k, c))
        });
    }
}

/// The crate-wide pool for batch work: one plain worker per core, started on first use (None
/// if its threads could not be started; callers then run serially).
pub fn shared() -> Option<&'static Pool> {
    static SHARED: OnceLock<Option<Pool>> = OnceLock::new();
    SHARED
        .get_or_init(|| {
            let n = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1);
            Pool::new(PoolConfig::plain("tg-par", n)).ok()
        })
        .as_ref()
}

/// `f(0) .. f(n - 1)` in order: on the [`shared`] pool, or on the calling thread if
/// `serial` or the pool is not available.
pub fn map<T, F>(n: usize, serial: bool, f: F) -> Vec<T>
where
    T: Send,
    F: Fn(usize) -> T + Sync + Send,
{
    match shared() {
        Some(pool) if !serial && n > 1 => pool.map(n, f),
        _ => (0..n).map(f).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn join_runs_both_sides_and_on_a_worker() {
        let pool = Pool::new(PoolConfig::plain("t-join", 1)).expect("pool");
        let caller = std::thread::current().id();
        let (a, b) = pool.join(
            || (std::thread::current().id(), 2 + 2),
            || (std::thread::current().id(), 3 * 3),
        );
        let b = b.expect("b ran");
        assert_eq!((a.1, b.1), (4, 9));
        assert_eq!(a.0, caller);
        assert_ne!(b.0, caller, "b ran on the pool's worker");
        assert_eq!(pool.threads_started(), 1);
    }

    #[test]
    fn join_borrows_and_the_worker_is_made_once() {
        let pool = Pool::new(PoolConfig::plain("t-once", 1)).expect("pool");
        let mut left = [0u32; 16];
        let mut right = [0u32; 16];
        for k in 0..200u32 {
            let (_, r) = pool.join(
                || left.iter_mut().for_each(|v| *v += k),
                || right.iter_mut().for_each(|v| *v += 2 * k),
            );
            r.expect("right side ran");
        }
        let s: u32 = (0..200).sum();
        assert!(left.iter().all(|&v| v == s));
        assert!(right.iter().all(|&v| v == 2 * s));
        assert_eq!(pool.threads_started(), 1, "one worker over 200 joins");
    }

    #[test]
    fn a_panic_on_the_worker_is_an_error_not_a_crash() {
        let pool = Pool::new(PoolConfig::plain("t-panic", 1)).expect("pool");
        let (a, b) = pool.join(|| 1, || -> u32 { panic!("deliberate") });
        assert_eq!(a, 1);
        assert!(matches!(b, Err(ParError::Panicked { .. })), "{b:?}");
        // The pool still works afterwards.
        let (_, b) = pool.join(|| (), || 5);
        assert_eq!(b.expect("works again"), 5);
    }

    #[test]
    fn map_keeps_the_order_and_chunks_cover_the_slice() {
        let v = map(1000, false, |i| i * i);
        assert_eq!(v.len(), 1000);
        assert!(v.iter().enumerate().all(|(i, &x)| x == i * i));
        assert_eq!(map(5, true, |i| i + 1), vec![1, 2, 3, 4, 5]);
        let pool = Pool::new(PoolConfig::plain("t-chunks", 2)).expect("pool");
        let mut data = vec![0usize; 103];
        pool.for_each_chunk_mut(&mut data, 10, |k, c| c.iter_mut().for_each(|x| *x = k));
        assert!(data.iter().enumerate().all(|(i, &k)| k == i / 10));
    }

    #[test]
    fn pinned_workers_report_what_they_got() {
        let pool = Pool::new(PoolConfig {
            name: "t-pin".into(),
            workers: 1,
            cores: vec![0],
            fifo_priority: None,
        })
        .expect("pool");
        assert!(pool.wait_started(std::time::Duration::from_secs(5)));
        let st = pool.rt_status();
        let s = st[0]
            .as_ref()
            .expect("the worker reported its real-time outcome");
        assert!(
            s.affinity == "pinned to core 0" || s.affinity.starts_with("not pinned:"),
            "{s:?}"
        );
        assert!(s.scheduling.contains("not asked"), "{s:?}");
    }
}
