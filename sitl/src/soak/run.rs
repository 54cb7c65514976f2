//! Flying the one daemon through the joined flight, and measuring it (estimates, gaps, memory).

use super::*;

fn slope_per_h(samples: &[MemorySample], from_s: f64) -> f64 {
    let pts: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.flight_s >= from_s)
        .map(|s| (s.flight_s / 3600.0, s.rss_kb as f64))
        .collect();
    if pts.len() < 2 {
        return 0.0;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

/// A segment's recovery time; one never recovered from counts as its segment's remaining time.
fn recovery_time(s: &Segment) -> f64 {
    s.recovery_s.unwrap_or(s.start_s + s.dur_s - s.fault_to_s)
}

/// Run the soak over `paths` (each with its IMU index): one daemon, one flight.
pub fn run(
    paths: &[(&mqnav::dataset::FlightPath, usize)],
    o: &SoakOptions,
    progress: runner::Progress<'_>,
) -> Result<SoakReport> {
    if paths.is_empty() {
        bail!("no paths to soak");
    }
    if o.faults.is_empty() {
        bail!("no faults to cycle through (use `none` for clean segments)");
    }
    let started = Instant::now();
    let mut one_loop = Vec::new();
    for &(p, i) in paths {
        one_loop
            .push(Recording::new(p, i, &o.flight.gnss, o.flight.draw).map_err(anyhow::Error::msg)?);
    }
    let loop_s: f64 = one_loop.iter().map(|r| r.t_end - r.t0).sum();
    if loop_s.partial_cmp(&1.0) != Some(std::cmp::Ordering::Greater) {
        bail!("the selected paths hold no flight");
    }
    let mut parts = Vec::new();
    let mut total = 0.0;
    while total < o.flight_s {
        for r in &one_loop {
            if total >= o.flight_s {
                break;
            }
            total += r.t_end - r.t0;
            parts.push(r.clone());
        }
    }
    let names: Vec<String> = parts.iter().map(|r| r.path.clone()).collect();
    let (rec, sp) = concat(&parts, o.joins);
    let rec = Arc::new(rec);
    drop(parts);
    let Schedule {
        scenario: mut sc,
        link: link_schedule,
        windows,
    } = schedule(&sp, &o.faults);
    sc.seed = o.flight.scenario.seed;
    // The S7 sensors as the caller asked (the schedule makes only the faults).
    sc.barometer = o.flight.scenario.barometer;
    sc.receiver_velocity = o.flight.scenario.receiver_velocity;
    sc.validate().map_err(anyhow::Error::msg)?;

    let mut fo = o.flight.clone();
    fo.scenario = sc.clone();
    let Prepared {
        mut daemon, addr, ..
    } = harness::prepare_daemon(&fo, "soak", rec.platform, rec.imu, rec.attitude_source)?;
    let pid = daemon.as_ref().map(|d| d.pid());
    let seed = format!("mqnav-sitl/soak/{}/{}", rec.imu, sc.seed);
    let link = Impairment::new(LinkFaults::default(), &sc.link_drops, rec.t0, &seed)
        .with_schedule(rec.t0, &link_schedule);
    let mut ap = Autopilot::new(fo.autopilot, &rec, &sc);

    let mem: Mutex<(Vec<MemorySample>, f64)> = Mutex::new((Vec::new(), 0.0));
    let sample = |flight_s: f64| {
        if let Some(kb) = pid.and_then(daemon::rss_kb) {
            mem.lock().expect("not poisoned").0.push(MemorySample {
                flight_s,
                wall_s: started.elapsed().as_secs_f64(),
                rss_kb: kb,
            });
        }
    };
    let every = o.memory_every_s.max(1.0);
    let sampler = |done: f64, tot: f64| {
        progress(done, tot);
        let due = {
            let mut m = mem.lock().expect("not poisoned");
            if done >= m.1 {
                m.1 = done + every;
                true
            } else {
                false
            }
        };
        if due {
            sample(done);
        }
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let result = rt.block_on(runner::run(&mut ap, link, addr, fo.run, None, &sampler));
    let result = result.map_err(|e| daemon::Daemon::explain(daemon.as_mut(), e))?;
    // The final sample, and a fresh health line (the daemon writes one every
    // health.interval_s of its wall clock) before stopping it.
    sample(rec.t_end - rec.t0);
    std::thread::sleep(std::time::Duration::from_secs_f64(
        fo.health_interval_s.clamp(0.0, 5.0) + 0.3,
    ));
    if let Some(d) = &mut daemon {
        if let Some(why) = d.exited() {
            bail!("mqnavd exited during the soak: {why}");
        }
        d.stop();
    }
    let wall_s = started.elapsed().as_secs_f64();
    let log = daemon.as_ref().map(|d| d.log.clone());
    let daemon_health = log
        .as_ref()
        .and_then(|l| daemon::log_fields(l, "mode="))
        .unwrap_or_default();
    let daemon_final = log
        .as_ref()
        .and_then(|l| daemon::log_fields(l, "mqnavd stopped"))
        .unwrap_or_default();
    let gnss_rejected = daemon_health
        .get("rejected")
        .and_then(|v| v.parse::<u64>().ok());

    let estimates = result.observed.scored();
    let score = score::score(
        &rec,
        &sc,
        ap.boots(),
        ap.stats().first_fix_t,
        &estimates,
        fo.output_rate_hz,
    );

    // Per segment.
    let times: Vec<f64> = score.points.iter().map(|p| p.t - rec.t0).collect();
    let count_in = |a: f64, b: f64| {
        (times.partition_point(|&t| t < b) - times.partition_point(|&t| t < a)) as u64
    };
    let first_fix = ap.stats().first_fix_t.map_or(0.0, |t| t - rec.t0);
    let sent_fix_times: Vec<f64> = ap.stats().fixes.iter().map(|f| f.t - rec.t0).collect();
    let mut segments = Vec::new();
    let mut gaps = Vec::new();
    let mut edges = vec![first_fix];
    edges.extend(times.iter().copied().filter(|&t| t >= first_fix));
    edges.push(rec.t_end - rec.t0);
    let seg_of = |t: f64| sp.partition_point(|s| s.0 <= t).saturating_sub(1);
    for w in edges.windows(2) {
        let d = w[1] - w[0];
        if d > GAP_REPORT_S {
            let k = seg_of(w[0]);
            let deliberate = windows.iter().any(|&(kind, a, b)| {
                kind.deliberate_gap() && w[0] < b + RESUME_WITHIN_S && w[1] > a
            });
            gaps.push(Gap {
                from_s: w[0],
                dur_s: d,
                segment: k,
                fault: windows[k].0,
                deliberate,
            });
        }
    }
    for (k, (&(start, dur), &(kind, from, to))) in sp.iter().zip(&windows).enumerate() {
        let end = start + dur;
        let ready = first_fix.max(start);
        let expected = if end > ready {
            ((end - ready) * fo.output_rate_hz).floor() as u64
        } else {
            0
        };
        let produced = count_in(start, end + 1e-9);
        let longest_gap_s = gaps
            .iter()
            .filter(|g| g.segment == k)
            .map(|g| g.dur_s)
            .fold(0.0, f64::max);
        let resumed_after_s = times
            .get(times.partition_point(|&t| t < to))
            .map(|t| t - to);
        // Still producing at (or within a second of) the segment's end.
        let alive_later = times.last().is_some_and(|&t| t >= to - 1.0);
        let survived = if kind.whole_segment() || kind == FaultKind::None {
            2 * produced >= expected && alive_later
        } else {
            resumed_after_s.is_some_and(|r| r <= RESUME_WITHIN_S)
        };
        let pts = &score.points
            [times.partition_point(|&t| t < start)..times.partition_point(|&t| t < end + 1e-9)];
        let max_error_m = pts
            .iter()
            .map(|p| (p.estimate - p.reference).norm())
            .fold(0.0, f64::max);
        // Unjustified jumps inside the segment, counted afresh over its points.
        let unjustified_jumps = score::safety(&rec, pts).unjustified;
        let h_err = |p: &&score::ScoredPoint| (p.estimate - p.reference).xy().norm();
        let after: Vec<&score::ScoredPoint> =
            pts.iter().filter(|p| p.t - rec.t0 >= to - 1e-9).collect();
        // The fault is over for the daemon when the autopilot sends its first fix after it (up to
        // a fix period later): the estimates before that are the outage's dead reckoning (its
        // error is `error_at_end_m`, and the outage's figures), those from then on the recovery.
        let fix_back = sent_fix_times[sent_fix_times.partition_point(|&t| t < to - 1e-9)..]
            .first()
            .copied()
            .filter(|&t| t < end);
        let within: Vec<&score::ScoredPoint> = after
            .iter()
            .copied()
            .filter(|p| {
                fix_back.is_some_and(|f| {
                    p.t - rec.t0 >= f - 1e-9 && p.t - rec.t0 <= f + RECOVERY_WINDOW_S
                })
            })
            .collect();
        let since_end = |p: &score::ScoredPoint| p.t - rec.t0 - to;
        let (recovery_s, worst_error_after_m, error_at_end_m, worst_error_at_s, reanchored_after_s) =
            if needs_recovery(kind) {
                let worst = within
                    .iter()
                    .copied()
                    .max_by(|a, b| h_err(a).total_cmp(&h_err(b)));
                // The counter the estimates had when the fault ended (the last one before it).
                let counter_before = pts
                    .iter()
                    .rev()
                    .find(|p| p.t - rec.t0 < to - 1e-9)
                    .map(|p| p.reset_counter);
                (
                    after
                        .iter()
                        .find(|p| h_err(p) < RECOVERY_BOUND_M)
                        .map(|p| since_end(p)),
                    worst.map(|p| h_err(&p)),
                    after.first().map(h_err),
                    worst.map(since_end),
                    within
                        .iter()
                        .find(|p| counter_before.is_some_and(|c| p.reset_counter != c))
                        .map(|p| since_end(p)),
                )
            } else {
                (None, None, None, None, None)
            };
        segments.push(Segment {
            index: k,
            path: names[k].clone(),
            start_s: start,
            dur_s: dur,
            fault: kind,
            fault_from_s: from,
            fault_to_s: to,
            produced,
            expected,
            longest_gap_s,
            resumed_after_s,
            survived,
            unjustified_jumps,
            max_error_m,
            recovery_s,
            worst_error_after_m,
            error_at_end_m,
            worst_error_at_s,
            reanchored_after_s,
            fix_back_after_s: fix_back.filter(|_| needs_recovery(kind)).map(|f| f - to),
        });
    }
    let mut by_fault: BTreeMap<FaultKind, KindSummary> = BTreeMap::new();
    for s in &segments {
        let e = by_fault.entry(s.fault).or_default();
        e.segments += 1;
        e.survived += u64::from(s.survived);
        e.produced += s.produced;
        e.expected += s.expected;
        e.longest_gap_s = e.longest_gap_s.max(s.longest_gap_s);
        e.unjustified_jumps += s.unjustified_jumps;
        if needs_recovery(s.fault) {
            let rs = recovery_time(s);
            e.worst_recovery_s = Some(e.worst_recovery_s.map_or(rs, |w| w.max(rs)));
            if let Some(err) = s.worst_error_after_m {
                if e.worst_error_after_m.is_none_or(|w| err > w) {
                    e.worst_error_after_m = Some(err);
                    e.worst_error_segment = Some(s.index);
                }
            }
        }
    }
    let injected: Vec<&Segment> = segments
        .iter()
        .filter(|s| s.fault != FaultKind::None)
        .collect();
    let mut statustexts: BTreeMap<String, u64> = BTreeMap::new();
    for (_, t) in &result.observed.statustexts {
        // "position withheld, sigma 51 m > 50 m" and the like, without their numbers.
        let key: String = t.split(", sigma").next().unwrap_or(t).trim().to_string();
        *statustexts.entry(key).or_default() += 1;
    }
    let count_text = |needle: &str| {
        result
            .observed
            .statustexts
            .iter()
            .filter(|t| t.1.contains(needle))
            .count() as u64
    };
    let mut m = mem.into_inner().expect("not poisoned").0;
    m.sort_by(|a, b| a.flight_s.total_cmp(&b.flight_s));
    let flight_s = rec.t_end - rec.t0;
    let memory = Memory {
        start_kb: m.first().map_or(0, |s| s.rss_kb),
        end_kb: m.last().map_or(0, |s| s.rss_kb),
        max_kb: m.iter().map(|s| s.rss_kb).max().unwrap_or(0),
        slope_kb_per_h: slope_per_h(&m, 0.1 * flight_s),
        samples: m,
    };
    let longest_gap_outside_outages_s = gaps
        .iter()
        .filter(|g| !g.deliberate)
        .map(|g| g.dur_s)
        .fold(0.0, f64::max);
    let recovering: Vec<&Segment> = segments
        .iter()
        .filter(|s| needs_recovery(s.fault))
        .collect();
    let worst_recovery_s = recovering.iter().map(|s| recovery_time(s)).reduce(f64::max);
    let worst_error_after_recovery_m = recovering
        .iter()
        .filter_map(|s| s.worst_error_after_m)
        .reduce(f64::max);
    let worst_error_at_fault_end_m = recovering
        .iter()
        .filter_map(|s| s.error_at_end_m)
        .reduce(f64::max);
    let a = ap.stats();
    Ok(SoakReport {
        worst_recovery_s,
        worst_error_after_recovery_m,
        worst_error_at_fault_end_m,
        joins: o.joins,
        flight_s,
        flight_h: flight_s / 3600.0,
        wall_s,
        paths: paths.len(),
        loops: flight_s / loop_s,
        by_fault,
        faults_injected: injected.len() as u64,
        faults_survived: injected.iter().filter(|s| s.survived).count() as u64,
        produced: score.coverage.produced,
        expected: score.coverage.expected,
        longest_gap_s: score.coverage.longest_gap_s,
        longest_gap_outside_outages_s,
        gaps,
        memory,
        fixes_sent: a.fixes.len() as u64,
        fixes_jumped: a.fixes.iter().filter(|f| f.jumped).count() as u64,
        gnss_rejected,
        gnss_recoveries: count_text("GNSS recovered"),
        gnss_losses: count_text("GNSS lost"),
        resets: score.coverage.reset_counter_changes,
        withheld_statustexts: count_text("position withheld"),
        statustexts,
        daemon_health,
        daemon_final,
        daemon_log: log,
        reboots: a.reboots,
        segments,
        score,
        link: result.link,
        shell: result.shell,
    })
}
