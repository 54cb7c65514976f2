//! The `config` target: YAML → `DaemonConfig` → validation, and a short flight when valid.

use super::{check_health, check_outgoing, flight, run_timers, Flight};
use crate::engine::Rng;
use mqnav::config::Validate as _;
use mqnav::mavlink::companion::Companion;
use mqnav::mavlink::config::DaemonConfig;
use mqnav::mavlink::decode::ImuSource;

const CONFIGS: [(&str, &str); 4] = [
    ("default.yaml", include_str!("../../../config/default.yaml")),
    (
        "ardupilot.yaml",
        include_str!("../../../config/ardupilot.yaml"),
    ),
    ("px4.yaml", include_str!("../../../config/px4.yaml")),
    (
        "estimator.yaml",
        include_str!("../../../config/estimator.yaml"),
    ),
];

pub(super) fn seeds() -> Vec<Vec<u8>> {
    CONFIGS.iter().map(|(_, t)| t.as_bytes().to_vec()).collect()
}

/// A config file with one value replaced by a nasty YAML scalar.
pub(super) fn generate(rng: &mut Rng) -> Vec<u8> {
    let (_, text) = CONFIGS[rng.below(CONFIGS.len())];
    let lines: Vec<&str> = text.lines().collect();
    let values = [
        ".nan",
        ".inf",
        "-.inf",
        "1e308",
        "-1e308",
        "0",
        "-1",
        "1e-320",
        "\"\"",
        "[]",
        "{}",
        "~",
        "18446744073709551616",
        "-0.0",
        "true",
        "0x7fffffff",
        "!!binary AAAA",
        "*a",
        "&a 1",
        "'udpin:0.0.0.0:99999'",
        "serial::0",
        "\"\\u0000\"",
    ];
    let mut out = String::new();
    let n = 1 + rng.below(3);
    let picks: Vec<usize> = (0..n).map(|_| rng.below(lines.len().max(1))).collect();
    for (i, l) in lines.iter().enumerate() {
        if picks.contains(&i) {
            if let Some((k, _)) = l.split_once(':') {
                if !k.trim_start().starts_with('#') {
                    out.push_str(&format!("{k}: {}\n", values[rng.below(values.len())]));
                    continue;
                }
            }
        }
        out.push_str(l);
        out.push('\n');
    }
    out.into_bytes()
}

pub(super) fn run(data: &[u8]) -> Result<(), String> {
    let text = String::from_utf8_lossy(data);
    let cfg = match mqnav::config::from_yaml_str::<DaemonConfig>(&text, "fuzz.yaml") {
        Ok(c) => c,
        Err(e) => {
            let msg = e.to_string();
            ensure!(
                msg.contains("fuzz.yaml"),
                "YAML error without the file: {msg}"
            );
            return Ok(());
        }
    };
    if let Err(e) = cfg.validate() {
        ensure!(!e.to_string().is_empty(), "empty validation error");
        return Ok(());
    }
    // A valid configuration reads back as itself …
    let yaml = serde_saphyr::to_string(&cfg).map_err(|e| format!("serialising: {e}"))?;
    match mqnav::config::from_yaml_str::<DaemonConfig>(&yaml, "again.yaml") {
        Ok(again) => ensure!(
            again == cfg,
            "a valid config does not read back as itself:\n{yaml}"
        ),
        Err(e) => return Err(format!("a valid config does not read back: {e}\n{yaml}")),
    }
    // … and flies: a short flight through a companion built from it keeps the output rules.
    let fl = Flight {
        seconds: 1.5,
        px4: cfg.input.imu_source == ImuSource::HighresImu,
        ..Flight::default()
    };
    let mut c = Companion::new(cfg, None);
    let mut seq = 0u8;
    for m in flight(&fl) {
        c.handle_message(m.t, m.header.system_id as u8, m.header.component_id, &m.msg);
        run_timers(&mut c, m.t)?;
        check_outgoing(&mut c, &mut seq)?;
    }
    check_health(&mut c, fl.seconds)
}
