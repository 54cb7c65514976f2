//! The core's timers (quinn-proto's `timer.rs`): one deadline per duty, on the host clock of the
//! `now` the caller passes, so that [`super::companion::Companion::poll_timeout`] is their minimum.

/// The duties that wait for a time rather than for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timer {
    /// Work left over from a frame (the network's window update), due at once: the caller sends
    /// what the frame produced first.
    Deferred,
    /// Our HEARTBEAT, once a second.
    Heartbeat,
    /// Stream and origin requests while they are unanswered.
    Request,
    /// The EKF origin told again to a rebooted autopilot until it echoes it.
    Origin,
    /// The autopilot silent for `link.silence_timeout_s`.
    Silence,
    /// The periodic health snapshot.
    Health,
}

impl Timer {
    const ALL: [Timer; 6] = [
        Timer::Deferred,
        Timer::Heartbeat,
        Timer::Request,
        Timer::Origin,
        Timer::Silence,
        Timer::Health,
    ];
}

/// A deadline per [`Timer`], s of host time (`None`: not armed).
#[derive(Debug, Clone, Copy, Default)]
pub struct TimerTable {
    at: [Option<f64>; Timer::ALL.len()],
}

impl TimerTable {
    pub fn set(&mut self, timer: Timer, at: f64) {
        self.at[timer as usize] = Some(at);
    }
    /// Arm `timer` `delay` after `now`, and never at `now` itself (a delay lost in rounding
    /// would leave it due for ever).
    pub fn set_after(&mut self, timer: Timer, now: f64, delay: f64) {
        self.set(timer, (now + delay).max(now.next_up()));
    }
    pub fn stop(&mut self, timer: Timer) {
        self.at[timer as usize] = None;
    }
    pub fn get(&self, timer: Timer) -> Option<f64> {
        self.at[timer as usize]
    }
    /// The earliest deadline.
    pub fn next(&self) -> Option<f64> {
        self.at.iter().flatten().copied().reduce(f64::min)
    }
    /// Disarm and return whether `timer` is due at `now`.
    pub fn expire(&mut self, timer: Timer, now: f64) -> bool {
        let due = self.get(timer).is_some_and(|t| t <= now);
        if due {
            self.stop(timer);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_next_deadline_is_the_earliest_armed_one_and_expiry_disarms() {
        let mut t = TimerTable::default();
        assert_eq!(t.next(), None);
        t.set(Timer::Health, 10.0);
        t.set(Timer::Heartbeat, 1.0);
        assert_eq!(t.next(), Some(1.0));
        assert!(!t.expire(Timer::Heartbeat, 0.5));
        assert!(t.expire(Timer::Heartbeat, 1.0));
        assert!(!t.expire(Timer::Heartbeat, 2.0), "disarmed");
        assert_eq!(t.next(), Some(10.0));
        t.stop(Timer::Health);
        assert_eq!(t.next(), None);
        t.set_after(Timer::Health, 0.01, 1e-320);
        assert!(t.next().is_some_and(|n| n > 0.01), "a fuzz finding");
    }
}
