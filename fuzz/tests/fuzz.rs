//! CI's share of the fuzzing: every saved regression input replays clean, the seeds reach what
//! they are meant to reach, and every target runs for a short while.

use std::path::Path;
use std::time::Duration;

#[test]
fn regressions_replay_clean() {
    mqnav_fuzz::engine::quiet_panics();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions");
    let mut replayed = 0;
    for t in mqnav_fuzz::all() {
        let dir = root.join(t.name);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut files: Vec<_> = entries.flatten().map(|e| e.path()).collect();
        files.sort();
        for f in files
            .iter()
            .filter(|f| f.is_file() && f.extension().is_some_and(|e| e == "bin"))
        {
            let data = std::fs::read(f).unwrap();
            let v = mqnav_fuzz::execute(&t, &data);
            assert_eq!(v, mqnav_fuzz::Verdict::Ok, "{}", f.display());
            replayed += 1;
        }
    }
    println!("{replayed} regression inputs replayed");
}

#[test]
fn frame_seeds_reach_the_navigator_and_its_output() {
    for (k, s) in mqnav_fuzz::targets::seeds_frames().iter().enumerate() {
        let c = mqnav_fuzz::targets::frames_companion(s).unwrap().unwrap();
        let st = c.stats();
        if k == 3 {
            // Signing required: every unsigned frame refused.
            assert_eq!(st.unsigned_rejected, st.frames, "{st:?}");
            continue;
        }
        assert!(st.initialisations >= 1, "seed {k}: {st:?}");
        assert!(st.poses_sent + st.odometry_sent > 20, "seed {k}: {st:?}");
    }
}

#[test]
fn every_target_runs_clean_for_two_seconds() {
    mqnav_fuzz::engine::quiet_panics();
    // A fixed seed keeps CI deterministic (a new seed each day once turned it red on a finding
    // unrelated to the change under test); MQNAV_FUZZ_SEED explores others, and the longer runs
    // of `mqnav-fuzz all` are where new inputs are found.
    let seed = std::env::var("MQNAV_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_800);
    for t in mqnav_fuzz::all() {
        let r = mqnav_fuzz::fuzz(&t, Duration::from_secs(2), seed);
        println!(
            "{:<16} {:>8} executions in {:.1} s (seed {seed})",
            r.target, r.executions, r.seconds
        );
        assert!(r.executions > 10, "{}: {} executions", t.name, r.executions);
        if let Some((input, v)) = r.crashes.first() {
            let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("crashes")
                .join(t.name);
            let _ = std::fs::create_dir_all(&dir);
            let file = dir.join(format!("{:016x}.bin", mqnav_fuzz::engine::fnv(input)));
            let _ = std::fs::write(&file, input);
            panic!("{}: {v:?} (input saved to {})", t.name, file.display());
        }
    }
}
