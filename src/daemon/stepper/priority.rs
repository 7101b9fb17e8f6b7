//! The stepping thread's scheduling class: ordinary, or real-time FIFO where the OS allows it.

use crate::daemon::config::Priority;

/// Puts the calling thread in `priority`'s scheduling class. An error says why the OS refused
/// (the thread then stays as it was).
pub fn apply_to_current_thread(priority: Priority) -> Result<(), String> {
    match priority {
        Priority::Normal => Ok(()),
        Priority::Realtime => realtime(),
    }
}

/// The FIFO priority used: low among real-time ones (1..=99), above every ordinary thread.
pub const REALTIME_PRIORITY: i32 = 10;

#[cfg(target_os = "linux")]
fn realtime() -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: REALTIME_PRIORITY,
    };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param for the call.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_FIFO refused: {} (needs root or CAP_SYS_NICE)",
            std::io::Error::last_os_error()
        ))
    }
}

#[cfg(not(target_os = "linux"))]
fn realtime() -> Result<(), String> {
    Err("real-time scheduling is only supported on Linux".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_changes_nothing() {
        assert_eq!(apply_to_current_thread(Priority::Normal), Ok(()));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn realtime_is_fifo_when_allowed_and_a_clear_error_when_not() {
        let handle = std::thread::spawn(|| {
            let result = apply_to_current_thread(Priority::Realtime);
            // SAFETY: querying the calling thread's policy has no preconditions.
            let policy = unsafe { libc::sched_getscheduler(0) };
            (result, policy)
        });
        let (result, policy) = handle.join().expect("thread");
        match result {
            Ok(()) => assert_eq!(policy, libc::SCHED_FIFO),
            Err(e) => {
                assert!(e.contains("SCHED_FIFO refused"), "{e}");
                assert_eq!(policy, libc::SCHED_OTHER, "unchanged on refusal");
            }
        }
    }
}
