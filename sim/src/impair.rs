//! The faulty link from the autopilot to the daemon, sans-IO: frames go in with the replay time
//! they leave the autopilot, and come out in delivery order at the replay time they arrive, lost,
//! late, reordered or twice as [`LinkFaults`] and the link-drop windows say. The same type serves
//! real-time and lockstep replays, so both see the same faults.
//!
//! Draws come from the library's documented generator ([`mqnav::eval::gnss_sim::NoiseStream`]) seeded from
//! a string naming the run, so a scenario is repeatable bit for bit; each frame consumes the same
//! number of draws whatever the outcome, so changing one rate does not reshuffle the others.
//! Two lanes with their own draws: the autopilot's streams, and its replies to the daemon. The
//! daemon may re-send requests on its own wall clock; those replies must not shift the faults of
//! the streams, which are what a run is scored on.

use crate::scenario::{LinkFaults, Window};
use mqnav::eval::gnss_sim::NoiseStream;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    pub submitted: u64,
    pub delivered: u64,
    pub lost: u64,
    /// Frames that met a link drop.
    pub dropped_link_down: u64,
    pub duplicated: u64,
    pub reordered: u64,
}

/// Which traffic a frame belongs to (each lane draws its own faults).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// The autopilot's own streams (IMU, GNSS, attitude, heartbeat).
    Streams = 0,
    /// Its answers to the daemon (ACKs, requested messages).
    Replies = 1,
}

#[derive(Debug)]
struct LaneState {
    rng: NoiseStream,
    last_delivery: f64,
    /// A frame held back to go after the next one, with the id of its release timer.
    held: Option<(u64, Vec<u8>)>,
}

#[derive(Debug)]
pub struct Impairment {
    faults: LinkFaults,
    /// Link-drop windows in replay time (absolute).
    drops: Vec<(f64, f64)>,
    lanes: [LaneState; 2],
    /// Pending frames by (delivery time in ns, submission order).
    queue: BTreeMap<(i64, u64), Vec<u8>>,
    order: u64,
    stats: LinkStats,
    /// Faults that change over the run: (absolute replay time from which they apply, faults),
    /// in time order; before the first entry `faults` applies.
    schedule: Vec<(f64, LinkFaults)>,
}

/// Release a held frame this long after its submission even if nothing follows it, s.
const HOLD_MAX_S: f64 = 0.1;

impl Impairment {
    /// `t0`: replay start (the windows are relative to it); `seed`: names the run.
    pub fn new(faults: LinkFaults, drops: &[Window], t0: f64, seed: &str) -> Self {
        let lane = |name: &str| LaneState {
            rng: NoiseStream::from_seed_string(&format!("{seed}/{name}")),
            last_delivery: f64::NEG_INFINITY,
            held: None,
        };
        Self {
            faults,
            drops: drops.iter().map(|w| (t0 + w.start, t0 + w.end())).collect(),
            lanes: [lane("streams"), lane("replies")],
            queue: BTreeMap::new(),
            order: 0,
            stats: LinkStats::default(),
            schedule: Vec::new(),
        }
    }

    /// Faults that change during the run (the soak's one fault per segment): each entry
    /// `(start, faults)`, `start` relative to `t0` as the windows are, applies from then until
    /// the next entry. Draws per frame are unchanged, so a schedule only changes the outcomes.
    pub fn with_schedule(mut self, t0: f64, schedule: &[(f64, LinkFaults)]) -> Self {
        self.schedule = schedule.iter().map(|&(s, f)| (t0 + s, f)).collect();
        self.schedule.sort_by(|a, b| a.0.total_cmp(&b.0));
        self
    }

