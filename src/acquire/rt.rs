//! Real-time setup of the processing thread: CPU pinning and SCHED_FIFO where permitted.

/// What the processing thread got: each field says what happened in words.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RtStatus {
    /// Pinning outcome (`pinned to core 1` or why not).
    pub affinity: String,
    /// Scheduling outcome (`SCHED_FIFO priority 50` or why not).
    pub scheduling: String,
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