    /// The faults in force at replay time t.
    pub fn faults_at(&self, t: f64) -> LinkFaults {
        let i = self.schedule.partition_point(|e| e.0 <= t + 1e-9);
        match i {
            0 => self.faults,
            i => self.schedule[i - 1].1,
        }
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// Whether the link is down at replay time t (traffic either way is lost).
    pub fn link_down(&self, t: f64) -> bool {
        self.drops
            .iter()
            .any(|&(a, b)| t >= a - 1e-9 && t < b - 1e-9)
    }

    fn push(&mut self, at: f64, frame: Vec<u8>) {
        self.order += 1;
        self.queue
            .insert(((at * 1e9).round() as i64, self.order), frame);
    }

    /// A frame of `lane` leaves the autopilot at replay time t.
    pub fn submit(&mut self, t: f64, lane: Lane, frame: Vec<u8>) {
        self.stats.submitted += 1;
        let f = self.faults_at(t);
        let l = lane as usize;
        let rng = &mut self.lanes[l].rng;
        let (u_loss, u_jitter, u_reorder, u_dup) =
            (rng.uniform(), rng.uniform(), rng.uniform(), rng.uniform());
        if self.link_down(t) {
            self.stats.dropped_link_down += 1;
            return;
        }
        if u_loss * 100.0 < f.loss_pct {
            self.stats.lost += 1;
            return;
        }
        // Jitter keeps the order (a frame cannot overtake the one before it).
        let at = (t + f.latency_s + u_jitter * f.jitter_s).max(self.lanes[l].last_delivery);
        self.lanes[l].last_delivery = at;
        if u_dup * 100.0 < f.duplicate_pct {
            self.stats.duplicated += 1;
            self.push(at, frame.clone());
        }
        if let Some((_, h)) = self.lanes[l].held.take() {
            // The held frame goes right after this one.
            self.push(at, frame);
            self.push(at, h);
            return;
        }
        if u_reorder * 100.0 < f.reorder_pct {
            self.stats.reordered += 1;
            // Not forgotten if nothing follows: a timer (an empty entry) releases it.
            self.order += 1;
            let id = self.order;
            self.lanes[l].held = Some((id, frame));
            let due = ((at + HOLD_MAX_S) * 1e9).round() as i64;
            self.queue.insert((due, id), Vec::new());
            return;
        }
        self.push(at, frame);
    }

    /// Frames that have arrived by replay time `until`, in arrival order.
    pub fn deliver(&mut self, until: f64, out: &mut Vec<Vec<u8>>) {
        let limit = (until * 1e9).round() as i64;
        while let Some(entry) = self.queue.first_entry() {
            if entry.key().0 > limit {
                break;
            }
            let id = entry.key().1;
            let frame = entry.remove();
            if frame.is_empty() {
                // A hold timer: release its frame if that is still waiting.
                for lane in &mut self.lanes {
                    if lane.held.as_ref().is_some_and(|(h, _)| *h == id) {
                        let (_, h) = lane.held.take().expect("checked");
                        self.stats.delivered += 1;
                        out.push(h);
                    }
                }
                continue;
            }
            self.stats.delivered += 1;
            out.push(frame);
        }
    }

    /// Whether frames (or a hold) are still in flight.
    pub fn pending(&self) -> bool {
        self.lanes.iter().any(|l| l.held.is_some()) || self.queue.values().any(|f| !f.is_empty())
    }

    /// Replay time of the next delivery (or hold release), if any.
    pub fn next_due(&self) -> Option<f64> {
        self.queue.keys().next().map(|k| k.0 as f64 * 1e-9)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(f: LinkFaults, n: u64, seed: &str) -> (Vec<u64>, LinkStats) {
        let mut imp = Impairment::new(f, &[], 0.0, seed);
        let mut out = vec![];
        for k in 0..n {
            imp.submit(k as f64 / 120.0, Lane::Streams, k.to_le_bytes().to_vec());
            imp.deliver(k as f64 / 120.0, &mut out);
        }
        imp.deliver(1e9, &mut out);
        assert!(!imp.pending());
        let ids = out
            .iter()
            .map(|b| u64::from_le_bytes(b[..8].try_into().unwrap()))
            .collect();
        (ids, *imp.stats())
    }

    #[test]
    fn a_clean_link_delivers_everything_in_order_at_once() {
        let (ids, s) = run(LinkFaults::default(), 1000, "a");
        assert_eq!(ids, (0..1000).collect::<Vec<_>>());
        assert_eq!((s.submitted, s.delivered, s.lost), (1000, 1000, 0));
    }

    #[test]
    fn loss_duplication_and_reordering_match_their_rates_and_are_repeatable() {
        let f = LinkFaults {
            loss_pct: 20.0,
            duplicate_pct: 5.0,
            reorder_pct: 2.0,
            latency_s: 0.02,
            jitter_s: 0.01,
        };
        let n = 20_000;
        let (ids, s) = run(f, n, "seed-1");
        // Binomial standard deviations: loss √(n·0.2·0.8) = 57, duplicates ≈ 28, reorders ≈ 18.
        assert!((s.lost as f64 - 0.2 * n as f64).abs() < 4.0 * 57.0, "{s:?}");
        let kept = n - s.lost;
        assert!(
            (s.duplicated as f64 - 0.05 * kept as f64).abs() < 4.0 * 28.0,
            "{s:?}"
        );
        assert!(
            (s.reordered as f64 - 0.02 * kept as f64).abs() < 4.0 * 18.0,
            "{s:?}"
        );
        assert_eq!(s.delivered, kept + s.duplicated);
        assert_eq!(ids.len() as u64, s.delivered);
        // Out-of-order arrivals are exactly the reordered frames (each swaps with its successor;
        // a duplicate of the successor can sit between them).
        let inversions = ids.windows(2).filter(|w| w[1] < w[0]).count() as u64;
        assert!(
            inversions <= s.reordered && inversions * 10 >= s.reordered * 9,
            "{inversions} vs {s:?}"
        );
        assert_eq!(run(f, n, "seed-1").0, ids, "same seed, same faults");
        // Replies drawn in between do not change the streams' faults.
        let mut imp = Impairment::new(f, &[], 0.0, "seed-1");
        let mut out = vec![];
        for k in 0..n {
            imp.submit(k as f64 / 120.0, Lane::Streams, k.to_le_bytes().to_vec());
            if k % 7 == 0 {
                imp.submit(k as f64 / 120.0, Lane::Replies, vec![0xFF; 9]);
            }
        }
        imp.deliver(1e9, &mut out);
        out.retain(|b| b.len() == 8);
        let streams: Vec<u64> = out
            .iter()
            .map(|b| u64::from_le_bytes(b[..8].try_into().unwrap()))
            .collect();
        assert_eq!(streams, ids);
        assert_ne!(run(f, n, "seed-2").0, ids);
    }

    #[test]
    fn latency_and_jitter_delay_without_reordering() {
        let f = LinkFaults {
            latency_s: 0.05,
            jitter_s: 0.03,
            ..Default::default()
        };
        let mut imp = Impairment::new(f, &[], 0.0, "lat");
        let mut out = vec![];
        imp.submit(0.0, Lane::Streams, vec![1]);
        imp.deliver(0.049, &mut out);
        assert!(out.is_empty(), "not before the latency");
        imp.deliver(0.081, &mut out);
        assert_eq!(out, vec![vec![1]], "by latency + jitter");
        let (ids, _) = run(f, 2000, "lat");
        assert_eq!(ids, (0..2000).collect::<Vec<_>>());
    }

    #[test]
    fn link_drops_lose_everything_inside_the_window() {
        let drops = ["1+0.5".parse().unwrap()];
        let mut imp = Impairment::new(LinkFaults::default(), &drops, 10.0, "d");
        let mut out = vec![];
        for k in 0..240 {
            imp.submit(10.0 + k as f64 / 120.0, Lane::Streams, vec![k as u8]);
        }
        imp.deliver(100.0, &mut out);
        assert_eq!(imp.stats().dropped_link_down, 60);
        assert_eq!(out.len(), 180);
        assert!(imp.link_down(11.2) && !imp.link_down(11.5) && !imp.link_down(10.9));
    }

    #[test]
    fn a_schedule_switches_the_faults_at_its_times() {
        let lossy = LinkFaults {
            loss_pct: 100.0,
            ..Default::default()
        };
        let mut imp = Impairment::new(LinkFaults::default(), &[], 10.0, "s")
            .with_schedule(10.0, &[(1.0, lossy), (2.0, LinkFaults::default())]);
        let mut out = vec![];
        for k in 0..360 {
            imp.submit(10.0 + k as f64 / 120.0, Lane::Streams, vec![0]);
        }
        imp.deliver(100.0, &mut out);
        assert_eq!(imp.stats().lost, 120, "everything in [1, 2) s after t0");
        assert_eq!(out.len(), 240);
        assert_eq!(imp.faults_at(10.5), LinkFaults::default());
        assert_eq!(imp.faults_at(11.5), lossy);
    }

    #[test]
    fn a_held_frame_is_released_when_nothing_follows() {
        let f = LinkFaults {
            reorder_pct: 100.0,
            ..Default::default()
        };
        let mut imp = Impairment::new(f, &[], 0.0, "h");
        let mut out = vec![];
        imp.submit(0.0, Lane::Streams, vec![7]);
        imp.deliver(0.05, &mut out);
        assert!(out.is_empty() && imp.pending());
        imp.deliver(0.1, &mut out);
        assert_eq!(out, vec![vec![7]]);
        assert!(!imp.pending());
    }
}
